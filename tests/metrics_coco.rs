//! COCO AP on small constructed cases whose values are worked out by hand in each test.
//!
//! Notation: rc/pr are the cumulative recall/precision over detections sorted by score; pr is
//! made monotone from the right; each of the 101 recall points r takes pr at the first index
//! with rc ≥ r (0 beyond the reached recall); AP is the mean over the 101 points (and over the
//! 10 IoU thresholds for AP@[.5:.95]).

use fusionseg::metrics::coco::{
    CocoAnnotation, CocoCategory, CocoDetection, CocoGroundTruth, CocoImage,
};
use fusionseg::metrics::{evaluate_bbox, AreaRanges};

fn gt(images: &[u64], boxes: &[(u64, [f64; 4], u8)]) -> CocoGroundTruth {
    CocoGroundTruth {
        images: images
            .iter()
            .map(|&id| CocoImage {
                id,
                width: 200,
                height: 200,
                file_name: format!("{id}.png"),
            })
            .collect(),
        annotations: boxes
            .iter()
            .enumerate()
            .map(|(i, &(image_id, bbox, iscrowd))| CocoAnnotation {
                id: i as u64 + 1,
                image_id,
                category_id: 1,
                bbox,
                area: None,
                iscrowd,
                object_type: None,
            })
            .collect(),
        categories: vec![CocoCategory {
            id: 1,
            name: "object".into(),
        }],
    }
}

fn det(image_id: u64, bbox: [f64; 4], score: f64) -> CocoDetection {
    CocoDetection {
        image_id,
        category_id: 1,
        bbox,
        score,
    }
}

fn close(a: f64, b: f64) {
    assert!((a - b).abs() < 1e-9, "{a} != {b}");
}

#[test]
fn tp_fp_tp_on_one_image() {
    // GT g1, g2 (10×10, area 100: COCO "small"). Detections by score: exact g1 (TP), nowhere
    // (FP), exact g2 (TP), at every IoU threshold.
    // rc = [.5, .5, 1], pr = [1, .5, 2/3] → monotone [1, 2/3, 2/3].
    // r = 0.00…0.50 (51 points) → index 0 → 1; r = 0.51…1.00 (50 points) → index 2 → 2/3.
    // AP = (51 + 50·2/3) / 101.
    let g = gt(
        &[1],
        &[(1, [0., 0., 10., 10.], 0), (1, [50., 50., 10., 10.], 0)],
    );
    let d = vec![
        det(1, [0., 0., 10., 10.], 0.9),
        det(1, [120., 120., 10., 10.], 0.8),
        det(1, [50., 50., 10., 10.], 0.7),
    ];
    let s = evaluate_bbox(&g, &d, AreaRanges::Coco);
    let ap = (51.0 + 50.0 * 2.0 / 3.0) / 101.0;
    close(s.stats[0], ap);
    close(s.stats[1], ap);
    close(s.stats[2], ap);
    close(s.stats[3], ap); // small
    assert_eq!(s.stats[4], -1.0); // no medium ground truth
    assert_eq!(s.stats[5], -1.0);
    close(s.stats[6], 0.5); // AR@1: only the best detection of the image counts
    close(s.stats[7], 1.0);
    close(s.stats[8], 1.0);
    // Counts at IoU 0.5: TP 2, FP 1, FN 0 → P 2/3, R 1, F1 = 2·(2/3)/(5/3) = 0.8.
    let c = s.areas[0].counts;
    assert_eq!((c.tp, c.fp, c.fn_), (2, 1, 0));
    close(c.precision, 2.0 / 3.0);
    close(c.f1, 0.8);
}

#[test]
fn iou_exactly_075_counts_at_six_thresholds() {
    // IoU = 75/100 = 0.75, matched at thresholds 0.50…0.75 (six of ten, the linspace value
    // of 0.75 is exact) with AP 1 each and AP 0 at 0.80…0.95 → AP = 0.6, AP50 = AP75 = 1.
    let g = gt(&[1], &[(1, [0., 0., 10., 10.], 0)]);
    let d = vec![det(1, [0., 0., 10., 7.5], 0.5)];
    let s = evaluate_bbox(&g, &d, AreaRanges::Coco);
    close(s.stats[0], 0.6);
    close(s.stats[1], 1.0);
    close(s.stats[2], 1.0);
    close(s.stats[8], 0.6); // AR: recall 1 at six thresholds, 0 at four
}

#[test]
fn crowd_region_absorbs_detections() {
    // g2 is a crowd region: d1 inside it (IoU = inter/area(d) = 1) is ignored, not an FP.
    // Only d2 counts: rc = [0, 1], pr = [0, 1] → monotone [1, 1] → AP = 1.
    let crowd = gt(
        &[1],
        &[(1, [0., 0., 10., 10.], 0), (1, [50., 50., 40., 40.], 1)],
    );
    let d = vec![
        det(1, [55., 55., 10., 10.], 0.9),
        det(1, [0., 0., 10., 10.], 0.8),
    ];
    close(evaluate_bbox(&crowd, &d, AreaRanges::Coco).stats[0], 1.0);
    // Without the crowd flag d1 is an FP (IoU 100/1600) and g2 is missed:
    // rc = [0, .5], pr = [0, .5] → [.5, .5]; r = 0…0.50 → .5 (51 points), beyond → 0.
    let normal = gt(
        &[1],
        &[(1, [0., 0., 10., 10.], 0), (1, [50., 50., 40., 40.], 0)],
    );
    close(
        evaluate_bbox(&normal, &d, AreaRanges::Coco).stats[0],
        51.0 * 0.5 / 101.0,
    );
}

#[test]
fn detections_ranked_across_images() {
    // Image 1: det .6 on g1 (TP). Image 2: det .9 nowhere (FP), det .5 on g2 (TP).
    // Global order .9 FP, .6 TP, .5 TP: rc = [0, .5, 1], pr = [0, .5, 2/3] → all 2/3.
    let g = gt(
        &[1, 2],
        &[(1, [0., 0., 20., 20.], 0), (2, [0., 0., 20., 20.], 0)],
    );
    let d = vec![
        det(1, [0., 0., 20., 20.], 0.6),
        det(2, [100., 100., 20., 20.], 0.9),
        det(2, [0., 0., 20., 20.], 0.5),
    ];
    let s = evaluate_bbox(&g, &d, AreaRanges::Coco);
    close(s.stats[0], 2.0 / 3.0);
}

#[test]
fn thesis_ranges_ignore_sub_valid_objects_and_split_sizes() {
    // A 1×1 GT (area 1 < 1.75² ≈ 3.06) is ignored in every thesis range; the detection on
    // it is ignored too. A 5×5 (small) and a 30×30 (large) GT, both found exactly.
    let g = gt(
        &[1],
        &[
            (1, [0., 0., 1., 1.], 0),
            (1, [10., 10., 5., 5.], 0),
            (1, [50., 50., 30., 30.], 0),
        ],
    );
    let d = vec![
        det(1, [0., 0., 1., 1.], 0.95),
        det(1, [10., 10., 5., 5.], 0.9),
        det(1, [50., 50., 30., 30.], 0.8),
    ];
    let s = evaluate_bbox(&g, &d, AreaRanges::Thesis);
    assert_eq!(s.areas[0].label, "valid");
    close(s.areas[0].ap, 1.0);
    close(s.areas[1].ap, 1.0); // small: only the 5×5, the large det is out of range
    assert_eq!(s.areas[2].ap, -1.0); // medium: nothing
    close(s.areas[3].ap, 1.0);
    let c = s.areas[0].counts;
    assert_eq!((c.tp, c.fp, c.fn_), (2, 0, 0));
    // With COCO ranges the 1×1 object counts and is found too.
    let c = evaluate_bbox(&g, &d, AreaRanges::Coco).areas[0].counts;
    assert_eq!((c.tp, c.fp, c.fn_), (3, 0, 0));
}

#[test]
fn no_detections_and_no_ground_truth() {
    // GT but no detections: AP 0 (precision 0 at every recall point), FN = 2.
    let g = gt(
        &[1],
        &[(1, [0., 0., 10., 10.], 0), (1, [30., 0., 10., 10.], 0)],
    );
    let s = evaluate_bbox(&g, &[], AreaRanges::Coco);
    close(s.stats[0], 0.0);
    assert_eq!(s.areas[0].counts.fn_, 2);
    // Detections but no GT at all: AP undefined (−1), every detection an FP.
    let empty = gt(&[1], &[]);
    let s = evaluate_bbox(&empty, &[det(1, [0., 0., 5., 5.], 0.3)], AreaRanges::Coco);
    assert_eq!(s.stats[0], -1.0);
    assert_eq!(s.areas[0].counts.fp, 1);
}

#[test]
fn a_ground_truth_is_matched_once() {
    // Two detections on the same GT: the better-scored one is the TP, the second an FP.
    // rc = [1, 1], pr = [1, .5] → monotone [1, .5]; every r → index 0 → AP = 1.
    let g = gt(&[1], &[(1, [0., 0., 10., 10.], 0)]);
    let d = vec![
        det(1, [0., 0., 10., 10.], 0.9),
        det(1, [0., 0., 10., 10.], 0.8),
    ];
    let s = evaluate_bbox(&g, &d, AreaRanges::Coco);
    close(s.stats[0], 1.0);
    let c = s.areas[0].counts;
    assert_eq!((c.tp, c.fp), (1, 1));
}
