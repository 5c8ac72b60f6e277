//! Training data from the synthetic generators (`crate::synth`), either rendered in memory
//! from a seed or read from a directory written by `fusionseg synth …` (layout in
//! `docs/datasets.md`), converted to the tensors the trainers take.
//!
//! * Maritime trips → [`AlignedPair`]s in the thermal frame, prepared exactly as `detect` and
//!   the demo prepare inference inputs (`detect::rgbt_input::prepare`: thermal stretched per
//!   frame to [0, 1], RGB warped onto the thermal frame — here with the rig's ground-truth
//!   alignment residual · H_R→T — bilinear resize), plus the thermal-frame object mask (nearest).
//! * Endoscope sequences → RGB frames in [0, 255] (and instrument masks in {0, 1}) resized to
//!   the requested size.

use super::wnet::AlignedPair;
use crate::align::calibration::Calibration;
use crate::align::homography::Homography;
use crate::align::raster::Raster;
use crate::detect::rgbt_input::{prepare, raster_tensor, resized};
use crate::error::{Error, Result};
use crate::nn::graph::ResizeMode;
use crate::synth::endoscope::{Difficulty, EndoscopeConfig, EndoscopeFrame, EndoscopeGenerator};
use crate::synth::endoscope_dataset::labelled_frames;
use crate::synth::{MaritimeConfig, MaritimeGenerator};
use crate::tensor::Tensor;
use rayon::prelude::*;
use std::path::{Path, PathBuf};

/// Where training data comes from.
#[derive(Clone, Debug, PartialEq)]
pub enum Source {
    /// A directory written by `fusionseg synth …`, or (maritime trips) a `fusionseg distill`
    /// selection file over the trips of one.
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

/// Binary `{0, 1}` mask from a grey image (> half of full scale is foreground), resized.
fn mask_tensor(r: &Raster, size: (usize, usize)) -> Result<Tensor> {
    let m = raster_tensor(r, 1.0);
    let m = resized(m, ResizeMode::Nearest, size)?;
    Tensor::new(
        m.shape(),
        m.data().iter().map(|&v| (v > 0.5) as u8 as f32).collect(),
    )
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
    Ok(AlignedPair {
        inputs: prepare(rgb, thermal, h_rt, size)?,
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
            let mut out = Vec::with_capacity(trips * frames);
            for t in 0..gen.trips.len() {
                let h = gen.true_rgb_to_thermal(t);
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
        Source::Dir(path) => {
            let selection = path.is_file().then(|| read_selection(path)).transpose()?;
            let dir = selection
                .as_ref()
                .map_or(path.as_path(), |s| s.root.as_path());
            let calib = Calibration::load(&dir.join("calib.json"))?;
            let base = crate::synth::maritime_calib::rgb_to_thermal(&calib);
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
                let ids: Vec<usize> = match selection.as_ref().and_then(|s| s.frames.get(&t)) {
                    Some(selected) => selected.clone(),
                    None => (0..frames).collect(),
                };
                for f in ids {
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

/// A `fusionseg distill` selection over trips of a `fusionseg synth maritime` directory.
struct MaritimeSelection {
    /// The synth directory holding the trips.
    root: PathBuf,
    /// Selected frame indices of each distilled trip.
    frames: std::collections::BTreeMap<usize, Vec<usize>>,
}

fn trip_index(dir: &Path) -> Option<usize> {
    dir.file_name()?
        .to_str()?
        .strip_prefix("trip_")?
        .parse()
        .ok()
}

fn read_selection(path: &Path) -> Result<MaritimeSelection> {
    let sel = crate::distill::selection::SelectionFile::load(path)?;
    let mut root: Option<PathBuf> = None;
    let mut frames = std::collections::BTreeMap::new();
    for t in &sel.trips {
        let bad = || {
            Error::format(
                path,
                format!(
                    "trip {} is not a trip_NNN folder of a `fusionseg synth maritime` directory",
                    t.dir.display()
                ),
            )
        };
        let index = trip_index(&t.dir).ok_or_else(bad)?;
        let parent = t.dir.parent().ok_or_else(bad)?.to_path_buf();
        if root.get_or_insert_with(|| parent.clone()) != &parent {
            return Err(Error::format(
                path,
                "the selection's trips are in more than one directory".to_string(),
            ));
        }
        frames.insert(index, Vec::new());
    }
    for img in sel.selected() {
        let frame = img
            .path
            .file_name()
            .and_then(|n| n.to_str())
            .and_then(|n| n.strip_suffix("_rgb.png"))
            .and_then(|n| n.parse::<usize>().ok())
            .ok_or_else(|| {
                Error::format(
                    path,
                    format!(
                        "{} is not an NNNN_rgb.png frame (distil with --suffix _rgb)",
                        img.path.display()
                    ),
                )
            })?;
        let index = trip_index(&sel.trips[img.trip].dir).expect("checked above");
        frames.entry(index).or_insert_with(Vec::new).push(frame);
    }
    let root = root.ok_or_else(|| Error::format(path, "the selection has no trips".to_string()))?;
    Ok(MaritimeSelection { root, frames })
}

/// The trips a selection file given as `--data` distils (their selected frames train; the
/// other trips validate), or `None` for any other source.
pub fn selected_trips(src: &Source) -> Result<Option<Vec<usize>>> {
    match src {
        Source::Dir(p) if p.is_file() => Ok(Some(read_selection(p)?.frames.into_keys().collect())),
        _ => Ok(None),
    }
}

fn read_json<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    serde_json::from_str(&text).map_err(|e| Error::format(path, format!("bad JSON: {e}")))
}

/// `[1, 3, h, w]` in [0, 255] from an RGB raster in [0, 1], resized to `size`.
fn rgb255(r: &Raster, size: (usize, usize)) -> Result<Tensor> {
    if r.channels != 3 {
        return Err(Error::Shape(format!(
            "endoscope frame has {} channel(s), expected RGB",
            r.channels
        )));
    }
    resized(raster_tensor(r, 255.0), ResizeMode::Bilinear, size)
}

/// PNG files of `dir`, sorted by name.
fn pngs(dir: &Path) -> Result<Vec<PathBuf>> {
    let rd = std::fs::read_dir(dir).map_err(|e| Error::io(dir, e))?;
    let mut v: Vec<PathBuf> = rd
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "png"))
        .collect();
    v.sort();
    Ok(v)
}

/// Labelled frames of `<dir>/<split>`: `images/NNNNN.png` with `masks/NNNNN_mask.png`.
fn labelled_dir(dir: &Path, count: usize, size: (usize, usize)) -> Result<Vec<(Tensor, Tensor)>> {
    if count == 0 {
        return Ok(vec![]);
    }
    let images = pngs(&dir.join("images"))?;
    if images.len() < count {
        return Err(Error::Invalid(format!(
            "{}: {} labelled frames, {count} needed",
            dir.display(),
            images.len()
        )));
    }
    images
        .iter()
        .take(count)
        .map(|img| {
            let stem = img.file_stem().and_then(|s| s.to_str()).unwrap_or_default();
            let mask = dir.join("masks").join(format!("{stem}_mask.png"));
            let r = Raster::load(img)?;
            let m = Raster::load(&mask)?;
            if (m.width, m.height) != (r.width, r.height) {
                return Err(Error::Shape(format!(
                    "{}: mask is {}×{}, its image {} is {}×{}",
                    mask.display(),
                    m.width,
                    m.height,
                    img.display(),
                    r.width,
                    r.height
                )));
            }
            Ok((rgb255(&r, size)?, mask_tensor(&m, size)?))
        })
        .collect()
}

/// Frames of the in-memory video 1 (one minute at 30 fps) that unlabelled and labelled frames
/// are spread over.
pub const VIDEO1_FRAMES: u64 = 1800;

/// `count` evenly spread indices of `0..total`.
fn spread(count: usize, total: u64) -> Vec<u64> {
    let n = count as u64;
    (0..n).map(|i| i * total / n.max(1)).collect()
}

fn endoscope_tensors(f: &EndoscopeFrame, size: (usize, usize)) -> Result<(Tensor, Tensor)> {
    let r = Raster::from_dynamic(&image::DynamicImage::ImageRgb8(f.image.clone()));
    let m = Raster::from_dynamic(&image::DynamicImage::ImageLuma8(f.mask.clone()));
    Ok((rgb255(&r, size)?, mask_tensor(&m, size)?))
}

fn video(seed: u64, sequence: u32) -> Result<EndoscopeGenerator> {
    EndoscopeGenerator::new(EndoscopeConfig::new(seed, sequence, Difficulty::Normal)?)
}

/// `count` unlabelled RGB frames of video 1 (`[1, 3, h, w]`, [0, 255]) at `size`.
pub fn endoscope_unlabelled(
    src: &Source,
    count: usize,
    size: (usize, usize),
) -> Result<Vec<Tensor>> {
    if count == 0 {
        return Err(Error::Invalid(
            "endoscope data: need at least 1 unlabelled frame".into(),
        ));
    }
    match src {
        Source::Synth { seed } => {
            let g = video(*seed, 0)?;
            spread(count, VIDEO1_FRAMES)
                .into_par_iter()
                .map(|i| Ok(endoscope_tensors(&g.render(i), size)?.0))
                .collect()
        }
        Source::Dir(dir) => {
            let d = dir.join("unlabelled").join("images");
            let files = pngs(&d)?;
            if files.len() < count {
                return Err(Error::Invalid(format!(
                    "{}: {} frames, {count} needed",
                    d.display(),
                    files.len()
                )));
            }
            let step = files.len() / count;
            (0..count)
                .map(|i| rgb255(&Raster::load(&files[i * step])?, size))
                .collect()
        }
    }
}

/// Labelled endoscope frames (RGB in [0, 255], masks in {0, 1}) at `size`: `train` and `val`
/// from video 1's labelled set (seed 000 𝔻_S: 30 + 20), `test` from video 2 (𝔻_T).
pub type Labelled = Vec<(Tensor, Tensor)>;

/// See [`Labelled`]; errors when the source has fewer frames than asked.
pub fn endoscope_labelled(
    src: &Source,
    train: usize,
    val: usize,
    test: usize,
    size: (usize, usize),
) -> Result<(Labelled, Labelled, Labelled)> {
    match src {
        Source::Synth { seed } => {
            let g1 = video(*seed, 0)?;
            let mut idx = labelled_frames(VIDEO1_FRAMES);
            if idx.len() < train + val {
                idx = spread(train + val, VIDEO1_FRAMES);
            }
            let render = |g: &EndoscopeGenerator, ids: Vec<u64>| -> Result<Labelled> {
                ids.into_par_iter()
                    .map(|i| endoscope_tensors(&g.render(i), size))
                    .collect()
            };
            let tr = render(&g1, idx[..train].to_vec())?;
            let va = render(&g1, idx[train..train + val].to_vec())?;
            let te = if test > 0 {
                render(&video(*seed, 1)?, spread(test, VIDEO1_FRAMES / 2))?
            } else {
                vec![]
            };
            Ok((tr, va, te))
        }
        Source::Dir(dir) => {
            let lab = dir.join("labelled");
            let te = if test > 0 {
                labelled_dir(&dir.join("test"), test, size)?
            } else {
                vec![]
            };
            Ok((
                labelled_dir(&lab.join("train"), train, size)?,
                labelled_dir(&lab.join("val"), val, size)?,
                te,
            ))
        }
    }
}
