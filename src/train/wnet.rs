//! WNet-family training (seed 001 §4.2): BCE with logits, Adam 5·10⁻⁴, horizontal flip +
//! random affine augmentation, multistep decay ×0.1, best checkpoint by validation mIoU,
//! train/validation split by whole trips. The single-modality baselines (UNet-S thermal,
//! UNet-S3 RGB, UNet-S4 four-channel input fusion) train the same way.

use super::augment::{AugmentConfig, ModalityDropout, RgbWeather};
use super::data::{Dataset, Sample};
use super::fit::{FitConfig, Objective, OutputLoss};
use super::optim::{MultiStepLr, OptimizerKind};
use crate::detect::rgbt_input::RgbtTensors;
use crate::error::{Error, Result};
use crate::nn::models::ModelKind;
use crate::tensor::Tensor;

/// Validation threshold on `σ(logit)` used to pick the best epoch.
pub const THRESHOLD: f32 = 0.5;

/// One aligned frame pair in the thermal frame: the model inputs (RGB `[1, 3, h, w]` and
/// thermal `[1, 1, h, w]`, as `detect` prepares them), the object mask `[1, 1, h, w]` in
/// {0, 1}, and its trip.
#[derive(Clone, Debug)]
pub struct AlignedPair {
    /// RGB warped onto the thermal frame and thermal, stretched and raw.
    pub inputs: RgbtTensors,
    /// Object mask.
    pub mask: Tensor,
    /// Trip index.
    pub trip: usize,
}

/// The graph inputs of `kind` for one pair, in graph-input order (the shared
/// `detect::rgbt_input::model_inputs`: WNet thermal + RGB, UNet-S thermal, UNet-S3 RGB,
/// UNet-S4 / LNSeg-S4 R, G, B, thermal, LNSeg-ORI raw thermal).
pub fn model_inputs(kind: ModelKind, p: &AlignedPair) -> Result<Vec<Tensor>> {
    crate::detect::rgbt_input::model_inputs(kind, &p.inputs)
}

/// Modality dropout of the RGB sensor for `kind` with probability `prob` (0: none, the seed's
/// recipe): input `rgb` of the two-stream models, channels R, G, B of the four-channel ones.
/// Models without both sensors are an error for `prob > 0`.
pub fn rgb_dropout(kind: ModelKind, prob: f32) -> Result<Option<ModalityDropout>> {
    if !(0.0..=1.0).contains(&prob) {
        return Err(Error::Invalid(format!(
            "--modality-dropout must be in [0, 1], got {prob}"
        )));
    }
    if prob == 0.0 {
        return Ok(None);
    }
    let names = kind.input_names();
    let (input, channels) = match names {
        ["thermal", "rgb"] => (1, (0, 3)),
        ["rgbt"] => (0, (0, 3)),
        other => {
            return Err(Error::Invalid(format!(
                "--modality-dropout: {} has inputs {other:?}, not both sensors",
                kind.name()
            )))
        }
    };
    Ok(Some(ModalityDropout {
        prob,
        input,
        channels,
    }))
}

/// RGB weather for `kind` with probability `prob` (0: none, the seed's recipe): drawn fog,
/// glare or night on input `rgb` of the two-stream and RGB-only models, on channels R, G, B of
/// the four-channel ones. Models without RGB have nothing to veil and train as without it (the
/// same recipe, so a table can compare every model trained with one `prob`).
pub fn rgb_weather(kind: ModelKind, prob: f32) -> Result<Option<RgbWeather>> {
    if !(0.0..=1.0).contains(&prob) {
        return Err(Error::Invalid(format!(
            "--rgb-weather must be in [0, 1], got {prob}"
        )));
    }
    let (input, first_channel) = match kind.input_names() {
        ["thermal", "rgb"] => (1, 0),
        ["rgbt"] | ["rgb"] => (0, 0),
        _ => return Ok(None),
    };
    Ok((prob > 0.0).then_some(RgbWeather {
        prob,
        input,
        first_channel,
    }))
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
        output_weights: output_weights(kind),
        output_losses: output_losses(kind),
        seed,
    }
}

/// Loss weights of `kind`'s graph outputs: `[1, 0.2]` for the main and auxiliary outputs of
/// WNet-S2L, SAGate18 and SAGate34 (seed 001 §4.1.6, SA-Gate's weights), empty (every output
/// weighs 1) otherwise (SAGate18-1L has the main output only). GMNet18 / GMNet34 weigh their
/// semantic and binary outputs [`GMNET_LOSS_WEIGHTS`]; GMNet18-1L its semantic output
/// `GMNET_LOSS_WEIGHTS[0]`.
pub fn output_weights(kind: ModelKind) -> Vec<f32> {
    match kind {
        ModelKind::WNetS2L => vec![1.0, AUX_LOSS_WEIGHT],
        ModelKind::SAGate18 | ModelKind::SAGate34 => vec![1.0, AUX_LOSS_WEIGHT],
        ModelKind::GMNet18 | ModelKind::GMNet34 => GMNET_LOSS_WEIGHTS.to_vec(),
        ModelKind::GMNet18SingleLoss => GMNET_LOSS_WEIGHTS[..1].to_vec(),
        _ => vec![],
    }
}

/// Loss of each of `kind`'s graph outputs: GMNet's semantic output (output 0) trains with the
/// Lovász hinge, its binary output (output 1) with the objective's BCE with logits (seed 001
/// §4.1.4); empty (every output uses the objective) otherwise.
pub fn output_losses(kind: ModelKind) -> Vec<OutputLoss> {
    match kind {
        ModelKind::GMNet18 | ModelKind::GMNet34 => {
            vec![OutputLoss::LovaszHinge, OutputLoss::Objective]
        }
        ModelKind::GMNet18SingleLoss => vec![OutputLoss::LovaszHinge],
        _ => vec![],
    }
}

/// GMNet's weights of the semantic (Lovász hinge) and binary (BCE) losses (seed 001 §4.1.4,
/// the reference's 0.4 and 0.3; its boundary loss, 0.3, goes with the boundary branch).
pub const GMNET_LOSS_WEIGHTS: [f32; 2] = [0.4, 0.3];

/// SA-Gate's auxiliary-loss weight (seed 001 §4.1.6: "the original weights for the two
/// losses, [1, 0.2]").
pub const AUX_LOSS_WEIGHT: f32 = 0.2;

/// Seed 001's milestones (epochs 40 and 50 of 60) scaled to a run of `epochs`.
pub fn scaled_milestones(epochs: usize) -> Vec<usize> {
    vec![epochs * 40 / 60, epochs * 50 / 60]
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::models::ModelConfig;

    #[test]
    fn rgb_dropout_targets_the_rgb_sensor_of_fusion_models_only() {
        let two = rgb_dropout(ModelKind::WNetS, 0.2).unwrap().unwrap();
        assert_eq!((two.input, two.channels, two.prob), (1, (0, 3), 0.2));
        let four = rgb_dropout(ModelKind::UNetS4, 0.2).unwrap().unwrap();
        assert_eq!((four.input, four.channels), (0, (0, 3)));
        assert_eq!(rgb_dropout(ModelKind::UNetS, 0.0).unwrap(), None);
        for (kind, p) in [
            (ModelKind::UNetS, 0.2),
            (ModelKind::UNetS3, 0.2),
            (ModelKind::WNetS, 1.5),
        ] {
            let e = rgb_dropout(kind, p).unwrap_err().to_string();
            assert!(e.contains("--modality-dropout"), "{e}");
        }
    }

    #[test]
    fn rgb_weather_veils_the_rgb_of_models_that_have_it() {
        let two = rgb_weather(ModelKind::WNetS, 0.4).unwrap().unwrap();
        assert_eq!((two.input, two.first_channel, two.prob), (1, 0, 0.4));
        for kind in [ModelKind::UNetS4, ModelKind::UNetS3] {
            let one = rgb_weather(kind, 0.4).unwrap().unwrap();
            assert_eq!((one.input, one.first_channel), (0, 0));
        }
        assert_eq!(rgb_weather(ModelKind::UNetS, 0.4).unwrap(), None);
        assert_eq!(rgb_weather(ModelKind::WNetS, 0.0).unwrap(), None);
        let e = rgb_weather(ModelKind::WNetS, -0.1).unwrap_err().to_string();
        assert!(e.contains("--rgb-weather"), "{e}");
    }

    #[test]
    fn wnet_s2l_weighs_its_auxiliary_output_by_0_2() {
        let g = ModelKind::WNetS2L.build(&ModelConfig::seeded(0)).unwrap();
        let names: Vec<&str> = g
            .outputs
            .iter()
            .map(|&o| g.nodes[o].name.as_str())
            .collect();
        assert_eq!(names, ["upsample", crate::nn::models::wnet_s2l::AUX_OUTPUT]);
        let cfg = config(ModelKind::WNetS2L, 2, 4, 1e-3, vec![], 0);
        assert_eq!(cfg.output_weights, [1.0, 0.2]);
        assert!(config(ModelKind::WNetS, 2, 4, 1e-3, vec![], 0)
            .output_weights
            .is_empty());
    }

    #[test]
    fn sagate_weighs_its_auxiliary_output_by_0_2_and_1l_has_one_loss() {
        for kind in [ModelKind::SAGate18, ModelKind::SAGate34] {
            let g = kind
                .build(&ModelConfig {
                    widths: Some(vec![16, 16, 16, 16, 16]),
                    seed: 0,
                })
                .unwrap();
            let names: Vec<&str> = g
                .outputs
                .iter()
                .map(|&o| g.nodes[o].name.as_str())
                .collect();
            assert_eq!(names, ["pred", crate::nn::models::sagate::AUX_OUTPUT]);
            assert_eq!(output_weights(kind), [1.0, 0.2]);
        }
        let g = ModelKind::SAGate18SingleLoss
            .build(&ModelConfig::seeded(0))
            .unwrap();
        assert_eq!(g.outputs.len(), 1);
        assert!(output_weights(ModelKind::SAGate18SingleLoss).is_empty());
    }

    #[test]
    fn gmnet_trains_semantic_lovasz_and_binary_bce_and_1l_the_semantic_loss_alone() {
        for kind in [ModelKind::GMNet18, ModelKind::GMNet34] {
            let g = kind
                .build(&ModelConfig {
                    widths: Some(vec![8, 8, 8, 8, 8]),
                    seed: 0,
                })
                .unwrap();
            let names: Vec<&str> = g
                .outputs
                .iter()
                .map(|&o| g.nodes[o].name.as_str())
                .collect();
            assert_eq!(
                names,
                ["classfier1.1", crate::nn::models::gmnet::BINARY_OUTPUT]
            );
            let cfg = config(kind, 2, 4, 1e-3, vec![], 0);
            assert_eq!(cfg.output_weights, [0.4, 0.3]);
            assert_eq!(
                cfg.output_losses,
                [OutputLoss::LovaszHinge, OutputLoss::Objective]
            );
        }
        let kind = ModelKind::GMNet18SingleLoss;
        let g = kind
            .build(&ModelConfig {
                widths: Some(vec![8, 8, 8, 8, 8]),
                seed: 0,
            })
            .unwrap();
        assert_eq!(g.outputs.len(), 1);
        let cfg = config(kind, 2, 4, 1e-3, vec![], 0);
        assert_eq!(cfg.output_weights, [0.4]);
        assert_eq!(cfg.output_losses, [OutputLoss::LovaszHinge]);
        assert!(output_losses(ModelKind::SAGate18).is_empty());
    }
}
