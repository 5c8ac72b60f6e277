//! `fusionseg demo`: the main job on embedded defaults (see [`fusionseg::demo`]).

use fusionseg::demo::{self, DemoConfig};
use fusionseg::error::Result;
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
    /// Seed of the synthetic maritime data.
    #[arg(long, default_value_t = 7)]
    seed: u64,
    /// Seeds of the endoscope test videos, comma-separated (keep them apart from the
    /// training seed 0 and the calibration seeds 1–6); the default's 500 frames match the
    /// seed's test set.
    #[arg(long, default_value = "7,8,9,10,11", value_delimiter = ',')]
    tracking_seeds: Vec<u64>,
    /// Endoscope test frames per video.
    #[arg(long, default_value_t = 100)]
    frames: u64,
    /// Difficulty of the endoscope videos.
    #[arg(long, value_enum, default_value = "normal")]
    difficulty: fusionseg::synth::Difficulty,
    /// Magnitude of the endoscope videos' kinematic errors (as `synth endoscope
    /// --pose-error`; default: the difficulty's, 0.65 for normal).
    #[arg(long)]
    pose_error: Option<f64>,
    /// How far one endoscope video's look differs from another's (as `synth endoscope
    /// --scene-variety`; default: the difficulty's).
    #[arg(long)]
    scene_variety: Option<f64>,
    /// Weights for the "ToolNet-C with DCGAN" row instead of the embedded default (ToolNet-C,
    /// ToolNet-H or a GBDT model file).
    #[arg(long)]
    toolnet: Option<PathBuf>,
    /// Run only the seed 000 part (instrument tracking).
    #[arg(long, conflicts_with = "detection_only")]
    tracking_only: bool,
    /// Run only the seed 001 part (RGB–thermal detection).
    #[arg(long)]
    detection_only: bool,
    /// Maritime trips (the second one at night; fog, glare and night as the generator's
    /// defaults draw them).
    #[arg(long, default_value_t = DemoConfig::default().trips)]
    trips: usize,
    /// Frame pairs per trip.
    #[arg(long, default_value_t = DemoConfig::default().frames_per_trip)]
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
        tracking_seeds: a.tracking_seeds,
        tracking_frames: a.frames,
        difficulty: a.difficulty,
        knob_overrides: fusionseg::synth::KnobOverrides {
            pose_error: a.pose_error,
            scene_variety: a.scene_variety,
            ..Default::default()
        },
        toolnet: a.toolnet,
        tracking: !a.detection_only,
        detection: !a.tracking_only,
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
