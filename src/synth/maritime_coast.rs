//! A distant coastline on the horizon: a ridge of hills with a harbour town along a range of
//! azimuths, seen by both cameras (seed 001 §3.4 names "a shady border between land and
//! water"; its trips near the coast are the ones with structure to align on). The open sea
//! constrains the RGB–thermal alignment only vertically (horizon, wave crests); the skyline,
//! the headlands' ends and the buildings' sides fix it horizontally too.
//!
//! The shore stands at one horizontal distance, beyond every floating object, so objects are
//! always in front of it. Land is rendered with analytic vertical coverage and four azimuth
//! samples per pixel, so its edges are anti-aliased alike in both cameras' pixel grids.

use super::maritime_scene::{hazed, sea_and_sky, SeaState};
use super::noise::fbm;
use glam::DVec3;
use rand::Rng;

/// Nearest shore distance (m): beyond the farthest floating object (boats up to 3 km).
pub const MIN_COAST_DISTANCE: f64 = 3200.0;

/// One building of the harbour town.
#[derive(Debug, Clone)]
pub struct Building {
    /// Azimuth of its centre (rad, positive to the right of the forward axis).
    pub azimuth: f64,
    /// Half width (rad).
    pub half_width: f64,
    /// Height above the sea (m).
    pub height: f64,
    /// Surface temperature above the air temperature (°C).
    pub warmth: f64,
    /// Linear RGB colour of its façade by day.
    pub colour: [f64; 3],
    /// Fraction of its façade that is lit windows at night (0–1).
    pub lit: f64,
}

/// Land along the horizon.
#[derive(Debug, Clone)]
pub struct Coastline {
    /// Horizontal distance of the shore (m).
    pub distance: f64,
    /// Azimuth range it covers (rad), start < end.
    pub azimuth: (f64, f64),
    /// Height scale of the ridge (m).
    pub ridge: f64,
    /// Buildings on the shore, in front of the ridge.
    pub buildings: Vec<Building>,
    /// Land surface temperature above the air temperature (°C): sun-heated by day,
    /// cooler by night.
    pub warmth: f64,
    /// Linear RGB colour of the hills by day.
    pub colour: [f64; 3],
    /// Seed of the land texture.
    pub seed: u64,
}

/// The land seen through one pixel: the fraction of the pixel it covers and its mean
/// radiance there, after haze.
#[derive(Debug, Clone, Copy)]
pub struct LandHit {
    /// Covered fraction of the pixel (0–1].
    pub coverage: f64,
    /// Thermal radiance (°C).
    pub thermal: f64,
    /// Linear RGB.
    pub rgb: [f64; 3],
}

impl Coastline {
    /// A random coastline for a trip whose thermal camera sees `half_fov` (rad) either side:
    /// it covers between a third of that view and all of it, at 3.2 km to 9 km (nearer in
    /// haze, where a farther one would not be seen at all).
    pub fn random(rng: &mut impl Rng, half_fov: f64, visibility: f64, night: bool) -> Self {
        let width = rng.random_range(0.7..2.8) * half_fov;
        let start = rng.random_range(-1.6 * half_fov..(1.2 * half_fov - width * 0.35));
        let distance = (MIN_COAST_DISTANCE + rng.random::<f64>() * 0.9 * visibility).min(9000.0);
        let (a0, a1) = (start, start + width);
        let town_c = rng.random_range(a0..a1);
        let town_w = width * rng.random_range(0.1..0.35);
        let n = rng.random_range(8..40);
        let palette = [
            [0.75, 0.72, 0.66],
            [0.55, 0.3, 0.2],
            [0.85, 0.85, 0.82],
            [0.35, 0.36, 0.38],
        ];
        let buildings = (0..n)
            .map(|_| Building {
                azimuth: (town_c + rng.random_range(-1.0..1.0) * town_w).clamp(a0, a1),
                half_width: rng.random_range(6.0..30.0) / distance,
                height: rng.random_range(10.0..60.0),
                warmth: if night {
                    rng.random_range(2.0..7.0)
                } else {
                    rng.random_range(-1.0..4.0)
                },
                colour: palette[rng.random_range(0..palette.len())],
                lit: rng.random_range(0.1..0.6),
            })
            .collect();
        Coastline {
            distance,
            azimuth: (a0, a1),
            ridge: rng.random_range(80.0..350.0),
            buildings,
            warmth: if night {
                rng.random_range(-4.0..0.0)
            } else {
                rng.random_range(2.0..9.0)
            },
            colour: [
                rng.random_range(0.05..0.12),
                rng.random_range(0.08..0.15),
                rng.random_range(0.04..0.08),
            ],
            seed: rng.random(),
        }
    }

    /// Ridge height (m) at azimuth `az`, `None` off the shore. Steep ends: headlands.
    fn ridge_height(&self, az: f64) -> Option<f64> {
        let (a0, a1) = self.azimuth;
        if az < a0 || az > a1 {
            return None;
        }
        let along = az * self.distance;
        let end = (az - a0).min(a1 - az) * self.distance;
        let taper = (end / 120.0).min(1.0);
        let hills = ((fbm(self.seed, along / 900.0, 0.5, 4, 0.5) - 0.2) / 0.6).clamp(0.0, 1.0);
        // Rocky crests: ridged noise, sharp peaks and notches.
        let crest = 1.0 - (2.0 * fbm(self.seed ^ 0xC4E5, along / 160.0, 1.5, 2, 0.5) - 1.0).abs();
        Some(self.ridge * (0.12 + 0.63 * hills + 0.25 * crest) * taper.sqrt())
    }

    /// The tallest building covering azimuth `az`.
    fn building_at(&self, az: f64) -> Option<&Building> {
        self.buildings
            .iter()
            .filter(|b| (az - b.azimuth).abs() <= b.half_width)
            .max_by(|a, b| a.height.total_cmp(&b.height))
    }

    /// The land seen through the pixel of centre direction `d` (normalised) and angular size
    /// `pixel_angle`, or `None` where the pixel shows no land.
    pub fn hit(&self, sea: &SeaState, d: DVec3, pixel_angle: f64) -> Option<LandHit> {
        let horiz = (d.x * d.x + d.z * d.z).sqrt();
        if horiz < 1e-6 || d.z <= 0.0 {
            return None;
        }
        let tan_el = -d.y / horiz;
        let (dist, cam) = (self.distance, sea.camera_height);
        // Heights above the sea (m) at the shore that the pixel spans.
        let half = 0.5 * pixel_angle;
        let (y0, y1) = (cam + dist * (tan_el - half), cam + dist * (tan_el + half));
        let top = self.ridge.max(50.0) + 50.0;
        if y1 <= 0.0 || y0 >= top {
            return None;
        }
        let az = d.x.atan2(d.z);
        let span = y1 - y0;
        let footprint = dist * pixel_angle;
        let (mut cover, mut thermal, mut rgb) = (0.0, 0.0, [0.0; 3]);
        const SUB: usize = 4;
        for k in 0..SUB {
            let a = az + pixel_angle * ((k as f64 + 0.5) / SUB as f64 - 0.5);
            let ridge = self.ridge_height(a);
            let building = ridge.and(self.building_at(a));
            let hb = building.map_or(0.0, |b| b.height);
            let hr = ridge.unwrap_or(0.0).max(hb);
            // Façade on [0, hb], hillside on [hb, hr], clipped to the pixel.
            for (lo, hi, facade) in [(0.0, hb, true), (hb, hr, false)] {
                let (l, h) = (lo.max(y0), hi.min(y1));
                if h <= l {
                    continue;
                }
                let frac = (h - l) / span / SUB as f64;
                let y = 0.5 * (l + h);
                let (t, c) = match (facade, building) {
                    (true, Some(b)) => self.facade(sea, b, y),
                    _ => self.hillside(sea, a * dist, y, footprint),
                };
                cover += frac;
                thermal += frac * t;
                for ch in 0..3 {
                    rgb[ch] += frac * c[ch];
                }
            }
        }
        if cover <= 0.0 {
            return None;
        }
        let (t, c) = hazed(sea, dist / horiz, thermal / cover, rgb.map(|v| v / cover));
        Some(LandHit {
            coverage: cover.min(1.0),
            thermal: t,
            rgb: c,
        })
    }

    /// Hillside radiance at `along` metres along the shore and `y` metres above the sea: a
    /// mosaic of forest and open fields or rock, with a finer texture. By day the open ground
    /// is brighter in RGB and sun-warmed in thermal; at night it has cooled below the forest,
    /// so the mosaic's edges show in both cameras (with either contrast sign).
    fn hillside(&self, sea: &SeaState, along: f64, y: f64, footprint: f64) -> (f64, [f64; 3]) {
        let scale = (2.0 * footprint).max(60.0);
        let tex = fbm(self.seed ^ 0x1A4D, along / scale, y / (0.5 * scale), 3, 0.5);
        let m = fbm(self.seed ^ 0xF0E5, along / 300.0, y / 110.0, 3, 0.5);
        let open = ((m - 0.45) / 0.1).clamp(0.0, 1.0);
        let open = open * open * (3.0 - 2.0 * open);
        let (thermal, light) = if sea.night {
            (-2.5 * open + 1.0 * (tex - 0.5), 0.02)
        } else {
            (
                3.5 * open + 2.0 * (tex - 0.5),
                (0.45 + 1.1 * open) * (0.7 + 0.6 * tex),
            )
        };
        let colour = [
            self.colour[0] * (1.0 + 1.2 * open),
            self.colour[1] * (1.0 + 0.5 * open),
            self.colour[2],
        ];
        (
            sea.air_temp + self.warmth + thermal,
            colour.map(|c| c * light),
        )
    }

    /// Façade radiance of building `b` at `y` metres above the sea: by day its colour, shaded
    /// a little towards the ground; at night dark but for its lit windows, which are also warm.
    fn facade(&self, sea: &SeaState, b: &Building, y: f64) -> (f64, [f64; 3]) {
        let shade = 0.7 + 0.3 * (y / b.height).clamp(0.0, 1.0);
        if sea.night {
            let glow = 0.35 * b.lit;
            (
                sea.air_temp + b.warmth + 2.0 * b.lit,
                [glow, glow * 0.8, glow * 0.45],
            )
        } else {
            (sea.air_temp + b.warmth, b.colour.map(|c| c * shade))
        }
    }
}

/// Background radiance along a world direction `d` (normalised) at time `t`:
/// (thermal °C, RGB linear 0–1). `pixel_angle` is the angular size of a pixel (rad). Land,
/// where the trip has a coast, covers the sea and the sky by its pixel coverage.
pub fn background(
    sea: &SeaState,
    coast: Option<&Coastline>,
    d: DVec3,
    t: f64,
    pixel_angle: f64,
) -> (f64, [f64; 3]) {
    let (thermal, rgb) = sea_and_sky(sea, d, t, pixel_angle);
    match coast.and_then(|c| c.hit(sea, d, pixel_angle)) {
        Some(land) => {
            let f = land.coverage;
            let mut out = rgb;
            for (o, l) in out.iter_mut().zip(land.rgb) {
                *o = *o * (1.0 - f) + l * f;
            }
            (thermal * (1.0 - f) + land.thermal * f, out)
        }
        None => (thermal, rgb),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::rngs::StdRng;
    use rand::SeedableRng;

    fn sea_with_coast(night: bool) -> (SeaState, Coastline) {
        let mut rng = StdRng::seed_from_u64(3);
        let sea = SeaState::random(&mut rng, night, 11);
        let mut coast = Coastline::random(&mut rng, 0.28, sea.visibility, night);
        coast.azimuth = (-0.2, 0.2);
        (sea, coast)
    }

    #[test]
    fn land_is_seen_above_the_waterline_and_beyond_every_object() {
        let (sea, coast) = sea_with_coast(false);
        assert!(coast.distance >= MIN_COAST_DISTANCE);
        let pa = 1e-3;
        // Just above the waterline, inside the azimuth range: land, fully covered.
        let tan = -sea.camera_height / coast.distance + 3.0 * pa;
        let d = DVec3::new(0.0, -tan, 1.0).normalize();
        let hit = coast.hit(&sea, d, pa).expect("land in view");
        assert!((hit.coverage - 1.0).abs() < 1e-9, "{}", hit.coverage);
        assert!(hit.thermal.is_finite() && hit.rgb.iter().all(|c| c.is_finite()));
        // Below the waterline (the sea in front of the shore), high in the sky, and outside
        // the azimuth range: no land.
        let below = DVec3::new(0.0, -(tan - 10.0 * pa), 1.0).normalize();
        assert!(coast.hit(&sea, below, pa).is_none());
        assert!(coast
            .hit(&sea, DVec3::new(0.0, -0.3, 1.0).normalize(), pa)
            .is_none());
        assert!(coast
            .hit(&sea, DVec3::new(0.5, -tan, 1.0).normalize(), pa)
            .is_none());
    }

    #[test]
    fn the_waterline_pixel_is_partly_covered() {
        let (sea, coast) = sea_with_coast(false);
        let pa = 1e-3;
        // A pixel centred on the waterline: the lower half sees the sea.
        let tan = -sea.camera_height / coast.distance;
        let d = DVec3::new(0.0, -tan, 1.0).normalize();
        let hit = coast.hit(&sea, d, pa).unwrap();
        assert!((hit.coverage - 0.5).abs() < 0.02, "{}", hit.coverage);
    }
}
