//! The instrument's rigid shape (seed 000 §IV, §VI.A: a Ø4 mm debrider) and the grid of 3-D
//! surface points sampled on it.
//!
//! Instrument frame {I}: origin at the centre of the distal end of the cylindrical shaft, +z along
//! the shaft axis towards the handle; the tip cap occupies `z ∈ [−tip length, 0]` and the visible
//! shaft `z ∈ [0, visible_length_mm]`. Lengths in millimetres.

use super::pose::{MatrixJson, RigidTransform};
use crate::error::{Error, Result};
use glam::DVec3;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// Shape of the distal tip.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "shape", rename_all = "snake_case")]
pub enum TipShape {
    /// The shaft ends in a flat disc.
    Flat,
    /// A hemispherical cap of the shaft radius (a debrider's rounded tip).
    Hemisphere,
    /// A cone of the given length ending in a point.
    Cone {
        /// Cone length along the axis (mm).
        length_mm: f64,
    },
}

/// How densely the surface is sampled.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Sampling {
    /// Points around each ring.
    pub around: usize,
    /// Rings along the visible shaft (≥ 2: both ends).
    pub along: usize,
    /// Rings on the tip cap (excluding the shaft's distal ring; ≥ 1 for a curved tip).
    pub tip_rings: usize,
}

impl Default for Sampling {
    fn default() -> Self {
        Self {
            around: 32,
            along: 8,
            tip_rings: 4,
        }
    }
}

/// A rigid instrument description, loaded from JSON (format in `docs/tracking.md`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Instrument {
    /// Free-form name.
    pub name: String,
    /// Shaft radius (mm); 2.0 for the Ø4 mm debrider.
    pub shaft_radius_mm: f64,
    /// Shaft length that can appear in view, measured from the distal end (mm).
    pub visible_length_mm: f64,
    /// Tip geometry.
    pub tip: TipShape,
    /// ᴿT_I: the instrument frame in the tracker frame (tracker-to-instrument calibration).
    #[serde(default = "identity_json")]
    pub tracker_from_instrument: MatrixJson,
    /// Surface sampling density.
    #[serde(default)]
    pub sampling: Sampling,
}

fn identity_json() -> MatrixJson {
    RigidTransform::IDENTITY.into()
}

/// Surface points as rings around the axis, ordered from the tip apex to the proximal end; every
/// ring has the same number of points so consecutive rings' points `j` form the surface's
/// generator segments (meridians).
#[derive(Clone, Debug, PartialEq)]
pub struct SurfaceGrid {
    /// All rings (the dense grid: tip rings, then `along` shaft rings).
    pub rings: Vec<Vec<DVec3>>,
    /// Indices into `rings` of the rings that bound the convex solid: the tip rings, the distal
    /// and the proximal shaft ring. Intermediate shaft rings lie on straight generators between
    /// the two shaft end rings, so they never reach the silhouette's outer envelope.
    pub profile: Vec<usize>,
}

impl SurfaceGrid {
    /// Every sampled surface point.
    pub fn points(&self) -> impl Iterator<Item = DVec3> + '_ {
        self.rings.iter().flatten().copied()
    }
}

impl Instrument {
    /// The default Ø4 mm debrider: 2 mm shaft radius, 60 mm visible, hemispherical tip.
    pub fn debrider() -> Self {
        Self {
            name: "debrider-4mm".into(),
            shaft_radius_mm: 2.0,
            visible_length_mm: 60.0,
            tip: TipShape::Hemisphere,
            tracker_from_instrument: identity_json(),
            sampling: Sampling::default(),
        }
    }

    /// Checks dimensions, sampling and ᴿT_I; `what` names the source in errors.
    pub fn validate(&self, what: &str) -> Result<()> {
        let bad = |m: String| Err(Error::Invalid(format!("{what}: {m}")));
        if !(self.shaft_radius_mm.is_finite() && self.shaft_radius_mm > 0.0) {
            return bad(format!(
                "`shaft_radius_mm` must be > 0, got {}",
                self.shaft_radius_mm
            ));
        }
        if !(self.visible_length_mm.is_finite() && self.visible_length_mm > 0.0) {
            return bad(format!(
                "`visible_length_mm` must be > 0, got {}",
                self.visible_length_mm
            ));
        }
        if let TipShape::Cone { length_mm } = self.tip {
            if !(length_mm.is_finite() && length_mm > 0.0) {
                return bad(format!("`tip.length_mm` must be > 0, got {length_mm}"));
            }
        }
        let s = self.sampling;
        if s.around < 3
            || s.along < 2
            || s.tip_rings < 1
            || s.around * (s.along + s.tip_rings) > 100_000
        {
            return bad(format!(
                "`sampling` needs around ≥ 3, along ≥ 2, tip_rings ≥ 1 (and < 100000 points), got {s:?}"
            ));
        }
        self.tracker_from_instrument
            .to_transform(&format!("{what}: `tracker_from_instrument`"))?;
        Ok(())
    }

    /// Loads and validates an instrument JSON file.
    pub fn load(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        let ins: Instrument =
            serde_json::from_str(&text).map_err(|e| Error::format(path, e.to_string()))?;
        ins.validate(&path.display().to_string())?;
        Ok(ins)
    }

    /// Writes the description as pretty JSON, atomically.
    pub fn save(&self, path: &Path) -> Result<()> {
        let text =
            serde_json::to_string_pretty(self).map_err(|e| Error::format(path, e.to_string()))?;
        crate::io::write_atomic(path, text.as_bytes())
    }

    /// ᴿT_I, validated.
    pub fn tracker_from_instrument(&self) -> Result<RigidTransform> {
        self.tracker_from_instrument
            .to_transform("instrument `tracker_from_instrument`")
    }

    /// Length of the tip cap along the axis (mm).
    pub fn tip_length_mm(&self) -> f64 {
        match self.tip {
            TipShape::Flat => 0.0,
            TipShape::Hemisphere => self.shaft_radius_mm,
            TipShape::Cone { length_mm } => length_mm,
        }
    }

    /// Samples the surface grid in the instrument frame.
    pub fn surface_grid(&self) -> SurfaceGrid {
        let s = self.sampling;
        let r = self.shaft_radius_mm;
        let ring = |radius: f64, z: f64| -> Vec<DVec3> {
            (0..s.around)
                .map(|j| {
                    let a = std::f64::consts::TAU * j as f64 / s.around as f64;
                    DVec3::new(radius * a.cos(), radius * a.sin(), z)
                })
                .collect()
        };
        let mut rings = Vec::new();
        // Tip rings from the apex (or the flat disc's centre) towards the shaft (exclusive).
        let n = s.tip_rings;
        for k in 0..n {
            let f = k as f64 / n as f64; // 0 at the apex
            let (rad, z) = match self.tip {
                TipShape::Flat => (r * f, 0.0),
                TipShape::Hemisphere => {
                    let phi = f * std::f64::consts::FRAC_PI_2;
                    (r * phi.sin(), -r * phi.cos())
                }
                TipShape::Cone { length_mm } => (r * f, -length_mm * (1.0 - f)),
            };
            rings.push(ring(rad, z));
        }
        let first_shaft = rings.len();
        for k in 0..s.along {
            let z = self.visible_length_mm * k as f64 / (s.along - 1) as f64;
            rings.push(ring(r, z));
        }
        let mut profile: Vec<usize> = (0..first_shaft).collect();
        profile.push(first_shaft);
        profile.push(rings.len() - 1);
        SurfaceGrid { rings, profile }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn grid_lies_on_the_surface() {
        let ins = Instrument::debrider();
        ins.validate("debrider").unwrap();
        let g = ins.surface_grid();
        assert_eq!(g.rings.len(), 4 + 8);
        for p in g.points() {
            let rho = (p.x * p.x + p.y * p.y).sqrt();
            if p.z >= 0.0 {
                assert!((rho - 2.0).abs() < 1e-12 && p.z <= 60.0 + 1e-12);
            } else {
                assert!(((rho * rho + p.z * p.z).sqrt() - 2.0).abs() < 1e-12);
            }
        }
        assert_eq!(*g.profile.last().unwrap(), g.rings.len() - 1);
    }

    #[test]
    fn json_round_trip_and_validation() {
        let ins = Instrument::debrider();
        let text = serde_json::to_string(&ins).unwrap();
        let back: Instrument = serde_json::from_str(&text).unwrap();
        assert_eq!(ins, back);
        let mut bad = ins.clone();
        bad.shaft_radius_mm = -1.0;
        assert!(bad
            .validate("x")
            .unwrap_err()
            .to_string()
            .contains("shaft_radius_mm"));
    }
}

#[cfg(test)]
mod asset_tests {
    use super::*;

    #[test]
    fn committed_assets_load() {
        let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("assets");
        Instrument::load(&root.join("instrument/debrider_4mm.json")).unwrap();
        let cam =
            crate::geometry::Camera::load(&root.join("camera/endoscope_320x240.json")).unwrap();
        assert!(cam.camera_from_endoscope().unwrap().is_some());
    }
}
