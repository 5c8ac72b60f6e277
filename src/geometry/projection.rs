//! Silhouette projection (seed 000 §IV): surface points → camera frame → image → outer envelope
//! (convex hull) → mask clipped by the field of view M_c.
//!
//! The instrument is a convex solid (cylinder + convex cap), so its silhouette is the convex hull
//! of the projected vertices of the solid clipped at the camera's near plane: every profile-ring
//! point in front of the plane, plus the points where generator segments and ring edges cross it.
//! With lens distortion the hull of the distorted vertices is used (generators bend slightly
//! under distortion; the error is far below a pixel at the seed's image sizes).

use super::camera::Camera;
use super::hull::{convex_hull_into, HullHint, HullScratch};
use super::instrument::SurfaceGrid;
use super::pose::RigidTransform;
use super::raster::RowSpans;
use glam::{DVec2, DVec3};

/// A projected instrument outline.
#[derive(Clone, Debug, PartialEq)]
pub struct Silhouette {
    /// Convex outline in pixel coordinates (may extend beyond the image).
    pub polygon: Vec<DVec2>,
    /// True when some of the solid lies in front of the near plane.
    pub in_front: bool,
    /// True when the near plane cut the solid.
    pub clipped: bool,
}

impl Silhouette {
    /// Rasterises the outline at the camera's resolution and clips it by M_c.
    pub fn mask_spans(&self, camera: &Camera, fov_spans: &[(i32, i32)]) -> RowSpans {
        RowSpans::from_convex_polygon(&self.polygon, camera.width, camera.height)
            .intersect(fov_spans)
    }
}

/// The instrument's profile rings in the camera frame for one kinematic pose; particles then
/// shift it by their position error.
#[derive(Clone, Debug)]
pub struct PosedInstrument {
    rings: Vec<Vec<DVec3>>,
    /// Every distinct ring point, ring after ring (the order of [`PosedInstrument::hull_hint`]);
    /// exact duplicates, such as the points of a pointed apex's ring, once: they cannot change
    /// a hull.
    points: Vec<DVec3>,
    /// Smallest depth of any ring point: offsets with `min_z + offset.z ≥ near` cut nothing.
    min_z: f64,
}

impl PosedInstrument {
    /// Transforms the grid's profile rings by ᶜT_I.
    pub fn new(grid: &SurfaceGrid, camera_from_instrument: &RigidTransform) -> Self {
        let rings = grid
            .profile
            .iter()
            .map(|&k| {
                grid.rings[k]
                    .iter()
                    .map(|&p| camera_from_instrument.apply(p))
                    .collect()
            })
            .collect::<Vec<Vec<DVec3>>>();
        let min_z = rings
            .iter()
            .flatten()
            .map(|p| p.z)
            .fold(f64::INFINITY, f64::min);
        let mut seen = std::collections::HashSet::new();
        let points = rings
            .iter()
            .flatten()
            .copied()
            .filter(|p| seen.insert(p.to_array().map(f64::to_bits)))
            .collect();
        Self {
            rings,
            points,
            min_z,
        }
    }

    /// Whether any part of the solid lies at or beyond the near plane after shifting by `offset`.
    pub fn any_in_front(&self, camera: &Camera, offset: DVec3) -> bool {
        self.rings
            .iter()
            .flatten()
            .any(|p| p.z + offset.z >= camera.near_mm)
    }

    /// The silhouette of the instrument translated by `offset` (camera frame, mm).
    pub fn silhouette(&self, camera: &Camera, offset: DVec3) -> Silhouette {
        let mut scratch = SilhouetteScratch::default();
        let outline = self.outline_into(camera, offset, None, &mut scratch);
        Silhouette {
            polygon: outline.polygon.to_vec(),
            in_front: outline.in_front,
            clipped: outline.clipped,
        }
    }

    /// The hull hint of the ring points projected at `offset`, for
    /// [`PosedInstrument::outline_into`] at nearby offsets.
    pub fn hull_hint(&self, camera: &Camera, offset: DVec3) -> HullHint {
        let mut pts = Vec::new();
        self.project_all(camera, offset, &mut pts);
        HullHint::new(&pts)
    }

    /// [`PosedInstrument::silhouette`] into reused buffers. `hint` is an optional
    /// [`PosedInstrument::hull_hint`] at a nearby offset; it speeds up the hull of an unclipped
    /// solid and never changes it.
    pub fn outline_into<'s>(
        &self,
        camera: &Camera,
        offset: DVec3,
        hint: Option<&HullHint>,
        scratch: &'s mut SilhouetteScratch,
    ) -> Outline<'s> {
        let near = camera.near_mm;
        let SilhouetteScratch { points: pts, hull } = scratch;
        pts.clear();
        if self.min_z + offset.z >= near {
            // Wholly in front of the near plane: no segment crosses it, every point projects.
            self.project_all(camera, offset, pts);
            return Outline {
                polygon: convex_hull_into(pts, hint, hull),
                in_front: true,
                clipped: false,
            };
        }
        let mut clipped = false;
        let mut in_front = false;
        let cut = |a: DVec3, b: DVec3, pts: &mut Vec<DVec2>, clipped: &mut bool| {
            if (a.z < near) != (b.z < near) {
                let t = (near - a.z) / (b.z - a.z);
                let p = a + (b - a) * t;
                pts.push(camera.normalised_to_pixel(DVec2::new(p.x / near, p.y / near)));
                *clipped = true;
            }
        };
        for (k, ring) in self.rings.iter().enumerate() {
            let n = ring.len();
            let next = self.rings.get(k + 1);
            // Generators join point j of this ring to point j of the next (a one-point apex
            // ring joins every point of the next ring).
            let m = next.map_or(n, |r| r.len().max(n));
            for j in 0..m {
                let a = ring[j.min(n - 1)] + offset;
                if j < n {
                    if a.z >= near {
                        in_front = true;
                        pts.push(camera.normalised_to_pixel(DVec2::new(a.x / a.z, a.y / a.z)));
                    }
                    if n > 1 {
                        cut(a, ring[(j + 1) % n] + offset, pts, &mut clipped);
                    }
                }
                if let Some(r) = next {
                    cut(a, r[j.min(r.len() - 1)] + offset, pts, &mut clipped);
                }
            }
        }
        let polygon = if in_front {
            convex_hull_into(pts, None, hull)
        } else {
            &[]
        };
        Outline {
            polygon,
            in_front,
            clipped,
        }
    }

    /// Every distinct ring point shifted by `offset`, projected (in ring order), into `out`.
    fn project_all(&self, camera: &Camera, offset: DVec3, out: &mut Vec<DVec2>) {
        out.clear();
        let shifted = |p: &DVec3| {
            let a = *p + offset;
            DVec2::new(a.x / a.z, a.y / a.z)
        };
        if camera.distortion.is_none() {
            // `normalised_to_pixel` without distortion, in a loop the compiler vectorises.
            let (f, c) = (
                DVec2::new(camera.fx, camera.fy),
                DVec2::new(camera.cx, camera.cy),
            );
            out.extend(self.points.iter().map(|p| f * shifted(p) + c));
        } else {
            out.extend(
                self.points
                    .iter()
                    .map(|p| camera.normalised_to_pixel(shifted(p))),
            );
        }
    }
}

/// Reusable buffers of [`PosedInstrument::outline_into`].
#[derive(Clone, Debug, Default)]
pub struct SilhouetteScratch {
    points: Vec<DVec2>,
    hull: HullScratch,
}

/// A silhouette borrowed from a [`SilhouetteScratch`].
#[derive(Clone, Copy, Debug)]
pub struct Outline<'s> {
    /// Convex outline in pixel coordinates (may extend beyond the image).
    pub polygon: &'s [DVec2],
    /// True when some of the solid lies in front of the near plane.
    pub in_front: bool,
    /// True when the near plane cut the solid.
    pub clipped: bool,
}

/// Convenience: the silhouette of `grid` at pose ᶜT_I shifted by `offset`.
pub fn project_silhouette(
    camera: &Camera,
    grid: &SurfaceGrid,
    camera_from_instrument: &RigidTransform,
    offset: DVec3,
) -> Silhouette {
    PosedInstrument::new(grid, camera_from_instrument).silhouette(camera, offset)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::{Instrument, Mask};
    use glam::{DMat3, DQuat};

    fn setup() -> (Camera, SurfaceGrid) {
        let mut c = Camera::pinhole(320, 240, 300.0, 300.0, 160.0, 120.0);
        c.fov = Some(crate::geometry::FieldOfView {
            cx: 160.0,
            cy: 120.0,
            radius: 115.0,
        });
        (c, Instrument::debrider().surface_grid())
    }

    /// Instrument lying across the view, axis along +x, 50 mm away: the hull must contain the
    /// dense grid's projection and its height must match 2·r·f/Z.
    #[test]
    fn known_pose_silhouette() {
        let (c, g) = setup();
        let rot = DMat3::from_quat(DQuat::from_rotation_y(std::f64::consts::FRAC_PI_2));
        let pose = RigidTransform::new(rot, DVec3::new(-10.0, 0.0, 50.0), "pose").unwrap();
        let s = project_silhouette(&c, &g, &pose, DVec3::ZERO);
        assert!(s.in_front && !s.clipped);
        let ys = s.polygon.iter().map(|p| p.y);
        let (lo, hi) = ys.fold((f64::MAX, f64::MIN), |(a, b), y| (a.min(y), b.max(y)));
        // Radius 2 mm at depth ≈ 50 mm (the tip at x = −10 mm sits at Z = 50): ±12 px around cy.
        assert!(
            (lo - (120.0 - 12.0)).abs() < 0.6 && (hi - (120.0 + 12.0)).abs() < 0.6,
            "{lo} {hi}"
        );
        // Tip at x = −10 − 2 (hemisphere) → u = 160 + 300·(−12/50) = 88.
        let umin = s.polygon.iter().map(|p| p.x).fold(f64::MAX, f64::min);
        assert!((umin - 88.0).abs() < 0.5, "{umin}");
        let hull_mask = Mask::from_polygon_literal(&s.polygon, 320, 240);
        for p in g.points() {
            let q = c.project(pose.apply(p)).unwrap();
            let (x, y) = (q.x.round() as i64, q.y.round() as i64);
            if (x - q.x as i64).abs() <= 1 && x > 0 && y > 0 && x < 319 && y < 239 {
                let near =
                    (-1..=1).any(|d| hull_mask.get(x + d, y) == 1 || hull_mask.get(x, y + d) == 1);
                assert!(near, "grid point {q:?} outside the hull");
            }
        }
    }

    #[test]
    fn near_plane_clipping_and_behind_camera() {
        let (c, g) = setup();
        // Shaft pointing straight at the camera: tip at Z = 30, handle end at Z = −30 (behind).
        let rot = DMat3::from_quat(DQuat::from_rotation_x(std::f64::consts::PI));
        let pose = RigidTransform::new(rot, DVec3::new(3.0, 0.0, 30.0), "pose").unwrap();
        let s = project_silhouette(&c, &g, &pose, DVec3::ZERO);
        assert!(s.in_front && s.clipped);
        assert!(s.polygon.iter().all(|p| p.is_finite()));
        let spans = s.mask_spans(&c, &c.fov_spans());
        assert!(spans.area() > 0);
        // Whole instrument behind the camera.
        let behind =
            RigidTransform::new(DMat3::IDENTITY, DVec3::new(0.0, 0.0, -100.0), "pose").unwrap();
        let s = project_silhouette(&c, &g, &behind, DVec3::ZERO);
        assert!(!s.in_front && s.polygon.is_empty());
        // Wholly out of view (far to the side): in front, but no pixels.
        let side =
            RigidTransform::new(DMat3::IDENTITY, DVec3::new(500.0, 0.0, 40.0), "pose").unwrap();
        let s = project_silhouette(&c, &g, &side, DVec3::ZERO);
        assert!(s.in_front && s.mask_spans(&c, &c.fov_spans()).area() == 0);
    }

    #[test]
    fn fov_clipping_removes_border_pixels() {
        let (c, g) = setup();
        let rot = DMat3::from_quat(DQuat::from_rotation_y(std::f64::consts::FRAC_PI_2));
        let pose = RigidTransform::new(rot, DVec3::new(0.0, 0.0, 40.0), "pose").unwrap();
        let s = project_silhouette(&c, &g, &pose, DVec3::ZERO);
        let spans = s.mask_spans(&c, &c.fov_spans());
        let m = spans.to_mask();
        for y in 0..240 {
            for x in 0..320 {
                if m.get(x, y) == 1 {
                    assert!(c.in_fov(x as i32, y as i32));
                }
            }
        }
        // The shaft runs to the right edge, beyond the 115 px circle: clipping removed pixels.
        let raw = RowSpans::from_convex_polygon(&s.polygon, 320, 240);
        assert!(raw.area() > spans.area());
    }
}
