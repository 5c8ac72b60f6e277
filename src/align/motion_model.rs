//! The motion models fitted between the modalities (seed 001 §3.4.2): rigid and similarity
//! (2 points), affine (3 points) and projective (4 points, normalised DLT), each with its
//! closed-form or least-squares solver, the degenerate-sample test and the reprojection
//! residual.

use crate::align::homography::Homography;
use crate::error::{Error, Result};
use crate::linalg::solve;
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
    let mut ata = [0.0; 9];
    let (mut bx, mut by) = ([0.0; 3], [0.0; 3]);
    for (p, q) in s.iter().zip(&d) {
        let r = [p.0, p.1, 1.0];
        for i in 0..3 {
            for j in 0..3 {
                ata[i * 3 + j] += r[i] * r[j];
            }
            bx[i] += r[i] * q.0;
            by[i] += r[i] * q.1;
        }
    }
    let err = || Error::Invalid("fit affine: singular normal equations (degenerate points)".into());
    let x = solve(3, &ata, &bx).ok_or_else(err)?;
    let y = solve(3, &ata, &by).ok_or_else(err)?;
    let a = Homography {
        m: [[x[0], x[1], x[2]], [y[0], y[1], y[2]], [0.0, 0.0, 1.0]],
    };
    Ok(nd.inverse()?.compose(&a).compose(&ns).normalized())
}

/// Normalised DLT with `h33 = 1`: exact for 4 points, least squares beyond.
fn fit_homography(src: &[Point], dst: &[Point]) -> Result<Homography> {
    let (ns, nd) = (normalizer(src), normalizer(dst));
    let (s, d) = (apply_all(&ns, src), apply_all(&nd, dst));
    let mut ata = [0.0; 64];
    let mut atb = [0.0; 8];
    for (p, q) in s.iter().zip(&d) {
        let (x, y, u, v) = (p.0, p.1, q.0, q.1);
        let rows = [
            ([x, y, 1.0, 0.0, 0.0, 0.0, -u * x, -u * y], u),
            ([0.0, 0.0, 0.0, x, y, 1.0, -v * x, -v * y], v),
        ];
        for (r, b) in rows {
            for i in 0..8 {
                for j in 0..8 {
                    ata[i * 8 + j] += r[i] * r[j];
                }
                atb[i] += r[i] * b;
            }
        }
    }
    let h = solve(8, &ata, &atb).ok_or_else(|| {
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
