//! Both camera file formats — seed 000's endoscope camera (`geometry::Camera`, docs/tracking.md)
//! and seed 001's RGB–thermal calibration (`align::Calibration`, docs/calibration.md) — load and
//! save to the same bytes as before the two cameras shared `geometry::Intrinsics`: the files in
//! `tests/data/camera_formats/` were written by the code before that change.

use fusionseg::align::calibration::Calibration;
use fusionseg::geometry::Camera;
use fusionseg::synth::{MaritimeConfig, MaritimeGenerator};
use std::path::{Path, PathBuf};

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

fn fixture(name: &str) -> PathBuf {
    root().join("tests/data/camera_formats").join(name)
}

/// The calibration example of docs/calibration.md, verbatim.
const DOCS_CALIBRATION: &str = r#"{
  "thermal": {"width": 640, "height": 512, "fx": 800.0, "fy": 800.0, "cx": 319.5, "cy": 255.5,
              "yaw_deg": 0.4, "pitch_deg": -0.3, "roll_deg": 0.2},
  "rgb":     {"width": 1280, "height": 720, "fx": 1100.0, "fy": 1100.0, "cx": 639.5, "cy": 359.5,
              "yaw_deg": -0.5, "pitch_deg": 0.6, "roll_deg": -0.4,
              "dist": [-0.12, 0.03, 0.0005, -0.0002, 0.0]}
}"#;

fn cameras() -> Vec<(&'static str, Camera)> {
    let asset = Camera::load(&root().join("assets/camera/endoscope_320x240.json")).unwrap();
    let mut pinhole = Camera::pinhole(64, 48, 50.0, 52.5, 31.5, 23.25);
    pinhole.near_mm = 2.5;
    vec![
        ("endoscope_320x240.saved.json", asset.clone()),
        ("endoscope_160x120.saved.json", asset.scaled_to(160, 120)),
        ("pinhole_64x48.saved.json", pinhole),
    ]
}

fn calibrations() -> Vec<(&'static str, Calibration)> {
    let docs = Calibration::from_json(DOCS_CALIBRATION, Path::new("docs/calibration.md")).unwrap();
    let mut four = docs.clone();
    four.thermal.dist = Some(vec![0.01, -0.002, 0.0, 0.0]);
    four.rgb.dist = None;
    let synthetic = MaritimeGenerator::new(MaritimeConfig {
        trips: 1,
        frames: 1,
        scale: 0.25,
        ..MaritimeConfig::default()
    })
    .unwrap()
    .calibration
    .clone();
    vec![
        ("calibration_docs.saved.json", docs),
        ("calibration_dist4.saved.json", four),
        ("calibration_synthetic.saved.json", synthetic),
    ]
}

/// The fixture of a saved file loaded and saved once more (serde_json parses floats exactly,
/// with its `float_roundtrip` feature, so this equals the first save).
fn resaved(name: &str) -> String {
    name.replace(".saved.json", ".resaved.json")
}

fn bytes(path: &Path) -> Vec<u8> {
    std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

#[test]
fn cameras_save_to_the_bytes_of_before() {
    let dir = tempfile_dir("cameras");
    for (name, cam) in cameras() {
        let out = dir.join(name);
        cam.save(&out).unwrap();
        assert_eq!(bytes(&out), bytes(&fixture(name)), "{name}");
        // The saved file loads and saves again as before.
        Camera::load(&fixture(name)).unwrap().save(&out).unwrap();
        assert_eq!(
            bytes(&out),
            bytes(&fixture(&resaved(name))),
            "{name} reloaded"
        );
    }
}

#[test]
fn calibrations_save_to_the_bytes_of_before() {
    let dir = tempfile_dir("calibrations");
    for (name, cal) in calibrations() {
        let out = dir.join(name);
        cal.save(&out).unwrap();
        assert_eq!(bytes(&out), bytes(&fixture(name)), "{name}");
        // The synthetic generator writes `calib.json` with serde_json directly.
        let generator_text = serde_json::to_string_pretty(&cal).unwrap();
        assert_eq!(
            generator_text.as_bytes(),
            &bytes(&fixture(name))[..],
            "{name}"
        );
        Calibration::load(&fixture(name))
            .unwrap()
            .save(&out)
            .unwrap();
        assert_eq!(
            bytes(&out),
            bytes(&fixture(&resaved(name))),
            "{name} reloaded"
        );
    }
}

fn tempfile_dir(what: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!(
        "fusionseg_camera_formats_{what}_{}",
        std::process::id()
    ));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}
