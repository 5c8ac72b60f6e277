//! SuperGlue matching of two SuperPoint keypoint sets (seed 001 §3.4.2, Fig. 3.18): the
//! network ([`crate::nn::models::superglue`]) on either backend gives the log assignment; the
//! mutual-threshold matching that follows runs on the host, as the reference's `forward`:
//! each keypoint's best column (row) of the assignment without dustbins, kept when the two
//! choices agree and `exp(score)` exceeds `match_threshold`.
//!
//! Weights come from the user: the public indoor / outdoor checkpoints converted to
//! safetensors by `scripts/convert_checkpoint.py`, keys and shapes as the reference
//! `state_dict`. The GNN depth and the encoder widths are read off the keys
//! ([`SuperGlueConfig::infer`]). Nothing is downloaded.

use crate::align::superpoint::SuperPointFeatures;
use crate::backend::{Backend, Plan};
use crate::error::{Error, Result};
use crate::nn::graph::Graph;
use crate::nn::models::superglue::{self, normalize_keypoints, SuperGlueConfig};
use crate::nn::weights::decode_tensor;
use crate::tensor::Tensor;
use safetensors::SafeTensors;
use std::collections::{BTreeMap, HashMap};
use std::path::Path;

/// Matching settings (defaults: the reference's).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SuperGlueOptions {
    /// Sinkhorn iterations (default 100).
    pub sinkhorn_iterations: usize,
    /// Least matching probability `exp(log assignment)` of a kept match (default 0.2).
    pub match_threshold: f32,
}

impl Default for SuperGlueOptions {
    fn default() -> Self {
        SuperGlueOptions {
            sinkhorn_iterations: 100,
            match_threshold: 0.2,
        }
    }
}

/// The reference's outputs for one pair of keypoint sets.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct SuperGlueMatches {
    /// For each keypoint of set 0, its match in set 1 (`matches0`, −1 there is `None`).
    pub matches0: Vec<Option<usize>>,
    /// For each keypoint of set 1, its match in set 0.
    pub matches1: Vec<Option<usize>>,
    /// `matching_scores0`: the matching probability of each set-0 keypoint (0 unless mutual).
    pub scores0: Vec<f32>,
    /// `matching_scores1`.
    pub scores1: Vec<f32>,
}

/// One keypoint set as SuperGlue reads it: positions (pixels), detector scores, `D`-long
/// descriptors (row-major), and the size of the image they come from.
#[derive(Clone, Copy, Debug)]
pub struct KeypointSet<'a> {
    /// Keypoint positions `(x, y)`, pixels.
    pub keypoints: &'a [(f64, f64)],
    /// Detector score per keypoint.
    pub scores: &'a [f32],
    /// `keypoints.len() × D` descriptors, row-major.
    pub descriptors: &'a [f32],
    /// `(width, height)` of the image, for the position normalisation.
    pub image_size: (usize, usize),
}

impl<'a> KeypointSet<'a> {
    /// The set of SuperPoint features detected on a `width × height` image.
    pub fn of(f: &'a SuperPointFeatures, image_size: (usize, usize)) -> Self {
        KeypointSet {
            keypoints: &f.keypoints,
            scores: &f.scores,
            descriptors: &f.descriptors,
            image_size,
        }
    }

    /// The `[1, 3, 1, M]` keypoint tokens (normalised x, y, score) and `[1, D, 1, M]`
    /// descriptor tokens.
    fn tokens(&self, d: usize) -> Result<(Tensor, Tensor)> {
        let m = self.keypoints.len();
        if self.scores.len() != m || self.descriptors.len() != m * d {
            return Err(Error::Shape(format!(
                "SuperGlue: {m} keypoints with {} scores and {} descriptor values (needs {m}×{d})",
                self.scores.len(),
                self.descriptors.len()
            )));
        }
        let (w, h) = self.image_size;
        let mut k = vec![0.0f32; 3 * m];
        for (i, (&(x, y), &s)) in self.keypoints.iter().zip(self.scores).enumerate() {
            let (nx, ny) = normalize_keypoints(x, y, w, h);
            (k[i], k[m + i], k[2 * m + i]) = (nx, ny, s);
        }
        let mut t = vec![0.0f32; d * m];
        for i in 0..m {
            for c in 0..d {
                t[c * m + i] = self.descriptors[i * d + c];
            }
        }
        Ok((Tensor::new([1, 3, 1, m], k)?, Tensor::new([1, d, 1, m], t)?))
    }
}

/// The SuperGlue network compiled on a backend (recompiled when the keypoint counts change).
pub struct SuperGlue {
    graph: Graph,
    config: SuperGlueConfig,
    backend: Box<dyn Backend>,
    plan: Option<((usize, usize), Box<dyn Plan>)>,
    /// Matching settings.
    pub options: SuperGlueOptions,
}

impl SuperGlue {
    /// SuperGlue with the weights of `graph` (built by [`superglue::build`] for `config`).
    pub fn new(
        graph: Graph,
        config: SuperGlueConfig,
        backend: Box<dyn Backend>,
        options: SuperGlueOptions,
    ) -> Self {
        SuperGlue {
            graph,
            config,
            backend,
            plan: None,
            options,
        }
    }

    /// SuperGlue from reference-named tensors (`key → (shape, values)`): the configuration is
    /// inferred from the keys ([`SuperGlueConfig::infer`]), then every tensor is checked.
    pub fn from_tensors(
        tensors: &HashMap<String, (Vec<usize>, Vec<f32>)>,
        backend: Box<dyn Backend>,
        options: SuperGlueOptions,
    ) -> Result<Self> {
        let shapes: BTreeMap<String, Vec<usize>> = tensors
            .iter()
            .map(|(k, (s, _))| (k.clone(), s.clone()))
            .collect();
        let config = SuperGlueConfig::infer(&shapes, options.sinkhorn_iterations)?;
        let mut graph = superglue::build(&config, 0)?;
        superglue::load_state_dict(&mut graph, tensors)?;
        Ok(SuperGlue::new(graph, config, backend, options))
    }

    /// Loads a SuperGlue safetensors file (the reference's keys); problems name the keys.
    pub fn load(path: &Path, backend: Box<dyn Backend>, options: SuperGlueOptions) -> Result<Self> {
        let tag = |e: Error| match e {
            Error::Weights(mut list) => {
                list.insert(0, format!("SuperGlue weights {}:", path.display()));
                Error::Weights(list)
            }
            other => Error::Invalid(format!("SuperGlue weights {}: {other}", path.display())),
        };
        let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
        let st = SafeTensors::deserialize(&bytes)
            .map_err(|e| Error::format(path, format!("not a safetensors file: {e}")))?;
        let mut tensors = HashMap::new();
        let mut problems = Vec::new();
        for (name, view) in st.tensors() {
            if name.ends_with(".num_batches_tracked") {
                continue;
            }
            match decode_tensor(&view, None) {
                Ok(v) => {
                    tensors.insert(name, (view.shape().to_vec(), v));
                }
                Err(m) => problems.push(format!("tensor '{name}' {m}")),
            }
        }
        if !problems.is_empty() {
            return Err(tag(Error::Weights(problems)));
        }
        Self::from_tensors(&tensors, backend, options).map_err(tag)
    }

    /// The architecture read off the weights.
    pub fn config(&self) -> &SuperGlueConfig {
        &self.config
    }

    /// The log assignment `(M+1)×(N+1)` (row-major, last row and column the dustbins) of two
    /// non-empty keypoint sets.
    pub fn log_assignment(&mut self, a: &KeypointSet, b: &KeypointSet) -> Result<Tensor> {
        let d = self.config.descriptor_dim;
        let (m, n) = (a.keypoints.len(), b.keypoints.len());
        if m == 0 || n == 0 {
            return Err(Error::Shape(format!(
                "SuperGlue: the log assignment needs keypoints in both sets, got {m} and {n}"
            )));
        }
        let (k0, d0) = a.tokens(d)?;
        let (k1, d1) = b.tokens(d)?;
        if self.plan.as_ref().map(|(size, _)| *size) != Some((m, n)) {
            self.plan = None; // free the old plan's buffers before compiling the new one
            let shapes = [k0.shape(), d0.shape(), k1.shape(), d1.shape()];
            let plan = self.backend.compile(&self.graph, &shapes)?;
            self.plan = Some(((m, n), plan));
        }
        let plan = &mut self.plan.as_mut().expect("compiled above").1;
        let mut out = plan.run(&[&k0, &d0, &k1, &d1])?;
        Ok(out.swap_remove(0))
    }

    /// Matches of two keypoint sets (no matches when either is empty, as the reference).
    pub fn match_sets(&mut self, a: &KeypointSet, b: &KeypointSet) -> Result<SuperGlueMatches> {
        let (m, n) = (a.keypoints.len(), b.keypoints.len());
        if m == 0 || n == 0 {
            return Ok(SuperGlueMatches {
                matches0: vec![None; m],
                matches1: vec![None; n],
                scores0: vec![0.0; m],
                scores1: vec![0.0; n],
            });
        }
        let z = self.log_assignment(a, b)?;
        Ok(mutual_matches(z.data(), m, n, self.options.match_threshold))
    }
}

/// The reference's match extraction from a log assignment `z` (`(m+1)×(n+1)`, row-major):
/// mutual best entries of the `m×n` block whose probability `exp(z)` exceeds `threshold`
/// (first maximum on ties, as `torch.max`).
pub fn mutual_matches(z: &[f32], m: usize, n: usize, threshold: f32) -> SuperGlueMatches {
    let cols = n + 1;
    let best = |it: &mut dyn Iterator<Item = (usize, f32)>| {
        it.fold(
            (0, f32::NEG_INFINITY),
            |b, (k, v)| if v > b.1 { (k, v) } else { b },
        )
    };
    let max0: Vec<(usize, f32)> = (0..m)
        .map(|i| best(&mut (0..n).map(|j| (j, z[i * cols + j]))))
        .collect();
    let max1: Vec<(usize, f32)> = (0..n)
        .map(|j| best(&mut (0..m).map(|i| (i, z[i * cols + j]))))
        .collect();
    let mutual0: Vec<bool> = (0..m).map(|i| max1[max0[i].0].0 == i).collect();
    let scores0: Vec<f32> = (0..m)
        .map(|i| if mutual0[i] { max0[i].1.exp() } else { 0.0 })
        .collect();
    let valid0: Vec<bool> = (0..m)
        .map(|i| mutual0[i] && scores0[i] > threshold)
        .collect();
    let mutual1: Vec<bool> = (0..n).map(|j| max0[max1[j].0].0 == j).collect();
    let scores1: Vec<f32> = (0..n)
        .map(|j| if mutual1[j] { scores0[max1[j].0] } else { 0.0 })
        .collect();
    SuperGlueMatches {
        matches0: (0..m).map(|i| valid0[i].then_some(max0[i].0)).collect(),
        matches1: (0..n)
            .map(|j| (mutual1[j] && valid0[max1[j].0]).then_some(max1[j].0))
            .collect(),
        scores0,
        scores1,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mutual_matching_keeps_agreeing_confident_pairs() {
        // 3×2 block (+ dustbins): row 0 ↔ col 1 mutual and confident; row 1 → col 0 and col 0
        // → row 1, but exp(−2) ≈ 0.135 < 0.2; row 2 → col 1, which prefers row 0.
        let l = |p: f32| p.ln();
        #[rustfmt::skip]
        let z = [
            l(0.05), l(0.9),  0.0,
            l(0.135), l(0.01), 0.0,
            l(0.01), l(0.5),  0.0,
            0.0,     0.0,     0.0,
        ];
        let r = mutual_matches(&z, 3, 2, 0.2);
        assert_eq!(r.matches0, vec![Some(1), None, None]);
        assert_eq!(r.matches1, vec![None, Some(0)]);
        assert!((r.scores0[0] - 0.9).abs() < 1e-6 && (r.scores0[1] - 0.135).abs() < 1e-6);
        assert_eq!(r.scores0[2], 0.0);
        assert!((r.scores1[1] - 0.9).abs() < 1e-6);
    }
}
