//! GPU eq. (4) kernel parity: `shaders/likelihood.wgsl` vs its CPU twin and vs the fast CPU path
//! on random poses and maps of odd sizes, with the output poisoned (NaN) before each dispatch and
//! the map read from channel 1 of an NCHW buffer (as the CNN plan leaves it). Skips with a message
//! when no adapter exists unless `FUSIONSEG_REQUIRE_GPU` is set.

use fusionseg::backend::gpu::GpuContext;
use fusionseg::fusion::gpu_likelihood::{gpu_twin_likelihood, GpuEvaluator, GpuLikelihood, GpuMap};
use fusionseg::fusion::likelihood::{ConfidenceMap, ParticleScene};
use fusionseg::fusion::tracker::{Mode, Tracker, TrackerConfig};
use fusionseg::geometry::projection::PosedInstrument;
use fusionseg::geometry::{Camera, FieldOfView, Instrument, PoseInput, RigidTransform};
use glam::{DMat3, DQuat, DVec3};
use rand::{Rng, SeedableRng};

fn context() -> Option<GpuContext> {
    match GpuContext::new() {
        Ok(c) => Some(c),
        Err(e) if std::env::var_os("FUSIONSEG_REQUIRE_GPU").is_none() => {
            eprintln!("skipping GPU likelihood test: {e}");
            None
        }
        Err(e) => panic!("FUSIONSEG_REQUIRE_GPU is set but no GPU context: {e}"),
    }
}

fn scene(seed: u64, w: u32, h: u32) -> (Camera, RigidTransform, Vec<f32>) {
    let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
    let mut cam = Camera::pinhole(
        w,
        h,
        0.9 * w as f64,
        0.9 * w as f64,
        w as f64 / 2.0 - 0.3,
        h as f64 / 2.0 + 0.2,
    );
    cam.fov = Some(FieldOfView {
        cx: w as f64 / 2.0,
        cy: h as f64 / 2.0,
        radius: 0.48 * w.min(h) as f64,
    });
    let q = DQuat::from_euler(
        glam::EulerRot::XYZ,
        rng.random_range(-1.2..1.2),
        rng.random_range(1.0..2.2),
        rng.random_range(-3.0..3.0),
    );
    let t = DVec3::new(
        rng.random_range(-8.0..8.0),
        rng.random_range(-6.0..6.0),
        rng.random_range(25.0..60.0),
    );
    let pose = RigidTransform::new(DMat3::from_quat(q), t, "pose").unwrap();
    (
        cam,
        pose,
        (0..w * h).map(|_| rng.random_range(0.0..1.0)).collect(),
    )
}

#[test]
fn gpu_likelihood_matches_twin_and_fast_cpu() {
    let Some(ctx) = context() else { return };
    let mut gpu = GpuLikelihood::new(ctx.clone()).unwrap();
    gpu.poison = Some(f32::NAN);
    let grid = Instrument::debrider().surface_grid();
    let mut nonempty = 0;
    for (seed, (w, h), kernel) in [
        (1u64, (161u32, 119u32), 25usize),
        (2, (97, 83), 25),
        (3, (45, 37), 7),
        (4, (160, 120), 25),
    ] {
        let (cam, pose, plane) = scene(seed, w, h);
        // An NCHW [1, 2, h, w] buffer: channel 0 garbage, channel 1 the confidence plane.
        let mut nchw = vec![7.0f32; (w * h) as usize];
        nchw.extend_from_slice(&plane);
        let buf = ctx.storage_f32("cnn output", &nchw);
        let gm = GpuMap::nchw_channel(&buf, [1, 2, h as usize, w as usize], 0, 1).unwrap();
        let map = ConfidenceMap::new(w, h, &plane, "plane").unwrap();
        let sc = ParticleScene::new(
            cam.clone(),
            PosedInstrument::new(&grid, &pose),
            &map,
            kernel,
        )
        .unwrap();
        let mut rng = rand::rngs::StdRng::seed_from_u64(seed + 50);
        let offsets: Vec<DVec3> = (0..37)
            .map(|_| {
                DVec3::new(
                    rng.random_range(-4.0..4.0),
                    rng.random_range(-4.0..4.0),
                    rng.random_range(-5.0..5.0),
                )
            })
            .collect();
        let g = gpu.score(gm, &sc, &offsets).unwrap();
        let fast = sc.likelihoods(&offsets);
        for (i, e) in offsets.iter().enumerate() {
            let poly = sc.posed.silhouette(&cam, *e).polygon;
            let twin = gpu_twin_likelihood(&poly, &map, sc.context.fov_spans(), kernel);
            assert!(
                g[i].is_finite(),
                "likelihood {w}×{h} particle {i}: unwritten (NaN)"
            );
            assert!(
                (g[i] - twin).abs() <= 1e-4 + 1e-4 * twin.abs(),
                "{w}×{h} k{kernel} particle {i}: gpu {} twin {twin}",
                g[i]
            );
            assert!(
                (g[i] - fast[i]).abs() < 1e-3,
                "{w}×{h} k{kernel} particle {i}: gpu {} fast {}",
                g[i],
                fast[i]
            );
            nonempty += (fast[i] != 0.0) as usize;
        }
    }
    assert!(nonempty > 60, "only {nonempty} non-empty silhouettes");
    // Bad input: a map that does not fit the buffer, wrong M_c rows.
    let small = ctx.storage_f32("small", &[0.0; 10]);
    assert!(GpuMap::nchw_channel(&small, [1, 2, 4, 4], 0, 1).is_err());
    let gm = GpuMap {
        buffer: &small,
        offset: 0,
        width: 5,
        height: 2,
    };
    assert!(gpu.score_polygons(gm, &[(0, 5)], 25, &[vec![]]).is_err());
}

#[test]
fn tracker_runs_on_the_gpu_evaluator() {
    let Some(ctx) = context() else { return };
    let mut cam = Camera::pinhole(96, 72, 84.0, 84.0, 47.5, 35.5);
    cam.fov = Some(FieldOfView {
        cx: 47.5,
        cy: 35.5,
        radius: 35.0,
    });
    let ins = Instrument::debrider();
    let pose = RigidTransform::new(
        DMat3::from_quat(DQuat::from_rotation_y(0.9)),
        DVec3::new(-3.0, 1.0, 45.0),
        "p",
    )
    .unwrap();
    let half = cam.scaled_to(48, 36);
    let m = PosedInstrument::new(&ins.surface_grid(), &pose)
        .silhouette(&half, DVec3::ZERO)
        .mask_spans(&half, &half.fov_spans())
        .to_mask();
    let data: Vec<f32> = m.data.iter().map(|&v| v as f32).collect();
    let map = ConfidenceMap::new(48, 36, &data, "m").unwrap();
    let mut tr = Tracker::new(
        TrackerConfig {
            mode: Mode::Pf,
            ..Default::default()
        },
        cam,
        &ins,
        Box::new(GpuEvaluator::new(ctx).unwrap()),
    )
    .unwrap();
    let kin = PoseInput::Camera(RigidTransform {
        translation: pose.translation + DVec3::new(0.8, -0.5, 0.0),
        ..pose
    });
    for f in 0..4 {
        let (mask, rec) = tr.process(f, &kin, &map).unwrap();
        assert_eq!((mask.width, mask.height), (96, 72));
        if f > 0 {
            assert!(rec.filter.unwrap().max_weight.unwrap() > 0.3);
        }
    }
}
