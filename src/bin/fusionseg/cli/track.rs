//! `fusionseg track`: instrument tracking over a frame sequence (seed 000 §IV–V), or over every
//! sequence of a directory (`--sequences DIR`, with `--shard i/n` and resume).
//!
//! Per frame (the frames the poses file lists): the foreground confidence map — from ToolNet-C
//! run through `fusionseg::backend` on the frame image (`--weights`), or a `.npy` map
//! (`--confidence DIR`) — and the kinematic pose give the final mask at the input resolution
//! (`masks/frame_NNNNNN.png`) and a result record (`results.csv`, `results.json`). A bad frame
//! (missing or unreadable file, wrong map size, instrument behind the camera) is reported and
//! skipped (the filter keeps its state); the summary lists every skip. Outputs are atomic, and
//! `results.json` is written last: in batch mode its presence marks a finished sequence, and a
//! sequence that fails as a whole (bad camera file, no trackable frame) is reported and the run
//! goes on with the next.

use super::track_session::{MapSource, SequenceSpec, Session};
use fusionseg::backend::gpu::GpuContext;
use fusionseg::error::{Error, Result};
use fusionseg::geometry::load_poses;
use fusionseg::tracking::filter::CovarianceFrame;
use fusionseg::tracking::tracker::{Mode, TrackerConfig};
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
    /// Segmentation weights run on each frame: ToolNet-C or ToolNet-H safetensors (either
    /// ToolNet-C variant, FCAE or DCGAN features), or a GBDT model file (`train gbdt`).
    #[arg(long, conflicts_with = "confidence")]
    weights: Option<PathBuf>,
    /// Directory of confidence maps named with the frame index as trailing digits: `.npy`
    /// (`[1,2,h,w]` → channel 1, `[h,w]`/`[1,1,h,w]` → the map) or 8-/16-bit grey PNG (scaled
    /// to [0, 1]).
    #[arg(long, conflicts_with = "sequences")]
    confidence: Option<PathBuf>,
    /// `pf`, `template`, `silhouette` or `cnn`.
    #[arg(long, default_value = "pf")]
    mode: String,
    /// Start from seed 000's Algorithm 1 exactly (§VI.E: N_p 50, σ 0.7, τ 0.3, C = diag(0.1) in
    /// camera axes, random walk, no bound, no occlusion handling) instead of the measured best
    /// configuration; the flags below still override single parameters.
    #[arg(long)]
    algorithm1: bool,
    /// N_p (default 50, at most 100000).
    #[arg(long)]
    particles: Option<usize>,
    /// Particle RNG seed.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// σ, discount on unreliable frames (default 0.7).
    #[arg(long)]
    discount: Option<f64>,
    /// τ, max-weight threshold (default 0.15; `--algorithm1`: 0.3).
    #[arg(long)]
    threshold: Option<f64>,
    /// Proposal covariance C (mm²): one value = diag(c) in camera axes (Algorithm 1); three
    /// values `a,b,c` = diag in the frame of `--covariance-frame`.
    /// Default 0.003,0.1,0.01 in the shaft frame (`--algorithm1`: 0.1).
    #[arg(long)]
    covariance: Option<String>,
    /// The axes of a three-value `--covariance`: `ray` (across the viewing ray in x, in y,
    /// along the ray) or `shaft` (along the shaft's image direction, across it, along the ray).
    /// Default: the starting configuration's frame (`shaft`; with `--algorithm1`, `ray`).
    #[arg(long)]
    covariance_frame: Option<String>,
    /// What a reliable frame outputs: `mean` (the suppressed-weight posterior mean, Algorithm 1)
    /// or `best` (the particle with the highest eq. (4) score; the default).
    #[arg(long)]
    estimate: Option<String>,
    /// Where initialisation frames draw the particles: `proposal` (N(0, C), Algorithm 1) or
    /// `stationary` (N(0, C / (1 − ρ²)), the error model's spread; needs ρ < 1; the default).
    #[arg(long)]
    start: Option<String>,
    /// ρ, persistence of the error model: 1 = Algorithm 1's random walk, < 1 = a bounded,
    /// stationary kinematic error (default 0.98; see docs/tracking.md).
    #[arg(long)]
    persistence: Option<f64>,
    /// Bound on the position error (mm): particles beyond it are pulled back onto it; `none`
    /// for no bound (default 4).
    #[arg(long)]
    max_error: Option<String>,
    /// What to do when the tip is occluded at the current estimate: `ignore` (Algorithm 1),
    /// `hold` (keep the estimate) or `shaft` (score the shaft only; the default).
    #[arg(long)]
    occlusion: Option<String>,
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

/// Most particles `--particles` accepts (the likelihood of each is evaluated every frame).
const MAX_PARTICLES: usize = 100_000;

/// The first of `names` that exists in `dir`.
fn first_existing(dir: &Path, names: &[&str]) -> Option<PathBuf> {
    names.iter().map(|n| dir.join(n)).find(|p| p.is_file())
}

/// The sequences of a batch directory, sorted by name (a stable order for `--shard`).
fn list_sequences(
    root: &Path,
    args: &Args,
    out: &Path,
) -> Result<Vec<fusionseg::batch::Item<Result<SequenceSpec>>>> {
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
        items.push(fusionseg::batch::Item {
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
    // Checked before any model is loaded or frame read.
    if let Some(p) = args.particles.filter(|&p| p == 0 || p > MAX_PARTICLES) {
        return Err(Error::Invalid(format!(
            "--particles {p}: expected 1 to {MAX_PARTICLES}"
        )));
    }
    if args.kernel.is_multiple_of(2) {
        return Err(Error::Invalid(format!(
            "--kernel {}: the likelihood kernel κ must be odd and ≥ 1",
            args.kernel
        )));
    }
    let shard: fusionseg::batch::Shard = args.shard.parse()?;
    if args.sequences.is_none() && shard != fusionseg::batch::Shard::ALL {
        return Err(Error::Invalid(
            "--shard splits the sequences of --sequences DIR; one sequence is tracked in order"
                .into(),
        ));
    }
    let gpu = match args.backend.as_str() {
        "cpu" => None,
        "gpu" => Some(GpuContext::new()?),
        "auto" => fusionseg::backend::select::auto_context()
            .map_err(|why| eprintln!("track: {why}"))
            .ok(),
        b => {
            return Err(Error::Invalid(format!(
                "--backend {b:?}: expected cpu, gpu or auto"
            )))
        }
    };
    let cnn = match &args.weights {
        Some(w) => Some(fusionseg::demo::segmenter::Segmenter::load(w)?),
        None => None,
    };
    let mut cfg = if args.algorithm1 {
        TrackerConfig::algorithm1(mode)
    } else {
        TrackerConfig {
            mode,
            ..Default::default()
        }
    };
    cfg.kernel = args.kernel;
    apply_filter_flags(&args, &mut cfg)?;
    let mut session = Session {
        cfg,
        gpu,
        cnn,
        plans: BTreeMap::new(),
    };
    let likelihood_on = if session.gpu.is_some() { "gpu" } else { "cpu" };
    // Temporary files of a killed earlier run into the same folder.
    fusionseg::io::remove_stale_partials(&args.out)?;
    match &args.sequences {
        None => run_one(&args, &mut session, likelihood_on),
        Some(root) => run_batch(root, &args, shard, &mut session, likelihood_on),
    }
}

/// `--covariance`: one value (camera axes) or three (in `frame`, which must not be the camera's).
fn parse_covariance(text: &str, frame: CovarianceFrame) -> Result<(DMat3, CovarianceFrame)> {
    let vals: Vec<f64> = text
        .split(',')
        .map(|v| v.trim().parse::<f64>())
        .collect::<std::result::Result<_, _>>()
        .map_err(|e| Error::Invalid(format!("--covariance {text:?}: {e}")))?;
    let ok = |v: &[f64]| v.iter().all(|x| x.is_finite() && *x > 0.0);
    match vals.as_slice() {
        [c] if ok(&vals) => Ok((
            DMat3::from_diagonal(DVec3::splat(*c)),
            CovarianceFrame::Camera,
        )),
        [a, b, c] if ok(&vals) => Ok((DMat3::from_diagonal(DVec3::new(*a, *b, *c)), frame)),
        _ => Err(Error::Invalid(format!(
            "--covariance {text:?}: expected one value or three comma-separated values, each > 0 (mm²)"
        ))),
    }
}

/// The particle-filter flags over the chosen starting configuration.
fn apply_filter_flags(args: &Args, cfg: &mut TrackerConfig) -> Result<()> {
    let f = &mut cfg.filter;
    f.seed = args.seed;
    if let Some(v) = args.particles {
        f.particles = v;
    }
    if let Some(v) = args.discount {
        f.discount = v;
    }
    if let Some(v) = args.threshold {
        f.threshold = v;
    }
    let frame =
        match args.covariance_frame.as_deref() {
            Some(v) => match v.parse()? {
                CovarianceFrame::Camera => return Err(Error::Invalid(
                    "--covariance-frame: `camera` is the one-value --covariance; use ray or shaft"
                        .into(),
                )),
                frame => frame,
            },
            None if f.covariance_frame == CovarianceFrame::Camera => CovarianceFrame::ViewingRay,
            None => f.covariance_frame,
        };
    match &args.covariance {
        Some(c) => (f.covariance, f.covariance_frame) = parse_covariance(c, frame)?,
        None if args.covariance_frame.is_some() => {
            return Err(Error::Invalid(
                "--covariance-frame needs a three-value --covariance".into(),
            ))
        }
        None => {}
    }
    if let Some(v) = &args.estimate {
        f.estimate = v.parse()?;
    }
    if let Some(v) = &args.start {
        f.stationary_start = match v.as_str() {
            "proposal" => false,
            "stationary" => true,
            _ => {
                return Err(Error::Invalid(format!(
                    "--start {v:?}: expected proposal or stationary"
                )))
            }
        };
    }
    if let Some(v) = args.persistence {
        f.persistence = v;
    }
    if let Some(b) = &args.max_error {
        f.max_error_mm = match b.as_str() {
            "none" => None,
            v => Some(v.parse().map_err(|e| {
                Error::Invalid(format!("--max-error {v:?}: expected mm or `none` ({e})"))
            })?),
        };
    }
    if let Some(p) = &args.occlusion {
        cfg.occlusion.policy = p.parse()?;
    }
    cfg.filter.validate()?;
    Ok(())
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
    shard: fusionseg::batch::Shard,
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
    let summary = fusionseg::batch::run(items, shard, "track", true, |item| {
        let spec = item
            .payload
            .as_ref()
            .map_err(|e| Error::Invalid(e.to_string()))?;
        let outcome = session.track(spec, &hidden).map_err(|e| match e {
            // An output that cannot be written (full disk) stops the run; a bad input file
            // only fails its sequence.
            Error::Io { path, source } if path.starts_with(&args.out) => {
                fusionseg::batch::ItemError::Abort(Error::Io { path, source })
            }
            e => fusionseg::batch::ItemError::Skip(e),
        })?;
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
    if let Some((seq, e)) = &summary.aborted {
        return Err(Error::Invalid(format!("track stopped at {seq}: {e}")));
    }
    if summary.done == 0 && summary.skipped_existing == 0 && !summary.failed.is_empty() {
        return Err(Error::Invalid("no sequence could be tracked".into()));
    }
    Ok(())
}
