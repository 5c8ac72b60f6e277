//! RGB–thermal alignment on the synthetic maritime trips (`src/synth/maritime*.rs`) against the
//! generator's ground truth `MaritimeGenerator::true_rgb_to_thermal`.
//!
//! - Open sea (no coast): only horizontal structure (horizon, wave crests) is seen, which
//!   leaves the horizontal shift undetermined; trip accumulation must never make such a trip
//!   worse than the calibration pre-alignment (the estimate is rejected by the gates and the
//!   determinedness check, and the pre-alignment kept), with features only and with the
//!   stacked patch correspondences (the default). At 80×64.
//! - Along a coast: a mean corner error under 0.5 px at thermal resolution
//!   (160×128, the demo's detection size) over the trips, every trip improved at least
//!   twofold. Figures: `cargo run --release --example align_report` (docs/calibration.md).

use fusionseg::align::homography::Homography;
use fusionseg::align::raster::Raster;
use fusionseg::align::{AlignOptions, TripAligner, TripOptions};
use fusionseg::synth::{MaritimeConfig, MaritimeGenerator};

/// Per trip: (night, pre-alignment error, trip estimate error), thermal-corner errors in px.
fn run(config: MaritimeConfig, use_patches: bool) -> Vec<(bool, f64, f64)> {
    let gen = MaritimeGenerator::new(config).unwrap();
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

/// Two open-sea trips (one by day, one at night) at 80×64, in clear weather (fog and glare
/// trips are the demo's: its alignment table shows how they fare).
fn open_sea() -> MaritimeConfig {
    MaritimeConfig {
        seed: 7,
        trips: 2,
        frames: 6,
        scale: 0.125,
        night_fraction: 0.3,
        coast_fraction: 0.0,
        ..clear_weather()
    }
}

/// The default data set without fog or glare.
fn clear_weather() -> MaritimeConfig {
    MaritimeConfig {
        fog_fraction: 0.0,
        glare_fraction: 0.0,
        ..MaritimeConfig::default()
    }
}

#[test]
fn open_sea_trip_accumulation_never_worsens_the_prealignment() {
    for use_patches in [false, true] {
        let r = run(open_sea(), use_patches);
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
fn coastal_trip_accumulation_reaches_half_a_pixel() {
    let r = run(
        MaritimeConfig {
            seed: 7,
            trips: 8,
            frames: 16,
            scale: 0.25,
            night_fraction: 0.3,
            coast_fraction: 1.0,
            ..clear_weather()
        },
        true,
    );
    assert!(
        r.iter().any(|t| t.0) && r.iter().any(|t| !t.0),
        "day and night"
    );
    for &(night, pre, est) in &r {
        assert!(
            est < 0.5 * pre,
            "night={night}: {est} px against the pre-alignment's {pre} px"
        );
    }
    let mean = r.iter().map(|t| t.2).sum::<f64>() / r.len() as f64;
    let pre = r.iter().map(|t| t.1).sum::<f64>() / r.len() as f64;
    println!("mean corner error: pre-alignment {pre:.3} px, trip accumulation {mean:.3} px");
    assert!(mean < 0.5, "mean corner error {mean} px");
}
