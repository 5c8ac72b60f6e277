//! COCO ground-truth and results files (bbox task), validated on load, and the area ranges
//! that split objects by size.

use crate::error::{Error, Result};
use serde::{Deserialize, Serialize};
use std::collections::{HashMap, HashSet};
use std::path::Path;

/// One image entry of a COCO ground-truth file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CocoImage {
    /// Image id (unique in the file).
    pub id: u64,
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// File name, relative to the data set folder (optional, as in pycocotools).
    #[serde(default)]
    pub file_name: String,
}

/// One ground-truth annotation (bbox task).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CocoAnnotation {
    /// Annotation id (unique in the file).
    pub id: u64,
    /// The image it belongs to.
    pub image_id: u64,
    /// Its category.
    pub category_id: u64,
    /// `[x, y, width, height]` in pixels, (x, y) the top-left corner.
    pub bbox: [f64; 4],
    /// Object area used for the area ranges; `width × height` of the box when absent.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub area: Option<f64>,
    /// 1 for a crowd region: matched by any number of detections, never counted as missed.
    #[serde(default)]
    pub iscrowd: u8,
    /// Free-form object type written by the generators (`boat`, `buoy`, …); ignored by eval.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub object_type: Option<String>,
}

impl CocoAnnotation {
    /// The area used for the area ranges.
    pub fn effective_area(&self) -> f64 {
        self.area.unwrap_or(self.bbox[2] * self.bbox[3])
    }
}

/// One category.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CocoCategory {
    /// Category id.
    pub id: u64,
    /// Category name.
    pub name: String,
}

/// A COCO ground-truth file (bbox task).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct CocoGroundTruth {
    /// Images.
    pub images: Vec<CocoImage>,
    /// Annotations.
    pub annotations: Vec<CocoAnnotation>,
    /// Categories.
    pub categories: Vec<CocoCategory>,
}

/// One detection of a COCO results file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CocoDetection {
    /// The image it belongs to.
    pub image_id: u64,
    /// Its category.
    pub category_id: u64,
    /// `[x, y, width, height]` in pixels.
    pub bbox: [f64; 4],
    /// Confidence score (higher = more confident).
    pub score: f64,
}

/// Checks a `[x, y, w, h]` box: finite, non-negative size.
fn check_box(bbox: &[f64; 4], what: &str) -> std::result::Result<(), String> {
    if bbox.iter().any(|v| !v.is_finite()) {
        return Err(format!("{what}: bbox {bbox:?} has a non-finite value"));
    }
    if bbox[2] < 0.0 || bbox[3] < 0.0 {
        return Err(format!(
            "{what}: bbox {bbox:?} has a negative size (width {}, height {})",
            bbox[2], bbox[3]
        ));
    }
    Ok(())
}

impl CocoGroundTruth {
    /// Parses and validates ground truth from JSON text; `path` names the source in errors.
    pub fn from_json(text: &str, path: &Path) -> Result<Self> {
        let gt: CocoGroundTruth = serde_json::from_str(text)
            .map_err(|e| Error::format(path, format!("not a COCO ground-truth file: {e}")))?;
        gt.validate().map_err(|msg| Error::format(path, msg))?;
        Ok(gt)
    }

    /// Reads and validates a ground-truth file.
    pub fn read(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        Self::from_json(&text, path)
    }

    /// Writes the file as JSON, atomically.
    pub fn write(&self, path: &Path) -> Result<()> {
        let text = serde_json::to_string(self)
            .map_err(|e| Error::format(path, format!("serialising COCO: {e}")))?;
        crate::io::write_atomic(path, text.as_bytes())
    }

    /// Checks unique ids, known image/category references and box sizes.
    pub fn validate(&self) -> std::result::Result<(), String> {
        let mut images = HashSet::new();
        for im in &self.images {
            if !images.insert(im.id) {
                return Err(format!("duplicate image id {}", im.id));
            }
        }
        let cats: HashSet<u64> = self.categories.iter().map(|c| c.id).collect();
        if cats.len() != self.categories.len() {
            return Err("duplicate category id".into());
        }
        let mut ids = HashSet::new();
        for a in &self.annotations {
            let what = format!("annotation id {}", a.id);
            if !ids.insert(a.id) {
                return Err(format!("duplicate {what}"));
            }
            if !images.contains(&a.image_id) {
                return Err(format!("{what}: unknown image_id {}", a.image_id));
            }
            if !cats.contains(&a.category_id) {
                return Err(format!("{what}: unknown category_id {}", a.category_id));
            }
            check_box(&a.bbox, &what)?;
            if let Some(area) = a.area {
                if !area.is_finite() || area < 0.0 {
                    return Err(format!("{what}: area {area} is not a non-negative number"));
                }
            }
        }
        Ok(())
    }

    /// Image sizes by id.
    pub fn image_sizes(&self) -> HashMap<u64, (u32, u32)> {
        self.images
            .iter()
            .map(|i| (i.id, (i.width, i.height)))
            .collect()
    }
}

/// Parses and validates a results file (a JSON array of detections) against `gt`: every
/// image id must be in the ground truth (as pycocotools' `loadRes` asserts).
pub fn detections_from_json(
    text: &str,
    path: &Path,
    gt: &CocoGroundTruth,
) -> Result<Vec<CocoDetection>> {
    let dets: Vec<CocoDetection> = serde_json::from_str(text)
        .map_err(|e| Error::format(path, format!("not a COCO results array: {e}")))?;
    let images: HashSet<u64> = gt.images.iter().map(|i| i.id).collect();
    for (i, d) in dets.iter().enumerate() {
        let what = format!("detection #{i}");
        check_box(&d.bbox, &what).map_err(|m| Error::format(path, m))?;
        if !d.score.is_finite() {
            return Err(Error::format(path, format!("{what}: score {}", d.score)));
        }
        if !images.contains(&d.image_id) {
            return Err(Error::format(
                path,
                format!("{what}: image_id {} is not in the ground truth", d.image_id),
            ));
        }
    }
    Ok(dets)
}

/// Reads a results file; see [`detections_from_json`].
pub fn read_detections(path: &Path, gt: &CocoGroundTruth) -> Result<Vec<CocoDetection>> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    detections_from_json(&text, path, gt)
}

/// Writes detections as a COCO results array, atomically.
pub fn write_detections(dets: &[CocoDetection], path: &Path) -> Result<()> {
    let text = serde_json::to_string(dets)
        .map_err(|e| Error::format(path, format!("serialising detections: {e}")))?;
    crate::io::write_atomic(path, text.as_bytes())
}

/// Which size classes AP and the detection counts are reported for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum AreaRanges {
    /// COCO: all [0, 1e10], small < 32², medium < 96², large (areas in px²).
    Coco,
    /// Seed 001 §5.2: valid ≥ 1.75², small < 8², medium < 20², large.
    Thesis,
}

impl AreaRanges {
    /// `(label, [min_area, max_area])` per size class, the first covering every size.
    pub fn ranges(self) -> Vec<(&'static str, [f64; 2])> {
        match self {
            AreaRanges::Coco => vec![
                ("all", [0.0, 1e10]),
                ("small", [0.0, 32.0 * 32.0]),
                ("medium", [32.0 * 32.0, 96.0 * 96.0]),
                ("large", [96.0 * 96.0, 1e10]),
            ],
            AreaRanges::Thesis => vec![
                ("valid", [1.75 * 1.75, 1e10]),
                ("small", [1.75 * 1.75, 8.0 * 8.0]),
                ("medium", [8.0 * 8.0, 20.0 * 20.0]),
                ("large", [20.0 * 20.0, 1e10]),
            ],
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const GT: &str = r#"{"images":[{"id":1,"width":10,"height":10,"file_name":"a.png"}],
        "annotations":[{"id":1,"image_id":1,"category_id":1,"bbox":[0,0,4,4],"iscrowd":0}],
        "categories":[{"id":1,"name":"object"}]}"#;

    #[test]
    fn parses_valid_ground_truth_and_defaults_area() {
        let gt = CocoGroundTruth::from_json(GT, Path::new("gt.json")).unwrap();
        assert_eq!(gt.annotations[0].effective_area(), 16.0);
    }

    #[test]
    fn malformed_json_names_the_file() {
        let e = CocoGroundTruth::from_json("{\"images\": [", Path::new("bad.json")).unwrap_err();
        assert!(e.to_string().contains("bad.json"), "{e}");
        let e = CocoGroundTruth::from_json("{\"images\": 3}", Path::new("bad.json")).unwrap_err();
        assert!(e.to_string().contains("COCO"), "{e}");
    }

    #[test]
    fn negative_box_size_is_rejected() {
        let bad = GT.replace("[0,0,4,4]", "[0,0,-4,4]");
        let e = CocoGroundTruth::from_json(&bad, Path::new("gt.json")).unwrap_err();
        assert!(e.to_string().contains("negative size"), "{e}");
        let gt = CocoGroundTruth::from_json(GT, Path::new("gt.json")).unwrap();
        let dt = r#"[{"image_id":1,"category_id":1,"bbox":[1,1,2,-1],"score":0.5}]"#;
        let e = detections_from_json(dt, Path::new("dt.json"), &gt).unwrap_err();
        assert!(e.to_string().contains("dt.json") && e.to_string().contains("negative"));
    }

    #[test]
    fn unknown_image_ids_are_rejected() {
        let gt = CocoGroundTruth::from_json(GT, Path::new("gt.json")).unwrap();
        let dt = r#"[{"image_id":7,"category_id":1,"bbox":[1,1,2,1],"score":0.5}]"#;
        let e = detections_from_json(dt, Path::new("dt.json"), &gt).unwrap_err();
        assert!(e.to_string().contains("image_id 7"), "{e}");
        let bad = GT.replace("\"image_id\":1", "\"image_id\":2");
        assert!(CocoGroundTruth::from_json(&bad, Path::new("gt.json")).is_err());
    }
}
