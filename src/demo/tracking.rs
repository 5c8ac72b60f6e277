//! Demo part 1, instrument tracking (seed 000): ToolNet-C on a synthetic endoscope test
//! sequence, the raw silhouette projection, template matching [21] and the particle filter
//! (Algorithm 1), scored against the ground truth as Tables I and II do.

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

/// What the tracking part measured.
#[derive(Clone, Debug, Serialize)]
pub struct TrackingReport {
    /// Test frames evaluated.
    pub frames: usize,
    /// Table I: the CNN alone vs the silhouette projection alone.
    pub single_sources: Vec<MethodScores>,
    /// Table II: fusion by template matching and by the particle filter.
    pub fusion: Vec<MethodScores>,
    /// Frames on which the particle filter found the observation unreliable (max weight below
    /// τ), discounted its estimate by σ and re-initialised on the next frame.
    pub reinitialisations: usize,
    /// Mean ‖true − measured‖ position error of the kinematics (mm).
    pub kinematic_error_mm: f64,
    /// Mean ‖true − refined‖ position error after the particle filter (mm).
    pub refined_error_mm: f64,
    /// Likelihood backend of the particle filter.
    pub likelihood_backend: String,
}

/// Runs the tracking part on `frames` synthetic test frames and writes overlays to `out`.
pub fn run(
    backend: &dyn Backend,
    gpu: Option<&crate::backend::gpu::GpuContext>,
    toolnet: &Graph,
    frames: u64,
    seed: u64,
    out: &Path,
    tick: &dyn Fn(),
) -> Result<TrackingReport> {
    // Sequence 1 is the test video (sequence 0 is the one the defaults were trained on).
    let (gen, seq) = endoscope_sequence(seed, 1, frames, Difficulty::Normal)?;
    let camera = gen.config.camera.clone();
    let instrument = gen.config.instrument.clone();
    let (w, h) = (camera.width as usize, camera.height as usize);
    let mut plan = backend.compile(toolnet, &[[1, 3, h, w]])?;
    let out_shape = plan.output_shapes()[0];
    let (mw, mh) = (out_shape[3] as u32, out_shape[2] as u32);

    let modes = [
        (Mode::Cnn, "ToolNet-C (CNN only)"),
        (Mode::Silhouette, "Silhouette projection"),
        (Mode::Template, "Template matching [21]"),
        (Mode::Pf, "Particle filter (ours)"),
    ];
    let mut trackers = Vec::new();
    for (mode, _) in modes {
        let evaluator: Box<dyn LikelihoodEvaluator> = match (mode, gpu) {
            (Mode::Pf, Some(ctx)) => Box::new(crate::fusion::gpu_likelihood::GpuEvaluator::new(
                ctx.clone(),
            )?),
            _ => Box::new(CpuEvaluator),
        };
        let cfg = TrackerConfig {
            mode,
            filter: crate::fusion::filter::FilterConfig {
                seed,
                ..Default::default()
            },
            ..Default::default()
        };
        trackers.push(Tracker::new(cfg, camera.clone(), &instrument, evaluator)?);
    }
    let likelihood_backend = trackers[3].backend_name();

    let mut scores: Vec<Vec<Vec<f64>>> = vec![Vec::new(); modes.len()];
    let mut watches: Vec<Stopwatch> = (0..=modes.len()).map(|_| Stopwatch::default()).collect();
    let (mut reinit, mut kin_err, mut ref_err) = (0usize, 0.0f64, 0.0f64);
    let overlay_every = (frames / 4).max(1);
    for frame in &seq {
        let input = rgb_tensor(&frame.image);
        let conf = watches[0].time(|| plan.run(&[&input]))?;
        let conf = ModelKind::ToolNetC.confidence(conf.into_iter().next().expect("one output"));
        let map = ConfidenceMap::from_cnn_output(&conf, mw, mh, "ToolNet-C output")?;
        let gt: Vec<bool> = frame.mask.as_raw().iter().map(|&v| v > 127).collect();
        let pose = PoseInput::Camera(frame.measured_pose);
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
            if modes[i].0 == Mode::Pf {
                if let Some(f) = &record.filter {
                    reinit += f.unreliable as usize;
                }
                let truth = frame.true_pose.translation;
                ref_err += (glam::DVec3::from_array(record.position_mm) - truth).length();
                kin_err += (frame.measured_pose.translation - truth).length();
            }
            masks.push(mask);
        }
        if frame.index % overlay_every == 0 {
            write_overlay(frame, &masks, &gt, out)?;
        }
        tick();
    }
    let n = seq.len().max(1) as f64;
    let table = |i: usize| {
        let m = mean_scores(&scores[i]);
        // Every method but the raw projection needs the CNN map first.
        let extra = if modes[i].0 == Mode::Silhouette {
            0.0
        } else {
            watches[0].median_ms()
        };
        MethodScores {
            method: modes[i].1.to_string(),
            dsc: 100.0 * m[0],
            iou: 100.0 * m[1],
            dsc_star: 100.0 * m[2],
            iou_star: 100.0 * m[3],
            ms_per_frame: watches[i + 1].median_ms() + extra,
        }
    };
    Ok(TrackingReport {
        frames: seq.len(),
        single_sources: vec![table(0), table(1)],
        fusion: vec![table(2), table(3)],
        reinitialisations: reinit,
        kinematic_error_mm: kin_err / n,
        refined_error_mm: ref_err / n,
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
/// CNN, silhouette, template matching, particle filter (as seed 000 Figs 5–6).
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
