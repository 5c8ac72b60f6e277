//! The binary Lovász hinge loss (Berman et al. 2018; GMNet's semantic loss in seed 001 §4.1.4)
//! against the reference `lovasz_losses.py` on fixed inputs (value and autograd gradient), its
//! gradient against finite differences, and the trainer applying it per output through
//! `FitConfig::output_losses` with `FitConfig::output_weights`.
//!
//! tests/data/lovasz_hinge_golden.safetensors was written once by `scripts/golden_lovasz.py`
//! (PyTorch is never needed by the tests), pasted here:
//!
//! ```text
//! """Golden values of the binary Lovász hinge loss (Berman et al. 2018), for tests/lovasz_hinge.rs.
//!
//! `lovasz_grad`, `lovasz_hinge_flat` and `lovasz_hinge(per_image=True)` are restated from the
//! reference `pytorch/lovasz_losses.py` of bermanmaxim/LovaszSoftmax (no `ignore` label); the
//! gradient is PyTorch autograd's through that code (the sort permutation is constant, as there).
//!
//! Inputs: 3 images of 1×5×7 logits (normal, σ = 2, torch seed 0) with Bernoulli(0.4) labels;
//! image 2 has no foreground at all (the `gts = 0` case). Writes
//! tests/data/lovasz_hinge_golden.safetensors with `logits` and `labels` [3, 1, 5, 7], `loss` [1]
//! and `grad` [3, 1, 5, 7] (∂loss/∂logits).
//!
//! Run: python scripts/golden_lovasz.py  (needs torch, safetensors).
//! """
//! import torch
//! import torch.nn.functional as F
//! from safetensors.torch import save_file
//!
//!
//! def lovasz_grad(gt_sorted):
//!     p = len(gt_sorted)
//!     gts = gt_sorted.sum()
//!     intersection = gts - gt_sorted.float().cumsum(0)
//!     union = gts + (1 - gt_sorted).float().cumsum(0)
//!     jaccard = 1.0 - intersection / union
//!     if p > 1:
//!         jaccard[1:p] = jaccard[1:p] - jaccard[0:-1]
//!     return jaccard
//!
//!
//! def lovasz_hinge_flat(logits, labels):
//!     if len(labels) == 0:
//!         return logits.sum() * 0.0
//!     signs = 2.0 * labels.float() - 1.0
//!     errors = 1.0 - logits * signs
//!     errors_sorted, perm = torch.sort(errors, dim=0, descending=True)
//!     gt_sorted = labels[perm]
//!     grad = lovasz_grad(gt_sorted)
//!     return torch.dot(F.relu(errors_sorted), grad)
//!
//!
//! def lovasz_hinge(logits, labels):
//!     """per_image=True: the mean over images of the flat loss."""
//!     losses = [lovasz_hinge_flat(lg.reshape(-1), lb.reshape(-1)) for lg, lb in zip(logits, labels)]
//!     return torch.stack(losses).mean()
//!
//!
//! def main():
//!     torch.manual_seed(0)
//!     logits = (2.0 * torch.randn(3, 1, 5, 7, dtype=torch.float32)).requires_grad_(True)
//!     labels = (torch.rand(3, 1, 5, 7, dtype=torch.float32) < 0.4).float()
//!     labels[2] = 0.0
//!     loss = lovasz_hinge(logits, labels)
//!     loss.backward()
//!     save_file(
//!         {
//!             "logits": logits.detach().float().contiguous(),
//!             "labels": labels.float().contiguous(),
//!             "loss": loss.detach().float().reshape(1),
//!             "grad": logits.grad.float().contiguous(),
//!         },
//!         "tests/data/lovasz_hinge_golden.safetensors",
//!     )
//!     print("loss", loss.item())
//!
//!
//! if __name__ == "__main__":
//!     main()
//! ```

use fusionseg::nn::graph::{Activation, Conv2d, Graph, Op};
use fusionseg::nn::weights::decode_tensor;
use fusionseg::train::augment::AugmentConfig;
use fusionseg::train::data::{Dataset, Sample};
use fusionseg::train::fit::{fit, FitConfig, FitIo, Objective, OutputLoss};
use fusionseg::train::loss::{bce_with_logits, lovasz_hinge};
use fusionseg::train::optim::{MultiStepLr, OptimizerKind};
use fusionseg::train::{forward, ForwardOptions};
use fusionseg::Tensor;
use safetensors::SafeTensors;

fn golden() -> (Tensor, Tensor, f32, Vec<f32>) {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/data/lovasz_hinge_golden.safetensors"
    );
    let bytes = std::fs::read(path).unwrap();
    let st = SafeTensors::deserialize(&bytes).unwrap();
    let get = |name: &str| decode_tensor(&st.tensor(name).unwrap(), None).unwrap();
    let shape = [3, 1, 5, 7];
    (
        Tensor::new(shape, get("logits")).unwrap(),
        Tensor::new(shape, get("labels")).unwrap(),
        get("loss")[0],
        get("grad"),
    )
}

#[test]
fn lovasz_hinge_matches_the_reference_value_and_gradient() {
    let (logits, labels, want_loss, want_grad) = golden();
    assert!(
        labels.plane(2, 0).iter().all(|&v| v == 0.0),
        "image 2 is the no-foreground case"
    );
    let (loss, grad) = lovasz_hinge(&logits, &labels).unwrap();
    assert!(
        (loss - want_loss).abs() <= 1e-5 * want_loss.abs().max(1.0),
        "loss {loss} vs reference {want_loss}"
    );
    for (i, (g, w)) in grad.data().iter().zip(&want_grad).enumerate() {
        assert!((g - w).abs() <= 1e-6, "grad[{i}]: {g} vs reference {w}");
    }
    assert!(want_grad.iter().any(|&g| g != 0.0));
}

#[test]
fn lovasz_hinge_gradient_matches_finite_differences() {
    // Random logits keep the errors apart (no ties) and away from the hinge at 0 by more
    // than the step, where the loss is linear in each logit.
    let logits = Tensor::random([2, 1, 4, 5], 11, -2.0, 2.0);
    let labels = Tensor::new(
        logits.shape(),
        Tensor::random(logits.shape(), 12, 0.0, 1.0)
            .data()
            .iter()
            .map(|v| (*v > 0.6) as u8 as f32)
            .collect(),
    )
    .unwrap();
    let (_, grad) = lovasz_hinge(&logits, &labels).unwrap();
    let eps = 2e-3f32;
    let loss_at = |i: usize, d: f32| {
        let mut x = logits.clone();
        x.data_mut()[i] += d;
        lovasz_hinge(&x, &labels).unwrap().0 as f64
    };
    for i in 0..logits.len() {
        let numeric = (loss_at(i, eps) - loss_at(i, -eps)) / (2.0 * eps as f64);
        let g = grad.data()[i] as f64;
        assert!(
            (g - numeric).abs() < 2e-4,
            "grad[{i}]: analytic {g} vs finite difference {numeric}"
        );
    }
}

fn head(seed: u64) -> Op {
    Op::Conv2d(Conv2d {
        weight: Tensor::random([1, 2, 3, 3], seed, -0.4, 0.4),
        bias: Some(vec![0.1]),
        stride: 1,
        padding: 1,
        groups: 1,
        dilation: 1,
        activation: Activation::None,
    })
}

#[test]
fn fit_applies_each_outputs_loss_and_weight() {
    // Two 1-logit heads on one input: output 0 trains with the Lovász hinge at 0.4, output 1
    // with the objective's BCE at 0.3 (GMNet's semantic and binary losses, seed 001 §4.1.4).
    let mut g = Graph::new();
    let x = g.input("x", 2);
    let semantic = g.push("semantic", head(1), vec![x]);
    let binary = g.push("binary", head(2), vec![x]);
    g.output(semantic);
    g.output(binary);
    let samples: Vec<Sample> = (0..4)
        .map(|i| Sample {
            inputs: vec![Tensor::random([1, 2, 6, 5], 20 + i, -1.0, 1.0)],
            target: Tensor::new(
                [1, 1, 6, 5],
                (0..30)
                    .map(|p| (p + i as usize).is_multiple_of(3) as u8 as f32)
                    .collect(),
            )
            .unwrap(),
            group: i as usize,
        })
        .collect();
    let data = Dataset::new("two-heads", samples, true).unwrap();
    let cfg = FitConfig {
        task: "two-heads".into(),
        epochs: 1,
        batch_size: 4,
        schedule: MultiStepLr {
            base: 1e-3,
            milestones: vec![],
            gamma: 0.1,
        },
        optimizer: OptimizerKind::Adam {
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
        },
        augment: AugmentConfig::none(),
        objective: Objective::BceLogits { threshold: 0.5 },
        frozen: vec![],
        max_norm: None,
        seed: 3,
        output_weights: vec![0.4, 0.3],
        output_losses: vec![OutputLoss::LovaszHinge],
    };
    // One step over the whole set: the recorded training loss is the loss before the update.
    let out = fit(g.clone(), &data, None, &cfg, &FitIo::default()).unwrap();
    let recorded = out.progress.history[0].train_loss;

    let idx: Vec<usize> = (0..4).collect();
    let (inputs, target) = data.batch(&idx, None);
    let refs: Vec<&Tensor> = inputs.iter().collect();
    let tape = forward(&mut g, &refs, &ForwardOptions::eval()).unwrap();
    let lovasz = lovasz_hinge(&tape.values[semantic], &target).unwrap().0;
    let bce = bce_with_logits(&tape.values[binary], &target).unwrap().0;
    let want = 0.4 * lovasz as f64 + 0.3 * bce as f64;
    assert!(
        (recorded - want).abs() < 1e-5,
        "recorded loss {recorded} vs 0.4·Lovász {lovasz} + 0.3·BCE {bce} = {want}"
    );
    // The per-output kinds matter: BCE on both outputs gives another value.
    let both_bce =
        0.4 * bce_with_logits(&tape.values[semantic], &target).unwrap().0 as f64 + 0.3 * bce as f64;
    assert!((recorded - both_bce).abs() > 1e-3);
}
