//! `fusionseg train dcgan`: the DCGAN of seed 000 §III.B (eq. (1)) on unlabelled endoscope
//! frames with the seed's settings (α = 0.0005, 8 epochs, batch 16, flip/scale/rotation), a
//! 4 × 4 grid of generated samples per epoch, checkpoints and resume as the other trainers.

use super::train::{output, parse_size, parse_widths, Common};
use fusionseg::error::Result;
use fusionseg::train::augment::AugmentConfig;
use fusionseg::train::commands::JobReport;
use fusionseg::train::dcgan::DcganConfig;
use fusionseg::train::dcgan_job::{run_dcgan, DcganJob};
use std::path::PathBuf;

/// Arguments of `fusionseg train dcgan`.
#[derive(clap::Args)]
pub struct Args {
    #[command(flatten)]
    common: Common,
    /// Unlabelled frames, spread evenly over video 1 (with `--data-seed`: its 1800 frames;
    /// more than that draws frames again, each time with its own augmentation).
    #[arg(long, default_value_t = 200)]
    frames: usize,
    /// Frame size WIDTHxHEIGHT (the segmentor must use the same).
    #[arg(long, default_value = "160x120", value_parser = parse_size)]
    size: (usize, usize),
    /// ToolNet-C extractor widths (D's first four layers).
    #[arg(long, default_value = "16,32,64,128")]
    widths: String,
    /// Epochs (seed 000: 8).
    #[arg(long, default_value_t = 8)]
    epochs: usize,
    /// Mini-batch size (seed 000: 16).
    #[arg(long, default_value_t = 16)]
    batch: usize,
    /// Learning rate of G and D (seed 000: 0.0005).
    #[arg(long, default_value_t = 5e-4)]
    lr: f32,
    /// Length of the noise vector z.
    #[arg(long, default_value_t = fusionseg::nn::models::dcgan::DEFAULT_Z_DIM)]
    z_dim: usize,
    /// Sample-grid prefix: PREFIX.epochNN.png after every epoch (default: beside --out).
    #[arg(long)]
    samples: Option<PathBuf>,
}

/// Runs the job; returns the report and whether to print it as JSON.
pub fn train(a: Args) -> Result<(JobReport, bool)> {
    let (source, o) = output(&a.common);
    let job = DcganJob {
        source,
        frames: a.frames,
        size: a.size,
        widths: parse_widths(&a.widths)?,
        config: DcganConfig {
            epochs: a.epochs,
            batch_size: a.batch,
            lr: a.lr,
            z_dim: a.z_dim,
            optimizer: fusionseg::train::toolnet::adam(),
            augment: AugmentConfig::flip_scale_rotate(),
            seed: a.common.seed,
        },
        samples: a.samples,
    };
    Ok((run_dcgan(&job, &o)?, a.common.json))
}
