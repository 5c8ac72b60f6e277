//! The robust fit of a motion model to direction-weighted correspondences (seed 001 §3.4, the
//! trip accumulation of §3.4.2 end / §3.6): minimises `Σ w_i·r_iᵀ Ω_i r_i`, a Tukey-weighted
//! generalised least squares in which a line-like constraint (`Ω ≈ n·nᵀ`) fixes only its normal
//! direction, so constraints from many frames together determine every parameter.

use crate::align::homography::Homography;
use crate::align::motion_model::{Model, Point};
use crate::error::{Error, Result};
use crate::linalg::{inverse_spd, solve_spd};
use serde::{Deserialize, Serialize};

/// A correspondence with a direction-dependent weight: source (pre-aligned RGB) and
/// destination (thermal) pixels, the information matrix `Ω = [[a, b], [b, c]]` (largest
/// eigenvalue 1: residuals are in pixels along the best-determined direction; a line-like patch
/// has `Ω ≈ n·nᵀ`), and a scalar weight in `(0, 1]`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Constraint {
    /// Source point (pre-aligned RGB pixels, thermal frame).
    pub src: Point,
    /// Destination point (thermal pixels).
    pub dst: Point,
    /// `[a, b, c]` of the symmetric information matrix `[[a, b], [b, c]]`.
    pub info: [f64; 3],
    /// Scalar weight (the correlation peak for patches, 1 for point features).
    pub weight: f64,
}

impl Constraint {
    /// A point correspondence determined equally in every direction (`Ω = I`, weight 1).
    pub fn point(src: Point, dst: Point) -> Self {
        Constraint {
            src,
            dst,
            info: [1.0, 0.0, 1.0],
            weight: 1.0,
        }
    }

    /// `sqrt(rᵀ Ω r)` for the residual of `h`: pixels along the determined direction(s).
    pub fn residual(&self, h: &Homography) -> f64 {
        match h.apply(self.src.0, self.src.1) {
            Some((x, y)) => {
                let (rx, ry) = (x - self.dst.0, y - self.dst.1);
                let [a, b, c] = self.info;
                (a * rx * rx + 2.0 * b * rx * ry + c * ry * ry)
                    .max(0.0)
                    .sqrt()
            }
            None => f64::INFINITY,
        }
    }

    /// Whether the constraint is (nearly) isotropic: smallest eigenvalue of `Ω` ≥ 0.5.
    pub fn is_pointlike(&self) -> bool {
        eig2(self.info).1 >= 0.5
    }
}

/// Eigenvalues (largest, smallest) and the unit eigenvector of the largest of `[[a,b],[b,c]]`.
pub(crate) fn eig2([a, b, c]: [f64; 3]) -> (f64, f64, (f64, f64)) {
    let m = 0.5 * (a + c);
    let d = (0.25 * (a - c) * (a - c) + b * b).sqrt();
    let (l1, l2) = (m + d, m - d);
    let v = if b.abs() > 1e-15 {
        let (x, y) = (b, l1 - a);
        let n = x.hypot(y);
        (x / n, y / n)
    } else if a >= c {
        (1.0, 0.0)
    } else {
        (0.0, 1.0)
    };
    (l1, l2, v)
}

/// The result of a robust constraint fit.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ConstraintFit {
    /// Source → destination map.
    pub homography: Homography,
    /// Inlier flag per constraint (residual below the final Tukey cut-off).
    pub inliers: Vec<bool>,
    /// Number of inliers.
    pub n_inliers: usize,
    /// Weighted RMS residual of the inliers, pixels.
    pub rms_px: f64,
    /// Predicted standard error of the mapped image corners (mean over the four corners of the
    /// `width × height` frame), pixels, from the posterior covariance `(N/σ² + I/σ_p²)⁻¹`
    /// (data information with the residual variance σ², and the prior): about σ_p, or
    /// unbounded without a prior, where the constraints leave a parameter undetermined.
    pub corner_sigma_px: f64,
}

/// Parameters of the linear model families in normalised coordinates.
pub(crate) fn n_params(model: Model) -> usize {
    match model {
        Model::Rigid | Model::Similarity => 4,
        Model::Affine | Model::Homography => 6,
    }
}

/// Jacobian rows (x and y) of the model at normalised point `(u, v)`; the model maps
/// `(u, v) ↦ J·θ`.
fn jac(model: Model, u: f64, v: f64) -> ([f64; 6], [f64; 6]) {
    match model {
        Model::Rigid | Model::Similarity => {
            ([u, -v, 1.0, 0.0, 0.0, 0.0], [v, u, 0.0, 1.0, 0.0, 0.0])
        }
        Model::Affine | Model::Homography => {
            ([u, v, 1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, u, v, 1.0])
        }
    }
}

/// The parameters of the identity map.
fn identity_params(model: Model) -> [f64; 6] {
    match model {
        Model::Rigid | Model::Similarity => [1.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        Model::Affine | Model::Homography => [1.0, 0.0, 0.0, 0.0, 1.0, 0.0],
    }
}

/// The leading `n × n` block of `a`, row-major.
fn leading_block(a: &[[f64; 6]; 6], n: usize) -> Vec<f64> {
    a[..n]
        .iter()
        .flat_map(|row| row[..n].iter().copied())
        .collect()
}

/// Normalisation of a frame: centre and half-diagonal.
struct Frame {
    cx: f64,
    cy: f64,
    s: f64,
}

impl Frame {
    fn new(width: usize, height: usize) -> Self {
        let (w, h) = ((width.max(2) - 1) as f64, (height.max(2) - 1) as f64);
        Frame {
            cx: w / 2.0,
            cy: h / 2.0,
            s: 0.5 * w.hypot(h),
        }
    }
    fn to(&self, p: Point) -> Point {
        ((p.0 - self.cx) / self.s, (p.1 - self.cy) / self.s)
    }
    /// The pixel homography of normalised-coordinate parameters `θ`.
    fn homography(&self, model: Model, t: &[f64; 6]) -> Homography {
        let (m00, m01, t0, m10, m11, t1) = match model {
            Model::Rigid | Model::Similarity => (t[0], -t[1], t[2], t[1], t[0], t[3]),
            Model::Affine | Model::Homography => (t[0], t[1], t[2], t[3], t[4], t[5]),
        };
        // q = c + s·(M·(p − c)/s + t) = M·p + (c − M·c + s·t)
        Homography {
            m: [
                [
                    m00,
                    m01,
                    self.cx - m00 * self.cx - m01 * self.cy + self.s * t0,
                ],
                [
                    m10,
                    m11,
                    self.cy - m10 * self.cx - m11 * self.cy + self.s * t1,
                ],
                [0.0, 0.0, 1.0],
            ],
        }
    }
    /// Normalised-coordinate parameters of an (affine part of a) pixel homography.
    fn params(&self, model: Model, h: &Homography) -> [f64; 6] {
        let h = h.normalized();
        let m = &h.m;
        let (cx, cy, s) = (self.cx, self.cy, self.s);
        let t0 = (m[0][2] - cx + m[0][0] * cx + m[0][1] * cy) / s;
        let t1 = (m[1][2] - cy + m[1][0] * cx + m[1][1] * cy) / s;
        match model {
            Model::Rigid | Model::Similarity => [
                0.5 * (m[0][0] + m[1][1]),
                0.5 * (m[1][0] - m[0][1]),
                t0,
                t1,
                0.0,
                0.0,
            ],
            Model::Affine | Model::Homography => [m[0][0], m[0][1], t0, m[1][0], m[1][1], t1],
        }
    }
}

/// Robust generalised least-squares fit of `model` to direction-weighted constraints: iterated
/// reweighting with Tukey's biweight on `sqrt(rᵀΩr)`, the cut-off shrinking 4c → 2c → c
/// (`c = threshold_px`) from the start `init`. A Gaussian prior towards the identity keeps
/// parameters that no constraint determines at the pre-alignment (§3.4: the residual after
/// pre-alignment is small): `prior_sigma_px = Some(σ_p)` weighs a parameter change that moves
/// the frame's corners by σ_p pixels like one unit-weight constraint off by one pixel (a MAP
/// estimate); `None` leaves only a negligible ridge (10⁻⁶ of the total weight). `Homography` is fitted in the affine
/// family and `Rigid` as a similarity whose scale is then set to 1 (the residual after
/// pre-alignment being affine, §3.4). `(width, height)` is the frame whose corners the
/// reported uncertainty refers to.
#[allow(clippy::needless_range_loop)] // normal equations by index
pub fn fit_constraints(
    model: Model,
    cons: &[Constraint],
    init: &Homography,
    threshold_px: f64,
    prior_sigma_px: Option<f64>,
    width: usize,
    height: usize,
) -> Result<ConstraintFit> {
    let np = n_params(model);
    if cons.len() * 2 < np {
        return Err(Error::Invalid(format!(
            "constraint fit {}: needs at least {} constraints, got {}",
            model.name(),
            np.div_ceil(2),
            cons.len()
        )));
    }
    if !(threshold_px.is_finite() && threshold_px > 0.0) {
        return Err(Error::Invalid(format!(
            "constraint fit: threshold {threshold_px} px must be positive"
        )));
    }
    let fr = Frame::new(width, height);
    let id = identity_params(model);
    let mut theta = fr.params(model, init);
    let norm: Vec<(Point, Point)> = cons.iter().map(|c| (fr.to(c.src), fr.to(c.dst))).collect();
    let mut normal = [[0.0; 6]; 6];
    let mut wts = vec![0.0; cons.len()];
    let mut h = fr.homography(model, &theta);
    for &cut in &[4.0 * threshold_px, 2.0 * threshold_px, threshold_px] {
        for _ in 0..6 {
            let mut a = [[0.0; 6]; 6];
            let mut b = [0.0; 6];
            let mut total = 0.0;
            for (i, (c, (p, q))) in cons.iter().zip(&norm).enumerate() {
                let d = c.residual(&h);
                let w = if d < cut {
                    let t = 1.0 - (d / cut).powi(2);
                    c.weight * t * t
                } else {
                    0.0
                };
                wts[i] = w;
                if w <= 0.0 {
                    continue;
                }
                total += w;
                let (jx, jy) = jac(model, p.0, p.1);
                let [oa, ob, oc] = c.info;
                // Ω·J rows
                for r in 0..np {
                    let ox = oa * jx[r] + ob * jy[r];
                    let oy = ob * jx[r] + oc * jy[r];
                    for s in 0..=r {
                        a[r][s] += w * (ox * jx[s] + oy * jy[s]);
                    }
                    b[r] += w * (ox * q.0 + oy * q.1);
                }
            }
            if total <= 0.0 {
                return Err(Error::Invalid(
                    "constraint fit: no constraint within the cut-off of the start".into(),
                ));
            }
            let lambda = match prior_sigma_px {
                Some(sp) if sp > 0.0 => 1.0 / (sp * sp),
                _ => 1e-6 * total,
            };
            for r in 0..np {
                for s in 0..r {
                    a[s][r] = a[r][s];
                }
                a[r][r] += lambda;
                b[r] += lambda * id[r];
            }
            let Some(solved) = solve_spd(np, &leading_block(&a, np), &b[..np]) else {
                return Err(Error::Invalid(
                    "constraint fit: singular normal equations".into(),
                ));
            };
            let mut next = [0.0; 6];
            next[..np].copy_from_slice(&solved);
            let moved = (0..np)
                .map(|r| (next[r] - theta[r]).abs())
                .fold(0.0, f64::max);
            theta = next;
            normal = a;
            for r in 0..np {
                normal[r][r] -= lambda; // the data part only
            }
            h = fr.homography(model, &theta);
            if moved * fr.s < 1e-4 {
                break;
            }
        }
    }
    if model == Model::Rigid {
        let sc = theta[0].hypot(theta[1]);
        if sc > 0.0 {
            theta[0] /= sc;
            theta[1] /= sc;
        }
        h = fr.homography(model, &theta);
    }
    // final inliers and the residual scale at the final cut-off
    let mut inliers = vec![false; cons.len()];
    let (mut sw, mut swd2, mut n_in) = (0.0, 0.0, 0usize);
    for (i, c) in cons.iter().enumerate() {
        let d = c.residual(&h);
        if d < threshold_px {
            inliers[i] = true;
            n_in += 1;
            sw += wts[i];
            swd2 += wts[i] * d * d;
        }
    }
    let rms = if sw > 0.0 { (swd2 / sw).sqrt() } else { 0.0 };
    // posterior covariance in pixels: information N/σ² from the data (σ² from the weighted
    // residuals, floored at (0.1 px)²) plus 1/σ_p² from the prior, so that a parameter the
    // data leave undetermined keeps the prior's σ_p (and no prior: unbounded)
    let dof = (n_in as f64 - np as f64 / 2.0).max(1.0);
    let sigma2 = if sw > 0.0 {
        (swd2 / sw * n_in as f64 / dof).max(0.01)
    } else {
        f64::INFINITY
    };
    let prior_info = match prior_sigma_px {
        Some(sp) if sp > 0.0 => 1.0 / (sp * sp),
        _ => 1e-12,
    };
    let mut post = [[0.0; 6]; 6];
    for r in 0..np {
        for c in 0..np {
            post[r][c] = normal[r][c] / sigma2;
        }
        post[r][r] += prior_info;
    }
    let corner_sigma_px = match inverse_spd(np, &leading_block(&post, np)) {
        Some(cov) => {
            let (w, hh) = ((width.max(2) - 1) as f64, (height.max(2) - 1) as f64);
            let corners = [(0.0, 0.0), (w, 0.0), (w, hh), (0.0, hh)];
            corners
                .iter()
                .map(|&p| {
                    let (u, v) = fr.to(p);
                    let (jx, jy) = jac(model, u, v);
                    let mut var = 0.0;
                    for r in 0..np {
                        for s in 0..np {
                            var += (jx[r] * jx[s] + jy[r] * jy[s]) * cov[r * np + s];
                        }
                    }
                    var.max(0.0).sqrt()
                })
                .sum::<f64>()
                / 4.0
        }
        None => f64::INFINITY,
    };
    Ok(ConstraintFit {
        homography: h,
        inliers,
        n_inliers: n_in,
        rms_px: rms,
        corner_sigma_px,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn constraint_fit_recovers_an_affine_from_line_constraints() {
        let truth = Homography::similarity_about(1.01, 0.8, 80.0, 64.0, 1.5, -2.0);
        let mut cons = Vec::new();
        // horizontal and vertical line constraints at many places, plus gross outliers
        for i in 0..400 {
            let p = ((i * 37 % 160) as f64, (i * 53 % 128) as f64);
            let q = truth.apply(p.0, p.1).unwrap();
            let ang = (i as f64) * 0.7;
            let n = (ang.cos(), ang.sin());
            // slide the destination along the line (unobservable)
            let slide = if i % 2 == 0 { 3.0 } else { -2.0 };
            let mut dst = (q.0 - n.1 * slide, q.1 + n.0 * slide);
            if i % 10 == 0 {
                dst.0 += 9.0;
                dst.1 -= 7.0;
            }
            cons.push(Constraint {
                src: p,
                dst,
                info: [n.0 * n.0, n.0 * n.1, n.1 * n.1],
                weight: 1.0,
            });
        }
        // an unregularised affine fit over the 160×128 frame, from the identity
        let affine_fit = |cons: &[Constraint]| {
            fit_constraints(
                Model::Affine,
                cons,
                &Homography::identity(),
                1.0,
                None,
                160,
                128,
            )
            .unwrap()
        };
        let fit = affine_fit(&cons);
        let e = fit.homography.mean_corner_error(&truth, 160, 128);
        assert!(e < 0.01, "corner error {e}");
        assert!(
            fit.n_inliers >= 355 && fit.n_inliers <= 365,
            "{}",
            fit.n_inliers
        );
        assert!(fit.corner_sigma_px < 0.05, "{}", fit.corner_sigma_px);
        // only horizontal lines: x is undetermined and stays at the prior, with a large sigma
        let horiz: Vec<Constraint> = (0..200)
            .map(|i| {
                let p = ((i * 37 % 160) as f64, (i * 53 % 128) as f64);
                let q = truth.apply(p.0, p.1).unwrap();
                Constraint {
                    src: p,
                    dst: (q.0 + 5.0, q.1),
                    info: [0.0, 0.0, 1.0],
                    weight: 1.0,
                }
            })
            .collect();
        let fit = affine_fit(&horiz);
        assert!(fit.corner_sigma_px.is_finite());
        let (_, y) = fit.homography.apply(10.0, 100.0).unwrap();
        assert!((y - truth.apply(10.0, 100.0).unwrap().1).abs() < 1e-3);
    }
}
