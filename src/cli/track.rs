//! `fusionseg track`: instrument tracking over a frame sequence (seed 000 §IV–V).
//!
//! Per frame (the frames the poses file lists): the foreground confidence map — from ToolNet-C
//! run through `crate::backend` on the frame image (`--weights`), or a `.npy` map
//! (`--confidence DIR`) — and the kinematic pose give the final mask at the input resolution
//! (`masks/frame_NNNNNN.png`) and a result record (`results.csv`, `results.json`). A bad frame
//! (missing or unreadable file, wrong map size, instrument behind the camera) is reported and
//! skipped (the filter keeps its state); the summary lists every skip. Outputs are atomic.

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
    /// needed with `--weights`.
    #[arg(long)]
    frames: Option<PathBuf>,
    /// Pose file (`.json` or `.csv`, see docs/tracking.md).
    #[arg(long)]
    poses: PathBuf,
    /// Camera JSON.
    #[arg(long)]
    camera: PathBuf,
    /// Instrument JSON.
    #[arg(long)]
    instrument: PathBuf,
    /// ToolNet-C safetensors weights: run the CNN on each frame.
    #[arg(long, conflicts_with = "confidence")]
    weights: Option<PathBuf>,
    /// Directory of `.npy` confidence maps (`[1,2,h,w]` → channel 1, `[h,w]`/`[1,1,h,w]` → the
    /// map), named with the frame index as trailing digits.
    #[arg(long)]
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
    /// κ size (odd).
    #[arg(long, default_value_t = 25)]
    kernel: usize,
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

/// Runs `fusionseg track`.
pub fn run(args: Args) -> Result<()> {
    let mode: Mode = args.mode.parse()?;
    let camera = Camera::load(&args.camera)?;
    let instrument = Instrument::load(&args.instrument)?;
    let poses = load_poses(&args.poses)?;
    let use_gpu = match args.backend.as_str() {
        "cpu" => None,
        "gpu" => Some(GpuContext::new()?),
        "auto" => GpuContext::new().ok(),
        b => {
            return Err(Error::Invalid(format!(
                "--backend {b:?}: expected cpu, gpu or auto"
            )))
        }
    };
    // Map source.
    enum Source {
        Npy(BTreeMap<u64, PathBuf>),
        Cnn {
            frames: BTreeMap<u64, PathBuf>,
            plan: Box<dyn crate::backend::Plan>,
        },
    }
    let source = match (&args.weights, &args.confidence) {
        (Some(w), None) => {
            let dir = args
                .frames
                .as_ref()
                .ok_or_else(|| Error::Invalid("--weights needs --frames DIR".into()))?;
            let (_, graph) =
                crate::nn::models::load_model(w, Some(crate::nn::models::ModelKind::ToolNetC))?;
            let shape = [1, 3, camera.height as usize, camera.width as usize];
            let plan = match &use_gpu {
                Some(ctx) => crate::backend::gpu::GpuBackend::from_context(ctx.clone())
                    .compile(&graph, &[shape])?,
                None => crate::backend::cpu::CpuBackend::new().compile(&graph, &[shape])?,
            };
            Source::Cnn {
                frames: index_dir(dir, &["png", "jpg", "jpeg", "tif", "tiff"])?,
                plan,
            }
        }
        (None, Some(d)) => Source::Npy(index_dir(d, &["npy"])?),
        _ => {
            return Err(Error::Invalid(
                "give exactly one of --weights FILE or --confidence DIR".into(),
            ))
        }
    };
    let evaluator: Box<dyn LikelihoodEvaluator> = match &use_gpu {
        Some(ctx) => Box::new(GpuEvaluator::new(ctx.clone())?),
        None => Box::new(CpuEvaluator),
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
    let cam_size = (camera.width, camera.height);
    let mut tracker = Tracker::new(cfg, camera, &instrument, evaluator)?;
    eprintln!(
        "track: {} frames, mode {}, likelihood on {}",
        poses.frames.len(),
        args.mode,
        tracker.backend_name()
    );

    let masks = args.out.join("masks");
    std::fs::create_dir_all(&masks).map_err(|e| Error::io(&masks, e))?;
    let bar = indicatif::ProgressBar::new(poses.frames.len() as u64);
    let mut source = source;
    let mut records = Vec::new();
    let mut skipped: Vec<(u64, String)> = Vec::new();
    for (frame, pose) in &poses.frames {
        bar.inc(1);
        let result = (|| -> Result<FrameRecord> {
            let (w, h, data) = match &mut source {
                Source::Npy(files) => {
                    let p = files.get(frame).ok_or_else(|| {
                        Error::Invalid(format!("no confidence map for frame {frame}"))
                    })?;
                    map_from_npy(p)?
                }
                Source::Cnn { frames, plan } => {
                    let p = frames
                        .get(frame)
                        .ok_or_else(|| Error::Invalid(format!("no image for frame {frame}")))?;
                    let rgb = load_rgb(p, cam_size)?;
                    let out = plan.run(&[&rgb])?;
                    let s = out[0].shape();
                    (s[3] as u32, s[2] as u32, out[0].plane(0, 1).to_vec())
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
    }
    bar.finish_and_clear();
    crate::io::write_atomic(
        &args.out.join("results.csv"),
        records_csv(&records).as_bytes(),
    )?;
    let json = serde_json::json!({
        "mode": args.mode,
        "backend": tracker.backend_name(),
        "frames": records,
        "skipped": skipped.iter().map(|(f, e)| serde_json::json!({"frame": f, "error": e})).collect::<Vec<_>>(),
    });
    crate::io::write_atomic(
        &args.out.join("results.json"),
        serde_json::to_string_pretty(&json)
            .map_err(|e| Error::Invalid(e.to_string()))?
            .as_bytes(),
    )?;
    let reinit = records
        .iter()
        .filter(|r| r.filter.as_ref().is_some_and(|f| f.unreliable))
        .count();
    println!(
        "tracked {} frame(s), skipped {}, {} unreliable (re-initialised); outputs in {}",
        records.len(),
        skipped.len(),
        reinit,
        args.out.display()
    );
    for (f, e) in &skipped {
        println!("  skipped frame {f}: {e}");
    }
    if records.is_empty() {
        return Err(Error::Invalid("no frame could be tracked".into()));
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
