//! Every op against a deliberately simple f64 reference (nested loops, written here from the
//! PyTorch definitions) on small odd shapes, and whole plans against the ops run one by one —
//! each case on the CPU and on the GPU backend (`<case>_cpu`, `<case>_gpu`), held to its
//! backend's `Tolerance`. The GPU cases skip without an adapter unless
//! `FUSIONSEG_REQUIRE_GPU` is set.

use fusionseg::backend::cpu::{ops, CpuPlan};
use fusionseg::nn::graph::{
    Activation, BatchNorm, Conv2d, ConvTranspose2d, Graph, Op, ResizeMode, SizeRef,
};
use fusionseg::{Shape, Tensor};

#[macro_use]
mod common;
use common::backends::TestBackend;
use common::one_op_graph;
use common::reference::{act_ref, conv2d_ref, idx};

for_each_backend! {
    conv2d_matches_reference => conv2d_matches_reference_cpu, conv2d_matches_reference_gpu;
    conv_transpose2d_matches_reference =>
        conv_transpose2d_matches_reference_cpu, conv_transpose2d_matches_reference_gpu;
    batch_norm_activation_affine_match_reference =>
        batch_norm_activation_affine_match_reference_cpu,
        batch_norm_activation_affine_match_reference_gpu;
    max_pool_matches_reference => max_pool_matches_reference_cpu, max_pool_matches_reference_gpu;
    resize_matches_reference => resize_matches_reference_cpu, resize_matches_reference_gpu;
    concat_add_softmax_match_reference =>
        concat_add_softmax_match_reference_cpu, concat_add_softmax_match_reference_gpu;
    plan_equals_ops_one_by_one => plan_equals_ops_one_by_one_cpu, plan_equals_ops_one_by_one_gpu;
    plan_runs_transposed_conv_with_repeated_outputs =>
        plan_runs_transposed_conv_with_repeated_outputs_cpu,
        plan_runs_transposed_conv_with_repeated_outputs_gpu;
}

/// Runs `op` on `inputs` as a one-node graph on `backend` and checks its output against the
/// f64 reference `want` of shape `want_shape`; `what` names the case.
fn check(
    backend: &TestBackend,
    what: &str,
    op: Op,
    inputs: &[&Tensor],
    want_shape: Shape,
    want: &[f64],
) {
    let channels: Vec<usize> = inputs.iter().map(|t| t.shape()[1]).collect();
    let what = format!("{what} ({})", backend.label());
    let got = backend
        .run(&what, &one_op_graph(op, &channels), inputs)
        .remove(0);
    backend.tolerance().check_f64(&what, &got, want_shape, want);
}

/// PyTorch's ConvTranspose2d as a scatter: every input pixel adds `x·w` at `iy·s − p + ky`.
fn conv_transpose2d_ref(x: &Tensor, c: &ConvTranspose2d) -> (Shape, Vec<f64>) {
    let [n, ic, h, w] = x.shape();
    let [_, oc, kh, kw] = c.weight.shape();
    let (s, p) = (c.stride as i64, c.padding as i64);
    let oh = ((h as i64 - 1) * s - 2 * p + kh as i64 + c.output_padding as i64) as usize;
    let ow = ((w as i64 - 1) * s - 2 * p + kw as i64 + c.output_padding as i64) as usize;
    let os = [n, oc, oh, ow];
    let mut out = vec![0.0; n * oc * oh * ow];
    for b in 0..n {
        for o in 0..oc {
            let bias = c.bias.as_ref().map_or(0.0, |bv| bv[o] as f64);
            for oy in 0..oh {
                for ox in 0..ow {
                    out[idx(os, b, o, oy, ox)] = bias;
                }
            }
        }
        for i in 0..ic {
            for iy in 0..h {
                for ix in 0..w {
                    for o in 0..oc {
                        for ky in 0..kh {
                            for kx in 0..kw {
                                let oy = iy as i64 * s - p + ky as i64;
                                let ox = ix as i64 * s - p + kx as i64;
                                if oy < 0 || ox < 0 || oy >= oh as i64 || ox >= ow as i64 {
                                    continue;
                                }
                                out[idx(os, b, o, oy as usize, ox as usize)] +=
                                    x.at(b, i, iy, ix) as f64 * c.weight.at(i, o, ky, kx) as f64;
                            }
                        }
                    }
                }
            }
        }
    }
    for v in &mut out {
        *v = act_ref(c.activation, *v);
    }
    (os, out)
}

#[allow(clippy::too_many_arguments)]
fn make_conv(
    oc: usize,
    ic: usize,
    (kh, kw): (usize, usize),
    stride: usize,
    padding: usize,
    groups: usize,
    bias: bool,
    activation: Activation,
    seed: u64,
) -> Conv2d {
    Conv2d {
        weight: Tensor::random([oc, ic / groups, kh, kw], seed, -1.0, 1.0),
        bias: bias.then(|| Tensor::random([1, 1, 1, oc], seed + 1, -1.0, 1.0).into_data()),
        stride,
        padding,
        groups,
        activation,
        dilation: 1,
    }
}

fn conv2d_matches_reference(backend: &TestBackend) {
    let lr = Activation::LeakyRelu(0.1);
    // (name, input shape, oc, kernel, stride, padding, groups, bias, activation)
    #[allow(clippy::type_complexity)]
    let cases: Vec<(
        &str,
        Shape,
        usize,
        (usize, usize),
        usize,
        usize,
        usize,
        bool,
        Activation,
    )> = vec![
        (
            "dense 3x3",
            [1, 3, 17, 23],
            5,
            (3, 3),
            1,
            1,
            1,
            true,
            Activation::None,
        ),
        (
            "dense 3x3 s2 odd",
            [2, 5, 9, 31],
            7,
            (3, 3),
            2,
            1,
            1,
            true,
            lr,
        ),
        (
            "dense 5x5 s2",
            [1, 3, 17, 23],
            6,
            (5, 5),
            2,
            2,
            1,
            true,
            Activation::Relu,
        ),
        (
            "dense 3x3 no pad",
            [1, 3, 17, 23],
            5,
            (3, 3),
            1,
            0,
            1,
            false,
            Activation::None,
        ),
        (
            "dense 1x3 rect",
            [1, 3, 9, 11],
            4,
            (1, 3),
            1,
            1,
            1,
            true,
            Activation::None,
        ),
        ("dense tiled", [2, 8, 40, 50], 6, (3, 3), 1, 1, 1, true, lr),
        // One input channel and one group: a dense conv (GEMM), not a depthwise one.
        (
            "one input channel 7x7 s2",
            [2, 1, 19, 23],
            6,
            (7, 7),
            2,
            3,
            1,
            true,
            Activation::Relu,
        ),
        (
            "one input channel 3x3",
            [1, 1, 17, 21],
            5,
            (3, 3),
            1,
            1,
            1,
            true,
            lr,
        ),
        (
            "one channel in and out",
            [1, 1, 9, 11],
            1,
            (3, 3),
            1,
            1,
            1,
            false,
            Activation::None,
        ),
        // Strided convs read their input split into stride phases.
        (
            "dense 3x3 s3 odd",
            [1, 4, 20, 25],
            5,
            (3, 3),
            3,
            2,
            1,
            true,
            lr,
        ),
        (
            "dense 5x5 s2 tiled",
            [2, 16, 61, 83],
            9,
            (5, 5),
            2,
            2,
            1,
            false,
            lr,
        ),
        (
            "pointwise",
            [2, 7, 9, 31],
            11,
            (1, 1),
            1,
            0,
            1,
            true,
            Activation::Sigmoid,
        ),
        (
            "pointwise tiled",
            [2, 9, 40, 50],
            5,
            (1, 1),
            1,
            0,
            1,
            true,
            Activation::Relu,
        ),
        (
            "1x1 s2",
            [1, 5, 17, 23],
            6,
            (1, 1),
            2,
            0,
            1,
            true,
            Activation::None,
        ),
        (
            "1x1 padded",
            [1, 5, 7, 9],
            3,
            (1, 1),
            1,
            1,
            1,
            true,
            Activation::None,
        ),
        (
            "depthwise 3x3",
            [1, 6, 17, 23],
            6,
            (3, 3),
            1,
            1,
            6,
            true,
            Activation::Relu,
        ),
        (
            "depthwise 3x3 s2 odd",
            [2, 5, 9, 31],
            5,
            (3, 3),
            2,
            1,
            5,
            true,
            lr,
        ),
        (
            "depthwise 5x5 s2 odd",
            [1, 4, 19, 27],
            4,
            (5, 5),
            2,
            2,
            4,
            true,
            Activation::Relu,
        ),
        (
            "depthwise 3x3 s3",
            [1, 3, 14, 29],
            3,
            (3, 3),
            3,
            1,
            3,
            true,
            lr,
        ),
        (
            "depthwise 5x5",
            [1, 5, 17, 23],
            5,
            (5, 5),
            1,
            2,
            5,
            false,
            Activation::None,
        ),
        (
            "depthwise x2",
            [1, 3, 11, 13],
            6,
            (3, 3),
            1,
            1,
            3,
            true,
            Activation::None,
        ),
        ("grouped", [1, 6, 11, 13], 9, (3, 3), 1, 1, 3, true, lr),
        (
            "grouped s2",
            [2, 6, 9, 31],
            4,
            (3, 3),
            2,
            1,
            2,
            true,
            Activation::None,
        ),
        (
            "single input channel",
            [1, 1, 17, 23],
            5,
            (3, 3),
            1,
            1,
            1,
            true,
            Activation::None,
        ),
    ];
    for (i, (name, xs, oc, k, s, p, g, bias, act)) in cases.into_iter().enumerate() {
        let x = Tensor::random(xs, 100 + i as u64, -1.0, 1.0);
        let c = make_conv(oc, xs[1], k, s, p, g, bias, act, 200 + 2 * i as u64);
        let (os, want) = conv2d_ref(&x, &c);
        let what = format!("conv2d {name} x{xs:?}");
        check(backend, &what, Op::Conv2d(c), &[&x], os, &want);
    }
}

fn conv_transpose2d_matches_reference(backend: &TestBackend) {
    // (input shape, oc, k, stride, padding, output_padding, activation)
    let cases: Vec<(Shape, usize, usize, usize, usize, usize, Activation)> = vec![
        ([1, 4, 7, 9], 3, 3, 2, 1, 1, Activation::None),
        ([2, 3, 5, 6], 5, 4, 2, 1, 0, Activation::Relu),
        ([1, 5, 9, 7], 2, 2, 2, 0, 0, Activation::LeakyRelu(0.2)),
        ([1, 3, 8, 11], 4, 3, 1, 1, 0, Activation::None),
        // Wide enough that the GEMM runs in several bands of input rows.
        ([1, 3, 30, 40], 64, 4, 2, 1, 0, Activation::Relu),
        // The FCAE decoder's 5×5 stride 2, and stride 3 with output padding 2 (odd phases).
        ([2, 6, 13, 17], 5, 5, 2, 2, 1, Activation::LeakyRelu(0.2)),
        ([1, 3, 7, 8], 4, 5, 3, 1, 2, Activation::None),
    ];
    for (i, (xs, oc, k, s, p, op, act)) in cases.into_iter().enumerate() {
        let x = Tensor::random(xs, 300 + i as u64, -1.0, 1.0);
        let c = ConvTranspose2d {
            weight: Tensor::random([xs[1], oc, k, k], 400 + i as u64, -1.0, 1.0),
            bias: Some(Tensor::random([1, 1, 1, oc], 500 + i as u64, -1.0, 1.0).into_data()),
            stride: s,
            padding: p,
            output_padding: op,
            activation: act,
        };
        let (os, want) = conv_transpose2d_ref(&x, &c);
        let what = format!("conv_transpose2d k{k} s{s} p{p} x{xs:?}");
        check(backend, &what, Op::ConvTranspose2d(c), &[&x], os, &want);
    }
}

fn bn(c: usize, seed: u64) -> BatchNorm {
    let r = |s: u64, lo: f32, hi: f32| Tensor::random([1, 1, 1, c], seed + s, lo, hi).into_data();
    BatchNorm {
        gamma: r(0, 0.5, 1.5),
        beta: r(1, -0.5, 0.5),
        running_mean: r(2, -0.5, 0.5),
        running_var: r(3, 0.2, 2.0),
        eps: 1e-5,
        momentum: 0.1,
    }
}

fn batch_norm_activation_affine_match_reference(backend: &TestBackend) {
    for (i, xs) in [[1, 3, 17, 23], [2, 5, 9, 31]].into_iter().enumerate() {
        let x = Tensor::random(xs, 600 + i as u64, -3.0, 3.0);
        let b = bn(xs[1], 700 + 10 * i as u64);
        let want: Vec<f64> = (0..x.len())
            .map(|k| {
                let c = (k / (xs[2] * xs[3])) % xs[1];
                (x.data()[k] as f64 - b.running_mean[c] as f64)
                    / (b.running_var[c] as f64 + b.eps as f64).sqrt()
                    * b.gamma[c] as f64
                    + b.beta[c] as f64
            })
            .collect();
        let what = format!("batch_norm {xs:?}");
        check(backend, &what, Op::BatchNorm(b), &[&x], xs, &want);

        for a in [
            Activation::None,
            Activation::Relu,
            Activation::LeakyRelu(0.01),
            Activation::Sigmoid,
            Activation::Tanh,
        ] {
            let want: Vec<f64> = x.data().iter().map(|&v| act_ref(a, v as f64)).collect();
            let what = format!("activation {a:?} {xs:?}");
            check(backend, &what, Op::Activation(a), &[&x], xs, &want);
        }
        let want: Vec<f64> = x.data().iter().map(|&v| v as f64 / 127.5 - 1.0).collect();
        let affine = Op::Affine {
            scale: 1.0 / 127.5,
            shift: -1.0,
        };
        check(backend, &format!("affine {xs:?}"), affine, &[&x], xs, &want);
    }
}

fn max_pool_matches_reference(backend: &TestBackend) {
    for (i, xs) in [[1, 3, 17, 23], [2, 5, 9, 31], [1, 1, 2, 2]]
        .into_iter()
        .enumerate()
    {
        let x = Tensor::random(xs, 800 + i as u64, -1.0, 1.0);
        let os = [xs[0], xs[1], xs[2] / 2, xs[3] / 2];
        let mut want = vec![0.0; os.iter().product()];
        for n in 0..os[0] {
            for c in 0..os[1] {
                for y in 0..os[2] {
                    for xx in 0..os[3] {
                        let mut m = f64::NEG_INFINITY;
                        for dy in 0..2 {
                            for dx in 0..2 {
                                m = m.max(x.at(n, c, 2 * y + dy, 2 * xx + dx) as f64);
                            }
                        }
                        want[idx(os, n, c, y, xx)] = m;
                    }
                }
            }
        }
        let what = format!("max_pool2x2 {xs:?}");
        check(backend, &what, Op::MaxPool2x2, &[&x], os, &want);
    }
}

/// PyTorch bilinear (align_corners=False) source index, weights in f64.
fn bilinear_src_ref(d: usize, n_in: usize, n_out: usize) -> (usize, usize, f64) {
    let src = ((d as f64 + 0.5) * n_in as f64 / n_out as f64 - 0.5).max(0.0);
    let i0 = (src.floor() as usize).min(n_in - 1);
    let i1 = (i0 + 1).min(n_in - 1);
    (i0, i1, src - i0 as f64)
}

fn resize_matches_reference(backend: &TestBackend) {
    let cases: [(Shape, usize, usize); 6] = [
        ([1, 3, 17, 23], 34, 46), // exact 2×
        ([2, 5, 9, 31], 20, 13),  // up in h, down in w
        ([1, 3, 17, 23], 17, 23), // identity
        ([1, 2, 8, 11], 5, 7),    // down
        ([1, 3, 5, 7], 16, 29),   // odd up-scaling
        ([1, 1, 1, 1], 3, 4),     // single pixel
    ];
    for (i, (xs, oh, ow)) in cases.into_iter().enumerate() {
        let x = Tensor::random(xs, 900 + i as u64, -1.0, 1.0);
        let os = [xs[0], xs[1], oh, ow];
        let len: usize = os.iter().product();
        // Nearest: src = floor(dst·in/out), exact rational.
        let mut want = vec![0.0; len];
        for n in 0..xs[0] {
            for c in 0..xs[1] {
                for y in 0..oh {
                    for xx in 0..ow {
                        let sy = (y * xs[2] / oh).min(xs[2] - 1);
                        let sx = (xx * xs[3] / ow).min(xs[3] - 1);
                        want[idx(os, n, c, y, xx)] = x.at(n, c, sy, sx) as f64;
                    }
                }
            }
        }
        let what = format!("resize nearest {xs:?}→{oh}×{ow}");
        check(
            backend,
            &what,
            resize(ResizeMode::Nearest, oh, ow),
            &[&x],
            os,
            &want,
        );

        let mut want = vec![0.0; len];
        for n in 0..xs[0] {
            for c in 0..xs[1] {
                for y in 0..oh {
                    let (y0, y1, ly) = bilinear_src_ref(y, xs[2], oh);
                    for xx in 0..ow {
                        let (x0, x1, lx) = bilinear_src_ref(xx, xs[3], ow);
                        let v = |yy, xq| x.at(n, c, yy, xq) as f64;
                        want[idx(os, n, c, y, xx)] = (1.0 - ly)
                            * ((1.0 - lx) * v(y0, x0) + lx * v(y0, x1))
                            + ly * ((1.0 - lx) * v(y1, x0) + lx * v(y1, x1));
                    }
                }
            }
        }
        let what = format!("resize bilinear {xs:?}→{oh}×{ow}");
        check(
            backend,
            &what,
            resize(ResizeMode::Bilinear, oh, ow),
            &[&x],
            os,
            &want,
        );
    }
}

/// A resize to a fixed `oh × ow`.
fn resize(mode: ResizeMode, oh: usize, ow: usize) -> Op {
    Op::Resize {
        mode,
        size: SizeRef::Fixed(oh, ow),
    }
}

fn concat_add_softmax_match_reference(backend: &TestBackend) {
    let a = Tensor::random([2, 3, 9, 31], 1000, -1.0, 1.0);
    let b = Tensor::random([2, 5, 9, 31], 1001, -1.0, 1.0);
    let c = Tensor::random([2, 1, 9, 31], 1002, -1.0, 1.0);
    let os = [2, 9, 9, 31];
    let mut want = vec![0.0; os.iter().product()];
    for n in 0..2 {
        for ch in 0..9 {
            for y in 0..9 {
                for x in 0..31 {
                    let v = match ch {
                        0..3 => a.at(n, ch, y, x),
                        3..8 => b.at(n, ch - 3, y, x),
                        _ => c.at(n, 0, y, x),
                    };
                    want[idx(os, n, ch, y, x)] = v as f64;
                }
            }
        }
    }
    check(
        backend,
        "concat [3,5,1]",
        Op::Concat,
        &[&a, &b, &c],
        os,
        &want,
    );

    let a2 = Tensor::random([2, 3, 9, 31], 1003, -1.0, 1.0);
    let want: Vec<f64> = a
        .data()
        .iter()
        .zip(a2.data())
        .map(|(&u, &v)| u as f64 + v as f64)
        .collect();
    check(backend, "add", Op::Add, &[&a, &a2], a.shape(), &want);

    // Large logits check stability (a naive exp would overflow).
    for (xs, lo, hi) in [
        ([1, 3, 17, 23], -5.0, 5.0),
        ([2, 5, 9, 31], 80.0, 200.0),
        ([2, 3, 70, 61], -20.0, 20.0), // several pixel chunks per image, the last partial
    ] {
        let x = Tensor::random(xs, 1004, lo, hi);
        let mut want = vec![0.0; x.len()];
        for n in 0..xs[0] {
            for y in 0..xs[2] {
                for xx in 0..xs[3] {
                    let vals: Vec<f64> = (0..xs[1]).map(|ch| x.at(n, ch, y, xx) as f64).collect();
                    let m = vals.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
                    let sum: f64 = vals.iter().map(|v| (v - m).exp()).sum();
                    for (ch, v) in vals.iter().enumerate() {
                        want[idx(xs, n, ch, y, xx)] = (v - m).exp() / sum;
                    }
                }
            }
        }
        let what = format!("softmax_channels {xs:?} logits {lo}..{hi}");
        check(backend, &what, Op::Softmax, &[&x], xs, &want);
    }
}

/// The parameters of [`encoder_graph`]'s nodes, for running its ops one by one.
struct EncoderParams {
    conv: Conv2d,
    bn: BatchNorm,
    input_bn: BatchNorm,
    head: Conv2d,
}

/// conv → BN → LeakyReLU → pool → dropout → resize → concat (with a BN of the input) → 1×1 conv
/// → add → softmax, plus a bilinear resize of the pool as a second output.
fn encoder_graph() -> (Graph, EncoderParams) {
    let mut g = Graph::new();
    let x = g.input("x", 3);
    let c1 = make_conv(8, 3, (3, 3), 1, 1, 1, true, Activation::None, 1100);
    let bn1 = bn(8, 1110);
    let n_c1 = g.push("enc.0.conv", Op::Conv2d(c1.clone()), vec![x]);
    let n_bn = g.push("enc.0.bn", Op::BatchNorm(bn1.clone()), vec![n_c1]);
    let n_act = g.push(
        "enc.0.act",
        Op::Activation(Activation::LeakyRelu(0.1)),
        vec![n_bn],
    );
    let n_pool = g.push("pool", Op::MaxPool2x2, vec![n_act]);
    let n_drop = g.push("drop", Op::Dropout { keep: 0.5 }, vec![n_pool]);
    let n_up = g.push(
        "up",
        Op::Resize {
            mode: ResizeMode::Nearest,
            size: SizeRef::Like(x),
        },
        vec![n_drop],
    );
    let bn_in = bn(3, 1120);
    let n_bnx = g.push("in_bn", Op::BatchNorm(bn_in.clone()), vec![x]);
    let n_cat = g.push("cat", Op::Concat, vec![n_up, n_bnx]);
    let c2 = make_conv(11, 11, (1, 1), 1, 0, 1, true, Activation::None, 1130);
    let n_c2 = g.push("head.conv", Op::Conv2d(c2.clone()), vec![n_cat]);
    let n_add = g.push("res", Op::Add, vec![n_cat, n_c2]);
    let n_sm = g.push("prob", Op::Softmax, vec![n_add]);
    let n_small = g.push("small", resize(ResizeMode::Bilinear, 5, 7), vec![n_pool]);
    g.output(n_sm);
    g.output(n_small);
    let params = EncoderParams {
        conv: c1,
        bn: bn1,
        input_bn: bn_in,
        head: c2,
    };
    (g, params)
}

/// [`encoder_graph`] as a plan (unfolded BN, dropout, two outputs) equals running its ops one
/// by one on the CPU, in two runs of the same plan.
fn plan_equals_ops_one_by_one(backend: &TestBackend) {
    let xs: Shape = [2, 3, 17, 23];
    let (g, p) = encoder_graph();
    let input = Tensor::random(xs, 1140, -1.0, 1.0);
    // Op by op, unfolded.
    let t = ops::conv2d(&input, &p.conv).unwrap();
    let t = ops::batch_norm_eval(&t, &p.bn).unwrap();
    let t = ops::activation(&t, Activation::LeakyRelu(0.1));
    let pool = ops::max_pool2x2(&t).unwrap();
    let up = ops::resize(&pool, ResizeMode::Nearest, 17, 23).unwrap();
    let bx = ops::batch_norm_eval(&input, &p.input_bn).unwrap();
    let cat = ops::concat(&[&up, &bx]).unwrap();
    let head = ops::conv2d(&cat, &p.head).unwrap();
    let sum = ops::add(&cat, &head).unwrap();
    let want_prob = ops::softmax_channels(&sum);
    let want_small = ops::resize(&pool, ResizeMode::Bilinear, 5, 7).unwrap();

    let mut plan = backend.plan("encoder plan", &g, &[xs]);
    assert_eq!(plan.input_shapes(), &[xs]);
    assert_eq!(plan.output_shapes(), &[[2, 11, 17, 23], [2, 8, 5, 7]]);
    for run in 0..2 {
        let outs = plan.run(&[&input]).unwrap();
        assert_eq!(outs.len(), 2);
        for (name, got, want) in [
            ("plan softmax", &outs[0], &want_prob),
            ("plan bilinear", &outs[1], &want_small),
        ] {
            let what = format!("{name} (run {run}, {})", backend.label());
            backend
                .tolerance()
                .check(&what, got, want.shape(), want.data());
        }
    }
}

/// The CPU plan of [`encoder_graph`]: conv+BN+act became one node, dropout vanished, and
/// liveness reuses buffers.
#[test]
fn cpu_plan_folds_and_reuses_buffers() {
    use fusionseg::backend::cpu::CpuBackend;
    use fusionseg::backend::Backend;
    assert!(CpuBackend::new().name().starts_with("cpu"));
    let xs: Shape = [2, 3, 17, 23];
    let (g, _) = encoder_graph();
    let cpu_plan = CpuPlan::new(&g, &[xs]).unwrap();
    let folded = cpu_plan.graph();
    let kinds: Vec<&str> = folded.nodes.iter().map(|n| n.op.kind()).collect();
    assert_eq!(
        kinds,
        [
            "input",
            "conv2d",
            "max_pool2x2",
            "resize",
            "batch_norm",
            "concat",
            "conv2d",
            "add",
            "softmax",
            "resize"
        ]
    );
    let computed = folded.nodes.len() - 1;
    assert!(
        cpu_plan.buffer_count() < computed,
        "{} buffers for {computed} computed nodes: no reuse",
        cpu_plan.buffer_count()
    );
    let all_floats: usize = cpu_plan
        .graph()
        .infer_shapes(&[xs])
        .unwrap()
        .iter()
        .skip(1)
        .map(|s| s.iter().product::<usize>())
        .sum();
    assert!(cpu_plan.buffer_floats() < all_floats);
}

#[test]
fn cpu_plan_profile_times_every_executed_node() {
    use fusionseg::backend::Plan;
    let mut g = Graph::new();
    let x = g.input("x", 4);
    let dw = make_conv(4, 4, (3, 3), 1, 1, 4, false, Activation::None, 3);
    let pw = make_conv(6, 4, (1, 1), 1, 0, 1, true, Activation::Relu, 5);
    let d = g.push("dw", Op::Conv2d(dw), vec![x]);
    let p = g.push("pw", Op::Conv2d(pw), vec![d]);
    // A pool that runs the separable unit it reads, and a resize fused into the unit that
    // reads it.
    let pool = g.push("pool", Op::MaxPool2x2, vec![p]);
    let up = g.push("up", resize(ResizeMode::Bilinear, 12, 10), vec![pool]);
    let dw2 = make_conv(6, 6, (3, 3), 1, 1, 6, false, Activation::None, 7);
    let pw2 = make_conv(2, 6, (1, 1), 1, 0, 1, true, Activation::None, 9);
    let d2 = g.push("dw2", Op::Conv2d(dw2), vec![up]);
    let p2 = g.push("pw2", Op::Conv2d(pw2), vec![d2]);
    g.output(pool);
    g.output(p2);
    let xs: Shape = [1, 4, 13, 11];
    let input = Tensor::random(xs, 9, -1.0, 1.0);
    let mut plan = CpuPlan::new(&g, &[xs]).unwrap();
    let want = plan.run(&[&input]).unwrap();
    let profile = plan.profile(&[&input], 3).unwrap();
    let rows: Vec<(&str, &str, Shape)> = profile
        .iter()
        .map(|n| (n.name.as_str(), n.op.as_str(), n.shape))
        .collect();
    assert_eq!(
        rows,
        [
            (
                "dw+pw+pool",
                "depthwise 3×3/1 + pointwise 4→6 + max_pool2x2",
                [1, 6, 6, 5]
            ),
            (
                "up+dw2+pw2",
                "resize + depthwise 3×3/1 + pointwise 6→2",
                [1, 2, 12, 10]
            ),
        ]
    );
    assert!(profile.iter().all(|n| n.ms.is_finite() && n.ms >= 0.0));
    // Profiling leaves the plan as it was: the next run gives the same output.
    let again = plan.run(&[&input]).unwrap();
    assert_eq!(again[0].data(), want[0].data());
    assert_eq!(again[1].data(), want[1].data());
}

/// A plan with a strided conv and a transposed conv;
/// an output that later nodes also read, and one node listed twice among the outputs.
fn plan_runs_transposed_conv_with_repeated_outputs(backend: &TestBackend) {
    let xs: Shape = [1, 4, 33, 41];
    let mut g = Graph::new();
    let x = g.input("x", 4);
    let c1 = make_conv(16, 4, (3, 3), 2, 1, 1, true, Activation::Relu, 1200);
    let n1 = g.push("down", Op::Conv2d(c1.clone()), vec![x]);
    let ct = ConvTranspose2d {
        weight: Tensor::random([16, 4, 3, 3], 1210, -0.5, 0.5),
        bias: Some(vec![0.1, -0.1, 0.2, 0.0]),
        stride: 2,
        padding: 1,
        output_padding: 0,
        activation: Activation::None,
    };
    let n2 = g.push("up", Op::ConvTranspose2d(ct.clone()), vec![n1]);
    let n3 = g.push("skip", Op::Add, vec![n2, x]);
    g.output(n3);
    g.output(n1);
    g.output(n3);
    let input = Tensor::random(xs, 1220, -1.0, 1.0);
    let down = ops::conv2d(&input, &c1).unwrap();
    let want = ops::add(&ops::conv_transpose2d(&down, &ct).unwrap(), &input).unwrap();
    let got = backend.run("plan conv/convT", &g, &[&input]);
    assert_eq!(got.len(), 3);
    let tol = backend.tolerance();
    let what = |k: usize| format!("plan conv/convT output {k} ({})", backend.label());
    tol.check(&what(0), &got[0], xs, want.data());
    tol.check(&what(1), &got[1], down.shape(), down.data());
    tol.check(&what(2), &got[2], xs, want.data());
}
