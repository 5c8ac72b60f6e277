//! Floating-point images used by the alignment code: [`Raster`] (interleaved channels) and
//! [`Plane`] (one channel), with PNG/JPEG/TIFF loading and atomic PNG saving.
//!
//! Pixel convention (used throughout `align`): pixel `(x, y)` is column `x`, row `y`, and its
//! centre is at the integer coordinates `(x, y)`; homographies map these coordinates.
//! Loaded 8-bit images are scaled to `[0, 1]` by 1/255, 16-bit images by 1/65535.

use crate::bilinear::Bilinear;
use crate::error::{Error, Result};
use std::path::Path;

/// An image with `channels` interleaved `f32` channels per pixel, row-major.
#[derive(Clone, Debug, PartialEq)]
pub struct Raster {
    /// Width in pixels.
    pub width: usize,
    /// Height in pixels.
    pub height: usize,
    /// Channels per pixel (1 grey, 3 RGB, 4 RGBA).
    pub channels: usize,
    /// `height * width * channels` values, row-major, channels interleaved.
    pub data: Vec<f32>,
}

/// A single-channel `f32` image, row-major.
#[derive(Clone, Debug, PartialEq)]
pub struct Plane {
    /// Width in pixels.
    pub width: usize,
    /// Height in pixels.
    pub height: usize,
    /// `height * width` values, row-major.
    pub data: Vec<f32>,
}

impl Plane {
    /// A plane filled with `value`.
    pub fn filled(width: usize, height: usize, value: f32) -> Self {
        Plane {
            width,
            height,
            data: vec![value; width * height],
        }
    }

    /// Wraps `data`; errors when its length is not `width * height`.
    pub fn from_vec(width: usize, height: usize, data: Vec<f32>) -> Result<Self> {
        if data.len() != width * height {
            return Err(Error::Shape(format!(
                "plane {width}x{height} needs {} values, got {}",
                width * height,
                data.len()
            )));
        }
        Ok(Plane {
            width,
            height,
            data,
        })
    }

    /// Value at integer pixel `(x, y)` (no bounds check beyond the slice's).
    #[inline]
    pub fn at(&self, x: usize, y: usize) -> f32 {
        self.data[y * self.width + x]
    }

    /// Bilinear sample at `(x, y)`; `None` outside `[0, w-1] × [0, h-1]`.
    #[inline]
    pub fn sample(&self, x: f64, y: f64) -> Option<f32> {
        Bilinear::inside(self.width, self.height, x, y)
            .map(|b| b.mix(|xi, yi| self.at(xi as usize, yi as usize)))
    }

    /// Bilinear sample with clamp-to-edge outside the image.
    #[inline]
    pub fn sample_clamped(&self, x: f64, y: f64) -> f32 {
        let x = x.clamp(0.0, (self.width - 1) as f64);
        let y = y.clamp(0.0, (self.height - 1) as f64);
        self.sample(x, y).unwrap_or(0.0)
    }

    /// Minimum and maximum value.
    pub fn min_max(&self) -> (f32, f32) {
        self.data
            .iter()
            .fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), &v| {
                (lo.min(v), hi.max(v))
            })
    }

    /// Mean and standard deviation of the values.
    pub fn mean_std(&self) -> (f64, f64) {
        let n = self.data.len().max(1) as f64;
        let mean = self.data.iter().map(|&v| v as f64).sum::<f64>() / n;
        let var = self
            .data
            .iter()
            .map(|&v| (v as f64 - mean).powi(2))
            .sum::<f64>()
            / n;
        (mean, var.sqrt())
    }

    /// This plane as a one-channel [`Raster`].
    pub fn to_raster(&self) -> Raster {
        Raster {
            width: self.width,
            height: self.height,
            channels: 1,
            data: self.data.clone(),
        }
    }

    /// Errors naming `what` when the plane is empty or holds a non-finite value.
    pub fn check(&self, what: &str) -> Result<()> {
        if self.width == 0 || self.height == 0 {
            return Err(Error::Invalid(format!(
                "{what}: empty image {}x{}",
                self.width, self.height
            )));
        }
        if self.data.len() != self.width * self.height {
            return Err(Error::Shape(format!(
                "{what}: {}x{} plane holds {} values",
                self.width,
                self.height,
                self.data.len()
            )));
        }
        if let Some(i) = self.data.iter().position(|v| !v.is_finite()) {
            return Err(Error::Invalid(format!(
                "{what}: non-finite value at pixel ({}, {})",
                i % self.width,
                i / self.width
            )));
        }
        Ok(())
    }
}

impl Raster {
    /// A zero-filled raster.
    pub fn zeros(width: usize, height: usize, channels: usize) -> Self {
        Raster {
            width,
            height,
            channels,
            data: vec![0.0; width * height * channels],
        }
    }

    /// Loads an image file (8- or 16-bit grey, grey+alpha, RGB or RGBA) scaled to `[0, 1]`.
    pub fn load(path: &Path) -> Result<Self> {
        let img = image::open(path).map_err(|e| Error::Image {
            path: path.to_path_buf(),
            msg: e.to_string(),
        })?;
        Ok(Self::from_dynamic(&img))
    }

    /// Converts an `image` crate image, keeping its channel count (alpha dropped), to `[0, 1]`.
    pub fn from_dynamic(img: &image::DynamicImage) -> Self {
        use image::DynamicImage as D;
        let (w, h) = (img.width() as usize, img.height() as usize);
        match img {
            D::ImageLuma8(b) => Raster {
                width: w,
                height: h,
                channels: 1,
                data: b.as_raw().iter().map(|&v| v as f32 / 255.0).collect(),
            },
            D::ImageLuma16(b) => Raster {
                width: w,
                height: h,
                channels: 1,
                data: b.as_raw().iter().map(|&v| v as f32 / 65535.0).collect(),
            },
            D::ImageLumaA8(_) | D::ImageLumaA16(_) => {
                let b = img.to_luma32f();
                Raster {
                    width: w,
                    height: h,
                    channels: 1,
                    data: b.into_raw(),
                }
            }
            _ => {
                let b = img.to_rgb32f();
                Raster {
                    width: w,
                    height: h,
                    channels: 3,
                    data: b.into_raw(),
                }
            }
        }
    }

    /// Channel `c` of pixel `(x, y)`.
    #[inline]
    pub fn at(&self, x: usize, y: usize, c: usize) -> f32 {
        self.data[(y * self.width + x) * self.channels + c]
    }

    /// Luma (ITU-R BT.601 weights 0.299, 0.587, 0.114) or the single channel as a [`Plane`].
    pub fn to_gray(&self) -> Plane {
        let data = match self.channels {
            1 => self.data.clone(),
            2 => self.data.chunks_exact(2).map(|p| p[0]).collect(),
            _ => self
                .data
                .chunks_exact(self.channels)
                .map(|p| 0.299 * p[0] + 0.587 * p[1] + 0.114 * p[2])
                .collect(),
        };
        Plane {
            width: self.width,
            height: self.height,
            data,
        }
    }

    /// Saves a one-channel raster as a 16-bit grey PNG (values clamped to `[0, 1]`), atomically.
    pub fn save_png16(&self, path: &Path) -> Result<()> {
        if self.channels != 1 {
            return Err(Error::Invalid(format!(
                "{}: 16-bit PNG output needs one channel, got {}",
                path.display(),
                self.channels
            )));
        }
        let vals: Vec<u16> = self
            .data
            .iter()
            .map(|&v| (v.clamp(0.0, 1.0) * 65535.0).round() as u16)
            .collect();
        crate::io::write_png(
            path,
            bytemuck::cast_slice(&vals),
            self.width,
            self.height,
            image::ExtendedColorType::L16,
        )
    }

    /// Saves as an 8-bit PNG (values clamped to `[0, 1]`), atomically.
    pub fn save_png(&self, path: &Path) -> Result<()> {
        let bytes: Vec<u8> = self
            .data
            .iter()
            .map(|&v| (v.clamp(0.0, 1.0) * 255.0).round() as u8)
            .collect();
        let color = match self.channels {
            1 => image::ExtendedColorType::L8,
            3 => image::ExtendedColorType::Rgb8,
            4 => image::ExtendedColorType::Rgba8,
            c => {
                return Err(Error::Invalid(format!(
                    "{}: cannot save a {c}-channel raster as PNG",
                    path.display()
                )))
            }
        };
        crate::io::write_png(path, &bytes, self.width, self.height, color)
    }
}
