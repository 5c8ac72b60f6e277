//! The `fusionseg` command line: a thin layer over the library. Each subcommand lives in its
//! own file with its clap `Args` and a `run` function.

mod align;
mod bench;
mod boxes;
mod calibrate;
mod dcgan;
mod demo;
mod detect;
mod distill;
mod eval;
mod gbdt;
mod infer;
mod info;
mod merge;
mod models;
mod synth;
mod toolnet_h;
mod track;
mod track_session;
mod train;
mod warp;
mod weights;

use clap::{CommandFactory, FromArgMatches, Parser, Subcommand};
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
    Track(Box<track::Args>),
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
    /// Join the output folders of a sharded `detect` (overlaps and gaps refused).
    Merge(merge::Args),
    /// Dataset distillation: embeddings, clustering and one image per sub-cluster.
    Distill(distill::Args),
    /// The GBDT baseline (seed 000 [10]): confidence maps from a model file.
    Gbdt(gbdt::Args),
}

/// Lets every (sub)command take negative numbers as flag values (`--threshold -5`), so that
/// they reach the flag's own check instead of being read as unknown flags.
fn with_negative_numbers(cmd: clap::Command) -> clap::Command {
    cmd.allow_negative_numbers(true)
        .mut_subcommands(with_negative_numbers)
}

/// Parses the command line, runs the subcommand and reports errors without panicking.
pub fn main() -> ExitCode {
    // A closed pipe (`fusionseg eval seg --json | head`) ends the process quietly, as it does
    // any Unix tool, instead of a panic in `println!`.
    #[cfg(unix)]
    // SAFETY: restoring the default disposition of SIGPIPE before any thread is started.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
    let matches = with_negative_numbers(Cli::command()).get_matches();
    let cli = Cli::from_arg_matches(&matches).unwrap_or_else(|e| e.exit());
    // A misspelt cap would otherwise only warn from deep inside the first CPU kernel.
    if let Err(e) = fusionseg::backend::cpu::isa::requested() {
        eprintln!("error: {e}");
        return ExitCode::FAILURE;
    }
    let result = match cli.command {
        Command::Info(a) => info::run(a),
        Command::Bench(a) => bench::run(a),
        Command::Models(a) => models::run(a),
        Command::Weights(a) => weights::run(a),
        Command::Infer(a) => infer::run(a),
        Command::Track(a) => track::run(*a),
        Command::Calibrate(a) => calibrate::run(a),
        Command::Synth(a) => synth::run(a),
        Command::Eval(a) => eval::run(a),
        Command::Boxes(a) => boxes::run(a),
        Command::Align(a) => align::run(a),
        Command::Warp(a) => warp::run(a),
        Command::Train(a) => train::run(a),
        Command::Demo(a) => demo::run(a),
        Command::Detect(a) => detect::run(a),
        Command::Merge(a) => merge::run(a),
        Command::Distill(a) => distill::run(a),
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
