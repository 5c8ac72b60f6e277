//! Distillation's algorithms against scikit-learn on the same embeddings: 120 embeddings
//! (256-d) of two synthetic maritime trips from the embedded WNet-S RGB encoder
//! (`tests/data/distill/embeddings.npy`, written by
//! `fusionseg synth maritime --seed 3 --scale 0.25 --trips 2 --frames 60 --out data` then
//! `fusionseg distill --images data --suffix _rgb --projection tsne --backend cpu --out d`),
//! and scikit-learn's results on them (`tests/data/distill/sklearn.json`), generated once by
//! this script (scikit-learn 1.x, run from the repository root):
//!
//! ```python
//! import json, numpy as np, sklearn
//! from sklearn.manifold import TSNE, trustworthiness
//! from sklearn.cluster import DBSCAN, KMeans, AffinityPropagation
//!
//! X = np.load("tests/data/distill/embeddings.npy").astype(np.float64)
//! tsne = TSNE(n_components=2, perplexity=30.0, init="pca", random_state=0, method="barnes_hut", angle=0.5)
//! Y = tsne.fit_transform(X)
//! out = {
//!     "sklearn": sklearn.__version__,
//!     "tsne": {"perplexity": 30.0, "k": 5, "embedding": np.round(Y, 5).tolist()},
//! }
//! Y = np.array(out["tsne"]["embedding"])  # the rounded points are what the test reads
//! out["tsne"]["trustworthiness"] = float(trustworthiness(X, Y, n_neighbors=5))
//! out["dbscan"] = []
//! for eps, ms in [(0.5, 1), (1.0, 1), (1.5, 1), (2.1, 1), (1.0, 3), (2.1, 5)]:
//!     labels = DBSCAN(eps=eps, min_samples=ms).fit(Y).labels_
//!     out["dbscan"].append({"eps": eps, "min_samples": ms, "labels": labels.tolist()})
//! out["kmeans"] = []
//! for k in [3, 6, 12]:
//!     km = KMeans(n_clusters=k, n_init=10, random_state=0).fit(Y)
//!     out["kmeans"].append({"k": k, "inertia": float(km.inertia_)})
//! out["affinity"] = []
//! first = DBSCAN(eps=3.0, min_samples=1).fit(Y).labels_
//! biggest = np.bincount(first).argmax()
//! for name, idx in [("all", np.arange(len(Y))), ("largest_dbscan_cluster", np.flatnonzero(first == biggest))]:
//!     ap = AffinityPropagation(damping=0.65, random_state=0).fit(Y[idx])
//!     out["affinity"].append({"subset": name, "indices": idx.tolist(), "damping": 0.65,
//!                             "labels": ap.labels_.tolist(), "n_iter": int(ap.n_iter_)})
//! json.dump(out, open("tests/data/distill/sklearn.json", "w"))
//! ```

use fusionseg::distill::affinity::{affinity_propagation, AffinityConfig};
use fusionseg::distill::cluster::{dbscan, inertia, kmeans, DbscanConfig};
use fusionseg::distill::projection::{project, Method, ProjectionConfig};
use fusionseg::distill::trustworthiness::trustworthiness;
use std::collections::HashMap;

fn embeddings() -> Vec<Vec<f32>> {
    let t = fusionseg::Tensor::read_npy(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/data/distill/embeddings.npy"
    ))
    .unwrap();
    let (n, d) = (t.shape()[2], t.shape()[3]);
    assert_eq!((n, d), (120, 256));
    t.data().chunks_exact(d).map(<[f32]>::to_vec).collect()
}

fn golden() -> serde_json::Value {
    let text = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/data/distill/sklearn.json"
    ))
    .unwrap();
    serde_json::from_str(&text).unwrap()
}

fn points(v: &serde_json::Value) -> Vec<[f32; 2]> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|p| [p[0].as_f64().unwrap() as f32, p[1].as_f64().unwrap() as f32])
        .collect()
}

/// Whether two labelings are the same partition (noise = −1 / `None` must match exactly).
fn same_partition(ours: &[Option<usize>], theirs: &[i64]) {
    assert_eq!(ours.len(), theirs.len());
    let mut map: HashMap<usize, i64> = HashMap::new();
    let mut back: HashMap<i64, usize> = HashMap::new();
    for (i, (&o, &t)) in ours.iter().zip(theirs).enumerate() {
        match o {
            None => assert_eq!(t, -1, "sample {i}: noise here, cluster {t} in scikit-learn"),
            Some(c) => {
                assert!(
                    t >= 0,
                    "sample {i}: cluster {c} here, noise in scikit-learn"
                );
                assert_eq!(*map.entry(c).or_insert(t), t, "sample {i}");
                assert_eq!(*back.entry(t).or_insert(c), c, "sample {i}");
            }
        }
    }
}

fn labels(v: &serde_json::Value) -> Vec<i64> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|l| l.as_i64().unwrap())
        .collect()
}

#[test]
fn trustworthiness_matches_scikit_learn() {
    let (x, g) = (embeddings(), golden());
    let y = points(&g["tsne"]["embedding"]);
    let ours = trustworthiness(&x, &y, 5).unwrap();
    let theirs = g["tsne"]["trustworthiness"].as_f64().unwrap();
    assert!((ours - theirs).abs() < 1e-9, "{ours} vs {theirs}");
}

#[test]
fn tsne_trustworthiness_within_002_of_scikit_learn() {
    let (x, g) = (embeddings(), golden());
    let y = project(&x, Method::Tsne, &ProjectionConfig::default()).unwrap();
    let ours = trustworthiness(&x, &y, 5).unwrap();
    let theirs = g["tsne"]["trustworthiness"].as_f64().unwrap();
    assert!(
        (ours - theirs).abs() <= 0.02,
        "t-SNE trustworthiness {ours:.4}, scikit-learn {theirs:.4}"
    );
}

#[test]
fn dbscan_labels_equal_scikit_learn_up_to_renumbering() {
    let g = golden();
    let y = points(&g["tsne"]["embedding"]);
    for case in g["dbscan"].as_array().unwrap() {
        let cfg = DbscanConfig {
            eps: case["eps"].as_f64().unwrap() as f32,
            min_samples: case["min_samples"].as_u64().unwrap() as usize,
        };
        let ours = dbscan(&y, &cfg).unwrap();
        same_partition(&ours, &labels(&case["labels"]));
    }
}

#[test]
fn kmeans_inertia_within_1_percent_of_scikit_learn() {
    let g = golden();
    let y = points(&g["tsne"]["embedding"]);
    for case in g["kmeans"].as_array().unwrap() {
        let k = case["k"].as_u64().unwrap() as usize;
        let ours = inertia(&y, &kmeans(&y, k).unwrap());
        let theirs = case["inertia"].as_f64().unwrap();
        assert!(
            (ours - theirs).abs() <= 0.01 * theirs,
            "K = {k}: inertia {ours:.3}, scikit-learn {theirs:.3}"
        );
    }
}

#[test]
fn affinity_propagation_labels_equal_scikit_learn() {
    let g = golden();
    let y = points(&g["tsne"]["embedding"]);
    for case in g["affinity"].as_array().unwrap() {
        let idx: Vec<usize> = case["indices"]
            .as_array()
            .unwrap()
            .iter()
            .map(|i| i.as_u64().unwrap() as usize)
            .collect();
        let pts: Vec<[f32; 2]> = idx.iter().map(|&i| y[i]).collect();
        let cfg = AffinityConfig {
            damping: case["damping"].as_f64().unwrap(),
            ..AffinityConfig::default()
        };
        let ours: Vec<Option<usize>> = affinity_propagation(&pts, &cfg)
            .unwrap()
            .into_iter()
            .map(Some)
            .collect();
        same_partition(&ours, &labels(&case["labels"]));
    }
}
