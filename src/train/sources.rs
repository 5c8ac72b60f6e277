//! Training data from the synthetic generators (`crate::synth`), either rendered in memory
//! from a seed or read from a directory written by `fusionseg synth …` (layout in
//! `docs/datasets.md`), converted to the tensors the trainers take.
//!
//! * Maritime trips → [`AlignedPair`]s in the thermal frame: thermal counts normalised per
//!   frame to [0, 1] (1st–99th percentile stretch, the 8-bit-like input seed 001 trains on),
//!   RGB warped onto the thermal frame with the rig's ground-truth alignment (residual ·
//!   H_R→T) and scaled to [0, 1], the thermal-frame object mask; all resized to the requested
//!   size (bilinear images, nearest masks).
//! * Endoscope sequences → RGB frames in [0, 255] (and instrument masks in {0, 1}) resized to
//!   the requested size.

use super::wnet::AlignedPair;
use crate::align::homography::Homography;
use crate::align::raster::Raster;
use crate::align::warp::warp_image;
use crate::backend::cpu::ops;
use crate::error::{Error, Result};
use crate::nn::graph::ResizeMode;
use crate::synth::{MaritimeCalibration, MaritimeConfig, MaritimeGenerator};
use crate::tensor::Tensor;
use std::path::{Path, PathBuf};

/// Where training data comes from.
#[derive(Clone, Debug, PartialEq)]
pub enum Source {
    /// A directory written by `fusionseg synth …`.
    Dir(PathBuf),
    /// Rendered in memory by the generator with this seed.
    Synth { seed: u64 },
}

impl Source {
    /// A short description for metadata and messages.
    pub fn describe(&self) -> String {
        match self {
            Source::Dir(p) => format!("dir:{}", p.display()),
            Source::Synth { seed } => format!("synth:seed={seed}"),
        }
    }
}

/// `[1, c, h, w]` from an interleaved raster, scaled by `k`.
fn raster_tensor(r: &Raster, k: f32) -> Tensor {
    let (w, h, c) = (r.width, r.height, r.channels);
    let mut d = vec![0.0; w * h * c];
    for y in 0..h {
        for x in 0..w {
            for ch in 0..c {
                d[(ch * h + y) * w + x] = k * r.data[(y * w + x) * c + ch];
            }
        }
    }
    Tensor::new([1, c, h, w], d).expect("raster shape")
}

fn resized(t: Tensor, mode: ResizeMode, (w, h): (usize, usize)) -> Result<Tensor> {
    if t.h() == h && t.w() == w {
        Ok(t)
    } else {
        ops::resize(&t, mode, h, w)
    }
}

/// Binary `{0, 1}` mask from a grey image (> half of full scale is foreground), resized.
fn mask_tensor(r: &Raster, size: (usize, usize)) -> Result<Tensor> {
    let m = raster_tensor(r, 1.0);
    let m = resized(m, ResizeMode::Nearest, size)?;
    Ok(Tensor::new(
        m.shape(),
        m.data().iter().map(|&v| (v > 0.5) as u8 as f32).collect(),
    )?)
}

/// Percentile stretch of a thermal plane to [0, 1].
fn normalise_thermal(t: &Tensor) -> Tensor {
    let mut v: Vec<f32> = t.data().to_vec();
    v.sort_by(f32::total_cmp);
    let lo = v[v.len() / 100];
    let hi = v[(v.len() * 99 / 100).min(v.len() - 1)];
    let span = (hi - lo).max(1e-6);
    Tensor::new(
        t.shape(),
        t.data()
            .iter()
            .map(|&x| ((x - lo) / span).clamp(0.0, 1.0))
            .collect(),
    )
    .expect("same shape")
}

fn to_homography(m: &glam::DMat3) -> Homography {
    Homography {
        m: crate::synth::maritime_calib::to_rows(m),
    }
}

/// One aligned pair from decoded images and the RGB→thermal map.
fn align_pair(
    rgb: &Raster,
    thermal: &Raster,
    mask: &Raster,
    h_rt: &Homography,
    trip: usize,
    size: (usize, usize),
) -> Result<AlignedPair> {
    let (tw, th) = (thermal.width, thermal.height);
    if mask.width != tw || mask.height != th {
        return Err(Error::Shape(format!(
            "trip {trip}: mask is {}×{}, thermal image {tw}×{th}",
            mask.width, mask.height
        )));
    }
    let warped = warp_image(rgb, h_rt, tw, th)?;
    let rgb_t = resized(raster_tensor(&warped, 1.0), ResizeMode::Bilinear, size)?;
    let thermal_t = resized(
        normalise_thermal(&raster_tensor(thermal, 1.0)),
        ResizeMode::Bilinear,
        size,
    )?;
    Ok(AlignedPair {
        rgb: rgb_t,
        thermal: thermal_t,
        mask: mask_tensor(mask, size)?,
        trip,
    })
}

/// `trips × frames` aligned maritime pairs at `size` (`(width, height)`, thermal frame).
pub fn maritime_pairs(
    src: &Source,
    trips: usize,
    frames: usize,
    size: (usize, usize),
) -> Result<Vec<AlignedPair>> {
    if trips == 0 || frames == 0 || size.0 < 16 || size.1 < 16 {
        return Err(Error::Invalid(format!(
            "maritime data: need ≥ 1 trip ({trips}), ≥ 1 frame ({frames}) and a size of at least 16×16 ({}×{})",
            size.0, size.1
        )));
    }
    match src {
        Source::Synth { seed } => {
            let gen = MaritimeGenerator::new(MaritimeConfig {
                seed: *seed,
                trips,
                frames,
                scale: size.0 as f64 / 640.0,
                ..MaritimeConfig::default()
            })?;
            let base = gen.calibration.rgb_to_thermal();
            let mut out = Vec::with_capacity(trips * frames);
            for (t, spec) in gen.trips.iter().enumerate() {
                let h = to_homography(&(spec.residual * base));
                for f in 0..frames {
                    let fr = gen.render(t, f)?;
                    let rgb = Raster::from_dynamic(&image::DynamicImage::ImageRgb8(fr.rgb));
                    let thermal =
                        Raster::from_dynamic(&image::DynamicImage::ImageLuma16(fr.thermal));
                    let mask = Raster::from_dynamic(&image::DynamicImage::ImageLuma8(fr.mask));
                    out.push(align_pair(&rgb, &thermal, &mask, &h, t, size)?);
                }
            }
            Ok(out)
        }
        Source::Dir(dir) => {
            let calib: MaritimeCalibration = read_json(&dir.join("calib.json"))?;
            let base = calib.rgb_to_thermal();
            let mut out = Vec::new();
            for t in 0..trips {
                let tdir = dir.join(format!("trip_{t:03}"));
                let residual: serde_json::Value = read_json(&tdir.join("residual.json"))?;
                let rows: [[f64; 3]; 3] = serde_json::from_value(residual["homography"].clone())
                    .map_err(|e| {
                        Error::format(tdir.join("residual.json"), format!("bad 'homography': {e}"))
                    })?;
                let r = glam::DMat3::from_cols_array_2d(&rows).transpose();
                let h = to_homography(&(r * base));
                for f in 0..frames {
                    let p = |s: &str| tdir.join(format!("{f:04}_{s}.png"));
                    let rgb = Raster::load(&p("rgb"))?;
                    let thermal = Raster::load(&p("thermal"))?;
                    let mask = Raster::load(&p("mask"))?;
                    out.push(align_pair(&rgb, &thermal, &mask, &h, t, size)?);
                }
            }
            Ok(out)
        }
    }
}

fn read_json<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    serde_json::from_str(&text).map_err(|e| Error::format(path, format!("bad JSON: {e}")))
}
