//! Instrument motion for the synthetic endoscope: the true pose ᶜT_I over time (smooth motion
//! with bursts of fast motion, large depth changes, limited orientation change — seed 000
//! §VI.B), and the "measured" kinematic pose with realistic errors: a constant bias, a slow
//! drift, a time lag of a few frames and jitter.

use super::noise::{gauss, hash4};
use crate::geometry::RigidTransform;
use glam::{DMat3, DVec3};
use rand::Rng;

/// A sum of sinusoids `Σ a·sin(ω t + φ)`.
#[derive(Debug, Clone)]
pub struct Wave(pub Vec<(f64, f64, f64)>);

impl Wave {
    /// Random sinusoids with amplitudes `amp` and angular frequencies in `omega`.
    pub fn random(rng: &mut impl Rng, amp: &[f64], omega: (f64, f64)) -> Self {
        Wave(
            amp.iter()
                .map(|&a| {
                    (
                        a,
                        rng.random_range(omega.0..omega.1),
                        rng.random_range(0.0..std::f64::consts::TAU),
                    )
                })
                .collect(),
        )
    }
    /// Value at time `t` (s).
    pub fn at(&self, t: f64) -> f64 {
        self.0.iter().map(|&(a, w, p)| a * (w * t + p).sin()).sum()
    }
}

/// The true trajectory of the instrument.
#[derive(Debug, Clone)]
pub struct Trajectory {
    /// Normalised image coordinates of the distal end (x/z, y/z).
    pub u: Wave,
    /// See `u`.
    pub v: Wave,
    /// Fast components, gated by `burst`.
    pub fast_u: Wave,
    /// See `fast_u`.
    pub fast_v: Wave,
    /// Envelope of the fast bursts (((1 + sin) / 2)³: one burst per period).
    pub burst: Wave,
    /// Depth of the distal end (mm) around `depth_mid`.
    pub depth: Wave,
    /// Mid depth (mm).
    pub depth_mid: f64,
    /// Shaft direction: azimuth θ(t) around the optical axis and tilt α from −z.
    pub azimuth: (f64, Wave),
    /// See `azimuth`.
    pub tilt: (f64, Wave),
}

impl Trajectory {
    /// A random trajectory; `fast` scales the fast bursts, `depth_range` the depth swing.
    pub fn random(rng: &mut impl Rng, fast: f64, depth_range: f64) -> Self {
        Trajectory {
            u: Wave::random(rng, &[0.14, 0.06], (0.3, 1.0)),
            v: Wave::random(rng, &[0.11, 0.05], (0.3, 1.0)),
            fast_u: Wave::random(rng, &[0.06 * fast], (4.0, 7.0)),
            fast_v: Wave::random(rng, &[0.04 * fast], (4.0, 7.0)),
            burst: Wave::random(rng, &[1.0], (1.6, 2.4)),
            depth: Wave::random(rng, &[depth_range * 0.7, depth_range * 0.3], (0.15, 0.45)),
            depth_mid: rng.random_range(32.0..42.0),
            azimuth: (
                rng.random_range(0.2..1.3),
                Wave::random(rng, &[0.15], (0.1, 0.3)),
            ),
            tilt: (
                rng.random_range(0.95..1.2),
                Wave::random(rng, &[0.08], (0.1, 0.3)),
            ),
        }
    }

    /// The true pose ᶜT_I at time `t` (s): origin at the distal end of the shaft, +z of the
    /// instrument towards the handle.
    pub fn pose(&self, t: f64) -> RigidTransform {
        let b = (0.5 + 0.5 * self.burst.at(t)).powi(3);
        let u = (self.u.at(t) + b * self.fast_u.at(t)).clamp(-0.33, 0.33);
        let v = (self.v.at(t) + b * self.fast_v.at(t)).clamp(-0.3, 0.3);
        let z = (self.depth_mid + self.depth.at(t)).max(12.0);
        let theta = self.azimuth.0 + self.azimuth.1.at(t);
        let alpha = self.tilt.0 + self.tilt.1.at(t);
        let axis = DVec3::new(
            theta.cos() * alpha.sin(),
            theta.sin() * alpha.sin(),
            -alpha.cos(),
        );
        RigidTransform {
            rotation: frame_with_z(axis),
            translation: DVec3::new(u * z, v * z, z),
        }
    }
}

/// A rotation whose third column is `axis` (normalised).
pub fn frame_with_z(axis: DVec3) -> DMat3 {
    let z = axis.normalize();
    let helper = if z.x.abs() < 0.9 { DVec3::X } else { DVec3::Y };
    let y = z.cross(helper).normalize();
    let x = y.cross(z);
    DMat3::from_cols(x, y, z)
}

/// The error model of the measured kinematic pose.
#[derive(Debug, Clone, serde::Serialize)]
pub struct PoseErrorModel {
    /// Constant translation bias (mm, camera frame).
    pub bias_mm: [f64; 3],
    /// Constant rotation bias: small-angle vector (rad).
    pub rotation_bias_rad: [f64; 3],
    /// Drift amplitude (mm) of slow sinusoids (periods 20–60 s) per axis.
    pub drift_mm: f64,
    /// Time lag in frames (the measurement shows the pose of `lag` frames ago).
    pub lag_frames: u32,
    /// Jitter standard deviation (mm) per axis, white per frame.
    pub jitter_mm: f64,
    /// Drift phases and angular frequencies per axis.
    #[serde(skip)]
    pub drift: [(f64, f64); 3],
    /// Seed of the jitter.
    #[serde(skip)]
    pub seed: u64,
}

impl PoseErrorModel {
    /// A random error model of the given magnitude (1 = normal).
    pub fn random(rng: &mut impl Rng, magnitude: f64, seed: u64) -> Self {
        let mut dir = || rng.random_range(-1.0..1.0f64);
        let b = DVec3::new(dir(), dir(), dir() * 0.6).normalize_or_zero() * 2.0 * magnitude;
        let rb = DVec3::new(dir(), dir(), dir()).normalize_or_zero() * 0.012 * magnitude;
        PoseErrorModel {
            bias_mm: b.to_array(),
            rotation_bias_rad: rb.to_array(),
            drift_mm: 1.0 * magnitude,
            lag_frames: rng.random_range(2..=4),
            jitter_mm: 0.2 * magnitude,
            drift: [0; 3].map(|_| {
                (
                    rng.random_range(0.0..std::f64::consts::TAU),
                    std::f64::consts::TAU / rng.random_range(20.0..60.0),
                )
            }),
            seed,
        }
    }

    /// The measured pose of frame `frame` given the true trajectory and frame rate.
    pub fn measured(&self, traj: &Trajectory, frame: u64, fps: f64) -> RigidTransform {
        let t_lag = (frame as f64 - self.lag_frames as f64).max(0.0) / fps;
        let t = frame as f64 / fps;
        let truth = traj.pose(t_lag);
        let drift = DVec3::new(
            (self.drift[0].1 * t + self.drift[0].0).sin(),
            (self.drift[1].1 * t + self.drift[1].0).sin(),
            (self.drift[2].1 * t + self.drift[2].0).sin(),
        ) * self.drift_mm;
        let j = |k: u64| gauss(hash4(self.seed, frame, k, 0x717)) * self.jitter_mm;
        let jitter = DVec3::new(j(0), j(1), j(2));
        let rb = DVec3::from_array(self.rotation_bias_rad);
        let rot = if rb.length() > 0.0 {
            DMat3::from_axis_angle(rb.normalize(), rb.length())
        } else {
            DMat3::IDENTITY
        };
        RigidTransform {
            rotation: rot * truth.rotation,
            translation: truth.translation + DVec3::from_array(self.bias_mm) + drift + jitter,
        }
    }
}
