//! Default weights compiled into the binary from `assets/models/` (regeneration commands in
//! `docs/training.md`), so `fusionseg demo` needs no files and no network.

use crate::error::{Error, Result};
use crate::nn::graph::Graph;
use crate::nn::models::{load_model_bytes, ModelKind};
use std::path::Path;

/// `(model, asset path, bytes)` of every embedded weight file; the seed-001 models in the
/// order the demo's Table 5.1 lists them.
const EMBEDDED: [(ModelKind, &str, &[u8]); 10] = [
    (
        ModelKind::ToolNetC,
        "assets/models/toolnet-c.safetensors",
        include_bytes!("../../assets/models/toolnet-c.safetensors"),
    ),
    (
        ModelKind::WNetS,
        "assets/models/wnet-s.safetensors",
        include_bytes!("../../assets/models/wnet-s.safetensors"),
    ),
    (
        ModelKind::UNetS4,
        "assets/models/unet-s4.safetensors",
        include_bytes!("../../assets/models/unet-s4.safetensors"),
    ),
    (
        ModelKind::UNetS,
        "assets/models/unet-s.safetensors",
        include_bytes!("../../assets/models/unet-s.safetensors"),
    ),
    (
        ModelKind::UNetS3,
        "assets/models/unet-s3.safetensors",
        include_bytes!("../../assets/models/unet-s3.safetensors"),
    ),
    (
        ModelKind::WNetS2L,
        "assets/models/wnet-s2l.safetensors",
        include_bytes!("../../assets/models/wnet-s2l.safetensors"),
    ),
    (
        ModelKind::WNetMLP,
        "assets/models/wnet-mlp.safetensors",
        include_bytes!("../../assets/models/wnet-mlp.safetensors"),
    ),
    (
        ModelKind::WNetCMX,
        "assets/models/wnet-cmx.safetensors",
        include_bytes!("../../assets/models/wnet-cmx.safetensors"),
    ),
    (
        ModelKind::WNetCX,
        "assets/models/wnet-cx.safetensors",
        include_bytes!("../../assets/models/wnet-cx.safetensors"),
    ),
    (
        ModelKind::LNSegOri,
        "assets/models/lnseg-ori.safetensors",
        include_bytes!("../../assets/models/lnseg-ori.safetensors"),
    ),
];

/// The models that ship with default weights.
pub fn available() -> Vec<ModelKind> {
    EMBEDDED.iter().map(|(k, _, _)| *k).collect()
}

/// The graph of `kind` with its embedded default weights.
pub fn load(kind: ModelKind) -> Result<Graph> {
    let (_, path, bytes) = EMBEDDED
        .iter()
        .find(|(k, _, _)| *k == kind)
        .ok_or_else(|| Error::Invalid(format!("no default weights are embedded for {kind}")))?;
    Ok(load_model_bytes(bytes, Path::new(path), Some(kind))?.1)
}
