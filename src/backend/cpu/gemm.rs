//! Single-precision matrix products on the `gemm` crate: the one wrapper that the CPU backend's
//! kernels and the trainer's gradients both call, so they choose threads the same way.

/// Multiply-accumulates from which [`Threads::Auto`] splits a product over rayon's threads.
const PARALLEL_MACS: usize = 1 << 18;

/// Threads a product may use.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Threads {
    /// The calling thread only: for products inside work that is already split over the
    /// threads (a nested split would only add overhead).
    One,
    /// Rayon's threads when the product has at least `PARALLEL_MACS` multiply-accumulates.
    Auto,
}

impl Threads {
    fn parallelism(self, macs: usize) -> gemm::Parallelism {
        match self {
            Threads::Auto if macs >= PARALLEL_MACS => gemm::Parallelism::Rayon(0),
            _ => gemm::Parallelism::None,
        }
    }
}

/// How an operand is stored relative to the product `C = A·B`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Layout {
    /// Stored as written (`A` is `m×k` row-major).
    Normal,
    /// Stored transposed (`A` is held as a `k×m` row-major matrix).
    Transposed,
}

/// A matrix operand in memory: its first element and its row and column strides (in `f32`s).
#[derive(Clone, Copy, Debug)]
pub(crate) struct Strided<P> {
    /// First element.
    pub ptr: P,
    /// Distance between rows.
    pub rs: usize,
    /// Distance between columns.
    pub cs: usize,
}

impl<P> Strided<P> {
    /// A matrix with contiguous rows `rs` apart.
    pub fn rows(ptr: P, rs: usize) -> Self {
        Self { ptr, rs, cs: 1 }
    }
}

/// `dst (m×n) ← [dst +] lhs (m×k) · rhs (k×n)` on strided operands; `accumulate` adds to what
/// `dst` holds.
///
/// # Safety
/// Every operand must address its full strided extent; `dst` must not overlap `lhs` or `rhs`,
/// and nobody else may access `dst` during the call.
#[allow(clippy::too_many_arguments)]
pub(crate) unsafe fn sgemm(
    m: usize,
    n: usize,
    k: usize,
    dst: Strided<*mut f32>,
    accumulate: bool,
    lhs: Strided<*const f32>,
    rhs: Strided<*const f32>,
    threads: Threads,
) {
    // SAFETY: forwarded from the caller's contract.
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            dst.ptr,
            dst.cs as isize,
            dst.rs as isize,
            accumulate,
            lhs.ptr,
            lhs.cs as isize,
            lhs.rs as isize,
            rhs.ptr,
            rhs.cs as isize,
            rhs.rs as isize,
            1.0,
            1.0,
            false,
            false,
            false,
            threads.parallelism(m * n * k),
        );
    }
}

/// `C (m×n) ← [C +] A (m×k) · B (k×n)` on dense row-major slices (`A`, `B` possibly stored
/// transposed); `accumulate` adds to the existing `C`.
///
/// Panics only on programmer error (slices shorter than `m`, `n`, `k` say), which the callers
/// derive from checked tensor shapes.
#[allow(clippy::too_many_arguments)]
pub(crate) fn matmul(
    m: usize,
    n: usize,
    k: usize,
    a: &[f32],
    a_layout: Layout,
    b: &[f32],
    b_layout: Layout,
    c: &mut [f32],
    accumulate: bool,
    threads: Threads,
) {
    assert!(a.len() >= m * k && b.len() >= k * n && c.len() >= m * n);
    let operand = |ptr: *const f32, layout: Layout, rows: usize, cols: usize| match layout {
        Layout::Normal => Strided {
            ptr,
            rs: cols,
            cs: 1,
        },
        Layout::Transposed => Strided {
            ptr,
            rs: 1,
            cs: rows,
        },
    };
    let lhs = operand(a.as_ptr(), a_layout, m, k);
    let rhs = operand(b.as_ptr(), b_layout, k, n);
    let dst = Strided {
        ptr: c.as_mut_ptr(),
        rs: n,
        cs: 1,
    };
    // SAFETY: the assert guarantees every index the strides reach lies inside the slices; `c`
    // is exclusively borrowed and so aliases neither `a` nor `b`.
    unsafe { sgemm(m, n, k, dst, accumulate, lhs, rhs, threads) }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tensor::Tensor;

    fn naive(m: usize, n: usize, k: usize, a: &[f32], at: bool, b: &[f32], bt: bool) -> Vec<f64> {
        let mut c = vec![0.0; m * n];
        for i in 0..m {
            for j in 0..n {
                for p in 0..k {
                    let av = if at { a[p * m + i] } else { a[i * k + p] };
                    let bv = if bt { b[j * k + p] } else { b[p * n + j] };
                    c[i * n + j] += av as f64 * bv as f64;
                }
            }
        }
        c
    }

    /// Every layout pair, accumulating or not, one thread or many, against an f64 product, on
    /// odd sizes below and above the parallel threshold; `k = 0` clears or keeps `C`.
    #[test]
    fn matmul_matches_f64_product_for_every_layout() {
        for (m, n, k) in [(5, 7, 3), (67, 83, 61), (3, 4, 0)] {
            let a = Tensor::random([1, 1, 1, (m * k).max(1)], 1, -1.0, 1.0).into_data();
            let b = Tensor::random([1, 1, 1, (k * n).max(1)], 2, -1.0, 1.0).into_data();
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
                let want = naive(m, n, k, &a, at, &b, bt);
                for threads in [Threads::One, Threads::Auto] {
                    for accumulate in [false, true] {
                        let mut c = vec![1.0; m * n];
                        matmul(m, n, k, &a, la, &b, lb, &mut c, accumulate, threads);
                        let base = if accumulate { 1.0 } else { 0.0 };
                        for (x, y) in c.iter().zip(&want) {
                            assert!(
                                (*x as f64 - base - y).abs() < 1e-4,
                                "{m}×{n}×{k} layout {at} {bt} {threads:?} acc {accumulate}: \
                                 {x} vs {y}"
                            );
                        }
                    }
                }
            }
        }
    }
}
