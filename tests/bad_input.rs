//! Bad input to tensors, `.npy` files, CPU ops and plans: each a clear `Err` whose message
//! names the op / file / shape at fault — never a panic. The graph and plan cases run on the
//! CPU and on the GPU backend (`<case>_cpu`, `<case>_gpu`; the GPU cases skip without an adapter
//! unless `FUSIONSEG_REQUIRE_GPU` is set), with the same messages.

use fusionseg::backend::cpu::ops;
use fusionseg::nn::graph::{
    Activation, BatchNorm, Conv2d, ConvTranspose2d, Graph, Op, ResizeMode, SizeRef,
};
use fusionseg::{Error, Shape, Tensor};
use std::path::PathBuf;

#[macro_use]
mod common;
use common::backends::TestBackend;
use common::one_op_graph;

for_each_backend! {
    graphs_with_bad_ops_are_refused =>
        graphs_with_bad_ops_are_refused_cpu, graphs_with_bad_ops_are_refused_gpu;
    plan_rejects_wrong_inputs => plan_rejects_wrong_inputs_cpu, plan_rejects_wrong_inputs_gpu;
}

fn conv(oc: usize, icg: usize, k: usize, groups: usize) -> Conv2d {
    Conv2d {
        weight: Tensor::random([oc, icg, k, k], 1, -1.0, 1.0),
        bias: None,
        stride: 1,
        padding: 1,
        groups,
        activation: Activation::None,
        dilation: 1,
    }
}

/// The message of a shape error (fails the test on any other outcome).
fn shape_msg<T: std::fmt::Debug>(r: fusionseg::Result<T>) -> String {
    match r {
        Err(Error::Shape(m)) => m,
        other => panic!("expected a shape error, got {other:?}"),
    }
}

#[test]
fn conv_shape_mismatches_are_errors() {
    let x = Tensor::zeros([1, 4, 8, 8]);
    let m = shape_msg(ops::conv2d(&x, &conv(8, 3, 3, 1)));
    assert!(
        m.contains("conv2d") && m.contains("[8, 3, 3, 3]") && m.contains("[1, 4, 8, 8]"),
        "{m}"
    );

    let m = shape_msg(ops::conv2d(&x, &conv(6, 1, 3, 4)));
    assert!(m.contains("groups 4"), "{m}");

    let mut c = conv(8, 4, 3, 1);
    c.bias = Some(vec![0.0; 7]);
    let m = shape_msg(ops::conv2d(&x, &c));
    assert!(m.contains("bias has 7 values"), "{m}");

    let mut big = conv(2, 4, 11, 1);
    big.padding = 0;
    let m = shape_msg(ops::conv2d(&x, &big));
    assert!(m.contains("11×11 kernel") && m.contains("8×8 input"), "{m}");

    let mut s0 = conv(2, 4, 3, 1);
    s0.stride = 0;
    assert!(shape_msg(ops::conv2d(&x, &s0)).contains("stride 0"));

    let ct = ConvTranspose2d {
        weight: Tensor::zeros([3, 2, 3, 3]),
        bias: None,
        stride: 2,
        padding: 1,
        output_padding: 0,
        activation: Activation::None,
    };
    let m = shape_msg(ops::conv_transpose2d(&x, &ct));
    assert!(
        m.contains("conv_transpose2d") && m.contains("[3, 2, 3, 3]"),
        "{m}"
    );
    let mut ct_pad = ct.clone();
    ct_pad.weight = Tensor::zeros([4, 2, 1, 1]);
    ct_pad.padding = 8;
    let m = shape_msg(ops::conv_transpose2d(&x, &ct_pad));
    assert!(m.contains("padding 8 too large"), "{m}");
}

#[test]
fn elementwise_shape_mismatches_are_errors() {
    let a = Tensor::zeros([1, 3, 8, 8]);
    let b = Tensor::zeros([1, 3, 8, 9]);
    let m = shape_msg(ops::add(&a, &b));
    assert!(
        m.contains("add: shapes differ: [1, 3, 8, 8] vs [1, 3, 8, 9]"),
        "{m}"
    );
    let m = shape_msg(ops::concat(&[&a, &b]));
    assert!(m.contains("concat: inputs differ in n/h/w"), "{m}");
    let m = shape_msg(ops::concat(&[]));
    assert!(m.contains("concat: no inputs"), "{m}");
    let m = shape_msg(ops::max_pool2x2(&Tensor::zeros([1, 3, 1, 8])));
    assert!(
        m.contains("max_pool2x2") && m.contains("smaller than 2×2"),
        "{m}"
    );
    let bn = BatchNorm::identity(2);
    let m = shape_msg(ops::batch_norm_eval(&a, &bn));
    assert!(m.contains("batch_norm") && m.contains("3 channels"), "{m}");
}

#[test]
fn zero_sized_tensors_are_errors() {
    let z = Tensor::zeros([1, 4, 0, 8]);
    for m in [
        shape_msg(ops::conv2d(&z, &conv(2, 4, 3, 1))),
        shape_msg(ops::max_pool2x2(&z)),
        shape_msg(ops::resize(&z, ResizeMode::Bilinear, 4, 4)),
        shape_msg(ops::add(&z, &z)),
        shape_msg(ops::concat(&[&z])),
    ] {
        assert!(m.contains("zero-sized input [1, 4, 0, 8]"), "{m}");
    }
    let x = Tensor::zeros([1, 2, 4, 4]);
    let m = shape_msg(ops::resize(&x, ResizeMode::Nearest, 0, 3));
    assert!(m.contains("resize: zero-sized target 0×3"), "{m}");
    let ct = ConvTranspose2d {
        weight: Tensor::zeros([4, 2, 3, 3]),
        bias: None,
        stride: 2,
        padding: 1,
        output_padding: 0,
        activation: Activation::None,
    };
    assert!(shape_msg(ops::conv_transpose2d(&z, &ct)).contains("zero-sized input"));
    // Point-wise ops on empty tensors return empty tensors.
    assert!(ops::softmax_channels(&z).is_empty());
    assert!(ops::activation(&z, Activation::Relu).is_empty());
    let m = shape_msg(Tensor::new([1, 2, 3, 4], vec![0.0; 23]));
    assert!(m.contains("[1, 2, 3, 4] needs 24 elements, got 23"), "{m}");
}

/// A fresh temp directory for this test process.
fn temp_dir(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("fusionseg-bad-input-{tag}-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn format_msg(r: fusionseg::Result<Tensor>, path: &PathBuf) -> String {
    match r {
        Err(Error::Format { path: p, msg }) => {
            assert_eq!(&p, path);
            msg
        }
        other => panic!(
            "expected a format error for {}, got {other:?}",
            path.display()
        ),
    }
}

#[test]
fn bad_npy_files_are_errors_naming_the_file() {
    let dir = temp_dir("npy");
    let t = Tensor::random([1, 2, 3, 5], 7, -1.0, 1.0);
    let good = dir.join("good.npy");
    t.write_npy(&good).unwrap();
    assert_eq!(Tensor::read_npy(&good).unwrap(), t);
    let bytes = std::fs::read(&good).unwrap();

    let truncated = dir.join("truncated.npy");
    std::fs::write(&truncated, &bytes[..bytes.len() - 5]).unwrap();
    let m = format_msg(Tensor::read_npy(&truncated), &truncated);
    assert!(
        m.contains("truncated data") && m.contains("120 bytes"),
        "{m}"
    );

    let header_cut = dir.join("header_cut.npy");
    std::fs::write(&header_cut, &bytes[..40]).unwrap();
    let m = format_msg(Tensor::read_npy(&header_cut), &header_cut);
    assert!(m.contains("truncated .npy header"), "{m}");

    let wrong_dtype = dir.join("int32.npy");
    let text = String::from_utf8_lossy(&bytes[..128]).replace("<f4", "<i4");
    let mut edited = text.as_bytes().to_vec();
    edited[..10].copy_from_slice(&bytes[..10]);
    edited.extend_from_slice(&bytes[128..]);
    std::fs::write(&wrong_dtype, &edited).unwrap();
    let m = format_msg(Tensor::read_npy(&wrong_dtype), &wrong_dtype);
    assert!(m.contains("dtype '<i4' not supported"), "{m}");

    let not_npy = dir.join("text.npy");
    std::fs::write(&not_npy, b"just some text, not an array").unwrap();
    let m = format_msg(Tensor::read_npy(&not_npy), &not_npy);
    assert!(m.contains("bad magic"), "{m}");

    let missing = dir.join("missing.npy");
    let err = Tensor::read_npy(&missing).unwrap_err();
    assert!(matches!(err, Error::Io { .. }), "{err:?}");
    assert!(err.to_string().contains("missing.npy"), "{err}");
    std::fs::remove_dir_all(&dir).unwrap();
}

fn small_graph() -> Graph {
    let mut g = Graph::new();
    let x = g.input("rgb", 3);
    let c = g.push("conv", Op::Conv2d(conv(4, 3, 3, 1)), vec![x]);
    let p = g.push("pool", Op::MaxPool2x2, vec![c]);
    g.output(p);
    g
}

fn plan_rejects_wrong_inputs(backend: &TestBackend) {
    let g = small_graph();
    let mut plan = backend.plan("small graph", &g, &[[1, 3, 9, 11]]);
    let wrong = Tensor::zeros([1, 3, 9, 12]);
    let m = shape_msg(plan.run(&[&wrong]));
    assert!(
        m.contains("input 0 ('rgb') has shape [1, 3, 9, 12]") && m.contains("[1, 3, 9, 11]"),
        "{m}"
    );
    let right = Tensor::zeros([1, 3, 9, 11]);
    let m = shape_msg(plan.run(&[&right, &right]));
    assert!(
        m.contains("2 inputs given") && m.contains("compiled for 1"),
        "{m}"
    );
    assert_eq!(plan.run(&[&right]).unwrap()[0].shape(), [1, 4, 4, 5]);

    // Compile-time errors: wrong channel count, kernel larger than a pooled map, input count.
    let m = shape_msg(backend.try_plan(&g, &[[1, 4, 9, 11]]).map(|_| ()));
    assert!(m.contains("expects 3 channels"), "{m}");
    let m = shape_msg(backend.try_plan(&g, &[[1, 3, 1, 1]]).map(|_| ()));
    assert!(m.contains("pool") && m.contains("smaller than 2×2"), "{m}");
    let m = shape_msg(backend.try_plan(&g, &[]).map(|_| ()));
    assert!(m.contains("graph has 1 inputs, 0 shapes given"), "{m}");
}

/// (case, graph, input shapes, texts the compile error must contain): the op-level cases
/// above, each as a graph given to a backend, and op parameters that are not finite.
fn bad_graphs() -> Vec<(&'static str, Graph, Vec<Shape>, Vec<&'static str>)> {
    let x: Shape = [1, 4, 8, 8];
    let conv_op = |c: Conv2d| one_op_graph(Op::Conv2d(c), &[4]);
    let mut bias7 = conv(8, 4, 3, 1);
    bias7.bias = Some(vec![0.0; 7]);
    let mut big = conv(2, 4, 11, 1);
    big.padding = 0;
    let mut s0 = conv(2, 4, 3, 1);
    s0.stride = 0;
    let ct = |weight: Shape, padding: usize, bias: Option<Vec<f32>>| {
        let c = ConvTranspose2d {
            weight: Tensor::zeros(weight),
            bias,
            stride: 2,
            padding,
            output_padding: 0,
            activation: Activation::None,
        };
        one_op_graph(Op::ConvTranspose2d(c), &[4])
    };
    let mut bn_eps = BatchNorm::identity(4);
    bn_eps.eps = 0.0;
    vec![
        (
            "conv in-channels",
            conv_op(conv(8, 3, 3, 1)),
            vec![x],
            vec!["conv2d", "[8, 3, 3, 3]", "[1, 4, 8, 8]"],
        ),
        (
            "conv groups",
            conv_op(conv(6, 1, 3, 4)),
            vec![x],
            vec!["groups 4"],
        ),
        (
            "conv bias",
            conv_op(bias7),
            vec![x],
            vec!["bias has 7 values"],
        ),
        (
            "conv kernel too large",
            conv_op(big),
            vec![x],
            vec!["11×11 kernel", "8×8 input"],
        ),
        ("conv stride 0", conv_op(s0), vec![x], vec!["stride 0"]),
        (
            "transposed conv in-channels",
            ct([3, 2, 3, 3], 1, None),
            vec![x],
            vec!["conv_transpose2d", "[3, 2, 3, 3]"],
        ),
        (
            "transposed conv padding",
            ct([4, 2, 1, 1], 8, None),
            vec![x],
            vec!["padding 8 too large"],
        ),
        (
            "transposed conv bias",
            ct([4, 2, 3, 3], 1, Some(vec![0.0; 3])),
            vec![x],
            vec![
                "conv_transpose2d",
                "bias has 3 values for the 2 output channels",
            ],
        ),
        (
            "add shapes",
            one_op_graph(Op::Add, &[3, 3]),
            vec![[1, 3, 8, 8], [1, 3, 8, 9]],
            vec!["add: shapes differ: [1, 3, 8, 8] vs [1, 3, 8, 9]"],
        ),
        (
            "concat sizes",
            one_op_graph(Op::Concat, &[3, 3]),
            vec![[1, 3, 8, 8], [1, 3, 8, 9]],
            vec!["concat: inputs differ in n/h/w"],
        ),
        (
            "max-pool input",
            one_op_graph(Op::MaxPool2x2, &[3]),
            vec![[1, 3, 1, 8]],
            vec!["max_pool2x2", "smaller than 2×2"],
        ),
        (
            "batch norm channels",
            one_op_graph(Op::BatchNorm(BatchNorm::identity(2)), &[3]),
            vec![[1, 3, 8, 8]],
            vec!["batch_norm", "3 channels"],
        ),
        (
            "zero-sized input",
            conv_op(conv(2, 4, 3, 1)),
            vec![[1, 4, 0, 8]],
            vec!["zero-sized input [1, 4, 0, 8]"],
        ),
        (
            "zero-sized resize target",
            one_op_graph(
                Op::Resize {
                    mode: ResizeMode::Nearest,
                    size: SizeRef::Fixed(0, 3),
                },
                &[2],
            ),
            vec![[1, 2, 4, 4]],
            vec!["resize", "zero-sized target 0×3"],
        ),
        (
            "leaky ReLU slope",
            one_op_graph(Op::Activation(Activation::LeakyRelu(f32::NAN)), &[2]),
            vec![[1, 2, 4, 4]],
            vec!["leaky ReLU slope NaN is not finite"],
        ),
        (
            "affine scale",
            one_op_graph(
                Op::Affine {
                    scale: f32::INFINITY,
                    shift: 0.0,
                },
                &[2],
            ),
            vec![[1, 2, 4, 4]],
            vec!["affine", "scale inf and shift 0 must be finite"],
        ),
        (
            "batch norm eps",
            one_op_graph(Op::BatchNorm(bn_eps), &[4]),
            vec![x],
            vec!["batch_norm", "eps 0 must be positive and finite"],
        ),
    ]
}

/// Every graph of [`bad_graphs`] is refused by the backend's compiler with a message naming
/// what is wrong.
fn graphs_with_bad_ops_are_refused(backend: &TestBackend) {
    let cases = bad_graphs();
    assert_eq!(cases.len(), 17);
    for (case, g, shapes, needles) in cases {
        let m = match backend.try_plan(&g, &shapes) {
            Ok(_) => panic!("{case}: {} compiled a bad graph", backend.label()),
            Err(e) => e.to_string(),
        };
        for n in needles {
            assert!(
                m.contains(n),
                "{case} ({}): '{n}' not in: {m}",
                backend.label()
            );
        }
    }
}
