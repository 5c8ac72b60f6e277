//! TP/FP/FN, precision, recall and F1 of detections at IoU 0.5 per size class (seed 001
//! Tables 5.3–5.4), taken from the same greedy matching as COCO AP (maxDets 100, all scores).

/// Detection counts and the rates that stem from them.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct DetectionCounts {
    /// Detections matched to a non-ignored ground truth.
    pub tp: u64,
    /// Non-ignored detections matched to nothing.
    pub fp: u64,
    /// Non-ignored ground truths matched by nothing (`"fn"` in JSON).
    #[serde(rename = "fn")]
    pub fn_: u64,
    /// TP / (TP + FP) (eq. (5.4)); 0 when there are no detections.
    pub precision: f64,
    /// TP / (TP + FN) (eq. (5.3)); 0 when there is no ground truth.
    pub recall: f64,
    /// Harmonic mean of precision and recall; 0 when both are 0.
    pub f1: f64,
}

impl DetectionCounts {
    /// Builds the counts from raw TP/FP/FN.
    pub fn new(tp: u64, fp: u64, fn_: u64) -> Self {
        let p = if tp + fp > 0 {
            tp as f64 / (tp + fp) as f64
        } else {
            0.0
        };
        let r = if tp + fn_ > 0 {
            tp as f64 / (tp + fn_) as f64
        } else {
            0.0
        };
        let f1 = if p + r > 0.0 {
            2.0 * p * r / (p + r)
        } else {
            0.0
        };
        DetectionCounts {
            tp,
            fp,
            fn_,
            precision: p,
            recall: r,
            f1,
        }
    }

    /// Sums per-image evaluations given as (detection matched, detection ignored, ground
    /// truth ignored) at one IoU threshold.
    pub(crate) fn from_evals<'a>(
        evals: impl Iterator<Item = (&'a Vec<bool>, &'a Vec<bool>, &'a Vec<bool>)>,
    ) -> Self {
        let (mut tp, mut fp, mut npig) = (0u64, 0u64, 0u64);
        for (matched, ignored, gt_ignored) in evals {
            for (&m, &ig) in matched.iter().zip(ignored) {
                if ig {
                    continue;
                }
                if m {
                    tp += 1;
                } else {
                    fp += 1;
                }
            }
            npig += gt_ignored.iter().filter(|&&g| !g).count() as u64;
        }
        Self::new(tp, fp, npig.saturating_sub(tp))
    }
}
