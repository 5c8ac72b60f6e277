//! The ops of the model graph and, for each, the one definition of its rules: how many inputs
//! it takes, which parameter values are valid, the shape it produces, the parameter slots it
//! owns (with their PyTorch `state_dict` names) and the FLOPs it costs.
//!
//! Everything else — graph validation and shape inference ([`super::graph`]), weight files
//! ([`super::weights`]), the trainer's parameter views and checkpoints, both backends' plan
//! compilers — reads these rules instead of restating them. Every `match` on [`Op`] here is
//! exhaustive, so adding an op means answering each question once, in this file.

use crate::error::{Error, Result};
use crate::tensor::{Shape, Tensor};

/// Index of a node in its graph.
pub type NodeId = usize;

/// Point-wise activation, used on its own or fused into a conv epilogue.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Activation {
    /// Identity.
    None,
    /// `max(x, 0)`.
    Relu,
    /// `x` for `x ≥ 0`, `α·x` otherwise.
    LeakyRelu(f32),
    /// `1 / (1 + e^{−x})`.
    Sigmoid,
    /// `tanh x` (the DCGAN generator's output, seed 000 Fig. 2(b)).
    Tanh,
}

impl Activation {
    /// Applies the activation to one value.
    #[inline]
    pub fn apply(self, x: f32) -> f32 {
        match self {
            Activation::None => x,
            Activation::Relu => x.max(0.0),
            Activation::LeakyRelu(a) => {
                if x >= 0.0 {
                    x
                } else {
                    a * x
                }
            }
            Activation::Sigmoid => 1.0 / (1.0 + (-x).exp()),
            Activation::Tanh => x.tanh(),
        }
    }

    fn validate(self) -> std::result::Result<(), String> {
        match self {
            Activation::LeakyRelu(a) if !a.is_finite() => {
                Err(format!("leaky ReLU slope {a} is not finite"))
            }
            _ => Ok(()),
        }
    }
}

/// 2-D convolution with PyTorch semantics (cross-correlation, zero padding).
///
/// `weight` has shape `[out_ch, in_ch / groups, kh, kw]`; `groups == in_ch == out_ch` is a
/// depthwise conv, `kh == kw == 1` a pointwise one.
#[derive(Clone, Debug, PartialEq)]
pub struct Conv2d {
    pub weight: Tensor,
    pub bias: Option<Vec<f32>>,
    pub stride: usize,
    pub padding: usize,
    pub groups: usize,
    /// Fused epilogue (set by [`super::Graph::fold_for_inference`], or directly by hand-built
    /// graphs).
    pub activation: Activation,
    /// Spacing of the kernel taps (PyTorch `dilation`; 1 for an ordinary conv): tap `(ky, kx)`
    /// reads input `(oy·stride + ky·dilation − padding, …)`, so the kernel spans
    /// `(k − 1)·dilation + 1` pixels (DeepLab's atrous convs, SA-Gate's ASPP and layer4).
    pub dilation: usize,
}

impl Conv2d {
    /// Output channels.
    pub fn out_channels(&self) -> usize {
        self.weight.shape()[0]
    }
    /// Input channels (`groups · weight.shape[1]`).
    pub fn in_channels(&self) -> usize {
        self.weight.shape()[1] * self.groups
    }
    /// Kernel `(kh, kw)`.
    pub fn kernel(&self) -> (usize, usize) {
        (self.weight.shape()[2], self.weight.shape()[3])
    }
    /// The pixels the dilated kernel spans, `((kh − 1)·dilation + 1, (kw − 1)·dilation + 1)`.
    pub fn span(&self) -> (usize, usize) {
        let (kh, kw) = self.kernel();
        let d = self.dilation;
        ((kh - 1) * d + 1, (kw - 1) * d + 1)
    }

    /// Checks the conv's own parameters: a non-empty weight, groups ≥ 1 dividing the output
    /// channels, stride ≥ 1, dilation in `1..=MAX_DILATION`, one bias value per output channel.
    pub fn validate(&self) -> std::result::Result<(), String> {
        let ws = self.weight.shape();
        if ws.contains(&0) {
            return Err(format!("zero-sized weight {ws:?}"));
        }
        if self.groups == 0 || !ws[0].is_multiple_of(self.groups) {
            return Err(format!(
                "groups {} must be ≥ 1 and divide the {} output channels of weight {ws:?}",
                self.groups, ws[0]
            ));
        }
        if self.stride == 0 {
            return Err("stride 0".into());
        }
        if self.dilation == 0 || self.dilation > MAX_DILATION {
            return Err(format!(
                "dilation {} must be in 1..={MAX_DILATION}",
                self.dilation
            ));
        }
        check_bias(self.bias.as_deref(), ws[0], ws)?;
        self.activation.validate()
    }

    /// Output spatial size for an `h×w` input, or an error when the (dilated) kernel does not
    /// fit.
    pub fn output_hw(&self, h: usize, w: usize) -> Result<(usize, usize)> {
        if self.dilation == 0 || self.dilation > MAX_DILATION {
            return Err(Error::Shape(format!(
                "conv2d: dilation {} must be in 1..={MAX_DILATION}",
                self.dilation
            )));
        }
        let (kh, kw) = self.span();
        let pad = self.padding.checked_mul(2);
        let (ph, pw) = match pad.map(|p| (h.checked_add(p), w.checked_add(p))) {
            Some((Some(ph), Some(pw))) => (ph, pw),
            _ => {
                return Err(Error::Shape(format!(
                    "conv2d: padding {} overflows",
                    self.padding
                )))
            }
        };
        if ph < kh || pw < kw || self.stride == 0 {
            return Err(Error::Shape(format!(
                "conv2d: {kh}×{kw} kernel span (padding {}, stride {}, dilation {}) does not fit \
                 a {h}×{w} input",
                self.padding, self.stride, self.dilation
            )));
        }
        Ok(((ph - kh) / self.stride + 1, (pw - kw) / self.stride + 1))
    }

    /// Output shape for an input of shape `xs` (validates the conv and the fit).
    pub fn output_shape(&self, xs: Shape) -> Result<Shape> {
        let err = |m: String| Error::Shape(format!("conv2d: {m}"));
        self.validate().map_err(err)?;
        nonzero_input(xs).map_err(err)?;
        let ws = self.weight.shape();
        if xs[1] != self.in_channels() {
            return Err(err(format!(
                "weight {ws:?} with groups {} does not fit input {xs:?} \
                 (needs input channels = weight[1]·groups)",
                self.groups
            )));
        }
        let (oh, ow) = self.output_hw(xs[2], xs[3]).map_err(|e| match e {
            Error::Shape(m) => err(format!("input {xs:?}, weight {ws:?}: {m}")),
            other => other,
        })?;
        Ok([xs[0], ws[0], oh, ow])
    }
}

/// Largest [`Conv2d::dilation`] accepted (keeps the kernel span far from overflow; DeepLab's
/// largest rate is 36).
pub const MAX_DILATION: usize = 1 << 16;

/// Transposed 2-D convolution with PyTorch semantics (`nn.ConvTranspose2d`, groups = 1).
///
/// `weight` has shape `[in_ch, out_ch, kh, kw]`; output size is
/// `(h − 1)·stride − 2·padding + kh + output_padding`.
#[derive(Clone, Debug, PartialEq)]
pub struct ConvTranspose2d {
    pub weight: Tensor,
    pub bias: Option<Vec<f32>>,
    pub stride: usize,
    pub padding: usize,
    pub output_padding: usize,
    pub activation: Activation,
}

impl ConvTranspose2d {
    /// Checks the layer's own parameters: a non-empty weight, stride ≥ 1, output padding
    /// smaller than the stride (as PyTorch requires), one bias value per output channel.
    pub fn validate(&self) -> std::result::Result<(), String> {
        let ws = self.weight.shape();
        if ws.contains(&0) {
            return Err(format!("zero-sized weight {ws:?}"));
        }
        if self.stride == 0 {
            return Err("stride 0".into());
        }
        if self.output_padding >= self.stride {
            return Err(format!(
                "output padding {} must be smaller than the stride {}",
                self.output_padding, self.stride
            ));
        }
        check_bias(self.bias.as_deref(), ws[1], ws)?;
        self.activation.validate()
    }

    /// Output spatial size for an `h×w` input.
    pub fn output_hw(&self, h: usize, w: usize) -> Result<(usize, usize)> {
        let [_, _, kh, kw] = self.weight.shape();
        let side = |x: usize, k: usize| {
            x.checked_sub(1)?
                .checked_mul(self.stride)?
                .checked_add(k + self.output_padding)?
                .checked_sub(self.padding.checked_mul(2)?)
        };
        match (side(h, kh), side(w, kw)) {
            (Some(oh), Some(ow)) if oh > 0 && ow > 0 => Ok((oh, ow)),
            _ => Err(Error::Shape(format!(
                "conv_transpose2d: padding {} too large for a {h}×{w} input",
                self.padding
            ))),
        }
    }

    /// Output shape for an input of shape `xs` (validates the layer and the fit).
    pub fn output_shape(&self, xs: Shape) -> Result<Shape> {
        let err = |m: String| Error::Shape(format!("conv_transpose2d: {m}"));
        self.validate().map_err(err)?;
        nonzero_input(xs).map_err(err)?;
        let ws = self.weight.shape();
        if xs[1] != ws[0] {
            return Err(err(format!(
                "weight {ws:?} (in_ch first) does not fit input {xs:?}"
            )));
        }
        let (oh, ow) = self.output_hw(xs[2], xs[3]).map_err(|e| match e {
            Error::Shape(m) => err(format!("input {xs:?}, weight {ws:?}: {m}")),
            other => other,
        })?;
        Ok([xs[0], ws[1], oh, ow])
    }
}

/// BatchNorm2d parameters (eval mode uses the running statistics).
#[derive(Clone, Debug, PartialEq)]
pub struct BatchNorm {
    pub gamma: Vec<f32>,
    pub beta: Vec<f32>,
    pub running_mean: Vec<f32>,
    pub running_var: Vec<f32>,
    pub eps: f32,
    pub momentum: f32,
}

impl BatchNorm {
    /// PyTorch's `BatchNorm2d(channels)` as constructed: γ = 1, β = 0, running mean 0 and
    /// variance 1 (the identity in eval mode), ε = 10⁻⁵, momentum 0.1.
    pub fn identity(channels: usize) -> Self {
        BatchNorm {
            gamma: vec![1.0; channels],
            beta: vec![0.0; channels],
            running_mean: vec![0.0; channels],
            running_var: vec![1.0; channels],
            eps: 1e-5,
            momentum: 0.1,
        }
    }

    /// Number of channels the statistics are for.
    pub fn channels(&self) -> usize {
        self.gamma.len()
    }

    /// Checks that γ, β, mean and variance have one value per channel and that ε > 0.
    pub fn validate(&self) -> std::result::Result<(), String> {
        let lens = [
            self.gamma.len(),
            self.beta.len(),
            self.running_mean.len(),
            self.running_var.len(),
        ];
        if lens[0] == 0 || lens.iter().any(|&l| l != lens[0]) {
            return Err(format!(
                "gamma/beta/mean/var must have the same, non-zero length; they have {lens:?}"
            ));
        }
        if !(self.eps > 0.0 && self.eps.is_finite()) {
            return Err(format!("eps {} must be positive and finite", self.eps));
        }
        Ok(())
    }

    /// Per-channel `(scale, shift)` of the eval-mode affine map `y = scale·x + shift`.
    pub fn affine(&self) -> Vec<(f32, f32)> {
        (0..self.gamma.len())
            .map(|c| {
                let s = self.gamma[c] / (self.running_var[c] + self.eps).sqrt();
                (s, self.beta[c] - s * self.running_mean[c])
            })
            .collect()
    }
}

/// LayerNorm over the channels of every pixel (PyTorch `nn.LayerNorm(C)` applied to the
/// tokens of an `N×C×H×W` tensor read as `(H·W)×C`): `y = γ·(x − μ)/√(σ² + ε) + β` with the
/// mean and biased variance taken over the `C` values of one token.
#[derive(Clone, Debug, PartialEq)]
pub struct LayerNorm {
    pub gamma: Vec<f32>,
    pub beta: Vec<f32>,
    pub eps: f32,
}

impl LayerNorm {
    /// Number of channels normalised together.
    pub fn channels(&self) -> usize {
        self.gamma.len()
    }

    /// Checks that γ and β have one value per channel and that ε > 0.
    pub fn validate(&self) -> std::result::Result<(), String> {
        if self.gamma.is_empty() || self.gamma.len() != self.beta.len() {
            return Err(format!(
                "gamma/beta must have the same, non-zero length; they have [{}, {}]",
                self.gamma.len(),
                self.beta.len()
            ));
        }
        if !(self.eps > 0.0 && self.eps.is_finite()) {
            return Err(format!("eps {} must be positive and finite", self.eps));
        }
        Ok(())
    }
}

/// SuperGlue's optimal-transport matching layer (Sarlin et al. 2020, Magic Leap's
/// `log_optimal_transport`): the score matrix `S_ij = ⟨a_i, b_j⟩ / √D` of two token sets
/// (`a`: `N×D×H×W`, `M = H·W` tokens; `b`: `N×D×h×w`, `N' = h·w` tokens), bordered by a
/// dustbin row and column holding the learned `bin_score`, then `iterations` Sinkhorn
/// iterations in log space towards the marginals `μ = [1…1, N']/(M + N')`,
/// `ν = [1…1, M]/(M + N')`; the output `N×1×(M+1)×(N'+1)` is the log assignment
/// `Z + u_i + v_j + log(M + N')`.
///
/// Inference only: the trainer refuses it (no backward).
#[derive(Clone, Debug, PartialEq)]
pub struct OptimalTransport {
    /// The dustbin score (`bin_score`, a 0-d tensor in the `state_dict`).
    pub bin_score: f32,
    /// Sinkhorn iterations (the reference's `sinkhorn_iterations`, 100).
    pub iterations: usize,
}

/// Checks that a [`Op::Linear`]'s conv is a plain 1×1 conv (stride 1, no padding, one group,
/// no fused activation).
fn validate_linear(c: &Conv2d) -> std::result::Result<(), String> {
    c.validate()?;
    let ws = c.weight.shape();
    if c.kernel() != (1, 1) || c.stride != 1 || c.padding != 0 || c.groups != 1 || c.dilation != 1 {
        return Err(format!(
            "a linear layer is a 1×1 conv with stride 1, padding 0, dilation 1 and one group; \
             got weight {ws:?}, stride {}, padding {}, dilation {}, groups {}",
            c.stride, c.padding, c.dilation, c.groups
        ));
    }
    if c.activation != Activation::None {
        return Err("a linear layer has no fused activation".into());
    }
    Ok(())
}

/// Interpolation mode of [`Op::Resize`] (PyTorch `F.interpolate`; `align_corners=False`
/// except where the variant says otherwise).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ResizeMode {
    /// `src = floor(dst · in / out)` (PyTorch's `nearest`).
    Nearest,
    /// Half-pixel centres, `src = (dst + 0.5)·in/out − 0.5`, clamped at 0.
    Bilinear,
    /// Bilinear with `align_corners=True` (DeepLab / SA-Gate): corner pixels map onto corner
    /// pixels, `src = dst · (in − 1)/(out − 1)` (0 for a one-pixel output).
    BilinearAlignCorners,
}

/// Target spatial size of a resize.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SizeRef {
    /// An explicit `(h, w)`.
    Fixed(usize, usize),
    /// The spatial size of another node's output (e.g. the network input).
    Like(NodeId),
    /// Integer upscaling factor.
    Scale(usize),
}

/// One operation of the graph.
#[derive(Clone, Debug, PartialEq)]
pub enum Op {
    /// A graph input with a fixed channel count; batch and spatial size are set at compile time.
    Input { channels: usize },
    /// Convolution (see [`Conv2d`]).
    Conv2d(Conv2d),
    /// Transposed convolution (see [`ConvTranspose2d`]).
    ConvTranspose2d(ConvTranspose2d),
    /// BatchNorm2d; folded into the preceding conv for inference.
    BatchNorm(BatchNorm),
    /// Point-wise activation.
    Activation(Activation),
    /// `y = scale·x + shift` on every element (input normalisation such as [0,255] → [−1,1]).
    Affine { scale: f32, shift: f32 },
    /// 2×2 max-pool with stride 2 (odd trailing row/column dropped, as PyTorch).
    MaxPool2x2,
    /// Spatial resize.
    Resize { mode: ResizeMode, size: SizeRef },
    /// Channel concatenation of all inputs (same n, h, w).
    Concat,
    /// Element-wise sum of two inputs of equal shape.
    Add,
    /// Softmax over the channel dimension.
    Softmax,
    /// Inverted dropout with keep probability `keep`; identity at inference.
    Dropout { keep: f32 },
    // --- Transformer ops (seed 001 §4.1.5, SegFormer / CMX). Tokens live in the NCHW tensor
    // as `N×C×H×W`, token `t = y·W + x` holding the `C` values of pixel `(y, x)`.
    /// PyTorch `nn.Linear(in, out)` applied to every token, held as the equivalent 1×1 conv
    /// (weight `[out, in, 1, 1]`, stride 1, no padding, one group); its `state_dict` weight is
    /// the 2-D `[out, in]`.
    Linear(Conv2d),
    /// LayerNorm over the channels of every token (see [`LayerNorm`]).
    LayerNorm(LayerNorm),
    /// GELU in its exact erf form, `x·Φ(x) = x·(1 + erf(x/√2))/2` (PyTorch `nn.GELU()`).
    Gelu,
    /// Multi-head scaled dot-product attention: inputs `q` (`N×C×H×W`, `L = H·W` queries) and
    /// `kv` (`N×2C×h×w`, `S = h·w` keys; channels `0..C` are the keys, `C..2C` the values, as
    /// SegFormer's `kv` linear layer packs them). Head `k` uses channels `k·d..(k+1)·d`,
    /// `d = C/heads`; output `N×C×H×W` with `out_i = Σ_j softmax_j(q_i·k_j/√d)·v_j` per head.
    Attention { heads: usize },
    /// Channels `start..start + len` of the input (PyTorch `x[:, start:start + len]`, e.g. the
    /// halves of `chunk(2, dim=-1)` on tokens).
    Slice { start: usize, len: usize },
    /// CMX's channel-context attention (`CrossAttention` of its FFM): inputs `q` (`N×C×H×W`)
    /// and `kv` (`N×2C×h×w`, keys then values). Per head (`d = C/heads` channels) the
    /// `d×d` context `softmax_a(Σ_t k_{t,a}·v_{t,b}·d^−½)` (softmax over the key channel `a`,
    /// PyTorch `dim=-2`) is applied to every query token: `out_{t,b} = Σ_a q_{t,a}·ctx_{a,b}`.
    ChannelAttention { heads: usize },
    /// Mean over each channel's plane: `N×C×H×W → N×C×1×1` (PyTorch `AdaptiveAvgPool2d(1)`).
    GlobalAvgPool,
    /// Maximum over each channel's plane: `N×C×H×W → N×C×1×1` (PyTorch `AdaptiveMaxPool2d(1)`;
    /// the gradient goes to the first maximum).
    GlobalMaxPool,
    /// Element-wise product of two inputs with NumPy broadcasting over the four NCHW axes
    /// ([`broadcast_shape`]): a channel gate `N×C×1×1` or a spatial gate `N×1×H×W` times a
    /// feature map `N×C×H×W`, either order.
    BroadcastMul,
    /// Element-wise sum of two inputs with the same broadcasting as [`Op::BroadcastMul`].
    BroadcastAdd,
    /// `kernel×kernel` max-pool with `stride` and implicit −∞ `padding` (PyTorch `MaxPool2d`,
    /// floor mode): output `⌊(h + 2·padding − kernel)/stride⌋ + 1` per side; ResNet's stem uses
    /// 3/2/1.
    MaxPool2d {
        kernel: usize,
        stride: usize,
        padding: usize,
    },
    // --- GMNet ops (seed 001 §4.1.4).
    /// Maximum over the channels of every pixel: `N×C×H×W → N×1×H×W` (PyTorch
    /// `torch.max(x, dim=1, keepdim=True)[0]`, the spatial attention of GMNet's LFE); the
    /// gradient goes to the first maximal channel.
    ChannelMax,
    /// Zero padding of the spatial sides (PyTorch `nn.ZeroPad2d((left, right, top, bottom))`):
    /// `N×C×H×W → N×C×(top + H + bottom)×(left + W + right)`. Followed by an unpadded conv it
    /// gives per-axis conv padding (GMNet's 1×k and k×1 convs pad only along the kernel).
    ZeroPad2d {
        left: usize,
        right: usize,
        top: usize,
        bottom: usize,
    },
    // --- SuperGlue (seed 001 §3.4.2, Fig. 3.18).
    /// Score matrix + dustbins + log-space Sinkhorn of two token sets (see
    /// [`OptimalTransport`]); inputs `a`, `b`.
    OptimalTransport(OptimalTransport),
}

/// How many inputs an op reads.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Arity {
    /// Exactly this many.
    Exactly(usize),
    /// At least one.
    AtLeastOne,
}

/// What a parameter slot holds.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SlotRole {
    /// Learned by the optimiser (conv weight and bias, BatchNorm γ and β).
    Learnable,
    /// Saved with the model but not learned by gradient (BatchNorm running statistics).
    Statistic,
}

/// One parameter tensor of a node: `<node name>.<suffix>` in a PyTorch `state_dict`.
#[derive(Debug)]
pub struct Slot<T> {
    /// Key suffix (`weight`, `bias`, `running_mean`, `running_var`).
    pub suffix: &'static str,
    /// Shape as PyTorch stores it (4-D for conv weights, 1-D otherwise).
    pub shape: Vec<usize>,
    /// Learnable or statistic.
    pub role: SlotRole,
    /// The values (`&[f32]` or `&mut [f32]`).
    pub data: T,
}

/// A read-only parameter slot.
pub type SlotRef<'a> = Slot<&'a [f32]>;
/// A mutable parameter slot.
pub type SlotMut<'a> = Slot<&'a mut [f32]>;

impl Op {
    /// Short op name for messages.
    pub fn kind(&self) -> &'static str {
        match self {
            Op::Input { .. } => "input",
            Op::Conv2d(_) => "conv2d",
            Op::ConvTranspose2d(_) => "conv_transpose2d",
            Op::BatchNorm(_) => "batch_norm",
            Op::Activation(_) => "activation",
            Op::Affine { .. } => "affine",
            Op::MaxPool2x2 => "max_pool2x2",
            Op::Resize { .. } => "resize",
            Op::Concat => "concat",
            Op::Add => "add",
            Op::Softmax => "softmax",
            Op::Dropout { .. } => "dropout",
            Op::Linear(_) => "linear",
            Op::LayerNorm(_) => "layer_norm",
            Op::Gelu => "gelu",
            Op::Attention { .. } => "attention",
            Op::Slice { .. } => "slice",
            Op::ChannelAttention { .. } => "channel_attention",
            Op::GlobalAvgPool => "global_avg_pool",
            Op::GlobalMaxPool => "global_max_pool",
            Op::BroadcastMul => "broadcast_mul",
            Op::BroadcastAdd => "broadcast_add",
            Op::MaxPool2d { .. } => "max_pool2d",
            Op::ChannelMax => "channel_max",
            Op::ZeroPad2d { .. } => "zero_pad2d",
            Op::OptimalTransport(_) => "optimal_transport",
        }
    }

    /// How many inputs the op reads.
    pub fn arity(&self) -> Arity {
        match self {
            Op::Input { .. } => Arity::Exactly(0),
            Op::Conv2d(_)
            | Op::ConvTranspose2d(_)
            | Op::BatchNorm(_)
            | Op::Activation(_)
            | Op::Affine { .. }
            | Op::MaxPool2x2
            | Op::Resize { .. }
            | Op::Softmax
            | Op::Dropout { .. } => Arity::Exactly(1),
            Op::Concat => Arity::AtLeastOne,
            Op::Add => Arity::Exactly(2),
            Op::Linear(_) | Op::LayerNorm(_) | Op::Gelu => Arity::Exactly(1),
            Op::Attention { .. } => Arity::Exactly(2),
            Op::Slice { .. } => Arity::Exactly(1),
            Op::ChannelAttention { .. } => Arity::Exactly(2),
            Op::GlobalAvgPool | Op::GlobalMaxPool => Arity::Exactly(1),
            Op::BroadcastMul | Op::BroadcastAdd => Arity::Exactly(2),
            Op::MaxPool2d { .. } => Arity::Exactly(1),
            Op::ChannelMax => Arity::Exactly(1),
            Op::ZeroPad2d { .. } => Arity::Exactly(1),
            Op::OptimalTransport(_) => Arity::Exactly(2),
        }
    }

    /// Checks the op's own parameters (no input shapes needed): the message says what is wrong.
    pub fn validate(&self) -> std::result::Result<(), String> {
        match self {
            Op::Input { channels } if *channels == 0 => Err("0 channels".into()),
            Op::Input { .. } => Ok(()),
            Op::Conv2d(c) => c.validate(),
            Op::ConvTranspose2d(c) => c.validate(),
            Op::BatchNorm(b) => b.validate(),
            Op::Activation(a) => a.validate(),
            Op::Affine { scale, shift } if !(scale.is_finite() && shift.is_finite()) => {
                Err(format!("scale {scale} and shift {shift} must be finite"))
            }
            Op::Affine { .. } => Ok(()),
            Op::Resize { size, .. } => match *size {
                SizeRef::Fixed(h, w) if h == 0 || w == 0 => {
                    Err(format!("zero-sized target {h}×{w}"))
                }
                SizeRef::Scale(0) => Err("scale factor 0".into()),
                _ => Ok(()),
            },
            Op::Dropout { keep } if !(*keep > 0.0 && *keep <= 1.0) => {
                Err(format!("keep probability {keep} must be in (0, 1]"))
            }
            Op::Dropout { .. } | Op::MaxPool2x2 | Op::Concat | Op::Add | Op::Softmax => Ok(()),
            Op::Linear(c) => validate_linear(c),
            Op::LayerNorm(ln) => ln.validate(),
            Op::Gelu => Ok(()),
            Op::Attention { heads: 0 } | Op::ChannelAttention { heads: 0 } => Err("0 heads".into()),
            Op::Attention { .. } | Op::ChannelAttention { .. } => Ok(()),
            Op::Slice { len: 0, .. } => Err("empty channel slice".into()),
            Op::Slice { .. } => Ok(()),
            Op::GlobalAvgPool | Op::GlobalMaxPool | Op::BroadcastMul | Op::BroadcastAdd => Ok(()),
            Op::MaxPool2d {
                kernel,
                stride,
                padding,
            } => {
                if *kernel == 0 || *stride == 0 {
                    Err(format!("kernel {kernel} and stride {stride} must be ≥ 1"))
                } else if 2 * padding > *kernel {
                    Err(format!(
                        "padding {padding} must be at most half the kernel {kernel} (as PyTorch)"
                    ))
                } else {
                    Ok(())
                }
            }
            Op::ChannelMax | Op::ZeroPad2d { .. } => Ok(()),
            Op::OptimalTransport(ot) if !ot.bin_score.is_finite() => {
                Err(format!("bin score {} is not finite", ot.bin_score))
            }
            Op::OptimalTransport(_) => Ok(()),
        }
    }

    /// Output shape for inputs of shapes `ins`. `like` is the shape of the node a
    /// [`SizeRef::Like`] resize refers to; [`Op::Input`] is shaped by the graph, not here.
    /// Assumes [`Op::validate`] passed and `ins` has the op's arity.
    pub fn output_shape(&self, ins: &[Shape], like: Option<Shape>) -> Result<Shape> {
        let shape = match self {
            Op::Input { .. } => {
                return Err(Error::Invalid(
                    "an input's shape comes from the graph inputs".into(),
                ))
            }
            Op::Conv2d(c) => c.output_shape(ins[0])?,
            Op::ConvTranspose2d(c) => c.output_shape(ins[0])?,
            Op::BatchNorm(b) => {
                if b.channels() != ins[0][1] {
                    return Err(Error::Shape(format!(
                        "batch_norm: {} channels of statistics for an input of {} channels {:?}",
                        b.channels(),
                        ins[0][1],
                        ins[0]
                    )));
                }
                ins[0]
            }
            Op::Activation(_) | Op::Affine { .. } | Op::Softmax | Op::Dropout { .. } => ins[0],
            Op::MaxPool2x2 => {
                let [n, c, h, w] = ins[0];
                if h < 2 || w < 2 {
                    return Err(Error::Shape(format!(
                        "max_pool2x2: input {:?} smaller than 2×2",
                        ins[0]
                    )));
                }
                [n, c, h / 2, w / 2]
            }
            Op::Resize { size, .. } => {
                let [n, c, h, w] = ins[0];
                let (oh, ow) = match *size {
                    SizeRef::Fixed(oh, ow) => (oh, ow),
                    SizeRef::Like(_) => {
                        let s = like.ok_or_else(|| {
                            Error::Invalid("resize: the reference node's shape is unknown".into())
                        })?;
                        (s[2], s[3])
                    }
                    SizeRef::Scale(f) => match (h.checked_mul(f), w.checked_mul(f)) {
                        (Some(oh), Some(ow)) => (oh, ow),
                        _ => {
                            return Err(Error::Shape(format!(
                                "resize: {h}×{w} scaled by {f} overflows"
                            )))
                        }
                    },
                };
                [n, c, oh, ow]
            }
            Op::Concat => {
                let [n, _, h, w] = ins[0];
                if ins.iter().any(|s| s[0] != n || s[2] != h || s[3] != w) {
                    return Err(Error::Shape(format!(
                        "concat: inputs differ in n/h/w: {ins:?}"
                    )));
                }
                let c = ins
                    .iter()
                    .try_fold(0usize, |acc, s| acc.checked_add(s[1]))
                    .ok_or_else(|| Error::Shape("concat: channel count overflows".into()))?;
                [n, c, h, w]
            }
            Op::Add => {
                if ins[0] != ins[1] {
                    return Err(Error::Shape(format!(
                        "add: shapes differ: {:?} vs {:?}",
                        ins[0], ins[1]
                    )));
                }
                ins[0]
            }
            Op::Linear(c) => {
                let [n, ci, h, w] = ins[0];
                let [out, inf, _, _] = c.weight.shape();
                if ci != inf {
                    return Err(Error::Shape(format!(
                        "linear: weight [{out}, {inf}] takes {inf} features, input {:?} has {ci} \
                         channels",
                        ins[0]
                    )));
                }
                [n, out, h, w]
            }
            Op::LayerNorm(ln) => {
                if ln.channels() != ins[0][1] {
                    return Err(Error::Shape(format!(
                        "layer_norm: {} channels of γ/β for an input of {} channels {:?}",
                        ln.channels(),
                        ins[0][1],
                        ins[0]
                    )));
                }
                ins[0]
            }
            Op::Gelu => ins[0],
            Op::Attention { heads } | Op::ChannelAttention { heads } => {
                let ([n, c, _, _], kv) = (ins[0], ins[1]);
                let kind = self.kind();
                if !c.is_multiple_of(*heads) {
                    return Err(Error::Shape(format!(
                        "{kind}: {c} query channels do not split into {heads} heads"
                    )));
                }
                if kv[0] != n || Some(kv[1]) != c.checked_mul(2) {
                    return Err(Error::Shape(format!(
                        "{kind}: keys/values {kv:?} must have the queries' batch {n} and \
                         2·{c} channels (keys, then values)"
                    )));
                }
                ins[0]
            }
            Op::Slice { start, len } => {
                let [n, c, h, w] = ins[0];
                if start.checked_add(*len).is_none_or(|end| end > c) {
                    return Err(Error::Shape(format!(
                        "slice: channels {start}..{start}+{len} are outside the {c} channels of \
                         {:?}",
                        ins[0]
                    )));
                }
                [n, *len, h, w]
            }
            Op::GlobalAvgPool | Op::GlobalMaxPool => [ins[0][0], ins[0][1], 1, 1],
            Op::BroadcastMul | Op::BroadcastAdd => broadcast_shape(ins[0], ins[1])
                .map_err(|m| Error::Shape(format!("{}: {m}", self.kind())))?,
            Op::MaxPool2d {
                kernel,
                stride,
                padding,
            } => {
                let [n, c, h, w] = ins[0];
                let side = |x: usize| {
                    (x + 2 * padding)
                        .checked_sub(*kernel)
                        .map(|r| r / stride + 1)
                };
                match (side(h), side(w)) {
                    (Some(oh), Some(ow)) => [n, c, oh, ow],
                    _ => {
                        return Err(Error::Shape(format!(
                            "max_pool2d: {kernel}×{kernel} window (padding {padding}) does not \
                             fit input {:?}",
                            ins[0]
                        )))
                    }
                }
            }
            Op::ChannelMax => [ins[0][0], 1, ins[0][2], ins[0][3]],
            Op::ZeroPad2d {
                left,
                right,
                top,
                bottom,
            } => {
                let [n, c, h, w] = ins[0];
                let oh = h.checked_add(*top).and_then(|v| v.checked_add(*bottom));
                let ow = w.checked_add(*left).and_then(|v| v.checked_add(*right));
                match (oh, ow) {
                    (Some(oh), Some(ow)) => [n, c, oh, ow],
                    _ => {
                        return Err(Error::Shape(format!(
                            "zero_pad2d: padding ({left}, {right}, {top}, {bottom}) overflows \
                             input {:?}",
                            ins[0]
                        )))
                    }
                }
            }
            Op::OptimalTransport(_) => {
                let (a, b) = (ins[0], ins[1]);
                if a[0] != b[0] || a[1] != b[1] {
                    return Err(Error::Shape(format!(
                        "optimal_transport: token sets {a:?} and {b:?} must have one batch and \
                         one descriptor size"
                    )));
                }
                let rows = (a[2] * a[3]).checked_add(1);
                let cols = (b[2] * b[3]).checked_add(1);
                match (rows, cols) {
                    (Some(r), Some(c)) => [a[0], 1, r, c],
                    _ => {
                        return Err(Error::Shape(
                            "optimal_transport: token count overflows".into(),
                        ))
                    }
                }
            }
        };
        if shape.contains(&0) {
            return Err(Error::Shape(format!(
                "{}: zero-sized output {shape:?}",
                self.kind()
            )));
        }
        Ok(shape)
    }

    /// FLOPs of the op (2 per multiply-accumulate of a convolution, linear layer or attention
    /// product; 1 per element read by a global pool or a channel maximum and 1 per output
    /// element of a broadcast product or sum; other ops count 0), or `None` when the count
    /// overflows 64 bits.
    pub fn flops(&self, ins: &[Shape], out: Shape) -> Option<u64> {
        let product = |dims: &[usize]| {
            dims.iter()
                .try_fold(2u64, |acc, &d| acc.checked_mul(u64::try_from(d).ok()?))
        };
        let elements = |dims: &[usize]| {
            dims.iter()
                .try_fold(1u64, |acc, &d| acc.checked_mul(u64::try_from(d).ok()?))
        };
        match self {
            Op::Conv2d(c) => {
                let [b, oc, oh, ow] = out;
                let [_, icg, kh, kw] = c.weight.shape();
                product(&[b, oc, oh, ow, icg, kh, kw])
            }
            Op::ConvTranspose2d(c) => {
                let [b, _, ih, iw] = ins[0];
                let [ic, oc, kh, kw] = c.weight.shape();
                product(&[b, ic, ih, iw, oc, kh, kw])
            }
            Op::Linear(c) => {
                let [b, oc, oh, ow] = out;
                product(&[b, oc, oh, ow, c.in_channels()])
            }
            // q·kᵀ and p·v: 2·L·S·C multiply-accumulates per image.
            Op::Attention { .. } => {
                let [b, c, h, w] = out;
                let s = ins[1][2].checked_mul(ins[1][3])?;
                product(&[2, b, c, h, w, s])
            }
            // kᵀ·v over the keys and q·ctx over the queries: (S + L)·C·d multiply-accumulates.
            Op::ChannelAttention { heads } => {
                let [b, c, h, w] = out;
                let s = ins[1][2].checked_mul(ins[1][3])?;
                let tokens = s.checked_add(h.checked_mul(w)?)?;
                product(&[b, c, c / heads, tokens])
            }
            Op::Input { .. }
            | Op::BatchNorm(_)
            | Op::Activation(_)
            | Op::Affine { .. }
            | Op::MaxPool2x2
            | Op::Resize { .. }
            | Op::Concat
            | Op::Add
            | Op::Softmax
            | Op::Dropout { .. }
            | Op::LayerNorm(_)
            | Op::Gelu
            | Op::Slice { .. } => Some(0),
            Op::GlobalAvgPool | Op::GlobalMaxPool => elements(&ins[0]),
            Op::BroadcastMul | Op::BroadcastAdd => elements(&out),
            Op::MaxPool2d { .. } => Some(0),
            Op::ChannelMax => elements(&ins[0]),
            Op::ZeroPad2d { .. } => Some(0),
            // The score product `a·b`: M·N'·D multiply-accumulates (Sinkhorn not counted).
            Op::OptimalTransport(_) => {
                let [b, d, h, w] = ins[0];
                let n = ins[1][2].checked_mul(ins[1][3])?;
                product(&[b, d, h, w, n])
            }
        }
    }

    /// The node's parameter tensors in `state_dict` order: conv / transposed conv `weight`,
    /// then `bias` when present; BatchNorm `weight` (γ), `bias` (β), `running_mean`,
    /// `running_var`.
    pub fn slots(&self) -> Vec<SlotRef<'_>> {
        match self {
            Op::Conv2d(Conv2d { weight, bias, .. })
            | Op::ConvTranspose2d(ConvTranspose2d { weight, bias, .. }) => {
                let mut v = vec![Slot {
                    suffix: "weight",
                    shape: weight.shape().to_vec(),
                    role: SlotRole::Learnable,
                    data: weight.data(),
                }];
                if let Some(b) = bias {
                    v.push(vector_slot("bias", SlotRole::Learnable, b));
                }
                v
            }
            Op::BatchNorm(b) => vec![
                vector_slot("weight", SlotRole::Learnable, &b.gamma),
                vector_slot("bias", SlotRole::Learnable, &b.beta),
                vector_slot("running_mean", SlotRole::Statistic, &b.running_mean),
                vector_slot("running_var", SlotRole::Statistic, &b.running_var),
            ],
            Op::Linear(Conv2d { weight, bias, .. }) => {
                let [out, inf, _, _] = weight.shape();
                let mut v = vec![Slot {
                    suffix: "weight",
                    shape: vec![out, inf],
                    role: SlotRole::Learnable,
                    data: weight.data(),
                }];
                if let Some(b) = bias {
                    v.push(vector_slot("bias", SlotRole::Learnable, b));
                }
                v
            }
            Op::LayerNorm(ln) => vec![
                vector_slot("weight", SlotRole::Learnable, &ln.gamma),
                vector_slot("bias", SlotRole::Learnable, &ln.beta),
            ],
            Op::Input { .. }
            | Op::Activation(_)
            | Op::Affine { .. }
            | Op::MaxPool2x2
            | Op::Resize { .. }
            | Op::Concat
            | Op::Add
            | Op::Softmax
            | Op::Dropout { .. }
            | Op::Gelu
            | Op::Attention { .. }
            | Op::Slice { .. }
            | Op::ChannelAttention { .. }
            | Op::GlobalAvgPool
            | Op::GlobalMaxPool
            | Op::BroadcastMul
            | Op::BroadcastAdd
            | Op::MaxPool2d { .. }
            | Op::ChannelMax
            | Op::ZeroPad2d { .. } => vec![],
            Op::OptimalTransport(ot) => vec![Slot {
                suffix: "bin_score",
                shape: vec![],
                role: SlotRole::Learnable,
                data: std::slice::from_ref(&ot.bin_score),
            }],
        }
    }

    /// Mutable views of the same slots as [`Op::slots`], in the same order.
    pub fn slots_mut(&mut self) -> Vec<SlotMut<'_>> {
        match self {
            Op::Conv2d(Conv2d { weight, bias, .. })
            | Op::ConvTranspose2d(ConvTranspose2d { weight, bias, .. }) => {
                let shape = weight.shape().to_vec();
                let mut v = vec![Slot {
                    suffix: "weight",
                    shape,
                    role: SlotRole::Learnable,
                    data: weight.data_mut(),
                }];
                if let Some(b) = bias {
                    v.push(vector_slot_mut("bias", SlotRole::Learnable, b));
                }
                v
            }
            Op::BatchNorm(b) => vec![
                vector_slot_mut("weight", SlotRole::Learnable, &mut b.gamma),
                vector_slot_mut("bias", SlotRole::Learnable, &mut b.beta),
                vector_slot_mut("running_mean", SlotRole::Statistic, &mut b.running_mean),
                vector_slot_mut("running_var", SlotRole::Statistic, &mut b.running_var),
            ],
            Op::Linear(Conv2d { weight, bias, .. }) => {
                let [out, inf, _, _] = weight.shape();
                let mut v = vec![Slot {
                    suffix: "weight",
                    shape: vec![out, inf],
                    role: SlotRole::Learnable,
                    data: weight.data_mut(),
                }];
                if let Some(b) = bias {
                    v.push(vector_slot_mut("bias", SlotRole::Learnable, b));
                }
                v
            }
            Op::LayerNorm(ln) => vec![
                vector_slot_mut("weight", SlotRole::Learnable, &mut ln.gamma),
                vector_slot_mut("bias", SlotRole::Learnable, &mut ln.beta),
            ],
            Op::Input { .. }
            | Op::Activation(_)
            | Op::Affine { .. }
            | Op::MaxPool2x2
            | Op::Resize { .. }
            | Op::Concat
            | Op::Add
            | Op::Softmax
            | Op::Dropout { .. }
            | Op::Gelu
            | Op::Attention { .. }
            | Op::Slice { .. }
            | Op::ChannelAttention { .. }
            | Op::GlobalAvgPool
            | Op::GlobalMaxPool
            | Op::BroadcastMul
            | Op::BroadcastAdd
            | Op::MaxPool2d { .. }
            | Op::ChannelMax
            | Op::ZeroPad2d { .. } => vec![],
            Op::OptimalTransport(ot) => vec![Slot {
                suffix: "bin_score",
                shape: vec![],
                role: SlotRole::Learnable,
                data: std::slice::from_mut(&mut ot.bin_score),
            }],
        }
    }

    /// The learnable slots only (what the optimiser updates), in [`Op::slots`] order.
    pub fn learnable_slots(&self) -> Vec<SlotRef<'_>> {
        let mut v = self.slots();
        v.retain(|s| s.role == SlotRole::Learnable);
        v
    }

    /// Mutable learnable slots, in [`Op::learnable_slots`] order.
    pub fn learnable_slots_mut(&mut self) -> Vec<SlotMut<'_>> {
        let mut v = self.slots_mut();
        v.retain(|s| s.role == SlotRole::Learnable);
        v
    }
}

/// Output shape of a broadcast binary op on shapes `a` and `b`: per axis the two sizes agree
/// or one of them is 1 (NumPy rules on NCHW), the output taking the larger.
pub fn broadcast_shape(a: Shape, b: Shape) -> std::result::Result<Shape, String> {
    let mut out = [0; 4];
    for d in 0..4 {
        out[d] = match (a[d], b[d]) {
            (x, y) if x == y => x,
            (1, y) => y,
            (x, 1) => x,
            _ => {
                return Err(format!(
                    "shapes {a:?} and {b:?} do not broadcast (axis {d}: {} vs {})",
                    a[d], b[d]
                ))
            }
        };
    }
    Ok(out)
}

fn vector_slot<'a>(suffix: &'static str, role: SlotRole, v: &'a [f32]) -> SlotRef<'a> {
    Slot {
        suffix,
        shape: vec![v.len()],
        role,
        data: v,
    }
}

fn vector_slot_mut<'a>(suffix: &'static str, role: SlotRole, v: &'a mut [f32]) -> SlotMut<'a> {
    Slot {
        suffix,
        shape: vec![v.len()],
        role,
        data: v,
    }
}

fn check_bias(
    bias: Option<&[f32]>,
    out_channels: usize,
    ws: Shape,
) -> std::result::Result<(), String> {
    match bias {
        Some(b) if b.len() != out_channels => Err(format!(
            "bias has {} values for the {out_channels} output channels of weight {ws:?}",
            b.len()
        )),
        _ => Ok(()),
    }
}

fn nonzero_input(xs: Shape) -> std::result::Result<(), String> {
    if xs.contains(&0) {
        Err(format!("zero-sized input {xs:?}"))
    } else {
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn conv_t(stride: usize, bias: Option<Vec<f32>>) -> ConvTranspose2d {
        ConvTranspose2d {
            weight: Tensor::zeros([2, 3, 2, 2]),
            bias,
            stride,
            padding: 0,
            output_padding: 0,
            activation: Activation::None,
        }
    }

    #[test]
    fn conv_transpose_rules_catch_stride_zero_and_bias_length() {
        assert!(conv_t(2, Some(vec![0.0; 3])).validate().is_ok());
        assert!(conv_t(0, None).validate().unwrap_err().contains("stride 0"));
        let e = conv_t(2, Some(vec![0.0; 2])).validate().unwrap_err();
        assert!(e.contains("bias has 2 values"), "{e}");
        assert_eq!(
            conv_t(2, None).output_shape([1, 2, 5, 7]).unwrap(),
            [1, 3, 10, 14]
        );
    }

    #[test]
    fn slots_name_pytorch_keys_and_roles() {
        let bn = Op::BatchNorm(BatchNorm::identity(3));
        let names: Vec<_> = bn.slots().iter().map(|s| s.suffix).collect();
        assert_eq!(names, ["weight", "bias", "running_mean", "running_var"]);
        assert_eq!(bn.learnable_slots().len(), 2);
        let conv = Op::ConvTranspose2d(conv_t(2, Some(vec![0.5; 3])));
        let s = conv.slots();
        assert_eq!(
            (s[0].shape.as_slice(), s[1].shape.as_slice()),
            (&[2, 3, 2, 2][..], &[3][..])
        );
        assert!(Op::Add.slots().is_empty());
    }

    #[test]
    fn batch_norm_lengths_must_agree() {
        let bn = BatchNorm {
            gamma: vec![1.0; 3],
            beta: vec![0.0; 2],
            running_mean: vec![0.0; 3],
            running_var: vec![1.0; 3],
            eps: 1e-5,
            momentum: 0.1,
        };
        assert!(bn.validate().unwrap_err().contains("[3, 2, 3, 3]"));
    }

    #[test]
    fn flops_do_not_wrap() {
        let c = Conv2d {
            weight: Tensor::zeros([64, 64, 3, 3]),
            bias: None,
            stride: 1,
            padding: 1,
            groups: 1,
            activation: Activation::None,
            dilation: 1,
        };
        let op = Op::Conv2d(c);
        let huge = [1, 64, 100_000_000, 100_000_000];
        assert_eq!(op.flops(&[huge], huge), None);
        let s = [1, 64, 8, 8];
        assert_eq!(op.flops(&[s], s), Some(2 * 64 * 64 * 9 * 64));
    }
}
