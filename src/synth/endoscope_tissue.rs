//! Procedural tissue for the synthetic endoscope (seed 000 §VI.B: "different tissue
//! samples"): a colour palette, a multi-octave texture, branching vessels and wet specular
//! highlights, precomputed once per sequence on a canvas larger than the frame so the
//! endoscope can pan over it; optionally with the distractors of real endoscopy: grey or bright
//! patches (bone, cartilage, fibrin, mucus: metal-like in colour and gloss) and blood pools.

use super::noise::{fbm, hash4, unit, value_noise};

/// One tissue sample's look.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct TissueSample {
    /// Index of the preset.
    pub id: usize,
    /// Dark and light base colours (linear RGB).
    pub base: ([f64; 3], [f64; 3]),
    /// Vessel colour.
    pub vessel: [f64; 3],
    /// Texture scale (pixels per noise cell).
    pub scale: f64,
    /// Vessel density in [0, 1].
    pub vessels: f64,
}

/// The tissue presets: pink mucosa, inflamed red, pale/yellowish, dark red, bloody.
pub const TISSUE_SAMPLES: usize = 5;

impl TissueSample {
    /// Preset `id` (taken modulo [`TISSUE_SAMPLES`]).
    pub fn preset(id: usize) -> Self {
        let id = id % TISSUE_SAMPLES;
        let (base, vessel, scale, vessels) = match id {
            0 => (
                ([0.45, 0.16, 0.13], [0.85, 0.45, 0.4]),
                [0.35, 0.03, 0.04],
                38.0,
                0.6,
            ),
            1 => (
                ([0.5, 0.08, 0.06], [0.8, 0.28, 0.2]),
                [0.3, 0.01, 0.02],
                30.0,
                0.8,
            ),
            2 => (
                ([0.55, 0.35, 0.22], [0.9, 0.75, 0.55]),
                [0.45, 0.1, 0.08],
                48.0,
                0.4,
            ),
            3 => (
                ([0.3, 0.05, 0.05], [0.62, 0.2, 0.16]),
                [0.18, 0.01, 0.02],
                26.0,
                0.7,
            ),
            _ => (
                ([0.42, 0.06, 0.05], [0.75, 0.35, 0.3]),
                [0.25, 0.0, 0.01],
                34.0,
                1.0,
            ),
        };
        TissueSample {
            id,
            base,
            vessel,
            scale,
            vessels,
        }
    }
}

/// Distractors painted on the canvas.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Distractors {
    /// Grey or bright patches per `view_area` of canvas.
    pub grey_patches: f64,
    /// Share of the grey patches that are cylinder-shaded bars.
    pub bar_share: f64,
    /// Blood pools per `view_area` of canvas (and their darkness).
    pub blood: f64,
    /// Canvas area one field of view covers (canvas pixels²).
    pub view_area: f64,
    /// How metal-like the grey patches are (0 = warm bone white, 1 = `steel`'s colour).
    pub metal: f64,
    /// The instrument steel's diffuse colour in this video.
    pub steel: [f64; 3],
}

/// One elliptical, noise-edged blob on the canvas.
#[derive(Debug, Clone, Copy)]
struct Blob {
    centre: (f64, f64),
    radii: (f64, f64),
    angle: f64,
    colour: [f64; 3],
    gloss: f64,
    /// Shaded like a cylinder across its short axis (a metal-like bar), else flat.
    bar: bool,
    seed: u64,
}

impl Blob {
    /// Coverage in [0, 1] at canvas (x, y) — 1 inside, a soft noisy edge, 0 outside — and the
    /// position across the short axis (−1…1).
    fn coverage(&self, x: f64, y: f64) -> (f64, f64) {
        let (dx, dy) = (x - self.centre.0, y - self.centre.1);
        let (c, s) = (self.angle.cos(), self.angle.sin());
        let (u, v) = (
            (c * dx + s * dy) / self.radii.0,
            (-s * dx + c * dy) / self.radii.1,
        );
        // Bars are rounded rectangles (|u| flat along the axis), blobs ellipses.
        let r = if self.bar {
            (u.abs().powi(6) + v * v).sqrt().max(v.abs())
        } else {
            (u * u + v * v).sqrt()
        };
        if r > 1.6 {
            return (0.0, v);
        }
        let edge = 1.0 + 0.35 * (value_noise(self.seed, x * 0.12, y * 0.12) - 0.5);
        (((edge - r) / 0.12).clamp(0.0, 1.0), v)
    }

    /// The patch colour at short-axis position `v`: bars get a cylinder's diffuse fall-off and
    /// a specular streak along their axis (but not the instrument's brushed-metal lines).
    fn shade(&self, v: f64) -> ([f64; 3], f64) {
        if !self.bar {
            return (self.colour, 0.0);
        }
        let n = (1.0 - v.clamp(-1.0, 1.0).powi(2)).sqrt();
        let streak = (-((v - 0.3) / 0.18).powi(2)).exp();
        (
            self.colour.map(|c| c * (0.12 + 0.75 * n) + 0.5 * streak),
            streak,
        )
    }
}

fn blobs(seed: u64, d: &Distractors, width: usize, height: usize) -> Vec<Blob> {
    let views = (width * height) as f64 / d.view_area.max(1.0);
    let mut out = Vec::new();
    let side = d.view_area.sqrt();
    let n_grey = (d.grey_patches * views).round() as u64;
    let n_blood = (d.blood * views).round() as u64;
    for i in 0..n_grey + n_blood {
        let r = |k: u64| unit(hash4(seed, i, k, 0xB10B));
        let grey = i < n_grey;
        let centre = (r(0) * width as f64, r(1) * height as f64);
        // Bars (bone or cartilage ridges) are long against the CNN's receptive field.
        let bar = grey && r(10) < d.bar_share;
        let long = side
            * match (grey, bar) {
                (true, true) => 0.12 + 0.15 * r(2),
                (true, false) => 0.05 + 0.1 * r(2),
                _ => 0.04 + 0.08 * r(2),
            };
        let elong = match (grey, bar) {
            (true, true) => 3.0 + 3.0 * r(3),
            (true, false) => 1.0 + 2.5 * r(3),
            _ => 1.0 + r(3),
        };
        let colour = if grey {
            // Grey to bone white, nearly unsaturated, a little warm; towards the steel's hue
            // as the video's patches are more metal-like.
            let l = 0.4 + 0.45 * r(4);
            let bone = [l * (1.0 + 0.06 * r(5)), l, l * (0.9 + 0.06 * r(6))];
            let mean = d.steel.iter().sum::<f64>() / 3.0;
            let m = d.metal.clamp(0.0, 1.0);
            std::array::from_fn(|c| bone[c] * (1.0 - m) + d.steel[c] * l / mean.max(1e-6) * m)
        } else {
            let k = 0.12 + 0.12 * r(4);
            [k, k * 0.06, k * 0.06]
        };
        out.push(Blob {
            centre,
            radii: (long, long / elong),
            angle: std::f64::consts::PI * r(7),
            colour,
            gloss: if grey { 0.5 + 0.5 * r(8) } else { 0.8 },
            bar,
            seed: hash4(seed, i, 9, 0xB10B),
        });
    }
    out
}

/// A precomputed tissue canvas: linear RGB albedo and a specular-highlight strength map.
#[derive(Debug, Clone)]
pub struct TissueCanvas {
    /// Canvas width.
    pub width: usize,
    /// Canvas height.
    pub height: usize,
    /// Albedo per pixel.
    pub albedo: Vec<[f32; 3]>,
    /// Wetness (highlight strength 0–1) per pixel.
    pub wet: Vec<f32>,
}

impl TissueCanvas {
    /// Renders the canvas for `sample` with noise seed `seed` and the given distractors.
    pub fn new(
        sample: &TissueSample,
        seed: u64,
        width: usize,
        height: usize,
        distractors: &Distractors,
    ) -> Self {
        let blobs = blobs(seed ^ 0xD157, distractors, width, height);
        let n = width * height;
        let mut albedo = vec![[0.0f32; 3]; n];
        let mut wet = vec![0.0f32; n];
        use rayon::prelude::*;
        albedo
            .par_chunks_mut(width)
            .zip(wet.par_chunks_mut(width))
            .enumerate()
            .for_each(|(y, (arow, wrow))| {
                for x in 0..width {
                    let (fx, fy) = (x as f64 / sample.scale, y as f64 / sample.scale);
                    let t = fbm(seed, fx, fy, 4, 0.55);
                    let fold = fbm(seed ^ 0xF01D, fx * 0.3, fy * 0.3, 2, 0.5);
                    let mut c = [0.0f64; 3];
                    for (i, ci) in c.iter_mut().enumerate() {
                        *ci = sample.base.0[i] + (sample.base.1[i] - sample.base.0[i]) * t;
                        *ci *= 0.7 + 0.6 * fold;
                    }
                    // Vessels: thin ridges of two noise fields at different scales.
                    for (k, s) in [(0u64, 1.6), (1, 0.7)] {
                        let v = fbm(seed ^ (0xBE55 + k), fx * s, fy * s, 3, 0.5);
                        let ridge = 1.0 - (2.0 * v - 1.0).abs();
                        let width = 0.965 - 0.03 * k as f64;
                        if ridge > width {
                            let a = ((ridge - width) / (1.0 - width)).min(1.0)
                                * sample.vessels
                                * (0.6 + 0.4 * value_noise(seed ^ 0x77, fx * 0.5, fy * 0.5));
                            for (ci, vi) in c.iter_mut().zip(sample.vessel) {
                                *ci += (vi - *ci) * a;
                            }
                        }
                    }
                    // Rotated, two-octave field so highlights are blobs, not lattice squares.
                    let (rx, ry) = (0.8 * fx + 0.6 * fy, -0.6 * fx + 0.8 * fy);
                    let h = fbm(seed ^ 0x3E7, rx * 2.5, ry * 2.5, 2, 0.6);
                    let mut wet = (((h - 0.78) / 0.12).clamp(0.0, 1.0)).powi(2);
                    for b in &blobs {
                        let (a, v) = b.coverage(x as f64, y as f64);
                        if a > 0.0 {
                            // Streaky texture so patches are not flat discs.
                            let tex = 0.85 + 0.3 * value_noise(b.seed, fx * 6.0, fy * 1.5);
                            let (colour, streak) = b.shade(v);
                            for (ci, bi) in c.iter_mut().zip(colour) {
                                *ci += (bi * tex - *ci) * a;
                            }
                            let glint =
                                (value_noise(b.seed ^ 1, fx * 4.0, fy * 4.0) - 0.55).max(0.0) * 2.5;
                            wet = wet.max(a * b.gloss * glint.min(1.0).max(0.6 * streak));
                        }
                    }
                    arow[x] = [c[0] as f32, c[1] as f32, c[2] as f32];
                    wrow[x] = wet as f32;
                }
            });
        TissueCanvas {
            width,
            height,
            albedo,
            wet,
        }
    }

    /// Bilinear sample of albedo and wetness at canvas coordinates (clamped to the canvas).
    pub fn sample(&self, x: f64, y: f64) -> ([f64; 3], f64) {
        let x = x.clamp(0.0, (self.width - 1) as f64 - 1e-9);
        let y = y.clamp(0.0, (self.height - 1) as f64 - 1e-9);
        let (x0, y0) = (x.floor() as usize, y.floor() as usize);
        let (fx, fy) = (x - x0 as f64, y - y0 as f64);
        let i = |xx: usize, yy: usize| yy * self.width + xx;
        let (a, b, c, d) = (i(x0, y0), i(x0 + 1, y0), i(x0, y0 + 1), i(x0 + 1, y0 + 1));
        let w = [
            (1.0 - fx) * (1.0 - fy),
            fx * (1.0 - fy),
            (1.0 - fx) * fy,
            fx * fy,
        ];
        let mut col = [0.0; 3];
        for (ch, cv) in col.iter_mut().enumerate() {
            *cv = w[0] * self.albedo[a][ch] as f64
                + w[1] * self.albedo[b][ch] as f64
                + w[2] * self.albedo[c][ch] as f64
                + w[3] * self.albedo[d][ch] as f64;
        }
        let wet = w[0] * self.wet[a] as f64
            + w[1] * self.wet[b] as f64
            + w[2] * self.wet[c] as f64
            + w[3] * self.wet[d] as f64;
        (col, wet)
    }
}
