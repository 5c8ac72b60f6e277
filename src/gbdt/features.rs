//! Per-pixel hand-crafted features of the GBDT baseline (seed 000 §VI.C, [10]): RGB colour, HSV
//! colour and the Gabor bank's responses, computed on the half-resolution image so that the
//! classifier's confidence map has the size ToolNet-C's has (⌈h/2⌉ × ⌈w/2⌉, the size the
//! particle filter reads, §V).
//!
//! Feature order (see [`FeatureSpec::names`]): `r, g, b` in [0, 1]; `h, s, v` in [0, 1] (hue as a
//! fraction of the turn, as Python's `colorsys`); then the Gabor responses on the grey image
//! `(0.299 R + 0.587 G + 0.114 B)` in [0, 1].

use super::gabor::{filter_cpu, GaborBank};
use crate::error::{Error, Result};
use crate::tensor::Tensor;

/// Names of the six colour features, in order.
pub const COLOUR_FEATURES: [&str; 6] = ["r", "g", "b", "h", "s", "v"];

/// What the features are (stored in GBDT model files, so a model is applied to the features
/// it was trained on).
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct FeatureSpec {
    /// The Gabor filter bank.
    pub gabor: GaborBank,
}

impl FeatureSpec {
    /// Feature names in column order.
    pub fn names(&self) -> Vec<String> {
        COLOUR_FEATURES
            .iter()
            .map(|s| s.to_string())
            .chain(self.gabor.names())
            .collect()
    }

    /// Number of features.
    pub fn len(&self) -> usize {
        COLOUR_FEATURES.len() + self.gabor.len()
    }

    /// True when there are no features (never for a valid spec).
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// The features of every pixel of one (half-resolution) image, one column per feature.
#[derive(Clone, Debug, PartialEq)]
pub struct PixelFeatures {
    /// Width of the feature image.
    pub width: usize,
    /// Height of the feature image.
    pub height: usize,
    /// `columns[f][y · width + x]`.
    pub columns: Vec<Vec<f32>>,
}

/// A `[1, 3, h, w]` image reduced to `[1, 3, ⌈h/2⌉, ⌈w/2⌉]` by averaging each 2 × 2 block (the
/// last row/column of an odd size averages what it has).
pub fn half_resolution(rgb: &Tensor) -> Result<Tensor> {
    let [n, c, h, w] = rgb.shape();
    if n != 1 || c != 3 || h == 0 || w == 0 {
        return Err(Error::Shape(format!(
            "GBDT features: expected one RGB image [1, 3, h, w], got {:?}",
            rgb.shape()
        )));
    }
    let (oh, ow) = (h.div_ceil(2), w.div_ceil(2));
    let mut out = Vec::with_capacity(3 * oh * ow);
    for ch in 0..3 {
        let p = rgb.plane(0, ch);
        for y in 0..oh {
            for x in 0..ow {
                let (mut s, mut k) = (0.0f32, 0.0f32);
                for yy in 2 * y..(2 * y + 2).min(h) {
                    for xx in 2 * x..(2 * x + 2).min(w) {
                        s += p[yy * w + xx];
                        k += 1.0;
                    }
                }
                out.push(s / k);
            }
        }
    }
    Tensor::new([1, 3, oh, ow], out)
}

/// `(h, s, v)` of `(r, g, b)` in [0, 1], hue as a fraction of the turn (Python's `colorsys`).
pub fn rgb_to_hsv(r: f32, g: f32, b: f32) -> (f32, f32, f32) {
    let max = r.max(g).max(b);
    let min = r.min(g).min(b);
    let v = max;
    if max <= 0.0 {
        return (0.0, 0.0, v);
    }
    let s = (max - min) / max;
    if max == min {
        return (0.0, s, v);
    }
    let d = max - min;
    let (rc, gc, bc) = ((max - r) / d, (max - g) / d, (max - b) / d);
    let h = if r == max {
        bc - gc
    } else if g == max {
        2.0 + rc - bc
    } else {
        4.0 + gc - rc
    };
    ((h / 6.0).rem_euclid(1.0), s, v)
}

/// Grey plane `(0.299 R + 0.587 G + 0.114 B) / 255` of a `[1, 3, h, w]` image in [0, 255].
pub fn grey(rgb: &Tensor) -> Vec<f32> {
    let (r, g, b) = (rgb.plane(0, 0), rgb.plane(0, 1), rgb.plane(0, 2));
    r.iter()
        .zip(g)
        .zip(b)
        .map(|((r, g), b)| (0.299 * r + 0.587 * g + 0.114 * b) / 255.0)
        .collect()
}

/// Features of every pixel of `rgb` (`[1, 3, h, w]` in [0, 255]) after halving its
/// resolution, with the Gabor responses from `gabor` (e.g. [`filter_cpu`] or the GPU kernel):
/// `gabor(grey, width, height)` returns one plane per filter.
pub fn extract_with(
    spec: &FeatureSpec,
    rgb: &Tensor,
    gabor: impl FnOnce(&[f32], usize, usize) -> Result<Vec<Vec<f32>>>,
) -> Result<PixelFeatures> {
    spec.gabor.validate()?;
    let half = half_resolution(rgb)?;
    if let Some(v) = half.data().iter().find(|v| !v.is_finite()) {
        return Err(Error::Invalid(format!("GBDT features: image holds {v}")));
    }
    let (h, w) = (half.h(), half.w());
    let n = h * w;
    let mut columns: Vec<Vec<f32>> = (0..6).map(|_| Vec::with_capacity(n)).collect();
    let (pr, pg, pb) = (half.plane(0, 0), half.plane(0, 1), half.plane(0, 2));
    for i in 0..n {
        let (r, g, b) = (pr[i] / 255.0, pg[i] / 255.0, pb[i] / 255.0);
        let (hh, s, v) = rgb_to_hsv(r, g, b);
        for (c, val) in columns.iter_mut().zip([r, g, b, hh, s, v]) {
            c.push(val);
        }
    }
    let responses = gabor(&grey(&half), w, h)?;
    if responses.len() != spec.gabor.len() || responses.iter().any(|p| p.len() != n) {
        return Err(Error::Shape(format!(
            "Gabor filtering returned {} planes for a bank of {}",
            responses.len(),
            spec.gabor.len()
        )));
    }
    columns.extend(responses);
    Ok(PixelFeatures {
        width: w,
        height: h,
        columns,
    })
}

/// [`extract_with`] with the Gabor responses computed on the CPU.
pub fn extract(spec: &FeatureSpec, rgb: &Tensor) -> Result<PixelFeatures> {
    extract_with(spec, rgb, |g, w, h| Ok(filter_cpu(g, w, h, &spec.gabor)))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hsv_matches_colorsys() {
        // colorsys.rgb_to_hsv values.
        let cases = [
            ((1.0, 0.0, 0.0), (0.0, 1.0, 1.0)),
            ((0.2, 0.4, 0.6), (0.583_333_3, 0.666_666_7, 0.6)),
            ((0.9, 0.1, 0.5), (0.916_666_7, 0.888_888_9, 0.9)),
            ((0.3, 0.3, 0.3), (0.0, 0.0, 0.3)),
            ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0)),
        ];
        for ((r, g, b), (h, s, v)) in cases {
            let (hh, ss, vv) = rgb_to_hsv(r, g, b);
            assert!((hh - h).abs() < 1e-5 && (ss - s).abs() < 1e-5 && (vv - v).abs() < 1e-6);
        }
    }

    #[test]
    fn features_are_half_size_and_named() {
        let spec = FeatureSpec::default();
        let img = Tensor::random([1, 3, 21, 29], 4, 0.0, 255.0);
        let f = extract(&spec, &img).unwrap();
        assert_eq!((f.width, f.height), (15, 11));
        assert_eq!(f.columns.len(), 38);
        assert_eq!(spec.names().len(), 38);
        assert!(f.columns.iter().all(|c| c.len() == 15 * 11));
        let half = half_resolution(&img).unwrap();
        // The last column of an odd width averages one column.
        let p = img.plane(0, 1);
        let want = (p[28] + p[29 + 28]) / 2.0;
        assert!((half.plane(0, 1)[14] - want).abs() < 1e-4);
        assert!(extract(&spec, &Tensor::zeros([1, 1, 8, 8])).is_err());
    }
}
