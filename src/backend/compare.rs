//! Tolerance comparison used by every parity test (CPU vs reference, GPU vs CPU).

use crate::tensor::Shape;

/// Checks `|got − want| ≤ atol + rtol·|want|` element-wise over tensors of shape `shape`
/// (NCHW); a NaN (or infinity mismatch) in either fails. On failure the message names `op`,
/// the shape, the number of failing elements, and the worst element's `(n, c, y, x)` index
/// with both values.
pub fn compare(
    op: &str,
    shape: &Shape,
    got: &[f32],
    want: &[f32],
    atol: f32,
    rtol: f32,
) -> std::result::Result<(), String> {
    let len: usize = shape.iter().product();
    if got.len() != len || want.len() != len {
        return Err(format!(
            "{op} {shape:?}: length mismatch: got {} values, want {}, shape holds {len}",
            got.len(),
            want.len()
        ));
    }
    let mut failures = 0usize;
    // (excess over tolerance, index); NaN/inf failures rank above any finite excess.
    let mut worst: Option<(f64, usize)> = None;
    for (i, (&g, &w)) in got.iter().zip(want).enumerate() {
        let diff = (g as f64 - w as f64).abs();
        let tol = atol as f64 + rtol as f64 * (w as f64).abs();
        let excess = if g.is_nan() || w.is_nan() {
            f64::INFINITY
        } else if g == w {
            // Equal values (including equal infinities) always pass.
            continue;
        } else if diff.is_nan() || diff.is_infinite() {
            f64::INFINITY
        } else if diff > tol {
            diff - tol
        } else {
            continue;
        };
        failures += 1;
        if worst.is_none_or(|(e, _)| excess > e) {
            worst = Some((excess, i));
        }
    }
    match worst {
        None => Ok(()),
        Some((_, i)) => {
            let [_, c, h, w] = *shape;
            let (x, y, ch, n) = (i % w, (i / w) % h, (i / (w * h)) % c, i / (w * h * c));
            Err(format!(
                "{op} {shape:?}: {failures} of {len} elements outside |got−want| ≤ {atol:e} + \
                 {rtol:e}·|want|; worst at (n,c,y,x) = ({n},{ch},{y},{x}): got {}, want {} \
                 (|diff| {:e})",
                got[i],
                want[i],
                (got[i] as f64 - want[i] as f64).abs()
            ))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn passes_within_tolerance_and_names_the_worst_element() {
        let shape = [1, 2, 2, 3];
        let want: Vec<f32> = (0..12).map(|i| i as f32).collect();
        let mut got = want.clone();
        got[4] += 1e-6;
        assert!(compare("op", &shape, &got, &want, 1e-5, 1e-4).is_ok());
        got[7] += 0.5; // (0,1,0,1)
        got[2] += 0.1;
        let err = compare("myop", &shape, &got, &want, 1e-5, 1e-4).unwrap_err();
        assert!(err.contains("myop [1, 2, 2, 3]"), "{err}");
        assert!(err.contains("2 of 12"), "{err}");
        assert!(err.contains("(0,1,0,1)"), "{err}");
        assert!(err.contains("got 7.5, want 7"), "{err}");
    }

    #[test]
    fn nan_and_length_mismatch_fail() {
        let shape = [1, 1, 1, 2];
        let err = compare("nan", &shape, &[f32::NAN, 1.0], &[0.0, 1.0], 1.0, 1.0).unwrap_err();
        assert!(err.contains("(0,0,0,0)") && err.contains("NaN"), "{err}");
        assert!(compare("nan", &shape, &[0.0, 1.0], &[0.0, f32::NAN], 1.0, 1.0).is_err());
        let err = compare("len", &shape, &[0.0], &[0.0, 1.0], 1.0, 1.0).unwrap_err();
        assert!(err.contains("length mismatch"), "{err}");
    }
}
