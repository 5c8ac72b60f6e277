//! Every CPU op against a deliberately simple f64 reference (nested loops, written here from
//! the PyTorch definitions) on small odd shapes, plus a whole-plan test through `CpuBackend`.

use fusionseg::backend::compare::compare;
use fusionseg::backend::cpu::{ops, CpuBackend, CpuPlan};
use fusionseg::backend::Backend;
use fusionseg::nn::graph::{
    Activation, BatchNorm, Conv2d, ConvTranspose2d, Graph, Op, ResizeMode, SizeRef,
};
use fusionseg::{Shape, Tensor};

const ATOL: f32 = 1e-5;
const RTOL: f32 = 1e-4;

fn check(op: &str, got: &Tensor, want_shape: Shape, want: &[f64]) {
    assert_eq!(got.shape(), want_shape, "{op}: output shape");
    let want: Vec<f32> = want.iter().map(|&v| v as f32).collect();
    if let Err(e) = compare(op, &want_shape, got.data(), &want, ATOL, RTOL) {
        panic!("{e}");
    }
}

fn act_ref(a: Activation, v: f64) -> f64 {
    match a {
        Activation::None => v,
        Activation::Relu => v.max(0.0),
        Activation::LeakyRelu(al) => {
            if v >= 0.0 {
                v
            } else {
                al as f64 * v
            }
        }
        Activation::Sigmoid => 1.0 / (1.0 + (-v).exp()),
        Activation::Tanh => v.tanh(),
    }
}

fn idx(s: Shape, n: usize, c: usize, y: usize, x: usize) -> usize {
    ((n * s[1] + c) * s[2] + y) * s[3] + x
}

/// Direct definition of PyTorch's Conv2d.
fn conv2d_ref(x: &Tensor, c: &Conv2d) -> (Shape, Vec<f64>) {
    let [n, ic, h, w] = x.shape();
    let [oc, icg, kh, kw] = c.weight.shape();
    let (s, p, g) = (c.stride as i64, c.padding as i64, c.groups);
    let oh = ((h as i64 + 2 * p - kh as i64) / s + 1) as usize;
    let ow = ((w as i64 + 2 * p - kw as i64) / s + 1) as usize;
    let ocg = oc / g;
    assert_eq!(ic, icg * g);
    let os = [n, oc, oh, ow];
    let mut out = vec![0.0; n * oc * oh * ow];
    for b in 0..n {
        for o in 0..oc {
            let gi = o / ocg;
            for oy in 0..oh {
                for ox in 0..ow {
                    let mut acc = c.bias.as_ref().map_or(0.0, |bv| bv[o] as f64);
                    for ci in 0..icg {
                        for ky in 0..kh {
                            for kx in 0..kw {
                                let iy = oy as i64 * s + ky as i64 - p;
                                let ix = ox as i64 * s + kx as i64 - p;
                                if iy < 0 || ix < 0 || iy >= h as i64 || ix >= w as i64 {
                                    continue;
                                }
                                acc += x.at(b, gi * icg + ci, iy as usize, ix as usize) as f64
                                    * c.weight.at(o, ci, ky, kx) as f64;
                            }
                        }
                    }
                    out[idx(os, b, o, oy, ox)] = act_ref(c.activation, acc);
                }
            }
        }
    }
    (os, out)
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

#[test]
fn conv2d_matches_reference() {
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
        let got = ops::conv2d(&x, &c).unwrap();
        let (os, want) = conv2d_ref(&x, &c);
        check(&format!("conv2d {name} x{xs:?}"), &got, os, &want);
    }
}

#[test]
fn conv_transpose2d_matches_reference() {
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
        let got = ops::conv_transpose2d(&x, &c).unwrap();
        let (os, want) = conv_transpose2d_ref(&x, &c);
        check(
            &format!("conv_transpose2d k{k} s{s} p{p} x{xs:?}"),
            &got,
            os,
            &want,
        );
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

#[test]
fn batch_norm_activation_affine_match_reference() {
    for (i, xs) in [[1, 3, 17, 23], [2, 5, 9, 31]].into_iter().enumerate() {
        let x = Tensor::random(xs, 600 + i as u64, -3.0, 3.0);
        let b = bn(xs[1], 700 + 10 * i as u64);
        let got = ops::batch_norm_eval(&x, &b).unwrap();
        let want: Vec<f64> = (0..x.len())
            .map(|k| {
                let c = (k / (xs[2] * xs[3])) % xs[1];
                (x.data()[k] as f64 - b.running_mean[c] as f64)
                    / (b.running_var[c] as f64 + b.eps as f64).sqrt()
                    * b.gamma[c] as f64
                    + b.beta[c] as f64
            })
            .collect();
        check(&format!("batch_norm {xs:?}"), &got, xs, &want);

        for a in [
            Activation::None,
            Activation::Relu,
            Activation::LeakyRelu(0.01),
            Activation::Sigmoid,
            Activation::Tanh,
        ] {
            let got = ops::activation(&x, a);
            let want: Vec<f64> = x.data().iter().map(|&v| act_ref(a, v as f64)).collect();
            check(&format!("activation {a:?} {xs:?}"), &got, xs, &want);
        }
        let got = ops::affine(&x, 1.0 / 127.5, -1.0);
        let want: Vec<f64> = x.data().iter().map(|&v| v as f64 / 127.5 - 1.0).collect();
        check(&format!("affine {xs:?}"), &got, xs, &want);
    }
}

#[test]
fn max_pool_matches_reference() {
    for (i, xs) in [[1, 3, 17, 23], [2, 5, 9, 31], [1, 1, 2, 2]]
        .into_iter()
        .enumerate()
    {
        let x = Tensor::random(xs, 800 + i as u64, -1.0, 1.0);
        let got = ops::max_pool2x2(&x).unwrap();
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
        check(&format!("max_pool2x2 {xs:?}"), &got, os, &want);
    }
}

/// PyTorch bilinear (align_corners=False) source index, weights in f64.
fn bilinear_src_ref(d: usize, n_in: usize, n_out: usize) -> (usize, usize, f64) {
    let src = ((d as f64 + 0.5) * n_in as f64 / n_out as f64 - 0.5).max(0.0);
    let i0 = (src.floor() as usize).min(n_in - 1);
    let i1 = (i0 + 1).min(n_in - 1);
    (i0, i1, src - i0 as f64)
}

#[test]
fn resize_matches_reference() {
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
        let got = ops::resize(&x, ResizeMode::Nearest, oh, ow).unwrap();
        check(&format!("resize nearest {xs:?}→{oh}×{ow}"), &got, os, &want);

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
        let got = ops::resize(&x, ResizeMode::Bilinear, oh, ow).unwrap();
        check(
            &format!("resize bilinear {xs:?}→{oh}×{ow}"),
            &got,
            os,
            &want,
        );
    }
}

#[test]
fn concat_add_softmax_match_reference() {
    let a = Tensor::random([2, 3, 9, 31], 1000, -1.0, 1.0);
    let b = Tensor::random([2, 5, 9, 31], 1001, -1.0, 1.0);
    let c = Tensor::random([2, 1, 9, 31], 1002, -1.0, 1.0);
    let got = ops::concat(&[&a, &b, &c]).unwrap();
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
    check("concat [3,5,1]", &got, os, &want);

    let a2 = Tensor::random([2, 3, 9, 31], 1003, -1.0, 1.0);
    let got = ops::add(&a, &a2).unwrap();
    let want: Vec<f64> = a
        .data()
        .iter()
        .zip(a2.data())
        .map(|(&u, &v)| u as f64 + v as f64)
        .collect();
    check("add", &got, a.shape(), &want);

    // Large logits check stability (a naive exp would overflow).
    for (xs, lo, hi) in [
        ([1, 3, 17, 23], -5.0, 5.0),
        ([2, 5, 9, 31], 80.0, 200.0),
        ([2, 3, 70, 61], -20.0, 20.0), // several pixel chunks per image, the last partial
    ] {
        let x = Tensor::random(xs, 1004, lo, hi);
        let got = ops::softmax_channels(&x);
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
        check(
            &format!("softmax_channels {xs:?} logits {lo}..{hi}"),
            &got,
            xs,
            &want,
        );
    }
}

/// conv → BN → LeakyReLU → pool → resize → concat → add → softmax, plus an unfolded BN,
/// dropout and a second output: the plan equals running the ops one by one.
#[test]
fn plan_equals_ops_one_by_one() {
    let xs: Shape = [2, 3, 17, 23];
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
    let n_small = g.push(
        "small",
        Op::Resize {
            mode: ResizeMode::Bilinear,
            size: SizeRef::Fixed(5, 7),
        },
        vec![n_pool],
    );
    g.output(n_sm);
    g.output(n_small);

    let input = Tensor::random(xs, 1140, -1.0, 1.0);
    // Op by op, unfolded.
    let t = ops::conv2d(&input, &c1).unwrap();
    let t = ops::batch_norm_eval(&t, &bn1).unwrap();
    let t = ops::activation(&t, Activation::LeakyRelu(0.1));
    let pool = ops::max_pool2x2(&t).unwrap();
    let up = ops::resize(&pool, ResizeMode::Nearest, 17, 23).unwrap();
    let bx = ops::batch_norm_eval(&input, &bn_in).unwrap();
    let cat = ops::concat(&[&up, &bx]).unwrap();
    let head = ops::conv2d(&cat, &c2).unwrap();
    let sum = ops::add(&cat, &head).unwrap();
    let want_prob = ops::softmax_channels(&sum);
    let want_small = ops::resize(&pool, ResizeMode::Bilinear, 5, 7).unwrap();

    let backend = CpuBackend::new();
    assert!(backend.name().starts_with("cpu"));
    let mut plan = backend.compile(&g, &[xs]).unwrap();
    assert_eq!(plan.input_shapes(), &[xs]);
    assert_eq!(plan.output_shapes(), &[[2, 11, 17, 23], [2, 8, 5, 7]]);
    for run in 0..2 {
        let outs = plan.run(&[&input]).unwrap();
        assert_eq!(outs.len(), 2);
        for (name, got, want) in [
            ("plan softmax", &outs[0], &want_prob),
            ("plan bilinear", &outs[1], &want_small),
        ] {
            if let Err(e) = compare(
                &format!("{name} (run {run})"),
                &want.shape(),
                got.data(),
                want.data(),
                ATOL,
                RTOL,
            ) {
                panic!("{e}");
            }
        }
    }

    // Folding: conv+BN+act became one node, dropout vanished; liveness reuses buffers.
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

/// A plan with a strided conv and a transposed conv;
/// an output that later nodes also read, and one node listed twice among the outputs.
#[test]
fn plan_runs_transposed_conv_with_repeated_outputs() {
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
    let want = ops::add(
        &ops::conv_transpose2d(&ops::conv2d(&input, &c1).unwrap(), &ct).unwrap(),
        &input,
    )
    .unwrap();
    let mut plan = CpuBackend::new().compile(&g, &[xs]).unwrap();
    let got = plan.run(&[&input]).unwrap();
    compare(
        "plan conv/convT",
        &xs,
        got[0].data(),
        want.data(),
        ATOL,
        RTOL,
    )
    .unwrap();
}
