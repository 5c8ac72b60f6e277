//! `fusionseg synth endoscope|maritime`: deterministic synthetic data sets with ground truth.

use crate::error::Result;
use crate::synth::{MaritimeConfig, MaritimeGenerator};
use clap::Subcommand;
use indicatif::{ProgressBar, ProgressStyle};
use std::path::PathBuf;

/// Arguments of `fusionseg synth`.
#[derive(clap::Args)]
pub struct Args {
    #[command(subcommand)]
    which: Which,
}

#[derive(Subcommand)]
enum Which {
    /// Maritime RGB–thermal trips (seed 001 §3): calib.json, trip_XXX/…, gt_*.json.
    Maritime(MaritimeArgs),
}

#[derive(clap::Args)]
struct MaritimeArgs {
    /// Seed: the same seed gives the same data set.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Number of trips.
    #[arg(long, default_value_t = 2)]
    trips: usize,
    /// Frames per trip.
    #[arg(long, default_value_t = 10)]
    frames: usize,
    /// Resolution scale (1: thermal 640×512, RGB 960×540).
    #[arg(long, default_value_t = 1.0)]
    scale: f64,
    /// Fraction of night trips.
    #[arg(long, default_value_t = 0.3)]
    night_fraction: f64,
    /// Output folder.
    #[arg(long)]
    out: PathBuf,
}

fn progress(total: u64) -> ProgressBar {
    let pb = ProgressBar::new(total);
    if let Ok(style) = ProgressStyle::with_template("{bar:40} {pos}/{len} frames {elapsed}") {
        pb.set_style(style);
    }
    pb
}

/// Runs `fusionseg synth`.
pub fn run(args: Args) -> Result<()> {
    match args.which {
        Which::Maritime(a) => {
            let g = MaritimeGenerator::new(MaritimeConfig {
                seed: a.seed,
                trips: a.trips,
                frames: a.frames,
                scale: a.scale,
                night_fraction: a.night_fraction,
            })?;
            let pb = progress((a.trips * a.frames) as u64);
            g.write(&a.out, &|| pb.inc(1))?;
            pb.finish_and_clear();
            eprintln!(
                "{} trips × {} frames → {}",
                a.trips,
                a.frames,
                a.out.display()
            );
            Ok(())
        }
    }
}
