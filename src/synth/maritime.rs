//! Synthetic maritime RGB–thermal trips with ground truth (seed 001 §3): a thermal camera
//! (640×512 at scale 1) and an RGB camera with another resolution, aspect and field of view
//! on one rig; calibration (K, yaw/pitch/roll per camera) plus a per-trip residual similarity
//! that the alignment must recover; sky, waves, horizon, haze; boats, buoys, swimmers and
//! debris from a few pixels to large, hot in thermal and variously visible in RGB; a coastline
//! with hills and a harbour town on the horizon of most trips; night trips
//! with an almost dark RGB image; fog, sun glare and thermal crossover
//! ([`super::maritime_weather`]), so that each modality fails somewhere; objects drift and
//! waves move from frame to frame.
//!
//! Rendering: each camera is a 3×3 map `M` from world directions to its pixels. The thermal
//! camera is `M_T = K_T · R_T · R_rig(t)`; the RGB camera is rendered as the true rig has it,
//! `M_R = (A · H_R→T)⁻¹ · M_T` with `H_R→T` from the calibration (eq. (3.3)) and `A` the trip's
//! residual, so warping the RGB image by `H_R→T` and then `A` lands it on the thermal frame.

use super::maritime_calib::{
    camera_from_fov, k_matrix, residual_affine, rgb_to_thermal, rotation_matrix, to_rows,
};
use super::maritime_coast::{background, Coastline};
use super::maritime_scene::{
    column_offset, hazed, object_radiance, pixel_noise, random_object, FloatingObject, ObjectKind,
    SeaState,
};
use super::maritime_weather::{
    apply_crossover, apply_weather, draw_weather, veiling_glare, Weather, GLARE_EXPOSURE,
};
use super::noise::mix64;
use crate::align::calibration::{Calibration, CameraParams};
use crate::error::{Error, Result};
use crate::metrics::coco::{CocoAnnotation, CocoCategory, CocoGroundTruth, CocoImage};
use glam::{DMat3, DVec3};
use image::{GrayImage, ImageBuffer, Luma, RgbImage};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use rayon::prelude::*;
use std::path::Path;

/// 16-bit thermal image.
pub type ThermalImage = ImageBuffer<Luma<u16>, Vec<u16>>;

/// Thermal counts per °C and the count of 0 °C: `counts = THERMAL_OFFSET + THERMAL_GAIN · T`.
pub const THERMAL_GAIN: f64 = 400.0;
/// See [`THERMAL_GAIN`].
pub const THERMAL_OFFSET: f64 = 20000.0;

/// Frame rate of the trips (frames per second).
pub const MARITIME_FPS: f64 = 10.0;

/// What to generate.
#[derive(Debug, Clone, Copy)]
pub struct MaritimeConfig {
    /// Master seed: the same seed gives the same data set, bit for bit.
    pub seed: u64,
    /// Number of trips.
    pub trips: usize,
    /// Frames per trip.
    pub frames: usize,
    /// Resolution scale of both cameras (1 = thermal 640×512, RGB 960×540).
    pub scale: f64,
    /// Fraction of night trips (trip 1 of 2+ is always a night trip when this is > 0).
    pub night_fraction: f64,
    /// Fraction of trips along a coast, with land on the horizon (trip 0 always runs along
    /// one when this is > 0); the others are on the open sea.
    pub coast_fraction: f64,
    /// Fraction of day trips in fog (RGB blind beyond a few hundred metres).
    pub fog_fraction: f64,
    /// Fraction of day trips with a low sun in view (RGB veiled by glare).
    pub glare_fraction: f64,
    /// Fraction of day-time buoys and debris in thermal crossover (half as many boats, no
    /// swimmers): invisible in thermal, seen in RGB.
    pub crossover_fraction: f64,
}

impl Default for MaritimeConfig {
    fn default() -> Self {
        MaritimeConfig {
            seed: 0,
            trips: 2,
            frames: 10,
            scale: 1.0,
            night_fraction: 0.3,
            coast_fraction: 0.7,
            fog_fraction: 0.2,
            glare_fraction: 0.2,
            crossover_fraction: 0.5,
        }
    }
}

/// Ground truth of one object in one image.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct ObjectBox {
    /// Trip-unique object id (the same object keeps its id across frames).
    pub object_id: u32,
    /// Kind.
    pub kind: ObjectKind,
    /// Pixel-extent box `[x, y, w, h]` in that image's own frame.
    pub bbox: [f64; 4],
    /// Number of object pixels in that image.
    pub area: f64,
}

/// One rendered frame pair.
#[derive(Debug, Clone)]
pub struct MaritimeFrame {
    /// RGB image (RGB camera frame).
    pub rgb: RgbImage,
    /// 16-bit thermal image.
    pub thermal: ThermalImage,
    /// True object mask in the thermal frame (255 object, 0 background).
    pub mask: GrayImage,
    /// Objects visible in the thermal image.
    pub thermal_boxes: Vec<ObjectBox>,
    /// Objects annotated in the RGB image (visible enough to be labelled there).
    pub rgb_boxes: Vec<ObjectBox>,
}

/// Everything fixed over a trip.
#[derive(Debug, Clone)]
pub struct TripSpec {
    /// Trip index.
    pub index: usize,
    /// The true residual A (thermal pixels) applied on top of `H_R→T`.
    pub residual: DMat3,
    /// The residual's parameters: rotation (deg), scale, translation (px).
    pub residual_params: (f64, f64, (f64, f64)),
    /// Sea, sky and light.
    pub sea: SeaState,
    /// Land on the horizon, if the trip runs along a coast.
    pub coast: Option<Coastline>,
    /// The objects.
    pub objects: Vec<FloatingObject>,
    /// Rig sway: (roll amplitude deg, pitch amplitude deg, angular frequency, phase).
    pub sway: (f64, f64, f64, f64),
    /// Seed of the per-pixel noise.
    pub noise_seed: u64,
}

/// A deterministic generator: the calibration and trip specs are drawn up front; frames
/// are rendered on demand (in any order, in parallel) from the trip spec and the time.
#[derive(Debug, Clone)]
pub struct MaritimeGenerator {
    /// The configuration.
    pub config: MaritimeConfig,
    /// The rig calibration (what `calib.json` holds).
    pub calibration: Calibration,
    /// The trips.
    pub trips: Vec<TripSpec>,
}

/// RGB threshold below which an object is not labelled in the RGB image.
const RGB_LABEL_VISIBILITY: f64 = 0.25;

impl MaritimeGenerator {
    /// Draws the calibration and every trip from `config.seed`.
    pub fn new(config: MaritimeConfig) -> Result<Self> {
        if !(config.scale > 0.0 && config.scale <= 4.0) {
            return Err(Error::Invalid(format!(
                "maritime: scale {} is outside (0, 4]",
                config.scale
            )));
        }
        for (name, f) in [
            ("night_fraction", config.night_fraction),
            ("coast_fraction", config.coast_fraction),
            ("fog_fraction", config.fog_fraction),
            ("glare_fraction", config.glare_fraction),
            ("crossover_fraction", config.crossover_fraction),
        ] {
            if !(0.0..=1.0).contains(&f) {
                return Err(Error::Invalid(format!(
                    "maritime: {name} {f} is outside [0, 1]"
                )));
            }
        }
        if config.fog_fraction + config.glare_fraction > 1.0 {
            return Err(Error::Invalid(format!(
                "maritime: fog_fraction {} + glare_fraction {} exceed 1",
                config.fog_fraction, config.glare_fraction
            )));
        }
        if config.trips == 0 || config.frames == 0 {
            return Err(Error::Invalid(
                "maritime: need at least one trip and one frame".into(),
            ));
        }
        let s = config.scale;
        let tw = ((640.0 * s).round() as u32).max(16);
        let th = ((512.0 * s).round() as u32).max(16);
        let rw = ((960.0 * s).round() as u32).max(16);
        let rh = ((540.0 * s).round() as u32).max(16);
        let mut rng = StdRng::seed_from_u64(mix64(config.seed ^ 0x4D41_5249));
        let thermal = camera_from_fov(
            tw,
            th,
            32.0,
            [
                rng.random_range(-1.0..1.0),
                rng.random_range(-3.0..-1.0),
                rng.random_range(-0.5..0.5),
            ],
        );
        let mut rgb = camera_from_fov(
            rw,
            rh,
            46.0,
            [
                thermal.yaw_deg + rng.random_range(-1.5..1.5),
                thermal.pitch_deg + rng.random_range(-1.0..1.0),
                thermal.roll_deg + rng.random_range(-0.8..0.8),
            ],
        );
        // A slightly off-centre principal point and non-square pixels, as calibrations have.
        rgb.cx += rng.random_range(-4.0..4.0) * s;
        rgb.cy += rng.random_range(-3.0..3.0) * s;
        rgb.fy *= rng.random_range(0.995..1.005);
        let calibration = Calibration { thermal, rgb };
        let trips = (0..config.trips)
            .map(|i| {
                let night = config.night_fraction > 0.0
                    && ((config.trips > 1 && i == 1)
                        || rng.random::<f64>() < config.night_fraction);
                let trip_seed = mix64(config.seed.wrapping_mul(1_000_003) ^ (i as u64 + 17));
                let mut trng = StdRng::seed_from_u64(trip_seed);
                let rot = trng.random_range(-1.5..1.5);
                let scale = 1.0 + trng.random_range(-0.03..0.03);
                let tr = (
                    trng.random_range(-12.0..12.0) * s,
                    trng.random_range(-9.0..9.0) * s,
                );
                let centre = ((tw as f64 - 1.0) / 2.0, (th as f64 - 1.0) / 2.0);
                let mut sea = SeaState::random(&mut trng, night, trip_seed);
                let half_fov = (32.0f64 / 2.0).to_radians();
                // The coast comes from its own stream, so the rest of the trip is the same
                // with or without one.
                let mut crng = StdRng::seed_from_u64(mix64(trip_seed ^ 0xC0A57));
                let has_coast = config.coast_fraction > 0.0
                    && (i == 0 || crng.random::<f64>() < config.coast_fraction);
                let coast = has_coast
                    .then(|| Coastline::random(&mut crng, half_fov, sea.visibility, night));
                // Weather and crossover draw from their own stream too.
                let mut wrng = StdRng::seed_from_u64(mix64(trip_seed ^ 0x3EA7_4E12));
                let weather =
                    draw_weather(&mut wrng, night, config.fog_fraction, config.glare_fraction);
                apply_weather(&mut sea, weather, &mut wrng);
                let n = trng.random_range(3..9);
                let objects = (0..n)
                    .map(|k| {
                        let mut o = random_object(&mut trng, k as u32 + 1, half_fov, &sea);
                        apply_crossover(&mut o, &mut wrng, config.crossover_fraction, night);
                        o
                    })
                    .collect();
                TripSpec {
                    index: i,
                    residual: residual_affine(centre, rot, scale, tr),
                    residual_params: (rot, scale, tr),
                    sea,
                    coast,
                    objects,
                    sway: (
                        trng.random_range(0.2..1.5),
                        trng.random_range(0.1..0.6),
                        trng.random_range(0.3..1.2),
                        trng.random_range(0.0..std::f64::consts::TAU),
                    ),
                    noise_seed: mix64(trip_seed ^ 0x0015E),
                }
            })
            .collect();
        Ok(MaritimeGenerator {
            config,
            calibration,
            trips,
        })
    }

    /// World → thermal pixel map at time `t` of a trip.
    fn thermal_map(&self, trip: &TripSpec, t: f64) -> DMat3 {
        let (ra, pa, w, ph) = trip.sway;
        let rig = super::maritime_calib::rotation_ypr(
            0.0,
            pa * (w * 0.7 * t + ph * 0.5).sin(),
            ra * (w * t + ph).sin(),
        );
        k_matrix(&self.calibration.thermal) * rotation_matrix(&self.calibration.thermal) * rig
    }

    /// Renders frame `frame` of trip `trip`.
    pub fn render(&self, trip: usize, frame: usize) -> Result<MaritimeFrame> {
        let spec = self.trips.get(trip).ok_or_else(|| {
            Error::Invalid(format!("maritime: trip {trip} of {}", self.trips.len()))
        })?;
        let t = frame as f64 / MARITIME_FPS;
        let m_t = self.thermal_map(spec, t);
        let m_r = (spec.residual * rgb_to_thermal(&self.calibration)).inverse() * m_t;
        let cal = &self.calibration;
        let pa_t = 1.0 / cal.thermal.fx;
        let pa_r = 1.0 / cal.rgb.fx;
        let (tw, th) = (cal.thermal.width, cal.thermal.height);
        let (rw, rh) = (cal.rgb.width, cal.rgb.height);
        let thermal_view = render_view(spec, t, &m_t, tw, th, pa_t);
        let rgb_view = render_view(spec, t, &m_r, rw, rh, pa_r);
        let fi = frame as u32;
        let seed = spec.noise_seed;
        // Thermal: counts, sensor noise (NETD ~0.05 °C) and column fixed pattern.
        let thermal = ThermalImage::from_fn(tw, th, |x, y| {
            let i = (y * tw + x) as usize;
            let temp = thermal_view.thermal[i]
                + 0.05 * pixel_noise(seed, x, y, fi, 0)
                + 0.08 * column_offset(seed, x);
            Luma([(THERMAL_OFFSET + THERMAL_GAIN * temp)
                .round()
                .clamp(0.0, 65535.0) as u16])
        });
        let night = spec.sea.night;
        let (exposure, read_noise) = match (night, spec.sea.weather) {
            (true, _) => (1.4, 2.5),
            (false, Weather::Glare) => (GLARE_EXPOSURE, 1.2),
            (false, _) => (1.0, 1.2),
        };
        let m_r_inv = m_r.inverse();
        let rgb = RgbImage::from_fn(rw, rh, |x, y| {
            let i = (y * rw + x) as usize;
            let c = rgb_view.rgb[i];
            // Veiling glare is in the optics: it covers objects and background alike.
            let d = (m_r_inv * DVec3::new(x as f64, y as f64, 1.0)).normalize();
            let veil = veiling_glare(&spec.sea, d);
            let mut px = [0u8; 3];
            for ch in 0..3 {
                let lin = ((c[ch] + veil) * exposure).max(0.0);
                let srgb = 255.0 * lin.powf(1.0 / 2.2);
                let v = srgb + read_noise * pixel_noise(seed, x, y, fi, 1 + ch as u32);
                px[ch] = v.round().clamp(0.0, 255.0) as u8;
            }
            image::Rgb(px)
        });
        let mask = GrayImage::from_fn(tw, th, |x, y| {
            Luma([if thermal_view.ids[(y * tw + x) as usize] > 0 {
                255
            } else {
                0
            }])
        });
        let thermal_boxes = boxes_from_ids(&thermal_view.ids, tw, th, spec, |_| true);
        let rgb_boxes = boxes_from_ids(&rgb_view.ids, rw, rh, spec, |o| {
            o.rgb_visibility >= RGB_LABEL_VISIBILITY
        });
        Ok(MaritimeFrame {
            rgb,
            thermal,
            mask,
            thermal_boxes,
            rgb_boxes,
        })
    }

    /// Generates the whole data set in memory (for the demo and tests: keep it small).
    pub fn generate_all(&self) -> Result<Vec<Vec<MaritimeFrame>>> {
        (0..self.trips.len())
            .map(|tr| {
                (0..self.config.frames)
                    .into_par_iter()
                    .map(|f| self.render(tr, f))
                    .collect()
            })
            .collect()
    }

    /// The true RGB→thermal pixel map of `trip`: its residual applied after the calibration
    /// homography, `A·H_R→T` (what the alignment must recover; `residual.json` × calibration).
    pub fn true_rgb_to_thermal(&self, trip: usize) -> crate::align::homography::Homography {
        crate::align::homography::Homography {
            m: to_rows(&(self.trips[trip].residual * rgb_to_thermal(&self.calibration))),
        }
    }

    /// COCO image id of a frame: `trip · frames + frame + 1`.
    pub fn image_id(&self, trip: usize, frame: usize) -> u64 {
        (trip * self.config.frames + frame + 1) as u64
    }

    /// Writes the data set to `dir` (layout in `docs/datasets.md`), rendering frames in
    /// parallel and keeping only their boxes in memory. `progress` is called once per frame.
    pub fn write(&self, dir: &Path, progress: &(dyn Fn() + Sync)) -> Result<()> {
        std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
        write_json(&dir.join("calib.json"), &self.calibration)?;
        let mut gt_t = coco_skeleton();
        let mut gt_r = coco_skeleton();
        for spec in &self.trips {
            let tdir = dir.join(format!("trip_{:03}", spec.index));
            std::fs::create_dir_all(&tdir).map_err(|e| Error::io(&tdir, e))?;
            let (rot, scale, tr) = spec.residual_params;
            write_json(
                &tdir.join("residual.json"),
                &serde_json::json!({
                    "homography": to_rows(&spec.residual),
                    "rotation_deg": rot,
                    "scale": scale,
                    "translation_px": [tr.0, tr.1],
                    "night": spec.sea.night,
                    "weather": spec.sea.weather.name(),
                    "convention": "thermal_pixel = residual · H_R→T · rgb_pixel (pixel centres at integer coordinates)",
                }),
            )?;
            let boxes: Vec<(Vec<ObjectBox>, Vec<ObjectBox>)> = (0..self.config.frames)
                .into_par_iter()
                .map(|f| {
                    let fr = self.render(spec.index, f)?;
                    let p = |s: &str| tdir.join(format!("{f:04}_{s}.png"));
                    crate::io::write_png_image(&p("rgb"), &fr.rgb)?;
                    crate::io::write_png_image(&p("thermal"), &fr.thermal)?;
                    crate::io::write_png_image(&p("mask"), &fr.mask)?;
                    progress();
                    Ok((fr.thermal_boxes, fr.rgb_boxes))
                })
                .collect::<Result<_>>()?;
            for (f, (tb, rb)) in boxes.iter().enumerate() {
                let id = self.image_id(spec.index, f);
                let cal = &self.calibration;
                add_image(
                    &mut gt_t,
                    id,
                    &cal.thermal,
                    format!("trip_{:03}/{f:04}_thermal.png", spec.index),
                    tb,
                );
                add_image(
                    &mut gt_r,
                    id,
                    &cal.rgb,
                    format!("trip_{:03}/{f:04}_rgb.png", spec.index),
                    rb,
                );
            }
        }
        gt_t.write(&dir.join("gt_thermal.json"))?;
        gt_r.write(&dir.join("gt_rgb.json"))?;
        Ok(())
    }

    /// COCO ground truth of in-memory frames (`frames[trip][frame]`), thermal or RGB frame.
    pub fn coco(&self, frames: &[Vec<MaritimeFrame>], thermal: bool) -> CocoGroundTruth {
        let mut gt = coco_skeleton();
        for (tr, trip) in frames.iter().enumerate() {
            for (f, fr) in trip.iter().enumerate() {
                let (cam, name, boxes) = if thermal {
                    (&self.calibration.thermal, "thermal", &fr.thermal_boxes)
                } else {
                    (&self.calibration.rgb, "rgb", &fr.rgb_boxes)
                };
                add_image(
                    &mut gt,
                    self.image_id(tr, f),
                    cam,
                    format!("trip_{tr:03}/{f:04}_{name}.png"),
                    boxes,
                );
            }
        }
        gt
    }
}

/// A single-class COCO file ("floating_object", seed 001 §5.1: C = 1).
fn coco_skeleton() -> CocoGroundTruth {
    CocoGroundTruth {
        images: Vec::new(),
        annotations: Vec::new(),
        categories: vec![CocoCategory {
            id: 1,
            name: "floating_object".into(),
        }],
    }
}

fn add_image(
    gt: &mut CocoGroundTruth,
    id: u64,
    cam: &CameraParams,
    file: String,
    boxes: &[ObjectBox],
) {
    gt.images.push(CocoImage {
        id,
        width: cam.width,
        height: cam.height,
        file_name: file,
    });
    for b in boxes {
        let aid = gt.annotations.len() as u64 + 1;
        gt.annotations.push(CocoAnnotation {
            id: aid,
            image_id: id,
            category_id: 1,
            bbox: b.bbox,
            area: Some(b.area),
            iscrowd: 0,
            object_type: Some(b.kind.name().to_string()),
        });
    }
}

fn write_json<T: serde::Serialize>(path: &Path, value: &T) -> Result<()> {
    let text = serde_json::to_string_pretty(value)
        .map_err(|e| Error::format(path, format!("serialising: {e}")))?;
    crate::io::write_atomic(path, text.as_bytes())
}

/// A rendered view: per pixel thermal °C, RGB linear, object id (0 = none).
struct View {
    thermal: Vec<f64>,
    rgb: Vec<[f64; 3]>,
    ids: Vec<u32>,
}

/// Object placement in one view: plane frame and its pixel bounding box.
struct Placed<'a> {
    obj: &'a FloatingObject,
    centre: DVec3,
    normal: DVec3,
    right: DVec3,
    dist: f64,
    bbox: (i64, i64, i64, i64),
}

fn render_view(trip: &TripSpec, t: f64, m: &DMat3, w: u32, h: u32, pixel_angle: f64) -> View {
    let m_inv = m.inverse();
    let sea = &trip.sea;
    let mut placed: Vec<Placed> = trip
        .objects
        .iter()
        .filter_map(|o| {
            let centre = o.centre(t, sea.camera_height);
            let horiz = DVec3::new(centre.x, 0.0, centre.z);
            let dist = horiz.length();
            if centre.z <= 1.0 {
                return None;
            }
            let normal = horiz / dist;
            let right = DVec3::new(normal.z, 0.0, -normal.x);
            // Project the corners of the object's plane rectangle to bound its pixels.
            let (mut x0, mut y0, mut x1, mut y1) = (f64::MAX, f64::MAX, f64::MIN, f64::MIN);
            for (a, b) in [
                (-o.half_width * 1.3, 0.0),
                (o.half_width * 1.3, 0.0),
                (-o.half_width * 1.3, o.height),
                (o.half_width * 1.3, o.height),
            ] {
                let p = centre + right * a - DVec3::Y * b;
                let q = *m * p;
                if q.z <= 0.0 {
                    return None;
                }
                x0 = x0.min(q.x / q.z);
                x1 = x1.max(q.x / q.z);
                y0 = y0.min(q.y / q.z);
                y1 = y1.max(q.y / q.z);
            }
            let bbox = (
                x0.floor() as i64 - 1,
                y0.floor() as i64 - 1,
                x1.ceil() as i64 + 1,
                y1.ceil() as i64 + 1,
            );
            if bbox.2 < 0 || bbox.3 < 0 || bbox.0 >= w as i64 || bbox.1 >= h as i64 {
                return None;
            }
            Some(Placed {
                obj: o,
                centre,
                normal,
                right,
                dist,
                bbox,
            })
        })
        .collect();
    // Nearest first: the first hit along a ray is the visible one.
    placed.sort_by(|a, b| {
        a.dist
            .partial_cmp(&b.dist)
            .unwrap_or(std::cmp::Ordering::Equal)
    });
    let n = (w * h) as usize;
    let mut thermal = vec![0.0; n];
    let mut rgb = vec![[0.0; 3]; n];
    let mut ids = vec![0u32; n];
    thermal
        .par_chunks_mut(w as usize)
        .zip(rgb.par_chunks_mut(w as usize))
        .zip(ids.par_chunks_mut(w as usize))
        .enumerate()
        .for_each(|(y, ((trow, rrow), irow))| {
            for x in 0..w as usize {
                let d = (m_inv * DVec3::new(x as f64, y as f64, 1.0)).normalize();
                let (mut temp, mut col) = background(sea, trip.coast.as_ref(), d, t, pixel_angle);
                for p in &placed {
                    let (bx0, by0, bx1, by1) = p.bbox;
                    let (xi, yi) = (x as i64, y as i64);
                    if xi < bx0 || xi > bx1 || yi < by0 || yi > by1 {
                        continue;
                    }
                    let dn = d.dot(p.normal);
                    if dn <= 1e-9 {
                        continue;
                    }
                    let s = p.centre.dot(p.normal) / dn;
                    let hit = d * s;
                    let rel = hit - p.centre;
                    let a = rel.dot(p.right);
                    let b = -rel.y;
                    if let Some(part) = p.obj.silhouette(a, b) {
                        let (ot, oc) = object_radiance(
                            sea,
                            p.obj,
                            part,
                            b / p.obj.height.max(1e-6),
                            (temp, col),
                        );
                        let (ht, hc) = hazed(sea, s, ot, oc);
                        temp = ht;
                        col = hc;
                        irow[x] = p.obj.id;
                        break;
                    }
                }
                trow[x] = temp;
                rrow[x] = col;
            }
        });
    // Boat navigation lights at night: a bright dot on top of each visible boat (RGB only).
    if sea.night {
        for p in placed.iter().filter(|p| p.obj.kind == ObjectKind::Boat) {
            let top = p.centre - DVec3::Y * p.obj.height * 0.9;
            let q = *m * top;
            let (lx, ly) = ((q.x / q.z).round() as i64, (q.y / q.z).round() as i64);
            if lx >= 0 && ly >= 0 && lx < w as i64 && ly < h as i64 {
                let i = (ly as u32 * w + lx as u32) as usize;
                if ids[i] == p.obj.id {
                    rgb[i] = [0.9, 0.85, 0.6];
                }
            }
        }
    }
    View { thermal, rgb, ids }
}

/// Boxes of every object id present in `ids` that passes `keep`, in object-id order.
fn boxes_from_ids(
    ids: &[u32],
    w: u32,
    h: u32,
    trip: &TripSpec,
    keep: impl Fn(&FloatingObject) -> bool,
) -> Vec<ObjectBox> {
    let n = trip.objects.len();
    let mut ext = vec![(u32::MAX, u32::MAX, 0u32, 0u32, 0u64); n + 1];
    for y in 0..h {
        for x in 0..w {
            let id = ids[(y * w + x) as usize] as usize;
            if id > 0 {
                let e = &mut ext[id];
                e.0 = e.0.min(x);
                e.1 = e.1.min(y);
                e.2 = e.2.max(x);
                e.3 = e.3.max(y);
                e.4 += 1;
            }
        }
    }
    trip.objects
        .iter()
        .filter(|o| ext[o.id as usize].4 > 0 && keep(o))
        .map(|o| {
            let e = ext[o.id as usize];
            ObjectBox {
                object_id: o.id,
                kind: o.kind,
                bbox: [
                    e.0 as f64,
                    e.1 as f64,
                    (e.2 - e.0 + 1) as f64,
                    (e.3 - e.1 + 1) as f64,
                ],
                area: e.4 as f64,
            }
        })
        .collect()
}
