//! Initialising a WNet from a trained thermal UNet-S (`train wnet --init-thermal`, an option
//! beyond seed 001, which trains every model from scratch).
//!
//! WNet-S's thermal encoder `enc_t` has UNet-S's widths with three units per level where UNet-S
//! has two, and its decoder is UNet-S's (all four blocks and the `[1, 32, 1, 1]` head with
//! `--full-resolution`; the first three blocks otherwise). So the UNet-S tensors are copied
//! by name (`enc.{l}.convs.{0,1}` → `enc_t.{l}.convs.{0,1}`, `dec.*` and `head.*` where the
//! shapes agree) and each third unit `enc_t.{l}.convs.2` starts as the identity on UNet-S's
//! features (Net2Net's "deeper" operator, Chen et al. 2016): depthwise kernel δ, pointwise
//! identity, and BatchNorm γ = σ, β = μ, running mean μ and variance σ² with μ, σ the per-channel
//! mean and deviation of UNet-S's `enc.{l}.convs.1` output over the training samples — so in
//! eval mode the thermal path computes UNet-S's features exactly, and with batch statistics
//! nearly so. The RGB encoder keeps its random initialisation: at the first step the fused
//! model is UNet-S plus the RGB encoder's features added at every level.

use super::autograd::{forward, ForwardOptions};
use super::data::Dataset;
use crate::error::{Error, Result};
use crate::nn::graph::Graph;
use crate::nn::weights::named_tensors;
use crate::tensor::Tensor;
use std::collections::HashMap;

/// What [`init_from_thermal_unet`] did.
#[derive(Clone, Debug, PartialEq)]
pub struct ThermalInit {
    /// Tensors copied from UNet-S (WNet names).
    pub copied: Vec<String>,
    /// Units initialised as the identity (`enc_t.{l}.convs.2`).
    pub identity: Vec<String>,
    /// UNet-S tensors with no counterpart of the same shape in the WNet (e.g. `dec.3` and
    /// `head` against the seed's half-resolution WNet).
    pub skipped: Vec<String>,
}

/// Samples whose thermal input (graph input 0) estimates the feature statistics.
const STAT_SAMPLES: usize = 32;

/// The WNet name of a UNet-S tensor: the encoder `enc.` becomes `enc_t.`; decoder and head
/// keep their names.
fn wnet_name(unet_name: &str) -> String {
    match unet_name.strip_prefix("enc.") {
        Some(rest) => format!("enc_t.{rest}"),
        None => unet_name.to_string(),
    }
}

/// Per-channel mean and standard deviation of node `name`'s output of `unet` (eval mode) over
/// the first [`STAT_SAMPLES`] samples of `data` (their input 0, the thermal image).
fn channel_stats(unet: &mut Graph, data: &Dataset, name: &str) -> Result<(Vec<f32>, Vec<f32>)> {
    let id = unet
        .nodes
        .iter()
        .position(|n| n.name == name)
        .ok_or_else(|| Error::Invalid(format!("--init-thermal: UNet-S has no node '{name}'")))?;
    let (mut sum, mut sq, mut count) = (Vec::<f64>::new(), Vec::<f64>::new(), 0usize);
    for s in data.samples.iter().take(STAT_SAMPLES) {
        let x: &Tensor = &s.inputs[0];
        let tape = forward(unet, &[x], &ForwardOptions::eval())?;
        let y = &tape.values[id];
        sum.resize(y.c(), 0.0);
        sq.resize(y.c(), 0.0);
        for c in 0..y.c() {
            for &v in y.plane(0, c) {
                sum[c] += v as f64;
                sq[c] += (v as f64) * (v as f64);
            }
        }
        count += y.h() * y.w();
    }
    let n = count.max(1) as f64;
    let mean: Vec<f32> = sum.iter().map(|s| (s / n) as f32).collect();
    let std: Vec<f32> = sum
        .iter()
        .zip(&sq)
        .map(|(s, q)| ((q / n - (s / n).powi(2)).max(0.0).sqrt()) as f32)
        .collect();
    Ok((mean, std))
}

/// Initialises `wnet` (a WNet with a thermal encoder `enc_t`, e.g. WNet-S) from the trained
/// thermal UNet-S `unet` as the module documentation describes, using `data` (samples with the
/// thermal image as input 0) for the identity units' statistics. Errors when a UNet-S encoder
/// tensor has no counterpart of the same shape (other widths) or `wnet` has no `enc_t`.
pub fn init_from_thermal_unet(
    wnet: &mut Graph,
    unet: &mut Graph,
    data: &Dataset,
) -> Result<ThermalInit> {
    if data.samples.is_empty() {
        return Err(Error::Invalid(
            "--init-thermal: no training samples for the feature statistics".into(),
        ));
    }
    let source: HashMap<String, (Vec<usize>, Vec<f32>)> = named_tensors(unet)
        .into_iter()
        .map(|t| (wnet_name(&t.name), (t.shape, t.data)))
        .collect();
    // Levels whose third unit becomes the identity: those with a convs.2 in the WNet.
    let identity_units: Vec<String> = wnet
        .nodes
        .iter()
        .filter_map(|n| n.name.strip_suffix(".bn").map(str::to_string))
        .filter(|u| u.starts_with("enc_t.") && u.ends_with(".convs.2"))
        .collect();
    if identity_units.is_empty() {
        return Err(Error::Invalid(
            "--init-thermal: the model has no thermal encoder 'enc_t' with three units per level (WNet-S, WNet-S2L)".into(),
        ));
    }
    let mut stats = HashMap::new();
    for unit in &identity_units {
        // enc_t.{l}.convs.2 follows enc_t.{l}.convs.1 = UNet-S's enc.{l}.convs.1.
        let feeding = unit
            .strip_prefix("enc_t.")
            .and_then(|r| r.strip_suffix(".convs.2"))
            .map(|l| format!("enc.{l}.convs.1.act"))
            .expect("filtered above");
        stats.insert(unit.clone(), channel_stats(unet, data, &feeding)?);
    }
    let mut copied = Vec::new();
    let mut used = std::collections::HashSet::new();
    let mut problems = Vec::new();
    for node in &mut wnet.nodes {
        let unit = identity_units
            .iter()
            .find(|u| node.name.starts_with(&format!("{u}.")))
            .cloned();
        let prefix = node.name.clone();
        for slot in node.op.slots_mut() {
            let name = format!("{prefix}.{}", slot.suffix);
            if let Some(u) = &unit {
                let (mean, std) = &stats[u];
                let part = &prefix[u.len() + 1..];
                if part == "bn" && std.len() != slot.data.len() {
                    problems.push(format!(
                        "{name}: UNet-S's features have {} channels, the model {}",
                        std.len(),
                        slot.data.len()
                    ));
                    continue;
                }
                match (part, slot.suffix) {
                    ("dw", "weight") => {
                        // [c, 1, 3, 3]: δ at the centre.
                        slot.data.fill(0.0);
                        slot.data.chunks_exact_mut(9).for_each(|k| k[4] = 1.0);
                    }
                    ("pw", "weight") => {
                        let c = slot.shape[0];
                        slot.data.fill(0.0);
                        (0..c).for_each(|i| slot.data[i * c + i] = 1.0);
                    }
                    ("bn", "weight") => slot.data.copy_from_slice(std),
                    ("bn", "bias") | ("bn", "running_mean") => slot.data.copy_from_slice(mean),
                    ("bn", "running_var") => {
                        slot.data.iter_mut().zip(std).for_each(|(v, s)| *v = s * s)
                    }
                    _ => problems.push(format!("{name}: not a separable unit's tensor")),
                }
                continue;
            }
            let Some((shape, values)) = source.get(&name) else {
                continue;
            };
            if *shape == slot.shape {
                slot.data.copy_from_slice(values);
                copied.push(name.clone());
                used.insert(name);
            } else if name.starts_with("enc_t.") {
                problems.push(format!(
                    "{name}: UNet-S has shape {shape:?}, the model {:?}",
                    slot.shape
                ));
            }
        }
    }
    if !problems.is_empty() {
        return Err(Error::Invalid(format!(
            "--init-thermal: the UNet-S does not fit the model's thermal encoder: {}",
            problems.join("; ")
        )));
    }
    let mut skipped: Vec<String> = source
        .keys()
        .filter(|k| !used.contains(*k))
        .cloned()
        .collect();
    skipped.sort();
    if let Some(enc) = skipped.iter().find(|k| k.starts_with("enc_t.")) {
        return Err(Error::Invalid(format!(
            "--init-thermal: UNet-S tensor '{enc}' has no counterpart in the model"
        )));
    }
    Ok(ThermalInit {
        copied,
        identity: identity_units,
        skipped,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::models::{ModelConfig, ModelKind, OutputResolution};
    use crate::train::data::Sample;

    fn data(n: usize, h: usize, w: usize) -> Dataset {
        let samples = (0..n)
            .map(|i| Sample {
                inputs: vec![
                    Tensor::random([1, 1, h, w], i as u64, 0.0, 1.0),
                    Tensor::random([1, 3, h, w], 100 + i as u64, 0.0, 1.0),
                ],
                target: Tensor::zeros([1, 1, h, w]),
                group: i,
            })
            .collect();
        Dataset::new("pairs", samples, true).unwrap()
    }

    fn cfg(seed: u64) -> ModelConfig {
        ModelConfig {
            widths: Some(vec![4, 6, 6, 8, 8]),
            seed,
        }
    }

    fn eval(g: &mut Graph, inputs: &[&Tensor]) -> Tensor {
        let tape = forward(g, inputs, &ForwardOptions::eval()).unwrap();
        tape.values[g.outputs[0]].clone()
    }

    #[test]
    fn full_resolution_wnet_with_blank_rgb_branch_computes_the_unet() {
        let mut unet = ModelKind::UNetS.build(&cfg(1)).unwrap();
        let mut wnet = ModelKind::WNetS
            .build_with_output(&cfg(2), OutputResolution::Full)
            .unwrap();
        let d = data(4, 32, 40);
        let r = init_from_thermal_unet(&mut wnet, &mut unet, &d).unwrap();
        assert!(r.skipped.is_empty(), "{:?}", r.skipped);
        assert_eq!(r.identity.len(), 5);
        assert!(r.copied.contains(&"head.weight".to_string()));
        assert!(r.copied.contains(&"enc_t.4.convs.1.pw.weight".to_string()));
        // Silence the RGB encoder (γ = β = 0 on its last units): the fused model is then
        // UNet-S plus eval-mode identity units, i.e. UNet-S up to the BatchNorm ε.
        for n in &mut wnet.nodes {
            if n.name.starts_with("enc_rgb.") && n.name.ends_with(".convs.2.bn") {
                for s in n.op.slots_mut() {
                    if s.suffix == "weight" || s.suffix == "bias" {
                        s.data.fill(0.0);
                    }
                }
            }
        }
        let x = Tensor::random([1, 1, 32, 40], 9, 0.0, 1.0);
        let rgb = Tensor::random([1, 3, 32, 40], 10, 0.0, 1.0);
        let a = eval(&mut unet, &[&x]);
        let b = eval(&mut wnet, &[&x, &rgb]);
        let worst = a
            .data()
            .iter()
            .zip(b.data())
            .map(|(p, q)| (p - q).abs())
            .fold(0.0f32, f32::max);
        assert!(worst < 1e-2, "max |UNet-S − WNet-S| = {worst}");
    }

    #[test]
    fn half_resolution_wnet_skips_the_last_block_and_head_and_bad_sources_are_errors() {
        let mut unet = ModelKind::UNetS.build(&cfg(1)).unwrap();
        let mut wnet = ModelKind::WNetS.build(&cfg(2)).unwrap();
        let d = data(2, 32, 32);
        let r = init_from_thermal_unet(&mut wnet, &mut unet, &d).unwrap();
        assert!(r.skipped.iter().any(|s| s.starts_with("dec.3.")));
        assert!(r.skipped.contains(&"head.weight".to_string()));
        assert!(r.copied.contains(&"dec.2.convs.1.pw.weight".to_string()));
        // Other widths: the encoder does not fit.
        let mut wide = ModelKind::UNetS
            .build(&ModelConfig {
                widths: Some(vec![8, 6, 6, 8, 8]),
                seed: 1,
            })
            .unwrap();
        let e = init_from_thermal_unet(&mut wnet, &mut wide, &d)
            .unwrap_err()
            .to_string();
        assert!(e.contains("--init-thermal") && e.contains("enc_t.0"), "{e}");
        // A model without a thermal encoder.
        let mut unet4 = ModelKind::UNetS4.build(&cfg(3)).unwrap();
        let e = init_from_thermal_unet(&mut unet4, &mut unet, &d)
            .unwrap_err()
            .to_string();
        assert!(e.contains("enc_t"), "{e}");
    }
}
