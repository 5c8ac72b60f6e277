//! The gating ops (global average / max pooling, broadcast product / sum): the CPU kernels
//! against a simple f64 reference written here from the PyTorch definitions, and the GPU
//! kernels against the CPU on odd shapes with every GPU buffer poisoned with NaN first.
//!
//! Without an adapter the GPU tests print a skip message and pass, unless
//! `FUSIONSEG_REQUIRE_GPU` is set (CI installs lavapipe, so they run there).

use fusionseg::backend::cpu::gating::{broadcast, global_avg_pool, global_max_pool, BroadcastKind};
use fusionseg::backend::cpu::CpuBackend;
use fusionseg::backend::gpu::GpuBackend;
use fusionseg::backend::Backend;
use fusionseg::nn::graph::{Activation, Conv2d, Graph, NodeId, Op};
use fusionseg::{Shape, Tensor};

mod common;
use common::backends::Tolerance;
use common::{assert_gpu_matches_cpu, gpu};

fn at(t: &Tensor, n: usize, c: usize, y: usize, x: usize) -> f64 {
    let s = t.shape();
    t.data()[((n * s[1] + c) * s[2] + y) * s[3] + x] as f64
}

/// `(mean, max)` of every plane, nested loops in f64.
fn pools_ref(x: &Tensor) -> (Vec<f64>, Vec<f64>) {
    let [n, c, h, w] = x.shape();
    let (mut mean, mut max) = (Vec::new(), Vec::new());
    for b in 0..n {
        for ch in 0..c {
            let mut s = 0.0;
            let mut m = f64::NEG_INFINITY;
            for y in 0..h {
                for xx in 0..w {
                    let v = at(x, b, ch, y, xx);
                    s += v;
                    m = m.max(v);
                }
            }
            mean.push(s / (h * w) as f64);
            max.push(m);
        }
    }
    (mean, max)
}

/// NumPy-style broadcast of `a ∘ b`: an axis of size 1 reads index 0.
fn broadcast_ref(kind: BroadcastKind, a: &Tensor, b: &Tensor) -> (Shape, Vec<f64>) {
    let (sa, sb) = (a.shape(), b.shape());
    let os: Shape = std::array::from_fn(|d| sa[d].max(sb[d]));
    let pick = |s: Shape, d: usize, i: usize| if s[d] == 1 { 0 } else { i };
    let mut out = Vec::new();
    for n in 0..os[0] {
        for c in 0..os[1] {
            for y in 0..os[2] {
                for x in 0..os[3] {
                    let u = at(
                        a,
                        pick(sa, 0, n),
                        pick(sa, 1, c),
                        pick(sa, 2, y),
                        pick(sa, 3, x),
                    );
                    let v = at(
                        b,
                        pick(sb, 0, n),
                        pick(sb, 1, c),
                        pick(sb, 2, y),
                        pick(sb, 3, x),
                    );
                    out.push(match kind {
                        BroadcastKind::Mul => u * v,
                        BroadcastKind::Add => u + v,
                    });
                }
            }
        }
    }
    (os, out)
}

/// (feature map, gate) shape pairs: channel gate, spatial gate, equal shapes, a row gate, a
/// batch-shared gate, and a gate broadcasting on both sides.
const CASES: &[(Shape, Shape)] = &[
    ([2, 5, 7, 9], [2, 5, 1, 1]),
    ([2, 5, 7, 9], [2, 1, 7, 9]),
    ([1, 3, 5, 3], [1, 3, 5, 3]),
    ([2, 3, 5, 7], [1, 1, 5, 1]),
    ([3, 4, 3, 5], [1, 4, 1, 1]),
    ([2, 1, 5, 7], [2, 3, 1, 1]),
];

#[test]
fn global_pools_match_f64_reference() {
    for (k, shape) in [[2, 3, 7, 9], [1, 5, 1, 1], [3, 2, 13, 1], [1, 1, 33, 65]]
        .into_iter()
        .enumerate()
    {
        let x = Tensor::random(shape, 100 + k as u64, -3.0, 2.0);
        let (mean, max) = pools_ref(&x);
        let os = [shape[0], shape[1], 1, 1];
        Tolerance::CPU.check_f64("global_avg_pool", &global_avg_pool(&x).unwrap(), os, &mean);
        Tolerance::CPU.check_f64("global_max_pool", &global_max_pool(&x).unwrap().0, os, &max);
    }
}

#[test]
fn broadcast_ops_match_f64_reference_in_either_order() {
    for (k, &(xs, gs)) in CASES.iter().enumerate() {
        let x = Tensor::random(xs, 200 + k as u64, -2.0, 2.0);
        let g = Tensor::random(gs, 300 + k as u64, -2.0, 2.0);
        for kind in [BroadcastKind::Mul, BroadcastKind::Add] {
            for (a, b) in [(&x, &g), (&g, &x)] {
                let (os, want) = broadcast_ref(kind, a, b);
                let got = broadcast(kind, a, b).unwrap();
                Tolerance::CPU.check_f64(&format!("{kind:?} {xs:?}·{gs:?}"), &got, os, &want);
            }
        }
    }
}

#[test]
fn shapes_that_do_not_broadcast_are_refused_by_the_graph() {
    let mut g = Graph::new();
    let x = g.input("x", 4);
    let s = g.input("s", 3);
    let y = g.push("gate", Op::BroadcastMul, vec![x, s]);
    g.output(y);
    let e = g
        .infer_shapes(&[[1, 4, 5, 5], [1, 3, 1, 1]])
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("broadcast_mul") && e.contains("gate") && e.contains("axis 1"),
        "{e}"
    );
    let e = CpuBackend::new()
        .compile(&g, &[[2, 4, 5, 5], [3, 3, 1, 1]])
        .err()
        .expect("batch sizes 2 and 3 do not broadcast")
        .to_string();
    assert!(e.contains("axis 0"), "{e}");
}

/// Runs `graph` on the CPU and on `gpu` (every buffer poisoned first) and compares outputs.
fn parity(what: &str, gpu: &GpuBackend, graph: &Graph, inputs: &[Tensor]) {
    let refs: Vec<&Tensor> = inputs.iter().collect();
    assert_gpu_matches_cpu(what, gpu, graph, &refs, Tolerance::GPU_PARITY);
}

fn single(op: Op, channels: &[usize]) -> Graph {
    let mut g = Graph::new();
    let ins: Vec<NodeId> = channels
        .iter()
        .enumerate()
        .map(|(i, &c)| g.input(&format!("x{i}"), c))
        .collect();
    let y = g.push("op", op, ins);
    g.output(y);
    g
}

#[test]
fn global_pools_match_cpu_on_gpu() {
    let Some(gpu) = gpu("global pools") else {
        return;
    };
    // Planes smaller than, equal to and much larger than a workgroup; one plane; many planes.
    for (k, shape) in [
        [2, 3, 7, 9],
        [1, 1, 8, 8],
        [1, 2, 1, 1],
        [1, 3, 67, 131],
        [3, 37, 5, 3],
    ]
    .into_iter()
    .enumerate()
    {
        let x = Tensor::random(shape, 400 + k as u64, -3.0, 2.0);
        for op in [Op::GlobalAvgPool, Op::GlobalMaxPool] {
            let what = format!("{} {shape:?}", op.kind());
            parity(
                &what,
                &gpu,
                &single(op, &[shape[1]]),
                std::slice::from_ref(&x),
            );
        }
    }
}

#[test]
fn broadcast_ops_match_cpu_on_gpu() {
    let Some(gpu) = gpu("broadcast") else { return };
    for (k, &(xs, gs)) in CASES.iter().enumerate() {
        let x = Tensor::random(xs, 500 + k as u64, -2.0, 2.0);
        let s = Tensor::random(gs, 600 + k as u64, -2.0, 2.0);
        for op in [Op::BroadcastMul, Op::BroadcastAdd] {
            for gate_first in [false, true] {
                let mut g = Graph::new();
                let xi = g.input("x", xs[1]);
                let si = g.input("s", gs[1]);
                let ins = if gate_first {
                    vec![si, xi]
                } else {
                    vec![xi, si]
                };
                let y = g.push("op", op.clone(), ins);
                g.output(y);
                let what = format!("{} {xs:?}·{gs:?} gate first {gate_first}", op.kind());
                parity(&what, &gpu, &g, &[x.clone(), s.clone()]);
            }
        }
    }
}

#[test]
fn channel_gate_graph_matches_cpu_on_gpu() {
    let Some(gpu) = gpu("channel gate") else {
        return;
    };
    // x · σ(fc(avg(x)) + fc(max(x))), then a spatial gate σ(conv(x)) on the result.
    let fc = |oc: usize, ic: usize, k: usize, seed: u64| {
        Op::Conv2d(Conv2d {
            weight: Tensor::random([oc, ic, k, k], seed, -0.5, 0.5),
            bias: Some(vec![0.1; oc]),
            stride: 1,
            padding: k / 2,
            groups: 1,
            activation: Activation::None,
            dilation: 1,
        })
    };
    let mut g = Graph::new();
    let x = g.input("x", 6);
    let a = g.push("avg", Op::GlobalAvgPool, vec![x]);
    let m = g.push("max", Op::GlobalMaxPool, vec![x]);
    let fa = g.push("fc_a", fc(6, 6, 1, 1), vec![a]);
    let fm = g.push("fc_m", fc(6, 6, 1, 2), vec![m]);
    let s = g.push("sum", Op::BroadcastAdd, vec![fa, fm]);
    let w = g.push("sig", Op::Activation(Activation::Sigmoid), vec![s]);
    let cg = g.push("channel_gate", Op::BroadcastMul, vec![x, w]);
    let sp = g.push("spatial", fc(1, 6, 3, 3), vec![cg]);
    let sw = g.push("sig2", Op::Activation(Activation::Sigmoid), vec![sp]);
    let y = g.push("spatial_gate", Op::BroadcastMul, vec![sw, cg]);
    g.output(y);
    g.output(w);
    parity(
        "channel + spatial gate",
        &gpu,
        &g,
        &[Tensor::random([2, 6, 11, 13], 7, -1.0, 1.0)],
    );
}
