//! SuperPoint keypoints and descriptors (seed 001 §3.4.2, Fig. 3.18) and their mutual
//! nearest-neighbour matching, a learned correspondence source for the features method.
//!
//! The network ([`crate::nn::models::superpoint`]) runs on either backend; the extraction that
//! follows it is the reference implementation's (Magic Leap's `superpoint.py` of SuperGlue):
//! the dustbin channel dropped, the 64 cell channels put back into their 8×8 pixels
//! (depth-to-space), non-maximum suppression by max-pooling (radius `nms_radius`, two
//! suppression rounds), a score threshold, border removal, the `max_keypoints` best, and the
//! descriptors sampled bilinearly (`grid_sample` with `align_corners = True`, zero padding) from
//! the L2-normalised descriptor map and normalised again.
//!
//! Weights come from the user: the public checkpoint converted to safetensors by
//! `scripts/convert_checkpoint.py`. Nothing is downloaded.

use crate::align::motion_model::Point;
use crate::align::raster::Plane;
use crate::backend::{Backend, Plan};
use crate::bilinear::sample_zero_padded;
use crate::error::{Error, Result};
use crate::nn::graph::Graph;
use crate::nn::models::superpoint::{self, CELL, DESCRIPTOR_DIM};
use crate::nn::weights;
use crate::tensor::Tensor;
use std::path::Path;

/// Keypoint extraction settings (defaults: those of SuperGlue's demo).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SuperPointOptions {
    /// Least detector probability of a keypoint (default 0.005).
    pub keypoint_threshold: f32,
    /// Non-maximum suppression radius, pixels (default 4).
    pub nms_radius: usize,
    /// Keypoints closer than this to the image border are dropped, pixels (default 4).
    pub border: usize,
    /// Keep at most this many keypoints, the highest scores (default 1024; `None`: all).
    pub max_keypoints: Option<usize>,
}

impl Default for SuperPointOptions {
    fn default() -> Self {
        SuperPointOptions {
            keypoint_threshold: 0.005,
            nms_radius: 4,
            border: 4,
            max_keypoints: Some(1024),
        }
    }
}

/// Keypoints of one image with their scores and unit descriptors.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct SuperPointFeatures {
    /// Keypoint positions `(x, y)`, pixels (integers: SuperPoint detects on the pixel grid).
    pub keypoints: Vec<Point>,
    /// Detector probability of each keypoint.
    pub scores: Vec<f32>,
    /// `keypoints.len() × 256` unit descriptors, row-major.
    pub descriptors: Vec<f32>,
}

impl SuperPointFeatures {
    /// The descriptor of keypoint `i`.
    pub fn descriptor(&self, i: usize) -> &[f32] {
        &self.descriptors[i * DESCRIPTOR_DIM..(i + 1) * DESCRIPTOR_DIM]
    }

    /// Keeps the keypoints (with their scores and descriptors) for which `keep` holds.
    pub fn retain(self, keep: impl Fn(Point) -> bool) -> SuperPointFeatures {
        let mut out = SuperPointFeatures::default();
        for (i, (&k, &s)) in self.keypoints.iter().zip(&self.scores).enumerate() {
            if keep(k) {
                out.keypoints.push(k);
                out.scores.push(s);
                out.descriptors.extend_from_slice(self.descriptor(i));
            }
        }
        out
    }
}

/// The SuperPoint network compiled on a backend (recompiled when the image size changes).
pub struct SuperPoint {
    graph: Graph,
    backend: Box<dyn Backend>,
    plan: Option<((usize, usize), Box<dyn Plan>)>,
    /// Extraction settings.
    pub options: SuperPointOptions,
}

impl SuperPoint {
    /// SuperPoint with the weights of `graph` (built by [`superpoint::build`]) on `backend`.
    pub fn new(graph: Graph, backend: Box<dyn Backend>, options: SuperPointOptions) -> Self {
        SuperPoint {
            graph,
            backend,
            plan: None,
            options,
        }
    }

    /// Loads the weights of a SuperPoint safetensors file (Magic Leap's parameter names); a file
    /// of another network is refused naming the missing and unexpected tensors.
    pub fn load(
        path: &Path,
        backend: Box<dyn Backend>,
        options: SuperPointOptions,
    ) -> Result<Self> {
        let mut graph = superpoint::build(0);
        weights::load(&mut graph, path)
            .map_err(|e| Error::Invalid(format!("SuperPoint weights {}: {e}", path.display())))?;
        Ok(SuperPoint::new(graph, backend, options))
    }

    /// Keypoints and descriptors of a grey image with values in [0, 1].
    pub fn detect(&mut self, image: &Plane) -> Result<SuperPointFeatures> {
        let (w, h) = (image.width, image.height);
        if w < CELL || h < CELL {
            return Err(Error::Shape(format!(
                "SuperPoint needs an image of at least {CELL}×{CELL} pixels, got {w}×{h}"
            )));
        }
        if self.plan.as_ref().map(|(size, _)| *size) != Some((w, h)) {
            let plan = self.backend.compile(&self.graph, &[[1, 1, h, w]])?;
            self.plan = Some(((w, h), plan));
        }
        let plan = &mut self.plan.as_mut().expect("compiled above").1;
        let input = Tensor::new([1, 1, h, w], image.data.clone())?;
        let out = plan.run(&[&input])?;
        Ok(extract(&out[0], &out[1], &self.options))
    }
}

/// The reference extraction from the network's outputs: detector probabilities
/// `[1, 65, hc, wc]` and raw descriptors `[1, 256, hc, wc]` (see the module doc).
pub fn extract(prob: &Tensor, desc: &Tensor, o: &SuperPointOptions) -> SuperPointFeatures {
    let [_, _, hc, wc] = prob.shape();
    let (w, h) = (wc * CELL, hc * CELL);
    let p = prob.data();
    let mut scores = vec![0.0f32; w * h];
    for cy in 0..hc {
        for cx in 0..wc {
            for i in 0..CELL {
                for j in 0..CELL {
                    let c = i * CELL + j;
                    scores[(cy * CELL + i) * w + cx * CELL + j] = p[(c * hc + cy) * wc + cx];
                }
            }
        }
    }
    let scores = simple_nms(&scores, w, h, o.nms_radius);
    let b = o.border;
    let mut picked: Vec<(usize, usize, f32)> = Vec::new();
    for y in b..h.saturating_sub(b) {
        for x in b..w.saturating_sub(b) {
            let s = scores[y * w + x];
            if s > o.keypoint_threshold {
                picked.push((x, y, s));
            }
        }
    }
    if let Some(k) = o.max_keypoints {
        picked.sort_by(|a, b| b.2.total_cmp(&a.2));
        picked.truncate(k);
    }
    let dense = normalised_channels(desc);
    let mut out = SuperPointFeatures::default();
    let plane = hc * wc;
    let (sx, sy) = (
        (wc as f64 - 1.0) / (w as f64 - 4.5),
        (hc as f64 - 1.0) / (h as f64 - 4.5),
    );
    for &(x, y, s) in &picked {
        // grid_sample(align_corners = True) at the normalised position of the reference
        let (u, v) = ((x as f64 - 3.5) * sx, (y as f64 - 3.5) * sy);
        let start = out.descriptors.len();
        out.descriptors.extend(
            (0..DESCRIPTOR_DIM)
                .map(|c| sample_zero_padded(&dense[c * plane..(c + 1) * plane], wc, hc, u, v)),
        );
        normalise(&mut out.descriptors[start..]);
        out.keypoints.push((x as f64, y as f64));
        out.scores.push(s);
    }
    out
}

/// The descriptor map with every pixel's channel vector divided by its L2 norm (floored at
/// 1e-12, as `F.normalize`).
fn normalised_channels(desc: &Tensor) -> Vec<f32> {
    let [_, c, h, w] = desc.shape();
    let plane = h * w;
    let mut d = desc.data()[..c * plane].to_vec();
    for i in 0..plane {
        let n = (0..c).map(|k| d[k * plane + i].powi(2)).sum::<f32>().sqrt();
        let n = n.max(1e-12);
        for k in 0..c {
            d[k * plane + i] /= n;
        }
    }
    d
}

fn normalise(v: &mut [f32]) {
    let n = v.iter().map(|x| x * x).sum::<f32>().sqrt().max(1e-12);
    v.iter_mut().for_each(|x| *x /= n);
}

/// `max_pool2d(kernel 2r+1, stride 1, padding r)` of a `w × h` map (padding never wins).
fn max_filter(x: &[f32], w: usize, h: usize, r: usize) -> Vec<f32> {
    let mut rows = vec![0.0f32; w * h];
    for y in 0..h {
        for xx in 0..w {
            let (a, b) = (xx.saturating_sub(r), (xx + r).min(w - 1));
            rows[y * w + xx] = x[y * w + a..=y * w + b]
                .iter()
                .copied()
                .fold(f32::NEG_INFINITY, f32::max);
        }
    }
    let mut out = vec![0.0f32; w * h];
    for y in 0..h {
        let (a, b) = (y.saturating_sub(r), (y + r).min(h - 1));
        for xx in 0..w {
            out[y * w + xx] = (a..=b)
                .map(|yy| rows[yy * w + xx])
                .fold(f32::NEG_INFINITY, f32::max);
        }
    }
    out
}

/// SuperGlue's `simple_nms`: local maxima of the score map within `r`, with two rounds that
/// revive maxima suppressed only by already-suppressed neighbours; every other score is 0.
fn simple_nms(scores: &[f32], w: usize, h: usize, r: usize) -> Vec<f32> {
    let pooled = max_filter(scores, w, h, r);
    let mut max_mask: Vec<bool> = scores.iter().zip(&pooled).map(|(s, m)| s == m).collect();
    for _ in 0..2 {
        let as_float: Vec<f32> = max_mask.iter().map(|&m| f32::from(u8::from(m))).collect();
        let supp: Vec<bool> = max_filter(&as_float, w, h, r)
            .iter()
            .map(|&v| v > 0.0)
            .collect();
        let supp_scores: Vec<f32> = scores
            .iter()
            .zip(&supp)
            .map(|(&s, &m)| if m { 0.0 } else { s })
            .collect();
        let pooled = max_filter(&supp_scores, w, h, r);
        for i in 0..w * h {
            let new_max = supp_scores[i] == pooled[i];
            max_mask[i] |= new_max && !supp[i];
        }
    }
    scores
        .iter()
        .zip(&max_mask)
        .map(|(&s, &m)| if m { s } else { 0.0 })
        .collect()
}

/// Mutual nearest neighbours of two descriptor sets by cosine similarity (the descriptors are
/// unit vectors): pairs `(i, j)` where `j` is `i`'s most similar descriptor in `b` and `i` is
/// `j`'s in `a`, with similarity at least `min_similarity`.
pub fn mutual_nearest_neighbours(
    a: &SuperPointFeatures,
    b: &SuperPointFeatures,
    min_similarity: f32,
) -> Vec<(usize, usize)> {
    let (na, nb) = (a.keypoints.len(), b.keypoints.len());
    if na == 0 || nb == 0 {
        return Vec::new();
    }
    let mut sim = vec![0.0f32; na * nb];
    for i in 0..na {
        let da = a.descriptor(i);
        for j in 0..nb {
            sim[i * nb + j] = da.iter().zip(b.descriptor(j)).map(|(x, y)| x * y).sum();
        }
    }
    let best_in_b: Vec<usize> = (0..na)
        .map(|i| argmax((0..nb).map(|j| sim[i * nb + j])))
        .collect();
    let best_in_a: Vec<usize> = (0..nb)
        .map(|j| argmax((0..na).map(|i| sim[i * nb + j])))
        .collect();
    (0..na)
        .filter_map(|i| {
            let j = best_in_b[i];
            (best_in_a[j] == i && sim[i * nb + j] >= min_similarity).then_some((i, j))
        })
        .collect()
}

fn argmax(v: impl Iterator<Item = f32>) -> usize {
    v.enumerate()
        .fold((0, f32::NEG_INFINITY), |best, (k, x)| {
            if x > best.1 {
                (k, x)
            } else {
                best
            }
        })
        .0
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nms_keeps_local_maxima_and_revives_two_rounds_along_a_ridge() {
        // a ridge 0.2 … 1.2 along a row with a separate peak 0.9 at x = 0 (r = 2): the maxima
        // are x = 0 and x = 11; round one revives x = 8 (its greater neighbours lie in the zone
        // suppressed by x = 11), round two x = 5, and nothing more (as the reference)
        let (w, h) = (12, 3);
        let mut s = vec![0.0f32; w * h];
        for x in 0..w {
            s[w + x] = 0.1 * (x as f32 + 1.0);
        }
        s[w] = 0.9; // a peak at x = 0, far from the ridge top at x = 11
        let out = simple_nms(&s, w, h, 2);
        let kept: Vec<usize> = (0..w * h).filter(|&i| out[i] > 0.0).collect();
        assert_eq!(kept, vec![w, w + 5, w + 8, w + 11]);
    }

    #[test]
    fn extraction_puts_cells_back_and_samples_unit_descriptors() {
        // one cell map 2×3; channel i*8+j of cell (cy, cx) is pixel (cy*8+i, cx*8+j)
        let (hc, wc) = (2, 3);
        let mut prob = Tensor::zeros([1, 65, hc, wc]);
        let c = 2 * CELL + 6; // pixel (row 2, col 6) of its cell
        prob.data_mut()[(c * hc + 1) * wc + 1] = 0.5; // cell (1, 1) → pixel (x 14, y 10)
        let mut desc = Tensor::zeros([1, DESCRIPTOR_DIM, hc, wc]);
        for (i, v) in desc.data_mut().iter_mut().enumerate() {
            *v = ((i * 7919) % 13) as f32 - 6.0;
        }
        let f = extract(&prob, &desc, &SuperPointOptions::default());
        assert_eq!(f.keypoints, vec![(14.0, 10.0)]);
        assert_eq!(f.scores, vec![0.5]);
        let n: f32 = f.descriptor(0).iter().map(|x| x * x).sum();
        assert!((n - 1.0).abs() < 1e-5);
        let none = extract(
            &prob,
            &desc,
            &SuperPointOptions {
                border: 11,
                ..Default::default()
            },
        );
        assert!(none.keypoints.is_empty());
    }

    #[test]
    fn mutual_matching_pairs_identical_descriptors() {
        let mut a = SuperPointFeatures::default();
        let mut b = SuperPointFeatures::default();
        for k in 0..4 {
            let mut d = vec![0.0f32; DESCRIPTOR_DIM];
            d[k] = 1.0;
            a.keypoints.push((k as f64, 0.0));
            a.scores.push(1.0);
            a.descriptors.extend_from_slice(&d);
            b.keypoints.push(((3 - k) as f64, 0.0));
            b.scores.push(1.0);
            let mut e = vec![0.0f32; DESCRIPTOR_DIM];
            e[3 - k] = 1.0;
            b.descriptors.extend_from_slice(&e);
        }
        let m = mutual_nearest_neighbours(&a, &b, 0.5);
        assert_eq!(m, vec![(0, 3), (1, 2), (2, 1), (3, 0)]);
        assert!(mutual_nearest_neighbours(&a, &SuperPointFeatures::default(), 0.0).is_empty());
    }
}
