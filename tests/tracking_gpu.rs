//! GPU eq. (4) kernel parity: `shaders/likelihood.wgsl` (and its subgroup twin
//! `likelihood_subgroup.wgsl` where the adapter has subgroups) vs its CPU twin and vs the fast CPU
//! path on random poses and maps of odd sizes, with the output poisoned (NaN) before each dispatch and
//! the map read from channel 1 of an NCHW buffer (as the CNN plan leaves it). Skips with a message
//! when no adapter exists unless `FUSIONSEG_REQUIRE_GPU` is set.

use fusionseg::backend::gpu::kernels::WorkgroupReduction;
use fusionseg::backend::gpu::GpuContext;
use fusionseg::geometry::projection::PosedInstrument;
use fusionseg::geometry::{Camera, FieldOfView, Instrument, PoseInput, RigidTransform};
use fusionseg::tracking::gpu_likelihood::{
    gpu_twin_likelihood, GpuEvaluator, GpuLikelihood, GpuMap,
};
use fusionseg::tracking::likelihood::{ConfidenceMap, ParticleScene};
use fusionseg::tracking::tracker::{Mode, Tracker, TrackerConfig};
use glam::{DMat3, DQuat, DVec3};

mod common;
use common::gpu_context;
use common::scenes::{random_likelihood_scene, random_offsets};

#[test]
fn gpu_likelihood_matches_twin_and_fast_cpu() {
    let Some(ctx) = gpu_context(module_path!()) else {
        return;
    };
    let mut reductions = vec![WorkgroupReduction::Tree];
    if ctx.has_subgroups() {
        reductions.push(WorkgroupReduction::Subgroup);
    } else {
        eprintln!(
            "{}: no subgroups on this adapter, tree reduction only",
            ctx.describe()
        );
    }
    for reduction in reductions {
        let gpu = GpuLikelihood::with_reduction(ctx.clone(), reduction).unwrap();
        likelihoods_match_twin_and_fast_cpu(&ctx, gpu, reduction);
    }
}

fn likelihoods_match_twin_and_fast_cpu(
    ctx: &GpuContext,
    mut gpu: GpuLikelihood,
    reduction: WorkgroupReduction,
) {
    gpu.poison = Some(f32::NAN);
    let grid = Instrument::debrider().surface_grid();
    let mut nonempty = 0;
    for (seed, (w, h), kernel) in [
        (1u64, (161u32, 119u32), 25usize),
        (2, (97, 83), 25),
        (3, (45, 37), 7),
        (4, (160, 120), 25),
    ] {
        let (cam, pose, plane) = random_likelihood_scene(seed, w, h);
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
        let offsets = random_offsets(seed + 50, 37);
        let g = gpu.score(gm, &sc, &offsets).unwrap();
        let fast = sc.likelihoods(&offsets);
        for (i, e) in offsets.iter().enumerate() {
            let poly = sc.posed.silhouette(&cam, *e).polygon;
            let twin = gpu_twin_likelihood(&poly, &map, sc.context.fov_spans(), kernel);
            assert!(
                g[i].is_finite(),
                "{reduction:?} likelihood {w}×{h} particle {i}: unwritten (NaN)"
            );
            assert!(
                (g[i] - twin).abs() <= 1e-4 + 1e-4 * twin.abs(),
                "{reduction:?} {w}×{h} k{kernel} particle {i}: gpu {} twin {twin}",
                g[i]
            );
            assert!(
                (g[i] - fast[i]).abs() < 1e-3,
                "{reduction:?} {w}×{h} k{kernel} particle {i}: gpu {} fast {}",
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
    let Some(ctx) = gpu_context(module_path!()) else {
        return;
    };
    let cam = small_camera();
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

/// The likelihood reads ToolNet-C's output where the GPU plan left it (channel 1 of
/// `output_buffer(0)`), with no readback of the map, and matches the CPU fast path on the same
/// map read back separately.
#[test]
fn gpu_likelihood_reads_the_cnn_plan_output_buffer() {
    use fusionseg::backend::gpu::GpuBackend;
    use fusionseg::backend::Plan;
    use fusionseg::nn::models::{ModelConfig, ModelKind};
    let Some(ctx) = gpu_context(module_path!()) else {
        return;
    };
    let graph = ModelKind::ToolNetC
        .build(&ModelConfig {
            widths: Some(vec![4, 4, 4, 4]),
            seed: 2,
        })
        .unwrap();
    let (w, h) = (41usize, 33usize);
    let mut plan = GpuBackend::from_context(ctx.clone())
        .compile_gpu(&graph, &[[1, 3, h, w]])
        .unwrap();
    let rgb = fusionseg::Tensor::random([1, 3, h, w], 9, 0.0, 255.0);
    let host = plan.run(&[&rgb]).unwrap().remove(0);
    let [_, _, mh, mw] = host.shape();
    plan.run_on_device(&[&rgb]).unwrap();
    let gm = GpuMap::nchw_channel(plan.output_buffer(0), host.shape(), 0, 1).unwrap();
    let mut cam = Camera::pinhole(w as u32, h as u32, 40.0, 40.0, 20.0, 16.0);
    cam.fov = Some(FieldOfView {
        cx: 20.0,
        cy: 16.0,
        radius: 16.0,
    });
    let half = cam.scaled_to(mw as u32, mh as u32);
    let map = ConfidenceMap::new(mw as u32, mh as u32, host.plane(0, 1), "cnn").unwrap();
    let pose = RigidTransform::new(
        DMat3::from_quat(DQuat::from_rotation_y(1.0)),
        DVec3::new(-2.0, 0.5, 40.0),
        "p",
    )
    .unwrap();
    let sc = ParticleScene::new(
        half,
        PosedInstrument::new(&Instrument::debrider().surface_grid(), &pose),
        &map,
        7,
    )
    .unwrap();
    let offsets: Vec<DVec3> = (0..9)
        .map(|i| DVec3::new(0.3 * i as f64 - 1.2, 0.1 * i as f64, 0.0))
        .collect();
    let mut gpu = GpuLikelihood::new(ctx).unwrap();
    gpu.poison = Some(f32::NAN);
    let g = gpu.score(gm, &sc, &offsets).unwrap();
    let c = sc.likelihoods(&offsets);
    for i in 0..offsets.len() {
        assert!(
            (g[i] - c[i]).abs() < 1e-3,
            "particle {i}: gpu {} cpu {}",
            g[i],
            c[i]
        );
    }
    assert!(c.iter().any(|&v| v != 0.0));
}

/// Thin slivers whose nearby rows' spans lie far apart in x (their dilations do not meet): the
/// kernel scans those rows instead of taking the hull, and agrees with its twin and with the
/// literal eq. (4) (the property test of eq. (4) found such a case for the CPU fast path).
#[test]
fn gpu_likelihood_of_thin_slivers_matches_the_literal_terms() {
    use fusionseg::tracking::likelihood::literal_terms;
    use glam::DVec2;
    let Some(ctx) = gpu_context(module_path!()) else {
        return;
    };
    let mut gpu = GpuLikelihood::new(ctx.clone()).unwrap();
    gpu.poison = Some(f32::NAN);
    let (w, h) = (33u32, 11u32);
    let cam = Camera::pinhole(w, h, 10.0, 10.0, 16.0, 5.0);
    let plane: Vec<f32> = (0..w * h).map(|i| ((i * 7) % 11) as f32 / 10.0).collect();
    let map = ConfidenceMap::new(w, h, &plane, "plane").unwrap();
    let buf = ctx.storage_f32("plane", &plane);
    let gm = GpuMap::nchw_channel(&buf, [1, 1, h as usize, w as usize], 0, 0).unwrap();
    let slivers: Vec<Vec<DVec2>> = [
        // Rows 3 and 4 hold one pixel each, at x = 15 and x = 30.
        [(0.2, 2.0), (30.2, 4.0), (30.2, 4.05), (0.2, 2.05)],
        // Rows 7 and 8, at x = 17 and x = 2.
        [(1.3, 8.0), (31.3, 6.0), (31.3, 6.05), (1.3, 8.05)],
    ]
    .iter()
    .map(|p| p.iter().map(|&(x, y)| DVec2::new(x, y)).collect())
    .collect();
    let fov = cam.fov_spans();
    for poly in &slivers {
        // Two non-empty rows at most 2 apart whose spans, widened by 1 (κ = 3), do not meet.
        let rows = fusionseg::geometry::RowSpans::from_convex_polygon(poly, w, h).spans;
        let far_apart = (0..rows.len()).any(|a| {
            (a + 1..rows.len().min(a + 3)).any(|b| {
                let ((sa, ea), (sb, eb)) = (rows[a], rows[b]);
                ea > sa && eb > sb && sa.max(sb) - ea.min(eb) > 2
            })
        });
        assert!(far_apart, "not a sliver with far-apart rows: {rows:?}");
    }
    for kernel in [3usize, 5] {
        let g = gpu.score_polygons(gm, &fov, kernel, &slivers).unwrap();
        for (i, poly) in slivers.iter().enumerate() {
            let twin = gpu_twin_likelihood(poly, &map, &fov, kernel);
            let literal = literal_terms(poly, &cam, &map, kernel).likelihood();
            assert!(
                (twin - literal).abs() < 1e-6,
                "sliver {i} k{kernel}: twin {twin} literal {literal}"
            );
            assert!(
                (g[i] as f64 - twin).abs() <= 1e-5,
                "sliver {i} k{kernel}: gpu {} twin {twin}",
                g[i]
            );
        }
    }
}

/// A stand-in for ToolNet-C that is cheap on lavapipe: a 2×2 stride-2 conv whose channel 1 is
/// the mean red of each 2×2 block / 255 (channel 0 zero), so the map is the image at half size.
fn red_at_half_size() -> fusionseg::nn::graph::Graph {
    use fusionseg::nn::graph::{Activation, Conv2d, Graph, Op};
    let mut w = vec![0.0f32; 2 * 3 * 2 * 2];
    for tap in 0..4 {
        w[12 + tap] = 1.0 / (4.0 * 255.0);
    }
    let mut g = Graph::new();
    let x = g.input("rgb", 3);
    let c = g.push(
        "half",
        Op::Conv2d(Conv2d {
            weight: fusionseg::Tensor::new([2, 3, 2, 2], w).unwrap(),
            bias: None,
            stride: 2,
            padding: 0,
            groups: 1,
            activation: Activation::None,
            dilation: 1,
        }),
        vec![x],
    );
    g.output(c);
    g
}

/// Frame `f` of a short moving sequence: the true pose, and the image (instrument red on dark
/// tissue, the tip hidden under a disc of tissue on every third frame).
fn sequence_frame(cam: &Camera, ins: &Instrument, f: u64) -> (RigidTransform, fusionseg::Tensor) {
    let pose = RigidTransform::new(
        DMat3::from_quat(DQuat::from_rotation_y(0.9)),
        DVec3::new(-3.0 + 0.15 * f as f64, 1.0 - 0.1 * f as f64, 45.0),
        "p",
    )
    .unwrap();
    let mask = PosedInstrument::new(&ins.surface_grid(), &pose)
        .silhouette(cam, DVec3::ZERO)
        .mask_spans(cam, &cam.fov_spans())
        .to_mask();
    let tip = cam.project(pose.translation).unwrap();
    let (w, h) = (cam.width as usize, cam.height as usize);
    let mut data = vec![0.0f32; 3 * w * h];
    for y in 0..h {
        for x in 0..w {
            let hidden = f % 3 == 2 && (glam::DVec2::new(x as f64, y as f64) - tip).length() < 14.0;
            let inside = mask.data[y * w + x] > 0 && !hidden;
            data[y * w + x] = if inside { 230.0 } else { 25.0 };
        }
    }
    (pose, fusionseg::Tensor::new([1, 3, h, w], data).unwrap())
}

/// The fused frame: tracking a device-resident map (the plan's output buffer, scored in place,
/// CNN + tip-check rows + likelihoods in one submission) gives exactly the records, masks and
/// particles of tracking the same map read back to the host (today's GPU path), under every
/// occlusion policy and in the template and CNN modes; the particle filter never reads the
/// whole map back, and each frame is at most one submission (one whenever it checks the tip or
/// scores particles), counted on a context of its own.
#[test]
fn device_resident_map_tracks_exactly_like_the_host_map_in_one_submission() {
    use fusionseg::backend::gpu::{GpuBackend, GpuContext};
    use fusionseg::backend::Plan;
    use fusionseg::tracking::device_map::DeviceMap;
    use fusionseg::tracking::occlusion::{OcclusionConfig, OcclusionPolicy};
    use fusionseg::tracking::tracker::{CpuEvaluator, FrameMap};
    if gpu_context(module_path!()).is_none() {
        return;
    }
    let ctx = GpuContext::new().unwrap();
    let cam = small_camera();
    let ins = Instrument::debrider();
    let mut plan = GpuBackend::from_context(ctx.clone())
        .compile_gpu(&red_at_half_size(), &[[1, 3, 72, 96]])
        .unwrap();
    let bias = DVec3::new(0.8, -0.5, 0.0);
    let runs = [
        (Mode::Pf, OcclusionPolicy::Hold, 9),
        (Mode::Pf, OcclusionPolicy::Shaft, 9),
        (Mode::Pf, OcclusionPolicy::Ignore, 5),
        (Mode::Template, OcclusionPolicy::Hold, 1),
        (Mode::Cnn, OcclusionPolicy::Hold, 1),
    ];
    for (mode, policy, frames) in runs {
        let cfg = TrackerConfig {
            mode,
            occlusion: OcclusionConfig {
                policy,
                ..OcclusionConfig::default()
            },
            ..Default::default()
        };
        let tracker = || {
            Tracker::new(
                cfg.clone(),
                cam.clone(),
                &ins,
                Box::new(GpuEvaluator::new(ctx.clone()).unwrap()),
            )
            .unwrap()
        };
        let (mut on_host, mut on_device) = (tracker(), tracker());
        let (mut scored, mut occluded) = (0, 0);
        for f in 0..frames {
            let (pose, rgb) = sequence_frame(&cam, &ins, f);
            let kin = PoseInput::Camera(RigidTransform {
                translation: pose.translation + bias,
                ..pose
            });
            let out = plan.run(&[&rgb]).unwrap().remove(0);
            let map = ConfidenceMap::from_cnn_output(&out, 48, 36, "host").unwrap();
            let (host_mask, host_rec) = on_host.process(f, &kin, &map).unwrap();
            let before = ctx.submission_count();
            let mut dm = DeviceMap::new(&plan, &rgb).unwrap();
            let (mask, rec) = on_device
                .process_map(f, &kin, FrameMap::Device(&mut dm))
                .unwrap();
            let submissions = ctx.submission_count() - before;
            let what = format!("{mode:?} {policy:?} frame {f}");
            assert_eq!(
                serde_json::to_string(&rec).unwrap(),
                serde_json::to_string(&host_rec).unwrap(),
                "{what}"
            );
            assert_eq!(mask.data, host_mask.data, "{what}");
            assert_eq!(on_device.particles(), on_host.particles(), "{what}");
            if mode == Mode::Pf {
                let max_weight = rec.filter.as_ref().unwrap().max_weight;
                let want = u64::from(rec.tip.is_some() || max_weight.is_some());
                assert_eq!(submissions, want, "{what}: submissions");
                assert!(
                    !dm.read_back(),
                    "{what}: the particle filter read the map back"
                );
                scored += max_weight.is_some_and(|w| w > 0.3) as usize;
                occluded += rec.tip.is_some_and(|t| t.occluded) as usize;
            } else {
                assert_eq!(submissions, 1, "{what}: forward pass and readback");
            }
        }
        if mode == Mode::Pf {
            assert!(scored >= 2, "{policy:?}: only {scored} scored frames");
        }
        if mode == Mode::Pf && policy != OcclusionPolicy::Ignore {
            assert!(
                occluded >= 2,
                "{policy:?}: only {occluded} frames judged occluded"
            );
        }
    }

    // The fused likelihoods are bit for bit those of the host map uploaded (GpuEvaluator).
    let (pose, rgb) = sequence_frame(&cam, &ins, 1);
    let out = plan.run(&[&rgb]).unwrap().remove(0);
    let half = cam.scaled_to(48, 36);
    let polys: Vec<_> = (0..7)
        .map(|i| {
            PosedInstrument::new(&ins.surface_grid(), &pose)
                .silhouette(&half, DVec3::new(0.4 * i as f64 - 1.2, 0.2, 0.0))
                .polygon
        })
        .collect();
    let upload = ctx.storage_f32("host map", out.plane(0, 1));
    let gm = GpuMap::nchw_channel(&upload, [1, 1, 36, 48], 0, 0).unwrap();
    let mut gpu = GpuLikelihood::new(ctx.clone()).unwrap();
    let want = gpu
        .score_polygons(gm, &half.fov_spans(), 25, &polys)
        .unwrap();
    let mut dm = DeviceMap::new(&plan, &rgb).unwrap();
    let got = dm
        .submit_frame(&mut gpu, 10..20, &half.fov_spans(), 25, &polys)
        .unwrap();
    assert_eq!(got.scores, want);
    assert_eq!(got.row_data, out.plane(0, 1)[10 * 48..20 * 48].to_vec());
    assert!(want.iter().any(|&v| v > 0.3), "{want:?}");

    // Bad input: rows outside the map, a tracker that cannot score on the GPU, a wrong input.
    assert!(dm
        .submit_frame(&mut gpu, 30..40, &half.fov_spans(), 25, &polys)
        .is_err());
    let mut cpu = Tracker::new(
        TrackerConfig::default(),
        cam.clone(),
        &ins,
        Box::new(CpuEvaluator),
    )
    .unwrap();
    let kin = PoseInput::Camera(pose);
    let e = cpu
        .process_map(0, &kin, FrameMap::Device(&mut dm))
        .unwrap_err()
        .to_string();
    assert!(e.contains("GPU likelihood"), "{e}");
    let small = fusionseg::Tensor::zeros([1, 3, 8, 8]);
    assert!(DeviceMap::new(&plan, &small).is_err());
}

/// The 96 × 72 endoscope camera (circular field of view) of the tracker tests.
fn small_camera() -> Camera {
    let mut cam = Camera::pinhole(96, 72, 84.0, 84.0, 47.5, 35.5);
    cam.fov = Some(FieldOfView {
        cx: 47.5,
        cy: 35.5,
        radius: 35.0,
    });
    cam
}
