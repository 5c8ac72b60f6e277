//! Property tests: the convex hull, box IoU and the seed-001 pixel metrics on random inputs,
//! each against a deliberately simple reference or an identity that holds for every input.

use fusionseg::align::warp::iou_xyxy;
use fusionseg::geometry::convex_hull;
use fusionseg::metrics::segmentation::{seed001_image, SegImage};
use glam::DVec2;
use proptest::prelude::*;

/// `(a − o) × (b − o)`: positive when `o → a → b` turns counter-clockwise (x right, y up).
fn cross(o: DVec2, a: DVec2, b: DVec2) -> f64 {
    (a - o).perp_dot(b - o)
}

proptest! {
    /// The hull's vertices are input points, every turn is strictly counter-clockwise (convex,
    /// no collinear vertex), and every input point lies inside or on it.
    #[test]
    fn hull_is_convex_and_contains_every_point(
        coords in prop::collection::vec((-40i32..40, -40i32..40), 3..60)
    ) {
        let points: Vec<DVec2> = coords
            .iter()
            .map(|&(x, y)| DVec2::new(x as f64 * 0.5, y as f64 * 0.25))
            .collect();
        let hull = convex_hull(&points);
        for v in &hull {
            prop_assert!(points.contains(v), "vertex {v} is not an input point");
        }
        if hull.len() >= 3 {
            let n = hull.len();
            for i in 0..n {
                let (o, a, b) = (hull[i], hull[(i + 1) % n], hull[(i + 2) % n]);
                prop_assert!(cross(o, a, b) > 0.0, "turn at {a} is not strictly convex");
            }
            for p in &points {
                for i in 0..n {
                    prop_assert!(
                        cross(hull[i], hull[(i + 1) % n], *p) >= -1e-9,
                        "{p} lies outside edge {i}"
                    );
                }
            }
        } else {
            // Fewer than three vertices: the distinct points are collinear or fewer than three.
            let distinct: Vec<DVec2> = points.iter().fold(Vec::new(), |mut acc, p| {
                if !acc.contains(p) {
                    acc.push(*p);
                }
                acc
            });
            let (a, b) = (distinct[0], *distinct.last().unwrap());
            prop_assert!(distinct.iter().all(|p| cross(a, b, *p) == 0.0));
        }
    }

    /// IoU of integer-cornered boxes equals the ratio of unit cells counted one by one.
    #[test]
    fn box_iou_equals_counted_cells(
        a in (0i32..12, 0i32..12, 0i32..12, 0i32..12),
        b in (0i32..12, 0i32..12, 0i32..12, 0i32..12),
    ) {
        let sorted = |(x0, y0, x1, y1): (i32, i32, i32, i32)| {
            [x0.min(x1), y0.min(y1), x0.max(x1), y0.max(y1)]
        };
        let (ra, rb) = (sorted(a), sorted(b));
        let inside = |r: &[i32; 4], x: i32, y: i32| x >= r[0] && x < r[2] && y >= r[1] && y < r[3];
        let (mut inter, mut union) = (0u32, 0u32);
        for y in 0..12 {
            for x in 0..12 {
                let (ia, ib) = (inside(&ra, x, y), inside(&rb, x, y));
                inter += u32::from(ia && ib);
                union += u32::from(ia || ib);
            }
        }
        let want = if union > 0 { inter as f64 / union as f64 } else { 0.0 };
        let f = |r: [i32; 4]| r.map(f64::from);
        let got = iou_xyxy(&f(ra), &f(rb));
        prop_assert!((got - want).abs() < 1e-12, "{got} vs counted {want}");
        prop_assert_eq!(got, iou_xyxy(&f(rb), &f(ra)));
    }

    /// Seed 001's per-image scores: IoU and Dice from pixels counted one by one, Dice =
    /// 2·IoU/(1 + IoU), and precision, recall in [0, 1], Matthews in [−1, 1].
    #[test]
    fn pixel_metrics_agree_with_counting_and_their_identities(
        pixels in prop::collection::vec((0.0f32..1.0, any::<bool>()), 1..300),
        threshold in 0.05f32..0.95,
    ) {
        let confidence: Vec<f32> = pixels.iter().map(|p| p.0).collect();
        let truth: Vec<bool> = pixels.iter().map(|p| p.1).collect();
        let s = seed001_image(
            &SegImage {
                confidence: &confidence,
                ground_truth: &truth,
                width: pixels.len(),
                height: 1,
            },
            threshold,
        )
        .unwrap();
        let (mut tp, mut fp, mut fn_) = (0u32, 0u32, 0u32);
        for (&c, &g) in confidence.iter().zip(&truth) {
            match (c > threshold, g) {
                (true, true) => tp += 1,
                (true, false) => fp += 1,
                (false, true) => fn_ += 1,
                (false, false) => {}
            }
        }
        if tp + fp + fn_ > 0 {
            let iou = tp as f64 / (tp + fp + fn_) as f64;
            prop_assert!((s.iou - iou).abs() < 1e-12, "IoU {} vs counted {iou}", s.iou);
            prop_assert!((s.dice - 2.0 * iou / (1.0 + iou)).abs() < 1e-12);
        }
        for v in [s.iou, s.dice, s.precision, s.recall] {
            prop_assert!((0.0..=1.0).contains(&v), "{s:?}");
        }
        prop_assert!((-1.0..=1.0).contains(&s.matthews), "{s:?}");
    }
}
