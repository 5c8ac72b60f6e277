//! Undistortion of an RGB image under the OpenCV radial–tangential model (seed 001 §3.3), with
//! the pixel mapping of the shared [`Intrinsics`] (the one undistortion of both seeds).

use crate::align::calibration::CameraParams;
use crate::align::raster::Raster;
use crate::error::{Error, Result};
use crate::geometry::Intrinsics;
use glam::DVec2;
use rayon::prelude::*;

/// Pixel of the distorted image (taken with intrinsics `cam`) seen at pixel `(u, v)` of the
/// undistorted image whose camera matrix is `new_k = [fx, fy, cx, cy]`.
pub fn distorted_source(cam: &Intrinsics, new_k: [f64; 4], u: f64, v: f64) -> (f64, f64) {
    let n = DVec2::new((u - new_k[2]) / new_k[0], (v - new_k[3]) / new_k[1]);
    let p = cam.normalised_to_pixel(n);
    (p.x, p.y)
}

/// A new camera matrix `[fx, fy, cx, cy]` for an `out_w × out_h` undistorted image. With
/// `alpha = 0` every output pixel sees valid input (the largest inner rectangle of the
/// undistorted image border); with `alpha = 1` all input pixels are kept (the bounding box);
/// values between interpolate, like OpenCV's `getOptimalNewCameraMatrix`.
pub fn optimal_new_camera_matrix(
    cam: &CameraParams,
    alpha: f64,
    out_w: usize,
    out_h: usize,
) -> Result<[f64; 4]> {
    cam.validate("rgb")?;
    if !(0.0..=1.0).contains(&alpha) {
        return Err(Error::Invalid(format!(
            "undistortion alpha must be in [0, 1], got {alpha}"
        )));
    }
    let k = cam.intrinsics();
    let (w, h) = (cam.width as f64 - 1.0, cam.height as f64 - 1.0);
    let n = 16;
    let (mut in_x0, mut in_x1, mut in_y0, mut in_y1) = (f64::MIN, f64::MAX, f64::MIN, f64::MAX);
    let (mut out_x0, mut out_x1, mut out_y0, mut out_y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    for i in 0..=n {
        let t = i as f64 / n as f64;
        for (px, py, side) in [
            (t * w, 0.0, 0),
            (t * w, h, 1),
            (0.0, t * h, 2),
            (w, t * h, 3),
        ] {
            let DVec2 { x, y } = k.pixel_to_normalised(DVec2::new(px, py));
            out_x0 = out_x0.min(x);
            out_x1 = out_x1.max(x);
            out_y0 = out_y0.min(y);
            out_y1 = out_y1.max(y);
            match side {
                0 => in_y0 = in_y0.max(y),
                1 => in_y1 = in_y1.min(y),
                2 => in_x0 = in_x0.max(x),
                _ => in_x1 = in_x1.min(x),
            }
        }
    }
    let lerp = |a: f64, b: f64| a + alpha * (b - a);
    let (x0, x1, y0, y1) = (
        lerp(in_x0, out_x0),
        lerp(in_x1, out_x1),
        lerp(in_y0, out_y0),
        lerp(in_y1, out_y1),
    );
    if !(x1 > x0 && y1 > y0) {
        return Err(Error::Invalid(
            "rgb distortion is too strong: the undistorted image has no valid area".into(),
        ));
    }
    let fx = (out_w as f64 - 1.0) / (x1 - x0);
    let fy = (out_h as f64 - 1.0) / (y1 - y0);
    Ok([fx, fy, -x0 * fx, -y0 * fy])
}

/// Undistorts `img` (taken by `cam`) into an `out_w × out_h` image with camera matrix
/// `new_k = [fx, fy, cx, cy]` (bilinear; pixels seeing outside the input are 0).
pub fn undistort_image(
    img: &Raster,
    cam: &CameraParams,
    new_k: [f64; 4],
    out_w: usize,
    out_h: usize,
) -> Result<Raster> {
    cam.validate("rgb")?;
    if img.width != cam.width as usize || img.height != cam.height as usize {
        return Err(Error::Shape(format!(
            "undistort: image is {}x{} but the rgb calibration is for {}x{}",
            img.width, img.height, cam.width, cam.height
        )));
    }
    if new_k.iter().any(|v| !v.is_finite()) || new_k[0].abs() < 1e-9 || new_k[1].abs() < 1e-9 {
        return Err(Error::Invalid(format!(
            "undistort: new camera matrix {new_k:?} is singular or non-finite"
        )));
    }
    let k = cam.intrinsics();
    let c = img.channels;
    let mut out = Raster::zeros(out_w, out_h, c);
    out.data
        .par_chunks_mut(out_w * c)
        .enumerate()
        .for_each(|(v, row)| {
            for u in 0..out_w {
                let (sx, sy) = distorted_source(&k, new_k, u as f64, v as f64);
                super::warp::sample_into(img, sx, sy, &mut row[u * c..(u + 1) * c]);
            }
        });
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn distortion_round_trip_and_image_undistortion() {
        let cam = CameraParams {
            width: 96,
            height: 64,
            fx: 80.0,
            fy: 80.0,
            cx: 47.5,
            cy: 31.5,
            yaw_deg: 0.0,
            pitch_deg: 0.0,
            roll_deg: 0.0,
            dist: Some(vec![-0.2, 0.05, 0.001, -0.002, 0.0]),
        };
        let d = cam.distortion();
        let p = d.distort(d.undistort(DVec2::new(0.3, -0.2)));
        assert!((p.x - 0.3).abs() < 1e-10 && (p.y + 0.2).abs() < 1e-10);
        // an ideal straight-line pattern in undistorted space, rendered distorted, comes back
        let new_k = [cam.fx, cam.fy, cam.cx, cam.cy];
        let f = |x: f64, y: f64| ((x * 0.3).sin() * (y * 0.2).cos()) as f32;
        let mut img = Raster::zeros(96, 64, 1);
        for v in 0..64 {
            for u in 0..96 {
                let n = d.undistort(DVec2::new(
                    (u as f64 - 47.5) / 80.0,
                    (v as f64 - 31.5) / 80.0,
                ));
                img.data[v * 96 + u] = f(n.x * 80.0 + 47.5, n.y * 80.0 + 31.5);
            }
        }
        let und = undistort_image(&img, &cam, new_k, 96, 64).unwrap();
        let mut err = 0.0f64;
        let mut n = 0;
        for v in 10..54 {
            for u in 10..86 {
                err += (und.data[v * 96 + u] - f(u as f64, v as f64)).abs() as f64;
                n += 1;
            }
        }
        assert!(err / (n as f64) < 0.01, "mean abs error {}", err / n as f64);
        let k0 = optimal_new_camera_matrix(&cam, 0.0, 96, 64).unwrap();
        let k1 = optimal_new_camera_matrix(&cam, 1.0, 96, 64).unwrap();
        assert!(k0[0] > k1[0], "alpha 0 zooms in: {k0:?} vs {k1:?}");
    }

    #[test]
    fn undistortion_agrees_with_the_endoscope_camera_at_the_image_edges() {
        // One lens, described once as a seed-001 calibration camera and once as a seed-000
        // endoscope camera: both map the border pixels to the same undistorted rays, and the
        // undistortion's source pixel of each ray is the border pixel again.
        let rgb = CameraParams {
            width: 320,
            height: 240,
            fx: 250.0,
            fy: 252.0,
            cx: 160.5,
            cy: 118.5,
            yaw_deg: 0.0,
            pitch_deg: 0.0,
            roll_deg: 0.0,
            dist: Some(vec![-0.3, 0.1, 0.0012, -0.0008, -0.015]),
        };
        let mut endoscope = crate::geometry::Camera::pinhole(320, 240, 250.0, 252.0, 160.5, 118.5);
        endoscope.distortion = Some(rgb.distortion());
        let k = rgb.intrinsics();
        let new_k = [k.fx, k.fy, k.cx, k.cy];
        for i in 0..=40 {
            let t = i as f64 / 40.0;
            for (u, v) in [
                (t * 319.0, 0.0),
                (t * 319.0, 239.0),
                (0.0, t * 239.0),
                (319.0, t * 239.0),
            ] {
                let ray = k.pixel_to_normalised(DVec2::new(u, v));
                assert_eq!(
                    ray,
                    endoscope.pixel_to_normalised(DVec2::new(u, v)),
                    "({u}, {v})"
                );
                let (su, sv) =
                    distorted_source(&k, new_k, ray.x * k.fx + k.cx, ray.y * k.fy + k.cy);
                assert!(
                    (su - u).abs() < 1e-9 && (sv - v).abs() < 1e-9,
                    "({u}, {v}) → ({su}, {sv})"
                );
            }
        }
    }
}
