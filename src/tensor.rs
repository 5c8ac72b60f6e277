//! Host tensor: dense NCHW `f32`, with `.npy` read/write so any tool can feed and inspect tensors.

use crate::error::{Error, Result};
use std::path::Path;

/// A 4-D shape `[n, c, h, w]`.
pub type Shape = [usize; 4];

/// Most elements a tensor read from a file or sized by a flag may have: 2³¹ (8 GiB of `f32`).
pub const MAX_ELEMENTS: usize = 1 << 31;

/// Most pixels an image sized by a flag or a file may have: 2²⁸ (16384 × 16384).
pub const MAX_PIXELS: usize = 1 << 28;

/// The element count of `shape`, or `None` when the product overflows `usize`.
pub fn element_count(shape: &[usize]) -> Option<usize> {
    shape.iter().try_fold(1usize, |acc, &d| acc.checked_mul(d))
}

/// Checks an image size given by `what` (a flag or a file): both sides ≥ 1 and at most
/// [`MAX_PIXELS`] pixels in all.
pub fn check_image_size(what: &str, width: usize, height: usize) -> Result<()> {
    if width == 0 || height == 0 {
        return Err(Error::Invalid(format!(
            "{what}: image size {width}×{height} is empty; both sides must be ≥ 1"
        )));
    }
    match width.checked_mul(height) {
        Some(n) if n <= MAX_PIXELS => Ok(()),
        _ => Err(Error::Invalid(format!(
            "{what}: image size {width}×{height} exceeds the limit of {MAX_PIXELS} pixels \
             (16384×16384)"
        ))),
    }
}

/// Dense NCHW `f32` tensor stored on the host.
#[derive(Clone, Debug, PartialEq)]
pub struct Tensor {
    shape: Shape,
    data: Vec<f32>,
}

impl Tensor {
    /// Wraps `data` as a tensor of `shape`; errors when the lengths disagree.
    pub fn new(shape: Shape, data: Vec<f32>) -> Result<Self> {
        let len = element_count(&shape)
            .ok_or_else(|| Error::Shape(format!("tensor shape {shape:?} overflows")))?;
        if len != data.len() {
            return Err(Error::Shape(format!(
                "tensor of shape {shape:?} needs {len} elements, got {}",
                data.len()
            )));
        }
        Ok(Self { shape, data })
    }

    /// A tensor of `shape` filled with `value`.
    pub fn full(shape: Shape, value: f32) -> Self {
        Self {
            shape,
            data: vec![value; shape.iter().product()],
        }
    }

    /// A tensor of `shape` filled with zeros.
    pub fn zeros(shape: Shape) -> Self {
        Self::full(shape, 0.0)
    }

    /// Seeded uniform random values in `[lo, hi)`.
    pub fn random(shape: Shape, seed: u64, lo: f32, hi: f32) -> Self {
        use rand::{Rng, SeedableRng};
        let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
        let data = (0..shape.iter().product::<usize>())
            .map(|_| rng.random_range(lo..hi))
            .collect();
        Self { shape, data }
    }

    /// `[n, c, h, w]`.
    pub fn shape(&self) -> Shape {
        self.shape
    }
    /// Batch size.
    pub fn n(&self) -> usize {
        self.shape[0]
    }
    /// Channels.
    pub fn c(&self) -> usize {
        self.shape[1]
    }
    /// Height.
    pub fn h(&self) -> usize {
        self.shape[2]
    }
    /// Width.
    pub fn w(&self) -> usize {
        self.shape[3]
    }
    /// Number of elements.
    pub fn len(&self) -> usize {
        self.data.len()
    }
    /// True when the tensor holds no elements.
    pub fn is_empty(&self) -> bool {
        self.data.is_empty()
    }
    /// Row-major (NCHW) data.
    pub fn data(&self) -> &[f32] {
        &self.data
    }
    /// Mutable row-major (NCHW) data.
    pub fn data_mut(&mut self) -> &mut [f32] {
        &mut self.data
    }
    /// Consumes the tensor, returning its data.
    pub fn into_data(self) -> Vec<f32> {
        self.data
    }
    /// Element at `(n, c, y, x)`.
    pub fn at(&self, n: usize, c: usize, y: usize, x: usize) -> f32 {
        let [_, cc, h, w] = self.shape;
        self.data[((n * cc + c) * h + y) * w + x]
    }
    /// The `h×w` plane of image `n`, channel `c`.
    pub fn plane(&self, n: usize, c: usize) -> &[f32] {
        let [_, cc, h, w] = self.shape;
        let start = (n * cc + c) * h * w;
        &self.data[start..start + h * w]
    }
    /// Same data under a new shape with the same element count.
    pub fn reshape(self, shape: Shape) -> Result<Self> {
        Self::new(shape, self.data)
    }

    /// Reads a little-endian `float32` (or `float64`, narrowed) C-order `.npy` of rank 1–4;
    /// lower ranks are padded on the left to NCHW (`[h, w]` → `[1, 1, h, w]`).
    pub fn read_npy(path: impl AsRef<Path>) -> Result<Self> {
        let path = path.as_ref();
        let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
        Self::from_npy_bytes(&bytes).map_err(|msg| Error::format(path, msg))
    }

    /// Writes the tensor as a `float32` `.npy` of shape `[n, c, h, w]`, atomically.
    pub fn write_npy(&self, path: impl AsRef<Path>) -> Result<()> {
        crate::io::write_atomic(path.as_ref(), &self.to_npy_bytes())
    }

    /// Serialises to `.npy` (format version 1.0) bytes.
    pub fn to_npy_bytes(&self) -> Vec<u8> {
        let dims: Vec<String> = self.shape.iter().map(|d| d.to_string()).collect();
        let mut header = format!(
            "{{'descr': '<f4', 'fortran_order': False, 'shape': ({}), }}",
            dims.join(", ")
        );
        // Magic (6) + version (2) + header length (2) + header + '\n' must be a multiple of 64.
        let unpadded = 10 + header.len() + 1;
        header.push_str(&" ".repeat((64 - unpadded % 64) % 64));
        header.push('\n');
        let mut out = Vec::with_capacity(10 + header.len() + 4 * self.data.len());
        out.extend_from_slice(b"\x93NUMPY\x01\x00");
        out.extend_from_slice(&(header.len() as u16).to_le_bytes());
        out.extend_from_slice(header.as_bytes());
        for v in &self.data {
            out.extend_from_slice(&v.to_le_bytes());
        }
        out
    }

    /// Parses `.npy` bytes; the error string says what is wrong.
    pub fn from_npy_bytes(bytes: &[u8]) -> std::result::Result<Self, String> {
        if bytes.len() < 10 || &bytes[..6] != b"\x93NUMPY" {
            return Err("not a .npy file (bad magic)".into());
        }
        let (header_len, start) = match bytes[6] {
            1 => (u16::from_le_bytes([bytes[8], bytes[9]]) as usize, 10usize),
            2 | 3 => {
                if bytes.len() < 12 {
                    return Err("truncated .npy header".into());
                }
                (
                    u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]) as usize,
                    12,
                )
            }
            v => return Err(format!("unsupported .npy version {v}")),
        };
        let header = bytes
            .get(start..start.saturating_add(header_len))
            .ok_or("truncated .npy header")?;
        let header = std::str::from_utf8(header).map_err(|_| "non-UTF-8 .npy header")?;
        let descr = header_value(header, "descr").ok_or("header has no 'descr'")?;
        let descr = descr.trim_matches(|c| c == '\'' || c == '"');
        if header_value(header, "fortran_order").is_some_and(|v| v.starts_with("True")) {
            return Err("fortran_order arrays are not supported".into());
        }
        let shape_str = header_value(header, "shape").ok_or("header has no 'shape'")?;
        let inner = shape_str
            .trim()
            .strip_prefix('(')
            .and_then(|s| s.split(')').next())
            .ok_or("malformed 'shape'")?;
        let dims: Vec<usize> = inner
            .split(',')
            .map(str::trim)
            .filter(|s| !s.is_empty())
            .map(|s| {
                s.parse::<usize>()
                    .map_err(|_| format!("bad dimension '{s}'"))
            })
            .collect::<std::result::Result<_, _>>()?;
        if dims.is_empty() || dims.len() > 4 {
            return Err(format!(
                "rank {} array; expected rank 1 to 4 (NCHW)",
                dims.len()
            ));
        }
        let mut shape = [1usize; 4];
        shape[4 - dims.len()..].copy_from_slice(&dims);
        let count = element_count(&shape)
            .filter(|&n| n <= MAX_ELEMENTS)
            .ok_or_else(|| {
                format!("shape {dims:?} exceeds the limit of {MAX_ELEMENTS} elements")
            })?;
        let body = &bytes[start + header_len..];
        let data: Vec<f32> = match descr {
            "<f4" | "|f4" => {
                if body.len() < count * 4 {
                    return Err(format!(
                        "truncated data: shape {dims:?} needs {} bytes, file has {}",
                        count * 4,
                        body.len()
                    ));
                }
                body.chunks_exact(4)
                    .take(count)
                    .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
                    .collect()
            }
            "<f8" => {
                if body.len() < count * 8 {
                    return Err(format!(
                        "truncated data: shape {dims:?} needs {} bytes, file has {}",
                        count * 8,
                        body.len()
                    ));
                }
                body.chunks_exact(8)
                    .take(count)
                    .map(|b| f64::from_le_bytes(b.try_into().unwrap()) as f32)
                    .collect()
            }
            other => {
                return Err(format!(
                    "dtype '{other}' not supported; expected little-endian float32 ('<f4')"
                ))
            }
        };
        Ok(Self { shape, data })
    }
}

/// The value after `'key':` in a `.npy` header dict, up to the next top-level comma or brace.
fn header_value<'a>(header: &'a str, key: &str) -> Option<&'a str> {
    let pat = format!("'{key}'");
    let at = header.find(&pat)? + pat.len();
    let rest = header[at..].trim_start().strip_prefix(':')?.trim_start();
    let mut depth = 0i32;
    let end = rest
        .char_indices()
        .find(|&(_, ch)| {
            match ch {
                '(' => depth += 1,
                ')' => depth -= 1,
                _ => {}
            }
            depth == 0 && (ch == ',' || ch == '}')
        })
        .map_or(rest.len(), |(i, _)| i);
    Some(rest[..end].trim())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn npy_round_trip_keeps_shape_and_values() {
        let t = Tensor::random([2, 3, 5, 7], 1, -1.0, 1.0);
        let back = Tensor::from_npy_bytes(&t.to_npy_bytes()).unwrap();
        assert_eq!(t, back);
        assert_eq!(t.to_npy_bytes()[8..10], [118, 0]); // 10 + 118 = 128, a multiple of 64
    }

    #[test]
    fn npy_rejects_truncated_and_wrong_dtype() {
        let t = Tensor::random([1, 1, 4, 4], 2, 0.0, 1.0);
        let bytes = t.to_npy_bytes();
        let err = Tensor::from_npy_bytes(&bytes[..bytes.len() - 3]).unwrap_err();
        assert!(err.contains("truncated"), "{err}");
        let err = Tensor::from_npy_bytes(&edit_header(&bytes, "<f4", "<i4")).unwrap_err();
        assert!(err.contains("'<i4' not supported"), "{err}");
        assert!(Tensor::from_npy_bytes(b"hello world").is_err());
    }

    #[test]
    fn npy_pads_low_rank_to_nchw() {
        let t = Tensor::new([1, 1, 2, 3], vec![1., 2., 3., 4., 5., 6.]).unwrap();
        let bytes = t.to_npy_bytes();
        let back =
            Tensor::from_npy_bytes(&edit_header(&bytes, "(1, 1, 2, 3)", "(2, 3)      ")).unwrap();
        assert_eq!(back.shape(), [1, 1, 2, 3]);
    }

    /// Replaces `from` by the same-length `to` inside the header of `.npy` bytes.
    fn edit_header(bytes: &[u8], from: &str, to: &str) -> Vec<u8> {
        let header = String::from_utf8(bytes[10..128].to_vec()).unwrap();
        let mut out = bytes[..10].to_vec();
        out.extend_from_slice(header.replace(from, to).as_bytes());
        out.extend_from_slice(&bytes[128..]);
        out
    }

    #[test]
    fn new_rejects_wrong_length() {
        assert!(Tensor::new([1, 2, 3, 4], vec![0.0; 5]).is_err());
    }
}
