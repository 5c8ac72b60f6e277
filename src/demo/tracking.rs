//! Demo part 1, instrument tracking (seed 000): the four segmentation methods of Tables I–II
//! (ToolNet-C with DCGAN and with FCAE features, ToolNet-H [14], GBDT [10]) on synthetic
//! endoscope test videos, the raw silhouette projection, and every method fused with the
//! projected silhouette by the particle filter (this project's default configuration) and by
//! template matching [21], plus Algorithm 1 as published on the first method; scored against
//! the ground truth as Tables I and II do, with the tip errors of the kinematic and the
//! refined poses.

use super::overlay::{draw_contour, side_by_side, GROUND_TRUTH, PREDICTION};
use super::segmenter::{Compiled, Segmenter};
use super::Stopwatch;
use crate::backend::Backend;
use crate::error::{Error, Result};
use crate::geometry::PoseInput;
use crate::metrics::segmentation::{mean_scores, seed000_image, SegImage};
use crate::synth::{endoscope_sequence, Difficulty, EndoscopeFrame, KnobOverrides};
use crate::tensor::Tensor;
use crate::tracking::likelihood::ConfidenceMap;
use crate::tracking::tracker::{
    CpuEvaluator, FrameMap, LikelihoodEvaluator, Mode, Tracker, TrackerConfig,
};
use glam::DVec3;
use image::RgbImage;
use serde::Serialize;
use std::path::Path;

/// Mean seed-000 scores of one method over the test frames (percentages).
#[derive(Clone, Debug, Serialize)]
pub struct MethodScores {
    /// Method as the tables name it.
    pub method: String,
    /// The segmentation method whose map it uses (empty for the silhouette projection).
    pub segmentation: String,
    /// How the map is used: CNN alone, silhouette alone, template matching or particle filter.
    pub mode: Mode,
    /// mDSC.
    pub dsc: f64,
    /// mIoU.
    pub iou: f64,
    /// mDSC* (far outliers removed).
    pub dsc_star: f64,
    /// mIoU*.
    pub iou_star: f64,
    /// Median milliseconds per frame for this method's own work (its map included).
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
    /// Every frame's errors, in frame order (not serialised: the means above are the report).
    #[serde(skip)]
    pub samples: Vec<TipSample>,
}

/// One pose's tip error on one frame, split along the instrument's projected shaft.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct TipOffset {
    /// Image-plane distance to the true tip (px).
    pub px: f64,
    /// Image-plane error along the true shaft's projection, positive towards the handle
    /// (a silhouette pulled back along the shaft) (px).
    pub along_px: f64,
    /// Image-plane error across the shaft's projection (px, signed).
    pub across_px: f64,
    /// Depth error along the optical axis (mm, signed: positive = farther than the truth).
    pub depth_mm: f64,
}

impl TipOffset {
    /// The error of tip position `p` against the true pose (tip at its origin, shaft along +z
    /// towards the handle), seen by `camera`; `None` where either projects nowhere.
    pub fn of(
        camera: &crate::geometry::Camera,
        truth: &crate::geometry::RigidTransform,
        p: DVec3,
    ) -> Option<Self> {
        let t = camera.project(truth.translation)?;
        let handle = camera.project(truth.translation + truth.rotation.col(2) * 10.0)?;
        let r = camera.project(p)?;
        let axis = (handle - t).normalize_or_zero();
        let off = r - t;
        Some(Self {
            px: off.length(),
            along_px: off.dot(axis),
            across_px: off.perp_dot(axis),
            depth_mm: p.z - truth.translation.z,
        })
    }
}

/// One frame's tip errors for one particle-filter configuration.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct TipSample {
    /// Seed of the test video.
    pub seed: u64,
    /// Frame index in the video.
    pub frame: u64,
    /// The generator hid part of the instrument behind tissue on this frame (ground truth).
    pub occluded: bool,
    /// The tracker judged the tip occluded.
    pub judged_occluded: bool,
    /// The filter was held on this frame.
    pub held: bool,
    /// The observation was unreliable (max weight < τ).
    pub unreliable: bool,
    /// The kinematic pose's error.
    pub kinematic: TipOffset,
    /// The refined pose's error.
    pub refined: TipOffset,
}

/// Tip error accumulator of one particle-filter configuration.
#[derive(Default)]
struct TipAccumulator {
    samples: Vec<TipSample>,
}

impl TipAccumulator {
    fn add(
        &mut self,
        camera: &crate::geometry::Camera,
        frame: &EndoscopeFrame,
        seed: u64,
        record: &crate::tracking::tracker::FrameRecord,
    ) {
        let truth = &frame.true_pose;
        let at = |p: DVec3| TipOffset::of(camera, truth, p);
        let (Some(kinematic), Some(refined)) = (
            at(frame.measured_pose.translation),
            at(DVec3::from_array(record.position_mm)),
        ) else {
            return;
        };
        let f = record.filter.as_ref();
        self.samples.push(TipSample {
            seed,
            frame: frame.index,
            occluded: frame.occluded,
            judged_occluded: record.tip.is_some_and(|t| t.occluded),
            held: f.is_some_and(|f| f.held),
            unreliable: f.is_some_and(|f| f.unreliable),
            kinematic,
            refined,
        });
    }
    fn finish(self) -> TipErrors {
        let n = self.samples.len().max(1) as f64;
        let mean = |f: &dyn Fn(&TipSample) -> f64| self.samples.iter().map(f).sum::<f64>() / n;
        TipErrors {
            kinematic_px: mean(&|s| s.kinematic.px),
            refined_px: mean(&|s| s.refined.px),
            improved_share: mean(&|s| (s.refined.px < s.kinematic.px) as u8 as f64),
            kinematic_depth_mm: mean(&|s| s.kinematic.depth_mm.abs()),
            refined_depth_mm: mean(&|s| s.refined.depth_mm.abs()),
            samples: self.samples,
        }
    }
}

/// One row of the tables: a name, the segmentation method whose map it reads and the tracker
/// configuration behind it.
#[derive(Clone, Debug)]
pub struct Method {
    /// Name as the tables print it.
    pub name: String,
    /// Index of the segmentation source (see [`run`]) whose map the tracker reads; the
    /// silhouette projection ignores the map.
    pub source: usize,
    /// Tracker settings (the filter's seed is set per video).
    pub config: TrackerConfig,
}

/// A segmentation method as the tables name it, with its weights.
#[derive(Clone, Debug)]
pub struct Source {
    /// Name (`ToolNet-C with DCGAN`, …).
    pub name: String,
    /// The method.
    pub segmenter: Segmenter,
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
    /// Table I: the methods without fusion (CNN-only and silhouette rows), in method order.
    pub single_sources: Vec<MethodScores>,
    /// Table II: the fusion rows (particle filter, template matching), in method order.
    pub fusion: Vec<MethodScores>,
    /// Frames on which the first particle filter found the observation unreliable (max
    /// weight below τ), discounted its estimate by σ and re-initialised on the next frame.
    pub reinitialisations: usize,
    /// Frames on which the first particle filter judged the tip occluded.
    pub tip_occluded: usize,
    /// Tip errors of every particle-filter method, in table order.
    pub tips: Vec<(String, TipErrors)>,
    /// Likelihood backend of the particle filter.
    pub likelihood_backend: String,
}

/// The demo's rows for `sources` (the first is the seed's best, ToolNet-C with DCGAN): Table I
/// with every source alone and the silhouette projection; Table II with every source fused by
/// the default particle filter, then by template matching; last, Algorithm 1 as published on
/// the first source.
pub fn table_methods(sources: &[Source]) -> Vec<Method> {
    let plain = |mode| TrackerConfig {
        mode,
        ..Default::default()
    };
    let mut m: Vec<Method> = Vec::new();
    for (i, s) in sources.iter().enumerate() {
        m.push(Method {
            name: s.name.clone(),
            source: i,
            config: plain(Mode::Cnn),
        });
    }
    m.push(Method {
        name: "Silhouette projection".into(),
        source: 0,
        config: plain(Mode::Silhouette),
    });
    for (label, mode) in [("PF", Mode::Pf), ("TM", Mode::Template)] {
        for (i, s) in sources.iter().enumerate() {
            m.push(Method {
                name: format!("{label} + {}", s.name),
                source: i,
                config: plain(mode),
            });
        }
    }
    if let Some(first) = sources.first() {
        m.push(Method {
            name: format!("PF Alg. 1 + {}", first.name),
            source: 0,
            config: TrackerConfig::algorithm1(Mode::Pf),
        });
    }
    m
}

/// Default weights of the seed-000 rows that `super::embedded` does not hold: `(row name,
/// asset path, bytes)` (regeneration commands in docs/training.md).
const EMBEDDED_SEED000: [(&str, &str, &[u8]); 3] = [
    (
        DCGAN_ROW,
        "assets/models/toolnet-c-dcgan.safetensors",
        include_bytes!("../../assets/models/toolnet-c-dcgan.safetensors"),
    ),
    (
        "ToolNet-H [14]",
        "assets/models/toolnet-h.safetensors",
        include_bytes!("../../assets/models/toolnet-h.safetensors"),
    ),
    (
        "GBDT [10]",
        "assets/models/gbdt.json",
        include_bytes!("../../assets/models/gbdt.json"),
    ),
];

/// Name of the seed's best row.
pub const DCGAN_ROW: &str = "ToolNet-C with DCGAN";

/// The four segmentation methods of seed 000 Table I in its order, with the embedded default
/// weights; `dcgan` replaces the ToolNet-C with DCGAN weights by a file's.
pub fn default_sources(dcgan: Option<&Path>) -> Result<Vec<Source>> {
    let embedded = |i: usize| -> Result<Source> {
        let (name, path, bytes) = EMBEDDED_SEED000[i];
        Ok(Source {
            name: name.into(),
            segmenter: Segmenter::from_bytes(bytes, Path::new(path))?,
        })
    };
    let first = match dcgan {
        Some(p) => Source {
            name: DCGAN_ROW.into(),
            segmenter: Segmenter::load(p)?,
        },
        None => embedded(0)?,
    };
    Ok(vec![
        first,
        Source {
            name: "ToolNet-C with FCAE".into(),
            segmenter: Segmenter::Cnn {
                kind: crate::nn::models::ModelKind::ToolNetC,
                graph: super::embedded::load(crate::nn::models::ModelKind::ToolNetC)?,
            },
        },
        embedded(1)?,
        embedded(2)?,
    ])
}

fn in_table_one(mode: Mode) -> bool {
    matches!(mode, Mode::Cnn | Mode::Silhouette)
}

/// Runs `methods` on `frames` synthetic test frames of the test video (video 2) of each seed
/// in `seeds`, each segmentation source of `sources` once per frame, and writes overlays of the
/// first video to `out` (when given). Methods that use a map alone (CNN, silhouette) form
/// Table I, the fusion methods Table II.
#[allow(clippy::too_many_arguments)]
pub fn run(
    backend: &dyn Backend,
    gpu: Option<&crate::backend::gpu::GpuContext>,
    sources: &[Source],
    methods: &[Method],
    frames: u64,
    seeds: &[u64],
    difficulty: Difficulty,
    overrides: &KnobOverrides,
    out: Option<&Path>,
    tick: &dyn Fn(),
) -> Result<TrackingReport> {
    if sources.is_empty()
        || !methods.iter().any(|m| in_table_one(m.config.mode))
        || methods.iter().all(|m| in_table_one(m.config.mode))
    {
        return Err(Error::Invalid(
            "tracking demo: a segmentation source, a single-source row and a fusion row are needed"
                .into(),
        ));
    }
    if let Some(m) = methods.iter().find(|m| m.source >= sources.len()) {
        return Err(Error::Invalid(format!(
            "tracking demo: method '{}' reads source {}, there are {}",
            m.name,
            m.source,
            sources.len()
        )));
    }
    let mut scores: Vec<Vec<Vec<f64>>> = vec![Vec::new(); methods.len()];
    let mut map_watches: Vec<Stopwatch> = sources.iter().map(|_| Stopwatch::default()).collect();
    let mut watches: Vec<Stopwatch> = methods.iter().map(|_| Stopwatch::default()).collect();
    let (mut reinit, mut tip_occluded, mut occluded) = (0usize, 0usize, 0usize);
    let mut tips: Vec<TipAccumulator> = methods.iter().map(|_| TipAccumulator::default()).collect();
    let first_pf = methods.iter().position(|m| m.config.mode == Mode::Pf);
    let mut likelihood_backend = String::new();
    let mut total = 0usize;
    for (v, &seed) in seeds.iter().enumerate() {
        // Sequence 1 is the test video; the default weights were trained on other seeds.
        let (gen, seq) = endoscope_sequence(seed, 1, frames, difficulty, overrides)?;
        let camera = gen.config.camera.clone();
        let instrument = gen.config.instrument.clone();
        let (w, h) = (camera.width as usize, camera.height as usize);
        let mut compiled = sources
            .iter()
            .map(|s| match gpu {
                Some(ctx) => s.segmenter.compile_gpu(ctx, w, h),
                None => s.segmenter.compile(backend, None, w, h),
            })
            .collect::<Result<Vec<_>>>()?;
        let mut trackers = Vec::new();
        for m in methods {
            let evaluator: Box<dyn LikelihoodEvaluator> = match (m.config.mode, gpu) {
                (Mode::Pf, Some(ctx)) => Box::new(
                    crate::tracking::gpu_likelihood::GpuEvaluator::new(ctx.clone())?,
                ),
                _ => Box::new(CpuEvaluator),
            };
            let mut cfg = m.config.clone();
            cfg.filter.seed = seed;
            trackers.push(Tracker::new(cfg, camera.clone(), &instrument, evaluator)?);
        }
        if let Some(i) = first_pf {
            likelihood_backend = trackers[i].backend_name();
        }
        let overlay_every = (frames / 4).max(1);
        for frame in &seq {
            let input = rgb_tensor(&frame.image);
            // A GPU CNN's map stays in its plan's output buffer, where the particle-filter rows
            // score it; it is still read back once (timed with the CNN), because the Table I
            // rows, the template-matching rows and the overlays read it on the host.
            let mut device_maps = Vec::with_capacity(sources.len());
            let mut planes = Vec::with_capacity(sources.len());
            for (k, c) in compiled.iter_mut().enumerate() {
                if !c.keeps_map_on_gpu() {
                    let conf = map_watches[k].time(|| c.run(&input))?;
                    let [_, _, mh, mw] = conf.shape();
                    let (mw, mh) = (mw as u32, mh as u32);
                    let map = ConfidenceMap::from_cnn_output(&conf, mw, mh, &sources[k].name)?;
                    planes.push((map.data.to_vec(), mw, mh));
                    device_maps.push(None);
                    continue;
                }
                let c: &Compiled = c;
                let mut dm = c.device_map(&input)?;
                let plane = map_watches[k].time(|| dm.host().map(|m| m.data.to_vec()))?;
                planes.push((plane, dm.width(), dm.height()));
                device_maps.push(Some(dm));
            }
            let maps = planes
                .iter()
                .zip(sources)
                .map(|((p, mw, mh), s)| ConfidenceMap::new(*mw, *mh, p, &s.name))
                .collect::<Result<Vec<_>>>()?;
            let gt: Vec<bool> = frame.mask.as_raw().iter().map(|&v| v > 127).collect();
            let pose = PoseInput::Camera(frame.measured_pose);
            occluded += frame.occluded as usize;
            let mut masks = Vec::new();
            for (i, tracker) in trackers.iter_mut().enumerate() {
                let src = methods[i].source;
                let map = match (&mut device_maps[src], methods[i].config.mode) {
                    (Some(dm), Mode::Pf) => FrameMap::Device(dm),
                    _ => FrameMap::Host(&maps[src]),
                };
                let (mask, record) =
                    watches[i].time(|| tracker.process_map(frame.index, &pose, map))?;
                let pred: Vec<f32> = mask.data.iter().map(|&v| v as f32).collect();
                let img = SegImage {
                    confidence: &pred,
                    ground_truth: &gt,
                    width: w,
                    height: h,
                };
                scores[i].push(seed000_image(&img, 0.5)?.to_vec());
                if methods[i].config.mode == Mode::Pf {
                    if Some(i) == first_pf {
                        if let Some(f) = &record.filter {
                            reinit += f.unreliable as usize;
                        }
                        tip_occluded += record.tip.is_some_and(|t| t.occluded) as usize;
                    }
                    tips[i].add(&camera, frame, seed, &record);
                }
                masks.push(mask);
            }
            if let Some(out) = out.filter(|_| v == 0 && frame.index % overlay_every == 0) {
                write_overlay(frame, methods, &masks, &gt, out)?;
            }
            total += 1;
            tick();
        }
    }
    let row = |i: usize| {
        let m = mean_scores(&scores[i]);
        let method = &methods[i];
        let silhouette = method.config.mode == Mode::Silhouette;
        // Every method but the raw projection needs its map first.
        let extra = if silhouette {
            0.0
        } else {
            map_watches[method.source].median_ms()
        };
        MethodScores {
            method: method.name.clone(),
            segmentation: if silhouette {
                String::new()
            } else {
                sources[method.source].name.clone()
            },
            mode: method.config.mode,
            dsc: 100.0 * m[0],
            iou: 100.0 * m[1],
            dsc_star: 100.0 * m[2],
            iou_star: 100.0 * m[3],
            ms_per_frame: watches[i].median_ms() + extra,
        }
    };
    let (one, two): (Vec<usize>, Vec<usize>) =
        (0..methods.len()).partition(|&i| in_table_one(methods[i].config.mode));
    Ok(TrackingReport {
        seeds: seeds.to_vec(),
        frames: total,
        occluded_frames: occluded,
        single_sources: one.into_iter().map(row).collect(),
        fusion: two.into_iter().map(row).collect(),
        reinitialisations: reinit,
        tip_occluded,
        tips: methods
            .iter()
            .zip(tips)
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

/// Overlays (prediction green, ground truth magenta) side by side, as seed 000 Figs 5–6: every
/// Table I row, then the first particle-filter and the first template-matching row.
fn write_overlay(
    frame: &EndoscopeFrame,
    methods: &[Method],
    masks: &[crate::geometry::Mask],
    gt: &[bool],
    out: &Path,
) -> Result<()> {
    let (w, h) = (frame.image.width() as usize, frame.image.height() as usize);
    let first = |mode: Mode| methods.iter().position(|m| m.config.mode == mode);
    let mut shown: Vec<usize> = (0..methods.len())
        .filter(|&i| in_table_one(methods[i].config.mode))
        .collect();
    shown.extend(first(Mode::Pf));
    shown.extend(first(Mode::Template));
    let panels: Vec<RgbImage> = shown
        .iter()
        .map(|&i| &masks[i])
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
