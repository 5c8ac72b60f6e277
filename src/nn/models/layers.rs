//! Building blocks shared by the model builders: a [`Builder`] that appends training-form
//! layers (conv → BatchNorm → activation as separate nodes) to a [`Graph`] with seeded random
//! initialisation, naming every node by the PyTorch module path its parameters would have.
//!
//! Initialisation (every draw from one seeded `StdRng`, so a seed fixes the whole model):
//! * conv weights: Kaiming normal, `N(0, gain / fan_in)` with `fan_in = in/groups · kh · kw`,
//!   gain 2 for a conv whose output reaches a ReLU (`2/(1+α²)` for LeakyReLU(α)) and 1 for a
//!   linear one (the depthwise half of a separable conv, heads), so activations keep their
//!   scale through deep stacks (CPU/GPU parity at `rtol 1e-4` needs outputs of order one);
//! * conv biases: uniform in `±1/√fan_in` (PyTorch's default bias init);
//! * BatchNorm: `γ ∈ U(0.6, 1.4)`, `β ∈ U(−0.2, 0.2)`, running mean `∈ U(−0.2, 0.2)`, running
//!   variance `∈ U(0.5, 1.5)`: deliberately away from the identity so that folding BatchNorm
//!   into the conv (`Graph::fold_for_inference`) is exercised by every test that runs a model.

use crate::nn::graph::{
    Activation, BatchNorm, Conv2d, ConvTranspose2d, Graph, NodeId, Op, ResizeMode, SizeRef,
};
use crate::tensor::Tensor;
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use rand_distr::{Distribution, Normal};

/// BatchNorm ε (PyTorch default).
pub const BN_EPS: f32 = 1e-5;
/// BatchNorm running-statistics momentum (PyTorch default).
pub const BN_MOMENTUM: f32 = 0.1;

/// Kaiming gain of a conv followed by a ReLU.
pub const RELU_GAIN: f32 = 2.0;

/// Kaiming gain for a conv followed by activation `a`.
pub fn gain(a: Activation) -> f32 {
    match a {
        Activation::Relu => RELU_GAIN,
        Activation::LeakyRelu(s) => 2.0 / (1.0 + s * s),
        Activation::None | Activation::Sigmoid | Activation::Tanh => 1.0,
    }
}

/// Convolution flavour of a 3×3 "conv unit".
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ConvKind {
    /// A dense 3×3 conv: nodes `<p>.conv`, `<p>.bn`, `<p>.act`.
    Normal,
    /// A separable conv (seed 001 Fig. 4.2): depthwise 3×3 `<p>.dw` then pointwise 1×1
    /// `<p>.pw`, then `<p>.bn`, `<p>.act`. Neither conv has a bias (BatchNorm follows).
    Separable,
}

/// Appends seeded, PyTorch-named layers to a graph.
pub struct Builder {
    /// The graph being built.
    pub graph: Graph,
    rng: StdRng,
}

impl Builder {
    /// An empty graph whose random initialisation is fixed by `seed`.
    pub fn new(seed: u64) -> Self {
        Self {
            graph: Graph::new(),
            rng: StdRng::seed_from_u64(seed),
        }
    }

    /// Adds a graph input.
    pub fn input(&mut self, name: &str, channels: usize) -> NodeId {
        self.graph.input(name, channels)
    }

    /// Appends a parameter-free op.
    pub fn op(&mut self, name: &str, op: Op, inputs: Vec<NodeId>) -> NodeId {
        self.graph.push(name, op, inputs)
    }

    /// A `k×k` conv `in_ch → out_ch` (Kaiming-normal weights with variance `gain / fan_in`),
    /// named `name`.
    #[allow(clippy::too_many_arguments)]
    pub fn conv(
        &mut self,
        name: &str,
        x: NodeId,
        in_ch: usize,
        out_ch: usize,
        k: usize,
        stride: usize,
        groups: usize,
        bias: bool,
        gain: f32,
    ) -> NodeId {
        let fan_in = in_ch / groups * k * k;
        let std = (gain / fan_in as f32).sqrt();
        let normal = Normal::new(0.0f32, std).expect("positive std");
        let data: Vec<f32> = (0..out_ch * fan_in)
            .map(|_| normal.sample(&mut self.rng))
            .collect();
        let weight = Tensor::new([out_ch, in_ch / groups, k, k], data).expect("sized by shape");
        let bound = 1.0 / (fan_in as f32).sqrt();
        let bias = bias.then(|| {
            (0..out_ch)
                .map(|_| self.rng.random_range(-bound..bound))
                .collect()
        });
        let op = Op::Conv2d(Conv2d {
            weight,
            bias,
            stride,
            padding: k / 2,
            groups,
            activation: Activation::None,
            dilation: 1,
        });
        self.graph.push(name, op, vec![x])
    }

    /// BatchNorm2d over `ch` channels with statistics randomised away from the identity.
    pub fn batch_norm(&mut self, name: &str, x: NodeId, ch: usize) -> NodeId {
        let mut draw = |lo: f32, hi: f32| -> Vec<f32> {
            (0..ch).map(|_| self.rng.random_range(lo..hi)).collect()
        };
        let bn = BatchNorm {
            gamma: draw(0.6, 1.4),
            beta: draw(-0.2, 0.2),
            running_mean: draw(-0.2, 0.2),
            running_var: draw(0.5, 1.5),
            eps: BN_EPS,
            momentum: BN_MOMENTUM,
        };
        self.graph.push(name, Op::BatchNorm(bn), vec![x])
    }

    /// A point-wise activation node.
    pub fn act(&mut self, name: &str, x: NodeId, a: Activation) -> NodeId {
        self.graph.push(name, Op::Activation(a), vec![x])
    }

    /// Dense `k×k` conv (no bias) → BatchNorm → activation: nodes `<p>.conv`, `<p>.bn`,
    /// `<p>.act`.
    #[allow(clippy::too_many_arguments)]
    pub fn conv_bn_act(
        &mut self,
        p: &str,
        x: NodeId,
        in_ch: usize,
        out_ch: usize,
        k: usize,
        stride: usize,
        a: Activation,
    ) -> NodeId {
        let c = self.conv(
            &format!("{p}.conv"),
            x,
            in_ch,
            out_ch,
            k,
            stride,
            1,
            false,
            gain(a),
        );
        let b = self.batch_norm(&format!("{p}.bn"), c, out_ch);
        self.act(&format!("{p}.act"), b, a)
    }

    /// A 3×3 conv unit with ReLU, dense or separable (see [`ConvKind`]); the stride is applied
    /// by the (depthwise) 3×3 conv.
    pub fn unit(
        &mut self,
        p: &str,
        x: NodeId,
        in_ch: usize,
        out_ch: usize,
        stride: usize,
        kind: ConvKind,
    ) -> NodeId {
        match kind {
            ConvKind::Normal => self.conv_bn_act(p, x, in_ch, out_ch, 3, stride, Activation::Relu),
            ConvKind::Separable => {
                let dw = self.conv(
                    &format!("{p}.dw"),
                    x,
                    in_ch,
                    in_ch,
                    3,
                    stride,
                    in_ch,
                    false,
                    1.0,
                );
                let pw = self.conv(
                    &format!("{p}.pw"),
                    dw,
                    in_ch,
                    out_ch,
                    1,
                    1,
                    1,
                    false,
                    RELU_GAIN,
                );
                let b = self.batch_norm(&format!("{p}.bn"), pw, out_ch);
                self.act(&format!("{p}.act"), b, Activation::Relu)
            }
        }
    }

    /// `n` conv units `<p>.0 … <p>.{n−1}` (`in_ch → out_ch`, then `out_ch → out_ch`), the first
    /// with stride `first_stride` and flavour `first_kind`, the others of flavour `kind`.
    #[allow(clippy::too_many_arguments)]
    pub fn block(
        &mut self,
        p: &str,
        mut x: NodeId,
        in_ch: usize,
        out_ch: usize,
        n: usize,
        first_stride: usize,
        first_kind: ConvKind,
        kind: ConvKind,
    ) -> NodeId {
        for j in 0..n {
            let (ic, s, k) = if j == 0 {
                (in_ch, first_stride, first_kind)
            } else {
                (out_ch, 1, kind)
            };
            x = self.unit(&format!("{p}.{j}"), x, ic, out_ch, s, k);
        }
        x
    }

    /// A resize node of `x` to the spatial size of `like`.
    pub fn resize_like(&mut self, name: &str, x: NodeId, like: NodeId, mode: ResizeMode) -> NodeId {
        self.graph.push(
            name,
            Op::Resize {
                mode,
                size: SizeRef::Like(like),
            },
            vec![x],
        )
    }

    /// A `k×k` transposed conv `in_ch → out_ch` with `stride`, no padding and no bias, named
    /// `name`; Kaiming-normal weights with variance `gain / (in_ch · ⌈k/stride⌉²)` (the taps
    /// that reach one output pixel).
    #[allow(clippy::too_many_arguments)]
    pub fn conv_transpose(
        &mut self,
        name: &str,
        x: NodeId,
        in_ch: usize,
        out_ch: usize,
        k: usize,
        stride: usize,
        gain: f32,
    ) -> NodeId {
        let taps = k.div_ceil(stride);
        let std = (gain / (in_ch * taps * taps) as f32).sqrt();
        let normal = Normal::new(0.0f32, std).expect("positive std");
        let data: Vec<f32> = (0..in_ch * out_ch * k * k)
            .map(|_| normal.sample(&mut self.rng))
            .collect();
        let weight = Tensor::new([in_ch, out_ch, k, k], data).expect("sized by shape");
        let op = Op::ConvTranspose2d(ConvTranspose2d {
            weight,
            bias: None,
            stride,
            padding: 0,
            output_padding: 0,
            activation: Activation::None,
        });
        self.graph.push(name, op, vec![x])
    }

    /// The seeded generator every initial value is drawn from (for builders with layers of
    /// their own, e.g. the transformer blocks of `mit`).
    pub fn rng(&mut self) -> &mut StdRng {
        &mut self.rng
    }

    /// Finishes the graph with `outputs` as its outputs.
    pub fn finish(mut self, outputs: &[NodeId]) -> Graph {
        for &o in outputs {
            self.graph.output(o);
        }
        self.graph
    }
}
