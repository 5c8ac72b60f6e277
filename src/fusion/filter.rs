//! Particle filter over the 3-D kinematic position error e (seed 000 §V, Algorithm 1).
//!
//! Per frame t:
//! * **initialisation frame** (t = 0 or flag_init = 0): draw eᵢ ~ N(0, C), set flag_init.
//!   Algorithm 1 neither weights nor outputs anything on such a frame. *Choice:* the output is
//!   held, e*ₜ = e*ₜ₋₁ (e*₋₁ = 0) — after an unreliable frame that is the already-discounted
//!   σ·e*; the likelihood is not evaluated (the record's `max_weight` is `None`).
//! * **update frame**: eᵢ ~ N(ρ·eᵢₜ₋₁, C) (ρ = 1 is Algorithm 1's random walk; ρ < 1 models the
//!   kinematic error as a stationary process, see [`FilterConfig::persistence`]); wᵢ = eq. (4). If max wᵢ < τ the observation is
//!   unreliable: e*ₜ = σ e*ₜ₋₁ and flag_init ← 0 (re-initialise next frame). Otherwise weight
//!   suppression eq. (5) wᵢ* = max(0, wᵢ − mean w), normalisation, posterior mean e*ₜ = Σ wᵢ eᵢ,
//!   systematic resampling. *Choice:* if every suppressed weight is 0 (all wᵢ equal) the
//!   normalised weights are uniform.
//!
//! Lengths (e, C) are in millimetres in the camera frame. Every draw comes from one seeded RNG.

use crate::error::{Error, Result};
use glam::{DMat3, DVec3};
use rand::{Rng, SeedableRng};
use rand_distr::StandardNormal;
use serde::Serialize;

/// Filter parameters (defaults from seed 000 §VI.E).
#[derive(Clone, Debug, PartialEq)]
pub struct FilterConfig {
    /// N_p, number of particles (50).
    pub particles: usize,
    /// σ, discount of the previous estimate on an unreliable frame (0.7).
    pub discount: f64,
    /// τ, minimum max-weight for a reliable observation (0.3).
    pub threshold: f64,
    /// C, proposal covariance in mm² (diag(0.1)).
    pub covariance: DMat3,
    /// ρ in eᵢₜ ~ N(ρ·eᵢₜ₋₁, C). 1 (the default) is Algorithm 1 exactly: a random walk, which
    /// drifts without bound along directions eq. (4) barely observes (depth, the shaft axis).
    /// ρ < 1 is a first-order Gauss–Markov error model whose stationary spread is
    /// √(C / (1 − ρ²)) per axis: the kinematic error is assumed bounded.
    pub persistence: f64,
    /// Seed of the particle RNG.
    pub seed: u64,
}

impl Default for FilterConfig {
    fn default() -> Self {
        Self {
            particles: 50,
            discount: 0.7,
            threshold: 0.3,
            covariance: DMat3::from_diagonal(DVec3::splat(0.1)),
            persistence: 1.0,
            seed: 0,
        }
    }
}

impl FilterConfig {
    /// Checks the parameters and returns the Cholesky factor L of C (C = L Lᵀ).
    pub fn validate(&self) -> Result<DMat3> {
        if self.particles == 0 {
            return Err(Error::Invalid(
                "particle filter: `particles` must be ≥ 1".into(),
            ));
        }
        if !(0.0..=1.0).contains(&self.discount) {
            return Err(Error::Invalid(format!(
                "particle filter: discount σ must be in [0, 1], got {}",
                self.discount
            )));
        }
        if !(self.persistence > 0.0 && self.persistence <= 1.0) {
            return Err(Error::Invalid(format!(
                "particle filter: persistence ρ must be in (0, 1], got {}",
                self.persistence
            )));
        }
        if !self.threshold.is_finite() {
            return Err(Error::Invalid(format!(
                "particle filter: threshold τ must be finite, got {}",
                self.threshold
            )));
        }
        let c = self.covariance;
        if !c.is_finite()
            || (c - c.transpose())
                .to_cols_array()
                .iter()
                .any(|v| v.abs() > 1e-12)
        {
            return Err(Error::Invalid(format!(
                "particle filter: covariance must be finite and symmetric, got {c:?}"
            )));
        }
        let a = |i: usize, j: usize| c.col(j)[i];
        let l00 = a(0, 0).sqrt();
        let l10 = a(1, 0) / l00;
        let l20 = a(2, 0) / l00;
        let l11 = (a(1, 1) - l10 * l10).sqrt();
        let l21 = (a(2, 1) - l20 * l10) / l11;
        let l22 = (a(2, 2) - l20 * l20 - l21 * l21).sqrt();
        let l = DMat3::from_cols(
            DVec3::new(l00, l10, l20),
            DVec3::new(0.0, l11, l21),
            DVec3::new(0.0, 0.0, l22),
        );
        if !l.is_finite() || l00 <= 0.0 || l11 <= 0.0 || l22 <= 0.0 {
            return Err(Error::Invalid(format!(
                "particle filter: covariance must be positive definite, got {c:?}"
            )));
        }
        Ok(l)
    }
}

/// What the filter produced for one frame.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct FrameEstimate {
    /// Frame counter t (0-based, counts every step).
    pub t: u64,
    /// e*ₜ in mm (camera frame).
    pub error_mm: [f64; 3],
    /// max wᵢ from eq. (4); `None` on an initialisation frame.
    pub max_weight: Option<f64>,
    /// This frame drew fresh particles from N(0, C).
    pub initialised: bool,
    /// max wᵢ < τ: the estimate was discounted and the next frame re-initialises.
    pub unreliable: bool,
    /// Effective sample size 1 / Σ wᵢ² after normalisation (update frames only).
    pub effective_particles: Option<f64>,
}

/// Algorithm 1's state.
pub struct ParticleFilter {
    cfg: FilterConfig,
    chol: DMat3,
    rng: rand::rngs::StdRng,
    particles: Vec<DVec3>,
    estimate: DVec3,
    initialised: bool,
    t: u64,
}

impl ParticleFilter {
    /// A fresh filter (t = 0, flag_init = 0).
    pub fn new(cfg: FilterConfig) -> Result<Self> {
        let chol = cfg.validate()?;
        let rng = rand::rngs::StdRng::seed_from_u64(cfg.seed);
        Ok(Self {
            particles: vec![DVec3::ZERO; cfg.particles],
            cfg,
            chol,
            rng,
            estimate: DVec3::ZERO,
            initialised: false,
            t: 0,
        })
    }

    /// The configuration.
    pub fn config(&self) -> &FilterConfig {
        &self.cfg
    }

    /// The current particles.
    pub fn particles(&self) -> &[DVec3] {
        &self.particles
    }

    /// The current estimate e*.
    pub fn estimate(&self) -> DVec3 {
        self.estimate
    }

    fn gaussian(&mut self) -> DVec3 {
        let z = DVec3::new(
            self.rng.sample(StandardNormal),
            self.rng.sample(StandardNormal),
            self.rng.sample(StandardNormal),
        );
        self.chol * z
    }

    /// One step of Algorithm 1. `likelihood` scores particle offsets with eq. (4) (any backend)
    /// and must return one finite value per particle.
    pub fn step(
        &mut self,
        likelihood: impl FnOnce(&[DVec3]) -> Result<Vec<f64>>,
    ) -> Result<FrameEstimate> {
        let t = self.t;
        self.t += 1;
        if !self.initialised {
            for i in 0..self.particles.len() {
                self.particles[i] = self.gaussian();
            }
            self.initialised = true;
            return Ok(FrameEstimate {
                t,
                error_mm: self.estimate.to_array(),
                max_weight: None,
                initialised: true,
                unreliable: false,
                effective_particles: None,
            });
        }
        for i in 0..self.particles.len() {
            let g = self.gaussian();
            self.particles[i] = self.particles[i] * self.cfg.persistence + g;
        }
        let w = likelihood(&self.particles)?;
        if w.len() != self.particles.len() {
            return Err(Error::Shape(format!(
                "likelihood returned {} weights for {} particles",
                w.len(),
                self.particles.len()
            )));
        }
        if let Some(i) = w.iter().position(|v| !v.is_finite()) {
            return Err(Error::Invalid(format!(
                "likelihood of particle {i} is not finite ({})",
                w[i]
            )));
        }
        let max_w = w.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        if max_w < self.cfg.threshold {
            self.estimate *= self.cfg.discount;
            self.initialised = false;
            return Ok(FrameEstimate {
                t,
                error_mm: self.estimate.to_array(),
                max_weight: Some(max_w),
                initialised: false,
                unreliable: true,
                effective_particles: None,
            });
        }
        let norm = suppress_and_normalise(&w);
        self.estimate = self.particles.iter().zip(&norm).map(|(p, w)| *p * *w).sum();
        let ess = 1.0 / norm.iter().map(|w| w * w).sum::<f64>();
        let u0: f64 = self.rng.random_range(0.0..1.0);
        let idx = systematic_resample(&norm, u0);
        self.particles = idx.iter().map(|&i| self.particles[i]).collect();
        Ok(FrameEstimate {
            t,
            error_mm: self.estimate.to_array(),
            max_weight: Some(max_w),
            initialised: false,
            unreliable: false,
            effective_particles: Some(ess),
        })
    }
}

/// Weight suppression eq. (5), wᵢ* = max(0, wᵢ − mean w), then normalisation to sum 1
/// (uniform when every wᵢ* is 0).
pub fn suppress_and_normalise(w: &[f64]) -> Vec<f64> {
    let mean = w.iter().sum::<f64>() / w.len() as f64;
    let s: Vec<f64> = w.iter().map(|v| (v - mean).max(0.0)).collect();
    let total: f64 = s.iter().sum();
    if total > 0.0 {
        s.iter().map(|v| v / total).collect()
    } else {
        vec![1.0 / w.len() as f64; w.len()]
    }
}

/// Systematic resampling: N pointers (u₀ + k)/N, u₀ ∈ [0, 1), into the cumulative weights
/// (which must sum to 1). Returns the selected indices.
pub fn systematic_resample(weights: &[f64], u0: f64) -> Vec<usize> {
    let n = weights.len();
    let mut out = Vec::with_capacity(n);
    let mut cum = weights[0];
    let mut i = 0;
    for k in 0..n {
        let u = (u0 + k as f64) / n as f64;
        while u > cum && i + 1 < n {
            i += 1;
            cum += weights[i];
        }
        out.push(i);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn suppression_and_resampling() {
        let w = suppress_and_normalise(&[0.5, 0.6, 0.7, 0.6]);
        assert!((w[0]).abs() < 1e-12 && (w[2] - 1.0).abs() < 1e-12, "{w:?}");
        let u = suppress_and_normalise(&[0.4; 5]);
        assert!(u.iter().all(|&v| (v - 0.2).abs() < 1e-12));
        let idx = systematic_resample(&[0.5, 0.0, 0.25, 0.25], 0.5);
        assert_eq!(idx, vec![0, 0, 2, 3]);
    }

    /// A quadratic likelihood peaked at `target`: the filter must move its estimate there.
    #[test]
    fn converges_on_a_smooth_likelihood_and_is_deterministic() {
        let target = DVec3::new(1.5, -1.0, 0.5);
        let run = |seed| {
            let mut f = ParticleFilter::new(FilterConfig {
                seed,
                ..Default::default()
            })
            .unwrap();
            let mut out = Vec::new();
            for _ in 0..40 {
                out.push(
                    f.step(|ps| {
                        Ok(ps
                            .iter()
                            .map(|p| 1.0 - 0.1 * (*p - target).length_squared())
                            .collect())
                    })
                    .unwrap(),
                );
            }
            out
        };
        let a = run(3);
        let last = DVec3::from_array(a.last().unwrap().error_mm);
        assert!((last - target).length() < 0.2 * target.length(), "{last:?}");
        assert_eq!(a, run(3));
        assert_ne!(a, run(4));
    }

    #[test]
    fn low_weights_discount_and_reinitialise() {
        let mut f = ParticleFilter::new(FilterConfig::default()).unwrap();
        let target = DVec3::new(1.0, 0.0, 0.0);
        let first = f
            .step(|_| unreachable!("initialisation frames are not weighted"))
            .unwrap();
        assert!(first.initialised && first.max_weight.is_none());
        for _ in 0..10 {
            f.step(|ps| {
                Ok(ps
                    .iter()
                    .map(|p| 1.0 - (*p - target).length_squared())
                    .collect())
            })
            .unwrap();
        }
        let before = f.estimate();
        assert!(before.length() > 0.3);
        let bad = f.step(|ps| Ok(vec![0.0; ps.len()])).unwrap();
        assert!(bad.unreliable && !bad.initialised);
        assert!((DVec3::from_array(bad.error_mm) - before * 0.7).length() < 1e-12);
        let next = f.step(|_| unreachable!()).unwrap();
        assert!(next.initialised);
        assert_eq!(next.error_mm, bad.error_mm);
        assert!(f.particles().iter().all(|p| p.length() < 2.0));
    }

    /// Under a flat likelihood, with ρ < 1 the particle spread settles at the stationary
    /// √(C / (1 − ρ²)) and the estimate stays near 0 (a random walk, ρ = 1, would not).
    #[test]
    fn persistence_bounds_the_spread_under_a_flat_likelihood() {
        let spread = |persistence: f64| {
            let mut f = ParticleFilter::new(FilterConfig {
                persistence,
                particles: 400,
                ..Default::default()
            })
            .unwrap();
            for _ in 0..400 {
                f.step(|ps| Ok(vec![1.0; ps.len()])).unwrap();
            }
            let n = f.particles().len() as f64;
            let mean: DVec3 = f.particles().iter().sum::<DVec3>() / n;
            (f.particles()
                .iter()
                .map(|p| (*p - mean).length_squared())
                .sum::<f64>()
                / (3.0 * n))
                .sqrt()
        };
        let stationary = (0.1f64 / (1.0 - 0.9 * 0.9)).sqrt();
        let bounded = spread(0.9);
        assert!(
            (bounded - stationary).abs() < 0.25 * stationary,
            "{bounded} vs {stationary}"
        );
        let mut g = ParticleFilter::new(FilterConfig {
            persistence: 0.9,
            ..Default::default()
        })
        .unwrap();
        for _ in 0..400 {
            g.step(|ps| Ok(vec![1.0; ps.len()])).unwrap();
        }
        assert!(
            g.estimate().length() < 3.0 * stationary,
            "{:?}",
            g.estimate()
        );
        assert!(ParticleFilter::new(FilterConfig {
            persistence: 1.5,
            ..Default::default()
        })
        .is_err());
    }

    #[test]
    fn bad_config_and_bad_weights() {
        assert!(ParticleFilter::new(FilterConfig {
            particles: 0,
            ..Default::default()
        })
        .is_err());
        assert!(ParticleFilter::new(FilterConfig {
            covariance: DMat3::from_diagonal(DVec3::new(0.1, -0.1, 0.1)),
            ..Default::default()
        })
        .is_err());
        let mut f = ParticleFilter::new(FilterConfig::default()).unwrap();
        f.step(|_| Ok(vec![])).unwrap();
        assert!(f.step(|ps| Ok(vec![f64::NAN; ps.len()])).is_err());
        assert!(f.step(|_| Ok(vec![1.0])).is_err());
    }
}
