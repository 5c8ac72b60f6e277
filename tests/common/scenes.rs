//! The random eq. (4) scene shared by the likelihood tests (CPU fast path vs literal, GPU kernel
//! vs its CPU twin).

use fusionseg::geometry::{Camera, FieldOfView, RigidTransform};
use glam::{DMat3, DQuat, DVec3};
use rand::{Rng, SeedableRng};

/// A `w × h` camera (principal point off centre, circular field of view), a random instrument
/// pose in front of it and a random `w × h` confidence map in [0, 1), all from `seed`.
pub fn random_likelihood_scene(seed: u64, w: u32, h: u32) -> (Camera, RigidTransform, Vec<f32>) {
    let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
    let mut cam = Camera::pinhole(
        w,
        h,
        0.9 * w as f64,
        0.9 * w as f64,
        w as f64 / 2.0 - 0.3,
        h as f64 / 2.0 + 0.2,
    );
    cam.fov = Some(FieldOfView {
        cx: w as f64 / 2.0,
        cy: h as f64 / 2.0,
        radius: 0.48 * w.min(h) as f64,
    });
    let q = DQuat::from_euler(
        glam::EulerRot::XYZ,
        rng.random_range(-1.2..1.2),
        rng.random_range(1.0..2.2),
        rng.random_range(-3.0..3.0),
    );
    let t = DVec3::new(
        rng.random_range(-8.0..8.0),
        rng.random_range(-6.0..6.0),
        rng.random_range(25.0..60.0),
    );
    let pose = RigidTransform::new(DMat3::from_quat(q), t, "pose").unwrap();
    let map = (0..w * h).map(|_| rng.random_range(0.0..1.0)).collect();
    (cam, pose, map)
}

/// `n` random particle offsets (x, y within ±4, z within ±5) from `seed`.
pub fn random_offsets(seed: u64, n: usize) -> Vec<DVec3> {
    let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
    (0..n)
        .map(|_| {
            DVec3::new(
                rng.random_range(-4.0..4.0),
                rng.random_range(-4.0..4.0),
                rng.random_range(-5.0..5.0),
            )
        })
        .collect()
}
