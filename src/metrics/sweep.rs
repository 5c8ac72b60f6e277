//! Evaluation of a set of images at one or many confidence thresholds; the threshold of a
//! sweep is chosen by maximum mean IoU (seed 001 §5.1, Fig 5.1).

use super::segmentation::{mean_scores, Protocol, SegImage, ThresholdCounts};
use crate::error::{Error, Result};
use rayon::prelude::*;
use std::path::Path;

/// Mean metrics of a set of images at each threshold of a sweep.
#[derive(Debug, Clone, serde::Serialize)]
pub struct SweepResult {
    /// The protocol whose metrics are reported.
    pub protocol: Protocol,
    /// Metric names, in the order of each row's values.
    pub metrics: Vec<String>,
    /// The thresholds, ascending.
    pub thresholds: Vec<f32>,
    /// `means[j][m]`: metric `m` averaged over the images at threshold `j`.
    pub means: Vec<Vec<f64>>,
    /// Index of the threshold with the highest mean IoU (the first one on a tie).
    pub best: usize,
    /// Number of images evaluated.
    pub images: usize,
}

impl SweepResult {
    /// The chosen threshold (maximum mean IoU).
    pub fn best_threshold(&self) -> f32 {
        self.thresholds[self.best]
    }
    /// The mean metrics at the chosen threshold.
    pub fn best_means(&self) -> &[f64] {
        &self.means[self.best]
    }

    /// The sweep as CSV: `threshold,<metric>,…`, one row per threshold.
    pub fn to_csv(&self) -> String {
        let mut s = format!("threshold,{}\n", self.metrics.join(","));
        for (t, row) in self.thresholds.iter().zip(&self.means) {
            let vals: Vec<String> = row.iter().map(|v| format!("{v:.6}")).collect();
            s.push_str(&format!("{t:.4},{}\n", vals.join(",")));
        }
        s
    }

    /// Writes the CSV atomically.
    pub fn write_csv(&self, path: &Path) -> Result<()> {
        crate::io::write_atomic(path, self.to_csv().as_bytes())
    }
}

/// The default sweep grid: 0.02, 0.04, …, 0.98, each the `f32` nearest to i/50 (the division
/// is correctly rounded), i.e. the value `--threshold 0.2` parses to.
pub fn default_thresholds() -> Vec<f32> {
    (1..50).map(|i| i as f32 / 50.0).collect()
}

/// Evaluates `images` at every threshold (ascending, in [0, 1]) and averages per-image
/// metrics over the images. `names` label the images in errors (one per image).
pub fn sweep(
    images: &[SegImage<'_>],
    names: &[String],
    thresholds: &[f32],
    protocol: Protocol,
) -> Result<SweepResult> {
    if thresholds.is_empty() {
        return Err(Error::Invalid("threshold sweep: no thresholds".into()));
    }
    if thresholds.windows(2).any(|w| w[0] >= w[1]) || thresholds.iter().any(|t| !t.is_finite()) {
        return Err(Error::Invalid(format!(
            "threshold sweep: thresholds must be finite and strictly ascending, got {thresholds:?}"
        )));
    }
    if images.is_empty() {
        return Err(Error::Invalid("evaluation: no images".into()));
    }
    for (i, im) in images.iter().enumerate() {
        let name = names.get(i).map(String::as_str).unwrap_or("image");
        im.validate(name)?;
    }
    // per_image[i][j] = metric vector of image i at threshold j.
    let per_image: Vec<Vec<Vec<f64>>> = images
        .par_iter()
        .map(|im| {
            let tc = ThresholdCounts::new(im, thresholds);
            tc.counts
                .iter()
                .zip(&tc.star)
                .map(|(c, s)| protocol.scores(c, s))
                .collect()
        })
        .collect();
    let means: Vec<Vec<f64>> = (0..thresholds.len())
        .map(|j| {
            let at_j: Vec<Vec<f64>> = per_image.iter().map(|p| p[j].clone()).collect();
            mean_scores(&at_j)
        })
        .collect();
    let iou = protocol.iou_index();
    let mut best = 0;
    for (j, m) in means.iter().enumerate() {
        if m[iou] > means[best][iou] {
            best = j;
        }
    }
    Ok(SweepResult {
        protocol,
        metrics: protocol
            .metric_names()
            .iter()
            .map(|s| s.to_string())
            .collect(),
        thresholds: thresholds.to_vec(),
        means,
        best,
        images: images.len(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn grid_values_are_the_thresholds_the_flag_parses_to() {
        let grid = default_thresholds();
        assert_eq!(grid.len(), 49);
        for (i, t) in grid.iter().enumerate() {
            let text = format!("{:.2}", (i + 1) as f64 / 50.0);
            assert_eq!(*t, text.parse::<f32>().unwrap(), "{text}");
        }
        assert_eq!(grid[9], 0.2f32);
    }

    #[test]
    fn best_threshold_maximises_mean_iou() {
        // GT foreground conf 0.6, background conf 0.3 and 0.8 (an outlier): thresholds below
        // 0.3 flood the image, above 0.6 lose the object, in [0.3, 0.6) only the outlier stays.
        let gt = [true, true, false, false];
        let conf = [0.6f32, 0.6, 0.3, 0.8];
        let im = SegImage {
            confidence: &conf,
            ground_truth: &gt,
            width: 4,
            height: 1,
        };
        let r = sweep(&[im], &["a".into()], &[0.2, 0.4, 0.7], Protocol::Seed001).unwrap();
        // t=0.2: TP2 FP2 → 0.5; t=0.4: TP2 FP1 → 2/3; t=0.7: TP0 FP1 FN2 → 0.
        assert_eq!(r.best, 1);
        assert!((r.means[0][0] - 0.5).abs() < 1e-12);
        assert!((r.best_means()[0] - 2.0 / 3.0).abs() < 1e-12);
        assert!(r
            .to_csv()
            .starts_with("threshold,iou,dice,matthews,precision,recall\n0.2000,"));
    }

    #[test]
    fn unsorted_thresholds_are_rejected() {
        let im = SegImage {
            confidence: &[0.5],
            ground_truth: &[true],
            width: 1,
            height: 1,
        };
        assert!(sweep(&[im], &[], &[0.5, 0.2], Protocol::Seed000).is_err());
    }
}
