//! The GBDT segmenter end to end: training on synthetic labelled frames gives a usable
//! confidence map of ToolNet-C's shape; the model file round-trips exactly; truncated, foreign,
//! other-model and non-finite files are errors naming the file; the Gabor kernel on the GPU
//! matches its CPU twin on odd sizes with the output poisoned; `train gbdt` and `gbdt infer`
//! work from the command line, and `gbdt infer`'s maps feed `track` (particle filter).

use fusionseg::gbdt::gabor::{filter_cpu, GaborBank};
use fusionseg::gbdt::gpu::GpuGabor;
use fusionseg::gbdt::{BoostConfig, FeatureSpec, GbdtModel};
use fusionseg::train::sources::{endoscope_labelled, Source};
use fusionseg::Tensor;
use std::path::{Path, PathBuf};
use std::process::Command;

mod common;
use common::backends::Tolerance;
use common::gpu_context;

fn tmp_dir(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("fusionseg-gbdt-{tag}-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn small_model() -> (GbdtModel, Vec<(Tensor, Tensor)>) {
    let (train, _, test) =
        endoscope_labelled(&Source::Synth { seed: 5 }, 3, 0, 2, (64, 48)).unwrap();
    let cfg = BoostConfig {
        estimators: 6,
        ..BoostConfig::default()
    };
    (
        GbdtModel::train(FeatureSpec::default(), cfg, &train).unwrap(),
        test,
    )
}

#[test]
fn confidence_map_file_round_trip_and_bad_files() {
    let (model, test) = small_model();
    let (rgb, _) = &test[0];
    let map = model.confidence(rgb).unwrap();
    assert_eq!(map.shape(), [1, 2, 24, 32]);
    for (bg, fg) in map.plane(0, 0).iter().zip(map.plane(0, 1)) {
        assert!((0.0..=1.0).contains(fg) && (bg + fg - 1.0).abs() < 1e-6);
    }
    let dir = tmp_dir("file");
    let path = dir.join("gbdt.json");
    model.save(&path).unwrap();
    let loaded = GbdtModel::load(&path).unwrap();
    assert_eq!(loaded, model);
    assert_eq!(loaded.confidence(rgb).unwrap(), map);

    let text = std::fs::read_to_string(&path).unwrap();
    let expect_err = |name: &str, contents: &[u8], needle: &str| {
        let p = dir.join(name);
        std::fs::write(&p, contents).unwrap();
        let e = GbdtModel::load(&p).unwrap_err().to_string();
        assert!(e.contains(name) && e.contains(needle), "{name}: {e}");
    };
    expect_err(
        "truncated.json",
        &text.as_bytes()[..text.len() / 2],
        "truncated",
    );
    let safetensors =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("assets/models/toolnet-c.safetensors");
    expect_err(
        "weights.json",
        &std::fs::read(safetensors).unwrap(),
        "not a GBDT model",
    );
    expect_err(
        "other.json",
        text.replace("fusionseg-gbdt", "fusionseg-forest")
            .as_bytes(),
        "format is 'fusionseg-forest'",
    );
    let mut v: serde_json::Value = serde_json::from_str(&text).unwrap();
    v["ensemble"]["trees"][0]["value"][1] = serde_json::json!(1e39);
    expect_err("inf.json", v.to_string().as_bytes(), "non-finite");
    let mut v: serde_json::Value = serde_json::from_str(&text).unwrap();
    v["ensemble"]["init"] = serde_json::Value::Null;
    expect_err("null.json", v.to_string().as_bytes(), "malformed");
    let mut v: serde_json::Value = serde_json::from_str(&text).unwrap();
    v["ensemble"]["trees"][2]["feature"][0] = serde_json::json!(38);
    expect_err("feature.json", v.to_string().as_bytes(), "feature 38");
    let mut v: serde_json::Value = serde_json::from_str(&text).unwrap();
    v["features"]["gabor"]["orientations"] = serde_json::json!(4);
    expect_err("names.json", v.to_string().as_bytes(), "feature names");
    let e = GbdtModel::load(&dir.join("missing.json"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("missing.json"), "{e}");
}

#[test]
fn gabor_gpu_matches_cpu_on_odd_sizes() {
    let Some(ctx) = gpu_context(module_path!()) else {
        return;
    };
    let bank = GaborBank::default();
    let kernels = bank.kernels();
    let mut gpu = GpuGabor::new(ctx, &kernels).unwrap();
    gpu.poison = Some(f32::NAN);
    for (i, (w, h)) in [(37usize, 23usize), (5, 41)].into_iter().enumerate() {
        let grey = Tensor::random([1, 1, h, w], 30 + i as u64, 0.0, 1.0).into_data();
        let want = filter_cpu(&grey, w, h, &bank);
        let got = gpu.filter(&grey, w, h).unwrap();
        assert_eq!(got.len(), want.len());
        for (f, (g, c)) in got.iter().zip(&want).enumerate() {
            let what = format!("{w}×{h} filter {f} gpu vs cpu");
            Tolerance::GPU_PARITY.assert_close(&what, &[1, 1, h, w], g, c);
        }
    }
}

#[test]
fn cli_train_infer_and_eval() {
    let exe = env!("CARGO_BIN_EXE_fusionseg");
    let dir = tmp_dir("cli");
    let data = dir.join("data");
    let run = |args: &[&str]| {
        let out = Command::new(exe).args(args).output().unwrap();
        assert!(
            out.status.success(),
            "{args:?}: {}{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        );
        String::from_utf8_lossy(&out.stdout).into_owned()
    };
    let d = data.to_str().unwrap();
    // The clean look: three training frames are enough there for a usable model, which is what
    // this pipeline test needs (the calibrated default is measured in docs/training.md).
    run(&[
        "synth",
        "endoscope",
        "--seed",
        "2",
        "--frames",
        "60",
        "--test-frames",
        "3",
        "--difficulty",
        "clean",
        "--out",
        d,
    ]);
    let model = dir.join("gbdt.json");
    let m = model.to_str().unwrap();
    let report = run(&[
        "train",
        "gbdt",
        "--data",
        d,
        "--train-frames",
        "3",
        "--val-frames",
        "2",
        "--test-frames",
        "3",
        "--json",
        "--out",
        m,
    ]);
    let r: serde_json::Value = serde_json::from_str(&report).unwrap();
    assert_eq!(r["task"], "gbdt");
    let test_dsc = r["test"]["test"]["mdsc"].as_f64().unwrap();
    assert!(test_dsc > 0.5 && test_dsc <= 1.0, "{report}");
    let maps = dir.join("maps");
    run(&[
        "gbdt",
        "infer",
        "--model",
        m,
        "--input",
        &format!("{d}/test/images"),
        "--out",
        maps.to_str().unwrap(),
    ]);
    let names: Vec<_> = std::fs::read_dir(&maps)
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert_eq!(names.len(), 3, "{names:?}");
    let first = std::fs::read_dir(&maps)
        .unwrap()
        .next()
        .unwrap()
        .unwrap()
        .path();
    assert_eq!(Tensor::read_npy(&first).unwrap().shape(), [1, 2, 120, 160]);
    // The maps feed the tracker: `cnn` mode thresholds them and upsamples to the frame size.
    let tracked = dir.join("track");
    run(&[
        "track",
        "--poses",
        &format!("{d}/test/poses_measured.json"),
        "--camera",
        &format!("{d}/camera.json"),
        "--instrument",
        &format!("{d}/instrument.json"),
        "--confidence",
        maps.to_str().unwrap(),
        "--mode",
        "pf",
        "--backend",
        "cpu",
        "--out",
        tracked.to_str().unwrap(),
    ]);
    let eval = run(&[
        "eval",
        "seg",
        "--protocol",
        "seed000",
        "--threshold",
        "0.5",
        "--pred",
        &format!("{}/masks", tracked.display()),
        "--gt",
        &format!("{d}/test/masks"),
    ]);
    assert!(eval.to_lowercase().contains("dsc"), "{eval}");
    // A bad model file stops `gbdt infer` with the file named and writes nothing.
    let bad = dir.join("bad.json");
    std::fs::write(&bad, b"{\"format\": \"fusionseg-gbdt\", \"version\": 1").unwrap();
    let out = Command::new(exe)
        .args([
            "gbdt",
            "infer",
            "--model",
            bad.to_str().unwrap(),
            "--input",
            &format!("{d}/test/images"),
            "--out",
        ])
        .arg(dir.join("none"))
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("bad.json") && err.contains("truncated"),
        "{err}"
    );
    assert!(!dir.join("none").exists());
}
