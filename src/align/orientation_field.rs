//! The images patch correlation compares (seed 001 §3.4): the contrast-sign invariant,
//! noise-normalised orientation field `D(x)` of [`crate::align::patches`], the smoothed intensity
//! in noise units, and the pixel-noise estimate both are normalised by.

use crate::align::preprocess::gaussian_blur;
use crate::align::raster::Plane;
use rayon::prelude::*;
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

/// The field `representation` selects, with smoothing `sigma` and (orientation only) the noise
/// floor factor `noise_factor`.
pub fn field(
    p: &Plane,
    valid: Option<&Plane>,
    representation: PatchRepresentation,
    sigma: f64,
    noise_factor: f64,
) -> (Plane, Plane) {
    if representation == PatchRepresentation::Intensity {
        intensity_field(p, valid, sigma)
    } else {
        orientation_field(p, valid, sigma, noise_factor)
    }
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::align::homography::Homography;
    use crate::align::synthetic::textured_pair;

    #[test]
    fn noise_estimate_matches_added_noise() {
        let (f, _) = textured_pair(4, 160, 128, &Homography::identity(), 0.0);
        let (g, _) = textured_pair(4, 160, 128, &Homography::identity(), 0.05);
        let (s0, s1) = (noise_sigma(&f, None), noise_sigma(&g, None));
        assert!(s0 < 0.01 && (s1 - 0.05).abs() < 0.01, "{s0} {s1}");
    }
}
