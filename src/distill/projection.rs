//! Projection of a trip's embeddings into the plane (seed 001 §3.5): t-SNE for trips longer
//! than 100 samples, UMAP otherwise, as the seed does.
//!
//! * t-SNE: the `bhtsne` crate (Barnes-Hut, θ = 0.5; learning rate `max(n / 12 / 4, 50)` as
//!   scikit-learn's `"auto"`; early exaggeration 12 for 250 of 1000 iterations), started from
//!   a seeded N(0, 10⁻⁴) layout, so a run is reproducible.
//! * UMAP: the `umap-rs` crate (15 neighbours, min_dist 0.1, 500 epochs) on exact
//!   Euclidean k-nearest neighbours (each point its own first neighbour, as umap-learn), from a
//!   seeded uniform layout in [−10, 10]². umap-rs draws its negative samples from an unseeded
//!   thread RNG, so two UMAP runs give slightly different layouts (t-SNE runs are identical).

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
        return Err(Error::Invalid("projection: no embeddings, or empty ones".into()));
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
    if let Some(i) = y.iter().position(|p| !p[0].is_finite() || !p[1].is_finite()) {
        return Err(Error::Invalid(format!(
            "projection ({method:?}): sample {i} has no finite position (is it an exact duplicate far from all others?)"
        )));
    }
    Ok(y)
}

fn tsne(x: &[Vec<f32>], cfg: &ProjectionConfig) -> Result<Vec<[f32; 2]>> {
    let n = x.len();
    if !(cfg.perplexity > 0.0) {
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
    let mut t: bhtsne::tSNE<f32, &[f32], 2> = bhtsne::tSNE::new(&samples);
    t.perplexity(perplexity)
        .epochs(1000)
        .initial_embedding(init)
        .barnes_hut(0.5, |a, b| distance(a, b));
    Ok(t.embedding().chunks_exact(2).map(|p| [p[0], p[1]]).collect())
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
    let mut rng = rand::rngs::StdRng::seed_from_u64(cfg.seed);
    let init = ndarray::Array2::from_shape_fn((n, 2), |_| rng.random_range(-10.0f32..10.0));
    let config = umap_rs::UmapConfig {
        n_components: 2,
        graph: umap_rs::GraphParams {
            n_neighbors: k,
            ..Default::default()
        },
        ..Default::default()
    };
    let fitted = umap_rs::Umap::new(config).fit(data.view(), idx.view(), dist.view(), init.view());
    let e = fitted.embedding();
    Ok((0..n).map(|i| [e[(i, 0)], e[(i, 1)]]).collect())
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
        assert!(Method::parse("pca").unwrap_err().to_string().contains("--projection"));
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
