//! Model builders and their registry.
//!
//! Every builder emits the **training form** of its [`Graph`] (conv → BatchNorm → activation
//! as separate nodes, dropout nodes where the seed has dropout) with node names equal to the
//! PyTorch `state_dict` module paths, so that `nn::weights` can save/load PyTorch-named
//! safetensors and the trainer can walk the same nodes. Backends fold the graph for inference.
//!
//! | kind | seed | inputs (order) | output |
//! |---|---|---|---|
//! | `toolnet-c` | 000 §III.A | `rgb` 3 ch in [0,255] | softmax, 2 ch at ⌈h/2⌉×⌈w/2⌉; ch 1 = instrument |
//! | `toolnet-h` | 000 §VI.C [14] | `rgb` 3 ch in [0,255] | softmax, 2 ch at ⌊h/2⌋×⌊w/2⌋; ch 1 = instrument |
//! | `unet-s` / `-s3` / `-s4` | 001 §4.1.1 | `thermal` 1 / `rgb` 3 / `rgbt` 4 (R,G,B,T) in [0,1] | 1 logit ch, full size |
//! | `lnseg-s` / `-s3` / `-s4` | 001 §4.1.2 | as UNet | 1 logit ch, full size |
//! | `lnseg-ori` | 001 §4.1.2 | `thermal16` 1 ch: raw 16-bit counts / 65535 | 1 logit ch, full size |
//! | `wnet-s` / `-ns` / `-s-dp` | 001 §4.1.1 | `thermal` 1, `rgb` 3, in [0,1] | 1 logit ch, full size |
//! | `rtfnet18` | 001 §4.1.3 | `thermal` 1, `rgb` 3, in [0,1] | 1 logit ch, full size |
//! | `wnet-s2l` | 001 §4.1.6 | `thermal` 1, `rgb` 3, in [0,1] | 1 logit ch, full size (+ auxiliary logit, output 1) |
//! | `cmx-b0` / `cmx-b2` | 001 §4.1.5 | `thermal` 1, `rgb` 3, in [0,1] | 1 logit ch, full size |
//! | `sagate18` / `sagate34` | 001 §4.1.6 | `thermal` 1, `rgb` 3, in [0,1] | 1 logit ch, full size (+ auxiliary logit, output 1) |
//! | `sagate18-1l` | 001 §4.1.6 | `thermal` 1, `rgb` 3, in [0,1] | 1 logit ch, full size |
//! | `gmnet18` / `gmnet34` | 001 §4.1.4 | `thermal` 1, `rgb` 3, in [0,1] | 1 semantic logit ch, full size (+ binary logit, output 1) |
//! | `gmnet18-1l` | 001 §4.1.4 | `thermal` 1, `rgb` 3, in [0,1] | 1 semantic logit ch, full size |
//!
//! `docs/models.md` lists every model's parameter names and the choices made.

pub mod dcgan;
pub mod layers;
pub mod lnseg;
pub mod receptive_field;
pub mod resnet;
pub mod rtfnet;
pub mod superpoint;
pub mod toolnet_c;
pub mod toolnet_h;
pub mod unet;
pub mod width_inference;
pub mod wnet;
pub mod wnet_s2l;
// Transformer encoders and the CMX family (seed 001 §4.1.5).
pub mod cmx;
pub mod mit;
pub mod wnet_cmx;
// SA-Gate (seed 001 §4.1.6).
pub mod sagate;
// GMNet (seed 001 §4.1.4).
pub mod gmnet;
pub mod gmnet_blocks;
// SuperGlue matcher (seed 001 §3.4.2).
pub mod superglue;

pub use receptive_field::receptive_field;
pub use wnet::OutputResolution;

use crate::error::{Error, Result};
use crate::nn::graph::Activation;
use crate::nn::graph::Graph;
use crate::tensor::{Shape, Tensor};
use layers::ConvKind;
use std::fmt;
use std::path::Path;
use std::str::FromStr;
use wnet_cmx::{Decoder, Fusion};

/// Every architecture fusionseg builds.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum ModelKind {
    /// ToolNet-C (seed 000): instrument segmentation, 2-class softmax at half resolution.
    ToolNetC,
    /// ToolNet-H [14] (seed 000's baseline): holistically-nested, side outputs fused, 2-class
    /// softmax at half resolution.
    ToolNetH,
    /// UNet-S: thermal (1 channel), separable convs.
    UNetS,
    /// UNet-S3: RGB (3 channels).
    UNetS3,
    /// UNet-S4: input fusion, 4 channels R, G, B, thermal.
    UNetS4,
    /// LNSeg-S: thermal.
    LNSegS,
    /// LNSeg-S3: RGB.
    LNSegS3,
    /// LNSeg-S4: R, G, B, thermal.
    LNSegS4,
    /// LNSeg-ORI: the LNSeg architecture as deployed before the benchmark, on the raw 16-bit
    /// thermal counts (`thermal16`, no per-frame stretch), trained on the full training set.
    LNSegOri,
    /// WNet-S: thermal + RGB encoders fused by addition, separable convs.
    WNetS,
    /// WNet-NS: WNet with dense convs.
    WNetNS,
    /// WNet-S-DP: deeper WNet-S, widths {32, 64, 128, 256, 512}.
    WNetSDP,
    /// RTFNet18: two ResNet-18 encoders, thermal added into RGB at every level, transposed-conv
    /// decoder (seed 001 §4.1.3).
    RTFNet18,
    /// WNet-S2L: WNet-S with SA-Gate's auxiliary output (graph output 1) for a second loss.
    WNetS2L,
    /// CMX-b0: two MiT-b0 encoders (RGB, thermal) with FRM/FFM fusion and the MLP decoder.
    CmxB0,
    /// CMX-b2: CMX over MiT-b2.
    CmxB2,
    /// WNet-MLP: WNet-S's encoders and addition fusion with CMX's MLP decoder.
    WNetMLP,
    /// WNet-CMX: WNet-S's encoders with CMX's FRM/FFM fusion and MLP decoder.
    WNetCMX,
    /// WNet-CX: WNet-S's encoders and decoder with CMX's FRM/FFM fusion.
    WNetCX,
    /// SAGate18: dual ResNet-18 encoder with SA-Gates, DeepLabV3+ head and the auxiliary head
    /// (graph output 1) for the second loss (seed 001 §4.1.6).
    SAGate18,
    /// SAGate18-1L: SAGate18 without the auxiliary head, trained with one loss.
    SAGate18SingleLoss,
    /// SAGate34: SAGate18 over ResNet-34.
    SAGate34,
    /// GMNet18: two ResNet-18 encoders, DFFM/CMC deep fusion, SFFM shallow fusion, semantic
    /// output and binary output (graph output 1), boundary branch removed (seed 001 §4.1.4).
    GMNet18,
    /// GMNet18-1L: GMNet18 with the semantic output only (binary head and loss removed).
    GMNet18SingleLoss,
    /// GMNet34: GMNet18 over ResNet-34.
    GMNet34,
}

/// What a model's single output holds.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum OutputKind {
    /// Per-class probabilities (softmax already applied in the graph); channel 1 is the
    /// foreground.
    Softmax,
    /// One raw logit channel; `sigmoid` gives the confidence.
    Logit,
}

/// Options of [`ModelKind::build`].
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct ModelConfig {
    /// Channel widths; `None` takes [`ModelKind::default_widths`]. ToolNet-C takes 4 (the
    /// extractor's), the UNet family 5 (one per encoder level).
    pub widths: Option<Vec<usize>>,
    /// Seed of the random initialisation.
    pub seed: u64,
}

impl ModelConfig {
    /// Default widths with initialisation seed `seed`.
    pub fn seeded(seed: u64) -> Self {
        Self { widths: None, seed }
    }
}

/// Largest channel width a model may be built with (from `--widths` or weight metadata).
pub const MAX_WIDTH: usize = 4096;

impl ModelKind {
    /// Every architecture, in the order `fusionseg models` lists them.
    pub const ALL: [ModelKind; 25] = [
        ModelKind::ToolNetC,
        ModelKind::ToolNetH,
        ModelKind::UNetS,
        ModelKind::UNetS3,
        ModelKind::UNetS4,
        ModelKind::LNSegS,
        ModelKind::LNSegS3,
        ModelKind::LNSegS4,
        ModelKind::LNSegOri,
        ModelKind::WNetS,
        ModelKind::WNetNS,
        ModelKind::WNetSDP,
        ModelKind::RTFNet18,
        ModelKind::WNetS2L,
        ModelKind::CmxB0,
        ModelKind::CmxB2,
        ModelKind::WNetMLP,
        ModelKind::WNetCMX,
        ModelKind::WNetCX,
        ModelKind::SAGate18,
        ModelKind::SAGate18SingleLoss,
        ModelKind::SAGate34,
        ModelKind::GMNet18,
        ModelKind::GMNet18SingleLoss,
        ModelKind::GMNet34,
    ];

    /// Canonical lower-case name (`toolnet-c`, `wnet-s-dp`, …).
    pub fn name(self) -> &'static str {
        match self {
            ModelKind::ToolNetC => "toolnet-c",
            ModelKind::ToolNetH => "toolnet-h",
            ModelKind::UNetS => "unet-s",
            ModelKind::UNetS3 => "unet-s3",
            ModelKind::UNetS4 => "unet-s4",
            ModelKind::LNSegS => "lnseg-s",
            ModelKind::LNSegS3 => "lnseg-s3",
            ModelKind::LNSegS4 => "lnseg-s4",
            ModelKind::LNSegOri => "lnseg-ori",
            ModelKind::WNetS => "wnet-s",
            ModelKind::WNetNS => "wnet-ns",
            ModelKind::WNetSDP => "wnet-s-dp",
            ModelKind::RTFNet18 => "rtfnet18",
            ModelKind::WNetS2L => "wnet-s2l",
            ModelKind::CmxB0 => "cmx-b0",
            ModelKind::CmxB2 => "cmx-b2",
            ModelKind::WNetMLP => "wnet-mlp",
            ModelKind::WNetCMX => "wnet-cmx",
            ModelKind::WNetCX => "wnet-cx",
            ModelKind::SAGate18 => "sagate18",
            ModelKind::SAGate18SingleLoss => "sagate18-1l",
            ModelKind::SAGate34 => "sagate34",
            ModelKind::GMNet18 => "gmnet18",
            ModelKind::GMNet18SingleLoss => "gmnet18-1l",
            ModelKind::GMNet34 => "gmnet34",
        }
    }

    /// The name as the seeds print it (`ToolNet-C`, `WNet-S-DP`, …).
    pub fn display_name(self) -> &'static str {
        match self {
            ModelKind::ToolNetC => "ToolNet-C",
            ModelKind::ToolNetH => "ToolNet-H",
            ModelKind::UNetS => "UNet-S",
            ModelKind::UNetS3 => "UNet-S3",
            ModelKind::UNetS4 => "UNet-S4",
            ModelKind::LNSegS => "LNSeg-S",
            ModelKind::LNSegS3 => "LNSeg-S3",
            ModelKind::LNSegS4 => "LNSeg-S4",
            ModelKind::LNSegOri => "LNSeg-ORI",
            ModelKind::WNetS => "WNet-S",
            ModelKind::WNetNS => "WNet-NS",
            ModelKind::WNetSDP => "WNet-S-DP",
            ModelKind::RTFNet18 => "RTFNet18",
            ModelKind::WNetS2L => "WNet-S2L",
            ModelKind::CmxB0 => "CMX-b0",
            ModelKind::CmxB2 => "CMX-b2",
            ModelKind::WNetMLP => "WNet-MLP",
            ModelKind::WNetCMX => "WNet-CMX",
            ModelKind::WNetCX => "WNet-CX",
            ModelKind::SAGate18 => "SAGate18",
            ModelKind::SAGate18SingleLoss => "SAGate18-1L",
            ModelKind::SAGate34 => "SAGate34",
            ModelKind::GMNet18 => "GMNet18",
            ModelKind::GMNet18SingleLoss => "GMNet18-1L",
            ModelKind::GMNet34 => "GMNet34",
        }
    }

    /// Parses a model name, case-insensitively, with `-`, `_` or nothing between the parts
    /// (`toolnet-c`, `ToolNetC`, `wnet_s_dp`).
    pub fn parse(name: &str) -> Result<Self> {
        let key: String = name
            .chars()
            .filter(|c| *c != '-' && *c != '_')
            .flat_map(char::to_lowercase)
            .collect();
        Self::ALL
            .into_iter()
            .find(|k| k.name().replace('-', "") == key)
            .ok_or_else(|| {
                let names: Vec<&str> = Self::ALL.iter().map(|k| k.name()).collect();
                Error::Invalid(format!(
                    "unknown model '{name}'; known models: {}",
                    names.join(", ")
                ))
            })
    }

    /// Channels of each graph input, in graph-input order.
    pub fn input_channels(self) -> &'static [usize] {
        match self {
            ModelKind::ToolNetC | ModelKind::ToolNetH | ModelKind::UNetS3 | ModelKind::LNSegS3 => {
                &[3]
            }
            ModelKind::UNetS | ModelKind::LNSegS | ModelKind::LNSegOri => &[1],
            ModelKind::UNetS4 | ModelKind::LNSegS4 => &[4],
            ModelKind::WNetS | ModelKind::WNetNS | ModelKind::WNetSDP => &[1, 3],
            ModelKind::RTFNet18 | ModelKind::WNetS2L => &[1, 3],
            ModelKind::CmxB0 | ModelKind::CmxB2 => &[1, 3],
            ModelKind::WNetMLP | ModelKind::WNetCMX | ModelKind::WNetCX => &[1, 3],
            ModelKind::SAGate18 | ModelKind::SAGate18SingleLoss | ModelKind::SAGate34 => &[1, 3],
            ModelKind::GMNet18 | ModelKind::GMNet18SingleLoss | ModelKind::GMNet34 => &[1, 3],
        }
    }

    /// Names of the graph inputs, in order (`rgb`, `thermal`, `rgbt` = R, G, B, thermal).
    pub fn input_names(self) -> &'static [&'static str] {
        match self {
            ModelKind::ToolNetC | ModelKind::ToolNetH | ModelKind::UNetS3 | ModelKind::LNSegS3 => {
                &["rgb"]
            }
            ModelKind::UNetS | ModelKind::LNSegS => &["thermal"],
            ModelKind::LNSegOri => &["thermal16"],
            ModelKind::UNetS4 | ModelKind::LNSegS4 => &["rgbt"],
            ModelKind::WNetS | ModelKind::WNetNS | ModelKind::WNetSDP => &["thermal", "rgb"],
            ModelKind::RTFNet18 | ModelKind::WNetS2L => &["thermal", "rgb"],
            ModelKind::CmxB0 | ModelKind::CmxB2 => &["thermal", "rgb"],
            ModelKind::WNetMLP | ModelKind::WNetCMX | ModelKind::WNetCX => &["thermal", "rgb"],
            ModelKind::SAGate18 | ModelKind::SAGate18SingleLoss | ModelKind::SAGate34 => {
                &["thermal", "rgb"]
            }
            ModelKind::GMNet18 | ModelKind::GMNet18SingleLoss | ModelKind::GMNet34 => {
                &["thermal", "rgb"]
            }
        }
    }

    /// The value range the inputs are expected in: `255` for ToolNet-C and -H (their graphs scale
    /// [0,255] → [−1,1]), `1` for the seed-001 models (trained on [0,1] images).
    pub fn input_max(self) -> f32 {
        match self {
            ModelKind::ToolNetC | ModelKind::ToolNetH => 255.0,
            _ => 1.0,
        }
    }

    /// What the single output holds.
    pub fn output_kind(self) -> OutputKind {
        match self {
            ModelKind::ToolNetC | ModelKind::ToolNetH => OutputKind::Softmax,
            _ => OutputKind::Logit,
        }
    }

    /// Default channel widths (seed 000: DCGAN's 64-128-256-512, ToolNet-H 16-32-64-128; seed 001: {32, 64, 64, 128,
    /// 256}, WNet-S-DP {32, 64, 128, 256, 512}).
    pub fn default_widths(self) -> Vec<usize> {
        match self {
            ModelKind::ToolNetC => vec![64, 128, 256, 512],
            ModelKind::ToolNetH => vec![16, 32, 64, 128],
            ModelKind::WNetSDP => vec![32, 64, 128, 256, 512],
            ModelKind::RTFNet18 => resnet::RESNET_WIDTHS.to_vec(),
            ModelKind::CmxB0 => cmx::default_widths(&mit::MIT_B0),
            ModelKind::CmxB2 => cmx::default_widths(&mit::MIT_B2),
            ModelKind::WNetMLP | ModelKind::WNetCMX => wnet_cmx::default_widths(Decoder::Mlp),
            ModelKind::SAGate18 | ModelKind::SAGate18SingleLoss | ModelKind::SAGate34 => {
                sagate::DEFAULT_WIDTHS.to_vec()
            }
            ModelKind::GMNet18 | ModelKind::GMNet18SingleLoss | ModelKind::GMNet34 => {
                gmnet::DEFAULT_WIDTHS.to_vec()
            }
            _ => vec![32, 64, 64, 128, 256],
        }
    }

    /// Parameter count (millions) reported by seed 001 Table 5.1, where it has one.
    pub fn reference_params_m(self) -> Option<f64> {
        match self {
            ModelKind::ToolNetC | ModelKind::ToolNetH => None,
            ModelKind::UNetS | ModelKind::UNetS3 | ModelKind::UNetS4 => Some(0.29),
            ModelKind::LNSegS | ModelKind::LNSegS3 | ModelKind::LNSegS4 => Some(0.35),
            ModelKind::LNSegOri => Some(0.36),
            ModelKind::WNetS => Some(0.62),
            ModelKind::WNetNS => Some(5.17),
            ModelKind::WNetSDP => Some(2.25),
            ModelKind::RTFNet18 => Some(31.00),
            ModelKind::WNetS2L => Some(0.64),
            ModelKind::CmxB0 => Some(12.11),
            ModelKind::CmxB2 => Some(66.56),
            ModelKind::WNetMLP => Some(0.88),
            ModelKind::WNetCMX => Some(4.95),
            ModelKind::WNetCX => Some(4.51),
            ModelKind::SAGate18 => Some(9.82),
            ModelKind::SAGate18SingleLoss => Some(9.67),
            ModelKind::SAGate34 => Some(14.99),
            ModelKind::GMNet18 => Some(31.98),
            ModelKind::GMNet18SingleLoss => Some(31.87),
            ModelKind::GMNet34 => Some(52.20),
        }
    }

    /// Smallest input height and width the architecture accepts (16: four halvings leave at
    /// least one pixel at the deepest level; 29 for the MiT-based CMX, see
    /// [`mit::MIN_SIZE`]). No divisibility is required: upsampling resizes to the exact size
    /// of the map it merges with.
    pub fn min_size(self) -> usize {
        match self {
            ModelKind::CmxB0 | ModelKind::CmxB2 => mit::MIN_SIZE,
            _ => 16,
        }
    }

    /// Checks input shapes (count, channels, size, equal batch and size across inputs) and
    /// names the model, input and rule at fault.
    pub fn check_inputs(self, shapes: &[Shape]) -> Result<()> {
        let names = self.input_names();
        let chans = self.input_channels();
        if shapes.len() != chans.len() {
            return Err(Error::Shape(format!(
                "{} takes {} input(s) ({}), {} given",
                self.name(),
                chans.len(),
                names.join(", "),
                shapes.len()
            )));
        }
        let min = self.min_size();
        for ((s, &c), name) in shapes.iter().zip(chans).zip(names) {
            if s[1] != c {
                return Err(Error::Shape(format!(
                    "{}: input '{name}' must have {c} channel(s), got shape {s:?}",
                    self.name()
                )));
            }
            if s[0] == 0 || s[2] < min || s[3] < min {
                return Err(Error::Shape(format!(
                    "{}: input '{name}' of shape {s:?} is too small; height and width must be \
                     at least {min} and the batch at least 1",
                    self.name()
                )));
            }
            if [s[0], s[2], s[3]] != [shapes[0][0], shapes[0][2], shapes[0][3]] {
                return Err(Error::Shape(format!(
                    "{}: inputs must share batch and size; '{}' is {:?}, '{name}' is {s:?}",
                    self.name(),
                    names[0],
                    shapes[0]
                )));
            }
        }
        Ok(())
    }

    /// Output shape for inputs of `n × h × w`.
    pub fn output_shape(self, n: usize, h: usize, w: usize) -> Shape {
        match self {
            ModelKind::ToolNetC => [n, 2, h.div_ceil(2), w.div_ceil(2)],
            ModelKind::ToolNetH => [n, 2, h / 2, w / 2],
            _ => [n, 1, h, w],
        }
    }

    /// The confidence map from the graph output: a sigmoid on the logit channel (seed 001
    /// trains with BCE-with-logits) for the UNet family; ToolNet-C's softmax output unchanged.
    pub fn confidence(self, mut output: Tensor) -> Tensor {
        if self.output_kind() == OutputKind::Logit {
            for v in output.data_mut() {
                *v = Activation::Sigmoid.apply(*v);
            }
        }
        output
    }

    /// The widths `cfg` asks for, checked against this architecture.
    pub fn widths(self, cfg: &ModelConfig) -> Result<Vec<usize>> {
        let widths = cfg.widths.clone().unwrap_or_else(|| self.default_widths());
        let want = self.default_widths().len();
        if widths.len() != want || widths.iter().any(|&w| w == 0 || w > MAX_WIDTH) {
            return Err(Error::Invalid(format!(
                "{}: widths must be {want} positive channel counts of at most {MAX_WIDTH} (default {:?}), got {widths:?}",
                self.name(),
                self.default_widths()
            )));
        }
        Ok(widths)
    }

    /// Builds the training-form graph with seeded random initialisation (Kaiming-normal
    /// convs, BatchNorm statistics away from the identity; see [`layers`]).
    pub fn build(self, cfg: &ModelConfig) -> Result<Graph> {
        let w = self.widths(cfg)?;
        let seed = cfg.seed;
        Ok(match self {
            ModelKind::ToolNetC => toolnet_c::build(&w, seed),
            ModelKind::ToolNetH => toolnet_h::build(&w, seed),
            ModelKind::UNetS => unet::build("thermal", 1, &w, seed),
            ModelKind::UNetS3 => unet::build("rgb", 3, &w, seed),
            ModelKind::UNetS4 => unet::build("rgbt", 4, &w, seed),
            ModelKind::LNSegS => lnseg::build("thermal", 1, &w, seed),
            ModelKind::LNSegOri => lnseg::build("thermal16", 1, &w, seed),
            ModelKind::LNSegS3 => lnseg::build("rgb", 3, &w, seed),
            ModelKind::LNSegS4 => lnseg::build("rgbt", 4, &w, seed),
            ModelKind::WNetS | ModelKind::WNetSDP | ModelKind::WNetNS => {
                let conv = self.wnet_conv().expect("a WNet");
                wnet::build(conv, &w, seed)
            }
            ModelKind::RTFNet18 => rtfnet::build(resnet::ResNetDepth::R18, &w, seed),
            ModelKind::WNetS2L => wnet_s2l::build(&w, seed),
            ModelKind::CmxB0 => cmx::build(&mit::MIT_B0, &w, seed),
            ModelKind::CmxB2 => cmx::build(&mit::MIT_B2, &w, seed),
            ModelKind::WNetMLP => wnet_cmx::build(Fusion::Add, Decoder::Mlp, &w, seed),
            ModelKind::WNetCMX => wnet_cmx::build(Fusion::Cmx, Decoder::Mlp, &w, seed),
            ModelKind::WNetCX => wnet_cmx::build(Fusion::Cmx, Decoder::Unet, &w, seed),
            ModelKind::SAGate18 => sagate::build(resnet::ResNetDepth::R18, &w, true, seed),
            ModelKind::SAGate18SingleLoss => {
                sagate::build(resnet::ResNetDepth::R18, &w, false, seed)
            }
            ModelKind::SAGate34 => sagate::build(resnet::ResNetDepth::R34, &w, true, seed),
            ModelKind::GMNet18 => gmnet::build(resnet::ResNetDepth::R18, &w, true, seed),
            ModelKind::GMNet18SingleLoss => gmnet::build(resnet::ResNetDepth::R18, &w, false, seed),
            ModelKind::GMNet34 => gmnet::build(resnet::ResNetDepth::R34, &w, true, seed),
        })
    }

    /// [`Self::build`] with the decoder ending at `resolution`: [`OutputResolution::Half`] is
    /// the seed's graph of every model; [`OutputResolution::Full`] keeps the last upsampling
    /// block of WNet-S, WNet-NS and WNet-S-DP and is an error for the other models.
    pub fn build_with_output(
        self,
        cfg: &ModelConfig,
        resolution: OutputResolution,
    ) -> Result<Graph> {
        if resolution == OutputResolution::Half {
            return self.build(cfg);
        }
        let conv = self.wnet_conv().ok_or_else(|| {
            Error::Invalid(format!(
                "{}: a full-resolution output is an option of wnet-s, wnet-ns and wnet-s-dp only",
                self.name()
            ))
        })?;
        Ok(wnet::build_with(
            conv,
            &self.widths(cfg)?,
            resolution,
            cfg.seed,
        ))
    }

    /// The conv kind of the plain WNet variants built by `wnet.rs` (`None` for other models).
    fn wnet_conv(self) -> Option<ConvKind> {
        match self {
            ModelKind::WNetS | ModelKind::WNetSDP => Some(ConvKind::Separable),
            ModelKind::WNetNS => Some(ConvKind::Normal),
            _ => None,
        }
    }
}

/// Builds the graph of the model stored in the weight file `path` and loads its weights.
///
/// The file's `__metadata__` decides the model and widths when present (`model`, `widths`;
/// written by `fusionseg weights init` and [`crate::nn::weights::save`] callers using
/// [`crate::nn::weights::model_metadata`]). `expect` is the model the caller asks for: a file
/// naming another model is an error; a file without metadata (e.g. exported from PyTorch) is
/// taken to be `expect` with default widths. Returns the model kind and its loaded graph.
pub fn load_model(path: &Path, expect: Option<ModelKind>) -> Result<(ModelKind, Graph)> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    load_model_bytes(&bytes, path, expect).map_err(|e| match e {
        Error::Weights(mut list) => {
            list.insert(0, format!("in {}:", path.display()));
            Error::Weights(list)
        }
        Error::Invalid(msg) => Error::format(path, msg),
        other => other,
    })
}

/// [`load_model`] from the bytes of a safetensors file (e.g. weights embedded in the binary);
/// `origin` names the file in errors.
pub fn load_model_bytes(
    bytes: &[u8],
    origin: &Path,
    expect: Option<ModelKind>,
) -> Result<(ModelKind, Graph)> {
    use crate::nn::weights;
    let meta = weights::metadata_from_bytes(bytes)?;
    let kind = match (meta.get(weights::META_MODEL), expect) {
        (Some(name), expect) => {
            let found = ModelKind::parse(name).map_err(|e| {
                Error::format(origin, format!("metadata names an unknown model: {e}"))
            })?;
            if let Some(k) = expect.filter(|&k| k != found) {
                return Err(Error::format(
                    origin,
                    format!("weights are for model '{found}', not '{k}'"),
                ));
            }
            found
        }
        (None, Some(k)) => k,
        (None, None) => {
            return Err(Error::format(
                origin,
                "no 'model' in the safetensors metadata; name the model explicitly",
            ))
        }
    };
    // Files without `widths` metadata (saved from PyTorch) are read for their tensor shapes.
    let widths = match meta.get(weights::META_WIDTHS) {
        Some(w) => weights::parse_widths(w).map_err(|e| Error::format(origin, e.to_string()))?,
        None => width_inference::infer_widths(kind, bytes)?,
    };
    let widths = Some(widths);
    let resolution = match meta.get(weights::META_OUTPUT_RESOLUTION) {
        None => OutputResolution::Half,
        Some(v) => OutputResolution::parse(v).ok_or_else(|| {
            Error::format(
                origin,
                format!(
                    "metadata '{}' is '{v}'; expected 'half' or 'full'",
                    weights::META_OUTPUT_RESOLUTION
                ),
            )
        })?,
    };
    let mut graph = kind.build_with_output(&ModelConfig { widths, seed: 0 }, resolution)?;
    weights::load_bytes(&mut graph, bytes)?;
    Ok((kind, graph))
}

impl fmt::Display for ModelKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for ModelKind {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        Self::parse(s)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::graph::Op;

    #[test]
    fn names_round_trip_and_aliases_parse() {
        for k in ModelKind::ALL {
            assert_eq!(ModelKind::parse(k.name()).unwrap(), k);
            assert_eq!(ModelKind::parse(k.display_name()).unwrap(), k);
        }
        assert_eq!(ModelKind::parse("WNet_S_DP").unwrap(), ModelKind::WNetSDP);
        let err = ModelKind::parse("resnet").unwrap_err().to_string();
        assert!(err.contains("resnet") && err.contains("wnet-s-dp"), "{err}");
    }

    #[test]
    fn parameter_counts_match_seed_table_5_1() {
        for k in ModelKind::ALL {
            let g = k.build(&ModelConfig::seeded(1)).unwrap();
            let p = g.parameter_count() as f64 / 1e6;
            if let Some(r) = k.reference_params_m() {
                assert!(
                    (p - r).abs() <= 0.1 * r,
                    "{}: {p:.3}M params, Table 5.1 says {r}M",
                    k.name()
                );
            }
        }
        let exact = |k: ModelKind| k.build(&ModelConfig::seeded(0)).unwrap().parameter_count();
        assert_eq!(exact(ModelKind::UNetS), 286_241);
        assert_eq!(exact(ModelKind::LNSegS), 377_153);
        assert_eq!(exact(ModelKind::LNSegOri), 377_153);
        assert_eq!(exact(ModelKind::WNetS), 622_529);
        assert_eq!(exact(ModelKind::WNetNS), 5_207_105);
        assert_eq!(exact(ModelKind::WNetSDP), 2_255_297);
        assert_eq!(exact(ModelKind::CmxB0), 12_107_401);
        assert_eq!(exact(ModelKind::CmxB2), 66_555_145);
        assert_eq!(exact(ModelKind::WNetMLP), 886_465);
        assert_eq!(exact(ModelKind::WNetCMX), 4_824_363);
        assert_eq!(exact(ModelKind::WNetCX), 4_560_427);
        // scripts/gmnet_params.py: semantic + binary and semantic-only readings.
        assert_eq!(exact(ModelKind::GMNet18), 31_873_553);
        assert_eq!(exact(ModelKind::GMNet18SingleLoss), 31_646_048);
        assert_eq!(exact(ModelKind::GMNet34), 52_089_873);
    }

    #[test]
    fn toolnet_c_receptive_field_is_93() {
        let g = ModelKind::ToolNetC.build(&ModelConfig::seeded(2)).unwrap();
        let id = g
            .nodes
            .iter()
            .position(|n| n.name == "segmentor.3.reduce_act")
            .unwrap();
        let (rh, rw) = receptive_field(&g, id, &[[1, 3, 256, 256]]).unwrap();
        assert_eq!((rh, rw), (93.0, 93.0));
        // 𝓗₁,₂ (stride 2, field 5 + 2·2) for contrast.
        let id0 = g
            .nodes
            .iter()
            .position(|n| n.name == "segmentor.0.reduce_act")
            .unwrap();
        assert_eq!(
            receptive_field(&g, id0, &[[1, 3, 256, 256]]).unwrap().0,
            9.0
        );
    }

    #[test]
    fn full_resolution_output_is_a_wnet_option_only() {
        let cfg = ModelConfig::seeded(2);
        for k in ModelKind::ALL {
            let half = k.build_with_output(&cfg, OutputResolution::Half).unwrap();
            assert_eq!(half, k.build(&cfg).unwrap(), "{}", k.name());
            let full = k.build_with_output(&cfg, OutputResolution::Full);
            match k {
                ModelKind::WNetS | ModelKind::WNetNS | ModelKind::WNetSDP => {
                    let g = full.unwrap();
                    assert!(g.parameter_count() > half.parameter_count(), "{}", k.name());
                    let r = k.reference_params_m().unwrap();
                    let p = g.parameter_count() as f64 / 1e6;
                    assert!((p - r).abs() <= 0.1 * r, "{}: {p:.3}M", k.name());
                }
                _ => {
                    let e = full.unwrap_err().to_string();
                    assert!(e.contains(k.name()) && e.contains("full-resolution"), "{e}");
                }
            }
        }
    }

    #[test]
    fn weight_files_carry_the_output_resolution() {
        use crate::nn::weights::{self, Precision, META_OUTPUT_RESOLUTION};
        let cfg = ModelConfig {
            widths: Some(vec![4, 4, 8, 8, 8]),
            seed: 3,
        };
        let kind = ModelKind::WNetS;
        let full = kind
            .build_with_output(&cfg, OutputResolution::Full)
            .unwrap();
        let mut meta = weights::model_metadata(kind.name(), &[4, 4, 8, 8, 8]);
        meta.insert(META_OUTPUT_RESOLUTION.into(), "full".into());
        let bytes = weights::to_bytes(&full, &meta, Precision::F32).unwrap();
        let origin = Path::new("w.safetensors");
        let (k, loaded) = load_model_bytes(&bytes, origin, None).unwrap();
        assert_eq!((k, &loaded), (kind, &full));
        // Without the key the file is read as the seed's graph, whose tensors differ.
        meta.remove(META_OUTPUT_RESOLUTION);
        let bytes = weights::to_bytes(&full, &meta, Precision::F32).unwrap();
        assert!(load_model_bytes(&bytes, origin, None).is_err());
        meta.insert(META_OUTPUT_RESOLUTION.into(), "quarter".into());
        let bytes = weights::to_bytes(&full, &meta, Precision::F32).unwrap();
        let e = load_model_bytes(&bytes, origin, None)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains(META_OUTPUT_RESOLUTION) && e.contains("quarter"),
            "{e}"
        );
        // A UNet file asking for a full-resolution output names the model.
        let unet = ModelKind::UNetS.build(&cfg).unwrap();
        let mut meta = weights::model_metadata("unet-s", &[4, 4, 8, 8, 8]);
        meta.insert(META_OUTPUT_RESOLUTION.into(), "full".into());
        let bytes = weights::to_bytes(&unet, &meta, Precision::F32).unwrap();
        let e = load_model_bytes(&bytes, origin, None)
            .unwrap_err()
            .to_string();
        assert!(e.contains("unet-s"), "{e}");
    }

    #[test]
    fn builds_are_seeded() {
        let a = ModelKind::UNetS.build(&ModelConfig::seeded(5)).unwrap();
        let b = ModelKind::UNetS.build(&ModelConfig::seeded(5)).unwrap();
        let c = ModelKind::UNetS.build(&ModelConfig::seeded(6)).unwrap();
        assert_eq!(a, b);
        assert_ne!(a, c);
    }

    #[test]
    fn shapes_at_even_and_odd_sizes() {
        for k in ModelKind::ALL {
            let g = k.build(&ModelConfig::seeded(3)).unwrap();
            let odd = (k.min_size() + 1) | 1;
            for (h, w) in [(48, 64), (40, 56), (odd, odd + 6)] {
                let shapes: Vec<Shape> = k.input_channels().iter().map(|&c| [2, c, h, w]).collect();
                k.check_inputs(&shapes).unwrap();
                let out = g.infer_shapes(&shapes).unwrap();
                assert_eq!(
                    out[g.outputs[0]],
                    k.output_shape(2, h, w),
                    "{} {h}×{w}",
                    k.name()
                );
                let folded = g.fold_for_inference().unwrap();
                let out = folded.infer_shapes(&shapes).unwrap();
                assert_eq!(out[folded.outputs[0]], k.output_shape(2, h, w));
            }
        }
    }

    #[test]
    fn bad_inputs_are_named() {
        let k = ModelKind::WNetS;
        let e = k
            .check_inputs(&[[1, 1, 12, 64], [1, 3, 12, 64]])
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("too small") && e.contains("thermal") && e.contains("16"),
            "{e}"
        );
        let e = k
            .check_inputs(&[[1, 3, 32, 32], [1, 1, 32, 32]])
            .unwrap_err()
            .to_string();
        assert!(e.contains("'thermal' must have 1 channel"), "{e}");
        let e = k.check_inputs(&[[1, 1, 32, 32]]).unwrap_err().to_string();
        assert!(e.contains("takes 2 input"), "{e}");
        let e = k
            .check_inputs(&[[1, 1, 32, 32], [1, 3, 32, 48]])
            .unwrap_err()
            .to_string();
        assert!(e.contains("share batch and size"), "{e}");
        let e = ModelKind::ToolNetC
            .build(&ModelConfig {
                widths: Some(vec![8, 8]),
                seed: 0,
            })
            .unwrap_err()
            .to_string();
        assert!(e.contains("4 positive"), "{e}");
    }

    #[test]
    fn training_form_has_separate_bn_and_dropout() {
        let g = ModelKind::ToolNetC.build(&ModelConfig::seeded(0)).unwrap();
        let count = |f: fn(&Op) -> bool| g.nodes.iter().filter(|n| f(&n.op)).count();
        assert_eq!(count(|o| matches!(o, Op::BatchNorm(_))), 4);
        assert_eq!(count(|o| matches!(o, Op::Dropout { .. })), 1);
        assert_eq!(count(|o| matches!(o, Op::Affine { .. })), 1);
        let folded = g.fold_for_inference().unwrap();
        assert!(folded.nodes.iter().all(|n| !matches!(
            n.op,
            Op::BatchNorm(_) | Op::Dropout { .. } | Op::Activation(_)
        )));
        let names: std::collections::HashSet<&str> =
            g.nodes.iter().map(|n| n.name.as_str()).collect();
        assert_eq!(names.len(), g.nodes.len(), "node names are unique");
    }
}
