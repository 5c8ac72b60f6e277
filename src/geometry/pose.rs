//! Rigid transforms (rotation + translation, `f64`) with validation, and the two ways a frame's
//! instrument pose arrives: the navigation chain ᶜP = ᶜT_E (ᴸT_E)⁻¹ ᴸT_R ᴿT_I ᴵP (seed 000 §IV)
//! or a pose already in the camera frame (robot kinematics).

use crate::error::{Error, Result};
use glam::{DMat3, DMat4, DQuat, DVec3};
use serde::{Deserialize, Serialize};

/// Largest accepted deviation of RᵀR from the identity (and of det R from 1).
pub const RIGIDITY_TOLERANCE: f64 = 1e-4;

/// A rigid transform `p ↦ R p + t` (`R` a proper rotation). Named `A_T_B` in the seed: it maps
/// coordinates in frame B to frame A.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RigidTransform {
    /// Rotation matrix.
    pub rotation: DMat3,
    /// Translation (mm).
    pub translation: DVec3,
}

impl Default for RigidTransform {
    fn default() -> Self {
        Self::IDENTITY
    }
}

impl RigidTransform {
    /// The identity transform.
    pub const IDENTITY: Self = Self {
        rotation: DMat3::IDENTITY,
        translation: DVec3::ZERO,
    };

    /// Builds a transform from a rotation and translation, checking finiteness and rigidity;
    /// `what` names the transform in error messages.
    pub fn new(rotation: DMat3, translation: DVec3, what: &str) -> Result<Self> {
        let t = Self {
            rotation,
            translation,
        };
        t.validate(what)?;
        Ok(t)
    }

    /// A pure translation.
    pub fn from_translation(t: DVec3) -> Self {
        Self {
            rotation: DMat3::IDENTITY,
            translation: t,
        }
    }

    /// From a (not necessarily normalised) quaternion and a translation. The quaternion must be
    /// finite and of norm within 1e-3 of 1; it is then normalised.
    pub fn from_quat(q: DQuat, t: DVec3, what: &str) -> Result<Self> {
        let n = q.length();
        if !n.is_finite() || !t.is_finite() {
            return Err(Error::Invalid(format!(
                "{what}: non-finite quaternion {q:?} or translation {t:?}"
            )));
        }
        if (n - 1.0).abs() > 1e-3 {
            return Err(Error::Invalid(format!(
                "{what}: quaternion norm {n:.6} is not 1 (not a rotation)"
            )));
        }
        Self::new(DMat3::from_quat(q / n), t, what)
    }

    /// From a row-major 4×4 homogeneous matrix `[[r00,r01,r02,tx],…,[0,0,0,1]]`.
    pub fn from_rows(m: &[[f64; 4]; 4], what: &str) -> Result<Self> {
        if m.iter().flatten().any(|v| !v.is_finite()) {
            return Err(Error::Invalid(format!(
                "{what}: matrix has a non-finite entry: {m:?}"
            )));
        }
        let last = m[3];
        if last[0].abs() > 1e-9
            || last[1].abs() > 1e-9
            || last[2].abs() > 1e-9
            || (last[3] - 1.0).abs() > 1e-9
        {
            return Err(Error::Invalid(format!(
                "{what}: last row must be [0, 0, 0, 1], got {last:?}"
            )));
        }
        let rotation = DMat3::from_cols(
            DVec3::new(m[0][0], m[1][0], m[2][0]),
            DVec3::new(m[0][1], m[1][1], m[2][1]),
            DVec3::new(m[0][2], m[1][2], m[2][2]),
        );
        Self::new(rotation, DVec3::new(m[0][3], m[1][3], m[2][3]), what)
    }

    /// The row-major 4×4 homogeneous matrix.
    pub fn to_rows(&self) -> [[f64; 4]; 4] {
        let r = self.rotation;
        let t = self.translation;
        [
            [r.x_axis.x, r.y_axis.x, r.z_axis.x, t.x],
            [r.x_axis.y, r.y_axis.y, r.z_axis.y, t.y],
            [r.x_axis.z, r.y_axis.z, r.z_axis.z, t.z],
            [0.0, 0.0, 0.0, 1.0],
        ]
    }

    /// As a glam 4×4 matrix.
    pub fn to_mat4(&self) -> DMat4 {
        DMat4::from_mat3_translation(self.rotation, self.translation)
    }

    /// Checks finiteness, RᵀR ≈ I and det R ≈ +1 (within [`RIGIDITY_TOLERANCE`]).
    pub fn validate(&self, what: &str) -> Result<()> {
        let r = self.rotation;
        if !r.is_finite() || !self.translation.is_finite() {
            return Err(Error::Invalid(format!(
                "{what}: non-finite rotation or translation ({:?}, {:?})",
                r, self.translation
            )));
        }
        let rtr = r.transpose() * r;
        let mut dev: f64 = 0.0;
        for c in 0..3 {
            for row in 0..3 {
                let want = if c == row { 1.0 } else { 0.0 };
                dev = dev.max((rtr.col(c)[row] - want).abs());
            }
        }
        let det = r.determinant();
        if dev > RIGIDITY_TOLERANCE || (det - 1.0).abs() > RIGIDITY_TOLERANCE {
            return Err(Error::Invalid(format!(
                "{what}: not a rigid transform (max |RᵀR − I| = {dev:.3e}, det R = {det:.6})"
            )));
        }
        Ok(())
    }

    /// The inverse transform.
    pub fn inverse(&self) -> Self {
        let rt = self.rotation.transpose();
        Self {
            rotation: rt,
            translation: -(rt * self.translation),
        }
    }

    /// Composition `self ∘ other` (apply `other` first).
    pub fn then_after(&self, other: &Self) -> Self {
        Self {
            rotation: self.rotation * other.rotation,
            translation: self.rotation * other.translation + self.translation,
        }
    }

    /// Maps a point.
    pub fn apply(&self, p: DVec3) -> DVec3 {
        self.rotation * p + self.translation
    }

    /// The rotation as a unit quaternion.
    pub fn quat(&self) -> DQuat {
        DQuat::from_mat3(&self.rotation).normalize()
    }
}

impl std::ops::Mul for RigidTransform {
    type Output = RigidTransform;
    fn mul(self, rhs: RigidTransform) -> RigidTransform {
        self.then_after(&rhs)
    }
}

/// Serialises a [`RigidTransform`] as a row-major 4×4 matrix (`[[…],[…],[…],[0,0,0,1]]`).
#[derive(Clone, Copy, Debug, Serialize, Deserialize, PartialEq)]
#[serde(transparent)]
pub struct MatrixJson(pub [[f64; 4]; 4]);

impl MatrixJson {
    /// Validates and converts; `what` names the field in errors.
    pub fn to_transform(&self, what: &str) -> Result<RigidTransform> {
        RigidTransform::from_rows(&self.0, what)
    }
}

impl From<RigidTransform> for MatrixJson {
    fn from(t: RigidTransform) -> Self {
        MatrixJson(t.to_rows())
    }
}

/// One frame's kinematic pose of the instrument.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum PoseInput {
    /// Tracked by the navigation system: ᴸT_E (endoscope tracker in the localizer frame) and
    /// ᴸT_R (instrument tracker in the localizer frame). Combined with ᶜT_E (camera calibration)
    /// and ᴿT_I (instrument calibration) it gives ᶜT_I.
    Navigation {
        /// ᴸT_E.
        localizer_from_endoscope: RigidTransform,
        /// ᴸT_R.
        localizer_from_tracker: RigidTransform,
    },
    /// ᶜT_I given directly (e.g. from robot kinematics).
    Camera(RigidTransform),
}

impl PoseInput {
    /// ᶜT_I = ᶜT_E (ᴸT_E)⁻¹ ᴸT_R ᴿT_I for navigation poses, or the camera pose itself.
    /// `camera_from_endoscope` (ᶜT_E) is required for navigation poses.
    pub fn camera_from_instrument(
        &self,
        camera_from_endoscope: Option<&RigidTransform>,
        tracker_from_instrument: &RigidTransform,
    ) -> Result<RigidTransform> {
        match self {
            PoseInput::Camera(t) => Ok(*t),
            PoseInput::Navigation {
                localizer_from_endoscope,
                localizer_from_tracker,
            } => {
                let c_t_e = camera_from_endoscope.ok_or_else(|| {
                    Error::Invalid(
                        "navigation poses need the camera's `camera_from_endoscope` (ᶜT_E, from \
                         `fusionseg calibrate pnp`) in the camera file"
                            .into(),
                    )
                })?;
                Ok(*c_t_e
                    * localizer_from_endoscope.inverse()
                    * *localizer_from_tracker
                    * *tracker_from_instrument)
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn inverse_and_composition() {
        let a = RigidTransform::from_quat(
            DQuat::from_axis_angle(DVec3::new(1.0, 2.0, 3.0).normalize(), 0.7),
            DVec3::new(1.0, -2.0, 5.0),
            "a",
        )
        .unwrap();
        let p = DVec3::new(0.3, 0.4, -7.0);
        let q = (a.inverse() * a).apply(p);
        assert!((q - p).length() < 1e-12);
        let rows = a.to_rows();
        let b = RigidTransform::from_rows(&rows, "b").unwrap();
        assert!((b.apply(p) - a.apply(p)).length() < 1e-12);
    }

    #[test]
    fn rejects_non_rigid_and_nan() {
        let mut m = RigidTransform::IDENTITY.to_rows();
        m[0][0] = 1.1;
        let e = RigidTransform::from_rows(&m, "ᴸT_R frame 3")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("not a rigid transform") && e.contains("frame 3"),
            "{e}"
        );
        let mut m = RigidTransform::IDENTITY.to_rows();
        m[1][3] = f64::NAN;
        let e = RigidTransform::from_rows(&m, "x").unwrap_err().to_string();
        assert!(e.contains("non-finite"), "{e}");
        let mut m = RigidTransform::IDENTITY.to_rows();
        m[2][2] = -1.0; // reflection
        assert!(RigidTransform::from_rows(&m, "x").is_err());
    }

    #[test]
    fn navigation_chain() {
        let c_t_e = RigidTransform::from_translation(DVec3::new(0.0, 0.0, 10.0));
        let l_t_e = RigidTransform::from_translation(DVec3::new(100.0, 0.0, 0.0));
        let l_t_r = RigidTransform::from_translation(DVec3::new(105.0, 1.0, 2.0));
        let r_t_i = RigidTransform::from_translation(DVec3::new(0.0, 0.0, 3.0));
        let pose = PoseInput::Navigation {
            localizer_from_endoscope: l_t_e,
            localizer_from_tracker: l_t_r,
        };
        let c_t_i = pose.camera_from_instrument(Some(&c_t_e), &r_t_i).unwrap();
        assert!((c_t_i.translation - DVec3::new(5.0, 1.0, 15.0)).length() < 1e-12);
        assert!(pose.camera_from_instrument(None, &r_t_i).is_err());
    }
}
