//! Camera models of the maritime rig and the calibration homography (seed 001 §3.2).
//!
//! Conventions (also in `docs/datasets.md`):
//! * Camera axes: x right, y down, z forward. A camera's rotation `R` maps world directions
//!   to camera directions (`d_cam = R · d_world`); `R = R_yaw · R_pitch · R_roll` (eq. (3.2))
//!   with `R_yaw` about y, `R_pitch` about x, `R_roll` about z:
//!   `R_yaw(ψ) = [[cψ,0,sψ],[0,1,0],[−sψ,0,cψ]]`, `R_pitch(θ) = [[1,0,0],[0,cθ,−sθ],[0,sθ,cθ]]`,
//!   `R_roll(φ) = [[cφ,−sφ,0],[sφ,cφ,0],[0,0,1]]`.
//! * Pixel coordinates: the centre of pixel (column x, row y) is the point (x, y); a pixel
//!   `p = K · d_cam` (homogeneous), `K` of eq. (3.1).
//! * `H_R→T = K_T · R_T · R_R⁻¹ · K_R⁻¹` (eq. (3.3)) maps RGB pixels to thermal pixels. The
//!   true mapping of the synthetic rig is `A · H_R→T`, `A` the trip's residual (thermal pixels).

use crate::align::calibration::{rot_x, rot_y, rot_z, Calibration, CameraParams, Mat3};
use glam::{DMat3, DVec3};

/// A pinhole camera (no distortion) with horizontal field of view `hfov_deg`, square pixels,
/// centred principal point and orientation `ypr_deg` = (yaw, pitch, roll) in degrees.
pub fn camera_from_fov(width: u32, height: u32, hfov_deg: f64, ypr_deg: [f64; 3]) -> CameraParams {
    let fx = (width as f64 / 2.0) / (hfov_deg.to_radians() / 2.0).tan();
    CameraParams {
        width,
        height,
        fx,
        fy: fx,
        cx: (width as f64 - 1.0) / 2.0,
        cy: (height as f64 - 1.0) / 2.0,
        yaw_deg: ypr_deg[0],
        pitch_deg: ypr_deg[1],
        roll_deg: ypr_deg[2],
        dist: None,
    }
}

/// A row-major 3×3 matrix as a glam matrix.
fn from_rows(m: &Mat3) -> DMat3 {
    DMat3::from_cols_array_2d(m).transpose()
}

/// R = R_yaw · R_pitch · R_roll (eq. (3.2)), angles in degrees, axes as in the module docs
/// (the rotations of [`crate::align::calibration`]).
pub fn rotation_ypr(yaw_deg: f64, pitch_deg: f64, roll_deg: f64) -> DMat3 {
    from_rows(&rot_y(yaw_deg)) * from_rows(&rot_x(pitch_deg)) * from_rows(&rot_z(roll_deg))
}

/// A camera's K (eq. (3.1)) as a glam matrix.
pub fn k_matrix(c: &CameraParams) -> DMat3 {
    from_rows(&c.intrinsics().k())
}

/// A camera's R (eq. (3.2)) as a glam matrix.
pub fn rotation_matrix(c: &CameraParams) -> DMat3 {
    rotation_ypr(c.yaw_deg, c.pitch_deg, c.roll_deg)
}

/// H_R→T = K_T · R_T · R_R⁻¹ · K_R⁻¹ (eq. (3.3)) of an undistorted rig, as a glam matrix.
pub fn rgb_to_thermal(cal: &Calibration) -> DMat3 {
    k_matrix(&cal.thermal)
        * rotation_matrix(&cal.thermal)
        * rotation_matrix(&cal.rgb).transpose()
        * k_matrix(&cal.rgb).inverse()
}

/// Applies a homography to a pixel (homogeneous division).
pub fn apply_homography(h: &DMat3, x: f64, y: f64) -> (f64, f64) {
    let p = *h * DVec3::new(x, y, 1.0);
    (p.x / p.z, p.y / p.z)
}

/// A row-major `[[f64; 3]; 3]` view of a matrix (for JSON).
pub fn to_rows(m: &DMat3) -> [[f64; 3]; 3] {
    let r = m.transpose().to_cols_array_2d();
    [r[0], r[1], r[2]]
}

/// The residual of a trip: a small similarity (rotation, scale, translation) about the
/// thermal image centre, in thermal pixel coordinates.
pub fn residual_affine(
    centre: (f64, f64),
    rotation_deg: f64,
    scale: f64,
    translation: (f64, f64),
) -> DMat3 {
    let (s, c) = rotation_deg.to_radians().sin_cos();
    let a = DMat3::from_cols(
        DVec3::new(scale * c, scale * s, 0.0),
        DVec3::new(-scale * s, scale * c, 0.0),
        DVec3::new(0.0, 0.0, 1.0),
    );
    let to = DMat3::from_cols(
        DVec3::X,
        DVec3::Y,
        DVec3::new(centre.0 + translation.0, centre.1 + translation.1, 1.0),
    );
    let from = DMat3::from_cols(DVec3::X, DVec3::Y, DVec3::new(-centre.0, -centre.1, 1.0));
    to * a * from
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rotations_follow_the_documented_axes() {
        // Yaw +90°: the world forward axis (z) maps to camera x·sin… : R·z = (sin, 0, cos).
        let r = rotation_ypr(90.0, 0.0, 0.0);
        assert!((r * DVec3::Z - DVec3::X).length() < 1e-12);
        // Pitch +90°: R·z = (0, −1, 0).
        let r = rotation_ypr(0.0, 90.0, 0.0);
        assert!((r * DVec3::Z - DVec3::new(0.0, -1.0, 0.0)).length() < 1e-12);
        // Roll +90°: R·x = y.
        let r = rotation_ypr(0.0, 0.0, 90.0);
        assert!((r * DVec3::X - DVec3::Y).length() < 1e-12);
    }

    #[test]
    fn homography_maps_a_world_direction_consistently() {
        let t = camera_from_fov(640, 512, 32.0, [0.4, -1.0, 0.3]);
        let r = camera_from_fov(960, 540, 46.0, [-0.6, 0.5, -0.2]);
        let d = DVec3::new(0.05, 0.02, 1.0);
        let pt = k_matrix(&t) * rotation_matrix(&t) * d;
        let pr = k_matrix(&r) * rotation_matrix(&r) * d;
        let cal = Calibration { thermal: t, rgb: r };
        let (x, y) = apply_homography(&rgb_to_thermal(&cal), pr.x / pr.z, pr.y / pr.z);
        assert!((x - pt.x / pt.z).abs() < 1e-9 && (y - pt.y / pt.z).abs() < 1e-9);
    }

    #[test]
    fn residual_fixes_the_shifted_centre() {
        let a = residual_affine((100.0, 50.0), 1.0, 1.01, (2.0, -3.0));
        let (x, y) = apply_homography(&a, 100.0, 50.0);
        assert!((x - 102.0).abs() < 1e-12 && (y - 47.0).abs() < 1e-12);
    }
}
