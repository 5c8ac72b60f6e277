//! The shape-matching likelihood of eq. (4) (seed 000 §V):
//!
//! p(I, P, v | e) = Σ(S₂ ∘ M) / Σ M − Σ(S₂ ∘ M_c ∘ (M ⊕ κ − M)) / Σ(M_c ∘ (M ⊕ κ − M))
//!
//! with M = M(P + e, v) the silhouette already clipped by the field of view M_c, κ a k × k square
//! (k = 25 by default) and S₂ the foreground confidence map at half the input resolution.
//!
//! Edge cases (defined here, tested below):
//! * **empty silhouette** (Σ M = 0: the particle projects outside the view or behind the
//!   camera): the likelihood is **0** — no evidence either way (eq. (4) would be 0/0).
//! * **empty ring** (Σ M_c ∘ (M ⊕ κ − M) = 0: the silhouette covers all of M_c near it): the
//!   second term is taken as **0**, so the likelihood is the mean confidence inside M.
//!
//! Two CPU implementations:
//! * [`literal_terms`]: the definition — per-pixel polygon test, per-pixel M_c test, square
//!   dilation by the separable max filter (exactly the k × k dilation), dense masked sums.
//! * [`LikelihoodContext::terms`]: row spans. M is convex and so is M ∩ M_c; each row is one span.
//!   Its dilation by a square is per row the union of the spans of the k rows around it, each
//!   widened by ⌊k/2⌋ on each side. Where the widened spans of consecutive non-empty rows
//!   overlap (every silhouette of a real instrument) that union is their hull, a window min /
//!   max: O(rows) per particle. A thin sliver can leave the spans of nearby rows far apart in x
//!   (rows between them empty); its ring is then scanned pixel by pixel instead, so the fast path
//!   equals the definition on every polygon. Masked sums come from per-row prefix sums.

use crate::error::{Error, Result};
use crate::geometry::hull::HullHint;
use crate::geometry::projection::{PosedInstrument, SilhouetteScratch};
use crate::geometry::{Camera, Mask, RowSpans, SpanBand};
use glam::DVec3;
use rayon::prelude::*;

/// Default structuring-element size κ (25 × 25, seed 000 §V).
pub const DEFAULT_KERNEL: usize = 25;

/// A borrowed foreground confidence map S(I)₂ (row-major `height × width`).
#[derive(Clone, Copy, Debug)]
pub struct ConfidenceMap<'a> {
    /// Map width.
    pub width: u32,
    /// Map height.
    pub height: u32,
    /// `width × height` confidences in [0, 1].
    pub data: &'a [f32],
}

impl<'a> ConfidenceMap<'a> {
    /// Wraps `data`, checking its length; `what` names the map in errors.
    pub fn new(width: u32, height: u32, data: &'a [f32], what: &str) -> Result<Self> {
        if data.len() != width as usize * height as usize {
            return Err(Error::Shape(format!(
                "{what}: confidence map needs {width}×{height} = {} values, got {}",
                width as usize * height as usize,
                data.len()
            )));
        }
        Ok(Self {
            width,
            height,
            data,
        })
    }

    /// Foreground channel (index 1) of an NCHW `[1, 2, h, w]` CNN output, checked against the
    /// expected `width × height` (the camera scaled to half resolution).
    pub fn from_cnn_output(
        t: &'a crate::Tensor,
        width: u32,
        height: u32,
        what: &str,
    ) -> Result<Self> {
        let s = t.shape();
        if s[0] != 1 || s[1] < 2 || s[2] != height as usize || s[3] != width as usize {
            return Err(Error::Shape(format!(
                "{what}: confidence tensor has shape {s:?}, expected [1, 2, {height}, {width}] \
                 (half the camera resolution)"
            )));
        }
        Self::new(width, height, t.plane(0, 1), what)
    }
}

/// The four masked sums of eq. (4).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct LikelihoodTerms {
    /// Σ S₂ ∘ M.
    pub sum_in: f64,
    /// Σ M.
    pub count_in: u64,
    /// Σ S₂ ∘ M_c ∘ (M ⊕ κ − M).
    pub sum_ring: f64,
    /// Σ M_c ∘ (M ⊕ κ − M).
    pub count_ring: u64,
}

impl LikelihoodTerms {
    /// eq. (4) with the edge cases of the module docs.
    pub fn likelihood(&self) -> f64 {
        if self.count_in == 0 {
            return 0.0;
        }
        let inside = self.sum_in / self.count_in as f64;
        let ring = if self.count_ring == 0 {
            0.0
        } else {
            self.sum_ring / self.count_ring as f64
        };
        inside - ring
    }
}

/// Literal eq. (4) for a silhouette polygon on `map`, with M_c from `camera` (which must have
/// the map's size).
pub fn literal_terms(
    polygon: &[glam::DVec2],
    camera: &Camera,
    map: &ConfidenceMap,
    kernel: usize,
) -> LikelihoodTerms {
    let (w, h) = (map.width, map.height);
    let mut m = Mask::from_polygon_literal(polygon, w, h);
    for y in 0..h as i32 {
        for x in 0..w as i32 {
            if !camera.in_fov(x, y) {
                m.data[(y as u32 * w + x as u32) as usize] = 0;
            }
        }
    }
    // Separable max filter = dilation with the k × k square.
    let r = (kernel / 2) as i64;
    let mut rows = Mask::new(w, h);
    for y in 0..h as i64 {
        for x in 0..w as i64 {
            rows.data[(y * w as i64 + x) as usize] = (-r..=r).any(|d| m.get(x + d, y) != 0) as u8;
        }
    }
    let mut dil = Mask::new(w, h);
    for y in 0..h as i64 {
        for x in 0..w as i64 {
            dil.data[(y * w as i64 + x) as usize] = (-r..=r).any(|d| rows.get(x, y + d) != 0) as u8;
        }
    }
    let mut t = LikelihoodTerms::default();
    for y in 0..h as i32 {
        for x in 0..w as i32 {
            let i = (y as u32 * w + x as u32) as usize;
            let s = map.data[i] as f64;
            if m.data[i] != 0 {
                t.sum_in += s;
                t.count_in += 1;
            } else if dil.data[i] != 0 && camera.in_fov(x, y) {
                t.sum_ring += s;
                t.count_ring += 1;
            }
        }
    }
    t
}

/// Per-map state of the fast path: row prefix sums of S₂ and the M_c spans.
#[derive(Clone, Debug)]
pub struct LikelihoodContext {
    width: u32,
    height: u32,
    kernel: usize,
    /// `height × (width + 1)` prefix sums (f64).
    prefix: Vec<f64>,
    fov: Vec<(i32, i32)>,
}

impl LikelihoodContext {
    /// Builds prefix sums for `map` and M_c from `camera` (which must match the map's size).
    pub fn new(map: &ConfidenceMap, camera: &Camera, kernel: usize) -> Result<Self> {
        if camera.width != map.width || camera.height != map.height {
            return Err(Error::Shape(format!(
                "confidence map is {}×{} but the likelihood camera is {}×{}",
                map.width, map.height, camera.width, camera.height
            )));
        }
        if kernel.is_multiple_of(2) {
            return Err(Error::Invalid(format!(
                "likelihood kernel size must be odd and ≥ 1, got {kernel}"
            )));
        }
        let w = map.width as usize;
        let mut prefix = vec![0.0; map.height as usize * (w + 1)];
        for y in 0..map.height as usize {
            let mut acc = 0.0;
            for x in 0..w {
                acc += map.data[y * w + x] as f64;
                prefix[y * (w + 1) + x + 1] = acc;
            }
        }
        Ok(Self {
            width: map.width,
            height: map.height,
            kernel,
            prefix,
            fov: camera.fov_spans(),
        })
    }

    /// The structuring-element size k.
    pub fn kernel(&self) -> usize {
        self.kernel
    }

    /// M_c's row spans.
    pub fn fov_spans(&self) -> &[(i32, i32)] {
        &self.fov
    }

    fn row_sum(&self, y: usize, s: i32, e: i32) -> f64 {
        let base = y * (self.width as usize + 1);
        self.prefix[base + e as usize] - self.prefix[base + s as usize]
    }

    /// eq. (4)'s sums for a silhouette given as raw (unclipped) row spans.
    pub fn terms(&self, raw: &RowSpans) -> LikelihoodTerms {
        self.terms_in(raw, &mut TermsScratch::default())
    }

    /// [`LikelihoodContext::terms`] with its per-row arrays in `scratch` (reused across
    /// particles, so scoring allocates nothing).
    pub fn terms_in(&self, raw: &RowSpans, scratch: &mut TermsScratch) -> LikelihoodTerms {
        self.rows_terms(0, &raw.spans, scratch)
    }

    /// eq. (4)'s sums for a silhouette given as a raw (unclipped) [`SpanBand`].
    pub fn band_terms_in(&self, band: &SpanBand, scratch: &mut TermsScratch) -> LikelihoodTerms {
        self.rows_terms(band.first, &band.spans, scratch)
    }

    /// eq. (4)'s sums for raw spans of the rows from `band_first` on, every other row empty.
    fn rows_terms(
        &self,
        band_first: usize,
        raw: &[(i32, i32)],
        scratch: &mut TermsScratch,
    ) -> LikelihoodTerms {
        let h = self.height as usize;
        let w = self.width as i32;
        let r = self.kernel / 2;
        let mut t = LikelihoodTerms::default();
        let TermsScratch {
            ms,
            me,
            prefix,
            suffix,
        } = scratch;
        ms.resize(h, i32::MAX);
        me.resize(h, i32::MIN);
        let raw = &raw[..raw.len().min(h.saturating_sub(band_first))];
        // M = raw ∩ M_c; empty rows get (i32::MAX, i32::MIN) so min/max ignore them. Only the
        // band and 2r rows on either side are ever read (the ring's rows and their windows).
        let (lo, hi) = (
            band_first.saturating_sub(2 * r),
            (band_first + raw.len() + 2 * r).min(h),
        );
        ms[lo..hi].fill(i32::MAX);
        me[lo..hi].fill(i32::MIN);
        let mut first = usize::MAX;
        let mut last = 0;
        for (y, (&(a, b), &(c, d))) in (band_first..).zip(raw.iter().zip(&self.fov[band_first..])) {
            let (s, e) = (a.max(c), b.min(d));
            if e > s {
                ms[y] = s;
                me[y] = e;
                first = first.min(y);
                last = y;
                t.sum_in += self.row_sum(y, s, e);
                t.count_in += (e - s) as u64;
            }
        }
        if first == usize::MAX {
            return t;
        }
        if !widened_runs_chain(&ms[first..=last], &me[first..=last], r as i32) {
            let (y0, y1) = (first.saturating_sub(r), (last + r).min(h - 1));
            for y in y0..=y1 {
                let (sum, cnt) = self.ring_row_by_scan(y, ms, me);
                t.sum_ring += sum;
                t.count_ring += cnt;
            }
            return t;
        }
        let fov = &self.fov;
        window_extents(ms, me, first, last, r, [prefix, suffix], |y, ds, de| {
            if de <= ds {
                return;
            }
            let (fs, fe) = fov[y];
            let s = (ds - r as i32).max(0).max(fs);
            let e = (de + r as i32).min(w).min(fe);
            if e <= s {
                return;
            }
            let mut sum = self.row_sum(y, s, e);
            let mut cnt = (e - s) as u64;
            if me[y] > ms[y] {
                sum -= self.row_sum(y, ms[y], me[y]);
                cnt -= (me[y] - ms[y]) as u64;
            }
            t.sum_ring += sum;
            t.count_ring += cnt;
        });
        t
    }

    /// The ring's sums on row `y`, pixel by pixel: the pixels of M_c within ⌊k/2⌋ (Chebyshev)
    /// of a span of M (`ms`, `me` per row; empty rows have `me ≤ ms`), less M's own span.
    fn ring_row_by_scan(&self, y: usize, ms: &[i32], me: &[i32]) -> (f64, u64) {
        let r = (self.kernel / 2) as i32;
        let window = y.saturating_sub(self.kernel / 2)..(y + self.kernel / 2 + 1).min(ms.len());
        let (fs, fe) = self.fov[y];
        let (mut sum, mut cnt) = (0.0, 0);
        let mut run_start = None;
        for x in fs.max(0)..=fe.min(self.width as i32) {
            let member = x < fe.min(self.width as i32)
                && !(ms[y] <= x && x < me[y])
                && window
                    .clone()
                    .any(|v| me[v] > ms[v] && ms[v] - r <= x && x < me[v] + r);
            match (member, run_start) {
                (true, None) => run_start = Some(x),
                (false, Some(s)) => {
                    sum += self.row_sum(y, s, x);
                    cnt += (x - s) as u64;
                    run_start = None;
                }
                _ => {}
            }
        }
        (sum, cnt)
    }
}

/// Whether the spans of a run of rows (`me ≤ ms` marks an empty row), each widened by `r` on
/// both sides, overlap or touch for every two consecutive non-empty rows at most 2r apart: then
/// the union of the widened spans in any window of 2r + 1 rows is one interval, their hull.
pub(crate) fn widened_runs_chain(ms: &[i32], me: &[i32], r: i32) -> bool {
    let mut prev: Option<(usize, i32, i32)> = None;
    for (y, (&s, &e)) in ms.iter().zip(me).enumerate() {
        if e <= s {
            continue;
        }
        if let Some((py, ps, pe)) = prev {
            if y - py <= 2 * r as usize && s.max(ps) - e.min(pe) > 2 * r {
                return false;
            }
        }
        prev = Some((y, s, e));
    }
    true
}

/// Reusable per-row arrays of [`LikelihoodContext::terms_in`].
#[derive(Clone, Debug, Default)]
pub struct TermsScratch {
    ms: Vec<i32>,
    me: Vec<i32>,
    prefix: Vec<(i32, i32)>,
    suffix: Vec<(i32, i32)>,
}

/// For each row y = first − r … last + r (clipped to the image), in order, calls
/// `emit(y, start, end)` with the smallest start and the largest end of M's spans (`ms`, `me`;
/// empty rows `(i32::MAX, i32::MIN)`) over the rows [y − r, y + r]. `prefix` and `suffix` are
/// the running extremes' buffers.
///
/// M is convex, so its starts usually fall then rise with y and its ends rise then fall; then
/// the window's extreme is at the window's point nearest the overall extreme, O(1) a row. When
/// the rows say otherwise (pixel-centre sampling of a thin sliver can leave empty rows), the
/// van Herk–Gil-Werman running min / max is used.
fn window_extents(
    ms: &[i32],
    me: &[i32],
    first: usize,
    last: usize,
    r: usize,
    [prefix, suffix]: [&mut Vec<(i32, i32)>; 2],
    mut emit: impl FnMut(usize, i32, i32),
) {
    let h = ms.len();
    let (y0, y1) = (first.saturating_sub(r), (last + r).min(h - 1));
    let starts = &ms[first..=last];
    let ends = &me[first..=last];
    if let (Some(low), Some(high)) = (valley(starts, |a, b| a <= b), valley(ends, |a, b| a >= b)) {
        for y in y0..=y1 {
            let lo = y.saturating_sub(r).max(first) - first;
            let hi = (y + r).min(last) - first;
            emit(y, starts[low.clamp(lo, hi)], ends[high.clamp(lo, hi)]);
        }
        return;
    }
    // Padded index i ↦ row y0 − r + i; blocks of k rows, prefix and suffix extremes.
    let k = 2 * r + 1;
    let len = y1 - y0 + 1 + 2 * r;
    let row = |i: usize| {
        let y = (y0 + i) as isize - r as isize;
        if y < 0 || y as usize >= h {
            (i32::MAX, i32::MIN)
        } else {
            (ms[y as usize], me[y as usize])
        }
    };
    let join = |(s, e): (i32, i32), (t, f): (i32, i32)| (s.min(t), e.max(f));
    prefix.clear();
    for i in 0..len {
        let v = row(i);
        prefix.push(if i % k == 0 {
            v
        } else {
            join(prefix[i - 1], v)
        });
    }
    suffix.clear();
    suffix.resize(len, (i32::MAX, i32::MIN));
    for i in (0..len).rev() {
        let v = row(i);
        suffix[i] = if i % k == k - 1 || i == len - 1 {
            v
        } else {
            join(suffix[i + 1], v)
        };
    }
    for i in 0..=y1 - y0 {
        let (s, e) = join(suffix[i], prefix[i + 2 * r]);
        emit(y0 + i, s, e);
    }
}

/// The index of the first extreme of `v` (`better(a, b)`: a is at least as extreme as b) when
/// `v` moves towards it and then away from it, never back; `None` otherwise.
fn valley(v: &[i32], better: impl Fn(i32, i32) -> bool) -> Option<usize> {
    let mut at = 0;
    for (i, &x) in v.iter().enumerate() {
        if better(x, v[at]) && x != v[at] {
            at = i;
        }
    }
    let towards = v[..=at].windows(2).all(|p| better(p[1], p[0]));
    let away = v[at..].windows(2).all(|p| better(p[0], p[1]));
    (towards && away).then_some(at)
}

/// One frame's particle-scoring problem: the instrument at the kinematic pose, the camera
/// scaled to the confidence map, and the map's fast-path context.
pub struct ParticleScene {
    /// Camera at the map's resolution.
    pub camera: Camera,
    /// Instrument profile rings in the camera frame at the kinematic pose.
    pub posed: PosedInstrument,
    /// Prefix sums and M_c spans.
    pub context: LikelihoodContext,
    /// The projected ring points' hull at the kinematic pose: the hint for every particle's.
    hull_hint: HullHint,
}

/// Per-thread buffers of [`ParticleScene::likelihoods`].
struct ParticleScratch {
    outline: SilhouetteScratch,
    spans: SpanBand,
    terms: TermsScratch,
}

impl ParticleScene {
    /// Builds the scene; `camera` must already be scaled to the map's size.
    pub fn new(
        camera: Camera,
        posed: PosedInstrument,
        map: &ConfidenceMap,
        kernel: usize,
    ) -> Result<Self> {
        let context = LikelihoodContext::new(map, &camera, kernel)?;
        let hull_hint = posed.hull_hint(&camera, DVec3::ZERO);
        Ok(Self {
            camera,
            posed,
            context,
            hull_hint,
        })
    }

    /// The raw silhouette spans of the instrument shifted by `offset`.
    pub fn spans(&self, offset: DVec3) -> RowSpans {
        let s = self.posed.silhouette(&self.camera, offset);
        RowSpans::from_convex_polygon(&s.polygon, self.camera.width, self.camera.height)
    }

    /// Fast-path eq. (4) for every offset (rayon over particles; no allocation per particle).
    pub fn likelihoods(&self, offsets: &[DVec3]) -> Vec<f64> {
        let (w, h) = (self.camera.width, self.camera.height);
        offsets
            .par_iter()
            .map_init(
                || ParticleScratch {
                    outline: SilhouetteScratch::default(),
                    spans: SpanBand::default(),
                    terms: TermsScratch::default(),
                },
                |s, &e| {
                    let outline = self.posed.outline_into(
                        &self.camera,
                        e,
                        Some(&self.hull_hint),
                        &mut s.outline,
                    );
                    s.spans.fill_convex_polygon(outline.polygon, w, h);
                    self.context
                        .band_terms_in(&s.spans, &mut s.terms)
                        .likelihood()
                },
            )
            .collect()
    }

    /// Literal eq. (4) for every offset (the reference; slow).
    pub fn likelihoods_literal(&self, map: &ConfidenceMap, offsets: &[DVec3]) -> Vec<f64> {
        let k = self.context.kernel;
        offsets
            .par_iter()
            .map(|&e| {
                let s = self.posed.silhouette(&self.camera, e);
                literal_terms(&s.polygon, &self.camera, map, k).likelihood()
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::DVec2;

    /// A thin sliver whose two non-empty rows lie 10 px apart in x (found by the eq. (4)
    /// property test): with κ = 3 their dilations do not meet, so the hull of the rows' spans
    /// would count 2 ring pixels too many; the fast path scans and matches the definition.
    #[test]
    fn sliver_with_far_apart_rows_matches_the_literal_terms() {
        let sliver = [
            DVec2::new(1.75, -2.0),
            DVec2::new(13.840394961775674, 2.5),
            DVec2::new(26.099353716870397, 7.531097654403027),
        ];
        let cam = Camera::pinhole(13, 4, 10.0, 10.0, 6.5, 2.0);
        let data: Vec<f32> = (0..13 * 4).map(|i| (i % 5) as f32 / 4.0).collect();
        let map = ConfidenceMap::new(13, 4, &data, "m").unwrap();
        let spans = RowSpans::from_convex_polygon(&sliver, 13, 4);
        let rows: Vec<(i32, i32)> = spans
            .spans
            .iter()
            .copied()
            .filter(|&(s, e)| e > s)
            .collect();
        assert_eq!(rows.len(), 2, "{:?}", spans.spans);
        assert!(rows[1].0 - rows[0].1 > 2, "rows not far apart: {rows:?}");
        let fast = LikelihoodContext::new(&map, &cam, 3).unwrap().terms(&spans);
        let literal = literal_terms(&sliver, &cam, &map, 3);
        assert_eq!(
            (fast.count_in, fast.count_ring),
            (literal.count_in, literal.count_ring)
        );
        assert!((fast.sum_ring - literal.sum_ring).abs() < 1e-9);
        assert!((fast.likelihood() - literal.likelihood()).abs() < 1e-9);
    }

    #[test]
    fn widened_runs_chain_needs_nearby_rows_to_meet() {
        let empty = (i32::MAX, i32::MIN);
        let (a, b) = ((0, 2), (7, 9));
        let chain = |rows: &[(i32, i32)], r| {
            let (ms, me): (Vec<i32>, Vec<i32>) = rows.iter().copied().unzip();
            widened_runs_chain(&ms, &me, r)
        };
        assert!(!chain(&[a, b], 2), "gap 5 > 2r = 4");
        assert!(chain(&[a, b], 3), "widened by 3 they touch");
        assert!(
            chain(&[a, empty, empty, empty, empty, b], 2),
            "5 rows apart: never one window"
        );
        assert!(!chain(&[a, empty, empty, empty, b], 2));
    }

    #[test]
    fn edge_cases_empty_silhouette_and_empty_ring() {
        let cam = Camera::pinhole(21, 17, 20.0, 20.0, 10.0, 8.0);
        let ones = vec![0.8f32; 21 * 17];
        let map = ConfidenceMap::new(21, 17, &ones, "m").unwrap();
        let ctx = LikelihoodContext::new(&map, &cam, 25).unwrap();
        // Empty silhouette → 0.
        let t = ctx.terms(&RowSpans::empty(21, 17));
        assert_eq!(t.count_in, 0);
        assert_eq!(t.likelihood(), 0.0);
        // Silhouette covering the whole map → empty ring → mean inside.
        let all = [
            DVec2::new(-5.0, -5.0),
            DVec2::new(30.0, -5.0),
            DVec2::new(30.0, 30.0),
            DVec2::new(-5.0, 30.0),
        ];
        let t = ctx.terms(&RowSpans::from_convex_polygon(&all, 21, 17));
        assert_eq!((t.count_in, t.count_ring), (21 * 17, 0));
        assert!((t.likelihood() - 0.8).abs() < 1e-6);
        let lit = literal_terms(&all, &cam, &map, 25);
        assert_eq!(lit, t);
        // A perfect match scores 1: foreground exactly under the silhouette, zero around.
        let sq = [
            DVec2::new(7.5, 5.5),
            DVec2::new(12.5, 5.5),
            DVec2::new(12.5, 10.5),
            DVec2::new(7.5, 10.5),
        ];
        let spans = RowSpans::from_convex_polygon(&sq, 21, 17);
        let m = spans.to_mask();
        let data: Vec<f32> = m.data.iter().map(|&v| v as f32).collect();
        let map = ConfidenceMap::new(21, 17, &data, "m").unwrap();
        let ctx = LikelihoodContext::new(&map, &cam, 5).unwrap();
        assert!((ctx.terms(&spans).likelihood() - 1.0).abs() < 1e-12);
    }

    #[test]
    fn wrong_map_size_is_an_error() {
        let cam = Camera::pinhole(20, 10, 20.0, 20.0, 10.0, 5.0);
        assert!(ConfidenceMap::new(20, 10, &[0.0; 199], "frame 7")
            .unwrap_err()
            .to_string()
            .contains("frame 7"));
        let d = vec![0.0; 100];
        let map = ConfidenceMap::new(10, 10, &d, "m").unwrap();
        assert!(LikelihoodContext::new(&map, &cam, 25).is_err());
        assert!(LikelihoodContext::new(
            &ConfidenceMap::new(20, 5, &d, "m").unwrap(),
            &Camera::pinhole(20, 5, 1.0, 1.0, 0.0, 0.0),
            4
        )
        .is_err());
        let t = crate::Tensor::zeros([1, 2, 12, 20]);
        assert!(ConfidenceMap::from_cnn_output(&t, 20, 10, "cnn frame 3")
            .unwrap_err()
            .to_string()
            .contains("[1, 2, 10, 20]"));
    }
}
