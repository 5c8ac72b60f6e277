//! Stride phases of image planes. A window with stride `s` reads every `s`-th pixel of a row;
//! split each `h×w` plane into its `s×s` phases (the pixels `(yy·s + ry, xx·s + rx)` for each
//! `(ry, rx)`) and every tap of the window reads one phase with stride 1, so the im2col rows of
//! a strided conv become contiguous copies, and the scatter of a strided transposed conv
//! contiguous adds (strided gathers and scatters stay scalar).

/// Planes of `c` channels split into stride phases: the `hh×ww` plane of phase `(ry, rx)` and
/// channel `ci` starts at `((ry·s + rx)·c + ci)·hh·ww`, zero where the phase runs past the
/// edge of the original plane. With `s = 1` the planes are used as they are.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Phases<'a> {
    data: &'a [f32],
    /// Channels.
    pub c: usize,
    /// Rows of one phase plane (`⌈h / s⌉`).
    pub hh: usize,
    /// Columns of one phase plane (`⌈w / s⌉`).
    pub ww: usize,
    /// The stride the planes are split by.
    pub s: usize,
}

impl<'a> Phases<'a> {
    /// `c` planes of `h×w` read as they are (stride 1, nothing copied).
    pub fn whole(x: &'a [f32], c: usize, h: usize, w: usize) -> Self {
        debug_assert!(x.len() >= c * h * w);
        Self {
            data: x,
            c,
            hh: h,
            ww: w,
            s: 1,
        }
    }

    /// `c` planes of `h×w` as [`split`] left them in `data` (split by `s`).
    pub fn from_split(data: &'a [f32], c: usize, (h, w): (usize, usize), s: usize) -> Self {
        debug_assert!(data.len() >= split_len(c, h, w, s));
        Self {
            data,
            c,
            hh: h.div_ceil(s),
            ww: w.div_ceil(s),
            s,
        }
    }

    /// The plane of phase `(ry, rx)` of channel `ci`.
    pub fn plane(&self, ry: usize, rx: usize, ci: usize) -> &'a [f32] {
        let len = self.hh * self.ww;
        &self.data[((ry * self.s + rx) * self.c + ci) * len..][..len]
    }
}

/// Floats of `c` planes of `h×w` split by stride `s`.
pub(crate) fn split_len(c: usize, h: usize, w: usize, s: usize) -> usize {
    s * s * c * h.div_ceil(s) * w.div_ceil(s)
}

/// Splits `c` planes of `h×w` (`x`) into their stride-`s` phases, written into
/// `out[..split_len(c, h, w, s)]`. Each source row is read once and dealt out to the `s`
/// phases of its row parity (stride 2: one de-interleaving pass the compiler vectorises).
pub(crate) fn split<'a>(
    x: &[f32],
    c: usize,
    (h, w): (usize, usize),
    s: usize,
    out: &'a mut [f32],
) -> Phases<'a> {
    let (hh, ww) = (h.div_ceil(s), w.div_ceil(s));
    let len = hh * ww;
    let out = &mut out[..split_len(c, h, w, s)];
    // Rows `yy` of phase row `ry` with `yy·s + ry ≥ h` lie past the bottom edge: zero.
    for ry in 0..s {
        for yy in (0..hh).filter(|yy| yy * s + ry >= h) {
            for rx in 0..s {
                for ci in 0..c {
                    out[((ry * s + rx) * c + ci) * len + yy * ww..][..ww].fill(0.0);
                }
            }
        }
    }
    for ci in 0..c {
        for y in 0..h {
            let (yy, ry) = (y / s, y % s);
            let src = &x[(ci * h + y) * w..][..w];
            let row = |rx: usize| ((ry * s + rx) * c + ci) * len + yy * ww;
            if s == 2 {
                // Phase 1's rows all come after phase 0's: split there for two rows at once.
                let (first, second) = out.split_at_mut(row(1));
                let even = &mut first[row(0)..][..ww];
                let odd = &mut second[..ww];
                for ((e, o), pair) in even.iter_mut().zip(odd.iter_mut()).zip(src.chunks_exact(2)) {
                    *e = pair[0];
                    *o = pair[1];
                }
                if w % 2 == 1 {
                    even[ww - 1] = src[w - 1];
                    odd[ww - 1] = 0.0;
                }
                continue;
            }
            for rx in 0..s {
                let dst = &mut out[row(rx)..][..ww];
                let cols = (w - rx.min(w)).div_ceil(s);
                for (d, v) in dst[..cols]
                    .iter_mut()
                    .zip(src[rx.min(w)..].iter().step_by(s))
                {
                    *d = *v;
                }
                dst[cols..].fill(0.0);
            }
        }
    }
    Phases {
        data: out,
        c,
        hh,
        ww,
        s,
    }
}

/// Where tap offset `t` (a tap's `k·dilation − pad`) lands under stride `s`: the phase `t mod s`
/// and the shift `⌊t / s⌋` in phase-plane pixels.
#[inline]
pub(crate) fn tap_phase(t: isize, s: usize) -> (usize, isize) {
    (t.rem_euclid(s as isize) as usize, t.div_euclid(s as isize))
}

/// The `[lo, hi)` positions `o < n` whose shifted position `o + shift` lies in `[0, len)`.
#[inline]
pub(crate) fn shifted_range(n: usize, len: usize, shift: isize) -> (usize, usize) {
    let lo = (-shift).max(0) as usize;
    let hi = (len as isize - shift).clamp(0, n as isize) as usize;
    (lo.min(hi), hi)
}

/// Reassembles one `oh×ow` plane from its `s×s` phase planes (`phase(ry, rx)`, each
/// `⌈oh / s⌉ × ⌈ow / s⌉`) into `dst`: the inverse of [`split`] for one channel.
pub(crate) fn merge_plane<'p>(
    phase: impl Fn(usize, usize) -> &'p [f32],
    s: usize,
    (oh, ow): (usize, usize),
    dst: &mut [f32],
) {
    let ww = ow.div_ceil(s);
    for (y, row) in dst[..oh * ow].chunks_exact_mut(ow).enumerate() {
        let (yy, ry) = (y / s, y % s);
        for rx in 0..s.min(ow) {
            let src = &phase(ry, rx)[yy * ww..][..ww];
            for (d, v) in row[rx..].iter_mut().step_by(s).zip(src) {
                *d = *v;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tensor::Tensor;

    /// Split planes hold pixel `(yy·s + ry, xx·s + rx)` (zero past the edge), and merging the
    /// phases gives the planes back, on odd sizes and strides 1–3.
    #[test]
    fn split_then_merge_round_trips() {
        for (c, h, w, s) in [
            (3, 7, 9, 2),
            (2, 5, 4, 3),
            (1, 6, 6, 2),
            (2, 3, 5, 1),
            (2, 1, 1, 2),
            (1, 4, 35, 2),
        ] {
            let x = Tensor::random([1, c, h, w], 5, -1.0, 1.0).into_data();
            let mut buf = vec![f32::NAN; split_len(c, h, w, s)];
            let ph = split(&x, c, (h, w), s, &mut buf);
            for ci in 0..c {
                for ry in 0..s {
                    for rx in 0..s {
                        let plane = ph.plane(ry, rx, ci);
                        for yy in 0..ph.hh {
                            for xx in 0..ph.ww {
                                let (y, xc) = (yy * s + ry, xx * s + rx);
                                let want = if y < h && xc < w {
                                    x[(ci * h + y) * w + xc]
                                } else {
                                    0.0
                                };
                                assert_eq!(plane[yy * ph.ww + xx], want, "{c} {h} {w} {s}");
                            }
                        }
                    }
                }
                let mut back = vec![f32::NAN; h * w];
                merge_plane(|ry, rx| ph.plane(ry, rx, ci), s, (h, w), &mut back);
                assert_eq!(back, x[ci * h * w..][..h * w], "{c} {h} {w} {s}");
            }
        }
    }

    /// `o + shift ∈ [0, len)` exactly on the returned range.
    #[test]
    fn shifted_range_is_exact() {
        for n in 0..6 {
            for len in 0..6 {
                for shift in -7..7 {
                    let (lo, hi) = shifted_range(n, len, shift);
                    for o in 0..n {
                        let inside = (0..len as isize).contains(&(o as isize + shift));
                        assert_eq!(inside, (lo..hi).contains(&o), "{n} {len} {shift}");
                    }
                }
            }
        }
    }
}
