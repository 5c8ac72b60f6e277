//! `fusionseg track`: instrument tracking over a frame sequence (seed 000 §IV–V), or over every
//! sequence of a directory (`--sequences DIR`, with `--shard i/n` and resume).
//!
//! Per frame (the frames the poses file lists): the foreground confidence map — from ToolNet-C
//! run through `crate::backend` on the frame image (`--weights`), or a `.npy` map
//! (`--confidence DIR`) — and the kinematic pose give the final mask at the input resolution
//! (`masks/frame_NNNNNN.png`) and a result record (`results.csv`, `results.json`). A bad frame
//! (missing or unreadable file, wrong map size, instrument behind the camera) is reported and
//! skipped (the filter keeps its state); the summary lists every skip. Outputs are atomic, and
//! `results.json` is written last: in batch mode its presence marks a finished sequence, and a
//! sequence that fails as a whole (bad camera file, no trackable frame) is reported and the run
//! goes on with the next.

use super::track_session::{MapSource, SequenceSpec, Session};
use crate::backend::gpu::GpuContext;
use crate::error::{Error, Result};
use crate::fusion::tracker::{Mode, TrackerConfig};
use crate::geometry::load_poses;
use glam::{DMat3, DVec3};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// Arguments of `fusionseg track`.
#[derive(clap::Args)]
pub struct Args {
    /// Directory of frame images (`*NNN.png|jpg`, the trailing digits are the frame index);
    /// needed with `--weights` for one sequence.
    #[arg(long, conflicts_with = "sequences")]
    frames: Option<PathBuf>,
    /// Pose file (`.json` or `.csv`, see docs/tracking.md) of one sequence.
    #[arg(long, conflicts_with = "sequences")]
    poses: Option<PathBuf>,
    /// Batch mode: every subdirectory of DIR holding a pose file (`poses_measured.json`,
    /// `poses.json` or `poses.csv`) is one sequence, with its images in `images/` (or the
    /// subdirectory itself) and, without `--weights`, its maps in `confidence/`. Outputs go to
    /// `OUT/<name>/`; sequences whose `results.json` exists are skipped (resume).
    #[arg(long)]
    sequences: Option<PathBuf>,
    /// Camera JSON (batch mode: the default for sequences without their own `camera.json`;
    /// `DIR/camera.json` is used when neither exists).
    #[arg(long)]
    camera: Option<PathBuf>,
    /// Instrument JSON (batch mode: as `--camera`, for `instrument.json`).
    #[arg(long)]
    instrument: Option<PathBuf>,
    /// ToolNet-C or ToolNet-H safetensors weights: run the CNN on each frame.
    #[arg(long, conflicts_with = "confidence")]
    weights: Option<PathBuf>,
    /// Directory of `.npy` confidence maps (`[1,2,h,w]` → channel 1, `[h,w]`/`[1,1,h,w]` → the
    /// map), named with the frame index as trailing digits.
    #[arg(long, conflicts_with = "sequences")]
    confidence: Option<PathBuf>,
    /// `pf`, `template`, `silhouette` or `cnn`.
    #[arg(long, default_value = "pf")]
    mode: String,
    /// N_p.
    #[arg(long, default_value_t = 50)]
    particles: usize,
    /// Particle RNG seed.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// σ, discount on unreliable frames.
    #[arg(long, default_value_t = 0.7)]
    discount: f64,
    /// τ, max-weight threshold.
    #[arg(long, default_value_t = 0.3)]
    threshold: f64,
    /// Diagonal of the proposal covariance C (mm²).
    #[arg(long, default_value_t = 0.1)]
    covariance: f64,
    /// ρ, persistence of the error model: 1 = Algorithm 1's random walk, < 1 = a bounded,
    /// stationary kinematic error (see docs/tracking.md).
    #[arg(long, default_value_t = 1.0)]
    persistence: f64,
    /// κ size (odd).
    #[arg(long, default_value_t = 25)]
    kernel: usize,
    /// Batch mode: process only slice i of n (`i/n`, 0-based) of the sequences.
    #[arg(long, default_value = "0/1")]
    shard: String,
    /// `cpu`, `gpu` or `auto` (GPU when an adapter opens) for the CNN and the likelihood.
    #[arg(long, default_value = "auto")]
    backend: String,
    /// Output directory.
    #[arg(long)]
    out: PathBuf,
}

/// The first of `names` that exists in `dir`.
fn first_existing(dir: &Path, names: &[&str]) -> Option<PathBuf> {
    names.iter().map(|n| dir.join(n)).find(|p| p.is_file())
}

/// The sequences of a batch directory, sorted by name (a stable order for `--shard`).
fn list_sequences(
    root: &Path,
    args: &Args,
    out: &Path,
) -> Result<Vec<crate::batch::Item<Result<SequenceSpec>>>> {
    let mut dirs: Vec<PathBuf> = std::fs::read_dir(root)
        .map_err(|e| Error::io(root, e))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.is_dir())
        .collect();
    dirs.sort();
    let shared =
        |flag: &Option<PathBuf>, name: &str| flag.clone().or_else(|| first_existing(root, &[name]));
    let (camera, instrument) = (
        shared(&args.camera, "camera.json"),
        shared(&args.instrument, "instrument.json"),
    );
    let mut items = Vec::new();
    for dir in dirs {
        let Some(poses) = first_existing(&dir, &["poses_measured.json", "poses.json", "poses.csv"])
        else {
            continue;
        };
        let name = dir
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        let seq_out = out.join(&name);
        let spec = (|| -> Result<SequenceSpec> {
            let pick = |own: &str, fallback: &Option<PathBuf>, flag: &str| {
                first_existing(&dir, &[own])
                    .or_else(|| fallback.clone())
                    .ok_or_else(|| {
                        Error::Invalid(format!(
                            "no {own} in {} or {}, and no {flag}",
                            dir.display(),
                            root.display()
                        ))
                    })
            };
            let maps = if args.weights.is_some() {
                let images = dir.join("images");
                MapSource::Cnn(if images.is_dir() { images } else { dir.clone() })
            } else if args.mode == "silhouette" {
                MapSource::Nothing
            } else {
                MapSource::Npy(dir.join("confidence"))
            };
            Ok(SequenceSpec {
                poses,
                camera: pick("camera.json", &camera, "--camera")?,
                instrument: pick("instrument.json", &instrument, "--instrument")?,
                maps,
                out: seq_out.clone(),
            })
        })();
        items.push(crate::batch::Item {
            name,
            outputs: vec![seq_out.join("results.json")],
            payload: spec,
        });
    }
    if items.is_empty() {
        return Err(Error::Invalid(format!(
            "{}: no subdirectory holds a pose file (poses_measured.json, poses.json or poses.csv)",
            root.display()
        )));
    }
    Ok(items)
}

/// Runs `fusionseg track`.
pub fn run(args: Args) -> Result<()> {
    let mode: Mode = args.mode.parse()?;
    let shard: crate::batch::Shard = args.shard.parse()?;
    if args.sequences.is_none() && shard != crate::batch::Shard::ALL {
        return Err(Error::Invalid(
            "--shard splits the sequences of --sequences DIR; one sequence is tracked in order"
                .into(),
        ));
    }
    let gpu = match args.backend.as_str() {
        "cpu" => None,
        "gpu" => Some(GpuContext::new()?),
        "auto" => GpuContext::new().ok(),
        b => {
            return Err(Error::Invalid(format!(
                "--backend {b:?}: expected cpu, gpu or auto"
            )))
        }
    };
    let cnn = match &args.weights {
        Some(w) => Some(super::toolnet_h::load_segmentation_cnn(w)?),
        None => None,
    };
    let mut cfg = TrackerConfig {
        mode,
        kernel: args.kernel,
        ..Default::default()
    };
    cfg.filter.particles = args.particles;
    cfg.filter.seed = args.seed;
    cfg.filter.discount = args.discount;
    cfg.filter.threshold = args.threshold;
    cfg.filter.covariance = DMat3::from_diagonal(DVec3::splat(args.covariance));
    cfg.filter.persistence = args.persistence;
    cfg.filter.validate()?;
    let mut session = Session {
        cfg,
        gpu,
        cnn,
        plans: BTreeMap::new(),
    };
    let likelihood_on = if session.gpu.is_some() { "gpu" } else { "cpu" };
    match &args.sequences {
        None => run_one(&args, &mut session, likelihood_on),
        Some(root) => run_batch(root, &args, shard, &mut session, likelihood_on),
    }
}

/// One sequence from the flags.
fn run_one(args: &Args, session: &mut Session, likelihood_on: &str) -> Result<()> {
    let need = |v: &Option<PathBuf>, flag: &str| {
        v.clone()
            .ok_or_else(|| Error::Invalid(format!("{flag} is required (or use --sequences DIR)")))
    };
    let maps = match (&args.weights, &args.confidence) {
        (Some(_), None) => MapSource::Cnn(
            args.frames
                .clone()
                .ok_or_else(|| Error::Invalid("--weights needs --frames DIR".into()))?,
        ),
        (None, Some(d)) => MapSource::Npy(d.clone()),
        (None, None) if session.cfg.mode == Mode::Silhouette => MapSource::Nothing,
        _ => {
            return Err(Error::Invalid(
                "give exactly one of --weights FILE or --confidence DIR (only --mode silhouette needs neither)".into(),
            ))
        }
    };
    let spec = SequenceSpec {
        poses: need(&args.poses, "--poses")?,
        camera: need(&args.camera, "--camera")?,
        instrument: need(&args.instrument, "--instrument")?,
        maps,
        out: args.out.clone(),
    };
    let frames = load_poses(&spec.poses)?.frames.len();
    eprintln!(
        "track: {frames} frames, mode {}, likelihood on {likelihood_on}",
        args.mode
    );
    let bar = indicatif::ProgressBar::new(frames as u64);
    let outcome = session.track(&spec, &bar);
    bar.finish_and_clear();
    let outcome = outcome?;
    println!(
        "tracked {} frame(s), skipped {}, {} unreliable (re-initialised); likelihood on {}; outputs in {}",
        outcome.tracked,
        outcome.skipped.len(),
        outcome.unreliable,
        outcome.backend,
        args.out.display()
    );
    for (f, e) in &outcome.skipped {
        println!("  skipped frame {f}: {e}");
    }
    Ok(())
}

/// Every sequence of `root` in this shard; failures are collected, never fatal.
fn run_batch(
    root: &Path,
    args: &Args,
    shard: crate::batch::Shard,
    session: &mut Session,
    likelihood_on: &str,
) -> Result<()> {
    if args.confidence.is_some() || args.frames.is_some() {
        return Err(Error::Invalid(
            "--sequences reads each sequence's own images/ or confidence/ directory".into(),
        ));
    }
    let items = list_sequences(root, args, &args.out)?;
    eprintln!(
        "track: {} sequence(s) in {}, shard {shard}, mode {}, likelihood on {likelihood_on}",
        items.len(),
        root.display(),
        args.mode
    );
    let mut frame_skips: Vec<(String, u64, String)> = Vec::new();
    let mut tracked = 0usize;
    let hidden = indicatif::ProgressBar::hidden();
    let summary = crate::batch::run(items, shard, "track", true, |item| {
        let spec = item
            .payload
            .as_ref()
            .map_err(|e| Error::Invalid(e.to_string()))?;
        let outcome = session.track(spec, &hidden)?;
        tracked += outcome.tracked;
        frame_skips.extend(
            outcome
                .skipped
                .into_iter()
                .map(|(f, e)| (item.name.clone(), f, e)),
        );
        Ok(())
    });
    println!(
        "track: sequences: {summary}
tracked {tracked} frame(s) in this run, skipped {} frame(s); outputs in {}",
        frame_skips.len(),
        args.out.display()
    );
    for (seq, f, e) in &frame_skips {
        println!("  {seq}: skipped frame {f}: {e}");
    }
    if summary.done == 0 && summary.skipped_existing == 0 && !summary.failed.is_empty() {
        return Err(Error::Invalid("no sequence could be tracked".into()));
    }
    Ok(())
}
