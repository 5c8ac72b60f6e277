//! Camera calibration and the pre-alignment homography of seed 001 §3.2–3.3.
//!
//! Conventions (see `docs/calibration.md`): camera frame x right, y down, z forward (OpenCV).
//! Yaw rotates about the camera y axis, pitch about x, roll about z (right-handed, angles in
//! degrees); `R = R_yaw·R_pitch·R_roll` (eq. (3.2)) rotates device-frame directions into the
//! camera frame, so a pixel `p` of camera C sees the device direction `R_C⁻¹·K_C⁻¹·p`.

use crate::align::homography::Homography;
use crate::error::{Error, Result};
use crate::geometry::{Distortion, Intrinsics};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// One camera of the calibration file: image size, pinhole intrinsics (eq. (3.1)), orientation
/// and optional distortion as OpenCV's coefficient vector. [`CameraParams::intrinsics`] reads
/// the intrinsics as the shared [`Intrinsics`] (validation, K, pixel mapping, undistortion).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CameraParams {
    /// Image width in pixels.
    pub width: u32,
    /// Image height in pixels.
    pub height: u32,
    /// Focal length in x, pixels.
    pub fx: f64,
    /// Focal length in y, pixels.
    pub fy: f64,
    /// Principal point x, pixels (pixel centres at integers).
    pub cx: f64,
    /// Principal point y, pixels.
    pub cy: f64,
    /// Yaw about the camera y axis, degrees.
    pub yaw_deg: f64,
    /// Pitch about the camera x axis, degrees.
    pub pitch_deg: f64,
    /// Roll about the optical (z) axis, degrees.
    pub roll_deg: f64,
    /// OpenCV radial–tangential distortion `[k1, k2, p1, p2]` or `[k1, k2, p1, p2, k3]`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub dist: Option<Vec<f64>>,
}

/// The calibration file: one thermal and one RGB camera.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Calibration {
    /// The thermal camera (the target frame of the alignment).
    pub thermal: CameraParams,
    /// The RGB camera.
    pub rgb: CameraParams,
}

/// A 3×3 matrix, row-major.
pub type Mat3 = [[f64; 3]; 3];

fn mat_mul(a: &Mat3, b: &Mat3) -> Mat3 {
    let mut m = [[0.0; 3]; 3];
    for (i, row) in m.iter_mut().enumerate() {
        for (j, v) in row.iter_mut().enumerate() {
            *v = (0..3).map(|k| a[i][k] * b[k][j]).sum();
        }
    }
    m
}

fn transpose(a: &Mat3) -> Mat3 {
    let mut m = [[0.0; 3]; 3];
    for (i, row) in m.iter_mut().enumerate() {
        for (j, v) in row.iter_mut().enumerate() {
            *v = a[j][i];
        }
    }
    m
}

/// Rotation about the x axis (pitch), degrees.
pub fn rot_x(deg: f64) -> Mat3 {
    let (s, c) = deg.to_radians().sin_cos();
    [[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]]
}

/// Rotation about the y axis (yaw), degrees.
pub fn rot_y(deg: f64) -> Mat3 {
    let (s, c) = deg.to_radians().sin_cos();
    [[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]]
}

/// Rotation about the z axis (roll), degrees.
pub fn rot_z(deg: f64) -> Mat3 {
    let (s, c) = deg.to_radians().sin_cos();
    [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
}

impl CameraParams {
    /// This camera's image size, K and distortion as the intrinsics both seeds share.
    pub fn intrinsics(&self) -> Intrinsics {
        Intrinsics {
            width: self.width,
            height: self.height,
            fx: self.fx,
            fy: self.fy,
            cx: self.cx,
            cy: self.cy,
            distortion: self.dist.as_deref().map(Distortion::from_opencv),
        }
    }

    /// Checks every field; `what` names the camera in messages ("rgb", "thermal"). The
    /// intrinsics are checked as [`Intrinsics::validate`] checks the tracking camera's.
    pub fn validate(&self, what: &str) -> Result<()> {
        let angles = [
            ("yaw_deg", self.yaw_deg),
            ("pitch_deg", self.pitch_deg),
            ("roll_deg", self.roll_deg),
        ];
        for (name, v) in angles {
            if !v.is_finite() {
                return Err(Error::Invalid(format!(
                    "calibration {what}.{name} is not finite ({v})"
                )));
            }
        }
        if let Some(d) = &self.dist {
            if d.len() != 4 && d.len() != 5 {
                return Err(Error::Invalid(format!(
                    "calibration {what}.dist must hold 4 or 5 coefficients [k1,k2,p1,p2(,k3)], got {}",
                    d.len()
                )));
            }
        }
        self.intrinsics().validate(&format!("calibration {what}"))
    }

    /// `R = R_yaw·R_pitch·R_roll` of eq. (3.2).
    pub fn rotation(&self) -> Mat3 {
        mat_mul(
            &mat_mul(&rot_y(self.yaw_deg), &rot_x(self.pitch_deg)),
            &rot_z(self.roll_deg),
        )
    }

    /// The lens distortion (the identity when `dist` is absent).
    pub fn distortion(&self) -> Distortion {
        self.intrinsics().distortion.unwrap_or_default()
    }
}

impl Calibration {
    /// Parses and validates a calibration JSON file.
    pub fn load(path: &Path) -> Result<Calibration> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        Self::from_json(&text, path)
    }

    /// Parses and validates calibration JSON text; `path` is only used in messages.
    pub fn from_json(text: &str, path: &Path) -> Result<Calibration> {
        // NaN is not JSON; accept the common non-standard spellings so they are reported as
        // "not finite" rather than as an opaque syntax error.
        let cleaned = text
            .replace("-NaN", "null")
            .replace("NaN", "null")
            .replace("-Infinity", "null")
            .replace("Infinity", "null");
        let cal: Calibration = serde_json::from_str(&cleaned).map_err(|e| {
            let msg = e.to_string();
            if msg.contains("null") {
                Error::format(
                    path,
                    format!("calibration holds a non-finite (NaN/Inf/null) number: {msg}"),
                )
            } else {
                Error::format(path, format!("calibration JSON: {msg}"))
            }
        })?;
        cal.validate().map_err(|e| match e {
            Error::Invalid(m) => Error::Format {
                path: PathBuf::from(path),
                msg: m,
            },
            other => other,
        })?;
        Ok(cal)
    }

    /// Validates both cameras.
    pub fn validate(&self) -> Result<()> {
        self.thermal.validate("thermal")?;
        self.rgb.validate("rgb")
    }

    /// `H_R→T = K_T·R_T·R_R⁻¹·K_R⁻¹`, eq. (3.3): RGB pixels (of the undistorted RGB image,
    /// whose camera matrix is `rgb`'s K) to thermal pixels.
    pub fn homography_rgb_to_thermal(&self) -> Result<Homography> {
        self.validate()?;
        let (t, r) = (&self.thermal, &self.rgb);
        let m = mat_mul(
            &mat_mul(
                &mat_mul(&t.intrinsics().k(), &t.rotation()),
                &transpose(&r.rotation()),
            ),
            &r.intrinsics().k_inv(),
        );
        let h = Homography { m }.normalized();
        if !h.is_finite() {
            return Err(Error::Invalid(
                "calibration gives a non-finite RGB→thermal homography".into(),
            ));
        }
        Ok(h)
    }

    /// `H_T→R = K_R·R_R·R_T⁻¹·K_T⁻¹`, eq. (3.4), the inverse of eq. (3.3).
    pub fn homography_thermal_to_rgb(&self) -> Result<Homography> {
        self.validate()?;
        let (t, r) = (&self.thermal, &self.rgb);
        let m = mat_mul(
            &mat_mul(
                &mat_mul(&r.intrinsics().k(), &r.rotation()),
                &transpose(&t.rotation()),
            ),
            &t.intrinsics().k_inv(),
        );
        Ok(Homography { m }.normalized())
    }

    /// Writes the calibration as pretty JSON, atomically.
    pub fn save(&self, path: &Path) -> Result<()> {
        let text =
            serde_json::to_string_pretty(self).map_err(|e| Error::format(path, e.to_string()))?;
        crate::io::write_atomic(path, text.as_bytes())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cam(w: u32, h: u32, f: f64, yaw: f64, pitch: f64, roll: f64) -> CameraParams {
        CameraParams {
            width: w,
            height: h,
            fx: f,
            fy: f * 1.01,
            cx: w as f64 / 2.0 - 0.5,
            cy: h as f64 / 2.0 - 0.5,
            yaw_deg: yaw,
            pitch_deg: pitch,
            roll_deg: roll,
            dist: None,
        }
    }

    #[test]
    fn rotations_compose_as_documented() {
        let c = cam(640, 512, 800.0, 10.0, 5.0, 2.0);
        let r = c.rotation();
        // R·Rᵀ = I
        let i = mat_mul(&r, &transpose(&r));
        for (a, row) in i.iter().enumerate() {
            for (b, v) in row.iter().enumerate() {
                assert!((v - if a == b { 1.0 } else { 0.0 }).abs() < 1e-12);
            }
        }
        // pure yaw moves the image horizontally: the thermal principal point maps from an RGB
        // point to its left when the thermal camera is yawed right of the RGB one.
        let cal = Calibration {
            thermal: cam(640, 512, 800.0, 1.0, 0.0, 0.0),
            rgb: cam(640, 512, 800.0, 0.0, 0.0, 0.0),
        };
        let h = cal.homography_rgb_to_thermal().unwrap();
        let (x, y) = h.apply(319.5, 255.5).unwrap();
        assert!(
            (x - 319.5).abs() > 10.0 && (y - 255.5).abs() < 1.0,
            "{x} {y}"
        );
    }

    #[test]
    fn forward_and_inverse_agree() {
        let cal = Calibration {
            thermal: cam(640, 512, 700.0, 0.7, -0.4, 0.3),
            rgb: cam(1280, 720, 1100.0, -0.2, 0.5, -0.8),
        };
        let h = cal.homography_rgb_to_thermal().unwrap();
        let hi = cal.homography_thermal_to_rgb().unwrap();
        let id = h.compose(&hi);
        assert!(id.mean_corner_error(&Homography::identity(), 640, 512) < 1e-8);
    }

    #[test]
    fn nan_negative_focal_and_absurd_sizes_are_errors() {
        let good = Calibration {
            thermal: cam(640, 512, 700.0, 0.0, 0.0, 0.0),
            rgb: cam(640, 512, 700.0, 0.0, 0.0, 0.0),
        };
        let mut text = serde_json::to_string(&good).unwrap();
        text = text.replacen("\"fx\":700.0", "\"fx\":NaN", 1);
        let e = Calibration::from_json(&text, Path::new("c.json"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("c.json") && e.contains("non-finite"), "{e}");
        let mut bad = good.clone();
        bad.rgb.fy = 0.0;
        let e = bad.homography_rgb_to_thermal().unwrap_err().to_string();
        assert!(e.contains("rgb") && e.contains("fy = 0"), "{e}");
        let mut bad = good.clone();
        bad.thermal.fx = -700.0;
        let e = bad.validate().unwrap_err().to_string();
        assert!(e.contains("thermal") && e.contains("> 0"), "{e}");
        let mut bad = good.clone();
        bad.rgb.width = 1_000_000;
        bad.rgb.height = 1_000_000;
        let e = bad.validate().unwrap_err().to_string();
        assert!(e.contains("rgb") && e.contains("1000000×1000000"), "{e}");
        let mut bad = good;
        bad.thermal.dist = Some(vec![0.1, 0.0]);
        assert!(bad.validate().unwrap_err().to_string().contains("dist"));
    }
}
