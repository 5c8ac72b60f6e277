//! Demo part 1, instrument tracking (seed 000): ToolNet-C on synthetic endoscope test videos,
//! the raw silhouette projection, template matching [21], the particle filter as Algorithm 1
//! publishes it and as this project configures it by default, scored against the ground truth
//! as Tables I and II do, with the tip errors of the kinematic and the refined poses.

use super::overlay::{draw_contour, side_by_side, GROUND_TRUTH, PREDICTION};
use super::Stopwatch;
use crate::backend::Backend;
use crate::error::Result;
use crate::fusion::likelihood::ConfidenceMap;
use crate::fusion::tracker::{CpuEvaluator, LikelihoodEvaluator, Mode, Tracker, TrackerConfig};
use crate::geometry::PoseInput;
use crate::metrics::segmentation::{mean_scores, seed000_image, SegImage};
use crate::nn::graph::Graph;
use crate::nn::models::ModelKind;
use crate::synth::{endoscope_sequence, Difficulty, EndoscopeFrame};
use crate::tensor::Tensor;
use glam::DVec3;
use image::RgbImage;
use serde::Serialize;
use std::path::Path;

/// Mean seed-000 scores of one method over the test frames (percentages).
#[derive(Clone, Debug, Serialize)]
pub struct MethodScores {
    /// Method as the tables name it.
    pub method: String,
    /// mDSC.
    pub dsc: f64,
    /// mIoU.
    pub iou: f64,
    /// mDSC* (far outliers removed).
    pub dsc_star: f64,
    /// mIoU*.
    pub iou_star: f64,
    /// Median milliseconds per frame for this method's own work.
    pub ms_per_frame: f64,
}

/// Where the kinematic pose and the filter's refined pose put the instrument tip, against the
/// true pose: the image-plane error (the seed's masks depend on it) and the depth error along
/// the optical axis, which eq. (4) barely observes, reported apart.
#[derive(Clone, Debug, Default, Serialize)]
pub struct TipErrors {
    /// Mean image-plane tip error of the kinematic pose (px, full resolution).
    pub kinematic_px: f64,
    /// Mean image-plane tip error after the filter (px).
    pub refined_px: f64,
    /// Share of frames whose tip error the filter lowered.
    pub improved_share: f64,
    /// Mean |depth error| of the kinematic pose (mm).
    pub kinematic_depth_mm: f64,
    /// Mean |depth error| after the filter (mm).
    pub refined_depth_mm: f64,
}

/// What the tracking part measured.
#[derive(Clone, Debug, Serialize)]
pub struct TrackingReport {
    /// Seeds of the test videos (none of them used to calibrate the data or train the weights).
    pub seeds: Vec<u64>,
    /// Test frames evaluated (all videos).
    pub frames: usize,
    /// Frames with the tip partly hidden by tissue.
    pub occluded_frames: usize,
    /// Table I: the CNN alone vs the silhouette projection alone.
    pub single_sources: Vec<MethodScores>,
    /// Table II: fusion by template matching, by Algorithm 1 as published, and by the default
    /// (measured best) particle filter.
    pub fusion: Vec<MethodScores>,
    /// Frames on which the last filter found the observation unreliable (max weight below
    /// τ), discounted its estimate by σ and re-initialised on the next frame.
    pub reinitialisations: usize,
    /// Frames on which the last filter judged the tip occluded.
    pub tip_occluded: usize,
    /// Tip errors of every particle-filter method, in table order (the last is the default).
    pub tips: Vec<(String, TipErrors)>,
    /// Likelihood backend of the particle filter.
    pub likelihood_backend: String,
}

/// Tip error accumulator of one particle-filter configuration.
#[derive(Default)]
struct TipAccumulator {
    sums: [f64; 4],
    improved: usize,
    frames: usize,
}

impl TipAccumulator {
    fn add(&mut self, camera: &crate::geometry::Camera, truth: DVec3, kin: DVec3, refined: DVec3) {
        let px = |p: DVec3| camera.project(p);
        let (Some(t), Some(k), Some(r)) = (px(truth), px(kin), px(refined)) else {
            return;
        };
        let (ek, er) = ((k - t).length(), (r - t).length());
        self.sums[0] += ek;
        self.sums[1] += er;
        self.sums[2] += (kin.z - truth.z).abs();
        self.sums[3] += (refined.z - truth.z).abs();
        self.improved += (er < ek) as usize;
        self.frames += 1;
    }
    fn finish(&self) -> TipErrors {
        let n = self.frames.max(1) as f64;
        TipErrors {
            kinematic_px: self.sums[0] / n,
            refined_px: self.sums[1] / n,
            improved_share: self.improved as f64 / n,
            kinematic_depth_mm: self.sums[2] / n,
            refined_depth_mm: self.sums[3] / n,
        }
    }
}

/// One row of the tables: a name and the tracker configuration behind it.
#[derive(Clone, Debug)]
pub struct Method {
    /// Name as the tables print it.
    pub name: String,
    /// Tracker settings (the filter's seed is set per video).
    pub config: TrackerConfig,
}

impl Method {
    fn new(name: &str, config: TrackerConfig) -> Self {
        Self {
            name: name.into(),
            config,
        }
    }
}

/// The demo's methods in table order: the two single sources (Table I), then template
/// matching, Algorithm 1 as published and the default filter (Table II).
pub fn table_methods() -> Vec<Method> {
    let plain = |mode| TrackerConfig {
        mode,
        ..Default::default()
    };
    vec![
        Method::new("ToolNet-C (CNN only)", plain(Mode::Cnn)),
        Method::new("Silhouette projection", plain(Mode::Silhouette)),
        Method::new("Template matching [21]", plain(Mode::Template)),
        Method::new(
            "PF, Algorithm 1 (seed)",
            TrackerConfig::algorithm1(Mode::Pf),
        ),
        Method::new("PF, default (ours)", plain(Mode::Pf)),
    ]
}

/// Runs `methods` on `frames` synthetic test frames of the test video (video 2) of each seed
/// in `seeds`, and writes overlays of the first video to `out` (when given). The first two
/// methods form Table I, the rest Table II.
#[allow(clippy::too_many_arguments)]
pub fn run(
    backend: &dyn Backend,
    gpu: Option<&crate::backend::gpu::GpuContext>,
    toolnet: &Graph,
    methods: &[Method],
    frames: u64,
    seeds: &[u64],
    difficulty: Difficulty,
    out: Option<&Path>,
    tick: &dyn Fn(),
) -> Result<TrackingReport> {
    if methods.len() < 3 {
        return Err(crate::error::Error::Invalid(
            "tracking demo: two single sources and at least one fusion method are needed".into(),
        ));
    }
    let mut scores: Vec<Vec<Vec<f64>>> = vec![Vec::new(); methods.len()];
    let mut watches: Vec<Stopwatch> = (0..=methods.len()).map(|_| Stopwatch::default()).collect();
    let (mut reinit, mut tip_occluded, mut occluded) = (0usize, 0usize, 0usize);
    let mut tips: Vec<TipAccumulator> = methods.iter().map(|_| TipAccumulator::default()).collect();
    let last = methods.len() - 1;
    let mut likelihood_backend = String::new();
    let mut total = 0usize;
    for (v, &seed) in seeds.iter().enumerate() {
        // Sequence 1 is the test video; the default weights were trained on other seeds.
        let (gen, seq) = endoscope_sequence(seed, 1, frames, difficulty)?;
        let camera = gen.config.camera.clone();
        let instrument = gen.config.instrument.clone();
        let (w, h) = (camera.width as usize, camera.height as usize);
        let mut plan = backend.compile(toolnet, &[[1, 3, h, w]])?;
        let out_shape = plan.output_shapes()[0];
        let (mw, mh) = (out_shape[3] as u32, out_shape[2] as u32);
        let mut trackers = Vec::new();
        for m in methods {
            let evaluator: Box<dyn LikelihoodEvaluator> = match (m.config.mode, gpu) {
                (Mode::Pf, Some(ctx)) => Box::new(
                    crate::fusion::gpu_likelihood::GpuEvaluator::new(ctx.clone())?,
                ),
                _ => Box::new(CpuEvaluator),
            };
            let mut cfg = m.config.clone();
            cfg.filter.seed = seed;
            trackers.push(Tracker::new(cfg, camera.clone(), &instrument, evaluator)?);
        }
        likelihood_backend = trackers[last].backend_name();
        let overlay_every = (frames / 4).max(1);
        for frame in &seq {
            let input = rgb_tensor(&frame.image);
            let conf = watches[0].time(|| plan.run(&[&input]))?;
            let conf = ModelKind::ToolNetC.confidence(conf.into_iter().next().expect("one output"));
            let map = ConfidenceMap::from_cnn_output(&conf, mw, mh, "ToolNet-C output")?;
            let gt: Vec<bool> = frame.mask.as_raw().iter().map(|&v| v > 127).collect();
            let pose = PoseInput::Camera(frame.measured_pose);
            occluded += frame.occluded as usize;
            let mut masks = Vec::new();
            for (i, tracker) in trackers.iter_mut().enumerate() {
                let (mask, record) =
                    watches[i + 1].time(|| tracker.process(frame.index, &pose, &map))?;
                let pred: Vec<f32> = mask.data.iter().map(|&v| v as f32).collect();
                let img = SegImage {
                    confidence: &pred,
                    ground_truth: &gt,
                    width: w,
                    height: h,
                };
                scores[i].push(seed000_image(&img, 0.5)?.to_vec());
                if methods[i].config.mode == Mode::Pf {
                    if i == last {
                        if let Some(f) = &record.filter {
                            reinit += f.unreliable as usize;
                        }
                        tip_occluded += record.tip.is_some_and(|t| t.occluded) as usize;
                    }
                    tips[i].add(
                        &camera,
                        frame.true_pose.translation,
                        frame.measured_pose.translation,
                        DVec3::from_array(record.position_mm),
                    );
                }
                masks.push(mask);
            }
            if let Some(out) = out.filter(|_| v == 0 && frame.index % overlay_every == 0) {
                write_overlay(frame, &masks, &gt, out)?;
            }
            total += 1;
            tick();
        }
    }
    let table = |i: usize| {
        let m = mean_scores(&scores[i]);
        // Every method but the raw projection needs the CNN map first.
        let extra = if methods[i].config.mode == Mode::Silhouette {
            0.0
        } else {
            watches[0].median_ms()
        };
        MethodScores {
            method: methods[i].name.clone(),
            dsc: 100.0 * m[0],
            iou: 100.0 * m[1],
            dsc_star: 100.0 * m[2],
            iou_star: 100.0 * m[3],
            ms_per_frame: watches[i + 1].median_ms() + extra,
        }
    };
    Ok(TrackingReport {
        seeds: seeds.to_vec(),
        frames: total,
        occluded_frames: occluded,
        single_sources: vec![table(0), table(1)],
        fusion: (2..methods.len()).map(table).collect(),
        reinitialisations: reinit,
        tip_occluded,
        tips: methods
            .iter()
            .zip(&tips)
            .filter(|(m, _)| m.config.mode == Mode::Pf)
            .map(|(m, t)| (m.name.clone(), t.finish()))
            .collect(),
        likelihood_backend,
    })
}

/// `[1, 3, h, w]` in [0, 255] (ToolNet-C scales to [−1, 1] itself).
pub fn rgb_tensor(img: &RgbImage) -> Tensor {
    let (w, h) = (img.width() as usize, img.height() as usize);
    let mut d = vec![0.0; 3 * w * h];
    for (i, px) in img.pixels().enumerate() {
        for c in 0..3 {
            d[c * w * h + i] = px[c] as f32;
        }
    }
    Tensor::new([1, 3, h, w], d).expect("image dimensions give the tensor length")
}

/// One overlay per method (prediction green, ground truth magenta), side by side, in the order
/// CNN, silhouette, template matching, Algorithm 1, default filter (as seed 000 Figs 5–6).
fn write_overlay(
    frame: &EndoscopeFrame,
    masks: &[crate::geometry::Mask],
    gt: &[bool],
    out: &Path,
) -> Result<()> {
    let (w, h) = (frame.image.width() as usize, frame.image.height() as usize);
    let panels: Vec<RgbImage> = masks
        .iter()
        .map(|m| {
            let mut img = frame.image.clone();
            let pred: Vec<bool> = m.data.iter().map(|&v| v > 0).collect();
            draw_contour(&mut img, gt, w, h, GROUND_TRUTH);
            draw_contour(
                &mut img,
                &pred,
                m.width as usize,
                m.height as usize,
                PREDICTION,
            );
            img
        })
        .collect();
    let path = out.join(format!("tracking_frame{:04}.png", frame.index));
    super::save_png(&side_by_side(&panels), &path)
}
