//! Loading segmentation predictions and ground truths from folders for `eval seg`.
//!
//! Predictions: `.npy` confidence maps (`[h, w]`, `[1, 1, h, w]`, or `[1, 2, h, w]` whose
//! channel 1 is the foreground confidence S(I)₂) or grey PNGs (8-bit /255, 16-bit /65535).
//! Ground truths: PNG masks (foreground where the grey value is at least half the range) or
//! `.npy` (foreground > 0.5). Files pair by stem after dropping one of the suffixes
//! `_mask`, `_gt`, `_pred`, `_conf`, `_prob`; a stem ending in digits pairs by that frame
//! number (so `0007_pred.npy`, `frame_000007.png` from `fusionseg track` and `00007_mask.png`
//! from `fusionseg synth` all pair). A folder that holds files named for their role is read
//! for those only: predictions `_conf`, `_prob`, `_pred`; ground truths `_mask`, `_gt` — so a
//! `fusionseg detect` output folder (`_conf.npy` beside `_mask.png`) and a `fusionseg synth
//! maritime` trip folder (`_mask.png` beside `_rgb.png` and `_thermal.png`) can be passed as
//! they are.

use crate::error::{Error, Result};
use crate::tensor::Tensor;
use rayon::prelude::*;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// A loaded prediction/ground-truth pair.
#[derive(Debug, Clone)]
pub struct SegPair {
    /// The prediction's stem without its pairing suffix.
    pub name: String,
    /// Foreground confidence, row-major.
    pub confidence: Vec<f32>,
    /// Ground-truth foreground, row-major.
    pub ground_truth: Vec<bool>,
    /// Width in pixels.
    pub width: usize,
    /// Height in pixels.
    pub height: usize,
}

const SUFFIXES: [&str; 5] = ["_mask", "_gt", "_pred", "_conf", "_prob"];

/// Suffixes naming a prediction.
const PREDICTION_SUFFIXES: [&str; 3] = ["_conf", "_prob", "_pred"];

/// Suffixes naming a ground truth.
const GROUND_TRUTH_SUFFIXES: [&str; 2] = ["_mask", "_gt"];

/// The pairing key of a file name: the frame number when the stem (without suffix) ends in
/// digits, else the stem.
pub fn pairing_key(path: &Path) -> Option<String> {
    let stem = display_name(path)?;
    let stem = stem.as_str();
    let digits = stem.len() - stem.trim_end_matches(|c: char| c.is_ascii_digit()).len();
    match stem[stem.len() - digits..].parse::<u64>() {
        Ok(n) if digits > 0 => Some(n.to_string()),
        _ => Some(stem.to_string()),
    }
}

/// A prediction's stem without its pairing suffix (`0007_pred.npy` → `0007`), for messages.
fn display_name(path: &Path) -> Option<String> {
    let stem = path.file_stem()?.to_str()?;
    Some(
        SUFFIXES
            .iter()
            .find_map(|s| stem.strip_suffix(s))
            .unwrap_or(stem)
            .to_string(),
    )
}

/// Whether the file's stem ends in one of `suffixes`.
fn has_suffix(path: &Path, suffixes: &[&str]) -> bool {
    path.file_stem()
        .and_then(|s| s.to_str())
        .is_some_and(|s| suffixes.iter().any(|x| s.ends_with(x)))
}

/// `.npy` and `.png` files of a folder by pairing key — only those named for their `role`
/// (`role` suffixes) when there are any; two files with one key are an error.
fn list(dir: &Path, role: &[&str]) -> Result<BTreeMap<String, PathBuf>> {
    let rd = std::fs::read_dir(dir).map_err(|e| Error::io(dir, e))?;
    let mut files = Vec::new();
    for entry in rd {
        let path = entry.map_err(|e| Error::io(dir, e))?.path();
        let ext = path
            .extension()
            .and_then(|e| e.to_str())
            .map(str::to_ascii_lowercase);
        if matches!(ext.as_deref(), Some("npy") | Some("png")) {
            files.push(path);
        }
    }
    if files.iter().any(|p| has_suffix(p, role)) {
        files.retain(|p| has_suffix(p, role));
    }
    let mut out = BTreeMap::new();
    for path in files {
        if let Some(k) = pairing_key(&path) {
            if let Some(prev) = out.insert(k.clone(), path.clone()) {
                return Err(Error::Invalid(format!(
                    "{} and {} both pair under the name {k:?}",
                    prev.display(),
                    path.display()
                )));
            }
        }
    }
    Ok(out)
}

/// Reads a confidence map (`.npy`, or an 8- or 16-bit grey image scaled to [0, 1]): returns
/// (values, width, height). A map holding NaN or ±∞ is refused, naming the file.
pub fn read_confidence(path: &Path) -> Result<(Vec<f32>, usize, usize)> {
    let (v, w, h) = read_confidence_values(path)?;
    if let Some(i) = v.iter().position(|x| !x.is_finite()) {
        return Err(Error::format(
            path,
            format!(
                "confidence map holds a non-finite value ({}) at pixel ({}, {})",
                v[i],
                i % w.max(1),
                i / w.max(1)
            ),
        ));
    }
    Ok((v, w, h))
}

fn read_confidence_values(path: &Path) -> Result<(Vec<f32>, usize, usize)> {
    if is_npy(path) {
        let t = Tensor::read_npy(path)?;
        let (n, c, h, w) = (t.n(), t.c(), t.h(), t.w());
        if n != 1 || !(c == 1 || c == 2) {
            return Err(Error::format(
                path,
                format!(
                    "confidence map shape {:?}: expected [h, w], [1, 1, h, w] or [1, 2, h, w]",
                    t.shape()
                ),
            ));
        }
        Ok((t.plane(0, c - 1).to_vec(), w, h))
    } else {
        let img = image::open(path).map_err(|e| Error::Image {
            path: path.to_path_buf(),
            msg: e.to_string(),
        })?;
        let (w, h) = (img.width() as usize, img.height() as usize);
        Ok((img.to_luma32f().into_raw(), w, h))
    }
}

/// Reads a ground-truth mask: returns (mask, width, height).
pub fn read_mask(path: &Path) -> Result<(Vec<bool>, usize, usize)> {
    let (v, w, h) = if is_npy(path) {
        let t = Tensor::read_npy(path)?;
        if t.n() != 1 || t.c() != 1 {
            return Err(Error::format(
                path,
                format!(
                    "mask shape {:?}: expected [h, w] or [1, 1, h, w]",
                    t.shape()
                ),
            ));
        }
        (t.plane(0, 0).to_vec(), t.w(), t.h())
    } else {
        read_confidence(path)?
    };
    Ok((v.iter().map(|&p| p >= 0.5).collect(), w, h))
}

fn is_npy(path: &Path) -> bool {
    path.extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| e.eq_ignore_ascii_case("npy"))
}

/// Loads every prediction of `pred_dir` with its ground truth from `gt_dir`. Every
/// prediction needs a ground truth of the same size; ground truths without a prediction are
/// an error too (an evaluation that silently skips frames is misleading).
pub fn load_pairs(pred_dir: &Path, gt_dir: &Path) -> Result<Vec<SegPair>> {
    let preds = list(pred_dir, &PREDICTION_SUFFIXES)?;
    let gts = list(gt_dir, &GROUND_TRUTH_SUFFIXES)?;
    if preds.is_empty() {
        return Err(Error::Invalid(format!(
            "{}: no .npy or .png predictions",
            pred_dir.display()
        )));
    }
    if let Some(k) = gts.keys().find(|k| !preds.contains_key(*k)) {
        return Err(Error::Invalid(format!(
            "ground truth {} has no prediction in {}",
            gts[k].display(),
            pred_dir.display()
        )));
    }
    let items: Vec<(String, PathBuf, PathBuf)> = preds
        .into_iter()
        .map(|(k, p)| {
            let g = gts.get(&k).cloned().ok_or_else(|| {
                Error::Invalid(format!(
                    "prediction {} has no ground truth in {}",
                    p.display(),
                    gt_dir.display()
                ))
            })?;
            Ok((k, p, g))
        })
        .collect::<Result<_>>()?;
    items
        .par_iter()
        .map(|(k, p, g)| {
            let (conf, w, h) = read_confidence(p)?;
            let (mask, gw, gh) = read_mask(g)?;
            if (w, h) != (gw, gh) {
                return Err(Error::Shape(format!(
                    "{} is {w}×{h} but its ground truth {} is {gw}×{gh}",
                    p.display(),
                    g.display()
                )));
            }
            Ok(SegPair {
                name: display_name(p).unwrap_or_else(|| k.clone()),
                confidence: conf,
                ground_truth: mask,
                width: w,
                height: h,
            })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::pairing_key;
    use std::path::Path;

    #[test]
    fn keys_pair_by_frame_number_or_stem() {
        let key = |p: &str| pairing_key(Path::new(p)).unwrap();
        assert_eq!(key("a/frame_000007.png"), key("b/00007_mask.png"));
        assert_eq!(key("0007_pred.npy"), "7");
        assert_eq!(key("left_gt.png"), "left");
        assert_ne!(key("frame_000008.png"), key("00007_mask.png"));
    }
}
