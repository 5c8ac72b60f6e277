//! Synthetic endoscope sequences with ground truth (seed 000 §VI.A–B): 320×240 frames at
//! 30 fps through the tracking code's camera model (`geometry::Camera`, circular field of view
//! with a black border), procedural tissue samples, the Ø4 mm instrument rendered from its
//! true pose with metallic shading and specular highlights, and the paper's difficulties:
//! instrument–tissue contact with partial occlusion, slow and fast motion (motion blur),
//! brightness changes, mirror reflections and highlights on the tissue, large scale changes.
//!
//! Ground truth: the mask is the geometry's silhouette raster of the true pose (∩ M_c), minus
//! pixels hidden by tissue; under motion blur (several sub-exposure poses) a pixel belongs to
//! the mask when the instrument covers it in at least half of the sub-exposures — exactly the
//! pixels whose colour is more instrument than tissue.

pub use super::endoscope_difficulty::{Difficulty, KnobOverrides, Knobs, OcclusionSpells};
use super::endoscope_kinematics::{PoseErrorModel, Trajectory, Wave};
use super::endoscope_scene::SceneLook;
use super::endoscope_tissue::{Distractors, TissueCanvas, TissueSample, TISSUE_SAMPLES};
use super::noise::{fbm, gauss, hash4, mix64, unit, value_noise};
use crate::error::{Error, Result};
use crate::geometry::projection::PosedInstrument;
use crate::geometry::{convex_hull, Camera, Instrument, RigidTransform, RowSpans, SurfaceGrid};
use glam::{DVec2, DVec3};
use image::{GrayImage, Luma, RgbImage};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

/// Frame rate of the endoscope (seed 000 §VI.A).
pub const ENDOSCOPE_FPS: f64 = 30.0;

/// The default endoscope camera (the geometry asset), compiled in.
pub const DEFAULT_CAMERA_JSON: &str = include_str!("../../assets/camera/endoscope_320x240.json");

/// What to generate for one sequence.
#[derive(Debug, Clone)]
pub struct EndoscopeConfig {
    /// Seed (the same seed and sequence index give the same frames).
    pub seed: u64,
    /// Sequence index: 0 = video 1 (unlabelled + labelled), 1 = video 2 (test); each uses a
    /// different tissue sample and trajectory.
    pub sequence: u32,
    /// Difficulty.
    pub difficulty: Difficulty,
    /// The knobs (from `difficulty`; callers may override single ones, e.g. the occlusion).
    pub knobs: Knobs,
    /// Camera (defaults to [`DEFAULT_CAMERA_JSON`]).
    pub camera: Camera,
    /// Instrument (defaults to the Ø4 mm debrider).
    pub instrument: Instrument,
}

impl EndoscopeConfig {
    /// The default camera and instrument.
    pub fn new(seed: u64, sequence: u32, difficulty: Difficulty) -> Result<Self> {
        let camera: Camera = serde_json::from_str(DEFAULT_CAMERA_JSON)
            .map_err(|e| Error::format("assets/camera/endoscope_320x240.json", e.to_string()))?;
        Ok(EndoscopeConfig {
            seed,
            sequence,
            difficulty,
            knobs: difficulty.knobs(),
            camera,
            instrument: Instrument::debrider(),
        })
    }

    /// [`EndoscopeConfig::new`] with single knobs overridden.
    pub fn with_overrides(
        seed: u64,
        sequence: u32,
        difficulty: Difficulty,
        overrides: &KnobOverrides,
    ) -> Result<Self> {
        let mut c = Self::new(seed, sequence, difficulty)?;
        c.knobs = overrides.apply(c.knobs)?;
        Ok(c)
    }
}

/// One rendered frame with its ground truth.
#[derive(Debug, Clone)]
pub struct EndoscopeFrame {
    /// Frame index in the sequence.
    pub index: u64,
    /// The endoscopic image.
    pub image: RgbImage,
    /// Ground-truth instrument mask (255 instrument, 0 background).
    pub mask: GrayImage,
    /// True pose ᶜT_I.
    pub true_pose: RigidTransform,
    /// Measured (kinematic) pose ᶜT_I with bias, drift, lag and jitter.
    pub measured_pose: RigidTransform,
    /// Whether tissue occluded part of the instrument in this frame.
    pub occluded: bool,
    /// Number of sub-exposures (1 = no motion blur).
    pub exposures: u32,
}

/// A deterministic endoscope sequence: everything is drawn up front and every frame can be
/// rendered independently (in parallel, in any order).
#[derive(Debug, Clone)]
pub struct EndoscopeGenerator {
    /// The configuration.
    pub config: EndoscopeConfig,
    /// The tissue sample of this sequence.
    pub tissue: TissueSample,
    /// This video's draw of the scene look (patches, white balance).
    pub scene: SceneLook,
    /// The true trajectory.
    pub trajectory: Trajectory,
    /// The kinematic error model.
    pub errors: PoseErrorModel,
    canvas: TissueCanvas,
    grid: SurfaceGrid,
    fov_spans: Vec<(i32, i32)>,
    pan: (Wave, Wave),
    brightness: Wave,
    light_jump: Wave,
    occlusion: Wave,
    occluder: (f64, f64, f64),
    reflection: Wave,
    smoke: (Wave, Wave),
    noise_seed: u64,
    /// Diffuse colour of the instrument's steel, tinted by the tissue's light (`metal_tint`).
    steel: [f64; 3],
}

impl EndoscopeGenerator {
    /// Draws the sequence from the configuration.
    pub fn new(config: EndoscopeConfig) -> Result<Self> {
        config.camera.validate("endoscope camera")?;
        config.instrument.validate("instrument")?;
        config.knobs.occlusion.validate("endoscope occlusion")?;
        let seq_seed = mix64(config.seed.wrapping_mul(0x9E37) ^ (config.sequence as u64 + 101));
        let mut rng = StdRng::seed_from_u64(seq_seed);
        let k = config.knobs;
        let (fast, swing, err) = (k.fast_motion, k.brightness_swing, k.pose_error);
        let tissue_id =
            (mix64(config.seed) as usize + config.sequence as usize * 2) % TISSUE_SAMPLES;
        let tissue = TissueSample::preset(tissue_id);
        let (w, h) = (config.camera.width as usize, config.camera.height as usize);
        let scene = SceneLook::draw(seq_seed ^ 0x5CE4E, k.scene_variety, k.bar_share);
        let steel = tinted_steel(&tissue, k.metal_tint);
        // The canvas is magnified 2× into the image: one field of view spans w/2 × h/2 of it.
        let distractors = Distractors {
            grey_patches: k.grey_patches * scene.patch_count,
            bar_share: scene.bar_share,
            blood: k.blood,
            view_area: (w * h) as f64 / 4.0,
            metal: scene.patch_metal,
            steel,
        };
        let canvas = TissueCanvas::new(&tissue, seq_seed ^ 0x7155, w * 2, h * 2, &distractors);
        let trajectory = Trajectory::random(&mut rng, fast, 14.0);
        let errors = PoseErrorModel::random(&mut rng, err, seq_seed ^ 0xE770);
        Ok(EndoscopeGenerator {
            grid: config.instrument.surface_grid(),
            fov_spans: config.camera.fov_spans(),
            tissue,
            scene,
            trajectory,
            errors,
            canvas,
            pan: (
                Wave::random(&mut rng, &[w as f64 * 0.3, w as f64 * 0.1], (0.05, 0.3)),
                Wave::random(&mut rng, &[h as f64 * 0.3, h as f64 * 0.1], (0.05, 0.3)),
            ),
            brightness: Wave::random(&mut rng, &[swing * 0.6, swing * 0.4], (0.1, 0.8)),
            light_jump: Wave::random(&mut rng, &[1.0], (0.05, 0.15)),
            occlusion: Wave::random(&mut rng, &[1.0], (0.1, 0.25)),
            occluder: (
                rng.random_range(-0.5..0.5),
                rng.random_range(-0.5..0.5),
                rng.random_range(0.7..1.3),
            ),
            reflection: Wave::random(&mut rng, &[1.0], (0.1, 0.3)),
            smoke: (
                Wave::random(&mut rng, &[0.7, 0.5], (0.1, 0.35)),
                Wave::random(&mut rng, &[0.3], (0.05, 0.2)),
            ),
            noise_seed: seq_seed ^ 0x4015E,
            steel,
            config,
        })
    }

    /// The true pose of frame `frame`.
    pub fn true_pose(&self, frame: u64) -> RigidTransform {
        self.trajectory.pose(frame as f64 / ENDOSCOPE_FPS)
    }

    /// The measured pose of frame `frame`.
    pub fn measured_pose(&self, frame: u64) -> RigidTransform {
        self.errors.measured(&self.trajectory, frame, ENDOSCOPE_FPS)
    }

    /// The occlusion spell frame `frame` lies in: `Some(cycle)` for a bounded spell,
    /// `Some(u64::MAX)` in a window of the `clean` level's timing wave, `None` when the tip is
    /// free (it may still be hidden by nothing else).
    pub fn occlusion_spell(&self, frame: u64) -> Option<u64> {
        let k = &self.config.knobs;
        let t = frame as f64 / ENDOSCOPE_FPS;
        if k.occlusion.share > 0.0 {
            k.occlusion.active(self.noise_seed ^ 0x5BE1, t)
        } else if k.occlusion_wave > 0.0 && self.occlusion.at(t) > 1.0 - 2.0 * k.occlusion_wave {
            Some(u64::MAX)
        } else {
            None
        }
    }

    /// Pixel position of the distal end at time `t`.
    fn tip_pixel(&self, t: f64) -> Option<DVec2> {
        self.config
            .camera
            .project(self.trajectory.pose(t).translation)
    }

    /// Renders frame `frame`.
    pub fn render(&self, frame: u64) -> EndoscopeFrame {
        let cam = &self.config.camera;
        let (w, h) = (cam.width as usize, cam.height as usize);
        let t = frame as f64 / ENDOSCOPE_FPS;
        let k = self.config.knobs;
        let (fast, swing, refl_share) = (k.fast_motion, k.brightness_swing, k.reflections);
        // Motion blur: sub-exposures spread over one frame interval when the tip moves fast.
        let speed = match (
            self.tip_pixel(t - 0.5 / ENDOSCOPE_FPS),
            self.tip_pixel(t + 0.5 / ENDOSCOPE_FPS),
        ) {
            (Some(a), Some(b)) => (b - a).length(),
            _ => 0.0,
        };
        let exposures = if fast > 0.0 && speed > 3.0 {
            ((speed / 1.5).ceil() as u32).clamp(3, 9)
        } else {
            1
        };
        let mut coverage = vec![0u32; w * h];
        let mut inst_rgb = vec![[0.0f64; 3]; w * h];
        for s in 0..exposures {
            let ts = if exposures == 1 {
                t
            } else {
                t + (s as f64 / (exposures - 1) as f64 - 0.5) / ENDOSCOPE_FPS
            };
            let pose = self.trajectory.pose(ts);
            let posed = PosedInstrument::new(&self.grid, &pose);
            let spans = posed
                .silhouette(cam, DVec3::ZERO)
                .mask_spans(cam, &self.fov_spans);
            for (y, &(x0, x1)) in spans.spans.iter().enumerate() {
                for x in x0.max(0)..x1.min(w as i32) {
                    let i = y * w + x as usize;
                    coverage[i] += 1;
                    let c = shade_instrument(
                        cam,
                        &self.config.instrument,
                        &pose,
                        (x as f64, y as f64),
                        (k.smears, self.noise_seed),
                        self.steel,
                    );
                    for ch in 0..3 {
                        inst_rgb[i][ch] += c[ch];
                    }
                }
            }
        }
        // Tissue contact: a fold of tissue over the tip, in bounded spells (or, for `clean`, in
        // the windows of the old timing wave). Each spell draws its own fold.
        let spell = self.occlusion_spell(frame);
        let occluder = spell.and_then(|cycle| {
            let fold = if cycle == u64::MAX {
                self.occluder
            } else {
                let r = |i: u64| unit(hash4(self.noise_seed, cycle, i, 0xF01D));
                (r(0) - 0.5, r(1) - 0.5, 0.7 + 0.6 * r(2))
            };
            self.tip_pixel(t).map(|p| {
                let r = 14.0 * fold.2 * (40.0 / self.true_pose(frame).translation.z);
                (p + DVec2::new(fold.0, fold.1) * r, r, fold.0)
            })
        });
        // Mirror reflection of the instrument on the wet tissue (a distractor, not in the GT).
        let reflection = if refl_share > 0.0 && self.reflection.at(t) > 1.0 - 1.4 * refl_share {
            Some(self.reflection_spans(&self.true_pose(frame)))
        } else {
            None
        };
        let pan = (
            self.pan.0.at(t) + w as f64 * 0.5,
            self.pan.1.at(t) + h as f64 * 0.5,
        );
        let jump = if swing > 0.3 && self.light_jump.at(t) > 0.6 {
            1.7
        } else {
            1.0
        };
        let gain = (1.0 + self.brightness.at(t)).max(0.25) * jump;
        // Smoke episodes: density of the haze now (0 outside episodes).
        let smoke =
            k.smoke * ((self.smoke.0.at(t) + self.smoke.1.at(t) - 0.3) / 0.9).clamp(0.0, 1.0);
        let fov = cam.fov;
        let mut image = RgbImage::new(cam.width, cam.height);
        let mut mask = GrayImage::new(cam.width, cam.height);
        let mut any_hidden = false;
        for y in 0..h {
            let (rx0, rx1) = reflection.as_ref().map(|r| r.spans[y]).unwrap_or((0, 0));
            for x in 0..w {
                let i = y * w + x;
                if !cam.in_fov(x as i32, y as i32) {
                    continue; // black border outside M_c
                }
                let (mut tissue, wet) = self.canvas.sample(
                    pan.0 + x as f64 * 0.5 + w as f64 * 0.25,
                    pan.1 + y as f64 * 0.5 + h as f64 * 0.25,
                );
                // Wet specular highlights (they shimmer as the scope moves).
                let sparkle = wet * (0.6 + 0.4 * (t * 3.0 + x as f64 * 0.05).sin());
                for c in tissue.iter_mut() {
                    *c += sparkle * k.specular;
                }
                if (x as i32) >= rx0 && (x as i32) < rx1 && coverage[i] == 0 {
                    for c in tissue.iter_mut() {
                        *c = *c * 0.75 + 0.28;
                    }
                }
                let hidden = occluder.is_some_and(|(c, r, phase)| {
                    let d = DVec2::new(x as f64, y as f64) - c;
                    d.length() < r * (1.0 + 0.15 * (d.y.atan2(d.x) * 3.0 + phase * 9.0).sin())
                });
                let n = exposures as f64;
                let cov = if hidden { 0 } else { coverage[i] };
                any_hidden |= hidden && coverage[i] > 0;
                let mut col = [0.0; 3];
                for ch in 0..3 {
                    let inst = if coverage[i] > 0 {
                        inst_rgb[i][ch] / coverage[i] as f64
                    } else {
                        0.0
                    };
                    col[ch] = (inst * cov as f64 + tissue[ch] * (n - cov as f64)) / n;
                }
                if hidden {
                    // A darker rim where the fold meets the instrument.
                    for c in col.iter_mut() {
                        *c *= 0.85;
                    }
                }
                // Smoke or mist: a drifting haze that lowers contrast everywhere.
                if smoke > 0.0 {
                    let a = smoke
                        * fbm(
                            self.noise_seed ^ 0x5E0C,
                            x as f64 / 70.0 + t * 0.3,
                            y as f64 / 70.0 - t * 0.15,
                            3,
                            0.5,
                        );
                    for (ch, c) in col.iter_mut().enumerate() {
                        *c = *c * (1.0 - a) + a * [0.62, 0.58, 0.57][ch];
                    }
                }
                // Fall-off of the scope's light towards the FoV border.
                let vig = match fov {
                    Some(f) => {
                        let r = ((x as f64 - f.cx).powi(2) + (y as f64 - f.cy).powi(2)).sqrt()
                            / f.radius;
                        1.0 - k.falloff * r * r
                    }
                    None => 1.0,
                };
                let mut px = [0u8; 3];
                for ch in 0..3 {
                    let lin = (col[ch] * gain * vig * self.scene.white_balance[ch]).max(0.0);
                    let srgb = 255.0 * (lin / (1.0 + 0.25 * lin)).powf(1.0 / 2.2);
                    let noise = 2.0
                        * gauss(hash4(
                            self.noise_seed,
                            x as u64,
                            y as u64,
                            (frame << 2) | ch as u64,
                        ));
                    px[ch] = (srgb + noise).round().clamp(0.0, 255.0) as u8;
                }
                image.put_pixel(x as u32, y as u32, image::Rgb(px));
                if 2 * cov >= exposures && cov > 0 {
                    mask.put_pixel(x as u32, y as u32, Luma([255]));
                }
            }
        }
        EndoscopeFrame {
            index: frame,
            image,
            mask,
            true_pose: self.true_pose(frame),
            measured_pose: self.measured_pose(frame),
            occluded: any_hidden,
            exposures,
        }
    }

    /// Row spans of the instrument mirrored in a tissue plane a little behind its tip.
    fn reflection_spans(&self, pose: &RigidTransform) -> RowSpans {
        let cam = &self.config.camera;
        let plane_z = pose.translation.z + 6.0;
        let pts: Vec<DVec2> = self
            .grid
            .profile
            .iter()
            .flat_map(|&k| self.grid.rings[k].iter())
            .filter_map(|&p| {
                let q = pose.apply(p);
                let m = DVec3::new(q.x, q.y, 2.0 * plane_z - q.z);
                cam.project(m)
            })
            .collect();
        if pts.len() < 3 {
            return RowSpans::empty(cam.width, cam.height);
        }
        RowSpans::from_convex_polygon(&convex_hull(&pts), cam.width, cam.height)
    }

    /// Renders frames `range` (in parallel).
    pub fn render_range(&self, range: std::ops::Range<u64>) -> Vec<EndoscopeFrame> {
        use rayon::prelude::*;
        range.into_par_iter().map(|f| self.render(f)).collect()
    }
}

/// Neutral steel's diffuse colour.
const STEEL: [f64; 3] = [0.55, 0.57, 0.6];

/// Steel's diffuse colour with the share `tint` replaced by the tissue's light colour at the
/// steel's brightness: the cavity's light reflected off the tissue onto the instrument.
fn tinted_steel(tissue: &TissueSample, tint: f64) -> [f64; 3] {
    let light = tissue.base.1;
    let scale = STEEL.iter().sum::<f64>() / light.iter().sum::<f64>().max(1e-6);
    let t = tint.clamp(0.0, 1.0);
    std::array::from_fn(|i| STEEL[i] * (1.0 - t) + light[i] * scale * t)
}

/// Metallic shading of the instrument at pixel (x, y) for pose ᶜT_I: ray-cast against the
/// shaft cylinder and the tip cap; light from the scope (co-located with the camera), Blinn
/// specular, a darker cutting window near the tip, and 1/depth falloff of the scope light.
/// `blood` = (strength, seed) of blood smears fixed on the instrument's surface; `steel` the
/// diffuse colour of the metal.
fn shade_instrument(
    cam: &Camera,
    ins: &Instrument,
    pose: &RigidTransform,
    (x, y): (f64, f64),
    blood: (f64, u64),
    steel: [f64; 3],
) -> [f64; 3] {
    let n2 = cam.pixel_to_normalised(DVec2::new(x, y));
    let d = DVec3::new(n2.x, n2.y, 1.0).normalize();
    let a = pose.rotation.col(2);
    let o = pose.translation;
    let r = ins.shaft_radius_mm;
    let dp = d - a * d.dot(a);
    let wp = -o - a * (-o).dot(a);
    let qa = dp.dot(dp);
    let qb = dp.dot(wp);
    let qc = wp.dot(wp) - r * r;
    let disc = qb * qb - qa * qc;
    let mut hit: Option<(DVec3, DVec3, f64)> = None; // point, normal, axial z
    if disc >= 0.0 && qa > 1e-12 {
        let s = (-qb - disc.sqrt()) / qa;
        let p = d * s;
        let z = (p - o).dot(a);
        if s > 0.0 && (0.0..=ins.visible_length_mm).contains(&z) {
            hit = Some((p, (p - o - a * z) / r, z));
        }
    }
    if hit.is_none() {
        // Tip cap (sphere of the shaft radius about the distal centre).
        let b = d.dot(-o);
        let c = o.dot(o) - r * r;
        let disc = b * b - c;
        if disc >= 0.0 {
            let s = -b - disc.sqrt();
            if s > 0.0 {
                let p = d * s;
                hit = Some((p, (p - o) / r, (p - o).dot(a)));
            }
        }
    }
    let (p, n, z) = hit.unwrap_or_else(|| {
        // Silhouette rim (hull pixels the exact surface just misses): grazing normal.
        let s = (o.dot(d)).max(1.0);
        let p = d * s;
        let z = (p - o).dot(a).clamp(0.0, ins.visible_length_mm);
        let radial = p - o - a * z;
        (p, radial.normalize_or_zero(), z)
    });
    let v = -d;
    let ndv = n.dot(v).clamp(0.0, 1.0);
    let falloff = (35.0 / p.length().max(5.0)).powf(1.2).min(2.5);
    let ux = pose.rotation.col(0);
    let uy = pose.rotation.col(1);
    let around = n.dot(uy).atan2(n.dot(ux));
    let window = z < 4.5 && z > 0.5 && around.abs() < 0.9;
    let base = if window { [0.08, 0.07, 0.07] } else { steel };
    // Brushed-metal streaks along the axis.
    let streak = 0.9 + 0.1 * (around * 23.0).sin();
    let spec = ndv.powi(40) * 1.6 + ndv.powi(6) * 0.2;
    // Blood smears: blotches in instrument coordinates (they move with it), dark red, matt.
    let smear = if blood.0 > 0.0 {
        let n = value_noise(blood.1 ^ 0xB1D, z * 0.45, around * 1.6 + 10.0);
        ((n - (1.0 - 0.45 * blood.0)) / 0.08).clamp(0.0, 1.0)
    } else {
        0.0
    };
    let mut c = [0.0; 3];
    for i in 0..3 {
        let metal = base[i] * (0.12 + 0.75 * ndv) * streak;
        let red = [0.2, 0.015, 0.015][i] * (0.3 + 0.7 * ndv);
        let gloss = if window { 0.2 } else { 1.0 } * (1.0 - 0.7 * smear);
        c[i] = (metal * (1.0 - smear) + red * smear + spec * gloss) * falloff;
    }
    c
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tinted_steel_keeps_the_brightness_and_takes_the_tissue_hue() {
        let tissue = TissueSample::preset(0);
        assert_eq!(tinted_steel(&tissue, 0.0), STEEL);
        let sum = |c: [f64; 3]| c.iter().sum::<f64>();
        let full = tinted_steel(&tissue, 1.0);
        assert!((sum(full) - sum(STEEL)).abs() < 1e-9);
        // Fully tinted, the steel has the tissue light's chromaticity.
        let light = tissue.base.1;
        for i in 0..3 {
            assert!((full[i] / sum(full) - light[i] / sum(light)).abs() < 1e-9);
        }
        let half = tinted_steel(&tissue, 0.5);
        assert!(half[0] > STEEL[0] && half[2] < STEEL[2], "{half:?}");
    }
}
