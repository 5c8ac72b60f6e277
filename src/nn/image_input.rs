//! Image files → NCHW input tensors for the models (`fusionseg infer`).
//!
//! PNG (8- and 16-bit), JPEG and TIFF (8/16-bit integer or 32-bit float) decode through the
//! `image` crate. Integer samples are normalised by their full range (8-bit: /255, 16-bit:
//! /65535, so a 16-bit thermal frame keeps its precision), float samples are taken as they
//! are, and the result is multiplied by `max` (ToolNet-C expects [0,255], the seed-001 models
//! [0,1]; see `ModelKind::input_max`). A 1-channel request converts colour to luma; a
//! 3-channel request replicates grey to RGB; alpha is dropped.

use crate::error::{Error, Result};
use crate::nn::models::ModelKind;
use crate::tensor::Tensor;
use std::path::Path;

/// Loads `path` as a `[1, channels, h, w]` tensor (channels 1 or 3) scaled to `[0, max]`.
pub fn load_image(path: impl AsRef<Path>, channels: usize, max: f32) -> Result<Tensor> {
    let path = path.as_ref();
    let img = image::ImageReader::open(path)
        .map_err(|e| Error::io(path, e))?
        .with_guessed_format()
        .map_err(|e| Error::io(path, e))?
        .decode()
        .map_err(|e| Error::Image {
            path: path.to_path_buf(),
            msg: e.to_string(),
        })?;
    let (w, h) = (img.width() as usize, img.height() as usize);
    let data: Vec<f32> = match channels {
        1 => img
            .to_luma32f()
            .into_raw()
            .iter()
            .map(|v| v * max)
            .collect(),
        3 => {
            let rgb = img.to_rgb32f().into_raw();
            let mut planes = vec![0.0f32; 3 * h * w];
            for (i, px) in rgb.chunks_exact(3).enumerate() {
                for c in 0..3 {
                    planes[c * h * w + i] = px[c] * max;
                }
            }
            planes
        }
        c => {
            return Err(Error::Image {
                path: path.to_path_buf(),
                msg: format!("cannot load an image as {c} channels (1 or 3 supported)"),
            })
        }
    };
    Tensor::new([1, channels, h, w], data)
}

/// True when `path`'s extension names a `.npy` tensor rather than an image.
pub fn is_npy(path: &Path) -> bool {
    path.extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| e.eq_ignore_ascii_case("npy"))
}

/// Loads `path` as a tensor: `.npy` as stored (NCHW `float32`), anything else as an image of
/// `channels` channels scaled to `[0, max]` (see [`load_image`]).
pub fn load_input(path: impl AsRef<Path>, channels: usize, max: f32) -> Result<Tensor> {
    let path = path.as_ref();
    if is_npy(path) {
        Tensor::read_npy(path)
    } else {
        load_image(path, channels, max)
    }
}

/// Loads the graph inputs of `kind` from files, in graph-input order.
///
/// `input` is the model's primary image: RGB for ToolNet-C, the `-S3` models and WNet; the
/// thermal image for UNet-S / LNSeg-S / LNSeg-ORI (a 16-bit PNG gives LNSeg-ORI its counts /
/// 65535); for the `-S4` models either a 4-channel `.npy` (R, G, B, thermal) or, with
/// `thermal` given, the RGB part. `thermal` is required by WNet
/// and accepted by the `-S4` models only. Images are scaled to `[0, kind.input_max()]`.
pub fn model_inputs(kind: ModelKind, input: &Path, thermal: Option<&Path>) -> Result<Vec<Tensor>> {
    let max = kind.input_max();
    let names = kind.input_names();
    match (kind.input_channels(), thermal) {
        (&[1, 3], Some(t)) => Ok(vec![load_input(t, 1, max)?, load_input(input, 3, max)?]),
        (&[1, 3], None) => Err(Error::Invalid(format!(
            "{kind} needs a thermal input (--thermal) besides the RGB --input"
        ))),
        (&[4], Some(t)) => Ok(vec![concat_channels(
            &load_input(input, 3, max)?,
            &load_input(t, 1, max)?,
        )?]),
        (&[4], None) if is_npy(input) => Ok(vec![Tensor::read_npy(input)?]),
        (&[4], None) => Err(Error::Invalid(format!(
            "{kind} takes R, G, B, thermal: give a 4-channel .npy, or the RGB --input with \
             --thermal"
        ))),
        (&[c], None) => Ok(vec![load_input(input, c, max)?]),
        (_, Some(t)) => Err(Error::Invalid(format!(
            "{kind} takes only '{}'; a thermal input ({}) is not used by it",
            names.join(", "),
            t.display()
        ))),
        (chans, None) => Err(Error::Invalid(format!(
            "{kind}: unsupported input layout {chans:?}"
        ))),
    }
}

/// Concatenates two tensors of equal batch and size along channels (`[a, b]`).
pub fn concat_channels(a: &Tensor, b: &Tensor) -> Result<Tensor> {
    let ([n, ca, h, w], [nb, cb, hb, wb]) = (a.shape(), b.shape());
    if (n, h, w) != (nb, hb, wb) {
        return Err(Error::Shape(format!(
            "cannot concatenate channels of {:?} and {:?}: batch or size differ",
            a.shape(),
            b.shape()
        )));
    }
    let plane = h * w;
    let mut out = Vec::with_capacity(a.len() + b.len());
    for i in 0..n {
        out.extend_from_slice(&a.data()[i * ca * plane..(i + 1) * ca * plane]);
        out.extend_from_slice(&b.data()[i * cb * plane..(i + 1) * cb * plane]);
    }
    Tensor::new([n, ca + cb, h, w], out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tmp(name: &str) -> std::path::PathBuf {
        let dir =
            std::env::temp_dir().join(format!("fusionseg-image-input-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        dir.join(name)
    }

    #[test]
    fn sixteen_bit_png_keeps_precision() {
        let p = tmp("t16.png");
        let img = image::ImageBuffer::<image::Luma<u16>, _>::from_fn(5, 3, |x, y| {
            image::Luma([(x * 1000 + y * 7) as u16])
        });
        img.save(&p).unwrap();
        let t = load_image(&p, 1, 1.0).unwrap();
        assert_eq!(t.shape(), [1, 1, 3, 5]);
        assert!((t.at(0, 0, 2, 4) - 4014.0 / 65535.0).abs() < 1e-6);
    }

    #[test]
    fn rgb_png_becomes_planes_scaled_to_max() {
        let p = tmp("rgb.png");
        let img = image::RgbImage::from_fn(4, 2, |x, _| image::Rgb([x as u8 * 10, 255, 0]));
        img.save(&p).unwrap();
        let t = load_image(&p, 3, 255.0).unwrap();
        assert_eq!(t.shape(), [1, 3, 2, 4]);
        assert!((t.at(0, 0, 1, 3) - 30.0).abs() < 1e-4);
        assert!((t.at(0, 1, 0, 0) - 255.0).abs() < 1e-4);
        assert_eq!(t.at(0, 2, 0, 0), 0.0);
    }

    #[test]
    fn bad_files_name_the_path() {
        let p = tmp("garbage.png");
        std::fs::write(&p, b"definitely not a png").unwrap();
        let e = load_image(&p, 1, 1.0).unwrap_err().to_string();
        assert!(e.contains("garbage.png"), "{e}");
        let e = load_image(tmp("absent.png"), 1, 1.0)
            .unwrap_err()
            .to_string();
        assert!(e.contains("absent.png"), "{e}");
    }

    #[test]
    fn concat_checks_sizes() {
        let a = Tensor::full([2, 3, 4, 5], 1.0);
        let b = Tensor::full([2, 1, 4, 5], 2.0);
        let c = concat_channels(&a, &b).unwrap();
        assert_eq!(c.shape(), [2, 4, 4, 5]);
        assert_eq!(c.at(1, 3, 0, 0), 2.0);
        assert_eq!(c.at(1, 2, 0, 0), 1.0);
        assert!(concat_channels(&a, &Tensor::zeros([1, 1, 4, 5])).is_err());
    }
}
