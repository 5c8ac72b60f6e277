//! Warping images by a homography (bilinear), propagating boxes, eqs. (3.11)–(3.12), merging
//! the ground truth of both modalities into one frame (§3.4 end), and overlays (Figs 3.3–3.6).

use crate::align::homography::Homography;
use crate::align::raster::{Plane, Raster};
use crate::bilinear::Bilinear;
use crate::error::{Error, Result};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// Writes the bilinear sample of every channel of `img` at `(x, y)` into `out`; zeros outside
/// `[0, w-1] × [0, h-1]`. Returns whether the point was inside.
#[inline]
pub fn sample_into(img: &Raster, x: f64, y: f64, out: &mut [f32]) -> bool {
    let Some(b) = Bilinear::inside(img.width, img.height, x, y) else {
        out.iter_mut().for_each(|v| *v = 0.0);
        return false;
    };
    for (k, o) in out.iter_mut().enumerate() {
        *o = b.mix(|xi, yi| img.at(xi as usize, yi as usize, k));
    }
    true
}

fn check_warp(
    h: &Homography,
    w: usize,
    hgt: usize,
    src_w: usize,
    src_h: usize,
) -> Result<Homography> {
    if w == 0 || hgt == 0 {
        return Err(Error::Invalid(format!(
            "warp: output size {w}x{hgt} is empty"
        )));
    }
    if src_w == 0 || src_h == 0 {
        return Err(Error::Invalid(format!(
            "warp: input image {src_w}x{src_h} is empty"
        )));
    }
    if !h.is_finite() {
        return Err(Error::Invalid(format!(
            "warp: homography {:?} is not finite",
            h.m
        )));
    }
    h.inverse()
}

/// Warps `img` by `h` (which maps input pixels to output pixels) into an `out_w × out_h` image:
/// each output pixel samples the input bilinearly at `h⁻¹·p`; pixels seeing outside are 0.
pub fn warp_image(img: &Raster, h: &Homography, out_w: usize, out_h: usize) -> Result<Raster> {
    Ok(warp_image_with_mask(img, h, out_w, out_h)?.0)
}

/// Like [`warp_image`], also returning the validity mask (1 where the input was seen).
pub fn warp_image_with_mask(
    img: &Raster,
    h: &Homography,
    out_w: usize,
    out_h: usize,
) -> Result<(Raster, Plane)> {
    let inv = check_warp(h, out_w, out_h, img.width, img.height)?;
    let c = img.channels;
    let mut out = Raster::zeros(out_w, out_h, c);
    let mut mask = Plane::filled(out_w, out_h, 0.0);
    out.data
        .par_chunks_mut(out_w * c)
        .zip(mask.data.par_chunks_mut(out_w))
        .enumerate()
        .for_each(|(y, (row, mrow))| {
            for x in 0..out_w {
                let inside = match inv.apply(x as f64, y as f64) {
                    Some((sx, sy)) => sample_into(img, sx, sy, &mut row[x * c..(x + 1) * c]),
                    None => false,
                };
                mrow[x] = if inside { 1.0 } else { 0.0 };
            }
        });
    Ok((out, mask))
}

/// Warps a single-channel plane (see [`warp_image`]).
pub fn warp_plane(img: &Plane, h: &Homography, out_w: usize, out_h: usize) -> Result<Plane> {
    let r = warp_image(&img.to_raster(), h, out_w, out_h)?;
    Plane::from_vec(out_w, out_h, r.data)
}

/// Warps a label mask by nearest-neighbour sampling (labels are not interpolated); outside → 0.
pub fn warp_mask_nearest(
    mask: &[u8],
    w: usize,
    h: usize,
    hom: &Homography,
    out_w: usize,
    out_h: usize,
) -> Result<Vec<u8>> {
    if mask.len() != w * h {
        return Err(Error::Shape(format!(
            "warp mask: {w}x{h} mask holds {} values",
            mask.len()
        )));
    }
    let inv = check_warp(hom, out_w, out_h, w, h)?;
    let mut out = vec![0u8; out_w * out_h];
    out.par_chunks_mut(out_w).enumerate().for_each(|(y, row)| {
        for (x, o) in row.iter_mut().enumerate() {
            if let Some((sx, sy)) = inv.apply(x as f64, y as f64) {
                let (ix, iy) = (sx.round(), sy.round());
                if ix >= 0.0 && iy >= 0.0 && (ix as usize) < w && (iy as usize) < h {
                    *o = mask[iy as usize * w + ix as usize];
                }
            }
        }
    });
    Ok(out)
}

/// An axis-aligned box `[x0, y0, x1, y1]` in pixels with a class label.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct LabeledBox {
    /// `[x0, y0, x1, y1]`, `x0 ≤ x1`, `y0 ≤ y1`.
    pub bbox: [f64; 4],
    /// Class id.
    pub class: u32,
}

/// Propagates a box through `h`: every corner mapped with eq. (3.11), then clipped to
/// `[0, W] × [0, H]` with eq. (3.12); the result is the corners' axis-aligned hull. `None` when
/// a corner maps to infinity or the clipped box is empty (fully outside the image).
pub fn propagate_box(bbox: [f64; 4], h: &Homography, out_w: f64, out_h: f64) -> Option<[f64; 4]> {
    let [x0, y0, x1, y1] = bbox;
    let mut b = [
        f64::INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::NEG_INFINITY,
    ];
    for (x, y) in [(x0, y0), (x1, y0), (x1, y1), (x0, y1)] {
        let (bx, by) = h.apply(x, y)?;
        let (fx, fy) = (bx.clamp(0.0, out_w), by.clamp(0.0, out_h));
        b = [b[0].min(fx), b[1].min(fy), b[2].max(fx), b[3].max(fy)];
    }
    (b[2] > b[0] && b[3] > b[1]).then_some(b)
}

/// Intersection over union of two `[x0, y0, x1, y1]` boxes.
pub fn iou_xyxy(a: &[f64; 4], b: &[f64; 4]) -> f64 {
    let iw = (a[2].min(b[2]) - a[0].max(b[0])).max(0.0);
    let ih = (a[3].min(b[3]) - a[1].max(b[1])).max(0.0);
    let inter = iw * ih;
    let area = |r: &[f64; 4]| (r[2] - r[0]).max(0.0) * (r[3] - r[1]).max(0.0);
    let union = area(a) + area(b) - inter;
    if union > 0.0 {
        inter / union
    } else {
        0.0
    }
}

/// Merges the ground truth of both modalities into one frame (§3.4 end): `own` boxes are kept,
/// `other` boxes are propagated by `other_to_own` (eqs. (3.11)–(3.12), clipped to `out_w × out_h`)
/// and added unless they duplicate an own box of the same class (IoU ≥ `dedup_iou`), in which
/// case the two are replaced by their union box (the object seen by both sensors).
pub fn merge_ground_truth(
    own: &[LabeledBox],
    other: &[LabeledBox],
    other_to_own: &Homography,
    out_w: f64,
    out_h: f64,
    dedup_iou: f64,
) -> Vec<LabeledBox> {
    let mut merged: Vec<LabeledBox> = own.to_vec();
    for b in other {
        let Some(p) = propagate_box(b.bbox, other_to_own, out_w, out_h) else {
            continue;
        };
        let dup = merged[..own.len()]
            .iter()
            .position(|o| o.class == b.class && iou_xyxy(&o.bbox, &p) >= dedup_iou);
        match dup {
            Some(i) => {
                let o = &mut merged[i].bbox;
                *o = [
                    o[0].min(p[0]),
                    o[1].min(p[1]),
                    o[2].max(p[2]),
                    o[3].max(p[3]),
                ];
            }
            None => merged.push(LabeledBox {
                bbox: p,
                class: b.class,
            }),
        }
    }
    merged
}

/// The overlay of Figs 3.3–3.6: a false-colour blend with the fixed (thermal) image in the red
/// channel and the warped moving (RGB) image's grey in green and blue; pixels the warp did not
/// reach show the fixed image alone in grey. Both inputs are min–max normalised first.
pub fn overlay(fixed: &Plane, warped: &Plane, valid: &Plane) -> Result<Raster> {
    if fixed.width != warped.width
        || fixed.height != warped.height
        || valid.data.len() != fixed.data.len()
    {
        return Err(Error::Shape(format!(
            "overlay: fixed {}x{}, warped {}x{} and mask {} values must match",
            fixed.width,
            fixed.height,
            warped.width,
            warped.height,
            valid.data.len()
        )));
    }
    let norm = |p: &Plane| {
        let (lo, hi) = p.min_max();
        let s = if hi > lo { 1.0 / (hi - lo) } else { 0.0 };
        move |v: f32| (v - lo) * s
    };
    let (nf, nw) = (norm(fixed), norm(warped));
    let mut out = Raster::zeros(fixed.width, fixed.height, 3);
    for i in 0..fixed.data.len() {
        let f = nf(fixed.data[i]);
        let px = &mut out.data[i * 3..i * 3 + 3];
        if valid.data[i] > 0.5 {
            let g = nw(warped.data[i]);
            px.copy_from_slice(&[f, g, g]);
        } else {
            px.copy_from_slice(&[f * 0.6, f * 0.6, f * 0.6]);
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn warp_by_translation_moves_pixels() {
        let mut img = Raster::zeros(8, 6, 1);
        img.data[2 * 8 + 3] = 1.0;
        let out = warp_image(&img, &Homography::translation(2.0, 1.0), 8, 6).unwrap();
        assert_eq!(out.data[3 * 8 + 5], 1.0);
        assert_eq!(out.data.iter().sum::<f32>(), 1.0);
        let half = warp_image(&img, &Homography::translation(0.5, 0.0), 8, 6).unwrap();
        assert!(
            (half.data[2 * 8 + 3] - 0.5).abs() < 1e-6 && (half.data[2 * 8 + 4] - 0.5).abs() < 1e-6
        );
    }

    #[test]
    fn boxes_are_propagated_clipped_and_merged() {
        let h = Homography::translation(10.0, -5.0);
        assert_eq!(
            propagate_box([0.0, 0.0, 20.0, 20.0], &h, 100.0, 100.0),
            Some([10.0, 0.0, 30.0, 15.0])
        );
        assert_eq!(
            propagate_box([200.0, 0.0, 220.0, 20.0], &h, 100.0, 100.0),
            None
        );
        let own = [LabeledBox {
            bbox: [10.0, 10.0, 30.0, 30.0],
            class: 1,
        }];
        let other = [
            LabeledBox {
                bbox: [1.0, 16.0, 21.0, 36.0],
                class: 1,
            },
            LabeledBox {
                bbox: [50.0, 50.0, 60.0, 60.0],
                class: 2,
            },
        ];
        let m = merge_ground_truth(&own, &other, &h, 100.0, 100.0, 0.5);
        assert_eq!(m.len(), 2);
        assert_eq!(m[0].bbox, [10.0, 10.0, 31.0, 31.0]);
        assert_eq!(m[1].bbox, [60.0, 45.0, 70.0, 55.0]);
    }

    #[test]
    fn bad_warp_inputs_are_errors() {
        let img = Raster::zeros(4, 4, 1);
        let sing = Homography { m: [[0.0; 3]; 3] };
        assert!(warp_image(&img, &sing, 4, 4)
            .unwrap_err()
            .to_string()
            .contains("singular"));
        assert!(warp_image(&img, &Homography::identity(), 0, 4).is_err());
    }
}
