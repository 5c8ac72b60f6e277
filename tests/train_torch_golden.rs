//! Loss and parameter gradients of a small conv / BatchNorm / LeakyReLU / bilinear-resize /
//! concat stack, in training mode, against values produced once by PyTorch 2 in float64 on the
//! same f32 weights and input (`tests/data/grad_golden.safetensors`). The running statistics
//! after the step are compared too. The generating script, run from the repository root with
//! `torch` and `safetensors` installed (never needed by the tests or CI):
//!
//! ```python
//! import torch, torch.nn as nn, torch.nn.functional as F
//! from safetensors.torch import save_file
//! torch.manual_seed(7)
//! torch.set_default_dtype(torch.float64)
//!
//! class Block(nn.Module):
//!     def __init__(s, i, o, stride, bias):
//!         super().__init__()
//!         s.conv = nn.Conv2d(i, o, 3, stride, 1, bias=bias)
//!         s.bn = nn.BatchNorm2d(o)
//!     def forward(s, x):
//!         return F.leaky_relu(s.bn(s.conv(x)), 0.2)
//!
//! class Net(nn.Module):
//!     def __init__(s):
//!         super().__init__()
//!         s.a = Block(3, 4, 1, False)
//!         s.b = Block(4, 6, 2, True)
//!         s.head = nn.Conv2d(10, 1, 1)
//!     def forward(s, x):
//!         a = s.a(x)
//!         up = F.interpolate(s.b(a), size=a.shape[2:], mode="bilinear", align_corners=False)
//!         return s.head(torch.cat([a, up], 1))
//!
//! net = Net()
//! with torch.no_grad():  # statistics away from the identity
//!     for bn in (net.a.bn, net.b.bn):
//!         bn.weight.uniform_(0.5, 1.5); bn.bias.uniform_(-0.3, 0.3)
//!         bn.running_mean.uniform_(-0.2, 0.2); bn.running_var.uniform_(0.5, 2.0)
//!     for v in net.state_dict().values():  # f32-representable, as the engine stores them
//!         v.copy_(v.float().double())
//! before = {k: v.detach().clone().float() for k, v in net.state_dict().items()
//!           if not k.endswith("num_batches_tracked")}
//! x = torch.rand(2, 3, 9, 11).float().double()
//! target = (torch.rand(2, 1, 9, 11) < 0.3).double()
//! net.train()
//! loss = F.binary_cross_entropy_with_logits(net(x), target)
//! loss.backward()
//! out = {f"param.{k}": v for k, v in before.items()}
//! out["input"] = x.float(); out["target"] = target.float()
//! out["loss"] = loss.detach().reshape(1).float()
//! for k, p in net.named_parameters():
//!     out[f"grad.{k}"] = p.grad.float()
//! for k, v in net.state_dict().items():
//!     if "running" in k:
//!         out[f"after.{k}"] = v.float()
//! save_file({k: v.contiguous() for k, v in out.items()}, "tests/data/grad_golden.safetensors")
//! print(float(loss.detach()))
//! ```

use fusionseg::nn::graph::{Activation, BatchNorm, Conv2d, Graph, NodeId, Op, ResizeMode, SizeRef};
use fusionseg::train::checkpoint::{load_state_dict, read_safetensors, TensorMap};
use fusionseg::train::loss::bce_with_logits;
use fusionseg::train::params::param_name;
use fusionseg::train::{backward, forward, ForwardOptions};
use fusionseg::Tensor;
use std::path::Path;

mod common;
use common::backends::Tolerance;

const GOLDEN: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/tests/data/grad_golden.safetensors"
);

fn conv(oc: usize, ic: usize, k: usize, stride: usize, bias: bool) -> Op {
    Op::Conv2d(Conv2d {
        weight: Tensor::zeros([oc, ic, k, k]),
        bias: bias.then(|| vec![0.0; oc]),
        stride,
        padding: k / 2,
        groups: 1,
        activation: Activation::None,
        dilation: 1,
    })
}

fn batch_norm(c: usize) -> Op {
    Op::BatchNorm(BatchNorm::identity(c))
}

/// The script's `Net`, node names = PyTorch module paths. Returns the graph and its output.
fn net() -> (Graph, NodeId) {
    let mut g = Graph::new();
    let x = g.input("x", 3);
    let block = |g: &mut Graph, name: &str, src, i, o, stride, bias| {
        let c = g.push(
            &format!("{name}.conv"),
            conv(o, i, 3, stride, bias),
            vec![src],
        );
        let b = g.push(&format!("{name}.bn"), batch_norm(o), vec![c]);
        g.push(
            &format!("{name}.act"),
            Op::Activation(Activation::LeakyRelu(0.2)),
            vec![b],
        )
    };
    let a = block(&mut g, "a", x, 3, 4, 1, false);
    let b = block(&mut g, "b", a, 4, 6, 2, true);
    let up = g.push(
        "up",
        Op::Resize {
            mode: ResizeMode::Bilinear,
            size: SizeRef::Like(a),
        },
        vec![b],
    );
    let cat = g.push("cat", Op::Concat, vec![a, up]);
    let head = g.push("head", conv(1, 10, 1, 1, true), vec![cat]);
    g.output(head);
    (g, head)
}

fn with_prefix(map: &TensorMap, prefix: &str) -> TensorMap {
    map.iter()
        .filter_map(|(k, v)| Some((k.strip_prefix(prefix)?.to_string(), v.clone())))
        .collect()
}

fn tensor(map: &TensorMap, name: &str, shape: [usize; 4]) -> Tensor {
    Tensor::new(shape, map[name].clone()).unwrap()
}

/// The trainer's loss and gradients against PyTorch's: a gradient's small entries carry the
/// rounding of its large ones, so the bound is relative to the peak only.
const GRADIENTS: Tolerance = Tolerance {
    atol: 1e-5,
    rtol: 0.0,
    peak: 1e-4,
};

/// `|got − want| ≤ 1e-5 + 1e-4·max|want|` element-wise ([`GRADIENTS`]).
fn assert_close(what: &str, got: &[f32], want: &[f32]) {
    let what = format!("{what} (engine vs PyTorch)");
    GRADIENTS.assert_close(&what, &[1, 1, 1, got.len()], got, want);
}

#[test]
fn loss_and_every_gradient_match_pytorch() {
    let (golden, _) = read_safetensors(Path::new(GOLDEN)).unwrap();
    let (mut g, head) = net();
    load_state_dict(&mut g, &with_prefix(&golden, "param."), Path::new(GOLDEN)).unwrap();
    let x = tensor(&golden, "input", [2, 3, 9, 11]);
    let target = tensor(&golden, "target", [2, 1, 9, 11]);

    let tape = forward(&mut g, &[&x], &ForwardOptions::train(0)).unwrap();
    let (loss, dlogits) = bce_with_logits(&tape.values[head], &target).unwrap();
    assert!(
        (loss - golden["loss"][0]).abs() <= 1e-6,
        "loss: engine {loss}, PyTorch {}",
        golden["loss"][0]
    );
    let grads = backward(&g, &tape, &[(head, dlogits)]).unwrap();

    let mut compared = 0;
    for id in 0..g.nodes.len() {
        for slot in 0..g.nodes[id].op.learnable_slots().len() {
            let name = param_name(&g, id, slot);
            let want = &golden[&format!("grad.{name}")];
            let got = grads.params.get(id, slot).expect("tracked gradient");
            assert_close(&format!("∂L/∂{name}"), got, want);
            compared += 1;
        }
    }
    // a.conv.weight, a.bn γ β, b.conv weight bias, b.bn γ β, head weight bias.
    assert_eq!(compared, 9);

    let after = with_prefix(&golden, "after.");
    for node in &g.nodes {
        if let Op::BatchNorm(bn) = &node.op {
            let name = &node.name;
            assert_close(
                &format!("{name}.running_mean"),
                &bn.running_mean,
                &after[&format!("{name}.running_mean")],
            );
            assert_close(
                &format!("{name}.running_var"),
                &bn.running_var,
                &after[&format!("{name}.running_var")],
            );
        }
    }
}
