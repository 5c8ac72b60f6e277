//! `fusionseg train gbdt`: the GBDT baseline trained on the labelled endoscope frames (seed 000
//! 𝔻_S, no augmentation), scored on the validation and held-out test frames with the seed's
//! metrics (threshold 0.7, the map upsampled by nearest neighbour to the frame size, §VI.D).

use super::{BoostConfig, FeatureSpec, GbdtModel};
use crate::backend::cpu::ops;
use crate::error::{Error, Result};
use crate::metrics::segmentation::{mean_scores, seed000_image, SegImage};
use crate::nn::graph::ResizeMode;
use crate::tensor::Tensor;
use crate::train::commands::JobReport;
use crate::train::sources::{self, Source};
use std::path::PathBuf;
use std::time::Instant;

/// Foreground threshold of the seed's evaluation (§VI.D).
pub const THRESHOLD: f32 = 0.7;

/// Options of the GBDT job.
#[derive(Clone, Debug)]
pub struct GbdtJob {
    /// Data.
    pub source: Source,
    /// Labelled training frames (seed: 30).
    pub train_frames: usize,
    /// Labelled validation frames scored after training (seed: 20).
    pub val_frames: usize,
    /// Held-out test frames (video 2) scored after training.
    pub test_frames: usize,
    /// Frame size `(width, height)` (the map is half of it).
    pub size: (usize, usize),
    /// Features.
    pub features: FeatureSpec,
    /// Boosting settings.
    pub config: BoostConfig,
    /// Model file written.
    pub out: PathBuf,
    /// The command line, recorded in the model file.
    pub command: String,
}

/// Seed 000 scores (mDSC, mIoU, mDSC*, mIoU*, in [0, 1]) of `model` on labelled frames.
pub fn score(model: &GbdtModel, frames: &[(Tensor, Tensor)]) -> Result<serde_json::Value> {
    let mut per_image = Vec::with_capacity(frames.len());
    for (rgb, mask) in frames {
        let map = model.confidence(rgb)?;
        let fg = Tensor::new([1, 1, map.h(), map.w()], map.plane(0, 1).to_vec())?;
        let up = ops::resize(&fg, ResizeMode::Nearest, rgb.h(), rgb.w())?;
        let gt: Vec<bool> = mask.data().iter().map(|&v| v > 0.5).collect();
        let img = SegImage {
            confidence: up.data(),
            ground_truth: &gt,
            width: rgb.w(),
            height: rgb.h(),
        };
        per_image.push(seed000_image(&img, THRESHOLD)?.to_vec());
    }
    let m = mean_scores(&per_image);
    Ok(serde_json::json!({
        "frames": frames.len(), "threshold": THRESHOLD,
        "mdsc": m[0], "miou": m[1], "mdsc_star": m[2], "miou_star": m[3],
    }))
}

/// Trains, scores and saves the GBDT segmenter.
pub fn run_gbdt(job: &GbdtJob) -> Result<JobReport> {
    if job.train_frames == 0 {
        return Err(Error::Invalid(
            "train gbdt: --train-frames must be ≥ 1".into(),
        ));
    }
    let (train, val, test) = sources::endoscope_labelled(
        &job.source,
        job.train_frames,
        job.val_frames,
        job.test_frames,
        job.size,
    )?;
    let started = Instant::now();
    let mut model = GbdtModel::train(job.features.clone(), job.config.clone(), &train)?;
    let seconds = started.elapsed().as_secs_f64();
    let train_scores = score(&model, &train)?;
    let val_scores = (!val.is_empty()).then(|| score(&model, &val)).transpose()?;
    let test_scores = (!test.is_empty())
        .then(|| score(&model, &test))
        .transpose()?;
    model.training = serde_json::json!({
        "source": job.source.describe(),
        "train_frames": job.train_frames,
        "val_frames": job.val_frames,
        "test_frames": job.test_frames,
        "size": [job.size.0, job.size.1],
        "seconds": seconds,
        "train": train_scores,
        "val": val_scores,
        "test": test_scores,
        "command": job.command,
    });
    model.save(&job.out)?;
    let best = val_scores.as_ref().unwrap_or(&train_scores);
    Ok(JobReport {
        task: "gbdt".into(),
        epochs: job.config.estimators,
        best_epoch: job.config.estimators,
        best_score: best["miou"].as_f64().unwrap_or(f64::NAN),
        final_train_loss: f64::NAN,
        test: Some(
            serde_json::json!({"train": train_scores, "val": val_scores, "test": test_scores}),
        ),
        seconds,
        files: vec![job.out.clone()],
    })
}
