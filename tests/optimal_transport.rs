//! SuperGlue's optimal-transport op (`Op::OptimalTransport`: score matrix, dustbins, log-space
//! Sinkhorn; `shaders/sinkhorn.wgsl` and its CPU twin) against an f64 restatement of the
//! reference `log_optimal_transport`, GPU vs CPU parity on odd-sized random token sets with
//! every GPU buffer poisoned with NaN first, and the trainer's refusal (the op has no backward).
//!
//! Without an adapter the GPU test prints a skip message and passes, unless
//! `FUSIONSEG_REQUIRE_GPU` is set (CI installs lavapipe, so it runs there).

use fusionseg::backend::cpu::optimal_transport::optimal_transport;
use fusionseg::backend::cpu::CpuBackend;
use fusionseg::backend::{Backend, Plan};
use fusionseg::nn::graph::{Graph, Op, OptimalTransport};
use fusionseg::train::{forward, ForwardOptions};
use fusionseg::{Shape, Tensor};

mod common;
use common::backends::Tolerance;
use common::gpu;

/// The CPU twin against the f64 reference after up to 100 log-domain Sinkhorn iterations
/// (`CASES`), each adding its rounding: 10× [`Tolerance::CPU`]'s absolute part.
const TWIN_VS_REFERENCE: Tolerance = Tolerance {
    atol: 1e-4,
    rtol: 1e-4,
    peak: 0.0,
};

fn logsumexp(v: impl Iterator<Item = f64> + Clone) -> f64 {
    let m = v.clone().fold(f64::NEG_INFINITY, f64::max);
    m + v.map(|x| (x - m).exp()).sum::<f64>().ln()
}

/// `log_optimal_transport(einsum('bdn,bdm->bnm', a, b) / D**.5, bin_score, iters)` in f64.
fn reference(a: &Tensor, b: &Tensor, bin: f64, iters: usize) -> Vec<f64> {
    let ([batch, d, h, w], sb) = (a.shape(), b.shape());
    let (m, n) = (h * w, sb[2] * sb[3]);
    let (rows, cols) = (m + 1, n + 1);
    let mut out = Vec::new();
    for img in 0..batch {
        let at = |c: usize, i: usize| a.data()[(img * d + c) * m + i] as f64;
        let bt = |c: usize, j: usize| b.data()[(img * d + c) * n + j] as f64;
        let mut z = vec![bin; rows * cols];
        for i in 0..m {
            for j in 0..n {
                z[i * cols + j] =
                    (0..d).map(|c| at(c, i) * bt(c, j)).sum::<f64>() / (d as f64).sqrt();
            }
        }
        let norm = -((m + n) as f64).ln();
        let log_mu: Vec<f64> = (0..rows)
            .map(|i| if i < m { norm } else { (n as f64).ln() + norm })
            .collect();
        let log_nu: Vec<f64> = (0..cols)
            .map(|j| if j < n { norm } else { (m as f64).ln() + norm })
            .collect();
        let (mut u, mut v) = (vec![0.0; rows], vec![0.0; cols]);
        for _ in 0..iters {
            for i in 0..rows {
                u[i] = log_mu[i] - logsumexp((0..cols).map(|j| z[i * cols + j] + v[j]));
            }
            for j in 0..cols {
                let uu = &u;
                v[j] = log_nu[j] - logsumexp((0..rows).map(|i| z[i * cols + j] + uu[i]));
            }
        }
        for i in 0..rows {
            for j in 0..cols {
                out.push(z[i * cols + j] + u[i] + v[j] - norm);
            }
        }
    }
    out
}

fn ot(bin_score: f32, iterations: usize) -> OptimalTransport {
    OptimalTransport {
        bin_score,
        iterations,
    }
}

fn graph(o: &OptimalTransport, d: usize) -> Graph {
    let mut g = Graph::new();
    let a = g.input("a", d);
    let b = g.input("b", d);
    let y = g.push("ot", Op::OptimalTransport(o.clone()), vec![a, b]);
    g.output(y);
    g
}

/// Batch, descriptor size, token grids of both sets, bin score, iterations.
type Case = (usize, usize, [usize; 2], [usize; 2], f32, usize);

/// Odd shapes, no iterations up to 100.
const CASES: [Case; 4] = [
    (1, 5, [3, 7], [1, 13], 1.0, 37),
    (2, 3, [1, 9], [2, 5], -0.4, 100),
    (1, 7, [1, 1], [1, 6], 0.3, 0),
    (1, 33, [1, 70], [1, 81], 2.2, 20),
];

#[test]
fn cpu_twin_matches_the_f64_reference() {
    for (k, &(n, d, ha, hb, bin, iters)) in CASES.iter().enumerate() {
        let a = Tensor::random([n, d, ha[0], ha[1]], 10 + k as u64, -1.0, 1.0);
        let b = Tensor::random([n, d, hb[0], hb[1]], 20 + k as u64, -1.0, 1.0);
        let got = optimal_transport(&a, &b, &ot(bin, iters)).unwrap();
        let (m, nn) = (ha[0] * ha[1], hb[0] * hb[1]);
        assert_eq!(got.shape(), [n, 1, m + 1, nn + 1]);
        let want: Vec<f32> = reference(&a, &b, bin as f64, iters)
            .iter()
            .map(|&v| v as f32)
            .collect();
        TWIN_VS_REFERENCE.assert_close(&format!("ot case {k}"), &got.shape(), got.data(), &want);
    }
}

#[test]
fn sinkhorn_converges_to_the_marginals() {
    // After many iterations every real row and column of exp(Z) (Z − log_norm undone) sums
    // to one, the dustbin row to N and the dustbin column to M.
    let (m, n) = (11, 8);
    let a = Tensor::random([1, 4, 1, m], 3, -1.0, 1.0);
    let b = Tensor::random([1, 4, 1, n], 4, -1.0, 1.0);
    let z = optimal_transport(&a, &b, &ot(0.5, 500)).unwrap();
    let p = |i: usize, j: usize| (z.data()[i * (n + 1) + j] as f64).exp();
    for j in 0..=n {
        let col: f64 = (0..=m).map(|i| p(i, j)).sum();
        let want = if j < n { 1.0 } else { m as f64 };
        assert!((col - want).abs() < 1e-4, "column {j}: {col} vs {want}");
    }
    for i in 0..=m {
        let row: f64 = (0..=n).map(|j| p(i, j)).sum();
        let want = if i < m { 1.0 } else { n as f64 };
        assert!((row - want).abs() < 1e-3, "row {i}: {row} vs {want}");
    }
}

#[test]
fn gpu_matches_cpu_with_poisoned_buffers() {
    let Some(gpu) = gpu("optimal transport parity") else {
        return;
    };
    for (k, &(n, d, ha, hb, bin, iters)) in CASES.iter().enumerate() {
        let a = Tensor::random([n, d, ha[0], ha[1]], 30 + k as u64, -1.5, 1.5);
        let b = Tensor::random([n, d, hb[0], hb[1]], 40 + k as u64, -1.5, 1.5);
        let g = graph(&ot(bin, iters), d);
        let shapes: Vec<Shape> = vec![a.shape(), b.shape()];
        let want = CpuBackend::new()
            .compile(&g, &shapes)
            .unwrap()
            .run(&[&a, &b])
            .unwrap();
        let mut plan = gpu.compile_gpu(&g, &shapes).unwrap();
        assert_eq!(plan.dispatch_count(), 2 + 2 * iters);
        plan.poison(f32::NAN);
        let got = plan.run(&[&a, &b]).unwrap();
        Tolerance::GPU_PARITY.assert_close(
            &format!("ot gpu case {k}"),
            &got[0].shape(),
            got[0].data(),
            want[0].data(),
        );
    }
}

#[test]
fn bad_shapes_and_training_are_clear_errors() {
    let a = Tensor::zeros([1, 4, 1, 5]);
    let e = optimal_transport(&a, &Tensor::zeros([1, 3, 1, 5]), &ot(1.0, 3)).unwrap_err();
    assert!(e.to_string().contains("one descriptor size"), "{e}");
    let e = optimal_transport(&a, &a, &ot(f32::NAN, 3)).unwrap_err();
    assert!(e.to_string().contains("bin score NaN is not finite"), "{e}");
    let mut g = graph(&ot(1.0, 3), 4);
    let Err(e) = forward(&mut g, &[&a, &a], &ForwardOptions::train(1)) else {
        panic!("the trainer ran an inference-only op");
    };
    assert!(e.to_string().contains("'ot' is inference-only"), "{e}");
}
