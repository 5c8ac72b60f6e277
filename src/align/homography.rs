//! 3×3 homographies on pixel coordinates (see [`crate::align::raster`] for the pixel convention),
//! their composition, inversion, JSON form and the decomposition of eq. (3.9).

use crate::error::{Error, Result};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// A projective map `λ·[x' y' 1]ᵀ = M·[x y 1]ᵀ`, row-major.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Homography {
    /// The matrix, row-major (`m[row][col]`).
    pub m: [[f64; 3]; 3],
}

/// The similarity-like decomposition of eq. (3.9), `H ≈ [αR t; 0 1]`, of a homography's affine part.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Decomposition {
    /// α: square root of the affine part's absolute determinant.
    pub scale: f64,
    /// Rotation angle of the closest rotation to the affine part, degrees (counter-clockwise in
    /// a y-up frame, i.e. clockwise on screen since image y points down).
    pub rotation_deg: f64,
    /// Translation x (the matrix's `m[0][2]`, after normalising `m[2][2] = 1`).
    pub tx: f64,
    /// Translation y.
    pub ty: f64,
    /// Norm of the projective row `(m[2][0], m[2][1])` (0 for affine maps).
    pub perspective: f64,
}

impl Default for Homography {
    fn default() -> Self {
        Self::identity()
    }
}

impl Homography {
    /// The identity.
    pub fn identity() -> Self {
        Homography {
            m: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
        }
    }

    /// A pure translation by `(tx, ty)`.
    pub fn translation(tx: f64, ty: f64) -> Self {
        Homography {
            m: [[1.0, 0.0, tx], [0.0, 1.0, ty], [0.0, 0.0, 1.0]],
        }
    }

    /// `p' = s·R(θ)·(p − c) + c + t`: a similarity about the centre `c`, angle in degrees.
    pub fn similarity_about(
        scale: f64,
        angle_deg: f64,
        cx: f64,
        cy: f64,
        tx: f64,
        ty: f64,
    ) -> Self {
        let (s, c) = angle_deg.to_radians().sin_cos();
        let (a, b) = (scale * c, scale * s);
        Homography {
            m: [
                [a, -b, cx + tx - a * cx + b * cy],
                [b, a, cy + ty - b * cx - a * cy],
                [0.0, 0.0, 1.0],
            ],
        }
    }

    /// The matrix product `self · other` (apply `other` first).
    pub fn compose(&self, other: &Homography) -> Homography {
        let mut m = [[0.0; 3]; 3];
        for (i, row) in m.iter_mut().enumerate() {
            for (j, v) in row.iter_mut().enumerate() {
                *v = (0..3).map(|k| self.m[i][k] * other.m[k][j]).sum();
            }
        }
        Homography { m }
    }

    /// Determinant.
    pub fn det(&self) -> f64 {
        let m = &self.m;
        m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
            - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
            + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0])
    }

    /// Whether every entry is finite.
    pub fn is_finite(&self) -> bool {
        self.m.iter().flatten().all(|v| v.is_finite())
    }

    /// The inverse, scaled so that `m[2][2] = 1` where possible; errors when singular.
    pub fn inverse(&self) -> Result<Homography> {
        let m = &self.m;
        let det = self.det();
        let scale = m.iter().flatten().fold(0.0f64, |a, v| a.max(v.abs()));
        if !det.is_finite() || scale == 0.0 || det.abs() <= 1e-12 * scale.powi(3) {
            return Err(Error::Invalid(format!(
                "homography {:?} is singular (det {det:e}) and has no inverse",
                self.m
            )));
        }
        let inv = [
            [
                m[1][1] * m[2][2] - m[1][2] * m[2][1],
                m[0][2] * m[2][1] - m[0][1] * m[2][2],
                m[0][1] * m[1][2] - m[0][2] * m[1][1],
            ],
            [
                m[1][2] * m[2][0] - m[1][0] * m[2][2],
                m[0][0] * m[2][2] - m[0][2] * m[2][0],
                m[0][2] * m[1][0] - m[0][0] * m[1][2],
            ],
            [
                m[1][0] * m[2][1] - m[1][1] * m[2][0],
                m[0][1] * m[2][0] - m[0][0] * m[2][1],
                m[0][0] * m[1][1] - m[0][1] * m[1][0],
            ],
        ];
        let mut h = Homography { m: inv };
        for v in h.m.iter_mut().flatten() {
            *v /= det;
        }
        Ok(h.normalized())
    }

    /// Scaled so that `m[2][2] = 1` (unchanged when `m[2][2]` is ~0).
    pub fn normalized(&self) -> Homography {
        let w = self.m[2][2];
        if w.abs() < 1e-15 {
            return *self;
        }
        let mut h = *self;
        for v in h.m.iter_mut().flatten() {
            *v /= w;
        }
        h
    }

    /// Maps `(x, y)`; `None` when the point maps to infinity (`w ≈ 0`) or behind (`w < 0`
    /// is allowed: only the division matters here).
    #[inline]
    pub fn apply(&self, x: f64, y: f64) -> Option<(f64, f64)> {
        let m = &self.m;
        let w = m[2][0] * x + m[2][1] * y + m[2][2];
        if w.abs() < 1e-12 {
            return None;
        }
        Some((
            (m[0][0] * x + m[0][1] * y + m[0][2]) / w,
            (m[1][0] * x + m[1][1] * y + m[1][2]) / w,
        ))
    }

    /// Decomposition of the affine part per eq. (3.9).
    pub fn decompose(&self) -> Decomposition {
        let h = self.normalized();
        let m = &h.m;
        let (a, b, c, d) = (m[0][0], m[0][1], m[1][0], m[1][1]);
        Decomposition {
            scale: (a * d - b * c).abs().sqrt(),
            rotation_deg: (c - b).atan2(a + d).to_degrees(),
            tx: m[0][2],
            ty: m[1][2],
            perspective: m[2][0].hypot(m[2][1]),
        }
    }

    /// Mean distance between where `self` and `other` map the four image corners
    /// `(0,0), (w-1,0), (w-1,h-1), (0,h-1)`: the "mean corner error" used by the tests.
    pub fn mean_corner_error(&self, other: &Homography, width: usize, height: usize) -> f64 {
        let (w, h) = ((width.max(1) - 1) as f64, (height.max(1) - 1) as f64);
        let corners = [(0.0, 0.0), (w, 0.0), (w, h), (0.0, h)];
        corners
            .iter()
            .map(|&(x, y)| match (self.apply(x, y), other.apply(x, y)) {
                (Some(p), Some(q)) => (p.0 - q.0).hypot(p.1 - q.1),
                _ => f64::INFINITY,
            })
            .sum::<f64>()
            / 4.0
    }

    /// The mean corner error in the *target* frame: how far `self` puts the source points that
    /// `truth` maps to the corners of the `width × height` target image (for RGB→thermal maps:
    /// the error at thermal resolution). `None` if `truth` is singular.
    pub fn target_corner_error(
        &self,
        truth: &Homography,
        width: usize,
        height: usize,
    ) -> Option<f64> {
        Some(self.compose(&truth.inverse().ok()?).mean_corner_error(
            &Homography::identity(),
            width,
            height,
        ))
    }

    /// Reads a homography from JSON: either a bare `[[..],[..],[..]]` array or an object with a
    /// `"homography"` (or `"residual"`, or `"m"`) field holding one.
    pub fn load_json(path: &Path) -> Result<Homography> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        let v: serde_json::Value =
            serde_json::from_str(&text).map_err(|e| Error::format(path, e.to_string()))?;
        let arr = if v.is_array() {
            &v
        } else if let Some(a) = v
            .get("homography")
            .or_else(|| v.get("residual"))
            .or_else(|| v.get("m"))
        {
            a
        } else {
            return Err(Error::format(
                path,
                "expected a 3x3 array or an object with a \"homography\" field",
            ));
        };
        let m: [[f64; 3]; 3] = serde_json::from_value(arr.clone())
            .map_err(|e| Error::format(path, format!("homography must be 3x3 numbers: {e}")))?;
        let h = Homography { m };
        if !h.is_finite() {
            return Err(Error::format(path, "homography holds a non-finite value"));
        }
        Ok(h)
    }

    /// Writes `{"homography": [[..],[..],[..]]}` atomically.
    pub fn save_json(&self, path: &Path) -> Result<()> {
        let text = serde_json::to_string_pretty(&serde_json::json!({ "homography": self.m }))
            .map_err(|e| Error::format(path, e.to_string()))?;
        crate::io::write_atomic(path, text.as_bytes())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn target_corner_error_is_measured_in_the_target_frame() {
        // A truth that halves the image: an estimate off by 2 px in the source is off by 1 px
        // in the target.
        let truth = Homography::similarity_about(0.5, 0.0, 0.0, 0.0, 0.0, 0.0);
        let est = truth.compose(&Homography::translation(2.0, 0.0));
        let e = est.target_corner_error(&truth, 40, 30).unwrap();
        assert!((e - 1.0).abs() < 1e-9, "{e}");
        assert!(truth.target_corner_error(&truth, 40, 30).unwrap() < 1e-12);
    }

    #[test]
    fn inverse_compose_and_decomposition() {
        let h = Homography::similarity_about(1.05, 3.0, 50.0, 40.0, 2.5, -1.5);
        let d = h.decompose();
        assert!((d.scale - 1.05).abs() < 1e-12);
        assert!((d.rotation_deg - 3.0).abs() < 1e-10);
        let id = h.compose(&h.inverse().unwrap());
        assert!(id.mean_corner_error(&Homography::identity(), 100, 80) < 1e-9);
        let (x, y) = h.apply(50.0, 40.0).unwrap();
        assert!((x - 52.5).abs() < 1e-12 && (y - 38.5).abs() < 1e-12);
    }

    #[test]
    fn singular_matrix_is_an_error() {
        let h = Homography {
            m: [[1.0, 2.0, 3.0], [2.0, 4.0, 6.0], [0.0, 0.0, 1.0]],
        };
        let e = h.inverse().unwrap_err().to_string();
        assert!(e.contains("singular"), "{e}");
    }
}
