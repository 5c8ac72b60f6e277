//! Cross-modal trip accumulation (seed 001 §3.6) on a seeded synthetic trip with a known
//! residual, and single-pair success rates of each method on the same frames.

use fusionseg::align::homography::Homography;
use fusionseg::align::synthetic::cross_modal_trip;
use fusionseg::align::{align_pair, AlignOptions, Method, Model, TripAligner, TripOptions};

/// Mean distance, in thermal pixels at the thermal image corners, between `h` and the truth.
fn thermal_corner_error(h: &Homography, truth: &Homography) -> f64 {
    h.target_corner_error(truth, 160, 128).unwrap()
}

#[test]
fn trip_accumulation_aligns_every_frame() {
    let trip = cross_modal_trip(11, 12, 4);
    let truth = trip.truth().unwrap();
    let opts = AlignOptions {
        calibration: Some(trip.calibration.clone()),
        model: Model::Affine,
        ..Default::default()
    };
    let pre_err = thermal_corner_error(
        &trip.calibration.homography_rgb_to_thermal().unwrap(),
        &truth,
    );
    let mut acc = TripAligner::new(
        opts.clone(),
        TripOptions {
            min_correspondences: 600,
            ..Default::default()
        },
    );
    for f in &trip.frames {
        let r = acc.add_pair(&f.rgb, &f.thermal).unwrap();
        println!(
            "frame textureless={} matches {} collected {}",
            f.textureless, r.matches, r.collected
        );
        if acc.is_ready() {
            break;
        }
    }
    assert!(
        acc.is_ready(),
        "only {} correspondences, coverage {}",
        acc.len(),
        acc.coverage()
    );
    let est = acc.estimate().unwrap();
    assert!(est.accepted, "{:?}", est.reason);
    let err = thermal_corner_error(&est.full, &truth);
    println!(
        "trip: {} correspondences from {} of {} frames, {} inliers; corner error {err:.3} px (pre-alignment {pre_err:.2} px)",
        est.correspondences, est.frames_contributing, est.frames_added, est.inliers
    );
    assert!(err < 0.5, "trip corner error {err}");
    // the one trip homography aligns the textureless frames as well as the others
    let hazy: Vec<_> = trip.frames.iter().filter(|f| f.textureless).collect();
    assert!(!hazy.is_empty());
    for f in hazy {
        let single = align_pair(&f.rgb, &f.thermal, &opts).unwrap();
        let single_ok = single.accepted && thermal_corner_error(&single.full, &truth) < 1.0;
        println!(
            "textureless frame: single-pair features accepted={} ok={single_ok}",
            single.accepted
        );
        assert!(
            !single_ok,
            "a textureless frame should not align on its own"
        );
    }
}

#[test]
fn single_pair_success_rates_per_method() {
    let trip = cross_modal_trip(23, 8, 0);
    let truth = trip.truth().unwrap();
    for method in [
        Method::Phase,
        Method::Logpolar,
        Method::Features,
        Method::Patches,
    ] {
        let opts = AlignOptions {
            calibration: Some(trip.calibration.clone()),
            method,
            model: Model::Affine,
            ..Default::default()
        };
        let (mut ok, mut errs) = (0, Vec::new());
        for f in &trip.frames {
            let al = align_pair(&f.rgb, &f.thermal, &opts).unwrap();
            let e = thermal_corner_error(&al.full, &truth);
            if al.accepted && e < 1.0 {
                ok += 1;
            }
            errs.push(e);
        }
        println!(
            "{method:?}: {ok}/{} single pairs within 1 px; corner errors {errs:.2?}",
            trip.frames.len()
        );
        if method == Method::Features {
            assert!(
                ok * 2 >= trip.frames.len(),
                "features should align most textured pairs"
            );
        }
    }
}

#[test]
fn stacked_patches_alone_align_a_cross_modal_trip() {
    // the patch source without features, on a trip whose modalities share structure with
    // opposite contrast (and with textureless frames)
    let trip = cross_modal_trip(11, 8, 4);
    let truth = trip.truth().unwrap();
    let opts = AlignOptions {
        calibration: Some(trip.calibration.clone()),
        ..Default::default()
    };
    let mut acc = TripAligner::new(
        opts,
        TripOptions {
            use_features: false,
            use_patches: true,
            ..Default::default()
        },
    );
    for f in &trip.frames {
        acc.add_pair(&f.rgb, &f.thermal).unwrap();
    }
    let est = acc.estimate().unwrap();
    let err = thermal_corner_error(&est.full, &truth);
    println!(
        "stacked patches: {} correspondences, {} inliers, predicted ±{:.3} px; corner error {err:.3} px",
        est.patch_correspondences, est.inliers, est.corner_sigma_px
    );
    assert!(est.accepted, "{:?}", est.reason);
    assert!(err < 0.5, "corner error {err}");
}
