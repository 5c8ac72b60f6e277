//! Projection of a trip's embeddings into the plane (seed 001 §3.5): t-SNE for trips longer
//! than 100 samples, UMAP otherwise, as the seed does.
//!
//! * t-SNE: the `bhtsne` crate (Barnes-Hut, θ = 0.5; learning rate `max(n / 12 / 4, 50)` as
//!   scikit-learn's `"auto"`; early exaggeration 12 for 250 of 1000 iterations), started from
//!   a seeded N(0, 10⁻⁴) layout, so a run is reproducible.
//! * UMAP: the fuzzy graph of the `umap-rs` crate (15 neighbours, min_dist 0.1) on exact
//!   Euclidean k-nearest neighbours (each point its own first neighbour, as umap-learn), and
//!   umap-learn's layout optimisation ([`umap_layout`], 500 epochs) from a seeded uniform
//!   layout, so a run is reproducible too.

use crate::error::{Error, Result};
use rand::{Rng, SeedableRng};
use rand_distr::{Distribution, Normal};

/// Trips with more samples than this are projected with t-SNE, the others with UMAP.
pub const TSNE_ABOVE: usize = 100;

/// A projection method.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Method {
    /// t-distributed stochastic neighbour embedding.
    Tsne,
    /// Uniform manifold approximation and projection.
    Umap,
}

impl Method {
    /// The seed's choice for a trip of `n` samples.
    pub fn for_trip(n: usize) -> Method {
        if n > TSNE_ABOVE {
            Method::Tsne
        } else {
            Method::Umap
        }
    }

    /// Parses `tsne` or `umap`.
    pub fn parse(s: &str) -> Result<Method> {
        match s.to_ascii_lowercase().as_str() {
            "tsne" | "t-sne" => Ok(Method::Tsne),
            "umap" => Ok(Method::Umap),
            _ => Err(Error::Invalid(format!(
                "--projection '{s}': expected auto, tsne or umap"
            ))),
        }
    }
}

/// Options of the projection.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ProjectionConfig {
    /// t-SNE perplexity (lowered to `(n − 1) / 3` for small trips).
    pub perplexity: f32,
    /// UMAP neighbours (lowered to `n − 1` for small trips).
    pub neighbours: usize,
    /// Seed of the initial layouts.
    pub seed: u64,
}

impl Default for ProjectionConfig {
    fn default() -> Self {
        ProjectionConfig {
            perplexity: 30.0,
            neighbours: 15,
            seed: 0,
        }
    }
}

fn check(x: &[Vec<f32>]) -> Result<usize> {
    let d = x.first().map_or(0, Vec::len);
    if d == 0 {
        return Err(Error::Invalid(
            "projection: no embeddings, or empty ones".into(),
        ));
    }
    for (i, row) in x.iter().enumerate() {
        if row.len() != d {
            return Err(Error::Shape(format!(
                "projection: embedding {i} has {} values, the first has {d}",
                row.len()
            )));
        }
        if let Some(j) = row.iter().position(|v| !v.is_finite()) {
            return Err(Error::Invalid(format!(
                "projection: embedding {i} has a non-finite value at component {j}"
            )));
        }
    }
    Ok(d)
}

fn distance(a: &[f32], b: &[f32]) -> f32 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y) * (x - y))
        .sum::<f32>()
        .sqrt()
}

/// Projects `x` (one embedding per row) into the plane with `method`. One sample lands at the
/// origin and two on the x axis at their distance: neither method is defined for them.
pub fn project(x: &[Vec<f32>], method: Method, cfg: &ProjectionConfig) -> Result<Vec<[f32; 2]>> {
    check(x)?;
    match x.len() {
        1 => return Ok(vec![[0.0, 0.0]]),
        2 => return Ok(vec![[0.0, 0.0], [distance(&x[0], &x[1]), 0.0]]),
        _ => {}
    }
    let y = match method {
        Method::Tsne => tsne(x, cfg)?,
        Method::Umap => umap(x, cfg)?,
    };
    if let Some(i) = y
        .iter()
        .position(|p| !p[0].is_finite() || !p[1].is_finite())
    {
        return Err(Error::Invalid(format!(
            "projection ({method:?}): sample {i} has no finite position (is it an exact duplicate far from all others?)"
        )));
    }
    Ok(y)
}

fn tsne(x: &[Vec<f32>], cfg: &ProjectionConfig) -> Result<Vec<[f32; 2]>> {
    let n = x.len();
    if cfg.perplexity.is_nan() || cfg.perplexity <= 0.0 {
        return Err(Error::Invalid(format!(
            "--perplexity {}: must be positive",
            cfg.perplexity
        )));
    }
    // bhtsne needs n − 1 ≥ 3·⌊perplexity⌋ and at least one neighbour.
    let perplexity = cfg.perplexity.min(((n - 1) / 3).max(1) as f32);
    if n < 4 {
        return Err(Error::Invalid(format!(
            "t-SNE needs at least 4 samples, the trip has {n}"
        )));
    }
    let mut rng = rand::rngs::StdRng::seed_from_u64(cfg.seed);
    let normal = Normal::new(0.0f32, 1e-4).expect("valid normal");
    let init: Vec<f32> = (0..2 * n).map(|_| normal.sample(&mut rng)).collect();
    let samples: Vec<&[f32]> = x.iter().map(Vec::as_slice).collect();
    // bhtsne reduces over rayon's threads, whose split order varies from run to run; one
    // thread makes the layout a function of the seed alone.
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .map_err(|e| Error::Invalid(format!("t-SNE: cannot start its thread: {e}")))?;
    let embedding = pool.install(|| {
        let mut t: bhtsne::tSNE<f32, &[f32], 2> = bhtsne::tSNE::new(&samples);
        t.perplexity(perplexity)
            .epochs(1000)
            .initial_embedding(init)
            .barnes_hut(0.5, |a, b| distance(a, b));
        t.embedding()
    });
    Ok(embedding.chunks_exact(2).map(|p| [p[0], p[1]]).collect())
}

fn umap(x: &[Vec<f32>], cfg: &ProjectionConfig) -> Result<Vec<[f32; 2]>> {
    let n = x.len();
    let d = x[0].len();
    if cfg.neighbours < 2 {
        return Err(Error::Invalid(format!(
            "--neighbours {}: UMAP needs at least 2",
            cfg.neighbours
        )));
    }
    let k = cfg.neighbours.min(n - 1);
    let mut idx = ndarray::Array2::<u32>::zeros((n, k));
    let mut dist = ndarray::Array2::<f32>::zeros((n, k));
    for i in 0..n {
        let mut order: Vec<(f32, usize)> = (0..n).map(|j| (distance(&x[i], &x[j]), j)).collect();
        // The point itself first, then by distance (ties by index).
        order.sort_by(|a, b| {
            (a.1 != i)
                .cmp(&(b.1 != i))
                .then(a.0.total_cmp(&b.0))
                .then(a.1.cmp(&b.1))
        });
        for (c, &(dd, j)) in order.iter().take(k).enumerate() {
            idx[(i, c)] = j as u32;
            dist[(i, c)] = dd;
        }
    }
    let data = ndarray::Array2::from_shape_fn((n, d), |(i, j)| x[i][j]);
    let config = umap_rs::UmapConfig {
        n_components: 2,
        graph: umap_rs::GraphParams {
            n_neighbors: k,
            ..Default::default()
        },
        ..Default::default()
    };
    let manifold = umap_rs::Umap::new(config).learn_manifold(data.view(), idx.view(), dist.view());
    let (a, b) = manifold.curve_params();
    let graph = manifold.graph();
    let mut edges = Vec::new();
    for (row, vec) in graph.outer_iterator().enumerate() {
        for (col, &w) in vec.iter() {
            edges.push((row, col, w));
        }
    }
    let mut rng = rand::rngs::StdRng::seed_from_u64(cfg.seed);
    let init: Vec<[f32; 2]> = (0..n)
        .map(|_| {
            [
                rng.random_range(-10.0f32..10.0),
                rng.random_range(-10.0f32..10.0),
            ]
        })
        .collect();
    Ok(umap_layout(init, &edges, (a, b), UMAP_EPOCHS, &mut rng))
}

/// UMAP optimisation epochs (umap-learn's default for fewer than 10 000 samples).
const UMAP_EPOCHS: usize = 500;

/// UMAP's layout optimisation (umap-learn's `optimize_layout_euclidean`): SGD over the fuzzy
/// graph's edges, each sampled in proportion to its weight, attraction
/// `−2ab d^{2(b−1)} / (1 + a d^{2b})`, 5 negative samples per positive one with repulsion
/// `2b / ((0.001 + d²)(1 + a d^{2b}))`, gradients clipped to ±4, learning rate decaying
/// linearly from 1. The start layout is rescaled to [0, 10]² as umap-learn does. Written here
/// because umap-rs 0.4 optimises the layout against a stale copy of itself and draws negative
/// samples from an unseeded RNG; its fuzzy graph (`learn_manifold`) is used as is.
#[allow(clippy::needless_range_loop)] // `dim` indexes two points at once
fn umap_layout(
    mut y: Vec<[f32; 2]>,
    edges: &[(usize, usize, f32)],
    (a, b): (f32, f32),
    epochs: usize,
    rng: &mut rand::rngs::StdRng,
) -> Vec<[f32; 2]> {
    let n = y.len();
    for dim in 0..2 {
        let lo = y.iter().map(|p| p[dim]).fold(f32::MAX, f32::min);
        let hi = y.iter().map(|p| p[dim]).fold(f32::MIN, f32::max);
        for p in &mut y {
            p[dim] = 10.0 * (p[dim] - lo) / (hi - lo).max(1e-12);
        }
    }
    let max_w = edges.iter().map(|e| e.2).fold(0.0f32, f32::max);
    let edges: Vec<(usize, usize, f64)> = edges
        .iter()
        .filter(|e| e.2 >= max_w / epochs as f32 && e.2 > 0.0)
        .map(|&(i, j, w)| (i, j, (max_w / w) as f64))
        .collect();
    const NEGATIVE_RATE: f64 = 5.0;
    let mut next = vec![0.0f64; edges.len()];
    let mut next_neg: Vec<f64> = edges.iter().map(|e| e.2 / NEGATIVE_RATE).collect();
    for (e, v) in edges.iter().zip(&mut next) {
        *v = e.2;
    }
    let clip = |v: f32| v.clamp(-4.0, 4.0);
    for epoch in 0..epochs {
        let alpha = 1.0 - epoch as f32 / epochs as f32;
        let now = epoch as f64;
        for (e, &(j, k, every)) in edges.iter().enumerate() {
            if next[e] > now {
                continue;
            }
            let d2 = (y[j][0] - y[k][0]).powi(2) + (y[j][1] - y[k][1]).powi(2);
            if d2 > 0.0 {
                let coeff = -2.0 * a * b * d2.powf(b - 1.0) / (a * d2.powf(b) + 1.0);
                for dim in 0..2 {
                    let g = clip(coeff * (y[j][dim] - y[k][dim])) * alpha;
                    y[j][dim] += g;
                    y[k][dim] -= g;
                }
            }
            next[e] += every;
            let every_neg = every / NEGATIVE_RATE;
            let n_neg = ((now - next_neg[e]) / every_neg).max(0.0) as usize;
            for _ in 0..n_neg {
                let m = rng.random_range(0..n);
                if m == j {
                    continue;
                }
                let d2 = (y[j][0] - y[m][0]).powi(2) + (y[j][1] - y[m][1]).powi(2);
                if d2 > 0.0 {
                    let coeff = 2.0 * b / ((0.001 + d2) * (a * d2.powf(b) + 1.0));
                    for dim in 0..2 {
                        y[j][dim] += clip(coeff * (y[j][dim] - y[m][dim])) * alpha;
                    }
                }
            }
            next_neg[e] += n_neg as f64 * every_neg;
        }
    }
    y
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Two tight blobs in 8-D, far apart.
    fn blobs(per: usize, seed: u64) -> Vec<Vec<f32>> {
        let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
        let normal = Normal::new(0.0f32, 0.3).unwrap();
        (0..2 * per)
            .map(|i| {
                let c = if i < per { 0.0 } else { 10.0 };
                (0..8).map(|_| c + normal.sample(&mut rng)).collect()
            })
            .collect()
    }

    fn separated(y: &[[f32; 2]], per: usize) -> bool {
        let centre = |r: std::ops::Range<usize>| {
            let m = r.len() as f32;
            let s = r.fold([0.0, 0.0], |a, i| [a[0] + y[i][0], a[1] + y[i][1]]);
            [s[0] / m, s[1] / m]
        };
        let (a, b) = (centre(0..per), centre(per..2 * per));
        // Every point nearer its own blob's centre.
        (0..2 * per).all(|i| {
            let da = (y[i][0] - a[0]).hypot(y[i][1] - a[1]);
            let db = (y[i][0] - b[0]).hypot(y[i][1] - b[1]);
            (i < per) == (da < db)
        })
    }

    #[test]
    fn seed_rule_picks_tsne_above_100() {
        assert_eq!(Method::for_trip(100), Method::Umap);
        assert_eq!(Method::for_trip(101), Method::Tsne);
        assert!(Method::parse("pca")
            .unwrap_err()
            .to_string()
            .contains("--projection"));
    }

    #[test]
    fn tsne_separates_blobs_and_is_reproducible() {
        let x = blobs(30, 1);
        let cfg = ProjectionConfig::default();
        let a = project(&x, Method::Tsne, &cfg).unwrap();
        let b = project(&x, Method::Tsne, &cfg).unwrap();
        assert_eq!(a, b);
        assert!(separated(&a, 30));
    }

    #[test]
    fn umap_separates_blobs() {
        let x = blobs(20, 2);
        let y = project(&x, Method::Umap, &ProjectionConfig::default()).unwrap();
        assert_eq!(y.len(), 40);
        assert!(separated(&y, 20));
    }

    #[test]
    fn tiny_trips_and_bad_input() {
        let cfg = ProjectionConfig::default();
        let one = project(&[vec![1.0, 2.0]], Method::Umap, &cfg).unwrap();
        assert_eq!(one, vec![[0.0, 0.0]]);
        let two = project(&[vec![0.0, 0.0], vec![3.0, 4.0]], Method::Tsne, &cfg).unwrap();
        assert_eq!(two, vec![[0.0, 0.0], [5.0, 0.0]]);
        let three = project(
            &[vec![0.0, 0.0], vec![3.0, 4.0], vec![6.0, 1.0]],
            Method::Umap,
            &cfg,
        )
        .unwrap();
        assert_eq!(three.len(), 3);
        let e = project(&[vec![0.0, f32::NAN], vec![1.0, 1.0]], Method::Umap, &cfg)
            .unwrap_err()
            .to_string();
        assert!(e.contains("non-finite") && e.contains("embedding 0"), "{e}");
    }
}
