//! The channel maximum (`torch.max(x, dim=1, keepdim=True)`, GMNet's LFE, seed 001 §4.1.4):
//! the CPU kernel against a simple f64 reference, the graph rules, and the GPU kernel against
//! the CPU on odd shapes with every GPU buffer poisoned with NaN first (the gradient check is
//! in the trainer's gradcheck tests).
//!
//! Without an adapter the GPU tests print a skip message and pass, unless
//! `FUSIONSEG_REQUIRE_GPU` is set (CI installs lavapipe, so they run there).

use fusionseg::backend::cpu::channel_max::channel_max;
use fusionseg::backend::gpu::GpuBackend;
use fusionseg::nn::graph::{Activation, Conv2d, Graph, Op};
use fusionseg::Tensor;

mod common;
use common::backends::Tolerance;
use common::{assert_gpu_matches_cpu, gpu};

/// `(max, first argmax)` over the channels of every pixel, nested loops in f64.
fn channel_max_ref(x: &Tensor) -> (Vec<f64>, Vec<u32>) {
    let [n, c, h, w] = x.shape();
    let (mut max, mut arg) = (Vec::new(), Vec::new());
    for b in 0..n {
        for p in 0..h * w {
            let (mut m, mut k) = (f64::NEG_INFINITY, 0);
            for ch in 0..c {
                let v = x.data()[(b * c + ch) * h * w + p] as f64;
                if v > m {
                    (m, k) = (v, ch as u32);
                }
            }
            max.push(m);
            arg.push(k);
        }
    }
    (max, arg)
}

#[test]
fn channel_max_matches_f64_reference() {
    for (k, shape) in [[2, 5, 3, 7], [1, 1, 4, 4], [3, 2, 1, 1]]
        .into_iter()
        .enumerate()
    {
        let x = Tensor::random(shape, 500 + k as u64, -2.0, 2.0);
        let (y, arg) = channel_max(&x).unwrap();
        let (want, want_arg) = channel_max_ref(&x);
        Tolerance::EXACT.check_f64("channel_max", &y, [shape[0], 1, shape[2], shape[3]], &want);
        assert_eq!(arg, want_arg, "{shape:?}: argmax channels");
    }
    // Ties go to the first channel, as PyTorch's max(dim=1).
    let tie = Tensor::new([1, 3, 1, 2], vec![1.0, 0.0, 1.0, 2.0, -1.0, 2.0]).unwrap();
    let (y, arg) = channel_max(&tie).unwrap();
    assert_eq!((y.data(), arg.as_slice()), (&[1.0, 2.0][..], &[0, 1][..]));
}

#[test]
fn channel_max_graph_rules() {
    let mut g = Graph::new();
    let x = g.input("x", 6);
    let m = g.push("max", Op::ChannelMax, vec![x]);
    g.output(m);
    let shapes = g.infer_shapes(&[[2, 6, 5, 3]]).unwrap();
    assert_eq!(shapes[m], [2, 1, 5, 3]);
    assert_eq!(
        Op::ChannelMax.flops(&[[2, 6, 5, 3]], [2, 1, 5, 3]),
        Some(180)
    );
    assert!(Op::ChannelMax.slots().is_empty());
    let e = channel_max(&Tensor::zeros([1, 0, 2, 2]))
        .unwrap_err()
        .to_string();
    assert!(e.contains("zero-sized"), "{e}");
}

/// Runs `graph` on the CPU and on `gpu` (every buffer poisoned first) and compares outputs.
fn parity(what: &str, gpu: &GpuBackend, graph: &Graph, inputs: &[Tensor]) {
    let refs: Vec<&Tensor> = inputs.iter().collect();
    assert_gpu_matches_cpu(what, gpu, graph, &refs, Tolerance::GPU_PARITY);
}

#[test]
fn channel_max_and_lfe_attention_match_cpu_on_gpu() {
    let Some(gpu) = gpu("channel max") else {
        return;
    };
    for (k, shape) in [[2, 3, 7, 9], [1, 1, 5, 3], [3, 37, 5, 3], [1, 4, 67, 31]]
        .into_iter()
        .enumerate()
    {
        let mut g = Graph::new();
        let x = g.input("x", shape[1]);
        let m = g.push("max", Op::ChannelMax, vec![x]);
        g.output(m);
        let input = Tensor::random(shape, 510 + k as u64, -3.0, 2.0);
        parity(&format!("channel_max {shape:?}"), &gpu, &g, &[input]);
    }
    // GMNet's LFE spatial attention: m = conv7×7(max_c(x2)), y = x1·σ(x1 + m) + m.
    let mut g = Graph::new();
    let x1 = g.input("x1", 5);
    let x2 = g.input("x2", 3);
    let mx = g.push("max", Op::ChannelMax, vec![x2]);
    let conv = Conv2d {
        weight: Tensor::random([1, 1, 7, 7], 520, -0.3, 0.3),
        bias: None,
        stride: 1,
        padding: 3,
        groups: 1,
        dilation: 1,
        activation: Activation::None,
    };
    let m = g.push("conv1", Op::Conv2d(conv), vec![mx]);
    let s = g.push("sum", Op::BroadcastAdd, vec![x1, m]);
    let a = g.push("sigmoid", Op::Activation(Activation::Sigmoid), vec![s]);
    let p = g.push("gate", Op::BroadcastMul, vec![x1, a]);
    let y = g.push("out", Op::BroadcastAdd, vec![p, m]);
    g.output(y);
    let inputs = [
        Tensor::random([2, 5, 11, 13], 521, -1.0, 1.0),
        Tensor::random([2, 3, 11, 13], 522, -1.0, 1.0),
    ];
    parity("lfe spatial attention", &gpu, &g, &inputs);
}
