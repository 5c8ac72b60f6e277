//! The instrument segmentation methods of seed 000 Tables I–II behind one interface: an RGB
//! frame in, the `[1, 2, ⌈h/2⌉, ⌈w/2⌉]`-sized confidence map out (channel 1 = instrument).
//! ToolNet-C (with DCGAN or FCAE features) and ToolNet-H run as compiled graphs on a backend;
//! the GBDT computes its hand-crafted features and trees on the CPU, its Gabor filtering on the
//! GPU when a context is given. `track --weights` and the demo load them the same way. On a
//! GPU, a CNN's map can stay where its plan leaves it ([`Compiled::device_map`]).

use crate::backend::gpu::{GpuBackend, GpuContext, GpuPlan};
use crate::backend::{Backend, Plan};
use crate::error::{Error, Result};
use crate::gbdt::gpu::GpuGabor;
use crate::gbdt::GbdtModel;
use crate::nn::graph::Graph;
use crate::nn::models::{load_model_bytes, ModelKind, OutputKind};
use crate::tensor::Tensor;
use crate::tracking::device_map::DeviceMap;
use std::path::Path;

/// A segmentation method with its weights.
#[derive(Clone, Debug)]
pub enum Segmenter {
    /// A CNN (ToolNet-C or ToolNet-H) in its graph form.
    Cnn {
        /// Architecture.
        kind: ModelKind,
        /// Graph with weights.
        graph: Graph,
    },
    /// The GBDT baseline [10].
    Gbdt(GbdtModel),
}

/// The instrument segmentation models `track` and the demo accept.
const CNNS: [ModelKind; 2] = [ModelKind::ToolNetC, ModelKind::ToolNetH];

impl Segmenter {
    /// Parses a weight file's bytes: a GBDT model file (JSON, from `fusionseg train gbdt`) or
    /// ToolNet-C / ToolNet-H safetensors (ToolNet-C when the metadata names no model, e.g. a
    /// PyTorch export). `origin` names the file in errors.
    pub fn from_bytes(bytes: &[u8], origin: &Path) -> Result<Self> {
        if bytes.first() == Some(&b'{') {
            return GbdtModel::from_bytes(bytes)
                .map(Segmenter::Gbdt)
                .map_err(|m| Error::format(origin, m));
        }
        let meta = crate::nn::weights::metadata_from_bytes(bytes)
            .map_err(|e| Error::format(origin, e.to_string()))?;
        let expect =
            (!meta.contains_key(crate::nn::weights::META_MODEL)).then_some(ModelKind::ToolNetC);
        let (kind, graph) = load_model_bytes(bytes, origin, expect).map_err(|e| match e {
            Error::Weights(mut list) => {
                list.insert(0, format!("in {}:", origin.display()));
                Error::Weights(list)
            }
            Error::Invalid(msg) => Error::format(origin, msg),
            other => other,
        })?;
        if !CNNS.contains(&kind) {
            return Err(Error::format(
                origin,
                format!(
                    "not an instrument segmentation model (toolnet-c, toolnet-h or a GBDT model file), but {kind}"
                ),
            ));
        }
        Ok(Segmenter::Cnn { kind, graph })
    }

    /// Reads a weight file (see [`Segmenter::from_bytes`]).
    pub fn load(path: &Path) -> Result<Self> {
        let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
        Self::from_bytes(&bytes, path)
    }

    /// Prepares the method for `width × height` frames: CNNs compiled on `backend`, the GBDT's
    /// Gabor filtering on `gpu` when given.
    pub fn compile(
        &self,
        backend: &dyn Backend,
        gpu: Option<&GpuContext>,
        width: usize,
        height: usize,
    ) -> Result<Compiled> {
        Ok(match self {
            Segmenter::Cnn { kind, graph } => Compiled::Cnn {
                kind: *kind,
                plan: backend.compile(graph, &[[1, 3, height, width]])?,
            },
            Segmenter::Gbdt(model) => Compiled::Gbdt {
                model: Box::new(model.clone()),
                gabor: match gpu {
                    Some(ctx) => Some(GpuGabor::new(ctx.clone(), &model.features.gabor.kernels())?),
                    None => None,
                },
            },
        })
    }

    /// [`Segmenter::compile`] on the GPU of `ctx`: CNNs become [`GpuPlan`]s whose map the
    /// tracker can score in place ([`Compiled::device_map`]).
    pub fn compile_gpu(&self, ctx: &GpuContext, width: usize, height: usize) -> Result<Compiled> {
        let backend = GpuBackend::from_context(ctx.clone());
        match self {
            Segmenter::Cnn { kind, graph } => Ok(Compiled::GpuCnn {
                kind: *kind,
                plan: backend.compile_gpu(graph, &[[1, 3, height, width]])?,
            }),
            Segmenter::Gbdt(_) => self.compile(&backend, Some(ctx), width, height),
        }
    }
}

/// A [`Segmenter`] ready for one frame size.
pub enum Compiled {
    /// A compiled CNN.
    Cnn {
        /// Architecture (how its output becomes a confidence).
        kind: ModelKind,
        /// Backend plan.
        plan: Box<dyn Plan>,
    },
    /// A CNN compiled for the GPU, its map left in the plan's output buffer.
    GpuCnn {
        /// Architecture.
        kind: ModelKind,
        /// GPU plan.
        plan: GpuPlan,
    },
    /// The GBDT, with the GPU Gabor filter when one is used.
    Gbdt {
        /// Model.
        model: Box<GbdtModel>,
        /// GPU Gabor filtering.
        gabor: Option<GpuGabor>,
    },
}

impl Compiled {
    /// The two-channel confidence map of `[1, 3, h, w]` RGB in [0, 255].
    pub fn run(&mut self, rgb: &Tensor) -> Result<Tensor> {
        match self {
            Compiled::Cnn { kind, plan } => {
                let out = plan.run(&[rgb])?.into_iter().next().ok_or_else(|| {
                    Error::Invalid(format!("{kind}: the compiled plan has no output"))
                })?;
                Ok(kind.confidence(out))
            }
            Compiled::GpuCnn { kind, plan } => {
                let out = plan.run(&[rgb])?.into_iter().next().ok_or_else(|| {
                    Error::Invalid(format!("{kind}: the compiled plan has no output"))
                })?;
                Ok(kind.confidence(out))
            }
            Compiled::Gbdt { model, gabor } => match gabor {
                Some(g) => model.confidence_with(rgb, |grey, w, h| g.filter(grey, w, h)),
                None => model.confidence(rgb),
            },
        }
    }

    /// Whether the method leaves its map on the GPU ([`Compiled::device_map`]): a GPU-compiled
    /// CNN whose output is already the confidence (a softmax).
    pub fn keeps_map_on_gpu(&self) -> bool {
        matches!(self, Compiled::GpuCnn { kind, .. } if kind.output_kind() == OutputKind::Softmax)
    }

    /// The map of `rgb` left on the GPU (nothing runs yet: the tracker records the forward pass
    /// with its likelihoods); an error unless [`Compiled::keeps_map_on_gpu`].
    pub fn device_map<'a>(&'a self, rgb: &'a Tensor) -> Result<DeviceMap<'a>> {
        match self {
            Compiled::GpuCnn { plan, .. } if self.keeps_map_on_gpu() => DeviceMap::new(plan, rgb),
            _ => Err(Error::Invalid(
                "this segmentation method does not leave a confidence map on the GPU".into(),
            )),
        }
    }
}
