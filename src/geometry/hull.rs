//! Convex hull (outer envelope) of projected points: Andrew's monotone chain (seed 000 §IV),
//! after the Akl–Toussaint heuristic drops the points strictly inside the octagon of extreme
//! points (none of them can be a hull vertex), so only a fraction of the points is sorted.

use glam::DVec2;

/// Returns the convex hull of `points` in counter-clockwise order (image axes: x right, y down,
/// so the order appears clockwise on screen), without collinear or duplicate vertices.
/// Non-finite points are ignored. Fewer than three distinct points give those points back.
pub fn convex_hull(points: &[DVec2]) -> Vec<DVec2> {
    let mut pts: Vec<DVec2> = points.iter().copied().filter(|p| p.is_finite()).collect();
    drop_interior(&mut pts);
    pts.sort_unstable_by(|a, b| a.x.total_cmp(&b.x).then(a.y.total_cmp(&b.y)));
    pts.dedup();
    if pts.len() < 3 {
        return pts;
    }
    let cross = |o: DVec2, a: DVec2, b: DVec2| (a - o).perp_dot(b - o);
    let mut hull: Vec<DVec2> = Vec::with_capacity(2 * pts.len());
    for &p in &pts {
        while hull.len() >= 2 && cross(hull[hull.len() - 2], hull[hull.len() - 1], p) <= 0.0 {
            hull.pop();
        }
        hull.push(p);
    }
    let lower = hull.len() + 1;
    for &p in pts.iter().rev().skip(1) {
        while hull.len() >= lower && cross(hull[hull.len() - 2], hull[hull.len() - 1], p) <= 0.0 {
            hull.pop();
        }
        hull.push(p);
    }
    hull.pop();
    hull
}

/// Akl–Toussaint: removes the points strictly inside the polygon of the extreme points in the
/// eight directions at multiples of 45° (a convex polygon inside the hull, listed in order of
/// direction angle, so its interior is on the left of each edge).
fn drop_interior(pts: &mut Vec<DVec2>) {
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
    if pts.len() < 16 {
        return;
    }
    let mut best = [pts[0]; 8];
    let mut score = [f64::NEG_INFINITY; 8];
    for &p in pts.iter() {
        for (k, &(dx, dy)) in DIRS.iter().enumerate() {
            let v = dx * p.x + dy * p.y;
            if v > score[k] {
                score[k] = v;
                best[k] = p;
            }
        }
    }
    let mut octagon: Vec<DVec2> = Vec::with_capacity(8);
    for &p in &best {
        if octagon.last() != Some(&p) && octagon.first() != Some(&p) {
            octagon.push(p);
        }
    }
    if octagon.len() < 3 {
        return;
    }
    // Edge i from a to b: p is strictly on its left when perp(b − a)·p > perp(b − a)·a.
    let n = octagon.len();
    let edges: Vec<(DVec2, f64)> = (0..n)
        .map(|i| {
            let (a, b) = (octagon[i], octagon[(i + 1) % n]);
            let normal = DVec2::new(a.y - b.y, b.x - a.x);
            (normal, normal.dot(a))
        })
        .collect();
    pts.retain(|&p| edges.iter().any(|&(normal, c)| normal.dot(p) <= c));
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

    #[test]
    fn degenerate_inputs() {
        assert!(convex_hull(&[]).is_empty());
        assert_eq!(convex_hull(&[DVec2::ONE, DVec2::ONE]).len(), 1);
        let line = [DVec2::ZERO, DVec2::ONE, DVec2::splat(2.0)];
        assert!(polygon_area(&convex_hull(&line)).abs() < 1e-12);
    }
}
