//! Value lifetimes in a graph, shared by both backends' buffer planning: after which node each
//! value is read for the last time, so its buffer can be handed to a later node.

use super::graph::{Graph, NodeId};

/// When each node's output is dead.
#[derive(Clone, Debug)]
pub struct Liveness {
    /// `released[id]`: the values whose last reader is node `id` (a value nobody reads is
    /// released right after the node that makes it), in ascending order.
    released: Vec<Vec<NodeId>>,
}

impl Liveness {
    /// Lifetimes in `graph`. Graph outputs live to the end; so do graph inputs when
    /// `keep_inputs` (a backend whose input buffers are uploaded once per run must not let
    /// other nodes write over them).
    pub fn new(graph: &Graph, keep_inputs: bool) -> Self {
        Self::with_reads(graph, keep_inputs, |id| graph.nodes[id].inputs.clone())
    }

    /// Lifetimes when node `id` reads `reads(id)` rather than only its inputs (a backend that
    /// fuses a node into its reader makes the reader read the fused node's inputs too).
    pub fn with_reads(
        graph: &Graph,
        keep_inputs: bool,
        reads: impl Fn(NodeId) -> Vec<NodeId>,
    ) -> Self {
        let n = graph.nodes.len();
        let mut last_use: Vec<Option<usize>> = (0..n).map(Some).collect();
        for id in 0..n {
            for i in reads(id) {
                last_use[i] = last_use[i].max(Some(id));
            }
        }
        let pinned = graph
            .outputs
            .iter()
            .chain(graph.inputs.iter().filter(|_| keep_inputs));
        for &o in pinned {
            last_use[o] = None;
        }
        let mut released = vec![Vec::new(); n];
        for (value, last) in last_use.iter().enumerate() {
            if let Some(at) = *last {
                released[at].push(value);
            }
        }
        Self { released }
    }

    /// The values whose buffers are free once node `id` has run.
    pub fn released_after(&self, id: NodeId) -> &[NodeId] {
        &self.released[id]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::graph::{Activation, Op};

    #[test]
    fn values_are_released_after_their_last_reader() {
        let relu = || Op::Activation(Activation::Relu);
        let mut g = Graph::new();
        let x = g.input("x", 1);
        let a = g.push("a", relu(), vec![x]);
        let b = g.push("b", relu(), vec![a]);
        let unused = g.push("unused", relu(), vec![a]);
        let c = g.push("c", Op::Add, vec![a, b]);
        g.output(c);
        let l = Liveness::new(&g, false);
        assert_eq!(l.released_after(a), &[x]);
        assert_eq!(l.released_after(unused), &[unused]);
        assert_eq!(l.released_after(c), &[a, b]);
        // A reader of `c` that also reads `x` (as a fused node would) keeps `x` alive.
        let fused = Liveness::with_reads(&g, false, |id| {
            let mut r = g.nodes[id].inputs.clone();
            if id == c {
                r.push(x);
            }
            r
        });
        assert!(fused.released_after(a).is_empty());
        assert_eq!(fused.released_after(c), &[x, a, b]);
        let kept = Liveness::new(&g, true);
        assert!(kept.released_after(a).is_empty());
        assert!((0..g.nodes.len()).all(|i| !kept.released_after(i).contains(&c)));
    }
}
