//! The three training jobs behind `fusionseg train fcae|segmentor|wnet`: load the data, build
//! the model, run [`fit`](super::fit::fit), write the weights (with their training
//! configuration in the safetensors metadata) and the loss curves.

use super::curves;
use super::fcae;
use super::fit::{evaluate, FitConfig, FitIo, FitOutcome, Objective};
use super::sources::{self, Source};
use super::toolnet;
use super::wnet;
use crate::error::{Error, Result};
use crate::nn::graph::Graph;
use crate::nn::models::{ModelConfig, ModelKind, OutputResolution};
use crate::nn::weights::{self, Precision};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// Metadata key of the training record stored in weight files.
pub const META_TRAINING: &str = "training";
/// Metadata `model` value of FCAE weight files.
pub const FCAE_MODEL: &str = "fcae-toolnet-c";

/// Where a job writes and how it runs.
#[derive(Clone, Debug)]
pub struct JobOutput {
    /// The weight file.
    pub out: PathBuf,
    /// Storage precision of the weights.
    pub precision: Precision,
    /// Loss curves `<prefix>.csv` / `<prefix>.png` (default: beside `out`).
    pub curves: Option<PathBuf>,
    /// Checkpoint/resume behaviour and progress bar.
    pub io: FitIo,
    /// The command line, recorded in the metadata.
    pub command: String,
}

/// What a job reports.
#[derive(Clone, Debug, serde::Serialize)]
pub struct JobReport {
    /// Task.
    pub task: String,
    /// Epochs run in total.
    pub epochs: usize,
    /// Best epoch (1-based).
    pub best_epoch: usize,
    /// Best validation score (mIoU; −loss for the FCAE).
    pub best_score: f64,
    /// Final training loss.
    pub final_train_loss: f64,
    /// Held-out test metric, when the job evaluates one.
    pub test: Option<serde_json::Value>,
    /// Wall-clock seconds of the epochs run.
    pub seconds: f64,
    /// Files written.
    pub files: Vec<PathBuf>,
}

fn curve_prefix(o: &JobOutput) -> PathBuf {
    o.curves.clone().unwrap_or_else(|| {
        let stem = o
            .out
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_default();
        let stem = stem.trim_end_matches(".safetensors").to_string();
        o.out.with_file_name(format!("{stem}.curves"))
    })
}

fn with_ext(p: &Path, ext: &str) -> PathBuf {
    let mut s = p.as_os_str().to_os_string();
    s.push(ext);
    PathBuf::from(s)
}

/// Saves `graph` and the curves; returns the report.
pub(super) fn finish(
    graph: &Graph,
    mut meta: BTreeMap<String, String>,
    cfg: &FitConfig,
    outcome: &FitOutcome,
    extra: serde_json::Value,
    test: Option<serde_json::Value>,
    o: &JobOutput,
) -> Result<JobReport> {
    let p = &outcome.progress;
    let record = serde_json::json!({
        "config": cfg,
        "epochs_done": p.epochs_done,
        "best_epoch": p.best_epoch,
        "best_score": p.best_score,
        "test": test,
        "data": extra,
        "command": o.command,
    });
    meta.insert(META_TRAINING.into(), record.to_string());
    weights::save(graph, &o.out, &meta, o.precision)?;
    let prefix = curve_prefix(o);
    let (csv, png) = (with_ext(&prefix, ".csv"), with_ext(&prefix, ".png"));
    curves::write_csv(&csv, &p.history)?;
    let mut files = vec![o.out.clone(), csv];
    match curves::write_png(&png, &cfg.task, &p.history) {
        Ok(()) => files.push(png),
        Err(e) => eprintln!("warning: loss-curve plot not written: {e}"),
    }
    Ok(JobReport {
        task: cfg.task.clone(),
        epochs: p.epochs_done,
        best_epoch: p.best_epoch,
        best_score: p.best_score,
        final_train_loss: p.history.last().map_or(f64::NAN, |r| r.train_loss),
        test,
        seconds: p.history.iter().map(|r| r.seconds).sum(),
        files,
    })
}

/// Options of the FCAE job.
#[derive(Clone, Debug)]
pub struct FcaeJob {
    /// Data.
    pub source: Source,
    /// Unlabelled frames used.
    pub frames: usize,
    /// Frame size `(width, height)` the frames are resized to.
    pub size: (usize, usize),
    /// ToolNet-C extractor widths.
    pub widths: Vec<usize>,
    /// Epochs, batch size, learning rate.
    pub epochs: usize,
    /// Mini-batch size.
    pub batch: usize,
    /// Learning rate.
    pub lr: f32,
    /// Seed of initialisation, shuffling and augmentation.
    pub seed: u64,
}

/// Trains the FCAE (seed 000 eq. (2)) and saves it.
pub fn run_fcae(job: &FcaeJob, o: &JobOutput) -> Result<JobReport> {
    let frames = sources::endoscope_unlabelled(&job.source, job.frames, job.size)?;
    let data = toolnet::unlabelled("unlabelled frames", frames)?;
    let toolnet_graph = ModelKind::ToolNetC.build(&ModelConfig {
        widths: Some(job.widths.clone()),
        seed: job.seed,
    })?;
    let cfg = toolnet::fcae_config(job.epochs, job.batch, job.lr, job.seed);
    let outcome = toolnet::train_fcae(&toolnet_graph, &data, None, &cfg, &o.io, job.seed)?;
    let meta = weights::model_metadata(FCAE_MODEL, &job.widths);
    let extra = serde_json::json!({"source": job.source.describe(), "frames": job.frames, "size": [job.size.0, job.size.1]});
    finish(&outcome.best, meta, &cfg, &outcome, extra, None, o)
}

/// Loads an FCAE weight file written by [`run_fcae`]; returns it and its widths.
pub fn load_fcae(path: &Path) -> Result<(Graph, Vec<usize>)> {
    let meta = weights::read_metadata(path)?;
    if meta.get(weights::META_MODEL).map(String::as_str) != Some(FCAE_MODEL) {
        return Err(Error::format(path, format!("not an FCAE weight file (metadata 'model' should be '{FCAE_MODEL}'; write one with `fusionseg train fcae`)")));
    }
    let widths = weights::parse_widths(
        meta.get(weights::META_WIDTHS)
            .map(String::as_str)
            .unwrap_or(""),
    )
    .map_err(|e| Error::format(path, e.to_string()))?;
    let t = ModelKind::ToolNetC.build(&ModelConfig {
        widths: Some(widths.clone()),
        seed: 0,
    })?;
    let mut g = fcae::build(&t, 0)?;
    weights::load(&mut g, path)?;
    Ok((g, widths))
}

/// Options of the segmentor job.
#[derive(Clone, Debug)]
pub struct SegmentorJob {
    /// Data.
    pub source: Source,
    /// Trained FCAE or DCGAN weights (provide 𝔽 and the widths).
    pub fcae: PathBuf,
    /// Labelled training frames (seed: 30).
    pub train_frames: usize,
    /// Labelled validation frames (seed: 20).
    pub val_frames: usize,
    /// Held-out test frames scored after training (0: none).
    pub test_frames: usize,
    /// Frame size `(width, height)`.
    pub size: (usize, usize),
    /// Epochs (seed: 50).
    pub epochs: usize,
    /// Learning rate (seed: 0.001).
    pub lr: f32,
    /// Seed.
    pub seed: u64,
}

/// Trains ToolNet-C's segmentor on few labels with 𝔽 frozen and saves ToolNet-C.
pub fn run_segmentor(job: &SegmentorJob, o: &JobOutput) -> Result<JobReport> {
    let (fcae_graph, widths) = super::dcgan_job::load_feature_model(&job.fcae)?;
    let (frames, val, test) = sources::endoscope_labelled(
        &job.source,
        job.train_frames,
        job.val_frames,
        job.test_frames,
        job.size,
    )?;
    let train = toolnet::labelled("labelled (train)", frames)?;
    let val = toolnet::labelled("labelled (validation)", val)?;
    let graph = ModelKind::ToolNetC.build(&ModelConfig {
        widths: Some(widths.clone()),
        seed: job.seed,
    })?;
    let cfg = toolnet::segmentor_config(job.epochs, job.lr, job.seed);
    let outcome = toolnet::train_segmentor(graph, &fcae_graph, &train, &val, &cfg, &o.io)?;
    let mut best = outcome.best.clone();
    let test_metric = if test.is_empty() {
        None
    } else {
        let test = toolnet::labelled("labelled (test)", test)?;
        let (loss, miou) = evaluate(&mut best, &test, &cfg.objective, 4)?;
        Some(
            serde_json::json!({"frames": test.len(), "l2_loss": loss, "miou_2class": miou, "threshold": toolnet::THRESHOLD}),
        )
    };
    let meta = weights::model_metadata(ModelKind::ToolNetC.name(), &widths);
    let extra = serde_json::json!({"source": job.source.describe(), "fcae": job.fcae, "train_frames": job.train_frames, "val_frames": job.val_frames, "size": [job.size.0, job.size.1]});
    finish(&best, meta, &cfg, &outcome, extra, test_metric, o)
}

/// Options of the WNet-family job.
#[derive(Clone, Debug)]
pub struct WnetJob {
    /// Data.
    pub source: Source,
    /// Architecture (`wnet-s`, `unet-s`, `unet-s3`, `unet-s4`, …).
    pub model: ModelKind,
    /// Widths (`None`: the model's defaults).
    pub widths: Option<Vec<usize>>,
    /// Frame size `(width, height)` in the thermal frame.
    pub size: (usize, usize),
    /// Trips used for training + validation (split by whole trips, ~25 % validation).
    pub trips: usize,
    /// Held-out test trips scored after training (0: none).
    pub test_trips: usize,
    /// Frames per trip.
    pub frames: usize,
    /// Epochs (seed: 60, ×0.1 at 40 and 50; scaled).
    pub epochs: usize,
    /// Mini-batch size (seed: 4).
    pub batch: usize,
    /// Learning rate (seed: 5e-4).
    pub lr: f32,
    /// Probability of blanking a sample's RGB ([`wnet::rgb_dropout`]; 0 in the seed's recipe).
    pub modality_dropout: f32,
    /// Probability of veiling a sample's RGB with fog, glare or night ([`wnet::rgb_weather`];
    /// 0 in the seed's recipe).
    pub rgb_weather: f32,
    /// Where a WNet's decoder ends ([`OutputResolution::Half`]: the seed's; `Full` is an
    /// error for the other models).
    pub output_resolution: OutputResolution,
    /// A trained thermal UNet-S to start the model's thermal encoder and decoder from
    /// ([`super::thermal_init`]; `None`: random, the seed's recipe).
    pub init_thermal: Option<PathBuf>,
    /// Seed.
    pub seed: u64,
}

/// Trains one WNet-family model with BCE and saves the best-validation-mIoU weights.
pub fn run_wnet(job: &WnetJob, o: &JobOutput) -> Result<JobReport> {
    let kind = job.model;
    match kind {
        ModelKind::ToolNetC => {
            return Err(Error::Invalid(
                "train wnet: toolnet-c is trained with `train fcae` and `train segmentor`".into(),
            ))
        }
        ModelKind::ToolNetH => {
            return Err(Error::Invalid(
                "train wnet: toolnet-h is trained with `train toolnet-h`".into(),
            ))
        }
        _ => {}
    }
    let pairs = sources::maritime_pairs(
        &job.source,
        job.trips + job.test_trips,
        job.frames,
        job.size,
    )?;
    let (trainval, test): (Vec<_>, Vec<_>) = pairs.into_iter().partition(|p| p.trip < job.trips);
    let (train, val) = match sources::selected_trips(&job.source)? {
        // A distilled selection: its trips' selected frames train, the other trips validate.
        Some(distilled) => {
            let (tr, va): (Vec<_>, Vec<_>) = trainval
                .into_iter()
                .partition(|p| distilled.contains(&p.trip));
            if tr.is_empty() || va.is_empty() || distilled.iter().any(|&t| t >= job.trips) {
                return Err(Error::Invalid(format!(
                    "train wnet --data {}: the selection distils trips {distilled:?}; of trips 0..{} some must be distilled (training) and some not (validation), and no test trip distilled",
                    job.source.describe(),
                    job.trips
                )));
            }
            (
                wnet::dataset(kind, "maritime trips (train)", &tr)?,
                wnet::dataset(kind, "maritime trips (validation)", &va)?,
            )
        }
        None => wnet::dataset(kind, "maritime trips", &trainval)?.split_by_group(0.25)?,
    };
    let widths = kind.widths(&ModelConfig {
        widths: job.widths.clone(),
        seed: job.seed,
    })?;
    let mut graph = kind.build_with_output(
        &ModelConfig {
            widths: Some(widths.clone()),
            seed: job.seed,
        },
        job.output_resolution,
    )?;
    if let Some(path) = &job.init_thermal {
        let (_, mut unet) = crate::nn::models::load_model(path, Some(ModelKind::UNetS))?;
        let r = super::thermal_init::init_from_thermal_unet(&mut graph, &mut unet, &train)?;
        eprintln!(
            "--init-thermal {}: {} tensors copied, {} identity units, {} UNet-S tensors without a counterpart",
            path.display(),
            r.copied.len(),
            r.identity.len(),
            r.skipped.len()
        );
    }
    let mut cfg = wnet::config(
        kind,
        job.epochs,
        job.batch,
        job.lr,
        wnet::scaled_milestones(job.epochs),
        job.seed,
    );
    cfg.augment.modality_dropout = wnet::rgb_dropout(kind, job.modality_dropout)?;
    cfg.augment.rgb_weather = wnet::rgb_weather(kind, job.rgb_weather)?;
    let outcome = super::fit::fit(graph, &train, Some(&val), &cfg, &o.io)?;
    let mut best = outcome.best.clone();
    let test_metric = if test.is_empty() {
        None
    } else {
        let test = wnet::dataset(kind, "maritime trips (test)", &test)?;
        let mut rows = Vec::new();
        for thr in (1..10).map(|i| i as f32 / 10.0) {
            let (loss, miou) = evaluate(
                &mut best,
                &test,
                &Objective::BceLogits { threshold: thr },
                4,
            )?;
            rows.push(serde_json::json!({"threshold": thr, "miou": miou, "bce": loss}));
        }
        let best_row = rows
            .iter()
            .max_by(|a, b| {
                a["miou"]
                    .as_f64()
                    .unwrap_or(0.0)
                    .total_cmp(&b["miou"].as_f64().unwrap_or(0.0))
            })
            .cloned();
        Some(serde_json::json!({"frames": test.len(), "best": best_row, "sweep": rows}))
    };
    let mut meta = weights::model_metadata(kind.name(), &widths);
    if job.output_resolution != OutputResolution::Half {
        meta.insert(
            weights::META_OUTPUT_RESOLUTION.to_string(),
            job.output_resolution.name().to_string(),
        );
    }
    let extra = serde_json::json!({"source": job.source.describe(), "trips": job.trips, "test_trips": job.test_trips, "frames_per_trip": job.frames, "init_thermal": job.init_thermal.as_ref().map(|p| p.display().to_string()), "train_frames": train.len(), "val_frames": val.len(), "size": [job.size.0, job.size.1]});
    finish(&best, meta, &cfg, &outcome, extra, test_metric, o)
}
