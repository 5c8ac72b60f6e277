//! Model-level tests: every architecture built, saved, loaded and run through the backends.
//!
//! * weights round-trip: init → save → load into a differently seeded graph → identical
//!   outputs through the CPU backend (f32), close outputs from an f16 file;
//! * a file with a missing, an extra and a mis-shaped tensor → one error naming all three;
//! * `load_model` honours the file's metadata and refuses a file for another model;
//! * per model, CPU vs GPU (lavapipe) at 1×C×48×64 and 1×C×40×56 within
//!   `Tolerance::GPU_PARITY`, `1e-5 + 1e-4·|y|` (skipped with a message when no adapter
//!   exists, unless `FUSIONSEG_REQUIRE_GPU` is set), and the ResNet models also at 1×C×37×45
//!   (RTFNet18's and GMNet18's absolute tolerance grows with the largest output,
//!   `1e-5 + 1e-4·max|y|`).

use fusionseg::backend::cpu::CpuBackend;
use fusionseg::backend::Backend;
use fusionseg::nn::models::{load_model, ModelConfig, ModelKind};
use fusionseg::nn::weights::{self, NamedTensor, Precision};
use fusionseg::{Error, Shape, Tensor};
use std::collections::BTreeMap;
use std::path::PathBuf;

mod common;
use common::backends::Tolerance;
use common::gpu;

/// The ResNet-18 models' outputs leave ~70 convs whose maps are far larger than most of the
/// output (RTFNet18's last block ends in a 1-channel ReLU and a 1×1 conv; GMNet18's map spans
/// 400× from its peak), so the rounding of the two backends' different summation orders is
/// bounded relative to the output's peak as well. (GMNet18 joined when the CPU's dense convs
/// moved from im2col to the direct loop: one of 2240 values then differed by 2.7·10⁻⁵ at
/// |y| = 0.15, max |y| 63, i.e. 4·10⁻⁷ of the peak.)
const RESNET_PARITY: Tolerance = Tolerance {
    peak: 1e-4,
    ..Tolerance::GPU_PARITY
};

/// Outputs with f16 weights against those with the f32 originals: f16 rounds every weight by
/// up to 2⁻¹¹ of itself and the network adds those up, so 2% of the value and of the peak.
const F16_WEIGHTS: Tolerance = Tolerance {
    atol: 0.0,
    rtol: 2e-2,
    peak: 2e-2,
};

fn tmp_dir(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("fusionseg-models-{tag}-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// Seeded inputs of `n×h×w` for `kind`, in its value range.
fn inputs(kind: ModelKind, n: usize, h: usize, w: usize, seed: u64) -> Vec<Tensor> {
    kind.input_channels()
        .iter()
        .enumerate()
        .map(|(i, &c)| Tensor::random([n, c, h, w], seed + i as u64, 0.0, kind.input_max()))
        .collect()
}

fn shapes(xs: &[Tensor]) -> Vec<Shape> {
    xs.iter().map(Tensor::shape).collect()
}

fn run(backend: &dyn Backend, g: &fusionseg::nn::Graph, xs: &[Tensor]) -> Tensor {
    let mut plan = backend.compile(g, &shapes(xs)).unwrap();
    let refs: Vec<&Tensor> = xs.iter().collect();
    plan.run(&refs).unwrap().remove(0)
}

/// Small widths keep the CPU round-trip tests fast; architecture wiring is unchanged.
fn small(kind: ModelKind) -> ModelConfig {
    let widths = match kind {
        ModelKind::ToolNetC | ModelKind::ToolNetH => vec![8, 12, 16, 20],
        ModelKind::RTFNet18 => vec![4, 8, 8, 16],
        // Stage widths divisible by CMX's heads {1, 2, 5, 8}, then the decoder width.
        ModelKind::CmxB0 | ModelKind::CmxB2 => vec![8, 8, 10, 16, 16],
        // Five encoder widths, then the MLP decoder's.
        ModelKind::WNetMLP | ModelKind::WNetCMX => vec![4, 8, 8, 12, 16, 8],
        _ => vec![4, 8, 8, 12, 16],
    };
    ModelConfig {
        widths: Some(widths),
        seed: 11,
    }
}

#[test]
fn weights_round_trip_gives_identical_outputs() {
    let dir = tmp_dir("roundtrip");
    for kind in ModelKind::ALL {
        let cfg = small(kind);
        let g = kind.build(&cfg).unwrap();
        let path = dir.join(format!("{}.safetensors", kind.name()));
        let meta = weights::model_metadata(kind.name(), &kind.widths(&cfg).unwrap());
        weights::save(&g, &path, &meta, Precision::F32).unwrap();
        let (k, loaded) = load_model(&path, Some(kind)).unwrap();
        assert_eq!(k, kind);
        assert_eq!(loaded, g, "{}", kind.name());
        let xs = inputs(kind, 1, 32, 40, 7);
        let a = run(&CpuBackend::new(), &g, &xs);
        let b = run(&CpuBackend::new(), &loaded, &xs);
        assert_eq!(a.shape(), kind.output_shape(1, 32, 40));
        assert_eq!(a, b, "{}: outputs differ after the round trip", kind.name());
        assert!(a.data().iter().all(|v| v.is_finite()));
    }
}

#[test]
fn f16_weights_load_widened() {
    let dir = tmp_dir("f16");
    let kind = ModelKind::WNetS;
    let cfg = small(kind);
    let g = kind.build(&cfg).unwrap();
    let path = dir.join("wnet.safetensors");
    let meta = weights::model_metadata(kind.name(), &kind.widths(&cfg).unwrap());
    weights::save(&g, &path, &meta, Precision::F16).unwrap();
    let (_, loaded) = load_model(&path, None).unwrap();
    let xs = inputs(kind, 2, 32, 32, 3);
    let a = run(&CpuBackend::new(), &g, &xs);
    let b = run(&CpuBackend::new(), &loaded, &xs);
    F16_WEIGHTS.assert_close("wnet-s f16 weights", &a.shape(), b.data(), a.data());
}

#[test]
fn bad_file_reports_every_problem_at_once() {
    let dir = tmp_dir("bad");
    let kind = ModelKind::UNetS;
    let cfg = small(kind);
    let g = kind.build(&cfg).unwrap();
    let mut ts = weights::named_tensors(&g);
    ts.retain(|t| t.name != "dec.1.up.bn.running_var");
    let t = ts.iter_mut().find(|t| t.name == "head.weight").unwrap();
    *t = NamedTensor {
        name: t.name.clone(),
        shape: vec![2, 4, 1, 1],
        data: vec![0.0; 8],
    };
    ts.push(NamedTensor {
        name: "enc.9.convs.0.conv.weight".into(),
        shape: vec![1, 1, 1, 1],
        data: vec![1.0],
    });
    let meta = weights::model_metadata(kind.name(), &kind.widths(&cfg).unwrap());
    let bytes = weights::tensors_to_bytes(&ts, &meta, Precision::F32).unwrap();
    let path = dir.join("bad.safetensors");
    std::fs::write(&path, bytes).unwrap();
    let err = load_model(&path, Some(kind)).unwrap_err();
    assert!(matches!(err, Error::Weights(_)), "{err}");
    let msg = err.to_string();
    for needle in [
        "bad.safetensors",
        "missing tensor 'dec.1.up.bn.running_var'",
        "'head.weight' has shape [2, 4, 1, 1], the model expects [1, 4, 1, 1]",
        "unexpected tensor 'enc.9.convs.0.conv.weight'",
    ] {
        assert!(msg.contains(needle), "'{needle}' not in:\n{msg}");
    }
}

#[test]
fn metadata_names_the_model() {
    let dir = tmp_dir("meta");
    let g = ModelKind::LNSegS.build(&small(ModelKind::LNSegS)).unwrap();
    let path = dir.join("lnseg.safetensors");
    let meta = weights::model_metadata("lnseg-s", &[4, 8, 8, 12, 16]);
    weights::save(&g, &path, &meta, Precision::F32).unwrap();
    let err = load_model(&path, Some(ModelKind::UNetS))
        .unwrap_err()
        .to_string();
    assert!(err.contains("for model 'lnseg-s', not 'unet-s'"), "{err}");
    // Without metadata (a state dict saved from PyTorch) the caller names the model and the
    // widths are read off the tensor shapes.
    weights::save(&g, &path, &BTreeMap::new(), Precision::F32).unwrap();
    let (kind, back) = load_model(&path, Some(ModelKind::LNSegS)).unwrap();
    assert_eq!((kind, &back), (ModelKind::LNSegS, &g));
    let err = load_model(&path, None).unwrap_err().to_string();
    assert!(err.contains("name the model"), "{err}");
}

fn parity(kind: ModelKind) {
    parity_at(kind, &[(48, 64), (40, 56)]);
}

fn parity_at(kind: ModelKind, sizes: &[(usize, usize)]) {
    let Some(gpu) = gpu(module_path!()) else {
        return;
    };
    let g = kind.build(&ModelConfig::seeded(21)).unwrap();
    for &(h, w) in sizes {
        let xs = inputs(kind, 1, h, w, 5);
        let want = run(&CpuBackend::new(), &g, &xs);
        let got = run(&gpu, &g, &xs);
        assert_eq!(got.shape(), kind.output_shape(1, h, w));
        let tolerance = match kind {
            ModelKind::RTFNet18 | ModelKind::GMNet18 => RESNET_PARITY,
            _ => Tolerance::GPU_PARITY,
        };
        let max = want.data().iter().fold(0f32, |m, v| m.max(v.abs()));
        tolerance.assert_close(
            &format!("{} on {} (max |y| {max})", kind.name(), gpu.name()),
            &want.shape(),
            got.data(),
            want.data(),
        );
    }
}

macro_rules! parity_tests {
    ($($name:ident => $kind:expr),* $(,)?) => {
        $(#[test] fn $name() { parity($kind); })*
    };
}

parity_tests! {
    gpu_parity_toolnet_c => ModelKind::ToolNetC,
    gpu_parity_unet_s => ModelKind::UNetS,
    gpu_parity_unet_s3 => ModelKind::UNetS3,
    gpu_parity_unet_s4 => ModelKind::UNetS4,
    gpu_parity_lnseg_s => ModelKind::LNSegS,
    gpu_parity_lnseg_s3 => ModelKind::LNSegS3,
    gpu_parity_lnseg_s4 => ModelKind::LNSegS4,
    gpu_parity_lnseg_ori => ModelKind::LNSegOri,
    gpu_parity_wnet_s => ModelKind::WNetS,
    gpu_parity_wnet_ns => ModelKind::WNetNS,
    gpu_parity_wnet_s_dp => ModelKind::WNetSDP,
    gpu_parity_rtfnet18 => ModelKind::RTFNet18,
    gpu_parity_wnet_s2l => ModelKind::WNetS2L,
    gpu_parity_wnet_mlp => ModelKind::WNetMLP,
    gpu_parity_wnet_cmx => ModelKind::WNetCMX,
    gpu_parity_wnet_cx => ModelKind::WNetCX,
    gpu_parity_gmnet18 => ModelKind::GMNet18,
}

/// The CMX crossovers at odd sides: FRM's pooled gates and the MLP decoder's resizes see
/// maps of sizes that do not halve evenly.
#[test]
fn gpu_parity_wnet_crossovers_at_odd_sizes() {
    parity_at(ModelKind::WNetCMX, &[(37, 45)]);
}

/// The ResNet models at odd sides, far from multiples of 32 (the decoder's map is resized).
#[test]
fn gpu_parity_resnet_models_at_odd_sizes() {
    parity_at(ModelKind::RTFNet18, &[(37, 45)]);
}

/// `fusionseg weights init` then `fusionseg infer` on a batch of two `.npy` inputs.
#[test]
fn cli_weights_init_and_infer() {
    let dir = tmp_dir("cli");
    let exe = env!("CARGO_BIN_EXE_fusionseg");
    let w = dir.join("unet.safetensors");
    let status = std::process::Command::new(exe)
        .args([
            "weights",
            "init",
            "--model",
            "unet-s4",
            "--widths",
            "4,8,8,12,16",
        ])
        .args(["--seed", "4", "--f16", "--out"])
        .arg(&w)
        .output()
        .unwrap();
    assert!(status.status.success(), "{status:?}");
    assert_eq!(weights::read_metadata(&w).unwrap()["widths"], "4,8,8,12,16");
    let rgb = dir.join("rgb.npy");
    let t = dir.join("t.npy");
    Tensor::random([2, 3, 24, 20], 1, 0.0, 1.0)
        .write_npy(&rgb)
        .unwrap();
    Tensor::random([2, 1, 24, 20], 2, 0.0, 1.0)
        .write_npy(&t)
        .unwrap();
    let y = dir.join("y.npy");
    let out = std::process::Command::new(exe)
        .args([
            "infer",
            "--model",
            "UNet-S4",
            "--backend",
            "cpu",
            "--weights",
        ])
        .arg(&w)
        .arg("--input")
        .arg(&rgb)
        .arg("--thermal")
        .arg(&t)
        .arg("--out")
        .arg(&y)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let y = Tensor::read_npy(&y).unwrap();
    assert_eq!(y.shape(), [2, 1, 24, 20]);
    assert!(
        y.data().iter().all(|v| (0.0..=1.0).contains(v)),
        "sigmoid applied"
    );

    let out = std::process::Command::new(exe)
        .args([
            "infer",
            "--model",
            "wnet-s",
            "--backend",
            "cpu",
            "--weights",
        ])
        .arg(&w)
        .arg("--input")
        .arg(&rgb)
        .arg("--out")
        .arg(dir.join("never.npy"))
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("for model 'unet-s4', not 'wnet-s'"), "{err}");
    assert!(!dir.join("never.npy").exists());
}

/// SA-Gate at its default widths and odd sides (`tests/sagate.rs` checks both outputs at a
/// small width).
#[test]
fn gpu_parity_sagate_models_at_odd_sizes() {
    parity_at(ModelKind::SAGate18, &[(37, 45)]);
    parity_at(ModelKind::SAGate18SingleLoss, &[(33, 31)]);
}

/// GMNet18-1L and GMNet34 at their default widths and odd sides (`tests/gmnet.rs` checks
/// both outputs at a small width).
#[test]
fn gpu_parity_gmnet_models_at_odd_sizes() {
    parity_at(ModelKind::GMNet18SingleLoss, &[(33, 31)]);
    parity_at(ModelKind::GMNet34, &[(37, 45)]);
}
