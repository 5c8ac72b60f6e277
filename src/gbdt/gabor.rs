//! The Gabor filter bank of the GBDT baseline's hand-crafted features (seed 000 §VI.C, [10]):
//! 32 responses = 4 wavelengths × 8 orientations, each the magnitude of a complex Gabor
//! filter on the grey image.
//!
//! Kernel of wavelength λ and orientation θ (σ = `sigma_ratio`·λ, aspect γ, radius ⌈3σ⌉):
//! `g(u, v) = e^{−(u'² + γ² v'²) / 2σ²} · e^{i 2π u' / λ}` with `u' = u cos θ + v sin θ`,
//! `v' = −u sin θ + v cos θ`; the real part is made zero-mean (a flat patch responds 0) and both
//! parts are divided by the envelope's sum (responses comparable across scales). The response
//! at pixel (x, y) is `|Σ_{u,v} g(u, v) · I(x + u, y + v)|` with clamp-to-edge addressing.
//! `shaders/gabor.wgsl` is the GPU twin of [`filter_cpu`].

use super::gabor_fft::GaborFft;
use crate::error::{Error, Result};

/// The filter bank's parameters (stored in GBDT model files).
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct GaborBank {
    /// Wavelengths λ in pixels (of the half-resolution image the features are computed on).
    pub wavelengths: Vec<f32>,
    /// Orientations θ = kπ/n, k = 0 … n − 1.
    pub orientations: usize,
    /// σ / λ (0.56 ≈ a one-octave bandwidth).
    pub sigma_ratio: f32,
    /// Spatial aspect ratio γ of the envelope.
    pub aspect: f32,
}

impl Default for GaborBank {
    /// 4 wavelengths (3, 5, 8, 12 px) × 8 orientations = the seed's 32 responses.
    fn default() -> Self {
        Self {
            wavelengths: vec![3.0, 5.0, 8.0, 12.0],
            orientations: 8,
            sigma_ratio: 0.56,
            aspect: 0.5,
        }
    }
}

/// One complex kernel, `(2·radius + 1)²` taps in row-major order (row = v, column = u).
#[derive(Clone, Debug, PartialEq)]
pub struct GaborKernel {
    /// Half-width of the square support.
    pub radius: usize,
    /// Real part (zero-mean).
    pub re: Vec<f32>,
    /// Imaginary part.
    pub im: Vec<f32>,
}

impl GaborBank {
    /// Number of responses (wavelengths × orientations).
    pub fn len(&self) -> usize {
        self.wavelengths.len() * self.orientations
    }

    /// True for a bank without filters.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Checks the parameters: at least one filter, finite positive wavelengths ≥ 2 px and
    /// ratios, supports of at most 64 px radius.
    pub fn validate(&self) -> Result<()> {
        let bad = |msg: String| Err(Error::Invalid(format!("Gabor bank: {msg}")));
        if self.is_empty() {
            return bad("needs at least one wavelength and one orientation".into());
        }
        if !self.sigma_ratio.is_finite()
            || self.sigma_ratio <= 0.0
            || !self.aspect.is_finite()
            || self.aspect <= 0.0
        {
            return bad(format!(
                "sigma_ratio {} and aspect {} must be finite and positive",
                self.sigma_ratio, self.aspect
            ));
        }
        for &l in &self.wavelengths {
            if !(l.is_finite() && l >= 2.0) {
                return bad(format!("wavelength {l} must be finite and at least 2 px"));
            }
            if self.radius(l) > 64 {
                return bad(format!("wavelength {l} gives a support wider than 64 px"));
            }
        }
        Ok(())
    }

    fn radius(&self, wavelength: f32) -> usize {
        (3.0 * self.sigma_ratio * wavelength).ceil() as usize
    }

    /// Response names, wavelength-major: `gabor_l3_o0` … (λ in px, orientation index).
    pub fn names(&self) -> Vec<String> {
        let mut out = Vec::with_capacity(self.len());
        for &l in &self.wavelengths {
            for o in 0..self.orientations {
                out.push(format!("gabor_l{l}_o{o}"));
            }
        }
        out
    }

    /// The kernels, in the order of [`GaborBank::names`].
    pub fn kernels(&self) -> Vec<GaborKernel> {
        let mut out = Vec::with_capacity(self.len());
        for &lambda in &self.wavelengths {
            let sigma = self.sigma_ratio * lambda;
            let r = self.radius(lambda) as i64;
            for o in 0..self.orientations {
                let theta = std::f32::consts::PI * o as f32 / self.orientations as f32;
                let (s, c) = theta.sin_cos();
                let side = (2 * r + 1) as usize;
                let (mut env, mut re, mut im) = (
                    Vec::with_capacity(side * side),
                    Vec::with_capacity(side * side),
                    Vec::with_capacity(side * side),
                );
                for v in -r..=r {
                    for u in -r..=r {
                        let (u, v) = (u as f32, v as f32);
                        let up = u * c + v * s;
                        let vp = -u * s + v * c;
                        let e = (-(up * up + self.aspect * self.aspect * vp * vp)
                            / (2.0 * sigma * sigma))
                            .exp();
                        let phase = 2.0 * std::f32::consts::PI * up / lambda;
                        env.push(e);
                        re.push(e * phase.cos());
                        im.push(e * phase.sin());
                    }
                }
                let env_sum: f32 = env.iter().sum();
                let dc = re.iter().sum::<f32>() / env_sum;
                for ((r, i), e) in re.iter_mut().zip(im.iter_mut()).zip(&env) {
                    *r = (*r - dc * e) / env_sum;
                    *i /= env_sum;
                }
                out.push(GaborKernel {
                    radius: r as usize,
                    re,
                    im,
                });
            }
        }
        out
    }
}

/// Responses of every kernel of `bank` ([`GaborBank::kernels`]) on the `width × height` grey
/// image `grey` (row-major): one `width × height` plane per kernel. CPU twin of
/// `shaders/gabor.wgsl`, computed by FFT convolution ([`GaborFft`], the plan for this bank and
/// size reused across calls; equal to the direct taps up to rounding).
pub fn filter_cpu(grey: &[f32], width: usize, height: usize, bank: &GaborBank) -> Vec<Vec<f32>> {
    GaborFft::shared(bank, width, height).filter(grey)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tensor::Tensor;

    /// The definition: direct taps with clamp-to-edge addressing (the GPU kernel's way).
    fn filter_direct(
        grey: &[f32],
        width: usize,
        height: usize,
        kernels: &[GaborKernel],
    ) -> Vec<Vec<f32>> {
        assert_eq!(grey.len(), width * height, "grey plane is width × height");
        kernels
            .iter()
            .map(|k| {
                let mut out = vec![0.0f32; width * height];
                out.chunks_mut(width.max(1))
                    .enumerate()
                    .for_each(|(y, row)| filter_row(grey, width, height, k, y, row));
                out
            })
            .collect()
    }

    fn filter_row(
        grey: &[f32],
        width: usize,
        height: usize,
        k: &GaborKernel,
        y: usize,
        row: &mut [f32],
    ) {
        let r = k.radius as i64;
        let side = 2 * k.radius + 1;
        let clamp = |v: i64, n: usize| v.clamp(0, n as i64 - 1) as usize;
        for (x, out) in row.iter_mut().enumerate() {
            let (mut sr, mut si) = (0.0f32, 0.0f32);
            for dv in -r..=r {
                let src = &grey[clamp(y as i64 + dv, height) * width..][..width];
                let taps = ((dv + r) as usize) * side;
                let (kr, ki) = (&k.re[taps..taps + side], &k.im[taps..taps + side]);
                for (j, du) in (-r..=r).enumerate() {
                    let p = src[clamp(x as i64 + du, width)];
                    sr += kr[j] * p;
                    si += ki[j] * p;
                }
            }
            *out = (sr * sr + si * si).sqrt();
        }
    }

    #[test]
    fn fft_filtering_matches_the_direct_taps() {
        let small = GaborBank {
            wavelengths: vec![2.0, 6.5],
            orientations: 3,
            ..GaborBank::default()
        };
        // Odd and prime sizes, and images smaller than the radius (21 px at λ = 12) so the
        // padding replicates a few pixels many times.
        let cases = [(37usize, 23usize), (5, 3), (1, 1), (3, 41), (61, 45)];
        for (i, (w, h)) in cases.into_iter().enumerate() {
            let grey = Tensor::random([1, 1, h, w], 40 + i as u64, 0.0, 1.0).into_data();
            let bank = if i % 2 == 1 {
                small.clone()
            } else {
                GaborBank::default()
            };
            let fast = filter_cpu(&grey, w, h, &bank);
            let direct = filter_direct(&grey, w, h, &bank.kernels());
            assert_eq!(fast.len(), direct.len());
            for (f, (a, b)) in fast.iter().zip(&direct).enumerate() {
                assert_eq!(a.len(), w * h);
                for (p, (a, b)) in a.iter().zip(b).enumerate() {
                    // Measured: at most 1.4e-7 (responses are O(1) on a [0, 1] image).
                    assert!(
                        (a - b).abs() <= 1e-6,
                        "{w}×{h} filter {f} pixel {p}: fft {a} direct {b}"
                    );
                }
            }
        }
    }

    #[test]
    fn default_bank_has_the_seeds_32_responses() {
        let b = GaborBank::default();
        b.validate().unwrap();
        assert_eq!(b.len(), 32);
        assert_eq!(b.names().len(), 32);
        assert_eq!(b.kernels().len(), 32);
    }

    #[test]
    fn flat_image_responds_zero_and_stripes_pick_their_orientation() {
        let b = GaborBank {
            wavelengths: vec![6.0],
            orientations: 4,
            ..GaborBank::default()
        };
        let (w, h) = (40, 40);
        let flat = vec![0.7f32; w * h];
        for plane in filter_cpu(&flat, w, h, &b) {
            assert!(
                plane.iter().all(|v| v.abs() < 1e-5),
                "flat response {:?}",
                plane[0]
            );
        }
        // Vertical stripes vary along x: the θ = 0 filter (u' = u) responds most.
        let stripes: Vec<f32> = (0..w * h)
            .map(|i| 0.5 + 0.5 * (2.0 * std::f32::consts::PI * (i % w) as f32 / 6.0).sin())
            .collect();
        let r = filter_cpu(&stripes, w, h, &b);
        let centre = 20 * w + 20;
        let best = (0..4)
            .max_by(|&a, &b| r[a][centre].total_cmp(&r[b][centre]))
            .unwrap();
        assert_eq!(
            best,
            0,
            "responses {:?}",
            (0..4).map(|o| r[o][centre]).collect::<Vec<_>>()
        );
        assert!(r[0][centre] > 10.0 * r[2][centre]);
    }

    #[test]
    fn bad_banks_are_refused() {
        let mut b = GaborBank {
            wavelengths: vec![1.0],
            ..GaborBank::default()
        };
        assert!(b.validate().unwrap_err().to_string().contains("at least 2"));
        b.wavelengths = vec![];
        assert!(b.validate().is_err());
        let b = GaborBank {
            sigma_ratio: f32::NAN,
            ..GaborBank::default()
        };
        assert!(b.validate().is_err());
    }
}
