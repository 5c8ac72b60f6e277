//! GPU vs CPU parity for every op of the set and for a multi-node plan, on seeded random inputs
//! at odd shapes, with every GPU activation buffer poisoned with NaN before the run so an
//! element a kernel fails to write fails the comparison ([`Tolerance::GPU_PARITY`]:
//! `|gpu − cpu| ≤ 1e-5 + 1e-4·|cpu|`).
//!
//! Without an adapter the tests print a skip message and pass, unless `FUSIONSEG_REQUIRE_GPU`
//! is set (CI installs lavapipe, so they run there).

use fusionseg::backend::cpu::CpuBackend;
use fusionseg::backend::gpu::{ConvPath, DepthwiseTile, GemmTile, GpuBackend, GpuContext, Tiling};
use fusionseg::backend::{Backend, Plan};
use fusionseg::nn::graph::{
    Activation, BatchNorm, Conv2d, ConvTranspose2d, Graph, NodeId, Op, ResizeMode, SizeRef,
};
use fusionseg::{Shape, Tensor};

mod common;
use common::backends::Tolerance;
use common::gpu;

/// Runs `graph` on the CPU and on `gpu` (outputs poisoned first) and compares every output.
/// Returns the GPU plan's conv paths.
fn check(op: &str, gpu: &GpuBackend, graph: &Graph, inputs: &[Tensor]) -> Vec<ConvPath> {
    let shapes: Vec<Shape> = inputs.iter().map(Tensor::shape).collect();
    let refs: Vec<&Tensor> = inputs.iter().collect();
    let mut cpu_plan = CpuBackend::new()
        .compile(graph, &shapes)
        .unwrap_or_else(|e| panic!("{op} {shapes:?}: cpu compile: {e}"));
    let want = cpu_plan.run(&refs).expect("cpu run");
    let mut plan = gpu
        .compile_gpu(graph, &shapes)
        .unwrap_or_else(|e| panic!("{op} {shapes:?}: gpu compile: {e}"));
    plan.poison(f32::NAN);
    let got = plan
        .run(&refs)
        .unwrap_or_else(|e| panic!("{op} {shapes:?}: gpu run: {e}"));
    assert_eq!(got.len(), want.len());
    for (k, (g, w)) in got.iter().zip(&want).enumerate() {
        assert_eq!(g.shape(), w.shape(), "{op}: output {k} shape");
        Tolerance::GPU_PARITY.assert_close(
            &format!("{op} (output {k})"),
            &w.shape(),
            g.data(),
            w.data(),
        );
    }
    plan.conv_paths().iter().map(|(_, p)| *p).collect()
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

#[allow(clippy::too_many_arguments)]
fn conv(
    ic: usize,
    oc: usize,
    k: usize,
    stride: usize,
    padding: usize,
    groups: usize,
    act: Activation,
    seed: u64,
) -> Conv2d {
    Conv2d {
        weight: Tensor::random([oc, ic / groups, k, k], seed, -0.5, 0.5),
        bias: (!seed.is_multiple_of(3))
            .then(|| Tensor::random([1, 1, 1, oc], seed + 1, -0.5, 0.5).into_data()),
        stride,
        padding,
        groups,
        activation: act,
        dilation: 1,
    }
}

/// (ic, oc, k, stride, pad, groups, input shape, activation, expected fast path)
type ConvCase = (
    usize,
    usize,
    usize,
    usize,
    usize,
    usize,
    Shape,
    Activation,
    ConvPath,
);

#[test]
fn conv2d_every_path_matches_cpu() {
    let Some(gpu) = gpu("conv2d") else { return };
    use Activation::*;
    // (ic, oc, k, stride, pad, groups, input shape, activation, expected fast path)
    let cases: &[ConvCase] = &[
        (3, 5, 3, 1, 1, 1, [1, 3, 17, 23], Relu, ConvPath::Dense),
        (
            5,
            7,
            3,
            2,
            1,
            1,
            [2, 5, 9, 31],
            LeakyRelu(0.1),
            ConvPath::Dense,
        ),
        (3, 9, 5, 2, 2, 1, [1, 3, 17, 23], None, ConvPath::Dense),
        (6, 10, 3, 1, 0, 1, [1, 6, 8, 7], Sigmoid, ConvPath::Dense),
        (13, 70, 3, 1, 1, 1, [1, 13, 9, 11], Relu, ConvPath::Dense),
        (5, 7, 1, 1, 0, 1, [2, 5, 9, 31], None, ConvPath::Pointwise),
        (13, 37, 1, 1, 0, 1, [1, 13, 5, 7], Relu, ConvPath::Pointwise),
        (
            7,
            3,
            1,
            2,
            0,
            1,
            [1, 7, 9, 11],
            LeakyRelu(0.2),
            ConvPath::Dense,
        ),
        (
            6,
            6,
            3,
            1,
            1,
            6,
            [2, 6, 9, 31],
            Relu,
            ConvPath::Depthwise3x3,
        ),
        (
            5,
            5,
            3,
            1,
            0,
            5,
            [2, 5, 13, 21],
            LeakyRelu(0.1),
            ConvPath::Depthwise3x3,
        ),
        (
            9,
            9,
            3,
            1,
            1,
            9,
            [1, 9, 7, 3],
            Sigmoid,
            ConvPath::Depthwise3x3,
        ),
        (
            4,
            4,
            3,
            1,
            2,
            4,
            [1, 4, 5, 17],
            None,
            ConvPath::Depthwise3x3,
        ),
        (
            5,
            5,
            3,
            2,
            1,
            5,
            [1, 5, 17, 23],
            Sigmoid,
            ConvPath::Depthwise,
        ),
        (7, 7, 5, 1, 2, 7, [1, 7, 11, 9], None, ConvPath::Depthwise),
        (
            4,
            6,
            3,
            2,
            1,
            2,
            [1, 4, 11, 13],
            LeakyRelu(0.1),
            ConvPath::Generic,
        ),
        (6, 3, 3, 1, 1, 3, [2, 6, 7, 9], Relu, ConvPath::Generic),
    ];
    // Each path forced by its tiling (whatever the adapter's tuning picks), then the tuned one.
    let register_blocked = gpu.clone().with_tiling(Tiling::default()).unwrap();
    let tilings: [(&str, Tiling, PathOf); 4] = [
        ("other tiling", other_tiling(), without_unrolled_3x3),
        ("workgroup tiles", workgroup_tiling(), tiled_path),
        (
            "other workgroup tiles",
            other_workgroup_tiling(),
            tiled_path,
        ),
        (
            "uniform weight windows",
            uniform_window_tiling(),
            uniform_path,
        ),
    ];
    for (i, &(ic, oc, k, s, p, g, shape, act, path)) in cases.iter().enumerate() {
        let c = conv(ic, oc, k, s, p, g, act, 10 + i as u64);
        let graph = single(Op::Conv2d(c), &[ic]);
        let x = [Tensor::random(shape, 100 + i as u64, -1.0, 1.0)];
        let name = format!("conv2d {k}×{k} s{s} p{p} g{g} {ic}→{oc} {act:?}");
        assert_eq!(
            check(&name, &register_blocked, &graph, &x),
            vec![path],
            "{name}: kernel"
        );
        let generic = gpu.clone().with_generic_convs(true);
        let generic_name = format!("{name} (generic kernel)");
        assert_eq!(
            check(&generic_name, &generic, &graph, &x),
            vec![ConvPath::Generic]
        );
        // Other tilings (as a real GPU might prefer) compute the same thing.
        for (what, tiling, path_of) in tilings {
            let backend = gpu.clone().with_tiling(tiling).unwrap();
            let want = path_of(path);
            let got = check(&format!("{name} ({what})"), &backend, &graph, &x);
            assert_eq!(got, vec![want], "{name} ({what}): kernel");
        }
        let tuned = gpu
            .clone()
            .with_tiling(fusionseg::backend::gpu::tuned_tiling(gpu.context()))
            .unwrap();
        check(&format!("{name} (tuned tiling)"), &tuned, &graph, &x);
    }
}

/// A tiling with every texel kernel on ([`ConvPath::DenseTexel`], [`ConvPath::PointwiseTexel`],
/// [`ConvPath::Depthwise3x3Texel`]), register blocks unlike the defaults.
fn texel_tiling() -> Tiling {
    Tiling {
        dense_ocb: 4,
        dense_xb: 8,
        pw_ocb: 8,
        pw_pb: 8,
        dense_texel: true,
        pw_texel: true,
        dw_texel: true,
        ..Tiling::default()
    }
}

#[test]
fn conv2d_texel_paths_match_cpu() {
    let Some(gpu) = gpu("conv2d texel paths") else {
        return;
    };
    use Activation::*;
    // Widths a multiple of 4 (plane sizes for the pointwise GEMM) take the texel kernels:
    // odd heights, channel counts and batch, ragged blocks at the right and bottom edges,
    // strides 1 and 2, pads 0 to 3; the others fall back to the storage kernels.
    let cases: &[ConvCase] = &[
        (3, 5, 3, 1, 1, 1, [1, 3, 17, 20], Relu, ConvPath::DenseTexel),
        (
            5,
            7,
            3,
            2,
            1,
            1,
            [2, 5, 9, 28],
            LeakyRelu(0.1),
            ConvPath::DenseTexel,
        ),
        (3, 9, 5, 2, 2, 1, [1, 3, 17, 36], None, ConvPath::DenseTexel),
        (
            6,
            10,
            3,
            1,
            0,
            1,
            [1, 6, 8, 12],
            Sigmoid,
            ConvPath::DenseTexel,
        ),
        (3, 6, 7, 2, 3, 1, [1, 3, 13, 24], Relu, ConvPath::DenseTexel),
        (13, 11, 3, 1, 1, 1, [1, 13, 9, 11], Relu, ConvPath::Dense),
        (
            5,
            7,
            1,
            1,
            0,
            1,
            [2, 5, 9, 12],
            None,
            ConvPath::PointwiseTexel,
        ),
        (
            13,
            37,
            1,
            1,
            0,
            1,
            [1, 13, 5, 4],
            Relu,
            ConvPath::PointwiseTexel,
        ),
        (13, 37, 1, 1, 0, 1, [1, 13, 3, 7], Relu, ConvPath::Pointwise),
        (
            6,
            6,
            3,
            1,
            1,
            6,
            [2, 6, 9, 32],
            Relu,
            ConvPath::Depthwise3x3Texel,
        ),
        (
            9,
            9,
            3,
            1,
            1,
            9,
            [1, 9, 7, 4],
            Sigmoid,
            ConvPath::Depthwise3x3Texel,
        ),
        (
            5,
            5,
            3,
            1,
            1,
            5,
            [1, 5, 13, 20],
            LeakyRelu(0.1),
            ConvPath::Depthwise3x3Texel,
        ),
        (
            5,
            5,
            3,
            1,
            0,
            5,
            [2, 5, 13, 20],
            None,
            ConvPath::Depthwise3x3,
        ),
        (
            6,
            6,
            3,
            1,
            1,
            6,
            [1, 6, 9, 30],
            Relu,
            ConvPath::Depthwise3x3,
        ),
    ];
    let texel = gpu.clone().with_tiling(texel_tiling()).unwrap();
    // The dense kernel's other register block among the tuner's candidates (lavapipe's pick).
    let dense_blocks = [(4, 12)].map(|(dense_ocb, dense_xb)| {
        let tiling = Tiling {
            dense_ocb,
            dense_xb,
            ..texel_tiling()
        };
        (
            dense_ocb,
            dense_xb,
            gpu.clone().with_tiling(tiling).unwrap(),
        )
    });
    for (i, &(ic, oc, k, s, p, g, shape, act, path)) in cases.iter().enumerate() {
        let c = conv(ic, oc, k, s, p, g, act, 40 + i as u64);
        let graph = single(Op::Conv2d(c), &[ic]);
        let x = [Tensor::random(shape, 140 + i as u64, -1.0, 1.0)];
        let name = format!("conv2d {k}×{k} s{s} p{p} g{g} {ic}→{oc} {shape:?} (texels)");
        assert_eq!(
            check(&name, &texel, &graph, &x),
            vec![path],
            "{name}: kernel"
        );
        if path != ConvPath::DenseTexel {
            continue;
        }
        for (ocb, xb, backend) in &dense_blocks {
            let name = format!("{name}, {ocb} channels × {xb} pixels");
            assert_eq!(
                check(&name, backend, &graph, &x),
                vec![path],
                "{name}: kernel"
            );
        }
    }
}

/// Several texel convs in one plan share input textures, each filled just before its conv:
/// a chain whose later convs read tensors the earlier ones' copies no longer hold.
#[test]
fn texel_convs_in_one_plan_match_cpu() {
    let Some(gpu) = gpu("texel plan") else { return };
    let mut g = Graph::new();
    let x = g.input("x", 3);
    let a = g.push(
        "a",
        Op::Conv2d(conv(3, 8, 3, 1, 1, 1, Activation::Relu, 70)),
        vec![x],
    );
    let b = g.push(
        "b",
        Op::Conv2d(conv(8, 8, 3, 1, 1, 8, Activation::None, 71)),
        vec![a],
    );
    let c = g.push(
        "c",
        Op::Conv2d(conv(8, 6, 1, 1, 0, 1, Activation::Relu, 72)),
        vec![b],
    );
    let d = g.push(
        "d",
        Op::Conv2d(conv(8, 6, 3, 2, 1, 1, Activation::None, 73)),
        vec![a],
    );
    let e = g.push(
        "e",
        Op::Conv2d(conv(6, 4, 1, 1, 0, 1, Activation::Sigmoid, 74)),
        vec![c],
    );
    g.output(e);
    g.output(d);
    let texel = gpu.clone().with_tiling(texel_tiling()).unwrap();
    let inputs = [Tensor::random([2, 3, 11, 16], 75, -1.0, 1.0)];
    let paths = check("texel plan", &texel, &g, &inputs);
    assert_eq!(
        paths,
        vec![
            ConvPath::DenseTexel,
            ConvPath::Depthwise3x3Texel,
            ConvPath::PointwiseTexel,
            ConvPath::DenseTexel,
            ConvPath::PointwiseTexel,
        ]
    );
}

/// The path a conv takes under some tiling, from its path under the defaults.
type PathOf = fn(ConvPath) -> ConvPath;

/// The path a conv takes when the tiling turns the unrolled depthwise 3×3 kernel off.
fn without_unrolled_3x3(path: ConvPath) -> ConvPath {
    match path {
        ConvPath::Depthwise3x3 => ConvPath::Depthwise,
        other => other,
    }
}

/// The workgroup-memory twin of a register-blocked path (the unrolled depthwise 3×3 off).
fn tiled_path(path: ConvPath) -> ConvPath {
    match without_unrolled_3x3(path) {
        ConvPath::Dense => ConvPath::DenseTiled,
        ConvPath::Pointwise => ConvPath::PointwiseTiled,
        ConvPath::Depthwise => ConvPath::DepthwiseTiled,
        other => other,
    }
}

/// The path a conv takes with [`uniform_window_tiling`].
fn uniform_path(path: ConvPath) -> ConvPath {
    match without_unrolled_3x3(path) {
        ConvPath::Pointwise => ConvPath::PointwiseUniform,
        other => other,
    }
}

/// The pointwise GEMM with its weights in small uniform windows: 60 vec4s hold two blocks of
/// 8 channels of a 13-channel input, so 13→37 takes windows of 2, 2 and 1 blocks, the last
/// block ragged.
fn uniform_window_tiling() -> Tiling {
    Tiling {
        pw_ocb: 8,
        pw_window: Some(60),
        ..other_tiling()
    }
}

/// A tiling unlike the lavapipe defaults in every field of the register-blocked kernels.
fn other_tiling() -> Tiling {
    Tiling {
        wg_1d: 32,
        dense_ocb: 4,
        dense_xb: 3,
        dense_wg: (4, 16),
        pw_ocb: 8,
        pw_pb: 8,
        pw_wg: 32,
        dw_xb: 3,
        dw_wg: (16, 2),
        dw_3x3: false,
        ..Tiling::default()
    }
}

/// Every fast conv on the workgroup-memory kernels, with tiles a real GPU might use.
fn workgroup_tiling() -> Tiling {
    let gemm = GemmTile {
        bm: 64,
        bn: 64,
        bk: 16,
        tm: 4,
        tn: 4,
    };
    Tiling {
        dense_gemm: Some(gemm),
        pw_gemm: Some(GemmTile {
            bm: 32,
            bn: 128,
            bk: 8,
            tm: 4,
            tn: 8,
        }),
        dw_tile: Some(DepthwiseTile {
            wg: (8, 8),
            xb: 4,
            yb: 2,
        }),
        dw_3x3: false,
        ..Tiling::default()
    }
}

/// Small, odd workgroup tiles: many tiles per conv, ragged edges in every dimension, a tap
/// count that is not a multiple of the step (the weights' zero rows are read).
fn other_workgroup_tiling() -> Tiling {
    let gemm = GemmTile {
        bm: 8,
        bn: 16,
        bk: 5,
        tm: 4,
        tn: 4,
    };
    Tiling {
        dense_gemm: Some(gemm),
        pw_gemm: Some(GemmTile { bk: 3, ..gemm }),
        dw_tile: Some(DepthwiseTile {
            wg: (4, 2),
            xb: 3,
            yb: 2,
        }),
        ..other_tiling()
    }
}

#[test]
fn conv_transpose2d_matches_cpu() {
    let Some(gpu) = gpu("conv_transpose2d") else {
        return;
    };
    // (ic, oc, k, stride, pad, output_padding, shape)
    let cases: &[(usize, usize, usize, usize, usize, usize, Shape)] = &[
        (3, 5, 2, 2, 0, 0, [1, 3, 9, 11]),
        (5, 3, 3, 2, 1, 1, [2, 5, 7, 5]),
        (4, 6, 4, 2, 1, 0, [1, 4, 5, 9]),
        (6, 2, 3, 1, 1, 0, [1, 6, 7, 7]),
    ];
    for (i, &(ic, oc, k, s, p, op, shape)) in cases.iter().enumerate() {
        let c = ConvTranspose2d {
            weight: Tensor::random([ic, oc, k, k], 30 + i as u64, -0.5, 0.5),
            bias: Some(Tensor::random([1, 1, 1, oc], 40 + i as u64, -0.5, 0.5).into_data()),
            stride: s,
            padding: p,
            output_padding: op,
            activation: if i % 2 == 0 {
                Activation::Relu
            } else {
                Activation::None
            },
        };
        let graph = single(Op::ConvTranspose2d(c), &[ic]);
        let x = [Tensor::random(shape, 50 + i as u64, -1.0, 1.0)];
        check(
            &format!("conv_transpose2d {k}×{k} s{s} p{p} op{op}"),
            &gpu,
            &graph,
            &x,
        );
    }
}

#[test]
fn pointwise_ops_match_cpu() {
    let Some(gpu) = gpu("pointwise ops") else {
        return;
    };
    let shapes: [Shape; 2] = [[1, 3, 17, 23], [2, 5, 9, 31]];
    for (i, &shape) in shapes.iter().enumerate() {
        let c = shape[1];
        let seed = 200 + 10 * i as u64;
        let x = [Tensor::random(shape, seed, -3.0, 3.0)];
        for act in [
            Activation::None,
            Activation::Relu,
            Activation::LeakyRelu(0.15),
            Activation::Sigmoid,
        ] {
            check(
                &format!("activation {act:?}"),
                &gpu,
                &single(Op::Activation(act), &[c]),
                &x,
            );
        }
        let affine = Op::Affine {
            scale: 2.0 / 255.0,
            shift: -1.0,
        };
        check("affine", &gpu, &single(affine, &[c]), &x);
        let bn = BatchNorm {
            gamma: Tensor::random([1, 1, 1, c], seed + 1, 0.5, 1.5).into_data(),
            beta: Tensor::random([1, 1, 1, c], seed + 2, -0.5, 0.5).into_data(),
            running_mean: Tensor::random([1, 1, 1, c], seed + 3, -0.5, 0.5).into_data(),
            running_var: Tensor::random([1, 1, 1, c], seed + 4, 0.5, 2.0).into_data(),
            eps: 1e-5,
            momentum: 0.1,
        };
        check(
            "batch_norm (unfolded)",
            &gpu,
            &single(Op::BatchNorm(bn), &[c]),
            &x,
        );
        let two = [x[0].clone(), Tensor::random(shape, seed + 5, -1.0, 1.0)];
        check("add", &gpu, &single(Op::Add, &[c, c]), &two);
        check("softmax", &gpu, &single(Op::Softmax, &[c]), &x);
        check("max_pool2x2", &gpu, &single(Op::MaxPool2x2, &[c]), &x);
    }
}

#[test]
fn resize_and_concat_match_cpu() {
    let Some(gpu) = gpu("resize/concat") else {
        return;
    };
    let x = [Tensor::random([2, 3, 9, 13], 300, -1.0, 1.0)];
    for mode in [ResizeMode::Nearest, ResizeMode::Bilinear] {
        for size in [
            SizeRef::Fixed(17, 23),
            SizeRef::Fixed(5, 6),
            SizeRef::Fixed(9, 13),
            SizeRef::Fixed(31, 7),
            SizeRef::Scale(2),
        ] {
            let g = single(Op::Resize { mode, size }, &[3]);
            check(&format!("resize {mode:?} {size:?}"), &gpu, &g, &x);
        }
    }
    let parts = [
        Tensor::random([2, 3, 7, 9], 301, -1.0, 1.0),
        Tensor::random([2, 1, 7, 9], 302, -1.0, 1.0),
        Tensor::random([2, 5, 7, 9], 303, -1.0, 1.0),
    ];
    check(
        "concat 3+1+5",
        &gpu,
        &single(Op::Concat, &[3, 1, 5]),
        &parts,
    );
}

/// A small encoder–decoder touching every op kind, in training form (BN and activations as
/// separate nodes, dropout), so compile-time folding is exercised too.
fn multi_node_graph() -> Graph {
    let mut g = Graph::new();
    let x = g.input("x", 3);
    let t = g.input("t", 1);
    let n = g.push(
        "norm",
        Op::Affine {
            scale: 0.5,
            shift: -0.25,
        },
        vec![x],
    );
    let c1 = g.push(
        "enc.0.conv",
        Op::Conv2d(conv(3, 6, 3, 1, 1, 1, Activation::None, 1)),
        vec![n],
    );
    let bn = g.push(
        "enc.0.bn",
        Op::BatchNorm(BatchNorm {
            gamma: vec![1.2, 0.8, 1.0, 1.1, 0.9, 1.3],
            beta: vec![0.1, -0.1, 0.0, 0.2, -0.2, 0.05],
            running_mean: vec![0.0, 0.1, -0.1, 0.2, 0.0, -0.2],
            running_var: vec![1.0, 0.5, 2.0, 1.5, 0.8, 1.2],
            eps: 1e-5,
            momentum: 0.1,
        }),
        vec![c1],
    );
    let a = g.push(
        "enc.0.act",
        Op::Activation(Activation::LeakyRelu(0.1)),
        vec![bn],
    );
    let p = g.push("enc.0.pool", Op::MaxPool2x2, vec![a]);
    let dw = g.push(
        "enc.1.dw",
        Op::Conv2d(conv(6, 6, 3, 1, 1, 6, Activation::Relu, 2)),
        vec![p],
    );
    let pw = g.push(
        "enc.1.pw",
        Op::Conv2d(conv(6, 10, 1, 1, 0, 1, Activation::Relu, 3)),
        vec![dw],
    );
    let d = g.push("drop", Op::Dropout { keep: 0.8 }, vec![pw]);
    let s2 = g.push(
        "enc.2",
        Op::Conv2d(conv(10, 8, 5, 2, 2, 1, Activation::Relu, 4)),
        vec![d],
    );
    let up = g.push(
        "dec.up",
        Op::ConvTranspose2d(ConvTranspose2d {
            weight: Tensor::random([8, 4, 2, 2], 5, -0.5, 0.5),
            bias: Some(vec![0.1, 0.0, -0.1, 0.2]),
            stride: 2,
            padding: 0,
            output_padding: 0,
            activation: Activation::None,
        }),
        vec![s2],
    );
    let r = g.push(
        "dec.resize",
        Op::Resize {
            mode: ResizeMode::Bilinear,
            size: SizeRef::Like(x),
        },
        vec![up],
    );
    let tn = g.push(
        "thermal.resize",
        Op::Resize {
            mode: ResizeMode::Nearest,
            size: SizeRef::Like(x),
        },
        vec![t],
    );
    let cat = g.push("dec.cat", Op::Concat, vec![r, n, tn]);
    let head = g.push(
        "head",
        Op::Conv2d(conv(8, 3, 3, 1, 1, 1, Activation::None, 6)),
        vec![cat],
    );
    let skip = g.push(
        "skip",
        Op::Conv2d(conv(8, 3, 1, 1, 0, 1, Activation::None, 7)),
        vec![cat],
    );
    let sum = g.push("sum", Op::Add, vec![head, skip]);
    let prob = g.push("prob", Op::Softmax, vec![sum]);
    let fg = g.push("fg", Op::Activation(Activation::Sigmoid), vec![head]);
    g.output(prob);
    g.output(fg);
    g
}

#[test]
fn multi_node_plan_matches_cpu_and_reuses_buffers() {
    let Some(gpu) = gpu("multi-node plan") else {
        return;
    };
    let g = multi_node_graph();
    let inputs = [
        Tensor::random([1, 3, 19, 27], 400, 0.0, 1.0),
        Tensor::random([1, 1, 10, 14], 401, 0.0, 1.0),
    ];
    let register_blocked = gpu.clone().with_tiling(Tiling::default()).unwrap();
    let paths = check("multi-node plan", &register_blocked, &g, &inputs);
    assert!(paths.contains(&ConvPath::Depthwise3x3) && paths.contains(&ConvPath::Pointwise));
    assert!(paths.contains(&ConvPath::Dense));
    let tiled = gpu.clone().with_tiling(workgroup_tiling()).unwrap();
    let paths = check("multi-node plan (workgroup tiles)", &tiled, &g, &inputs);
    for p in [
        ConvPath::DepthwiseTiled,
        ConvPath::PointwiseTiled,
        ConvPath::DenseTiled,
    ] {
        assert!(paths.contains(&p), "{p:?} missing from {paths:?}");
    }
    check("multi-node plan (tuned tiling)", &gpu, &g, &inputs);
    let shapes: Vec<Shape> = inputs.iter().map(Tensor::shape).collect();
    let plan = gpu.compile_gpu(&g, &shapes).unwrap();
    let nodes = g.fold_for_inference().unwrap().nodes.len();
    assert!(
        plan.buffer_count() < nodes,
        "{} buffers for {nodes} nodes: intermediates are not shared",
        plan.buffer_count()
    );
    // Running again on the same plan (buffers reused across runs) gives the same result.
    let generic = gpu.clone().with_generic_convs(true);
    check("multi-node plan (generic convs)", &generic, &g, &inputs);
}

#[test]
fn outputs_stay_on_device_and_match_readback() {
    let Some(gpu) = gpu("run_on_device") else {
        return;
    };
    let g = multi_node_graph();
    let inputs = [
        Tensor::random([2, 3, 8, 10], 500, 0.0, 1.0),
        Tensor::random([2, 1, 4, 5], 501, 0.0, 1.0),
    ];
    let refs: Vec<&Tensor> = inputs.iter().collect();
    let shapes: Vec<Shape> = inputs.iter().map(Tensor::shape).collect();
    let mut plan = gpu.compile_gpu(&g, &shapes).unwrap();
    let read = plan.run(&refs).unwrap();
    plan.poison(f32::NAN);
    plan.run_on_device(&refs).unwrap();
    for (i, want) in read.iter().enumerate() {
        let got = plan
            .context()
            .read_buffer_f32(plan.output_buffer(i), want.len())
            .unwrap();
        Tolerance::EXACT.assert_close("run_on_device", &want.shape(), &got, want.data());
    }
    // Twice in a row on the same plan gives identical results.
    let again = plan.run(&refs).unwrap();
    assert_eq!(again, read);
}

#[test]
fn bad_inputs_and_adapter_names_are_clear_errors() {
    let err = GpuContext::with_adapter_name(Some("no-such-adapter-42"))
        .unwrap_err()
        .to_string();
    assert!(err.contains("no-such-adapter-42"), "{err}");
    let Some(gpu) = gpu("bad inputs") else { return };
    let g = single(
        Op::Conv2d(conv(3, 4, 3, 1, 1, 1, Activation::None, 9)),
        &[3],
    );
    let err = gpu
        .compile_gpu(&g, &[[1, 4, 8, 8]])
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("3 channels") && err.contains("[1, 4, 8, 8]"),
        "{err}"
    );
    let mut plan = gpu.compile_gpu(&g, &[[1, 3, 8, 8]]).unwrap();
    let err = plan
        .run(&[&Tensor::zeros([1, 3, 8, 9])])
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("[1, 3, 8, 8]") && err.contains("[1, 3, 8, 9]"),
        "{err}"
    );
    assert!(plan.run(&[]).is_err());
}

#[test]
fn dropped_plans_return_buffers_to_the_pool() {
    if gpu("buffer pool").is_none() {
        return;
    }
    // A private context so other tests' plans do not disturb the counters.
    let gpu = GpuBackend::from_context(GpuContext::new().expect("context opened above"));
    let g = multi_node_graph();
    let shapes = [[1, 3, 12, 16], [1, 1, 6, 8]];
    let plan = gpu.compile_gpu(&g, &shapes).unwrap();
    let held = plan.buffer_count();
    let after_first = gpu.context().pool_stats();
    assert_eq!(after_first.free, 0);
    drop(plan);
    assert_eq!(gpu.context().pool_stats().free, held);
    let again = gpu.compile_gpu(&g, &shapes).unwrap();
    let stats = gpu.context().pool_stats();
    assert_eq!(
        stats.created, after_first.created,
        "second plan allocated new buffers"
    );
    assert_eq!(stats.free, 0);
    drop(again);
}
