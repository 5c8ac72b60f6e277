//! ToolNet-H training (seed 000 §VI.C, [14]): the labelled frames (seed: 30), α = 0.001,
//! 50 epochs of stochastic gradient descent (batch 1) with Adam(β₁ 0.5, β₂ 0.99), no
//! augmentation. The loss is [14]'s multi-scale loss: eq. (3)'s squared L2 between the softmax
//! and the one-hot mask at the fused prediction and at every side output (each at its own
//! scale, the mask resized by nearest neighbour), summed. Validation scores the fused output.

use super::augment::AugmentConfig;
use super::commands::{finish, JobOutput, JobReport};
use super::fit::{evaluate, fit, FitConfig, Objective};
use super::optim::MultiStepLr;
use super::sources::{self, Source};
use super::toolnet::{adam, labelled, THRESHOLD};
use crate::error::{Error, Result};
use crate::nn::models::toolnet_h::{with_side_outputs, without_side_outputs};
use crate::nn::models::{ModelConfig, ModelKind};
use crate::nn::weights;

/// The seed's ToolNet-H configuration with `epochs` and learning rate `lr`.
pub fn config(epochs: usize, lr: f32, seed: u64) -> FitConfig {
    FitConfig {
        task: "toolnet-h".into(),
        epochs,
        batch_size: 1,
        schedule: MultiStepLr {
            base: lr,
            milestones: vec![],
            gamma: 0.1,
        },
        optimizer: adam(),
        augment: AugmentConfig::none(),
        objective: Objective::SoftmaxL2 {
            threshold: THRESHOLD,
        },
        frozen: vec![],
        max_norm: None,
        output_weights: vec![],
        output_losses: vec![],
        seed,
    }
}

/// Options of the ToolNet-H job.
#[derive(Clone, Debug)]
pub struct ToolNetHJob {
    /// Data.
    pub source: Source,
    /// Labelled training frames (seed: 30).
    pub train_frames: usize,
    /// Labelled validation frames (seed: 20).
    pub val_frames: usize,
    /// Held-out test frames scored after training (0: none).
    pub test_frames: usize,
    /// Frame size `(width, height)`.
    pub size: (usize, usize),
    /// Stage widths (`None`: the defaults).
    pub widths: Option<Vec<usize>>,
    /// Epochs (seed: 50).
    pub epochs: usize,
    /// Learning rate (seed: 0.001).
    pub lr: f32,
    /// Seed.
    pub seed: u64,
}

/// Trains ToolNet-H with the multi-scale loss and saves the deployed form (fused output only).
pub fn run_toolnet_h(job: &ToolNetHJob, o: &JobOutput) -> Result<JobReport> {
    let kind = ModelKind::ToolNetH;
    let (train, val, test) = sources::endoscope_labelled(
        &job.source,
        job.train_frames,
        job.val_frames,
        job.test_frames,
        job.size,
    )?;
    let train = labelled("labelled (train)", train)?;
    let val = labelled("labelled (validation)", val)?;
    let mc = ModelConfig {
        widths: job.widths.clone(),
        seed: job.seed,
    };
    let widths = kind.widths(&mc)?;
    let graph = with_side_outputs(&kind.build(&mc)?)
        .ok_or_else(|| Error::Invalid("toolnet-h graph has no side outputs".into()))?;
    let cfg = config(job.epochs, job.lr, job.seed);
    let mut outcome = fit(graph, &train, Some(&val), &cfg, &o.io)?;
    outcome.best = without_side_outputs(outcome.best);
    let mut best = outcome.best.clone();
    let test_metric = if test.is_empty() {
        None
    } else {
        let test = labelled("labelled (test)", test)?;
        let (loss, miou) = evaluate(&mut best, &test, &cfg.objective, 4)?;
        Some(
            serde_json::json!({"frames": test.len(), "l2_loss": loss, "miou_2class": miou, "threshold": THRESHOLD}),
        )
    };
    let meta = weights::model_metadata(kind.name(), &widths);
    let extra = serde_json::json!({"source": job.source.describe(), "train_frames": job.train_frames, "val_frames": job.val_frames, "size": [job.size.0, job.size.1]});
    finish(&best, meta, &cfg, &outcome, extra, test_metric, o)
}
