//! Every op's backward checked against central finite differences on small odd shapes.

use super::autograd::{backward, forward, ForwardOptions};
use super::params::{slots, slots_mut};
use crate::nn::graph::{
    Activation, BatchNorm, Conv2d, ConvTranspose2d, Graph, NodeId, Op, ResizeMode, SizeRef,
};
use crate::tensor::Tensor;

/// `L = Σ_o Σ out_o · R_o` in f64, for fixed random projections `R`.
fn loss(graph: &mut Graph, inputs: &[Tensor], proj: &[Tensor], opts: &ForwardOptions) -> f64 {
    let refs: Vec<&Tensor> = inputs.iter().collect();
    let tape = forward(graph, &refs, opts).unwrap();
    graph
        .outputs
        .iter()
        .zip(proj)
        .map(|(&o, r)| {
            tape.values[o]
                .data()
                .iter()
                .zip(r.data())
                .map(|(&a, &b)| a as f64 * b as f64)
                .sum::<f64>()
        })
        .sum()
}

/// Checks analytic gradients of inputs and every parameter slot against central differences
/// at up to `samples` positions each; `what` names the op under test in failures.
fn check(what: &str, graph: Graph, inputs: Vec<Tensor>, opts: ForwardOptions) {
    let mut opts = opts;
    opts.input_grads = true;
    let eps = 2e-3f32;
    let samples = 25;
    let mut g = graph.clone();
    let refs: Vec<&Tensor> = inputs.iter().collect();
    let tape = forward(&mut g, &refs, &opts).unwrap();
    let proj: Vec<Tensor> = graph
        .outputs
        .iter()
        .enumerate()
        .map(|(k, &o)| Tensor::random(tape.values[o].shape(), 900 + k as u64, -1.0, 1.0))
        .collect();
    let seeds: Vec<(NodeId, Tensor)> = graph.outputs.iter().copied().zip(proj.clone()).collect();
    let grads = backward(&g, &tape, &seeds).unwrap();
    let compare = |label: String, analytic: f32, numeric: f64| {
        let tol = 2e-2 * analytic.abs().max(numeric.abs() as f32) + 2e-3;
        assert!(
            (analytic as f64 - numeric).abs() <= tol as f64,
            "{what}: {label}: analytic {analytic} vs numeric {numeric}"
        );
    };
    // Inputs.
    for (k, x) in inputs.iter().enumerate() {
        let gx = grads.inputs[k].as_ref().expect("input gradient");
        let step = (x.len() / samples).max(1);
        for i in (0..x.len()).step_by(step) {
            let mut num = [0.0f64; 2];
            for (s, sign) in [1.0f32, -1.0].iter().enumerate() {
                let mut xs = inputs.clone();
                xs[k].data_mut()[i] += sign * eps;
                num[s] = loss(&mut graph.clone(), &xs, &proj, &opts);
            }
            compare(
                format!("input {k}[{i}]"),
                gx.data()[i],
                (num[0] - num[1]) / (2.0 * eps as f64),
            );
        }
    }
    // Parameters.
    for id in 0..graph.nodes.len() {
        for (slot, values) in slots(&graph.nodes[id].op).iter().enumerate() {
            let Some(ga) = grads.params.get(id, slot) else {
                continue;
            };
            let step = (values.len() / samples).max(1);
            for i in (0..values.len()).step_by(step) {
                let mut num = [0.0f64; 2];
                for (s, sign) in [1.0f32, -1.0].iter().enumerate() {
                    let mut gp = graph.clone();
                    slots_mut(&mut gp.nodes[id].op)[slot][i] += sign * eps;
                    num[s] = loss(&mut gp, &inputs, &proj, &opts);
                }
                compare(
                    format!("node '{}' slot {slot}[{i}]", graph.nodes[id].name),
                    ga[i],
                    (num[0] - num[1]) / (2.0 * eps as f64),
                );
            }
        }
    }
}

fn conv(
    oc: usize,
    icg: usize,
    k: usize,
    stride: usize,
    pad: usize,
    groups: usize,
    seed: u64,
) -> Op {
    Op::Conv2d(Conv2d {
        weight: Tensor::random([oc, icg, k, k], seed, -0.5, 0.5),
        bias: Some(Tensor::random([1, 1, 1, oc], seed + 1, -0.5, 0.5).into_data()),
        stride,
        padding: pad,
        groups,
        activation: Activation::None,
        dilation: 1,
    })
}

fn bn(c: usize, seed: u64) -> Op {
    Op::BatchNorm(BatchNorm {
        gamma: Tensor::random([1, 1, 1, c], seed, 0.5, 1.5).into_data(),
        beta: Tensor::random([1, 1, 1, c], seed + 1, -0.5, 0.5).into_data(),
        running_mean: vec![0.1; c],
        running_var: vec![1.3; c],
        eps: 1e-5,
        momentum: 0.1,
    })
}

fn single(op: Op, channels: usize) -> Graph {
    let mut g = Graph::new();
    let x = g.input("x", channels);
    let y = g.push("op", op, vec![x]);
    g.output(y);
    g
}

#[test]
fn conv2d_strided_padded_with_bias() {
    let g = single(conv(4, 3, 5, 2, 2, 1, 1), 3);
    check(
        "conv2d 5×5/2 pad 2",
        g,
        vec![Tensor::random([2, 3, 9, 7], 2, -1.0, 1.0)],
        ForwardOptions::train(0),
    );
}

#[test]
fn conv2d_grouped_and_depthwise() {
    let g = single(conv(4, 2, 3, 1, 1, 2, 3), 4);
    check(
        "conv2d groups 2",
        g,
        vec![Tensor::random([1, 4, 7, 5], 4, -1.0, 1.0)],
        ForwardOptions::train(0),
    );
    let g = single(conv(3, 1, 3, 2, 1, 3, 5), 3);
    check(
        "depthwise conv2d /2",
        g,
        vec![Tensor::random([2, 3, 7, 9], 6, -1.0, 1.0)],
        ForwardOptions::train(0),
    );
}

#[test]
fn depthwise_stride1_with_channel_multiplier_and_dense_with_uneven_remainders() {
    // Two outputs per input channel, stride 1: the direct depthwise kernel's contiguous path.
    let g = single(conv(6, 1, 3, 1, 1, 3, 11), 3);
    check(
        "depthwise conv2d ×2 multiplier",
        g,
        vec![Tensor::random([2, 3, 6, 9], 12, -1.0, 1.0)],
        ForwardOptions::train(0),
    );
    // 8 rows leave a remainder under stride 2 and 7 columns do not: the adjoint transposed
    // conv is computed one row longer and cropped.
    let g = single(conv(4, 3, 5, 2, 2, 1, 13), 3);
    check(
        "conv2d 5×5/2 on 8×7",
        g,
        vec![Tensor::random([1, 3, 8, 7], 14, -1.0, 1.0)],
        ForwardOptions::train(0),
    );
}

#[test]
fn conv2d_pointwise_with_fused_leaky_relu() {
    let mut op = conv(5, 3, 1, 1, 0, 1, 7);
    if let Op::Conv2d(c) = &mut op {
        c.activation = Activation::LeakyRelu(0.2);
    }
    check(
        "1×1 conv + fused leaky",
        single(op, 3),
        vec![Tensor::random([2, 3, 5, 3], 8, -1.0, 1.0)],
        ForwardOptions::train(0),
    );
}

#[test]
fn conv_transpose2d_stride2_output_padding() {
    let op = Op::ConvTranspose2d(ConvTranspose2d {
        weight: Tensor::random([3, 2, 5, 5], 9, -0.5, 0.5),
        bias: Some(vec![0.1, -0.2]),
        stride: 2,
        padding: 2,
        output_padding: 1,
        activation: Activation::None,
    });
    let g = single(op, 3);
    let s = g.infer_shapes(&[[2, 3, 4, 5]]).unwrap();
    assert_eq!(s[1], [2, 2, 8, 10]);
    check(
        "conv_transpose2d 5×5/2",
        g,
        vec![Tensor::random([2, 3, 4, 5], 10, -1.0, 1.0)],
        ForwardOptions::train(0),
    );
}

#[test]
fn batch_norm_training_and_eval_mode() {
    // BN followed by a sigmoid so the projection loss is not invariant to the normalisation.
    let mut g = Graph::new();
    let x = g.input("x", 3);
    let b = g.push("bn", bn(3, 11), vec![x]);
    let s = g.push("act", Op::Activation(Activation::Sigmoid), vec![b]);
    g.output(s);
    let x0 = Tensor::random([3, 3, 5, 3], 12, -2.0, 1.0);
    check(
        "batch_norm (train)",
        g.clone(),
        vec![x0.clone()],
        ForwardOptions::train(0),
    );
    check("batch_norm (eval)", g, vec![x0], ForwardOptions::eval());
}

#[test]
fn activations_relu_leaky_sigmoid_tanh() {
    for (name, a) in [
        ("relu", Activation::Relu),
        ("leaky_relu", Activation::LeakyRelu(0.1)),
        ("sigmoid", Activation::Sigmoid),
        ("tanh", Activation::Tanh),
    ] {
        let g = single(Op::Activation(a), 2);
        check(
            name,
            g,
            vec![Tensor::random([2, 2, 5, 3], 13, -1.0, 1.0)],
            ForwardOptions::train(0),
        );
    }
}

#[test]
fn max_pool_odd_size() {
    let g = single(Op::MaxPool2x2, 2);
    check(
        "max_pool2x2 7×9",
        g,
        vec![Tensor::random([2, 2, 7, 9], 14, -1.0, 1.0)],
        ForwardOptions::train(0),
    );
}

#[test]
fn resize_nearest_and_bilinear() {
    for mode in [
        ResizeMode::Nearest,
        ResizeMode::Bilinear,
        ResizeMode::BilinearAlignCorners,
    ] {
        for size in [
            SizeRef::Fixed(11, 7),
            SizeRef::Fixed(3, 2),
            SizeRef::Scale(2),
            // The input's own size: an identity, passed through.
            SizeRef::Fixed(5, 4),
        ] {
            let g = single(Op::Resize { mode, size }, 2);
            check(
                &format!("resize {mode:?} {size:?}"),
                g,
                vec![Tensor::random([2, 2, 5, 4], 15, -1.0, 1.0)],
                ForwardOptions::train(0),
            );
        }
    }
}

#[test]
fn concat_add_affine_softmax() {
    let mut g = Graph::new();
    let x = g.input("x", 2);
    let y = g.input("y", 3);
    let a = g.push(
        "affine",
        Op::Affine {
            scale: 2.0 / 255.0 * 100.0,
            shift: -1.0,
        },
        vec![x],
    );
    let c = g.push("cat", Op::Concat, vec![a, y]);
    let cv = g.push("conv", conv(5, 5, 3, 1, 1, 1, 16), vec![c]);
    let s = g.push("add", Op::Add, vec![cv, c]);
    let sm = g.push("softmax", Op::Softmax, vec![s]);
    g.output(sm);
    g.output(s);
    check(
        "concat/add/affine/softmax",
        g,
        vec![
            Tensor::random([2, 2, 4, 5], 17, -1.0, 1.0),
            Tensor::random([2, 3, 4, 5], 18, -1.0, 1.0),
        ],
        ForwardOptions::train(0),
    );
}

#[test]
fn dropout_is_a_fixed_mask_per_seed() {
    let g = single(Op::Dropout { keep: 0.8 }, 3);
    check(
        "dropout keep 0.8",
        g.clone(),
        vec![Tensor::random([2, 3, 5, 5], 19, -1.0, 1.0)],
        ForwardOptions::train(42),
    );
    let mut g2 = g.clone();
    let x = Tensor::full([1, 3, 20, 20], 1.0);
    let t = forward(&mut g2, &[&x], &ForwardOptions::train(42)).unwrap();
    let kept = t.values[1].data().iter().filter(|&&v| v > 0.0).count() as f32 / 1200.0;
    assert!((kept - 0.8).abs() < 0.05, "kept fraction {kept}");
    assert!(t.values[1]
        .data()
        .iter()
        .all(|&v| v == 0.0 || (v - 1.25).abs() < 1e-6));
    let e = forward(&mut g2, &[&x], &ForwardOptions::eval()).unwrap();
    assert_eq!(e.values[1], x);
}

#[test]
fn frozen_nodes_get_no_gradient_and_use_running_statistics() {
    let mut g = Graph::new();
    let x = g.input("x", 2);
    let c1 = g.push("f.conv", conv(3, 2, 3, 1, 1, 1, 20), vec![x]);
    let b1 = g.push("f.bn", bn(3, 21), vec![c1]);
    let c2 = g.push("s.conv", conv(2, 3, 3, 1, 1, 1, 22), vec![b1]);
    g.output(c2);
    let mut frozen = vec![false; g.nodes.len()];
    frozen[c1] = true;
    frozen[b1] = true;
    let opts = ForwardOptions {
        training: true,
        frozen,
        seed: 0,
        input_grads: false,
    };
    let before = g.clone();
    let xin = Tensor::random([2, 2, 5, 5], 23, -1.0, 1.0);
    let tape = forward(&mut g, &[&xin], &opts).unwrap();
    assert_eq!(
        g, before,
        "frozen BatchNorm must not update its running statistics"
    );
    let seed = Tensor::full(tape.values[c2].shape(), 1.0);
    let grads = backward(&g, &tape, &[(c2, seed)]).unwrap();
    assert!(grads.params.get(c1, 0).is_none() && grads.params.get(b1, 0).is_none());
    assert!(grads
        .params
        .get(c2, 0)
        .is_some_and(|w| w.iter().any(|&v| v != 0.0)));
    check("frozen feature extractor", g, vec![xin], opts);
}

#[test]
fn training_batch_norm_updates_running_statistics_like_pytorch() {
    let mut g = single(bn(1, 30), 1);
    let x = Tensor::new([2, 1, 1, 2], vec![1.0, 2.0, 3.0, 6.0]).unwrap();
    forward(&mut g, &[&x], &ForwardOptions::train(0)).unwrap();
    let Op::BatchNorm(b) = &g.nodes[1].op else {
        unreachable!()
    };
    // mean 3, unbiased var (4+1+0+9)/3 = 14/3.
    assert!((b.running_mean[0] - (0.9 * 0.1 + 0.1 * 3.0)).abs() < 1e-6);
    assert!((b.running_var[0] - (0.9 * 1.3 + 0.1 * 14.0 / 3.0)).abs() < 1e-5);
}

/// The transformer token ops (linear, LayerNorm, GELU, attention).
mod transformer;

/// Dilated convolutions and the align-corners resize (SA-Gate).
mod dilation;
#[test]
fn global_pools_and_broadcast_gates() {
    for op in [Op::GlobalAvgPool, Op::GlobalMaxPool] {
        let kind = op.kind();
        check(
            kind,
            single(op, 3),
            vec![Tensor::random([2, 3, 5, 7], 40, -1.0, 1.0)],
            ForwardOptions::train(0),
        );
    }
    // Gate shapes on either side: channel gate, spatial gate, same shape, per-row.
    for (op, gate) in [
        (Op::BroadcastMul, [2, 3, 1, 1]),
        (Op::BroadcastMul, [2, 1, 5, 7]),
        (Op::BroadcastMul, [2, 3, 5, 7]),
        (Op::BroadcastAdd, [2, 3, 1, 1]),
        (Op::BroadcastAdd, [1, 1, 5, 1]),
    ] {
        for gate_first in [false, true] {
            let mut g = Graph::new();
            let x = g.input("x", 3);
            let s = g.input("s", gate[1]);
            let ins = if gate_first { vec![s, x] } else { vec![x, s] };
            let y = g.push("op", op.clone(), ins);
            g.output(y);
            // Graph inputs are in declaration order (x, then s) whichever side s is on.
            let inputs = vec![
                Tensor::random([2, 3, 5, 7], 41, -1.0, 1.0),
                Tensor::random(gate, 42, -1.0, 1.0),
            ];
            check(
                &format!("{} gate {gate:?} first {gate_first}", op.kind()),
                g,
                inputs,
                ForwardOptions::train(0),
            );
        }
    }
}

#[test]
fn sigmoid_gate_of_pooled_features_like_cmx_and_sa_gate() {
    // x · σ(conv(avg(x)) + conv(max(x))): a channel gate whose gradient flows back into x
    // through both the gate and the product.
    let mut g = Graph::new();
    let x = g.input("x", 4);
    let a = g.push("avg", Op::GlobalAvgPool, vec![x]);
    let m = g.push("max", Op::GlobalMaxPool, vec![x]);
    let fa = g.push("fc_a", conv(4, 4, 1, 1, 0, 1, 43), vec![a]);
    let fm = g.push("fc_m", conv(4, 4, 1, 1, 0, 1, 44), vec![m]);
    let s = g.push("sum", Op::Add, vec![fa, fm]);
    let w = g.push("sigmoid", Op::Activation(Activation::Sigmoid), vec![s]);
    let y = g.push("gate", Op::BroadcastMul, vec![x, w]);
    g.output(y);
    check(
        "channel gate",
        g,
        vec![Tensor::random([2, 4, 3, 5], 45, -1.0, 1.0)],
        ForwardOptions::train(0),
    );
}

#[test]
fn max_pool2d_resnet_stem_and_overlapping_windows() {
    for (k, s, p, shape) in [
        (3, 2, 1, [2, 2, 7, 9]),
        (3, 1, 1, [1, 2, 5, 4]),
        (2, 2, 0, [1, 3, 5, 7]),
        (5, 3, 2, [2, 1, 8, 11]),
    ] {
        let op = Op::MaxPool2d {
            kernel: k,
            stride: s,
            padding: p,
        };
        check(
            &format!("max_pool2d {k}/{s}/{p}"),
            single(op, shape[1]),
            vec![Tensor::random(shape, 46, -1.0, 1.0)],
            ForwardOptions::train(0),
        );
    }
}

#[test]
fn channel_max_and_an_lfe_spatial_attention() {
    check(
        "channel_max",
        single(Op::ChannelMax, 4),
        vec![Tensor::random([2, 4, 5, 7], 47, -1.0, 1.0)],
        ForwardOptions::train(0),
    );
    // GMNet's LFE (seed 001 §4.1.4): m = conv7×7(max_c(x2)), a = σ(x1 + m), y = x1·a + m.
    let mut g = Graph::new();
    let x1 = g.input("x1", 3);
    let x2 = g.input("x2", 4);
    let mx = g.push("max", Op::ChannelMax, vec![x2]);
    let m = g.push("conv1", conv(1, 1, 7, 1, 3, 1, 48), vec![mx]);
    let s = g.push("sum", Op::BroadcastAdd, vec![x1, m]);
    let a = g.push("sigmoid", Op::Activation(Activation::Sigmoid), vec![s]);
    let p = g.push("gate", Op::BroadcastMul, vec![x1, a]);
    let y = g.push("out", Op::BroadcastAdd, vec![p, m]);
    g.output(y);
    check(
        "lfe spatial attention",
        g,
        vec![
            Tensor::random([2, 3, 5, 6], 49, -1.0, 1.0),
            Tensor::random([2, 4, 5, 6], 50, -1.0, 1.0),
        ],
        ForwardOptions::train(0),
    );
}

#[test]
fn zero_pad2d_and_a_per_axis_padded_conv() {
    let pad = |left, right, top, bottom| Op::ZeroPad2d {
        left,
        right,
        top,
        bottom,
    };
    check(
        "zero_pad2d",
        single(pad(1, 2, 0, 3), 2),
        vec![Tensor::random([2, 2, 4, 5], 51, -1.0, 1.0)],
        ForwardOptions::train(0),
    );
    // GMNet's 1×3 conv with padding (0, 1): pad the width, then an unpadded conv.
    let mut g = Graph::new();
    let x = g.input("x", 2);
    let p = g.push("pad", pad(1, 1, 0, 0), vec![x]);
    let c = g.push(
        "conv",
        Op::Conv2d(Conv2d {
            weight: Tensor::random([3, 2, 1, 3], 52, -0.5, 0.5),
            bias: Some(vec![0.1, -0.1, 0.0]),
            stride: 1,
            padding: 0,
            groups: 1,
            dilation: 1,
            activation: Activation::None,
        }),
        vec![p],
    );
    g.output(c);
    check(
        "1×3 conv, padding (0, 1)",
        g,
        vec![Tensor::random([2, 2, 4, 5], 53, -1.0, 1.0)],
        ForwardOptions::train(0),
    );
}
