//! Weight files: a graph's parameters as safetensors, named as a PyTorch `state_dict` of the
//! same module tree would name them.
//!
//! For a node named `<p>`:
//! * conv / transposed conv: `<p>.weight` (`[out, in/groups, kh, kw]`, transposed:
//!   `[in, out, kh, kw]`) and `<p>.bias` (`[out]`) when the layer has one;
//! * BatchNorm: `<p>.weight` (γ), `<p>.bias` (β), `<p>.running_mean`, `<p>.running_var`
//!   (`[c]` each). PyTorch's integer `<p>.num_batches_tracked` is accepted and ignored.
//!
//! Tensors are little-endian `F32`, or `F16` (widened on load; [`Precision::F16`] saves that
//! way). Loading checks every expected tensor's presence, dtype and shape and reports **all**
//! missing, extra and mismatched tensors in one [`Error::Weights`]; the graph is only modified
//! when everything matches. The safetensors `__metadata__` map carries `model` (the
//! [`crate::nn::models::ModelKind`] name) and `widths` (comma-separated) so a file can be
//! checked against the model it is loaded for. BatchNorm is stored unfolded; backends fold it
//! when they compile the graph.

use crate::error::{Error, Result};
use crate::nn::graph::Graph;
use safetensors::tensor::{Dtype, SafeTensors, TensorView};
use std::collections::{BTreeMap, HashMap};
use std::path::Path;

/// Storage precision of a saved weight file.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum Precision {
    /// 32-bit floats (exact).
    #[default]
    F32,
    /// IEEE half floats (half the size; values rounded to nearest).
    F16,
}

/// Metadata key holding the model name.
pub const META_MODEL: &str = "model";
/// Metadata key holding the comma-separated widths.
pub const META_WIDTHS: &str = "widths";
/// Metadata key holding a WNet's output resolution (`full`; absent or `half`: the seed's).
pub const META_OUTPUT_RESOLUTION: &str = "output_resolution";

/// One named parameter tensor of a graph.
#[derive(Clone, Debug, PartialEq)]
pub struct NamedTensor {
    /// `state_dict` name (`enc_t.0.convs.0.conv.weight`).
    pub name: String,
    /// Shape as PyTorch stores it (4-D for conv weights, 1-D otherwise).
    pub shape: Vec<usize>,
    /// Row-major values.
    pub data: Vec<f32>,
}

/// Every parameter (and BatchNorm running statistic) of `graph`, in node order, as the ops
/// name their slots ([`crate::nn::op::Op::slots`]).
pub fn named_tensors(graph: &Graph) -> Vec<NamedTensor> {
    graph
        .nodes
        .iter()
        .flat_map(|node| {
            node.op.slots().into_iter().map(move |slot| NamedTensor {
                name: format!("{}.{}", node.name, slot.suffix),
                shape: slot.shape,
                data: slot.data.to_vec(),
            })
        })
        .collect()
}

/// Serialises `graph`'s parameters to safetensors bytes with `metadata` as `__metadata__`.
pub fn to_bytes(
    graph: &Graph,
    metadata: &BTreeMap<String, String>,
    precision: Precision,
) -> Result<Vec<u8>> {
    tensors_to_bytes(&named_tensors(graph), metadata, precision)
}

/// Serialises a list of named tensors (names must be unique) to safetensors bytes.
pub fn tensors_to_bytes(
    tensors: &[NamedTensor],
    metadata: &BTreeMap<String, String>,
    precision: Precision,
) -> Result<Vec<u8>> {
    let mut seen = std::collections::HashSet::new();
    if let Some(dup) = tensors.iter().find(|t| !seen.insert(t.name.as_str())) {
        return Err(Error::Invalid(format!(
            "two tensors named '{}'; graph node names must be unique",
            dup.name
        )));
    }
    let encoded: Vec<(&str, Dtype, &[usize], Vec<u8>)> = tensors
        .iter()
        .map(|t| {
            let (dtype, bytes) = match precision {
                Precision::F32 => (
                    Dtype::F32,
                    t.data.iter().flat_map(|v| v.to_le_bytes()).collect(),
                ),
                Precision::F16 => (
                    Dtype::F16,
                    t.data
                        .iter()
                        .flat_map(|&v| half::f16::from_f32(v).to_le_bytes())
                        .collect(),
                ),
            };
            (t.name.as_str(), dtype, t.shape.as_slice(), bytes)
        })
        .collect();
    let views = encoded
        .iter()
        .map(|(name, dtype, shape, bytes)| {
            TensorView::new(*dtype, shape.to_vec(), bytes)
                .map(|v| (name.to_string(), v))
                .map_err(|e| Error::Invalid(format!("tensor '{name}': {e}")))
        })
        .collect::<Result<Vec<_>>>()?;
    let meta: HashMap<String, String> = metadata.clone().into_iter().collect();
    let bytes = safetensors::serialize(views, (!meta.is_empty()).then_some(meta))
        .map_err(|e| Error::Invalid(format!("safetensors serialisation failed: {e}")))?;
    Ok(with_sorted_header(bytes))
}

/// Rewrites a safetensors header with its JSON keys sorted, so the same tensors and metadata
/// always give the same bytes (the crate writes metadata from a `HashMap`). Reordering keys
/// keeps the header's length, hence every data offset.
fn with_sorted_header(mut bytes: Vec<u8>) -> Vec<u8> {
    let Some(len) = bytes
        .get(..8)
        .map(|b| u64::from_le_bytes(b.try_into().expect("8 bytes")) as usize)
    else {
        return bytes;
    };
    let Some(header) = bytes.get(8..8 + len) else {
        return bytes;
    };
    let text = String::from_utf8_lossy(header);
    let trimmed = text.trim_end();
    // serde_json's `Value` map is ordered by key.
    let sorted = match serde_json::from_str::<serde_json::Value>(trimmed) {
        Ok(v) => v.to_string(),
        Err(_) => return bytes,
    };
    if sorted.len() == trimmed.len() {
        bytes[8..8 + sorted.len()].copy_from_slice(sorted.as_bytes());
    }
    bytes
}

/// Saves `graph`'s parameters to `path` (atomically: temp file + rename).
pub fn save(
    graph: &Graph,
    path: impl AsRef<Path>,
    metadata: &BTreeMap<String, String>,
    precision: Precision,
) -> Result<()> {
    let bytes = to_bytes(graph, metadata, precision)?;
    crate::io::write_atomic(path.as_ref(), &bytes)
}

/// Reads only the `__metadata__` map of a safetensors file (empty when it has none).
pub fn read_metadata(path: impl AsRef<Path>) -> Result<BTreeMap<String, String>> {
    let path = path.as_ref();
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    metadata_from_bytes(&bytes).map_err(|e| Error::format(path, e.to_string()))
}

/// The `__metadata__` map of safetensors `bytes` (empty when it has none).
pub fn metadata_from_bytes(bytes: &[u8]) -> Result<BTreeMap<String, String>> {
    let (_, meta) = SafeTensors::read_metadata(bytes)
        .map_err(|e| Error::Invalid(format!("not a safetensors file: {e}")))?;
    Ok(meta
        .metadata()
        .clone()
        .unwrap_or_default()
        .into_iter()
        .collect())
}

/// Loads the weights in `path` into `graph` (built from the architecture the file is for) and
/// returns the file's metadata. See [`load_bytes`] for the checks.
pub fn load(graph: &mut Graph, path: impl AsRef<Path>) -> Result<BTreeMap<String, String>> {
    let path = path.as_ref();
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    load_bytes(graph, &bytes).map_err(|e| match e {
        Error::Weights(mut list) => {
            list.insert(0, format!("in {}:", path.display()));
            Error::Weights(list)
        }
        Error::Invalid(msg) => Error::format(path, msg),
        other => other,
    })
}

/// Decodes one safetensors tensor to f32: F32, F16 or BF16 storage, checked against
/// `expected_shape` when given, every value finite. The message names the problem; callers add
/// the tensor and file names.
pub fn decode_tensor(
    view: &TensorView<'_>,
    expected_shape: Option<&[usize]>,
) -> std::result::Result<Vec<f32>, String> {
    if let Some(want) = expected_shape {
        if view.shape() != want {
            return Err(format!(
                "has shape {:?}, the model expects {want:?}",
                view.shape()
            ));
        }
    }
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
        other => return Err(format!("has dtype {other:?}; expected F32, F16 or BF16")),
    };
    if let Some(k) = values.iter().position(|v| !v.is_finite()) {
        return Err(format!(
            "holds a non-finite value ({} at flat index {k})",
            values[k]
        ));
    }
    Ok(values)
}

/// Loads safetensors `bytes` into `graph`: every slot of every op ([`crate::nn::op::Op::slots`])
/// must be present with its shape, stored as F32, F16 or BF16, all values finite; tensors the
/// graph does not have are errors (`*.num_batches_tracked` excepted). All problems are
/// reported together as [`Error::Weights`]; on error the graph is unchanged.
pub fn load_bytes(graph: &mut Graph, bytes: &[u8]) -> Result<BTreeMap<String, String>> {
    let st = SafeTensors::deserialize(bytes)
        .map_err(|e| Error::Invalid(format!("not a safetensors file: {e}")))?;
    let (_, meta) = SafeTensors::read_metadata(bytes)
        .map_err(|e| Error::Invalid(format!("not a safetensors file: {e}")))?;
    let expected = named_tensors(graph);
    let mut problems = Vec::new();
    let mut values: HashMap<String, Vec<f32>> = HashMap::new();
    for t in &expected {
        let view = match st.tensor(&t.name) {
            Ok(v) => v,
            Err(_) => {
                problems.push(format!("missing tensor '{}' (shape {:?})", t.name, t.shape));
                continue;
            }
        };
        match decode_tensor(&view, Some(&t.shape)) {
            Ok(data) => {
                values.insert(t.name.clone(), data);
            }
            Err(m) => problems.push(format!("tensor '{}' {m}", t.name)),
        }
    }
    let known: std::collections::HashSet<&str> = expected.iter().map(|t| t.name.as_str()).collect();
    let mut extra: Vec<String> = st
        .names()
        .into_iter()
        .filter(|n| !known.contains(n) && !n.ends_with(".num_batches_tracked"))
        .map(|n| {
            let shape = st.tensor(n).map(|v| v.shape().to_vec()).unwrap_or_default();
            format!("unexpected tensor '{n}' (shape {shape:?}) is not part of the model")
        })
        .collect();
    extra.sort();
    problems.extend(extra);
    if !problems.is_empty() {
        return Err(Error::Weights(problems));
    }
    for node in &mut graph.nodes {
        let prefix = node.name.clone();
        for slot in node.op.slots_mut() {
            let name = format!("{prefix}.{}", slot.suffix);
            let v = values.remove(&name).expect("checked present above");
            slot.data.copy_from_slice(&v);
        }
    }
    Ok(meta
        .metadata()
        .clone()
        .unwrap_or_default()
        .into_iter()
        .collect())
}

/// Metadata describing a model: `model` = `name`, `widths` = comma-separated `widths`.
pub fn model_metadata(name: &str, widths: &[usize]) -> BTreeMap<String, String> {
    let w: Vec<String> = widths.iter().map(usize::to_string).collect();
    BTreeMap::from([
        (META_MODEL.to_string(), name.to_string()),
        (META_WIDTHS.to_string(), w.join(",")),
    ])
}

/// Parses the `widths` metadata value (`"64,128,256,512"`).
pub fn parse_widths(s: &str) -> Result<Vec<usize>> {
    s.split(',')
        .map(|p| {
            p.trim()
                .parse::<usize>()
                .map_err(|_| Error::Invalid(format!("bad width '{p}' in '{s}'")))
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::models::{ModelConfig, ModelKind};

    fn graph() -> Graph {
        ModelKind::ToolNetC
            .build(&ModelConfig {
                widths: Some(vec![4, 6, 8, 10]),
                seed: 9,
            })
            .unwrap()
    }

    #[test]
    fn round_trip_is_exact_in_f32_and_close_in_f16() {
        let g = graph();
        let meta = model_metadata("toolnet-c", &[4, 6, 8, 10]);
        let bytes = to_bytes(&g, &meta, Precision::F32).unwrap();
        let mut h = ModelKind::ToolNetC
            .build(&ModelConfig {
                widths: Some(vec![4, 6, 8, 10]),
                seed: 10,
            })
            .unwrap();
        assert_ne!(g, h);
        let back = load_bytes(&mut h, &bytes).unwrap();
        assert_eq!(g, h);
        assert_eq!(back, meta);
        assert_eq!(parse_widths(&back[META_WIDTHS]).unwrap(), vec![4, 6, 8, 10]);

        let bytes16 = to_bytes(&g, &meta, Precision::F16).unwrap();
        assert!(bytes16.len() < bytes.len());
        load_bytes(&mut h, &bytes16).unwrap();
        for (a, b) in named_tensors(&g).iter().zip(named_tensors(&h)) {
            for (x, y) in a.data.iter().zip(&b.data) {
                assert!(
                    (x - y).abs() <= 1e-3 * x.abs().max(1e-2),
                    "{}: {x} vs {y}",
                    a.name
                );
            }
        }
    }

    #[test]
    fn state_dict_names_follow_module_paths() {
        let names: Vec<String> = named_tensors(&graph())
            .into_iter()
            .map(|t| t.name)
            .collect();
        for n in [
            "extractor.0.conv.weight",
            "extractor.0.bn.running_var",
            "segmentor.3.cross.bias",
            "segmentor.classifier.weight",
        ] {
            assert!(names.iter().any(|x| x == n), "{n} missing from {names:?}");
        }
        assert!(!names.iter().any(|x| x == "extractor.0.conv.bias"));
    }

    #[test]
    fn reports_missing_extra_and_misshaped_together() {
        let g = graph();
        let mut ts = named_tensors(&g);
        ts.retain(|t| t.name != "segmentor.2.reduce.bias");
        let bad = ts
            .iter_mut()
            .find(|t| t.name == "extractor.1.conv.weight")
            .unwrap();
        bad.shape = vec![6, 4, 3, 3];
        bad.data.truncate(6 * 4 * 9);
        ts.push(NamedTensor {
            name: "segmentor.9.cross.weight".into(),
            shape: vec![2],
            data: vec![0.5, 0.25],
        });
        ts.push(NamedTensor {
            name: "extractor.0.bn.num_batches_tracked".into(),
            shape: vec![1],
            data: vec![3.0],
        });
        let bytes = tensors_to_bytes(&ts, &BTreeMap::new(), Precision::F32).unwrap();
        let mut h = graph();
        let before = h.clone();
        let e = load_bytes(&mut h, &bytes).unwrap_err();
        let Error::Weights(list) = &e else {
            panic!("expected Error::Weights, got {e}")
        };
        assert_eq!(list.len(), 3, "{list:?}");
        let msg = e.to_string();
        assert!(
            msg.contains("missing tensor 'segmentor.2.reduce.bias'"),
            "{msg}"
        );
        assert!(
            msg.contains("'extractor.1.conv.weight' has shape [6, 4, 3, 3]"),
            "{msg}"
        );
        assert!(
            msg.contains("unexpected tensor 'segmentor.9.cross.weight'"),
            "{msg}"
        );
        assert_eq!(h, before, "graph untouched on error");
    }

    #[test]
    fn rejects_non_safetensors() {
        let e = load_bytes(&mut graph(), b"not a file at all").unwrap_err();
        assert!(e.to_string().contains("not a safetensors"), "{e}");
    }

    #[test]
    fn refuses_non_finite_values_naming_the_tensor() {
        let g = graph();
        let mut ts = named_tensors(&g);
        let t = ts
            .iter_mut()
            .find(|t| t.name == "segmentor.classifier.weight")
            .unwrap();
        t.data[1] = f32::NAN;
        let bytes = tensors_to_bytes(&ts, &BTreeMap::new(), Precision::F32).unwrap();
        let mut h = graph();
        let e = load_bytes(&mut h, &bytes).unwrap_err().to_string();
        assert!(
            e.contains("tensor 'segmentor.classifier.weight' holds a non-finite value (NaN at flat index 1)"),
            "{e}"
        );
        assert_eq!(h, graph(), "graph untouched on error");
    }

    #[test]
    fn accepts_bf16_storage() {
        let g = graph();
        let tensors = named_tensors(&g);
        let encoded: Vec<(String, Vec<usize>, Vec<u8>)> = tensors
            .iter()
            .map(|t| {
                let bytes = t
                    .data
                    .iter()
                    .flat_map(|&v| half::bf16::from_f32(v).to_le_bytes())
                    .collect();
                (t.name.clone(), t.shape.clone(), bytes)
            })
            .collect();
        let views: Vec<(String, TensorView)> = encoded
            .iter()
            .map(|(n, s, b)| {
                (
                    n.clone(),
                    TensorView::new(Dtype::BF16, s.clone(), b).unwrap(),
                )
            })
            .collect();
        let bytes = safetensors::serialize(views, None).unwrap();
        let mut h = graph();
        load_bytes(&mut h, &bytes).unwrap();
        for (a, b) in tensors.iter().zip(named_tensors(&h)) {
            for (x, y) in a.data.iter().zip(&b.data) {
                assert!(
                    (x - y).abs() <= 1e-2 * x.abs().max(1e-2),
                    "{}: {x} vs {y}",
                    a.name
                );
            }
        }
    }

    #[test]
    fn same_weights_and_metadata_give_the_same_bytes() {
        let g = graph();
        let meta: BTreeMap<String, String> = (0..12)
            .map(|k| (format!("key{k:02}"), format!("value {k}")))
            .collect();
        let first = to_bytes(&g, &meta, Precision::F32).unwrap();
        for _ in 0..8 {
            assert_eq!(to_bytes(&g, &meta, Precision::F32).unwrap(), first);
        }
        let back = metadata_from_bytes(&first).unwrap();
        assert_eq!(back, meta);
        let header = String::from_utf8_lossy(&first[8..]);
        let (k3, k4) = (header.find("key03").unwrap(), header.find("key04").unwrap());
        assert!(k3 < k4, "metadata keys are written in sorted order");
    }
}
