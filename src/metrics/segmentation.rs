//! Per-image pixel metrics of both seeds, and their means over a set of images.
//!
//! A pixel is predicted foreground when its confidence is strictly greater than the threshold
//! (seed 001 §5.1: "the pixels with a probability higher than the threshold"); seed 000
//! binarises at 0.7 by default (§VI.D).
//!
//! Empty denominators (0/0, e.g. no foreground in both prediction and ground truth) follow one
//! rule everywhere: the ratio is 1 when the image has no error (no FP and no FN) and 0 otherwise.

use super::counts::{ratio, PixelCounts};
use super::morphology::dilate_square;
use crate::error::{Error, Result};

/// Side of the square structuring element κ of seed 000 (eq. (4) and DSC*/IOU*, §VI.B).
pub const KAPPA: usize = 25;

/// Which seed's metric set an evaluation reports.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Protocol {
    /// Seed 000 §VI.B: DSC and IOU averaged over K = 2 classes, plus DSC*/IOU*.
    Seed000,
    /// Seed 001 §5.1: IoU, Dice, Matthews, precision, recall (foreground class).
    Seed001,
}

impl Protocol {
    /// Names of the metrics this protocol reports, in the order of [`Protocol::scores`].
    pub fn metric_names(self) -> &'static [&'static str] {
        match self {
            Protocol::Seed000 => &["dsc", "iou", "dsc_star", "iou_star"],
            Protocol::Seed001 => &["iou", "dice", "matthews", "precision", "recall"],
        }
    }

    /// Index (in [`Protocol::metric_names`]) of the IoU used to choose a threshold.
    pub fn iou_index(self) -> usize {
        match self {
            Protocol::Seed000 => 1,
            Protocol::Seed001 => 0,
        }
    }

    /// Default binarisation threshold of the protocol (0.7 for seed 000, 0.5 for seed 001).
    pub fn default_threshold(self) -> f32 {
        match self {
            Protocol::Seed000 => 0.7,
            Protocol::Seed001 => 0.5,
        }
    }

    /// The protocol's metrics from an image's counts (`star`: counts with far outliers removed,
    /// used by seed 000 only).
    pub fn scores(self, counts: &PixelCounts, star: &PixelCounts) -> Vec<f64> {
        match self {
            Protocol::Seed000 => Seed000Scores::from_counts(counts, star).to_vec(),
            Protocol::Seed001 => Seed001Scores::from_counts(counts).to_vec(),
        }
    }
}

/// Seed 000 §VI.B scores of one image (or their mean), all in [0, 1].
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Seed000Scores {
    /// DSC(X, Y) = 1/K Σ_k 2|X_k ∩ Y_k| / (|X_k| + |Y_k|), K = 2.
    pub dsc: f64,
    /// IOU(X, Y) = 1/K Σ_k |X_k ∩ Y_k| / |X_k ∪ Y_k|, K = 2.
    pub iou: f64,
    /// DSC(X*, Y) with X* = X ∩ (Y ⊕ κ).
    pub dsc_star: f64,
    /// IOU(X*, Y) with X* = X ∩ (Y ⊕ κ).
    pub iou_star: f64,
}

impl Seed000Scores {
    /// Scores from the counts of X against Y and of X* against Y.
    pub fn from_counts(c: &PixelCounts, star: &PixelCounts) -> Self {
        Seed000Scores {
            dsc: dsc_two_class(c),
            iou: iou_two_class(c),
            dsc_star: dsc_two_class(star),
            iou_star: iou_two_class(star),
        }
    }
    /// The scores in the order of [`Protocol::metric_names`].
    pub fn to_vec(&self) -> Vec<f64> {
        vec![self.dsc, self.iou, self.dsc_star, self.iou_star]
    }
}

/// DSC averaged over the foreground and background classes (K = 2).
fn dsc_two_class(c: &PixelCounts) -> f64 {
    let (tp, fp, fn_, tn) = (c.tp as f64, c.fp as f64, c.fn_ as f64, c.tn as f64);
    let perfect = c.is_perfect();
    0.5 * (ratio(2.0 * tp, 2.0 * tp + fp + fn_, perfect)
        + ratio(2.0 * tn, 2.0 * tn + fp + fn_, perfect))
}

/// IOU averaged over the foreground and background classes (K = 2).
fn iou_two_class(c: &PixelCounts) -> f64 {
    let (tp, fp, fn_, tn) = (c.tp as f64, c.fp as f64, c.fn_ as f64, c.tn as f64);
    let perfect = c.is_perfect();
    0.5 * (ratio(tp, tp + fp + fn_, perfect) + ratio(tn, tn + fp + fn_, perfect))
}

/// Seed 001 §5.1 scores of one image (or their mean), foreground class, all in [0, 1]
/// except Matthews in [−1, 1].
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Seed001Scores {
    /// eq. (5.1): TP / (TP + FP + FN).
    pub iou: f64,
    /// eq. (5.2): 2TP / (2TP + FP + FN).
    pub dice: f64,
    /// eq. (5.5): (TP·TN − FN·FP) / √((TP+FP)(TP+FN)(TN+FP)(TN+FN)).
    pub matthews: f64,
    /// eq. (5.4): TP / (TP + FP).
    pub precision: f64,
    /// eq. (5.3): TP / (TP + FN).
    pub recall: f64,
}

impl Seed001Scores {
    /// Scores from an image's counts.
    pub fn from_counts(c: &PixelCounts) -> Self {
        let (tp, fp, fn_, tn) = (c.tp as f64, c.fp as f64, c.fn_ as f64, c.tn as f64);
        let perfect = c.is_perfect();
        let den = ((tp + fp) * (tp + fn_) * (tn + fp) * (tn + fn_)).sqrt();
        Seed001Scores {
            iou: ratio(tp, tp + fp + fn_, perfect),
            dice: ratio(2.0 * tp, 2.0 * tp + fp + fn_, perfect),
            matthews: ratio(tp * tn - fn_ * fp, den, perfect),
            precision: ratio(tp, tp + fp, perfect),
            recall: ratio(tp, tp + fn_, perfect),
        }
    }
    /// The scores in the order of [`Protocol::metric_names`].
    pub fn to_vec(&self) -> Vec<f64> {
        vec![
            self.iou,
            self.dice,
            self.matthews,
            self.precision,
            self.recall,
        ]
    }
}

/// One image to evaluate: a foreground confidence map and a binary ground truth, row-major.
#[derive(Debug, Clone, Copy)]
pub struct SegImage<'a> {
    /// Foreground confidence in [0, 1] (seed 000's S(I)₂), `width × height`.
    pub confidence: &'a [f32],
    /// Ground-truth foreground, `width × height`.
    pub ground_truth: &'a [bool],
    /// Image width in pixels.
    pub width: usize,
    /// Image height in pixels.
    pub height: usize,
}

impl SegImage<'_> {
    /// Checks that both maps have `width × height` finite entries; `name` labels the error.
    pub fn validate(&self, name: &str) -> Result<()> {
        let n = self.width * self.height;
        if self.confidence.len() != n || self.ground_truth.len() != n {
            return Err(Error::Shape(format!(
                "{name}: confidence has {} values and ground truth {} for a {}×{} image",
                self.confidence.len(),
                self.ground_truth.len(),
                self.width,
                self.height
            )));
        }
        if let Some(i) = self.confidence.iter().position(|v| !v.is_finite()) {
            return Err(Error::Invalid(format!(
                "{name}: confidence at pixel ({}, {}) is {}",
                i % self.width.max(1),
                i / self.width.max(1),
                self.confidence[i]
            )));
        }
        Ok(())
    }
}

/// Confusion counts of one image at many thresholds at once, from per-bin histograms: the cost
/// is one pass over the pixels plus one over the thresholds.
#[derive(Debug, Clone)]
pub struct ThresholdCounts {
    /// Per threshold: counts of X against Y.
    pub counts: Vec<PixelCounts>,
    /// Per threshold: counts of X* = X ∩ (Y ⊕ κ) against Y (seed 000 DSC*/IOU*).
    pub star: Vec<PixelCounts>,
}

impl ThresholdCounts {
    /// Counts `image` at every threshold of `thresholds` (sorted ascending).
    pub fn new(image: &SegImage<'_>, thresholds: &[f32]) -> Self {
        let near = dilate_square(image.ground_truth, image.width, image.height, KAPPA);
        let bins = thresholds.len() + 1;
        // Bin b holds pixels with exactly b thresholds strictly below their confidence, so the
        // pixel is foreground at threshold j iff b > j.
        let mut fg = vec![0u64; bins];
        let mut bg_near = vec![0u64; bins];
        let mut bg_far = vec![0u64; bins];
        for ((&p, &g), &d) in image.confidence.iter().zip(image.ground_truth).zip(&near) {
            let b = thresholds.partition_point(|&t| t < p);
            if g {
                fg[b] += 1;
            } else if d {
                bg_near[b] += 1;
            } else {
                bg_far[b] += 1;
            }
        }
        let fg_total: u64 = fg.iter().sum();
        let bg_total: u64 = bg_near.iter().sum::<u64>() + bg_far.iter().sum::<u64>();
        let mut counts = vec![PixelCounts::default(); thresholds.len()];
        let mut star = counts.clone();
        let (mut tp, mut fp_near, mut fp_far) = (0u64, 0u64, 0u64);
        for j in (0..thresholds.len()).rev() {
            tp += fg[j + 1];
            fp_near += bg_near[j + 1];
            fp_far += bg_far[j + 1];
            let fp = fp_near + fp_far;
            counts[j] = PixelCounts {
                tp,
                fp,
                fn_: fg_total - tp,
                tn: bg_total - fp,
            };
            star[j] = PixelCounts {
                tp,
                fp: fp_near,
                fn_: fg_total - tp,
                tn: bg_total - fp_near,
            };
        }
        ThresholdCounts { counts, star }
    }
}

/// Thresholds a confidence map: foreground where `confidence > threshold`.
pub fn binarize(confidence: &[f32], threshold: f32) -> Vec<bool> {
    confidence.iter().map(|&p| p > threshold).collect()
}

/// Seed 000 scores of one image at `threshold`.
pub fn seed000_image(image: &SegImage<'_>, threshold: f32) -> Result<Seed000Scores> {
    image.validate("image")?;
    let tc = ThresholdCounts::new(image, &[threshold]);
    Ok(Seed000Scores::from_counts(&tc.counts[0], &tc.star[0]))
}

/// Seed 001 scores of one image at `threshold`.
pub fn seed001_image(image: &SegImage<'_>, threshold: f32) -> Result<Seed001Scores> {
    image.validate("image")?;
    let pred = binarize(image.confidence, threshold);
    Ok(Seed001Scores::from_counts(&PixelCounts::from_masks(
        &pred,
        image.ground_truth,
    )))
}

/// Mean of per-image score vectors (element-wise); an empty set gives an empty vector.
pub fn mean_scores(per_image: &[Vec<f64>]) -> Vec<f64> {
    let Some(first) = per_image.first() else {
        return Vec::new();
    };
    let mut sum = vec![0.0; first.len()];
    for s in per_image {
        for (a, b) in sum.iter_mut().zip(s) {
            *a += b;
        }
    }
    sum.iter().map(|v| v / per_image.len() as f64).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn img<'a>(conf: &'a [f32], gt: &'a [bool], w: usize, h: usize) -> SegImage<'a> {
        SegImage {
            confidence: conf,
            ground_truth: gt,
            width: w,
            height: h,
        }
    }

    #[test]
    fn hand_computed_seed001_case() {
        // 4×1 image: GT = [1,1,0,0]; prediction = [1,0,1,0] → TP 1, FP 1, FN 1, TN 1.
        let gt = [true, true, false, false];
        let conf = [0.9, 0.2, 0.8, 0.1];
        let s = seed001_image(&img(&conf, &gt, 4, 1), 0.5).unwrap();
        assert!((s.iou - 1.0 / 3.0).abs() < 1e-12);
        assert!((s.dice - 0.5).abs() < 1e-12);
        assert!((s.precision - 0.5).abs() < 1e-12);
        assert!((s.recall - 0.5).abs() < 1e-12);
        // MCC = (1·1 − 1·1) / √(2·2·2·2) = 0.
        assert!(s.matthews.abs() < 1e-12);
    }

    #[test]
    fn hand_computed_seed000_case() {
        // Same counts: fg IOU 1/3, bg IOU 1/3 → IOU 1/3; fg DSC 1/2, bg DSC 1/2 → DSC 1/2.
        let gt = [true, true, false, false];
        let conf = [0.9, 0.2, 0.8, 0.1];
        let s = seed000_image(&img(&conf, &gt, 4, 1), 0.7).unwrap();
        assert!((s.iou - 1.0 / 3.0).abs() < 1e-12);
        assert!((s.dsc - 0.5).abs() < 1e-12);
        // The FP at x = 2 lies within 12 px of the GT, so it is not a far outlier.
        assert_eq!(s.iou_star, s.iou);
    }

    #[test]
    fn far_outlier_is_removed_by_star_metrics() {
        // 40×1: GT at x = 0..2, prediction at x = 0..2 and a far outlier at x = 30.
        let w = 40;
        let mut gt = vec![false; w];
        let mut conf = vec![0.0f32; w];
        for x in 0..2 {
            gt[x] = true;
            conf[x] = 1.0;
        }
        conf[30] = 1.0;
        let s = seed000_image(&img(&conf, &gt, w, 1), 0.7).unwrap();
        // fg: TP 2, FP 1 → IOU 2/3; bg: TN 37, FP 1 → 37/38.
        assert!((s.iou - 0.5 * (2.0 / 3.0 + 37.0 / 38.0)).abs() < 1e-12);
        assert_eq!(s.iou_star, 1.0);
        assert_eq!(s.dsc_star, 1.0);
    }

    #[test]
    fn empty_prediction_empty_gt_and_all_background() {
        let gt = [false; 6];
        let conf = [0.0f32; 6];
        // Nothing predicted, nothing there: perfect on every metric.
        let s = seed001_image(&img(&conf, &gt, 3, 2), 0.5).unwrap();
        assert_eq!(s.to_vec(), vec![1.0; 5]);
        let s0 = seed000_image(&img(&conf, &gt, 3, 2), 0.7).unwrap();
        assert_eq!(s0.to_vec(), vec![1.0; 4]);
        // Empty prediction, non-empty GT: foreground metrics 0; seed 000 keeps the bg term.
        let gt2 = [true, false, false, false, false, false];
        let s = seed001_image(&img(&conf, &gt2, 3, 2), 0.5).unwrap();
        assert_eq!(s.to_vec(), vec![0.0; 5]);
        let s0 = seed000_image(&img(&conf, &gt2, 3, 2), 0.7).unwrap();
        assert!((s0.iou - 0.5 * (0.0 + 5.0 / 6.0)).abs() < 1e-12);
        // Empty GT, a false positive: IoU 0, precision 0, recall 0 (0/0 with an error).
        let conf3 = [0.9f32, 0.0, 0.0, 0.0, 0.0, 0.0];
        let s = seed001_image(&img(&conf3, &gt, 3, 2), 0.5).unwrap();
        assert_eq!((s.iou, s.precision, s.recall), (0.0, 0.0, 0.0));
    }

    #[test]
    fn threshold_counts_match_direct_counting() {
        let (w, h) = (31, 17);
        let mut state = 7u64;
        let mut rnd = || {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((state >> 40) as f32) / (1u64 << 24) as f32
        };
        let conf: Vec<f32> = (0..w * h).map(|_| rnd()).collect();
        let gt: Vec<bool> = (0..w * h).map(|i| (i % w) > 10 && (i % w) < 14).collect();
        let thr: Vec<f32> = (1..20).map(|i| i as f32 / 20.0).collect();
        let tc = ThresholdCounts::new(&img(&conf, &gt, w, h), &thr);
        let near = dilate_square(&gt, w, h, KAPPA);
        for (j, &t) in thr.iter().enumerate() {
            let pred = binarize(&conf, t);
            assert_eq!(tc.counts[j], PixelCounts::from_masks(&pred, &gt), "t = {t}");
            let pred_star: Vec<bool> = pred.iter().zip(&near).map(|(&a, &b)| a && b).collect();
            assert_eq!(
                tc.star[j],
                PixelCounts::from_masks(&pred_star, &gt),
                "t = {t}"
            );
        }
    }

    #[test]
    fn mismatched_sizes_are_errors() {
        let gt = [true; 4];
        let conf = [0.5f32; 5];
        let e = seed001_image(&img(&conf, &gt, 2, 2), 0.5).unwrap_err();
        assert!(e.to_string().contains("2×2"), "{e}");
    }
}
