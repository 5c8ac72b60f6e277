//! Affinity Propagation (Frey & Dueck 2007), the seed's sub-clustering inside each DBSCAN
//! cluster (seed 001 §3.5, damping 0.65). No maintained Rust crate under a licence this
//! project can take implements it, so it is written here following scikit-learn's
//! `affinity_propagation` step for step: similarities `s(i, k) = −‖x_i − x_k‖²`, preference
//! the median of all similarities (diagonal included), damped responsibility and
//! availability updates, convergence when the exemplar set is unchanged for 15 iterations
//! (at most 200), then exemplar refinement. scikit-learn's tiny random jitter of `S` is left
//! out. `tests/distill_sklearn.rs` checks the labels against scikit-learn's on the same
//! points.

use crate::error::{Error, Result};

/// Affinity Propagation parameters.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct AffinityConfig {
    /// Damping λ in [0.5, 1) of the message updates (seed: 0.65).
    pub damping: f64,
    /// Iterations at most.
    pub max_iter: usize,
    /// Iterations the exemplar set must stay unchanged to stop.
    pub convergence_iter: usize,
}

impl Default for AffinityConfig {
    fn default() -> Self {
        AffinityConfig {
            damping: 0.65,
            max_iter: 200,
            convergence_iter: 15,
        }
    }
}

/// Labels `0..K` of `points`, numbered in order of their exemplar's index. When no exemplar
/// emerges (scikit-learn then labels every point −1) all points form one cluster.
pub fn affinity_propagation(points: &[[f32; 2]], cfg: &AffinityConfig) -> Result<Vec<usize>> {
    if !(0.5..1.0).contains(&cfg.damping) {
        return Err(Error::Invalid(format!(
            "--damping {}: Affinity Propagation's damping must be in [0.5, 1)",
            cfg.damping
        )));
    }
    let n = points.len();
    if n <= 1 {
        return Ok(vec![0; n]);
    }
    let mut s = vec![0.0f64; n * n];
    for i in 0..n {
        for k in 0..n {
            let dx = points[i][0] as f64 - points[k][0] as f64;
            let dy = points[i][1] as f64 - points[k][1] as f64;
            s[i * n + k] = -(dx * dx + dy * dy);
        }
    }
    let mut sorted = s.clone();
    sorted.sort_by(f64::total_cmp);
    let preference = if n * n % 2 == 1 {
        sorted[n * n / 2]
    } else {
        0.5 * (sorted[n * n / 2 - 1] + sorted[n * n / 2])
    };
    // All points identical: one cluster (scikit-learn's equal-similarities case with the
    // preference equal to the similarities).
    if sorted[0] == sorted[n * n - 1] {
        return Ok(vec![0; n]);
    }
    for i in 0..n {
        s[i * n + i] = preference;
    }
    let lambda = cfg.damping;
    let mut r = vec![0.0f64; n * n];
    let mut a = vec![0.0f64; n * n];
    let mut tmp = vec![0.0f64; n * n];
    let mut history = vec![vec![false; n]; cfg.convergence_iter.max(1)];
    let mut exemplar = vec![false; n];
    for it in 0..cfg.max_iter {
        // Responsibilities: r(i,k) = s(i,k) − max_{k'≠k} (a(i,k') + s(i,k')).
        for i in 0..n {
            let row = i * n;
            let (mut best, mut best_k, mut second) = (f64::NEG_INFINITY, 0, f64::NEG_INFINITY);
            for k in 0..n {
                let v = a[row + k] + s[row + k];
                if v > best {
                    second = best;
                    best = v;
                    best_k = k;
                } else if v > second {
                    second = v;
                }
            }
            for k in 0..n {
                let m = if k == best_k { second } else { best };
                let new = s[row + k] - m;
                r[row + k] = lambda * r[row + k] + (1.0 - lambda) * new;
            }
        }
        // Availabilities: a(i,k) = min(0, r(k,k) + Σ_{i'∉{i,k}} max(0, r(i',k))), and
        // a(k,k) = Σ_{i'≠k} max(0, r(i',k)).
        for k in 0..n {
            let mut col = 0.0;
            for i in 0..n {
                let v = if i == k {
                    r[i * n + k]
                } else {
                    r[i * n + k].max(0.0)
                };
                tmp[i * n + k] = v;
                col += v;
            }
            for i in 0..n {
                let neg_new = tmp[i * n + k] - col;
                let neg_new = if i == k { neg_new } else { neg_new.max(0.0) };
                a[i * n + k] = lambda * a[i * n + k] - (1.0 - lambda) * neg_new;
            }
        }
        for (k, e) in exemplar.iter_mut().enumerate() {
            *e = a[k * n + k] + r[k * n + k] > 0.0;
        }
        let slot = it % history.len();
        history[slot] = exemplar.clone();
        if it >= cfg.convergence_iter {
            let stable = (0..n).all(|k| {
                let c = history.iter().filter(|h| h[k]).count();
                c == 0 || c == history.len()
            });
            if stable && exemplar.iter().any(|&e| e) {
                break;
            }
        }
    }
    let mut centres: Vec<usize> = (0..n).filter(|&k| exemplar[k]).collect();
    if centres.is_empty() {
        return Ok(vec![0; n]);
    }
    let assign = |centres: &[usize]| -> Vec<usize> {
        (0..n)
            .map(|i| {
                if let Some(c) = centres.iter().position(|&k| k == i) {
                    return c;
                }
                // argmax over the exemplars, first on ties (numpy's argmax).
                let mut best = 0;
                for c in 1..centres.len() {
                    if s[i * n + centres[c]] > s[i * n + centres[best]] {
                        best = c;
                    }
                }
                best
            })
            .collect()
    };
    let labels = assign(&centres);
    // Refinement: each cluster's exemplar becomes the member with the largest summed
    // similarity to the other members.
    for (c, centre) in centres.iter_mut().enumerate() {
        let members: Vec<usize> = (0..n).filter(|&i| labels[i] == c).collect();
        let mut best = (f64::NEG_INFINITY, members[0]);
        for &j in &members {
            let total: f64 = members.iter().map(|&i| s[i * n + j]).sum();
            if total > best.0 {
                best = (total, j);
            }
        }
        *centre = best.1;
    }
    let labels = assign(&centres);
    // Renumber by exemplar index (scikit-learn: `np.unique` then `searchsorted`).
    let exemplar_of: Vec<usize> = labels.iter().map(|&c| centres[c]).collect();
    let mut unique = exemplar_of.clone();
    unique.sort_unstable();
    unique.dedup();
    Ok(exemplar_of
        .iter()
        .map(|e| unique.binary_search(e).expect("an exemplar of the set"))
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn three_blobs_give_three_clusters() {
        let mut p = Vec::new();
        for (cx, cy) in [(0.0, 0.0), (10.0, 0.0), (0.0, 10.0)] {
            for k in 0..5 {
                let a = k as f32 * 1.3;
                p.push([cx + 0.5 * a.cos(), cy + 0.5 * a.sin()]);
            }
        }
        let l = affinity_propagation(&p, &AffinityConfig::default()).unwrap();
        for b in 0..3 {
            assert!(l[b * 5..b * 5 + 5].iter().all(|&v| v == l[b * 5]), "{l:?}");
        }
        assert_ne!(l[0], l[5]);
        assert_ne!(l[5], l[10]);
        assert_ne!(l[0], l[10]);
    }

    #[test]
    fn degenerate_inputs_and_bad_damping() {
        let cfg = AffinityConfig::default();
        assert_eq!(
            affinity_propagation(&[], &cfg).unwrap(),
            Vec::<usize>::new()
        );
        assert_eq!(affinity_propagation(&[[1.0, 1.0]], &cfg).unwrap(), vec![0]);
        assert_eq!(
            affinity_propagation(&[[1.0, 1.0]; 4], &cfg).unwrap(),
            vec![0; 4]
        );
        for damping in [0.4, 1.0, f64::NAN] {
            let e = affinity_propagation(&[[0.0, 0.0]], &AffinityConfig { damping, ..cfg })
                .unwrap_err();
            assert!(e.to_string().contains("--damping"), "{e}");
        }
    }
}
