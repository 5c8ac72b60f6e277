//! Training checkpoints: one safetensors file holding the model's `state_dict` (PyTorch names,
//! BatchNorm running statistics included), the optimiser state (`optim.m.<name>`,
//! `optim.v.<name>`) and, in the `fusionseg.checkpoint` metadata entry, a JSON record of the
//! progress (epochs done, optimiser step, best validation score, the loss-curve rows and the
//! configuration). Resuming from it continues the run exactly where it stopped.

use super::curves::CurveRow;
use super::optim::Optimizer;
use super::params::{slot_names, slots};
use crate::error::{Error, Result};
use crate::nn::graph::{Graph, Op};
use safetensors::tensor::{Dtype, TensorView};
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

/// One named tensor of a `state_dict`: name, shape, values.
pub type NamedTensor = (String, Vec<usize>, Vec<f32>);

/// The model's `state_dict`: every learnable slot plus BatchNorm running statistics.
pub fn state_dict(graph: &Graph) -> Vec<NamedTensor> {
    let mut out = Vec::new();
    for node in &graph.nodes {
        for (slot, (name, values)) in slot_names(&node.op).iter().zip(slots(&node.op)).enumerate() {
            let shape = match (&node.op, slot) {
                (Op::Conv2d(c), 0) => c.weight.shape().to_vec(),
                (Op::ConvTranspose2d(c), 0) => c.weight.shape().to_vec(),
                _ => vec![values.len()],
            };
            out.push((format!("{}.{name}", node.name), shape, values.to_vec()));
        }
        if let Op::BatchNorm(b) = &node.op {
            let c = b.running_mean.len();
            out.push((
                format!("{}.running_mean", node.name),
                vec![c],
                b.running_mean.clone(),
            ));
            out.push((
                format!("{}.running_var", node.name),
                vec![c],
                b.running_var.clone(),
            ));
        }
    }
    out
}

/// Loads `tensors` (by `state_dict` name) into `graph`; every tensor of the graph must be
/// present with its exact element count. `source` names the file in errors.
pub fn load_state_dict(
    graph: &mut Graph,
    tensors: &HashMap<String, Vec<f32>>,
    source: &Path,
) -> Result<()> {
    let mut problems = Vec::new();
    for node in &mut graph.nodes {
        let names: Vec<String> = slot_names(&node.op)
            .iter()
            .map(|s| format!("{}.{s}", node.name))
            .collect();
        for (name, dst) in names.iter().zip(super::params::slots_mut(&mut node.op)) {
            copy_into(tensors, name, dst, &mut problems);
        }
        if let Op::BatchNorm(b) = &mut node.op {
            let (m, v) = (
                format!("{}.running_mean", node.name),
                format!("{}.running_var", node.name),
            );
            copy_into(tensors, &m, &mut b.running_mean, &mut problems);
            copy_into(tensors, &v, &mut b.running_var, &mut problems);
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

/// Storage precision of a weight file.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Precision {
    /// 32-bit floats.
    F32,
    /// 16-bit floats (half the size; used for the committed default weights).
    F16,
}

/// Serialises named tensors and string metadata into safetensors bytes.
pub fn to_safetensors(
    tensors: &[NamedTensor],
    precision: Precision,
    metadata: HashMap<String, String>,
) -> Result<Vec<u8>> {
    let bytes: Vec<Vec<u8>> = tensors
        .iter()
        .map(|(_, _, v)| match precision {
            Precision::F32 => v.iter().flat_map(|x| x.to_le_bytes()).collect(),
            Precision::F16 => v
                .iter()
                .flat_map(|x| half::f16::from_f32(*x).to_le_bytes())
                .collect(),
        })
        .collect();
    let dtype = match precision {
        Precision::F32 => Dtype::F32,
        Precision::F16 => Dtype::F16,
    };
    let mut views = BTreeMap::new();
    for ((name, shape, _), b) in tensors.iter().zip(&bytes) {
        let view = TensorView::new(dtype, shape.clone(), b)
            .map_err(|e| Error::Invalid(format!("tensor '{name}': {e}")))?;
        views.insert(name.clone(), view);
    }
    safetensors::serialize(views, Some(metadata))
        .map_err(|e| Error::Invalid(format!("safetensors serialisation: {e}")))
}

/// Reads every tensor of a safetensors file as f32 (F32, F16 or BF16 storage) and its metadata.
pub fn read_safetensors(
    path: &Path,
) -> Result<(HashMap<String, Vec<f32>>, HashMap<String, String>)> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    let st = safetensors::SafeTensors::deserialize(&bytes)
        .map_err(|e| Error::format(path, format!("not a safetensors file: {e}")))?;
    let (_, meta) = safetensors::SafeTensors::read_metadata(&bytes)
        .map_err(|e| Error::format(path, format!("bad safetensors header: {e}")))?;
    let mut out = HashMap::new();
    for (name, view) in st.tensors() {
        let d = view.data();
        let values: Vec<f32> = match view.dtype() {
            Dtype::F32 => d
                .chunks_exact(4)
                .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
                .collect(),
            Dtype::F16 => d
                .chunks_exact(2)
                .map(|b| half::f16::from_le_bytes([b[0], b[1]]).to_f32())
                .collect(),
            Dtype::BF16 => d
                .chunks_exact(2)
                .map(|b| half::bf16::from_le_bytes([b[0], b[1]]).to_f32())
                .collect(),
            other => {
                return Err(Error::format(
                    path,
                    format!("tensor '{name}' has dtype {other:?}; expected F32/F16/BF16"),
                ))
            }
        };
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
    for (name, shape, v) in state_dict(best) {
        tensors.push((format!("{BEST_PREFIX}{name}"), shape, v));
    }
    for (prefix, map) in [("optim.m.", &opt.m), ("optim.v.", &opt.v)] {
        for (k, v) in map {
            tensors.push((format!("{prefix}{k}"), vec![v.len()], v.clone()));
        }
    }
    let record = serde_json::json!({
        "progress": progress,
        "optimizer": { "kind": opt.kind, "step": opt.step },
    });
    let meta = HashMap::from([(META_KEY.to_string(), record.to_string())]);
    let bytes = to_safetensors(&tensors, Precision::F32, meta)?;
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

/// Writes the model's `state_dict` as a weight file (for inference) with string metadata.
pub fn save_weights(
    path: &Path,
    graph: &Graph,
    precision: Precision,
    metadata: HashMap<String, String>,
) -> Result<()> {
    let bytes = to_safetensors(&state_dict(graph), precision, metadata)?;
    crate::io::write_atomic(path, &bytes)
}

/// Loads a weight file written by [`save_weights`] (or any safetensors `state_dict` with the
/// same names) into `graph`.
pub fn load_weights(path: &Path, graph: &mut Graph) -> Result<HashMap<String, String>> {
    let (tensors, meta) = read_safetensors(path)?;
    load_state_dict(graph, &tensors, path)?;
    Ok(meta)
}
