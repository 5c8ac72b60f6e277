//! The `align pair`, `align trip` and `warp` commands on a synthetic trip written in the
//! data-set layout (calib.json, trip_000/NNNN_{rgb,thermal}.png, residual.json).

use std::path::Path;
use std::process::Command;

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_fusionseg"))
}

#[test]
fn align_and_warp_commands() {
    let root = std::env::temp_dir().join(format!("fusionseg_align_cli_{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&root);
    let trip = fusionseg::align::synthetic::cross_modal_trip(5, 6, 3);
    trip.write(&root, "trip_000").unwrap();
    let t = root.join("trip_000");

    let out = bin()
        .args(["align", "trip", "--dir"])
        .arg(&root)
        .args(["--min-correspondences", "400", "--json", "--write"])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let err = v[0]["corner_error_px"].as_f64().unwrap();
    assert!(err < 0.5, "trip corner error {err}");
    assert!(t.join("alignment.json").exists());

    let hfile = root.join("h.json");
    let out = bin()
        .args(["align", "pair", "--rgb"])
        .arg(t.join("0000_rgb.png"))
        .arg("--thermal")
        .arg(t.join("0000_thermal.png"))
        .arg("--calib")
        .arg(root.join("calib.json"))
        .args([
            "--method",
            "features",
            "--model",
            "similarity",
            "--json",
            "--out",
        ])
        .arg(&hfile)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert!(v["inliers"].as_u64().unwrap() > 12 && v["accepted"].as_bool().unwrap());

    let out = bin()
        .args(["warp", "--image"])
        .arg(t.join("0000_rgb.png"))
        .arg("--homography")
        .arg(&hfile)
        .arg("--reference")
        .arg(t.join("0000_thermal.png"))
        .arg("--out")
        .arg(root.join("warped.png"))
        .arg("--overlay")
        .arg(root.join("overlay.png"))
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let w = image::open(root.join("warped.png")).unwrap();
    assert_eq!((w.width(), w.height()), (160, 128));
    assert!(root.join("overlay.png").exists());

    // bad input: NaN in the calibration, and mismatched sizes without one
    let bad = std::fs::read_to_string(root.join("calib.json"))
        .unwrap()
        .replacen("\"fx\": 190.0", "\"fx\": NaN", 1);
    std::fs::write(root.join("bad.json"), bad).unwrap();
    let out = bin()
        .args(["align", "pair", "--rgb"])
        .arg(t.join("0000_rgb.png"))
        .arg("--thermal")
        .arg(t.join("0000_thermal.png"))
        .arg("--calib")
        .arg(root.join("bad.json"))
        .output()
        .unwrap();
    let e = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && e.contains("bad.json") && e.contains("non-finite"),
        "{e}"
    );
    let out = bin()
        .args(["align", "pair", "--rgb"])
        .arg(t.join("0000_rgb.png"))
        .arg("--thermal")
        .arg(t.join("0000_thermal.png"))
        .output()
        .unwrap();
    let e = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && e.contains("one size"), "{e}");
    let _ = std::fs::remove_dir_all(&root);
}

/// `--matcher superpoint` runs SuperPoint (seeded weights written as a user's file) on the CPU
/// backend and reports the matcher; missing or mismatched flags are errors naming them.
#[test]
fn superpoint_matcher_flags() {
    let root = std::env::temp_dir().join(format!("fusionseg_align_sp_{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&root);
    let trip = fusionseg::align::synthetic::cross_modal_trip(5, 2, 3);
    trip.write(&root, "trip_000").unwrap();
    let t = root.join("trip_000");
    let weights = root.join("superpoint.safetensors");
    let graph = fusionseg::nn::models::superpoint::build(7);
    fusionseg::nn::weights::save(&graph, &weights, &Default::default(), Default::default())
        .unwrap();
    let pair = |extra: &[&str]| {
        bin()
            .args(["align", "pair", "--rgb"])
            .arg(t.join("0000_rgb.png"))
            .arg("--thermal")
            .arg(t.join("0000_thermal.png"))
            .arg("--calib")
            .arg(root.join("calib.json"))
            .args(extra)
            .output()
            .unwrap()
    };
    let w = weights.to_str().unwrap();
    let out = pair(&[
        "--matcher",
        "superpoint",
        "--superpoint",
        w,
        "--backend",
        "cpu",
    ]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(stdout.contains("(superpoint)"), "{stdout}");
    let out = pair(&["--matcher", "superpoint"]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--superpoint"));
    let out = pair(&["--superpoint", w]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--matcher superpoint"));
    let bad = root.join("calib.json");
    let out = pair(&[
        "--matcher",
        "superpoint",
        "--superpoint",
        bad.to_str().unwrap(),
    ]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("calib.json"));
    std::fs::remove_dir_all(&root).unwrap();
}

/// Writes a seeded SuperGlue checkpoint with the reference keys (`D` descriptor channels, two
/// GNN layers to keep the test short; the depth is read off the keys).
fn write_superglue(path: &Path, d: usize) {
    use fusionseg::nn::models::superglue::{build, state_dict, SuperGlueConfig};
    let cfg = SuperGlueConfig {
        descriptor_dim: d,
        keypoint_encoder: vec![32],
        layers: 2,
        sinkhorn_iterations: 100,
    };
    let tensors = state_dict(&build(&cfg, 5).unwrap());
    let bytes =
        fusionseg::nn::weights::tensors_to_bytes(&tensors, &Default::default(), Default::default())
            .unwrap();
    std::fs::write(path, bytes).unwrap();
}

/// `--matcher superglue` runs SuperPoint + SuperGlue (seeded weights written as a user's
/// files) on the CPU backend and reports the matcher; missing flags, unused weights and a
/// checkpoint for another descriptor size are errors naming them.
#[test]
fn superglue_matcher_flags() {
    let root = std::env::temp_dir().join(format!("fusionseg_align_sg_{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&root);
    let trip = fusionseg::align::synthetic::cross_modal_trip(5, 2, 3);
    trip.write(&root, "trip_000").unwrap();
    let t = root.join("trip_000");
    let sp = root.join("superpoint.safetensors");
    let graph = fusionseg::nn::models::superpoint::build(7);
    fusionseg::nn::weights::save(&graph, &sp, &Default::default(), Default::default()).unwrap();
    let sg = root.join("superglue.safetensors");
    write_superglue(&sg, 256);
    let sg64 = root.join("superglue64.safetensors");
    write_superglue(&sg64, 64);
    let run = |cmd: &str, extra: &[&str]| {
        let mut c = bin();
        c.args(["align", cmd]);
        if cmd == "pair" {
            c.arg("--rgb")
                .arg(t.join("0000_rgb.png"))
                .arg("--thermal")
                .arg(t.join("0000_thermal.png"))
                .arg("--calib")
                .arg(root.join("calib.json"));
        } else {
            c.arg("--dir").arg(&t).args(["--min-correspondences", "10"]);
        }
        c.args(extra).args(["--backend", "cpu"]).output().unwrap()
    };
    let (sp, sg, sg64) = (
        sp.to_str().unwrap(),
        sg.to_str().unwrap(),
        sg64.to_str().unwrap(),
    );
    let ok = |out: std::process::Output| {
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        String::from_utf8_lossy(&out.stdout).into_owned()
    };
    let flags = [
        "--matcher",
        "superglue",
        "--superpoint",
        sp,
        "--superglue",
        sg,
    ];
    let stdout = ok(run("pair", &flags));
    assert!(stdout.contains("(superglue)"), "{stdout}");
    let stdout = ok(run("trip", &flags));
    assert!(stdout.contains("correspondences"), "{stdout}");
    let err = |out: std::process::Output| {
        assert!(!out.status.success());
        String::from_utf8_lossy(&out.stderr).into_owned()
    };
    let e = err(run("pair", &["--matcher", "superglue", "--superpoint", sp]));
    assert!(e.contains("--superglue"), "{e}");
    let e = err(run("pair", &["--matcher", "superglue", "--superglue", sg]));
    assert!(e.contains("--superpoint"), "{e}");
    let e = err(run(
        "pair",
        &[
            "--matcher",
            "superpoint",
            "--superpoint",
            sp,
            "--superglue",
            sg,
        ],
    ));
    assert!(e.contains("--matcher superglue"), "{e}");
    let e = err(run(
        "pair",
        &[
            "--matcher",
            "superglue",
            "--superpoint",
            sp,
            "--superglue",
            sg64,
        ],
    ));
    assert!(
        e.contains("descriptor size 64") && e.contains("final_proj.weight"),
        "{e}"
    );
    // SuperPoint weights given as SuperGlue weights: the missing keys are named
    let e = err(run(
        "pair",
        &[
            "--matcher",
            "superglue",
            "--superpoint",
            sp,
            "--superglue",
            sp,
        ],
    ));
    assert!(e.contains("final_proj.weight"), "{e}");
    std::fs::remove_dir_all(&root).unwrap();
}
