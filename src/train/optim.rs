//! Optimisers (Adam, SGD with momentum), the multistep learning-rate schedule and the max-norm
//! weight constraint. Parameters are updated in place in the [`Graph`].

use super::params::{param_name, slots_mut, Gradients};
use crate::error::{Error, Result};
use crate::nn::graph::{Graph, NodeId, Op};
use rayon::prelude::*;
use std::collections::BTreeMap;

/// Parameters per rayon task of an update.
const CHUNK: usize = 16 * 1024;

/// Which optimiser, with its hyper-parameters.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub enum OptimizerKind {
    /// Adam (Kingma & Ba) with moment decay rates `beta1`, `beta2` (seed 000: 0.5, 0.99).
    Adam { beta1: f32, beta2: f32, eps: f32 },
    /// Stochastic gradient descent with (heavy-ball) momentum.
    Sgd { momentum: f32 },
}

/// An optimiser with its per-parameter state, keyed by `state_dict` name.
#[derive(Clone, Debug)]
pub struct Optimizer {
    /// Algorithm and hyper-parameters.
    pub kind: OptimizerKind,
    /// Updates taken so far (Adam's bias-correction step `t`).
    pub step: u64,
    /// First-moment (Adam) or velocity (SGD) buffers.
    pub m: BTreeMap<String, Vec<f32>>,
    /// Second-moment buffers (Adam only).
    pub v: BTreeMap<String, Vec<f32>>,
}

impl Optimizer {
    /// Adam with the given decay rates and `ε = 1e-8`.
    pub fn adam(beta1: f32, beta2: f32) -> Self {
        Self::new(OptimizerKind::Adam {
            beta1,
            beta2,
            eps: 1e-8,
        })
    }

    /// SGD with momentum.
    pub fn sgd(momentum: f32) -> Self {
        Self::new(OptimizerKind::Sgd { momentum })
    }

    /// A fresh optimiser of `kind`.
    pub fn new(kind: OptimizerKind) -> Self {
        Self {
            kind,
            step: 0,
            m: BTreeMap::new(),
            v: BTreeMap::new(),
        }
    }

    /// Applies one update with learning rate `lr` to every parameter that has a gradient.
    pub fn update(&mut self, graph: &mut Graph, grads: &Gradients, lr: f32) -> Result<()> {
        if grads.per_node.len() != graph.nodes.len() {
            return Err(Error::Invalid(format!(
                "gradients for {} nodes, graph has {}",
                grads.per_node.len(),
                graph.nodes.len()
            )));
        }
        self.step += 1;
        let t = self.step as i32;
        for id in 0..graph.nodes.len() {
            let node_grads = &grads.per_node[id];
            if node_grads.is_empty() {
                continue;
            }
            let names: Vec<String> = (0..node_grads.len())
                .map(|s| param_name(graph, id, s))
                .collect();
            for ((values, g), name) in slots_mut(&mut graph.nodes[id].op)
                .into_iter()
                .zip(node_grads)
                .zip(names)
            {
                let m = self
                    .m
                    .entry(name.clone())
                    .or_insert_with(|| vec![0.0; g.len()]);
                if m.len() != g.len() {
                    return Err(Error::Shape(format!(
                        "optimiser state '{name}' has {} values, parameter {}",
                        m.len(),
                        g.len()
                    )));
                }
                // Element-wise updates, chunks in parallel.
                let chunks = values
                    .par_chunks_mut(CHUNK)
                    .zip(m.par_chunks_mut(CHUNK))
                    .zip(g.par_chunks(CHUNK));
                match self.kind {
                    OptimizerKind::Adam { beta1, beta2, eps } => {
                        let v = self.v.entry(name).or_insert_with(|| vec![0.0; g.len()]);
                        let c1 = 1.0 - beta1.powi(t);
                        let c2 = 1.0 - beta2.powi(t);
                        chunks
                            .zip(v.par_chunks_mut(CHUNK))
                            .for_each(|(((values, m), g), v)| {
                                for i in 0..g.len() {
                                    m[i] = beta1 * m[i] + (1.0 - beta1) * g[i];
                                    v[i] = beta2 * v[i] + (1.0 - beta2) * g[i] * g[i];
                                    let mh = m[i] / c1;
                                    let vh = v[i] / c2;
                                    values[i] -= lr * mh / (vh.sqrt() + eps);
                                }
                            });
                    }
                    OptimizerKind::Sgd { momentum } => {
                        chunks.for_each(|((values, m), g)| {
                            for i in 0..g.len() {
                                m[i] = momentum * m[i] + g[i];
                                values[i] -= lr * m[i];
                            }
                        });
                    }
                }
            }
        }
        Ok(())
    }
}

/// Multistep learning-rate decay: `base · γ^k` where `k` counts the milestones `≤ epoch`
/// (seed 001 §4.2: ×0.1 at epochs 40 and 50).
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct MultiStepLr {
    /// Initial learning rate.
    pub base: f32,
    /// Epochs (0-based) at which the rate is multiplied by `gamma`.
    pub milestones: Vec<usize>,
    /// Decay factor.
    pub gamma: f32,
}

impl MultiStepLr {
    /// Learning rate during `epoch` (0-based).
    pub fn lr(&self, epoch: usize) -> f32 {
        let k = self.milestones.iter().filter(|&&m| m <= epoch).count();
        self.base * self.gamma.powi(k as i32)
    }
}

/// Max-norm constraint `‖w‖₂ ≤ c` (seed 000 eq. (3)) on a conv's weights, applied to each output
/// filter's weight vector (as in the dropout paper the seed cites): filters with a larger norm
/// are rescaled onto the ball.
pub fn apply_max_norm(graph: &mut Graph, id: NodeId, c: f32) -> Result<()> {
    let node = graph
        .nodes
        .get_mut(id)
        .ok_or_else(|| Error::Invalid(format!("max-norm: no node {id}")))?;
    let w = match &mut node.op {
        Op::Conv2d(conv) => &mut conv.weight,
        other => {
            return Err(Error::Invalid(format!(
                "max-norm applies to a conv, node '{}' is {}",
                node.name,
                other.kind()
            )))
        }
    };
    let oc = w.shape()[0];
    let per = w.len() / oc;
    w.data_mut().par_chunks_mut(per).for_each(|f| {
        let norm = f.iter().map(|v| v * v).sum::<f32>().sqrt();
        if norm > c {
            let k = c / norm;
            f.iter_mut().for_each(|v| *v *= k);
        }
    });
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::graph::{Activation, Conv2d};
    use crate::tensor::Tensor;

    fn one_conv(weight: Vec<f32>) -> Graph {
        let mut g = Graph::new();
        let x = g.input("x", 1);
        let n = weight.len();
        let c = g.push(
            "c",
            Op::Conv2d(Conv2d {
                weight: Tensor::new([1, 1, 1, n], weight).unwrap(),
                bias: None,
                stride: 1,
                padding: 0,
                groups: 1,
                activation: Activation::None,
                dilation: 1,
            }),
            vec![x],
        );
        g.output(c);
        g
    }

    fn weights(g: &Graph) -> Vec<f32> {
        match &g.nodes[1].op {
            Op::Conv2d(c) => c.weight.data().to_vec(),
            _ => unreachable!(),
        }
    }

    #[test]
    fn adam_first_step_moves_by_lr_against_the_gradient_sign() {
        let mut g = one_conv(vec![1.0, -1.0]);
        let grads = Gradients {
            per_node: vec![vec![], vec![vec![0.3, -5.0]]],
        };
        let mut opt = Optimizer::adam(0.5, 0.99);
        opt.update(&mut g, &grads, 0.1).unwrap();
        let w = weights(&g);
        assert!(
            (w[0] - 0.9).abs() < 1e-5 && (w[1] + 0.9).abs() < 1e-5,
            "{w:?}"
        );
        assert_eq!(opt.step, 1);
        assert!(opt.m.contains_key("c.weight"));
    }

    #[test]
    fn adam_minimises_a_quadratic() {
        let mut g = one_conv(vec![3.0, -2.0]);
        let mut opt = Optimizer::adam(0.9, 0.999);
        for _ in 0..500 {
            let w = weights(&g);
            let grads = Gradients {
                per_node: vec![vec![], vec![w.iter().map(|v| 2.0 * v).collect()]],
            };
            opt.update(&mut g, &grads, 0.05).unwrap();
        }
        assert!(
            weights(&g).iter().all(|v| v.abs() < 0.05),
            "{:?}",
            weights(&g)
        );
    }

    #[test]
    fn sgd_momentum_and_multistep_schedule() {
        let mut g = one_conv(vec![1.0]);
        let grads = Gradients {
            per_node: vec![vec![], vec![vec![1.0]]],
        };
        let mut opt = Optimizer::sgd(0.5);
        opt.update(&mut g, &grads, 0.1).unwrap();
        opt.update(&mut g, &grads, 0.1).unwrap();
        assert!((weights(&g)[0] - (1.0 - 0.1 - 0.15)).abs() < 1e-6);
        let s = MultiStepLr {
            base: 5e-4,
            milestones: vec![40, 50],
            gamma: 0.1,
        };
        assert_eq!(s.lr(39), 5e-4);
        assert!((s.lr(40) - 5e-5).abs() < 1e-9 && (s.lr(55) - 5e-6).abs() < 1e-10);
    }

    #[test]
    fn max_norm_rescales_only_large_filters() {
        let mut g = one_conv(vec![3.0, 4.0]);
        apply_max_norm(&mut g, 1, 4.0).unwrap();
        let w = weights(&g);
        assert!((w[0] - 2.4).abs() < 1e-6 && (w[1] - 3.2).abs() < 1e-6);
        apply_max_norm(&mut g, 1, 10.0).unwrap();
        assert_eq!(weights(&g), w);
        assert!(apply_max_norm(&mut g, 0, 4.0).is_err());
    }
}
