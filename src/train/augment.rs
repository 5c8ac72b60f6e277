//! Seeded geometric augmentation applied identically to every tensor of a sample: horizontal
//! flip, scale and rotation (seed 000 §VI.C, feature learning) and the random affine of seed
//! 001 §4.2 (scale, rotation, shear, translation). Images are resampled bilinearly, masks with
//! nearest neighbour; pixels mapped from outside the frame take the value 0. Optionally, modality
//! dropout blanks one sensor's channels of a sample ([`ModalityDropout`]), and RGB weather
//! veils a sample's RGB with fog, sun glare or night ([`RgbWeather`]).

use super::zeroed::zeroed;
use crate::bilinear::sample_zero_padded;
use crate::tensor::Tensor;
use rand::{Rng, RngCore};
use rayon::prelude::*;

/// Ranges of the random transform.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct AugmentConfig {
    /// Probability of a horizontal flip.
    pub flip_prob: f32,
    /// Scale factor drawn uniformly from `[1 − scale, 1 + scale]`.
    pub scale: f32,
    /// Rotation in degrees drawn uniformly from `[−rotate_deg, rotate_deg]`.
    pub rotate_deg: f32,
    /// Shear in degrees drawn uniformly from `[−shear_deg, shear_deg]`.
    pub shear_deg: f32,
    /// Translation as a fraction of the size, uniformly in `[−translate, translate]`.
    pub translate: f32,
    /// Blanks one sensor's channels of some samples (`None`: never; the seeds' recipes).
    #[serde(default)]
    pub modality_dropout: Option<ModalityDropout>,
    /// Veils the RGB of some samples with drawn fog, glare or night (`None`: never; the seeds'
    /// recipes).
    #[serde(default)]
    pub rgb_weather: Option<RgbWeather>,
}

/// Modality dropout (Neverova et al., "ModDrop", 2015): with probability `prob` a sample's
/// channels `channels.0..channels.1` of graph input `input` are set to 0, as if that sensor
/// had failed, so a fusion model also learns to segment from the other sensor alone.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ModalityDropout {
    /// Probability per sample, in [0, 1].
    pub prob: f32,
    /// Graph input holding the sensor.
    pub input: usize,
    /// Channel range `[start, end)` of the sensor in that input.
    pub channels: (usize, usize),
}

/// RGB weather: with probability `prob` a sample's RGB (channels `channels.0..channels.0 + 3`
/// of graph input `input`, sRGB in [0, 1]) is veiled as the maritime generator's adverse
/// conditions veil it (`synth::maritime_weather`), one of three drawn with equal chance, so a
/// fusion model learns to fall back on thermal where RGB is blind (see [`Veil`]).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct RgbWeather {
    /// Probability per sample, in [0, 1].
    pub prob: f32,
    /// Graph input holding the RGB channels.
    pub input: usize,
    /// First of the three RGB channels in that input.
    pub first_channel: usize,
}

/// One drawn RGB veil. Pixels black in all three channels (outside the RGB camera's view after
/// the warp onto the thermal frame) stay black.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Veil {
    /// Fog: `x·t + a·(1 − t)` in linear light, a grey airlight `a` and a transmission `t`.
    Fog {
        /// Airlight (linear), 0.5–0.9.
        airlight: f32,
        /// Transmission, 0–0.25.
        transmission: f32,
    },
    /// A low sun in view: `(x + g·exp(−r / width))·0.6` in linear light (the generator's veil
    /// and `GLARE_EXPOSURE`), `r` the distance to the sun at `(sun_x, sun_y)` in frame
    /// fractions.
    Glare {
        /// Sun position, fractions of the width and height.
        sun: (f32, f32),
        /// Veil e-folding distance, fraction of the width.
        width: f32,
        /// Veil peak (linear), 1.5–3.
        gain: f32,
    },
    /// Night: linear light times `gain`, 0.005–0.05.
    Night {
        /// Exposure factor.
        gain: f32,
    },
}

impl Veil {
    /// Draws one of the three veils with equal probability.
    pub fn random(rng: &mut dyn RngCore) -> Self {
        match rng.random_range(0..3) {
            0 => Veil::Fog {
                airlight: rng.random_range(0.5..0.9),
                transmission: rng.random_range(0.0..0.25),
            },
            1 => Veil::Glare {
                sun: (rng.random_range(0.15..0.85), rng.random_range(0.2..0.5)),
                width: rng.random_range(0.15..0.5),
                gain: rng.random_range(1.5..3.0),
            },
            _ => Veil::Night {
                gain: rng.random_range(0.005..0.05),
            },
        }
    }

    /// Veils the three `h×w` planes of `rgb` (R, G, B one after the other, sRGB in [0, 1]).
    pub fn apply(&self, rgb: &mut [f32], w: usize, h: usize) {
        let plane = w * h;
        debug_assert_eq!(rgb.len(), 3 * plane);
        let (r, rest) = rgb.split_at_mut(plane);
        let (g, b) = rest.split_at_mut(plane);
        for (i, ((r, g), b)) in r.iter_mut().zip(g).zip(b).enumerate() {
            if *r == 0.0 && *g == 0.0 && *b == 0.0 {
                continue;
            }
            let (x, y) = ((i % w) as f32 / w as f32, (i / w) as f32 / h as f32);
            for v in [r, g, b] {
                let lin = v.clamp(0.0, 1.0).powf(2.2);
                let out = match *self {
                    Veil::Fog {
                        airlight,
                        transmission,
                    } => lin * transmission + airlight * (1.0 - transmission),
                    Veil::Glare { sun, width, gain } => {
                        let dist = ((x - sun.0).powi(2)
                            + ((y - sun.1) * h as f32 / w as f32).powi(2))
                        .sqrt();
                        (lin + gain * (-dist / width).exp()) * GLARE_EXPOSURE
                    }
                    Veil::Night { gain } => lin * gain,
                };
                *v = out.clamp(0.0, 1.0).powf(1.0 / 2.2);
            }
        }
    }
}

/// The generator's exposure for a camera looking into the sun (`maritime_weather`).
const GLARE_EXPOSURE: f32 = crate::synth::maritime_weather::GLARE_EXPOSURE as f32;

impl AugmentConfig {
    /// Seed 000 feature learning: random flip, scaling and rotation.
    pub fn flip_scale_rotate() -> Self {
        Self {
            flip_prob: 0.5,
            scale: 0.1,
            rotate_deg: 10.0,
            shear_deg: 0.0,
            translate: 0.0,
            modality_dropout: None,
            rgb_weather: None,
        }
    }
    /// Seed 001: horizontal flip + Albumentations-style random affine.
    pub fn flip_affine() -> Self {
        Self {
            flip_prob: 0.5,
            scale: 0.1,
            rotate_deg: 10.0,
            shear_deg: 5.0,
            translate: 0.05,
            modality_dropout: None,
            rgb_weather: None,
        }
    }
    /// No augmentation (seed 000's segmentor training).
    pub fn none() -> Self {
        Self {
            flip_prob: 0.0,
            scale: 0.0,
            rotate_deg: 0.0,
            shear_deg: 0.0,
            translate: 0.0,
            modality_dropout: None,
            rgb_weather: None,
        }
    }
}

/// One drawn transform: the map from output pixel centre to source position
/// `src = A·(dst − centre) + centre + t`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Transform {
    /// Row-major 2×2 matrix acting on `(x, y)` offsets from the image centre.
    pub a: [f32; 4],
    /// Source offset in pixels `(tx, ty)`.
    pub t: [f32; 2],
}

impl Transform {
    /// The identity.
    pub fn identity() -> Self {
        Self {
            a: [1.0, 0.0, 0.0, 1.0],
            t: [0.0, 0.0],
        }
    }

    /// Draws a transform for a `w×h` frame.
    pub fn random(cfg: &AugmentConfig, w: usize, h: usize, rng: &mut dyn RngCore) -> Self {
        let mut uni = |r: f32| {
            if r > 0.0 {
                rng.random_range(-r..r)
            } else {
                0.0
            }
        };
        let s = 1.0 + uni(cfg.scale);
        let th = uni(cfg.rotate_deg).to_radians();
        let sh = uni(cfg.shear_deg).to_radians().tan();
        let tx = uni(cfg.translate) * w as f32;
        let ty = uni(cfg.translate) * h as f32;
        let flip = cfg.flip_prob > 0.0 && rng.random::<f32>() < cfg.flip_prob;
        // Forward map F = R(θ)·Sh·S·Flip; the source lookup uses F⁻¹.
        let (c, sn) = (th.cos(), th.sin());
        let f = if flip { -1.0 } else { 1.0 };
        // R·Sh = [[c, c·sh − sn], [sn, sn·sh + c]]; times s·diag(f, 1).
        let m = [s * f * c, s * (c * sh - sn), s * f * sn, s * (sn * sh + c)];
        let det = m[0] * m[3] - m[1] * m[2];
        let inv = [m[3] / det, -m[1] / det, -m[2] / det, m[0] / det];
        Self {
            a: inv,
            t: [-(inv[0] * tx + inv[1] * ty), -(inv[2] * tx + inv[3] * ty)],
        }
    }

    /// Resamples every channel of every image of `x` (bilinear when `smooth`, else nearest).
    pub fn apply(&self, x: &Tensor, smooth: bool) -> Tensor {
        if *self == Self::identity() {
            return x.clone();
        }
        let mut out = zeroed(x.shape());
        self.apply_into(x, smooth, out.data_mut());
        out
    }

    /// [`Self::apply`] into `out` (`x.len()` values).
    pub(crate) fn apply_into(&self, x: &Tensor, smooth: bool, out: &mut [f32]) {
        let [_, _, h, w] = x.shape();
        debug_assert_eq!(out.len(), x.len());
        if *self == Self::identity() {
            out.par_chunks_mut(h * w)
                .zip(x.data().par_chunks(h * w))
                .for_each(|(d, s)| d.copy_from_slice(s));
            return;
        }
        let (cx, cy) = ((w as f32 - 1.0) / 2.0, (h as f32 - 1.0) / 2.0);
        // Rows in parallel: each output pixel depends only on the transform and its plane.
        out.par_chunks_mut(w).enumerate().for_each(|(row, dst)| {
            let (p, y) = (row / h, row % h);
            let src = &x.data()[p * h * w..][..h * w];
            for (xx, d) in dst.iter_mut().enumerate() {
                let (dx, dy) = (xx as f32 - cx, y as f32 - cy);
                let sx = self.a[0] * dx + self.a[1] * dy + cx + self.t[0];
                let sy = self.a[2] * dx + self.a[3] * dy + cy + self.t[1];
                *d = if smooth {
                    sample_zero_padded(src, w, h, sx as f64, sy as f64)
                } else {
                    let (ix, iy) = (sx.round(), sy.round());
                    if ix >= 0.0 && iy >= 0.0 && (ix as usize) < w && (iy as usize) < h {
                        src[iy as usize * w + ix as usize]
                    } else {
                        0.0
                    }
                };
            }
        });
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn flip_only_mirrors_exactly() {
        let cfg = AugmentConfig {
            flip_prob: 1.0,
            ..AugmentConfig::none()
        };
        let mut rng = rand::rngs::StdRng::seed_from_u64(1);
        let t = Transform::random(&cfg, 5, 3, &mut rng);
        let x = Tensor::random([1, 2, 3, 5], 2, 0.0, 1.0);
        let y = t.apply(&x, true);
        for c in 0..2 {
            for r in 0..3 {
                for col in 0..5 {
                    assert!((y.at(0, c, r, col) - x.at(0, c, r, 4 - col)).abs() < 1e-5);
                }
            }
        }
        assert_eq!(t.apply(&x, false), y);
    }

    /// Each veil does what its weather does to a camera: fog flattens the contrast towards a
    /// grey, night darkens, glare brightens near the sun far more than away from it; pixels
    /// outside the RGB view stay black.
    #[test]
    fn veils_flatten_darken_or_brighten_and_keep_black_borders() {
        let (w, h) = (20, 10);
        let mut rgb: Vec<f32> = (0..3 * w * h)
            .map(|i| (i % 7) as f32 / 7.0 + 0.05)
            .collect();
        for c in 0..3 {
            rgb[c * w * h] = 0.0;
        }
        let spread = |v: &[f32]| {
            let (lo, hi) = v
                .iter()
                .fold((1.0f32, 0.0f32), |(l, u), &x| (l.min(x), u.max(x)));
            hi - lo
        };
        let veiled = |veil: Veil| {
            let mut v = rgb.clone();
            veil.apply(&mut v, w, h);
            assert!(
                (0..3).all(|c| v[c * w * h] == 0.0),
                "{veil:?} lit the border"
            );
            v
        };
        let fog = veiled(Veil::Fog {
            airlight: 0.7,
            transmission: 0.1,
        });
        assert!(spread(&fog[1..w * h]) < 0.35 * spread(&rgb[1..w * h]));
        let night = veiled(Veil::Night { gain: 0.01 });
        assert!(night.iter().zip(&rgb).all(|(n, x)| *n <= 0.2 * x + 1e-6));
        let glare = veiled(Veil::Glare {
            sun: (0.25, 0.5),
            width: 0.1,
            gain: 3.0,
        });
        let (near, far) = (5 * w + 5, 5 * w + 18);
        assert!(glare[near] > 0.95, "saturated at the sun: {}", glare[near]);
        assert!(glare[far] - rgb[far] < 0.5 * (glare[near] - rgb[near]));
        let mut rng = rand::rngs::StdRng::seed_from_u64(3);
        let kinds: Vec<u8> = (0..300)
            .map(|_| match Veil::random(&mut rng) {
                Veil::Fog { .. } => 0,
                Veil::Glare { .. } => 1,
                Veil::Night { .. } => 2,
            })
            .collect();
        assert!((0..3).all(|k| kinds.iter().filter(|&&x| x == k).count() > 70));
    }

    #[test]
    fn same_seed_same_transform_and_masks_stay_binary() {
        let cfg = AugmentConfig::flip_affine();
        let a = Transform::random(&cfg, 40, 30, &mut rand::rngs::StdRng::seed_from_u64(7));
        let b = Transform::random(&cfg, 40, 30, &mut rand::rngs::StdRng::seed_from_u64(7));
        assert_eq!(a, b);
        let mut m = Tensor::zeros([1, 1, 30, 40]);
        for y in 10..20 {
            for x in 10..25 {
                m.data_mut()[y * 40 + x] = 1.0;
            }
        }
        let w = a.apply(&m, false);
        assert!(w.data().iter().all(|&v| v == 0.0 || v == 1.0));
        let area = w.data().iter().sum::<f32>();
        assert!((area - 150.0).abs() < 60.0, "area {area}");
    }
}
