//! Batch detection over a directory with a corrupt image and a missing pair: both reported,
//! every other output written, and a rerun resumes without redoing finished pairs.

use fusionseg::align::calibration::Calibration;
use fusionseg::align::trip::TripOptions;
use fusionseg::backend::cpu::CpuBackend;
use fusionseg::batch::Shard;
use fusionseg::detect::batch::{list_pairs, run, DetectSettings};
use fusionseg::nn::models::{ModelConfig, ModelKind};
use fusionseg::synth::{MaritimeConfig, MaritimeGenerator};
use std::path::Path;

fn settings(calib: &Path, shard: Shard) -> DetectSettings {
    DetectSettings {
        calibration: Calibration::load(calib).unwrap(),
        threshold: 0.5,
        min_pixels: 1,
        trip: TripOptions {
            min_correspondences: 50,
            ..TripOptions::default()
        },
        shard,
        progress: false,
    }
}

#[test]
fn corrupt_and_unpaired_files_are_reported_and_runs_resume() {
    let root = std::env::temp_dir().join(format!("fusionseg-detect-{}", std::process::id()));
    let data = root.join("data");
    let out = root.join("out");
    let _ = std::fs::remove_dir_all(&root);
    let gen = MaritimeGenerator::new(MaritimeConfig {
        seed: 3,
        trips: 2,
        frames: 3,
        scale: 0.1,
        night_fraction: 0.0,
        coast_fraction: 0.7,
        ..MaritimeConfig::default()
    })
    .unwrap();
    gen.write(&data, &|| ()).unwrap();
    // One corrupt image, one pair with its thermal image missing.
    std::fs::write(data.join("trip_000/0001_rgb.png"), b"not a png").unwrap();
    std::fs::remove_file(data.join("trip_001/0002_thermal.png")).unwrap();

    let listing = list_pairs(&data).unwrap();
    assert_eq!(listing.pairs.len(), 5);
    assert_eq!(listing.unpaired.len(), 1, "{:?}", listing.unpaired);
    assert!(listing.unpaired[0].0.ends_with("0002_rgb.png"));

    let kind = ModelKind::UNetS;
    let graph = kind
        .build(&ModelConfig {
            widths: Some(vec![4, 4, 4, 4, 4]),
            seed: 1,
        })
        .unwrap();
    let calib = data.join("calib.json");
    let first = run(
        &listing,
        kind,
        &graph,
        &CpuBackend::new(),
        &settings(&calib, Shard::ALL),
        &out,
    )
    .unwrap();
    assert_eq!(first.summary.done, 4);
    assert_eq!(first.summary.failed.len(), 1);
    assert!(first.summary.failed[0].0.contains("trip_000/0001"));
    for stem in [
        "trip_000/0000",
        "trip_000/0002",
        "trip_001/0000",
        "trip_001/0001",
    ] {
        for suffix in ["_mask.png", "_conf.npy", "_dets.json"] {
            assert!(
                out.join(format!("{stem}{suffix}")).exists(),
                "{stem}{suffix}"
            );
        }
    }
    assert!(!out.join("trip_000/0001_dets.json").exists());
    assert!(out.join("detections.json").exists());

    // An interrupted run: one pair's outputs are gone; only that pair is redone.
    std::fs::remove_file(out.join("trip_001/0001_dets.json")).unwrap();
    let second = run(
        &listing,
        kind,
        &graph,
        &CpuBackend::new(),
        &settings(&calib, Shard::ALL),
        &out,
    )
    .unwrap();
    assert_eq!(second.summary.done, 1);
    assert_eq!(second.summary.skipped_existing, 3);
    assert_eq!(second.summary.failed.len(), 1);

    // Shards split the pairs without overlap.
    let s0 = run(
        &listing,
        kind,
        &graph,
        &CpuBackend::new(),
        &settings(&calib, "0/2".parse().unwrap()),
        &out,
    )
    .unwrap();
    assert_eq!(s0.summary.other_shards, 2);
    let _ = std::fs::remove_dir_all(&root);
}
