//! Per-frame tracking: kinematic pose + confidence map → refined pose and the final mask M* at
//! full input resolution (seed 000 §V: "the refined position P + e* determines M*"), for the four
//! modes `fusionseg track` offers: particle filter, template matching [21], raw silhouette
//! projection, raw CNN. The map comes on the host or, from a GPU plan, as a [`DeviceMap`] that
//! the particle filter scores in place (see [`FrameMap`]).

use super::device_map::DeviceMap;
use super::filter::{FilterConfig, FrameEstimate, ParticleFilter, StepDirections};
use super::gpu_likelihood::{silhouettes, GpuLikelihood};
use super::likelihood::{ConfidenceMap, LikelihoodContext, ParticleScene, DEFAULT_KERNEL};
use super::occlusion::{check_tip, InstrumentParts, OcclusionConfig, OcclusionPolicy, TipCheck};
use super::template::{TemplateMatch, TemplateMatcher};
use crate::error::{Error, Result};
use crate::geometry::projection::PosedInstrument;
use crate::geometry::{Camera, Instrument, Mask, PoseInput, RigidTransform, RowSpans, SurfaceGrid};
use glam::{DVec2, DVec3};
use serde::Serialize;

/// Fusion mode.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Mode {
    /// Particle filter (Algorithm 1).
    Pf,
    /// Template matching baseline [21].
    Template,
    /// The projected silhouette at the raw kinematic pose.
    Silhouette,
    /// The CNN map thresholded (0.7, seed 000 §VI.D) and upsampled (nearest).
    Cnn,
}

impl std::str::FromStr for Mode {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        match s {
            "pf" => Ok(Mode::Pf),
            "template" => Ok(Mode::Template),
            "silhouette" => Ok(Mode::Silhouette),
            "cnn" => Ok(Mode::Cnn),
            _ => Err(Error::Invalid(format!(
                "unknown mode {s:?} (pf, template, silhouette, cnn)"
            ))),
        }
    }
}

/// Scores particle offsets with eq. (4) on some backend.
pub trait LikelihoodEvaluator {
    /// Backend name for reports.
    fn name(&self) -> String;
    /// One likelihood per offset for `scene` on `map` (the same map `scene` was built from).
    fn evaluate(
        &mut self,
        scene: &ParticleScene,
        map: &ConfidenceMap,
        offsets: &[DVec3],
    ) -> Result<Vec<f64>>;
    /// The GPU kernel that scores a [`DeviceMap`] in place (None: this evaluator cannot, and the
    /// tracker refuses device-resident maps in the particle-filter mode).
    fn device_scorer(&mut self) -> Option<&mut GpuLikelihood> {
        None
    }
}

/// One frame's foreground confidence map S(I)₂ as the tracker receives it.
pub enum FrameMap<'m, 'a> {
    /// On the host.
    Host(&'m ConfidenceMap<'a>),
    /// Where a GPU plan leaves it: the particle filter records the plan, the rows its tip check
    /// reads and every likelihood in one submission; the CNN and template modes read it back.
    Device(&'m mut DeviceMap<'a>),
}

impl FrameMap<'_, '_> {
    /// Map width and height.
    pub fn size(&self) -> (u32, u32) {
        match self {
            FrameMap::Host(m) => (m.width, m.height),
            FrameMap::Device(d) => (d.width(), d.height()),
        }
    }

    /// The map on the host (a device map is read back once).
    pub fn host(&mut self) -> Result<ConfidenceMap<'_>> {
        match self {
            FrameMap::Host(m) => Ok(**m),
            FrameMap::Device(d) => d.host(),
        }
    }
}

/// The fast CPU path (rayon over particles).
pub struct CpuEvaluator;

impl LikelihoodEvaluator for CpuEvaluator {
    fn name(&self) -> String {
        format!("cpu ({} threads)", rayon::current_num_threads())
    }
    fn evaluate(
        &mut self,
        scene: &ParticleScene,
        _map: &ConfidenceMap,
        offsets: &[DVec3],
    ) -> Result<Vec<f64>> {
        Ok(scene.likelihoods(offsets))
    }
}

/// Tracker settings.
#[derive(Clone, Debug)]
pub struct TrackerConfig {
    /// Fusion mode.
    pub mode: Mode,
    /// Particle-filter parameters.
    pub filter: FilterConfig,
    /// What the particle filter does when the tip is occluded.
    pub occlusion: OcclusionConfig,
    /// κ size for eq. (4).
    pub kernel: usize,
    /// Template-matching search.
    pub template: TemplateMatcher,
    /// Binarisation threshold of the CNN mode.
    pub cnn_threshold: f32,
}

impl TrackerConfig {
    /// Seed 000 exactly: Algorithm 1 with §VI.E's parameters, no occlusion handling.
    pub fn algorithm1(mode: Mode) -> Self {
        Self {
            mode,
            filter: FilterConfig::algorithm1(),
            occlusion: OcclusionConfig {
                policy: OcclusionPolicy::Ignore,
                ..OcclusionConfig::default()
            },
            ..Self::default()
        }
    }
}

impl Default for TrackerConfig {
    fn default() -> Self {
        Self {
            mode: Mode::Pf,
            filter: FilterConfig::default(),
            occlusion: OcclusionConfig::default(),
            kernel: DEFAULT_KERNEL,
            template: TemplateMatcher::default(),
            cnn_threshold: 0.7,
        }
    }
}

/// One frame's result record (written to the CSV/JSON of `fusionseg track`).
#[derive(Clone, Debug, Serialize)]
pub struct FrameRecord {
    /// Frame index.
    pub frame: u64,
    /// Mode that produced it.
    pub mode: Mode,
    /// Estimated position error e* (mm, camera frame); zero outside the pf mode.
    pub error_mm: [f64; 3],
    /// Refined instrument position P + e* (mm, camera frame).
    pub position_mm: [f64; 3],
    /// Refined pose ᶜT_I (row-major 4×4) with the translation corrected by e*.
    pub pose: [[f64; 4]; 4],
    /// Filter details (pf mode).
    pub filter: Option<FrameEstimate>,
    /// The tip-visibility check (pf mode with an occlusion policy).
    pub tip: Option<TipCheck>,
    /// Template correction (template mode, when the prior is in view).
    pub template: Option<TemplateMatch>,
    /// Pixels in the final mask.
    pub mask_pixels: u64,
}

/// The per-sequence tracker.
pub struct Tracker {
    cfg: TrackerConfig,
    camera: Camera,
    grid: SurfaceGrid,
    tracker_from_instrument: RigidTransform,
    camera_from_endoscope: Option<RigidTransform>,
    filter: ParticleFilter,
    parts: InstrumentParts,
    evaluator: Box<dyn LikelihoodEvaluator>,
}

impl Tracker {
    /// A tracker for `camera` (full input resolution) and `instrument`.
    pub fn new(
        cfg: TrackerConfig,
        camera: Camera,
        instrument: &Instrument,
        evaluator: Box<dyn LikelihoodEvaluator>,
    ) -> Result<Self> {
        camera.validate("camera")?;
        instrument.validate("instrument")?;
        let filter = ParticleFilter::new(cfg.filter.clone())?;
        if !(cfg.occlusion.ratio.is_finite() && cfg.occlusion.ratio >= 0.0) {
            return Err(Error::Invalid(format!(
                "occlusion check: ratio must be ≥ 0, got {}",
                cfg.occlusion.ratio
            )));
        }
        let parts = InstrumentParts::new(instrument, cfg.occlusion.distal_mm)?;
        Ok(Self {
            parts,
            camera_from_endoscope: camera.camera_from_endoscope()?,
            tracker_from_instrument: instrument.tracker_from_instrument()?,
            grid: instrument.surface_grid(),
            camera,
            cfg,
            filter,
            evaluator,
        })
    }

    /// The particle filter's current particles.
    pub fn particles(&self) -> &[DVec3] {
        self.filter.particles()
    }

    /// The likelihood backend's name.
    pub fn backend_name(&self) -> String {
        self.evaluator.name()
    }

    /// The map-resolution camera for a `w × h` confidence map; the map must be half the input
    /// size (rounded either way).
    pub fn map_camera(&self, w: u32, h: u32) -> Result<Camera> {
        let ok = |m: u32, full: u32| (2 * m as i64 - full as i64).abs() <= 1 && m > 0;
        if !ok(w, self.camera.width) || !ok(h, self.camera.height) {
            return Err(Error::Shape(format!(
                "confidence map is {w}×{h}, expected half the camera's {}×{} (≈{}×{})",
                self.camera.width,
                self.camera.height,
                self.camera.width / 2,
                self.camera.height / 2
            )));
        }
        Ok(self.camera.scaled_to(w, h))
    }

    /// Processes one frame: `pose` is the raw kinematic pose, `map` the foreground confidence
    /// S(I)₂ at half resolution. Errors (bad map size, instrument wholly behind the camera) leave
    /// the filter state untouched so the caller can report and skip the frame.
    pub fn process(
        &mut self,
        frame: u64,
        pose: &PoseInput,
        map: &ConfidenceMap,
    ) -> Result<(Mask, FrameRecord)> {
        self.process_map(frame, pose, FrameMap::Host(map))
    }

    /// [`Tracker::process`] on a map that may live on the GPU; the results are those of the
    /// host map with the same values.
    pub fn process_map(
        &mut self,
        frame: u64,
        pose: &PoseInput,
        mut map: FrameMap,
    ) -> Result<(Mask, FrameRecord)> {
        let c_t_i = pose.camera_from_instrument(
            self.camera_from_endoscope.as_ref(),
            &self.tracker_from_instrument,
        )?;
        c_t_i.validate(&format!("frame {frame}: ᶜT_I"))?;
        let (mw, mh) = map.size();
        let map_cam = self.map_camera(mw, mh)?;
        let posed_full = PosedInstrument::new(&self.grid, &c_t_i);
        if !posed_full.any_in_front(&self.camera, DVec3::ZERO) {
            return Err(Error::Invalid(format!(
                "frame {frame}: the instrument lies entirely behind the camera's near plane ({} mm) at pose t = {:?}",
                self.camera.near_mm, c_t_i.translation
            )));
        }
        let fov_full = self.camera.fov_spans();
        let mut template = None;
        let mut filter = None;
        let mut tip = None;
        let mut error = DVec3::ZERO;
        let mask = match self.cfg.mode {
            Mode::Pf => {
                let (est, check) = match map {
                    FrameMap::Host(map) => self.pf_step(&c_t_i, &posed_full, &map_cam, map)?,
                    FrameMap::Device(map) => {
                        self.pf_step_on_device(frame, &c_t_i, &posed_full, &map_cam, map)?
                    }
                };
                error = DVec3::from_array(est.error_mm);
                filter = Some(est);
                tip = check;
                posed_full
                    .silhouette(&self.camera, error)
                    .mask_spans(&self.camera, &fov_full)
                    .to_mask()
            }
            Mode::Silhouette => posed_full
                .silhouette(&self.camera, DVec3::ZERO)
                .mask_spans(&self.camera, &fov_full)
                .to_mask(),
            Mode::Template => {
                let map = map.host()?;
                let map = &map;
                let prior = posed_full.silhouette(&map_cam, DVec3::ZERO);
                let full_prior = posed_full.silhouette(&self.camera, DVec3::ZERO);
                match self.cfg.template.find(&prior.polygon, &map_cam, map) {
                    None => full_prior.mask_spans(&self.camera, &fov_full).to_mask(),
                    Some(tm) => {
                        template = Some(tm);
                        let (sx, sy) = (
                            self.camera.width as f64 / map.width as f64,
                            self.camera.height as f64 / map.height as f64,
                        );
                        let up: Vec<DVec2> = tm
                            .apply(&prior.polygon)
                            .iter()
                            .map(|p| DVec2::new((p.x + 0.5) * sx - 0.5, (p.y + 0.5) * sy - 0.5))
                            .collect();
                        RowSpans::from_convex_polygon(&up, self.camera.width, self.camera.height)
                            .intersect(&fov_full)
                            .to_mask()
                    }
                }
            }
            Mode::Cnn => {
                let map = map.host()?;
                let mut m = Mask::new(self.camera.width, self.camera.height);
                for y in 0..m.height as usize {
                    let my =
                        (y * map.height as usize / m.height as usize).min(map.height as usize - 1);
                    for x in 0..m.width as usize {
                        let mx =
                            (x * map.width as usize / m.width as usize).min(map.width as usize - 1);
                        m.data[y * m.width as usize + x] = (map.data[my * map.width as usize + mx]
                            >= self.cfg.cnn_threshold)
                            as u8;
                    }
                }
                m
            }
        };
        let refined = RigidTransform {
            rotation: c_t_i.rotation,
            translation: c_t_i.translation + error,
        };
        let record = FrameRecord {
            frame,
            mode: self.cfg.mode,
            error_mm: error.to_array(),
            position_mm: refined.translation.to_array(),
            pose: refined.to_rows(),
            filter,
            tip,
            template,
            mask_pixels: mask.count(),
        };
        Ok((mask, record))
    }

    /// The particle filter's frame on a host map: the tip check (unless the policy ignores
    /// occlusion), then a hold or a step of Algorithm 1 with the evaluator's likelihoods.
    fn pf_step(
        &mut self,
        c_t_i: &RigidTransform,
        posed_full: &PosedInstrument,
        map_cam: &Camera,
        map: &ConfidenceMap,
    ) -> Result<(FrameEstimate, Option<TipCheck>)> {
        let prior = self.filter.estimate();
        let dirs = step_directions(c_t_i, prior);
        let oc = self.cfg.occlusion;
        let mut posed = posed_full.clone();
        let mut hold = false;
        let mut tip = None;
        if oc.policy != OcclusionPolicy::Ignore {
            let ctx = LikelihoodContext::new(map, map_cam, self.cfg.kernel)?;
            let check = check_tip(
                &ctx,
                map_cam,
                &self.parts.distal(c_t_i),
                &self.parts.shaft(c_t_i),
                prior,
                oc.ratio,
            );
            if check.occluded {
                match oc.policy {
                    OcclusionPolicy::Hold => hold = true,
                    OcclusionPolicy::Shaft => posed = self.parts.shaft(c_t_i),
                    OcclusionPolicy::Ignore => {}
                }
            }
            tip = Some(check);
        }
        let est = if hold {
            self.filter.hold()
        } else {
            let scene = ParticleScene::new(map_cam.clone(), posed, map, self.cfg.kernel)?;
            let ev = &mut self.evaluator;
            self.filter
                .step_on_ray(dirs, |offsets| ev.evaluate(&scene, map, offsets))?
        };
        Ok((est, tip))
    }

    /// [`Tracker::pf_step`] on a device-resident map, in one submission: the particles the
    /// step will draw are known beforehand ([`ParticleFilter::proposal`]), so the CNN, the map
    /// rows under the distal and shaft silhouettes (the tip check's only input, checked on the
    /// host exactly as on a host map) and the likelihoods of every particle — of the shaft's
    /// silhouette too under [`OcclusionPolicy::Shaft`] — go in together. A held frame discards
    /// the likelihoods.
    fn pf_step_on_device(
        &mut self,
        frame: u64,
        c_t_i: &RigidTransform,
        posed_full: &PosedInstrument,
        map_cam: &Camera,
        map: &mut DeviceMap,
    ) -> Result<(FrameEstimate, Option<TipCheck>)> {
        let kernel = self.cfg.kernel;
        if kernel.is_multiple_of(2) {
            return Err(Error::Invalid(format!(
                "likelihood kernel size must be odd and ≥ 1, got {kernel}"
            )));
        }
        let prior = self.filter.estimate();
        let dirs = step_directions(c_t_i, prior);
        let oc = self.cfg.occlusion;
        let checking = oc.policy != OcclusionPolicy::Ignore;
        let (distal, shaft) = (self.parts.distal(c_t_i), self.parts.shaft(c_t_i));
        let rows = if checking {
            rows_covered(map_cam, &[&distal, &shaft], prior)
        } else {
            0..0
        };
        let proposal = self.filter.proposal(dirs);
        let mut polygons = Vec::new();
        if let Some(p) = &proposal {
            polygons = silhouettes(map_cam, posed_full, p);
            if oc.policy == OcclusionPolicy::Shaft {
                polygons.extend(silhouettes(map_cam, &shaft, p));
            }
        }
        let backend = self.evaluator.name();
        let scorer = self.evaluator.device_scorer().ok_or_else(|| {
            Error::Invalid(format!(
                "frame {frame}: a GPU-resident confidence map needs the GPU likelihood, but this tracker scores on {backend}"
            ))
        })?;
        let fov = map_cam.fov_spans();
        let got = map.submit_frame(scorer, rows, &fov, kernel, &polygons)?;
        let (mut hold, mut on_shaft, mut tip) = (false, false, None);
        if checking {
            let (w, h) = (map.width(), map.height());
            let plane = got.plane(w as usize, h as usize);
            let rows_map = ConfidenceMap::new(w, h, &plane, "GPU confidence rows")?;
            let ctx = LikelihoodContext::new(&rows_map, map_cam, kernel)?;
            let check = check_tip(&ctx, map_cam, &distal, &shaft, prior, oc.ratio);
            if check.occluded {
                hold = oc.policy == OcclusionPolicy::Hold;
                on_shaft = oc.policy == OcclusionPolicy::Shaft;
            }
            tip = Some(check);
        }
        let est = if hold {
            self.filter.hold()
        } else {
            let n = proposal.as_ref().map_or(0, Vec::len);
            let scores = if on_shaft {
                &got.scores[n..]
            } else {
                &got.scores[..n]
            };
            self.filter.step_on_ray(dirs, |offsets| {
                if Some(offsets) != proposal.as_deref() {
                    return Err(Error::Invalid(format!(
                        "frame {frame}: the particle filter drew other particles than it proposed"
                    )));
                }
                Ok(scores.iter().map(|&v| f64::from(v)).collect())
            })?
        };
        Ok((est, tip))
    }
}

/// The viewing ray through the tip at the kinematic pose plus `e`, and the shaft's axis.
fn step_directions(c_t_i: &RigidTransform, e: DVec3) -> StepDirections {
    StepDirections {
        ray: c_t_i.translation + e,
        shaft: c_t_i.rotation.col(2),
    }
}

/// The map rows where any of `parts` at offset `e` has a non-empty silhouette span: the only
/// rows [`check_tip`]'s means read.
fn rows_covered(camera: &Camera, parts: &[&PosedInstrument], e: DVec3) -> std::ops::Range<usize> {
    let (mut lo, mut hi) = (usize::MAX, 0);
    for p in parts {
        let poly = p.silhouette(camera, e).polygon;
        let spans = RowSpans::from_convex_polygon(&poly, camera.width, camera.height).spans;
        for (y, &(s, e)) in spans.iter().enumerate() {
            if e > s {
                lo = lo.min(y);
                hi = hi.max(y + 1);
            }
        }
    }
    if lo < hi {
        lo..hi
    } else {
        0..0
    }
}
