//! Gradient boosting with the exponential loss (seed 000 §VI.C: 32 weak classifiers of depth 5,
//! learning rate 0.1), the algorithm of scikit-learn's
//! `GradientBoostingClassifier(loss='exponential')`.
//!
//! With labels `y ∈ {0, 1}`, `ỹ = 2y − 1` and the raw score `F`, the loss is `e^{−ỹF}`:
//! * `F₀ = ½ ln(p / (1 − p))`, `p` the foreground fraction;
//! * stage m fits a regression tree (squared error) to the negative gradient `ỹ e^{−ỹF}`, then
//!   sets each leaf to `Σ ỹ e^{−ỹF} / Σ e^{−ỹF}` over its samples (one Newton step) and adds
//!   `learning_rate ×` the leaf values to `F`;
//! * the foreground probability is `σ(2F)` (the exponential loss's link), the class `F > 0`.

use super::tree::{fit_tree, BinnedData, Tree};
use crate::error::{Error, Result};

/// Hyper-parameters.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct BoostConfig {
    /// Weak classifiers (boosting stages).
    pub estimators: usize,
    /// Maximum tree depth.
    pub max_depth: usize,
    /// Shrinkage of every stage.
    pub learning_rate: f32,
    /// Bins per feature (≤ 65 536; 255 by default as histogram GBDTs use; at least the number
    /// of distinct values gives scikit-learn's exact splits).
    pub max_bins: usize,
}

impl Default for BoostConfig {
    /// The seed's settings: 32 stages, depth 5, learning rate 0.1 (255 bins).
    fn default() -> Self {
        Self {
            estimators: 32,
            max_depth: 5,
            learning_rate: 0.1,
            max_bins: 255,
        }
    }
}

/// A trained ensemble: `F(x) = init + learning_rate · Σ_m tree_m(x)`.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Ensemble {
    /// `F₀`.
    pub init: f64,
    /// Shrinkage applied to every tree's output.
    pub learning_rate: f32,
    /// The stages.
    pub trees: Vec<Tree>,
}

impl Ensemble {
    /// Foreground probability `σ(2F)` of every sample of `columns` (one column per feature),
    /// evaluated in blocks of samples ([`super::predict`]).
    pub fn probabilities(&self, columns: &[Vec<f32>]) -> Vec<f32> {
        super::predict::probabilities(self, columns)
    }
}

/// `σ(2F)`, the exponential loss's probability of the foreground.
pub fn probability(raw: f64) -> f32 {
    (1.0 / (1.0 + (-2.0 * raw).exp())) as f32
}

/// Fits the ensemble to `columns` (one per feature, equal lengths) and binary `labels`.
pub fn fit(columns: &[Vec<f32>], labels: &[bool], cfg: &BoostConfig) -> Result<Ensemble> {
    let n = labels.len();
    if columns.is_empty() || columns.iter().any(|c| c.len() != n) || n == 0 {
        return Err(Error::Shape(format!(
            "GBDT: {} feature column(s) of lengths {:?} for {n} labels",
            columns.len(),
            columns.iter().map(Vec::len).collect::<Vec<_>>()
        )));
    }
    if let Some(f) = columns
        .iter()
        .position(|c| c.iter().any(|v| !v.is_finite()))
    {
        return Err(Error::Invalid(format!(
            "GBDT: feature {f} has a non-finite value"
        )));
    }
    if cfg.estimators == 0
        || cfg.max_depth == 0
        || !(2..=super::tree::MAX_BINS).contains(&cfg.max_bins)
        || !(cfg.learning_rate.is_finite() && cfg.learning_rate > 0.0)
    {
        return Err(Error::Invalid(format!(
            "GBDT: need ≥ 1 estimator ({}), depth ≥ 1 ({}), a positive learning rate ({}) and \
             2…65536 bins ({})",
            cfg.estimators, cfg.max_depth, cfg.learning_rate, cfg.max_bins
        )));
    }
    let pos = labels.iter().filter(|&&y| y).count();
    if pos == 0 || pos == n {
        return Err(Error::Invalid(format!(
            "GBDT: the training labels hold one class only ({pos} foreground of {n} samples)"
        )));
    }
    let p = pos as f64 / n as f64;
    let init = 0.5 * (p / (1.0 - p)).ln();
    let sign: Vec<f64> = labels.iter().map(|&y| if y { 1.0 } else { -1.0 }).collect();
    let data = BinnedData::new(columns, cfg.max_bins);
    let mut raw = vec![init; n];
    let mut trees = Vec::with_capacity(cfg.estimators);
    let lr = cfg.learning_rate as f64;
    for _ in 0..cfg.estimators {
        let weight: Vec<f64> = raw.iter().zip(&sign).map(|(f, s)| (-s * f).exp()).collect();
        let grad: Vec<f64> = weight.iter().zip(&sign).map(|(w, s)| s * w).collect();
        let (mut tree, leaf_of) = fit_tree(&data, &grad, cfg.max_depth);
        let mut num = vec![0.0f64; tree.len()];
        let mut den = vec![0.0f64; tree.len()];
        for i in 0..n {
            num[leaf_of[i] as usize] += grad[i];
            den[leaf_of[i] as usize] += weight[i];
        }
        for (k, v) in tree.value.iter_mut().enumerate() {
            if tree.feature[k] == super::tree::LEAF {
                *v = if den[k].abs() < 1e-150 {
                    0.0
                } else {
                    (num[k] / den[k]) as f32
                };
            }
        }
        for i in 0..n {
            raw[i] += lr * tree.value[leaf_of[i] as usize] as f64;
        }
        trees.push(tree);
    }
    Ok(Ensemble {
        init,
        learning_rate: cfg.learning_rate,
        trees,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn separable_classes_are_learned_and_the_prior_starts_it() {
        // Two features; the class is x0 + x1 > 1 with x0, x1 on a grid.
        let (mut a, mut b, mut y) = (vec![], vec![], vec![]);
        for i in 0..40 {
            for j in 0..40 {
                let (u, v) = (i as f32 / 39.0, j as f32 / 39.0);
                a.push(u);
                b.push(v);
                y.push(u + v > 1.2);
            }
        }
        let cols = vec![a, b];
        let m = fit(&cols, &y, &BoostConfig::default()).unwrap();
        let p = y.iter().filter(|&&v| v).count() as f64 / y.len() as f64;
        assert!((m.init - 0.5 * (p / (1.0 - p)).ln()).abs() < 1e-12);
        assert_eq!(m.trees.len(), 32);
        assert!(m.trees.iter().all(|t| t.depth() <= 5));
        let probs = m.probabilities(&cols);
        let acc = probs
            .iter()
            .zip(&y)
            .filter(|(p, &y)| (**p > 0.5) == y)
            .count() as f64
            / y.len() as f64;
        assert!(acc > 0.97, "accuracy {acc}");
    }

    #[test]
    fn one_class_and_bad_settings_are_refused() {
        let cols = vec![vec![0.0, 1.0, 2.0]];
        let e = fit(&cols, &[true, true, true], &BoostConfig::default()).unwrap_err();
        assert!(e.to_string().contains("one class"), "{e}");
        let e = fit(&cols, &[true, false], &BoostConfig::default()).unwrap_err();
        assert!(e.to_string().contains("lengths"), "{e}");
        let cfg = BoostConfig {
            learning_rate: 0.0,
            ..BoostConfig::default()
        };
        assert!(fit(&cols, &[true, false, true], &cfg).is_err());
        let nan = vec![vec![0.0, f32::NAN, 1.0]];
        assert!(fit(&nan, &[true, false, true], &BoostConfig::default()).is_err());
    }
}
