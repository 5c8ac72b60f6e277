//! ToolNet-H [14]: the registered model builds with PyTorch-style names and ToolNet-C's input
//! and output contract; CPU and GPU agree on an odd size with the plan's buffers poisoned; the
//! multi-scale training form adds one output per side and is removed again without touching a
//! parameter; a few epochs of the seed's trainer lower the loss; `train toolnet-h` writes a
//! weight file that `infer` and `track --weights` take.

use fusionseg::backend::cpu::CpuBackend;
use fusionseg::backend::Backend;
use fusionseg::nn::graph::Op;
use fusionseg::nn::models::toolnet_h::{with_side_outputs, without_side_outputs, SCALES};
use fusionseg::nn::models::{ModelConfig, ModelKind, OutputKind};
use fusionseg::train::fit::{fit, FitIo};
use fusionseg::train::toolnet::labelled;
use fusionseg::train::toolnet_h::config;
use fusionseg::Tensor;
use std::path::PathBuf;
use std::process::Command;

mod common;
use common::backends::Tolerance;
use common::gpu;

fn tmp_dir(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("fusionseg-toolnet-h-{tag}-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

#[test]
fn builds_with_pytorch_names_and_toolnet_c_contract() {
    let k = ModelKind::parse("ToolNet-H").unwrap();
    assert_eq!(k, ModelKind::ToolNetH);
    assert_eq!(k.input_names(), &["rgb"]);
    assert_eq!(k.output_kind(), OutputKind::Softmax);
    let g = k.build(&ModelConfig::seeded(1)).unwrap();
    let names: Vec<&str> = g.nodes.iter().map(|n| n.name.as_str()).collect();
    for n in [
        "stages.0.0.conv",
        "stages.0.1.bn",
        "stages.3.pool",
        "side.2",
        "fuse",
    ] {
        assert!(names.contains(&n), "{n} missing from {names:?}");
    }
    assert_eq!(g.outputs.len(), 1);
    let shapes = g.infer_shapes(&[[1, 3, 37, 29]]).unwrap();
    assert_eq!(shapes[g.outputs[0]], k.output_shape(1, 37, 29));
    assert_eq!(k.output_shape(1, 37, 29), [1, 2, 18, 14]);
    let params = g.parameter_count();
    assert!((250_000..350_000).contains(&params), "{params} parameters");
}

#[test]
fn side_outputs_are_added_for_training_and_removed_after() {
    let g = ModelKind::ToolNetH.build(&ModelConfig::seeded(2)).unwrap();
    let t = with_side_outputs(&g).unwrap();
    assert_eq!(t.outputs.len(), 1 + SCALES);
    let shapes = t.infer_shapes(&[[1, 3, 40, 48]]).unwrap();
    for (s, &o) in t.outputs[1..].iter().enumerate() {
        assert_eq!(shapes[o], [1, 2, 40 >> s, 48 >> s], "side {s}");
        assert!(matches!(t.nodes[o].op, Op::Softmax));
    }
    assert_eq!(without_side_outputs(t), g);
    let c = ModelKind::ToolNetC.build(&ModelConfig::seeded(2)).unwrap();
    assert!(with_side_outputs(&c).is_none());
}

#[test]
fn cpu_and_gpu_agree_on_an_odd_size() {
    let Some(gpu) = gpu(module_path!()) else {
        return;
    };
    let g = ModelKind::ToolNetH.build(&ModelConfig::seeded(7)).unwrap();
    let x = Tensor::random([1, 3, 37, 51], 3, 0.0, 255.0);
    let want = CpuBackend::new()
        .compile(&g, &[x.shape()])
        .unwrap()
        .run(&[&x])
        .unwrap()
        .remove(0);
    let mut plan = gpu.compile_gpu(&g, &[x.shape()]).unwrap();
    plan.poison(f32::NAN);
    let got = fusionseg::backend::Plan::run(&mut plan, &[&x])
        .unwrap()
        .remove(0);
    assert_eq!(got.shape(), [1, 2, 18, 25]);
    Tolerance::GPU_PARITY.assert_close(
        "toolnet-h cpu vs gpu",
        &want.shape(),
        got.data(),
        want.data(),
    );
}

/// A bright disc on a darker textured background and its mask.
fn frame(i: u64, h: usize, w: usize) -> (Tensor, Tensor) {
    let mut x = Tensor::random([1, 3, h, w], i, 20.0, 90.0);
    let mut m = Tensor::zeros([1, 1, h, w]);
    let (cy, cx, r) = (
        (h / 2) as f32,
        (w / 3 + (i % 7) as usize) as f32,
        h as f32 / 4.0,
    );
    for y in 0..h {
        for xx in 0..w {
            if ((y as f32 - cy).powi(2) + (xx as f32 - cx).powi(2)).sqrt() < r {
                m.data_mut()[y * w + xx] = 1.0;
                for c in 0..3 {
                    x.data_mut()[(c * h + y) * w + xx] += 120.0;
                }
            }
        }
    }
    (x, m)
}

#[test]
fn the_seeds_trainer_lowers_the_multi_scale_loss() {
    let g = ModelKind::ToolNetH
        .build(&ModelConfig {
            widths: Some(vec![4, 6, 8, 8]),
            seed: 3,
        })
        .unwrap();
    let train = labelled("train", (0..6).map(|i| frame(i, 32, 32)).collect()).unwrap();
    let val = labelled("val", (10..12).map(|i| frame(i, 32, 32)).collect()).unwrap();
    let cfg = config(4, 3e-3, 1);
    assert_eq!(cfg.batch_size, 1);
    let out = fit(
        with_side_outputs(&g).unwrap(),
        &train,
        Some(&val),
        &cfg,
        &FitIo::default(),
    )
    .unwrap();
    let h = &out.progress.history;
    assert!(h.last().unwrap().train_loss < h[0].train_loss, "{h:?}");
    // Every parameter trains (no frozen part), the side heads included.
    let before = g.nodes.iter().find(|n| n.name == "side.3").unwrap();
    let after = out.last.nodes.iter().find(|n| n.name == "side.3").unwrap();
    assert_ne!(before.op, after.op);
}

#[test]
fn cli_train_then_infer_and_track() {
    let exe = env!("CARGO_BIN_EXE_fusionseg");
    let dir = tmp_dir("cli");
    let run = |args: &[&str]| {
        let out = Command::new(exe).args(args).output().unwrap();
        assert!(
            out.status.success(),
            "{args:?}: {}{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        );
    };
    let data = dir.join("data");
    let d = data.to_str().unwrap();
    run(&[
        "synth",
        "endoscope",
        "--seed",
        "4",
        "--frames",
        "60",
        "--test-frames",
        "2",
        "--out",
        d,
    ]);
    let w = dir.join("toolnet-h.safetensors");
    run(&[
        "train",
        "toolnet-h",
        "--data",
        d,
        "--train-frames",
        "2",
        "--val-frames",
        "1",
        "--size",
        "64x48",
        "--widths",
        "4,6,8,8",
        "--epochs",
        "1",
        "--quiet",
        "--out",
        w.to_str().unwrap(),
    ]);
    let out = dir.join("map.npy");
    let img = std::fs::read_dir(data.join("test/images"))
        .unwrap()
        .next()
        .unwrap()
        .unwrap()
        .path();
    run(&[
        "infer",
        "--model",
        "toolnet-h",
        "--weights",
        w.to_str().unwrap(),
        "--backend",
        "cpu",
        "--input",
        img.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_eq!(Tensor::read_npy(&out).unwrap().shape(), [1, 2, 120, 160]);
    run(&[
        "track",
        "--poses",
        &format!("{d}/test/poses_measured.json"),
        "--camera",
        &format!("{d}/camera.json"),
        "--instrument",
        &format!("{d}/instrument.json"),
        "--weights",
        w.to_str().unwrap(),
        "--frames",
        &format!("{d}/test/images"),
        "--backend",
        "cpu",
        "--out",
        dir.join("track").to_str().unwrap(),
    ]);
    assert!(dir.join("track/results.json").is_file());
}
