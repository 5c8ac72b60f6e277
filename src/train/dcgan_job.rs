//! `fusionseg train dcgan`: load the unlabelled frames, build G and D around ToolNet-C's
//! extractor, run [`super::dcgan::train`] with per-epoch checkpoints and sample grids, and
//! write both networks as one weight file (the combined form of
//! [`crate::nn::models::dcgan::combine`]) whose `extractor.*` tensors `train segmentor` moves
//! into ToolNet-C.
//!
//! Checkpoint: one safetensors file with both networks' `state_dict`s (the combined form), the
//! two Adam states (`optim.g.m.<name>`, `optim.g.v.…`, `optim.d.m.…`, `optim.d.v.…`) and, in
//! the [`META_KEY`] metadata entry, the configuration, the optimiser steps and the per-epoch
//! rows; `--resume` continues from it exactly.

use super::checkpoint::{load_state_dict, read_safetensors};
use super::commands::{JobOutput, JobReport, META_TRAINING};
use super::dcgan::{self, DcganConfig, GanIo, GanState};
use super::optim::Optimizer;
use super::sources::{self, Source};
use super::toolnet;
use crate::error::{Error, Result};
use crate::nn::graph::Graph;
use crate::nn::models::dcgan as model;
use crate::nn::models::{ModelConfig, ModelKind};
use crate::nn::weights::{self, NamedTensor, Precision};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// Metadata `model` value of DCGAN weight files.
pub const DCGAN_MODEL: &str = "dcgan-toolnet-c";
/// Metadata key of the noise length.
pub const META_Z_DIM: &str = "z_dim";
/// Metadata key of the frame size `WIDTHxHEIGHT` the networks are built for.
pub const META_SIZE: &str = "size";
/// Metadata key of a DCGAN checkpoint's progress record.
pub const META_KEY: &str = "fusionseg.dcgan_checkpoint";

/// Options of the DCGAN job.
#[derive(Clone, Debug)]
pub struct DcganJob {
    /// Data.
    pub source: Source,
    /// Unlabelled frames used.
    pub frames: usize,
    /// Frame size `(width, height)`.
    pub size: (usize, usize),
    /// ToolNet-C extractor widths (the first four layers of D).
    pub widths: Vec<usize>,
    /// Run settings.
    pub config: DcganConfig,
    /// Sample-grid prefix (default: beside the output, `<stem>.samples`).
    pub samples: Option<PathBuf>,
}

/// Fresh G and D for `widths`, `z_dim` and an `(w, h)` frame; D's extractor is ToolNet-C's
/// initialisation for `seed`.
pub fn networks(
    widths: &[usize],
    z_dim: usize,
    size: (usize, usize),
    seed: u64,
) -> Result<(Graph, Graph)> {
    let (w, h) = size;
    let t = ModelKind::ToolNetC.build(&ModelConfig {
        widths: Some(widths.to_vec()),
        seed,
    })?;
    Ok((
        model::generator(widths, z_dim, h, w, seed)?,
        model::discriminator(&t, h, w, seed)?,
    ))
}

fn optimizer_tensors(prefix: &str, opt: &Optimizer, out: &mut Vec<NamedTensor>) {
    for (part, map) in [("m", &opt.m), ("v", &opt.v)] {
        for (k, v) in map {
            out.push(NamedTensor {
                name: format!("{prefix}.{part}.{k}"),
                shape: vec![v.len()],
                data: v.clone(),
            });
        }
    }
}

/// Writes a resumable DCGAN checkpoint atomically.
pub fn save_checkpoint(path: &Path, st: &GanState, cfg: &DcganConfig) -> Result<()> {
    let mut tensors = weights::named_tensors(&model::combine(&st.disc, &st.gen)?);
    optimizer_tensors("optim.g", &st.opt_g, &mut tensors);
    optimizer_tensors("optim.d", &st.opt_d, &mut tensors);
    let record = serde_json::json!({
        "config": cfg,
        "history": st.history,
        "step_g": st.opt_g.step,
        "step_d": st.opt_d.step,
    });
    let meta = BTreeMap::from([(META_KEY.to_string(), record.to_string())]);
    let bytes = weights::tensors_to_bytes(&tensors, &meta, Precision::F32)?;
    crate::io::write_atomic(path, &bytes)
}

/// Loads a checkpoint written by [`save_checkpoint`] into `st` (built for the same widths,
/// size and z length); errors name the file and what does not match, including a checkpoint
/// of another configuration.
pub fn load_checkpoint(path: &Path, st: &mut GanState, cfg: &DcganConfig) -> Result<()> {
    let (tensors, meta) = read_safetensors(path)?;
    let record = meta.get(META_KEY).ok_or_else(|| {
        Error::format(
            path,
            format!("no '{META_KEY}' metadata: not a DCGAN checkpoint of `fusionseg train dcgan`"),
        )
    })?;
    let record: serde_json::Value = serde_json::from_str(record)
        .map_err(|e| Error::format(path, format!("bad '{META_KEY}' record: {e}")))?;
    let stored: Option<DcganConfig> = serde_json::from_value(record["config"].clone()).ok();
    if stored.as_ref() != Some(cfg) {
        return Err(Error::format(
            path,
            format!(
                "checkpoint was written by a different configuration:\n  checkpoint: {}\n  this run:   {}",
                record["config"],
                serde_json::to_value(cfg).unwrap_or_default()
            ),
        ));
    }
    let history = serde_json::from_value(record["history"].clone())
        .map_err(|e| Error::format(path, format!("bad history in '{META_KEY}': {e}")))?;
    let mut both = model::combine(&st.disc, &st.gen)?;
    load_state_dict(&mut both, &tensors, path)?;
    model::copy_matching(&both, &mut st.gen)?;
    model::copy_matching(&both, &mut st.disc)?;
    for (opt, prefix, step) in [
        (&mut st.opt_g, "optim.g", "step_g"),
        (&mut st.opt_d, "optim.d", "step_d"),
    ] {
        opt.step = record[step].as_u64().unwrap_or(0);
        opt.m.clear();
        opt.v.clear();
        for (k, v) in &tensors {
            if let Some(name) = k.strip_prefix(&format!("{prefix}.m.")) {
                opt.m.insert(name.to_string(), v.clone());
            } else if let Some(name) = k.strip_prefix(&format!("{prefix}.v.")) {
                opt.v.insert(name.to_string(), v.clone());
            }
        }
    }
    st.history = history;
    Ok(())
}

fn stem_with(out: &Path, suffix: &str) -> PathBuf {
    let stem = out
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    out.with_file_name(format!("{stem}{suffix}"))
}

/// Trains the DCGAN (seed 000 eq. (1)) and saves both networks.
pub fn run_dcgan(job: &DcganJob, o: &JobOutput) -> Result<JobReport> {
    let cfg = &job.config;
    let (gen, disc) = networks(&job.widths, cfg.z_dim, job.size, cfg.seed)?;
    let mut st = GanState {
        gen,
        disc,
        opt_g: Optimizer::new(cfg.optimizer),
        opt_d: Optimizer::new(cfg.optimizer),
        history: vec![],
    };
    if let (Some(path), true) = (&o.io.checkpoint, o.io.resume) {
        if path.exists() {
            load_checkpoint(path, &mut st, cfg)?;
        }
    }
    let frames = sources::endoscope_unlabelled(&job.source, job.frames, job.size)?;
    let data = toolnet::unlabelled("unlabelled frames", frames)?;
    let io = GanIo {
        fit: o.io.clone(),
        samples: Some(
            job.samples
                .clone()
                .unwrap_or_else(|| stem_with(&o.out, ".samples")),
        ),
    };
    let save = |s: &GanState| match &o.io.checkpoint {
        Some(p) => save_checkpoint(p, s, cfg),
        None => Ok(()),
    };
    let st = dcgan::train(st, &data, cfg, &io, &save)?;
    let last = st
        .history
        .last()
        .cloned()
        .ok_or_else(|| Error::Invalid("dcgan: no epoch was run".into()))?;
    let mut meta = weights::model_metadata(DCGAN_MODEL, &job.widths);
    meta.insert(META_Z_DIM.into(), cfg.z_dim.to_string());
    meta.insert(META_SIZE.into(), format!("{}x{}", job.size.0, job.size.1));
    let record = serde_json::json!({
        "config": cfg,
        "epochs_done": st.history.len(),
        "last_epoch": last,
        "data": {"source": job.source.describe(), "frames": job.frames, "size": [job.size.0, job.size.1]},
        "command": o.command,
    });
    meta.insert(META_TRAINING.into(), record.to_string());
    weights::save(
        &model::combine(&st.disc, &st.gen)?,
        &o.out,
        &meta,
        o.precision,
    )?;
    let csv = stem_with(&o.out, ".curves.csv");
    crate::io::write_atomic(&csv, dcgan::rows_csv(&st.history).as_bytes())?;
    let mut files = vec![o.out.clone(), csv];
    if let Some(prefix) = &io.samples {
        files.push(dcgan::grid_path(prefix, st.history.len()));
    }
    Ok(JobReport {
        task: "dcgan".into(),
        epochs: st.history.len(),
        best_epoch: st.history.len(),
        best_score: last.d_real - last.d_fake,
        final_train_loss: last.d_loss,
        test: Some(serde_json::json!({
            "d_loss": last.d_loss, "g_loss": last.g_loss,
            "d_real": last.d_real, "d_fake": last.d_fake
        })),
        seconds: st.history.iter().map(|r| r.seconds).sum(),
        files,
    })
}

fn meta_value<'a>(path: &Path, meta: &'a BTreeMap<String, String>, key: &str) -> Result<&'a str> {
    meta.get(key).map(String::as_str).ok_or_else(|| {
        Error::format(
            path,
            format!("DCGAN weight file lacks the '{key}' metadata"),
        )
    })
}

/// Loads a DCGAN weight file written by [`run_dcgan`] in the combined form; returns it and the
/// extractor widths. Errors name the file: not a DCGAN file, bad metadata, missing, misshapen
/// or non-finite tensors.
pub fn load_dcgan(path: &Path) -> Result<(Graph, Vec<usize>)> {
    let meta = weights::read_metadata(path)?;
    if meta.get(weights::META_MODEL).map(String::as_str) != Some(DCGAN_MODEL) {
        return Err(Error::format(
            path,
            format!(
                "not a DCGAN weight file (metadata 'model' is {:?}, should be '{DCGAN_MODEL}'; write one with `fusionseg train dcgan`)",
                meta.get(weights::META_MODEL)
            ),
        ));
    }
    let widths = weights::parse_widths(meta_value(path, &meta, weights::META_WIDTHS)?)
        .map_err(|e| Error::format(path, e.to_string()))?;
    let z_dim: usize = meta_value(path, &meta, META_Z_DIM)?
        .parse()
        .map_err(|e| Error::format(path, format!("bad '{META_Z_DIM}' metadata: {e}")))?;
    let size = meta_value(path, &meta, META_SIZE)?;
    let parsed = size
        .split_once('x')
        .and_then(|(w, h)| Some((w.parse::<usize>().ok()?, h.parse::<usize>().ok()?)))
        .filter(|&(w, h)| w > 0 && h > 0)
        .ok_or_else(|| Error::format(path, format!("bad '{META_SIZE}' metadata {size:?}")))?;
    let (gen, disc) =
        networks(&widths, z_dim, parsed, 0).map_err(|e| Error::format(path, e.to_string()))?;
    let mut both = model::combine(&disc, &gen)?;
    weights::load(&mut both, path)?;
    Ok((both, widths))
}

/// The feature-learning model of a weight file for `train segmentor`: an FCAE, a DCGAN or a
/// trained ToolNet-C (whose frozen 𝔽 a new segmentor then reuses), as the file's metadata
/// says; returns the graph holding `extractor.*` and the widths.
pub fn load_feature_model(path: &Path) -> Result<(Graph, Vec<usize>)> {
    let meta = weights::read_metadata(path)?;
    let toolnet_c = ModelKind::ToolNetC.name();
    match meta.get(weights::META_MODEL).map(String::as_str) {
        Some(DCGAN_MODEL) => load_dcgan(path),
        Some(super::commands::FCAE_MODEL) => super::commands::load_fcae(path),
        Some(m) if m == toolnet_c => {
            let widths = weights::parse_widths(meta_value(path, &meta, weights::META_WIDTHS)?)
                .map_err(|e| Error::format(path, e.to_string()))?;
            let mut g = ModelKind::ToolNetC.build(&ModelConfig {
                widths: Some(widths.clone()),
                seed: 0,
            })?;
            weights::load(&mut g, path)?;
            Ok((g, widths))
        }
        other => Err(Error::format(
            path,
            format!(
                "neither an FCAE, a DCGAN nor a ToolNet-C weight file (metadata 'model' is {other:?}; write one with `fusionseg train fcae` or `fusionseg train dcgan`)"
            ),
        )),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tensor::Tensor;
    use crate::train::augment::AugmentConfig;
    use crate::train::fit::FitIo;

    #[test]
    fn resuming_from_the_checkpoint_continues_the_run_exactly() {
        let cfg = DcganConfig {
            epochs: 2,
            batch_size: 3,
            lr: 5e-4,
            z_dim: 4,
            optimizer: toolnet::adam(),
            augment: AugmentConfig::flip_scale_rotate(),
            seed: 3,
        };
        let fresh = || {
            let (gen, disc) = networks(&[3, 4, 5, 6], 4, (22, 17), 1).unwrap();
            GanState {
                gen,
                disc,
                opt_g: Optimizer::new(cfg.optimizer),
                opt_d: Optimizer::new(cfg.optimizer),
                history: vec![],
            }
        };
        let frames = (0..5)
            .map(|i| Tensor::random([1, 3, 17, 22], 20 + i, 0.0, 255.0))
            .collect();
        let data = toolnet::unlabelled("frames", frames).unwrap();
        let io = |stop| GanIo {
            fit: FitIo {
                stop_after: stop,
                ..FitIo::default()
            },
            samples: None,
        };
        let straight = dcgan::train(fresh(), &data, &cfg, &io(None), &|_| Ok(())).unwrap();
        let dir = std::env::temp_dir().join(format!("fusionseg-dcgan-job-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let ckpt = dir.join("gan.ckpt");
        let save = |s: &GanState| save_checkpoint(&ckpt, s, &cfg);
        let first = dcgan::train(fresh(), &data, &cfg, &io(Some(1)), &save).unwrap();
        assert_eq!(first.history.len(), 1);
        let mut resumed = fresh();
        load_checkpoint(&ckpt, &mut resumed, &cfg).unwrap();
        assert_eq!(resumed.history, first.history);
        let resumed = dcgan::train(resumed, &data, &cfg, &io(None), &|_| Ok(())).unwrap();
        assert_eq!(resumed.gen.nodes, straight.gen.nodes);
        assert_eq!(resumed.disc.nodes, straight.disc.nodes);
        assert_eq!(resumed.opt_g.step, straight.opt_g.step);
        let rows = |s: &GanState| s.history.iter().map(|r| r.d_loss).collect::<Vec<_>>();
        assert_eq!(rows(&resumed), rows(&straight));
        let other = DcganConfig {
            lr: 1e-3,
            ..cfg.clone()
        };
        let err = load_checkpoint(&ckpt, &mut fresh(), &other)
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("gan.ckpt") && err.contains("different configuration"),
            "{err}"
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
