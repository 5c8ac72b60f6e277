//! Trustworthiness of a projection (Venna & Kaski 2001; scikit-learn's
//! `sklearn.manifold.trustworthiness`): how far the `k` nearest neighbours of each point in the
//! plane are from being its nearest neighbours in the embedding space,
//! `T(k) = 1 − 2 / (n k (2n − 3k − 1)) · Σ_i Σ_{j ∈ N_k(i)} max(0, r(i, j) − k)`,
//! with `r(i, j)` the rank of `j` among `i`'s neighbours in the original space. 1 is a
//! perfect neighbourhood preservation. Used to check the t-SNE projection against
//! scikit-learn's and reported per trip.

use crate::error::{Error, Result};

fn sq_dist(a: &[f32], b: &[f32]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (*x as f64 - *y as f64).powi(2))
        .sum()
}

/// Indices of all other points by ascending distance (ties by index, as a stable argsort).
fn neighbour_order<T: AsRef<[f32]>>(x: &[T], i: usize) -> Vec<usize> {
    let mut order: Vec<usize> = (0..x.len()).filter(|&j| j != i).collect();
    let d: Vec<f64> = (0..x.len())
        .map(|j| sq_dist(x[i].as_ref(), x[j].as_ref()))
        .collect();
    order.sort_by(|&a, &b| d[a].total_cmp(&d[b]).then(a.cmp(&b)));
    order
}

/// `T(k)` of the projection `y` of `x` (one row per sample); needs `k < n / 2`.
pub fn trustworthiness<A: AsRef<[f32]>, B: AsRef<[f32]>>(
    x: &[A],
    y: &[B],
    k: usize,
) -> Result<f64> {
    let n = x.len();
    if y.len() != n {
        return Err(Error::Shape(format!(
            "trustworthiness: {n} samples but {} projected points",
            y.len()
        )));
    }
    if k == 0 || 2 * k >= n {
        return Err(Error::Invalid(format!(
            "trustworthiness: k = {k} needs 0 < k < n / 2 (n = {n})"
        )));
    }
    let mut penalty = 0.0f64;
    for i in 0..n {
        let mut rank = vec![0usize; n];
        for (r, j) in neighbour_order(x, i).into_iter().enumerate() {
            rank[j] = r + 1;
        }
        for j in neighbour_order(y, i).into_iter().take(k) {
            penalty += rank[j].saturating_sub(k) as f64;
        }
    }
    let (n, k) = (n as f64, k as f64);
    Ok(1.0 - penalty * 2.0 / (n * k * (2.0 * n - 3.0 * k - 1.0)))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn identity_is_perfect_and_scrambling_is_not() {
        let x: Vec<Vec<f32>> = (0..20)
            .map(|i| vec![i as f32, (i * i) as f32 * 0.1])
            .collect();
        assert!((trustworthiness(&x, &x, 5).unwrap() - 1.0).abs() < 1e-12);
        let scrambled: Vec<Vec<f32>> = (0..20).map(|i| vec![((i * 7) % 20) as f32, 0.0]).collect();
        assert!(trustworthiness(&x, &scrambled, 5).unwrap() < 0.8);
        assert!(trustworthiness(&x, &x, 10).is_err());
    }
}
