//! Pixel confusion counts of a binary prediction against a binary ground truth.

/// True/false positive/negative pixel counts of one image (foreground = positive class).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct PixelCounts {
    /// Predicted foreground, ground-truth foreground.
    pub tp: u64,
    /// Predicted foreground, ground-truth background.
    pub fp: u64,
    /// Predicted background, ground-truth foreground.
    pub fn_: u64,
    /// Predicted background, ground-truth background.
    pub tn: u64,
}

impl PixelCounts {
    /// Counts a binary prediction against a binary ground truth of the same length.
    /// Panics never: the shorter length is used, callers check sizes first.
    pub fn from_masks(pred: &[bool], gt: &[bool]) -> Self {
        let mut c = PixelCounts::default();
        for (&p, &g) in pred.iter().zip(gt) {
            match (p, g) {
                (true, true) => c.tp += 1,
                (true, false) => c.fp += 1,
                (false, true) => c.fn_ += 1,
                (false, false) => c.tn += 1,
            }
        }
        c
    }

    /// Number of pixels counted.
    pub fn total(&self) -> u64 {
        self.tp + self.fp + self.fn_ + self.tn
    }

    /// True when the prediction has no error (no FP and no FN).
    pub fn is_perfect(&self) -> bool {
        self.fp == 0 && self.fn_ == 0
    }
}

/// `num / den`, with the convention used throughout the metrics for an empty denominator
/// (0/0): 1 when the image has no error at all (`perfect`), else 0.
pub(crate) fn ratio(num: f64, den: f64, perfect: bool) -> f64 {
    if den > 0.0 {
        num / den
    } else if perfect {
        1.0
    } else {
        0.0
    }
}
