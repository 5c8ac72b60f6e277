//! `fusionseg track` and `fusionseg calibrate pnp` end to end on a tiny synthetic sequence:
//! outputs written, bad frames reported and skipped, a poses file with a gap rejected.

use fusionseg::geometry::pnp::Correspondence;
use fusionseg::geometry::projection::PosedInstrument;
use fusionseg::geometry::{Camera, Instrument, PoseInput, PoseSequence, RigidTransform};
use fusionseg::Tensor;
use glam::{DMat3, DQuat, DVec3};
use std::path::{Path, PathBuf};
use std::process::Command;

fn dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("fusionseg-cli-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn assets() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("assets")
}

fn pose(t: usize) -> RigidTransform {
    let q = DQuat::from_rotation_y(0.9) * DQuat::from_rotation_x(-0.6);
    RigidTransform::new(
        DMat3::from_quat(q),
        DVec3::new(-3.0 + 0.05 * t as f64, 2.0, 45.0),
        "p",
    )
    .unwrap()
}

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_fusionseg"))
}

#[test]
fn track_writes_outputs_and_skips_bad_frames() {
    let d = dir("track");
    let cam = Camera::load(&assets().join("camera/endoscope_320x240.json")).unwrap();
    let ins = Instrument::load(&assets().join("instrument/debrider_4mm.json")).unwrap();
    let half = cam.scaled_to(160, 120);
    let conf = d.join("conf");
    std::fs::create_dir_all(&conf).unwrap();
    let mut frames = Vec::new();
    for t in 0..6usize {
        let truth = pose(t);
        let kin = RigidTransform {
            translation: truth.translation + DVec3::new(1.0, -0.7, 0.0),
            ..truth
        };
        frames.push((t as u64, PoseInput::Camera(kin)));
        let m = PosedInstrument::new(&ins.surface_grid(), &truth)
            .silhouette(&half, DVec3::ZERO)
            .mask_spans(&half, &half.fov_spans())
            .to_mask();
        let mut fg: Vec<f32> = m.data.iter().map(|&v| v as f32).collect();
        let mut data: Vec<f32> = fg.iter().map(|v| 1.0 - v).collect();
        data.append(&mut fg);
        match t {
            4 => {} // missing map
            3 => Tensor::zeros([1, 2, 100, 80])
                .write_npy(conf.join("frame_000003.npy"))
                .unwrap(),
            _ => Tensor::new([1, 2, 120, 160], data)
                .unwrap()
                .write_npy(conf.join(format!("frame_{t:06}.npy")))
                .unwrap(),
        }
    }
    let poses = d.join("poses.csv");
    PoseSequence::new(frames, &poses)
        .unwrap()
        .save_csv(&poses)
        .unwrap();
    let out = d.join("out");
    let run = bin()
        .args(["track", "--backend", "cpu", "--seed", "3"])
        .arg("--poses")
        .arg(&poses)
        .arg("--camera")
        .arg(assets().join("camera/endoscope_320x240.json"))
        .arg("--instrument")
        .arg(assets().join("instrument/debrider_4mm.json"))
        .arg("--confidence")
        .arg(&conf)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&run.stdout);
    assert!(
        run.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&run.stderr)
    );
    assert!(stdout.contains("tracked 4 frame(s), skipped 2"), "{stdout}");
    assert!(
        stdout.contains("skipped frame 3")
            && stdout.contains("100")
            && stdout.contains("skipped frame 4"),
        "{stdout}"
    );
    for t in [0, 1, 2, 5] {
        let img = image::open(out.join(format!("masks/frame_{t:06}.png"))).unwrap();
        assert_eq!((img.width(), img.height()), (320, 240));
    }
    let csv = std::fs::read_to_string(out.join("results.csv")).unwrap();
    assert_eq!(csv.lines().count(), 5);
    assert!(csv.starts_with("frame,mode,err_x_mm"));
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("results.json")).unwrap()).unwrap();
    assert_eq!(json["frames"].as_array().unwrap().len(), 4);
    assert_eq!(json["skipped"].as_array().unwrap().len(), 2);

    // Algorithm 1 exactly, and the filter flags: one or three covariance values, a bound, an
    // occlusion policy; malformed values are rejected naming the flag.
    let flags_run = |extra: &[&str]| {
        bin()
            .args(["track", "--backend", "cpu"])
            .args(extra)
            .arg("--poses")
            .arg(&poses)
            .arg("--camera")
            .arg(assets().join("camera/endoscope_320x240.json"))
            .arg("--instrument")
            .arg(assets().join("instrument/debrider_4mm.json"))
            .arg("--confidence")
            .arg(&conf)
            .arg("--out")
            .arg(d.join("out_flags"))
            .output()
            .unwrap()
    };
    for ok in [
        &["--algorithm1"][..],
        &[
            "--covariance",
            "0.2,0.2,0.01",
            "--max-error",
            "3",
            "--occlusion",
            "hold",
        ],
        &[
            "--covariance",
            "0.1",
            "--max-error",
            "none",
            "--occlusion",
            "ignore",
        ],
        &[
            "--covariance",
            "0.01,0.1,0.01",
            "--covariance-frame",
            "shaft",
            "--estimate",
            "best",
            "--start",
            "stationary",
        ],
        &["--covariance", "0.1,0.1,0.01", "--covariance-frame", "ray"],
    ] {
        let r = flags_run(ok);
        assert!(
            r.status.success(),
            "{ok:?}: {}",
            String::from_utf8_lossy(&r.stderr)
        );
    }
    for (bad, flag) in [
        (&["--covariance", "0.1,0.2"][..], "--covariance"),
        (&["--covariance", "0.1,-1,0.1"], "--covariance"),
        (&["--max-error", "far"], "--max-error"),
        (&["--occlusion", "peek"], "occlusion"),
        (
            &[
                "--covariance",
                "0.1,0.1,0.1",
                "--covariance-frame",
                "camera",
            ],
            "--covariance-frame",
        ),
        (&["--covariance-frame", "shaft"], "--covariance-frame"),
        (&["--estimate", "median"], "estimate"),
        (&["--start", "anywhere"], "--start"),
        (&["--algorithm1", "--start", "stationary"], "stationary"),
    ] {
        let r = flags_run(bad);
        let err = String::from_utf8_lossy(&r.stderr);
        assert!(!r.status.success() && err.contains(flag), "{bad:?}: {err}");
    }

    // A poses file with a gap is rejected with the missing frame named.
    std::fs::write(
        &poses,
        "frame,tx,ty,tz,qw,qx,qy,qz\n0,0,0,40,1,0,0,0\n2,0,0,40,1,0,0,0\n",
    )
    .unwrap();
    let run = bin()
        .args(["track", "--backend", "cpu"])
        .arg("--poses")
        .arg(&poses)
        .arg("--camera")
        .arg(assets().join("camera/endoscope_320x240.json"))
        .arg("--instrument")
        .arg(assets().join("instrument/debrider_4mm.json"))
        .arg("--confidence")
        .arg(&conf)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&run.stderr);
    assert!(
        !run.status.success() && err.contains("missing") && err.contains("1"),
        "{err}"
    );
}

/// A sequence directory for batch mode: `confidence/` maps from the true silhouette and a
/// `poses.csv` with a constant kinematic offset. Frame `corrupt`, if any, gets a map that is
/// not a `.npy` file.
fn write_sequence(dir: &Path, frames: usize, corrupt: Option<usize>) {
    let cam = Camera::load(&assets().join("camera/endoscope_320x240.json")).unwrap();
    let ins = Instrument::load(&assets().join("instrument/debrider_4mm.json")).unwrap();
    let half = cam.scaled_to(160, 120);
    let conf = dir.join("confidence");
    std::fs::create_dir_all(&conf).unwrap();
    let mut poses = Vec::new();
    for t in 0..frames {
        let truth = pose(t);
        let kin = RigidTransform {
            translation: truth.translation + DVec3::new(0.8, -0.5, 0.0),
            ..truth
        };
        poses.push((t as u64, PoseInput::Camera(kin)));
        let file = conf.join(format!("frame_{t:06}.npy"));
        if corrupt == Some(t) {
            std::fs::write(&file, b"not a numpy file").unwrap();
            continue;
        }
        let m = PosedInstrument::new(&ins.surface_grid(), &truth)
            .silhouette(&half, DVec3::ZERO)
            .mask_spans(&half, &half.fov_spans())
            .to_mask();
        let data: Vec<f32> = m.data.iter().map(|&v| v as f32).collect();
        Tensor::new([1, 1, 120, 160], data)
            .unwrap()
            .write_npy(&file)
            .unwrap();
    }
    let file = dir.join("poses.csv");
    PoseSequence::new(poses, &file)
        .unwrap()
        .save_csv(&file)
        .unwrap();
}

#[test]
fn track_batch_shards_resumes_and_reports_bad_sequences() {
    let d = dir("track-batch");
    let root = d.join("sequences");
    std::fs::create_dir_all(&root).unwrap();
    std::fs::copy(
        assets().join("camera/endoscope_320x240.json"),
        root.join("camera.json"),
    )
    .unwrap();
    write_sequence(&root.join("a_good"), 4, None);
    write_sequence(&root.join("b_corrupt_frame"), 4, Some(2));
    write_sequence(&root.join("c_bad_camera"), 3, None);
    std::fs::write(root.join("c_bad_camera/camera.json"), "{ not json").unwrap();
    std::fs::create_dir_all(root.join("not_a_sequence")).unwrap();
    let out = d.join("out");
    let track = |shard: &str| {
        let run = bin()
            .args(["track", "--backend", "cpu", "--shard", shard])
            .arg("--sequences")
            .arg(&root)
            .arg("--instrument")
            .arg(assets().join("instrument/debrider_4mm.json"))
            .arg("--out")
            .arg(&out)
            .output()
            .unwrap();
        let stdout = String::from_utf8_lossy(&run.stdout).into_owned();
        assert!(
            run.status.success(),
            "{stdout}\n{}",
            String::from_utf8_lossy(&run.stderr)
        );
        stdout
    };
    // Shard 1/2 of [a, b, c] is b alone; its corrupt frame is skipped and named.
    let first = track("1/2");
    assert!(
        first.contains("1 processed") && first.contains("2 left to other shards"),
        "{first}"
    );
    assert!(
        first.contains("b_corrupt_frame: skipped frame 2"),
        "{first}"
    );
    assert!(out.join("b_corrupt_frame/results.json").is_file());
    assert!(!out.join("a_good").exists());
    let b_json = std::fs::read_to_string(out.join("b_corrupt_frame/results.json")).unwrap();
    let before = std::fs::metadata(out.join("b_corrupt_frame/results.json"))
        .unwrap()
        .modified()
        .unwrap();

    // The whole set: b is already done, a is tracked, c fails with its camera file named.
    let all = track("0/1");
    assert!(
        all.contains("1 processed, 1 already done (skipped), 1 failed"),
        "{all}"
    );
    assert!(
        all.contains("c_bad_camera") && all.contains("camera.json"),
        "{all}"
    );
    for t in 0..4 {
        assert!(out.join(format!("a_good/masks/frame_{t:06}.png")).is_file());
    }
    let csv = std::fs::read_to_string(out.join("a_good/results.csv")).unwrap();
    assert_eq!(csv.lines().count(), 5);
    assert!(!out.join("c_bad_camera/results.json").exists());
    assert_eq!(
        std::fs::read_to_string(out.join("b_corrupt_frame/results.json")).unwrap(),
        b_json
    );
    let after = std::fs::metadata(out.join("b_corrupt_frame/results.json"))
        .unwrap()
        .modified()
        .unwrap();
    assert_eq!(before, after, "a finished sequence is not redone");
}

/// The silhouette mode projects the kinematic pose alone: no map source is needed, and the
/// other modes say which flags they miss.
#[test]
fn silhouette_mode_needs_no_maps() {
    let d = dir("track-silhouette");
    write_sequence(&d, 3, None);
    let args = |mode: &str, out: &Path| {
        let mut c = bin();
        c.args(["track", "--backend", "cpu", "--mode", mode])
            .arg("--poses")
            .arg(d.join("poses.csv"))
            .arg("--camera")
            .arg(assets().join("camera/endoscope_320x240.json"))
            .arg("--instrument")
            .arg(assets().join("instrument/debrider_4mm.json"))
            .arg("--out")
            .arg(out);
        c.output().unwrap()
    };
    let run = args("silhouette", &d.join("out"));
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    for t in 0..3 {
        let m = image::open(d.join(format!("out/masks/frame_{t:06}.png"))).unwrap();
        assert!(m.to_luma8().pixels().any(|p| p[0] == 255));
    }
    let run = args("pf", &d.join("out-pf"));
    let err = String::from_utf8_lossy(&run.stderr);
    assert!(
        !run.status.success() && err.contains("--confidence"),
        "{err}"
    );
}

#[test]
fn calibrate_pnp_reports_pose_and_error() {
    let d = dir("pnp");
    let cam = Camera::load(&assets().join("camera/endoscope_320x240.json")).unwrap();
    let truth = RigidTransform::from_quat(
        DQuat::from_rotation_x(0.3),
        DVec3::new(5.0, -3.0, 150.0),
        "t",
    )
    .unwrap();
    let obj = [
        DVec3::new(0.0, 0.0, 0.0),
        DVec3::new(40.0, 0.0, 0.0),
        DVec3::new(0.0, 35.0, 0.0),
        DVec3::new(45.0, 40.0, 0.0),
        DVec3::new(20.0, 10.0, 0.0),
    ];
    let points: Vec<Correspondence> = obj
        .iter()
        .map(|p| Correspondence {
            object: p.to_array(),
            pixel: cam.project(truth.apply(*p)).unwrap().to_array(),
        })
        .collect();
    std::fs::copy(
        assets().join("camera/endoscope_320x240.json"),
        d.join("cam.json"),
    )
    .unwrap();
    let file = d.join("points.json");
    std::fs::write(
        &file,
        serde_json::json!({"camera_file": "cam.json", "points": points}).to_string(),
    )
    .unwrap();
    let out_cam = d.join("calibrated.json");
    let run = bin()
        .args(["calibrate", "pnp", "--json"])
        .arg("--points")
        .arg(&file)
        .arg("--write-camera")
        .arg(&out_cam)
        .output()
        .unwrap();
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&run.stdout).unwrap();
    assert!(v["rms_px"].as_f64().unwrap() < 1e-4, "{v}");
    let t = v["camera_from_object"][2][3].as_f64().unwrap();
    assert!((t - 150.0).abs() < 1e-3, "{v}");
    let c = Camera::load(&out_cam).unwrap();
    let e = c.camera_from_endoscope().unwrap().unwrap();
    assert!((e.translation - truth.translation).length() < 1e-3);
    // Too few points → a clear error.
    std::fs::write(
        &file,
        serde_json::json!({"camera_file": "cam.json", "points": &points[..3]}).to_string(),
    )
    .unwrap();
    let run = bin()
        .args(["calibrate", "pnp"])
        .arg("--points")
        .arg(&file)
        .output()
        .unwrap();
    assert!(!run.status.success() && String::from_utf8_lossy(&run.stderr).contains("at least 4"));
}

/// `--weights`: ToolNet-C (tiny widths, seeded weights) runs through `crate::backend` on each
/// frame image and feeds the filter.
#[test]
fn track_with_toolnet_weights() {
    track_with_toolnet_weights_on("cpu");
}

/// `--weights` on the GPU: ToolNet-C's map stays on the GPU and the filter scores it in place
/// (`tracking::device_map`). Skips when no adapter opens unless `FUSIONSEG_REQUIRE_GPU` is set.
#[test]
fn track_with_toolnet_weights_on_the_gpu() {
    if let Err(e) = fusionseg::backend::gpu::GpuContext::new() {
        assert!(
            std::env::var_os("FUSIONSEG_REQUIRE_GPU").is_none(),
            "FUSIONSEG_REQUIRE_GPU is set but no GPU adapter opens: {e}"
        );
        eprintln!("skipped, no GPU adapter ({e})");
        return;
    }
    let results = track_with_toolnet_weights_on("gpu");
    assert!(
        results["backend"].as_str().unwrap().starts_with("gpu"),
        "{results}"
    );
}

/// Tracks 3 frames with tiny ToolNet-C weights on `backend`; returns `results.json`.
fn track_with_toolnet_weights_on(backend: &str) -> serde_json::Value {
    use fusionseg::nn::models::{ModelConfig, ModelKind};
    use fusionseg::nn::weights;
    let d = dir(&format!("weights-{backend}"));
    let widths = vec![4, 4, 4, 4];
    let graph = ModelKind::ToolNetC
        .build(&ModelConfig {
            widths: Some(widths.clone()),
            seed: 1,
        })
        .unwrap();
    let wfile = d.join("toolnet.safetensors");
    weights::save(
        &graph,
        &wfile,
        &weights::model_metadata(ModelKind::ToolNetC.name(), &widths),
        weights::Precision::F32,
    )
    .unwrap();
    let mut cam = Camera::pinhole(48, 36, 42.0, 42.0, 23.5, 17.5);
    cam.fov = Some(fusionseg::geometry::FieldOfView {
        cx: 23.5,
        cy: 17.5,
        radius: 17.0,
    });
    cam.save(&d.join("cam.json")).unwrap();
    let frames = d.join("frames");
    std::fs::create_dir_all(&frames).unwrap();
    let mut poses = Vec::new();
    for t in 0..3u64 {
        let img = image::RgbImage::from_fn(48, 36, |x, y| {
            image::Rgb([(x * 5) as u8, (y * 7) as u8, 128])
        });
        img.save(frames.join(format!("img{t:04}.png"))).unwrap();
        poses.push((t, PoseInput::Camera(pose(t as usize))));
    }
    let pfile = d.join("poses.json");
    PoseSequence::new(poses, &pfile)
        .unwrap()
        .save_json(&pfile)
        .unwrap();
    let out = d.join("out");
    let run = bin()
        .args(["track", "--backend", backend, "--mode", "pf"])
        .arg("--poses")
        .arg(&pfile)
        .arg("--camera")
        .arg(d.join("cam.json"))
        .arg("--instrument")
        .arg(assets().join("instrument/debrider_4mm.json"))
        .arg("--weights")
        .arg(&wfile)
        .arg("--frames")
        .arg(&frames)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&run.stdout);
    assert!(
        run.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&run.stderr)
    );
    assert!(stdout.contains("tracked 3 frame(s), skipped 0"), "{stdout}");
    assert!(out.join("masks/frame_000002.png").exists());
    serde_json::from_slice(&std::fs::read(out.join("results.json")).unwrap()).unwrap()
}
