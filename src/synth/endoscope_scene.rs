//! What differs from one surgery to the next: each endoscope video draws its own look of the
//! tissue's grey and bright patches (from warm bone to the instrument's own steel grey: bone,
//! fibrin, mucus, titanium clips), how many of them there are, how many are bar-shaped, and the
//! camera's white balance. The labelled frames come from one video, so a model trained on them
//! meets in other videos distractors its labels never covered. `hard` and `--scene-variety`
//! turn it on; docs/tracking.md "Round 8" measured it against seed 000's far outliers.

use super::noise::{hash4, unit};

/// One video's draw of the scene look.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct SceneLook {
    /// How metal-like the grey patches are: 0 = warm bone white, 1 = the colour of this video's
    /// instrument steel.
    pub patch_metal: f64,
    /// Factor on the level's grey patches per field of view.
    pub patch_count: f64,
    /// Share of the grey patches that are cylinder-shaded bars.
    pub bar_share: f64,
    /// The camera's white balance: a gain per linear RGB channel (geometric mean 1).
    pub white_balance: [f64; 3],
}

impl SceneLook {
    /// Every video alike: bone-like patches, the level's counts, neutral white balance.
    pub fn neutral(bar_share: f64) -> Self {
        SceneLook {
            patch_metal: 0.0,
            patch_count: 1.0,
            bar_share,
            white_balance: [1.0; 3],
        }
    }

    /// The look of the video with sequence seed `seed`; `variety` scales how far videos differ
    /// (0 = [`SceneLook::neutral`]), `bar_share` is the level's.
    pub fn draw(seed: u64, variety: f64, bar_share: f64) -> Self {
        if variety <= 0.0 {
            return Self::neutral(bar_share);
        }
        let r = |k: u64| unit(hash4(seed, k, 0x5CE4E, 0));
        let v = variety.min(1.0);
        let wb: [f64; 3] =
            std::array::from_fn(|c| (0.08 * variety * (2.0 * r(3 + c as u64) - 1.0)).exp());
        let gm = (wb[0] * wb[1] * wb[2]).cbrt();
        SceneLook {
            patch_metal: v * r(0),
            patch_count: (0.5 * variety * (2.0 * r(1) - 1.0)).exp(),
            bar_share: (bar_share + 0.3 * v * (2.0 * r(2) - 1.0)).clamp(0.0, 1.0),
            white_balance: wb.map(|g| g / gm),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn no_variety_is_neutral_and_draws_stay_in_range() {
        assert_eq!(SceneLook::draw(9, 0.0, 0.5), SceneLook::neutral(0.5));
        let looks: Vec<SceneLook> = (0..200).map(|s| SceneLook::draw(s, 1.0, 0.5)).collect();
        for l in &looks {
            assert!((0.0..=1.0).contains(&l.patch_metal));
            assert!((0.6..=1.65).contains(&l.patch_count));
            assert!((0.2..=0.8).contains(&l.bar_share));
            let gm = l.white_balance.iter().product::<f64>().cbrt();
            assert!((gm - 1.0).abs() < 1e-12);
        }
        let metal: Vec<f64> = looks.iter().map(|l| l.patch_metal).collect();
        assert!(metal.iter().any(|&m| m < 0.2) && metal.iter().any(|&m| m > 0.8));
    }
}
