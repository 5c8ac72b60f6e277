//! Occlusion-robust tracking (beyond seed 000): when tissue hides the instrument tip, eq. (4)
//! scores a silhouette pulled back along the shaft above the true one (its distal end then lies
//! on visible shaft, the hidden tip in its ring), and Algorithm 1 follows. Here the tracker
//! first checks whether the tip is visible at the current estimate — the mean confidence of
//! S₂ over the distal part of the silhouette against its mean over the shaft — and, on a frame
//! with the tip occluded, either holds the filter or scores the particles with eq. (4) on the
//! shaft alone (the distal part left out of M, so the hidden tip costs nothing).

use super::likelihood::LikelihoodContext;
use crate::error::{Error, Result};
use crate::geometry::instrument::TipShape;
use crate::geometry::projection::PosedInstrument;
use crate::geometry::{Camera, Instrument, RigidTransform, RowSpans, SurfaceGrid};
use glam::DVec3;
use serde::Serialize;

/// What the tracker does on a frame whose tip is judged occluded.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum OcclusionPolicy {
    /// Nothing: every frame is scored with eq. (4) on the whole silhouette (Algorithm 1).
    Ignore,
    /// Hold the filter: particles and estimate stay as they were.
    Hold,
    /// Score the particles with eq. (4) on the shaft's silhouette only.
    Shaft,
}

impl std::str::FromStr for OcclusionPolicy {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        match s {
            "ignore" => Ok(Self::Ignore),
            "hold" => Ok(Self::Hold),
            "shaft" => Ok(Self::Shaft),
            _ => Err(Error::Invalid(format!(
                "unknown occlusion policy {s:?} (ignore, hold, shaft)"
            ))),
        }
    }
}

/// Settings of the tip-visibility check.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct OcclusionConfig {
    /// The policy.
    pub policy: OcclusionPolicy,
    /// Length of shaft (mm) counted with the tip cap as the distal part.
    pub distal_mm: f64,
    /// The tip is occluded when its mean confidence is below `ratio` × the shaft's.
    pub ratio: f64,
}

impl Default for OcclusionConfig {
    fn default() -> Self {
        Self {
            policy: OcclusionPolicy::Shaft,
            distal_mm: 2.0,
            ratio: 0.6,
        }
    }
}

/// The instrument cut into its distal part (tip cap + `distal_mm` of shaft) and the shaft
/// behind it, as surface grids in the instrument frame.
#[derive(Clone, Debug)]
pub struct InstrumentParts {
    distal: SurfaceGrid,
    shaft: SurfaceGrid,
    /// Instrument ← shaft-part frame (a shift of `distal_mm` along +z).
    shaft_from: RigidTransform,
}

impl InstrumentParts {
    /// Cuts `instrument` at `distal_mm` from its distal end.
    pub fn new(instrument: &Instrument, distal_mm: f64) -> Result<Self> {
        if !(distal_mm > 0.0 && distal_mm < instrument.visible_length_mm) {
            return Err(Error::Invalid(format!(
                "occlusion check: the distal part ({distal_mm} mm) must be shorter than the visible shaft ({} mm)",
                instrument.visible_length_mm
            )));
        }
        let distal = Instrument {
            visible_length_mm: distal_mm,
            ..instrument.clone()
        };
        let shaft = Instrument {
            visible_length_mm: instrument.visible_length_mm - distal_mm,
            tip: TipShape::Flat,
            ..instrument.clone()
        };
        Ok(Self {
            distal: distal.surface_grid(),
            shaft: shaft.surface_grid(),
            shaft_from: RigidTransform::from_translation(DVec3::new(0.0, 0.0, distal_mm)),
        })
    }

    /// The distal part at pose ᶜT_I.
    pub fn distal(&self, camera_from_instrument: &RigidTransform) -> PosedInstrument {
        PosedInstrument::new(&self.distal, camera_from_instrument)
    }

    /// The shaft part at pose ᶜT_I.
    pub fn shaft(&self, camera_from_instrument: &RigidTransform) -> PosedInstrument {
        PosedInstrument::new(
            &self.shaft,
            &camera_from_instrument.then_after(&self.shaft_from),
        )
    }
}

/// The tip-visibility check of one frame.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct TipCheck {
    /// Mean S₂ over the distal part's silhouette (∩ M_c).
    pub distal_mean: f64,
    /// Mean S₂ over the shaft's silhouette (∩ M_c).
    pub shaft_mean: f64,
    /// Whether the tip is judged occluded.
    pub occluded: bool,
}

/// Checks the tip at offset `e` on the map of `context` (whose camera is `camera`).
pub fn check_tip(
    context: &LikelihoodContext,
    camera: &Camera,
    distal: &PosedInstrument,
    shaft: &PosedInstrument,
    e: DVec3,
    ratio: f64,
) -> TipCheck {
    let mean = |p: &PosedInstrument| {
        let poly = p.silhouette(camera, e).polygon;
        let t = context.terms(&RowSpans::from_convex_polygon(
            &poly,
            camera.width,
            camera.height,
        ));
        (t.count_in > 0).then(|| t.sum_in / t.count_in as f64)
    };
    let (d, s) = (mean(distal), mean(shaft));
    let occluded = matches!((d, s), (Some(d), Some(s)) if d < ratio * s);
    TipCheck {
        distal_mean: d.unwrap_or(0.0),
        shaft_mean: s.unwrap_or(0.0),
        occluded,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::projection::PosedInstrument;
    use crate::tracking::likelihood::ConfidenceMap;

    /// A map that is the instrument's silhouette, minus a disc over its tip.
    #[test]
    fn hidden_tip_is_detected_and_a_visible_one_is_not() {
        let cam: Camera =
            serde_json::from_str(crate::synth::endoscope::DEFAULT_CAMERA_JSON).unwrap();
        let half = cam.scaled_to(160, 120);
        let ins = Instrument::debrider();
        let pose = RigidTransform {
            rotation: crate::synth::endoscope_kinematics::frame_with_z(DVec3::new(0.6, 0.3, -0.75)),
            translation: DVec3::new(-2.0, 1.0, 40.0),
        };
        let whole = PosedInstrument::new(&ins.surface_grid(), &pose)
            .silhouette(&half, DVec3::ZERO)
            .mask_spans(&half, &half.fov_spans())
            .to_mask();
        let tip = half.project(pose.translation).unwrap();
        let visible: Vec<f32> = whole.data.iter().map(|&v| v as f32 * 0.9).collect();
        let mut hidden = visible.clone();
        for y in 0..120 {
            for x in 0..160 {
                if (glam::DVec2::new(x as f64, y as f64) - tip).length() < 8.0 {
                    hidden[y * 160 + x] = 0.05;
                }
            }
        }
        let parts = InstrumentParts::new(&ins, 2.0).unwrap();
        let (d, s) = (parts.distal(&pose), parts.shaft(&pose));
        for (data, occluded) in [(&visible, false), (&hidden, true)] {
            let map = ConfidenceMap::new(160, 120, data, "test").unwrap();
            let ctx = LikelihoodContext::new(&map, &half, 25).unwrap();
            let c = check_tip(&ctx, &half, &d, &s, DVec3::ZERO, 0.6);
            assert_eq!(c.occluded, occluded, "{c:?}");
        }
        assert!(InstrumentParts::new(&ins, 100.0).is_err());
        assert_eq!(
            "hold".parse::<OcclusionPolicy>().unwrap(),
            OcclusionPolicy::Hold
        );
        assert!("x".parse::<OcclusionPolicy>().is_err());
    }
}
