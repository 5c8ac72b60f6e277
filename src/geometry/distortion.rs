//! OpenCV's radial–tangential lens distortion, shared by the endoscope camera (seed 000 §IV)
//! and the RGB camera of the RGB–thermal rig (seed 001 §3.3).
//!
//! Distortion of normalised coordinates `(x, y)`, `r² = x² + y²`:
//! `x_d = x·(1 + k1 r² + k2 r⁴ + k3 r⁶) + 2 p1 x y + p2 (r² + 2x²)`,
//! `y_d = y·(1 + k1 r² + k2 r⁴ + k3 r⁶) + p1 (r² + 2y²) + 2 p2 x y`.

use glam::DVec2;
use serde::{Deserialize, Serialize};

/// OpenCV's 5-parameter distortion model (k1, k2, p1, p2, k3) on normalised coordinates.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Distortion {
    /// Radial r² coefficient.
    pub k1: f64,
    /// Radial r⁴ coefficient.
    pub k2: f64,
    /// Tangential coefficient p1.
    pub p1: f64,
    /// Tangential coefficient p2.
    pub p2: f64,
    /// Radial r⁶ coefficient.
    #[serde(default)]
    pub k3: f64,
}

impl Distortion {
    /// Applies the model to a normalised point `(x, y) = (X/Z, Y/Z)`.
    pub fn distort(&self, p: DVec2) -> DVec2 {
        let (x, y) = (p.x, p.y);
        let r2 = x * x + y * y;
        let radial = 1.0 + r2 * (self.k1 + r2 * (self.k2 + r2 * self.k3));
        DVec2::new(
            x * radial + 2.0 * self.p1 * x * y + self.p2 * (r2 + 2.0 * x * x),
            y * radial + self.p1 * (r2 + 2.0 * y * y) + 2.0 * self.p2 * x * y,
        )
    }

    /// The model from OpenCV's coefficient vector `[k1, k2, p1, p2]` or `[k1, k2, p1, p2, k3]`
    /// (missing trailing coefficients are zero; extra ones are ignored, callers validate the
    /// length).
    pub fn from_opencv(coefficients: &[f64]) -> Self {
        let c = |i: usize| coefficients.get(i).copied().unwrap_or(0.0);
        Distortion {
            k1: c(0),
            k2: c(1),
            p1: c(2),
            p2: c(3),
            k3: c(4),
        }
    }

    /// Whether every coefficient is zero (the identity map).
    pub fn is_identity(&self) -> bool {
        *self == Distortion::default()
    }

    /// Inverts [`Distortion::distort`] by Newton iterations (numerical 2×2 Jacobian), starting
    /// from the distorted point; stops when the residual is below 1e-12.
    pub fn undistort(&self, d: DVec2) -> DVec2 {
        let mut p = d;
        for _ in 0..50 {
            let r = self.distort(p) - d;
            if r.length() < 1e-12 {
                break;
            }
            let h = 1e-7;
            let jx = (self.distort(p + DVec2::new(h, 0.0)) - self.distort(p - DVec2::new(h, 0.0)))
                / (2.0 * h);
            let jy = (self.distort(p + DVec2::new(0.0, h)) - self.distort(p - DVec2::new(0.0, h)))
                / (2.0 * h);
            let det = jx.x * jy.y - jy.x * jx.y;
            if det.abs() < 1e-15 || !det.is_finite() {
                break;
            }
            let step = DVec2::new(
                (jy.y * r.x - jy.x * r.y) / det,
                (-jx.y * r.x + jx.x * r.y) / det,
            );
            p -= step;
        }
        p
    }
}
