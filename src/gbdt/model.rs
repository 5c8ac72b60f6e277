//! The GBDT segmenter (seed 000's baseline [10]): per-pixel features → boosted trees → the
//! foreground confidence map, and its model file.
//!
//! The map is `[1, 2, ⌈h/2⌉, ⌈w/2⌉]` like ToolNet-C's softmax output (channel 0 background,
//! channel 1 the instrument), so `track --confidence`, `eval seg` and the particle filter read it
//! as they read the CNN's.
//!
//! Model file (`.json`, written atomically):
//! `{"format": "fusionseg-gbdt", "version": 1, "loss": "exponential", "features": {FeatureSpec},
//! "feature_names": [...], "config": {BoostConfig}, "ensemble": {init, learning_rate, trees:
//! [{feature, threshold, left, right, value}]}, "training": {...}}`. Loading checks the format
//! tag, the version, that the feature names are those the spec computes, every tree's structure
//! and that every number is finite; every error names the file.

use super::boost::{self, BoostConfig, Ensemble};
use super::features::{extract, extract_with, FeatureSpec, PixelFeatures};
use crate::backend::cpu::ops;
use crate::error::{Error, Result};
use crate::nn::graph::ResizeMode;
use crate::tensor::Tensor;
use std::path::Path;

/// `format` tag of GBDT model files.
pub const FORMAT: &str = "fusionseg-gbdt";
/// Version of the model file layout.
pub const VERSION: u32 = 1;

/// A trained GBDT segmenter.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct GbdtModel {
    /// The features it reads.
    pub features: FeatureSpec,
    /// The settings it was trained with.
    pub config: BoostConfig,
    /// The trees.
    pub ensemble: Ensemble,
    /// How it was trained (data, command, scores); free-form.
    #[serde(default)]
    pub training: serde_json::Value,
}

#[derive(serde::Serialize, serde::Deserialize)]
struct ModelFile {
    format: String,
    version: u32,
    loss: String,
    feature_names: Vec<String>,
    #[serde(flatten)]
    model: GbdtModel,
}

/// Training pixels of labelled frames: the features of every pixel and its label (the mask
/// resized by nearest neighbour to the feature image, as ToolNet-C's loss resizes it).
pub fn training_pixels(
    spec: &FeatureSpec,
    frames: &[(Tensor, Tensor)],
) -> Result<(Vec<Vec<f32>>, Vec<bool>)> {
    let mut columns: Vec<Vec<f32>> = vec![Vec::new(); spec.len()];
    let mut labels = Vec::new();
    for (i, (rgb, mask)) in frames.iter().enumerate() {
        let f = extract(spec, rgb)?;
        if mask.c() != 1 || mask.n() != 1 || mask.h() != rgb.h() || mask.w() != rgb.w() {
            return Err(Error::Shape(format!(
                "GBDT training frame {i}: mask {:?} does not match image {:?}",
                mask.shape(),
                rgb.shape()
            )));
        }
        let m = ops::resize(mask, ResizeMode::Nearest, f.height, f.width)?;
        labels.extend(m.data().iter().map(|&v| v > 0.5));
        for (c, col) in columns.iter_mut().zip(f.columns) {
            c.extend(col);
        }
    }
    Ok((columns, labels))
}

impl GbdtModel {
    /// Trains on labelled frames (`[1, 3, h, w]` RGB in [0, 255], `[1, 1, h, w]` masks in {0, 1}).
    pub fn train(spec: FeatureSpec, cfg: BoostConfig, frames: &[(Tensor, Tensor)]) -> Result<Self> {
        if frames.is_empty() {
            return Err(Error::Invalid("GBDT: no training frames".into()));
        }
        let (columns, labels) = training_pixels(&spec, frames)?;
        let ensemble = boost::fit(&columns, &labels, &cfg)?;
        Ok(Self {
            features: spec,
            config: cfg,
            ensemble,
            training: serde_json::Value::Null,
        })
    }

    /// The `[1, 2, ⌈h/2⌉, ⌈w/2⌉]` confidence map of `[1, 3, h, w]` RGB in [0, 255].
    pub fn confidence(&self, rgb: &Tensor) -> Result<Tensor> {
        self.map(&extract(&self.features, rgb)?)
    }

    /// [`GbdtModel::confidence`] with the Gabor responses from `gabor` (e.g. the GPU kernel).
    pub fn confidence_with(
        &self,
        rgb: &Tensor,
        gabor: impl FnOnce(&[f32], usize, usize) -> Result<Vec<Vec<f32>>>,
    ) -> Result<Tensor> {
        self.map(&extract_with(&self.features, rgb, gabor)?)
    }

    /// The two-channel map of already extracted features.
    pub fn map(&self, f: &PixelFeatures) -> Result<Tensor> {
        if f.columns.len() != self.features.len() {
            return Err(Error::Shape(format!(
                "GBDT: {} feature columns for a model of {}",
                f.columns.len(),
                self.features.len()
            )));
        }
        let p = self.ensemble.probabilities(&f.columns);
        let mut data: Vec<f32> = p.iter().map(|v| 1.0 - v).collect();
        data.extend(p);
        Tensor::new([1, 2, f.height, f.width], data)
    }

    /// Writes the model file atomically.
    pub fn save(&self, path: &Path) -> Result<()> {
        let file = ModelFile {
            format: FORMAT.into(),
            version: VERSION,
            loss: "exponential".into(),
            feature_names: self.features.names(),
            model: self.clone(),
        };
        let text = serde_json::to_string(&file).map_err(|e| Error::format(path, e.to_string()))?;
        crate::io::write_atomic(path, text.as_bytes())
    }

    /// Reads and checks a model file.
    pub fn load(path: &Path) -> Result<Self> {
        let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
        Self::from_bytes(&bytes).map_err(|msg| Error::format(path, msg))
    }

    /// Parses and checks the bytes of a model file; the error says what is wrong.
    pub fn from_bytes(bytes: &[u8]) -> std::result::Result<Self, String> {
        let value: serde_json::Value = serde_json::from_slice(bytes).map_err(|e| {
            if e.is_eof() {
                format!("GBDT model file is truncated ({e})")
            } else {
                format!("not a GBDT model file: not JSON ({e})")
            }
        })?;
        match value.get("format").and_then(|v| v.as_str()) {
            Some(FORMAT) => {}
            Some(other) => {
                return Err(format!(
                    "not a GBDT model file: format is '{other}', expected '{FORMAT}'"
                ))
            }
            None => {
                return Err(format!(
                    "not a GBDT model file: no \"format\": \"{FORMAT}\" field"
                ))
            }
        }
        let file: ModelFile =
            serde_json::from_value(value).map_err(|e| format!("malformed GBDT model file: {e}"))?;
        if file.version != VERSION {
            return Err(format!(
                "GBDT model file version {} is not supported (this build reads {VERSION})",
                file.version
            ));
        }
        if file.loss != "exponential" {
            return Err(format!(
                "GBDT loss '{}' is not supported (exponential)",
                file.loss
            ));
        }
        let m = file.model;
        m.features
            .gabor
            .validate()
            .map_err(|e| format!("bad feature definition: {e}"))?;
        if file.feature_names != m.features.names() {
            return Err(format!(
                "feature names {:?}… do not match the feature definition's {:?}…",
                file.feature_names.iter().take(8).collect::<Vec<_>>(),
                m.features.names().iter().take(8).collect::<Vec<_>>()
            ));
        }
        let e = &m.ensemble;
        if !e.init.is_finite() || !e.learning_rate.is_finite() || e.learning_rate <= 0.0 {
            return Err(format!(
                "non-finite or invalid init {} / learning rate {}",
                e.init, e.learning_rate
            ));
        }
        if e.trees.is_empty() {
            return Err("the ensemble has no trees".into());
        }
        for (i, t) in e.trees.iter().enumerate() {
            t.check(m.features.len())
                .map_err(|msg| format!("tree {i} {msg}"))?;
        }
        Ok(m)
    }
}
