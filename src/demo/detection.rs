//! Demo part 2, RGB–thermal detection (seed 001): synthetic maritime trips are aligned by trip
//! accumulation (§3.6) and scored against the generator's true alignment; WNet-S and the
//! single-modality baselines segment the pairs, are thresholded at the threshold of maximum
//! mean IoU (§5.1), turned into boxes (§5.2) and scored with COCO AP, as Tables 5.1–5.3 do.
//!
//! Tables 5.1–5.3 compare the models on the data set's alignment (the true one here; the
//! thesis builds its data set's ground truth with its alignment pipeline), so that the
//! comparison is of the networks. The end-to-end row runs WNet-S on the pairs as `detect`
//! aligns them (the trip estimate, or the calibration when the estimate is rejected).

use super::overlay::{draw_box, draw_contour, gray_to_rgb, side_by_side, GROUND_TRUTH, PREDICTION};
use super::Stopwatch;
use crate::align::pair::AlignOptions;
use crate::align::raster::Raster;
use crate::align::trip::{TripAligner, TripOptions};
use crate::align::warp::{overlay, warp_image_with_mask};
use crate::backend::Backend;
use crate::detect::boxes_from_confidence;
use crate::detect::rgbt_input::{model_inputs, prepare, RgbtTensors};
use crate::error::{Error, Result};
use crate::metrics::coco::{AreaRanges, CocoDetection};
use crate::metrics::coco_eval::{evaluate_bbox, CocoSummary};
use crate::metrics::plot::write_sweep_png;
use crate::metrics::segmentation::{Protocol, SegImage};
use crate::metrics::sweep::{default_thresholds, sweep};
use crate::nn::graph::Graph;
use crate::nn::models::{ModelConfig, ModelKind};
use crate::synth::maritime_weather::Weather;
use crate::synth::{MaritimeConfig, MaritimeFrame, MaritimeGenerator};
use serde::Serialize;
use std::path::Path;

/// Alignment of one trip against the generator's true transform.
#[derive(Clone, Debug, Serialize)]
pub struct TripAlignmentScore {
    /// Trip index.
    pub trip: usize,
    /// Night trip (RGB nearly dark).
    pub night: bool,
    /// Fog, glare or clear.
    pub weather: Weather,
    /// Mean corner error of the calibration pre-alignment alone (thermal px).
    pub prealign_error_px: f64,
    /// Mean corner error after trip accumulation (thermal px).
    pub aligned_error_px: f64,
    /// Correspondences accumulated.
    pub correspondences: usize,
    /// Whether the fine estimate passed the gates (else the pre-alignment is kept).
    pub accepted: bool,
}

/// One model's row of Tables 5.1–5.3.
#[derive(Clone, Debug, Serialize)]
pub struct ModelScores {
    /// Model name as the thesis prints it.
    pub model: String,
    /// Parameters (millions).
    pub params_m: f64,
    /// Threshold of maximum mean IoU.
    pub threshold: f32,
    /// Mean IoU, Dice, Matthews, precision, recall at that threshold (percent).
    pub iou: f64,
    pub dice: f64,
    pub matthews: f64,
    pub precision: f64,
    pub recall: f64,
    /// Median ms per frame pair (inference only).
    pub ms_per_frame: f64,
    /// COCO evaluation of the boxes (thesis area ranges).
    pub coco: CocoSummary,
    /// Mean IoU (percent) at the same threshold per trip condition present, in
    /// [`CONDITIONS`] order: (condition, frame pairs, IoU).
    pub by_condition: Vec<(String, usize, f64)>,
}

/// The trip conditions Table 5.1 is broken down by: clear day, fog, glare, night.
pub const CONDITIONS: [&str; 4] = ["clear", "fog", "glare", "night"];

/// The condition of a trip, one of [`CONDITIONS`].
fn condition(night: bool, weather: Weather) -> &'static str {
    if night {
        "night"
    } else {
        weather.name()
    }
}

/// A Table 5.1 model that ships without weights: its size and its speed on seeded weights,
/// no scores (train it with `train wnet --model …` or convert a checkpoint to score it).
#[derive(Clone, Debug, Serialize)]
pub struct ArchitectureRow {
    /// Model name as the thesis prints it.
    pub model: String,
    /// Parameters (millions).
    pub params_m: f64,
    /// Median ms per frame pair over [`TIMED_FRAMES`] pairs (inference only).
    pub ms_per_frame: f64,
}

/// Frame pairs an [`ArchitectureRow`]'s time is the median of.
pub const TIMED_FRAMES: usize = 3;

/// What the detection part measured.
#[derive(Clone, Debug, Serialize)]
pub struct DetectionReport {
    /// Frame pairs evaluated.
    pub frames: usize,
    /// Thermal resolution used.
    pub size: (usize, usize),
    /// Per-trip alignment.
    pub alignment: Vec<TripAlignmentScore>,
    /// One entry per model, WNet-S first, on the data set's (true) alignment.
    pub models: Vec<ModelScores>,
    /// WNet-S on the pairs as aligned by trip accumulation (what `detect` would do).
    pub end_to_end: ModelScores,
    /// The other Table 5.1 models, timed on seeded weights, in `fusionseg models` order.
    pub architectures: Vec<ArchitectureRow>,
}

/// Settings of the detection part.
#[derive(Clone, Copy, Debug)]
pub struct DetectionSettings {
    pub seed: u64,
    pub trips: usize,
    pub frames: usize,
    /// Resolution scale of the synthetic cameras (1 = thermal 640×512).
    pub scale: f64,
}

/// Runs the detection part with `models` (kind and loaded graph), times the weightless
/// `architectures`, and writes overlays, the threshold-sweep CSV and plot to `out`.
pub fn run(
    backend: &dyn Backend,
    models: &[(ModelKind, Graph)],
    architectures: &[ModelKind],
    s: DetectionSettings,
    out: &Path,
    tick: &dyn Fn(),
) -> Result<DetectionReport> {
    let gen = MaritimeGenerator::new(MaritimeConfig {
        seed: s.seed,
        trips: s.trips,
        frames: s.frames,
        scale: s.scale,
        ..MaritimeConfig::default()
    })?;
    let calib = gen.calibration.clone();
    let prealign = calib.homography_rgb_to_thermal()?;

    let mut frames: Vec<Vec<MaritimeFrame>> = Vec::new();
    let mut alignment = Vec::new();
    let mut inputs: Vec<(u64, RgbtTensors, Vec<bool>)> = Vec::new();
    let mut conditions: Vec<&'static str> = Vec::new();
    let mut estimated: Vec<(u64, RgbtTensors, Vec<bool>)> = Vec::new();
    for (t, spec) in gen.trips.iter().enumerate() {
        let trip: Vec<MaritimeFrame> = (0..s.frames)
            .map(|f| gen.render(t, f))
            .collect::<Result<_>>()?;
        let rasters: Vec<(Raster, Raster)> = trip.iter().map(to_rasters).collect();
        let (tw, th) = (rasters[0].1.width, rasters[0].1.height);
        let mut aligner = TripAligner::new(
            AlignOptions {
                calibration: Some(calib.clone()),
                ..AlignOptions::default()
            },
            TripOptions {
                // The demo's frames are small: scale the thesis' 3500 by the pixel count.
                min_correspondences: ((3500.0 * s.scale * s.scale) as usize).max(200),
                ..TripOptions::default()
            },
        );
        for (rgb, thermal) in &rasters {
            aligner.add_pair(rgb, thermal)?;
        }
        let est = aligner.estimate()?;
        let truth = gen.true_rgb_to_thermal(t);
        let error = |h: &crate::align::homography::Homography| {
            h.target_corner_error(&truth, tw, th).ok_or_else(|| {
                Error::Invalid(format!("trip {t}: the true RGB→thermal map is singular"))
            })
        };
        alignment.push(TripAlignmentScore {
            trip: t,
            night: spec.sea.night,
            weather: spec.sea.weather,
            prealign_error_px: error(&prealign)?,
            aligned_error_px: error(&est.full)?,
            correspondences: est.correspondences,
            accepted: est.accepted,
        });
        for (f, ((rgb, thermal), frame)) in rasters.iter().zip(&trip).enumerate() {
            let gt: Vec<bool> = frame.mask.as_raw().iter().map(|&v| v > 127).collect();
            let id = gen.image_id(t, f);
            inputs.push((id, prepare(rgb, thermal, &truth, (tw, th))?, gt.clone()));
            estimated.push((id, prepare(rgb, thermal, &est.full, (tw, th))?, gt));
            conditions.push(condition(spec.sea.night, spec.sea.weather));
        }
        if t == 0 {
            let first = &rasters[0];
            let (warped, valid) = warp_image_with_mask(&first.0, &est.full, tw, th)?;
            let overlay = overlay(&first.1.to_gray(), &warped.to_gray(), &valid)?;
            overlay.save_png(&out.join("alignment_overlay.png"))?;
        }
        frames.push(trip);
        tick();
    }
    let (w, h) = (inputs[0].1.thermal.w(), inputs[0].1.thermal.h());
    let gt_coco = gen.coco(&frames, true);

    let mut rows = Vec::new();
    for (kind, graph) in models {
        rows.push(score_model(
            backend,
            *kind,
            graph,
            &inputs,
            &conditions,
            &gt_coco,
            (*kind == ModelKind::WNetS).then_some(out),
        )?);
        tick();
    }
    let (kind, graph) = models
        .iter()
        .find(|(k, _)| *k == ModelKind::WNetS)
        .ok_or_else(|| Error::Invalid("the detection demo needs WNet-S".into()))?;
    let mut end_to_end = score_model(
        backend,
        *kind,
        graph,
        &estimated,
        &conditions,
        &gt_coco,
        None,
    )?;
    end_to_end.model = format!("{} (estimated alignment)", end_to_end.model);
    let mut timed = Vec::with_capacity(architectures.len());
    for &kind in architectures {
        timed.push(time_architecture(backend, kind, &inputs)?);
        tick();
    }
    Ok(DetectionReport {
        frames: inputs.len(),
        size: (w, h),
        alignment,
        models: rows,
        end_to_end,
        architectures: timed,
    })
}

/// Builds `kind` with seeded weights and times it on the first [`TIMED_FRAMES`] `inputs`.
fn time_architecture(
    backend: &dyn Backend,
    kind: ModelKind,
    inputs: &[(u64, RgbtTensors, Vec<bool>)],
) -> Result<ArchitectureRow> {
    let graph = kind.build(&ModelConfig::seeded(0))?;
    let shapes: Vec<_> = model_inputs(kind, &inputs[0].1)?
        .iter()
        .map(|t| t.shape())
        .collect();
    let mut plan = backend.compile(&graph, &shapes)?;
    let mut watch = Stopwatch::default();
    for (_, prepared, _) in inputs.iter().take(TIMED_FRAMES) {
        let x = model_inputs(kind, prepared)?;
        let refs: Vec<_> = x.iter().collect();
        watch.time(|| plan.run(&refs))?;
    }
    Ok(ArchitectureRow {
        model: kind.display_name().to_string(),
        params_m: graph.parameter_count() as f64 / 1e6,
        ms_per_frame: watch.median_ms(),
    })
}

/// Runs one model on `inputs`, sweeps the threshold, makes boxes and scores them, and
/// breaks the IoU down by the inputs' `conditions` (one per input); with `figures`, writes
/// the threshold sweep (CSV, PNG) and the detection overlays there.
#[allow(clippy::too_many_arguments)]
fn score_model(
    backend: &dyn Backend,
    kind: ModelKind,
    graph: &Graph,
    inputs: &[(u64, RgbtTensors, Vec<bool>)],
    conditions: &[&str],
    gt_coco: &crate::metrics::coco::CocoGroundTruth,
    figures: Option<&Path>,
) -> Result<ModelScores> {
    let (w, h) = (inputs[0].1.thermal.w(), inputs[0].1.thermal.h());
    let shapes: Vec<_> = model_inputs(kind, &inputs[0].1)?
        .iter()
        .map(|t| t.shape())
        .collect();
    let mut plan = backend.compile(graph, &shapes)?;
    let mut watch = Stopwatch::default();
    let mut confidences = Vec::with_capacity(inputs.len());
    for (_, prepared, _) in inputs {
        let x = model_inputs(kind, prepared)?;
        let refs: Vec<_> = x.iter().collect();
        let y = watch.time(|| plan.run(&refs))?;
        let conf = kind.confidence(y.into_iter().next().expect("one output"));
        confidences.push(conf.into_data());
    }
    let images: Vec<SegImage> = confidences
        .iter()
        .zip(inputs)
        .map(|(c, (_, _, gt))| SegImage {
            confidence: c,
            ground_truth: gt,
            width: w,
            height: h,
        })
        .collect();
    let names: Vec<String> = inputs
        .iter()
        .map(|(id, _, _)| format!("image {id}"))
        .collect();
    let sw = sweep(&images, &names, &default_thresholds(), Protocol::Seed001)?;
    let best = sw.best_means().to_vec();
    let threshold = sw.best_threshold();
    let mut by_condition = Vec::new();
    for c in CONDITIONS {
        let picked: Vec<usize> = (0..images.len()).filter(|&i| conditions[i] == c).collect();
        if picked.is_empty() {
            continue;
        }
        let subset: Vec<SegImage> = picked.iter().map(|&i| images[i]).collect();
        let subset_names: Vec<String> = picked.iter().map(|&i| names[i].clone()).collect();
        let at = sweep(&subset, &subset_names, &[threshold], Protocol::Seed001)?;
        let iou = at.best_means()[Protocol::Seed001.iou_index()];
        by_condition.push((c.to_string(), picked.len(), 100.0 * iou));
    }
    let mut dets: Vec<CocoDetection> = Vec::new();
    for (c, (id, _, _)) in confidences.iter().zip(inputs) {
        for d in boxes_from_confidence(c, w, h, threshold, 1)? {
            dets.push(d.to_coco(*id, 1));
        }
    }
    if let Some(out) = figures {
        sw.write_csv(&out.join("wnet_s_threshold_sweep.csv"))?;
        write_sweep_png(&sw, &out.join("wnet_s_threshold_sweep.png"))?;
        write_detection_overlays(inputs, &confidences, &dets, gt_coco, threshold, (w, h), out)?;
    }
    Ok(ModelScores {
        model: kind.display_name().to_string(),
        params_m: graph.parameter_count() as f64 / 1e6,
        threshold,
        iou: 100.0 * best[0],
        dice: 100.0 * best[1],
        matthews: 100.0 * best[2],
        precision: 100.0 * best[3],
        recall: 100.0 * best[4],
        ms_per_frame: watch.median_ms(),
        coco: evaluate_bbox(gt_coco, &dets, AreaRanges::Thesis),
        by_condition,
    })
}

/// RGB and thermal of a generated frame as rasters in [0, 1].
fn to_rasters(f: &MaritimeFrame) -> (Raster, Raster) {
    (
        Raster::from_dynamic(&image::DynamicImage::ImageRgb8(f.rgb.clone())),
        Raster::from_dynamic(&image::DynamicImage::ImageLuma16(f.thermal.clone())),
    )
}

/// Thermal frames with the ground-truth mask contour and boxes (magenta) and WNet-S's
/// thresholded contour and boxes (green), for the first frames of the set (as Figs 5.4/5.8).
fn write_detection_overlays(
    inputs: &[(u64, RgbtTensors, Vec<bool>)],
    confidences: &[Vec<f32>],
    dets: &[CocoDetection],
    gt: &crate::metrics::coco::CocoGroundTruth,
    threshold: f32,
    (w, h): (usize, usize),
    out: &Path,
) -> Result<()> {
    let mut panels = Vec::new();
    for ((id, prepared, mask), conf) in inputs.iter().zip(confidences).take(3) {
        let mut img = gray_to_rgb(prepared.thermal.data(), w as u32, h as u32);
        let pred: Vec<bool> = conf.iter().map(|&p| p > threshold).collect();
        draw_contour(&mut img, mask, w, h, GROUND_TRUTH);
        draw_contour(&mut img, &pred, w, h, PREDICTION);
        for a in gt.annotations.iter().filter(|a| a.image_id == *id) {
            draw_box(&mut img, a.bbox, GROUND_TRUTH);
        }
        for d in dets.iter().filter(|d| d.image_id == *id) {
            draw_box(&mut img, d.bbox, PREDICTION);
        }
        panels.push(img);
    }
    super::save_png(&side_by_side(&panels), &out.join("detection_wnet_s.png"))
}
