//! How hard a synthetic endoscope sequence is: the difficulty levels, the knobs each level sets
//! (motion, light, pose errors and the failure modes of instrument segmentation), and the
//! bounded occlusion spells of tissue over the instrument tip.
//!
//! `normal`, the default, is calibrated against seed 000 Table I with the *trained* ToolNet-C
//! (docs/tracking.md, "Seed-calibrated data"); `clean` keeps the look the generator had before
//! that calibration (few distractors, a CNN near 97 % mDSC).

use super::noise::{hash4, unit};

/// How hard the sequence is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Difficulty {
    /// Slow motion, steady light, small pose errors, no occlusion, no distractors.
    Easy,
    /// The generator's look before the seed calibration: the paper's mix of motion, light and
    /// reflections, long occlusion waves, few distractors, 2–3 mm pose errors.
    Clean,
    /// Seed-calibrated (the default): wet specular highlights, grey and bright tissue patches,
    /// steel tinted by the tissue's light, blood, smoke, motion blur, light fall-off, bounded
    /// occlusion spells, navigation-sized pose errors.
    Normal,
    /// Normal with every failure mode stronger, larger pose errors and each video its own look
    /// (`--scene-variety 1`).
    Hard,
}

/// Bounded spells of tissue occluding the instrument tip: time is cut into cycles of
/// `max_spell_s / share` seconds and each cycle holds one spell of 40–100 % of `max_spell_s` at a
/// random offset, so no spell is longer than `max_spell_s` and at most `share` of any cycle is
/// occluded (on average 70 % of it).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct OcclusionSpells {
    /// Upper bound of the occluded share of the video (0 = never occluded).
    pub share: f64,
    /// Longest spell (s).
    pub max_spell_s: f64,
}

impl OcclusionSpells {
    /// No occlusion.
    pub const NONE: OcclusionSpells = OcclusionSpells {
        share: 0.0,
        max_spell_s: 0.0,
    };

    /// Checks the bounds; `what` names the source in errors.
    pub fn validate(&self, what: &str) -> crate::error::Result<()> {
        if !(0.0..=1.0).contains(&self.share) || !self.max_spell_s.is_finite() {
            return Err(crate::error::Error::Invalid(format!(
                "{what}: occlusion share must be in [0, 1] (got {}) and the spell length finite",
                self.share
            )));
        }
        if self.share > 0.0 && self.max_spell_s <= 0.0 {
            return Err(crate::error::Error::Invalid(format!(
                "{what}: occlusion spells need a positive maximum length (got {} s)",
                self.max_spell_s
            )));
        }
        Ok(())
    }

    /// The cycle index of the spell time `t` (s) lies in, if any; `seed` draws the spells.
    pub fn active(&self, seed: u64, t: f64) -> Option<u64> {
        if self.share <= 0.0 || self.max_spell_s <= 0.0 || t < 0.0 {
            return None;
        }
        let cycle = self.max_spell_s / self.share.min(1.0);
        let k = (t / cycle).floor();
        let h = hash4(seed, k as u64, 0x0CC1, 0);
        let len = self.max_spell_s * (0.4 + 0.6 * unit(h));
        let start = k * cycle + (cycle - len).max(0.0) * unit(hash4(h, 1, 2, 3));
        (t >= start && t < start + len).then_some(k as u64)
    }
}

/// Single knobs a user sets over a difficulty level's: `--occlusion-share` /
/// `--occlusion-max-s`, `--pose-error` (the size of the navigation system's errors) and
/// `--scene-variety` (how far one video's look differs from another's).
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize)]
pub struct KnobOverrides {
    /// Occlusion spells in place of the level's.
    pub occlusion: Option<OcclusionSpells>,
    /// Magnitude of the kinematic error model in place of the level's ([`Knobs::pose_error`]).
    pub pose_error: Option<f64>,
    /// Variety of the videos' looks in place of the level's ([`Knobs::scene_variety`]).
    pub scene_variety: Option<f64>,
}

impl KnobOverrides {
    /// The level's knobs with these overrides; an out-of-range override is an error naming it.
    pub fn apply(&self, mut knobs: Knobs) -> crate::error::Result<Knobs> {
        if let Some(o) = self.occlusion {
            o.validate("--occlusion-share/--occlusion-max-s")?;
            knobs.occlusion = o;
        }
        if let Some(e) = self.pose_error {
            if !(e.is_finite() && e >= 0.0) {
                return Err(crate::error::Error::Invalid(format!(
                    "--pose-error {e}: expected a finite magnitude ≥ 0 (1 = bias 2 mm, drift 1 mm, \
                     jitter 0.2 mm)"
                )));
            }
            knobs.pose_error = e;
        }
        if let Some(v) = self.scene_variety {
            if !(v.is_finite() && v >= 0.0) {
                return Err(crate::error::Error::Invalid(format!(
                    "--scene-variety {v}: expected a finite value ≥ 0 (0 = every video alike, \
                     1 = hard's)"
                )));
            }
            knobs.scene_variety = v;
        }
        Ok(knobs)
    }
}

/// Every knob of one level (dimensionless strengths unless a unit is named).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Knobs {
    /// Scale of the fast-motion bursts (0 = slow motion only; blur follows the speed).
    pub fast_motion: f64,
    /// Swing of the scope light's brightness.
    pub brightness_swing: f64,
    /// Magnitude of the kinematic error model (bias 2 mm, drift 1 mm, jitter 0.2 mm per unit).
    pub pose_error: f64,
    /// Share of time with a mirror reflection of the instrument on the wet tissue.
    pub reflections: f64,
    /// Occlusion of the tip by tissue.
    pub occlusion: OcclusionSpells,
    /// The old generator's occlusion timing wave (share of time), used by `clean` and `hard`
    /// only in place of bounded spells when `occlusion.share` is 0.
    pub occlusion_wave: f64,
    /// Strength of the wet specular highlights on the tissue.
    pub specular: f64,
    /// Grey or bright tissue patches (bone, cartilage, fibrin, mucus) per field of view.
    pub grey_patches: f64,
    /// Share of the grey patches shaped and shaded like a cylinder (bone or cartilage ridges:
    /// bar-like, glossy, without the instrument's brushed-metal lines).
    pub bar_share: f64,
    /// Share of the instrument's diffuse colour that is the cavity's light reflected off the
    /// tissue (inter-reflection: the steel takes the tissue's hue), 0 = neutral steel.
    pub metal_tint: f64,
    /// Blood pools on the tissue.
    pub blood: f64,
    /// Blood smears on the instrument.
    pub smears: f64,
    /// Peak density of smoke / mist episodes.
    pub smoke: f64,
    /// Light fall-off towards the border of the field of view (vignetting, 1 − a·r²).
    pub falloff: f64,
    /// How far one video's look differs from another's (`SceneLook::draw`: the grey patches'
    /// metal likeness, count and bar share, the white balance); 0 = every video alike (every
    /// level but `hard`; round 8 of docs/tracking.md did not meet its criterion for `normal`).
    pub scene_variety: f64,
}

impl Difficulty {
    /// The knobs of this level.
    pub fn knobs(self) -> Knobs {
        let base = Knobs {
            fast_motion: 0.0,
            brightness_swing: 0.1,
            pose_error: 0.5,
            reflections: 0.0,
            occlusion: OcclusionSpells::NONE,
            occlusion_wave: 0.0,
            specular: 1.2,
            grey_patches: 0.0,
            bar_share: 0.0,
            metal_tint: 0.0,
            blood: 0.0,
            smears: 0.0,
            smoke: 0.0,
            falloff: 0.45,
            scene_variety: 0.0,
        };
        match self {
            Difficulty::Easy => base,
            Difficulty::Clean => Knobs {
                fast_motion: 1.0,
                brightness_swing: 0.35,
                pose_error: 1.0,
                reflections: 0.5,
                occlusion_wave: 0.15,
                ..base
            },
            Difficulty::Normal => Knobs {
                fast_motion: 1.0,
                brightness_swing: 0.35,
                pose_error: 0.65,
                reflections: 0.5,
                occlusion: OcclusionSpells {
                    share: 0.3,
                    max_spell_s: 2.0,
                },
                specular: 3.0,
                grey_patches: 4.0,
                bar_share: 0.5,
                metal_tint: 0.45,
                blood: 1.0,
                smears: 0.5,
                smoke: 0.9,
                falloff: 0.8,
                ..base
            },
            Difficulty::Hard => Knobs {
                fast_motion: 2.0,
                brightness_swing: 0.6,
                pose_error: 0.9,
                reflections: 1.0,
                occlusion: OcclusionSpells {
                    share: 0.4,
                    max_spell_s: 3.0,
                },
                specular: 3.5,
                grey_patches: 6.0,
                bar_share: 0.5,
                metal_tint: 0.6,
                blood: 1.3,
                smears: 1.3,
                smoke: 1.0,
                falloff: 0.85,
                scene_variety: 1.0,
                ..base
            },
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn spells_are_bounded_in_length_and_share() {
        let s = OcclusionSpells {
            share: 0.3,
            max_spell_s: 2.0,
        };
        let dt = 1.0 / 30.0;
        let flags: Vec<bool> = (0..30 * 600)
            .map(|i| s.active(42, i as f64 * dt).is_some())
            .collect();
        let share = flags.iter().filter(|&&f| f).count() as f64 / flags.len() as f64;
        assert!(share > 0.1 && share <= 0.3, "share {share}");
        let mut run = 0usize;
        let mut longest = 0usize;
        for &f in &flags {
            run = if f { run + 1 } else { 0 };
            longest = longest.max(run);
        }
        assert!(
            longest as f64 * dt <= 2.0 + dt,
            "spell of {} frames",
            longest
        );
        assert!(longest as f64 * dt >= 0.8, "spells too short: {longest}");
        assert!(OcclusionSpells::NONE.active(42, 1.0).is_none());
        assert!(OcclusionSpells {
            share: 1.5,
            max_spell_s: 1.0
        }
        .validate("t")
        .is_err());
    }
}
