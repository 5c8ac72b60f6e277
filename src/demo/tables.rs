//! The demo's results in the seeds' table layouts: seed 000 Tables I–II (mDSC, mIoU and the
//! starred variants per method) and seed 001 Tables 5.1–5.3 (segmentation metrics at the
//! threshold of maximum mean IoU, COCO AP, and P/R/F1 with TP/FP/FN per size class).

use super::detection::DetectionReport;
use super::tracking::{MethodScores, TipErrors, TrackingReport};
use super::DemoReport;
use std::fmt::Write;

fn seed000_rows(s: &mut String, rows: &[MethodScores]) {
    let _ = writeln!(
        s,
        "  {:<26} {:>7} {:>7} {:>7} {:>7} {:>10}",
        "method", "mDSC", "mIoU", "mDSC*", "mIoU*", "ms/frame"
    );
    for r in rows {
        let _ = writeln!(
            s,
            "  {:<26} {:>7.2} {:>7.2} {:>7.2} {:>7.2} {:>10.2}",
            r.method, r.dsc, r.iou, r.dsc_star, r.iou_star, r.ms_per_frame
        );
    }
}

/// One line per pattern of seed 000 Tables I–II: `holds` or `DOES NOT HOLD`, with the numbers.
pub fn tracking_patterns(t: &TrackingReport) -> Vec<String> {
    let (cnn, sil) = (&t.single_sources[0], &t.single_sources[1]);
    let (tm, pf) = (&t.fusion[0], &t.fusion[t.fusion.len() - 1]);
    let best = cnn.dsc.max(sil.dsc);
    let verdict = |ok: bool| if ok { "holds" } else { "DOES NOT HOLD" };
    let no_tip = TipErrors::default();
    let tip = t.tips.last().map(|(_, e)| e).unwrap_or(&no_tip);
    vec![
        format!(
            "Table I, far outliers (seed: CNN mDSC* 8.4 points above its mDSC): {} — {:.1} → {:.1} (+{:.1})",
            verdict(cnn.dsc_star - cnn.dsc >= 3.0),
            cnn.dsc,
            cnn.dsc_star,
            cnn.dsc_star - cnn.dsc
        ),
        format!(
            "Table I, the silhouette within a few points of the CNN (seed: 85.6 vs 82.4): {} — {:.1} vs {:.1}",
            verdict((sil.dsc - cnn.dsc).abs() <= 6.0),
            sil.dsc,
            cnn.dsc
        ),
        format!(
            "Table II, the particle filter ≥ the best single source + 5 (seed: +8–9): {} — {:.1} vs {:.1} ({:+.1})",
            verdict(pf.dsc >= best + 5.0),
            pf.dsc,
            best,
            pf.dsc - best
        ),
        format!(
            "Table II, template matching above the best single source and below the filter (seed: 90.3 between 85.6 and 94.6): {} — {:.1}",
            verdict(tm.dsc > best && tm.dsc < pf.dsc),
            tm.dsc
        ),
        format!(
            "The filter refines the kinematic pose (tip error lower on average and on ≥ 80 % of frames): {} — {:.2} → {:.2} px, lower on {:.0} % of frames",
            verdict(tip.refined_px < tip.kinematic_px && tip.improved_share >= 0.8),
            tip.kinematic_px,
            tip.refined_px,
            100.0 * tip.improved_share
        ),
    ]
}

/// Seed 000 Tables I and II.
pub fn tracking_tables(t: &TrackingReport) -> String {
    let mut s = String::new();
    let seeds: Vec<String> = t.seeds.iter().map(|v| v.to_string()).collect();
    let _ = writeln!(
        s,
        "Table I — single sources on {} synthetic test frames (seeds {}; tip occluded in {}) (%, threshold 0.7 for the CNN)",
        t.frames,
        seeds.join(", "),
        t.occluded_frames
    );
    seed000_rows(&mut s, &t.single_sources);
    let _ = writeln!(
        s,
        "\nTable II — fusion of the CNN map and the projected silhouette (%)"
    );
    seed000_rows(&mut s, &t.fusion);
    for (name, e) in &t.tips {
        let _ = writeln!(
            s,
            "  tip error, {name}: image plane {:.2} px → {:.2} px (lower on {:.0} % of frames); depth {:.2} mm → {:.2} mm",
            e.kinematic_px,
            e.refined_px,
            100.0 * e.improved_share,
            e.kinematic_depth_mm,
            e.refined_depth_mm
        );
    }
    let _ = writeln!(
        s,
        "  last filter: {} unreliable frames (max weight < τ), tip judged occluded on {}; likelihood on {}",
        t.reinitialisations, t.tip_occluded, t.likelihood_backend
    );
    let _ = writeln!(s, "\nSeed 000 patterns:");
    for line in tracking_patterns(t) {
        let _ = writeln!(s, "  {line}");
    }
    s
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
        "  {:<6} {:<6} {:>12} {:>12} {:>8} {:>9}",
        "trip", "light", "calibration", "accumulated", "corr.", "accepted"
    );
    for a in &d.alignment {
        let _ = writeln!(
            s,
            "  {:<6} {:<6} {:>12.2} {:>12.2} {:>8} {:>9}",
            a.trip,
            if a.night { "night" } else { "day" },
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
        "  {:<10} {:>8} {:>6} {:>7} {:>7} {:>7} {:>7} {:>7} {:>9}",
        "model", "params M", "thr", "IoU", "Dice", "MCC", "Prec", "Rec", "ms/frame"
    );
    for m in &d.models {
        let _ = writeln!(
            s,
            "  {:<10} {:>8.2} {:>6.2} {:>7.2} {:>7.2} {:>7.2} {:>7.2} {:>7.2} {:>9.2}",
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
        tracking_tables(&r.tracking),
        r.detection
            .as_ref()
            .map(detection_tables)
            .unwrap_or_default(),
        r.outputs.len(),
        r.seconds
    )
}
