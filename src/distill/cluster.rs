//! The two clustering rounds of seed 001 §3.5 on a trip's projected embeddings: DBSCAN (ε,
//! minimum samples; the `petal-clustering` crate, which like scikit-learn counts the point
//! itself and accepts the seed's minimum of 1), then inside every DBSCAN cluster either
//! Affinity Propagation (damping; [`super::affinity`]) or K-Means with `K = ⌈N_c / f_r⌉` for a
//! reduction factor `f_r` (`linfa-clustering`, k-means++ initialisation, 30 runs). Each
//! sub-cluster is represented by its member closest to the sub-cluster's centroid.

use super::affinity::{affinity_propagation, AffinityConfig};
use crate::error::{Error, Result};
use petal_clustering::Fit;

/// DBSCAN parameters.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct DbscanConfig {
    /// Neighbourhood radius ε (seed: 2.1 on its projections).
    pub eps: f32,
    /// Minimum samples in a neighbourhood, the point included, to be a core point (seed: 1).
    pub min_samples: usize,
}

/// The second round inside each DBSCAN cluster.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
#[serde(tag = "method", rename_all = "kebab-case")]
pub enum Subclustering {
    /// Affinity Propagation (seed: damping 0.65).
    AffinityPropagation(AffinityConfig),
    /// K-Means with `K = ⌈N_c / reduction⌉` per cluster of `N_c` samples.
    KMeans {
        /// The reduction factor `f_r`.
        reduction: f32,
    },
}

/// DBSCAN labels of `points`: `Some(cluster)` numbered from 0 in order of each cluster's
/// first core point, `None` for noise.
pub fn dbscan(points: &[[f32; 2]], cfg: &DbscanConfig) -> Result<Vec<Option<usize>>> {
    if cfg.eps.is_nan() || cfg.eps <= 0.0 || cfg.eps.is_infinite() {
        return Err(Error::Invalid(format!(
            "--eps {}: DBSCAN's ε must be a positive number",
            cfg.eps
        )));
    }
    if cfg.min_samples == 0 {
        return Err(Error::Invalid(
            "--min-samples 0: DBSCAN needs at least 1 (the point itself)".into(),
        ));
    }
    if points.is_empty() {
        return Ok(vec![]);
    }
    let x = ndarray::Array2::from_shape_fn((points.len(), 2), |(i, j)| points[i][j]);
    let mut model = petal_clustering::Dbscan::new(
        cfg.eps,
        cfg.min_samples,
        petal_neighbors::distance::Euclidean::default(),
    );
    let (clusters, _noise) = model.fit(&x, None);
    // petal numbers clusters by discovery; renumber by the smallest member for a stable order.
    let mut members: Vec<Vec<usize>> = clusters.into_values().collect();
    for m in &mut members {
        m.sort_unstable();
    }
    members.sort_by_key(|m| m[0]);
    let mut labels = vec![None; points.len()];
    for (c, m) in members.iter().enumerate() {
        for &i in m {
            labels[i] = Some(c);
        }
    }
    Ok(labels)
}

/// K-Means labels of `points` into `k` clusters (k-means++, 30 runs, fixed seed).
pub fn kmeans(points: &[[f32; 2]], k: usize) -> Result<Vec<usize>> {
    use linfa::traits::{Fit as _, Predict as _};
    if k == 0 || k > points.len() {
        return Err(Error::Invalid(format!(
            "K-Means: K = {k} for {} samples",
            points.len()
        )));
    }
    if k == 1 {
        return Ok(vec![0; points.len()]);
    }
    let x = linfa_ndarray::Array2::from_shape_fn((points.len(), 2), |(i, j)| points[i][j] as f64);
    let data = linfa::DatasetBase::from(x.clone());
    let model = linfa_clustering::KMeans::params(k)
        .n_runs(30)
        .tolerance(1e-6)
        .max_n_iterations(300)
        .fit(&data)
        .map_err(|e| Error::Invalid(format!("K-Means: {e}")))?;
    Ok(model.predict(&x).to_vec())
}

/// Sum of squared distances of `points` to their cluster's mean (K-Means' inertia).
pub fn inertia(points: &[[f32; 2]], labels: &[usize]) -> f64 {
    let k = labels.iter().max().map_or(0, |m| m + 1);
    let mut sum = vec![[0.0f64; 3]; k];
    for (p, &l) in points.iter().zip(labels) {
        sum[l][0] += p[0] as f64;
        sum[l][1] += p[1] as f64;
        sum[l][2] += 1.0;
    }
    points
        .iter()
        .zip(labels)
        .map(|(p, &l)| {
            let c = sum[l];
            let (mx, my) = (c[0] / c[2], c[1] / c[2]);
            (p[0] as f64 - mx).powi(2) + (p[1] as f64 - my).powi(2)
        })
        .sum()
}

/// The index (into `members`) of the member of `points` closest to the members' centroid.
pub fn closest_to_centroid(points: &[[f32; 2]], members: &[usize]) -> usize {
    let n = members.len() as f64;
    let (sx, sy) = members.iter().fold((0.0, 0.0), |(x, y), &i| {
        (x + points[i][0] as f64, y + points[i][1] as f64)
    });
    let (cx, cy) = (sx / n, sy / n);
    let d = |i: usize| (points[i][0] as f64 - cx).powi(2) + (points[i][1] as f64 - cy).powi(2);
    (0..members.len())
        .min_by(|&a, &b| d(members[a]).total_cmp(&d(members[b])).then(a.cmp(&b)))
        .expect("a sub-cluster has members")
}

/// Both rounds on one trip.
#[derive(Clone, Debug, PartialEq)]
pub struct TripClusters {
    /// DBSCAN cluster of every sample (`None`: noise; each noise point is then its own
    /// sub-cluster and is selected, as an outlier worth keeping).
    pub cluster: Vec<Option<usize>>,
    /// Sub-cluster of every sample, numbered within its DBSCAN cluster.
    pub subcluster: Vec<usize>,
    /// The selected samples (closest to a sub-cluster centroid), ascending.
    pub selected: Vec<usize>,
}

/// DBSCAN, then `sub` inside every cluster, then one representative per sub-cluster.
pub fn cluster_trip(
    points: &[[f32; 2]],
    db: &DbscanConfig,
    sub: &Subclustering,
) -> Result<TripClusters> {
    let cluster = dbscan(points, db)?;
    let mut subcluster = vec![0; points.len()];
    let mut selected = Vec::new();
    let n_clusters = cluster.iter().flatten().max().map_or(0, |m| m + 1);
    for c in 0..n_clusters {
        let members: Vec<usize> = (0..points.len())
            .filter(|&i| cluster[i] == Some(c))
            .collect();
        let pts: Vec<[f32; 2]> = members.iter().map(|&i| points[i]).collect();
        let labels = match sub {
            Subclustering::AffinityPropagation(cfg) => affinity_propagation(&pts, cfg)?,
            Subclustering::KMeans { reduction } => {
                if reduction.is_nan() || *reduction < 1.0 || reduction.is_infinite() {
                    return Err(Error::Invalid(format!(
                        "--reduction {reduction}: the reduction factor must be at least 1"
                    )));
                }
                let k = (members.len() as f32 / reduction).ceil().max(1.0) as usize;
                kmeans(&pts, k.min(members.len()))?
            }
        };
        let k = labels.iter().max().map_or(0, |m| m + 1);
        for s in 0..k {
            let sub_members: Vec<usize> = members
                .iter()
                .zip(&labels)
                .filter(|(_, &l)| l == s)
                .map(|(&i, _)| i)
                .collect();
            if sub_members.is_empty() {
                continue;
            }
            for &i in &sub_members {
                subcluster[i] = s;
            }
            selected.push(sub_members[closest_to_centroid(points, &sub_members)]);
        }
    }
    selected.extend((0..points.len()).filter(|&i| cluster[i].is_none()));
    selected.sort_unstable();
    Ok(TripClusters {
        cluster,
        subcluster,
        selected,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dbscan_min_samples_one_is_connected_components() {
        let p = [
            [0.0, 0.0],
            [1.0, 0.0],
            [2.0, 0.0],
            [10.0, 0.0],
            [10.5, 0.0],
            [30.0, 0.0],
        ];
        let l = dbscan(
            &p,
            &DbscanConfig {
                eps: 1.1,
                min_samples: 1,
            },
        )
        .unwrap();
        assert_eq!(
            l,
            vec![Some(0), Some(0), Some(0), Some(1), Some(1), Some(2)]
        );
        let l = dbscan(
            &p,
            &DbscanConfig {
                eps: 1.1,
                min_samples: 3,
            },
        )
        .unwrap();
        assert_eq!(l, vec![Some(0), Some(0), Some(0), None, None, None]);
    }

    #[test]
    fn bad_parameters_name_the_flag() {
        let p = [[0.0, 0.0]];
        for eps in [0.0, -1.0, f32::NAN] {
            let e = dbscan(
                &p,
                &DbscanConfig {
                    eps,
                    min_samples: 1,
                },
            )
            .unwrap_err();
            assert!(e.to_string().contains("--eps"), "{e}");
        }
        let e = dbscan(
            &p,
            &DbscanConfig {
                eps: 1.0,
                min_samples: 0,
            },
        )
        .unwrap_err();
        assert!(e.to_string().contains("--min-samples"), "{e}");
        let e = cluster_trip(
            &p,
            &DbscanConfig {
                eps: 1.0,
                min_samples: 1,
            },
            &Subclustering::KMeans { reduction: 0.5 },
        )
        .unwrap_err();
        assert!(e.to_string().contains("--reduction"), "{e}");
    }

    #[test]
    fn kmeans_reduction_and_representatives() {
        // One DBSCAN cluster of 12 points along a line, reduction 4 → K = 3.
        let p: Vec<[f32; 2]> = (0..12).map(|i| [i as f32 * 0.5, 0.0]).collect();
        let r = cluster_trip(
            &p,
            &DbscanConfig {
                eps: 0.6,
                min_samples: 1,
            },
            &Subclustering::KMeans { reduction: 4.0 },
        )
        .unwrap();
        assert!(r.cluster.iter().all(|c| *c == Some(0)));
        assert_eq!(r.selected.len(), 3);
        // Three runs of four: representatives are an inner point of each run.
        for (s, run) in r.selected.iter().zip([0..4, 4..8, 8..12]) {
            assert!(run.contains(s), "{:?}", r.selected);
        }
    }

    #[test]
    fn closest_member_to_the_centroid() {
        let p = [[0.0, 0.0], [1.0, 0.0], [5.0, 0.0], [1.2, 0.0]];
        // Centroid of members 0, 1, 2 is x = 2: member 1 (x = 1) is closest.
        assert_eq!(closest_to_centroid(&p, &[0, 1, 2]), 1);
        assert_eq!(closest_to_centroid(&p, &[2]), 0);
    }

    #[test]
    fn noise_points_are_kept() {
        let p = [[0.0, 0.0], [0.1, 0.0], [0.2, 0.0], [9.0, 9.0]];
        let r = cluster_trip(
            &p,
            &DbscanConfig {
                eps: 0.15,
                min_samples: 2,
            },
            &Subclustering::KMeans { reduction: 10.0 },
        )
        .unwrap();
        assert_eq!(r.cluster[3], None);
        assert_eq!(r.selected, vec![1, 3]);
    }
}
