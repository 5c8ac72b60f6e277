//! The learnable parameters of a [`Graph`] and their gradients, addressed by node and slot and
//! named as PyTorch `state_dict` keys (`<node name>.weight`, `<node name>.bias`).

use crate::nn::graph::{Graph, NodeId, Op};

/// Mutable views of a node's learnable slots, in [`crate::nn::op::Op::learnable_slots`] order.
pub fn slots_mut(op: &mut Op) -> Vec<&mut [f32]> {
    op.learnable_slots_mut()
        .into_iter()
        .map(|s| s.data)
        .collect()
}

/// Read-only views of a node's learnable slots, in [`crate::nn::op::Op::learnable_slots`] order.
pub fn slots(op: &Op) -> Vec<&[f32]> {
    op.learnable_slots().into_iter().map(|s| s.data).collect()
}

/// True when the op has learnable parameters.
pub fn has_params(op: &Op) -> bool {
    !op.learnable_slots().is_empty()
}

/// Gradients of the learnable parameters: per node, one vector per slot (empty for nodes that
/// have no parameters or are frozen).
#[derive(Clone, Debug, Default)]
pub struct Gradients {
    /// `per_node[id][slot]`.
    pub per_node: Vec<Vec<Vec<f32>>>,
}

impl Gradients {
    /// Zero gradients for every trainable (non-frozen) parameter of `graph`.
    pub fn zeros(graph: &Graph, frozen: &[bool]) -> Self {
        let per_node = graph
            .nodes
            .iter()
            .enumerate()
            .map(|(id, n)| {
                if frozen.get(id).copied().unwrap_or(false) {
                    vec![]
                } else {
                    slots(&n.op).iter().map(|s| vec![0.0; s.len()]).collect()
                }
            })
            .collect();
        Self { per_node }
    }

    /// Gradient of slot `slot` of node `id`, if tracked.
    pub fn get(&self, id: NodeId, slot: usize) -> Option<&[f32]> {
        self.per_node.get(id)?.get(slot).map(Vec::as_slice)
    }

    /// Adds `other` (same layout) into `self`.
    pub fn add(&mut self, other: &Gradients) {
        for (a, b) in self.per_node.iter_mut().zip(&other.per_node) {
            for (x, y) in a.iter_mut().zip(b) {
                for (u, v) in x.iter_mut().zip(y) {
                    *u += v;
                }
            }
        }
    }

    /// Multiplies every gradient by `k`.
    pub fn scale(&mut self, k: f32) {
        for v in self.per_node.iter_mut().flatten().flatten() {
            *v *= k;
        }
    }

    /// Global L2 norm of all gradients.
    pub fn norm(&self) -> f32 {
        self.per_node
            .iter()
            .flatten()
            .flatten()
            .map(|&v| (v as f64) * (v as f64))
            .sum::<f64>()
            .sqrt() as f32
    }
}

/// The `state_dict` key of slot `slot` of node `id`.
pub fn param_name(graph: &Graph, id: NodeId, slot: usize) -> String {
    let node = &graph.nodes[id];
    format!("{}.{}", node.name, node.op.learnable_slots()[slot].suffix)
}

/// Node ids whose name equals `prefix` or starts with `prefix.` — the way a module subtree
/// (`features`, `seg.head`) is selected for freezing.
pub fn nodes_under(graph: &Graph, prefix: &str) -> Vec<NodeId> {
    graph
        .nodes
        .iter()
        .enumerate()
        .filter(|(_, n)| n.name == prefix || n.name.starts_with(&format!("{prefix}.")))
        .map(|(i, _)| i)
        .collect()
}
