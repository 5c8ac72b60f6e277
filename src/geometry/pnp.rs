//! PnP calibration of ᶜT_E (seed 000 §IV): from n ≥ 4 correspondences between 3-D points in the
//! object frame (the sphere-marker centres in the endoscope tracker frame {E}, as the localizer
//! reports them) and their 2-D image positions, find the pose of the object in the camera frame.
//!
//! Linear stage (on undistorted normalised coordinates): coplanar points → plane homography;
//! n ≥ 6 non-coplanar → 12-parameter DLT; 4–5 non-coplanar → POSIT (scaled orthographic
//! iterations). Then Levenberg–Marquardt on the pixel reprojection error (6 parameters: a
//! left-multiplied rotation vector and the translation), distortion included.

use super::camera::Camera;
use super::pose::RigidTransform;
use crate::error::{Error, Result};
use crate::linalg::{nearest_rotation, null_vector, solve, sym_eigen};
use glam::{DMat3, DQuat, DVec2, DVec3};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// One 3-D/2-D correspondence.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Correspondence {
    /// Point in the object frame (mm).
    pub object: [f64; 3],
    /// Its image position (pixels).
    pub pixel: [f64; 2],
}

/// A PnP solution.
#[derive(Clone, Debug, Serialize)]
pub struct PnpResult {
    /// Object frame → camera frame (ᶜT_E when the object is the endoscope tracker).
    pub camera_from_object: RigidTransform,
    /// Linear method that initialised the refinement (`homography`, `dlt`, `posit`).
    pub method: &'static str,
    /// Root-mean-square reprojection error (pixels).
    pub rms_px: f64,
    /// Largest reprojection error (pixels).
    pub max_px: f64,
    /// Per-point reprojection errors (pixels).
    pub errors_px: Vec<f64>,
    /// Levenberg–Marquardt iterations run.
    pub iterations: usize,
}

impl Serialize for RigidTransform {
    fn serialize<S: serde::Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
        self.to_rows().serialize(s)
    }
}

/// The correspondence file: `{"camera": {...} | "camera_file": "path", "points": [...]}` — see
/// `docs/tracking.md`.
#[derive(Clone, Debug, Deserialize)]
pub struct PnpFile {
    /// Inline camera.
    #[serde(default)]
    pub camera: Option<Camera>,
    /// Or a camera JSON path relative to the points file.
    #[serde(default)]
    pub camera_file: Option<String>,
    /// The correspondences.
    pub points: Vec<Correspondence>,
}

impl PnpFile {
    /// Loads the file and resolves its camera.
    pub fn load(path: &Path) -> Result<(Camera, Vec<Correspondence>)> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        let f: PnpFile =
            serde_json::from_str(&text).map_err(|e| Error::format(path, e.to_string()))?;
        let cam = match (f.camera, f.camera_file) {
            (Some(c), None) => {
                c.validate(&format!("{}: `camera`", path.display()))?;
                c
            }
            (None, Some(p)) => Camera::load(&path.parent().unwrap_or(Path::new(".")).join(p))?,
            _ => {
                return Err(Error::format(
                    path,
                    "give exactly one of `camera` or `camera_file`",
                ))
            }
        };
        Ok((cam, f.points))
    }
}

fn reprojection_errors(cam: &Camera, pose: &RigidTransform, pts: &[(DVec3, DVec2)]) -> Vec<f64> {
    pts.iter()
        .map(|(x, u)| {
            let p = pose.apply(*x);
            if p.z <= 1e-9 {
                1e6
            } else {
                (cam.normalised_to_pixel(DVec2::new(p.x / p.z, p.y / p.z)) - *u).length()
            }
        })
        .collect()
}

fn covariance(pts: &[DVec3]) -> (DVec3, Vec<f64>, Vec<Vec<f64>>) {
    let c = pts.iter().copied().sum::<DVec3>() / pts.len() as f64;
    let mut a = [0.0; 9];
    for p in pts {
        let d = *p - c;
        let v = [d.x, d.y, d.z];
        for i in 0..3 {
            for j in 0..3 {
                a[i * 3 + j] += v[i] * v[j];
            }
        }
    }
    let (vals, vecs) = sym_eigen(3, &a);
    (c, vals, vecs)
}

fn homography_init(obj: &[DVec3], nrm: &[DVec2]) -> Option<(DMat3, DVec3)> {
    let (c, _, vecs) = covariance(obj);
    let e1 = DVec3::from_slice(&vecs[2]);
    let e2 = DVec3::from_slice(&vecs[1]);
    let e3 = e1.cross(e2);
    let b = DMat3::from_cols(e1, e2, e3);
    let d = obj.iter().map(|p| (*p - c).length()).sum::<f64>() / obj.len() as f64;
    let mut a = Vec::with_capacity(obj.len() * 18);
    for (p, n) in obj.iter().zip(nrm) {
        let q = b.transpose() * (*p - c) / d;
        a.extend_from_slice(&[q.x, q.y, 1.0, 0.0, 0.0, 0.0, -n.x * q.x, -n.x * q.y, -n.x]);
        a.extend_from_slice(&[0.0, 0.0, 0.0, q.x, q.y, 1.0, -n.y * q.x, -n.y * q.y, -n.y]);
    }
    let h = null_vector(&a, 2 * obj.len(), 9);
    let mut h1 = DVec3::new(h[0], h[3], h[6]);
    let mut h2 = DVec3::new(h[1], h[4], h[7]);
    let mut h3 = DVec3::new(h[2], h[5], h[8]);
    if h3.z < 0.0 {
        h1 = -h1;
        h2 = -h2;
        h3 = -h3;
    }
    let scale = 0.5 * (h1.length() + h2.length());
    if scale.is_nan() || scale <= 0.0 {
        return None;
    }
    let r1 = h1 / scale;
    let r2 = h2 / scale;
    let rp = nearest_rotation(DMat3::from_cols(r1, r2, r1.cross(r2)));
    let tp = h3 * d / scale;
    let r = rp * b.transpose();
    Some((r, tp - r * c))
}

fn dlt_init(obj: &[DVec3], nrm: &[DVec2]) -> Option<(DMat3, DVec3)> {
    let c = obj.iter().copied().sum::<DVec3>() / obj.len() as f64;
    let d = obj.iter().map(|p| (*p - c).length()).sum::<f64>() / obj.len() as f64;
    let mut a = Vec::with_capacity(obj.len() * 24);
    for (p, n) in obj.iter().zip(nrm) {
        let q = (*p - c) / d;
        a.extend_from_slice(&[
            q.x,
            q.y,
            q.z,
            1.0,
            0.0,
            0.0,
            0.0,
            0.0,
            -n.x * q.x,
            -n.x * q.y,
            -n.x * q.z,
            -n.x,
        ]);
        a.extend_from_slice(&[
            0.0,
            0.0,
            0.0,
            0.0,
            q.x,
            q.y,
            q.z,
            1.0,
            -n.y * q.x,
            -n.y * q.y,
            -n.y * q.z,
            -n.y,
        ]);
    }
    let v = null_vector(&a, 2 * obj.len(), 12);
    let mut m = DMat3::from_cols(
        DVec3::new(v[0], v[4], v[8]),
        DVec3::new(v[1], v[5], v[9]),
        DVec3::new(v[2], v[6], v[10]),
    );
    let mut bvec = DVec3::new(v[3], v[7], v[11]);
    // Positive depth of the centroid (bvec.z = k·(Rc + t).z) and a proper rotation.
    if bvec.z < 0.0 {
        m = -m;
        bvec = -bvec;
    }
    let kd = m.determinant().abs().cbrt();
    if kd.is_nan() || kd <= 0.0 {
        return None;
    }
    let r = nearest_rotation(m / kd);
    let rc_t = bvec * d / kd;
    Some((r, rc_t - r * c))
}

fn posit_init(obj: &[DVec3], nrm: &[DVec2]) -> Option<(DMat3, DVec3)> {
    let n = obj.len();
    let a: Vec<DVec3> = obj[1..].iter().map(|p| *p - obj[0]).collect();
    // B = (AᵀA)⁻¹ Aᵀ.
    let mut ata = DMat3::ZERO;
    for v in &a {
        ata += DMat3::from_cols(*v * v.x, *v * v.y, *v * v.z);
    }
    if ata.determinant().abs() < 1e-12 {
        return None;
    }
    let inv = ata.inverse();
    let mut eps = vec![0.0; n];
    let mut r = DMat3::IDENTITY;
    let mut t = DVec3::new(0.0, 0.0, 1.0);
    for _ in 0..100 {
        let mut bi = DVec3::ZERO;
        let mut bj = DVec3::ZERO;
        for k in 1..n {
            let xp = nrm[k].x * (1.0 + eps[k]) - nrm[0].x;
            let yp = nrm[k].y * (1.0 + eps[k]) - nrm[0].y;
            bi += a[k - 1] * xp;
            bj += a[k - 1] * yp;
        }
        let ii = inv * bi;
        let jj = inv * bj;
        let s = (ii.length() * jj.length()).sqrt();
        if s.is_nan() || s <= 0.0 {
            return None;
        }
        let i = ii.normalize();
        let j = jj.normalize();
        let k = i.cross(j).normalize();
        let z0 = 1.0 / s;
        r = DMat3::from_cols(i, j, k).transpose();
        t = DVec3::new(nrm[0].x * z0, nrm[0].y * z0, z0);
        let new_eps: Vec<f64> = (0..n)
            .map(|m| if m == 0 { 0.0 } else { a[m - 1].dot(k) / z0 })
            .collect();
        let change: f64 = new_eps
            .iter()
            .zip(&eps)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0, f64::max);
        eps = new_eps;
        if change < 1e-12 {
            break;
        }
    }
    let r = nearest_rotation(r);
    Some((r, t - r * obj[0]))
}

fn refine(
    cam: &Camera,
    mut pose: RigidTransform,
    pts: &[(DVec3, DVec2)],
) -> (RigidTransform, usize) {
    let residuals = |p: &RigidTransform| -> Vec<f64> {
        pts.iter()
            .flat_map(|(x, u)| {
                let q = p.apply(*x);
                let z = q.z.max(1e-6);
                let px = cam.normalised_to_pixel(DVec2::new(q.x / z, q.y / z));
                [px.x - u.x, px.y - u.y]
            })
            .collect()
    };
    let perturb = |p: &RigidTransform, d: &[f64]| -> RigidTransform {
        let w = DVec3::new(d[0], d[1], d[2]);
        let q = if w.length() > 0.0 {
            DQuat::from_scaled_axis(w)
        } else {
            DQuat::IDENTITY
        };
        let dr = DMat3::from_quat(q);
        RigidTransform {
            rotation: dr * p.rotation,
            translation: dr * p.translation + DVec3::new(d[3], d[4], d[5]),
        }
    };
    let cost = |r: &[f64]| r.iter().map(|v| v * v).sum::<f64>();
    let mut lambda = 1e-3;
    let mut r = residuals(&pose);
    let mut c = cost(&r);
    let mut iters = 0;
    for it in 0..200 {
        iters = it + 1;
        let m = r.len();
        let mut jac = vec![0.0; m * 6];
        for k in 0..6 {
            let h = if k < 3 {
                1e-7
            } else {
                1e-6 * (1.0 + pose.translation.length())
            };
            let mut d = [0.0; 6];
            d[k] = h;
            let rp = residuals(&perturb(&pose, &d));
            d[k] = -h;
            let rm = residuals(&perturb(&pose, &d));
            for i in 0..m {
                jac[i * 6 + k] = (rp[i] - rm[i]) / (2.0 * h);
            }
        }
        let mut jtj = [0.0; 36];
        let mut jtr = [0.0; 6];
        for i in 0..m {
            for a in 0..6 {
                jtr[a] += jac[i * 6 + a] * r[i];
                for b in 0..6 {
                    jtj[a * 6 + b] += jac[i * 6 + a] * jac[i * 6 + b];
                }
            }
        }
        let mut improved = false;
        for _ in 0..10 {
            let mut aug = jtj;
            for a in 0..6 {
                aug[a * 6 + a] += lambda * jtj[a * 6 + a].max(1e-9);
            }
            let Some(step) = solve(6, &aug, &jtr.map(|v| -v)) else {
                break;
            };
            let cand = perturb(&pose, &step);
            let rc = residuals(&cand);
            let cc = cost(&rc);
            if cc < c {
                let rel = (c - cc) / c.max(1e-300);
                pose = cand;
                r = rc;
                c = cc;
                lambda = (lambda * 0.3).max(1e-12);
                improved = rel > 1e-14;
                break;
            }
            lambda *= 10.0;
        }
        if !improved {
            break;
        }
    }
    pose.rotation = nearest_rotation(pose.rotation);
    (pose, iters)
}

/// Solves PnP for `points` seen by `cam`. Errors name the problem (too few points, degenerate
/// configuration, non-finite input, points behind the camera).
pub fn solve_pnp(cam: &Camera, points: &[Correspondence]) -> Result<PnpResult> {
    if points.len() < 4 {
        return Err(Error::Invalid(format!(
            "PnP needs at least 4 correspondences, got {}",
            points.len()
        )));
    }
    let mut pts = Vec::with_capacity(points.len());
    for (i, p) in points.iter().enumerate() {
        if !p.object.iter().chain(&p.pixel).all(|v| v.is_finite()) {
            return Err(Error::Invalid(format!(
                "PnP point {i}: non-finite value {p:?}"
            )));
        }
        pts.push((DVec3::from_array(p.object), DVec2::from_array(p.pixel)));
    }
    let obj: Vec<DVec3> = pts.iter().map(|p| p.0).collect();
    let nrm: Vec<DVec2> = pts.iter().map(|p| cam.pixel_to_normalised(p.1)).collect();
    let (_, vals, _) = covariance(&obj);
    if vals[1] <= 1e-10 * vals[2].max(1e-300) {
        return Err(Error::Invalid(
            "PnP object points are collinear (or coincide)".into(),
        ));
    }
    let coplanar = vals[0] <= 1e-8 * vals[2];
    let (method, init) = if coplanar {
        ("homography", homography_init(&obj, &nrm))
    } else if obj.len() >= 6 {
        ("dlt", dlt_init(&obj, &nrm))
    } else {
        ("posit", posit_init(&obj, &nrm))
    };
    let (r, t) =
        init.ok_or_else(|| Error::Invalid(format!("PnP {method} initialisation is degenerate")))?;
    let (pose, iterations) = refine(
        cam,
        RigidTransform {
            rotation: r,
            translation: t,
        },
        &pts,
    );
    if obj.iter().any(|p| pose.apply(*p).z <= 0.0) {
        return Err(Error::Invalid(
            "PnP solution puts points behind the camera: check the correspondences".into(),
        ));
    }
    pose.validate("PnP solution")?;
    let errors_px = reprojection_errors(cam, &pose, &pts);
    let rms_px = (errors_px.iter().map(|e| e * e).sum::<f64>() / errors_px.len() as f64).sqrt();
    let max_px = errors_px.iter().copied().fold(0.0, f64::max);
    Ok(PnpResult {
        camera_from_object: pose,
        method,
        rms_px,
        max_px,
        errors_px,
        iterations,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_distr::{Distribution, Normal};

    fn truth() -> RigidTransform {
        RigidTransform::from_quat(
            DQuat::from_euler(glam::EulerRot::XYZ, 0.4, -0.3, 0.9),
            DVec3::new(12.0, -8.0, 180.0),
            "truth",
        )
        .unwrap()
    }

    fn cam() -> Camera {
        let mut c = Camera::pinhole(320, 240, 300.0, 300.0, 160.0, 120.0);
        c.distortion = Some(crate::geometry::Distortion {
            k1: -0.2,
            k2: 0.05,
            p1: 0.001,
            p2: 0.0,
            k3: 0.0,
        });
        c
    }

    fn make(obj: &[DVec3], noise: f64, seed: u64) -> Vec<Correspondence> {
        let c = cam();
        let t = truth();
        let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
        let nd = Normal::new(0.0, noise.max(1e-300)).unwrap();
        obj.iter()
            .map(|p| {
                let u = c.project(t.apply(*p)).unwrap();
                let n = if noise > 0.0 {
                    DVec2::new(nd.sample(&mut rng), nd.sample(&mut rng))
                } else {
                    DVec2::ZERO
                };
                Correspondence {
                    object: p.to_array(),
                    pixel: (u + n).to_array(),
                }
            })
            .collect()
    }

    fn check(res: &PnpResult, rot_tol: f64, t_tol: f64) {
        let t = truth();
        let dr = (res.camera_from_object.rotation.transpose() * t.rotation).to_cols_array();
        let angle = ((dr[0] + dr[4] + dr[8] - 1.0) / 2.0)
            .clamp(-1.0, 1.0)
            .acos();
        let dt = (res.camera_from_object.translation - t.translation).length();
        assert!(
            angle < rot_tol && dt < t_tol,
            "{}: angle {angle}, dt {dt}, rms {}",
            res.method,
            res.rms_px
        );
    }

    #[test]
    fn recovers_known_pose_from_noisy_points() {
        let mut rng = rand::rngs::StdRng::seed_from_u64(1);
        let obj: Vec<DVec3> = (0..12)
            .map(|_| {
                DVec3::new(
                    rng.random_range(-40.0..40.0),
                    rng.random_range(-40.0..40.0),
                    rng.random_range(-30.0..30.0),
                )
            })
            .collect();
        let res = solve_pnp(&cam(), &make(&obj, 0.3, 2)).unwrap();
        assert_eq!(res.method, "dlt");
        assert!(res.rms_px < 0.6, "rms {}", res.rms_px);
        check(&res, 0.01, 2.0);
        // Exact data: exact pose.
        let res = solve_pnp(&cam(), &make(&obj, 0.0, 0)).unwrap();
        assert!(res.rms_px < 1e-6);
        check(&res, 1e-6, 1e-4);
    }

    #[test]
    fn four_coplanar_markers_and_four_general_points() {
        let plane = [
            DVec3::new(0.0, 0.0, 0.0),
            DVec3::new(50.0, 0.0, 0.0),
            DVec3::new(0.0, 40.0, 0.0),
            DVec3::new(60.0, 55.0, 0.0),
        ];
        let res = solve_pnp(&cam(), &make(&plane, 0.1, 3)).unwrap();
        assert_eq!(res.method, "homography");
        check(&res, 0.02, 3.0);
        let general = [
            DVec3::new(0.0, 0.0, 0.0),
            DVec3::new(50.0, 0.0, 10.0),
            DVec3::new(0.0, 40.0, -15.0),
            DVec3::new(30.0, 25.0, 35.0),
        ];
        let res = solve_pnp(&cam(), &make(&general, 0.0, 3)).unwrap();
        assert_eq!(res.method, "posit");
        check(&res, 1e-5, 1e-3);
    }

    #[test]
    fn bad_inputs() {
        let c = cam();
        assert!(solve_pnp(&c, &[])
            .unwrap_err()
            .to_string()
            .contains("at least 4"));
        let line: Vec<DVec3> = (0..5).map(|i| DVec3::new(i as f64, 0.0, 0.0)).collect();
        assert!(solve_pnp(&c, &make(&line, 0.0, 0))
            .unwrap_err()
            .to_string()
            .contains("collinear"));
        let mut pts = make(
            &[
                DVec3::ZERO,
                DVec3::X * 10.0,
                DVec3::Y * 10.0,
                DVec3::Z * 10.0,
            ],
            0.0,
            0,
        );
        pts[2].pixel[0] = f64::NAN;
        assert!(solve_pnp(&c, &pts)
            .unwrap_err()
            .to_string()
            .contains("point 2"));
    }
}
