//! Bounding-box average precision exactly as pycocotools' `COCOeval` (iouType `bbox`)
//! computes it: IoU thresholds 0.50:0.05:0.95, 101 recall points, maxDets 1/10/100, greedy
//! matching in score order, area ranges on the ground-truth area, crowd regions.
//!
//! Faithful details: detections of an image are sorted by score (stable) and truncated to
//! 100; a ground truth is ignored when `iscrowd` is set (pycocotools overwrites any `ignore`
//! field with `iscrowd`) or its area lies outside the range (bounds inclusive); a detection
//! may match a crowd region repeatedly, and IoU with a crowd region divides by the detection's
//! area; an unmatched detection outside the area range is ignored; precision is made
//! monotone and sampled at the first recall ≥ each recall point (`searchsorted` left), and
//! recall points beyond the reached recall count as precision 0; a category with no
//! non-ignored ground truth in an area range contributes nothing (-1) to the means. The
//! thresholds are generated as `numpy.linspace` does. One deliberate difference: a
//! ground-truth annotation with id 0 can be matched (pycocotools treats match id 0 as "none").

use super::coco::{AreaRanges, CocoDetection, CocoGroundTruth};
use std::collections::{BTreeSet, HashMap};

/// The IoU thresholds 0.50, 0.55, …, 0.95 as `numpy.linspace(.5, 0.95, 10)` produces them.
pub fn iou_thresholds() -> Vec<f64> {
    linspace(0.5, 0.95, 10)
}

/// The 101 recall points 0.00, 0.01, …, 1.00 as `numpy.linspace(0, 1, 101)` produces them.
pub fn recall_thresholds() -> Vec<f64> {
    linspace(0.0, 1.0, 101)
}

/// `numpy.linspace(start, stop, num)` (endpoint included): `i·step + start`, last = `stop`.
fn linspace(start: f64, stop: f64, num: usize) -> Vec<f64> {
    let step = (stop - start) / (num - 1) as f64;
    let mut v: Vec<f64> = (0..num).map(|i| i as f64 * step + start).collect();
    v[num - 1] = stop;
    v
}

/// The maxDets of COCOeval.
pub const MAX_DETS: [usize; 3] = [1, 10, 100];

/// Box IoU of `[x, y, w, h]` boxes as `maskUtils.iou` computes it (crowd: divide by the
/// detection's area).
pub fn iou_xywh(d: &[f64; 4], g: &[f64; 4], crowd: bool) -> f64 {
    let w = (d[0] + d[2]).min(g[0] + g[2]) - d[0].max(g[0]);
    if w <= 0.0 {
        return 0.0;
    }
    let h = (d[1] + d[3]).min(g[1] + g[3]) - d[1].max(g[1]);
    if h <= 0.0 {
        return 0.0;
    }
    let i = w * h;
    let da = d[2] * d[3];
    let u = if crowd { da } else { da + g[2] * g[3] - i };
    i / u
}

#[derive(Debug, Clone)]
struct Gt {
    bbox: [f64; 4],
    area: f64,
    crowd: bool,
}

#[derive(Debug, Clone)]
struct Dt {
    bbox: [f64; 4],
    area: f64,
    score: f64,
}

/// `evaluateImg`'s result for one (image, category, area range) at maxDets = 100.
#[derive(Debug, Clone)]
struct ImgEval {
    dt_scores: Vec<f64>,
    /// `[t][d]`: detection d matched a ground truth at IoU threshold t.
    dt_matched: Vec<Vec<bool>>,
    /// `[t][d]`: detection d is ignored at threshold t.
    dt_ignore: Vec<Vec<bool>>,
    gt_ignore: Vec<bool>,
}

/// AP/AR of one area range (−1 where undefined, as pycocotools prints).
#[derive(Debug, Clone, serde::Serialize)]
pub struct AreaSummary {
    /// Size-class label (`all`, `valid`, `small`, `medium`, `large`).
    pub label: String,
    /// `[min_area, max_area]` in px².
    pub range: [f64; 2],
    /// AP averaged over IoU 0.50:0.95, maxDets 100.
    pub ap: f64,
    /// AP at IoU 0.50, maxDets 100.
    pub ap50: f64,
    /// AP at IoU 0.75, maxDets 100.
    pub ap75: f64,
    /// AR averaged over IoU 0.50:0.95, maxDets 100.
    pub ar: f64,
    /// Detection counts at IoU 0.5 (Tables 5.3–5.4).
    pub counts: super::detection_counts::DetectionCounts,
}

/// The full bbox evaluation.
#[derive(Debug, Clone, serde::Serialize)]
pub struct CocoSummary {
    /// Which area ranges were used.
    pub area_ranges: AreaRanges,
    /// Per size class, the first covering every size.
    pub areas: Vec<AreaSummary>,
    /// AR of the first range at maxDets 1, 10, 100.
    pub ar_max_dets: [f64; 3],
    /// The 12 numbers of `COCOeval.summarize()` in its order (AP, AP50, AP75, AP s/m/l,
    /// AR1, AR10, AR100, AR s/m/l), computed with the chosen area ranges.
    pub stats: [f64; 12],
}

impl CocoSummary {
    /// A human-readable table in the style of `COCOeval.summarize()` plus the counts.
    pub fn to_text(&self) -> String {
        let mut s = String::new();
        let a0 = self.areas[0].label.as_str();
        let all = "0.50:0.95";
        // (AP or AR, IoU, area, maxDets, value) in `COCOeval.summarize()`'s order.
        let lines = [
            (true, all, a0, 100, self.stats[0]),
            (true, "0.50", a0, 100, self.stats[1]),
            (true, "0.75", a0, 100, self.stats[2]),
            (true, all, "small", 100, self.stats[3]),
            (true, all, "medium", 100, self.stats[4]),
            (true, all, "large", 100, self.stats[5]),
            (false, all, a0, 1, self.stats[6]),
            (false, all, a0, 10, self.stats[7]),
            (false, all, a0, 100, self.stats[8]),
            (false, all, "small", 100, self.stats[9]),
            (false, all, "medium", 100, self.stats[10]),
            (false, all, "large", 100, self.stats[11]),
        ];
        for (ap, iou, area, md, v) in lines {
            // pycocotools' iStr: ' {:<18} {} @[ IoU={:<9} | area={:>6s} | maxDets={:>3d} ] = {:0.3f}'
            let (title, kind) = if ap {
                ("Average Precision", "(AP)")
            } else {
                ("Average Recall", "(AR)")
            };
            s.push_str(&format!(
                " {title:<18} {kind} @[ IoU={iou:<9} | area={area:>6} | maxDets={md:>3} ] = {v:.3}\n"
            ));
        }
        s.push_str("\nsize     AP50    AP      TP     FP     FN   prec   rec    F1   (IoU 0.5)\n");
        for a in &self.areas {
            let c = &a.counts;
            // AP is undefined (−1) for a size class without ground truth: shown as "-".
            let pct = |v: f64| {
                if v < 0.0 {
                    "-".to_string()
                } else {
                    format!("{:.2}", 100.0 * v)
                }
            };
            s.push_str(&format!(
                "{:<7} {:>6} {:>6} {:>6} {:>6} {:>6} {:>6.2} {:>6.2} {:>6.2}\n",
                a.label,
                pct(a.ap50),
                pct(a.ap),
                c.tp,
                c.fp,
                c.fn_,
                100.0 * c.precision,
                100.0 * c.recall,
                100.0 * c.f1
            ));
        }
        s
    }
}

/// Evaluates `dets` against `gt` with the given area ranges (bbox task, categories used).
/// Detections of categories absent from the ground truth are not evaluated, as in COCOeval.
pub fn evaluate_bbox(
    gt: &CocoGroundTruth,
    dets: &[CocoDetection],
    area_ranges: AreaRanges,
) -> CocoSummary {
    let img_ids: Vec<u64> = gt
        .images
        .iter()
        .map(|i| i.id)
        .collect::<BTreeSet<_>>()
        .into_iter()
        .collect();
    let cat_ids: Vec<u64> = gt
        .categories
        .iter()
        .map(|c| c.id)
        .collect::<BTreeSet<_>>()
        .into_iter()
        .collect();
    let ranges = area_ranges.ranges();
    let iou_thrs = iou_thresholds();
    let rec_thrs = recall_thresholds();

    let mut gts: HashMap<(u64, u64), Vec<Gt>> = HashMap::new();
    for a in &gt.annotations {
        gts.entry((a.image_id, a.category_id))
            .or_default()
            .push(Gt {
                bbox: a.bbox,
                area: a.effective_area(),
                crowd: a.iscrowd != 0,
            });
    }
    let mut dts: HashMap<(u64, u64), Vec<Dt>> = HashMap::new();
    for d in dets {
        dts.entry((d.image_id, d.category_id))
            .or_default()
            .push(Dt {
                bbox: d.bbox,
                area: d.bbox[2] * d.bbox[3],
                score: d.score,
            });
    }
    // computeIoU: detections sorted by score (stable), truncated to maxDets[-1].
    let max_det = MAX_DETS[2];
    for v in dts.values_mut() {
        v.sort_by(|a, b| {
            b.score
                .partial_cmp(&a.score)
                .unwrap_or(std::cmp::Ordering::Equal)
        });
        v.truncate(max_det);
    }
    let empty_g: Vec<Gt> = Vec::new();
    let empty_d: Vec<Dt> = Vec::new();

    // eval[k][a][i]
    let mut evals: Vec<Vec<Vec<Option<ImgEval>>>> = Vec::with_capacity(cat_ids.len());
    for &cat in &cat_ids {
        let mut per_area = Vec::with_capacity(ranges.len());
        for (_, rng) in &ranges {
            let per_img: Vec<Option<ImgEval>> = img_ids
                .iter()
                .map(|&img| {
                    let g = gts.get(&(img, cat)).unwrap_or(&empty_g);
                    let d = dts.get(&(img, cat)).unwrap_or(&empty_d);
                    evaluate_img(g, d, *rng, &iou_thrs)
                })
                .collect();
            per_area.push(per_img);
        }
        evals.push(per_area);
    }

    // accumulate: precision[t][r][k][a][m], recall[t][k][a][m]
    let (nt, nr, nk, na, nm) = (
        iou_thrs.len(),
        rec_thrs.len(),
        cat_ids.len(),
        ranges.len(),
        MAX_DETS.len(),
    );
    let pidx = |t: usize, r: usize, k: usize, a: usize, m: usize| {
        (((t * nr + r) * nk + k) * na + a) * nm + m
    };
    let ridx = |t: usize, k: usize, a: usize, m: usize| ((t * nk + k) * na + a) * nm + m;
    let mut precision = vec![-1.0f64; nt * nr * nk * na * nm];
    let mut recall = vec![-1.0f64; nt * nk * na * nm];
    for k in 0..nk {
        for a in 0..na {
            let e: Vec<&ImgEval> = evals[k][a].iter().flatten().collect();
            if e.is_empty() {
                continue;
            }
            let npig = e
                .iter()
                .map(|x| x.gt_ignore.iter().filter(|&&g| !g).count())
                .sum::<usize>();
            for (m, &md) in MAX_DETS.iter().enumerate() {
                // Concatenate the first md detections of each image, then sort (stable).
                let mut scores = Vec::new();
                let mut src = Vec::new(); // (image eval, det index)
                for (ei, x) in e.iter().enumerate() {
                    for d in 0..x.dt_scores.len().min(md) {
                        scores.push(x.dt_scores[d]);
                        src.push((ei, d));
                    }
                }
                let mut order: Vec<usize> = (0..scores.len()).collect();
                order.sort_by(|&i, &j| {
                    scores[j]
                        .partial_cmp(&scores[i])
                        .unwrap_or(std::cmp::Ordering::Equal)
                });
                if npig == 0 {
                    continue;
                }
                for t in 0..nt {
                    let (mut tp, mut fp) = (0.0f64, 0.0f64);
                    let mut rc = Vec::with_capacity(order.len());
                    let mut pr = Vec::with_capacity(order.len());
                    for &o in &order {
                        let (ei, d) = src[o];
                        if e[ei].dt_ignore[t][d] {
                            // Neither TP nor FP, but the cumulative sums still get an entry.
                        } else if e[ei].dt_matched[t][d] {
                            tp += 1.0;
                        } else {
                            fp += 1.0;
                        }
                        rc.push(tp / npig as f64);
                        pr.push(tp / (fp + tp + f64::EPSILON));
                    }
                    let nd = rc.len();
                    recall[ridx(t, k, a, m)] = if nd > 0 { rc[nd - 1] } else { 0.0 };
                    for i in (1..nd).rev() {
                        if pr[i] > pr[i - 1] {
                            pr[i - 1] = pr[i];
                        }
                    }
                    for (ri, &rt) in rec_thrs.iter().enumerate() {
                        let pi = rc.partition_point(|&v| v < rt);
                        if pi >= nd {
                            // pycocotools' try/except: this and later points stay 0.
                            for rj in ri..nr {
                                precision[pidx(t, rj, k, a, m)] = 0.0;
                            }
                            break;
                        }
                        precision[pidx(t, ri, k, a, m)] = pr[pi];
                    }
                }
            }
        }
    }

    let mean_valid = |vals: &mut dyn Iterator<Item = f64>| {
        let v: Vec<f64> = vals.filter(|&x| x > -1.0).collect();
        if v.is_empty() {
            -1.0
        } else {
            v.iter().sum::<f64>() / v.len() as f64
        }
    };
    let t50 = iou_thrs.iter().position(|&t| t == 0.5);
    let t75 = iou_thrs.iter().position(|&t| t == 0.75);
    let ap = |t: Option<usize>, a: usize, m: usize| {
        let ts: Vec<usize> = match t {
            Some(t) => vec![t],
            None => (0..nt).collect(),
        };
        let mut it = ts
            .into_iter()
            .flat_map(|t| (0..nr).flat_map(move |r| (0..nk).map(move |k| (t, r, k))));
        mean_valid(&mut std::iter::from_fn(|| {
            it.next().map(|(t, r, k)| precision[pidx(t, r, k, a, m)])
        }))
    };
    let ar = |a: usize, m: usize| {
        let mut it = (0..nt).flat_map(|t| (0..nk).map(move |k| (t, k)));
        mean_valid(&mut std::iter::from_fn(|| {
            it.next().map(|(t, k)| recall[ridx(t, k, a, m)])
        }))
    };
    let t50i = t50.unwrap_or(0);
    let areas: Vec<AreaSummary> = ranges
        .iter()
        .enumerate()
        .map(|(a, (label, rng))| AreaSummary {
            label: label.to_string(),
            range: *rng,
            ap: ap(None, a, 2),
            ap50: ap(t50, a, 2),
            ap75: ap(t75, a, 2),
            ar: ar(a, 2),
            counts: super::detection_counts::DetectionCounts::from_evals(
                evals
                    .iter()
                    .flat_map(|per_area| per_area[a].iter().flatten())
                    .map(|x| (&x.dt_matched[t50i], &x.dt_ignore[t50i], &x.gt_ignore)),
            ),
        })
        .collect();
    let stats = [
        ap(None, 0, 2),
        ap(t50, 0, 2),
        ap(t75, 0, 2),
        ap(None, 1, 2),
        ap(None, 2, 2),
        ap(None, 3, 2),
        ar(0, 0),
        ar(0, 1),
        ar(0, 2),
        ar(1, 2),
        ar(2, 2),
        ar(3, 2),
    ];
    CocoSummary {
        area_ranges,
        ar_max_dets: [ar(0, 0), ar(0, 1), ar(0, 2)],
        areas,
        stats,
    }
}

/// COCOeval.evaluateImg for one image and category (detections already sorted and
/// truncated to 100).
fn evaluate_img(gt: &[Gt], dt: &[Dt], rng: [f64; 2], iou_thrs: &[f64]) -> Option<ImgEval> {
    if gt.is_empty() && dt.is_empty() {
        return None;
    }
    let ignore: Vec<bool> = gt
        .iter()
        .map(|g| g.crowd || g.area < rng[0] || g.area > rng[1])
        .collect();
    // Stable sort: non-ignored ground truths first.
    let mut gind: Vec<usize> = (0..gt.len()).collect();
    gind.sort_by_key(|&i| ignore[i]);
    let g_sorted: Vec<&Gt> = gind.iter().map(|&i| &gt[i]).collect();
    let gt_ignore: Vec<bool> = gind.iter().map(|&i| ignore[i]).collect();
    let ious: Vec<Vec<f64>> = dt
        .iter()
        .map(|d| {
            g_sorted
                .iter()
                .map(|g| iou_xywh(&d.bbox, &g.bbox, g.crowd))
                .collect()
        })
        .collect();
    let nt = iou_thrs.len();
    let mut gt_matched = vec![vec![false; gt.len()]; nt];
    let mut dt_matched = vec![vec![false; dt.len()]; nt];
    let mut dt_ignore = vec![vec![false; dt.len()]; nt];
    if !gt.is_empty() && !dt.is_empty() {
        for (t, &thr) in iou_thrs.iter().enumerate() {
            for d in 0..dt.len() {
                let mut iou = thr.min(1.0 - 1e-10);
                let mut m: Option<usize> = None;
                for g in 0..g_sorted.len() {
                    if gt_matched[t][g] && !g_sorted[g].crowd {
                        continue;
                    }
                    if let Some(mi) = m {
                        if !gt_ignore[mi] && gt_ignore[g] {
                            break;
                        }
                    }
                    if ious[d][g] < iou {
                        continue;
                    }
                    iou = ious[d][g];
                    m = Some(g);
                }
                if let Some(mi) = m {
                    dt_ignore[t][d] = gt_ignore[mi];
                    dt_matched[t][d] = true;
                    gt_matched[t][mi] = true;
                }
            }
        }
    }
    for (d, det) in dt.iter().enumerate() {
        let out = det.area < rng[0] || det.area > rng[1];
        for t in 0..nt {
            if !dt_matched[t][d] && out {
                dt_ignore[t][d] = true;
            }
        }
    }
    Some(ImgEval {
        dt_scores: dt.iter().map(|d| d.score).collect(),
        dt_matched,
        dt_ignore,
        gt_ignore,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn thresholds_match_numpy_linspace() {
        let t = iou_thresholds();
        assert_eq!(t.len(), 10);
        assert_eq!(t[0], 0.5);
        assert_eq!(t[5], 0.75);
        assert_eq!(t[9], 0.95);
        let r = recall_thresholds();
        assert_eq!((r.len(), r[0], r[100]), (101, 0.0, 1.0));
        assert_eq!(r[1], 0.01);
    }

    #[test]
    fn box_iou_hand_cases() {
        // Two 2×2 boxes overlapping in a 1×2 strip: 2 / (4 + 4 − 2) = 1/3.
        assert!((iou_xywh(&[0., 0., 2., 2.], &[1., 0., 2., 2.], false) - 1.0 / 3.0).abs() < 1e-15);
        // Crowd: 2 / area(d) = 2/4.
        assert_eq!(iou_xywh(&[0., 0., 2., 2.], &[1., 0., 2., 2.], true), 0.5);
        // Touching edges: zero.
        assert_eq!(iou_xywh(&[0., 0., 2., 2.], &[2., 0., 2., 2.], false), 0.0);
    }
}
