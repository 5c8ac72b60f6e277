//! End-to-end frames per second (part of `fusionseg bench all`): one instrument-tracking frame
//! (ToolNet-C at 320×240 + the particle filter with N_p = 50, seed 000's per-frame loop; on a
//! GPU also fused, the map never leaving the GPU and the frame one submission) and one
//! RGB–thermal detection frame (warp onto the thermal frame + WNet-S at 640×512 + boxes), with
//! the embedded default weights on every requested backend; and the trip alignment of one
//! coastal maritime trip (8 pairs at the demo's 160×128, features + stacked patches with their
//! refinement passes), which runs on the CPU.

use super::{backends, try_median_ms, Row};
use crate::align::raster::Raster;
use crate::align::{AlignOptions, TripAligner, TripOptions};
use crate::backend::gpu::{GpuBackend, GpuContext};
use crate::demo::embedded;
use crate::demo::tracking::rgb_tensor;
use crate::detect::boxes_from_confidence;
use crate::detect::rgbt_input::{model_inputs, prepare};
use crate::error::Result;
use crate::geometry::PoseInput;
use crate::nn::models::ModelKind;
use crate::synth::{
    endoscope_sequence, Difficulty, EndoscopeFrame, EndoscopeGenerator, KnobOverrides,
    MaritimeConfig, MaritimeGenerator,
};
use crate::tensor::Tensor;
use crate::tracking::device_map::DeviceMap;
use crate::tracking::gpu_likelihood::GpuEvaluator;
use crate::tracking::likelihood::ConfidenceMap;
use crate::tracking::tracker::{
    CpuEvaluator, FrameMap, LikelihoodEvaluator, Tracker, TrackerConfig,
};

use super::Options;

/// Runs the end-to-end benchmarks and returns their rows.
pub fn run(opts: &Options) -> Result<Vec<Row>> {
    let (gen, frames) =
        endoscope_sequence(11, 1, 8, Difficulty::Normal, &KnobOverrides::default())?;
    let toolnet = embedded::load(ModelKind::ToolNetC)?;
    let wnet = embedded::load(ModelKind::WNetS)?;
    let mgen = MaritimeGenerator::new(MaritimeConfig {
        seed: 11,
        trips: 1,
        frames: 2,
        scale: 1.0,
        night_fraction: 0.0,
        ..MaritimeConfig::default()
    })?;
    let pair = mgen.render(0, 0)?;
    let rgb = Raster::from_dynamic(&image::DynamicImage::ImageRgb8(pair.rgb));
    let thermal = Raster::from_dynamic(&image::DynamicImage::ImageLuma16(pair.thermal));
    let h_rt = mgen.true_rgb_to_thermal(0);
    let size = (thermal.width, thermal.height);

    let mut rows = Vec::new();
    for b in backends(opts, "bench all")? {
        let camera = gen.config.camera.clone();
        let (w, h) = (camera.width as usize, camera.height as usize);
        let mut plan = b.backend.compile(&toolnet, &[[1, 3, h, w]])?;
        let [_, _, mh, mw] = plan.output_shapes()[0];
        let evaluator: Box<dyn LikelihoodEvaluator> = match &b.context {
            Some(ctx) => Box::new(GpuEvaluator::new(ctx.clone())?),
            None => Box::new(CpuEvaluator),
        };
        let mut tracker = Tracker::new(
            TrackerConfig::default(),
            camera,
            &gen.config.instrument,
            evaluator,
        )?;
        let inputs: Vec<_> = frames.iter().map(|f| rgb_tensor(&f.image)).collect();
        let mut i = 0usize;
        let mut submissions = SubmissionCount::new(b.context.as_ref(), WARMUP);
        let ms = try_median_ms(WARMUP, b.runs, || {
            let k = i % frames.len();
            i += 1;
            submissions.frame(|| {
                let y = plan.run(&[&inputs[k]])?;
                let map = ConfidenceMap::from_cnn_output(&y[0], mw as u32, mh as u32, "ToolNet-C")?;
                let pose = PoseInput::Camera(frames[k].measured_pose);
                tracker.process(frames[k].index, &pose, &map)?;
                Ok(())
            })
        })?;
        rows.push(Row {
            group: "e2e".into(),
            name: "track: ToolNet-C 320×240 + PF N_p=50".into(),
            backend: b.backend.name(),
            median_ms: ms,
            gflops: None,
            note: format!("{:.1} frames/s{}", 1e3 / ms, submissions.note()),
        });
        if let Some(ctx) = &b.context {
            rows.push(fused_tracking_row(
                ctx, &toolnet, &gen, &frames, &inputs, b.runs,
            )?);
        }

        let prepared = prepare(&rgb, &thermal, &h_rt, size)?;
        let shapes: Vec<_> = model_inputs(ModelKind::WNetS, &prepared)?
            .iter()
            .map(|t| t.shape())
            .collect();
        let mut plan = b.backend.compile(&wnet, &shapes)?;
        let ms = try_median_ms(1, b.runs, || {
            let p = prepare(&rgb, &thermal, &h_rt, size)?;
            let x = model_inputs(ModelKind::WNetS, &p)?;
            let y = plan.run(&[&x[0], &x[1]])?;
            let conf = ModelKind::WNetS.confidence(y.into_iter().next().expect("one output"));
            boxes_from_confidence(conf.data(), conf.w(), conf.h(), 0.5, 2)?;
            Ok(())
        })?;
        rows.push(Row {
            group: "e2e".into(),
            name: "detect: warp + WNet-S 640×512 + boxes".into(),
            backend: b.backend.name(),
            median_ms: ms,
            gflops: None,
            note: format!("{:.1} frames/s", 1e3 / ms),
        });
    }
    rows.push(trip_alignment_row(opts.runs)?);
    Ok(rows)
}

/// Warm-up frames of the tracking rows.
const WARMUP: usize = 2;

/// Queue submissions per timed frame on a GPU context (none on the CPU).
struct SubmissionCount<'c> {
    ctx: Option<&'c GpuContext>,
    warmup: usize,
    seen: usize,
    submissions: u64,
}

impl<'c> SubmissionCount<'c> {
    fn new(ctx: Option<&'c GpuContext>, warmup: usize) -> Self {
        Self {
            ctx,
            warmup,
            seen: 0,
            submissions: 0,
        }
    }

    /// Runs one frame, counting its submissions once the warm-up frames are past.
    fn frame(&mut self, f: impl FnOnce() -> Result<()>) -> Result<()> {
        let before = self.ctx.map(GpuContext::submission_count);
        f()?;
        self.seen += 1;
        if let (Some(ctx), Some(b), true) = (self.ctx, before, self.seen > self.warmup) {
            self.submissions += ctx.submission_count() - b;
        }
        Ok(())
    }

    /// `", N submissions/frame"` on a GPU, empty on the CPU.
    fn note(&self) -> String {
        let timed = self.seen.saturating_sub(self.warmup).max(1);
        match self.ctx {
            Some(_) => format!(
                ", {:.2} submissions/frame",
                self.submissions as f64 / timed as f64
            ),
            None => String::new(),
        }
    }
}

/// The tracking frame fused on the GPU: ToolNet-C's map stays in its plan's output buffer
/// and the forward pass, the tip check's map rows and all N_p likelihoods go in one submission
/// ([`DeviceMap`]).
fn fused_tracking_row(
    ctx: &GpuContext,
    toolnet: &crate::nn::graph::Graph,
    gen: &EndoscopeGenerator,
    frames: &[EndoscopeFrame],
    inputs: &[Tensor],
    runs: usize,
) -> Result<Row> {
    let camera = gen.config.camera.clone();
    let (w, h) = (camera.width as usize, camera.height as usize);
    let plan = GpuBackend::from_context(ctx.clone()).compile_gpu(toolnet, &[[1, 3, h, w]])?;
    let mut tracker = Tracker::new(
        TrackerConfig::default(),
        camera,
        &gen.config.instrument,
        Box::new(GpuEvaluator::new(ctx.clone())?),
    )?;
    let mut i = 0usize;
    let mut submissions = SubmissionCount::new(Some(ctx), WARMUP);
    let ms = try_median_ms(WARMUP, runs, || {
        let k = i % frames.len();
        i += 1;
        submissions.frame(|| {
            let mut map = DeviceMap::new(&plan, &inputs[k])?;
            let pose = PoseInput::Camera(frames[k].measured_pose);
            tracker.process_map(frames[k].index, &pose, FrameMap::Device(&mut map))?;
            Ok(())
        })
    })?;
    Ok(Row {
        group: "e2e".into(),
        name: "track fused: ToolNet-C 320×240 + PF N_p=50, map on the GPU".into(),
        backend: format!("gpu: {}", ctx.describe()),
        median_ms: ms,
        gflops: None,
        note: format!("{:.1} frames/s{}", 1e3 / ms, submissions.note()),
    })
}

/// `TripAligner` over one coastal trip of 8 pairs at 160×128 (every pair added, then the
/// estimate with its refinement passes).
fn trip_alignment_row(runs: usize) -> Result<Row> {
    const PAIRS: usize = 8;
    let gen = MaritimeGenerator::new(MaritimeConfig {
        seed: 7,
        trips: 1,
        frames: PAIRS,
        scale: 0.25,
        night_fraction: 0.0,
        coast_fraction: 1.0,
        fog_fraction: 0.0,
        glare_fraction: 0.0,
        ..MaritimeConfig::default()
    })?;
    let pairs: Vec<(Raster, Raster)> = (0..PAIRS)
        .map(|f| {
            let fr = gen.render(0, f)?;
            Ok((
                Raster::from_dynamic(&image::DynamicImage::ImageRgb8(fr.rgb)),
                Raster::from_dynamic(&image::DynamicImage::ImageLuma16(fr.thermal)),
            ))
        })
        .collect::<Result<_>>()?;
    let options = AlignOptions {
        calibration: Some(gen.calibration.clone()),
        ..AlignOptions::default()
    };
    let ms = try_median_ms(1, runs, || {
        let mut acc = TripAligner::new(options.clone(), TripOptions::default());
        for (rgb, thermal) in &pairs {
            acc.add_pair(rgb, thermal)?;
        }
        acc.estimate()?;
        Ok(())
    })?;
    Ok(Row {
        group: "e2e".into(),
        name: format!("align trip: {PAIRS} pairs 160×128, features + stacked patches"),
        backend: format!("cpu ({} threads)", rayon::current_num_threads()),
        median_ms: ms,
        gflops: None,
        note: format!("{:.1} ms/pair", ms / PAIRS as f64),
    })
}
