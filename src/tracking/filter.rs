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
//! Beyond the seed (each off in [`FilterConfig::algorithm1`], the reproduction):
//! * **per-axis proposal covariance** in the frame of the viewing ray through the instrument
//!   tip ([`CovarianceFrame::ViewingRay`]): eq. (4) barely sees depth, so C can be small along
//!   the ray and larger across it; or in that frame turned about the ray so that its first axis
//!   follows the shaft's image direction ([`CovarianceFrame::Shaft`]): eq. (4) barely sees a
//!   slide along the shaft either;
//! * **stationary start** ([`FilterConfig::stationary_start`]): initialisation frames draw from
//!   the error model's stationary spread instead of N(0, C);
//! * **the estimate** ([`FilterConfig::estimate`]): the suppressed-weight posterior mean of
//!   Algorithm 1, or the particle of the highest eq. (4) score;
//! * **bounded error model**: ρ < 1 ([`FilterConfig::persistence`]) and a hard bound on ‖eᵢ‖
//!   ([`FilterConfig::max_error_mm`], the navigation system's accuracy);
//! * **hold** ([`ParticleFilter::hold`]): a frame whose observation the caller judges unusable
//!   (the tip occluded) keeps the particles and the estimate.
//!
//! Lengths (e, C) are in millimetres in the camera frame. Every draw comes from one seeded RNG.

use crate::error::{Error, Result};
use glam::{DMat3, DVec3};
use rand::{Rng, SeedableRng};
use rand_distr::StandardNormal;
use serde::Serialize;

/// The axes the proposal covariance C is given in.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum CovarianceFrame {
    /// The camera axes (x right, y down, z forward): Algorithm 1 with C = diag(c).
    Camera,
    /// (across the ray in the image's x direction, across it in y, along the viewing ray through
    /// the instrument tip at the kinematic pose), re-oriented every frame.
    ViewingRay,
    /// (along the shaft's image direction — the shaft axis with its component along the ray
    /// removed —, across the shaft in the image, along the viewing ray through the tip),
    /// re-oriented every frame; the viewing-ray frame when the shaft lies along the ray.
    Shaft,
}

impl std::str::FromStr for CovarianceFrame {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        match s {
            "camera" => Ok(Self::Camera),
            "ray" => Ok(Self::ViewingRay),
            "shaft" => Ok(Self::Shaft),
            _ => Err(Error::Invalid(format!(
                "unknown covariance frame {s:?} (camera, ray, shaft)"
            ))),
        }
    }
}

/// What a reliable update frame outputs as e*.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Estimate {
    /// Σ wᵢ eᵢ with the suppressed, normalised weights of eq. (5) (Algorithm 1).
    Mean,
    /// The particle with the highest eq. (4) score (the first on a tie): the most likely state
    /// among draws from the error model's prior.
    Best,
}

impl std::str::FromStr for Estimate {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        match s {
            "mean" => Ok(Self::Mean),
            "best" => Ok(Self::Best),
            _ => Err(Error::Invalid(format!(
                "unknown estimate {s:?} (mean, best)"
            ))),
        }
    }
}

/// The directions (camera frame) a step orients the proposal covariance by.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StepDirections {
    /// The viewing ray through the instrument tip.
    pub ray: DVec3,
    /// The instrument's shaft axis (towards the handle).
    pub shaft: DVec3,
}

impl StepDirections {
    /// Along the optical axis, the shaft across it: the directions of a plain [`ParticleFilter::step`].
    pub const CAMERA: Self = Self {
        ray: DVec3::Z,
        shaft: DVec3::X,
    };
}

/// Filter parameters. [`FilterConfig::algorithm1`] is seed 000 §VI.E exactly; the default is
/// the best configuration measured on the synthetic benchmark (docs/tracking.md).
#[derive(Clone, Debug, PartialEq)]
pub struct FilterConfig {
    /// N_p, number of particles (50).
    pub particles: usize,
    /// σ, discount of the previous estimate on an unreliable frame (0.7).
    pub discount: f64,
    /// τ, minimum max-weight for a reliable observation (0.3).
    pub threshold: f64,
    /// C, proposal covariance in mm² (diag(0.1) in Algorithm 1), in `covariance_frame` axes.
    pub covariance: DMat3,
    /// The axes of `covariance`.
    pub covariance_frame: CovarianceFrame,
    /// Bound on ‖eᵢ‖ (mm): particles drawn farther are pulled back onto the sphere of this
    /// radius (None: unbounded, Algorithm 1).
    pub max_error_mm: Option<f64>,
    /// ρ in eᵢₜ ~ N(ρ·eᵢₜ₋₁, C). 1 is Algorithm 1 exactly (the default is 0.98): a random walk, which
    /// drifts without bound along directions eq. (4) barely observes (depth, the shaft axis).
    /// ρ < 1 is a first-order Gauss–Markov error model whose stationary spread is
    /// √(C / (1 − ρ²)) per axis: the kinematic error is assumed bounded.
    pub persistence: f64,
    /// What a reliable frame outputs (Algorithm 1: [`Estimate::Mean`]).
    pub estimate: Estimate,
    /// Initialisation frames draw eᵢ from the error model's stationary distribution
    /// N(0, C / (1 − ρ²)) instead of N(0, C) (Algorithm 1, false). N(0, C) puts every particle
    /// within a few tenths of a millimetre of the kinematic pose, so an error of 1–2 mm is only
    /// reached over several reliable frames, and where those frames fail τ the filter
    /// re-initialises at the kinematic pose again and again. Needs ρ < 1.
    pub stationary_start: bool,
    /// Seed of the particle RNG.
    pub seed: u64,
}

impl Default for FilterConfig {
    /// C = diag(0.003, 0.1, 0.01) mm² in the shaft frame, ρ = 0.98, ‖e‖ ≤ 4 mm, τ = 0.15, the
    /// stationary start and the best particle as the estimate (see docs/tracking.md for the
    /// measurements behind each).
    fn default() -> Self {
        Self {
            covariance: DMat3::from_diagonal(DVec3::new(0.003, 0.1, 0.01)),
            covariance_frame: CovarianceFrame::Shaft,
            persistence: 0.98,
            max_error_mm: Some(4.0),
            threshold: 0.15,
            estimate: Estimate::Best,
            stationary_start: true,
            ..Self::algorithm1()
        }
    }
}

impl FilterConfig {
    /// Seed 000 Algorithm 1 with §VI.E's parameters: N_p = 50, σ = 0.7, τ = 0.3,
    /// C = diag(0.1) mm² in camera axes, a random walk (ρ = 1), no bound.
    pub fn algorithm1() -> Self {
        Self {
            particles: 50,
            discount: 0.7,
            threshold: 0.3,
            covariance: DMat3::from_diagonal(DVec3::splat(0.1)),
            covariance_frame: CovarianceFrame::Camera,
            max_error_mm: None,
            persistence: 1.0,
            estimate: Estimate::Mean,
            stationary_start: false,
            seed: 0,
        }
    }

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
        if self.stationary_start && self.persistence >= 1.0 {
            return Err(Error::Invalid(
                "particle filter: a start from the stationary distribution needs persistence ρ < 1 (a random walk has none)".into(),
            ));
        }
        if let Some(b) = self.max_error_mm {
            if !(b.is_finite() && b > 0.0) {
                return Err(Error::Invalid(format!(
                    "particle filter: the error bound must be > 0 mm, got {b}"
                )));
            }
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
    /// The caller held the filter on this frame ([`ParticleFilter::hold`]).
    pub held: bool,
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

    /// A draw from N(0, C) with C rotated by `axes` (camera ← proposal frame).
    fn gaussian(&mut self, axes: &DMat3) -> DVec3 {
        gaussian(&mut self.rng, &self.chol, axes)
    }

    /// The axes of C for a step along `dirs`.
    fn axes(&self, dirs: StepDirections) -> DMat3 {
        match self.cfg.covariance_frame {
            CovarianceFrame::Camera => DMat3::IDENTITY,
            CovarianceFrame::ViewingRay => ray_axes(dirs.ray),
            CovarianceFrame::Shaft => shaft_axes(dirs.ray, dirs.shaft),
        }
    }

    /// The particles propagated one update step with draws from `rng`: eᵢ ~ N(ρ·eᵢ, C).
    fn propagated(&self, rng: &mut rand::rngs::StdRng, axes: &DMat3) -> Vec<DVec3> {
        self.particles
            .iter()
            .map(|&p| self.bounded(p * self.cfg.persistence + gaussian(rng, &self.chol, axes)))
            .collect()
    }

    /// The particles the next [`Self::step_on_ray`] along `dirs` will hand its likelihood (the
    /// same draws: they come from a copy of the RNG), or `None` when that step initialises
    /// instead and scores nothing. Lets a caller score them before the step (the GPU frame
    /// records the CNN and these likelihoods in one submission).
    pub fn proposal(&self, dirs: StepDirections) -> Option<Vec<DVec3>> {
        self.initialised
            .then(|| self.propagated(&mut self.rng.clone(), &self.axes(dirs)))
    }

    /// Pulls `e` back onto the error bound.
    fn bounded(&self, e: DVec3) -> DVec3 {
        match self.cfg.max_error_mm {
            Some(b) if e.length() > b => e * (b / e.length()),
            _ => e,
        }
    }

    /// Holds the filter on a frame whose observation is unusable: t advances, the particles
    /// and the estimate stay (and an initialisation still pending stays pending).
    pub fn hold(&mut self) -> FrameEstimate {
        let t = self.t;
        self.t += 1;
        FrameEstimate {
            t,
            error_mm: self.estimate.to_array(),
            max_weight: None,
            initialised: false,
            unreliable: false,
            effective_particles: None,
            held: true,
        }
    }

    /// One step of Algorithm 1 with the covariance in camera axes (see [`Self::step_on_ray`]).
    pub fn step(
        &mut self,
        likelihood: impl FnOnce(&[DVec3]) -> Result<Vec<f64>>,
    ) -> Result<FrameEstimate> {
        self.step_on_ray(StepDirections::CAMERA, likelihood)
    }

    /// One step of Algorithm 1. `dirs` are the viewing ray through the instrument tip and the
    /// shaft axis (camera frame; used with [`CovarianceFrame::ViewingRay`] and
    /// [`CovarianceFrame::Shaft`]). `likelihood` scores particle offsets (eq. (4) on any
    /// backend, or a variant) and must return one finite value per particle.
    pub fn step_on_ray(
        &mut self,
        dirs: StepDirections,
        likelihood: impl FnOnce(&[DVec3]) -> Result<Vec<f64>>,
    ) -> Result<FrameEstimate> {
        let axes = self.axes(dirs);
        let t = self.t;
        self.t += 1;
        if !self.initialised {
            let spread = if self.cfg.stationary_start {
                1.0 / (1.0 - self.cfg.persistence * self.cfg.persistence).sqrt()
            } else {
                1.0
            };
            for i in 0..self.particles.len() {
                let g = self.gaussian(&axes) * spread;
                self.particles[i] = self.bounded(g);
            }
            self.initialised = true;
            return Ok(FrameEstimate {
                t,
                error_mm: self.estimate.to_array(),
                max_weight: None,
                initialised: true,
                unreliable: false,
                effective_particles: None,
                held: false,
            });
        }
        let mut rng = self.rng.clone();
        self.particles = self.propagated(&mut rng, &axes);
        self.rng = rng;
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
                held: false,
            });
        }
        let norm = suppress_and_normalise(&w);
        self.estimate = match self.cfg.estimate {
            Estimate::Mean => self.particles.iter().zip(&norm).map(|(p, w)| *p * *w).sum(),
            Estimate::Best => self.particles[w.iter().position(|&v| v == max_w).unwrap_or(0)],
        };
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
            held: false,
        })
    }
}

/// A draw from N(0, C) (C = L Lᵀ, `chol` = L) rotated by `axes`.
fn gaussian(rng: &mut rand::rngs::StdRng, chol: &DMat3, axes: &DMat3) -> DVec3 {
    let z = DVec3::new(
        rng.sample(StandardNormal),
        rng.sample(StandardNormal),
        rng.sample(StandardNormal),
    );
    *axes * (*chol * z)
}

/// Rotation camera ← viewing-ray frame: columns (across the ray towards the camera's x,
/// across it towards y, along the ray). A degenerate ray gives the camera axes.
pub fn ray_axes(ray: DVec3) -> DMat3 {
    let z = ray.normalize_or_zero();
    if z == DVec3::ZERO {
        return DMat3::IDENTITY;
    }
    let helper = if z.x.abs() < 0.9 { DVec3::X } else { DVec3::Y };
    let x = (helper - z * helper.dot(z)).normalize();
    let y = z.cross(x);
    DMat3::from_cols(x, y, z)
}

/// Rotation camera ← shaft frame: columns (along the shaft's image direction, across it,
/// along the ray). The shaft's direction is `shaft` less its component along `ray`; where that
/// vanishes (the shaft along the ray, or no shaft) the viewing-ray frame [`ray_axes`].
pub fn shaft_axes(ray: DVec3, shaft: DVec3) -> DMat3 {
    let z = ray.normalize_or_zero();
    let across_ray = shaft - z * shaft.dot(z);
    if z == DVec3::ZERO || across_ray.length() <= 1e-9 * shaft.length() {
        return ray_axes(ray);
    }
    let x = across_ray.normalize();
    DMat3::from_cols(x, z.cross(x), z)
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

    fn dirs(ray: DVec3) -> StepDirections {
        StepDirections {
            ray,
            shaft: DVec3::X,
        }
    }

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
                ..FilterConfig::algorithm1()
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
        let mut f = ParticleFilter::new(FilterConfig::algorithm1()).unwrap();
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
                ..FilterConfig::algorithm1()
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
            ..FilterConfig::algorithm1()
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

    /// Along the ray the spread follows the ray component of C, across it the lateral ones;
    /// the bound holds for every particle; a held frame changes nothing.
    #[test]
    fn viewing_ray_covariance_bound_and_hold() {
        let ray = DVec3::new(0.3, -0.2, 1.0).normalize();
        let mut f = ParticleFilter::new(FilterConfig {
            particles: 2000,
            covariance: DMat3::from_diagonal(DVec3::new(0.2, 0.2, 0.002)),
            covariance_frame: CovarianceFrame::ViewingRay,
            persistence: 1.0,
            max_error_mm: Some(1.0),
            ..FilterConfig::algorithm1()
        })
        .unwrap();
        f.step_on_ray(dirs(ray), |_| unreachable!()).unwrap();
        let n = f.particles().len() as f64;
        let along = (f
            .particles()
            .iter()
            .map(|p| p.dot(ray).powi(2))
            .sum::<f64>()
            / n)
            .sqrt();
        let across = (f
            .particles()
            .iter()
            .map(|p| (*p - ray * p.dot(ray)).length_squared() / 2.0)
            .sum::<f64>()
            / n)
            .sqrt();
        assert!(
            (along - 0.002f64.sqrt()).abs() < 0.15 * 0.002f64.sqrt(),
            "{along}"
        );
        assert!(
            (across - 0.2f64.sqrt()).abs() < 0.1 * 0.2f64.sqrt(),
            "{across}"
        );
        for _ in 0..30 {
            f.step_on_ray(dirs(ray), |ps| Ok(vec![1.0; ps.len()]))
                .unwrap();
        }
        assert!(f.particles().iter().all(|p| p.length() <= 1.0 + 1e-12));
        let (before, parts) = (f.estimate(), f.particles().to_vec());
        let h = f.hold();
        assert!(h.held && h.error_mm == before.to_array());
        assert_eq!(f.particles(), &parts[..]);
        let a = ray_axes(ray);
        assert!((a.transpose() * a - DMat3::IDENTITY)
            .abs()
            .to_cols_array()
            .iter()
            .all(|v| *v < 1e-12));
        assert!(ParticleFilter::new(FilterConfig {
            max_error_mm: Some(0.0),
            ..Default::default()
        })
        .is_err());
    }

    /// The proposal is exactly what the next step scores (none before the first step), and
    /// computing it draws nothing: the step after it is the step without it.
    #[test]
    fn proposal_is_what_the_next_step_scores() {
        let ray = DVec3::new(0.1, 0.2, 1.0);
        let mut f = ParticleFilter::new(FilterConfig {
            particles: 16,
            ..Default::default()
        })
        .unwrap();
        let mut twin = ParticleFilter::new(f.config().clone()).unwrap();
        assert_eq!(f.proposal(dirs(ray)), None);
        for t in 0..6 {
            let want = f.proposal(dirs(ray));
            let w = |ps: &[DVec3]| Ok(ps.iter().map(|p| 1.0 - p.length()).collect());
            let mut seen = None;
            let est = f
                .step_on_ray(dirs(ray), |ps| {
                    seen = Some(ps.to_vec());
                    w(ps)
                })
                .unwrap();
            assert_eq!(seen, want, "frame {t}");
            assert_eq!(est, twin.step_on_ray(dirs(ray), w).unwrap(), "frame {t}");
            assert_eq!(f.particles(), twin.particles());
        }
    }

    /// The shaft frame: its first axis is the shaft less its ray component, its third the ray;
    /// the initial spread along each follows C's diagonal; a shaft along the ray gives the
    /// viewing-ray frame.
    #[test]
    fn shaft_frame_covariance() {
        let ray = DVec3::new(0.2, -0.1, 1.0).normalize();
        let shaft = DVec3::new(0.8, 0.3, -0.5).normalize();
        let a = shaft_axes(ray, shaft);
        assert!((a.transpose() * a - DMat3::IDENTITY)
            .to_cols_array()
            .iter()
            .all(|v| v.abs() < 1e-12));
        let along = (shaft - ray * shaft.dot(ray)).normalize();
        assert!((a.col(0) - along).length() < 1e-12 && (a.col(2) - ray).length() < 1e-12);
        assert_eq!(a.determinant().signum(), 1.0);
        assert_eq!(shaft_axes(ray, ray * 3.0), ray_axes(ray));
        let mut f = ParticleFilter::new(FilterConfig {
            particles: 4000,
            covariance: DMat3::from_diagonal(DVec3::new(0.004, 0.2, 0.01)),
            covariance_frame: CovarianceFrame::Shaft,
            ..FilterConfig::algorithm1()
        })
        .unwrap();
        f.step_on_ray(StepDirections { ray, shaft }, |_| unreachable!())
            .unwrap();
        let n = f.particles().len() as f64;
        let rms =
            |d: DVec3| (f.particles().iter().map(|p| p.dot(d).powi(2)).sum::<f64>() / n).sqrt();
        for (axis, c) in [(a.col(0), 0.004f64), (a.col(1), 0.2), (a.col(2), 0.01)] {
            assert!(
                (rms(axis) - c.sqrt()).abs() < 0.05 * c.sqrt(),
                "{axis:?}: {}",
                rms(axis)
            );
        }
        assert_eq!(
            "shaft".parse::<CovarianceFrame>().unwrap(),
            CovarianceFrame::Shaft
        );
        assert!("sideways".parse::<CovarianceFrame>().is_err());
    }

    /// `Best` outputs exactly the highest-scoring particle, `Mean` the suppressed-weight mean.
    #[test]
    fn best_estimate_is_the_top_particle() {
        let run = |estimate| {
            let mut f = ParticleFilter::new(FilterConfig {
                estimate,
                ..FilterConfig::algorithm1()
            })
            .unwrap();
            f.step(|_| unreachable!()).unwrap();
            let mut seen = Vec::new();
            let score = |p: &DVec3| 1.0 - (*p - DVec3::new(0.3, 0.1, 0.0)).length();
            let est = f
                .step(|ps| {
                    seen = ps.to_vec();
                    Ok(ps.iter().map(score).collect())
                })
                .unwrap();
            let w: Vec<f64> = seen.iter().map(score).collect();
            (DVec3::from_array(est.error_mm), seen, w)
        };
        let (best, ps, w) = run(Estimate::Best);
        let top = (0..w.len()).max_by(|&i, &j| w[i].total_cmp(&w[j])).unwrap();
        assert_eq!(best, ps[top]);
        let (mean, ps, w) = run(Estimate::Mean);
        let norm = suppress_and_normalise(&w);
        let want: DVec3 = ps.iter().zip(&norm).map(|(p, w)| *p * *w).sum();
        assert_eq!(mean, want);
        assert_ne!(mean, best);
        assert_eq!("best".parse::<Estimate>().unwrap(), Estimate::Best);
        assert!("median".parse::<Estimate>().is_err());
    }

    /// A stationary start spreads the first particles by √(C / (1 − ρ²)); it needs ρ < 1.
    #[test]
    fn stationary_start_spread() {
        let rho: f64 = 0.9;
        let mut f = ParticleFilter::new(FilterConfig {
            particles: 4000,
            persistence: rho,
            stationary_start: true,
            ..FilterConfig::algorithm1()
        })
        .unwrap();
        f.step(|_| unreachable!()).unwrap();
        let n = f.particles().len() as f64;
        let rms = (f
            .particles()
            .iter()
            .map(|p| p.length_squared())
            .sum::<f64>()
            / (3.0 * n))
            .sqrt();
        let want = (0.1 / (1.0 - rho * rho)).sqrt();
        assert!((rms - want).abs() < 0.05 * want, "{rms} vs {want}");
        assert!(ParticleFilter::new(FilterConfig {
            stationary_start: true,
            ..FilterConfig::algorithm1()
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
