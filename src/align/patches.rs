//! Cross-modal correspondences from local patch correlation of gradient orientation (seed 001
//! §3.4, a correspondence source for the trip accumulation of §3.4.2 end / §3.6).
//!
//! Descriptor matching needs the two modalities to look alike locally; RGB and thermal rarely
//! do (the contrast of an edge may have either sign, textures differ, a night RGB image is
//! mostly noise). What they share is *where* the edges are and how they are oriented. So each
//! image is turned into a contrast-sign invariant, noise-normalised orientation field
//!
//! ```text
//! D(x) = (g_x² − g_y², 2·g_x·g_y) / (|g| · sqrt(G_ρ * |g|² + ε²)),   g = ∇(G_σ * I),   ε = k·σ_g,
//! ```
//!
//! the doubled-angle gradient (so `g` and `−g` agree) divided by the local RMS gradient (over a
//! Gaussian window ρ = 3σ) with a noise floor: its magnitude is ≈ `|g| / RMS_local` where the
//! structure is well above the noise, whatever its contrast in either modality, and ≈ 0 in flat
//! or noise-only regions. `σ_g` is the
//! gradient noise predicted from the pixel noise `σ_n` (estimated per image with Immerkær's
//! Laplacian-difference operator, median form) for a Gaussian derivative:
//! `σ_g = σ_n / (√(8π)·σ²)`.
//!
//! The pre-aligned RGB field is correlated with the thermal one patch by patch over a small
//! search window (normalised correlation of the complex fields), the integer peak refined by a
//! 2-D quadratic fit. The peak's curvature says in which directions the shift is determined:
//! a patch of horizon or wave crests fixes only the shift across the lines (the aperture
//! problem). Each correspondence therefore carries a 2 × 2 information matrix `Ω` (the
//! curvature normalised to a largest eigenvalue of 1) and the fits minimise
//! `Σ w_i·r_iᵀ Ω_i r_i` (a robust, Tukey-weighted generalised least squares): line-like patches
//! constrain only their normal direction, and patches from many frames of a trip together fix
//! every parameter, which no single frame may do.
//!
//! Coarse to fine: on a pyramid whose coarsest level is at most `max_level_width` wide, a
//! global shift from the FFT cross-correlation of the fields starts the search, then each level
//! matches patches, fits the model, re-warps the RGB field by the fit and matches again with a
//! small window, so the final shifts are measured close to zero (where the quadratic peak fit
//! is least biased).

use crate::align::fft::fft2;
use crate::align::homography::Homography;
use crate::align::preprocess::gaussian_blur;
use crate::align::ransac::{Model, Point};
use crate::align::raster::Plane;
use crate::align::warp::warp_plane;
use crate::error::{Error, Result};
use rayon::prelude::*;
use rustfft::num_complex::Complex64;
use serde::{Deserialize, Serialize};

/// What the patches correlate.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum PatchRepresentation {
    /// The doubled-angle, locally normalised gradient orientation field of the module doc.
    Orientation,
    /// Smoothed intensity in noise units, scored by |ZNCC| (contrast may be reversed).
    Intensity,
}

/// Options of the patch-correlation correspondence source.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct PatchOptions {
    /// What is correlated (default orientation).
    pub representation: PatchRepresentation,
    /// Gaussian smoothing before the gradient, pixels of each pyramid level (default 0.8: a
    /// wider blur merges nearby edges whose strengths differ between the modalities, such as a
    /// coastline's skyline and waterline, and biases the peak).
    pub sigma: f64,
    /// Edge strength, in gradient-noise standard deviations, at which the orientation weight
    /// reaches ½ (`ε = k·σ_g`; default 3).
    pub noise_factor: f64,
    /// The coarsest pyramid level is the first at most this wide (default 200 px).
    pub max_level_width: usize,
    /// Search radius of the first matching pass on the coarsest level, and of a
    /// [`crate::align::patch_stack::SurfaceStack`]'s window, level pixels (default 4).
    pub search_radius: usize,
    /// Search radius of the later passes, level pixels (default 2).
    pub refine_radius: usize,
    /// Least normalised correlation at the peak for a patch to count (default 0.3).
    pub min_score: f64,
    /// Least stacked ZNCC at the peak for a place of a [`crate::align::patch_stack::SurfaceStack`] to count (default
    /// 0.15: stacking over frames lowers the correlation of modality-specific content while the
    /// peak of the shared structure stays put).
    pub stack_min_score: f64,
    /// Least mean `|D|²` in both patches (default 0.25; ≈ 1 for structure well above the noise,
    /// ≈ 0.1 for pure noise): flat or noise-only patches carry no correspondence.
    pub min_energy: f64,
    /// Side of the square patches, pixels of the level they are matched on (default 16;
    /// at most a quarter of the level's smaller side is used). Patches overlap by half.
    /// Small patches keep structures of different kinds (a coastline, the waves below it)
    /// apart, so each measures its own displacement.
    pub patch_size: usize,
    /// A patch is ambiguous, and dropped, when a shift at least 1.5 px away from the peak (in
    /// the peak's information metric) scores at least this fraction of it (default 0.85).
    pub ambiguity_ratio: f64,
    /// Prior standard deviation of the residual after pre-alignment, as a corner displacement in
    /// pixels (default 3; see [`fit_constraints`]).
    pub prior_sigma_px: f64,
    /// A single pair's estimate is accepted only when its predicted mean corner standard error
    /// is below this, thermal pixels (default 0.5).
    pub max_corner_sigma_px: f64,
}

impl Default for PatchOptions {
    fn default() -> Self {
        PatchOptions {
            representation: PatchRepresentation::Orientation,
            sigma: 0.8,
            noise_factor: 3.0,
            max_level_width: 200,
            search_radius: 4,
            refine_radius: 2,
            min_score: 0.3,
            stack_min_score: 0.15,
            min_energy: 0.25,
            patch_size: 16,
            ambiguity_ratio: 0.85,
            max_corner_sigma_px: 0.5,
            prior_sigma_px: 3.0,
        }
    }
}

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
fn eig2([a, b, c]: [f64; 3]) -> (f64, f64, (f64, f64)) {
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
fn n_params(model: Model) -> usize {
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

/// Solves the symmetric positive definite `n × n` system `a·x = b` (Cholesky); `None` when not
/// positive definite.
#[allow(clippy::needless_range_loop)] // dense index arithmetic reads best
fn solve_spd(a: &[[f64; 6]; 6], b: &[f64; 6], n: usize) -> Option<[f64; 6]> {
    let mut l = [[0.0; 6]; 6];
    for i in 0..n {
        for j in 0..=i {
            let mut s = a[i][j];
            for k in 0..j {
                s -= l[i][k] * l[j][k];
            }
            if i == j {
                if s <= 0.0 {
                    return None;
                }
                l[i][i] = s.sqrt();
            } else {
                l[i][j] = s / l[j][j];
            }
        }
    }
    let mut y = [0.0; 6];
    for i in 0..n {
        let mut s = b[i];
        for k in 0..i {
            s -= l[i][k] * y[k];
        }
        y[i] = s / l[i][i];
    }
    let mut x = [0.0; 6];
    for i in (0..n).rev() {
        let mut s = y[i];
        for k in i + 1..n {
            s -= l[k][i] * x[k];
        }
        x[i] = s / l[i][i];
    }
    Some(x)
}

/// Inverse of a symmetric positive definite matrix via [`solve_spd`] column by column.
fn inverse_spd(a: &[[f64; 6]; 6], n: usize) -> Option<[[f64; 6]; 6]> {
    let mut inv = [[0.0; 6]; 6];
    for j in 0..n {
        let mut e = [0.0; 6];
        e[j] = 1.0;
        let x = solve_spd(a, &e, n)?;
        for i in 0..n {
            inv[i][j] = x[i];
        }
    }
    Some(inv)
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
            let Some(next) = solve_spd(&a, &b, np) else {
                return Err(Error::Invalid(
                    "constraint fit: singular normal equations".into(),
                ));
            };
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
    let corner_sigma_px = match inverse_spd(&post, np) {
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
                            var += (jx[r] * jx[s] + jy[r] * jy[s]) * cov[r][s];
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

/// Pixel-noise standard deviation of a plane by Immerkær's operator (the 3×3 difference of
/// Laplacians, which cancels linear structure), in its robust median form:
/// `σ = median|I∗N| / (0.6745·6)`, over the pixels where `valid` (if given) covers the 3 × 3
/// neighbourhood.
pub fn noise_sigma(p: &Plane, valid: Option<&Plane>) -> f64 {
    let (w, h) = (p.width, p.height);
    if w < 3 || h < 3 {
        return 0.0;
    }
    let mut v: Vec<f32> = Vec::with_capacity((w - 2) * (h - 2));
    for y in 1..h - 1 {
        for x in 1..w - 1 {
            if let Some(m) = valid {
                if m.at(x - 1, y - 1) < 0.99 || m.at(x + 1, y + 1) < 0.99 {
                    continue;
                }
            }
            let g = |dx: i32, dy: i32| p.at((x as i32 + dx) as usize, (y as i32 + dy) as usize);
            let r = g(-1, -1) + g(1, -1) + g(-1, 1) + g(1, 1)
                - 2.0 * (g(0, -1) + g(0, 1) + g(-1, 0) + g(1, 0))
                + 4.0 * g(0, 0);
            v.push(r.abs());
        }
    }
    if v.is_empty() {
        return 0.0;
    }
    let mid = v.len() / 2;
    let (_, m, _) = v.select_nth_unstable_by(mid, |a, b| a.total_cmp(b));
    *m as f64 / (0.6745 * 6.0)
}

/// The doubled-angle orientation field `D` of the module doc, as (re, im) planes; pixels where
/// `valid < 0.99` get 0.
pub fn orientation_field(
    p: &Plane,
    valid: Option<&Plane>,
    sigma: f64,
    noise_factor: f64,
) -> (Plane, Plane) {
    let (w, h) = (p.width, p.height);
    let sn = noise_sigma(p, valid);
    let sg = sn / ((8.0 * std::f64::consts::PI).sqrt() * sigma * sigma);
    // |g|² of noise has mean 2σ_g²: ε² = k²·2σ_g², with a tiny floor for noise-free images
    let (lo, hi) = p.min_max();
    let floor = 1e-6 * ((hi - lo) as f64).max(1e-12);
    let eps2 = (noise_factor * noise_factor * 2.0 * sg * sg).max(floor * floor);
    let s = gaussian_blur(p, sigma as f32);
    let mut g2 = Plane::filled(w, h, 0.0);
    let mut gxy = vec![(0.0f64, 0.0f64); w * h];
    for y in 1..h.saturating_sub(1) {
        for x in 1..w.saturating_sub(1) {
            if let Some(m) = valid {
                if m.at(x, y) < 0.99
                    || m.at(x - 1, y) < 0.99
                    || m.at(x + 1, y) < 0.99
                    || m.at(x, y - 1) < 0.99
                    || m.at(x, y + 1) < 0.99
                {
                    continue;
                }
            }
            let gx = 0.5 * (s.at(x + 1, y) - s.at(x - 1, y)) as f64;
            let gy = 0.5 * (s.at(x, y + 1) - s.at(x, y - 1)) as f64;
            gxy[y * w + x] = (gx, gy);
            g2.data[y * w + x] = (gx * gx + gy * gy) as f32;
        }
    }
    // local mean of |g|² (a window-normalised blur so that borders and unseen pixels do not
    // dilute it)
    let mut seen = Plane::filled(w, h, 0.0);
    for (i, v) in seen.data.iter_mut().enumerate() {
        let (x, y) = (i % w, i / w);
        if x > 0 && y > 0 && x + 1 < w && y + 1 < h && valid.is_none_or(|m| m.at(x, y) >= 0.99) {
            *v = 1.0;
        }
    }
    let rho = (3.0 * sigma) as f32;
    let (lg, ls) = (gaussian_blur(&g2, rho), gaussian_blur(&seen, rho));
    let mut re = Plane::filled(w, h, 0.0);
    let mut im = Plane::filled(w, h, 0.0);
    re.data
        .par_chunks_mut(w)
        .zip(im.data.par_chunks_mut(w))
        .enumerate()
        .for_each(|(y, (rr, ir))| {
            if y == 0 || y + 1 >= h {
                return;
            }
            for x in 1..w.saturating_sub(1) {
                let i = y * w + x;
                let (gx, gy) = gxy[i];
                let m2 = gx * gx + gy * gy;
                if m2 <= 0.0 || seen.data[i] == 0.0 {
                    continue;
                }
                let local = lg.data[i] as f64 / (ls.data[i] as f64).max(1e-6);
                let d = m2.sqrt() * (local + eps2).sqrt();
                rr[x] = ((gx * gx - gy * gy) / d) as f32;
                ir[x] = (2.0 * gx * gy / d) as f32;
            }
        });
    (re, im)
}

/// Smoothed intensity in units of its own noise (`G_σ * I / σ_s`, `σ_s = σ_n / (2√π·σ)`, the
/// standard deviation of Gaussian-smoothed white noise); unseen pixels 0.
pub fn intensity_field(p: &Plane, valid: Option<&Plane>, sigma: f64) -> (Plane, Plane) {
    let sn = noise_sigma(p, valid);
    let (lo, hi) = p.min_max();
    let ss = (sn / (2.0 * std::f64::consts::PI.sqrt() * sigma))
        .max(1e-6 * ((hi - lo) as f64).max(1e-12));
    let mut s = gaussian_blur(p, sigma as f32);
    for (i, v) in s.data.iter_mut().enumerate() {
        let ok = valid.is_none_or(|m| m.data[i] >= 0.99);
        *v = if ok { (*v as f64 / ss) as f32 } else { 0.0 };
    }
    let z = Plane::filled(p.width, p.height, 0.0);
    (s, z)
}

fn field(p: &Plane, valid: Option<&Plane>, o: &PatchOptions) -> (Plane, Plane) {
    if o.representation == PatchRepresentation::Intensity {
        intensity_field(p, valid, o.sigma)
    } else {
        orientation_field(p, valid, o.sigma, o.noise_factor)
    }
}

/// Global integer shift `s` maximising `Re Σ T(x+s)·conj(M(x))` over `|s| ≤ max_shift`, by FFT
/// (fields mean-removed and Hann-tapered).
fn global_shift(t: &(Plane, Plane), m: &(Plane, Plane), max_shift: f64) -> (f64, f64) {
    let (w, h) = (t.0.width, t.0.height);
    let wx = crate::align::preprocess::hann(w);
    let wy = crate::align::preprocess::hann(h);
    let spec = |f: &(Plane, Plane)| {
        let n = (w * h) as f64;
        let (mr, mi) = (
            f.0.data.iter().map(|&v| v as f64).sum::<f64>() / n,
            f.1.data.iter().map(|&v| v as f64).sum::<f64>() / n,
        );
        let mut d: Vec<Complex64> = (0..w * h)
            .map(|i| {
                let k = wx[i % w] * wy[i / w];
                Complex64::new((f.0.data[i] as f64 - mr) * k, (f.1.data[i] as f64 - mi) * k)
            })
            .collect();
        fft2(&mut d, w, h, false);
        d
    };
    let (ft, fm) = (spec(t), spec(m));
    let mut c: Vec<Complex64> = ft.iter().zip(&fm).map(|(a, b)| a * b.conj()).collect();
    fft2(&mut c, w, h, true);
    let mut best = (0.0, 0.0, f64::NEG_INFINITY);
    for y in 0..h {
        let sy = crate::align::fft::signed_freq(y, h);
        if sy.abs() > max_shift {
            continue;
        }
        for x in 0..w {
            let sx = crate::align::fft::signed_freq(x, w);
            if sx.abs() > max_shift {
                continue;
            }
            let v = c[y * w + x].re;
            if v > best.2 {
                best = (sx, sy, v);
            }
        }
    }
    (best.0, best.1)
}

/// One pyramid level: the thermal field, the pre-aligned RGB grey image and its validity.
#[derive(Debug)]
pub(crate) struct Level {
    factor: f64,
    thermal: (Plane, Plane),
    rgb: Plane,
    valid: Plane,
}

/// Correlation sums of one patch over the search window: `num[s] = Re Σ T(x+s)·conj(M_c(x))`,
/// `et[s] = Σ |T(x+s) − mean|²` and `em = Σ |M_c|²` (`M_c` the zero-mean moving patch), so
/// that `ZNCC(s) = num[s] / sqrt(et[s]·em)`. Sums of several frames' surfaces give the ZNCC of
/// the patch stacked over those frames.
#[derive(Clone, Debug, PartialEq)]
pub struct PatchSurface {
    /// Patch origin (level pixels).
    pub x0: usize,
    /// Patch origin (level pixels).
    pub y0: usize,
    /// Numerators, row-major over `(2r+1)²` shifts (NaN where the thermal window is flat).
    pub num: Vec<f64>,
    /// Thermal window energies.
    pub et: Vec<f64>,
    /// Moving patch energy.
    pub em: f64,
}

/// Everything patch matching needs about the moving (RGB) side at one level and warp.
pub(crate) struct MovingSide {
    pub(crate) hinv: Homography,
    pub(crate) b: usize,
}

/// Surfaces of all usable patches of the thermal field against the RGB field warped by `h`
/// (level pixels, pre-aligned RGB → thermal).
pub(crate) fn patch_surfaces(
    lev: &Level,
    h: &Homography,
    radius: usize,
    o: &PatchOptions,
) -> Option<(MovingSide, Vec<PatchSurface>)> {
    let (w, hh) = (lev.thermal.0.width, lev.thermal.0.height);
    let (Ok(warped), Ok(valid)) = (
        warp_plane(&lev.rgb, h, w, hh),
        warp_plane(&lev.valid, h, w, hh),
    ) else {
        return None;
    };
    let Ok(hinv) = h.inverse() else {
        return None;
    };
    let m = field(&warped, Some(&valid), o);
    let imode = o.representation == PatchRepresentation::Intensity;
    let t = &lev.thermal;
    let b = (o.patch_size.min(w.min(hh) / 4).max(8) / 2) * 2;
    let step = b / 2;
    let r = radius as i64;
    let lo = radius + 1;
    if w < b + 2 * lo || hh < b + 2 * lo {
        return None;
    }
    let xs: Vec<usize> = (lo..=w - b - lo).step_by(step).collect();
    let ys: Vec<usize> = (lo..=hh - b - lo).step_by(step).collect();
    let cells: Vec<(usize, usize)> = ys
        .iter()
        .flat_map(|&y| xs.iter().map(move |&x| (x, y)))
        .collect();
    let n_px = (b * b) as f64;
    let surfaces = cells
        .par_iter()
        .filter_map(|&(x0, y0)| {
            // moving patch energy and validity
            let mut em = 0.0;
            for y in y0..y0 + b {
                for x in x0..x0 + b {
                    if valid.at(x, y) < 0.99 {
                        return None;
                    }
                    let (a, c) = (m.0.at(x, y) as f64, m.1.at(x, y) as f64);
                    em += a * a + c * c;
                }
            }
            if !imode && em / n_px < o.min_energy {
                return None;
            }
            // zero-mean moving patch (a uniform orientation carries no position)
            let (mut mr, mut mi) = (0.0, 0.0);
            for y in y0..y0 + b {
                for x in x0..x0 + b {
                    mr += m.0.at(x, y) as f64;
                    mi += m.1.at(x, y) as f64;
                }
            }
            let (mr, mi) = (mr / n_px, mi / n_px);
            let mc: Vec<(f64, f64)> = (y0..y0 + b)
                .flat_map(|y| (x0..x0 + b).map(move |x| (x, y)))
                .map(|(x, y)| (m.0.at(x, y) as f64 - mr, m.1.at(x, y) as f64 - mi))
                .collect();
            let emc: f64 = mc.iter().map(|(a, c)| a * a + c * c).sum();
            if emc <= 1e-12 || (imode && emc / n_px < o.noise_factor * o.noise_factor) {
                return None;
            }
            let side = (2 * r + 1) as usize;
            let mut nums = vec![f64::NAN; side * side];
            let mut ets = vec![0.0; side * side];
            for sy in -r..=r {
                for sx in -r..=r {
                    let (mut num, mut et, mut tr, mut ti) = (0.0, 0.0, 0.0, 0.0);
                    for (k, y) in (y0..y0 + b).enumerate() {
                        let ty = (y as i64 + sy) as usize;
                        let row = &mc[k * b..(k + 1) * b];
                        for (x, &(br, bi)) in (x0..x0 + b).zip(row) {
                            let tx = (x as i64 + sx) as usize;
                            let (ar, ai) = (t.0.at(tx, ty) as f64, t.1.at(tx, ty) as f64);
                            num += ar * br + ai * bi;
                            et += ar * ar + ai * ai;
                            tr += ar;
                            ti += ai;
                        }
                    }
                    if !imode && et / n_px < o.min_energy {
                        continue;
                    }
                    let etc = et - (tr * tr + ti * ti) / n_px;
                    if etc <= 1e-12 || (imode && etc / n_px < o.noise_factor * o.noise_factor) {
                        continue;
                    }
                    let k = ((sy + r) as usize) * side + (sx + r) as usize;
                    nums[k] = num;
                    ets[k] = etc;
                }
            }
            Some(PatchSurface {
                x0,
                y0,
                num: nums,
                et: ets,
                em: emc,
            })
        })
        .collect();
    Some((MovingSide { hinv, b }, surfaces))
}

/// The constraint of a (possibly stacked) patch surface: the interior peak of its ZNCC refined by
/// a quadratic fit, with the curvature as information (module doc); `None` when the peak is
/// weak, ambiguous or undetermined. `hinv` maps thermal to pre-aligned RGB (level pixels) and
/// `b` is the patch size.
#[allow(clippy::needless_range_loop)] // 3×3 stencil by index
pub(crate) fn peak_constraint(
    sf: &PatchSurface,
    radius: usize,
    b: usize,
    hinv: &Homography,
    o: &PatchOptions,
) -> Option<Constraint> {
    let imode = o.representation == PatchRepresentation::Intensity;
    let r = radius as i64;
    let side = 2 * radius + 1;
    let (x0, y0) = (sf.x0, sf.y0);
    let mut score: Vec<f64> = sf
        .num
        .iter()
        .zip(&sf.et)
        .map(|(&n, &e)| {
            if n.is_finite() && e > 0.0 && sf.em > 0.0 {
                n / (e * sf.em).sqrt()
            } else {
                f64::NEG_INFINITY
            }
        })
        .collect();
    // the best interior shift (so that its 3×3 neighbourhood exists); along a ridge the
    // overall maximum may lie on the window border, which is harmless, and a better
    // peak elsewhere is caught by the ambiguity test below
    if imode {
        // contrast may be reversed between the modalities: use |ZNCC|
        let (mut best, mut sign) = (0.0f64, 1.0);
        for v in score.iter().filter(|v| v.is_finite()) {
            if v.abs() > best {
                best = v.abs();
                sign = v.signum();
            }
        }
        for v in score.iter_mut().filter(|v| v.is_finite()) {
            *v *= sign;
        }
    }
    let (bi, &s0) = score
        .iter()
        .enumerate()
        .filter(|(k, _)| {
            let (i, j) = (k % side, k / side);
            i > 0 && j > 0 && i + 1 < side && j + 1 < side
        })
        .max_by(|a, b| a.1.total_cmp(b.1))?;
    if s0.is_nan() || s0 < o.min_score {
        return None;
    }
    let (px, py) = ((bi % side) as i64, (bi / side) as i64);
    let at = |dx: i64, dy: i64| score[((py + dy) as usize) * side + (px + dx) as usize];
    let mut n = [[0.0; 3]; 3];
    for (j, row) in n.iter_mut().enumerate() {
        for (i, v) in row.iter_mut().enumerate() {
            *v = at(i as i64 - 1, j as i64 - 1);
            if !v.is_finite() {
                return None;
            }
        }
    }
    // quadratic fit on the 3×3 neighbourhood
    let (mut gx, mut gy, mut hxy) = (0.0, 0.0, 0.0);
    let (mut hxx, mut hyy) = (0.0, 0.0);
    for j in 0..3 {
        for i in 0..3 {
            let (u, v) = (i as f64 - 1.0, j as f64 - 1.0);
            gx += u * n[j][i] / 6.0;
            gy += v * n[j][i] / 6.0;
            hxy += u * v * n[j][i] / 4.0;
        }
        hxx += (n[j][0] + n[j][2] - 2.0 * n[j][1]) / 3.0;
        hyy += (n[0][j] + n[2][j] - 2.0 * n[1][j]) / 3.0;
    }
    // curvature A = −Hessian
    let cur = [-hxx, -hxy, -hyy];
    let (l1, l2, e1) = eig2(cur);
    if l1.is_nan() || l1 <= 1e-9 {
        return None;
    }
    let e2 = (-e1.1, e1.0);
    let l2 = l2.max(0.0);
    // Newton step restricted to well-curved directions: δ = A⁺·g
    let g1 = gx * e1.0 + gy * e1.1;
    let g2 = gx * e2.0 + gy * e2.1;
    let d1 = g1 / l1;
    let d2 = if l2 > 0.1 * l1 { g2 / l2 } else { 0.0 };
    if d1.abs() > 1.0 || d2.abs() > 1.0 {
        return None;
    }
    let (dx, dy) = (d1 * e1.0 + d2 * e2.0, d1 * e1.1 + d2 * e2.1);
    let q = l2 / l1;
    let info = [
        e1.0 * e1.0 + q * e2.0 * e2.0,
        e1.0 * e1.1 + q * e2.0 * e2.1,
        e1.1 * e1.1 + q * e2.1 * e2.1,
    ];
    // ambiguity: another shift ≥ 1.5 px away (information metric) nearly as good
    let (sx0, sy0) = ((px - r) as f64 + dx, (py - r) as f64 + dy);
    for (k, &v) in score.iter().enumerate() {
        if v < o.ambiguity_ratio * s0 {
            continue;
        }
        let (ux, uy) = (
            (k % side) as f64 - r as f64 - sx0,
            (k / side) as f64 - r as f64 - sy0,
        );
        let d2m = info[0] * ux * ux + 2.0 * info[1] * ux * uy + info[2] * uy * uy;
        if d2m > 1.5 * 1.5 {
            return None;
        }
    }
    let c = (
        x0 as f64 + (b as f64 - 1.0) / 2.0,
        y0 as f64 + (b as f64 - 1.0) / 2.0,
    );
    let src = hinv.apply(c.0, c.1)?;
    Some(Constraint {
        src,
        dst: (c.0 + sx0, c.1 + sy0),
        info,
        weight: s0.min(1.0),
    })
}

/// Matches patches of the thermal field against the RGB field warped by `h` (level pixels,
/// pre-aligned RGB → thermal); returns constraints in level pixels.
fn match_patches(lev: &Level, h: &Homography, radius: usize, o: &PatchOptions) -> Vec<Constraint> {
    let Some((side, surfaces)) = patch_surfaces(lev, h, radius, o) else {
        return Vec::new();
    };
    surfaces
        .iter()
        .filter_map(|sf| peak_constraint(sf, radius, side.b, &side.hinv, o))
        .collect()
}

/// The pair's patch correspondences and the fit they give.
#[derive(Clone, Debug)]
pub struct PatchAlignment {
    /// Constraints of the last (finest) matching pass, thermal pixels.
    pub constraints: Vec<Constraint>,
    /// The robust fit of those constraints (pre-aligned RGB → thermal), if there were enough.
    pub fit: Option<ConstraintFit>,
}

/// The factor `2^l` of the coarsest pyramid level: the first at most `max_level_width` wide
/// (and at least 48 px high).
pub(crate) fn coarsest_factor(w: usize, h: usize, o: &PatchOptions) -> f64 {
    let mut f = 1.0;
    while (w as f64 / f) > o.max_level_width as f64 && (h as f64 / (2.0 * f)) >= 48.0 {
        f *= 2.0;
    }
    f
}

/// One pyramid level at factor `f` (thermal field, RGB grey image, validity).
pub(crate) fn make_level(
    thermal: &Plane,
    rgb: &Plane,
    valid: &Plane,
    f: f64,
    o: &PatchOptions,
) -> Level {
    let (t, r, v) = if f == 1.0 {
        (thermal.clone(), rgb.clone(), valid.clone())
    } else {
        (
            crate::align::features::downscale(thermal, f),
            crate::align::features::downscale(rgb, f),
            crate::align::features::downscale(valid, f),
        )
    };
    Level {
        factor: f,
        thermal: field(&t, None, o),
        rgb: r,
        valid: v,
    }
}

/// Scales a level-0 homography to level coordinates (`x_l = x_0 / f`).
pub(crate) fn to_level(h: &Homography, f: f64) -> Homography {
    let s = Homography {
        m: [[f, 0.0, 0.0], [0.0, f, 0.0], [0.0, 0.0, 1.0]],
    };
    let si = Homography {
        m: [[1.0 / f, 0.0, 0.0], [0.0, 1.0 / f, 0.0], [0.0, 0.0, 1.0]],
    };
    si.compose(h).compose(&s)
}

/// Patch correspondences between a pre-aligned RGB grey image (`rgb`, thermal frame, `valid`
/// where it saw the input) and the thermal grey image, coarse to fine (module doc). The model
/// and `threshold_px` are those of the fits between passes; `max_shift` bounds the global
/// shift (pixels).
pub fn patch_align(
    thermal: &Plane,
    rgb: &Plane,
    valid: &Plane,
    model: Model,
    threshold_px: f64,
    max_shift: f64,
    o: &PatchOptions,
) -> Result<PatchAlignment> {
    thermal.check("patches: thermal image")?;
    rgb.check("patches: rgb image")?;
    let (w, h) = (thermal.width, thermal.height);
    if (rgb.width, rgb.height) != (w, h) || (valid.width, valid.height) != (w, h) {
        return Err(Error::Shape(format!(
            "patches: thermal {w}x{h}, rgb {}x{}, mask {}x{} differ",
            rgb.width, rgb.height, valid.width, valid.height
        )));
    }
    if w < 24 || h < 24 {
        return Err(Error::Invalid(format!(
            "patches: image {w}x{h} is smaller than 24x24"
        )));
    }
    if !(o.sigma > 0.0 && o.noise_factor > 0.0 && o.search_radius >= 1 && o.refine_radius >= 1) {
        return Err(Error::Invalid(format!(
            "patches: sigma ({}), noise_factor ({}) must be > 0 and radii ≥ 1",
            o.sigma, o.noise_factor
        )));
    }
    // pyramid: level l has factor 2^l
    let coarsest = coarsest_factor(w, h, o);
    let mut factors = vec![1.0];
    while *factors.last().unwrap() < coarsest {
        factors.push(2.0 * factors.last().unwrap());
    }
    let levels: Vec<Level> = factors
        .iter()
        .map(|&f| make_level(thermal, rgb, valid, f, o))
        .collect();
    let coarse = levels.last().expect("one level");
    let moving = field(&coarse.rgb, Some(&coarse.valid), o);
    let (gx, gy) = global_shift(&coarse.thermal, &moving, max_shift / coarse.factor);
    let mut hcur = Homography::translation(gx * coarse.factor, gy * coarse.factor);
    let mut last = PatchAlignment {
        constraints: Vec::new(),
        fit: None,
    };
    for (li, lev) in levels.iter().enumerate().rev() {
        let f = lev.factor;
        for pass in 0..2 {
            let radius = if li + 1 == levels.len() && pass == 0 {
                o.search_radius
            } else {
                o.refine_radius
            };
            let cons: Vec<Constraint> = match_patches(lev, &to_level(&hcur, f), radius, o)
                .into_iter()
                .map(|c| Constraint {
                    src: (c.src.0 * f, c.src.1 * f),
                    dst: (c.dst.0 * f, c.dst.1 * f),
                    ..c
                })
                .collect();
            let fit = fit_constraints(
                model,
                &cons,
                &hcur,
                threshold_px * f.max(1.0),
                Some(o.prior_sigma_px),
                w,
                h,
            )
            .ok();
            if let Some(ft) = &fit {
                if ft.n_inliers * 2 >= n_params(model) {
                    hcur = ft.homography;
                }
            }
            last = PatchAlignment {
                constraints: cons,
                fit,
            };
        }
    }
    Ok(last)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::align::synthetic::textured_pair;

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

    #[test]
    fn patches_register_a_contrast_inverted_pair() {
        let truth = Homography::similarity_about(1.01, 0.7, 80.0, 64.0, 2.3, -1.6);
        let (f, m) = textured_pair(3, 160, 128, &truth, 0.01);
        let inv = Plane {
            data: m.data.iter().map(|v| 1.0 - v).collect(),
            ..m.clone()
        };
        let valid = Plane::filled(160, 128, 1.0);
        let pa = patch_align(
            &f,
            &inv,
            &valid,
            Model::Similarity,
            1.0,
            20.0,
            &PatchOptions::default(),
        )
        .unwrap();
        let fit = pa.fit.unwrap();
        let e = fit.homography.mean_corner_error(&truth, 160, 128);
        assert!(
            e < 0.2,
            "corner error {e}, {} constraints",
            pa.constraints.len()
        );
        assert!(fit.corner_sigma_px.is_finite(), "{}", fit.corner_sigma_px);
    }

    #[test]
    fn noise_estimate_matches_added_noise() {
        let (f, _) = textured_pair(4, 160, 128, &Homography::identity(), 0.0);
        let (g, _) = textured_pair(4, 160, 128, &Homography::identity(), 0.05);
        let (s0, s1) = (noise_sigma(&f, None), noise_sigma(&g, None));
        assert!(s0 < 0.01 && (s1 - 0.05).abs() < 0.01, "{s0} {s1}");
    }
}
