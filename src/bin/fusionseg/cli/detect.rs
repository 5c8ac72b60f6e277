//! `fusionseg detect`: batch RGB–thermal detection over a directory or manifest of pairs
//! (see [`fusionseg::detect::batch`]).

use fusionseg::align::calibration::Calibration;
use fusionseg::align::trip::TripOptions;
use fusionseg::backend::select::select_with_reason;
use fusionseg::batch::Shard;
use fusionseg::detect::batch::{list_pairs, run as run_batch, DetectSettings};
use fusionseg::error::{Error, Result};
use fusionseg::nn::models::{load_model, ModelKind};
use std::path::PathBuf;

/// Arguments of `fusionseg detect`.
#[derive(clap::Args)]
pub struct Args {
    /// Directory of `NNNN_rgb.png` / `NNNN_thermal.png` pairs (optionally in `trip_*`
    /// subdirectories), or a manifest file of `trip,rgb_path,thermal_path` lines.
    #[arg(long)]
    pairs: PathBuf,
    /// Rig calibration JSON (docs/calibration.md).
    #[arg(long)]
    calib: PathBuf,
    /// Segmentation weights (safetensors; the model is read from their metadata).
    #[arg(long)]
    weights: PathBuf,
    /// The model, when the weights carry no metadata (default: from the file).
    #[arg(long)]
    model: Option<String>,
    /// Output directory.
    #[arg(long)]
    out: PathBuf,
    /// Confidence threshold for masks and boxes.
    #[arg(long, default_value_t = 0.5)]
    threshold: f32,
    /// Smallest component kept as a box, in pixels.
    #[arg(long, default_value_t = 2)]
    min_pixels: u64,
    /// Correspondences to accumulate per trip before estimating the fine alignment.
    #[arg(long, default_value_t = 3500)]
    min_correspondences: usize,
    /// Process only slice i of n (`i/n`, 0-based) of the pairs.
    #[arg(long, default_value = "0/1")]
    shard: String,
    /// `cpu`, `gpu` or `auto`.
    #[arg(long, default_value = "auto")]
    backend: String,
    /// Print the summary as JSON.
    #[arg(long)]
    json: bool,
}

/// Runs `fusionseg detect`.
pub fn run(a: Args) -> Result<()> {
    let shard: Shard = a.shard.parse()?;
    if !(0.0..=1.0).contains(&a.threshold) {
        return Err(Error::Invalid(format!(
            "--threshold {}: expected a value in [0, 1]",
            a.threshold
        )));
    }
    let expect = a.model.as_deref().map(ModelKind::parse).transpose()?;
    let (kind, graph) = load_model(&a.weights, expect)?;
    fusionseg::detect::rgbt_input::check_model(kind).map_err(|e| match e {
        Error::Invalid(m) => Error::format(&a.weights, m),
        other => other,
    })?;
    let calibration = Calibration::load(&a.calib)?;
    let listing = list_pairs(&a.pairs)?;
    let sel = select_with_reason(&a.backend)?;
    if !a.json {
        eprintln!(
            "detect: {} pairs, model {kind}, backend {} ({})",
            listing.pairs.len(),
            sel.backend.name(),
            sel.reason
        );
    }
    let settings = DetectSettings {
        calibration,
        threshold: a.threshold,
        min_pixels: a.min_pixels,
        trip: TripOptions {
            min_correspondences: a.min_correspondences,
            ..TripOptions::default()
        },
        shard,
        progress: !a.json,
    };
    let outcome = run_batch(
        &listing,
        kind,
        &graph,
        sel.backend.as_ref(),
        &settings,
        &a.out,
    )?;
    if a.json {
        println!(
            "{}",
            serde_json::to_string_pretty(&outcome).expect("outcome serialises")
        );
    } else {
        println!("detect: {}", outcome.summary);
        for (file, why) in &outcome.unpaired {
            println!("  skipped {file}: {why}");
        }
        for (trip, why) in &outcome.alignment_failures {
            println!("  trip {trip}: alignment failed ({why}); calibration alone used");
        }
        println!(
            "{} detections → {}",
            outcome.detections,
            a.out.join("detections.json").display()
        );
    }
    Ok(())
}
