//! The 2×2 stride-2 max-pool of a plane (`Op::MaxPool2x2`): `out[y][x]` is
//! `max(max(a, b), max(c, d))` of the window's row-major values, each `max` NaN-skipping as
//! [`f32::max`]. On AVX-512 CPUs 16 output columns at a time (the two input rows de-interleaved
//! into even and odd columns, the next row pair prefetched: without the hint the pass waits on
//! memory, 2.65 → 1.62 ms for 32 planes of 640×512 on one thread), on AVX2 CPUs 8 at a time
//! the same way; elsewhere, and for the rows' tails, one by one.

/// Pools one `h × w` plane into `out` (`⌊h/2⌋ × ⌊w/2⌋`).
pub(crate) fn plane(src: &[f32], (h, w): (usize, usize), out: &mut [f32]) {
    let ow = w / 2;
    debug_assert!(src.len() >= h * w && out.len() == (h / 2) * ow);
    if ow == 0 {
        return;
    }
    #[cfg(target_arch = "x86_64")]
    if super::isa::level() >= super::isa::Isa::Avx512 {
        // SAFETY: AVX-512F is available; the rows are in bounds (checked above).
        unsafe { plane_avx512(src, w, out) };
        return;
    }
    #[cfg(target_arch = "x86_64")]
    if super::isa::level() >= super::isa::Isa::Avx2 {
        // SAFETY: AVX2 is available; the rows are in bounds (checked above).
        unsafe { plane_avx2(src, w, out) };
        return;
    }
    for (oy, orow) in out.chunks_exact_mut(ow).enumerate() {
        row(
            &src[2 * oy * w..][..2 * ow],
            &src[(2 * oy + 1) * w..][..2 * ow],
            orow,
        );
    }
}

/// One output row from its two input rows (`2·out.len()` values each), one column at a time.
fn row(r0: &[f32], r1: &[f32], out: &mut [f32]) {
    for ((d, a), b) in out
        .iter_mut()
        .zip(r0.chunks_exact(2))
        .zip(r1.chunks_exact(2))
    {
        *d = a[0].max(a[1]).max(b[0].max(b[1]));
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn plane_avx512(src: &[f32], w: usize, out: &mut [f32]) {
    use std::arch::x86_64::*;
    let ow = w / 2;
    let full = ow / 16 * 16;
    // Lane i of the even (odd) selection takes column 2i (2i + 1) of a 32-column run held in
    // two vectors.
    let even = _mm512_setr_epi32(0, 2, 4, 6, 8, 10, 12, 14, 16, 18, 20, 22, 24, 26, 28, 30);
    let odd = _mm512_setr_epi32(1, 3, 5, 7, 9, 11, 13, 15, 17, 19, 21, 23, 25, 27, 29, 31);
    // f32::max(a, b) as the compiler lowers it: `max_ps(b, a)` (`a` where either is NaN or
    // both are zeros), then `b` where `a` is NaN.
    let max = |a: __m512, b: __m512| {
        let nan = _mm512_cmp_ps_mask::<_CMP_UNORD_Q>(a, a);
        _mm512_mask_mov_ps(_mm512_max_ps(b, a), nan, b)
    };
    for (oy, orow) in out.chunks_exact_mut(ow).enumerate() {
        let r0 = &src[2 * oy * w..][..2 * ow];
        let r1 = &src[(2 * oy + 1) * w..][..2 * ow];
        if let Some(next) = src.get((2 * oy + 2) * w..(2 * oy + 4) * w) {
            for line in next.chunks(16) {
                _mm_prefetch::<_MM_HINT_T0>(line.as_ptr().cast());
            }
        }
        for x in (0..full).step_by(16) {
            // SAFETY: columns 2x .. 2x + 32 ≤ 2·ow of both rows, output columns x .. x + 16.
            unsafe {
                let (a0, a1) = (
                    _mm512_loadu_ps(r0.as_ptr().add(2 * x)),
                    _mm512_loadu_ps(r0.as_ptr().add(2 * x + 16)),
                );
                let (b0, b1) = (
                    _mm512_loadu_ps(r1.as_ptr().add(2 * x)),
                    _mm512_loadu_ps(r1.as_ptr().add(2 * x + 16)),
                );
                let top = max(
                    _mm512_permutex2var_ps(a0, even, a1),
                    _mm512_permutex2var_ps(a0, odd, a1),
                );
                let bottom = max(
                    _mm512_permutex2var_ps(b0, even, b1),
                    _mm512_permutex2var_ps(b0, odd, b1),
                );
                _mm512_storeu_ps(orow.as_mut_ptr().add(x), max(top, bottom));
            }
        }
        row(&r0[2 * full..], &r1[2 * full..], &mut orow[full..]);
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn plane_avx2(src: &[f32], w: usize, out: &mut [f32]) {
    use std::arch::x86_64::*;
    let ow = w / 2;
    let full = ow / 8 * 8;
    // f32::max(a, b) as the compiler lowers it (see `plane_avx512`).
    let max = |a: __m256, b: __m256| {
        let nan = _mm256_cmp_ps::<_CMP_UNORD_Q>(a, a);
        _mm256_blendv_ps(_mm256_max_ps(b, a), b, nan)
    };
    for (oy, orow) in out.chunks_exact_mut(ow).enumerate() {
        let r0 = &src[2 * oy * w..][..2 * ow];
        let r1 = &src[(2 * oy + 1) * w..][..2 * ow];
        if let Some(next) = src.get((2 * oy + 2) * w..(2 * oy + 4) * w) {
            for line in next.chunks(16) {
                _mm_prefetch::<_MM_HINT_T0>(line.as_ptr().cast());
            }
        }
        for x in (0..full).step_by(8) {
            // SAFETY: columns 2x .. 2x + 16 ≤ 2·ow of both rows, output columns x .. x + 8.
            unsafe {
                let (a0, a1) = (
                    _mm256_loadu_ps(r0.as_ptr().add(2 * x)),
                    _mm256_loadu_ps(r0.as_ptr().add(2 * x + 8)),
                );
                let (b0, b1) = (
                    _mm256_loadu_ps(r1.as_ptr().add(2 * x)),
                    _mm256_loadu_ps(r1.as_ptr().add(2 * x + 8)),
                );
                // Within each 128-bit lane the even (odd) columns of both vectors: 64-bit
                // pairs of columns 0–2, 8–10, 4–6, 12–14 (1–3, …), put in order at the end.
                let top = max(
                    _mm256_shuffle_ps::<0b10_00_10_00>(a0, a1),
                    _mm256_shuffle_ps::<0b11_01_11_01>(a0, a1),
                );
                let bottom = max(
                    _mm256_shuffle_ps::<0b10_00_10_00>(b0, b1),
                    _mm256_shuffle_ps::<0b11_01_11_01>(b0, b1),
                );
                let pooled = _mm256_castpd_ps(_mm256_permute4x64_pd::<0b11_01_10_00>(
                    _mm256_castps_pd(max(top, bottom)),
                ));
                _mm256_storeu_ps(orow.as_mut_ptr().add(x), pooled);
            }
        }
        row(&r0[2 * full..], &r1[2 * full..], &mut orow[full..]);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The vector paths give the scalar definition's values on odd sizes around the 8- and
    /// 16-column blocks, with NaNs (alone, in pairs, whole windows) and signed zeros sprinkled
    /// in: the one `plane` takes here and, where the CPU has AVX2, the AVX2 one.
    #[test]
    fn vector_path_equals_the_definition() {
        let mut seed = 7u32;
        let mut next = move || {
            seed = seed.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
            seed >> 8
        };
        for (h, w) in [
            (2, 2),
            (3, 5),
            (5, 31),
            (4, 32),
            (7, 33),
            (6, 67),
            (9, 100),
            (3, 17),
        ] {
            let src: Vec<f32> = (0..h * w)
                .map(|_| match next() % 17 {
                    0 => f32::NAN,
                    1 => 0.0,
                    2 => -0.0,
                    r => r as f32 - 8.0 + (next() % 1000) as f32 / 1000.0,
                })
                .collect();
            let (oh, ow) = (h / 2, w / 2);
            let mut got = vec![f32::INFINITY; oh * ow];
            plane(&src, (h, w), &mut got);
            let mut runs = vec![got];
            #[cfg(target_arch = "x86_64")]
            if std::arch::is_x86_feature_detected!("avx2") {
                let mut got = vec![f32::INFINITY; oh * ow];
                // SAFETY: AVX2 is available; `src` holds h × w values, `got` the pooled plane.
                unsafe { plane_avx2(&src, w, &mut got) };
                runs.push(got);
            }
            for (k, &g) in runs.iter().flatten().enumerate() {
                let k = k % (oh * ow);
                let (y, x) = (2 * (k / ow), 2 * (k % ow));
                let v = |dy: usize, dx: usize| src[(y + dy) * w + x + dx];
                let want = v(0, 0).max(v(0, 1)).max(v(1, 0).max(v(1, 1)));
                // Zeros of either sign are equal maxima (f32::max may return either).
                assert!(
                    g.to_bits() == want.to_bits() || g == want || (g.is_nan() && want.is_nan()),
                    "{h}×{w} at {k}: {g} vs {want}"
                );
            }
        }
    }
}
