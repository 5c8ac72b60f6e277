//! The demo's results in the seeds' table layouts: seed 000 Tables I–II (mDSC, mIoU and the
//! starred variants per method) and seed 001 Tables 5.1–5.3 (segmentation metrics at the
//! threshold of maximum mean IoU, COCO AP, and P/R/F1 with TP/FP/FN per size class).

use super::detection::DetectionReport;
use super::tracking::{MethodScores, TrackingReport};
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

/// Seed 000 Tables I and II.
pub fn tracking_tables(t: &TrackingReport) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "Table I — single sources on {} synthetic test frames (%, threshold 0.7 for the CNN)",
        t.frames
    );
    seed000_rows(&mut s, &t.single_sources);
    let _ = writeln!(
        s,
        "\nTable II — fusion of the CNN map and the projected silhouette (%)"
    );
    seed000_rows(&mut s, &t.fusion);
    let _ = writeln!(
        s,
        "  kinematic position error {:.2} mm → {:.2} mm after the particle filter; {} unreliable \
         frames (max weight < τ); likelihood on {}",
        t.kinematic_error_mm, t.refined_error_mm, t.reinitialisations, t.likelihood_backend
    );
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
        detection_tables(&r.detection),
        r.outputs.len(),
        r.seconds
    )
}
