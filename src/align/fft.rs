//! 2-D FFTs on row-major complex buffers with rustfft (rows in parallel with rayon).

use rayon::prelude::*;
use rustfft::num_complex::Complex64;
use rustfft::FftPlanner;

/// In-place 2-D FFT of a `w × h` row-major buffer; `inverse` runs the unnormalised inverse
/// (divide by `w·h` yourself).
pub fn fft2(data: &mut [Complex64], w: usize, h: usize, inverse: bool) {
    assert_eq!(data.len(), w * h, "fft2 buffer size");
    let mut planner = FftPlanner::<f64>::new();
    let (row_fft, col_fft) = if inverse {
        (planner.plan_fft_inverse(w), planner.plan_fft_inverse(h))
    } else {
        (planner.plan_fft_forward(w), planner.plan_fft_forward(h))
    };
    data.par_chunks_mut(w).for_each(|row| row_fft.process(row));
    let mut t = vec![Complex64::new(0.0, 0.0); w * h];
    transpose(data, &mut t, w, h);
    t.par_chunks_mut(h).for_each(|col| col_fft.process(col));
    transpose(&t, data, h, w);
}

/// `dst[x·h + y] = src[y·w + x]`.
fn transpose(src: &[Complex64], dst: &mut [Complex64], w: usize, h: usize) {
    dst.par_chunks_mut(h).enumerate().for_each(|(x, col)| {
        for (y, v) in col.iter_mut().enumerate() {
            *v = src[y * w + x];
        }
    });
}

/// Forward 2-D FFT of a real `w × h` image.
pub fn fft2_real(data: &[f32], w: usize, h: usize) -> Vec<Complex64> {
    let mut c: Vec<Complex64> = data
        .iter()
        .map(|&v| Complex64::new(v as f64, 0.0))
        .collect();
    fft2(&mut c, w, h, false);
    c
}

/// The signed frequency of FFT index `k` of an `n`-point transform (`k` or `k − n`).
#[inline]
pub fn signed_freq(k: usize, n: usize) -> f64 {
    if k <= n / 2 {
        k as f64
    } else {
        k as f64 - n as f64
    }
}
