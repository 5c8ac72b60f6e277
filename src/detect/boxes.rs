//! Boxes from a foreground confidence map (seed 001 §5.2): threshold, 8-connected components,
//! one box per component, score = mean confidence of the component's pixels.

use super::components::label_components;
use crate::error::{Error, Result};
use crate::metrics::coco::CocoDetection;

/// One detected box.
#[derive(Debug, Clone, PartialEq)]
pub struct Detection {
    /// `[x, y, w, h]` pixel-extent box.
    pub bbox: [f64; 4],
    /// Mean confidence of the component.
    pub score: f64,
    /// Number of pixels of the component.
    pub pixels: u64,
}

impl Detection {
    /// The detection as a COCO result for `image_id` and `category_id`.
    pub fn to_coco(&self, image_id: u64, category_id: u64) -> CocoDetection {
        CocoDetection {
            image_id,
            category_id,
            bbox: self.bbox,
            score: self.score,
        }
    }
}

/// Thresholds `confidence` (`width × height`; foreground where `p > threshold`), labels the
/// 8-connected components and returns one box per component with at least `min_pixels`
/// pixels, in raster order of each component's first pixel.
pub fn boxes_from_confidence(
    confidence: &[f32],
    width: usize,
    height: usize,
    threshold: f32,
    min_pixels: u64,
) -> Result<Vec<Detection>> {
    if confidence.len() != width * height {
        return Err(Error::Shape(format!(
            "boxes: confidence map has {} values, expected {width}×{height}",
            confidence.len()
        )));
    }
    if let Some(i) = confidence.iter().position(|v| !v.is_finite()) {
        return Err(Error::Invalid(format!(
            "boxes: confidence at pixel ({}, {}) is {}",
            i % width,
            i / width,
            confidence[i]
        )));
    }
    let mask: Vec<bool> = confidence.iter().map(|&p| p > threshold).collect();
    let labels = label_components(&mask, width, height);
    let mut sums = vec![0.0f64; labels.components.len()];
    for (&l, &p) in labels.labels.iter().zip(confidence) {
        if l > 0 {
            sums[l as usize - 1] += p as f64;
        }
    }
    Ok(labels
        .components
        .iter()
        .zip(&sums)
        .filter(|(c, _)| c.pixels >= min_pixels)
        .map(|(c, &s)| Detection {
            bbox: c.bbox(),
            score: s / c.pixels as f64,
            pixels: c.pixels,
        })
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn two_blobs_with_mean_scores() {
        #[rustfmt::skip]
        let conf = [
            0.9, 0.7, 0.0, 0.0, 0.0,
            0.0, 0.0, 0.0, 0.0, 0.6,
            0.0, 0.0, 0.0, 0.8, 0.0,
        ];
        let d = boxes_from_confidence(&conf, 5, 3, 0.5, 1).unwrap();
        assert_eq!(d.len(), 2);
        assert_eq!(d[0].bbox, [0.0, 0.0, 2.0, 1.0]);
        assert!((d[0].score - 0.8).abs() < 1e-6);
        // Diagonal neighbours (4,1) and (3,2) form one component.
        assert_eq!(d[1].bbox, [3.0, 1.0, 2.0, 2.0]);
        assert!((d[1].score - 0.7).abs() < 1e-6);
        assert!(boxes_from_confidence(&conf, 5, 3, 0.5, 3)
            .unwrap()
            .is_empty());
    }

    #[test]
    fn wrong_size_is_an_error() {
        let e = boxes_from_confidence(&[0.0; 5], 2, 2, 0.5, 1).unwrap_err();
        assert!(e.to_string().contains("2×2"));
    }
}
