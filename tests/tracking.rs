//! Tracking integration tests (seed 000 §IV–V): the particle filter on a synthetic sequence with
//! an injected kinematic error, re-initialisation on an all-zero map, determinism, bad input.

use fusionseg::geometry::projection::PosedInstrument;
use fusionseg::geometry::{Camera, FieldOfView, Instrument, PoseInput, RigidTransform};
use fusionseg::tracking::filter::{CovarianceFrame, FilterConfig};
use fusionseg::tracking::likelihood::ConfidenceMap;
use fusionseg::tracking::tracker::{CpuEvaluator, Mode, Tracker, TrackerConfig};
use glam::{DMat3, DQuat, DVec3};

fn camera() -> Camera {
    let mut c = Camera::pinhole(320, 240, 280.0, 280.0, 159.5, 119.5);
    c.fov = Some(FieldOfView {
        cx: 159.5,
        cy: 119.5,
        radius: 116.0,
    });
    c
}

/// True pose at frame t: the debrider enters from the lower right, moving slowly.
fn true_pose(t: usize) -> RigidTransform {
    let q = DQuat::from_rotation_y(0.9) * DQuat::from_rotation_x(-0.6);
    let drift = DVec3::new(0.05, -0.03, 0.02) * t as f64;
    RigidTransform::new(
        DMat3::from_quat(q),
        DVec3::new(-3.0, 2.0, 45.0) + drift,
        "truth",
    )
    .unwrap()
}

/// Injected kinematic error: constant bias plus slow drift (mm).
fn injected(t: usize) -> DVec3 {
    DVec3::new(1.6, -1.2, 0.8) + DVec3::new(0.02, 0.01, 0.0) * t as f64
}

/// Half-resolution confidence map: 0.9 on the true silhouette, 0.05 elsewhere, plus a far
/// false-positive blob.
fn map_for(cam: &Camera, ins: &Instrument, t: usize) -> Vec<f32> {
    let half = cam.scaled_to(160, 120);
    let posed = PosedInstrument::new(&ins.surface_grid(), &true_pose(t));
    let m = posed
        .silhouette(&half, DVec3::ZERO)
        .mask_spans(&half, &half.fov_spans())
        .to_mask();
    let mut d: Vec<f32> = m
        .data
        .iter()
        .map(|&v| if v == 1 { 0.9 } else { 0.05 })
        .collect();
    for y in 10..20 {
        for x in 30..42 {
            d[y * 160 + x] = 0.95;
        }
    }
    d
}

fn tracker(mode: Mode, seed: u64) -> Tracker {
    tracker_with(
        TrackerConfig {
            mode,
            ..Default::default()
        },
        seed,
    )
}

fn tracker_with(mut cfg: TrackerConfig, seed: u64) -> Tracker {
    cfg.filter.seed = seed;
    Tracker::new(
        cfg,
        camera(),
        &Instrument::debrider(),
        Box::new(CpuEvaluator),
    )
    .unwrap()
}

fn run(seed: u64, frames: usize) -> Vec<(DVec3, DVec3)> {
    run_with(TrackerConfig::default(), seed, frames)
}

fn run_with(cfg: TrackerConfig, seed: u64, frames: usize) -> Vec<(DVec3, DVec3)> {
    let cam = camera();
    let ins = Instrument::debrider();
    let mut tr = tracker_with(cfg, seed);
    (0..frames)
        .map(|t| {
            let truth = true_pose(t);
            let kin = RigidTransform {
                translation: truth.translation + injected(t),
                ..truth
            };
            let data = map_for(&cam, &ins, t);
            let map = ConfidenceMap::new(160, 120, &data, "synthetic").unwrap();
            let (_, rec) = tr.process(t as u64, &PoseInput::Camera(kin), &map).unwrap();
            (DVec3::from_array(rec.error_mm), injected(t))
        })
        .collect()
}

/// The injected error is a constant bias plus a slow drift. A silhouette observes the position
/// across the line of sight well, but depth along the viewing ray only through the small change
/// of scale (1 mm at 45 mm ≈ 2 %), so the residual is measured where the mask is decided: the
/// displacement, in pixels, of the instrument's tip and of a shaft point 15 mm behind it between
/// the true pose and the refined one, relative to that displacement at the raw kinematic pose;
/// plus the lateral (x, y) residual in mm. Algorithm 1 (a random walk) follows the growing drift
/// closely; the bounded error model (ρ = 0.98 pulls towards the kinematic pose) lags it a
/// little. The default's shaft-frame covariance moves little along the shaft's image direction
/// (the real maps' eq. (4) prefers a silhouette pulled back there, docs/tracking.md), so it is
/// checked across the shaft, where it must converge as well, and must not be worse than the
/// kinematic pose overall.
#[test]
fn filter_converges_on_injected_bias_and_drift() {
    let ray_frame = TrackerConfig {
        filter: FilterConfig {
            covariance: DMat3::from_diagonal(DVec3::new(0.1, 0.1, 0.01)),
            covariance_frame: CovarianceFrame::ViewingRay,
            threshold: 0.3,
            ..FilterConfig::default()
        },
        ..TrackerConfig::default()
    };
    for seed in [11, 12, 13] {
        check_convergence(seed, TrackerConfig::algorithm1(Mode::Pf), 0.2);
        check_convergence(seed, ray_frame.clone(), 0.3);
        check_across_shaft(seed, TrackerConfig::default(), 0.1);
    }
}

/// The tip's image-plane error across the shaft's projection after 30 frames, relative to the
/// kinematic pose's, below `bound`; the whole image-plane residual below 0.6 (0.40–0.49 measured).
fn check_across_shaft(seed: u64, cfg: TrackerConfig, bound: f64) {
    let cam = camera();
    let out = run_with(cfg, seed, 40);
    let (mut across, mut whole) = (Vec::new(), Vec::new());
    for (t, (e, b)) in out.iter().enumerate().skip(30) {
        let truth = true_pose(t);
        let at = cam.project(truth.translation).unwrap();
        let axis = (cam
            .project(truth.apply(DVec3::new(0.0, 0.0, 10.0)))
            .unwrap()
            - at)
            .normalize();
        let off = |shift: DVec3| cam.project(truth.translation + shift).unwrap() - at;
        let (raw, refined) = (off(*b), off(*b + *e));
        across.push(refined.perp_dot(axis).abs() / raw.perp_dot(axis).abs());
        whole.push(refined.length() / raw.length());
    }
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    eprintln!(
        "seed {seed}: across the shaft {:.3}, whole {:.3}",
        mean(&across),
        mean(&whole)
    );
    assert!(
        mean(&across) < bound,
        "across-shaft residuals after 30 frames: {across:?}"
    );
    assert!(mean(&whole) < 0.6, "image-plane residuals: {whole:?}");
}

fn check_convergence(seed: u64, cfg: TrackerConfig, bound: f64) {
    let cam = camera();
    let out = run_with(cfg, seed, 40);
    let px = |pose: &RigidTransform, shift: DVec3| {
        [DVec3::ZERO, DVec3::new(0.0, 0.0, 15.0)]
            .map(|p| cam.project(pose.apply(p) + shift).unwrap())
    };
    let mut image_resid = Vec::new();
    let mut lateral_resid = Vec::new();
    for (t, (e, b)) in out.iter().enumerate() {
        let truth = true_pose(t);
        let at_truth = px(&truth, DVec3::ZERO);
        let raw = px(&truth, *b);
        let refined = px(&truth, *b + *e);
        let d = |a: [glam::DVec2; 2], c: [glam::DVec2; 2]| {
            (a[0] - c[0]).length() + (a[1] - c[1]).length()
        };
        image_resid.push(d(refined, at_truth) / d(raw, at_truth));
        lateral_resid.push((*e + *b).truncate().length() / b.truncate().length());
    }
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    eprintln!(
        "seed {seed}: image {:.3} lateral {:.3}",
        mean(&image_resid[30..]),
        mean(&lateral_resid[30..])
    );
    assert!(
        mean(&image_resid[30..]) < bound && image_resid[39] < bound,
        "image-plane residuals after 30 frames: {:?}",
        &image_resid[30..]
    );
    assert!(
        mean(&lateral_resid[30..]) < bound + 0.05,
        "lateral residuals after 30 frames: {:?}",
        &lateral_resid[30..]
    );
    assert!(
        image_resid[0] > 0.99,
        "the filter starts from zero error: {:?}",
        &image_resid[..3]
    );
}

#[test]
fn same_seed_same_output() {
    let a = run(5, 8);
    assert_eq!(a, run(5, 8));
    assert_ne!(a, run(6, 8));
}

#[test]
fn all_zero_map_triggers_discount_and_reinit() {
    let cam = camera();
    let ins = Instrument::debrider();
    let mut tr = tracker(Mode::Pf, 2);
    let mut last = DVec3::ZERO;
    for t in 0..15 {
        let truth = true_pose(t);
        let kin = RigidTransform {
            translation: truth.translation + injected(t),
            ..truth
        };
        let data = map_for(&cam, &ins, t);
        let (_, rec) = tr
            .process(
                t as u64,
                &PoseInput::Camera(kin),
                &ConfidenceMap::new(160, 120, &data, "m").unwrap(),
            )
            .unwrap();
        last = DVec3::from_array(rec.error_mm);
    }
    assert!(last.length() > 0.5);
    let zeros = vec![0.0f32; 160 * 120];
    let zmap = ConfidenceMap::new(160, 120, &zeros, "zero").unwrap();
    let kin = PoseInput::Camera(true_pose(15));
    let (_, rec) = tr.process(15, &kin, &zmap).unwrap();
    let f = rec.filter.clone().unwrap();
    assert!(f.unreliable && f.max_weight == Some(0.0));
    assert!((DVec3::from_array(rec.error_mm) - last * 0.7).length() < 1e-12);
    let (_, rec2) = tr.process(16, &kin, &zmap).unwrap();
    assert!(rec2.filter.unwrap().initialised);
    assert_eq!(rec2.error_mm, rec.error_mm);
}

#[test]
fn modes_and_bad_input() {
    let cam = camera();
    let ins = Instrument::debrider();
    let data = map_for(&cam, &ins, 0);
    let map = ConfidenceMap::new(160, 120, &data, "m").unwrap();
    let kin = PoseInput::Camera(RigidTransform {
        translation: true_pose(0).translation + injected(0),
        ..true_pose(0)
    });
    for mode in [Mode::Silhouette, Mode::Cnn, Mode::Template] {
        let (m, rec) = tracker(mode, 0).process(0, &kin, &map).unwrap();
        assert_eq!((m.width, m.height), (320, 240));
        assert!(rec.mask_pixels > 100, "{mode:?}");
    }
    // Template matching corrects most of the offset (measured against the true silhouette).
    let truth_mask = {
        let posed = PosedInstrument::new(&ins.surface_grid(), &true_pose(0));
        posed
            .silhouette(&cam, DVec3::ZERO)
            .mask_spans(&cam, &cam.fov_spans())
            .to_mask()
    };
    let diff = |m: &fusionseg::geometry::Mask| {
        m.data
            .iter()
            .zip(&truth_mask.data)
            .filter(|(a, b)| a != b)
            .count()
    };
    let (raw, _) = tracker(Mode::Silhouette, 0).process(0, &kin, &map).unwrap();
    let (tm, _) = tracker(Mode::Template, 0).process(0, &kin, &map).unwrap();
    assert!(
        diff(&tm) < diff(&raw),
        "template {} vs raw {}",
        diff(&tm),
        diff(&raw)
    );

    let mut tr = tracker(Mode::Pf, 0);
    // Wrong map size.
    let small = vec![0.0f32; 100 * 80];
    let e = tr
        .process(0, &kin, &ConfidenceMap::new(100, 80, &small, "m").unwrap())
        .unwrap_err()
        .to_string();
    assert!(e.contains("100×80") && e.contains("320×240"), "{e}");
    // Instrument wholly behind the camera.
    let behind = PoseInput::Camera(RigidTransform::from_translation(DVec3::new(
        0.0, 0.0, -80.0,
    )));
    let e = tr.process(1, &behind, &map).unwrap_err().to_string();
    assert!(e.contains("behind"), "{e}");
    // Navigation pose without ᶜT_E in the camera file.
    let nav = PoseInput::Navigation {
        localizer_from_endoscope: RigidTransform::IDENTITY,
        localizer_from_tracker: RigidTransform::IDENTITY,
    };
    assert!(tr
        .process(2, &nav, &map)
        .unwrap_err()
        .to_string()
        .contains("camera_from_endoscope"));
}

/// With the tip hidden in the map (a tissue fold over it from frame 12 on), eq. (4) prefers a
/// silhouette pulled back along the shaft. The default tracker sees the hidden tip and holds
/// its estimate, so its image-plane tip error stays well below the kinematic one; every
/// occluded frame is flagged.
#[test]
fn hidden_tip_does_not_pull_the_default_filter_back() {
    let cam = camera();
    let half = cam.scaled_to(160, 120);
    let ins = Instrument::debrider();
    let mut tr = tracker(Mode::Pf, 4);
    let (mut kin_px, mut ref_px, mut flagged) = (0.0, 0.0, 0);
    for t in 0..40 {
        let truth = true_pose(t);
        let kin = RigidTransform {
            translation: truth.translation + injected(0),
            ..truth
        };
        let mut data = map_for(&cam, &ins, t);
        if t >= 12 {
            let tip = half.project(truth.translation).unwrap();
            for y in 0..120 {
                for x in 0..160 {
                    if (glam::DVec2::new(x as f64, y as f64) - tip).length() < 9.0 {
                        data[y * 160 + x] = 0.05;
                    }
                }
            }
        }
        let map = ConfidenceMap::new(160, 120, &data, "occluded").unwrap();
        let (_, rec) = tr.process(t as u64, &PoseInput::Camera(kin), &map).unwrap();
        let px = |p: DVec3| cam.project(p).unwrap();
        if t >= 20 {
            flagged += rec.tip.unwrap().occluded as usize;
            let at = px(truth.translation);
            kin_px += (px(kin.translation) - at).length();
            ref_px += (px(DVec3::from_array(rec.position_mm)) - at).length();
        }
    }
    assert!(
        flagged >= 18,
        "tip judged occluded on {flagged} of 20 frames"
    );
    assert!(
        ref_px < 0.6 * kin_px,
        "tip error {:.2} px after the filter vs {:.2} px kinematic",
        ref_px / 20.0,
        kin_px / 20.0
    );
}
