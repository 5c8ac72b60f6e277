//! The demo end to end in a reduced configuration: it finishes, writes its figures, and the
//! tables it prints hold the numbers its report computed.

use fusionseg::demo::{run, tables, DemoConfig};

#[test]
fn reduced_demo_runs_and_its_tables_hold_the_computed_numbers() {
    let out = std::env::temp_dir().join(format!("fusionseg-demo-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    let cfg = DemoConfig {
        out_dir: out.clone(),
        backend: "auto".into(),
        tracking_frames: 4,
        trips: 2,
        frames_per_trip: 2,
        progress: false,
        ..DemoConfig::default()
    };
    let report = run(&cfg).unwrap();
    assert_eq!(report.tracking.frames, 4);
    assert_eq!(report.detection.frames, 4);
    assert_eq!(report.detection.models.len(), 4);
    let text = tables::render(&report);
    for m in report
        .tracking
        .single_sources
        .iter()
        .chain(&report.tracking.fusion)
    {
        assert!((0.0..=100.0).contains(&m.dsc) && (0.0..=100.0).contains(&m.iou_star));
        let row = format!(
            "{:>7.2} {:>7.2} {:>7.2} {:>7.2}",
            m.dsc, m.iou, m.dsc_star, m.iou_star
        );
        assert!(
            text.contains(&row),
            "table lacks {} row {row}\n{text}",
            m.method
        );
    }
    for m in &report.detection.models {
        let row = format!("{:>7.2} {:>7.2} {:>7.2}", m.iou, m.dice, m.matthews);
        assert!(
            text.contains(&row),
            "table lacks {} row {row}\n{text}",
            m.model
        );
    }
    let e = &report.detection.end_to_end;
    let line = format!("IoU {:.2}, Dice {:.2}", e.iou, e.dice);
    assert!(
        e.model.starts_with("WNet-S") && text.contains(&line),
        "no end-to-end line {line}\n{text}"
    );
    // The CNN is trained: it must beat chance clearly on the instrument frames.
    assert!(report.tracking.single_sources[0].dsc > 60.0, "{text}");
    for f in [
        "report.json",
        "alignment_overlay.png",
        "detection_wnet_s.png",
        "wnet_s_threshold_sweep.csv",
        "wnet_s_threshold_sweep.png",
        "tracking_frame0000.png",
    ] {
        assert!(out.join(f).exists(), "missing {f}");
    }
    let json: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("report.json")).unwrap()).unwrap();
    assert_eq!(json["tracking"]["frames"], 4);
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn a_demo_with_no_frames_is_an_error() {
    let cfg = DemoConfig {
        tracking_frames: 0,
        progress: false,
        ..DemoConfig::default()
    };
    let err = run(&cfg).unwrap_err().to_string();
    assert!(err.contains("at least 1"), "{err}");
}
