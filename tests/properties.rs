//! Property tests: the convex hull, box IoU, the seed-001 pixel metrics, the silhouette
//! rasteriser and the eq. (4) likelihood on random inputs, each against a deliberately simple
//! reference or an identity that holds for every input.

use fusionseg::align::warp::iou_xyxy;
use fusionseg::geometry::{convex_hull, Camera, FieldOfView, Mask, RowSpans};
use fusionseg::metrics::segmentation::{seed001_image, SegImage};
use fusionseg::tracking::likelihood::{literal_terms, ConfidenceMap, LikelihoodContext};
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

/// Whether the pixel centre `(x, y)` (integer coordinates) lies inside `poly` by the even–odd
/// rule with half-open edges: an edge counts where `min y ≤ y < max y` and it crosses the row
/// right of `x` — the raster's pixel-centre convention, written out per pixel.
fn centre_inside(poly: &[DVec2], x: usize, y: usize) -> bool {
    let (px, py) = (x as f64, y as f64);
    let mut inside = false;
    for (i, &a) in poly.iter().enumerate() {
        let b = poly[(i + 1) % poly.len()];
        let (p, q) = if a.y <= b.y { (a, b) } else { (b, a) };
        if p.y <= py && py < q.y && p.x + (py - p.y) * (q.x - p.x) / (q.y - p.y) > px {
            inside = !inside;
        }
    }
    inside
}

/// A coordinate in `[-4, 28)`: on the quarter-pixel grid (so vertices and edges fall exactly on
/// pixel centres) or anywhere.
fn coordinate() -> impl Strategy<Value = f64> {
    prop_oneof![(-16i32..112).prop_map(|q| q as f64 / 4.0), -4.0f64..28.0]
}

/// A convex polygon (the hull of 3 to 12 random points, possibly degenerate), in either
/// orientation and from any starting vertex.
fn convex_polygon() -> impl Strategy<Value = Vec<DVec2>> {
    (
        prop::collection::vec((coordinate(), coordinate()), 3..12),
        any::<bool>(),
        0usize..12,
    )
        .prop_map(|(points, reverse, start)| {
            let points: Vec<DVec2> = points.into_iter().map(|(x, y)| DVec2::new(x, y)).collect();
            let mut hull = convex_hull(&points);
            if reverse {
                hull.reverse();
            }
            if !hull.is_empty() {
                let k = start % hull.len();
                hull.rotate_left(k);
            }
            hull
        })
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(1024))]

    /// The row-span rasteriser (and the literal mask raster) of a convex polygon, clipped to a
    /// small image, sets exactly the pixels whose centres are inside by the per-pixel test.
    #[test]
    fn raster_equals_per_pixel_centre_test(
        poly in convex_polygon(),
        w in 1u32..25,
        h in 1u32..21,
    ) {
        let spans = RowSpans::from_convex_polygon(&poly, w, h);
        let mask = spans.to_mask();
        let literal = Mask::from_polygon_literal(&poly, w, h);
        let mut count = 0;
        for y in 0..h as usize {
            for x in 0..w as usize {
                let want = centre_inside(&poly, x, y);
                count += u64::from(want);
                let i = y * w as usize + x;
                prop_assert_eq!(mask.data[i] != 0, want, "spans at ({}, {}) of {:?}", x, y, poly);
                prop_assert_eq!(literal.data[i] != 0, want, "literal at ({}, {})", x, y);
            }
        }
        prop_assert_eq!(spans.area(), count);
    }

    /// eq. (4) on a small random map, field of view and odd κ: the literal terms and the fast
    /// row-span terms equal the sums taken pixel by pixel here — M the polygon's pixel centres
    /// inside M_c, the ring the pixels of M_c within ⌊k/2⌋ (Chebyshev) of M and not in M. The
    /// cases include thin slivers whose nearby rows' spans lie far apart in x (the saved
    /// regression case is one), where the fast path must scan instead of taking the hull.
    #[test]
    fn likelihood_equals_per_pixel_sums(
        poly in convex_polygon(),
        (w, h, map) in (4u32..21, 4u32..17).prop_flat_map(|(w, h)| {
            (Just(w), Just(h), prop::collection::vec(0.0f32..1.0, (w * h) as usize))
        }),
        fov in prop::option::of((0.0f64..20.0, 0.0f64..16.0, 2.0f64..14.0)),
        half in 0usize..5,
    ) {
        let kernel = 2 * half + 1;
        let mut camera = Camera::pinhole(w, h, 10.0, 10.0, w as f64 / 2.0, h as f64 / 2.0);
        camera.fov = fov.map(|(cx, cy, radius)| FieldOfView { cx, cy, radius });
        let in_fov = |x: usize, y: usize| {
            fov.is_none_or(|(cx, cy, r)| (x as f64 - cx).powi(2) + (y as f64 - cy).powi(2) <= r * r)
        };
        let (wu, hu) = (w as usize, h as usize);
        let m = |x: usize, y: usize| centre_inside(&poly, x, y) && in_fov(x, y);
        let (mut sum_in, mut count_in, mut sum_ring, mut count_ring) = (0.0f64, 0u64, 0.0f64, 0u64);
        for y in 0..hu {
            for x in 0..wu {
                let s = map[y * wu + x] as f64;
                let near = (y.saturating_sub(half)..(y + half + 1).min(hu))
                    .any(|v| (x.saturating_sub(half)..(x + half + 1).min(wu)).any(|u| m(u, v)));
                if m(x, y) {
                    sum_in += s;
                    count_in += 1;
                } else if near && in_fov(x, y) {
                    sum_ring += s;
                    count_ring += 1;
                }
            }
        }
        let want = match (count_in, count_ring) {
            (0, _) => 0.0,
            (_, 0) => sum_in / count_in as f64,
            _ => sum_in / count_in as f64 - sum_ring / count_ring as f64,
        };
        let map = ConfidenceMap::new(w, h, &map, "random map").unwrap();
        let literal = literal_terms(&poly, &camera, &map, kernel);
        let fast = LikelihoodContext::new(&map, &camera, kernel)
            .unwrap()
            .terms(&RowSpans::from_convex_polygon(&poly, w, h));
        for (path, t) in [("literal", literal), ("fast", fast)] {
            prop_assert_eq!((t.count_in, t.count_ring), (count_in, count_ring), "{} counts", path);
            prop_assert!((t.sum_in - sum_in).abs() < 1e-9 && (t.sum_ring - sum_ring).abs() < 1e-9);
            prop_assert!(
                (t.likelihood() - want).abs() < 1e-9,
                "{} likelihood {} vs per-pixel {}", path, t.likelihood(), want
            );
        }
    }
}
