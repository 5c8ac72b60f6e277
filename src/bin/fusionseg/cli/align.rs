//! `fusionseg align`: alignment of one RGB–thermal pair or of whole trips (seed 001 §3.4, §3.6).

use fusionseg::align::homography::Homography;
use fusionseg::align::matcher::{FeatureMatcher, OrbMatcher, SuperGlueMatcher, SuperPointMatcher};
use fusionseg::align::motion_model::Model;
use fusionseg::align::pair::{align_pair_with, AlignOptions, Method};
use fusionseg::align::raster::Raster;
use fusionseg::align::superglue::{SuperGlue, SuperGlueOptions};
use fusionseg::align::superpoint::{SuperPoint, SuperPointOptions};
use fusionseg::align::trip::{align_trip_dir, list_trip_frames, TripOptions};
use fusionseg::align::Calibration;
use fusionseg::backend::cpu::CpuBackend;
use fusionseg::backend::gpu::GpuBackend;
use fusionseg::backend::select::{select, select_with_reason};
use fusionseg::backend::Backend;
use fusionseg::error::{Error, Result};
use fusionseg::nn::models::superpoint::DESCRIPTOR_DIM;
use std::path::{Path, PathBuf};

/// Arguments of `fusionseg align`.
#[derive(clap::Args)]
pub struct Args {
    #[command(subcommand)]
    command: Command,
}

#[derive(clap::Subcommand)]
enum Command {
    /// Align one RGB image onto one thermal image.
    Pair(PairArgs),
    /// Accumulate correspondences over a trip (or every `trip_*` folder of a data set).
    Trip(TripArgs),
}

/// Arguments of `fusionseg align pair`.
#[derive(clap::Args)]
struct PairArgs {
    /// RGB (moving) image.
    #[arg(long)]
    rgb: PathBuf,
    /// Thermal (fixed) image.
    #[arg(long)]
    thermal: PathBuf,
    /// Calibration JSON (docs/calibration.md); without it the pre-alignment is the identity and
    /// both images must have one size (this also registers two images of one modality).
    #[arg(long)]
    calib: Option<PathBuf>,
    /// Fine-alignment method.
    #[arg(long, value_enum, default_value = "features")]
    method: Method,
    /// Model for the features method.
    #[arg(long, value_enum, default_value = "affine")]
    model: Model,
    /// Treat both images as one modality (no RGB colour inversion).
    #[arg(long)]
    same_modality: bool,
    /// Where the features method gets its correspondences: `orb` (built in), `superpoint`
    /// (learned keypoints matched as mutual nearest neighbours; needs `--superpoint`) or
    /// `superglue` (SuperPoint keypoints matched by SuperGlue; needs `--superpoint` and
    /// `--superglue`).
    #[arg(long, value_enum, default_value = "orb")]
    matcher: MatcherKind,
    /// SuperPoint weights (safetensors, Magic Leap's parameter names; convert the public
    /// checkpoint with `scripts/convert_checkpoint.py`).
    #[arg(long)]
    superpoint: Option<PathBuf>,
    /// SuperGlue weights (safetensors, Magic Leap's parameter names, indoor or outdoor;
    /// convert the public checkpoint with `scripts/convert_checkpoint.py`).
    #[arg(long)]
    superglue: Option<PathBuf>,
    /// Backend of the SuperPoint and SuperGlue networks: `cpu`, `gpu` or `auto`.
    #[arg(long, default_value = "auto")]
    backend: String,
    /// Write the full RGB → thermal homography here as JSON.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Machine-readable output.
    #[arg(long)]
    json: bool,
}

/// Arguments of `fusionseg align trip`.
#[derive(clap::Args)]
struct TripArgs {
    /// A trip folder (`NNNN_rgb.png`, `NNNN_thermal.png`) or a data set holding `trip_*` folders.
    #[arg(long)]
    dir: PathBuf,
    /// Calibration JSON (default: `DIR/calib.json`, then `DIR/../calib.json`).
    #[arg(long)]
    calib: Option<PathBuf>,
    /// Correspondences to collect before estimating.
    #[arg(long, default_value_t = 3500)]
    min_correspondences: usize,
    /// Model of the fine correction.
    #[arg(long, value_enum, default_value = "affine")]
    model: Model,
    /// Where the features method gets its correspondences: `orb` (built in), `superpoint`
    /// (learned keypoints matched as mutual nearest neighbours; needs `--superpoint`) or
    /// `superglue` (SuperPoint keypoints matched by SuperGlue; needs `--superpoint` and
    /// `--superglue`).
    #[arg(long, value_enum, default_value = "orb")]
    matcher: MatcherKind,
    /// SuperPoint weights (safetensors, Magic Leap's parameter names; convert the public
    /// checkpoint with `scripts/convert_checkpoint.py`).
    #[arg(long)]
    superpoint: Option<PathBuf>,
    /// SuperGlue weights (safetensors, Magic Leap's parameter names, indoor or outdoor;
    /// convert the public checkpoint with `scripts/convert_checkpoint.py`).
    #[arg(long)]
    superglue: Option<PathBuf>,
    /// Backend of the SuperPoint and SuperGlue networks: `cpu`, `gpu` or `auto`.
    #[arg(long, default_value = "auto")]
    backend: String,
    /// Write each trip's result as `alignment.json` inside the trip folder.
    #[arg(long)]
    write: bool,
    /// Machine-readable output.
    #[arg(long)]
    json: bool,
}

/// The correspondence source of the features method.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
enum MatcherKind {
    /// ORB-like binary features, Hamming matching.
    Orb,
    /// SuperPoint keypoints and descriptors, mutual nearest neighbours.
    Superpoint,
    /// SuperPoint keypoints and descriptors, SuperGlue matching.
    Superglue,
}

/// The matcher the flags ask for; a learned matcher without its weights, or weights the
/// matcher does not use, is an error naming the flags.
fn make_matcher(
    kind: MatcherKind,
    weights: Option<&Path>,
    superglue: Option<&Path>,
    backend: &str,
) -> Result<Box<dyn FeatureMatcher>> {
    if let (Some(_), MatcherKind::Orb | MatcherKind::Superpoint) = (superglue, kind) {
        return Err(Error::Invalid(
            "--superglue is given but --matcher is not superglue; add --matcher superglue".into(),
        ));
    }
    match (kind, weights) {
        (MatcherKind::Orb, None) => Ok(Box::new(OrbMatcher)),
        (MatcherKind::Orb, Some(_)) => Err(Error::Invalid(
            "--superpoint is given but --matcher is orb; add --matcher superpoint".into(),
        )),
        (MatcherKind::Superpoint, None) => Err(Error::Invalid(
            "--matcher superpoint needs --superpoint WEIGHTS.safetensors".into(),
        )),
        (MatcherKind::Superpoint, Some(w)) => {
            let net = SuperPoint::load(w, select(backend)?, SuperPointOptions::default())?;
            Ok(Box::new(SuperPointMatcher::new(net)))
        }
        (MatcherKind::Superglue, None) => Err(Error::Invalid(
            "--matcher superglue needs --superpoint WEIGHTS.safetensors (keypoints) and \
             --superglue WEIGHTS.safetensors"
                .into(),
        )),
        (MatcherKind::Superglue, Some(w)) => {
            let sg = superglue.ok_or_else(|| {
                Error::Invalid("--matcher superglue needs --superglue WEIGHTS.safetensors".into())
            })?;
            let chosen = select_with_reason(backend)?;
            // One device for both networks.
            let second: Box<dyn Backend> = match &chosen.context {
                Some(ctx) => Box::new(GpuBackend::from_context(ctx.clone())),
                None => Box::new(CpuBackend::new()),
            };
            let superpoint = SuperPoint::load(w, chosen.backend, SuperPointOptions::default())?;
            let superglue = SuperGlue::load(sg, second, SuperGlueOptions::default())?;
            let d = superglue.config().descriptor_dim;
            if d != DESCRIPTOR_DIM {
                return Err(Error::Weights(vec![format!(
                    "SuperGlue weights {}: descriptor size {d} ('final_proj.weight' \
                     [{d}, {d}, 1]) does not match SuperPoint's {DESCRIPTOR_DIM}",
                    sg.display()
                )]));
            }
            Ok(Box::new(SuperGlueMatcher {
                superpoint,
                superglue,
            }))
        }
    }
}

/// Runs `fusionseg align`.
pub fn run(args: Args) -> Result<()> {
    match args.command {
        Command::Pair(a) => run_pair(a),
        Command::Trip(a) => run_trip(a),
    }
}

fn print_h(name: &str, h: &Homography) {
    println!("{name}:");
    for r in &h.m {
        println!("  [{:>12.6} {:>12.6} {:>12.4}]", r[0], r[1], r[2]);
    }
}

fn run_pair(a: PairArgs) -> Result<()> {
    let rgb = Raster::load(&a.rgb)?;
    let thermal = Raster::load(&a.thermal)?;
    let base = if a.same_modality {
        AlignOptions::same_modality()
    } else {
        AlignOptions::default()
    };
    let opts = AlignOptions {
        calibration: a.calib.as_deref().map(Calibration::load).transpose()?,
        method: a.method,
        model: a.model,
        ..base
    };
    let mut matcher = make_matcher(
        a.matcher,
        a.superpoint.as_deref(),
        a.superglue.as_deref(),
        &a.backend,
    )?;
    let al = align_pair_with(&rgb, &thermal, &opts, matcher.as_mut())?;
    if let Some(out) = &a.out {
        al.full.save_json(out)?;
    }
    if a.json {
        let text = serde_json::to_string_pretty(&al)
            .map_err(|e| Error::Invalid(format!("serialising the alignment: {e}")))?;
        println!("{text}");
        return Ok(());
    }
    let d = &al.decomposition;
    println!(
        "method {:?} ({}), model {}",
        al.method,
        matcher.name(),
        al.model
    );
    print_h("pre-alignment H_R→T (eq. (3.3))", &al.prealign);
    print_h("fine correction H_F", &al.fine);
    print_h("full H^F = H_F·H_R→T (eq. (3.10))", &al.full);
    println!(
        "estimate: scale {:.5}, rotation {:.4}°, translation ({:.3}, {:.3}) px",
        d.scale, d.rotation_deg, d.tx, d.ty
    );
    println!(
        "matches {}, inliers {}, confidence {:.3}, accepted {}{}",
        al.matches,
        al.inliers,
        al.confidence,
        al.accepted,
        al.reason
            .as_ref()
            .map(|r| format!(" ({r})"))
            .unwrap_or_default()
    );
    Ok(())
}

/// The trip folders under `dir`: `dir` itself when it holds frames, else its `trip_*` folders.
fn trip_dirs(dir: &Path) -> Result<Vec<PathBuf>> {
    if !list_trip_frames(dir)?.is_empty() {
        return Ok(vec![dir.to_path_buf()]);
    }
    let mut out = Vec::new();
    for e in std::fs::read_dir(dir).map_err(|e| Error::io(dir, e))? {
        let p = e.map_err(|e| Error::io(dir, e))?.path();
        if p.is_dir() && !list_trip_frames(&p)?.is_empty() {
            out.push(p);
        }
    }
    out.sort();
    if out.is_empty() {
        return Err(Error::Invalid(format!(
            "{}: no trip folders with NNNN_rgb.png / NNNN_thermal.png pairs",
            dir.display()
        )));
    }
    Ok(out)
}

fn run_trip(a: TripArgs) -> Result<()> {
    let calib_path = match &a.calib {
        Some(p) => p.clone(),
        None => [a.dir.join("calib.json"), a.dir.join("../calib.json")]
            .into_iter()
            .find(|p| p.exists())
            .ok_or_else(|| {
                Error::Invalid(format!(
                    "{}: no calib.json found; pass --calib FILE",
                    a.dir.display()
                ))
            })?,
    };
    let cal = Calibration::load(&calib_path)?;
    let opts = AlignOptions {
        calibration: Some(cal.clone()),
        model: a.model,
        ..Default::default()
    };
    let topts = TripOptions {
        min_correspondences: a.min_correspondences,
        ..Default::default()
    };
    let mut matcher = make_matcher(
        a.matcher,
        a.superpoint.as_deref(),
        a.superglue.as_deref(),
        &a.backend,
    )?;
    let dirs = trip_dirs(&a.dir)?;
    let bar = indicatif::ProgressBar::new(dirs.len() as u64);
    let mut results = Vec::new();
    for d in &dirs {
        let r = align_trip_dir(d, &opts, &topts, matcher.as_mut())?;
        // a trip with a known residual (synthetic data) reports its true error
        let residual = d.join("residual.json");
        let err = if residual.exists() {
            let truth =
                Homography::load_json(&residual)?.compose(&cal.homography_rgb_to_thermal()?);
            let (w, h) = (cal.thermal.width as usize, cal.thermal.height as usize);
            Some(
                r.full
                    .compose(&truth.inverse()?)
                    .mean_corner_error(&Homography::identity(), w, h),
            )
        } else {
            None
        };
        if a.write {
            let text = serde_json::to_string_pretty(&r)
                .map_err(|e| Error::Invalid(format!("serialising the alignment: {e}")))?;
            fusionseg::io::write_atomic(&d.join("alignment.json"), text.as_bytes())?;
        }
        results.push((d.clone(), r, err));
        bar.inc(1);
    }
    bar.finish_and_clear();
    if a.json {
        let v: Vec<_> = results
            .iter()
            .map(|(d, r, e)| serde_json::json!({"trip": d, "alignment": r, "corner_error_px": e}))
            .collect();
        let text = serde_json::to_string_pretty(&v)
            .map_err(|e| Error::Invalid(format!("serialising the alignment: {e}")))?;
        println!("{text}");
        return Ok(());
    }
    for (d, r, e) in &results {
        let dc = &r.decomposition;
        println!(
            "{}: {} correspondences from {}/{} frames (coverage {:.2}), {} inliers; scale {:.5}, rotation {:.4}°, translation ({:.3}, {:.3}); accepted {}{}{}",
            d.display(),
            r.correspondences,
            r.frames_contributing,
            r.frames_added,
            r.coverage,
            r.inliers,
            dc.scale,
            dc.rotation_deg,
            dc.tx,
            dc.ty,
            r.accepted,
            r.reason.as_ref().map(|x| format!(" ({x})")).unwrap_or_default(),
            e.map(|x| format!("; corner error vs residual.json {x:.3} px")).unwrap_or_default()
        );
        print_h("  H^F", &r.full);
    }
    Ok(())
}
