//! Patch correlation surfaces (seed 001 §3.4): the normalised correlation of a thermal patch
//! with the warped RGB field over a small search window, kept as sums so that surfaces of the
//! same patch in several frames can be stacked, and the direction-weighted constraint
//! ([`Constraint`]) read off a surface's refined peak and curvature.

use crate::align::constraint_fit::eig2;
use crate::align::constraint_fit::Constraint;
use crate::align::homography::Homography;
use crate::align::orientation_field::field;
use crate::align::patch_options::{PatchOptions, PatchRepresentation};
use crate::align::raster::Plane;
use crate::align::warp::warp_plane;
use rayon::prelude::*;

/// One pyramid level: the thermal field, the pre-aligned RGB grey image and its validity.
#[derive(Debug)]
pub(crate) struct Level {
    pub(crate) factor: f64,
    pub(crate) thermal: (Plane, Plane),
    pub(crate) rgb: Plane,
    pub(crate) valid: Plane,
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
    let m = field(
        &warped,
        Some(&valid),
        o.representation,
        o.sigma,
        o.noise_factor,
    );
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
