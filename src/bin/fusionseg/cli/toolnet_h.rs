//! `fusionseg train toolnet-h`: ToolNet-H [14] on few labelled endoscope frames with the seed's
//! settings (α = 0.001, 50 epochs, Adam 0.5/0.99, no augmentation) and the multi-scale loss.

use super::train::{output, parse_size, Common};
use fusionseg::error::{Error, Result};
use fusionseg::train::commands::JobReport;
use fusionseg::train::toolnet_h::{run_toolnet_h, ToolNetHJob};

/// Arguments of `fusionseg train toolnet-h`.
#[derive(clap::Args)]
pub struct Args {
    #[command(flatten)]
    common: Common,
    /// Labelled training frames (seed 000: 30).
    #[arg(long, default_value_t = 30)]
    train_frames: usize,
    /// Labelled validation frames (seed 000: 20).
    #[arg(long, default_value_t = 20)]
    val_frames: usize,
    /// Held-out frames scored after training.
    #[arg(long, default_value_t = 0)]
    test_frames: usize,
    /// Frame size WIDTHxHEIGHT.
    #[arg(long, default_value = "160x120", value_parser = parse_size)]
    size: (usize, usize),
    /// Stage widths (default 16,32,64,128).
    #[arg(long)]
    widths: Option<String>,
    /// Epochs (seed 000: 50).
    #[arg(long, default_value_t = 50)]
    epochs: usize,
    /// Learning rate (seed 000: 0.001).
    #[arg(long, default_value_t = 1e-3)]
    lr: f32,
}

/// Runs the job; returns the report and whether to print it as JSON.
pub fn train(a: Args) -> Result<(JobReport, bool)> {
    let (source, o) = output(&a.common);
    let widths = a
        .widths
        .as_deref()
        .map(|w| {
            fusionseg::nn::weights::parse_widths(w)
                .map_err(|e| Error::Invalid(format!("--widths: {e}")))
        })
        .transpose()?;
    let job = ToolNetHJob {
        source,
        train_frames: a.train_frames,
        val_frames: a.val_frames,
        test_frames: a.test_frames,
        size: a.size,
        widths,
        epochs: a.epochs,
        lr: a.lr,
        seed: a.common.seed,
    };
    Ok((run_toolnet_h(&job, &o)?, a.common.json))
}
