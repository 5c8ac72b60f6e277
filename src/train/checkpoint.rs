//! Training checkpoints: one safetensors file holding the model's `state_dict` (PyTorch names,
//! BatchNorm running statistics included), the optimiser state (`optim.m.<name>`,
//! `optim.v.<name>`) and, in the `fusionseg.checkpoint` metadata entry, a JSON record of the
//! progress (epochs done, optimiser step, best validation score, the loss-curve rows and the
//! configuration). Resuming from it continues the run exactly where it stopped.

use super::curves::CurveRow;
use super::optim::Optimizer;
use crate::error::{Error, Result};
use crate::nn::graph::Graph;
use crate::nn::weights::{self, NamedTensor, Precision};
use std::collections::{BTreeMap, HashMap};
use std::path::Path;

/// Metadata key of the progress record.
pub const META_KEY: &str = "fusionseg.checkpoint";

/// Progress of a training run, stored in the checkpoint's metadata.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Progress {
    /// What is being trained (`fcae`, `segmentor`, `wnet:WNet-S`, …).
    pub task: String,
    /// Epochs completed.
    pub epochs_done: usize,
    /// Best validation score so far (mIoU for the segmentation tasks; −loss for the FCAE).
    pub best_score: f64,
    /// Epoch (1-based) that produced `best_score`; 0 when none yet.
    pub best_epoch: usize,
    /// Loss-curve rows so far.
    pub history: Vec<CurveRow>,
    /// The run's configuration as JSON (checked on resume).
    pub config: serde_json::Value,
}

/// The model's `state_dict` (every learnable slot plus BatchNorm running statistics), as the
/// weight files of `crate::nn::weights` name it.
pub fn state_dict(graph: &Graph) -> Vec<NamedTensor> {
    weights::named_tensors(graph)
}

/// Loads `tensors` (by `state_dict` name) into `graph`; every slot of every op (learnable and
/// running statistics, [`crate::nn::op::Op::slots`]) must be present with its exact element
/// count. `source` names the file in errors.
pub fn load_state_dict(
    graph: &mut Graph,
    tensors: &HashMap<String, Vec<f32>>,
    source: &Path,
) -> Result<()> {
    let mut problems = Vec::new();
    for node in &mut graph.nodes {
        let prefix = node.name.clone();
        for slot in node.op.slots_mut() {
            let name = format!("{prefix}.{}", slot.suffix);
            copy_into(tensors, &name, slot.data, &mut problems);
        }
    }
    if problems.is_empty() {
        Ok(())
    } else {
        problems.insert(0, format!("in {}", source.display()));
        Err(Error::Weights(problems))
    }
}

fn copy_into(
    src: &HashMap<String, Vec<f32>>,
    name: &str,
    dst: &mut [f32],
    problems: &mut Vec<String>,
) {
    match src.get(name) {
        None => problems.push(format!("missing tensor '{name}'")),
        Some(v) if v.len() != dst.len() => problems.push(format!(
            "tensor '{name}' has {} values, the model needs {}",
            v.len(),
            dst.len()
        )),
        Some(v) => dst.copy_from_slice(v),
    }
}

/// Tensors by name, widened to f32.
pub type TensorMap = HashMap<String, Vec<f32>>;

/// Reads every tensor of a safetensors file as f32 (F32, F16 or BF16 storage) and its metadata.
pub fn read_safetensors(path: &Path) -> Result<(TensorMap, HashMap<String, String>)> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    let st = safetensors::SafeTensors::deserialize(&bytes)
        .map_err(|e| Error::format(path, format!("not a safetensors file: {e}")))?;
    let (_, meta) = safetensors::SafeTensors::read_metadata(&bytes)
        .map_err(|e| Error::format(path, format!("bad safetensors header: {e}")))?;
    let mut out = HashMap::new();
    for (name, view) in st.tensors() {
        let values = weights::decode_tensor(&view, None)
            .map_err(|m| Error::format(path, format!("tensor '{name}' {m}")))?;
        out.insert(name, values);
    }
    Ok((out, meta.metadata().clone().unwrap_or_default()))
}

/// Prefix of the best-so-far model's tensors inside a checkpoint.
pub const BEST_PREFIX: &str = "best.";

/// Writes a resumable checkpoint atomically: the current model, the best-so-far model (under
/// [`BEST_PREFIX`]), the optimiser state and the progress record.
pub fn save_checkpoint(
    path: &Path,
    graph: &Graph,
    best: &Graph,
    opt: &Optimizer,
    progress: &Progress,
) -> Result<()> {
    let mut tensors = state_dict(graph);
    for t in state_dict(best) {
        tensors.push(NamedTensor {
            name: format!("{BEST_PREFIX}{}", t.name),
            ..t
        });
    }
    for (prefix, map) in [("optim.m.", &opt.m), ("optim.v.", &opt.v)] {
        for (k, v) in map {
            tensors.push(NamedTensor {
                name: format!("{prefix}{k}"),
                shape: vec![v.len()],
                data: v.clone(),
            });
        }
    }
    let record = serde_json::json!({
        "progress": progress,
        "optimizer": { "kind": opt.kind, "step": opt.step },
    });
    let meta = BTreeMap::from([(META_KEY.to_string(), record.to_string())]);
    let bytes = weights::tensors_to_bytes(&tensors, &meta, Precision::F32)?;
    crate::io::write_atomic(path, &bytes)
}

/// Loads a checkpoint written by [`save_checkpoint`] into `graph` and `opt`; returns the
/// progress record. Errors name the file and what does not match.
pub fn load_checkpoint(path: &Path, graph: &mut Graph, opt: &mut Optimizer) -> Result<Progress> {
    let (tensors, meta) = read_safetensors(path)?;
    let record = meta.get(META_KEY).ok_or_else(|| {
        Error::format(
            path,
            format!("no '{META_KEY}' metadata: a weight file, not a training checkpoint"),
        )
    })?;
    let record: serde_json::Value = serde_json::from_str(record)
        .map_err(|e| Error::format(path, format!("bad '{META_KEY}' record: {e}")))?;
    let progress: Progress = serde_json::from_value(record["progress"].clone())
        .map_err(|e| Error::format(path, format!("bad progress record: {e}")))?;
    load_state_dict(graph, &tensors, path)?;
    opt.step = record["optimizer"]["step"].as_u64().unwrap_or(0);
    opt.m.clear();
    opt.v.clear();
    for (k, v) in tensors {
        if let Some(name) = k.strip_prefix("optim.m.") {
            opt.m.insert(name.to_string(), v);
        } else if let Some(name) = k.strip_prefix("optim.v.") {
            opt.v.insert(name.to_string(), v);
        }
    }
    Ok(progress)
}

/// Loads the best-so-far model stored in a checkpoint into `graph`.
pub fn load_best(path: &Path, graph: &mut Graph) -> Result<()> {
    let (tensors, _) = read_safetensors(path)?;
    let best: HashMap<String, Vec<f32>> = tensors
        .into_iter()
        .filter_map(|(k, v)| k.strip_prefix(BEST_PREFIX).map(|n| (n.to_string(), v)))
        .collect();
    load_state_dict(graph, &best, path)
}
