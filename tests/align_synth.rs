//! RGB–thermal alignment on the synthetic maritime trips (`src/synth/maritime*.rs`) against the
//! generator's ground truth `MaritimeGenerator::true_rgb_to_thermal`, at the demo's
//! resolution (thermal 80×64) with one day and one night trip.
//!
//! What holds today, and is asserted: trip accumulation never makes a trip worse than the
//! calibration pre-alignment (an estimate the correspondences do not support is rejected by
//! the gates and the determinedness check, and the pre-alignment kept), with features only and
//! with the stacked patch correspondences (the default).
//!
//! What does not hold yet (issue 6's target, < 0.5 px mean corner error at thermal resolution):
//! `trip_accumulation_reaches_half_a_pixel` is ignored; run it with `--ignored` to see the
//! figures (docs/calibration.md, "Synthetic maritime trips").

use fusionseg::align::homography::Homography;
use fusionseg::align::raster::Raster;
use fusionseg::align::{AlignOptions, TripAligner, TripOptions};
use fusionseg::synth::{MaritimeConfig, MaritimeGenerator};

/// Per trip: (night, pre-alignment error, trip estimate error), thermal-corner errors in px.
fn run(use_patches: bool) -> Vec<(bool, f64, f64)> {
    let gen = MaritimeGenerator::new(MaritimeConfig {
        seed: 7,
        trips: 2,
        frames: 6,
        scale: 0.125,
        night_fraction: 0.3,
    })
    .unwrap();
    let cal = gen.calibration.clone();
    let pre = cal.homography_rgb_to_thermal().unwrap();
    let (tw, th) = (
        gen.calibration.thermal.width as usize,
        gen.calibration.thermal.height as usize,
    );
    (0..gen.trips.len())
        .map(|t| {
            let truth = gen.true_rgb_to_thermal(t);
            let err = |h: &Homography| h.target_corner_error(&truth, tw, th).unwrap();
            let mut acc = TripAligner::new(
                AlignOptions {
                    calibration: Some(cal.clone()),
                    ..AlignOptions::default()
                },
                TripOptions {
                    min_correspondences: 200,
                    use_patches,
                    ..TripOptions::default()
                },
            );
            for f in 0..gen.config.frames {
                let fr = gen.render(t, f).unwrap();
                let rgb = Raster::from_dynamic(&image::DynamicImage::ImageRgb8(fr.rgb));
                let thermal = Raster::from_dynamic(&image::DynamicImage::ImageLuma16(fr.thermal));
                acc.add_pair(&rgb, &thermal).unwrap();
            }
            let est = acc.estimate().unwrap();
            let night = gen.trips[t].sea.night;
            println!(
                "trip {t} night={night} patches={use_patches}: pre-alignment {:.3} px, trip estimate {:.3} px (accepted {}, {} correspondences; {:?})",
                err(&pre),
                err(&est.full),
                est.accepted,
                est.correspondences,
                est.reason
            );
            (night, err(&pre), err(&est.full))
        })
        .collect()
}

#[test]
fn trip_accumulation_never_worsens_the_prealignment() {
    for use_patches in [false, true] {
        let r = run(use_patches);
        assert!(
            r.iter().any(|t| t.0) && r.iter().any(|t| !t.0),
            "day and night"
        );
        for (night, pre, est) in r {
            assert!(pre > 0.5, "the residual must be visible: {pre}");
            assert!(
                est <= pre + 1e-9,
                "night={night} patches={use_patches}: {est} px vs pre-alignment {pre} px"
            );
        }
    }
}

#[test]
#[ignore = "issue 6's target is not reached on the maritime generator yet (docs/calibration.md)"]
fn trip_accumulation_reaches_half_a_pixel() {
    for (night, pre, est) in run(true) {
        assert!(
            est < 0.5 && est < pre,
            "night={night}: {est} px (pre {pre} px)"
        );
    }
}
