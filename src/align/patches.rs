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

use crate::align::constraint_fit::{fit_constraints, n_params, Constraint, ConstraintFit};
use crate::align::fft::fft2;
use crate::align::homography::Homography;
use crate::align::motion_model::Model;
use crate::align::orientation_field::field;
use crate::align::patch_options::PatchOptions;
use crate::align::patch_surface::{patch_surfaces, peak_constraint, Level};
use crate::align::raster::Plane;
use crate::error::{Error, Result};
use rustfft::num_complex::Complex64;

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
        thermal: field(&t, None, o.representation, o.sigma, o.noise_factor),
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
    let moving = field(
        &coarse.rgb,
        Some(&coarse.valid),
        o.representation,
        o.sigma,
        o.noise_factor,
    );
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
}
