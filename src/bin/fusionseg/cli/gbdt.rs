//! `fusionseg train gbdt` and `fusionseg gbdt infer`: the GBDT baseline of seed 000 ([10]:
//! RGB, HSV and 32 Gabor features per pixel, boosted trees with the exponential loss).
//!
//! `gbdt infer` writes the `[1, 2, ⌈h/2⌉, ⌈w/2⌉]` confidence map (channel 1 = instrument) of an
//! image as `.npy`, or of every image of a directory into a directory (`NNNNN.png` →
//! `NNNNN.npy`), the layout `track --confidence` and `eval seg` read. Outputs are atomic.

use fusionseg::error::{Error, Result};
use fusionseg::gbdt::job::{run_gbdt, GbdtJob};
use fusionseg::gbdt::{BoostConfig, FeatureSpec, GbdtModel};
use fusionseg::nn::image_input::load_image;
use fusionseg::train::commands::JobReport;
use fusionseg::train::sources::Source;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// Arguments of `fusionseg train gbdt`.
#[derive(clap::Args)]
pub struct TrainArgs {
    /// Read data from a directory written by `fusionseg synth endoscope` (default: render in
    /// memory).
    #[arg(long)]
    data: Option<PathBuf>,
    /// Seed of the in-memory synthetic data set (when no --data).
    #[arg(long, default_value_t = 0)]
    data_seed: u64,
    /// Output model file (.json).
    #[arg(long)]
    out: PathBuf,
    /// Labelled training frames (seed 000: 30).
    #[arg(long, default_value_t = 30)]
    train_frames: usize,
    /// Labelled validation frames scored after training (seed 000: 20).
    #[arg(long, default_value_t = 20)]
    val_frames: usize,
    /// Held-out test frames (video 2) scored after training.
    #[arg(long, default_value_t = 0)]
    test_frames: usize,
    /// Frame size WIDTHxHEIGHT (the confidence map is half of it).
    #[arg(long, default_value = "320x240", value_parser = super::train::parse_size)]
    size: (usize, usize),
    /// Weak classifiers (seed 000: 32).
    #[arg(long, default_value_t = 32)]
    estimators: usize,
    /// Maximum tree depth (seed 000: 5).
    #[arg(long, default_value_t = 5)]
    depth: usize,
    /// Learning rate (seed 000: 0.1).
    #[arg(long, default_value_t = 0.1)]
    lr: f32,
    /// Histogram bins per feature (65536: scikit-learn's exact splits).
    #[arg(long, default_value_t = 255)]
    max_bins: usize,
    /// Print the report as JSON.
    #[arg(long)]
    json: bool,
}

/// Runs `fusionseg train gbdt`; returns the report and whether to print it as JSON.
pub fn train(a: TrainArgs) -> Result<(JobReport, bool)> {
    let job = GbdtJob {
        source: match a.data {
            Some(d) => Source::Dir(d),
            None => Source::Synth { seed: a.data_seed },
        },
        train_frames: a.train_frames,
        val_frames: a.val_frames,
        test_frames: a.test_frames,
        size: a.size,
        features: FeatureSpec::default(),
        config: BoostConfig {
            estimators: a.estimators,
            max_depth: a.depth,
            learning_rate: a.lr,
            max_bins: a.max_bins,
        },
        out: a.out,
        command: std::env::args().collect::<Vec<_>>().join(" "),
    };
    Ok((run_gbdt(&job)?, a.json))
}

/// Arguments of `fusionseg gbdt`.
#[derive(clap::Args)]
pub struct Args {
    #[command(subcommand)]
    command: Command,
}

#[derive(clap::Subcommand)]
enum Command {
    /// Confidence maps of an image or a directory of images.
    Infer(InferArgs),
}

#[derive(clap::Args)]
struct InferArgs {
    /// Model file from `fusionseg train gbdt`.
    #[arg(long)]
    model: PathBuf,
    /// An image, or a directory of images (PNG, JPEG, TIFF).
    #[arg(long)]
    input: PathBuf,
    /// Output `.npy` for an image, a directory for a directory.
    #[arg(long)]
    out: PathBuf,
}

fn is_image(p: &Path) -> bool {
    p.extension()
        .and_then(|e| e.to_str())
        .map(|e| e.to_ascii_lowercase())
        .is_some_and(|e| ["png", "jpg", "jpeg", "tif", "tiff"].contains(&e.as_str()))
}

fn infer_one(model: &GbdtModel, input: &Path, out: &Path) -> Result<Vec<usize>> {
    let rgb = load_image(input, 3, 255.0)?;
    let map = model.confidence(&rgb)?;
    map.write_npy(out)?;
    Ok(map.shape().to_vec())
}

/// Runs `fusionseg gbdt`.
pub fn run(args: Args) -> Result<()> {
    let Command::Infer(a) = args.command;
    let model = GbdtModel::load(&a.model)?;
    let t0 = Instant::now();
    if a.input.is_dir() {
        let mut images: Vec<PathBuf> = std::fs::read_dir(&a.input)
            .map_err(|e| Error::io(&a.input, e))?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| is_image(p))
            .collect();
        images.sort();
        if images.is_empty() {
            return Err(Error::Invalid(format!(
                "{}: no PNG, JPEG or TIFF image",
                a.input.display()
            )));
        }
        for img in &images {
            let stem = img.file_stem().unwrap_or_default().to_string_lossy();
            infer_one(&model, img, &a.out.join(format!("{stem}.npy")))?;
        }
        eprintln!(
            "gbdt: {} maps in {:.1} ms/frame → {}",
            images.len(),
            t0.elapsed().as_secs_f64() * 1e3 / images.len() as f64,
            a.out.display()
        );
    } else {
        let shape = infer_one(&model, &a.input, &a.out)?;
        eprintln!(
            "gbdt: {} → {shape:?} in {:.1} ms → {}",
            a.input.display(),
            t0.elapsed().as_secs_f64() * 1e3,
            a.out.display()
        );
    }
    Ok(())
}
