//! FFT phase correlation, eqs. (3.6)–(3.8), with a bounded search window and sub-pixel
//! refinement by a locally upsampled DFT (Guizar-Sicairos et al., as scikit-image's
//! `phase_cross_correlation` with `upsample_factor`).

use crate::align::fft::{fft2, fft2_real, signed_freq};
use crate::align::preprocess::hann;
use crate::align::raster::Plane;
use crate::error::{Error, Result};
use rayon::prelude::*;
use rustfft::num_complex::Complex64;
use serde::{Deserialize, Serialize};

/// Options of [`phase_correlate`].
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct PhaseOptions {
    /// Largest |shift| searched in x and in y, pixels (default 30, §3.4.1).
    pub max_shift: f64,
    /// Upsampling factor of the sub-pixel refinement (1: integer peak only; default 100).
    pub upsample: usize,
    /// Multiply both (mean-removed) images by a Hann window first (default true).
    pub window: bool,
    /// Gaussian low-pass cut-off (cycles/pixel) applied to the cross-power spectrum; 0 = off
    /// (default 0.1).
    pub bandwidth: f64,
}

impl Default for PhaseOptions {
    fn default() -> Self {
        PhaseOptions {
            max_shift: 30.0,
            upsample: 100,
            window: true,
            bandwidth: 0.1,
        }
    }
}

/// A translation estimate.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Shift {
    /// Shift x: `fixed(x + dx, y + dy) ≈ moving(x, y)`.
    pub dx: f64,
    /// Shift y.
    pub dy: f64,
    /// Peak height of the phase-correlation surface r of eq. (3.7), in `[0, 1]`
    /// (1 for a perfect cyclic shift, ~0 for unrelated images).
    pub confidence: f64,
}

/// Errors when the two planes differ in size, are smaller than the search window, or constant.
pub fn check_pair(fixed: &Plane, moving: &Plane, max_x: f64, max_y: f64, what: &str) -> Result<()> {
    fixed.check(&format!("{what}: fixed image"))?;
    moving.check(&format!("{what}: moving image"))?;
    if fixed.width != moving.width || fixed.height != moving.height {
        return Err(Error::Shape(format!(
            "{what}: image sizes differ: fixed {}x{}, moving {}x{}",
            fixed.width, fixed.height, moving.width, moving.height
        )));
    }
    let need_w = 2 * max_x.ceil() as usize + 2;
    let need_h = 2 * max_y.ceil() as usize + 2;
    if fixed.width < need_w.max(8) || fixed.height < need_h.max(8) {
        return Err(Error::Invalid(format!(
            "{what}: image {}x{} is smaller than the ±{max_x}x±{max_y} px search window (needs at least {}x{})",
            fixed.width,
            fixed.height,
            need_w.max(8),
            need_h.max(8)
        )));
    }
    for (p, name) in [(fixed, "fixed"), (moving, "moving")] {
        let (_, sd) = p.mean_std();
        let (lo, hi) = p.min_max();
        if sd <= 1e-6 * (hi.abs().max(lo.abs()) as f64).max(1e-3) {
            return Err(Error::Invalid(format!(
                "{what}: {name} image is constant (value {lo}): nothing to register"
            )));
        }
    }
    Ok(())
}

/// A Hann taper supported on `[margin, n − margin]`, evaluated at `x + shift` for pixel `x`
/// (zero outside its support). `margin = 0`, `shift = 0` is the periodic Hann window.
pub(crate) fn hann_taper(n: usize, margin: f64, shift: f64) -> Vec<f64> {
    let len = n as f64 - 2.0 * margin;
    (0..n)
        .map(|x| {
            let u = (x as f64 + shift - margin) / len;
            if (0.0..=1.0).contains(&u) {
                0.5 * (1.0 - (2.0 * std::f64::consts::PI * u).cos())
            } else {
                0.0
            }
        })
        .collect()
}

/// Spectrum of a plane after removing its (window-weighted) mean and multiplying by the
/// separable window `wx × wy`.
pub(crate) fn windowed_spectrum(p: &Plane, wx: &[f64], wy: &[f64]) -> Vec<Complex64> {
    let (mut sw, mut swv) = (0.0, 0.0);
    for (i, &v) in p.data.iter().enumerate() {
        let wgt = wx[i % p.width] * wy[i / p.width];
        sw += wgt;
        swv += wgt * v as f64;
    }
    let mean = if sw > 0.0 { swv / sw } else { 0.0 };
    let data: Vec<f32> = p
        .data
        .iter()
        .enumerate()
        .map(|(i, &v)| ((v as f64 - mean) * wx[i % p.width] * wy[i / p.width]) as f32)
        .collect();
    fft2_real(&data, p.width, p.height)
}

/// Mean-removed, optionally Hann-windowed spectrum of a plane.
pub(crate) fn spectrum(p: &Plane, window: bool) -> Vec<Complex64> {
    if window {
        windowed_spectrum(p, &hann(p.width), &hann(p.height))
    } else {
        windowed_spectrum(p, &vec![1.0; p.width], &vec![1.0; p.height])
    }
}

/// The normalised cross-power spectrum of eq. (3.6), `F(f)∘F(m)* / |F(f)∘F(m)*|`.
pub(crate) fn cross_power(ff: &[Complex64], fm: &[Complex64]) -> Vec<Complex64> {
    ff.par_iter()
        .zip(fm.par_iter())
        .map(|(a, b)| {
            let c = a * b.conj();
            let n = c.norm();
            if n > 1e-300 {
                c / n
            } else {
                Complex64::new(0.0, 0.0)
            }
        })
        .collect()
}

/// Multiplies a `w × h` spectrum by the Gaussian low-pass `exp(−f²/(2·f_c²))`, `f` in cycles
/// per pixel: band-limited phase-only correlation. The weights are real, symmetric and
/// positive, so the peak of a linear-phase spectrum stays at the shift, while aliased and noisy
/// high frequencies lose their weight. `f_c ≤ 0` leaves the spectrum unchanged.
pub(crate) fn band_limit(r: &mut [Complex64], w: usize, h: usize, f_c: f64) {
    if f_c <= 0.0 {
        return;
    }
    let k = -0.5 / (f_c * f_c);
    r.par_chunks_mut(w).enumerate().for_each(|(y, row)| {
        let fy = signed_freq(y, h) / h as f64;
        for (x, v) in row.iter_mut().enumerate() {
            let fx = signed_freq(x, w) / w as f64;
            *v *= (k * (fx * fx + fy * fy)).exp();
        }
    });
}

/// Phase correlation of a `fixed` and a `moving` plane of equal size: eqs. (3.6)–(3.8) with the
/// argmax restricted to |dx|, |dy| ≤ `max_shift`, refined to `1/upsample` px.
pub fn phase_correlate(fixed: &Plane, moving: &Plane, opts: &PhaseOptions) -> Result<Shift> {
    if !(opts.max_shift.is_finite() && opts.max_shift >= 0.0) || opts.upsample == 0 {
        return Err(Error::Invalid(format!(
            "phase correlation: max_shift ({}) must be finite and ≥ 0, upsample ({}) ≥ 1",
            opts.max_shift, opts.upsample
        )));
    }
    check_pair(
        fixed,
        moving,
        opts.max_shift,
        opts.max_shift,
        "phase correlation",
    )?;
    let (w, h) = (fixed.width, fixed.height);
    let mut r = cross_power(
        &spectrum(fixed, opts.window),
        &spectrum(moving, opts.window),
    );
    band_limit(&mut r, w, h, opts.bandwidth);
    let mut s = peak_of_cross_power(&r, w, h, opts.max_shift, opts.max_shift, opts.upsample);
    if !opts.window || opts.upsample <= 1 {
        return Ok(s);
    }
    // Window-following refinement: the fixed image is tapered on [a, n − a] and the moving one
    // by the same taper shifted by the current estimate, so that the windowed moving image is
    // (up to the residual) an exact translate of the windowed fixed one; this removes the bias
    // towards zero shift that a window fixed in the frame causes.
    let fx = spectrum_with_margin(
        fixed,
        s.dx.abs().ceil() + 1.0,
        s.dy.abs().ceil() + 1.0,
        0.0,
        0.0,
    );
    for _ in 0..3 {
        let (ax, ay) = (s.dx.abs().ceil() + 1.0, s.dy.abs().ceil() + 1.0);
        let ff = if ax.max(ay) > 0.0 {
            spectrum_with_margin(fixed, ax, ay, 0.0, 0.0)
        } else {
            fx.clone()
        };
        let fm = spectrum_with_margin(moving, ax, ay, s.dx, s.dy);
        let mut r = cross_power(&ff, &fm);
        band_limit(&mut r, w, h, opts.bandwidth);
        let bound_x = (s.dx.abs() + 2.0).min(opts.max_shift);
        let bound_y = (s.dy.abs() + 2.0).min(opts.max_shift);
        let next = peak_of_cross_power(&r, w, h, bound_x, bound_y, opts.upsample);
        let moved = (next.dx - s.dx).hypot(next.dy - s.dy);
        s = next;
        if moved < 0.5 / opts.upsample as f64 {
            break;
        }
    }
    Ok(s)
}

fn spectrum_with_margin(p: &Plane, ax: f64, ay: f64, sx: f64, sy: f64) -> Vec<Complex64> {
    let ax = ax.min(p.width as f64 / 4.0);
    let ay = ay.min(p.height as f64 / 4.0);
    windowed_spectrum(
        p,
        &hann_taper(p.width, ax, sx),
        &hann_taper(p.height, ay, sy),
    )
}

/// Locates the peak of `F⁻¹(r)` (eq. (3.7)) within `|dx| ≤ max_x`, `|dy| ≤ max_y` (eq. (3.8)) and
/// refines it by an upsampled DFT over a 1.5 px neighbourhood.
pub(crate) fn peak_of_cross_power(
    r: &[Complex64],
    w: usize,
    h: usize,
    max_x: f64,
    max_y: f64,
    upsample: usize,
) -> Shift {
    let mut corr = r.to_vec();
    fft2(&mut corr, w, h, true);
    // a perfect shift puts all of Σ|r| into the peak: normalise by it (= w·h unweighted)
    let n = r.iter().map(|v| v.norm()).sum::<f64>().max(1e-300);
    let mut best = (0.0, 0.0, f64::NEG_INFINITY);
    for y in 0..h {
        let sy = signed_freq(y, h);
        if sy.abs() > max_y {
            continue;
        }
        for x in 0..w {
            let sx = signed_freq(x, w);
            if sx.abs() > max_x {
                continue;
            }
            let v = corr[y * w + x].re / n;
            if v > best.2 {
                best = (sx, sy, v);
            }
        }
    }
    if upsample <= 1 {
        return Shift {
            dx: best.0,
            dy: best.1,
            confidence: best.2.clamp(0.0, 1.0),
        };
    }
    // upsampled DFT on a (1.5 px)² region centred on the integer peak
    let u = upsample as f64;
    let m = (1.5 * u).ceil() as usize;
    let off = (m / 2) as f64;
    let ys: Vec<f64> = (0..m).map(|i| best.1 + (i as f64 - off) / u).collect();
    let xs: Vec<f64> = (0..m).map(|i| best.0 + (i as f64 - off) / u).collect();
    let fx: Vec<f64> = (0..w).map(|k| signed_freq(k, w)).collect();
    let fy: Vec<f64> = (0..h).map(|k| signed_freq(k, h)).collect();
    let tau = 2.0 * std::f64::consts::PI;
    // kernels: ex[j][l] = exp(2πi·fx_l·x_j / w)
    let ex: Vec<Vec<Complex64>> = xs
        .iter()
        .map(|&x| {
            fx.iter()
                .map(|&f| Complex64::from_polar(1.0, tau * f * x / w as f64))
                .collect()
        })
        .collect();
    // t[k][j] = Σ_l r[k][l]·ex[j][l]
    let t: Vec<Vec<Complex64>> = (0..h)
        .into_par_iter()
        .map(|k| {
            let row = &r[k * w..(k + 1) * w];
            ex.iter()
                .map(|e| row.iter().zip(e).map(|(a, b)| a * b).sum())
                .collect()
        })
        .collect();
    let rows: Vec<(usize, usize, f64)> = ys
        .par_iter()
        .map(|&y| {
            let ey: Vec<Complex64> = fy
                .iter()
                .map(|&f| Complex64::from_polar(1.0, tau * f * y / h as f64))
                .collect();
            let mut bj = (0, f64::NEG_INFINITY);
            for j in 0..m {
                let v: Complex64 = t.iter().zip(&ey).map(|(tk, e)| tk[j] * e).sum();
                if v.re > bj.1 {
                    bj = (j, v.re);
                }
            }
            (0, bj.0, bj.1)
        })
        .collect();
    let (mut bi, mut bj, mut bv) = (0, 0, f64::NEG_INFINITY);
    for (i, &(_, j, v)) in rows.iter().enumerate() {
        if v > bv {
            (bi, bj, bv) = (i, j, v);
        }
    }
    Shift {
        dx: xs[bj],
        dy: ys[bi],
        confidence: (bv / n).clamp(0.0, 1.0),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::align::homography::Homography;
    use crate::align::synthetic::textured_pair;

    #[test]
    fn recovers_integer_and_subpixel_shifts() {
        let shifts = [(3.0, -7.0), (-12.25, 8.5), (0.37, -0.81), (21.6, 14.1)];
        let mut err = 0.0;
        for (i, &(dx, dy)) in shifts.iter().enumerate() {
            let (f, m) = textured_pair(i as u64 + 1, 96, 80, &Homography::translation(dx, dy), 0.0);
            let s = phase_correlate(&f, &m, &PhaseOptions::default()).unwrap();
            err += (s.dx - dx).hypot(s.dy - dy);
            assert!(s.confidence > 0.1, "confidence {}", s.confidence);
        }
        assert!(err / 4.0 < 0.05, "mean error {}", err / 4.0);
    }

    #[test]
    fn bad_inputs_are_errors() {
        let c = Plane::filled(96, 96, 0.3);
        let (f, _) = textured_pair(1, 96, 96, &Homography::identity(), 0.0);
        let o = PhaseOptions::default();
        assert!(phase_correlate(&f, &c, &o)
            .unwrap_err()
            .to_string()
            .contains("constant"));
        let small = Plane::filled(40, 40, 0.0);
        assert!(phase_correlate(&small, &small, &o)
            .unwrap_err()
            .to_string()
            .contains("smaller than"));
        let (g, _) = textured_pair(1, 90, 96, &Homography::identity(), 0.0);
        assert!(phase_correlate(&f, &g, &o)
            .unwrap_err()
            .to_string()
            .contains("differ"));
    }
}
