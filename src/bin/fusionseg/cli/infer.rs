//! `fusionseg infer`: run a model from its weight file on `.npy` tensors or images.
//!
//! Inputs (see `nn::image_input::model_inputs`): `--input` is the RGB image for ToolNet-C,
//! the `-S3` models and WNet, the thermal image for UNet-S / LNSeg-S, and for the `-S4`
//! models a 4-channel `.npy` (R, G, B, thermal) or the RGB part with `--thermal`. `.npy`
//! inputs are NCHW float32 with any batch N ≥ 1 (already in the model's value range: [0,255]
//! for ToolNet-C, [0,1] otherwise); images are scaled to that range. The output `.npy` is the
//! confidence: ToolNet-C's softmax `[N, 2, ⌈H/2⌉, ⌈W/2⌉]` (channel 1 = instrument), the UNet
//! family's `sigmoid(logit)` `[N, 1, H, W]` (`--logits` keeps the raw logit). `--model gbdt`
//! runs a GBDT model file on an RGB image (`[1, 2, ⌈H/2⌉, ⌈W/2⌉]`, as `gbdt infer`). Written
//! atomically.

use fusionseg::backend::select::select;
use fusionseg::error::{Error, Result};
use fusionseg::nn::image_input::{is_npy, model_inputs};
use fusionseg::nn::models::{load_model, ModelKind, OutputKind};
use fusionseg::tensor::Tensor;
use std::path::PathBuf;
use std::time::Instant;

/// Arguments of `fusionseg infer`.
#[derive(clap::Args)]
pub struct Args {
    /// Model name (`fusionseg models` lists them), or `gbdt` for a GBDT model file.
    #[arg(long)]
    pub model: String,
    /// Weight file (`.safetensors`, PyTorch state_dict names; the `.json` model file for gbdt).
    #[arg(long)]
    pub weights: PathBuf,
    /// `cpu`, `gpu`, or `auto` (GPU when an adapter exists, else CPU).
    #[arg(long, default_value = "auto")]
    pub backend: String,
    /// Primary input: `.npy` (NCHW float32) or an image (PNG, JPEG, 16-bit PNG, TIFF).
    #[arg(long)]
    pub input: PathBuf,
    /// Thermal input for WNet (required) and the `-S4` models (optional).
    #[arg(long)]
    pub thermal: Option<PathBuf>,
    /// Write the raw logit instead of the sigmoid confidence (UNet family).
    #[arg(long)]
    pub logits: bool,
    /// Output `.npy`.
    #[arg(long)]
    pub out: PathBuf,
}

/// Refuses inputs holding NaN or ±∞, naming the file they came from.
fn check_finite(inputs: &[Tensor], args: &Args) -> Result<()> {
    let Some((i, v)) = inputs
        .iter()
        .flat_map(|t| t.data().iter().copied().enumerate())
        .find(|(_, v)| !v.is_finite())
    else {
        return Ok(());
    };
    let has_non_finite = |p: &&PathBuf| {
        is_npy(p) && Tensor::read_npy(p).is_ok_and(|t| t.data().iter().any(|v| !v.is_finite()))
    };
    let file = [Some(&args.input), args.thermal.as_ref()]
        .into_iter()
        .flatten()
        .find(has_non_finite)
        .unwrap_or(&args.input);
    Err(Error::format(
        file,
        format!("input holds a non-finite value ({v}, element {i}); inputs must be finite"),
    ))
}

/// `--model gbdt`: the GBDT baseline's model file on an RGB image (as `gbdt infer`).
fn run_gbdt(args: &Args) -> Result<()> {
    if args.thermal.is_some() || args.logits {
        return Err(Error::Invalid(
            "--model gbdt takes one RGB --input and gives probabilities (no --thermal, --logits)"
                .into(),
        ));
    }
    let model = fusionseg::gbdt::GbdtModel::load(&args.weights)?;
    let rgb = fusionseg::nn::image_input::load_image(&args.input, 3, 255.0)?;
    let t0 = Instant::now();
    let out = model.confidence(&rgb)?;
    out.write_npy(&args.out)?;
    eprintln!(
        "gbdt on cpu: input {:?} → {:?} in {:.1} ms → {}",
        rgb.shape(),
        out.shape(),
        t0.elapsed().as_secs_f64() * 1e3,
        args.out.display()
    );
    Ok(())
}

/// Runs `fusionseg infer`.
pub fn run(args: Args) -> Result<()> {
    if args.model == "gbdt" {
        return run_gbdt(&args);
    }
    let kind = ModelKind::parse(&args.model)?;
    if args.logits && kind.output_kind() == OutputKind::Softmax {
        return Err(Error::Invalid(format!(
            "--logits: {kind} ends in a softmax and has no logit output; drop the flag"
        )));
    }
    let (kind, graph) = load_model(&args.weights, Some(kind))?;
    let inputs = model_inputs(kind, &args.input, args.thermal.as_deref())?;
    check_finite(&inputs, &args)?;
    let shapes: Vec<_> = inputs.iter().map(Tensor::shape).collect();
    kind.check_inputs(&shapes)?;
    let backend = select(&args.backend)?;
    let t0 = Instant::now();
    let mut plan = backend.compile(&graph, &shapes)?;
    let compiled = t0.elapsed();
    let refs: Vec<&Tensor> = inputs.iter().collect();
    let t1 = Instant::now();
    let out = plan.run(&refs)?.remove(0);
    let ran = t1.elapsed();
    let out = if args.logits {
        out
    } else {
        kind.confidence(out)
    };
    out.write_npy(&args.out)?;
    eprintln!(
        "{kind} on {}: inputs {shapes:?} → {:?} in {:.1} ms (compile {:.1} ms) → {}",
        backend.name(),
        out.shape(),
        ran.as_secs_f64() * 1e3,
        compiled.as_secs_f64() * 1e3,
        args.out.display()
    );
    Ok(())
}
