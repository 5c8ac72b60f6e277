//! The demo's results in the seeds' table layouts: seed 000 Tables I–II (mDSC, mIoU and the
//! starred variants per method) and seed 001 Tables 5.1–5.3 (segmentation metrics at the
//! threshold of maximum mean IoU, COCO AP, and P/R/F1 with TP/FP/FN per size class).

use super::detection::DetectionReport;
use super::tracking::{MethodScores, TipErrors, TrackingReport};
use super::DemoReport;
use crate::tracking::tracker::Mode;
use std::fmt::Write;

fn seed000_rows(s: &mut String, rows: &[MethodScores]) {
    let _ = writeln!(
        s,
        "  {:<36} {:>7} {:>7} {:>7} {:>7} {:>10}",
        "method", "mDSC", "mIoU", "mDSC*", "mIoU*", "ms/frame"
    );
    for r in rows {
        let _ = writeln!(
            s,
            "  {:<36} {:>7.2} {:>7.2} {:>7.2} {:>7.2} {:>10.2}",
            r.method, r.dsc, r.iou, r.dsc_star, r.iou_star, r.ms_per_frame
        );
    }
}

/// The first row of `rows` with segmentation method `seg` and mode `mode`.
fn find<'a>(rows: &'a [MethodScores], seg: &str, mode: Mode) -> Option<&'a MethodScores> {
    rows.iter()
        .find(|r| r.segmentation == seg && r.mode == mode)
}

/// One line per pattern of seed 000 Tables I–II: `holds` or `DOES NOT HOLD`, with the numbers.
/// The first Table I row is taken as the seed's best method (ToolNet-C with DCGAN), the last
/// CNN-only row as GBDT (the demo's order, [`super::tracking::table_methods`]).
pub fn tracking_patterns(t: &TrackingReport) -> Vec<String> {
    let verdict = |ok: bool| if ok { "holds" } else { "DOES NOT HOLD" };
    let cnns: Vec<&MethodScores> = t
        .single_sources
        .iter()
        .filter(|r| r.mode == Mode::Cnn)
        .collect();
    let Some(sil) = t.single_sources.iter().find(|r| r.mode == Mode::Silhouette) else {
        return vec!["no silhouette row: the seed 000 patterns need one".into()];
    };
    let (Some(&best_cnn), Some(&gbdt)) = (cnns.first(), cnns.last()) else {
        return vec!["no CNN row: the seed 000 patterns need one".into()];
    };
    let pf_of = |r: &MethodScores| find(&t.fusion, &r.segmentation, Mode::Pf);
    let tm_of = |r: &MethodScores| find(&t.fusion, &r.segmentation, Mode::Template);
    let best_single = t
        .single_sources
        .iter()
        .map(|r| r.dsc)
        .fold(f64::NEG_INFINITY, f64::max);
    let top_star = t
        .single_sources
        .iter()
        .max_by(|a, b| a.dsc_star.total_cmp(&b.dsc_star))
        .expect("rows exist");
    let weakest = cnns
        .iter()
        .min_by(|a, b| a.dsc.total_cmp(&b.dsc))
        .expect("rows exist");
    let gains: Vec<String> = cnns
        .iter()
        .map(|r| {
            let d = |f: Option<&MethodScores>| f.map_or(f64::NAN, |f| f.dsc - r.dsc);
            format!(
                "{} PF {:+.1} / TM {:+.1}",
                r.method,
                d(pf_of(r)),
                d(tm_of(r))
            )
        })
        .collect();
    let every_gains = cnns.iter().all(|r| pf_of(r).is_some_and(|f| f.dsc > r.dsc));
    let pf_over_tm = cnns.iter().all(|r| match (pf_of(r), tm_of(r)) {
        (Some(p), Some(m)) => p.dsc > m.dsc,
        _ => false,
    });
    let mut lines = vec![
        format!(
            "Table I, {} has the best mDSC* (seed: 90.8): {} — {} leads with {:.1} ({} {:.1})",
            best_cnn.method,
            verdict(std::ptr::eq(top_star, best_cnn)),
            top_star.method,
            top_star.dsc_star,
            best_cnn.method,
            best_cnn.dsc_star
        ),
        format!(
            "Table I, GBDT the weakest learned method (seed: 65.3 mDSC): {} — lowest is {} with {:.1} (GBDT {:.1})",
            verdict(std::ptr::eq(*weakest, gbdt)),
            weakest.method,
            weakest.dsc,
            gbdt.dsc
        ),
        format!(
            "Table I, far outliers (seed: {} mDSC* 8.4 points above its mDSC): {} — {:.1} → {:.1} (+{:.1})",
            best_cnn.method,
            verdict(best_cnn.dsc_star - best_cnn.dsc >= 3.0),
            best_cnn.dsc,
            best_cnn.dsc_star,
            best_cnn.dsc_star - best_cnn.dsc
        ),
        format!(
            "Table I, the silhouette within a few points of the CNN (seed: 85.6 vs 82.4): {} — {:.1} vs {:.1}",
            verdict((sil.dsc - best_cnn.dsc).abs() <= 6.0),
            sil.dsc,
            best_cnn.dsc
        ),
        format!(
            "Table II, every method gains from the particle filter (seed: +7 to +22): {} — {}",
            verdict(every_gains),
            gains.join("; ")
        ),
        format!(
            "Table II, the particle filter above template matching for every method (seed: by 0.3–4.3): {} — {}",
            verdict(pf_over_tm),
            cnns.iter()
                .map(|r| {
                    let v = |f: Option<&MethodScores>| f.map_or(f64::NAN, |f| f.dsc);
                    format!("{} {:.2} vs {:.2}", r.method, v(pf_of(r)), v(tm_of(r)))
                })
                .collect::<Vec<_>>()
                .join("; ")
        ),
    ];
    // The seed compares its best fused result with the best single source (§VI.E: "compared
    // to the best performances without data fusion").
    let best_pf = t
        .fusion
        .iter()
        .filter(|r| r.mode == Mode::Pf)
        .max_by(|a, b| a.dsc.total_cmp(&b.dsc));
    if let Some(best_pf) = best_pf {
        lines.push(format!(
            "Table II, the best particle-filter row ≥ the best single source + 5 (seed: +9.0): {} — {} {:.1} vs {:.1} ({:+.1})",
            verdict(best_pf.dsc >= best_single + 5.0),
            best_pf.method,
            best_pf.dsc,
            best_single,
            best_pf.dsc - best_single
        ));
    }
    if let (Some(pf), Some(tm)) = (pf_of(best_cnn), tm_of(best_cnn)) {
        lines.push(format!(
            "Table II, template matching above the best single source and below the filter (seed: 90.3 between 85.6 and 94.6): {} — {:.1}",
            verdict(tm.dsc > best_single && tm.dsc < pf.dsc),
            tm.dsc
        ));
        let no_tip = TipErrors::default();
        let tip = t
            .tips
            .iter()
            .find(|(n, _)| *n == pf.method)
            .map(|(_, e)| e)
            .unwrap_or(&no_tip);
        lines.push(format!(
            "The filter refines the kinematic pose (tip error lower on average and on ≥ 80 % of frames): {} — {:.2} → {:.2} px, lower on {:.1} % of frames",
            verdict(tip.refined_px < tip.kinematic_px && tip.improved_share >= 0.8),
            tip.kinematic_px,
            tip.refined_px,
            100.0 * tip.improved_share
        ));
    }
    lines
}

/// Seed 000 Tables I and II.
pub fn tracking_tables(t: &TrackingReport) -> String {
    let mut s = String::new();
    let seeds: Vec<String> = t.seeds.iter().map(|v| v.to_string()).collect();
    let _ = writeln!(
        s,
        "Table I — single sources on {} synthetic test frames (seeds {}; tip occluded in {}) (%, maps thresholded at 0.7)",
        t.frames,
        seeds.join(", "),
        t.occluded_frames
    );
    seed000_rows(&mut s, &t.single_sources);
    let _ = writeln!(
        s,
        "\nTable II — each map fused with the projected silhouette: PF = particle filter (default configuration), TM = template matching [21] (%)"
    );
    seed000_rows(&mut s, &t.fusion);
    for (name, e) in &t.tips {
        let _ = writeln!(
            s,
            "  tip error, {name}: image plane {:.2} px → {:.2} px (lower on {:.1} % of frames); depth {:.2} mm → {:.2} mm",
            e.kinematic_px,
            e.refined_px,
            100.0 * e.improved_share,
            e.kinematic_depth_mm,
            e.refined_depth_mm
        );
    }
    let _ = writeln!(
        s,
        "  first filter: {} unreliable frames (max weight < τ), tip judged occluded on {}; likelihood on {}",
        t.reinitialisations, t.tip_occluded, t.likelihood_backend
    );
    let _ = writeln!(s, "\nSeed 000 patterns:");
    for line in tracking_patterns(t) {
        let _ = writeln!(s, "  {line}");
    }
    s
}

/// One line per pattern of seed 001 Tables 5.1–5.2, `holds` or `DOES NOT HOLD` with the
/// numbers: the two-stream WNet-S at least 1 point of IoU above thermal alone (UNet-S) and not
/// below the four-channel UNet-S4; RGB alone (UNet-S3) at least 10 points below thermal alone;
/// WNet-S box AP50 at least 30 (the seed's 42.3, Table 5.2).
pub fn detection_patterns(d: &DetectionReport) -> Vec<String> {
    let verdict = |ok: bool| if ok { "holds" } else { "DOES NOT HOLD" };
    let row = |name: &str| d.models.iter().find(|m| m.model == name);
    let (Some(wnet), Some(four), Some(thermal), Some(rgb)) =
        (row("WNet-S"), row("UNet-S4"), row("UNet-S"), row("UNet-S3"))
    else {
        return vec!["the seed 001 patterns need the WNet-S and UNet-S, -S4, -S3 rows".into()];
    };
    let ap50 = 100.0 * wnet.coco.stats[1].max(0.0);
    vec![
        format!(
            "Table 5.1, fusion above thermal alone (seed: WNet-S 33.1 vs UNet-S 30.4 IoU): {} — {:.1} vs {:.1} ({:+.1})",
            verdict(wnet.iou >= thermal.iou + 1.0),
            wnet.iou,
            thermal.iou,
            wnet.iou - thermal.iou
        ),
        format!(
            "Table 5.1, two encoders not below four input channels (seed: WNet-S 33.1 vs UNet-S4 31.7): {} — {:.1} vs {:.1}",
            verdict(wnet.iou >= four.iou),
            wnet.iou,
            four.iou
        ),
        format!(
            "Table 5.1, RGB alone far below thermal alone (seed: UNet-S3 16.2 vs UNet-S 30.4): {} — {:.1} vs {:.1} ({:+.1})",
            verdict(rgb.iou <= thermal.iou - 10.0),
            rgb.iou,
            thermal.iou,
            rgb.iou - thermal.iou
        ),
        format!(
            "Table 5.2, WNet-S box AP50 at least 30 (seed: 42.3): {} — {:.1}",
            verdict(ap50 >= 30.0),
            ap50
        ),
    ]
}

/// Table 5.1's IoU by trip condition (clear day, fog, glare, night), each model at its own
/// threshold; conditions without frames are left out.
fn by_condition_table(s: &mut String, d: &DetectionReport) {
    let Some(first) = d.models.first() else {
        return;
    };
    let _ = write!(s, "  IoU by condition (pairs):");
    for (c, n, _) in &first.by_condition {
        let _ = write!(s, " {:>11}", format!("{c} ({n})"));
    }
    let _ = writeln!(s);
    for m in &d.models {
        let _ = write!(s, "  {:<24} ", m.model);
        for (_, _, iou) in &m.by_condition {
            let _ = write!(s, " {iou:>11.2}");
        }
        let _ = writeln!(s);
    }
}

/// Seed 001 alignment summary and Tables 5.1–5.3.
pub fn detection_tables(d: &DetectionReport) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "Alignment — mean corner error in thermal px ({}×{}), trip accumulation (§3.6)",
        d.size.0, d.size.1
    );
    let _ = writeln!(
        s,
        "  {:<6} {:<6} {:<7} {:>12} {:>12} {:>8} {:>9}",
        "trip", "light", "weather", "calibration", "accumulated", "corr.", "accepted"
    );
    for a in &d.alignment {
        let _ = writeln!(
            s,
            "  {:<6} {:<6} {:<7} {:>12.2} {:>12.2} {:>8} {:>9}",
            a.trip,
            if a.night { "night" } else { "day" },
            a.weather.name(),
            a.prealign_error_px,
            a.aligned_error_px,
            a.correspondences,
            a.accepted
        );
    }
    let _ = writeln!(
        s,
        "\nTable 5.1 — segmentation on {} synthetic frame pairs, data-set (true) alignment (%, threshold of max mean IoU)",
        d.frames
    );
    let _ = writeln!(
        s,
        "  {:<12} {:>8} {:>6} {:>7} {:>7} {:>7} {:>7} {:>7} {:>9}",
        "model", "params M", "thr", "IoU", "Dice", "MCC", "Prec", "Rec", "ms/frame"
    );
    for m in &d.models {
        let _ = writeln!(
            s,
            "  {:<12} {:>8.2} {:>6.2} {:>7.2} {:>7.2} {:>7.2} {:>7.2} {:>7.2} {:>9.2}",
            m.model,
            m.params_m,
            m.threshold,
            m.iou,
            m.dice,
            m.matthews,
            m.precision,
            m.recall,
            m.ms_per_frame
        );
    }
    by_condition_table(&mut s, d);
    if !d.architectures.is_empty() {
        let _ = writeln!(
            s,
            "  without shipped weights (seeded, timed on {} pairs; `train wnet --model …` or a converted checkpoint scores them):",
            super::detection::TIMED_FRAMES
        );
        for a in &d.architectures {
            let _ = writeln!(
                s,
                "  {:<12} {:>8.2} {:>6} {:>7} {:>7} {:>7} {:>7} {:>7} {:>9.2}",
                a.model, a.params_m, "–", "–", "–", "–", "–", "–", a.ms_per_frame
            );
        }
    }
    let e = &d.end_to_end;
    let _ = writeln!(
        s,
        "  end to end, {}: IoU {:.2}, Dice {:.2}, box AP {:.2} (thr {:.2})",
        e.model,
        e.iou,
        e.dice,
        100.0 * e.coco.stats[0].max(0.0),
        e.threshold
    );
    let _ = writeln!(s, "\nTable 5.2 — COCO box AP (%, thesis area ranges)");
    let _ = writeln!(
        s,
        "  {:<10} {:>7} {:>7} {:>7} {:>8} {:>8} {:>8}",
        "model", "AP", "AP50", "AP75", "AP small", "AP med", "AP large"
    );
    for m in &d.models {
        let st = &m.coco.stats;
        let _ = writeln!(
            s,
            "  {:<10} {:>7.2} {:>7.2} {:>7.2} {:>8.2} {:>8.2} {:>8.2}",
            m.model,
            100.0 * st[0].max(0.0),
            100.0 * st[1].max(0.0),
            100.0 * st[2].max(0.0),
            100.0 * st[3].max(0.0),
            100.0 * st[4].max(0.0),
            100.0 * st[5].max(0.0)
        );
    }
    let _ = writeln!(
        s,
        "  (an area class with no ground truth reports 0 here; pycocotools prints −1)"
    );
    let _ = writeln!(s, "\nSeed 001 patterns:");
    for line in detection_patterns(d) {
        let _ = writeln!(s, "  {line}");
    }
    let _ = writeln!(s, "\nTable 5.3 — boxes at IoU 0.5 per size class");
    let _ = writeln!(
        s,
        "  {:<10} {:<7} {:>5} {:>5} {:>5} {:>7} {:>7} {:>7}",
        "model", "size", "TP", "FP", "FN", "Prec", "Rec", "F1"
    );
    for m in &d.models {
        for a in &m.coco.areas {
            let c = &a.counts;
            let _ = writeln!(
                s,
                "  {:<10} {:<7} {:>5} {:>5} {:>5} {:>7.2} {:>7.2} {:>7.2}",
                m.model,
                a.label,
                c.tp,
                c.fp,
                c.fn_,
                100.0 * c.precision,
                100.0 * c.recall,
                100.0 * c.f1
            );
        }
    }
    s
}

/// The whole demo report as text.
pub fn render(r: &DemoReport) -> String {
    format!(
        "backend: {}\n\n{}\n{}\nwrote {} files; {:.1} s in all\n",
        r.backend,
        r.tracking.as_ref().map(tracking_tables).unwrap_or_default(),
        r.detection
            .as_ref()
            .map(detection_tables)
            .unwrap_or_default(),
        r.outputs.len(),
        r.seconds
    )
}
