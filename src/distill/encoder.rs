//! The image encoder `f_e : [0, 1]^{3×H×W} → ℝ^N` of seed 001 eq. (3.13): a segmentation
//! network cut at its encoder's deepest level (the bottleneck), run by the engine's backend,
//! and global-average pooled over the spatial positions on the host, so `N` is the bottleneck
//! width (256 for the WNet-S / UNet-S family at default widths).
//!
//! The seed used a 512-d Cityscapes transformer encoder we cannot fetch; the encoders offered
//! here are our own: the embedded default weights of WNet-S (its RGB encoder `enc_rgb`),
//! UNet-S3 (`enc`, RGB) or UNet-S (`enc`, thermal: images are converted to luma), or any
//! safetensors file of a known model (`fusionseg train …`, `weights init`, or converted). A
//! converted GMNet checkpoint embeds with its RGB ResNet-18/34 (512-d at `layer4`), an RTFNet
//! one with its thermal ResNet-18; CMX and SA-Gate fuse inside their encoders and are refused.

use crate::align::raster::Raster;
use crate::backend::{Backend, Plan};
use crate::detect::rgbt_input::{raster_tensor, resized};
use crate::error::{Error, Result};
use crate::nn::graph::{Graph, NodeId, Op, ResizeMode};
use crate::nn::models::{load_model, ModelKind};
use std::path::{Path, PathBuf};

/// Where the encoder's weights come from.
#[derive(Clone, Debug, PartialEq)]
pub enum EncoderSource {
    /// The default weights compiled into the binary (`assets/models/`).
    Embedded(ModelKind),
    /// A safetensors weight file of a known model.
    File(PathBuf),
}

impl EncoderSource {
    /// Parses `--encoder`: a model name with embedded weights, or a path to a weight file.
    pub fn parse(s: &str) -> Result<Self> {
        let path = Path::new(s);
        if path.extension().is_some_and(|e| e == "safetensors") || path.exists() {
            return Ok(EncoderSource::File(path.to_path_buf()));
        }
        let kind = ModelKind::parse(s).map_err(|e| {
            Error::Invalid(format!(
                "--encoder '{s}': neither a weight file nor a model name ({e})"
            ))
        })?;
        if !crate::demo::embedded::available().contains(&kind) {
            let names: Vec<&str> = crate::demo::embedded::available()
                .iter()
                .map(|k| k.name())
                .collect();
            return Err(Error::Invalid(format!(
                "--encoder {kind}: no default weights are embedded for it (embedded: {}); give a .safetensors file",
                names.join(", ")
            )));
        }
        Ok(EncoderSource::Embedded(kind))
    }

    /// A short description for the selection file.
    pub fn describe(&self) -> String {
        match self {
            EncoderSource::Embedded(k) => format!("embedded:{}", k.name()),
            EncoderSource::File(p) => format!("file:{}", p.display()),
        }
    }
}

/// Where a model's image encoder ends.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Bottleneck {
    /// The deepest level of the encoder whose nodes are named `{prefix}.{level}.…`.
    Levels(&'static str),
    /// The last node of a torchvision-named ResNet encoder, `{prefix}layer4…`.
    ResNet(&'static str),
}

/// The encoder a model embeds with; `None` for the families whose encoders fuse RGB and
/// thermal inside, so that no encoder reads one image alone.
fn bottleneck(kind: ModelKind) -> Option<Bottleneck> {
    use Bottleneck::{Levels, ResNet};
    match kind {
        ModelKind::WNetS | ModelKind::WNetNS | ModelKind::WNetSDP | ModelKind::WNetS2L => {
            Some(Levels("enc_rgb"))
        }
        // WNet-MLP fuses by addition after the encoders, which stay stand-alone.
        ModelKind::WNetMLP => Some(Levels("enc_rgb")),
        ModelKind::UNetS | ModelKind::UNetS3 | ModelKind::UNetS4 => Some(Levels("enc")),
        ModelKind::LNSegS | ModelKind::LNSegS3 | ModelKind::LNSegS4 | ModelKind::LNSegOri => {
            Some(Levels("enc"))
        }
        ModelKind::ToolNetC => Some(Levels("extractor")),
        ModelKind::ToolNetH => Some(Levels("stages")),
        // GMNet fuses in its decoder: the RGB ResNet-18/34 stands alone.
        ModelKind::GMNet18 | ModelKind::GMNet18SingleLoss | ModelKind::GMNet34 => {
            Some(ResNet("encoder_rgb_"))
        }
        // RTFNet adds thermal into its RGB encoder; its thermal ResNet-18 stands alone (images
        // are converted to luma).
        ModelKind::RTFNet18 => Some(ResNet("encoder_thermal_")),
        // Fusion inside the encoders (FRM, SA-Gates): every stream reads both images.
        ModelKind::CmxB0
        | ModelKind::CmxB2
        | ModelKind::WNetCMX
        | ModelKind::WNetCX
        | ModelKind::SAGate18
        | ModelKind::SAGate18SingleLoss
        | ModelKind::SAGate34 => None,
    }
}

/// The last node of the deepest level `{prefix}.{l}.…` of `graph`.
fn bottleneck_node(graph: &Graph, prefix: &str) -> Option<NodeId> {
    let level = |name: &str| -> Option<usize> {
        let rest = name.strip_prefix(prefix)?.strip_prefix('.')?;
        rest.split('.').next()?.parse().ok()
    };
    let deepest = graph.nodes.iter().filter_map(|n| level(&n.name)).max()?;
    graph
        .nodes
        .iter()
        .rposition(|n| level(&n.name) == Some(deepest))
}

/// The sub-graph computing `target` from the inputs it depends on (other inputs and every
/// node it does not need are dropped; node order and names are kept).
pub fn subgraph_to(graph: &Graph, target: NodeId) -> Graph {
    let mut needed = vec![false; graph.nodes.len()];
    needed[target] = true;
    for id in (0..=target).rev() {
        if needed[id] {
            for &i in &graph.nodes[id].inputs {
                needed[i] = true;
            }
        }
    }
    let mut remap = vec![usize::MAX; graph.nodes.len()];
    let mut out = Graph::new();
    for (id, node) in graph.nodes.iter().enumerate().take(target + 1) {
        if !needed[id] {
            continue;
        }
        let inputs = node.inputs.iter().map(|&i| remap[i]).collect();
        remap[id] = out.push(&node.name, node.op.clone(), inputs);
        if matches!(node.op, Op::Input { .. }) {
            out.inputs.push(remap[id]);
        }
    }
    out.output(remap[target]);
    out
}

/// The encoder of a segmentation model: `kind`'s graph cut at its bottleneck.
pub fn encoder_graph(kind: ModelKind, graph: &Graph) -> Result<Graph> {
    let target = match bottleneck(kind) {
        Some(Bottleneck::Levels(prefix)) => bottleneck_node(graph, prefix).ok_or_else(|| {
            Error::Invalid(format!(
                "{kind}: the graph has no encoder nodes named '{prefix}.<level>.…'"
            ))
        })?,
        Some(Bottleneck::ResNet(prefix)) => {
            let last = format!("{prefix}layer4");
            graph
                .nodes
                .iter()
                .rposition(|n| n.name.starts_with(&last))
                .ok_or_else(|| {
                    Error::Invalid(format!("{kind}: the graph has no nodes named '{last}…'"))
                })?
        }
        None => {
            return Err(Error::Invalid(format!(
                "{kind}: its encoders fuse RGB and thermal inside, so no encoder reads one image \
                 alone; use a UNet, LNSeg, WNet-S/NS/S-DP/S2L/MLP, RTFNet18, GMNet or ToolNet model"
            )))
        }
    };
    Ok(subgraph_to(graph, target))
}

/// A compiled encoder for images resized to one size.
pub struct Encoder {
    kind: ModelKind,
    plan: Box<dyn Plan>,
    channels: usize,
    size: (usize, usize),
    dim: usize,
}

impl Encoder {
    /// Loads the model of `source`, cuts it at the bottleneck and compiles it with `backend`
    /// for images resized to `size` = `(width, height)`.
    pub fn new(
        source: &EncoderSource,
        backend: &dyn Backend,
        size: (usize, usize),
    ) -> Result<Self> {
        let (kind, graph) = match source {
            EncoderSource::Embedded(k) => (*k, crate::demo::embedded::load(*k)?),
            EncoderSource::File(p) => load_model(p, None)?,
        };
        if size.0 < kind.min_size() || size.1 < kind.min_size() {
            return Err(Error::Invalid(format!(
                "--size {}x{}: {kind} needs at least {}×{}",
                size.0,
                size.1,
                kind.min_size(),
                kind.min_size()
            )));
        }
        let enc = encoder_graph(kind, &graph)?;
        let channels = match enc.nodes[enc.inputs[0]].op {
            Op::Input { channels } => channels,
            _ => unreachable!("graph inputs are Input nodes"),
        };
        if channels != 1 && channels != 3 {
            return Err(Error::Invalid(format!(
                "--encoder {}: its encoder takes {channels} channels; distillation embeds RGB (or grey) images, so use an RGB (wnet-*, unet-s3, lnseg-s3, toolnet-c) or thermal (unet-s, lnseg-s) model",
                source.describe()
            )));
        }
        let plan = backend.compile(&enc, &[[1, channels, size.1, size.0]])?;
        let dim = plan.output_shapes()[0][1];
        Ok(Encoder {
            kind,
            plan,
            channels,
            size,
            dim,
        })
    }

    /// The model the encoder was cut from.
    pub fn kind(&self) -> ModelKind {
        self.kind
    }

    /// The embedding dimension `N`.
    pub fn dim(&self) -> usize {
        self.dim
    }

    /// The embedding of a decoded image (RGB or grey, values in [0, 1]); `origin` names it in
    /// errors.
    pub fn embed_raster(&mut self, image: &Raster, origin: &Path) -> Result<Vec<f32>> {
        let converted = match (image.channels, self.channels) {
            (c, want) if c == want => image.clone(),
            (1, 3) => Raster {
                width: image.width,
                height: image.height,
                channels: 3,
                data: image.data.iter().flat_map(|&v| [v, v, v]).collect(),
            },
            (_, 1) => image.to_gray().to_raster(),
            (c, want) => {
                return Err(Error::Image {
                    path: origin.to_path_buf(),
                    msg: format!("{c} channel(s); the encoder takes {want}"),
                })
            }
        };
        let x = resized(
            raster_tensor(&converted, self.kind.input_max()),
            ResizeMode::Bilinear,
            self.size,
        )?;
        let y = self.plan.run(&[&x])?.remove(0);
        let plane = y.h() * y.w();
        let v: Vec<f32> = (0..y.c())
            .map(|c| y.plane(0, c).iter().map(|&a| a as f64).sum::<f64>() as f32 / plane as f32)
            .collect();
        if let Some(i) = v.iter().position(|a| !a.is_finite()) {
            return Err(Error::Invalid(format!(
                "{}: the embedding has a non-finite value ({}) at component {i}",
                origin.display(),
                v[i]
            )));
        }
        Ok(v)
    }

    /// The embedding of the image file `path` (eq. (3.13)).
    pub fn embed_file(&mut self, path: &Path) -> Result<Vec<f32>> {
        let image = Raster::load(path)?;
        self.embed_raster(&image, path)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::models::ModelConfig;

    #[test]
    fn every_model_has_a_single_input_encoder_or_says_why_not() {
        for kind in ModelKind::ALL {
            let g = kind.build(&ModelConfig::seeded(0)).unwrap();
            match encoder_graph(kind, &g) {
                Ok(enc) => assert_eq!(enc.inputs.len(), 1, "{kind}: the encoder reads one image"),
                Err(e) => {
                    assert!(bottleneck(kind).is_none(), "{kind}: {e}");
                    assert!(e.to_string().contains(kind.name()), "{e}");
                }
            }
        }
    }
}
