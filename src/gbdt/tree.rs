//! Regression trees on binned features, grown depth-first to a maximum depth by the squared-error
//! split criterion (the `friedman_mse` of scikit-learn orders splits the same way), for the
//! gradient boosting of [`super::boost`].
//!
//! Features are binned once per training set ([`BinnedData`]): up to `max_bins` bins per
//! feature at quantiles of its values (255 by default, as histogram GBDTs do); when a feature has
//! at most that many distinct values every gap between them is a candidate, so the splits are
//! exactly scikit-learn's (`max_bins = MAX_BINS` gives exact splits up to 65 536 values). A split's threshold
//! is the midpoint between the largest training value left of it and the smallest right of it
//! (per bin, so exact when bins hold one value), as scikit-learn places it; thresholds are
//! stored as feature values (`x ≤ threshold` goes left), so prediction needs no bins.

use rayon::prelude::*;

/// Sentinel of [`Tree::feature`] marking a leaf.
pub const LEAF: i32 = -1;

/// Most bins per feature (bin indices fit a `u16`); with at least as many bins as distinct
/// values the splits are exact.
pub const MAX_BINS: usize = 65_536;

/// A binary tree in flat arrays; node 0 is the root and children come after their parent.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Tree {
    /// Split feature per node, [`LEAF`] for a leaf.
    pub feature: Vec<i32>,
    /// Split threshold per node (`x ≤ threshold` goes left); 0 for leaves.
    pub threshold: Vec<f32>,
    /// Left child per node; 0 for leaves.
    pub left: Vec<u32>,
    /// Right child per node; 0 for leaves.
    pub right: Vec<u32>,
    /// Output per node (meaningful at leaves).
    pub value: Vec<f32>,
}

impl Tree {
    /// The leaf a sample reaches; `x(f)` is the sample's value of feature `f`.
    pub fn leaf(&self, x: impl Fn(usize) -> f32) -> usize {
        let mut n = 0usize;
        while self.feature[n] != LEAF {
            n = if x(self.feature[n] as usize) <= self.threshold[n] {
                self.left[n] as usize
            } else {
                self.right[n] as usize
            };
        }
        n
    }

    /// The value of the leaf a sample reaches.
    pub fn predict(&self, x: impl Fn(usize) -> f32) -> f32 {
        self.value[self.leaf(x)]
    }

    /// Number of nodes.
    pub fn len(&self) -> usize {
        self.feature.len()
    }

    /// True for a tree without nodes (never for a grown tree).
    pub fn is_empty(&self) -> bool {
        self.feature.is_empty()
    }

    /// Depth of the deepest leaf (a single leaf has depth 0).
    pub fn depth(&self) -> usize {
        fn walk(t: &Tree, n: usize) -> usize {
            if t.feature[n] == LEAF {
                0
            } else {
                1 + walk(t, t.left[n] as usize).max(walk(t, t.right[n] as usize))
            }
        }
        if self.is_empty() {
            0
        } else {
            walk(self, 0)
        }
    }

    /// Structural problems (index out of range, a child not after its parent, non-finite
    /// values, a feature index ≥ `features`), described for error messages.
    pub fn check(&self, features: usize) -> Result<(), String> {
        let n = self.feature.len();
        if n == 0 {
            return Err("has no nodes".into());
        }
        if [
            self.threshold.len(),
            self.left.len(),
            self.right.len(),
            self.value.len(),
        ]
        .iter()
        .any(|&l| l != n)
        {
            return Err("node arrays differ in length".into());
        }
        for i in 0..n {
            if !self.value[i].is_finite() || !self.threshold[i].is_finite() {
                return Err(format!(
                    "node {i} has a non-finite value {} or threshold {}",
                    self.value[i], self.threshold[i]
                ));
            }
            match self.feature[i] {
                LEAF => {}
                f if f < 0 || f as usize >= features => {
                    return Err(format!(
                        "node {i} splits on feature {f}; the model has {features} features"
                    ))
                }
                _ => {
                    let (l, r) = (self.left[i] as usize, self.right[i] as usize);
                    if l <= i || r <= i || l >= n || r >= n {
                        return Err(format!(
                            "node {i} has children {l} and {r}; they must come after it and be < {n}"
                        ));
                    }
                }
            }
        }
        Ok(())
    }
}

/// One feature's bins, edges and per-bin value ranges.
type FeatureBins = (Vec<u16>, Vec<f32>, Vec<(f32, f32)>);

/// Training features reduced to bin indices, one column per feature.
#[derive(Clone, Debug)]
pub struct BinnedData {
    /// Samples.
    pub samples: usize,
    /// `bins[f][i]`: bin of sample `i` in feature `f`.
    pub bins: Vec<Vec<u16>>,
    /// `edges[f][b]`: samples with value ≤ `edges[f][b]` are in bins ≤ b.
    pub edges: Vec<Vec<f32>>,
    /// `range[f][b]`: smallest and largest training value in bin `b` of feature `f`.
    pub range: Vec<Vec<(f32, f32)>>,
}

/// Candidate split values of one feature: midpoints between consecutive distinct values (all of
/// them when there are at most `max_bins`, else between quantiles).
fn edges_of(column: &[f32], max_bins: usize) -> Vec<f32> {
    let mut v: Vec<f32> = column.to_vec();
    v.sort_by(f32::total_cmp);
    v.dedup();
    let points: Vec<f32> = if v.len() <= max_bins {
        v
    } else {
        let mut q: Vec<f32> = (0..max_bins)
            .map(|i| v[(i * (v.len() - 1)) / (max_bins - 1)])
            .collect();
        q.dedup();
        q
    };
    points
        .windows(2)
        .map(|p| {
            let mid = p[0] + (p[1] - p[0]) / 2.0;
            // As scikit-learn: a midpoint that rounds up to the larger value takes the smaller.
            if mid >= p[1] {
                p[0]
            } else {
                mid
            }
        })
        .collect()
}

impl BinnedData {
    /// Bins `columns` (one per feature, equal lengths) into at most `max_bins` bins each.
    pub fn new(columns: &[Vec<f32>], max_bins: usize) -> Self {
        let max_bins = max_bins.clamp(2, MAX_BINS);
        let samples = columns.first().map_or(0, Vec::len);
        let per_feature: Vec<FeatureBins> = columns
            .par_iter()
            .map(|c| {
                let e = edges_of(c, max_bins);
                let mut range = vec![(f32::INFINITY, f32::NEG_INFINITY); e.len() + 1];
                let b = c
                    .iter()
                    .map(|&x| {
                        let b = e.partition_point(|&t| t < x);
                        range[b] = (range[b].0.min(x), range[b].1.max(x));
                        b as u16
                    })
                    .collect();
                (b, e, range)
            })
            .collect();
        let mut out = Self {
            samples,
            bins: Vec::with_capacity(columns.len()),
            edges: Vec::with_capacity(columns.len()),
            range: Vec::with_capacity(columns.len()),
        };
        for (b, e, r) in per_feature {
            out.bins.push(b);
            out.edges.push(e);
            out.range.push(r);
        }
        out
    }
}

/// The best split of one node: `(gain, feature, last bin of the left side, threshold)`.
type Split = (f64, usize, usize, f32);

/// The split value between two adjacent occupied bins: the midpoint of the largest value on
/// the left and the smallest on the right (scikit-learn places it there), or the smaller value
/// when the midpoint rounds up to the larger.
fn midpoint(left_max: f32, right_min: f32) -> f32 {
    let mid = left_max + (right_min - left_max) / 2.0;
    if mid >= right_min {
        left_max
    } else {
        mid
    }
}

fn best_split(data: &BinnedData, grad: &[f64], idx: &[u32]) -> Option<Split> {
    let total: f64 = idx.iter().map(|&i| grad[i as usize]).sum();
    let n = idx.len() as f64;
    let parent = total * total / n;
    data.bins
        .par_iter()
        .enumerate()
        .filter_map(|(f, col)| {
            let nb = data.edges[f].len() + 1;
            if nb < 2 {
                return None;
            }
            let mut sum = vec![0.0f64; nb];
            let mut cnt = vec![0u32; nb];
            for &i in idx {
                let b = col[i as usize] as usize;
                sum[b] += grad[i as usize];
                cnt[b] += 1;
            }
            let (mut sl, mut nl) = (0.0f64, 0u32);
            let mut best: Option<(f64, usize)> = None;
            // Candidates: after every occupied bin that leaves samples on the right (the
            // distinct partitions, each once, as scikit-learn enumerates them).
            for b in 0..nb - 1 {
                sl += sum[b];
                nl += cnt[b];
                let nr = idx.len() as u32 - nl;
                if cnt[b] == 0 || nl == 0 || nr == 0 {
                    continue;
                }
                let sr = total - sl;
                let gain = sl * sl / nl as f64 + sr * sr / nr as f64 - parent;
                if best.is_none_or(|(g, _)| gain > g) {
                    best = Some((gain, b));
                }
            }
            best.map(|(g, b)| {
                let r = (b + 1..nb)
                    .find(|&r| cnt[r] > 0)
                    .expect("samples on the right");
                (g, f, b, midpoint(data.range[f][b].1, data.range[f][r].0))
            })
        })
        .reduce_with(|a, b| {
            // Highest gain; ties go to the lower feature index (deterministic).
            if b.0 > a.0 || (b.0 == a.0 && b.1 < a.1) {
                b
            } else {
                a
            }
        })
}

/// Grows a tree of depth ≤ `max_depth` fitting `grad` (one value per sample) by least squares;
/// returns it with node values set to the mean of `grad` in each node, and the leaf each sample
/// falls in.
pub fn fit_tree(data: &BinnedData, grad: &[f64], max_depth: usize) -> (Tree, Vec<u32>) {
    let mut tree = Tree {
        feature: vec![],
        threshold: vec![],
        left: vec![],
        right: vec![],
        value: vec![],
    };
    let mut leaf_of = vec![0u32; data.samples];
    let all: Vec<u32> = (0..data.samples as u32).collect();
    grow(data, grad, all, 0, max_depth, &mut tree, &mut leaf_of);
    (tree, leaf_of)
}

fn grow(
    data: &BinnedData,
    grad: &[f64],
    idx: Vec<u32>,
    depth: usize,
    max_depth: usize,
    tree: &mut Tree,
    leaf_of: &mut [u32],
) -> u32 {
    let id = tree.feature.len() as u32;
    let n = idx.len() as f64;
    let sum: f64 = idx.iter().map(|&i| grad[i as usize]).sum();
    let sq: f64 = idx.iter().map(|&i| grad[i as usize].powi(2)).sum();
    tree.feature.push(LEAF);
    tree.threshold.push(0.0);
    tree.left.push(0);
    tree.right.push(0);
    tree.value.push((sum / n.max(1.0)) as f32);
    // A node splits unless it is at the depth limit, has one sample or is pure (variance ≈ 0).
    let pure = sq / n - (sum / n).powi(2) <= 1e-14 * (sq / n).max(1e-300);
    let split = if depth < max_depth && idx.len() >= 2 && !pure {
        best_split(data, grad, &idx).filter(|s| s.0 > 0.0)
    } else {
        None
    };
    let Some((_, f, b, threshold)) = split else {
        for &i in &idx {
            leaf_of[i as usize] = id;
        }
        return id;
    };
    let col = &data.bins[f];
    let (l, r): (Vec<u32>, Vec<u32>) = idx
        .into_iter()
        .partition(|&i| col[i as usize] as usize <= b);
    tree.feature[id as usize] = f as i32;
    tree.threshold[id as usize] = threshold;
    let left = grow(data, grad, l, depth + 1, max_depth, tree, leaf_of);
    let right = grow(data, grad, r, depth + 1, max_depth, tree, leaf_of);
    tree.left[id as usize] = left;
    tree.right[id as usize] = right;
    id
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_step_is_found_exactly() {
        let x: Vec<f32> = (0..100).map(|i| i as f32).collect();
        let noise: Vec<f32> = (0..100).map(|i| ((i * 37) % 11) as f32).collect();
        let g: Vec<f64> = x
            .iter()
            .map(|&v| if v <= 41.0 { -1.0 } else { 2.0 })
            .collect();
        let data = BinnedData::new(&[noise, x], 255);
        let (t, leaves) = fit_tree(&data, &g, 3);
        assert_eq!(t.feature[0], 1);
        assert_eq!(t.threshold[0], 41.5);
        assert_eq!(data.range[1][41], (41.0, 41.0));
        assert_eq!(t.depth(), 1, "pure children are leaves");
        assert!(t.check(2).is_ok());
        for i in 0..100 {
            let v = t.value[leaves[i] as usize] as f64;
            assert_eq!(v, g[i]);
            assert_eq!(
                t.predict(|f| if f == 1 { i as f32 } else { 0.0 }) as f64,
                g[i]
            );
        }
    }

    #[test]
    fn many_distinct_values_are_binned_at_quantiles() {
        let x: Vec<f32> = (0..10_000).map(|i| (i as f32 * 0.37).sin()).collect();
        let data = BinnedData::new(std::slice::from_ref(&x), 255);
        assert_eq!(data.edges[0].len(), 254);
        for (i, &v) in x.iter().enumerate().step_by(97) {
            let b = data.bins[0][i] as usize;
            if b > 0 {
                assert!(v > data.edges[0][b - 1]);
            }
            if b < data.edges[0].len() {
                assert!(v <= data.edges[0][b]);
            }
        }
    }

    #[test]
    fn malformed_trees_are_described() {
        let mut t = Tree {
            feature: vec![0, LEAF, LEAF],
            threshold: vec![0.5, 0.0, 0.0],
            left: vec![1, 0, 0],
            right: vec![2, 0, 0],
            value: vec![0.0, -1.0, 1.0],
        };
        assert!(t.check(1).is_ok());
        assert!(t.check(0).unwrap_err().contains("feature 0"));
        t.right[0] = 0;
        assert!(t.check(1).unwrap_err().contains("after it"));
        t.right[0] = 2;
        t.value[2] = f32::INFINITY;
        assert!(t.check(1).unwrap_err().contains("non-finite"));
    }
}
