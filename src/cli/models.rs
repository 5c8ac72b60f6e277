//! `fusionseg models`: every architecture with its inputs, parameter count (and seed 001
//! Table 5.1's) and convolution FLOPs at a given input size.

use crate::error::Result;
use crate::nn::models::{ModelConfig, ModelKind, OutputKind};
use serde::Serialize;

/// Arguments of `fusionseg models`.
#[derive(clap::Args)]
pub struct Args {
    /// Input height for the FLOP count.
    #[arg(long, default_value_t = 512)]
    pub height: usize,
    /// Input width for the FLOP count.
    #[arg(long, default_value_t = 640)]
    pub width: usize,
    /// Print JSON instead of a table.
    #[arg(long)]
    pub json: bool,
}

/// One line of the listing.
#[derive(Serialize)]
struct Entry {
    name: &'static str,
    display_name: &'static str,
    inputs: Vec<String>,
    output: String,
    widths: Vec<usize>,
    params: usize,
    table_5_1_params_m: Option<f64>,
    height: usize,
    width: usize,
    gflops: f64,
}

/// Runs `fusionseg models`.
pub fn run(args: Args) -> Result<()> {
    crate::tensor::check_image_size("--width/--height", args.width, args.height)?;
    let mut entries = Vec::new();
    for kind in ModelKind::ALL {
        let shapes: Vec<_> = kind
            .input_channels()
            .iter()
            .map(|&c| [1, c, args.height, args.width])
            .collect();
        kind.check_inputs(&shapes)?;
        let graph = kind.build(&ModelConfig::seeded(0))?;
        let [_, oc, oh, ow] = kind.output_shape(1, args.height, args.width);
        let output = match kind.output_kind() {
            OutputKind::Softmax => format!("softmax {oc}×{oh}×{ow} (ch 1 = instrument)"),
            OutputKind::Logit => format!("logit {oc}×{oh}×{ow}"),
        };
        entries.push(Entry {
            name: kind.name(),
            display_name: kind.display_name(),
            inputs: kind
                .input_names()
                .iter()
                .zip(kind.input_channels())
                .map(|(n, c)| format!("{n}:{c}"))
                .collect(),
            output,
            widths: kind.default_widths(),
            params: graph.parameter_count(),
            table_5_1_params_m: kind.reference_params_m(),
            height: args.height,
            width: args.width,
            gflops: graph.flops(&shapes)? as f64 / 1e9,
        });
    }
    if args.json {
        println!(
            "{}",
            serde_json::to_string_pretty(&entries).expect("entries serialise")
        );
        return Ok(());
    }
    println!(
        "{:<10} {:<18} {:>10} {:>9} {:>9}  output",
        "model", "inputs", "params", "Tab.5.1", "GFLOPs"
    );
    for e in &entries {
        let reference = e
            .table_5_1_params_m
            .map_or("-".to_string(), |r| format!("{r:.2}M"));
        println!(
            "{:<10} {:<18} {:>10} {:>9} {:>9.2}  {}",
            e.name,
            e.inputs.join(","),
            e.params,
            reference,
            e.gflops,
            e.output
        );
    }
    println!(
        "(FLOPs: 2 per multiply-accumulate of the convolutions at {}×{})",
        args.height, args.width
    );
    Ok(())
}
