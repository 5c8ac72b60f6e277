//! Small dense linear algebra shared by both seeds' solvers (PnP calibration, homography and
//! motion-model fits, the patch-constraint fit): symmetric eigen-decomposition (cyclic Jacobi),
//! general and symmetric positive definite linear solves, nearest rotation. Matrices are
//! row-major slices of `n × n` values.

use glam::{DMat3, DVec3};

/// Eigen-decomposition of a symmetric `n × n` matrix: returns `(values, vectors)` with values
/// ascending and `vectors[k]` the unit eigenvector of `values[k]`.
pub fn sym_eigen(n: usize, a: &[f64]) -> (Vec<f64>, Vec<Vec<f64>>) {
    let mut m = a.to_vec();
    let mut v = vec![0.0; n * n];
    for i in 0..n {
        v[i * n + i] = 1.0;
    }
    for _sweep in 0..100 {
        let off: f64 = (0..n)
            .flat_map(|i| (0..n).filter(move |&j| j != i).map(move |j| (i, j)))
            .map(|(i, j)| m[i * n + j].powi(2))
            .sum();
        let diag: f64 = (0..n).map(|i| m[i * n + i].powi(2)).sum();
        if off <= 1e-30 * diag.max(1e-300) {
            break;
        }
        for p in 0..n {
            for q in p + 1..n {
                let apq = m[p * n + q];
                if apq.abs() < 1e-300 {
                    continue;
                }
                let theta = (m[q * n + q] - m[p * n + p]) / (2.0 * apq);
                let t = theta.signum() / (theta.abs() + (theta * theta + 1.0).sqrt());
                let t = if theta == 0.0 { 1.0 } else { t };
                let c = 1.0 / (t * t + 1.0).sqrt();
                let s = t * c;
                for k in 0..n {
                    let akp = m[k * n + p];
                    let akq = m[k * n + q];
                    m[k * n + p] = c * akp - s * akq;
                    m[k * n + q] = s * akp + c * akq;
                }
                for k in 0..n {
                    let apk = m[p * n + k];
                    let aqk = m[q * n + k];
                    m[p * n + k] = c * apk - s * aqk;
                    m[q * n + k] = s * apk + c * aqk;
                }
                for k in 0..n {
                    let vkp = v[k * n + p];
                    let vkq = v[k * n + q];
                    v[k * n + p] = c * vkp - s * vkq;
                    v[k * n + q] = s * vkp + c * vkq;
                }
            }
        }
    }
    let mut order: Vec<usize> = (0..n).collect();
    order.sort_by(|&a, &b| m[a * n + a].total_cmp(&m[b * n + b]));
    let values = order.iter().map(|&k| m[k * n + k]).collect();
    let vectors = order
        .iter()
        .map(|&k| (0..n).map(|i| v[i * n + k]).collect())
        .collect();
    (values, vectors)
}

/// The unit vector minimising `|A x|` for a `rows × cols` row-major `A` (smallest eigenvector
/// of AᵀA).
pub fn null_vector(a: &[f64], rows: usize, cols: usize) -> Vec<f64> {
    let mut ata = vec![0.0; cols * cols];
    for r in 0..rows {
        let row = &a[r * cols..(r + 1) * cols];
        for i in 0..cols {
            for j in 0..cols {
                ata[i * cols + j] += row[i] * row[j];
            }
        }
    }
    sym_eigen(cols, &ata).1.swap_remove(0)
}

/// Solves `A x = b` (`n × n`) by Gaussian elimination with partial pivoting; `None` when a pivot
/// falls below `1e-12 · max |A|` (singular to working precision) or the solution is not finite.
pub fn solve(n: usize, a: &[f64], b: &[f64]) -> Option<Vec<f64>> {
    let mut m = a.to_vec();
    let mut x = b.to_vec();
    let scale = m.iter().fold(0.0f64, |s, v| s.max(v.abs())).max(1e-300);
    for col in 0..n {
        let piv =
            (col..n).max_by(|&i, &j| m[i * n + col].abs().total_cmp(&m[j * n + col].abs()))?;
        let pivot = m[piv * n + col].abs();
        if pivot.is_nan() || pivot < 1e-12 * scale {
            return None;
        }
        for k in 0..n {
            m.swap(col * n + k, piv * n + k);
        }
        x.swap(col, piv);
        for r in col + 1..n {
            let f = m[r * n + col] / m[col * n + col];
            for k in col..n {
                m[r * n + k] -= f * m[col * n + k];
            }
            x[r] -= f * x[col];
        }
    }
    for col in (0..n).rev() {
        let s: f64 = (col + 1..n).map(|k| m[col * n + k] * x[k]).sum();
        x[col] = (x[col] - s) / m[col * n + col];
    }
    x.iter().all(|v| v.is_finite()).then_some(x)
}

/// Solves the symmetric positive definite system `A x = b` (`n × n`, only the lower triangle is
/// read) by Cholesky factorisation; `None` when `A` is not positive definite.
pub fn solve_spd(n: usize, a: &[f64], b: &[f64]) -> Option<Vec<f64>> {
    let mut l = vec![0.0; n * n];
    for i in 0..n {
        for j in 0..=i {
            let mut s = a[i * n + j];
            for k in 0..j {
                s -= l[i * n + k] * l[j * n + k];
            }
            if i == j {
                if s <= 0.0 {
                    return None;
                }
                l[i * n + i] = s.sqrt();
            } else {
                l[i * n + j] = s / l[j * n + j];
            }
        }
    }
    let mut y = vec![0.0; n];
    for i in 0..n {
        let mut s = b[i];
        for k in 0..i {
            s -= l[i * n + k] * y[k];
        }
        y[i] = s / l[i * n + i];
    }
    let mut x = vec![0.0; n];
    for i in (0..n).rev() {
        let mut s = y[i];
        for k in i + 1..n {
            s -= l[k * n + i] * x[k];
        }
        x[i] = s / l[i * n + i];
    }
    Some(x)
}

/// Inverse of a symmetric positive definite `n × n` matrix, column by column through
/// [`solve_spd`]; `None` when `A` is not positive definite.
pub fn inverse_spd(n: usize, a: &[f64]) -> Option<Vec<f64>> {
    let mut inv = vec![0.0; n * n];
    for j in 0..n {
        let mut e = vec![0.0; n];
        e[j] = 1.0;
        let x = solve_spd(n, a, &e)?;
        for i in 0..n {
            inv[i * n + j] = x[i];
        }
    }
    Some(inv)
}

/// The rotation nearest to `m` in the Frobenius norm (`U diag(1, 1, det) Vᵀ` of its SVD).
pub fn nearest_rotation(m: DMat3) -> DMat3 {
    let mtm = m.transpose() * m;
    let a: Vec<f64> = (0..3)
        .flat_map(|i| (0..3).map(move |j| (i, j)))
        .map(|(i, j)| mtm.col(j)[i])
        .collect();
    let (vals, vecs) = sym_eigen(3, &a);
    let vcols: Vec<DVec3> = vecs.iter().map(|v| DVec3::new(v[0], v[1], v[2])).collect();
    // U columns = M v / σ, completing degenerate ones by cross products.
    let sig: Vec<f64> = vals.iter().map(|v| v.max(0.0).sqrt()).collect();
    let mut u: Vec<DVec3> = (0..3)
        .map(|k| {
            if sig[k] > 1e-12 * sig[2].max(1e-300) {
                m * vcols[k] / sig[k]
            } else {
                DVec3::ZERO
            }
        })
        .collect();
    if u[0] == DVec3::ZERO {
        u[0] = u[1].cross(u[2]);
    }
    let v = DMat3::from_cols(vcols[0], vcols[1], vcols[2]);
    let mut um = DMat3::from_cols(u[0], u[1], u[2]);
    if (um * v.transpose()).determinant() < 0.0 {
        um = DMat3::from_cols(-u[0], u[1], u[2]);
    }
    um * v.transpose()
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::DQuat;

    #[test]
    fn eigen_and_nearest_rotation() {
        let a = [4.0, 1.0, 0.5, 1.0, 3.0, 0.2, 0.5, 0.2, 1.0];
        let (vals, vecs) = sym_eigen(3, &a);
        for (l, v) in vals.iter().zip(&vecs) {
            for i in 0..3 {
                let av: f64 = (0..3).map(|j| a[i * 3 + j] * v[j]).sum();
                assert!((av - l * v[i]).abs() < 1e-10);
            }
        }
        let r = DMat3::from_quat(DQuat::from_euler(glam::EulerRot::XYZ, 0.3, -0.7, 1.1));
        let noisy =
            r * 1.7 + DMat3::from_cols_array(&[1e-3, 0.0, 2e-3, 0.0, -1e-3, 0.0, 1e-3, 0.0, 0.0]);
        let n = nearest_rotation(noisy);
        assert!((n - r).abs_diff_eq(DMat3::ZERO, 3e-3));
        let x = solve(2, &[2.0, 1.0, 1.0, 3.0], &[3.0, 5.0]).unwrap();
        assert!((x[0] - 0.8).abs() < 1e-12 && (x[1] - 1.4).abs() < 1e-12);
    }

    #[test]
    fn spd_solve_and_inverse_agree_with_the_general_solve() {
        let a = [4.0, 1.0, 0.5, 1.0, 3.0, 0.2, 0.5, 0.2, 1.0];
        let b = [1.0, -2.0, 0.5];
        let general = solve(3, &a, &b).unwrap();
        let spd = solve_spd(3, &a, &b).unwrap();
        for (g, s) in general.iter().zip(&spd) {
            assert!((g - s).abs() < 1e-12);
        }
        let inv = inverse_spd(3, &a).unwrap();
        for i in 0..3 {
            for j in 0..3 {
                let e: f64 = (0..3).map(|k| a[i * 3 + k] * inv[k * 3 + j]).sum();
                assert!((e - f64::from(u8::from(i == j))).abs() < 1e-12);
            }
        }
        assert!(solve_spd(2, &[1.0, 2.0, 2.0, 1.0], &[1.0, 1.0]).is_none());
        assert!(solve(2, &[1.0, 2.0, 2.0, 4.0], &[1.0, 1.0]).is_none());
    }
}
