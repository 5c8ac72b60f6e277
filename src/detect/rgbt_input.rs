//! Model inputs from an RGB–thermal pair, shared by training, `detect` and the demo so that
//! every path feeds the networks identically (seed 001 §4.2):
//!
//! * thermal counts stretched per frame to [0, 1] between the 1st and 99th percentiles (and,
//!   for LNSeg-ORI, the unstretched counts / 65535);
//! * RGB warped onto the thermal frame by the RGB→thermal homography (pre-alignment composed
//!   with the fine alignment, eq. (3.10)) and kept in [0, 1];
//! * both resized (bilinear) to the model's input size.

use crate::align::homography::Homography;
use crate::align::raster::Raster;
use crate::align::warp::warp_image;
use crate::backend::cpu::ops;
use crate::error::{Error, Result};
use crate::nn::graph::ResizeMode;
use crate::nn::models::ModelKind;
use crate::tensor::Tensor;

/// An aligned pair in the thermal frame, as model-ready tensors.
#[derive(Clone, Debug)]
pub struct RgbtTensors {
    /// RGB warped onto the thermal frame, `[1, 3, h, w]` in [0, 1].
    pub rgb: Tensor,
    /// Thermal, `[1, 1, h, w]`, stretched per frame to [0, 1].
    pub thermal: Tensor,
    /// Thermal, `[1, 1, h, w]`, the raw counts scaled by 1/65535 (16-bit images) or 1/255.
    pub thermal16: Tensor,
}

/// `[1, c, h, w]` from an interleaved raster, scaled by `k`.
pub fn raster_tensor(r: &Raster, k: f32) -> Tensor {
    let (w, h, c) = (r.width, r.height, r.channels);
    let mut d = vec![0.0; w * h * c];
    for (i, px) in r.data.chunks_exact(c).enumerate() {
        for (ch, &v) in px.iter().enumerate() {
            d[ch * h * w + i] = k * v;
        }
    }
    Tensor::new([1, c, h, w], d).expect("raster dimensions give the tensor length")
}

/// Resizes `t` to `(width, height)` unless it already has that size.
pub fn resized(t: Tensor, mode: ResizeMode, (w, h): (usize, usize)) -> Result<Tensor> {
    if t.h() == h && t.w() == w {
        Ok(t)
    } else {
        ops::resize(&t, mode, h, w)
    }
}

/// Percentile stretch of a thermal tensor to [0, 1] (1st → 0, 99th → 1, clamped).
pub fn normalise_thermal(t: &Tensor) -> Tensor {
    let mut v: Vec<f32> = t.data().to_vec();
    v.sort_by(f32::total_cmp);
    let lo = v[v.len() / 100];
    let hi = v[(v.len() * 99 / 100).min(v.len() - 1)];
    let span = (hi - lo).max(1e-6);
    let data = t
        .data()
        .iter()
        .map(|&x| ((x - lo) / span).clamp(0.0, 1.0))
        .collect();
    Tensor::new(t.shape(), data).expect("same shape")
}

/// Warps `rgb` onto the thermal frame with `rgb_to_thermal` and returns both images as model
/// inputs at `size` (`(width, height)`).
pub fn prepare(
    rgb: &Raster,
    thermal: &Raster,
    rgb_to_thermal: &Homography,
    size: (usize, usize),
) -> Result<RgbtTensors> {
    if rgb.channels != 3 {
        return Err(Error::Shape(format!(
            "RGB image has {} channels, expected 3",
            rgb.channels
        )));
    }
    if thermal.channels != 1 {
        return Err(Error::Shape(format!(
            "thermal image has {} channels, expected 1",
            thermal.channels
        )));
    }
    let warped = warp_image(rgb, rgb_to_thermal, thermal.width, thermal.height)?;
    let counts = raster_tensor(thermal, 1.0);
    Ok(RgbtTensors {
        rgb: resized(raster_tensor(&warped, 1.0), ResizeMode::Bilinear, size)?,
        thermal: resized(normalise_thermal(&counts), ResizeMode::Bilinear, size)?,
        thermal16: resized(counts, ResizeMode::Bilinear, size)?,
    })
}

/// Checks that `kind` is one of the RGB–thermal segmentation models of seed 001 (UNet-S*,
/// LNSeg-S*, WNet-*), which `detect` and the demo feed from a pair.
pub fn check_model(kind: ModelKind) -> Result<()> {
    if kind == ModelKind::ToolNetC {
        return Err(Error::Invalid(format!(
            "{}: the instrument model of seed 000 does not segment RGB–thermal pairs; \
             give weights of unet-s*, lnseg-s* or wnet-*",
            kind.name()
        )));
    }
    Ok(())
}

/// The graph inputs of `kind` in graph-input order (WNet: thermal, RGB; UNet-S: thermal;
/// UNet-S3: RGB; UNet-S4 / LNSeg-S4: R, G, B, thermal; LNSeg-ORI: the unstretched thermal).
pub fn model_inputs(kind: ModelKind, p: &RgbtTensors) -> Result<Vec<Tensor>> {
    check_model(kind)?;
    Ok(match kind.input_names() {
        ["thermal", "rgb"] => vec![p.thermal.clone(), p.rgb.clone()],
        ["thermal"] => vec![p.thermal.clone()],
        ["thermal16"] => vec![p.thermal16.clone()],
        ["rgb"] => vec![p.rgb.clone()],
        ["rgbt"] => {
            let mut d = p.rgb.data().to_vec();
            d.extend_from_slice(p.thermal.data());
            vec![Tensor::new([1, 4, p.rgb.h(), p.rgb.w()], d)?]
        }
        other => {
            return Err(Error::Invalid(format!(
                "{}: not an RGB–thermal segmentation model (inputs {other:?})",
                kind.name()
            )))
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn thermal_stretch_maps_percentiles_to_unit_range() {
        let t = Tensor::new([1, 1, 10, 10], (0..100).map(|v| v as f32).collect()).unwrap();
        let n = normalise_thermal(&t);
        assert_eq!(n.data()[0], 0.0);
        assert_eq!(n.data()[99], 1.0);
        assert!((n.data()[50] - (50.0 - 1.0) / 98.0).abs() < 1e-6);
    }

    #[test]
    fn identity_alignment_keeps_the_rgb_image() {
        let mut rgb = Raster::zeros(8, 6, 3);
        for (i, v) in rgb.data.iter_mut().enumerate() {
            *v = (i % 7) as f32 / 7.0;
        }
        let thermal = Raster::zeros(8, 6, 1);
        let p = prepare(&rgb, &thermal, &Homography::identity(), (8, 6)).unwrap();
        assert_eq!(p.rgb.shape(), [1, 3, 6, 8]);
        assert!((p.rgb.at(0, 1, 2, 3) - rgb.at(3, 2, 1)).abs() < 1e-6);
        let four = model_inputs(ModelKind::UNetS4, &p).unwrap();
        assert_eq!(four[0].shape(), [1, 4, 6, 8]);
        assert!(prepare(&thermal, &thermal, &Homography::identity(), (8, 6)).is_err());
    }

    #[test]
    fn lnseg_ori_gets_the_unstretched_counts() {
        let rgb = Raster::zeros(8, 6, 3);
        let mut thermal = Raster::zeros(8, 6, 1);
        for (i, v) in thermal.data.iter_mut().enumerate() {
            *v = 0.3 + 0.001 * i as f32;
        }
        let p = prepare(&rgb, &thermal, &Homography::identity(), (8, 6)).unwrap();
        let raw = &model_inputs(ModelKind::LNSegOri, &p).unwrap()[0];
        let stretched = &model_inputs(ModelKind::LNSegS, &p).unwrap()[0];
        assert_eq!(raw.data(), thermal.data.as_slice());
        assert_eq!(stretched.data()[0], 0.0);
        assert_eq!(stretched.data()[47], 1.0);
    }
}
