//! The transformer token ops (linear, LayerNorm, GELU, multi-head attention; seed 001
//! §4.1.5) against simple f64 references written here from the PyTorch definitions, and
//! GPU vs CPU parity on odd shapes with every GPU buffer poisoned with NaN first.
//!
//! Without an adapter the GPU tests print a skip message and pass, unless
//! `FUSIONSEG_REQUIRE_GPU` is set (CI installs lavapipe, so they run there).

use fusionseg::backend::cpu::transformer;
use fusionseg::backend::cpu::CpuBackend;
use fusionseg::backend::gpu::GpuBackend;
use fusionseg::backend::Backend;
use fusionseg::nn::graph::{Activation, Conv2d, Graph, LayerNorm, NodeId, Op};
use fusionseg::{Shape, Tensor};

mod common;
use common::backends::Tolerance;
use common::{assert_gpu_matches_cpu, gpu};

/// Asserts that `got` is within [`Tolerance::CPU`] of the f64 reference `want`.
fn close(op: &str, got: &Tensor, want: &[f64]) {
    Tolerance::CPU.check_f64(op, got, got.shape(), want);
}

fn at(s: Shape, n: usize, c: usize, t: usize) -> usize {
    (n * s[1] + c) * s[2] * s[3] + t
}

fn linear(out: usize, inf: usize, seed: u64) -> Conv2d {
    Conv2d {
        weight: Tensor::random([out, inf, 1, 1], seed, -0.5, 0.5),
        bias: Some(Tensor::random([1, 1, 1, out], seed + 1, -0.5, 0.5).into_data()),
        stride: 1,
        padding: 0,
        groups: 1,
        activation: Activation::None,
        dilation: 1,
    }
}

fn layer_norm(c: usize, seed: u64) -> LayerNorm {
    LayerNorm {
        gamma: Tensor::random([1, 1, 1, c], seed, 0.5, 1.5).into_data(),
        beta: Tensor::random([1, 1, 1, c], seed + 1, -0.5, 0.5).into_data(),
        eps: 1e-6,
    }
}

/// `nn.LayerNorm(C)` on the tokens `x.flatten(2).transpose(1, 2)`.
fn layer_norm_ref(x: &Tensor, ln: &LayerNorm) -> Vec<f64> {
    let s = x.shape();
    let [n, c, h, w] = s;
    let mut out = vec![0.0; x.len()];
    for b in 0..n {
        for t in 0..h * w {
            let v: Vec<f64> = (0..c).map(|ch| x.data()[at(s, b, ch, t)] as f64).collect();
            let mean = v.iter().sum::<f64>() / c as f64;
            let var = v.iter().map(|a| (a - mean).powi(2)).sum::<f64>() / c as f64;
            for ch in 0..c {
                out[at(s, b, ch, t)] = (v[ch] - mean) / (var + ln.eps as f64).sqrt()
                    * ln.gamma[ch] as f64
                    + ln.beta[ch] as f64;
            }
        }
    }
    out
}

/// erf by its Maclaurin series (terms until they vanish; |x| ≤ 4 here).
fn erf_series(x: f64) -> f64 {
    let (mut term, mut sum, mut k) = (x, x, 0.0);
    while term.abs() > 1e-17 * sum.abs().max(1e-300) {
        k += 1.0;
        term *= -x * x / k;
        sum += term / (2.0 * k + 1.0);
    }
    2.0 / std::f64::consts::PI.sqrt() * sum
}

/// SegFormer's `Attention` core: `q` reshaped to (B, heads, N, d), `kv` to (2, B, heads, M, d),
/// `softmax(q·kᵀ·d^−½)·v` transposed back to (B, N, C).
fn attention_ref(q: &Tensor, kv: &Tensor, heads: usize) -> Vec<f64> {
    let (qs, ks) = (q.shape(), kv.shape());
    let [n, c, h, w] = qs;
    let (l, s) = (h * w, ks[2] * ks[3]);
    let d = c / heads;
    let scale = (d as f64).powf(-0.5);
    let mut out = vec![0.0; q.len()];
    for b in 0..n {
        for hd in 0..heads {
            for i in 0..l {
                let score: Vec<f64> = (0..s)
                    .map(|j| {
                        (0..d)
                            .map(|e| {
                                q.data()[at(qs, b, hd * d + e, i)] as f64
                                    * kv.data()[at(ks, b, hd * d + e, j)] as f64
                            })
                            .sum::<f64>()
                            * scale
                    })
                    .collect();
                let m = score.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
                let z: f64 = score.iter().map(|v| (v - m).exp()).sum();
                for e in 0..d {
                    out[at(qs, b, hd * d + e, i)] = (0..s)
                        .map(|j| {
                            (score[j] - m).exp() / z
                                * kv.data()[at(ks, b, c + hd * d + e, j)] as f64
                        })
                        .sum();
                }
            }
        }
    }
    out
}

/// CMX's `CrossAttention` core: `ctx = softmax(kᵀ·v·d^−½, dim=-2)`, `out = q·ctx` per head.
fn channel_attention_ref(q: &Tensor, kv: &Tensor, heads: usize) -> Vec<f64> {
    let (qs, ks) = (q.shape(), kv.shape());
    let [n, c, h, w] = qs;
    let (l, s) = (h * w, ks[2] * ks[3]);
    let d = c / heads;
    let scale = (d as f64).powf(-0.5);
    let mut out = vec![0.0; q.len()];
    for b in 0..n {
        for hd in 0..heads {
            let z = |a: usize, e: usize| {
                (0..s)
                    .map(|t| {
                        kv.data()[at(ks, b, hd * d + a, t)] as f64
                            * kv.data()[at(ks, b, c + hd * d + e, t)] as f64
                    })
                    .sum::<f64>()
                    * scale
            };
            for e in 0..d {
                let col: Vec<f64> = (0..d).map(|a| z(a, e)).collect();
                let m = col.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
                let sum: f64 = col.iter().map(|v| (v - m).exp()).sum();
                for t in 0..l {
                    out[at(qs, b, hd * d + e, t)] = (0..d)
                        .map(|a| {
                            q.data()[at(qs, b, hd * d + a, t)] as f64 * (col[a] - m).exp() / sum
                        })
                        .sum();
                }
            }
        }
    }
    out
}

#[test]
fn channel_attention_and_slice_match_f64_references() {
    for (heads, qs, kvs) in [
        (1, [1, 4, 3, 5], [1, 8, 3, 5]),
        (2, [2, 6, 5, 3], [2, 12, 2, 7]),
    ] {
        let q = Tensor::random(qs, 20, -1.5, 1.5);
        let kv = Tensor::random(kvs, 21, -1.5, 1.5);
        let got = transformer::channel_attention(&q, &kv, heads).unwrap();
        close(
            &format!("channel attention {heads} heads {qs:?}"),
            &got,
            &channel_attention_ref(&q, &kv, heads),
        );
    }
    let x = Tensor::random([2, 7, 3, 5], 22, -1.0, 1.0);
    let s = x.shape();
    let got = transformer::slice(&x, 2, 4).unwrap();
    let want: Vec<f64> = (0..2)
        .flat_map(|b| (2..6).flat_map(move |ch| (0..15).map(move |t| (b, ch, t))))
        .map(|(b, ch, t)| x.data()[at(s, b, ch, t)] as f64)
        .collect();
    close("slice 2..6", &got, &want);
    let e = transformer::slice(&x, 5, 3).unwrap_err();
    assert!(e.to_string().contains("outside the 7 channels"), "{e}");
}

#[test]
fn layer_norm_matches_f64_reference() {
    let ln = layer_norm(7, 1);
    let x = Tensor::random([2, 7, 5, 3], 2, -3.0, 2.0);
    close(
        "layer_norm",
        &transformer::layer_norm(&x, &ln).unwrap(),
        &layer_norm_ref(&x, &ln),
    );
    let e = transformer::layer_norm(&Tensor::zeros([1, 6, 2, 2]), &ln).unwrap_err();
    assert!(
        e.to_string()
            .contains("7 channels of γ/β for an input of 6"),
        "{e}"
    );
}

#[test]
fn gelu_matches_the_erf_series() {
    let x = Tensor::random([1, 3, 7, 11], 3, -4.0, 4.0);
    let want: Vec<f64> = x
        .data()
        .iter()
        .map(|&v| {
            let v = v as f64;
            0.5 * v * (1.0 + erf_series(v / 2f64.sqrt()))
        })
        .collect();
    close("gelu", &transformer::gelu_tensor(&x), &want);
}

#[test]
fn attention_matches_f64_reference() {
    for (heads, qs, kvs) in [
        (1, [1, 4, 3, 5], [1, 8, 3, 5]),
        (2, [2, 6, 5, 3], [2, 12, 2, 1]),
        (3, [1, 9, 1, 7], [1, 18, 1, 1]),
    ] {
        let q = Tensor::random(qs, 4, -1.5, 1.5);
        let kv = Tensor::random(kvs, 5, -1.5, 1.5);
        let got = transformer::attention(&q, &kv, heads).unwrap();
        close(
            &format!("attention {heads} heads {qs:?}"),
            &got,
            &attention_ref(&q, &kv, heads),
        );
    }
    let q = Tensor::zeros([1, 6, 2, 2]);
    let e = transformer::attention(&q, &Tensor::zeros([1, 10, 2, 2]), 2).unwrap_err();
    assert!(e.to_string().contains("2·6 channels"), "{e}");
    let e = transformer::attention(&q, &Tensor::zeros([1, 12, 2, 2]), 4).unwrap_err();
    assert!(e.to_string().contains("do not split into 4 heads"), "{e}");
}

#[test]
fn linear_is_nn_linear_per_token() {
    let lin = linear(5, 3, 6);
    let x = Tensor::random([2, 3, 3, 4], 7, -1.0, 1.0);
    let mut g = Graph::new();
    let i = g.input("x", 3);
    let y = g.push("fc", Op::Linear(lin.clone()), vec![i]);
    g.output(y);
    let s = x.shape();
    let mut want = vec![0.0; 2 * 5 * 12];
    for b in 0..2 {
        for t in 0..12 {
            for o in 0..5 {
                want[at([2, 5, 3, 4], b, o, t)] = lin.bias.as_ref().unwrap()[o] as f64
                    + (0..3)
                        .map(|k| {
                            lin.weight.data()[o * 3 + k] as f64 * x.data()[at(s, b, k, t)] as f64
                        })
                        .sum::<f64>();
            }
        }
    }
    let mut plan = CpuBackend::new().compile(&g, &[s]).unwrap();
    close("linear", &plan.run(&[&x]).unwrap()[0], &want);
    let slots = g.nodes[y].op.slots();
    assert_eq!(
        (slots[0].suffix, slots[0].shape.as_slice()),
        ("weight", &[5, 3][..])
    );
    let bad = Conv2d { stride: 2, ..lin };
    let e = Op::Linear(bad).validate().unwrap_err();
    assert!(e.contains("1×1 conv with stride 1"), "{e}");
}

/// Runs `graph` on the CPU and on `gpu` (every GPU buffer poisoned with NaN first) and
/// compares the outputs.
fn parity(op: &str, gpu: &GpuBackend, graph: &Graph, inputs: &[Tensor]) {
    let refs: Vec<&Tensor> = inputs.iter().collect();
    assert_gpu_matches_cpu(op, gpu, graph, &refs, Tolerance::GPU_PARITY);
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
fn token_ops_gpu_matches_cpu() {
    let Some(gpu) = gpu("token ops") else { return };
    let x = Tensor::random([2, 7, 9, 5], 10, -3.0, 3.0);
    parity(
        "gelu",
        &gpu,
        &single(Op::Gelu, &[7]),
        std::slice::from_ref(&x),
    );
    parity(
        "layer_norm",
        &gpu,
        &single(Op::LayerNorm(layer_norm(7, 11)), &[7]),
        std::slice::from_ref(&x),
    );
    parity(
        "linear",
        &gpu,
        &single(Op::Linear(linear(13, 7, 12)), &[7]),
        &[x],
    );
}

#[test]
fn attention_gpu_matches_cpu_across_key_tiles() {
    let Some(gpu) = gpu("attention") else { return };
    // (heads, q shape, kv shape): head sizes 3, 32 and 64 (the MiT and SuperGlue sizes), key
    // counts below, at and across the tile, queries past a workgroup.
    for (heads, qs, kvs) in [
        (2, [2, 6, 5, 3], [2, 12, 2, 1]),
        (1, [1, 32, 9, 11], [1, 64, 9, 11]),
        (2, [1, 128, 7, 13], [1, 256, 3, 11]),
        (5, [1, 160, 3, 3], [1, 320, 3, 3]),
    ] {
        let q = Tensor::random(qs, 13, -1.0, 1.0);
        let kv = Tensor::random(kvs, 14, -1.0, 1.0);
        let g = single(Op::Attention { heads }, &[qs[1], kvs[1]]);
        parity(
            &format!("attention {heads}×{qs:?}/{kvs:?}"),
            &gpu,
            &g,
            &[q, kv],
        );
    }
}

#[test]
fn channel_attention_and_slice_gpu_match_cpu() {
    let Some(gpu) = gpu("channel attention") else {
        return;
    };
    for (heads, qs, kvs) in [
        (2, [2, 6, 5, 3], [2, 12, 2, 7]),
        (5, [1, 160, 7, 9], [1, 320, 7, 9]),
    ] {
        let q = Tensor::random(qs, 23, -1.0, 1.0);
        let kv = Tensor::random(kvs, 24, -1.0, 1.0);
        let g = single(Op::ChannelAttention { heads }, &[qs[1], kvs[1]]);
        parity(
            &format!("channel attention {heads}×{qs:?}"),
            &gpu,
            &g,
            &[q, kv],
        );
    }
    let x = Tensor::random([2, 7, 9, 5], 25, -1.0, 1.0);
    parity(
        "slice 3..7",
        &gpu,
        &single(Op::Slice { start: 3, len: 4 }, &[7]),
        &[x],
    );
}
