//! `C += A·Bᵀ` for operands whose shared inner dimension is contiguous, for AVX-512 CPUs.
//!
//! This is the shape of a conv's weight gradient over one im2col tile,
//! `dW[o][r] += Σ_j dy[o][j] · patch[r][j]`: the gradient rows and the patch rows both run
//! along the tile's pixels `j`. The `gemm` crate (stable Rust) stops at AVX2 and packs both
//! operands first; here a 4×4 block of `C` is sixteen 16-lane sums kept in registers over the
//! whole inner loop (four loads of `A`, four of `B` per sixteen FMAs, straight from the rows),
//! added across lanes once at the end.

/// Rows of `A` (and of `C`) per register block.
const MR: usize = 4;
/// Rows of `B` (columns of `C`) per register block.
const NR: usize = 4;

/// Whether this CPU runs [`add_dot_products`] (AVX-512F).
pub(crate) fn available() -> bool {
    super::epilogue_gemm::available()
}

/// A row-major matrix in memory: its first element and the distance between its rows.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Rows<P> {
    /// First element.
    pub ptr: P,
    /// Distance between rows, in `f32`s.
    pub stride: usize,
}

/// `c[i][j] += Σ_t a[i][t] · b[j][t]` for `i < m`, `j < n`, `t < len`.
///
/// # Safety
/// [`available`] must be true; `a` must address `m` rows and `b` `n` rows of `len` readable
/// floats, `c` `m` rows of `n` writable floats that overlap neither and that nobody else
/// accesses during the call.
#[cfg(target_arch = "x86_64")]
pub(crate) unsafe fn add_dot_products(
    m: usize,
    n: usize,
    len: usize,
    a: Rows<*const f32>,
    b: Rows<*const f32>,
    c: Rows<*mut f32>,
) {
    // SAFETY: forwarded from the caller's contract.
    unsafe { add_dot_products_avx512(m, n, len, a, b, c) }
}

/// Unreachable without AVX-512 ([`available`] is false).
///
/// # Safety
/// Never callable: [`available`] is false on this architecture.
#[cfg(not(target_arch = "x86_64"))]
pub(crate) unsafe fn add_dot_products(
    _m: usize,
    _n: usize,
    _len: usize,
    _a: Rows<*const f32>,
    _b: Rows<*const f32>,
    _c: Rows<*mut f32>,
) {
    unreachable!("add_dot_products without AVX-512")
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn add_dot_products_avx512(
    m: usize,
    n: usize,
    len: usize,
    a: Rows<*const f32>,
    b: Rows<*const f32>,
    c: Rows<*mut f32>,
) {
    /// Runs the `ri × rj` block at `(i, j)` with a const-sized accumulator array.
    macro_rules! dispatch {
        ($i:expr, $j:expr, $ri:expr, $rj:expr; $(($x:literal, $y:literal)),*) => {
            match ($ri, $rj) {
                $(($x, $y) => block::<$x, $y>($i, $j, len, a, b, c),)*
                _ => unreachable!("blocks are at most {MR}×{NR}"),
            }
        };
    }
    for i in (0..m).step_by(MR) {
        let ri = MR.min(m - i);
        for j in (0..n).step_by(NR) {
            let rj = NR.min(n - j);
            // SAFETY: rows i..i+ri of a and c, j..j+rj of b and columns j..j+rj of c exist.
            unsafe {
                dispatch!(i, j, ri, rj;
                    (4, 4), (4, 3), (4, 2), (4, 1), (3, 4), (3, 3), (3, 2), (3, 1),
                    (2, 4), (2, 3), (2, 2), (2, 1), (1, 4), (1, 3), (1, 2), (1, 1))
            }
        }
    }
}

/// `c[i0 + x][j0 + y] += Σ_t a[i0 + x][t] · b[j0 + y][t]` for `x < RI`, `y < RJ`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
#[inline]
unsafe fn block<const RI: usize, const RJ: usize>(
    i0: usize,
    j0: usize,
    len: usize,
    a: Rows<*const f32>,
    b: Rows<*const f32>,
    c: Rows<*mut f32>,
) {
    use std::arch::x86_64::*;
    let ar: [*const f32; RI] = std::array::from_fn(|x| a.ptr.wrapping_add((i0 + x) * a.stride));
    let br: [*const f32; RJ] = std::array::from_fn(|y| b.ptr.wrapping_add((j0 + y) * b.stride));
    let mut acc = [[_mm512_setzero_ps(); RJ]; RI];
    let full = len / 16 * 16;
    let mut t = 0;
    while t < full {
        let mut bv = [_mm512_setzero_ps(); RJ];
        for y in 0..RJ {
            // SAFETY: t + 16 ≤ len, inside every row.
            bv[y] = unsafe { _mm512_loadu_ps(br[y].add(t)) };
        }
        for x in 0..RI {
            // SAFETY: as above.
            let av = unsafe { _mm512_loadu_ps(ar[x].add(t)) };
            for y in 0..RJ {
                acc[x][y] = _mm512_fmadd_ps(av, bv[y], acc[x][y]);
            }
        }
        t += 16;
    }
    if t < len {
        let mask: __mmask16 = ((1u32 << (len - t)) - 1) as __mmask16;
        let mut bv = [_mm512_setzero_ps(); RJ];
        for y in 0..RJ {
            // SAFETY: the mask keeps the loads inside the rows' last `len − t` floats.
            bv[y] = unsafe { _mm512_maskz_loadu_ps(mask, br[y].add(t)) };
        }
        for x in 0..RI {
            // SAFETY: as above.
            let av = unsafe { _mm512_maskz_loadu_ps(mask, ar[x].add(t)) };
            for y in 0..RJ {
                acc[x][y] = _mm512_fmadd_ps(av, bv[y], acc[x][y]);
            }
        }
    }
    if RI == MR && RJ == NR {
        let mut v = [_mm512_setzero_ps(); 16];
        for x in 0..RI {
            for y in 0..RJ {
                v[x * NR + y] = acc[x][y];
            }
        }
        let sums = lane_sums(v);
        for x in 0..RI {
            let dst = c.ptr.wrapping_add((i0 + x) * c.stride + j0);
            // SAFETY: elements (i0 + x, j0 .. j0 + 4) of c, inside its m×n extent; the
            // 128-bit lane x of `sums` holds their four dot products.
            unsafe {
                let row = _mm_add_ps(_mm_loadu_ps(dst), extract_lane(sums, x));
                _mm_storeu_ps(dst, row);
            }
        }
        return;
    }
    for (x, row) in acc.iter().enumerate() {
        for (y, v) in row.iter().enumerate() {
            // SAFETY: element (i0 + x, j0 + y) of c, inside its m×n extent.
            unsafe { *c.ptr.add((i0 + x) * c.stride + j0 + y) += _mm512_reduce_add_ps(*v) };
        }
    }
}

/// The 128-bit lane `x < 4` of `v`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
#[inline]
fn extract_lane(v: std::arch::x86_64::__m512, x: usize) -> std::arch::x86_64::__m128 {
    use std::arch::x86_64::*;
    match x {
        0 => _mm512_extractf32x4_ps::<0>(v),
        1 => _mm512_extractf32x4_ps::<1>(v),
        2 => _mm512_extractf32x4_ps::<2>(v),
        _ => _mm512_extractf32x4_ps::<3>(v),
    }
}

/// The sums across lanes of sixteen vectors, as one vector (lane `i` = `Σ v[i]`): a
/// transposing tree of 45 shuffles and adds instead of sixteen separate reductions.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
#[inline]
fn lane_sums(v: [std::arch::x86_64::__m512; 16]) -> std::arch::x86_64::__m512 {
    use std::arch::x86_64::*;
    // Pairs: each 128-bit lane holds partial sums [a, b, a, b] of v[2i], v[2i + 1].
    let s: [__m512; 8] = std::array::from_fn(|i| {
        let (a, b) = (v[2 * i], v[2 * i + 1]);
        _mm512_add_ps(_mm512_unpacklo_ps(a, b), _mm512_unpackhi_ps(a, b))
    });
    // Quads: each 128-bit lane holds partial sums of v[4i .. 4i + 4].
    let u: [__m512; 4] = std::array::from_fn(|i| {
        let (a, b) = (s[2 * i], s[2 * i + 1]);
        _mm512_add_ps(
            _mm512_shuffle_ps::<0x44>(a, b),
            _mm512_shuffle_ps::<0xEE>(a, b),
        )
    });
    // Across 128-bit lanes, twice: lane g of the result holds the sums of v[4g .. 4g + 4].
    let w: [__m512; 2] = std::array::from_fn(|i| {
        let (a, b) = (u[2 * i], u[2 * i + 1]);
        _mm512_add_ps(
            _mm512_shuffle_f32x4::<0x88>(a, b),
            _mm512_shuffle_f32x4::<0xDD>(a, b),
        )
    });
    _mm512_add_ps(
        _mm512_shuffle_f32x4::<0x88>(w[0], w[1]),
        _mm512_shuffle_f32x4::<0xDD>(w[0], w[1]),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every block remainder (m, n = 1..=9) and inner lengths around the vector width, rows
    /// at strides larger than their length, against an f64 sum added to what `c` held.
    #[test]
    fn matches_an_f64_sum_on_every_block_remainder() {
        if !available() {
            eprintln!("skipped: no AVX-512F");
            return;
        }
        let mut seed = 7u32;
        let mut next = move || {
            seed = seed.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
            (seed >> 8) as f32 / (1u32 << 24) as f32 * 2.0 - 1.0
        };
        for m in 1..=9 {
            for n in 1..=9 {
                let len = [1, 15, 16, 17, 40, 300][(m * 3 + n) % 6];
                let (sa, sb, sc) = (len + 3, len + 1, n + 2);
                let a: Vec<f32> = (0..m * sa).map(|_| next()).collect();
                let b: Vec<f32> = (0..n * sb).map(|_| next()).collect();
                let mut c: Vec<f32> = (0..m * sc).map(|_| next()).collect();
                let before = c.clone();
                // SAFETY: AVX-512F checked; a, b and c hold m, n and m rows at their strides.
                unsafe {
                    add_dot_products(
                        m,
                        n,
                        len,
                        Rows {
                            ptr: a.as_ptr(),
                            stride: sa,
                        },
                        Rows {
                            ptr: b.as_ptr(),
                            stride: sb,
                        },
                        Rows {
                            ptr: c.as_mut_ptr(),
                            stride: sc,
                        },
                    )
                };
                for i in 0..m {
                    for j in 0..sc {
                        let got = c[i * sc + j] as f64;
                        if j >= n {
                            assert_eq!(got, before[i * sc + j] as f64, "gap ({i}, {j}) written");
                            continue;
                        }
                        let dot: f64 = (0..len)
                            .map(|t| a[i * sa + t] as f64 * b[j * sb + t] as f64)
                            .sum();
                        let want = before[i * sc + j] as f64 + dot;
                        assert!(
                            (got - want).abs() <= 1e-6 * (len as f64 + 1.0),
                            "m {m} n {n} len {len}: ({i}, {j}) {got} vs {want}"
                        );
                    }
                }
            }
        }
    }
}
