//! ORB-like features (seed 001 §3.4.2): Harris corners on an image pyramid with sub-pixel
//! refinement, spread over a grid, intensity-centroid orientation and a rotated 256-bit BRIEF
//! descriptor; matching by Hamming distance with a mutual-nearest check and a ratio test.

use crate::align::preprocess::gaussian_blur;
use crate::align::raster::Plane;
use crate::error::{Error, Result};
use rand::{Rng, SeedableRng};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// Options of [`detect_and_describe`].
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct FeatureOptions {
    /// Keypoints kept per image (default 1500).
    pub max_keypoints: usize,
    /// Pyramid levels (default 3).
    pub levels: usize,
    /// Downscaling factor between levels (default 1.3).
    pub scale_factor: f64,
    /// Harris constant k (default 0.04).
    pub harris_k: f32,
    /// Corners weaker than this fraction of the level's strongest are dropped (default 1e-4).
    pub threshold_rel: f32,
    /// Keypoints are spread over `grid × grid` cells (default 8).
    pub grid: usize,
}

impl Default for FeatureOptions {
    fn default() -> Self {
        FeatureOptions {
            max_keypoints: 1500,
            levels: 3,
            scale_factor: 1.3,
            harris_k: 0.04,
            threshold_rel: 1e-4,
            grid: 8,
        }
    }
}

/// A keypoint in level-0 pixel coordinates.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Keypoint {
    /// x, pixels (sub-pixel).
    pub x: f64,
    /// y, pixels.
    pub y: f64,
    /// Pyramid level it was found on.
    pub level: usize,
    /// Harris response.
    pub response: f32,
    /// Orientation, radians.
    pub angle: f64,
}

/// A 256-bit binary descriptor.
pub type Descriptor = [u64; 4];

/// Keypoints with their descriptors (same order).
#[derive(Clone, Debug, Default)]
pub struct Features {
    /// Keypoints.
    pub keypoints: Vec<Keypoint>,
    /// Descriptors.
    pub descriptors: Vec<Descriptor>,
}

/// Radius of the descriptor/orientation patch at each level, pixels.
const PATCH_RADIUS: f64 = 13.0;
/// Distance of keypoints from the level's border, pixels.
const MARGIN: usize = 20;

/// The fixed BRIEF sampling pattern: 256 point pairs from a seeded isotropic Gaussian
/// (σ = patch/5, clipped to the patch radius), as ORB's learned pattern is not reproduced.
fn brief_pattern() -> &'static [(f64, f64, f64, f64); 256] {
    use std::sync::OnceLock;
    static PATTERN: OnceLock<[(f64, f64, f64, f64); 256]> = OnceLock::new();
    PATTERN.get_or_init(|| {
        let mut rng = rand::rngs::StdRng::seed_from_u64(0x0B51EF);
        let normal = rand_distr::Normal::new(0.0, 2.0 * PATCH_RADIUS / 5.0).expect("sigma");
        let mut draw = || loop {
            let (x, y): (f64, f64) = (rng.sample(normal), rng.sample(normal));
            if x.hypot(y) <= PATCH_RADIUS {
                return (x, y);
            }
        };
        let mut p = [(0.0, 0.0, 0.0, 0.0); 256];
        for v in p.iter_mut() {
            let (a, b) = (draw(), draw());
            *v = (a.0, a.1, b.0, b.1);
        }
        p
    })
}

/// Resamples `p` so that level pixel `i` lies at level-0 coordinate `i·f`.
pub(crate) fn downscale(p: &Plane, f: f64) -> Plane {
    let blurred = gaussian_blur(p, (0.5 * (f * f - 1.0)).sqrt() as f32);
    let (w, h) = (
        ((p.width - 1) as f64 / f).floor() as usize + 1,
        ((p.height - 1) as f64 / f).floor() as usize + 1,
    );
    let mut out = Plane::filled(w, h, 0.0);
    out.data.par_chunks_mut(w).enumerate().for_each(|(y, row)| {
        for (x, o) in row.iter_mut().enumerate() {
            *o = blurred.sample_clamped(x as f64 * f, y as f64 * f);
        }
    });
    out
}

/// Harris response `det(M) − k·tr(M)²` of the structure tensor M (Gaussian σ = 1.5).
fn harris(p: &Plane, k: f32) -> Plane {
    let (w, h) = (p.width, p.height);
    let s = gaussian_blur(p, 0.7);
    let mut ixx = Plane::filled(w, h, 0.0);
    let mut iyy = ixx.clone();
    let mut ixy = ixx.clone();
    for y in 1..h - 1 {
        for x in 1..w - 1 {
            let gx = 0.5 * (s.at(x + 1, y) - s.at(x - 1, y));
            let gy = 0.5 * (s.at(x, y + 1) - s.at(x, y - 1));
            let i = y * w + x;
            ixx.data[i] = gx * gx;
            iyy.data[i] = gy * gy;
            ixy.data[i] = gx * gy;
        }
    }
    let (a, b, c) = (
        gaussian_blur(&ixx, 1.5),
        gaussian_blur(&iyy, 1.5),
        gaussian_blur(&ixy, 1.5),
    );
    let data = (0..w * h)
        .map(|i| {
            let (xx, yy, xy) = (a.data[i], b.data[i], c.data[i]);
            xx * yy - xy * xy - k * (xx + yy) * (xx + yy)
        })
        .collect();
    Plane {
        width: w,
        height: h,
        data,
    }
}

/// Sub-pixel offset of a peak from three samples (parabola vertex), clamped to ±0.5.
fn parabola(l: f32, c: f32, r: f32) -> f64 {
    let d = l - 2.0 * c + r;
    if d.abs() < 1e-20 {
        0.0
    } else {
        ((0.5 * (l - r) / d) as f64).clamp(-0.5, 0.5)
    }
}

/// Detects Harris corners over the pyramid and describes them (see the module doc).
/// Errors on an image too small for the descriptor patch or a constant image.
pub fn detect_and_describe(img: &Plane, opts: &FeatureOptions) -> Result<Features> {
    img.check("features")?;
    if img.width < 2 * MARGIN + 8 || img.height < 2 * MARGIN + 8 {
        return Err(Error::Invalid(format!(
            "features: image {}x{} is smaller than the {}x{} minimum for the descriptor patch",
            img.width,
            img.height,
            2 * MARGIN + 8,
            2 * MARGIN + 8
        )));
    }
    let (lo, hi) = img.min_max();
    if hi - lo <= 1e-6 {
        return Err(Error::Invalid(format!(
            "features: image is constant (value {lo}): no corners"
        )));
    }
    if opts.levels == 0 || opts.scale_factor <= 1.0 || opts.max_keypoints == 0 || opts.grid == 0 {
        return Err(Error::Invalid(format!(
            "features: levels ({}) ≥ 1, scale_factor ({}) > 1, max_keypoints ({}) and grid ({}) ≥ 1 required",
            opts.levels, opts.scale_factor, opts.max_keypoints, opts.grid
        )));
    }
    let mut levels = vec![img.clone()];
    for l in 1..opts.levels {
        let prev = &levels[l - 1];
        if prev.width as f64 / opts.scale_factor < (2 * MARGIN + 8) as f64
            || prev.height as f64 / opts.scale_factor < (2 * MARGIN + 8) as f64
        {
            break;
        }
        levels.push(downscale(&levels[0], opts.scale_factor.powi(l as i32)));
    }
    let mut cands: Vec<Keypoint> = Vec::new();
    for (l, lev) in levels.iter().enumerate() {
        let f = opts.scale_factor.powi(l as i32);
        let r = harris(lev, opts.harris_k);
        let (_, rmax) = r.min_max();
        if rmax <= 0.0 {
            continue;
        }
        let thr = opts.threshold_rel * rmax;
        let (w, h) = (lev.width, lev.height);
        for y in MARGIN..h - MARGIN {
            for x in MARGIN..w - MARGIN {
                let v = r.at(x, y);
                if v <= thr {
                    continue;
                }
                let mut is_max = true;
                'n: for dy in -2i32..=2 {
                    for dx in -2i32..=2 {
                        if (dx, dy) == (0, 0) {
                            continue;
                        }
                        let u = r.at((x as i32 + dx) as usize, (y as i32 + dy) as usize);
                        if u > v || (u == v && (dy < 0 || (dy == 0 && dx < 0))) {
                            is_max = false;
                            break 'n;
                        }
                    }
                }
                if !is_max {
                    continue;
                }
                let ox = parabola(r.at(x - 1, y), v, r.at(x + 1, y));
                let oy = parabola(r.at(x, y - 1), v, r.at(x, y + 1));
                cands.push(Keypoint {
                    x: (x as f64 + ox) * f,
                    y: (y as f64 + oy) * f,
                    level: l,
                    response: v / rmax,
                    angle: 0.0,
                });
            }
        }
    }
    // spread: best per grid cell in rounds, then by response
    let g = opts.grid;
    let (cw, ch) = (img.width as f64 / g as f64, img.height as f64 / g as f64);
    let mut cells: Vec<Vec<Keypoint>> = vec![Vec::new(); g * g];
    for k in cands {
        let (cx, cy) = (
            ((k.x / cw) as usize).min(g - 1),
            ((k.y / ch) as usize).min(g - 1),
        );
        cells[cy * g + cx].push(k);
    }
    for c in cells.iter_mut() {
        c.sort_by(|a, b| b.response.total_cmp(&a.response));
    }
    let mut kept = Vec::new();
    let mut round = 0;
    while kept.len() < opts.max_keypoints {
        let mut any = false;
        for c in &cells {
            if let Some(k) = c.get(round) {
                kept.push(*k);
                any = true;
                if kept.len() == opts.max_keypoints {
                    break;
                }
            }
        }
        if !any {
            break;
        }
        round += 1;
    }
    // orientation and descriptor on the smoothed level
    let smooth: Vec<Plane> = levels.iter().map(|l| gaussian_blur(l, 1.6)).collect();
    let pattern = brief_pattern();
    let described: Vec<(Keypoint, Descriptor)> = kept
        .par_iter()
        .map(|k| {
            let f = opts.scale_factor.powi(k.level as i32);
            let s = &smooth[k.level];
            let (lx, ly) = (k.x / f, k.y / f);
            let (mut m10, mut m01) = (0.0f64, 0.0f64);
            let rr = PATCH_RADIUS as i32;
            for dy in -rr..=rr {
                for dx in -rr..=rr {
                    if dx * dx + dy * dy > rr * rr {
                        continue;
                    }
                    let v = s.sample_clamped(lx + dx as f64, ly + dy as f64) as f64;
                    m10 += dx as f64 * v;
                    m01 += dy as f64 * v;
                }
            }
            let angle = m01.atan2(m10);
            let (sn, cs) = angle.sin_cos();
            let mut d = [0u64; 4];
            for (i, &(ax, ay, bx, by)) in pattern.iter().enumerate() {
                let pa = s.sample_clamped(lx + cs * ax - sn * ay, ly + sn * ax + cs * ay);
                let pb = s.sample_clamped(lx + cs * bx - sn * by, ly + sn * bx + cs * by);
                if pa < pb {
                    d[i / 64] |= 1 << (i % 64);
                }
            }
            (Keypoint { angle, ..*k }, d)
        })
        .collect();
    Ok(Features {
        keypoints: described.iter().map(|(k, _)| *k).collect(),
        descriptors: described.into_iter().map(|(_, d)| d).collect(),
    })
}

/// Hamming distance of two descriptors.
#[inline]
pub fn hamming(a: &Descriptor, b: &Descriptor) -> u32 {
    a.iter().zip(b).map(|(x, y)| (x ^ y).count_ones()).sum()
}

/// Options of [`match_features`].
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct MatchOptions {
    /// Lowe ratio: best distance < `ratio ×` second best (default 0.85).
    pub ratio: f64,
    /// Largest accepted Hamming distance (default 80 of 256 bits).
    pub max_distance: u32,
    /// Only candidates within this many pixels of the query position (both images being
    /// pre-aligned); `None` = anywhere (default `None`).
    pub max_displacement: Option<f64>,
}

impl Default for MatchOptions {
    fn default() -> Self {
        MatchOptions {
            ratio: 0.85,
            max_distance: 80,
            max_displacement: None,
        }
    }
}

/// A match: index into the first and second feature sets, and the Hamming distance.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Match {
    /// Index in the first set.
    pub a: usize,
    /// Index in the second set.
    pub b: usize,
    /// Hamming distance.
    pub distance: u32,
}

fn best_two(
    q: &Features,
    i: usize,
    t: &Features,
    max_disp: Option<f64>,
) -> (Option<(usize, u32)>, u32) {
    let (kq, dq) = (&q.keypoints[i], &q.descriptors[i]);
    let (mut b1, mut b2) = (None::<(usize, u32)>, u32::MAX);
    for (j, (kt, dt)) in t.keypoints.iter().zip(&t.descriptors).enumerate() {
        if let Some(m) = max_disp {
            if (kq.x - kt.x).abs() > m
                || (kq.y - kt.y).abs() > m
                || (kq.x - kt.x).hypot(kq.y - kt.y) > m
            {
                continue;
            }
        }
        let d = hamming(dq, dt);
        match b1 {
            Some((_, bd)) if d >= bd => b2 = b2.min(d),
            _ => {
                if let Some((_, bd)) = b1 {
                    b2 = b2.min(bd);
                }
                b1 = Some((j, d));
            }
        }
    }
    (b1, b2)
}

/// Matches `a` against `b`: nearest neighbour by Hamming distance passing the ratio test and
/// the distance bound, kept only when mutual (b's nearest in a is the same point).
pub fn match_features(a: &Features, b: &Features, opts: &MatchOptions) -> Vec<Match> {
    let back: Vec<Option<usize>> = (0..b.keypoints.len())
        .into_par_iter()
        .map(|j| best_two(b, j, a, opts.max_displacement).0.map(|(i, _)| i))
        .collect();
    (0..a.keypoints.len())
        .into_par_iter()
        .filter_map(|i| {
            let (b1, second) = best_two(a, i, b, opts.max_displacement);
            let (j, d) = b1?;
            let ratio_ok = second == u32::MAX || (d as f64) < opts.ratio * second as f64;
            (ratio_ok && d <= opts.max_distance && back[j] == Some(i)).then_some(Match {
                a: i,
                b: j,
                distance: d,
            })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::align::homography::Homography;
    use crate::align::synthetic::textured_pair;

    #[test]
    fn features_match_under_rotation() {
        let h = Homography::similarity_about(1.04, 6.0, 80.0, 80.0, 2.0, -3.0);
        let (f, m) = textured_pair(5, 160, 160, &h, 0.005);
        let (ff, fm) = (
            detect_and_describe(&f, &FeatureOptions::default()).unwrap(),
            detect_and_describe(&m, &FeatureOptions::default()).unwrap(),
        );
        assert!(ff.keypoints.len() > 50, "{} keypoints", ff.keypoints.len());
        let ms = match_features(&fm, &ff, &MatchOptions::default());
        let good = ms
            .iter()
            .filter(|mt| {
                let (p, q) = (fm.keypoints[mt.a], ff.keypoints[mt.b]);
                let (x, y) = h.apply(p.x, p.y).unwrap();
                (x - q.x).hypot(y - q.y) < 1.5
            })
            .count();
        assert!(
            good > 30 && good * 2 > ms.len(),
            "{good} good of {} matches",
            ms.len()
        );
    }

    #[test]
    fn constant_and_tiny_images_are_errors() {
        let o = FeatureOptions::default();
        assert!(detect_and_describe(&Plane::filled(100, 100, 0.5), &o)
            .unwrap_err()
            .to_string()
            .contains("constant"));
        assert!(detect_and_describe(&Plane::filled(30, 100, 0.5), &o)
            .unwrap_err()
            .to_string()
            .contains("smaller"));
    }
}
