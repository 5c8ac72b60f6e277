//! Robust model fitting (seed 001 §3.4.2): our own RANSAC with closed-form minimal solvers for
//! rigid and similarity (2 points), affine (3 points) and projective (4 points, normalised DLT)
//! models, degenerate (collinear / coincident) samples rejected, the inlier threshold in pixels,
//! and a final least-squares refit on the inliers.

use crate::align::homography::Homography;
use crate::error::{Error, Result};
use rand::{Rng, SeedableRng};
use serde::{Deserialize, Serialize};

/// A point correspondence source → destination, pixels.
pub type Point = (f64, f64);

/// The transformation family estimated from correspondences.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Model {
    /// Rotation + translation (3 DoF).
    Rigid,
    /// Scale + rotation + translation (4 DoF), eq. (3.9).
    Similarity,
    /// General affine (6 DoF).
    Affine,
    /// General projective (8 DoF).
    Homography,
}

impl Model {
    /// Points in a minimal sample.
    pub fn sample_size(self) -> usize {
        match self {
            Model::Rigid | Model::Similarity => 2,
            Model::Affine => 3,
            Model::Homography => 4,
        }
    }

    /// Lower-case name.
    pub fn name(self) -> &'static str {
        match self {
            Model::Rigid => "rigid",
            Model::Similarity => "similarity",
            Model::Affine => "affine",
            Model::Homography => "homography",
        }
    }
}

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

fn centroid(p: &[Point]) -> Point {
    let n = p.len() as f64;
    let (sx, sy) = p.iter().fold((0.0, 0.0), |(a, b), q| (a + q.0, b + q.1));
    (sx / n, sy / n)
}

/// Twice the signed area of a triangle.
fn area2(a: Point, b: Point, c: Point) -> f64 {
    (b.0 - a.0) * (c.1 - a.1) - (b.1 - a.1) * (c.0 - a.0)
}

/// Whether `pts` cannot determine `model`: coincident points for the 2-point models; for
/// affine, all points (nearly) collinear (the largest triangle's doubled area below
/// `1e-3·spread²`, spread = largest pairwise distance); for a minimal projective sample, any
/// 3 of the 4 points collinear.
pub fn is_degenerate(model: Model, pts: &[Point]) -> bool {
    if pts.len() < model.sample_size() {
        return true;
    }
    let spread = pts
        .iter()
        .flat_map(|a| pts.iter().map(move |b| (a.0 - b.0).hypot(a.1 - b.1)))
        .fold(0.0, f64::max);
    if spread < 1e-6 {
        return true;
    }
    match model {
        Model::Rigid | Model::Similarity => false,
        Model::Affine | Model::Homography => {
            // collinearity: the largest triangle must not be flat
            let n = pts.len().min(64);
            let tol = 1e-3 * spread * spread;
            if model == Model::Homography && pts.len() == 4 {
                // a minimal projective sample needs every triple non-collinear
                return (0..4).any(|skip| {
                    let t: Vec<Point> = (0..4).filter(|&i| i != skip).map(|i| pts[i]).collect();
                    area2(t[0], t[1], t[2]).abs() < tol
                });
            }
            let mut best: f64 = 0.0;
            for i in 0..n {
                for j in i + 1..n {
                    for k in j + 1..n {
                        best = best.max(area2(pts[i], pts[j], pts[k]).abs());
                    }
                }
            }
            best < tol
        }
    }
}

/// Least-squares (or exact, for a minimal sample) fit of `model` mapping `src` onto `dst`.
/// Errors on size mismatch, too few or degenerate points.
pub fn fit_model(model: Model, src: &[Point], dst: &[Point]) -> Result<Homography> {
    if src.len() != dst.len() {
        return Err(Error::Shape(format!(
            "fit {}: {} source but {} destination points",
            model.name(),
            src.len(),
            dst.len()
        )));
    }
    if src.len() < model.sample_size() {
        return Err(Error::Invalid(format!(
            "fit {}: needs at least {} correspondences, got {}",
            model.name(),
            model.sample_size(),
            src.len()
        )));
    }
    if src
        .iter()
        .chain(dst)
        .any(|p| !(p.0.is_finite() && p.1.is_finite()))
    {
        return Err(Error::Invalid(format!(
            "fit {}: non-finite point",
            model.name()
        )));
    }
    if is_degenerate(model, src) || is_degenerate(model, dst) {
        return Err(Error::Invalid(format!(
            "fit {}: degenerate point configuration (coincident or collinear points)",
            model.name()
        )));
    }
    let h = match model {
        Model::Rigid | Model::Similarity => fit_similarity(src, dst, model == Model::Similarity),
        Model::Affine => fit_affine(src, dst)?,
        Model::Homography => fit_homography(src, dst)?,
    };
    if !h.is_finite() {
        return Err(Error::Invalid(format!(
            "fit {}: non-finite solution",
            model.name()
        )));
    }
    Ok(h)
}

/// Closed-form least squares for `q ≈ s·R·p + t` (Umeyama in 2-D); `with_scale = false` fixes
/// `s = 1` (rigid).
fn fit_similarity(src: &[Point], dst: &[Point], with_scale: bool) -> Homography {
    let (ps, qs) = (centroid(src), centroid(dst));
    let (mut a, mut b, mut n2) = (0.0, 0.0, 0.0);
    for (p, q) in src.iter().zip(dst) {
        let (px, py) = (p.0 - ps.0, p.1 - ps.1);
        let (qx, qy) = (q.0 - qs.0, q.1 - qs.1);
        a += px * qx + py * qy;
        b += px * qy - py * qx;
        n2 += px * px + py * py;
    }
    let (ca, sb) = if with_scale {
        (a / n2, b / n2)
    } else {
        let th = b.atan2(a);
        (th.cos(), th.sin())
    };
    Homography {
        m: [
            [ca, -sb, qs.0 - ca * ps.0 + sb * ps.1],
            [sb, ca, qs.1 - sb * ps.0 - ca * ps.1],
            [0.0, 0.0, 1.0],
        ],
    }
}

/// Solves the small dense system `a·x = b` by Gaussian elimination with partial pivoting.
fn solve(mut a: Vec<Vec<f64>>, mut b: Vec<f64>) -> Option<Vec<f64>> {
    let n = b.len();
    let scale = a
        .iter()
        .flatten()
        .fold(0.0f64, |m, v| m.max(v.abs()))
        .max(1e-300);
    for c in 0..n {
        let p = (c..n).max_by(|&i, &j| a[i][c].abs().total_cmp(&a[j][c].abs()))?;
        if a[p][c].abs() < 1e-12 * scale {
            return None;
        }
        a.swap(c, p);
        b.swap(c, p);
        for r in c + 1..n {
            let f = a[r][c] / a[c][c];
            if f != 0.0 {
                let pivot_row = a[c].clone();
                for (x, p) in a[r][c..].iter_mut().zip(&pivot_row[c..]) {
                    *x -= f * p;
                }
                b[r] -= f * b[c];
            }
        }
    }
    let mut x = vec![0.0; n];
    for r in (0..n).rev() {
        let s: f64 = (r + 1..n).map(|k| a[r][k] * x[k]).sum();
        x[r] = (b[r] - s) / a[r][r];
    }
    Some(x)
}

/// Hartley normalisation: translate to the centroid, scale to mean distance √2.
fn normalizer(p: &[Point]) -> Homography {
    let c = centroid(p);
    let d = p.iter().map(|q| (q.0 - c.0).hypot(q.1 - c.1)).sum::<f64>() / p.len() as f64;
    let s = if d > 0.0 {
        std::f64::consts::SQRT_2 / d
    } else {
        1.0
    };
    Homography {
        m: [[s, 0.0, -s * c.0], [0.0, s, -s * c.1], [0.0, 0.0, 1.0]],
    }
}

fn apply_all(h: &Homography, p: &[Point]) -> Vec<Point> {
    p.iter()
        .map(|q| h.apply(q.0, q.1).unwrap_or((f64::NAN, f64::NAN)))
        .collect()
}

/// Least-squares affine fit on normalised points (normal equations, 3×3 per output row).
fn fit_affine(src: &[Point], dst: &[Point]) -> Result<Homography> {
    let (ns, nd) = (normalizer(src), normalizer(dst));
    let (s, d) = (apply_all(&ns, src), apply_all(&nd, dst));
    let mut ata = vec![vec![0.0; 3]; 3];
    let (mut bx, mut by) = (vec![0.0; 3], vec![0.0; 3]);
    for (p, q) in s.iter().zip(&d) {
        let r = [p.0, p.1, 1.0];
        for i in 0..3 {
            for j in 0..3 {
                ata[i][j] += r[i] * r[j];
            }
            bx[i] += r[i] * q.0;
            by[i] += r[i] * q.1;
        }
    }
    let err = || Error::Invalid("fit affine: singular normal equations (degenerate points)".into());
    let x = solve(ata.clone(), bx).ok_or_else(err)?;
    let y = solve(ata, by).ok_or_else(err)?;
    let a = Homography {
        m: [[x[0], x[1], x[2]], [y[0], y[1], y[2]], [0.0, 0.0, 1.0]],
    };
    Ok(nd.inverse()?.compose(&a).compose(&ns).normalized())
}

/// Normalised DLT with `h33 = 1`: exact for 4 points, least squares beyond.
fn fit_homography(src: &[Point], dst: &[Point]) -> Result<Homography> {
    let (ns, nd) = (normalizer(src), normalizer(dst));
    let (s, d) = (apply_all(&ns, src), apply_all(&nd, dst));
    let mut ata = vec![vec![0.0; 8]; 8];
    let mut atb = vec![0.0; 8];
    for (p, q) in s.iter().zip(&d) {
        let (x, y, u, v) = (p.0, p.1, q.0, q.1);
        let rows = [
            ([x, y, 1.0, 0.0, 0.0, 0.0, -u * x, -u * y], u),
            ([0.0, 0.0, 0.0, x, y, 1.0, -v * x, -v * y], v),
        ];
        for (r, b) in rows {
            for i in 0..8 {
                for j in 0..8 {
                    ata[i][j] += r[i] * r[j];
                }
                atb[i] += r[i] * b;
            }
        }
    }
    let h = solve(ata, atb).ok_or_else(|| {
        Error::Invalid("fit homography: singular DLT system (degenerate points)".into())
    })?;
    let hn = Homography {
        m: [[h[0], h[1], h[2]], [h[3], h[4], h[5]], [h[6], h[7], 1.0]],
    };
    Ok(nd.inverse()?.compose(&hn).compose(&ns).normalized())
}

/// Reprojection error of one correspondence under `h`.
#[inline]
pub fn residual(h: &Homography, p: Point, q: Point) -> f64 {
    match h.apply(p.0, p.1) {
        Some(r) => (r.0 - q.0).hypot(r.1 - q.1),
        None => f64::INFINITY,
    }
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
