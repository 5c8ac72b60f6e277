//! Rotation and scale from the log-polar transform of the FFT magnitudes, then translation
//! (seed 001 §3.4.1, after Reddy & Chatterji [50]): the magnitude spectrum is translation
//! invariant, and a rotation by θ and a scaling by s become shifts by θ and −ln s along the
//! angle and log-radius axes of its log-polar resampling, found by phase correlation.

use crate::align::homography::Homography;
use crate::align::phase::{
    band_limit, check_pair, cross_power, peak_of_cross_power, phase_correlate, spectrum,
    windowed_spectrum, PhaseOptions,
};
use crate::align::preprocess::hann;
use crate::align::raster::Plane;
use crate::align::warp::warp_image_with_mask;
use crate::error::{Error, Result};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// Options of [`log_polar_register`].
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct LogPolarOptions {
    /// Angular samples over 180° (the magnitude spectrum is point-symmetric); default 720.
    pub n_angles: usize,
    /// Log-radius samples between `r_min` and `r_max`; default 256.
    pub n_radii: usize,
    /// Smallest radius sampled, cycles/pixel (default 0.02).
    pub r_min: f64,
    /// Largest radius sampled, cycles/pixel (default 0.45).
    pub r_max: f64,
    /// Largest |rotation| searched, degrees (default 15).
    pub max_rotation_deg: f64,
    /// Largest |ln scale| searched as a relative scale change (default 0.15 = ±15%).
    pub max_scale_change: f64,
    /// Translation stage options (its window bounds the translation).
    pub phase: PhaseOptions,
}

impl Default for LogPolarOptions {
    fn default() -> Self {
        LogPolarOptions {
            n_angles: 720,
            n_radii: 256,
            r_min: 0.02,
            r_max: 0.45,
            max_rotation_deg: 15.0,
            max_scale_change: 0.15,
            phase: PhaseOptions::default(),
        }
    }
}

/// A similarity estimate `fixed(H·p) ≈ moving(p)`, `H = T(t)·S_c(s, θ)` about the image centre.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct SimilarityEstimate {
    /// The moving → fixed homography.
    pub homography: Homography,
    /// Scale s.
    pub scale: f64,
    /// Rotation θ, degrees.
    pub rotation_deg: f64,
    /// Peak strength of the log-polar correlation, `[0, 1]`.
    pub confidence_rotation_scale: f64,
    /// Peak strength of the translation correlation, `[0, 1]`.
    pub confidence_translation: f64,
}

/// High-passed magnitude spectrum of a plane (Hann-windowed, mean removed), indexed with the
/// zero frequency at `(w/2, h/2)`. The emphasis filter `(1 − X)(2 − X)`,
/// `X = cos(π ξ)·cos(π η)` (ξ, η in cycles/pixel), suppresses the low frequencies where the
/// window's own spectrum lives.
pub fn highpass_magnitude(p: &Plane) -> Plane {
    let (w, h) = (p.width, p.height);
    let f = spectrum(p, true);
    let mut out = Plane::filled(w, h, 0.0);
    out.data.par_chunks_mut(w).enumerate().for_each(|(y, row)| {
        let ky = (y + h - h / 2) % h; // fft index shown at shifted row y
        let eta = crate::align::fft::signed_freq(ky, h) / h as f64;
        for (x, o) in row.iter_mut().enumerate() {
            let kx = (x + w - w / 2) % w;
            let xi = crate::align::fft::signed_freq(kx, w) / w as f64;
            let xx = (std::f64::consts::PI * xi).cos() * (std::f64::consts::PI * eta).cos();
            *o = (f[ky * w + kx].norm() * (1.0 - xx) * (2.0 - xx)) as f32;
        }
    });
    out
}

/// Log-polar resampling of a centred magnitude spectrum: row `a` is the angle `π·a/n_angles`,
/// column `j` the radius `r_min·(r_max/r_min)^(j/(n_radii−1))` in cycles/pixel.
pub fn log_polar(mag: &Plane, n_angles: usize, n_radii: usize, r_min: f64, r_max: f64) -> Plane {
    let (w, h) = (mag.width as f64, mag.height as f64);
    let (cx, cy) = ((mag.width / 2) as f64, (mag.height / 2) as f64);
    let step = (r_max / r_min).ln() / (n_radii - 1) as f64;
    let mut out = Plane::filled(n_radii, n_angles, 0.0);
    out.data
        .par_chunks_mut(n_radii)
        .enumerate()
        .for_each(|(a, row)| {
            let (s, c) = (std::f64::consts::PI * a as f64 / n_angles as f64).sin_cos();
            for (j, o) in row.iter_mut().enumerate() {
                let r = r_min * (step * j as f64).exp();
                *o = mag.sample_clamped(cx + r * c * w, cy + r * s * h);
            }
        });
    out
}

/// Estimates scale and rotation from log-polar magnitudes (translation-invariant), then the
/// translation by phase correlation after undoing them.
pub fn log_polar_register(
    fixed: &Plane,
    moving: &Plane,
    opts: &LogPolarOptions,
) -> Result<SimilarityEstimate> {
    if opts.n_angles < 16
        || opts.n_radii < 16
        || !(opts.r_min > 0.0 && opts.r_max > opts.r_min && opts.r_max <= 0.5)
    {
        return Err(Error::Invalid(format!(
            "log-polar: need n_angles, n_radii ≥ 16 and 0 < r_min < r_max ≤ 0.5, got {}, {}, {}, {}",
            opts.n_angles, opts.n_radii, opts.r_min, opts.r_max
        )));
    }
    check_pair(
        fixed,
        moving,
        opts.phase.max_shift,
        opts.phase.max_shift,
        "log-polar",
    )?;
    let (w, h) = (fixed.width, fixed.height);
    let (cx, cy) = ((w as f64 - 1.0) / 2.0, (h as f64 - 1.0) / 2.0);
    let lp_f = log_polar(
        &highpass_magnitude(fixed),
        opts.n_angles,
        opts.n_radii,
        opts.r_min,
        opts.r_max,
    );
    let lp_m = log_polar(
        &highpass_magnitude(moving),
        opts.n_angles,
        opts.n_radii,
        opts.r_min,
        opts.r_max,
    );
    let (scale, rotation_deg, conf) = log_polar_shift(&lp_f, &lp_m, opts);
    let s = Homography::similarity_about(scale, rotation_deg, cx, cy, 0.0, 0.0);
    let moved = warp_filled(moving, &s)?;
    let t = phase_correlate(fixed, &moved, &opts.phase)?;
    Ok(SimilarityEstimate {
        homography: Homography::translation(t.dx, t.dy).compose(&s),
        scale,
        rotation_deg,
        confidence_rotation_scale: conf,
        confidence_translation: t.confidence,
    })
}

/// Scale factor, rotation (degrees) and peak strength between two log-polar magnitude images.
fn log_polar_shift(lp_f: &Plane, lp_m: &Plane, opts: &LogPolarOptions) -> (f64, f64, f64) {
    // the angle axis is periodic (no window), the log-radius axis is not (Hann)
    let (wx, wy) = (hann(opts.n_radii), vec![1.0; opts.n_angles]);
    let mut r = cross_power(
        &windowed_spectrum(lp_f, &wx, &wy),
        &windowed_spectrum(lp_m, &wx, &wy),
    );
    band_limit(
        &mut r,
        opts.n_radii,
        opts.n_angles,
        opts.phase.bandwidth.max(0.0) * 2.0,
    );
    let d_rho = (opts.r_max / opts.r_min).ln() / (opts.n_radii - 1) as f64;
    let d_phi = 180.0 / opts.n_angles as f64;
    let max_x = (1.0 + opts.max_scale_change).ln() / d_rho;
    let max_y = opts.max_rotation_deg / d_phi;
    let pk = peak_of_cross_power(
        &r,
        opts.n_radii,
        opts.n_angles,
        max_x,
        max_y,
        opts.phase.upsample.max(1),
    );
    ((-pk.dx * d_rho).exp(), pk.dy * d_phi, pk.confidence)
}

/// `moving` warped by `h`, pixels it does not reach filled with the mean of those it does.
fn warp_filled(moving: &Plane, h: &Homography) -> Result<Plane> {
    let (w, ht) = (moving.width, moving.height);
    let (warped, valid) = warp_image_with_mask(&moving.to_raster(), h, w, ht)?;
    let (mut sum, mut cnt) = (0.0f64, 0usize);
    for (v, m) in warped.data.iter().zip(&valid.data) {
        if *m > 0.5 {
            sum += *v as f64;
            cnt += 1;
        }
    }
    let mean = (sum / cnt.max(1) as f64) as f32;
    let filled = warped
        .data
        .iter()
        .zip(&valid.data)
        .map(|(v, m)| if *m > 0.5 { *v } else { mean })
        .collect();
    Plane::from_vec(w, ht, filled)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::align::synthetic::textured_pair;

    #[test]
    fn recovers_rotation_and_scale() {
        let cases = [(1.05, -3.0), (0.92, 8.0)];
        for (i, &(s, a)) in cases.iter().enumerate() {
            let h = Homography::similarity_about(s, a, 95.5, 95.5, 3.3, -4.1);
            let (f, m) = textured_pair(i as u64 + 10, 192, 192, &h, 0.0);
            let e = log_polar_register(&f, &m, &LogPolarOptions::default()).unwrap();
            assert!(
                (e.rotation_deg - a).abs() < 0.2,
                "rotation {} vs {a}",
                e.rotation_deg
            );
            assert!(
                (e.scale / s - 1.0).abs() < 0.005,
                "scale {} vs {s}",
                e.scale
            );
            assert!(e.homography.mean_corner_error(&h, 192, 192) < 0.5);
        }
    }
}
