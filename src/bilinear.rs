//! Bilinear sampling, the one interpolation rule of every resampler in the crate: image warps
//! and alignment rasters (seed 001 §3.4), undistortion, and the training augmentation.
//!
//! Pixel convention (OpenCV): the centre of pixel `(x, y)` is at continuous coordinate `(x, y)`.

/// The four neighbours of a continuous point and their interpolation weights.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Bilinear {
    x0: isize,
    y0: isize,
    x1: isize,
    y1: isize,
    fx: f32,
    fy: f32,
}

impl Bilinear {
    /// The sample at `(x, y)` when it lies inside `[0, w−1] × [0, h−1]` (`None` outside); on the
    /// last row or column the neighbours are moved one pixel inwards, so every neighbour exists.
    #[inline]
    pub fn inside(width: usize, height: usize, x: f64, y: f64) -> Option<Self> {
        if width == 0 || height == 0 {
            return None;
        }
        let (w1, h1) = ((width - 1) as f64, (height - 1) as f64);
        if !(x >= 0.0 && y >= 0.0 && x <= w1 && y <= h1) {
            return None;
        }
        let x0 = (x.floor() as usize).min(width.saturating_sub(2));
        let y0 = (y.floor() as usize).min(height.saturating_sub(2));
        Some(Bilinear {
            x0: x0 as isize,
            y0: y0 as isize,
            x1: (x0 + 1).min(width - 1) as isize,
            y1: (y0 + 1).min(height - 1) as isize,
            fx: (x - x0 as f64) as f32,
            fy: (y - y0 as f64) as f32,
        })
    }

    /// The sample at any `(x, y)`: neighbours may lie outside the image, and the value read
    /// there (by [`Bilinear::mix`]'s closure) decides the border, e.g. zero padding.
    #[inline]
    pub fn anywhere(x: f64, y: f64) -> Self {
        let (x0, y0) = (x.floor(), y.floor());
        Bilinear {
            x0: x0 as isize,
            y0: y0 as isize,
            x1: x0 as isize + 1,
            y1: y0 as isize + 1,
            fx: (x - x0) as f32,
            fy: (y - y0) as f32,
        }
    }

    /// Interpolates the values `at(x, y)` of the four neighbours.
    #[inline]
    pub fn mix(&self, at: impl Fn(isize, isize) -> f32) -> f32 {
        let top = at(self.x0, self.y0) * (1.0 - self.fx) + at(self.x1, self.y0) * self.fx;
        let bottom = at(self.x0, self.y1) * (1.0 - self.fx) + at(self.x1, self.y1) * self.fx;
        top * (1.0 - self.fy) + bottom * self.fy
    }
}

/// Bilinear sample of the row-major `width × height` plane `src` at `(x, y)` with zero padding:
/// neighbours outside the plane read 0.
#[inline]
pub fn sample_zero_padded(src: &[f32], width: usize, height: usize, x: f64, y: f64) -> f32 {
    Bilinear::anywhere(x, y).mix(|xi, yi| {
        if xi < 0 || yi < 0 || xi as usize >= width || yi as usize >= height {
            0.0
        } else {
            src[yi as usize * width + xi as usize]
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The plane `v(x, y) = 3x − 2y + 1` is reproduced exactly by bilinear interpolation.
    fn plane(w: usize, h: usize) -> Vec<f32> {
        (0..h)
            .flat_map(|y| (0..w).map(move |x| 3.0 * x as f32 - 2.0 * y as f32 + 1.0))
            .collect()
    }

    #[test]
    fn inside_reproduces_a_linear_ramp_up_to_the_last_pixel() {
        let (w, h) = (5, 4);
        let v = plane(w, h);
        let at = |x: isize, y: isize| v[y as usize * w + x as usize];
        for &(x, y) in &[(0.0, 0.0), (1.25, 2.5), (4.0, 3.0), (3.999, 0.5)] {
            let s = Bilinear::inside(w, h, x, y).unwrap().mix(at);
            let want = 3.0 * x - 2.0 * y + 1.0;
            assert!((s as f64 - want).abs() < 1e-4, "({x}, {y}): {s} vs {want}");
        }
        assert!(Bilinear::inside(w, h, -0.01, 1.0).is_none());
        assert!(Bilinear::inside(w, h, 1.0, 3.01).is_none());
        assert!(Bilinear::inside(w, h, f64::NAN, 1.0).is_none());
        assert!(Bilinear::inside(0, h, 0.0, 0.0).is_none());
    }

    #[test]
    fn zero_padding_fades_to_zero_outside() {
        let v = vec![1.0; 9];
        assert_eq!(sample_zero_padded(&v, 3, 3, 1.0, 1.0), 1.0);
        assert_eq!(sample_zero_padded(&v, 3, 3, -0.5, 1.0), 0.5);
        assert_eq!(sample_zero_padded(&v, 3, 3, 2.5, 2.5), 0.25);
        assert_eq!(sample_zero_padded(&v, 3, 3, -3.0, 1.0), 0.0);
    }
}
