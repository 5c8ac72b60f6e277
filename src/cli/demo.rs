//! `fusionseg demo`: the main job on embedded defaults (see [`crate::demo`]).

use crate::demo::{self, DemoConfig};
use crate::error::Result;
use std::path::PathBuf;

/// Arguments of `fusionseg demo`; every one has a default, so `fusionseg demo` alone runs it.
#[derive(clap::Args)]
pub struct Args {
    /// Output directory for overlays, plots and report.json.
    #[arg(long, default_value = "out/demo")]
    out: PathBuf,
    /// `cpu`, `gpu` or `auto` (the GPU when an adapter exists).
    #[arg(long, default_value = "auto")]
    backend: String,
    /// Seed of the synthetic data and the particle filter.
    #[arg(long, default_value_t = 7)]
    seed: u64,
    /// Endoscope test frames.
    #[arg(long, default_value_t = 60)]
    frames: u64,
    /// Maritime trips (every second one at night).
    #[arg(long, default_value_t = 2)]
    trips: usize,
    /// Frame pairs per trip.
    #[arg(long, default_value_t = 8)]
    trip_frames: usize,
    /// Print the report as JSON instead of tables.
    #[arg(long)]
    json: bool,
}

/// Runs `fusionseg demo`.
pub fn run(a: Args) -> Result<()> {
    let cfg = DemoConfig {
        out_dir: a.out,
        backend: a.backend,
        seed: a.seed,
        tracking_frames: a.frames,
        trips: a.trips,
        frames_per_trip: a.trip_frames,
        progress: !a.json,
        ..DemoConfig::default()
    };
    let report = demo::run(&cfg)?;
    if a.json {
        println!(
            "{}",
            serde_json::to_string_pretty(&report).expect("report serialises")
        );
    } else {
        print!("{}", demo::tables::render(&report));
    }
    Ok(())
}
