//! The endoscope camera of seed 000 §IV: the shared [`Intrinsics`] (image size, pinhole,
//! optional OpenCV distortion) plus the endoscope's circular field of view that defines the
//! black-border mask M_c (eq. (4)), the near plane and the hand–eye calibration.
//!
//! Pixel convention (OpenCV): the centre of pixel `(x, y)` is at continuous coordinate `(x, y)`.

use super::intrinsics::Intrinsics;
use super::pose::{MatrixJson, RigidTransform};
use crate::error::{Error, Result};
use glam::{DVec2, DVec3};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// The endoscope's circular field of view in pixels: pixels whose centre lies within `radius`
/// of `(cx, cy)` form M_c; everything else is the black border.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct FieldOfView {
    /// Circle centre x (pixels).
    pub cx: f64,
    /// Circle centre y (pixels).
    pub cy: f64,
    /// Circle radius (pixels).
    pub radius: f64,
}

/// A calibrated endoscope camera: its [`Intrinsics`] (image size, K, optional distortion; the
/// JSON keeps them at the top level, and `camera.fx` reads them through `Deref`), the field of
/// view, the near clipping plane, and optionally the hand–eye calibration ᶜT_E.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Camera {
    /// Image size, pinhole intrinsics and distortion.
    #[serde(flatten)]
    pub intrinsics: Intrinsics,
    /// Circular field of view (M_c); `None` = the whole image.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fov: Option<FieldOfView>,
    /// Near clipping plane distance in mm (points with Z < near are clipped away).
    #[serde(default = "default_near")]
    pub near_mm: f64,
    /// ᶜT_E: the endoscope tracker in the camera frame (from PnP); needed for navigation poses.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub camera_from_endoscope: Option<MatrixJson>,
}

fn default_near() -> f64 {
    1.0
}

impl std::ops::Deref for Camera {
    type Target = Intrinsics;

    fn deref(&self) -> &Intrinsics {
        &self.intrinsics
    }
}

impl std::ops::DerefMut for Camera {
    fn deref_mut(&mut self) -> &mut Intrinsics {
        &mut self.intrinsics
    }
}

impl Camera {
    /// An ideal pinhole camera without distortion or field of view.
    pub fn pinhole(width: u32, height: u32, fx: f64, fy: f64, cx: f64, cy: f64) -> Self {
        Self {
            intrinsics: Intrinsics::pinhole(width, height, fx, fy, cx, cy),
            fov: None,
            near_mm: default_near(),
            camera_from_endoscope: None,
        }
    }

    /// Checks every field (the intrinsics as [`Intrinsics::validate`], near plane > 0, a
    /// finite field of view, rigid ᶜT_E).
    pub fn validate(&self, what: &str) -> Result<()> {
        let bad = |m: String| Err(Error::Invalid(format!("{what}: {m}")));
        self.intrinsics.validate(what)?;
        if !(self.near_mm.is_finite() && self.near_mm > 0.0) {
            return bad(format!(
                "`near_mm` must be finite and > 0, got {}",
                self.near_mm
            ));
        }
        if let Some(f) = &self.fov {
            if !(f.cx.is_finite() && f.cy.is_finite() && f.radius.is_finite() && f.radius > 0.0) {
                return bad(format!("`fov` must be finite with radius > 0, got {f:?}"));
            }
        }
        if let Some(m) = &self.camera_from_endoscope {
            m.to_transform(&format!("{what}: `camera_from_endoscope`"))?;
        }
        Ok(())
    }

    /// Loads and validates a camera JSON file (format in `docs/tracking.md`).
    pub fn load(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        let cam: Camera =
            serde_json::from_str(&text).map_err(|e| Error::format(path, e.to_string()))?;
        cam.validate(&path.display().to_string())?;
        Ok(cam)
    }

    /// Writes the camera as pretty JSON, atomically.
    pub fn save(&self, path: &Path) -> Result<()> {
        let text =
            serde_json::to_string_pretty(self).map_err(|e| Error::format(path, e.to_string()))?;
        crate::io::write_atomic(path, text.as_bytes())
    }

    /// ᶜT_E, validated, if present.
    pub fn camera_from_endoscope(&self) -> Result<Option<RigidTransform>> {
        self.camera_from_endoscope
            .map(|m| m.to_transform("camera `camera_from_endoscope`"))
            .transpose()
    }

    /// The same camera for an image resized to `width × height` (intrinsics as
    /// [`Intrinsics::scaled_to`], the field of view with the same pixel-centre convention
    /// `u' = s (u + ½) − ½`).
    pub fn scaled_to(&self, width: u32, height: u32) -> Self {
        let sx = width as f64 / self.width as f64;
        let sy = height as f64 / self.height as f64;
        Self {
            intrinsics: self.intrinsics.scaled_to(width, height),
            fov: self.fov.map(|f| FieldOfView {
                cx: sx * (f.cx + 0.5) - 0.5,
                cy: sy * (f.cy + 0.5) - 0.5,
                radius: f.radius * 0.5 * (sx + sy),
            }),
            ..self.clone()
        }
    }

    /// Projects a camera-frame point (mm) to pixels; `None` when it lies in front of the near
    /// plane (Z < `near_mm`).
    pub fn project(&self, p: DVec3) -> Option<DVec2> {
        if p.z.is_nan() || p.z < self.near_mm {
            return None;
        }
        Some(self.normalised_to_pixel(DVec2::new(p.x / p.z, p.y / p.z)))
    }

    /// Row spans `[start, end)` of the field-of-view mask M_c (pixel centre within the circle);
    /// the whole row when no field of view is set.
    pub fn fov_spans(&self) -> Vec<(i32, i32)> {
        let w = self.width as i32;
        (0..self.height as i32)
            .map(|y| match &self.fov {
                None => (0, w),
                Some(f) => {
                    let dy = y as f64 - f.cy;
                    let r2 = f.radius * f.radius;
                    if dy * dy > r2 {
                        return (0, 0);
                    }
                    let half = (r2 - dy * dy).sqrt();
                    // Pixel centre inside iff (x − cx)² + dy² ≤ r²; widen/narrow by one after
                    // the sqrt so the span matches the per-pixel test exactly.
                    let inside = |x: i32| {
                        let dx = x as f64 - f.cx;
                        dx * dx + dy * dy <= r2
                    };
                    let mut s = (f.cx - half).ceil() as i32;
                    while s > i32::MIN / 2 && inside(s - 1) {
                        s -= 1;
                    }
                    while !inside(s) && (s as f64) <= f.cx {
                        s += 1;
                    }
                    let mut e = (f.cx + half).floor() as i32 + 1;
                    while inside(e) {
                        e += 1;
                    }
                    while e > s && !inside(e - 1) {
                        e -= 1;
                    }
                    let (s, e) = (s.clamp(0, w), e.clamp(0, w));
                    if e > s {
                        (s, e)
                    } else {
                        (0, 0)
                    }
                }
            })
            .collect()
    }

    /// Whether pixel `(x, y)` belongs to M_c (the literal per-pixel test).
    pub fn in_fov(&self, x: i32, y: i32) -> bool {
        match &self.fov {
            None => true,
            Some(f) => {
                let (dx, dy) = (x as f64 - f.cx, y as f64 - f.cy);
                dx * dx + dy * dy <= f.radius * f.radius
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::Distortion;

    fn cam() -> Camera {
        let mut c = Camera::pinhole(320, 240, 300.0, 310.0, 161.5, 118.25);
        c.distortion = Some(Distortion {
            k1: -0.25,
            k2: 0.08,
            p1: 0.001,
            p2: -0.0015,
            k3: -0.01,
        });
        c.fov = Some(FieldOfView {
            cx: 160.0,
            cy: 120.0,
            radius: 115.3,
        });
        c
    }

    #[test]
    fn optical_axis_hits_principal_point() {
        let c = cam();
        let p = c.project(DVec3::new(0.0, 0.0, 50.0)).unwrap();
        assert!((p - DVec2::new(161.5, 118.25)).length() < 1e-12);
        assert!(c.project(DVec3::new(0.0, 0.0, 0.5)).is_none());
    }

    #[test]
    fn hand_checked_pinhole_point() {
        let c = Camera::pinhole(320, 240, 300.0, 300.0, 160.0, 120.0);
        // X/Z = 0.1, Y/Z = -0.05 → (160 + 30, 120 − 15).
        let p = c.project(DVec3::new(5.0, -2.5, 50.0)).unwrap();
        assert!((p - DVec2::new(190.0, 105.0)).length() < 1e-12);
    }

    #[test]
    fn distortion_round_trip() {
        let c = cam();
        for i in 0..50 {
            let u = (i * 37 % 320) as f64;
            let v = (i * 53 % 240) as f64;
            let n = c.pixel_to_normalised(DVec2::new(u, v));
            let back = c.normalised_to_pixel(n);
            assert!(
                (back - DVec2::new(u, v)).length() < 1e-6,
                "({u},{v}) → {back:?}"
            );
        }
    }

    #[test]
    fn fov_spans_match_per_pixel_test() {
        for c in [cam(), cam().scaled_to(161, 119)] {
            let spans = c.fov_spans();
            for y in 0..c.height as i32 {
                for x in 0..c.width as i32 {
                    let (s, e) = spans[y as usize];
                    assert_eq!(x >= s && x < e, c.in_fov(x, y), "pixel ({x},{y})");
                }
            }
        }
    }

    #[test]
    fn scaling_keeps_rays() {
        let c = cam();
        let h = c.scaled_to(160, 120);
        let p = DVec3::new(3.0, -2.0, 40.0);
        let a = c.project(p).unwrap();
        let b = h.project(p).unwrap();
        assert!(((a + DVec2::splat(0.5)) * 0.5 - DVec2::splat(0.5) - b).length() < 1e-9);
    }

    #[test]
    fn validation_names_field() {
        let mut c = cam();
        c.fx = f64::NAN;
        let e = c.validate("cam.json").unwrap_err().to_string();
        assert!(e.contains("cam.json") && e.contains("fx"), "{e}");
    }
}
