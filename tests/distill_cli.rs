//! `fusionseg distill` on a small synthetic maritime data set: outputs, the even baseline,
//! `train wnet --data selection.json`, and the bad inputs (empty folder, unreadable image,
//! non-finite embedding, ε ≤ 0) as clear errors.

use fusionseg::distill::selection::SelectionFile;
use fusionseg::nn::graph::Op;
use fusionseg::nn::models::{ModelConfig, ModelKind};
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_fusionseg"))
}

fn ok(out: Output) -> String {
    assert!(
        out.status.success(),
        "stdout:\n{}\nstderr:\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

fn fails(out: Output) -> String {
    assert!(!out.status.success(), "expected a failure");
    let e = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(!e.contains("panicked"), "{e}");
    e
}

/// Shape of a 2-D `.npy` written by distill.
fn npy_shape(path: &Path) -> (usize, usize) {
    let t = fusionseg::Tensor::read_npy(path).unwrap();
    let s = t.shape();
    assert_eq!(&s[..2], &[1, 1]);
    assert!(t.data().iter().all(|v| v.is_finite()));
    (s[2], s[3])
}

fn synth(root: &Path, trips: usize, frames: usize) -> PathBuf {
    let data = root.join("data");
    ok(bin()
        .args(["synth", "maritime", "--seed", "3", "--scale", "0.1"])
        .args([
            "--trips",
            &trips.to_string(),
            "--frames",
            &frames.to_string(),
        ])
        .arg("--out")
        .arg(&data)
        .output()
        .unwrap());
    data
}

#[test]
fn distill_writes_selection_and_trains_on_it() {
    let root = std::env::temp_dir().join(format!("fusionseg_distill_cli_{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&root);
    let data = synth(&root, 3, 8);

    // The whole directory: each trip_NNN folder is a trip, only the RGB frames are read.
    let out = root.join("all");
    ok(bin()
        .args(["distill", "--images"])
        .arg(&data)
        .args([
            "--suffix",
            "_rgb",
            "--size",
            "48x32",
            "--backend",
            "cpu",
            "--quiet",
        ])
        .args([
            "--eps",
            "1.0",
            "--subclusters",
            "kmeans",
            "--reduction",
            "3",
        ])
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap());
    let s = SelectionFile::load(&out.join("selection.json")).unwrap();
    assert_eq!(s.method, "distill");
    assert_eq!(s.trips.len(), 3);
    assert_eq!(s.images.len(), 24);
    assert_eq!(s.dim, Some(256));
    assert!(s
        .images
        .iter()
        .all(|i| i.path.ends_with(i.path.file_name().unwrap())
            && i.path.to_string_lossy().ends_with("_rgb.png")));
    let selected = s.selected().count();
    assert!((3..24).contains(&selected), "{selected} selected");
    for (t, trip) in s.trips.iter().enumerate() {
        let imgs: Vec<_> = s.images.iter().filter(|i| i.trip == t).collect();
        assert_eq!(imgs.len(), 8);
        assert_eq!(trip.selected, imgs.iter().filter(|i| i.selected).count());
        // Every DBSCAN cluster (min samples 1: no noise) has at least one selected image.
        assert!(imgs.iter().all(|i| i.cluster.is_some() && i.xy.is_some()));
        for c in 0..trip.clusters {
            assert!(imgs.iter().any(|i| i.cluster == Some(c) && i.selected));
        }
        let png = out.join(trip.scatter.as_ref().unwrap());
        let img = image::open(&png).unwrap();
        assert_eq!((img.width(), img.height()), (1280, 820));
    }
    assert_eq!(npy_shape(&out.join("embeddings.npy")), (24, 256));
    assert_eq!(npy_shape(&out.join("projection.npy")), (24, 2));

    // The even baseline of the same size.
    let even = root.join("even");
    let stdout = ok(bin()
        .args(["distill", "--images"])
        .arg(data.join("trip_000"))
        .arg(data.join("trip_001"))
        .args(["--suffix", "_rgb", "--even", "4", "--out"])
        .arg(&even)
        .output()
        .unwrap());
    assert!(stdout.contains("4 of 16 images selected"), "{stdout}");
    let e = SelectionFile::load(&even.join("selection.json")).unwrap();
    let picked: Vec<String> = e
        .selected()
        .map(|i| i.path.file_name().unwrap().to_string_lossy().into_owned())
        .collect();
    assert_eq!(
        picked,
        [
            "0000_rgb.png",
            "0004_rgb.png",
            "0000_rgb.png",
            "0004_rgb.png"
        ]
    );

    // Train on it: trips 0 and 1 train on their 4 selected frames, trip 2 validates.
    let weights = root.join("w.safetensors");
    ok(bin()
        .args(["train", "wnet", "--model", "unet-s", "--data"])
        .arg(even.join("selection.json"))
        .args(["--trips", "3", "--frames", "8", "--size", "32x32"])
        .args(["--epochs", "1", "--batch", "2", "--quiet", "--out"])
        .arg(&weights)
        .output()
        .unwrap());
    let meta = fusionseg::nn::weights::read_metadata(&weights).unwrap();
    let record: serde_json::Value = serde_json::from_str(&meta["training"]).unwrap();
    assert_eq!(record["data"]["train_frames"], 4);
    assert_eq!(record["data"]["val_frames"], 8);

    // A selection covering every training trip leaves nothing to validate on.
    let e = fails(
        bin()
            .args(["train", "wnet", "--model", "unet-s", "--data"])
            .arg(out.join("selection.json"))
            .args([
                "--trips", "3", "--frames", "8", "--size", "32x32", "--epochs", "1",
            ])
            .arg("--out")
            .arg(&weights)
            .output()
            .unwrap(),
    );
    assert!(e.contains("validation"), "{e}");
    std::fs::remove_dir_all(&root).unwrap();
}

#[test]
fn bad_inputs_are_clear_errors() {
    let root = std::env::temp_dir().join(format!("fusionseg_distill_bad_{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&root);
    let run = |args: &[&str], images: &Path| {
        bin()
            .args([
                "distill",
                "--backend",
                "cpu",
                "--quiet",
                "--size",
                "32x32",
                "--images",
            ])
            .arg(images)
            .args(args)
            .arg("--out")
            .arg(root.join("out"))
            .output()
            .unwrap()
    };

    let empty = root.join("empty");
    std::fs::create_dir_all(&empty).unwrap();
    let e = fails(run(&[], &empty));
    assert!(e.contains("empty") && e.contains("no images"), "{e}");

    let broken = root.join("broken");
    std::fs::create_dir_all(&broken).unwrap();
    let good = image::RgbImage::from_fn(40, 30, |x, y| image::Rgb([x as u8 * 6, y as u8 * 8, 90]));
    for i in 0..3 {
        good.save(broken.join(format!("{i}.png"))).unwrap();
    }
    std::fs::write(broken.join("3.png"), b"not a png").unwrap();
    let e = fails(run(&[], &broken));
    assert!(e.contains("3.png"), "{e}");
    std::fs::remove_file(broken.join("3.png")).unwrap();

    let e = fails(run(&["--eps", "0"], &broken));
    assert!(e.contains("--eps"), "{e}");
    let e = fails(run(&["--eps=-2"], &broken));
    assert!(e.contains("--eps"), "{e}");

    // A user-given encoder whose weights overflow f32: the embedding is not finite (a NaN
    // weight would be swallowed by the ReLUs).
    let mut g = ModelKind::UNetS3.build(&ModelConfig::seeded(1)).unwrap();
    for n in &mut g.nodes {
        if let Op::Conv2d(c) = &mut n.op {
            c.weight.data_mut().fill(1e30);
        }
    }
    let nan = root.join("nan.safetensors");
    fusionseg::nn::weights::save(
        &g,
        &nan,
        &fusionseg::nn::weights::model_metadata("unet-s3", &ModelKind::UNetS3.default_widths()),
        fusionseg::nn::weights::Precision::F32,
    )
    .unwrap();
    let e = fails(run(&["--encoder", nan.to_str().unwrap()], &broken));
    assert!(e.contains("0.png") && e.contains("non-finite"), "{e}");

    let e = fails(run(&["--encoder", "no-such-model"], &broken));
    assert!(e.contains("--encoder"), "{e}");
    assert!(!root.join("out").join("selection.json").exists());
    std::fs::remove_dir_all(&root).unwrap();
}
