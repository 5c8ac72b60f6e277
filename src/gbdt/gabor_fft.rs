//! The Gabor bank's CPU filtering by FFT convolution: the direct definition of
//! [`super::gabor`] (`|Σ_{u,v} g(u, v) · I(x + u, y + v)|`, clamp-to-edge) computed as one
//! circular correlation per filter on the image padded by edge replication.
//!
//! Padding every side by the bank's largest radius `R` (replicating the edge rows and columns,
//! so the padded pixel at `(x + R + u, y + R + v)` *is* the clamped `I(x + u, y + v)` for every
//! tap) and taking FFTs of at least `(w + 2R) × (h + 2R)` points, the circular correlation read
//! at `(x + R, y + R)` never wraps: it equals the clamped sum up to rounding (f32 FFTs; against
//! the direct taps at most 1.4e-7 on a [0, 1] image, bounded by 1e-6 in `gabor`'s tests).
//!
//! One forward FFT of the padded image is shared by all filters; each filter's spectrum (the
//! flipped kernel's, so the product is a correlation, with the inverse's `1/(nx·ny)` folded in)
//! is computed when the plan is made, and [`GaborFft::shared`] keeps the last plans made, so a
//! video's frames (one size, one bank) compute them once. Spectra are kept column-major
//! (`[kx][ky]`), the layout the forward transform leaves, so the inverse runs along `ky` first
//! and then along `kx` only for the `h` rows it keeps. Filters run in parallel (rayon).

use super::gabor::{GaborBank, GaborKernel};
use rayon::prelude::*;
use rustfft::num_complex::Complex32;
use rustfft::{Fft, FftPlanner};
use std::sync::{Arc, Mutex};

/// Plans kept by [`GaborFft::shared`] (about 9 MB each for the default bank at 160 × 120).
const KEPT_PLANS: usize = 2;

/// The plans [`GaborFft::shared`] reuses, most recently used first.
static PLANS: Mutex<Vec<Arc<GaborFft>>> = Mutex::new(Vec::new());

/// The bank's spectra for one image size: `filter` gives the responses of every kernel.
pub struct GaborFft {
    bank: GaborBank,
    width: usize,
    height: usize,
    /// Padding on every side (the largest kernel radius).
    pad: usize,
    /// FFT sizes along x and y (≥ `width + 2·pad`, `height + 2·pad`, 2·3·5·7-smooth).
    nx: usize,
    ny: usize,
    /// Per kernel: `nx · ny` spectrum values, `[kx · ny + ky]`, scaled by `1 / (nx · ny)`.
    spectra: Vec<Vec<Complex32>>,
    x_forward: Arc<dyn Fft<f32>>,
    y_forward: Arc<dyn Fft<f32>>,
    x_inverse: Arc<dyn Fft<f32>>,
    y_inverse: Arc<dyn Fft<f32>>,
}

/// The smallest `m ≥ n` whose prime factors are 2, 3, 5 or 7 (sizes rustfft runs fast).
fn smooth_len(n: usize) -> usize {
    (n.max(1)..)
        .find(|&m| {
            let mut r = m;
            for p in [2, 3, 5, 7] {
                while r % p == 0 {
                    r /= p;
                }
            }
            r == 1
        })
        .expect("a smooth length exists")
}

/// `dst[x · rows + y] = src[y · cols + x]` for a `rows × cols` row-major `src`.
fn transpose(src: &[Complex32], dst: &mut [Complex32], rows: usize, cols: usize) {
    const BLOCK: usize = 16;
    for y0 in (0..rows).step_by(BLOCK) {
        for x0 in (0..cols).step_by(BLOCK) {
            for y in y0..(y0 + BLOCK).min(rows) {
                for x in x0..(x0 + BLOCK).min(cols) {
                    dst[x * rows + y] = src[y * cols + x];
                }
            }
        }
    }
}

impl GaborFft {
    /// Plans the filtering of `width × height` images by the kernels of `bank` (their spectra
    /// are computed here, once).
    pub fn new(bank: &GaborBank, width: usize, height: usize) -> Self {
        let kernels = bank.kernels();
        let pad = kernels.iter().map(|k| k.radius).max().unwrap_or(0);
        let (nx, ny) = (smooth_len(width + 2 * pad), smooth_len(height + 2 * pad));
        let mut planner = FftPlanner::<f32>::new();
        let mut plan = Self {
            bank: bank.clone(),
            width,
            height,
            pad,
            nx,
            ny,
            spectra: Vec::new(),
            x_forward: planner.plan_fft_forward(nx),
            y_forward: planner.plan_fft_forward(ny),
            x_inverse: planner.plan_fft_inverse(nx),
            y_inverse: planner.plan_fft_inverse(ny),
        };
        plan.spectra = kernels.par_iter().map(|k| plan.spectrum(k)).collect();
        plan
    }

    /// The plan for `bank` and `width × height`: one made earlier when it is among the last
    /// `KEPT_PLANS` (2) used, else a new one (then kept).
    pub fn shared(bank: &GaborBank, width: usize, height: usize) -> Arc<Self> {
        let same = |p: &GaborFft| p.width == width && p.height == height && p.bank == *bank;
        let mut plans = PLANS.lock().unwrap_or_else(|e| e.into_inner());
        if let Some(i) = plans.iter().position(|p| same(p)) {
            let plan = plans.remove(i);
            plans.insert(0, plan.clone());
            return plan;
        }
        drop(plans); // other threads filter on while this one computes the spectra
        let plan = Arc::new(Self::new(bank, width, height));
        let mut plans = PLANS.lock().unwrap_or_else(|e| e.into_inner());
        plans.insert(0, plan.clone());
        plans.truncate(KEPT_PLANS);
        plan
    }

    /// The forward 2-D FFT of a row-major `ny × nx` buffer, returned column-major.
    fn forward(
        &self,
        rows: &mut [Complex32],
        nonzero_rows: impl Iterator<Item = usize>,
    ) -> Vec<Complex32> {
        let (nx, ny) = (self.nx, self.ny);
        let mut scratch = vec![Complex32::default(); self.x_forward.get_inplace_scratch_len()];
        for y in nonzero_rows {
            self.x_forward
                .process_with_scratch(&mut rows[y * nx..(y + 1) * nx], &mut scratch);
        }
        let mut cols = vec![Complex32::default(); nx * ny];
        transpose(rows, &mut cols, ny, nx);
        let mut scratch = vec![Complex32::default(); self.y_forward.get_inplace_scratch_len()];
        self.y_forward.process_with_scratch(&mut cols, &mut scratch);
        cols
    }

    /// The spectrum of the flipped kernel (`h(−u, −v) = g(u, v)`, indices modulo the FFT
    /// size), scaled by the inverse transform's `1 / (nx · ny)`.
    fn spectrum(&self, k: &GaborKernel) -> Vec<Complex32> {
        let (nx, ny) = (self.nx, self.ny);
        let r = k.radius;
        let side = 2 * r + 1;
        let wrap = |d: usize, n: usize| (n + r - d) % n; // tap index d ↔ offset d − r, flipped
        let mut rows = vec![Complex32::default(); nx * ny];
        for dv in 0..side {
            let y = wrap(dv, ny);
            for du in 0..side {
                let t = dv * side + du;
                rows[y * nx + wrap(du, nx)] = Complex32::new(k.re[t], k.im[t]);
            }
        }
        let mut s = self.forward(&mut rows, (0..side).map(|dv| wrap(dv, ny)));
        let scale = 1.0 / (nx * ny) as f32;
        s.iter_mut().for_each(|v| *v *= scale);
        s
    }

    /// Responses of every kernel on the `width × height` grey image `grey` (row-major): one
    /// plane per kernel, as [`super::gabor::filter_cpu`] defines them.
    pub fn filter(&self, grey: &[f32]) -> Vec<Vec<f32>> {
        let (w, h, pad, nx, ny) = (self.width, self.height, self.pad, self.nx, self.ny);
        assert_eq!(grey.len(), w * h, "grey plane is width × height");
        if w * h == 0 {
            return vec![Vec::new(); self.spectra.len()];
        }
        let clamp = |v: usize, n: usize| v.saturating_sub(pad).min(n - 1);
        let mut rows = vec![Complex32::default(); nx * ny];
        rows.par_chunks_mut(nx).enumerate().for_each(|(py, row)| {
            let src = &grey[clamp(py, h) * w..][..w];
            for (px, v) in row.iter_mut().enumerate() {
                *v = Complex32::new(src[clamp(px, w)], 0.0);
            }
        });
        let image = self.forward(&mut rows, 0..ny);
        self.spectra
            .par_iter()
            .map(|g| {
                let mut col = vec![Complex32::default(); ny];
                let mut ys = vec![Complex32::default(); self.y_inverse.get_inplace_scratch_len()];
                let mut t = vec![Complex32::default(); h * nx];
                for kx in 0..nx {
                    let (a, b) = (&image[kx * ny..][..ny], &g[kx * ny..][..ny]);
                    for ((c, a), b) in col.iter_mut().zip(a).zip(b) {
                        *c = a * b;
                    }
                    self.y_inverse.process_with_scratch(&mut col, &mut ys);
                    for (y, c) in col[pad..pad + h].iter().enumerate() {
                        t[y * nx + kx] = *c;
                    }
                }
                let mut xs = vec![Complex32::default(); self.x_inverse.get_inplace_scratch_len()];
                self.x_inverse.process_with_scratch(&mut t, &mut xs);
                let mut out = Vec::with_capacity(w * h);
                for row in t.chunks_exact(nx) {
                    out.extend(
                        row[pad..pad + w]
                            .iter()
                            .map(|c| (c.re * c.re + c.im * c.im).sqrt()),
                    );
                }
                out
            })
            .collect()
    }
}
