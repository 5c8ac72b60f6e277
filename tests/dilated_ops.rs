//! The ops SA-Gate's DeepLabV3+ needs (seed 001 §4.1.6): dilated (atrous) convolution and the
//! align-corners bilinear resize. The CPU kernels against simple f64 references written here
//! from the PyTorch definitions (`nn.Conv2d(dilation=d)`, `F.interpolate(mode="bilinear",
//! align_corners=True)`), and the GPU kernels against the CPU on odd shapes with every GPU
//! buffer poisoned with NaN first. Their backward passes are checked by finite differences in
//! `src/train/gradcheck_tests/dilation.rs`.
//!
//! Without an adapter the GPU tests print a skip message and pass, unless
//! `FUSIONSEG_REQUIRE_GPU` is set (CI installs lavapipe, so they run there).

use fusionseg::backend::cpu::ops;
use fusionseg::backend::cpu::CpuBackend;
use fusionseg::backend::gpu::GpuBackend;
use fusionseg::backend::Backend;
use fusionseg::nn::graph::{Activation, Conv2d, Graph, Op, ResizeMode, SizeRef};
use fusionseg::nn::models::receptive_field;
use fusionseg::{Shape, Tensor};

mod common;
use common::backends::Tolerance;
use common::reference::conv2d_ref;
use common::{assert_gpu_matches_cpu, gpu};

/// `(input shape, out channels, groups, kernel, stride, padding, dilation, activation)`:
/// DeepLab's "same" atrous convs, strided and unpadded ones, grouped and depthwise ones, a 1×1
/// (dilation has no effect), a dilation wider than the input, odd sizes throughout.
type Case = (Shape, usize, usize, usize, usize, usize, usize, Activation);
const CASES: &[Case] = &[
    ([2, 3, 13, 11], 5, 1, 3, 1, 2, 2, Activation::None),
    ([1, 4, 17, 9], 6, 1, 3, 1, 6, 6, Activation::Relu),
    (
        [2, 3, 15, 13],
        4,
        1,
        3,
        2,
        3,
        3,
        Activation::LeakyRelu(0.01),
    ),
    ([1, 2, 11, 11], 3, 1, 3, 1, 0, 4, Activation::None),
    ([1, 4, 9, 7], 4, 2, 3, 1, 2, 2, Activation::None),
    ([2, 3, 9, 11], 3, 3, 3, 1, 3, 3, Activation::Sigmoid),
    ([1, 5, 7, 5], 3, 1, 1, 1, 0, 5, Activation::None),
    ([1, 2, 3, 5], 3, 1, 3, 1, 18, 18, Activation::None),
    ([1, 3, 12, 10], 2, 1, 5, 1, 4, 2, Activation::Tanh),
];

fn conv_of(case: &Case, seed: u64) -> Conv2d {
    let &(xs, oc, groups, k, stride, padding, dilation, activation) = case;
    Conv2d {
        weight: Tensor::random([oc, xs[1] / groups, k, k], seed, -0.5, 0.5),
        bias: Some(Tensor::random([1, 1, 1, oc], seed + 1, -0.5, 0.5).into_data()),
        stride,
        padding,
        groups,
        activation,
        dilation,
    }
}

/// PyTorch's align-corners bilinear resize in f64: `src = dst·(in − 1)/(out − 1)` per axis.
fn resize_ref(x: &Tensor, oh: usize, ow: usize) -> Vec<f64> {
    let [n, c, h, w] = x.shape();
    let axis = |d: usize, len_in: usize, len_out: usize| {
        let scale = if len_out > 1 {
            (len_in - 1) as f64 / (len_out - 1) as f64
        } else {
            0.0
        };
        let s = d as f64 * scale;
        let i0 = (s.floor() as usize).min(len_in - 1);
        let i1 = (i0 + 1).min(len_in - 1);
        (i0, i1, s - i0 as f64)
    };
    let mut out = Vec::new();
    for plane in 0..n * c {
        let px = |y: usize, xx: usize| x.data()[(plane * h + y) * w + xx] as f64;
        for oy in 0..oh {
            let (y0, y1, ly) = axis(oy, h, oh);
            for ox in 0..ow {
                let (x0, x1, lx) = axis(ox, w, ow);
                let top = (1.0 - lx) * px(y0, x0) + lx * px(y0, x1);
                let bot = (1.0 - lx) * px(y1, x0) + lx * px(y1, x1);
                out.push((1.0 - ly) * top + ly * bot);
            }
        }
    }
    out
}

fn single(op: Op, channels: usize) -> Graph {
    let mut g = Graph::new();
    let x = g.input("x", channels);
    let y = g.push("op", op, vec![x]);
    g.output(y);
    g
}

/// (input, output size) pairs of the resize: up, down, mixed, one-pixel input and output.
const RESIZES: &[(Shape, (usize, usize))] = &[
    ([2, 3, 5, 7], (17, 23)),
    ([1, 2, 13, 11], (4, 5)),
    ([1, 1, 9, 4], (3, 13)),
    ([2, 2, 1, 3], (5, 1)),
    ([1, 3, 4, 4], (1, 1)),
    ([1, 2, 33, 41], (129, 161)),
];

#[test]
fn dilated_conv_matches_f64_reference_on_the_cpu() {
    for (k, case) in CASES.iter().enumerate() {
        let x = Tensor::random(case.0, 10 + k as u64, -1.0, 1.0);
        let c = conv_of(case, 100 + k as u64);
        let (os, want) = conv2d_ref(&x, &c);
        let what = format!("dilated conv case {k} {:?} d {}", case.0, c.dilation);
        Tolerance::CPU.check_f64(&what, &ops::conv2d(&x, &c).unwrap(), os, &want);
        // The compiled plan takes the same route (with its own scratch and fusion passes).
        let out = CpuBackend::new()
            .compile(&single(Op::Conv2d(c.clone()), case.0[1]), &[case.0])
            .unwrap()
            .run(&[&x])
            .unwrap();
        Tolerance::CPU.check_f64(&format!("{what} (plan)"), &out[0], os, &want);
    }
}

#[test]
fn dilated_kernel_span_sets_the_output_size_and_is_refused_when_too_wide() {
    let mut c = conv_of(&CASES[0], 1);
    c.padding = 0;
    c.dilation = 6;
    // 3×3 at dilation 6 spans 13 pixels: a 13×13 input gives one output pixel, 12×12 none.
    assert_eq!(c.output_shape([1, 3, 13, 15]).unwrap(), [1, 5, 1, 3]);
    let e = c.output_shape([1, 3, 12, 15]).unwrap_err().to_string();
    assert!(e.contains("13×13") && e.contains("dilation 6"), "{e}");
    c.dilation = 0;
    let e = Op::Conv2d(c.clone()).validate().unwrap_err();
    assert!(e.contains("dilation 0"), "{e}");
    // The receptive field counts the span: two 3×3 convs at dilation 2 see 1 + 4 + 4 = 9.
    let mut g = Graph::new();
    let x = g.input("x", 3);
    c.dilation = 2;
    c.padding = 2;
    let a = g.push("a", Op::Conv2d(c.clone()), vec![x]);
    let mut c2 = conv_of(&CASES[0], 2);
    c2.weight = Tensor::random([5, 5, 3, 3], 3, -0.5, 0.5);
    c2.dilation = 2;
    c2.padding = 2;
    let b = g.push("b", Op::Conv2d(c2), vec![a]);
    g.output(b);
    assert_eq!(
        receptive_field(&g, b, &[[1, 3, 32, 32]]).unwrap(),
        (9.0, 9.0)
    );
}

#[test]
fn align_corners_resize_matches_f64_reference_on_the_cpu() {
    for (k, &(xs, (oh, ow))) in RESIZES.iter().enumerate() {
        let x = Tensor::random(xs, 30 + k as u64, -2.0, 2.0);
        let got = ops::resize(&x, ResizeMode::BilinearAlignCorners, oh, ow).unwrap();
        Tolerance::CPU.check_f64(
            &format!("align-corners resize {xs:?} → {oh}×{ow}"),
            &got,
            [xs[0], xs[1], oh, ow],
            &resize_ref(&x, oh, ow),
        );
    }
    // Corners map onto corners exactly.
    let x = Tensor::random([1, 1, 3, 4], 5, -1.0, 1.0);
    let y = ops::resize(&x, ResizeMode::BilinearAlignCorners, 7, 10).unwrap();
    let d = y.data();
    assert_eq!(
        [d[0], d[9], d[60], d[69]],
        [x.data()[0], x.data()[3], x.data()[8], x.data()[11]]
    );
}

/// Runs `graph` on the CPU and on `gpu` (every buffer poisoned first) and compares outputs.
fn parity(what: &str, gpu: &GpuBackend, graph: &Graph, x: &Tensor) {
    assert_gpu_matches_cpu(what, gpu, graph, &[x], Tolerance::GPU_PARITY);
}

#[test]
fn dilated_conv_matches_cpu_on_gpu() {
    let Some(gpu) = gpu("dilated conv") else {
        return;
    };
    for (k, case) in CASES.iter().enumerate() {
        let x = Tensor::random(case.0, 50 + k as u64, -1.0, 1.0);
        let c = conv_of(case, 150 + k as u64);
        let what = format!("dilated conv case {k} {:?} d {}", case.0, c.dilation);
        parity(&what, &gpu, &single(Op::Conv2d(c), case.0[1]), &x);
    }
}

#[test]
fn align_corners_resize_matches_cpu_on_gpu() {
    let Some(gpu) = gpu("align-corners resize") else {
        return;
    };
    for (k, &(xs, (oh, ow))) in RESIZES.iter().enumerate() {
        let x = Tensor::random(xs, 70 + k as u64, -2.0, 2.0);
        let op = Op::Resize {
            mode: ResizeMode::BilinearAlignCorners,
            size: SizeRef::Fixed(oh, ow),
        };
        parity(
            &format!("align-corners resize {xs:?} → {oh}×{ow}"),
            &gpu,
            &single(op, xs[1]),
            &x,
        );
    }
}
