//! Template-matching fusion baseline ([21] as compared in seed 000 §VI.E): the projected prior
//! mask is corrected in translation and scale by maximising its normalised cross-correlation
//! (NCC) with the CNN confidence map, computed in the frequency domain (rustfft).
//!
//! For every scale s of a geometric ladder the silhouette polygon is scaled about its vertex mean,
//! rasterised, clipped by M_c, and cut to its bounding box grown by `margin` pixels (so the
//! template contains background around the instrument). The zero-mean template T′ is
//! cross-correlated with S₂ by FFT over a zero-padded map; for each placement the NCC is
//! Σ T′ S / (‖T′‖ · sqrt(Σ_w S² − (Σ_w S)² / n)) with window sums from integral images. The
//! best (scale, shift) within ±`max_shift` pixels wins.

use super::likelihood::ConfidenceMap;
use crate::geometry::{Camera, RowSpans};
use glam::DVec2;
use rustfft::num_complex::Complex;
use rustfft::FftPlanner;
use serde::Serialize;

/// Search settings.
#[derive(Clone, Debug, PartialEq)]
pub struct TemplateMatcher {
    /// Candidate scales.
    pub scales: Vec<f64>,
    /// Largest translation searched, in map pixels, per axis.
    pub max_shift: i32,
    /// Background margin around the template's bounding box (map pixels).
    pub margin: i32,
}

impl Default for TemplateMatcher {
    /// 9 scales from 0.8 to 1.25 (geometric), ±20 px, 12 px margin (half of κ).
    fn default() -> Self {
        let scales = (0..9)
            .map(|k| 0.8 * (1.25f64 / 0.8).powf(k as f64 / 8.0))
            .collect();
        Self {
            scales,
            max_shift: 20,
            margin: 12,
        }
    }
}

/// The chosen correction.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct TemplateMatch {
    /// Shift x in map pixels.
    pub dx: i32,
    /// Shift y in map pixels.
    pub dy: i32,
    /// Scale about the polygon's vertex mean.
    pub scale: f64,
    /// NCC at the optimum, in [−1, 1].
    pub score: f64,
}

impl TemplateMatch {
    /// Applies the correction to a polygon at the map's resolution.
    pub fn apply(&self, poly: &[DVec2]) -> Vec<DVec2> {
        let c = vertex_mean(poly);
        let d = DVec2::new(self.dx as f64, self.dy as f64);
        poly.iter().map(|p| c + (*p - c) * self.scale + d).collect()
    }
}

fn vertex_mean(poly: &[DVec2]) -> DVec2 {
    poly.iter().copied().sum::<DVec2>() / poly.len().max(1) as f64
}

fn fft2(
    data: &mut [Complex<f64>],
    w: usize,
    h: usize,
    inverse: bool,
    planner: &mut FftPlanner<f64>,
) {
    let row = if inverse {
        planner.plan_fft_inverse(w)
    } else {
        planner.plan_fft_forward(w)
    };
    for r in data.chunks_mut(w) {
        row.process(r);
    }
    let col = if inverse {
        planner.plan_fft_inverse(h)
    } else {
        planner.plan_fft_forward(h)
    };
    let mut buf = vec![Complex::new(0.0, 0.0); h];
    for x in 0..w {
        for y in 0..h {
            buf[y] = data[y * w + x];
        }
        col.process(&mut buf);
        for y in 0..h {
            data[y * w + x] = buf[y];
        }
    }
}

impl TemplateMatcher {
    /// Finds the best correction of `polygon` (the prior silhouette at the map's resolution,
    /// `camera` = the map-resolution camera for M_c). `None` when no scale gives a non-empty
    /// template (the prior is out of view).
    pub fn find(
        &self,
        polygon: &[DVec2],
        camera: &Camera,
        map: &ConfidenceMap,
    ) -> Option<TemplateMatch> {
        let (w, h) = (map.width as i64, map.height as i64);
        let fov = camera.fov_spans();
        // Templates: (scale, x0, y0, tw, th, zero-mean values, norm).
        let mut temps = Vec::new();
        for &s in &self.scales {
            let poly = TemplateMatch {
                dx: 0,
                dy: 0,
                scale: s,
                score: 0.0,
            }
            .apply(polygon);
            let spans = RowSpans::from_convex_polygon(&poly, map.width, map.height).intersect(&fov);
            let rows: Vec<usize> = (0..spans.spans.len())
                .filter(|&y| spans.spans[y].1 > spans.spans[y].0)
                .collect();
            let (Some(&r0), Some(&r1)) = (rows.first(), rows.last()) else {
                continue;
            };
            let c0 = rows.iter().map(|&y| spans.spans[y].0).min().unwrap() as i64;
            let c1 = rows.iter().map(|&y| spans.spans[y].1).max().unwrap() as i64;
            let m = self.margin as i64;
            let (x0, y0) = (c0 - m, r0 as i64 - m);
            let (tw, th) = (
                (c1 - c0 + 2 * m) as usize,
                (r1 as i64 - r0 as i64 + 1 + 2 * m) as usize,
            );
            let mut t = vec![0.0f64; tw * th];
            for &y in &rows {
                let (a, b) = spans.spans[y];
                for x in a..b {
                    t[(y as i64 - y0) as usize * tw + (x as i64 - x0) as usize] = 1.0;
                }
            }
            let mean = t.iter().sum::<f64>() / t.len() as f64;
            t.iter_mut().for_each(|v| *v -= mean);
            let norm = t.iter().map(|v| v * v).sum::<f64>().sqrt();
            if norm > 0.0 {
                temps.push((s, x0, y0, tw, th, t, norm));
            }
        }
        if temps.is_empty() {
            return None;
        }
        let max_tw = temps.iter().map(|t| t.3).max().unwrap();
        let max_th = temps.iter().map(|t| t.4).max().unwrap();
        let (pw, ph) = (w as usize + max_tw, h as usize + max_th);
        let mut planner = FftPlanner::new();
        let mut fs = vec![Complex::new(0.0, 0.0); pw * ph];
        for y in 0..h as usize {
            for x in 0..w as usize {
                fs[y * pw + x].re = map.data[y * w as usize + x] as f64;
            }
        }
        fft2(&mut fs, pw, ph, false, &mut planner);
        // Integral images of S and S² (zero outside the map).
        let iw = w as usize + 1;
        let mut i1 = vec![0.0f64; iw * (h as usize + 1)];
        let mut i2 = i1.clone();
        for y in 0..h as usize {
            for x in 0..w as usize {
                let s = map.data[y * w as usize + x] as f64;
                i1[(y + 1) * iw + x + 1] =
                    s + i1[y * iw + x + 1] + i1[(y + 1) * iw + x] - i1[y * iw + x];
                i2[(y + 1) * iw + x + 1] =
                    s * s + i2[y * iw + x + 1] + i2[(y + 1) * iw + x] - i2[y * iw + x];
            }
        }
        let rect = |ii: &[f64], x0: i64, y0: i64, x1: i64, y1: i64| -> f64 {
            let (x0, x1) = (x0.clamp(0, w) as usize, x1.clamp(0, w) as usize);
            let (y0, y1) = (y0.clamp(0, h) as usize, y1.clamp(0, h) as usize);
            if x1 <= x0 || y1 <= y0 {
                return 0.0;
            }
            ii[y1 * iw + x1] - ii[y0 * iw + x1] - ii[y1 * iw + x0] + ii[y0 * iw + x0]
        };
        let mut best: Option<TemplateMatch> = None;
        for (s, x0, y0, tw, th, t, norm) in &temps {
            let mut ft = vec![Complex::new(0.0, 0.0); pw * ph];
            for y in 0..*th {
                for x in 0..*tw {
                    ft[y * pw + x].re = t[y * tw + x];
                }
            }
            fft2(&mut ft, pw, ph, false, &mut planner);
            for (a, b) in ft.iter_mut().zip(&fs) {
                *a = *b * a.conj();
            }
            fft2(&mut ft, pw, ph, true, &mut planner);
            let scale = 1.0 / (pw * ph) as f64;
            let n = (tw * th) as f64;
            for dy in -self.max_shift..=self.max_shift {
                for dx in -self.max_shift..=self.max_shift {
                    let (u, v) = (x0 + dx as i64, y0 + dy as i64);
                    if u + (*tw as i64) <= 0 || v + (*th as i64) <= 0 || u >= w || v >= h {
                        continue;
                    }
                    let c = ft[(v.rem_euclid(ph as i64) as usize) * pw
                        + u.rem_euclid(pw as i64) as usize]
                        .re
                        * scale;
                    let s1 = rect(&i1, u, v, u + *tw as i64, v + *th as i64);
                    let s2 = rect(&i2, u, v, u + *tw as i64, v + *th as i64);
                    let var = s2 - s1 * s1 / n;
                    let ncc = if var > 1e-12 {
                        c / (norm * var.sqrt())
                    } else {
                        0.0
                    };
                    // Prefer the smaller correction on ties (deterministic).
                    let better = match &best {
                        None => true,
                        Some(b) => ncc > b.score + 1e-12,
                    };
                    if better {
                        best = Some(TemplateMatch {
                            dx,
                            dy,
                            scale: *s,
                            score: ncc,
                        });
                    }
                }
            }
        }
        best
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn recovers_shift_and_scale_of_a_blob() {
        let cam = Camera::pinhole(81, 61, 80.0, 80.0, 40.0, 30.0);
        // Ground-truth foreground: a rectangle; prior: the same shape, shifted and shrunk.
        let truth: Vec<DVec2> = [(30.0, 20.0), (58.0, 20.0), (58.0, 34.0), (30.0, 34.0)]
            .iter()
            .map(|&(x, y)| DVec2::new(x, y))
            .collect();
        let m = RowSpans::from_convex_polygon(&truth, 81, 61).to_mask();
        let data: Vec<f32> = m.data.iter().map(|&v| v as f32).collect();
        let map = ConfidenceMap::new(81, 61, &data, "m").unwrap();
        let c = vertex_mean(&truth);
        let prior: Vec<DVec2> = truth
            .iter()
            .map(|p| c + (*p - c) / 1.25 + DVec2::new(-6.0, 4.0))
            .collect();
        let tm = TemplateMatcher::default().find(&prior, &cam, &map).unwrap();
        assert_eq!((tm.dx, tm.dy), (6, -4), "{tm:?}");
        assert!((tm.scale - 1.25).abs() < 1e-9 && tm.score > 0.95, "{tm:?}");
        let fixed = RowSpans::from_convex_polygon(&tm.apply(&prior), 81, 61).to_mask();
        let diff = fixed
            .data
            .iter()
            .zip(&m.data)
            .filter(|(a, b)| a != b)
            .count();
        assert!(diff < 40, "{diff} pixels differ");
        // Out-of-view prior → None.
        let far: Vec<DVec2> = truth.iter().map(|p| *p + DVec2::new(500.0, 0.0)).collect();
        assert!(TemplateMatcher::default().find(&far, &cam, &map).is_none());
    }
}
