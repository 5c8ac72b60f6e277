//! Image preprocessing before registration (seed 001 §3.4.1, Fig. 3.7): grayscale, percentile
//! normalisation, colour inversion, CLAHE, the Wallis filter, Gaussian blur and the Hann window.

use crate::align::raster::{Plane, Raster};
use crate::error::{Error, Result};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// Grayscale of an image (BT.601 luma for colour).
pub fn grayscale(img: &Raster) -> Plane {
    img.to_gray()
}

/// Colour inversion `v ↦ max + min − v` (keeps the value range).
pub fn invert(p: &Plane) -> Plane {
    let (lo, hi) = p.min_max();
    Plane {
        width: p.width,
        height: p.height,
        data: p.data.iter().map(|&v| hi + lo - v).collect(),
    }
}

/// Linear stretch so that the `lo_pct` and `hi_pct` percentiles map to 0 and 1, clamped.
/// Useful for 16-bit thermal images whose values occupy a narrow band.
pub fn normalize_percentile(p: &Plane, lo_pct: f64, hi_pct: f64) -> Plane {
    let mut sorted = p.data.clone();
    sorted.sort_unstable_by(|a, b| a.total_cmp(b));
    let pick = |q: f64| sorted[((q / 100.0) * (sorted.len() - 1) as f64).round() as usize];
    let (lo, hi) = (
        pick(lo_pct.clamp(0.0, 100.0)),
        pick(hi_pct.clamp(0.0, 100.0)),
    );
    let s = if hi > lo { 1.0 / (hi - lo) } else { 0.0 };
    Plane {
        width: p.width,
        height: p.height,
        data: p
            .data
            .iter()
            .map(|&v| ((v - lo) * s).clamp(0.0, 1.0))
            .collect(),
    }
}

/// Contrast-limited adaptive histogram equalisation [55] on `tiles × tiles` tiles with `bins`
/// histogram bins over the image's value range. `clip_limit` follows OpenCV: each bin is
/// clipped at `clip_limit · tile_pixels / bins` and the excess redistributed uniformly. Tile
/// mappings are interpolated bilinearly between tile centres. Output in `[0, 1]`.
pub fn clahe(p: &Plane, tiles: usize, clip_limit: f32, bins: usize) -> Result<Plane> {
    let (w, h) = (p.width, p.height);
    if tiles == 0 || bins < 2 {
        return Err(Error::Invalid(format!(
            "clahe: tiles ({tiles}) must be ≥ 1 and bins ({bins}) ≥ 2"
        )));
    }
    if w < tiles || h < tiles {
        return Err(Error::Invalid(format!(
            "clahe: image {w}x{h} is smaller than {tiles}x{tiles} tiles"
        )));
    }
    let (lo, hi) = p.min_max();
    let scale = if hi > lo {
        (bins - 1) as f32 / (hi - lo)
    } else {
        0.0
    };
    let bin_of = |v: f32| (((v - lo) * scale).round() as usize).min(bins - 1);
    let tx = |i: usize| (i * w / tiles, (i + 1) * w / tiles);
    let ty = |j: usize| (j * h / tiles, (j + 1) * h / tiles);
    // per-tile cumulative mappings to [0, 1]
    let luts: Vec<Vec<f32>> = (0..tiles * tiles)
        .into_par_iter()
        .map(|t| {
            let ((x0, x1), (y0, y1)) = (tx(t % tiles), ty(t / tiles));
            let mut hist = vec![0f32; bins];
            for y in y0..y1 {
                for x in x0..x1 {
                    hist[bin_of(p.at(x, y))] += 1.0;
                }
            }
            let n = ((x1 - x0) * (y1 - y0)) as f32;
            if clip_limit > 0.0 {
                let clip = (clip_limit * n / bins as f32).max(1.0);
                let mut excess = 0.0;
                for v in hist.iter_mut() {
                    if *v > clip {
                        excess += *v - clip;
                        *v = clip;
                    }
                }
                let add = excess / bins as f32;
                hist.iter_mut().for_each(|v| *v += add);
            }
            let mut acc = 0.0;
            hist.iter()
                .map(|&v| {
                    acc += v;
                    acc / n
                })
                .collect()
        })
        .collect();
    let centre =
        |i: usize, n: usize, len: usize| (i * len / n + (i + 1) * len / n) as f32 / 2.0 - 0.5;
    let mut out = Plane::filled(w, h, 0.0);
    out.data.par_chunks_mut(w).enumerate().for_each(|(y, row)| {
        // tile row indices and weight
        let fy = (0..tiles).map(|j| centre(j, tiles, h)).collect::<Vec<_>>();
        let (j0, j1, wy) = interp_index(&fy, y as f32);
        for (x, o) in row.iter_mut().enumerate() {
            let fx = (0..tiles).map(|i| centre(i, tiles, w));
            let fx: Vec<f32> = fx.collect();
            let (i0, i1, wx) = interp_index(&fx, x as f32);
            let b = bin_of(p.at(x, y));
            let l = |i: usize, j: usize| luts[j * tiles + i][b];
            let top = l(i0, j0) * (1.0 - wx) + l(i1, j0) * wx;
            let bot = l(i0, j1) * (1.0 - wx) + l(i1, j1) * wx;
            *o = top * (1.0 - wy) + bot * wy;
        }
    });
    Ok(out)
}

/// Neighbouring tile indices and the weight of the second for position `v` among centres `c`.
fn interp_index(c: &[f32], v: f32) -> (usize, usize, f32) {
    if v <= c[0] {
        return (0, 0, 0.0);
    }
    let last = c.len() - 1;
    if v >= c[last] {
        return (last, last, 0.0);
    }
    let i = c.iter().rposition(|&x| x <= v).unwrap_or(0).min(last - 1);
    (i, i + 1, (v - c[i]) / (c[i + 1] - c[i]))
}

/// Box mean over a `(2r+1)²` window (clamped at borders) via an integral image.
fn box_mean(data: &[f64], w: usize, h: usize, r: usize) -> Vec<f64> {
    let mut ii = vec![0f64; (w + 1) * (h + 1)];
    for y in 0..h {
        let mut row = 0.0;
        for x in 0..w {
            row += data[y * w + x];
            ii[(y + 1) * (w + 1) + x + 1] = ii[y * (w + 1) + x + 1] + row;
        }
    }
    let mut out = vec![0f64; w * h];
    out.par_chunks_mut(w).enumerate().for_each(|(y, orow)| {
        let (y0, y1) = (y.saturating_sub(r), (y + r + 1).min(h));
        for (x, o) in orow.iter_mut().enumerate() {
            let (x0, x1) = (x.saturating_sub(r), (x + r + 1).min(w));
            let s = ii[y1 * (w + 1) + x1] - ii[y0 * (w + 1) + x1] - ii[y1 * (w + 1) + x0]
                + ii[y0 * (w + 1) + x0];
            *o = s / ((x1 - x0) * (y1 - y0)) as f64;
        }
    });
    out
}

/// Parameters of the Wallis filter [57].
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct WallisParams {
    /// Half-size of the local window (window = `2·radius + 1`).
    pub radius: usize,
    /// Target mean.
    pub target_mean: f32,
    /// Target standard deviation.
    pub target_std: f32,
    /// Brightness forcing constant `b ∈ [0, 1]`.
    pub brightness: f32,
    /// Contrast expansion constant `c ∈ [0, 1]`.
    pub contrast: f32,
}

impl Default for WallisParams {
    fn default() -> Self {
        WallisParams {
            radius: 15,
            target_mean: 0.5,
            target_std: 0.2,
            brightness: 0.5,
            contrast: 0.8,
        }
    }
}

/// The Wallis filter: `g = (f − m)·c·σ_t / (c·σ + (1 − c)·σ_t) + b·m_t + (1 − b)·m` with the
/// local mean `m` and standard deviation `σ` over a box window.
pub fn wallis(p: &Plane, prm: &WallisParams) -> Plane {
    let (w, h) = (p.width, p.height);
    let f: Vec<f64> = p.data.iter().map(|&v| v as f64).collect();
    let f2: Vec<f64> = f.iter().map(|v| v * v).collect();
    let m = box_mean(&f, w, h, prm.radius);
    let m2 = box_mean(&f2, w, h, prm.radius);
    let (c, b) = (prm.contrast as f64, prm.brightness as f64);
    let (mt, st) = (prm.target_mean as f64, prm.target_std as f64);
    let data = (0..w * h)
        .map(|i| {
            let s = (m2[i] - m[i] * m[i]).max(0.0).sqrt();
            let gain = c * st / (c * s + (1.0 - c) * st);
            ((f[i] - m[i]) * gain + b * mt + (1.0 - b) * m[i]) as f32
        })
        .collect();
    Plane {
        width: w,
        height: h,
        data,
    }
}

/// Normalised 1-D Gaussian kernel of radius `ceil(3σ)`.
pub fn gaussian_kernel(sigma: f32) -> Vec<f32> {
    let r = (3.0 * sigma).ceil().max(1.0) as i32;
    let k: Vec<f32> = (-r..=r)
        .map(|i| (-(i * i) as f32 / (2.0 * sigma * sigma)).exp())
        .collect();
    let s: f32 = k.iter().sum();
    k.into_iter().map(|v| v / s).collect()
}

/// Separable Gaussian blur with standard deviation `sigma` (clamp-to-edge borders);
/// `sigma ≤ 0` returns a copy.
pub fn gaussian_blur(p: &Plane, sigma: f32) -> Plane {
    if sigma <= 0.0 {
        return p.clone();
    }
    let k = gaussian_kernel(sigma);
    let r = (k.len() / 2) as isize;
    let (w, h) = (p.width, p.height);
    let mut tmp = vec![0f32; w * h];
    tmp.par_chunks_mut(w).enumerate().for_each(|(y, row)| {
        let src = &p.data[y * w..(y + 1) * w];
        for (x, o) in row.iter_mut().enumerate() {
            let mut s = 0.0;
            for (i, kv) in k.iter().enumerate() {
                let xx = (x as isize + i as isize - r).clamp(0, w as isize - 1) as usize;
                s += kv * src[xx];
            }
            *o = s;
        }
    });
    let mut out = vec![0f32; w * h];
    out.par_chunks_mut(w).enumerate().for_each(|(y, row)| {
        for (x, o) in row.iter_mut().enumerate() {
            let mut s = 0.0;
            for (i, kv) in k.iter().enumerate() {
                let yy = (y as isize + i as isize - r).clamp(0, h as isize - 1) as usize;
                s += kv * tmp[yy * w + x];
            }
            *o = s;
        }
    });
    Plane {
        width: w,
        height: h,
        data: out,
    }
}

/// The periodic Hann window `0.5·(1 − cos(2π i / n))` of length `n`.
pub fn hann(n: usize) -> Vec<f64> {
    (0..n)
        .map(|i| 0.5 * (1.0 - (2.0 * std::f64::consts::PI * i as f64 / n as f64).cos()))
        .collect()
}

/// Multiplies the plane by a separable 2-D Hann window.
pub fn apply_hann(p: &Plane) -> Plane {
    let (wx, wy) = (hann(p.width), hann(p.height));
    let mut out = p.clone();
    for (i, v) in out.data.iter_mut().enumerate() {
        *v *= (wx[i % p.width] * wy[i / p.width]) as f32;
    }
    out
}

/// A preprocessing chain, applied in this order: percentile normalisation, CLAHE, Wallis,
/// inversion, Gaussian blur (the RGB chain of Fig. 3.7 is CLAHE + inversion + blur).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Preprocess {
    /// Stretch the 1st–99th percentiles to `[0, 1]` first.
    pub normalize: bool,
    /// CLAHE clip limit and tile count (`None`: off).
    pub clahe: Option<(f32, usize)>,
    /// Wallis filter (`None`: off).
    pub wallis: Option<WallisParams>,
    /// Colour inversion.
    pub invert: bool,
    /// Gaussian blur sigma in pixels (0: off).
    pub blur_sigma: f32,
}

impl Preprocess {
    /// No preprocessing beyond normalisation.
    pub fn plain() -> Self {
        Preprocess {
            normalize: true,
            clahe: None,
            wallis: None,
            invert: false,
            blur_sigma: 0.0,
        }
    }

    /// The RGB chain of Fig. 3.7: CLAHE (clip 2, 8×8 tiles), inversion, blur σ = 1.
    pub fn rgb_default() -> Self {
        Preprocess {
            normalize: true,
            clahe: Some((2.0, 8)),
            wallis: None,
            invert: true,
            blur_sigma: 1.0,
        }
    }

    /// The thermal chain: normalisation, CLAHE (clip 2, 8×8 tiles), blur σ = 1.
    pub fn thermal_default() -> Self {
        Preprocess {
            invert: false,
            ..Self::rgb_default()
        }
    }

    /// Runs the chain.
    pub fn apply(&self, p: &Plane) -> Result<Plane> {
        let mut q = if self.normalize {
            normalize_percentile(p, 1.0, 99.0)
        } else {
            p.clone()
        };
        if let Some((clip, tiles)) = self.clahe {
            let t = tiles.min(q.width).min(q.height).max(1);
            q = clahe(&q, t, clip, 256)?;
        }
        if let Some(prm) = &self.wallis {
            q = wallis(&q, prm);
        }
        if self.invert {
            q = invert(&q);
        }
        Ok(gaussian_blur(&q, self.blur_sigma))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ramp(w: usize, h: usize) -> Plane {
        Plane::from_vec(
            w,
            h,
            (0..w * h)
                .map(|i| ((i % w) as f32 / w as f32).powi(3))
                .collect(),
        )
        .unwrap()
    }

    #[test]
    fn filters_behave() {
        let p = ramp(64, 32);
        let inv = invert(&p);
        assert!((inv.data[0] - p.data[63]).abs() < 1e-6);
        let b = gaussian_blur(&Plane::filled(16, 16, 0.7), 2.0);
        assert!(b.data.iter().all(|v| (v - 0.7).abs() < 1e-5));
        let c = clahe(&p, 4, 2.0, 256).unwrap();
        let (lo, hi) = c.min_max();
        assert!(lo >= 0.0 && hi <= 1.0 + 1e-6);
        // CLAHE stretches a low-contrast image
        let low = Plane::from_vec(64, 32, p.data.iter().map(|v| 0.4 + 0.05 * v).collect()).unwrap();
        let cl = clahe(&low, 4, 4.0, 256).unwrap();
        assert!(cl.mean_std().1 > 5.0 * low.mean_std().1);
        let wl = wallis(&p, &WallisParams::default());
        let (m, _) = wl.mean_std();
        assert!((m - 0.5).abs() < 0.2, "wallis mean {m}");
        let hn = hann(8);
        assert!(hn[0] == 0.0 && (hn[4] - 1.0).abs() < 1e-12);
        assert!(clahe(&ramp(3, 3), 4, 2.0, 256).is_err());
    }
}
