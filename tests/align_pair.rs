//! Same-modality registration accuracy of phase correlation, log-polar and features + RANSAC
//! on seeded procedural textures with known transforms (seed 001 §3.4).

use fusionseg::align::homography::Homography;
use fusionseg::align::synthetic::textured_pair;
use fusionseg::align::{align_pair, AlignOptions, Method, Model, Plane, Raster};

fn raster(p: &Plane) -> Raster {
    p.to_raster()
}

#[test]
fn features_ransac_similarity_corner_error() {
    let cases = [
        (1.03, 4.0, 5.5, -3.2),
        (0.97, -3.0, -8.25, 6.75),
        (1.06, 2.5, 12.0, 4.4),
    ];
    let mut total = 0.0;
    for (i, &(s, a, tx, ty)) in cases.iter().enumerate() {
        let truth = Homography::similarity_about(s, a, 127.5, 127.5, tx, ty);
        let (fixed, moving) = textured_pair(100 + i as u64, 256, 256, &truth, 0.01);
        let opts = AlignOptions {
            method: Method::Features,
            model: Model::Similarity,
            ..AlignOptions::same_modality()
        };
        let al = align_pair(&raster(&moving), &raster(&fixed), &opts).unwrap();
        assert!(al.accepted, "{:?}", al.reason);
        let e = al.full.mean_corner_error(&truth, 256, 256);
        println!(
            "case {i}: {} matches, {} inliers, corner error {e:.4} px",
            al.matches, al.inliers
        );
        total += e;
    }
    let mean = total / cases.len() as f64;
    println!("features+RANSAC similarity: mean corner error {mean:.4} px");
    assert!(mean <= 0.25, "mean corner error {mean}");
}

#[test]
fn phase_correlation_integer_and_subpixel_shifts() {
    use fusionseg::align::phase::{phase_correlate, PhaseOptions};
    let shifts = [
        (7.0, -8.0),
        (-13.0, 4.0),
        (0.25, -0.5),
        (3.37, 2.81),
        (-11.62, -6.19),
        (24.5, -17.75),
        (-0.9, 0.1),
        (5.05, 9.95),
    ];
    let mut total = 0.0;
    for (i, &(dx, dy)) in shifts.iter().enumerate() {
        let (f, m) = textured_pair(
            200 + i as u64,
            128,
            128,
            &Homography::translation(dx, dy),
            0.002,
        );
        let s = phase_correlate(&f, &m, &PhaseOptions::default()).unwrap();
        total += (s.dx - dx).hypot(s.dy - dy);
    }
    let mean = total / shifts.len() as f64;
    println!("phase correlation: mean shift error {mean:.4} px");
    assert!(mean <= 0.02, "mean shift error {mean}");
}

#[test]
fn log_polar_rotations_and_scales() {
    use fusionseg::align::logpolar::{log_polar_register, LogPolarOptions};
    let cases = [(1.0, 9.5), (1.08, 0.0), (0.92, -6.0), (1.04, -10.0)];
    let (mut rot, mut sc) = (0.0f64, 0.0f64);
    for (i, &(s, a)) in cases.iter().enumerate() {
        let truth = Homography::similarity_about(s, a, 95.5, 95.5, -2.0, 3.5);
        let (f, m) = textured_pair(300 + i as u64, 192, 192, &truth, 0.002);
        let e = log_polar_register(&f, &m, &LogPolarOptions::default()).unwrap();
        rot = rot.max((e.rotation_deg - a).abs());
        sc = sc.max((e.scale / s - 1.0).abs());
    }
    println!(
        "log-polar: worst rotation error {rot:.3}°, worst scale error {:.3}%",
        sc * 100.0
    );
    assert!(rot < 0.2 && sc < 0.005);
}

#[test]
fn ransac_recovers_every_model_with_half_outliers() {
    use fusionseg::align::ransac::{ransac, RansacOptions};
    use rand::{Rng, SeedableRng};
    let truths = [
        (
            Model::Rigid,
            Homography::similarity_about(1.0, 3.0, 100.0, 100.0, 4.0, -6.0),
        ),
        (
            Model::Similarity,
            Homography::similarity_about(1.07, -4.0, 100.0, 100.0, -3.0, 2.0),
        ),
        (
            Model::Affine,
            Homography {
                m: [[1.03, 0.04, -5.0], [-0.03, 0.97, 7.0], [0.0, 0.0, 1.0]],
            },
        ),
        (
            Model::Homography,
            Homography {
                m: [[1.01, 0.02, 3.0], [-0.02, 0.99, -2.0], [2e-5, -3e-5, 1.0]],
            },
        ),
    ];
    let mut rng = rand::rngs::StdRng::seed_from_u64(42);
    for (model, h) in truths {
        let (mut src, mut dst) = (Vec::new(), Vec::new());
        for i in 0..200 {
            let p = (rng.random_range(0.0..200.0), rng.random_range(0.0..200.0));
            let q = if i % 2 == 0 {
                let (x, y) = h.apply(p.0, p.1).unwrap();
                (
                    x + rng.random_range(-0.3..0.3),
                    y + rng.random_range(-0.3..0.3),
                )
            } else {
                (rng.random_range(0.0..200.0), rng.random_range(0.0..200.0))
            };
            src.push(p);
            dst.push(q);
        }
        let r = ransac(
            &src,
            &dst,
            &RansacOptions {
                model,
                threshold_px: 1.5,
                seed: 7,
                ..Default::default()
            },
        )
        .unwrap();
        let e = r.homography.mean_corner_error(&h, 200, 200);
        assert!(
            r.n_inliers >= 95 && r.n_inliers <= 110,
            "{model:?}: {} inliers",
            r.n_inliers
        );
        assert!(e < 0.3, "{model:?}: corner error {e}");
    }
}

#[test]
fn bad_pairs_are_clear_errors() {
    let (f, _) = textured_pair(1, 96, 96, &Homography::identity(), 0.0);
    let opts = AlignOptions::same_modality();
    let constant = Plane::filled(96, 96, 0.5).to_raster();
    for method in [Method::Phase, Method::Logpolar, Method::Features] {
        let o = AlignOptions {
            method,
            ..opts.clone()
        };
        let e = align_pair(&constant, &raster(&f), &o)
            .unwrap_err()
            .to_string();
        assert!(e.contains("constant"), "{method:?}: {e}");
    }
    let small = Plane::filled(40, 40, 0.5).to_raster();
    let o = AlignOptions {
        method: Method::Phase,
        ..opts.clone()
    };
    let e = align_pair(&small, &small, &o).unwrap_err().to_string();
    assert!(e.contains("smaller than"), "{e}");
    let (g, _) = textured_pair(1, 80, 96, &Homography::identity(), 0.0);
    let e = align_pair(&raster(&g), &raster(&f), &opts)
        .unwrap_err()
        .to_string();
    assert!(e.contains("one size") && e.contains("80x96"), "{e}");
}
