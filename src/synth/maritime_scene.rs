//! The maritime world shared by both cameras: sea plane with moving waves, sky, haze, and
//! floating objects drifting on the surface. Both cameras look at the same world from the
//! same centre (seed 001 §3.1: rotation-only calibration), so their images are related by a
//! homography exactly.
//!
//! World axes: x right, y down, z forward; the camera centre is the origin, the sea surface
//! is the plane y = `camera_height`. Objects are planar silhouettes standing on the surface
//! in a vertical plane facing the camera.

use super::maritime_weather::{Weather, THERMAL_RANGE};
use super::noise::{hash4, unit, value_noise};
use glam::DVec3;
use rand::Rng;
use serde::Serialize;

/// What a floating object is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum ObjectKind {
    /// Motor or sail boat: hull, cabin, sometimes a mast.
    Boat,
    /// Navigation buoy.
    Buoy,
    /// A person in the water (head and shoulders).
    Swimmer,
    /// Floating debris: logs, containers, nets.
    Debris,
}

impl ObjectKind {
    /// Lower-case name as written in the COCO files.
    pub fn name(self) -> &'static str {
        match self {
            ObjectKind::Boat => "boat",
            ObjectKind::Buoy => "buoy",
            ObjectKind::Swimmer => "swimmer",
            ObjectKind::Debris => "debris",
        }
    }
}

/// One floating object of a trip, with its motion.
#[derive(Debug, Clone)]
pub struct FloatingObject {
    /// Trip-unique id (1-based).
    pub id: u32,
    /// Kind.
    pub kind: ObjectKind,
    /// Position (x, z) on the sea at t = 0, metres.
    pub position: (f64, f64),
    /// Drift velocity (x, z), m/s.
    pub velocity: (f64, f64),
    /// Apparent half width (metres) at the waterline.
    pub half_width: f64,
    /// Height above the waterline (metres).
    pub height: f64,
    /// Shape parameters in [0, 1) (cabin position, bow rake, irregularity …).
    pub shape: [f64; 4],
    /// Surface temperature (°C) and a hot-spot temperature (engine, head).
    pub temperature: (f64, f64),
    /// RGB colour (linear 0–1) of the main body and of a second part.
    pub colours: ([f64; 3], [f64; 3]),
    /// How visible the object is in RGB: 1 = full contrast, 0 = blends into the background.
    pub rgb_visibility: f64,
    /// The same in thermal: 1 = its own temperature, 0 = the apparent temperature of the
    /// background behind it (thermal crossover, [`super::maritime_weather::apply_crossover`]).
    pub thermal_visibility: f64,
    /// Bobbing amplitude (m) and phase.
    pub bob: (f64, f64),
}

impl FloatingObject {
    /// Waterline centre of the object at time `t` (seconds) for a camera at `height`.
    pub fn centre(&self, t: f64, camera_height: f64) -> DVec3 {
        let x = self.position.0 + self.velocity.0 * t;
        let z = self.position.1 + self.velocity.1 * t;
        let bob = self.bob.0 * (1.3 * t + self.bob.1).sin();
        DVec3::new(x, camera_height - bob, z)
    }

    /// Tests the silhouette at plane coordinates (a right of the centre, b above the
    /// waterline), metres; returns the part hit (0 body, 1 second part / hot spot).
    pub fn silhouette(&self, a: f64, b: f64) -> Option<u8> {
        if b < 0.0 || b > self.height {
            return None;
        }
        let w = self.half_width;
        let [s0, s1, s2, s3] = self.shape;
        match self.kind {
            ObjectKind::Boat => {
                let hull_h = self.height * (0.25 + 0.15 * s0);
                if b <= hull_h {
                    // Hull widens upward; the bow (right side) rakes forward.
                    let f = b / hull_h;
                    let left = -w * (0.85 + 0.15 * f);
                    let right = w * (0.7 + (0.3 + 0.3 * s1) * f);
                    return (a >= left && a <= right).then_some(0);
                }
                let cabin_c = w * (-0.5 + 0.6 * s2);
                let cabin_w = w * (0.25 + 0.25 * s3);
                let cabin_h = hull_h + (self.height - hull_h) * if s1 > 0.6 { 0.45 } else { 1.0 };
                if b <= cabin_h && (a - cabin_c).abs() <= cabin_w {
                    return Some(1);
                }
                // Sail boats (s1 > 0.6) carry a mast reaching the full height.
                if s1 > 0.6 && (a - w * 0.1).abs() <= (0.012 * self.height).max(0.08) {
                    return Some(0);
                }
                None
            }
            ObjectKind::Buoy => {
                // Cylindrical float with a conical top mark.
                let f = b / self.height;
                let half = if f < 0.55 { w } else { w * (1.0 - f) / 0.45 };
                (a.abs() <= half).then_some(if f > 0.8 { 1 } else { 0 })
            }
            ObjectKind::Swimmer => {
                // Head (hot) above shoulders.
                let head_r = self.height * 0.35;
                let head_c = self.height - head_r;
                if a * a + (b - head_c) * (b - head_c) <= head_r * head_r {
                    return Some(1);
                }
                let sh = (a / w).powi(2) + (b / (self.height * 0.45)).powi(2);
                (sh <= 1.0).then_some(0)
            }
            ObjectKind::Debris => {
                // Irregular low profile from a fixed 1-D noise.
                if a.abs() > w {
                    return None;
                }
                let u = (a / w + 1.0) * 3.0;
                let prof = 0.35 + 0.65 * value_noise((s0 * 1e6) as u64, u, s1 * 10.0);
                (b <= self.height * prof).then_some(0)
            }
        }
    }
}

/// Scene-wide conditions of a trip.
#[derive(Debug, Clone)]
pub struct SeaState {
    /// Camera height above the sea (m).
    pub camera_height: f64,
    /// Wave components: (amplitude m, wave number kx, kz, phase).
    pub waves: Vec<(f64, f64, f64, f64)>,
    /// Meteorological visibility (m) for the RGB camera's haze.
    pub visibility: f64,
    /// Extinction length (m) of the thermal camera's haze: [`THERMAL_RANGE`] times the
    /// clear-air visibility, which fog does not shorten.
    pub thermal_visibility: f64,
    /// Night: the RGB camera sees almost nothing.
    pub night: bool,
    /// Fog, glare or clear ([`super::maritime_weather`]).
    pub weather: Weather,
    /// Water and air temperatures (°C).
    pub water_temp: f64,
    /// Air temperature near the horizon (°C); the sky gets colder upwards.
    pub air_temp: f64,
    /// Sun direction (world, normalised; y < 0 is above the horizon).
    pub sun: DVec3,
    /// Seed for texture noise.
    pub seed: u64,
}

impl SeaState {
    /// A random sea state.
    pub fn random(rng: &mut impl Rng, night: bool, seed: u64) -> Self {
        let n = 6;
        let base_amp = rng.random_range(0.05..0.5);
        let dir = rng.random_range(-0.8..0.8f64);
        let waves = (0..n)
            .map(|i| {
                let lambda = rng.random_range(3.0..40.0) / (1.0 + i as f64 * 0.5);
                let k = std::f64::consts::TAU / lambda;
                let th = dir + rng.random_range(-0.6..0.6);
                let amp = base_amp * lambda / 40.0 * rng.random_range(0.5..1.0);
                (
                    amp,
                    k * th.sin(),
                    k * th.cos(),
                    rng.random_range(0.0..std::f64::consts::TAU),
                )
            })
            .collect();
        let sun_az: f64 = rng.random_range(-0.6..0.6);
        let sun_el: f64 = rng.random_range(0.05..0.6);
        let camera_height = rng.random_range(6.0..20.0);
        let visibility = rng.random_range(1500.0..12000.0);
        SeaState {
            camera_height,
            waves,
            visibility,
            thermal_visibility: visibility * THERMAL_RANGE,
            night,
            weather: Weather::Clear,
            water_temp: rng.random_range(8.0..22.0),
            air_temp: rng.random_range(0.0..20.0),
            sun: DVec3::new(sun_az.sin(), -sun_el.sin(), sun_az.cos()).normalize(),
            seed,
        }
    }

    /// Wave surface slope (∂h/∂x, ∂h/∂z) at (x, z), time t; components shorter than the
    /// pixel footprint `footprint` (m) are faded out to avoid aliasing.
    pub fn wave_slope(&self, x: f64, z: f64, t: f64, footprint: f64) -> (f64, f64) {
        let (mut sx, mut sz) = (0.0, 0.0);
        for &(amp, kx, kz, ph) in &self.waves {
            let k = (kx * kx + kz * kz).sqrt();
            let fade = (-(k * footprint * 0.5).powi(2)).exp();
            if fade < 1e-3 {
                continue;
            }
            let omega = (9.81 * k).sqrt();
            let c = (kx * x + kz * z - omega * t + ph).cos() * amp * fade;
            sx += c * kx;
            sz += c * kz;
        }
        (sx, sz)
    }
}

/// Radiance of the sea and the sky along a world direction `d` (normalised) at time `t`:
/// (thermal °C, RGB linear 0–1). `pixel_angle` is the angular size of a pixel (rad). Land is
/// composed over it by [`super::maritime_coast::background`].
pub fn sea_and_sky(sea: &SeaState, d: DVec3, t: f64, pixel_angle: f64) -> (f64, [f64; 3]) {
    if d.y.abs() < HORIZON_BAND * pixel_angle {
        horizon_pixel(sea, d, t, pixel_angle)
    } else {
        sea_or_sky(sea, d, t, pixel_angle)
    }
}

const HORIZON_BAND: f64 = 4.0;

/// Vertical samples per pixel in that band.
const HORIZON_SAMPLES: usize = 8;

/// The sea or sky radiance averaged over the pixel's vertical extent: near the horizon the sky
/// and its reflection change faster than linearly (their profiles go as a root of the
/// elevation), so a centre sample would put the horizon's edge off by a fraction of a pixel
/// that depends on where the pixel grid falls — differently in the two cameras.
fn horizon_pixel(sea: &SeaState, d: DVec3, t: f64, pixel_angle: f64) -> (f64, [f64; 3]) {
    let (mut thermal, mut rgb) = (0.0, [0.0; 3]);
    for k in 0..HORIZON_SAMPLES {
        let off = ((k as f64 + 0.5) / HORIZON_SAMPLES as f64 - 0.5) * pixel_angle;
        let (ts, cs) = sea_or_sky(sea, (d + DVec3::Y * off).normalize(), t, pixel_angle);
        thermal += ts;
        for (c, v) in rgb.iter_mut().zip(cs) {
            *c += v;
        }
    }
    let n = HORIZON_SAMPLES as f64;
    (thermal / n, rgb.map(|c| c / n))
}

/// [`background`] without land: the sea below the horizon, the sky above.
fn sea_or_sky(sea: &SeaState, d: DVec3, t: f64, pixel_angle: f64) -> (f64, [f64; 3]) {
    let elevation = -d.y; // > 0 above the horizon
    if elevation >= 0.0 {
        return sky(sea, d, elevation);
    }
    let dist = sea.camera_height / d.y;
    if dist > 30_000.0 {
        return sky(sea, d, 0.0);
    }
    let hit = d * dist;
    let footprint = dist * pixel_angle / d.y.max(1e-3);
    let (sx, sz) = sea.wave_slope(hit.x, hit.z, t, footprint);
    let normal = DVec3::new(-sx, -1.0, -sz).normalize();
    let refl = d - 2.0 * d.dot(normal) * normal;
    // Fresnel-like reflectance: grazing rays reflect the sky.
    let cos_i = (-d.dot(normal)).clamp(0.0, 1.0);
    let fresnel = 0.02 + 0.98 * (1.0 - cos_i).powi(5);
    let sky_refl = sky(sea, refl, (-refl.y).max(0.0));
    let speck = value_noise(sea.seed ^ 0x5EA, hit.x * 0.7, hit.z * 0.7);
    // Thermal: water emission mixed with the reflected sky.
    let t_water = sea.water_temp + 0.6 * (speck - 0.5);
    let thermal = (1.0 - fresnel) * t_water + fresnel * sky_refl.0;
    // RGB: deep water colour, sky reflection, sun glint.
    let deep = if sea.night {
        [0.004, 0.006, 0.01]
    } else {
        [0.02, 0.07, 0.10]
    };
    // A low sun in view spreads its glint into a broad glitter path; fog hides the sun.
    let glint = match (sea.night, sea.weather) {
        (true, _) | (false, Weather::Fog) => 0.0,
        (false, Weather::Glare) => refl.dot(sea.sun).max(0.0).powi(40) * 2.5,
        (false, Weather::Clear) => refl.dot(sea.sun).max(0.0).powi(300) * 4.0,
    };
    let mut rgb = [0.0; 3];
    for c in 0..3 {
        rgb[c] = (1.0 - fresnel) * deep[c] * (0.8 + 0.4 * speck) + fresnel * sky_refl.1[c] + glint;
    }
    haze(sea, dist, thermal, rgb, elevation)
}

/// Sky radiance at `elevation` (sine of the angle above the horizon).
fn sky(sea: &SeaState, d: DVec3, elevation: f64) -> (f64, [f64; 3]) {
    let e = elevation.clamp(0.0, 1.0);
    let thermal = sea.air_temp - 45.0 * e.powf(0.6);
    if sea.weather == Weather::Fog && !sea.night {
        // The fog layer: a flat grey sky in RGB; long-wave infrared sees through it.
        let g = 0.55 + 0.08 * e.powf(0.5);
        return (thermal, [g * 0.97, g * 0.99, g]);
    }
    let rgb = if sea.night {
        let g = 0.01 * (1.0 - e) + 0.002;
        [g * 0.7, g * 0.8, g]
    } else {
        let horizon = [0.62, 0.68, 0.74];
        let zenith = [0.2, 0.38, 0.7];
        let f = e.powf(0.5);
        let sun = d.normalize().dot(sea.sun).max(0.0).powi(64) * 0.25;
        let cloud = value_noise(sea.seed ^ 0xC10D, d.x / d.z.max(0.05) * 4.0, e * 30.0);
        let cl = ((cloud - 0.6) * 2.0).clamp(0.0, 1.0) * 0.3;
        let mut c = [0.0; 3];
        for i in 0..3 {
            c[i] = horizon[i] * (1.0 - f) + zenith[i] * f + sun + cl;
        }
        c
    };
    (thermal, rgb)
}

/// Haze: blends towards the horizon radiance with distance.
fn haze(sea: &SeaState, dist: f64, thermal: f64, rgb: [f64; 3], _elev: f64) -> (f64, [f64; 3]) {
    let f = 1.0 - (-dist / sea.visibility).exp();
    let ft = 1.0 - (-dist / sea.thermal_visibility).exp();
    let (ht, hr) = sky(sea, DVec3::Z, 0.0);
    let mut out = [0.0; 3];
    for c in 0..3 {
        out[c] = rgb[c] * (1.0 - f) + hr[c] * f;
    }
    (thermal * (1.0 - ft) + ht * ft, out)
}

/// Radiance of an object's surface (part 0 body, 1 hot part) in front of the background
/// radiance `background` (thermal °C, RGB): (thermal °C, RGB), before haze. `b_frac` is the
/// height fraction (for shading). Each modality mixes the object with its background by the
/// object's visibility in it.
pub fn object_radiance(
    sea: &SeaState,
    obj: &FloatingObject,
    part: u8,
    b_frac: f64,
    background: (f64, [f64; 3]),
) -> (f64, [f64; 3]) {
    let (background_thermal, background_rgb) = background;
    let own = if part == 1 {
        obj.temperature.1
    } else {
        obj.temperature.0
    };
    let tv = obj.thermal_visibility;
    let temp = tv * own + (1.0 - tv) * background_thermal;
    let base = if part == 1 {
        obj.colours.1
    } else {
        obj.colours.0
    };
    let light = if sea.night {
        0.03
    } else {
        0.75 + 0.35 * b_frac
    };
    let v = obj.rgb_visibility;
    let mut rgb = [0.0; 3];
    for c in 0..3 {
        rgb[c] = v * base[c] * light + (1.0 - v) * background_rgb[c];
    }
    (temp, rgb)
}

/// Applies the haze of distance `dist` to an object radiance.
pub fn hazed(sea: &SeaState, dist: f64, thermal: f64, rgb: [f64; 3]) -> (f64, [f64; 3]) {
    haze(sea, dist, thermal, rgb, 0.0)
}

/// A random floating object at a log-uniform distance within the thermal field of view
/// (`half_fov` radians, with a small overshoot so some objects are cut by the border).
///
/// Boats (engines) and swimmers are warm. Buoys and debris are passive: they sit near the
/// temperature of the water they float in (`sea.water_temp`), a few degrees above it when the
/// sun heats them by day and within about a degree of it at night (thermal crossover), so some
/// of them are barely visible in thermal and only RGB shows them — the case dual-encoder fusion
/// exists for (seed 001 §3: features "available in only one of the channels").
pub fn random_object(rng: &mut impl Rng, id: u32, half_fov: f64, sea: &SeaState) -> FloatingObject {
    let night = sea.night;
    let r: f64 = rng.random();
    let kind = if r < 0.4 {
        ObjectKind::Boat
    } else if r < 0.62 {
        ObjectKind::Buoy
    } else if r < 0.8 {
        ObjectKind::Swimmer
    } else {
        ObjectKind::Debris
    };
    let (dmin, dmax): (f64, f64) = match kind {
        ObjectKind::Boat => (60.0, 3000.0),
        ObjectKind::Buoy => (25.0, 900.0),
        ObjectKind::Swimmer => (15.0, 350.0),
        ObjectKind::Debris => (20.0, 600.0),
    };
    let dist = (dmin.ln() + rng.random::<f64>() * (dmax / dmin).ln()).exp();
    let ang = rng.random_range(-1.05..1.05) * half_fov;
    let position = (dist * ang.sin(), dist * ang.cos());
    let (half_width, height, speed) = match kind {
        ObjectKind::Boat => {
            let len = rng.random_range(5.0..30.0);
            let heading: f64 = rng.random_range(0.0..std::f64::consts::PI);
            let apparent = len * heading.sin().abs() + len * 0.3 * heading.cos().abs();
            (
                apparent / 2.0,
                len * rng.random_range(0.25..0.5),
                rng.random_range(0.0..6.0),
            )
        }
        ObjectKind::Buoy => {
            let w = rng.random_range(0.4..1.5);
            (w, w * rng.random_range(1.5..3.0), 0.0)
        }
        ObjectKind::Swimmer => (
            0.25,
            rng.random_range(0.3..0.45),
            rng.random_range(0.0..0.6),
        ),
        ObjectKind::Debris => (
            rng.random_range(0.4..4.0),
            rng.random_range(0.15..0.6),
            rng.random_range(0.0..0.4),
        ),
    };
    let dir: f64 = rng.random_range(0.0..std::f64::consts::TAU);
    let shape = [rng.random(), rng.random(), rng.random(), rng.random()];
    let temperature = match kind {
        ObjectKind::Boat => (rng.random_range(14.0..26.0), rng.random_range(30.0..55.0)),
        ObjectKind::Swimmer => (rng.random_range(24.0..30.0), rng.random_range(31.0..35.0)),
        ObjectKind::Buoy | ObjectKind::Debris => {
            let (lo, hi) = if night { (-1.0, 1.5) } else { (0.0, 5.0) };
            let body = sea.water_temp + rng.random_range(lo..hi);
            (body, body + rng.random_range(0.0..1.5))
        }
    };
    let palette: &[[f64; 3]] = match kind {
        ObjectKind::Boat => &[
            [0.9, 0.9, 0.88],
            [0.7, 0.1, 0.08],
            [0.05, 0.08, 0.2],
            [0.3, 0.3, 0.3],
        ],
        ObjectKind::Buoy => &[
            [0.95, 0.35, 0.02],
            [0.9, 0.8, 0.05],
            [0.7, 0.05, 0.05],
            [0.05, 0.45, 0.1],
        ],
        ObjectKind::Swimmer => &[[0.05, 0.05, 0.06], [0.6, 0.42, 0.32], [0.9, 0.5, 0.05]],
        ObjectKind::Debris => &[[0.3, 0.22, 0.14], [0.35, 0.35, 0.33], [0.15, 0.2, 0.12]],
    };
    let c0 = palette[rng.random_range(0..palette.len())];
    let c1 = match kind {
        ObjectKind::Boat => [0.92, 0.92, 0.9],
        ObjectKind::Swimmer => [0.6, 0.42, 0.32],
        _ => palette[rng.random_range(0..palette.len())],
    };
    let rgb_visibility = if night {
        rng.random_range(0.0..0.2)
    } else {
        match kind {
            ObjectKind::Swimmer | ObjectKind::Debris => rng.random_range(0.1..0.8),
            _ => rng.random_range(0.4..1.0),
        }
    };
    FloatingObject {
        id,
        kind,
        position,
        velocity: (speed * dir.cos(), speed * dir.sin()),
        half_width,
        height,
        shape,
        temperature,
        colours: (c0, c1),
        rgb_visibility,
        thermal_visibility: 1.0,
        bob: (
            if kind == ObjectKind::Boat { 0.05 } else { 0.12 } * rng.random::<f64>(),
            rng.random_range(0.0..std::f64::consts::TAU),
        ),
    }
}

/// Deterministic per-pixel sensor noise (standard normal) for frame `frame`, channel `ch`.
pub fn pixel_noise(seed: u64, x: u32, y: u32, frame: u32, ch: u32) -> f64 {
    super::noise::gauss(hash4(
        seed,
        x as u64,
        y as u64,
        ((frame as u64) << 8) | ch as u64,
    ))
}

/// Per-column fixed-pattern offset of the thermal sensor (standard-normal scale).
pub fn column_offset(seed: u64, x: u32) -> f64 {
    unit(hash4(seed, x as u64, 0xF1C5, 0)) - 0.5
}
