//! Weather of a maritime trip and what it does to each camera: the "adverse environmental
//! conditions" of seed 001 §1 under which one modality fails and the other does not, which is
//! what a second modality is for (§3: features "available in only one of the channels").
//!
//! - **Fog** blinds the RGB camera beyond a few hundred metres; long-wave infrared sees through
//!   it (its haze keeps the clear-air extinction).
//! - **Sun glare**: a low sun inside the field of view veils the RGB image (lens flare around
//!   the sun, a glitter path on the sea under it, the exposure cut for the bright sky), washing
//!   out whatever floats there; the thermal camera does not see the sun's glitter.
//! - **Thermal crossover** (by day): a passive object, or a boat with its engine off, sits at
//!   the apparent temperature of the water behind it, so it vanishes in thermal while RGB
//!   still shows it.
//!
//! Night (the RGB camera sees almost nothing) is drawn by [`super::MaritimeGenerator`].

use super::maritime_scene::{FloatingObject, ObjectKind, SeaState};
use glam::DVec3;
use rand::Rng;
use serde::Serialize;

/// The weather of a trip.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Weather {
    /// Clear air: the haze of the trip's meteorological visibility only.
    Clear,
    /// Fog: RGB visibility of 120–500 m; the thermal haze stays that of clear air.
    Fog,
    /// A low sun inside the field of view: veiling glare and glitter in RGB.
    Glare,
}

impl Weather {
    /// Lower-case name, as written in `residual.json` and printed by the demo.
    pub fn name(self) -> &'static str {
        match self {
            Weather::Clear => "clear",
            Weather::Fog => "fog",
            Weather::Glare => "glare",
        }
    }
}

/// Thermal extinction length over the clear-air (RGB) visibility.
pub const THERMAL_RANGE: f64 = 4.0;

/// Peak of the veiling glare around a low sun (linear RGB, added to every channel; the
/// sensor saturates at 1).
const VEIL_GAIN: f64 = 3.0;
/// Angular e-folding width (rad) of the veiling glare.
const VEIL_WIDTH: f64 = 0.1;
/// Exposure factor of a camera looking into the sun (auto-exposure stops down).
pub const GLARE_EXPOSURE: f64 = 0.6;

/// Draws the weather of a day trip: fog with probability `fog`, glare with probability
/// `glare`, else clear. Night trips are always [`Weather::Clear`] (the RGB camera is already
/// blind).
pub fn draw_weather(rng: &mut impl Rng, night: bool, fog: f64, glare: f64) -> Weather {
    let r: f64 = rng.random();
    if night {
        Weather::Clear
    } else if r < fog {
        Weather::Fog
    } else if r < fog + glare {
        Weather::Glare
    } else {
        Weather::Clear
    }
}

/// Sets `sea`'s weather and what comes with it: the fog's (RGB) visibility, or a sun 1–4°
/// above the horizon within ±14° of the view's centre (inside both cameras' fields of view).
pub fn apply_weather(sea: &mut SeaState, weather: Weather, rng: &mut impl Rng) {
    sea.weather = weather;
    match weather {
        Weather::Clear => {}
        Weather::Fog => sea.visibility = rng.random_range(120.0..500.0),
        Weather::Glare => {
            let az: f64 = rng.random_range(-0.25..0.25);
            let el: f64 = rng.random_range(0.017..0.07);
            sea.sun = DVec3::new(az.sin() * el.cos(), -el.sin(), az.cos() * el.cos()).normalize();
        }
    }
}

/// Veiling glare along the world direction `d` (normalised) for the RGB camera: linear
/// radiance added to every channel, `VEIL_GAIN · exp(−θ / VEIL_WIDTH)` with θ the angle to
/// the sun, zero unless the trip has [`Weather::Glare`].
pub fn veiling_glare(sea: &SeaState, d: DVec3) -> f64 {
    if sea.weather != Weather::Glare {
        return 0.0;
    }
    let theta = d.dot(sea.sun).clamp(-1.0, 1.0).acos();
    VEIL_GAIN * (-theta / VEIL_WIDTH).exp()
}

/// Puts a day-time object into thermal crossover with probability `fraction` (buoys and
/// debris) or half of it (boats drifting with the engine off; swimmers are never at water
/// temperature): its thermal visibility drops to 0–0.15 — its apparent temperature that of
/// the background behind it — and a boat loses its hot engine. Night objects are left as
/// drawn (the passive ones are already within a degree of the water, and RGB is blind).
pub fn apply_crossover(obj: &mut FloatingObject, rng: &mut impl Rng, fraction: f64, night: bool) {
    let r: f64 = rng.random();
    let v: f64 = rng.random_range(0.0..0.15);
    let p = match obj.kind {
        ObjectKind::Buoy | ObjectKind::Debris => fraction,
        ObjectKind::Boat => fraction / 2.0,
        ObjectKind::Swimmer => 0.0,
    };
    if night || r >= p {
        return;
    }
    obj.thermal_visibility = v;
    if obj.kind == ObjectKind::Boat {
        obj.temperature.1 = obj.temperature.0;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synth::maritime_scene::random_object;
    use rand::rngs::StdRng;
    use rand::SeedableRng;

    #[test]
    fn night_trips_are_clear_and_the_fractions_choose_the_weather() {
        let mut rng = StdRng::seed_from_u64(1);
        assert!((0..50).all(|_| draw_weather(&mut rng, true, 0.5, 0.5) == Weather::Clear));
        let draws: Vec<Weather> = (0..2000)
            .map(|_| draw_weather(&mut rng, false, 0.2, 0.3))
            .collect();
        let share = |w| draws.iter().filter(|&&d| d == w).count() as f64 / 2000.0;
        assert!((share(Weather::Fog) - 0.2).abs() < 0.04);
        assert!((share(Weather::Glare) - 0.3).abs() < 0.04);
        assert!((0..50).all(|_| draw_weather(&mut rng, false, 0.0, 0.0) == Weather::Clear));
    }

    #[test]
    fn glare_puts_a_low_sun_in_view_and_veils_only_near_it() {
        let mut rng = StdRng::seed_from_u64(2);
        let mut sea = SeaState::random(&mut rng, false, 3);
        let forward = DVec3::Z;
        assert_eq!(
            veiling_glare(&sea, forward),
            0.0,
            "no veil in clear weather"
        );
        apply_weather(&mut sea, Weather::Glare, &mut rng);
        let el = (-sea.sun.y).asin();
        assert!(el > 0.0 && el < 0.08, "sun elevation {el}");
        assert!(sea.sun.dot(forward) > 0.96, "sun within ±14° of the view");
        let at_sun = veiling_glare(&sea, sea.sun);
        assert!(at_sun >= 1.0, "the sensor saturates at the sun: {at_sun}");
        let away = (sea.sun + DVec3::new(0.5, 0.0, 0.0)).normalize();
        assert!(veiling_glare(&sea, away) < 0.05 * at_sun);
    }

    #[test]
    fn fog_shortens_the_visibility() {
        let mut rng = StdRng::seed_from_u64(4);
        let mut sea = SeaState::random(&mut rng, false, 5);
        apply_weather(&mut sea, Weather::Fog, &mut rng);
        assert!((120.0..500.0).contains(&sea.visibility));
        assert_eq!(sea.weather, Weather::Fog);
    }

    #[test]
    fn crossover_hides_day_objects_in_thermal_and_never_swimmers_or_night_objects() {
        let mut rng = StdRng::seed_from_u64(6);
        let sea = SeaState::random(&mut rng, false, 7);
        let mut crossed = 0;
        for id in 0..400 {
            let mut o = random_object(&mut rng, id, 0.28, &sea);
            assert_eq!(o.thermal_visibility, 1.0);
            let mut night = o.clone();
            apply_crossover(&mut night, &mut rng, 1.0, true);
            assert_eq!(night.thermal_visibility, 1.0);
            apply_crossover(&mut o, &mut rng, 1.0, false);
            match o.kind {
                ObjectKind::Swimmer => assert_eq!(o.thermal_visibility, 1.0),
                ObjectKind::Buoy | ObjectKind::Debris => assert!(o.thermal_visibility < 0.15),
                ObjectKind::Boat => {
                    if o.thermal_visibility < 1.0 {
                        assert_eq!(o.temperature.0, o.temperature.1, "engine off");
                    }
                }
            }
            crossed += usize::from(o.thermal_visibility < 1.0);
        }
        assert!(crossed > 100, "{crossed} of 400 in crossover");
    }
}
