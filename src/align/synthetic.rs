//! Seeded procedural textures for registration tests and demos: a continuous function of the
//! plane (multi-octave smooth value noise, soft blobs and soft-edged rectangles) that can be
//! sampled at any sub-pixel position, so shifted, rotated and scaled renderings are exact.

use crate::align::homography::Homography;
use crate::align::raster::Plane;
use rand::{Rng, SeedableRng};
use rayon::prelude::*;

/// A continuous, seeded texture; see [`Texture::value`].
#[derive(Clone, Debug)]
pub struct Texture {
    seed: u64,
    octaves: Vec<(f64, f64, f64, f64)>,
    blobs: Vec<(f64, f64, f64, f64)>,
    rects: Vec<(f64, f64, f64, f64, f64, f64)>,
}

fn hash2(seed: u64, x: i64, y: i64) -> f64 {
    let mut h = seed
        ^ (x as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)
        ^ (y as u64).wrapping_mul(0xC2B2_AE3D_27D4_EB4F);
    h ^= h >> 33;
    h = h.wrapping_mul(0xFF51_AFD7_ED55_8CCD);
    h ^= h >> 33;
    h = h.wrapping_mul(0xC4CE_B9FE_1A85_EC53);
    h ^= h >> 33;
    (h >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0
}

#[inline]
fn quintic(t: f64) -> f64 {
    t * t * t * (t * (t * 6.0 - 15.0) + 10.0)
}

fn value_noise(seed: u64, x: f64, y: f64) -> f64 {
    let (xf, yf) = (x.floor(), y.floor());
    let (xi, yi) = (xf as i64, yf as i64);
    let (tx, ty) = (quintic(x - xf), quintic(y - yf));
    let a = hash2(seed, xi, yi);
    let b = hash2(seed, xi + 1, yi);
    let c = hash2(seed, xi, yi + 1);
    let d = hash2(seed, xi + 1, yi + 1);
    let top = a + (b - a) * tx;
    let bot = c + (d - c) * tx;
    top + (bot - top) * ty
}

fn soft_step(t: f64) -> f64 {
    // smooth 0→1 over t ∈ [-1, 1]
    let u = ((t + 1.0) / 2.0).clamp(0.0, 1.0);
    u * u * (3.0 - 2.0 * u)
}

impl Texture {
    /// A texture over roughly `[0, extent]²` with `n_features` blobs and rectangles.
    pub fn new(seed: u64, extent: f64, n_features: usize) -> Self {
        let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
        let periods = [48.0, 24.0, 12.0, 6.0];
        let octaves = periods
            .iter()
            .map(|&p: &f64| {
                (
                    1.0 / p,
                    p.powf(0.6),
                    rng.random::<f64>() * 1000.0,
                    rng.random::<f64>() * 1000.0,
                )
            })
            .collect();
        let blobs = (0..n_features)
            .map(|_| {
                (
                    rng.random::<f64>() * extent,
                    rng.random::<f64>() * extent,
                    rng.random_range(1.5..5.0),
                    rng.random_range(-8.0..8.0),
                )
            })
            .collect();
        let rects = (0..n_features / 2)
            .map(|_| {
                let (x, y) = (rng.random::<f64>() * extent, rng.random::<f64>() * extent);
                (
                    x,
                    y,
                    x + rng.random_range(6.0..30.0),
                    y + rng.random_range(6.0..30.0),
                    rng.random_range(-6.0..6.0),
                    rng.random_range(0.0..std::f64::consts::PI),
                )
            })
            .collect();
        Texture {
            seed,
            octaves,
            blobs,
            rects,
        }
    }

    /// The texture's value at `(x, y)` (unbounded; roughly zero-mean, a few units of spread).
    pub fn value(&self, x: f64, y: f64) -> f64 {
        let mut v = 0.0;
        for (i, &(f, a, ox, oy)) in self.octaves.iter().enumerate() {
            v += a * value_noise(self.seed.wrapping_add(i as u64), x * f + ox, y * f + oy);
        }
        for &(bx, by, s, a) in &self.blobs {
            let d2 = (x - bx).powi(2) + (y - by).powi(2);
            if d2 < 25.0 * s * s {
                v += a * (-d2 / (2.0 * s * s)).exp();
            }
        }
        for &(x0, y0, x1, y1, a, ang) in &self.rects {
            // rectangle rotated by `ang` about its first corner, soft edges ~1 px
            let (s, c) = ang.sin_cos();
            let (dx, dy) = (x - x0, y - y0);
            let (u, w) = (c * dx + s * dy, -s * dx + c * dy);
            let (lx, ly) = (x1 - x0, y1 - y0);
            if u > -2.0 && w > -2.0 && u < lx + 2.0 && w < ly + 2.0 {
                let inside = soft_step(u) * soft_step(lx - u) * soft_step(w) * soft_step(ly - w);
                v += a * inside;
            }
        }
        v
    }

    /// Renders `w × h` pixels, pixel `p` showing the texture at `map(p)`, linearly rescaled by
    /// `gain` and `offset` (`v·gain + offset`).
    pub fn render(&self, w: usize, h: usize, map: &Homography, gain: f64, offset: f64) -> Plane {
        let mut out = Plane::filled(w, h, 0.0);
        out.data.par_chunks_mut(w).enumerate().for_each(|(y, row)| {
            for (x, o) in row.iter_mut().enumerate() {
                let (u, v) = map
                    .apply(x as f64, y as f64)
                    .unwrap_or((f64::NAN, f64::NAN));
                *o = (self.value(u, v) * gain + offset) as f32;
            }
        });
        out
    }
}

/// A pair `(fixed, moving)` of `w × h` renderings of one texture such that
/// `fixed(H·p) = moving(p)` for the given `moving_to_fixed = H`, plus seeded Gaussian noise of
/// standard deviation `noise` (values around 0.5 with spread ~0.1).
pub fn textured_pair(
    seed: u64,
    w: usize,
    h: usize,
    moving_to_fixed: &Homography,
    noise: f64,
) -> (Plane, Plane) {
    let tex = Texture::new(seed, (w.max(h) as f64) * 1.5, (w * h) / 400);
    let off = Homography::translation(-(w as f64) * 0.25, -(h as f64) * 0.25);
    let fixed = tex.render(w, h, &off, 0.03, 0.5);
    let moving = tex.render(w, h, &off.compose(moving_to_fixed), 0.03, 0.5);
    let mut rng = rand::rngs::StdRng::seed_from_u64(seed ^ 0xA5A5);
    let normal = rand_distr::Normal::new(0.0, noise.max(1e-12)).expect("positive sigma");
    let mut add = |p: Plane| {
        let mut p = p;
        if noise > 0.0 {
            for v in p.data.iter_mut() {
                *v += rng.sample(normal) as f32;
            }
        }
        p
    };
    (add(fixed), add(moving))
}
