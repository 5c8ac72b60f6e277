//! ToolNet-C training (seed 000 §III.B–C, §VI.C): the FCAE on unlabelled frames, then the
//! segmentor 𝕊 on a few labelled frames with the feature extractor 𝔽 frozen.

use super::augment::AugmentConfig;
use super::data::{Dataset, Sample};
use super::fcae::{self, EXTRACTOR};
use super::fit::{fit, FitConfig, FitIo, FitOutcome, Objective};
use super::optim::{MultiStepLr, OptimizerKind};
use crate::error::{Error, Result};
use crate::nn::graph::Graph;
use crate::tensor::Tensor;

/// Name of ToolNet-C's last conv, whose weights the max-norm constraint bounds (eq. (3)).
pub const CLASSIFIER: &str = "segmentor.classifier";
/// Max-norm bound `c` (seed 000 §VI.C).
pub const MAX_NORM: f32 = 4.0;
/// Foreground threshold of the prediction maps (seed 000 §VI.D).
pub const THRESHOLD: f32 = 0.7;

/// Seed 000's Adam: `β₁ = 0.5`, `β₂ = 0.99`.
pub fn adam() -> OptimizerKind {
    OptimizerKind::Adam {
        beta1: 0.5,
        beta2: 0.99,
        eps: 1e-8,
    }
}

/// FCAE configuration (seed 000 §VI.C: α = 0.0005, batch 16, flip/scale/rotation
/// augmentation; the seed's 8 epochs over 18 780 frames are scaled by the caller).
pub fn fcae_config(epochs: usize, batch_size: usize, lr: f32, seed: u64) -> FitConfig {
    FitConfig {
        task: "fcae".into(),
        epochs,
        batch_size,
        schedule: MultiStepLr {
            base: lr,
            milestones: vec![],
            gamma: 0.1,
        },
        optimizer: adam(),
        augment: AugmentConfig::flip_scale_rotate(),
        objective: Objective::Reconstruction {
            scale: 1.0 / 127.5,
            shift: -1.0,
        },
        frozen: vec![],
        max_norm: None,
        output_weights: vec![],
        output_losses: vec![],
        seed,
    }
}

/// Segmentor configuration (seed 000 §VI.C: α = 0.001, 50 epochs, stochastic gradient
/// descent — batch 1 — with Adam(0.5, 0.99), no augmentation, dropout keep 0.8 in the graph,
/// max-norm c = 4 on the last conv; 𝔽 frozen).
pub fn segmentor_config(epochs: usize, lr: f32, seed: u64) -> FitConfig {
    FitConfig {
        task: "segmentor".into(),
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
        frozen: vec![EXTRACTOR.into()],
        max_norm: Some((CLASSIFIER.into(), MAX_NORM)),
        output_weights: vec![],
        output_losses: vec![],
        seed,
    }
}

/// A reconstruction data set from RGB frames (`[1, 3, h, w]`, values in [0, 255]).
pub fn unlabelled(name: &str, frames: Vec<Tensor>) -> Result<Dataset> {
    let samples = frames
        .into_iter()
        .enumerate()
        .map(|(i, f)| Sample {
            target: f.clone(),
            inputs: vec![f],
            group: i,
        })
        .collect();
    Dataset::new(name, samples, false)
}

/// A labelled data set from RGB frames and binary masks (`[1, 1, h, w]`, 0/1).
pub fn labelled(name: &str, frames: Vec<(Tensor, Tensor)>) -> Result<Dataset> {
    let samples = frames
        .into_iter()
        .enumerate()
        .map(|(i, (f, m))| Sample {
            inputs: vec![f],
            target: m,
            group: i,
        })
        .collect();
    Dataset::new(name, samples, true)
}

/// Trains the FCAE built around `toolnet`'s extractor; returns the run (its `best` graph is
/// the FCAE with the lowest reconstruction loss).
pub fn train_fcae(
    toolnet: &Graph,
    data: &Dataset,
    val: Option<&Dataset>,
    cfg: &FitConfig,
    io: &FitIo,
    seed: u64,
) -> Result<FitOutcome> {
    let graph = fcae::build(toolnet, seed)?;
    fit(graph, data, val, cfg, io)
}

/// Trains ToolNet-C's segmentor with the extractor taken from a trained FCAE or DCGAN
/// (any graph with the `extractor.*` nodes) and frozen.
pub fn train_segmentor(
    mut toolnet: Graph,
    fcae_graph: &Graph,
    train: &Dataset,
    val: &Dataset,
    cfg: &FitConfig,
    io: &FitIo,
) -> Result<FitOutcome> {
    let copied = fcae::transfer(fcae_graph, &mut toolnet, EXTRACTOR)?;
    if copied == 0 {
        return Err(Error::Invalid(
            "segmentor: the feature model (FCAE or DCGAN) has no extractor parameters".into(),
        ));
    }
    fit(toolnet, train, Some(val), cfg, io)
}
