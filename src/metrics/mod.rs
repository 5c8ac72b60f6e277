//! Segmentation and detection metrics: DSC/IoU (and the starred variants), Matthews,
//! precision/recall, threshold sweeps, COCO AP.
//!
//! * [`segmentation`] — per-image pixel metrics of seed 000 (§VI.B: DSC, IOU over K = 2
//!   classes, DSC*/IOU* with far outliers removed) and seed 001 (§5.1: eqs. (5.1)–(5.5)).
//! * [`sweep`] — confidence-threshold sweeps (Fig 5.1), CSV and PNG output.
//! * [`coco`] / [`coco_eval`] — COCO ground truth and results files, and the bbox AP of
//!   pycocotools' `COCOeval`, with COCO's or the thesis' area ranges (§5.2).
//! * [`detection_counts`] — TP/FP/FN, precision, recall and F1 at IoU 0.5 per size class
//!   (Tables 5.3–5.4).

pub mod coco;
pub mod coco_eval;
pub mod counts;
pub mod detection_counts;
pub mod morphology;
pub mod plot;
pub mod seg_files;
pub mod segmentation;
pub mod sweep;

pub use coco::{AreaRanges, CocoDetection, CocoGroundTruth};
pub use coco_eval::{evaluate_bbox, CocoSummary};
pub use counts::PixelCounts;
pub use segmentation::{Protocol, Seed000Scores, Seed001Scores};
