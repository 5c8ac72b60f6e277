//! Spatial zero padding (`Op::ZeroPad2d`, PyTorch `nn.ZeroPad2d`): the CPU kernel against a
//! simple f64 reference, the graph rules, padding + unpadded 1×k / k×1 convs against an f64
//! conv with per-axis padding (GMNet's `DilationConvB`, seed 001 §4.1.4), and the GPU kernel
//! against the CPU on odd shapes with every GPU buffer poisoned with NaN first (the gradient
//! check is in the trainer's gradcheck tests).
//!
//! Without an adapter the GPU test prints a skip message and passes, unless
//! `FUSIONSEG_REQUIRE_GPU` is set (CI installs lavapipe, so it runs there).

use fusionseg::backend::cpu::zero_pad::{zero_pad2d, Pads};
use fusionseg::backend::cpu::CpuBackend;
use fusionseg::backend::gpu::GpuBackend;
use fusionseg::backend::Backend;
use fusionseg::nn::graph::{Activation, Conv2d, Graph, NodeId, Op};
use fusionseg::Tensor;

mod common;
use common::backends::Tolerance;
use common::{assert_gpu_matches_cpu, gpu};

fn pads(left: usize, right: usize, top: usize, bottom: usize) -> Pads {
    Pads {
        left,
        right,
        top,
        bottom,
    }
}

fn op(p: Pads) -> Op {
    Op::ZeroPad2d {
        left: p.left,
        right: p.right,
        top: p.top,
        bottom: p.bottom,
    }
}

/// Input value at a padded position, 0 outside the input.
fn read(x: &Tensor, plane: usize, y: isize, xx: isize) -> f64 {
    let [_, _, h, w] = x.shape();
    if y < 0 || xx < 0 || y >= h as isize || xx >= w as isize {
        return 0.0;
    }
    x.data()[(plane * h + y as usize) * w + xx as usize] as f64
}

#[test]
fn zero_pad2d_matches_f64_reference() {
    for (k, (shape, p)) in [
        ([2, 3, 4, 5], pads(1, 2, 3, 0)),
        ([1, 1, 1, 1], pads(0, 0, 0, 0)),
        ([1, 2, 3, 1], pads(3, 3, 0, 0)),
    ]
    .into_iter()
    .enumerate()
    {
        let x = Tensor::random(shape, 600 + k as u64, -1.0, 1.0);
        let y = zero_pad2d(&x, p).unwrap();
        let [n, c, h, w] = shape;
        let (oh, ow) = (h + p.top + p.bottom, w + p.left + p.right);
        assert_eq!(y.shape(), [n, c, oh, ow]);
        let mut want = Vec::new();
        for plane in 0..n * c {
            for yy in 0..oh {
                for xx in 0..ow {
                    let (sy, sx) = (yy as isize - p.top as isize, xx as isize - p.left as isize);
                    want.push(read(&x, plane, sy, sx) as f32);
                }
            }
        }
        Tolerance::EXACT.assert_close("zero_pad2d", &y.shape(), y.data(), &want);
    }
}

#[test]
fn zero_pad2d_graph_rules() {
    let mut g = Graph::new();
    let x = g.input("x", 3);
    let y = g.push("pad", op(pads(1, 2, 3, 4)), vec![x]);
    g.output(y);
    assert_eq!(g.infer_shapes(&[[2, 3, 5, 6]]).unwrap()[y], [2, 3, 12, 9]);
    let huge = op(pads(usize::MAX, 1, 0, 0));
    let e = huge
        .output_shape(&[[1, 1, 2, 2]], None)
        .unwrap_err()
        .to_string();
    assert!(e.contains("overflows"), "{e}");
    assert!(op(pads(1, 1, 1, 1)).slots().is_empty());
    let e = zero_pad2d(&Tensor::zeros([1, 0, 2, 2]), pads(1, 1, 1, 1))
        .unwrap_err()
        .to_string();
    assert!(e.contains("zero-sized"), "{e}");
}

/// `pad → conv` with `pad` the conv's per-axis padding and the conv unpadded: GMNet's
/// `nn.Conv2d(c, c, (1, k), padding=(0, (k − 1)/2))` then `(k, 1)`, `padding=((k − 1)/2, 0)`.
fn per_axis_conv_graph(c: usize, k: usize, seed: u64) -> (Graph, [Tensor; 2]) {
    let mut g = Graph::new();
    let x = g.input("x", c);
    let mut y: NodeId = x;
    let mut weights = Vec::new();
    for (i, (kh, kw)) in [(1, k), (k, 1)].into_iter().enumerate() {
        let pad = g.push(
            &format!("cov.{i}.pad"),
            op(pads(kw / 2, kw / 2, kh / 2, kh / 2)),
            vec![y],
        );
        let weight = Tensor::random([c, c, kh, kw], seed + i as u64, -0.4, 0.4);
        weights.push(weight.clone());
        let conv = Conv2d {
            weight,
            bias: None,
            stride: 1,
            padding: 0,
            groups: 1,
            dilation: 1,
            activation: Activation::None,
        };
        y = g.push(&format!("cov.{i}.conv"), Op::Conv2d(conv), vec![pad]);
    }
    g.output(y);
    let [a, b]: [Tensor; 2] = weights.try_into().unwrap();
    (g, [a, b])
}

/// Cross-correlation with zero padding `(ph, pw)`, f64, stride 1, no bias.
fn conv_ref(x: &Tensor, wt: &Tensor, ph: usize, pw: usize) -> Tensor {
    let [n, c, h, w] = x.shape();
    let [oc, _, kh, kw] = wt.shape();
    let mut out = Vec::new();
    for b in 0..n {
        for o in 0..oc {
            for y in 0..h {
                for xx in 0..w {
                    let mut s = 0.0f64;
                    for i in 0..c {
                        for ky in 0..kh {
                            for kx in 0..kw {
                                let sy = (y + ky) as isize - ph as isize;
                                let sx = (xx + kx) as isize - pw as isize;
                                let wv = wt.data()[((o * c + i) * kh + ky) * kw + kx] as f64;
                                s += wv * read(x, b * c + i, sy, sx);
                            }
                        }
                    }
                    out.push(s as f32);
                }
            }
        }
    }
    Tensor::new([n, oc, h, w], out).unwrap()
}

#[test]
fn padding_then_unpadded_convs_is_a_per_axis_padded_conv() {
    for k in [3, 5, 7] {
        let (g, [w0, w1]) = per_axis_conv_graph(3, k, 610 + k as u64);
        let x = Tensor::random([2, 3, 6, 9], 620 + k as u64, -1.0, 1.0);
        let got = CpuBackend::new()
            .compile(&g, &[x.shape()])
            .unwrap()
            .run(&[&x])
            .unwrap()
            .remove(0);
        let want = conv_ref(&conv_ref(&x, &w0, 0, k / 2), &w1, k / 2, 0);
        let what = format!("1×{k} then {k}×1");
        Tolerance::CPU.check(&what, &got, want.shape(), want.data());
    }
}

fn parity(what: &str, gpu: &GpuBackend, graph: &Graph, x: &Tensor) {
    assert_gpu_matches_cpu(what, gpu, graph, &[x], Tolerance::GPU_PARITY);
}

#[test]
fn zero_pad2d_matches_cpu_on_gpu() {
    let Some(gpu) = gpu("zero pad") else {
        return;
    };
    for (k, (shape, p)) in [
        ([2, 3, 7, 9], pads(1, 2, 3, 0)),
        ([1, 1, 5, 3], pads(0, 0, 0, 0)),
        ([3, 5, 1, 13], pads(7, 7, 0, 0)),
        ([1, 2, 31, 17], pads(0, 0, 5, 5)),
    ]
    .into_iter()
    .enumerate()
    {
        let mut g = Graph::new();
        let x = g.input("x", shape[1]);
        let y = g.push("pad", op(p), vec![x]);
        g.output(y);
        let input = Tensor::random(shape, 630 + k as u64, -2.0, 2.0);
        parity(&format!("zero_pad2d {shape:?} {p:?}"), &gpu, &g, &input);
    }
    let (g, _) = per_axis_conv_graph(4, 5, 640);
    parity(
        "1×5 then 5×1",
        &gpu,
        &g,
        &Tensor::random([1, 4, 11, 7], 641, -1.0, 1.0),
    );
}
