//! `fusionseg models`: every architecture with its inputs, parameter count (and seed 001
//! Table 5.1's) and convolution FLOPs at a given input size.

use fusionseg::error::Result;
use fusionseg::nn::models::{ModelConfig, ModelKind, OutputKind};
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
    /// `None` where the size is below the model's smallest input side.
    gflops: Option<f64>,
}

/// Runs `fusionseg models`.
pub fn run(args: Args) -> Result<()> {
    fusionseg::tensor::check_image_size("--width/--height", args.width, args.height)?;
    let mut entries = Vec::new();
    for kind in ModelKind::ALL {
        let shapes: Vec<_> = kind
            .input_channels()
            .iter()
            .map(|&c| [1, c, args.height, args.width])
            .collect();
        // A size too small for one model (MiT-based CMX needs 29) leaves its FLOPs out.
        let fits = args.height.min(args.width) >= kind.min_size();
        if fits {
            kind.check_inputs(&shapes)?;
        }
        let graph = kind.build(&ModelConfig::seeded(0))?;
        let [_, oc, oh, ow] = kind.output_shape(1, args.height, args.width);
        let output = match kind.output_kind() {
            _ if !fits => format!("needs at least {0}×{0}", kind.min_size()),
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
            gflops: if fits {
                Some(graph.flops(&shapes)? as f64 / 1e9)
            } else {
                None
            },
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
        "{:<11} {:<18} {:>10} {:>9} {:>9}  output",
        "model", "inputs", "params", "Tab.5.1", "GFLOPs"
    );
    for e in &entries {
        let reference = e
            .table_5_1_params_m
            .map_or("-".to_string(), |r| format!("{r:.2}M"));
        let gflops = e.gflops.map_or("-".to_string(), |g| format!("{g:.2}"));
        println!(
            "{:<11} {:<18} {:>10} {:>9} {:>9}  {}",
            e.name,
            e.inputs.join(","),
            e.params,
            reference,
            gflops,
            e.output
        );
    }
    println!(
        "(FLOPs: 2 per multiply-accumulate of the convolutions at {}×{})",
        args.height, args.width
    );
    Ok(())
}
