//! Convex hull (outer envelope) of projected points: Andrew's monotone chain (seed 000 §IV).

use glam::DVec2;

/// Returns the convex hull of `points` in counter-clockwise order (image axes: x right, y down,
/// so the order appears clockwise on screen), without collinear or duplicate vertices.
/// Non-finite points are ignored. Fewer than three distinct points give those points back.
pub fn convex_hull(points: &[DVec2]) -> Vec<DVec2> {
    let mut pts: Vec<DVec2> = points.iter().copied().filter(|p| p.is_finite()).collect();
    pts.sort_by(|a, b| a.x.total_cmp(&b.x).then(a.y.total_cmp(&b.y)));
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

    #[test]
    fn degenerate_inputs() {
        assert!(convex_hull(&[]).is_empty());
        assert_eq!(convex_hull(&[DVec2::ONE, DVec2::ONE]).len(), 1);
        let line = [DVec2::ZERO, DVec2::ONE, DVec2::splat(2.0)];
        assert!(polygon_area(&convex_hull(&line)).abs() < 1e-12);
    }
}
