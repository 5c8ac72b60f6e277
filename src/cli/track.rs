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

use crate::backend::gpu::GpuContext;
use crate::backend::Backend;
use crate::error::{Error, Result};
use crate::fusion::gpu_likelihood::GpuEvaluator;
use crate::fusion::likelihood::ConfidenceMap;
use crate::fusion::tracker::{
    CpuEvaluator, FrameRecord, LikelihoodEvaluator, Mode, Tracker, TrackerConfig,
};
use crate::geometry::{load_poses, Camera, Instrument};
use crate::tensor::Tensor;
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
    /// ToolNet-C safetensors weights: run the CNN on each frame.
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

/// Frame index = the trailing decimal digits of the file stem.
fn frame_index(path: &Path) -> Option<u64> {
    let stem = path.file_stem()?.to_str()?;
    let digits: String = stem
        .chars()
        .rev()
        .take_while(|c| c.is_ascii_digit())
        .collect::<Vec<_>>()
        .into_iter()
        .rev()
        .collect();
    digits.parse().ok()
}

/// Files of `dir` with one of `exts`, keyed by frame index (duplicates are an error).
fn index_dir(dir: &Path, exts: &[&str]) -> Result<BTreeMap<u64, PathBuf>> {
    let mut out = BTreeMap::new();
    for entry in std::fs::read_dir(dir).map_err(|e| Error::io(dir, e))? {
        let p = entry.map_err(|e| Error::io(dir, e))?.path();
        let ext = p
            .extension()
            .and_then(|e| e.to_str())
            .map(|e| e.to_ascii_lowercase());
        if !ext.is_some_and(|e| exts.contains(&e.as_str())) {
            continue;
        }
        if let Some(f) = frame_index(&p) {
            if let Some(prev) = out.insert(f, p.clone()) {
                return Err(Error::Invalid(format!(
                    "frame {f} has two files: {} and {}",
                    prev.display(),
                    p.display()
                )));
            }
        }
    }
    Ok(out)
}

fn map_from_npy(path: &Path) -> Result<(u32, u32, Vec<f32>)> {
    let t = Tensor::read_npy(path)?;
    let s = t.shape();
    let c = match (s[0], s[1]) {
        (1, 2) => 1,
        (1, 1) => 0,
        _ => {
            return Err(Error::format(
                path,
                format!("confidence map of shape {s:?}: expected [1,2,h,w], [1,1,h,w] or [h,w]"),
            ))
        }
    };
    Ok((s[3] as u32, s[2] as u32, t.plane(0, c).to_vec()))
}

fn load_rgb(path: &Path, (cw, ch): (u32, u32)) -> Result<Tensor> {
    let img = image::open(path)
        .map_err(|e| Error::Image {
            path: path.into(),
            msg: e.to_string(),
        })?
        .to_rgb8();
    if img.width() != cw || img.height() != ch {
        return Err(Error::Shape(format!(
            "{}: image is {}×{}, the camera is {}×{}",
            path.display(),
            img.width(),
            img.height(),
            cw,
            ch
        )));
    }
    let (w, h) = (img.width() as usize, img.height() as usize);
    let mut data = vec![0.0f32; 3 * w * h];
    for (i, px) in img.pixels().enumerate() {
        for c in 0..3 {
            data[c * w * h + i] = px[c] as f32;
        }
    }
    Tensor::new([1, 3, h, w], data)
}

/// Writes the CSV of per-frame records.
fn records_csv(records: &[FrameRecord]) -> String {
    let mut s = String::from("frame,mode,err_x_mm,err_y_mm,err_z_mm,pos_x_mm,pos_y_mm,pos_z_mm,max_weight,initialised,unreliable,template_dx,template_dy,template_scale,template_score,mask_pixels\n");
    for r in records {
        let f = r.filter.as_ref();
        let t = r.template.as_ref();
        let opt = |v: Option<String>| v.unwrap_or_default();
        s.push_str(&format!(
            "{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{}\n",
            r.frame,
            serde_json::to_value(r.mode)
                .ok()
                .and_then(|v| v.as_str().map(String::from))
                .unwrap_or_default(),
            r.error_mm[0],
            r.error_mm[1],
            r.error_mm[2],
            r.position_mm[0],
            r.position_mm[1],
            r.position_mm[2],
            opt(f.and_then(|f| f.max_weight).map(|v| v.to_string())),
            opt(f.map(|f| f.initialised.to_string())),
            opt(f.map(|f| f.unreliable.to_string())),
            opt(t.map(|t| t.dx.to_string())),
            opt(t.map(|t| t.dy.to_string())),
            opt(t.map(|t| t.scale.to_string())),
            opt(t.map(|t| t.score.to_string())),
            r.mask_pixels
        ));
    }
    s
}

/// Where the confidence maps of a sequence come from.
enum MapSource {
    /// `.npy` maps in a directory.
    Npy(PathBuf),
    /// ToolNet-C on the images of a directory.
    Cnn(PathBuf),
    /// No map: the silhouette mode projects the kinematic pose alone.
    Nothing,
}

/// One sequence to track: its inputs and the directory its outputs go to.
struct SequenceSpec {
    poses: PathBuf,
    camera: PathBuf,
    instrument: PathBuf,
    maps: MapSource,
    out: PathBuf,
}

/// What is shared by every sequence of a run: the tracker settings, the backend, the CNN (its
/// plans compiled once per camera size) and the likelihood evaluator's device.
struct Session {
    cfg: TrackerConfig,
    gpu: Option<GpuContext>,
    cnn: Option<crate::nn::graph::Graph>,
    plans: BTreeMap<(u32, u32), Box<dyn crate::backend::Plan>>,
}

/// What one sequence gave.
struct SequenceOutcome {
    tracked: usize,
    skipped: Vec<(u64, String)>,
    unreliable: usize,
    backend: String,
}

impl Session {
    fn plan(&mut self, (w, h): (u32, u32)) -> Result<&mut Box<dyn crate::backend::Plan>> {
        let graph = self.cnn.as_ref().ok_or_else(|| {
            Error::Invalid("images given but no --weights to run ToolNet-C".into())
        })?;
        if !self.plans.contains_key(&(w, h)) {
            let shape = [1, 3, h as usize, w as usize];
            let plan = match &self.gpu {
                Some(ctx) => crate::backend::gpu::GpuBackend::from_context(ctx.clone())
                    .compile(graph, &[shape])?,
                None => crate::backend::cpu::CpuBackend::new().compile(graph, &[shape])?,
            };
            self.plans.insert((w, h), plan);
        }
        Ok(self.plans.get_mut(&(w, h)).expect("inserted above"))
    }

    /// Tracks one sequence: per-frame masks, then `results.csv` and `results.json` (written
    /// last, so its presence marks the sequence finished). Bad frames are reported and skipped.
    fn track(
        &mut self,
        spec: &SequenceSpec,
        bar: &indicatif::ProgressBar,
    ) -> Result<SequenceOutcome> {
        let camera = Camera::load(&spec.camera)?;
        let instrument = Instrument::load(&spec.instrument)?;
        let poses = load_poses(&spec.poses)?;
        let evaluator: Box<dyn LikelihoodEvaluator> = match &self.gpu {
            Some(ctx) => Box::new(GpuEvaluator::new(ctx.clone())?),
            None => Box::new(CpuEvaluator),
        };
        let cam_size = (camera.width, camera.height);
        let files = match &spec.maps {
            MapSource::Npy(d) => index_dir(d, &["npy"])?,
            MapSource::Cnn(d) => index_dir(d, &["png", "jpg", "jpeg", "tif", "tiff"])?,
            MapSource::Nothing => BTreeMap::new(),
        };
        let mut tracker = Tracker::new(self.cfg.clone(), camera, &instrument, evaluator)?;
        let masks = spec.out.join("masks");
        std::fs::create_dir_all(&masks).map_err(|e| Error::io(&masks, e))?;
        let mut records = Vec::new();
        let mut skipped: Vec<(u64, String)> = Vec::new();
        for (frame, pose) in &poses.frames {
            let result = (|| -> Result<FrameRecord> {
                let (w, h, data) = match &spec.maps {
                    MapSource::Npy(_) => {
                        let p = files.get(frame).ok_or_else(|| {
                            Error::Invalid(format!("no confidence map for frame {frame}"))
                        })?;
                        map_from_npy(p)?
                    }
                    MapSource::Cnn(_) => {
                        let p = files
                            .get(frame)
                            .ok_or_else(|| Error::Invalid(format!("no image for frame {frame}")))?;
                        let rgb = load_rgb(p, cam_size)?;
                        let out = self.plan(cam_size)?.run(&[&rgb])?;
                        let s = out[0].shape();
                        (s[3] as u32, s[2] as u32, out[0].plane(0, 1).to_vec())
                    }
                    MapSource::Nothing => {
                        let (w, h) = (cam_size.0.div_ceil(2), cam_size.1.div_ceil(2));
                        (w, h, vec![0.0; (w * h) as usize])
                    }
                };
                let map = ConfidenceMap::new(w, h, &data, &format!("frame {frame}"))?;
                let (mask, rec) = tracker.process(*frame, pose, &map)?;
                mask.write_png(&masks.join(format!("frame_{frame:06}.png")))?;
                Ok(rec)
            })();
            match result {
                Ok(r) => records.push(r),
                Err(e) => {
                    bar.suspend(|| eprintln!("frame {frame}: skipped: {e}"));
                    skipped.push((*frame, e.to_string()));
                }
            }
            bar.inc(1);
        }
        if records.is_empty() {
            return Err(Error::Invalid(format!(
                "no frame could be tracked ({} skipped; first: {})",
                skipped.len(),
                skipped.first().map(|s| s.1.as_str()).unwrap_or("no frames")
            )));
        }
        crate::io::write_atomic(
            &spec.out.join("results.csv"),
            records_csv(&records).as_bytes(),
        )?;
        let json = serde_json::json!({
            "mode": self.cfg.mode,
            "backend": tracker.backend_name(),
            "frames": records,
            "skipped": skipped.iter().map(|(f, e)| serde_json::json!({"frame": f, "error": e})).collect::<Vec<_>>(),
        });
        crate::io::write_atomic(
            &spec.out.join("results.json"),
            serde_json::to_string_pretty(&json)
                .map_err(|e| Error::Invalid(e.to_string()))?
                .as_bytes(),
        )?;
        let unreliable = records
            .iter()
            .filter(|r| r.filter.as_ref().is_some_and(|f| f.unreliable))
            .count();
        Ok(SequenceOutcome {
            tracked: records.len(),
            skipped,
            unreliable,
            backend: tracker.backend_name(),
        })
    }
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
        Some(w) => {
            Some(crate::nn::models::load_model(w, Some(crate::nn::models::ModelKind::ToolNetC))?.1)
        }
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

#[cfg(test)]
mod tests {
    #[test]
    fn frame_index_from_trailing_digits() {
        use std::path::Path;
        assert_eq!(
            super::frame_index(Path::new("d/frame_000123.npy")),
            Some(123)
        );
        assert_eq!(super::frame_index(Path::new("7.png")), Some(7));
        assert_eq!(super::frame_index(Path::new("x.png")), None);
    }
}
