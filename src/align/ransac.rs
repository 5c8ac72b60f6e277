//! Robust model fitting (seed 001 §3.4.2): our own RANSAC over the minimal solvers of
//! [`crate::align::motion_model`], degenerate (collinear / coincident) samples rejected, the
//! inlier threshold in pixels, and a final least-squares refit on the inliers.

use crate::align::homography::Homography;
use crate::align::motion_model::{fit_model, residual, Model, Point};
use crate::error::{Error, Result};
use rand::{Rng, SeedableRng};
use serde::{Deserialize, Serialize};

/// Options of [`ransac`].
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct RansacOptions {
    /// Model family.
    pub model: Model,
    /// A correspondence is an inlier when its reprojection error is below this, pixels.
    pub threshold_px: f64,
    /// Upper bound on hypotheses.
    pub max_iterations: usize,
    /// Stop once this probability of having drawn an all-inlier sample is reached.
    pub confidence: f64,
    /// Seed of the sampler.
    pub seed: u64,
}

impl Default for RansacOptions {
    fn default() -> Self {
        RansacOptions {
            model: Model::Affine,
            threshold_px: 2.0,
            max_iterations: 5000,
            confidence: 0.9999,
            seed: 0,
        }
    }
}

/// The result of [`ransac`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RansacResult {
    /// Source → destination map refitted on all inliers.
    pub homography: Homography,
    /// Inlier flag per correspondence.
    pub inliers: Vec<bool>,
    /// Number of inliers.
    pub n_inliers: usize,
    /// RMS reprojection error over the inliers, pixels.
    pub rms_px: f64,
    /// Hypotheses evaluated.
    pub iterations: usize,
}

/// RANSAC over correspondences `src[i] → dst[i]`: seeded minimal samples (degenerate ones
/// redrawn), support counted with `threshold_px`, adaptive stopping at `confidence`, then
/// iterated least-squares refits on the inliers.
pub fn ransac(src: &[Point], dst: &[Point], opts: &RansacOptions) -> Result<RansacResult> {
    let k = opts.model.sample_size();
    if src.len() != dst.len() {
        return Err(Error::Shape(format!(
            "ransac: {} source but {} destination points",
            src.len(),
            dst.len()
        )));
    }
    if src.len() < k {
        return Err(Error::Invalid(format!(
            "ransac {}: needs at least {k} correspondences, got {}",
            opts.model.name(),
            src.len()
        )));
    }
    if !(opts.threshold_px > 0.0 && opts.threshold_px.is_finite()) {
        return Err(Error::Invalid(format!(
            "ransac: threshold {} px must be positive",
            opts.threshold_px
        )));
    }
    let n = src.len();
    let mut rng = rand::rngs::StdRng::seed_from_u64(opts.seed);
    let mut best: Option<(usize, f64, Homography)> = None;
    let mut needed = opts.max_iterations;
    let mut it = 0;
    let mut degenerate_draws = 0usize;
    let mut idx = vec![0usize; k];
    while it < needed.min(opts.max_iterations) {
        // draw k distinct indices
        for i in 0..k {
            loop {
                let c = rng.random_range(0..n);
                if !idx[..i].contains(&c) {
                    idx[i] = c;
                    break;
                }
            }
        }
        let s: Vec<Point> = idx.iter().map(|&i| src[i]).collect();
        let d: Vec<Point> = idx.iter().map(|&i| dst[i]).collect();
        let h = match fit_model(opts.model, &s, &d) {
            Ok(h) => h,
            Err(_) => {
                degenerate_draws += 1;
                if degenerate_draws > 50 * opts.max_iterations.max(1) {
                    break;
                }
                continue;
            }
        };
        it += 1;
        let (mut cnt, mut cost) = (0usize, 0.0);
        for (p, q) in src.iter().zip(dst) {
            let r = residual(&h, *p, *q);
            if r < opts.threshold_px {
                cnt += 1;
                cost += r * r;
            }
        }
        let better = match &best {
            None => cnt >= k,
            Some((bc, bcost, _)) => cnt > *bc || (cnt == *bc && cost < *bcost),
        };
        if better {
            best = Some((cnt, cost, h));
            let w = cnt as f64 / n as f64;
            let p_good = w.powi(k as i32);
            needed = if p_good >= 1.0 - 1e-12 {
                it
            } else if p_good <= 0.0 {
                opts.max_iterations
            } else {
                ((1.0 - opts.confidence).ln() / (1.0 - p_good).ln()).ceil() as usize
            };
        }
    }
    let Some((_, _, mut h)) = best else {
        return Err(Error::Invalid(format!(
            "ransac {}: every sample was degenerate (collinear or coincident points)",
            opts.model.name()
        )));
    };
    let mut inliers = vec![false; n];
    for _ in 0..5 {
        for (i, f) in inliers.iter_mut().enumerate() {
            *f = residual(&h, src[i], dst[i]) < opts.threshold_px;
        }
        let s: Vec<Point> = (0..n).filter(|&i| inliers[i]).map(|i| src[i]).collect();
        let d: Vec<Point> = (0..n).filter(|&i| inliers[i]).map(|i| dst[i]).collect();
        match fit_model(opts.model, &s, &d) {
            Ok(r) => {
                let change = r.mean_corner_error(&h, 256, 256);
                h = r;
                if change < 1e-6 {
                    break;
                }
            }
            Err(_) => break,
        }
    }
    for (i, f) in inliers.iter_mut().enumerate() {
        *f = residual(&h, src[i], dst[i]) < opts.threshold_px;
    }
    let n_inliers = inliers.iter().filter(|&&b| b).count();
    let rms = ((0..n)
        .filter(|&i| inliers[i])
        .map(|i| residual(&h, src[i], dst[i]).powi(2))
        .sum::<f64>()
        / n_inliers.max(1) as f64)
        .sqrt();
    Ok(RansacResult {
        homography: h,
        inliers,
        n_inliers,
        rms_px: rms,
        iterations: it,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::align::motion_model::is_degenerate;

    #[test]
    fn minimal_solvers_are_exact() {
        let truth = [
            (
                Model::Rigid,
                Homography::similarity_about(1.0, 7.0, 10.0, 20.0, 3.0, -2.0),
            ),
            (
                Model::Similarity,
                Homography::similarity_about(1.2, -5.0, 0.0, 0.0, 1.0, 4.0),
            ),
            (
                Model::Affine,
                Homography {
                    m: [[1.1, 0.05, 3.0], [-0.02, 0.95, -1.0], [0.0, 0.0, 1.0]],
                },
            ),
            (
                Model::Homography,
                Homography {
                    m: [[1.02, 0.03, 5.0], [-0.01, 0.98, 2.0], [1e-4, -2e-4, 1.0]],
                },
            ),
        ];
        let pts = [(10.0, 12.0), (200.0, 30.0), (180.0, 150.0), (25.0, 170.0)];
        for (model, h) in truth {
            let k = model.sample_size();
            let dst: Vec<Point> = pts[..k]
                .iter()
                .map(|p| h.apply(p.0, p.1).unwrap())
                .collect();
            let e = fit_model(model, &pts[..k], &dst).unwrap();
            assert!(e.mean_corner_error(&h, 256, 256) < 1e-6, "{model:?}");
        }
    }

    #[test]
    fn collinear_samples_are_rejected() {
        let line = [(0.0, 0.0), (10.0, 10.0), (20.0, 20.0), (30.0, 30.0)];
        for model in [Model::Affine, Model::Homography] {
            let e = fit_model(model, &line, &line).unwrap_err().to_string();
            assert!(e.contains("degenerate"), "{e}");
            let e = ransac(
                &line,
                &line,
                &RansacOptions {
                    model,
                    ..Default::default()
                },
            )
            .unwrap_err()
            .to_string();
            assert!(e.contains("degenerate"), "{e}");
        }
        let same = [(5.0, 5.0), (5.0, 5.0)];
        assert!(fit_model(Model::Similarity, &same, &same).is_err());
        assert!(is_degenerate(
            Model::Homography,
            &[(0.0, 0.0), (100.0, 0.0), (50.0, 0.0), (30.0, 80.0)]
        ));
    }
}
