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
    /// Spatial index: per `CELL`-sized cell, the blobs and rectangles that may reach it.
    cells: std::collections::HashMap<(i64, i64), (Vec<u32>, Vec<u32>)>,
}

/// Cell size of the texture's spatial index, pixels.
const CELL: f64 = 32.0;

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
        let blobs: Vec<(f64, f64, f64, f64)> = (0..n_features)
            .map(|_| {
                (
                    rng.random::<f64>() * extent,
                    rng.random::<f64>() * extent,
                    rng.random_range(1.5..5.0),
                    rng.random_range(-8.0..8.0),
                )
            })
            .collect();
        let rects: Vec<(f64, f64, f64, f64, f64, f64)> = (0..n_features / 2)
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
        let mut cells: std::collections::HashMap<(i64, i64), (Vec<u32>, Vec<u32>)> =
            Default::default();
        let mut insert = |x0: f64, y0: f64, x1: f64, y1: f64, blob: bool, i: usize| {
            for cy in (y0 / CELL).floor() as i64..=(y1 / CELL).floor() as i64 {
                for cx in (x0 / CELL).floor() as i64..=(x1 / CELL).floor() as i64 {
                    let e = cells.entry((cx, cy)).or_default();
                    if blob {
                        e.0.push(i as u32);
                    } else {
                        e.1.push(i as u32);
                    }
                }
            }
        };
        for (i, &(bx, by, s, _)) in blobs.iter().enumerate() {
            insert(
                bx - 5.0 * s,
                by - 5.0 * s,
                bx + 5.0 * s,
                by + 5.0 * s,
                true,
                i,
            );
        }
        for (i, &(x0, y0, x1, y1, _, _)) in rects.iter().enumerate() {
            // a rotated rectangle stays within its diagonal's radius of the first corner
            let r = (x1 - x0).hypot(y1 - y0) + 2.0;
            insert(x0 - r, y0 - r, x0 + r, y0 + r, false, i);
        }
        Texture {
            seed,
            octaves,
            blobs,
            rects,
            cells,
        }
    }

    /// The texture's value at `(x, y)` (unbounded; roughly zero-mean, a few units of spread).
    pub fn value(&self, x: f64, y: f64) -> f64 {
        let mut v = 0.0;
        for (i, &(f, a, ox, oy)) in self.octaves.iter().enumerate() {
            v += a * value_noise(self.seed.wrapping_add(i as u64), x * f + ox, y * f + oy);
        }
        let Some((bl, rc)) = self
            .cells
            .get(&((x / CELL).floor() as i64, (y / CELL).floor() as i64))
        else {
            return v;
        };
        for &(bx, by, s, a) in bl.iter().map(|&i| &self.blobs[i as usize]) {
            let d2 = (x - bx).powi(2) + (y - by).powi(2);
            if d2 < 25.0 * s * s {
                v += a * (-d2 / (2.0 * s * s)).exp();
            }
        }
        for &(x0, y0, x1, y1, a, ang) in rc.iter().map(|&i| &self.rects[i as usize]) {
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

/// One frame of a [`SyntheticTrip`].
#[derive(Clone, Debug)]
pub struct TripFrame {
    /// RGB image (3 channels, RGB camera resolution).
    pub rgb: crate::align::raster::Raster,
    /// Thermal image (1 channel, thermal resolution).
    pub thermal: crate::align::raster::Raster,
    /// Whether the frame was rendered hazy and nearly featureless.
    pub textureless: bool,
}

/// A seeded cross-modal trip with a known calibration and a known residual.
#[derive(Clone, Debug)]
pub struct SyntheticTrip {
    /// The (imprecise) calibration the pre-alignment uses.
    pub calibration: crate::align::calibration::Calibration,
    /// The true residual in thermal pixels: true RGB → thermal = `residual · H_R→T`.
    pub residual: Homography,
    /// The frames.
    pub frames: Vec<TripFrame>,
}

impl SyntheticTrip {
    /// The true RGB → thermal homography.
    pub fn truth(&self) -> crate::error::Result<Homography> {
        Ok(self
            .residual
            .compose(&self.calibration.homography_rgb_to_thermal()?))
    }
}

/// A cross-modal maritime-like trip: a 160×128 thermal and a 200×150 RGB camera (different
/// focal lengths and orientations), a shared scene (sea texture, floating objects, a horizon)
/// seen with opposite contrast (hot objects bright in thermal, dark in RGB), modality-specific
/// low-frequency shading and noise, the camera panning between frames. Every
/// `textureless_every`-th frame (0: none) is hazy with almost no structure. The residual is a
/// small similarity (≈0.6°, 1% scale, a few pixels) that fine alignment must recover.
pub fn cross_modal_trip(seed: u64, n_frames: usize, textureless_every: usize) -> SyntheticTrip {
    use crate::align::calibration::{Calibration, CameraParams};
    use crate::align::raster::Raster;
    let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
    let (tw, th, rw, rh) = (160usize, 128usize, 200usize, 150usize);
    let cam = |w: usize, h: usize, f: f64, yaw: f64, pitch: f64, roll: f64| CameraParams {
        width: w as u32,
        height: h as u32,
        fx: f,
        fy: f,
        cx: (w as f64 - 1.0) / 2.0,
        cy: (h as f64 - 1.0) / 2.0,
        yaw_deg: yaw,
        pitch_deg: pitch,
        roll_deg: roll,
        dist: None,
    };
    let calibration = Calibration {
        thermal: cam(tw, th, 190.0, 0.4, -0.3, 0.2),
        rgb: cam(rw, rh, 200.0, -0.5, 0.6, -0.4),
    };
    let residual = Homography::similarity_about(
        1.0 + rng.random_range(-0.012..0.012),
        rng.random_range(-0.8..0.8),
        (tw as f64 - 1.0) / 2.0,
        (th as f64 - 1.0) / 2.0,
        rng.random_range(-4.0..4.0),
        rng.random_range(-4.0..4.0),
    );
    let truth = residual.compose(
        &calibration
            .homography_rgb_to_thermal()
            .expect("valid calibration"),
    );
    let structure = Texture::new(seed ^ 0x51, 2000.0, 4000);
    let shade_t = Texture::new(seed ^ 0x7A, 2000.0, 0);
    let shade_r = Texture::new(seed ^ 0x3C, 2000.0, 0);
    let normal = rand_distr::Normal::new(0.0, 0.01).expect("sigma");
    let horizon = th as f64 * 0.3;
    let frames = (0..n_frames)
        .map(|k| {
            let hazy = textureless_every > 0 && k % textureless_every == textureless_every - 1;
            let pan = Homography::translation(300.0 + 37.0 * k as f64, 250.0 + 23.0 * k as f64);
            let amp = if hazy { 0.02 } else { 1.0 };
            // scene value at thermal-frame point q for modality `thermal`
            let scene = |q: (f64, f64), thermal: bool| -> f64 {
                let (u, v) = pan.apply(q.0, q.1).unwrap_or(q);
                let s = structure.value(u, v) * 0.035 * amp;
                let sea = 1.0 / (1.0 + (-(q.1 - horizon) / if hazy { 8.0 } else { 1.5 }).exp());
                if thermal {
                    0.45 + 0.15 * sea + s + 0.004 * shade_t.value(u * 0.2, v * 0.2)
                } else {
                    0.65 - 0.2 * sea - 0.8 * s + 0.004 * shade_r.value(u * 0.2, v * 0.2)
                }
            };
            let mut thermal = Raster::zeros(tw, th, 1);
            for y in 0..th {
                for x in 0..tw {
                    let n: f64 = rng.sample(normal);
                    thermal.data[y * tw + x] =
                        (scene((x as f64, y as f64), true) + n).clamp(0.0, 1.0) as f32;
                }
            }
            let mut rgb = Raster::zeros(rw, rh, 3);
            for y in 0..rh {
                for x in 0..rw {
                    let q = truth.apply(x as f64, y as f64).unwrap_or((0.0, 0.0));
                    let v = scene(q, false);
                    for (c, g) in [0.9, 1.0, 1.1].iter().enumerate() {
                        let n: f64 = rng.sample(normal);
                        rgb.data[(y * rw + x) * 3 + c] = (v * g + n).clamp(0.0, 1.0) as f32;
                    }
                }
            }
            TripFrame {
                rgb,
                thermal,
                textureless: hazy,
            }
        })
        .collect();
    SyntheticTrip {
        calibration,
        residual,
        frames,
    }
}
