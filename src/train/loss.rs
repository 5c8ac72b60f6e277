//! Training losses, each returning the loss value and its gradient with respect to the
//! prediction.

use super::zeroed::zeroed;
use crate::error::{Error, Result};
use crate::tensor::Tensor;
use rayon::prelude::*;

/// Elements per partial sum of an element-wise loss: a fixed count (not the thread count), so
/// the loss is the same sum in the same order on every machine and thread count.
const LOSS_CHUNK: usize = 16 * 1024;

/// `Σ_i term(p_i, t_i)` in f64 and `grad_i = ∂term/∂p_i` for element-wise losses: chunks of
/// [`LOSS_CHUNK`] in parallel, their partial sums added in chunk order.
fn elementwise(
    pred: &Tensor,
    target: &Tensor,
    term: impl Fn(f32, f32) -> (f64, f32) + Sync,
) -> (f64, Tensor) {
    let mut grad = zeroed(pred.shape());
    let partials: Vec<f64> = grad
        .data_mut()
        .par_chunks_mut(LOSS_CHUNK)
        .zip(pred.data().par_chunks(LOSS_CHUNK))
        .zip(target.data().par_chunks(LOSS_CHUNK))
        .map(|((g, p), t)| {
            let mut sum = 0.0f64;
            for ((g, &p), &t) in g.iter_mut().zip(p).zip(t) {
                let (v, d) = term(p, t);
                sum += v;
                *g = d;
            }
            sum
        })
        .collect();
    (partials.iter().sum(), grad)
}

fn same_shape(what: &str, pred: &Tensor, target: &Tensor) -> Result<()> {
    if pred.shape() == target.shape() {
        Ok(())
    } else {
        Err(Error::Shape(format!(
            "{what}: prediction {:?} and target {:?} differ in shape",
            pred.shape(),
            target.shape()
        )))
    }
}

/// Squared L2 distance, seed 000 eqs. (2) and (3): `Σ (S − G)²` divided by the number of
/// elements (a constant factor that keeps the learning rate independent of the image size).
/// Returns `(loss, ∂loss/∂pred)`.
pub fn l2(pred: &Tensor, target: &Tensor) -> Result<(f32, Tensor)> {
    same_shape("l2 loss", pred, target)?;
    let n = pred.len() as f64;
    let (sum, grad) = elementwise(pred, target, |p, t| {
        let d = p - t;
        ((d as f64) * (d as f64), (2.0 * d as f64 / n) as f32)
    });
    Ok(((sum / n) as f32, grad))
}

/// Binary cross-entropy with logits (seed 001 §4.1.1), mean over elements, computed stably as
/// `max(x,0) − x·t + log(1 + e^{−|x|})`; the gradient is `(σ(x) − t)/N`.
pub fn bce_with_logits(logits: &Tensor, target: &Tensor) -> Result<(f32, Tensor)> {
    same_shape("bce loss", logits, target)?;
    let n = logits.len() as f64;
    let (sum, grad) = elementwise(logits, target, |x, t| {
        let (x, t) = (x as f64, t as f64);
        (
            x.max(0.0) - x * t + (-x.abs()).exp().ln_1p(),
            ((1.0 / (1.0 + (-x).exp()) - t) / n) as f32,
        )
    });
    Ok(((sum / n) as f32, grad))
}

/// Lovász hinge loss (Berman et al., used for GMNet in seed 001 §4.1.4) on binary logits,
/// averaged over the images of the batch. Returns `(loss, ∂loss/∂logits)` (a subgradient).
pub fn lovasz_hinge(logits: &Tensor, target: &Tensor) -> Result<(f32, Tensor)> {
    same_shape("lovasz hinge", logits, target)?;
    let n = logits.n();
    let per = logits.len() / n.max(1);
    let mut grad = vec![0.0f32; logits.len()];
    let mut total = 0.0f64;
    for b in 0..n {
        let x = &logits.data()[b * per..(b + 1) * per];
        let t = &target.data()[b * per..(b + 1) * per];
        let signs: Vec<f32> = t
            .iter()
            .map(|&v| if v > 0.5 { 1.0 } else { -1.0 })
            .collect();
        let errors: Vec<f32> = x.iter().zip(&signs).map(|(&x, &s)| 1.0 - x * s).collect();
        let mut order: Vec<usize> = (0..per).collect();
        order.sort_by(|&i, &j| errors[j].total_cmp(&errors[i]));
        let gts: f64 = signs.iter().filter(|&&s| s > 0.0).count() as f64;
        // Gradient of the Lovász extension of the Jaccard loss at the sorted errors.
        let (mut inter, mut union) = (gts, gts);
        let mut prev = 0.0f64;
        for &i in &order {
            let fg = signs[i] > 0.0;
            if fg {
                inter -= 1.0;
            } else {
                union += 1.0;
            }
            let jac = 1.0 - inter / union.max(1e-12);
            let g = jac - prev;
            prev = jac;
            if errors[i] > 0.0 {
                total += errors[i] as f64 * g / n as f64;
                grad[b * per + i] = (-(signs[i] as f64) * g / n as f64) as f32;
            }
        }
    }
    Ok((total as f32, Tensor::new(logits.shape(), grad)?))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn numeric(f: impl Fn(&Tensor) -> f32, x: &Tensor, i: usize) -> f32 {
        let eps = 1e-3;
        let (mut a, mut b) = (x.clone(), x.clone());
        a.data_mut()[i] += eps;
        b.data_mut()[i] -= eps;
        (f(&a) - f(&b)) / (2.0 * eps)
    }

    #[test]
    fn l2_and_bce_gradients_match_finite_differences() {
        let x = Tensor::random([2, 1, 3, 5], 1, -2.0, 2.0);
        let t = Tensor::random([2, 1, 3, 5], 2, 0.0, 1.0).into_data();
        let t = Tensor::new(x.shape(), t.iter().map(|v| v.round()).collect()).unwrap();
        let (_, g) = l2(&x, &t).unwrap();
        let (_, gb) = bce_with_logits(&x, &t).unwrap();
        for i in 0..x.len() {
            let n = numeric(|p| l2(p, &t).unwrap().0, &x, i);
            assert!(
                (g.data()[i] - n).abs() < 1e-3,
                "l2[{i}]: {} vs {n}",
                g.data()[i]
            );
            let n = numeric(|p| bce_with_logits(p, &t).unwrap().0, &x, i);
            assert!(
                (gb.data()[i] - n).abs() < 1e-3,
                "bce[{i}]: {} vs {n}",
                gb.data()[i]
            );
        }
    }

    #[test]
    fn bce_is_stable_for_large_logits_and_zero_when_right() {
        let x = Tensor::new([1, 1, 1, 2], vec![80.0, -80.0]).unwrap();
        let t = Tensor::new([1, 1, 1, 2], vec![1.0, 0.0]).unwrap();
        let (l, g) = bce_with_logits(&x, &t).unwrap();
        assert!(l.is_finite() && l < 1e-10 && g.data().iter().all(|v| v.abs() < 1e-10));
    }

    #[test]
    fn lovasz_hinge_is_zero_on_confident_correct_logits_and_positive_otherwise() {
        let t = Tensor::new([1, 1, 1, 4], vec![1.0, 0.0, 1.0, 0.0]).unwrap();
        let good = Tensor::new([1, 1, 1, 4], vec![3.0, -3.0, 2.0, -2.0]).unwrap();
        assert_eq!(lovasz_hinge(&good, &t).unwrap().0, 0.0);
        let bad = Tensor::new([1, 1, 1, 4], vec![-1.0, 1.0, 0.5, 0.0]).unwrap();
        let (l, g) = lovasz_hinge(&bad, &t).unwrap();
        assert!(l > 0.0);
        // Descending along the gradient lowers the loss.
        let step = Tensor::new(
            bad.shape(),
            bad.data()
                .iter()
                .zip(g.data())
                .map(|(x, g)| x - 0.1 * g)
                .collect(),
        )
        .unwrap();
        assert!(lovasz_hinge(&step, &t).unwrap().0 < l);
    }

    #[test]
    fn mismatched_shapes_are_errors() {
        let a = Tensor::zeros([1, 1, 4, 4]);
        let b = Tensor::zeros([1, 1, 4, 5]);
        let e = l2(&a, &b).unwrap_err().to_string();
        assert!(e.contains("[1, 1, 4, 5]"), "{e}");
        assert!(bce_with_logits(&a, &b).is_err() && lovasz_hinge(&a, &b).is_err());
    }
}
