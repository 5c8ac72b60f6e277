//! The ensemble evaluated over many samples at once (every pixel of a feature image), with the
//! result of evaluating each sample alone (`F(x) = init + learning_rate · Σ_m tree_m(x)`, the
//! trees summed in order), bit for bit.
//!
//! Samples go in blocks of [`BLOCK`], blocks in parallel (rayon). Each tree is walked level by
//! level for the whole block, every sample one step per level: leaves point to themselves, so
//! all samples take the tree's depth in steps and the next node is picked by an index, not a
//! branch (a sample's path is data, which a branch predictor cannot guess); the block's
//! independent walks keep the core busy while each waits for its feature value.

use super::boost::{probability, Ensemble};
use super::tree::{Tree, LEAF};
use rayon::prelude::*;

/// Samples walked through a tree together.
const BLOCK: usize = 64;

/// One node of a [`Walk`]: `x[feature] ≤ threshold` goes to `next[0]`, else to `next[1]`.
#[derive(Clone, Copy)]
struct Node {
    feature: u32,
    threshold: f32,
    next: [u32; 2],
}

/// A [`Tree`] laid out for walking: a leaf splits on feature 0 into itself.
struct Walk {
    nodes: Vec<Node>,
    value: Vec<f32>,
    depth: usize,
}

impl Walk {
    fn new(t: &Tree) -> Self {
        let nodes = (0..t.len())
            .map(|n| {
                if t.feature[n] == LEAF {
                    Node {
                        feature: 0,
                        threshold: 0.0,
                        next: [n as u32; 2],
                    }
                } else {
                    Node {
                        feature: t.feature[n] as u32,
                        threshold: t.threshold[n],
                        next: [t.left[n], t.right[n]],
                    }
                }
            })
            .collect();
        Self {
            nodes,
            value: t.value.clone(),
            depth: t.depth(),
        }
    }
}

/// Foreground probability `σ(2F)` of every sample of `columns` (one column per feature, equal
/// lengths).
pub fn probabilities(e: &Ensemble, columns: &[Vec<f32>]) -> Vec<f32> {
    let n = columns.first().map_or(0, Vec::len);
    let features = columns.len();
    let trees: Vec<Walk> = e.trees.iter().map(Walk::new).collect();
    let lr = e.learning_rate as f64;
    let mut out = vec![0.0f32; n];
    out.par_chunks_mut(BLOCK).enumerate().for_each(|(b, out)| {
        let start = b * BLOCK;
        // The block's samples one after another (`rows[i · features + f]`).
        let mut rows = vec![0.0f32; out.len() * features];
        for (f, c) in columns.iter().enumerate() {
            for (i, &x) in c[start..start + out.len()].iter().enumerate() {
                rows[i * features + f] = x;
            }
        }
        let mut sum = [0.0f64; BLOCK];
        let mut node = [0u32; BLOCK];
        let node = &mut node[..out.len()];
        for t in &trees {
            node.fill(0);
            for _ in 0..t.depth {
                for (k, x) in node.iter_mut().zip(rows.chunks_exact(features)) {
                    let n = t.nodes[*k as usize];
                    // `x ≤ threshold` goes left, anything else (NaN too) right, as
                    // `Tree::leaf`.
                    let left = x[n.feature as usize] <= n.threshold;
                    *k = n.next[usize::from(!left)];
                }
            }
            for (s, &k) in sum.iter_mut().zip(node.iter()) {
                *s += t.value[k as usize] as f64;
            }
        }
        for (o, s) in out.iter_mut().zip(sum) {
            *o = probability(e.init + lr * s);
        }
    });
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::gbdt::boost::{fit, BoostConfig};
    use crate::tensor::Tensor;

    /// The definition: each sample alone down each tree (`Tree::predict`), summed in order.
    fn one_by_one(e: &Ensemble, columns: &[Vec<f32>]) -> Vec<f32> {
        (0..columns[0].len())
            .map(|i| {
                let trees: f64 = e
                    .trees
                    .iter()
                    .map(|t| t.predict(|f| columns[f][i]) as f64)
                    .sum();
                probability(e.init + e.learning_rate as f64 * trees)
            })
            .collect()
    }

    #[test]
    fn blocks_give_the_one_by_one_probabilities_bit_for_bit() {
        // 1000 samples (not a multiple of the block), three features, a noisy rule: the trees
        // get uneven shapes (pure nodes stop early).
        let n = 1000;
        let cols: Vec<Vec<f32>> = (0..3)
            .map(|f| Tensor::random([1, 1, 1, n], 7 + f, 0.0, 1.0).into_data())
            .collect();
        let labels: Vec<bool> = (0..n)
            .map(|i| cols[0][i] + 0.5 * cols[1][i] > 0.8 || cols[2][i] > 0.97)
            .collect();
        let cfg = BoostConfig {
            estimators: 12,
            max_depth: 6,
            ..BoostConfig::default()
        };
        let mut e = fit(&cols, &labels, &cfg).unwrap();
        let depths: Vec<usize> = e.trees.iter().map(Tree::depth).collect();
        assert!(depths.contains(&6), "{depths:?}");
        // A lone leaf as a stage too.
        e.trees.push(Tree {
            feature: vec![LEAF],
            threshold: vec![0.0],
            left: vec![0],
            right: vec![0],
            value: vec![0.25],
        });
        // Samples on the thresholds themselves, and a NaN (goes right in both).
        let mut probe = cols.clone();
        let t = &e.trees[0];
        probe[t.feature[0] as usize][0] = t.threshold[0];
        probe[1][1] = f32::NAN;
        for c in [&cols, &probe] {
            let (got, want) = (probabilities(&e, c), one_by_one(&e, c));
            assert_eq!(got.len(), n);
            for (i, (g, w)) in got.iter().zip(&want).enumerate() {
                assert_eq!(g.to_bits(), w.to_bits(), "sample {i}: {g} vs {w}");
            }
        }
    }
}
