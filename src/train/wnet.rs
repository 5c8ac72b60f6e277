//! WNet-family training (seed 001 §4.2): BCE with logits, Adam 5·10⁻⁴, horizontal flip +
//! random affine augmentation, multistep decay ×0.1, best checkpoint by validation mIoU,
//! train/validation split by whole trips. The single-modality baselines (UNet-S thermal,
//! UNet-S3 RGB, UNet-S4 four-channel input fusion) train the same way.

use super::augment::AugmentConfig;
use super::data::{Dataset, Sample};
use super::fit::{FitConfig, Objective};
use super::optim::{MultiStepLr, OptimizerKind};
use crate::error::{Error, Result};
use crate::nn::models::ModelKind;
use crate::tensor::Tensor;

/// Validation threshold on `σ(logit)` used to pick the best epoch.
pub const THRESHOLD: f32 = 0.5;

/// One aligned frame pair in the thermal frame: RGB `[1, 3, h, w]` and thermal `[1, 1, h, w]`
/// in [0, 1], the object mask `[1, 1, h, w]` in {0, 1}, and its trip.
#[derive(Clone, Debug)]
pub struct AlignedPair {
    /// RGB warped onto the thermal frame, [0, 1].
    pub rgb: Tensor,
    /// Thermal, normalised to [0, 1].
    pub thermal: Tensor,
    /// Object mask.
    pub mask: Tensor,
    /// Trip index.
    pub trip: usize,
}

/// The graph inputs of `kind` for one pair, in graph-input order (WNet: thermal, RGB; UNet-S:
/// thermal; UNet-S3: RGB; UNet-S4 / LNSeg-S4: R, G, B, thermal).
pub fn model_inputs(kind: ModelKind, p: &AlignedPair) -> Result<Vec<Tensor>> {
    Ok(match kind.input_names() {
        ["thermal", "rgb"] => vec![p.thermal.clone(), p.rgb.clone()],
        ["thermal"] => vec![p.thermal.clone()],
        ["rgb"] => vec![p.rgb.clone()],
        ["rgbt"] => {
            let mut d = p.rgb.data().to_vec();
            d.extend_from_slice(p.thermal.data());
            vec![Tensor::new([1, 4, p.rgb.h(), p.rgb.w()], d)?]
        }
        other => {
            return Err(Error::Invalid(format!(
                "{}: not an RGB–thermal segmentation model (inputs {other:?})",
                kind.name()
            )))
        }
    })
}

/// A data set of `kind`'s inputs from aligned pairs, grouped by trip.
pub fn dataset(kind: ModelKind, name: &str, pairs: &[AlignedPair]) -> Result<Dataset> {
    let samples = pairs
        .iter()
        .map(|p| {
            Ok(Sample {
                inputs: model_inputs(kind, p)?,
                target: p.mask.clone(),
                group: p.trip,
            })
        })
        .collect::<Result<Vec<_>>>()?;
    Dataset::new(name, samples, true)
}

/// Seed 001 §4.2 configuration: Adam `lr`, ×0.1 at `milestones`, batch `batch_size`, flip +
/// affine augmentation, BCE with logits, best epoch by validation mIoU.
pub fn config(
    kind: ModelKind,
    epochs: usize,
    batch_size: usize,
    lr: f32,
    milestones: Vec<usize>,
    seed: u64,
) -> FitConfig {
    FitConfig {
        task: format!("wnet:{}", kind.name()),
        epochs,
        batch_size,
        schedule: MultiStepLr {
            base: lr,
            milestones,
            gamma: 0.1,
        },
        optimizer: OptimizerKind::Adam {
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
        },
        augment: AugmentConfig::flip_affine(),
        objective: Objective::BceLogits {
            threshold: THRESHOLD,
        },
        frozen: vec![],
        max_norm: None,
        seed,
    }
}

/// Seed 001's milestones (epochs 40 and 50 of 60) scaled to a run of `epochs`.
pub fn scaled_milestones(epochs: usize) -> Vec<usize> {
    vec![epochs * 40 / 60, epochs * 50 / 60]
}
