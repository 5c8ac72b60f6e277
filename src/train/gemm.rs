//! Row-major matrix products for the training kernels, on the `gemm` crate (multi-threaded
//! with rayon when the product is large enough to pay for it).

/// Multiply-accumulates above which a product is split over rayon's threads.
const PARALLEL_MACS: usize = 1 << 18;

/// How an operand is stored relative to the product `C = A·B`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Layout {
    /// Stored as written (`A` is `m×k` row-major).
    Normal,
    /// Stored transposed (`A` is held as a `k×m` row-major matrix).
    Transposed,
}

/// `C (m×n) ← [C +] A (m×k) · B (k×n)`, all row-major; `accumulate` adds to the existing `C`.
///
/// Panics only on programmer error (slice lengths that do not match `m`, `n`, `k`), which the
/// callers in this module derive from checked tensor shapes.
#[allow(clippy::too_many_arguments)]
pub fn matmul(
    m: usize,
    n: usize,
    k: usize,
    a: &[f32],
    a_layout: Layout,
    b: &[f32],
    b_layout: Layout,
    c: &mut [f32],
    accumulate: bool,
) {
    assert!(a.len() >= m * k && b.len() >= k * n && c.len() >= m * n);
    if m == 0 || n == 0 {
        return;
    }
    if k == 0 {
        if !accumulate {
            c[..m * n].fill(0.0);
        }
        return;
    }
    let (a_rs, a_cs) = match a_layout {
        Layout::Normal => (k as isize, 1),
        Layout::Transposed => (1, m as isize),
    };
    let (b_rs, b_cs) = match b_layout {
        Layout::Normal => (n as isize, 1),
        Layout::Transposed => (1, k as isize),
    };
    // SAFETY: the asserts above guarantee every index the strides reach lies inside the slices;
    // `c` is exclusively borrowed and does not alias `a` or `b`.
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            c.as_mut_ptr(),
            1,
            n as isize,
            accumulate,
            a.as_ptr(),
            a_cs,
            a_rs,
            b.as_ptr(),
            b_cs,
            b_rs,
            1.0,
            1.0,
            false,
            false,
            false,
            if m * n * k >= PARALLEL_MACS {
                gemm::Parallelism::Rayon(0)
            } else {
                gemm::Parallelism::None
            },
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn naive(m: usize, n: usize, k: usize, a: &[f32], at: bool, b: &[f32], bt: bool) -> Vec<f32> {
        let mut c = vec![0.0; m * n];
        for i in 0..m {
            for j in 0..n {
                let mut s = 0.0f64;
                for p in 0..k {
                    let av = if at { a[p * m + i] } else { a[i * k + p] };
                    let bv = if bt { b[j * k + p] } else { b[p * n + j] };
                    s += av as f64 * bv as f64;
                }
                c[i * n + j] = s as f32;
            }
        }
        c
    }

    #[test]
    fn matmul_matches_naive_for_every_layout() {
        let (m, n, k) = (5, 7, 3);
        let a = crate::Tensor::random([1, 1, 1, m * k], 1, -1.0, 1.0).into_data();
        let b = crate::Tensor::random([1, 1, 1, k * n], 2, -1.0, 1.0).into_data();
        for (at, bt) in [(false, false), (true, false), (false, true), (true, true)] {
            let la = if at {
                Layout::Transposed
            } else {
                Layout::Normal
            };
            let lb = if bt {
                Layout::Transposed
            } else {
                Layout::Normal
            };
            let mut c = vec![1.0; m * n];
            matmul(m, n, k, &a, la, &b, lb, &mut c, true);
            let want = naive(m, n, k, &a, at, &b, bt);
            for (x, y) in c.iter().zip(&want) {
                assert!((x - 1.0 - y).abs() < 1e-5, "layout {at} {bt}: {x} vs {y}");
            }
        }
    }
}
