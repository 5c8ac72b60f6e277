//! Convex hull (outer envelope) of projected points: Andrew's monotone chain (seed 000 §IV).
//!
//! Two ways to drop points that cannot be hull vertices before the sort:
//! * for any cloud, the Akl–Toussaint heuristic drops the points strictly inside the octagon of
//!   extreme points;
//! * for a cloud close to one seen before (the particle filter projects the same ring points
//!   for thousands of nearby poses), a [`HullHint`] remembers, for each point strictly inside
//!   the earlier hull, the triangle of that hull's fan which held it. At the new positions the
//!   triangle's corners are still points of the cloud, so a point strictly inside its triangle
//!   is strictly inside the new hull and is dropped (three cross products); the rest are
//!   sorted by insertion from the earlier x-order, which is nearly sorted already.
//!
//! Either way the hull is the same: the chain runs over a superset of its vertices.

use glam::DVec2;

/// Reusable buffers of [`convex_hull_into`].
#[derive(Clone, Debug, Default)]
pub struct HullScratch {
    sorted: Vec<DVec2>,
    fan: Vec<DVec2>,
    hull: Vec<DVec2>,
}

/// What one cloud's hull says about the hulls of the same points moved a little.
#[derive(Clone, Debug)]
pub struct HullHint {
    /// Every point index in (x, y) order, each with the `i` of the fan triangle
    /// (ring[0], ring[i], ring[i + 1]) of the cloud's hull that held it strictly, or 0 for none
    /// (the hull's vertices among them).
    order: Vec<(u32, u32)>,
    /// The hull's vertices, counter-clockwise from the first.
    ring: Vec<u32>,
}

impl HullHint {
    /// The hint from `points` (the cloud the later ones are near).
    pub fn new(points: &[DVec2]) -> Self {
        let mut order: Vec<u32> = (0..points.len() as u32).collect();
        order.sort_unstable_by(|&a, &b| by_x_then_y(&points[a as usize], &points[b as usize]));
        let mut finite: Vec<u32> = order
            .iter()
            .copied()
            .filter(|&i| points[i as usize].is_finite())
            .collect();
        let mut ring = Vec::new();
        monotone_chain(&mut finite, |i| points[i as usize], &mut ring);
        let hull: Vec<DVec2> = ring.iter().map(|&i| points[i as usize]).collect();
        let order = order
            .into_iter()
            .map(|i| {
                (
                    i,
                    fan_triangle(&hull, points[i as usize]).map_or(0, |t| t as u32),
                )
            })
            .collect();
        Self { order, ring }
    }
}

/// Returns the convex hull of `points` in counter-clockwise order (image axes: x right, y down,
/// so the order appears clockwise on screen), without collinear or duplicate vertices.
/// Non-finite points are ignored. Fewer than three distinct points give those points back.
pub fn convex_hull(points: &[DVec2]) -> Vec<DVec2> {
    let mut scratch = HullScratch::default();
    convex_hull_into(points, None, &mut scratch);
    scratch.hull
}

/// [`convex_hull`] into `scratch` (no allocation once its buffers have grown). `hint`, a
/// [`HullHint`] of the same points (same length) at nearby positions, only changes how fast the
/// hull is found, never the hull; a hint of another length is ignored.
pub fn convex_hull_into<'s>(
    points: &[DVec2],
    hint: Option<&HullHint>,
    scratch: &'s mut HullScratch,
) -> &'s [DVec2] {
    let HullScratch { sorted, fan, hull } = scratch;
    let at = |i: u32| points[i as usize];
    hull.clear();
    sorted.clear();
    match hint {
        Some(hint) if hint.order.len() == points.len() => {
            // A point strictly inside the triangle of the old hull's fan that held it, taken at
            // the new positions, is strictly inside the new hull: the triangle's corners are
            // points of the cloud.
            fan.clear();
            fan.extend(hint.ring.iter().map(|&i| at(i)));
            for &(i, t) in &hint.order {
                let p = at(i);
                let t = t as usize;
                let inside = t > 0 && strictly_in_triangle(fan[0], fan[t], fan[t + 1], p);
                if p.is_finite() && !inside {
                    sorted.push(p);
                }
            }
            insertion_sort(sorted);
        }
        _ => {
            let octagon = Octagon::of(points);
            sorted.extend(points.iter().copied().filter(|p| {
                p.is_finite() && !octagon.as_ref().is_some_and(|o| o.strictly_inside(p))
            }));
            sorted.sort_unstable_by(by_x_then_y);
        }
    }
    monotone_chain(sorted, |p| p, hull);
    hull
}

/// Andrew's monotone chain over items sorted by their points' (x, y) (`at` gives an item's
/// point), into `hull` (cleared first); items with equal points are dropped from `sorted`.
fn monotone_chain<T: Copy>(sorted: &mut Vec<T>, at: impl Fn(T) -> DVec2, hull: &mut Vec<T>) {
    hull.clear();
    sorted.dedup_by(|a, b| at(*a) == at(*b));
    if sorted.len() < 3 {
        hull.extend_from_slice(sorted);
        return;
    }
    let turns_left = |o: T, a: T, b: T| {
        let (o, a, b) = (at(o), at(a), at(b));
        (a - o).perp_dot(b - o) > 0.0
    };
    for &p in sorted.iter() {
        while hull.len() >= 2 && !turns_left(hull[hull.len() - 2], hull[hull.len() - 1], p) {
            hull.pop();
        }
        hull.push(p);
    }
    let lower = hull.len() + 1;
    for &p in sorted.iter().rev().skip(1) {
        while hull.len() >= lower && !turns_left(hull[hull.len() - 2], hull[hull.len() - 1], p) {
            hull.pop();
        }
        hull.push(p);
    }
    hull.pop();
}

/// For `p` strictly inside the convex polygon `h` (counter-clockwise as [`convex_hull`] returns
/// it), the `i` of the fan triangle (h[0], h[i], h[i + 1]) holding it, found by bisection;
/// `None` when `p` is not strictly inside (fewer than three vertices contain nothing).
fn fan_triangle(h: &[DVec2], p: DVec2) -> Option<usize> {
    let n = h.len();
    if n < 3 {
        return None;
    }
    let o = h[0];
    let d = p - o;
    if (h[1] - o).perp_dot(d) <= 0.0 || (h[n - 1] - o).perp_dot(d) >= 0.0 {
        return None;
    }
    // Invariant: p is strictly left of the ray o → h[lo] and not left of o → h[hi].
    let (mut lo, mut hi) = (1, n - 1);
    while hi - lo > 1 {
        let mid = (lo + hi) / 2;
        if (h[mid] - o).perp_dot(d) > 0.0 {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    ((h[hi] - h[lo]).perp_dot(p - h[lo]) > 0.0).then_some(lo)
}

/// Whether `p` lies strictly inside the counter-clockwise triangle (o, a, b); never for a
/// clockwise or degenerate one.
fn strictly_in_triangle(o: DVec2, a: DVec2, b: DVec2, p: DVec2) -> bool {
    (a - o).perp_dot(p - o) > 0.0 && (b - a).perp_dot(p - a) > 0.0 && (o - b).perp_dot(p - b) > 0.0
}

fn by_x_then_y(a: &DVec2, b: &DVec2) -> std::cmp::Ordering {
    a.x.total_cmp(&b.x).then(a.y.total_cmp(&b.y))
}

/// Sorts nearly sorted points by (x, y): insertion sort while the shifts stay within a few per
/// point, the general sort past that.
fn insertion_sort(v: &mut [DVec2]) {
    let mut budget = 8 * v.len();
    for i in 1..v.len() {
        let x = v[i];
        let mut j = i;
        while j > 0 && by_x_then_y(&v[j - 1], &x).is_gt() {
            v[j] = v[j - 1];
            j -= 1;
        }
        v[j] = x;
        budget = budget.saturating_sub(i - j);
        if budget == 0 {
            v.sort_unstable_by(by_x_then_y);
            return;
        }
    }
}

/// Akl–Toussaint: the polygon of the extreme points in the eight directions at multiples of
/// 45° (convex, inside the hull, listed in order of direction angle, so its interior is on the
/// left of each edge), as edge normals and offsets.
struct Octagon {
    edges: [(DVec2, f64); 8],
    len: usize,
}

impl Octagon {
    /// The octagon of the finite points, or `None` when there are too few points for the
    /// filter to pay or the extremes do not span a polygon.
    fn of(points: &[DVec2]) -> Option<Self> {
        const DIRS: [(f64, f64); 8] = [
            (1.0, 0.0),
            (1.0, 1.0),
            (0.0, 1.0),
            (-1.0, 1.0),
            (-1.0, 0.0),
            (-1.0, -1.0),
            (0.0, -1.0),
            (1.0, -1.0),
        ];
        if points.len() < 16 {
            return None;
        }
        let mut best = [DVec2::ZERO; 8];
        let mut score = [f64::NEG_INFINITY; 8];
        for p in points.iter().filter(|p| p.is_finite()) {
            for (k, &(dx, dy)) in DIRS.iter().enumerate() {
                let v = dx * p.x + dy * p.y;
                if v > score[k] {
                    score[k] = v;
                    best[k] = *p;
                }
            }
        }
        let mut corners = [DVec2::ZERO; 8];
        let mut n = 0;
        for &p in &best {
            if n == 0 || (corners[n - 1] != p && corners[0] != p) {
                corners[n] = p;
                n += 1;
            }
        }
        if n < 3 {
            return None;
        }
        // Edge i from a to b: p is strictly on its left when perp(b − a)·p > perp(b − a)·a.
        let mut edges = [(DVec2::ZERO, 0.0); 8];
        for i in 0..n {
            let (a, b) = (corners[i], corners[(i + 1) % n]);
            let normal = DVec2::new(a.y - b.y, b.x - a.x);
            edges[i] = (normal, normal.dot(a));
        }
        Some(Self { edges, len: n })
    }

    fn strictly_inside(&self, p: &DVec2) -> bool {
        self.edges[..self.len]
            .iter()
            .all(|&(normal, c)| normal.dot(*p) > c)
    }
}

/// Signed area (shoelace); positive for the order [`convex_hull`] returns.
pub fn polygon_area(poly: &[DVec2]) -> f64 {
    let n = poly.len();
    (0..n)
        .map(|i| poly[i].perp_dot(poly[(i + 1) % n]))
        .sum::<f64>()
        * 0.5
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn square_with_interior_and_collinear_points() {
        let pts: Vec<DVec2> = [
            (0., 0.),
            (2., 0.),
            (1., 0.),
            (2., 2.),
            (0., 2.),
            (1., 1.),
            (0., 1.),
            (2., 2.),
        ]
        .iter()
        .map(|&(x, y)| DVec2::new(x, y))
        .collect();
        let h = convex_hull(&pts);
        assert_eq!(h.len(), 4, "{h:?}");
        assert!((polygon_area(&h) - 4.0).abs() < 1e-12);
    }

    /// The octagon filter never changes the hull: against the plain monotone chain on random
    /// clouds (ellipse rings like projected instrument rings, and uniform squares).
    #[test]
    fn interior_filter_keeps_the_hull() {
        use rand::{Rng, SeedableRng};
        let plain = |pts: &[DVec2]| {
            let mut p = pts.to_vec();
            p.sort_by(|a, b| a.x.total_cmp(&b.x).then(a.y.total_cmp(&b.y)));
            p.dedup();
            let cross = |o: DVec2, a: DVec2, b: DVec2| (a - o).perp_dot(b - o);
            let mut h: Vec<DVec2> = Vec::new();
            for &q in &p {
                while h.len() >= 2 && cross(h[h.len() - 2], h[h.len() - 1], q) <= 0.0 {
                    h.pop();
                }
                h.push(q);
            }
            let lower = h.len() + 1;
            for &q in p.iter().rev().skip(1) {
                while h.len() >= lower && cross(h[h.len() - 2], h[h.len() - 1], q) <= 0.0 {
                    h.pop();
                }
                h.push(q);
            }
            h.pop();
            h
        };
        let mut rng = rand::rngs::StdRng::seed_from_u64(7);
        for case in 0..200 {
            let n = rng.random_range(3..300);
            let pts: Vec<DVec2> = if case % 2 == 0 {
                (0..n)
                    .map(|_| DVec2::new(rng.random_range(-50.0..50.0), rng.random_range(0.0..9.0)))
                    .collect()
            } else {
                let (cx, cy) = (rng.random_range(-9.0..9.0), rng.random_range(-9.0..9.0));
                (0..n)
                    .map(|j| {
                        let a = std::f64::consts::TAU * j as f64 / 32.0;
                        let r = 1.0 + (j / 32) as f64;
                        DVec2::new(cx + r * 3.0 * a.cos(), cy + r * a.sin() + j as f64 * 0.1)
                    })
                    .collect()
            };
            // Exactly collinear triples (built into the ring clouds) may keep or drop their
            // middle point by rounding in either chain: compare the true corners.
            let corners = |h: Vec<DVec2>| -> Vec<DVec2> {
                let n = h.len();
                (0..n)
                    .filter(|&i| {
                        let (a, v, b) = (h[(i + n - 1) % n], h[i], h[(i + 1) % n]);
                        (v - a).perp_dot(b - v).abs() > 1e-9 * (v - a).length() * (b - v).length()
                    })
                    .map(|i| h[i])
                    .collect()
            };
            assert_eq!(
                corners(convex_hull(&pts)),
                corners(plain(&pts)),
                "case {case}"
            );
        }
    }

    /// A hint from one cloud never changes the hull of the same points moved: against the
    /// unhinted path on ring clouds moved a little and a lot (points from inside moving out,
    /// anchors moving in), with a non-finite point now and then; a hint of another length is
    /// ignored.
    #[test]
    fn hint_never_changes_the_hull() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand::rngs::StdRng::seed_from_u64(11);
        let mut scratch = HullScratch::default();
        for case in 0..600 {
            let (cx, cy) = (rng.random_range(-9.0..9.0), rng.random_range(-9.0..9.0));
            let n = rng.random_range(3..200);
            let base: Vec<DVec2> = (0..n)
                .map(|j| {
                    let a = std::f64::consts::TAU * j as f64 / 16.0;
                    let r = 1.0 + (j / 16) as f64 * 0.3;
                    DVec2::new(cx + r * 4.0 * a.cos() + j as f64 * 0.2, cy + r * a.sin())
                })
                .collect();
            let hint = HullHint::new(&base);
            let scale = [0.01, 0.3, 3.0][case % 3];
            let mut moved: Vec<DVec2> = base
                .iter()
                .map(|&p| {
                    let d = DVec2::new(rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0));
                    p + d * scale
                })
                .collect();
            if case % 7 == 0 {
                moved[rng.random_range(0..n)] = DVec2::new(f64::NAN, 1.0);
            }
            let want = convex_hull(&moved);
            assert_eq!(
                convex_hull_into(&moved, Some(&hint), &mut scratch),
                want.as_slice(),
                "case {case}"
            );
            moved.push(DVec2::new(cx, cy + 50.0));
            let want = convex_hull(&moved);
            assert_eq!(
                convex_hull_into(&moved, Some(&hint), &mut scratch),
                want.as_slice(),
                "case {case}, hint of another length"
            );
        }
        // Hints from clouds with no hull (no finite point, two points) are harmless.
        let cloud: Vec<DVec2> = (0..20)
            .map(|j| DVec2::new(j as f64, (j * j % 7) as f64))
            .collect();
        for base in [vec![DVec2::NAN; 20], {
            let mut b = vec![DVec2::ONE; 20];
            b[3] = DVec2::ZERO;
            b
        }] {
            let hint = HullHint::new(&base);
            assert_eq!(
                convex_hull_into(&cloud, Some(&hint), &mut scratch),
                convex_hull(&cloud).as_slice()
            );
        }
    }

    #[test]
    fn degenerate_inputs() {
        assert!(convex_hull(&[]).is_empty());
        assert_eq!(convex_hull(&[DVec2::ONE, DVec2::ONE]).len(), 1);
        let line = [DVec2::ZERO, DVec2::ONE, DVec2::splat(2.0)];
        assert!(polygon_area(&convex_hull(&line)).abs() < 1e-12);
    }
}
