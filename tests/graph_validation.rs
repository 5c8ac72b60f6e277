//! One validation for every consumer of a graph: malformed graphs are refused, with the same
//! message naming the node and the rule, by the CPU plan compiler, the GPU plan compiler (when
//! an adapter opens) and the trainer's forward pass — and none of them panics.

use fusionseg::backend::cpu::CpuBackend;
use fusionseg::backend::Backend;
use fusionseg::nn::graph::{
    Activation, BatchNorm, Conv2d, ConvTranspose2d, Graph, Op, ResizeMode, SizeRef,
};
use fusionseg::train::{forward, ForwardOptions};
use fusionseg::{Shape, Tensor};

mod common;
use common::gpu;

fn conv(oc: usize, ic: usize, bias: Option<Vec<f32>>) -> Op {
    Op::Conv2d(Conv2d {
        weight: Tensor::random([oc, ic, 3, 3], 1, -1.0, 1.0),
        bias,
        stride: 1,
        padding: 1,
        groups: 1,
        activation: Activation::None,
        dilation: 1,
    })
}

fn batch_norm(c: usize) -> Op {
    Op::BatchNorm(BatchNorm::identity(c))
}

fn conv_transpose(stride: usize, bias_len: usize) -> Op {
    Op::ConvTranspose2d(ConvTranspose2d {
        weight: Tensor::random([2, 3, 2, 2], 2, -1.0, 1.0),
        bias: Some(vec![0.0; bias_len]),
        stride,
        padding: 0,
        output_padding: 0,
        activation: Activation::None,
    })
}

/// A two-channel input followed by `ops` in a chain.
fn chain(ops: Vec<Op>) -> Graph {
    let mut g = Graph::new();
    let mut last = g.input("x", 2);
    for (k, op) in ops.into_iter().enumerate() {
        last = g.push(&format!("layer{k}"), op, vec![last]);
    }
    g.output(last);
    g
}

/// (case, graph, text the error must contain).
fn malformed() -> Vec<(&'static str, Graph, &'static str)> {
    let mut later = Graph::new();
    let x = later.input("x", 2);
    let a = later.push("early", Op::Activation(Activation::Relu), vec![x + 2]);
    later.push("late", Op::Activation(Activation::Relu), vec![x]);
    later.output(a);

    let mut resize_later = Graph::new();
    let x = resize_later.input("x", 2);
    let r = resize_later.push(
        "up",
        Op::Resize {
            mode: ResizeMode::Bilinear,
            size: SizeRef::Like(5),
        },
        vec![x],
    );
    resize_later.output(r);

    vec![
        (
            "node reads a later node",
            later,
            "reads node 2, which is not earlier",
        ),
        (
            "resize size from a later node",
            resize_later,
            "size taken from node 5",
        ),
        (
            "batch norm narrower than its conv",
            chain(vec![conv(4, 2, None), batch_norm(3)]),
            "channels of statistics",
        ),
        (
            "batch norm wider than its conv",
            chain(vec![conv(4, 2, None), batch_norm(6)]),
            "channels of statistics",
        ),
        (
            "conv transpose with stride 0",
            chain(vec![conv_transpose(0, 3)]),
            "stride 0",
        ),
        (
            "conv transpose with a wrong-length bias",
            chain(vec![conv_transpose(2, 5)]),
            "bias has 5 values",
        ),
        (
            "conv with a wrong-length bias",
            chain(vec![conv(4, 2, Some(vec![0.0; 3]))]),
            "bias has 3 values",
        ),
        (
            "conv with the wrong input channels",
            chain(vec![conv(4, 3, None)]),
            "does not fit input",
        ),
        (
            "dropout keep 0",
            chain(vec![Op::Dropout { keep: 0.0 }]),
            "keep probability",
        ),
    ]
}

const SHAPE: Shape = [1, 2, 5, 7];

#[test]
fn cpu_gpu_trainer_and_folding_refuse_malformed_graphs_with_the_same_reason() {
    let gpu = gpu(module_path!());
    let input = Tensor::random(SHAPE, 3, -1.0, 1.0);
    for (case, graph, needle) in malformed() {
        let cpu = CpuBackend::new()
            .compile(&graph, &[SHAPE])
            .err()
            .unwrap_or_else(|| panic!("{case}: the CPU compiler accepted it"))
            .to_string();
        assert!(cpu.contains(needle), "{case}: CPU said '{cpu}'");

        let fold = graph.fold_for_inference().err().map(|e| e.to_string());
        if let Some(fold) = &fold {
            assert!(fold.contains(needle), "{case}: folding said '{fold}'");
        }

        let mut trained = graph.clone();
        let train = forward(&mut trained, &[&input], &ForwardOptions::default())
            .err()
            .unwrap_or_else(|| panic!("{case}: the trainer accepted it"))
            .to_string();
        assert_eq!(train, cpu, "{case}: trainer and CPU compiler differ");

        if let Some(gpu) = &gpu {
            let g = gpu
                .compile(&graph, &[SHAPE])
                .err()
                .unwrap_or_else(|| panic!("{case}: the GPU compiler accepted it"))
                .to_string();
            assert_eq!(g, cpu, "{case}: GPU and CPU compilers differ");
        }
    }
}

#[test]
fn well_formed_graphs_are_accepted_by_cpu_gpu_and_trainer() {
    let g = chain(vec![
        conv(4, 2, Some(vec![0.1; 4])),
        batch_norm(4),
        Op::Activation(Activation::LeakyRelu(0.2)),
        conv_transpose_fitting(),
    ]);
    CpuBackend::new().compile(&g, &[SHAPE]).unwrap();
    if let Some(gpu) = gpu(module_path!()) {
        gpu.compile(&g, &[SHAPE]).unwrap();
    }
    let mut t = g.clone();
    forward(
        &mut t,
        &[&Tensor::random(SHAPE, 4, -1.0, 1.0)],
        &ForwardOptions::default(),
    )
    .unwrap();
}

fn conv_transpose_fitting() -> Op {
    Op::ConvTranspose2d(ConvTranspose2d {
        weight: Tensor::random([4, 3, 2, 2], 5, -1.0, 1.0),
        bias: Some(vec![0.0; 3]),
        stride: 2,
        padding: 0,
        output_padding: 1,
        activation: Activation::None,
    })
}
