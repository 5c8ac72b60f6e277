//! The `fusionseg` command line: a thin layer over the library. Each subcommand lives in its
//! own file with its clap `Args` and a `run` function.

mod align;
mod bench;
pub use bench::BenchOptions;
mod boxes;
mod calibrate;
mod demo;
mod detect;
mod eval;
mod gbdt;
mod infer;
mod info;
mod models;
mod synth;
mod toolnet_h;
mod track;
mod track_session;
mod train;
mod warp;
mod weights;

use clap::{Parser, Subcommand};
use std::process::ExitCode;

/// Sensor-fusion segmentation on wgpu compute shaders.
#[derive(Parser)]
#[command(name = "fusionseg", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// GPU adapters found and the one in use.
    Info(info::Args),
    /// Benchmarks (ops, models, fusion, all): median timings as a table.
    Bench(bench::Args),
    /// Every architecture with its parameter count and FLOPs.
    Models(models::Args),
    /// Weight files: seeded initialisation.
    Weights(weights::Args),
    /// Run a model on `.npy` tensors or images.
    Infer(infer::Args),
    /// Instrument tracking over a frame sequence (seed 000).
    Track(track::Args),
    /// Camera calibration (PnP).
    Calibrate(calibrate::Args),
    /// Synthetic data sets with ground truth.
    Synth(synth::Args),
    /// Segmentation and COCO detection metrics.
    Eval(eval::Args),
    /// Boxes from a confidence map (connected components).
    Boxes(boxes::Args),
    /// RGB–thermal alignment of a pair or a whole trip.
    Align(align::Args),
    /// Warp an image by a homography.
    Warp(warp::Args),
    /// Train the FCAE, the few-label segmentor or the WNet family.
    Train(train::Args),
    /// The main job on embedded defaults: tracking and RGB–thermal detection, with tables.
    Demo(demo::Args),
    /// Batch detection over a directory of RGB–thermal pairs.
    Detect(detect::Args),
    /// The GBDT baseline (seed 000 [10]): confidence maps from a model file.
    Gbdt(gbdt::Args),
}

/// Parses the command line, runs the subcommand and reports errors without panicking.
pub fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Info(a) => info::run(a),
        Command::Bench(a) => bench::run(a),
        Command::Models(a) => models::run(a),
        Command::Weights(a) => weights::run(a),
        Command::Infer(a) => infer::run(a),
        Command::Track(a) => track::run(a),
        Command::Calibrate(a) => calibrate::run(a),
        Command::Synth(a) => synth::run(a),
        Command::Eval(a) => eval::run(a),
        Command::Boxes(a) => boxes::run(a),
        Command::Align(a) => align::run(a),
        Command::Warp(a) => warp::run(a),
        Command::Train(a) => train::run(a),
        Command::Demo(a) => demo::run(a),
        Command::Detect(a) => detect::run(a),
        Command::Gbdt(a) => gbdt::run(a),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}
