//! The demo end to end in a reduced configuration: it finishes, writes its figures, and the
//! tables it prints hold the numbers its report computed.

use fusionseg::demo::{embedded, run, tables, DemoConfig};
use fusionseg::nn::models::{ModelKind, OutputKind};

#[test]
fn reduced_demo_runs_and_its_tables_hold_the_computed_numbers() {
    let out = std::env::temp_dir().join(format!("fusionseg-demo-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    let cfg = DemoConfig {
        out_dir: out.clone(),
        backend: "auto".into(),
        tracking_frames: 4,
        tracking_seeds: vec![7],
        trips: 2,
        frames_per_trip: 2,
        progress: false,
        ..DemoConfig::default()
    };
    let report = run(&cfg).unwrap();
    let tracking = report.tracking.as_ref().expect("tracking part ran");
    assert_eq!(tracking.frames, 4);
    // Table I: four segmentation methods and the silhouette; Table II: each method by the
    // particle filter and by template matching, and Algorithm 1 on the first.
    assert_eq!(tracking.single_sources.len(), 5);
    assert_eq!(tracking.fusion.len(), 9);
    let detection = report.detection.as_ref().expect("detection part ran");
    assert_eq!(detection.frames, 4);
    // Every seed-001 model with default weights is scored.
    let shipped = embedded::available()
        .into_iter()
        .filter(|k| k.output_kind() == OutputKind::Logit)
        .count();
    assert_eq!(detection.models.len(), shipped);
    assert!(shipped >= 9, "{shipped} seed-001 models ship weights");
    let text = tables::render(&report);
    for m in tracking.single_sources.iter().chain(&tracking.fusion) {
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
    for m in &detection.models {
        let row = format!("{:>7.2} {:>7.2} {:>7.2}", m.iou, m.dice, m.matthews);
        assert!(
            text.contains(&row),
            "table lacks {} row {row}\n{text}",
            m.model
        );
    }
    // The IoU by trip condition covers every pair once, and the table prints it.
    for m in &detection.models {
        let pairs: usize = m.by_condition.iter().map(|c| c.1).sum();
        assert_eq!(pairs, detection.frames, "{}", m.model);
        for (c, _, iou) in &m.by_condition {
            assert!((0.0..=100.0).contains(iou), "{c} {iou}");
            assert!(text.contains(&format!(" {iou:>11.2}")), "{c}\n{text}");
        }
    }
    // Every other seed-001 architecture is listed with its size and a measured time.
    let listed: Vec<&str> = detection
        .models
        .iter()
        .map(|m| m.model.as_str())
        .chain(detection.architectures.iter().map(|a| a.model.as_str()))
        .collect();
    for k in ModelKind::ALL
        .into_iter()
        .filter(|k| k.output_kind() == OutputKind::Logit)
    {
        assert_eq!(
            listed.iter().filter(|&&m| m == k.display_name()).count(),
            1,
            "{k} in Table 5.1 once\n{text}"
        );
    }
    for a in &detection.architectures {
        let row = format!("{:<12} {:>8.2}", a.model, a.params_m);
        assert!(a.ms_per_frame > 0.0 && text.contains(&row), "{row}\n{text}");
    }
    let e = &detection.end_to_end;
    let line = format!("IoU {:.2}, Dice {:.2}", e.iou, e.dice);
    assert!(
        e.model.starts_with("WNet-S") && text.contains(&line),
        "no end-to-end line {line}\n{text}"
    );
    // The CNN is trained: it must beat chance clearly on the instrument frames.
    assert!(tracking.single_sources[0].dsc > 60.0, "{text}");
    // One line per seed pattern, each with its verdict.
    let patterns = tables::tracking_patterns(tracking);
    assert_eq!(patterns.len(), 9);
    for p in &patterns {
        assert!(
            text.contains(p) && (p.contains(": holds —") || p.contains(": DOES NOT HOLD —")),
            "{p}\n{text}"
        );
    }
    let patterns = tables::detection_patterns(detection);
    assert_eq!(patterns.len(), 4);
    for p in &patterns {
        assert!(
            text.contains(p) && (p.contains(": holds —") || p.contains(": DOES NOT HOLD —")),
            "{p}\n{text}"
        );
    }
    let tip = &tracking.tips.last().unwrap().1;
    assert!(tip.kinematic_px > 0.0 && (0.0..=1.0).contains(&tip.improved_share));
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

/// The tracking part alone, with weights from a file (the embedded default written out).
#[test]
fn tracking_only_demo_with_a_weights_file() {
    let out = std::env::temp_dir().join(format!("fusionseg-demo-t-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    std::fs::create_dir_all(&out).unwrap();
    let weights = out.join("toolnet.safetensors");
    std::fs::write(
        &weights,
        include_bytes!("../assets/models/toolnet-c.safetensors"),
    )
    .unwrap();
    let cfg = DemoConfig {
        out_dir: out.clone(),
        backend: "cpu".into(),
        tracking_frames: 2,
        tracking_seeds: vec![9, 10],
        toolnet: Some(weights),
        detection: false,
        progress: false,
        ..DemoConfig::default()
    };
    let report = run(&cfg).unwrap();
    assert!(report.detection.is_none());
    let tracking = report.tracking.as_ref().expect("tracking part ran");
    assert_eq!(tracking.frames, 4);
    assert_eq!(tracking.seeds, vec![9, 10]);
    assert!(!tables::render(&report).contains("Table 5.1"));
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

#[test]
fn a_demo_with_neither_part_is_an_error() {
    let cfg = DemoConfig {
        tracking: false,
        detection: false,
        progress: false,
        ..DemoConfig::default()
    };
    let err = run(&cfg).unwrap_err().to_string();
    assert!(err.contains("nothing to run"), "{err}");
}

/// Every embedded weight file loads strictly into its architecture, and the shipped weights
/// stay within the 30 MB budget of `assets/models/`.
#[test]
fn shipped_weights_load_and_fit_the_size_budget() {
    for kind in embedded::available() {
        let g = embedded::load(kind).unwrap_or_else(|e| panic!("{kind}: {e}"));
        assert!(g.parameter_count() > 0, "{kind}");
    }
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("assets/models");
    let total: u64 = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().metadata().unwrap().len())
        .sum();
    assert!(total <= 30_000_000, "assets/models holds {total} bytes");
}
