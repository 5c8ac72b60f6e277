//! Rasterisation of convex polygons into row spans and binary masks, and the literal square
//! dilation used by eq. (4)'s reference implementation.
//!
//! A pixel belongs to a polygon when its centre (integer coordinates, OpenCV convention) lies
//! inside by the even–odd rule with half-open edges (an edge covers `y ∈ [min y, max y)`); for a
//! convex polygon each row is then one span `[start, end)` with `start = ⌈x_left⌉`,
//! `end = ⌈x_right⌉`.

use crate::error::Result;
use glam::DVec2;
use std::path::Path;

/// Per-row pixel spans `[start, end)` of a shape in a `width × height` image (empty when
/// `start >= end`).
#[derive(Clone, Debug, PartialEq)]
pub struct RowSpans {
    /// Image width.
    pub width: u32,
    /// Image height.
    pub height: u32,
    /// One span per row.
    pub spans: Vec<(i32, i32)>,
}

/// The x-coordinates where the horizontal line at `y` crosses a convex polygon's boundary
/// (half-open edge rule); `None` when it misses.
pub fn convex_crossings(poly: &[DVec2], y: f64) -> Option<(f64, f64)> {
    let n = poly.len();
    if n < 3 {
        return None;
    }
    let mut lo = f64::INFINITY;
    let mut hi = f64::NEG_INFINITY;
    for i in 0..n {
        let a = poly[i];
        let b = poly[(i + 1) % n];
        let (p, q) = if a.y <= b.y { (a, b) } else { (b, a) };
        if p.y <= y && y < q.y {
            let x = p.x + (y - p.y) * (q.x - p.x) / (q.y - p.y);
            lo = lo.min(x);
            hi = hi.max(x);
        }
    }
    (lo <= hi).then_some((lo, hi))
}

/// `⌈x⌉` clamped to `[0, w]` (`x` not NaN), without a libm call: `x as i64` truncates towards
/// zero (and saturates), which is the ceiling unless `x` is a positive non-integer.
#[inline]
fn ceil_clamped(x: f64, w: f64) -> i32 {
    let t = x.clamp(-1.0, w) as i64;
    let c = if (t as f64) < x { t + 1 } else { t };
    c.clamp(0, w as i64) as i32
}

/// The row spans of a shape over a band of consecutive rows, every row outside the band
/// empty: a convex polygon's raster with no work on the rows it misses (the particle path of
/// eq. (4) rasterises one per particle).
#[derive(Clone, Debug, Default)]
pub struct SpanBand {
    /// The band's first row.
    pub first: usize,
    /// One span per row from `first` (empty when `start >= end`).
    pub spans: Vec<(i32, i32)>,
    /// Per polygon vertex, `⌈y⌉` clamped to the image (`None` for a NaN y).
    vertex_rows: Vec<Option<usize>>,
}

impl SpanBand {
    /// Rasterises a convex polygon (any orientation), clipped to a `width × height` image, by
    /// the rule of [`RowSpans::from_convex_polygon`]; reuses the buffers.
    pub fn fill_convex_polygon(&mut self, poly: &[DVec2], width: u32, height: u32) {
        self.first = 0;
        self.spans.clear();
        let n = poly.len();
        if n < 3 {
            return;
        }
        // Edge by edge (O(edges + rows)): each edge crosses the rows y with min y ≤ y < max y
        // at the x of [`convex_crossings`]; ⌈·⌉ and the clamp are monotone, so the span ends are
        // the min / max of the clamped ⌈x⌉ of the crossings.
        let (w, h) = (width as f64, height as f64);
        self.vertex_rows.clear();
        let (mut top, mut bottom) = (usize::MAX, 0);
        for p in poly {
            let row = (!p.y.is_nan()).then(|| ceil_clamped(p.y, h) as usize);
            if let Some(y) = row {
                top = top.min(y);
                bottom = bottom.max(y);
            }
            self.vertex_rows.push(row);
        }
        if top >= bottom {
            return;
        }
        self.first = top;
        self.spans.resize(bottom - top, (i32::MAX, i32::MIN));
        for i in 0..n {
            let j = if i + 1 == n { 0 } else { i + 1 };
            let (Some(ra), Some(rb)) = (self.vertex_rows[i], self.vertex_rows[j]) else {
                continue;
            };
            let (p, q, y0, y1) = if poly[i].y <= poly[j].y {
                (poly[i], poly[j], ra, rb)
            } else {
                (poly[j], poly[i], rb, ra)
            };
            for (y, span) in (y0..y1).zip(&mut self.spans[y0 - top..y1 - top]) {
                let x = p.x + (y as f64 - p.y) * (q.x - p.x) / (q.y - p.y);
                if x.is_nan() {
                    continue;
                }
                let c = ceil_clamped(x, w);
                span.0 = span.0.min(c);
                span.1 = span.1.max(c);
            }
        }
        for span in &mut self.spans {
            if span.1 <= span.0 {
                *span = (0, 0);
            }
        }
    }
}

impl RowSpans {
    /// No pixels.
    pub fn empty(width: u32, height: u32) -> Self {
        Self {
            width,
            height,
            spans: vec![(0, 0); height as usize],
        }
    }

    /// Rasterises a convex polygon (any orientation), clipped to the image.
    pub fn from_convex_polygon(poly: &[DVec2], width: u32, height: u32) -> Self {
        let mut band = SpanBand::default();
        band.fill_convex_polygon(poly, width, height);
        let mut out = Self::empty(width, height);
        out.spans[band.first..band.first + band.spans.len()].copy_from_slice(&band.spans);
        out
    }

    /// Row-wise intersection with another span set of the same size (e.g. M_c).
    pub fn intersect(&self, other: &[(i32, i32)]) -> Self {
        let spans = self
            .spans
            .iter()
            .zip(other)
            .map(|(&(a, b), &(c, d))| {
                let (s, e) = (a.max(c), b.min(d));
                if e > s {
                    (s, e)
                } else {
                    (0, 0)
                }
            })
            .collect();
        Self {
            width: self.width,
            height: self.height,
            spans,
        }
    }

    /// Number of pixels.
    pub fn area(&self) -> u64 {
        self.spans.iter().map(|&(s, e)| (e - s).max(0) as u64).sum()
    }

    /// As a dense mask.
    pub fn to_mask(&self) -> Mask {
        let mut m = Mask::new(self.width, self.height);
        for (y, &(s, e)) in self.spans.iter().enumerate() {
            for x in s.max(0)..e.min(self.width as i32) {
                m.data[y * self.width as usize + x as usize] = 1;
            }
        }
        m
    }
}

/// A dense binary mask (`0`/`1` bytes, row-major).
#[derive(Clone, Debug, PartialEq)]
pub struct Mask {
    /// Width.
    pub width: u32,
    /// Height.
    pub height: u32,
    /// `width × height` values in `{0, 1}`.
    pub data: Vec<u8>,
}

impl Mask {
    /// An all-zero mask.
    pub fn new(width: u32, height: u32) -> Self {
        Self {
            width,
            height,
            data: vec![0; width as usize * height as usize],
        }
    }

    /// The value at `(x, y)` (0 outside the image).
    pub fn get(&self, x: i64, y: i64) -> u8 {
        if x < 0 || y < 0 || x >= self.width as i64 || y >= self.height as i64 {
            0
        } else {
            self.data[y as usize * self.width as usize + x as usize]
        }
    }

    /// Number of set pixels.
    pub fn count(&self) -> u64 {
        self.data.iter().map(|&v| v as u64).sum()
    }

    /// Literal polygon rasterisation: every pixel centre tested by the even–odd rule.
    pub fn from_polygon_literal(poly: &[DVec2], width: u32, height: u32) -> Self {
        let mut m = Self::new(width, height);
        let n = poly.len();
        if n < 3 {
            return m;
        }
        for y in 0..height as usize {
            for x in 0..width as usize {
                let (px, py) = (x as f64, y as f64);
                let mut inside = false;
                for i in 0..n {
                    let a = poly[i];
                    let b = poly[(i + 1) % n];
                    let (p, q) = if a.y <= b.y { (a, b) } else { (b, a) };
                    if p.y <= py && py < q.y {
                        let xi = p.x + (py - p.y) * (q.x - p.x) / (q.y - p.y);
                        if xi > px {
                            inside = !inside;
                        }
                    }
                }
                m.data[y * width as usize + x] = inside as u8;
            }
        }
        m
    }

    /// Literal morphological dilation `M ⊕ κ` with a `k × k` square (`k` odd, centred),
    /// clipped to the image.
    pub fn dilate_square(&self, k: usize) -> Self {
        let r = (k / 2) as i64;
        let mut out = Self::new(self.width, self.height);
        for y in 0..self.height as i64 {
            for x in 0..self.width as i64 {
                let mut v = 0;
                'win: for dy in -r..=r {
                    for dx in -r..=r {
                        if self.get(x + dx, y + dy) != 0 {
                            v = 1;
                            break 'win;
                        }
                    }
                }
                out.data[(y * self.width as i64 + x) as usize] = v;
            }
        }
        out
    }

    /// Writes the mask as an 8-bit grayscale PNG (0 / 255), atomically.
    pub fn write_png(&self, path: &Path) -> Result<()> {
        let bytes: Vec<u8> = self
            .data
            .iter()
            .map(|&v| if v != 0 { 255 } else { 0 })
            .collect();
        crate::io::write_png(
            path,
            &bytes,
            self.width as usize,
            self.height as usize,
            image::ExtendedColorType::L8,
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    #[test]
    fn spans_equal_literal_raster_on_random_polygons() {
        let mut rng = rand::rngs::StdRng::seed_from_u64(7);
        for _ in 0..40 {
            let pts: Vec<DVec2> = (0..8)
                .map(|_| DVec2::new(rng.random_range(-10.0..50.0), rng.random_range(-10.0..40.0)))
                .collect();
            let hull = super::super::hull::convex_hull(&pts);
            let a = RowSpans::from_convex_polygon(&hull, 37, 29).to_mask();
            let b = Mask::from_polygon_literal(&hull, 37, 29);
            assert_eq!(a, b);
        }
    }

    /// The edge walk of `from_convex_polygon` gives, row by row, the spans of the crossings of
    /// [`convex_crossings`] (the definition), on polygons reaching past every image border.
    #[test]
    fn edge_walk_equals_row_crossings() {
        let mut rng = rand::rngs::StdRng::seed_from_u64(11);
        for _ in 0..200 {
            let pts: Vec<DVec2> = (0..rng.random_range(3..40))
                .map(|_| DVec2::new(rng.random_range(-30.0..70.0), rng.random_range(-20.0..50.0)))
                .collect();
            let hull = super::super::hull::convex_hull(&pts);
            let (w, h) = (41u32, 31u32);
            let spans = RowSpans::from_convex_polygon(&hull, w, h);
            for (y, &span) in spans.spans.iter().enumerate() {
                let expect = convex_crossings(&hull, y as f64)
                    .map(|(l, r)| {
                        let c = |x: f64| x.ceil().clamp(0.0, w as f64) as i32;
                        (c(l), c(r))
                    })
                    .filter(|(s, e)| e > s)
                    .unwrap_or((0, 0));
                assert_eq!(span, expect, "row {y} of {hull:?}");
            }
        }
    }

    #[test]
    fn dilation_of_a_pixel_is_the_square() {
        let mut m = Mask::new(9, 9);
        m.data[4 * 9 + 4] = 1;
        assert_eq!(m.dilate_square(3).count(), 9);
        assert_eq!(m.dilate_square(25).count(), 81);
    }
}
