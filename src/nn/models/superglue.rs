//! SuperGlue (Sarlin, DeTone, Malisiewicz and Rabinovich, "SuperGlue: learning feature
//! matching with graph neural networks", CVPR 2020), the learned matcher seed 001 §3.4.2
//! (Fig. 3.18) puts behind SuperPoint: keypoint encoder, attentional GNN, final projection and
//! optimal transport, as Magic Leap's `models/superglue.py`.
//!
//! The graph takes the two keypoint sets as tokens (`N×C×1×M`, token `i` = keypoint `i`; a
//! 1-D conv with kernel 1 is a 1×1 conv on that 1×M image):
//!
//! | nodes | op |
//! |---|---|
//! | `keypoints0`, `descriptors0`, `keypoints1`, `descriptors1` | inputs: `[x, y, score]` (3 ch, positions normalised as [`normalize_keypoints`]), descriptors (D ch) |
//! | `kenc.encoder.{0,3,6,…}` | keypoint encoder MLP `3 → widths… → D`: 1×1 convs, BatchNorm (`.1, .4, …`) and ReLU (`.2, .5, …`) between them |
//! | `kenc.add` | `desc + kenc(kpts)` |
//! | `gnn.layers.{l}.attn.proj.{0,1,2}` | query / key / value 1×1 convs (`D → D`); layer `l` is a self layer for even `l` (sources: its own set), a cross layer for odd `l` (sources: the other set), as the reference's `['self', 'cross'] * 9` |
//! | `gnn.layers.{l}.attn.kv`, `.attn.attention` | keys ‖ values, multi-head attention ([`HEADS`] heads of `D/4` channels, softmax of `q·k/√(D/4)`) |
//! | `gnn.layers.{l}.attn.merge` | 1×1 conv `D → D` of the heads' outputs |
//! | `gnn.layers.{l}.cat`, `.mlp.{0,1,2,3}`, `.add` | message MLP on `[x, message]`: `2D → 2D` conv, BatchNorm, ReLU, `2D → D` conv; `x + Δ` |
//! | `final_proj` | 1×1 conv `D → D` |
//! | `optimal_transport` | [`Op::OptimalTransport`] with the learned `bin_score`: output `N×1×(M+1)×(N'+1)`, the log assignment |
//!
//! **Two sets, one set of weights.** The reference applies every module to both keypoint
//! sets. The graph holds each module once per set: the nodes above (named by the
//! `state_dict`) for set 0, and their twins, named [`MIRROR`]` + name`, for set 1, carrying
//! the same values ([`load_state_dict`] writes both; [`state_dict`] reads set 0's).
//!
//! **Heads.** The reference splits channels into heads as `view(b, D/4, 4, n)`: head `h` holds
//! channels `h, h + 4, h + 8, …`. [`Op::Attention`] takes head `h` as the contiguous channels
//! `h·D/4 … (h+1)·D/4 − 1`, so loading permutes the output channels of the three projections
//! and the input channels of `merge` accordingly (and [`state_dict`] undoes it); the function
//! computed is the reference's.

use super::layers::{Builder, RELU_GAIN};
use crate::error::{Error, Result};
use crate::nn::graph::{Activation, Graph, NodeId, Op, OptimalTransport};
use crate::nn::weights::NamedTensor;
use std::collections::{BTreeMap, BTreeSet, HashMap};

/// Attention heads of every GNN layer (fixed in the reference).
pub const HEADS: usize = 4;
/// Name prefix of the nodes that apply the shared weights to keypoint set 1.
pub const MIRROR: &str = "image1.";
/// The `state_dict` key of the dustbin score.
pub const BIN_SCORE: &str = "bin_score";

/// The architecture of one SuperGlue network.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct SuperGlueConfig {
    /// Descriptor size `D` (256 for SuperPoint's descriptors).
    pub descriptor_dim: usize,
    /// Hidden widths of the keypoint encoder (reference: 32, 64, 128, 256).
    pub keypoint_encoder: Vec<usize>,
    /// GNN layers, alternating self / cross starting with self (reference: 18).
    pub layers: usize,
    /// Sinkhorn iterations (reference: 100).
    pub sinkhorn_iterations: usize,
}

impl Default for SuperGlueConfig {
    /// The reference configuration (the public indoor and outdoor weights share it).
    fn default() -> Self {
        SuperGlueConfig {
            descriptor_dim: 256,
            keypoint_encoder: vec![32, 64, 128, 256],
            layers: 18,
            sinkhorn_iterations: 100,
        }
    }
}

impl SuperGlueConfig {
    /// Checks the sizes: `D` a positive multiple of [`HEADS`], non-zero widths, ≥ 1 layer.
    pub fn validate(&self) -> Result<()> {
        let d = self.descriptor_dim;
        if d == 0 || !d.is_multiple_of(HEADS) {
            return Err(Error::Invalid(format!(
                "SuperGlue descriptor size {d} must be a positive multiple of {HEADS} (heads)"
            )));
        }
        if self.keypoint_encoder.contains(&0) || self.layers == 0 {
            return Err(Error::Invalid(format!(
                "SuperGlue needs non-zero keypoint-encoder widths and at least one GNN layer, \
                 got widths {:?} and {} layers",
                self.keypoint_encoder, self.layers
            )));
        }
        Ok(())
    }

    /// The configuration a checkpoint's keys and shapes describe: `D` from `final_proj.weight`,
    /// the encoder widths from the `kenc.encoder.{k}.weight` convs, the depth from the
    /// `gnn.layers.{l}.` indices (every index below the largest must be present). Problems
    /// name the keys; the full key check happens when the tensors are loaded.
    pub fn infer(
        shapes: &BTreeMap<String, Vec<usize>>,
        sinkhorn_iterations: usize,
    ) -> Result<Self> {
        let mut problems = Vec::new();
        let d = match shapes.get("final_proj.weight").map(Vec::as_slice) {
            Some(&[o, i, 1]) if o == i => o,
            Some(s) => {
                return Err(Error::Weights(vec![format!(
                    "'final_proj.weight' has shape {s:?}; SuperGlue's is [D, D, 1]"
                )]))
            }
            None => {
                return Err(Error::Weights(vec![
                    "missing tensor 'final_proj.weight': not a SuperGlue checkpoint".into(),
                ]))
            }
        };
        let mut convs: BTreeMap<usize, &[usize]> = BTreeMap::new();
        let mut layers = BTreeSet::new();
        for (key, shape) in shapes {
            if let Some(k) = index_after(key, "kenc.encoder.") {
                if key.ends_with(".weight") && shape.len() == 3 {
                    convs.insert(k, shape);
                }
            }
            if let Some(l) = index_after(key, "gnn.layers.") {
                layers.insert(l);
            }
        }
        let mut widths = Vec::new();
        let mut in_ch = 3;
        let count = convs.len();
        for (pos, (&k, shape)) in convs.iter().enumerate() {
            if k != 3 * pos || shape[1] != in_ch {
                problems.push(format!(
                    "'kenc.encoder.{k}.weight' {shape:?}: the keypoint encoder's convs are \
                     kenc.encoder.0, .3, .6, … each taking the previous one's outputs (3 first)"
                ));
                break;
            }
            in_ch = shape[0];
            if pos + 1 < count {
                widths.push(shape[0]);
            }
        }
        if count == 0 {
            problems.push("no 'kenc.encoder.{k}.weight' convs (keypoint encoder)".into());
        } else if in_ch != d {
            problems.push(format!(
                "the keypoint encoder ends with {in_ch} channels, the descriptors have {d} \
                 ('final_proj.weight')"
            ));
        }
        let depth = layers.last().map_or(0, |&l| l + 1);
        let absent: Vec<usize> = (0..depth).filter(|l| !layers.contains(l)).collect();
        if depth == 0 {
            problems.push("no 'gnn.layers.{l}.' tensors (attentional GNN)".into());
        } else if !absent.is_empty() {
            problems.push(format!(
                "GNN layer list inconsistent: keys up to 'gnn.layers.{}.' but none for layers \
                 {absent:?}",
                depth - 1
            ));
        }
        if !problems.is_empty() {
            return Err(Error::Weights(problems));
        }
        let cfg = SuperGlueConfig {
            descriptor_dim: d,
            keypoint_encoder: widths,
            layers: depth,
            sinkhorn_iterations,
        };
        cfg.validate()?;
        Ok(cfg)
    }
}

/// `k` when `key` is `prefix` followed by the decimal `k` and a dot.
fn index_after(key: &str, prefix: &str) -> Option<usize> {
    let rest = key.strip_prefix(prefix)?;
    let (digits, _) = rest.split_once('.')?;
    digits.parse().ok()
}

/// SuperGlue's `normalize_keypoints`: `(p − size/2) / (0.7 · max(w, h))` for an image of
/// `width × height` pixels.
pub fn normalize_keypoints(x: f64, y: f64, width: usize, height: usize) -> (f32, f32) {
    let scale = 0.7 * width.max(height) as f64;
    (
        ((x - width as f64 / 2.0) / scale) as f32,
        ((y - height as f64 / 2.0) / scale) as f32,
    )
}

/// Builds SuperGlue with seeded initialisation (inputs `keypoints0`, `descriptors0`,
/// `keypoints1`, `descriptors1`; output: the log assignment).
pub fn build(cfg: &SuperGlueConfig, seed: u64) -> Result<Graph> {
    cfg.validate()?;
    let d = cfg.descriptor_dim;
    let mut b = Builder::new(seed);
    let k0 = b.input("keypoints0", 3);
    let d0 = b.input("descriptors0", d);
    let k1 = b.input("keypoints1", 3);
    let d1 = b.input("descriptors1", d);
    // Set 0's nodes are built, then replayed for set 1 with the inputs swapped in.
    let start = b.graph.nodes.len();
    let mut x = k0;
    let mut in_ch = 3;
    let widths: Vec<usize> = cfg.keypoint_encoder.iter().copied().chain([d]).collect();
    for (pos, &w) in widths.iter().enumerate() {
        let k = 3 * pos;
        let last = pos + 1 == widths.len();
        let gain = if last { 1.0 } else { RELU_GAIN };
        x = conv1d(&mut b, &format!("kenc.encoder.{k}"), x, in_ch, w, gain);
        if last {
            zero_bias(&mut b.graph, x);
        } else {
            x = b.batch_norm(&format!("kenc.encoder.{}", k + 1), x, w);
            x = b.act(&format!("kenc.encoder.{}", k + 2), x, Activation::Relu);
        }
        in_ch = w;
    }
    let x0 = b.op("kenc.add", Op::Add, vec![d0, x]);
    let x1 = replay(&mut b.graph, start, &HashMap::from([(k0, k1), (d0, d1)]));
    let (mut x0, mut x1) = (x0, x1);
    for l in 0..cfg.layers {
        let cross = l % 2 == 1;
        let start = b.graph.nodes.len();
        let s0 = if cross { x1 } else { x0 };
        let y0 = propagation(&mut b, &format!("gnn.layers.{l}"), x0, s0, d);
        let map = if cross {
            HashMap::from([(x0, x1), (x1, x0)])
        } else {
            HashMap::from([(x0, x1)])
        };
        let y1 = replay(&mut b.graph, start, &map);
        (x0, x1) = (y0, y1);
    }
    let start = b.graph.nodes.len();
    let m0 = conv1d(&mut b, "final_proj", x0, d, d, 1.0);
    let m1 = replay(&mut b.graph, start, &HashMap::from([(x0, x1)]));
    let ot = Op::OptimalTransport(OptimalTransport {
        bin_score: 1.0,
        iterations: cfg.sinkhorn_iterations,
    });
    let z = b.op("optimal_transport", ot, vec![m0, m1]);
    Ok(b.finish(&[z]))
}

/// A `Conv1d(in_ch, out_ch, kernel_size=1)` as a 1×1 conv with bias (Kaiming gain `gain`).
fn conv1d(
    b: &mut Builder,
    name: &str,
    x: NodeId,
    in_ch: usize,
    out_ch: usize,
    gain: f32,
) -> NodeId {
    b.conv(name, x, in_ch, out_ch, 1, 1, 1, true, gain)
}

/// One `AttentionalPropagation` of set 0: `x + mlp([x, attn(x, source)])`; returns `x + Δ`.
fn propagation(b: &mut Builder, p: &str, x: NodeId, source: NodeId, d: usize) -> NodeId {
    let q = conv1d(b, &format!("{p}.attn.proj.0"), x, d, d, 1.0);
    let k = conv1d(b, &format!("{p}.attn.proj.1"), source, d, d, 1.0);
    let v = conv1d(b, &format!("{p}.attn.proj.2"), source, d, d, 1.0);
    let kv = b.op(&format!("{p}.attn.kv"), Op::Concat, vec![k, v]);
    let heads = Op::Attention { heads: HEADS };
    let a = b.op(&format!("{p}.attn.attention"), heads, vec![q, kv]);
    let msg = conv1d(b, &format!("{p}.attn.merge"), a, d, d, 1.0);
    let cat = b.op(&format!("{p}.cat"), Op::Concat, vec![x, msg]);
    let h = conv1d(b, &format!("{p}.mlp.0"), cat, 2 * d, 2 * d, RELU_GAIN);
    let h = b.batch_norm(&format!("{p}.mlp.1"), h, 2 * d);
    let h = b.act(&format!("{p}.mlp.2"), h, Activation::Relu);
    let delta = conv1d(b, &format!("{p}.mlp.3"), h, 2 * d, d, 1.0);
    zero_bias(&mut b.graph, delta);
    b.op(&format!("{p}.add"), Op::Add, vec![x, delta])
}

/// The reference initialises the last bias of the keypoint encoder and of each message MLP
/// to zero.
fn zero_bias(g: &mut Graph, id: NodeId) {
    if let Op::Conv2d(c) = &mut g.nodes[id].op {
        c.bias.iter_mut().for_each(|b| b.fill(0.0));
    }
}

/// Appends a twin (named [`MIRROR`]` + name`, same op and values) of every node from `start`
/// on, its inputs mapped through `map` and then through the twins themselves; returns the
/// twin of the last node.
fn replay(g: &mut Graph, start: usize, map: &HashMap<NodeId, NodeId>) -> NodeId {
    let end = g.nodes.len();
    let mut twins: HashMap<NodeId, NodeId> = map.clone();
    for id in start..end {
        let node = g.nodes[id].clone();
        let inputs = node
            .inputs
            .iter()
            .map(|i| *twins.get(i).unwrap_or(i))
            .collect();
        let t = g.push(&format!("{MIRROR}{}", node.name), node.op, inputs);
        twins.insert(id, t);
    }
    twins[&(end - 1)]
}

/// The checkpoint key of slot `suffix` of set-0 node `node` (`bin_score` for the optimal
/// transport's parameter).
fn key(node: &str, op: &Op, suffix: &str) -> String {
    match op {
        Op::OptimalTransport(_) => BIN_SCORE.to_string(),
        _ => format!("{node}.{suffix}"),
    }
}

/// The permutation `P` with `P[h·d + e] = e·HEADS + h` (`d = D/HEADS`): contiguous head `h`,
/// element `e` is the reference's interleaved channel `e·HEADS + h`.
fn head_permutation(dim: usize) -> Vec<usize> {
    let d = dim / HEADS;
    (0..dim).map(|r| (r % d) * HEADS + r / d).collect()
}

/// Which channels of a node's weight the head permutation applies to.
#[derive(Clone, Copy, PartialEq, Eq)]
enum HeadAxis {
    /// Not an attention projection.
    None,
    /// `proj.{0,1,2}`: output channels (weight rows, bias).
    Output,
    /// `merge`: input channels (weight columns).
    Input,
}

fn head_axis(name: &str) -> HeadAxis {
    if name.contains(".attn.proj.") {
        HeadAxis::Output
    } else if name.ends_with(".attn.merge") {
        HeadAxis::Input
    } else {
        HeadAxis::None
    }
}

/// Reorders slot values between the reference layout and the graph's: `to_graph` applies `P`
/// (graph channel `r` takes reference channel `P[r]`), otherwise its inverse.
fn permute(axis: HeadAxis, shape: &[usize], data: &[f32], to_graph: bool) -> Vec<f32> {
    let dim = match (axis, shape) {
        (HeadAxis::None, _) => return data.to_vec(),
        (HeadAxis::Output, s) => s[0],
        (HeadAxis::Input, s) if s.len() > 1 => s[1],
        (HeadAxis::Input, _) => return data.to_vec(),
    };
    let p = head_permutation(dim);
    let mut out = vec![0.0; data.len()];
    let row = data.len() / shape[0];
    for (r, &pr) in p.iter().enumerate() {
        let (dst, src) = if to_graph { (r, pr) } else { (pr, r) };
        match axis {
            HeadAxis::Output => {
                out[dst * row..(dst + 1) * row].copy_from_slice(&data[src * row..(src + 1) * row])
            }
            HeadAxis::Input => {
                for o in 0..shape[0] {
                    out[o * dim + dst] = data[o * dim + src];
                }
            }
            HeadAxis::None => {}
        }
    }
    out
}

/// The reference shape of a slot: 1×1 conv weights as `Conv1d`'s `[out, in, 1]`.
fn reference_shape(op: &Op, shape: &[usize]) -> Vec<usize> {
    match (op, shape) {
        (Op::Conv2d(_), &[o, i, 1, 1]) => vec![o, i, 1],
        _ => shape.to_vec(),
    }
}

/// Set 0's parameters as the reference `state_dict` holds them: keys, `Conv1d` shapes, the
/// interleaved head layout (see the module doc).
pub fn state_dict(g: &Graph) -> Vec<NamedTensor> {
    let mut out = Vec::new();
    for node in g.nodes.iter().filter(|n| !n.name.starts_with(MIRROR)) {
        let axis = head_axis(&node.name);
        for slot in node.op.slots() {
            let shape = reference_shape(&node.op, &slot.shape);
            out.push(NamedTensor {
                name: key(&node.name, &node.op, slot.suffix),
                data: permute(axis, &shape, slot.data, false),
                shape,
            });
        }
    }
    out
}

/// Loads reference-named tensors (`name → (shape, values)`) into both sets' nodes: every
/// expected key present with its shape, no unexpected key (`*.num_batches_tracked` ignored);
/// all problems reported together, naming the keys; on error the graph is unchanged.
pub fn load_state_dict(
    g: &mut Graph,
    tensors: &HashMap<String, (Vec<usize>, Vec<f32>)>,
) -> Result<()> {
    let expected = state_dict(g);
    let mut problems = Vec::new();
    for t in &expected {
        match tensors.get(&t.name) {
            None => problems.push(format!("missing tensor '{}' (shape {:?})", t.name, t.shape)),
            Some((shape, _)) if *shape != t.shape => problems.push(format!(
                "tensor '{}' has shape {shape:?}, the model expects {:?}",
                t.name, t.shape
            )),
            Some(_) => {}
        }
    }
    let known: BTreeSet<&str> = expected.iter().map(|t| t.name.as_str()).collect();
    let mut extra: Vec<&String> = tensors
        .keys()
        .filter(|k| !known.contains(k.as_str()) && !k.ends_with(".num_batches_tracked"))
        .collect();
    extra.sort();
    problems.extend(extra.iter().map(|k| format!("unexpected tensor '{k}'")));
    if !problems.is_empty() {
        return Err(Error::Weights(problems));
    }
    let names: HashMap<String, usize> = g
        .nodes
        .iter()
        .enumerate()
        .map(|(i, n)| (n.name.clone(), i))
        .collect();
    for id in 0..g.nodes.len() {
        let name = g.nodes[id].name.clone();
        let base = name.strip_prefix(MIRROR).unwrap_or(&name).to_string();
        let axis = head_axis(&base);
        let op_of_base = g.nodes[names[&base]].op.clone();
        for slot in g.nodes[id].op.slots_mut() {
            let (_, data) = &tensors[&key(&base, &op_of_base, slot.suffix)];
            let shape = reference_shape(&op_of_base, &slot.shape);
            slot.data
                .copy_from_slice(&permute(axis, &shape, data, true));
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reference_config_has_the_reference_parameter_count() {
        let g = build(&SuperGlueConfig::default(), 1).unwrap();
        // Magic Leap's SuperGlue in its default configuration has 12,023,297 parameters
        // (PyTorch's `sum(p.numel() for p in parameters())`); the graph holds them twice.
        let sd = state_dict(&g);
        let learnable: usize = sd
            .iter()
            .filter(|t| !t.name.contains("running_"))
            .map(|t| t.data.len())
            .sum();
        assert_eq!(learnable, 12_023_297);
        assert_eq!(g.parameter_count(), 2 * 12_023_297 - 1);
        let shapes = g.infer_shapes(&[[1, 3, 1, 7], [1, 256, 1, 7], [1, 3, 1, 5], [1, 256, 1, 5]]);
        assert_eq!(shapes.unwrap()[g.outputs[0]], [1, 1, 8, 6]);
    }

    #[test]
    fn head_permutation_round_trips() {
        let shape = [8, 8, 1];
        let data: Vec<f32> = (0..64).map(|v| v as f32).collect();
        for axis in [HeadAxis::Output, HeadAxis::Input] {
            let g = permute(axis, &shape, &data, true);
            assert_ne!(g, data);
            assert_eq!(permute(axis, &shape, &g, false), data);
        }
        // graph row 1 (head 0, element 1) is reference channel 4 (element 1 · 4 heads + head 0)
        assert_eq!(head_permutation(8), vec![0, 4, 1, 5, 2, 6, 3, 7]);
    }
}
