//! Deterministic, seekable pseudo-random values: integer hashing (so any pixel's noise can be
//! computed independently, in parallel, in any order) and smooth value noise for textures.

/// SplitMix64 finaliser: a well-mixed 64-bit hash of `x`.
pub fn mix64(mut x: u64) -> u64 {
    x = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
    x = (x ^ (x >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    x = (x ^ (x >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    x ^ (x >> 31)
}

/// Hash of four integers (seed, and e.g. x, y, frame).
pub fn hash4(a: u64, b: u64, c: u64, d: u64) -> u64 {
    mix64(mix64(mix64(mix64(a) ^ b) ^ c) ^ d)
}

/// Uniform value in [0, 1) from a hash.
pub fn unit(h: u64) -> f64 {
    (h >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
}

/// Standard normal value from a hash (Box–Muller on two derived uniforms).
pub fn gauss(h: u64) -> f64 {
    let u1 = unit(h).max(1e-300);
    let u2 = unit(mix64(h ^ 0xD1B5_4A32_D192_ED03));
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

/// Smooth 2-D value noise in [0, 1]: hashed lattice values, quintic interpolation.
pub fn value_noise(seed: u64, x: f64, y: f64) -> f64 {
    let (xf, yf) = (x.floor(), y.floor());
    let (ix, iy) = (xf as i64, yf as i64);
    let (fx, fy) = (x - xf, y - yf);
    let s = |t: f64| t * t * t * (t * (t * 6.0 - 15.0) + 10.0);
    let (sx, sy) = (s(fx), s(fy));
    let v = |dx: i64, dy: i64| unit(hash4(seed, (ix + dx) as u64, (iy + dy) as u64, 0));
    let a = v(0, 0) + (v(1, 0) - v(0, 0)) * sx;
    let b = v(0, 1) + (v(1, 1) - v(0, 1)) * sx;
    a + (b - a) * sy
}

/// Fractal sum of `octaves` value-noise layers (each twice the frequency, `gain` the
/// amplitude of the previous), normalised to [0, 1].
pub fn fbm(seed: u64, x: f64, y: f64, octaves: u32, gain: f64) -> f64 {
    let (mut sum, mut amp, mut norm, mut f) = (0.0, 1.0, 0.0, 1.0);
    for o in 0..octaves {
        sum += amp * value_noise(seed.wrapping_add(o as u64 * 7919), x * f, y * f);
        norm += amp;
        amp *= gain;
        f *= 2.0;
    }
    sum / norm
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hashes_are_deterministic_and_spread() {
        assert_eq!(hash4(1, 2, 3, 4), hash4(1, 2, 3, 4));
        assert_ne!(hash4(1, 2, 3, 4), hash4(1, 2, 3, 5));
        let mean: f64 = (0..10_000).map(|i| unit(mix64(i))).sum::<f64>() / 10_000.0;
        assert!((mean - 0.5).abs() < 0.02);
        let var: f64 = (0..10_000).map(|i| gauss(mix64(i)).powi(2)).sum::<f64>() / 10_000.0;
        assert!((var - 1.0).abs() < 0.1, "variance {var}");
    }

    #[test]
    fn value_noise_is_continuous_and_bounded() {
        for i in 0..200 {
            let x = i as f64 * 0.037;
            let a = value_noise(9, x, 1.3);
            let b = value_noise(9, x + 1e-4, 1.3);
            assert!((0.0..=1.0).contains(&a));
            assert!((a - b).abs() < 1e-2);
        }
    }
}
