//! `fusionseg weights init`: seeded random weights for an architecture, saved as
//! PyTorch-named safetensors with `model`/`widths` metadata.

use clap::Subcommand;
use fusionseg::error::{Error, Result};
use fusionseg::nn::models::{ModelConfig, ModelKind};
use fusionseg::nn::weights::{self, Precision};
use std::path::PathBuf;

/// Arguments of `fusionseg weights`.
#[derive(clap::Args)]
pub struct Args {
    #[command(subcommand)]
    action: Action,
}

#[derive(Subcommand)]
enum Action {
    /// Writes seeded random weights (Kaiming-normal convs, BatchNorm statistics away from
    /// the identity) for a model.
    Init(InitArgs),
}

/// Arguments of `fusionseg weights init`.
#[derive(clap::Args)]
pub struct InitArgs {
    /// Model name (`fusionseg models` lists them), e.g. `toolnet-c`, `wnet-s`.
    #[arg(long)]
    pub model: String,
    /// Channel widths, comma-separated (ToolNet-C: 4 values, UNet family: 5).
    #[arg(long, value_delimiter = ',')]
    pub widths: Option<Vec<usize>>,
    /// Seed of the random initialisation.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Store tensors as float16 instead of float32.
    #[arg(long)]
    pub f16: bool,
    /// Output `.safetensors` file (written atomically).
    #[arg(long)]
    pub out: PathBuf,
}

/// Runs `fusionseg weights`.
pub fn run(args: Args) -> Result<()> {
    match args.action {
        Action::Init(a) => init(a),
    }
}

fn init(a: InitArgs) -> Result<()> {
    let kind = ModelKind::parse(&a.model)?;
    let cfg = ModelConfig {
        widths: a.widths,
        seed: a.seed,
    };
    let widths = kind.widths(&cfg).map_err(|e| match e {
        Error::Invalid(m) => Error::Invalid(format!("--widths: {m}")),
        other => other,
    })?;
    let graph = kind.build(&cfg)?;
    let precision = if a.f16 {
        Precision::F16
    } else {
        Precision::F32
    };
    let meta = weights::model_metadata(kind.name(), &widths);
    weights::save(&graph, &a.out, &meta, precision)?;
    println!(
        "{}: {} parameters ({} tensors, {:?}) → {}",
        kind.name(),
        graph.parameter_count(),
        weights::named_tensors(&graph).len(),
        precision,
        a.out.display()
    );
    Ok(())
}
