//! A camera's intrinsics, the one model behind both seeds' cameras: image size, the pinhole
//! matrix `K = [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]` (seed 001 eq. (3.1)) and optional OpenCV
//! distortion ([`Distortion`]). Seed 000's endoscope camera ([`super::Camera`]) holds one; seed
//! 001's calibration cameras ([`crate::align::CameraParams`]) are read as one. Both share its
//! validation and its pixel ↔ normalised mapping, whose inverse is the one undistortion
//! ([`Distortion::undistort`]).
//!
//! Pixel convention (OpenCV): the centre of pixel `(x, y)` is at continuous coordinate `(x, y)`.

use super::distortion::Distortion;
use crate::error::{Error, Result};
use glam::DVec2;
use serde::{Deserialize, Serialize};

/// Image size, pinhole intrinsics and optional distortion of one camera.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Intrinsics {
    /// Image width (pixels).
    pub width: u32,
    /// Image height (pixels).
    pub height: u32,
    /// Focal length x (pixels).
    pub fx: f64,
    /// Focal length y (pixels).
    pub fy: f64,
    /// Principal point x (pixels).
    pub cx: f64,
    /// Principal point y (pixels).
    pub cy: f64,
    /// OpenCV distortion; `None` = ideal pinhole.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub distortion: Option<Distortion>,
}

impl Intrinsics {
    /// An ideal pinhole camera (no distortion).
    pub fn pinhole(width: u32, height: u32, fx: f64, fy: f64, cx: f64, cy: f64) -> Self {
        Self {
            width,
            height,
            fx,
            fy,
            cx,
            cy,
            distortion: None,
        }
    }

    /// Checks every field: a sane image size, finite focal lengths > 0 (a mirrored camera is
    /// not a calibration this pipeline can use), a finite principal point and finite
    /// distortion coefficients; `what` names the camera in messages.
    pub fn validate(&self, what: &str) -> Result<()> {
        let bad = |m: String| Err(Error::Invalid(format!("{what}: {m}")));
        crate::tensor::check_image_size(what, self.width as usize, self.height as usize)?;
        for (name, v) in [("fx", self.fx), ("fy", self.fy)] {
            if !(v.is_finite() && v > 0.0) {
                return bad(format!(
                    "focal length `{name}` must be finite and > 0 ({name} = {v})"
                ));
            }
        }
        for (name, v) in [("cx", self.cx), ("cy", self.cy)] {
            if !v.is_finite() {
                return bad(format!(
                    "principal point `{name}` must be finite ({name} = {v})"
                ));
            }
        }
        if let Some(d) = &self.distortion {
            let coefficients = [
                ("k1", d.k1),
                ("k2", d.k2),
                ("p1", d.p1),
                ("p2", d.p2),
                ("k3", d.k3),
            ];
            if let Some((name, v)) = coefficients.iter().find(|(_, v)| !v.is_finite()) {
                return bad(format!(
                    "distortion coefficient `{name}` must be finite ({name} = {v})"
                ));
            }
        }
        Ok(())
    }

    /// Whether a distortion with a non-zero coefficient is set.
    pub fn is_distorted(&self) -> bool {
        self.distortion.is_some_and(|d| !d.is_identity())
    }

    /// The intrinsic matrix K of eq. (3.1), row-major.
    pub fn k(&self) -> [[f64; 3]; 3] {
        [
            [self.fx, 0.0, self.cx],
            [0.0, self.fy, self.cy],
            [0.0, 0.0, 1.0],
        ]
    }

    /// K⁻¹ in closed form, row-major (requires validated, non-zero focal lengths).
    pub fn k_inv(&self) -> [[f64; 3]; 3] {
        [
            [1.0 / self.fx, 0.0, -self.cx / self.fx],
            [0.0, 1.0 / self.fy, -self.cy / self.fy],
            [0.0, 0.0, 1.0],
        ]
    }

    /// The same intrinsics for the image resized to `width × height`: focal lengths scaled,
    /// the principal point with the pixel-centre convention `u' = s (u + ½) − ½`; the
    /// distortion (on normalised coordinates) is unchanged.
    pub fn scaled_to(&self, width: u32, height: u32) -> Self {
        let sx = width as f64 / self.width as f64;
        let sy = height as f64 / self.height as f64;
        Self {
            width,
            height,
            fx: self.fx * sx,
            fy: self.fy * sy,
            cx: sx * (self.cx + 0.5) - 0.5,
            cy: sy * (self.cy + 0.5) - 0.5,
            distortion: self.distortion,
        }
    }

    /// Radius (normalised coordinates) beyond which the distortion polynomial is not evaluated:
    /// 1.5 × the largest image-corner radius. Farther points (which only occur for geometry
    /// far outside the image) keep the distortion of their direction at this radius, scaled
    /// radially, so the polynomial never folds far points back into the image.
    pub fn distortion_radius_limit(&self) -> f64 {
        let corners = [
            (-0.5, -0.5),
            (self.width as f64 - 0.5, -0.5),
            (-0.5, self.height as f64 - 0.5),
            (self.width as f64 - 0.5, self.height as f64 - 0.5),
        ];
        let r = corners
            .iter()
            .map(|&(u, v)| DVec2::new((u - self.cx) / self.fx, (v - self.cy) / self.fy).length())
            .fold(0.0, f64::max);
        1.5 * r
    }

    /// Normalised (undistorted) coordinates → pixel coordinates, applying distortion (radially
    /// extended beyond [`Intrinsics::distortion_radius_limit`]).
    pub fn normalised_to_pixel(&self, n: DVec2) -> DVec2 {
        let d = match &self.distortion {
            None => n,
            Some(dist) => {
                let lim = self.distortion_radius_limit();
                let r = n.length();
                if r > lim {
                    dist.distort(n * (lim / r)) * (r / lim)
                } else {
                    dist.distort(n)
                }
            }
        };
        DVec2::new(self.fx * d.x + self.cx, self.fy * d.y + self.cy)
    }

    /// Pixel coordinates → normalised undistorted coordinates: `K⁻¹` then
    /// [`Distortion::undistort`] (the inverse of [`Intrinsics::normalised_to_pixel`] inside the
    /// distortion radius limit).
    pub fn pixel_to_normalised(&self, px: DVec2) -> DVec2 {
        let d = DVec2::new((px.x - self.cx) / self.fx, (px.y - self.cy) / self.fy);
        match &self.distortion {
            None => d,
            Some(dist) => dist.undistort(d),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn strongly_distorted() -> Intrinsics {
        Intrinsics {
            distortion: Some(Distortion {
                k1: -0.32,
                k2: 0.12,
                p1: 0.0015,
                p2: -0.001,
                k3: -0.02,
            }),
            ..Intrinsics::pinhole(320, 240, 250.0, 255.0, 161.5, 118.25)
        }
    }

    #[test]
    fn pixel_mapping_round_trips_along_the_image_border() {
        let k = strongly_distorted();
        let (w, h) = (k.width as f64 - 1.0, k.height as f64 - 1.0);
        for i in 0..=32 {
            let t = i as f64 / 32.0;
            for px in [(t * w, 0.0), (t * w, h), (0.0, t * h), (w, t * h)] {
                let px = DVec2::new(px.0, px.1);
                let n = k.pixel_to_normalised(px);
                assert!(n.length() < k.distortion_radius_limit(), "{px:?}");
                let back = k.normalised_to_pixel(n);
                assert!((back - px).length() < 1e-9, "{px:?} → {n:?} → {back:?}");
            }
        }
    }

    #[test]
    fn k_and_its_inverse_compose_to_the_identity() {
        let k = strongly_distorted();
        let (a, b) = (k.k(), k.k_inv());
        let product = |i: usize, j: usize| (0..3).map(|m| a[i][m] * b[m][j]).sum::<f64>();
        for (i, j) in (0..3).flat_map(|i| (0..3).map(move |j| (i, j))) {
            let v = product(i, j);
            assert!(
                (v - f64::from(u8::from(i == j))).abs() < 1e-12,
                "[{i}][{j}] = {v}"
            );
        }
    }

    #[test]
    fn validation_names_the_bad_field() {
        let mut k = strongly_distorted();
        k.fy = 0.0;
        let e = k.validate("cam").unwrap_err().to_string();
        assert!(
            e.contains("cam") && e.contains("fy = 0") && e.contains("> 0"),
            "{e}"
        );
        let mut k = strongly_distorted();
        k.cy = f64::INFINITY;
        let e = k.validate("cam").unwrap_err().to_string();
        assert!(e.contains("`cy`"), "{e}");
        let mut k = strongly_distorted();
        if let Some(d) = &mut k.distortion {
            d.p2 = f64::NAN;
        }
        let e = k.validate("cam").unwrap_err().to_string();
        assert!(e.contains("`p2`"), "{e}");
        assert!(!Intrinsics::pinhole(8, 8, 1.0, 1.0, 3.5, 3.5).is_distorted());
        assert!(strongly_distorted().is_distorted());
    }
}
