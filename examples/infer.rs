//! Library inference in four steps: model from a weight file, backend, plan, run.
//!
//! ```text
//! cargo run --example infer                      # WNet-S, seeded weights written to a temp file
//! cargo run --example infer -- toolnet-c         # another model
//! cargo run --example infer -- wnet-s W.safetensors gpu
//! cargo run --example infer -- toolnet-c - gpu      # `-`: seeded weights, GPU backend
//! ```
//!
//! Arguments (all optional, positional): model name (default `wnet-s`), weight file (default:
//! seeded random weights written first, as `fusionseg weights init` would), backend `cpu`
//! (default) or `gpu`. The inputs are seeded random tensors at 1×C×128×160 in the model's
//! value range; the example prints the output shape and the confidence range.

use fusionseg::backend::cpu::CpuBackend;
use fusionseg::backend::gpu::GpuBackend;
use fusionseg::backend::Backend;
use fusionseg::nn::models::{load_model, ModelConfig, ModelKind};
use fusionseg::nn::weights::{self, Precision};
use fusionseg::Tensor;
use std::path::PathBuf;

fn main() -> std::process::ExitCode {
    match run() {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            std::process::ExitCode::FAILURE
        }
    }
}

fn run() -> fusionseg::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let kind = ModelKind::parse(args.first().map_or("wnet-s", String::as_str))?;

    // 1. A weight file: the one given, or seeded random weights saved with their metadata.
    let path = match args.get(1).filter(|p| !p.is_empty() && *p != "-") {
        Some(p) => PathBuf::from(p),
        None => {
            let p = std::env::temp_dir().join(format!("fusionseg-example-{}.safetensors", kind));
            let cfg = ModelConfig::seeded(7);
            let graph = kind.build(&cfg)?;
            let meta = weights::model_metadata(kind.name(), &kind.widths(&cfg)?);
            weights::save(&graph, &p, &meta, Precision::F32)?;
            p
        }
    };

    // 2. The model: architecture from the file's metadata, every tensor checked and loaded.
    let (kind, graph) = load_model(&path, Some(kind))?;
    println!(
        "{} from {}: {} parameters",
        kind.display_name(),
        path.display(),
        graph.parameter_count()
    );

    // 3. A backend and a plan for one input size (BatchNorm folded, buffers allocated once).
    let backend: Box<dyn Backend> = match args.get(2).map(String::as_str) {
        Some("gpu") => Box::new(GpuBackend::new()?),
        _ => Box::new(CpuBackend::new()),
    };
    let (h, w) = (128, 160);
    let inputs: Vec<Tensor> = kind
        .input_channels()
        .iter()
        .enumerate()
        .map(|(i, &c)| Tensor::random([1, c, h, w], i as u64, 0.0, kind.input_max()))
        .collect();
    let shapes: Vec<_> = inputs.iter().map(Tensor::shape).collect();
    kind.check_inputs(&shapes)?;
    let mut plan = backend.compile(&graph, &shapes)?;

    // 4. Run (as many times as there are frames) and turn the output into a confidence map.
    let refs: Vec<&Tensor> = inputs.iter().collect();
    let out = kind.confidence(plan.run(&refs)?.remove(0));
    let (lo, hi) = out
        .data()
        .iter()
        .fold((f32::INFINITY, f32::NEG_INFINITY), |(a, b), &v| {
            (a.min(v), b.max(v))
        });
    println!(
        "{} on {}: output {:?}, confidence in [{lo:.3}, {hi:.3}]",
        kind,
        backend.name(),
        out.shape()
    );
    Ok(())
}
