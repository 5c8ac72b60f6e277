//! eq. (4)'s fast row-span path against its literal definition on random scenes: random
//! instrument poses in front of cameras of odd sizes, two kernel sizes, random particles.

use fusionseg::geometry::projection::PosedInstrument;
use fusionseg::geometry::Instrument;
use fusionseg::tracking::likelihood::{literal_terms, ConfidenceMap, ParticleScene};

mod common;
use common::scenes::{random_likelihood_scene, random_offsets};

#[test]
fn fast_agrees_with_literal_on_random_poses_and_odd_sizes() {
    let grid = Instrument::debrider().surface_grid();
    let mut checked_nonempty = 0;
    for (seed, (w, h)) in [
        (1u64, (161u32, 119u32)),
        (2, (97, 83)),
        (3, (160, 120)),
        (4, (45, 37)),
    ] {
        let (cam, pose, map) = random_likelihood_scene(seed, w, h);
        let map = ConfidenceMap::new(w, h, &map, "random").unwrap();
        let posed = PosedInstrument::new(&grid, &pose);
        for kernel in [25usize, 7] {
            let scene = ParticleScene::new(cam.clone(), posed.clone(), &map, kernel).unwrap();
            for e in random_offsets(seed + 100, 12) {
                let s = scene.posed.silhouette(&cam, e);
                let lit = literal_terms(&s.polygon, &cam, &map, kernel);
                let fast = scene.context.terms(&scene.spans(e));
                assert_eq!(
                    (lit.count_in, lit.count_ring),
                    (fast.count_in, fast.count_ring),
                    "{w}×{h} k{kernel} e={e:?}"
                );
                assert!((lit.likelihood() - fast.likelihood()).abs() < 1e-3);
                checked_nonempty += (lit.count_in > 0) as usize;
            }
        }
    }
    assert!(
        checked_nonempty > 40,
        "only {checked_nonempty} non-empty silhouettes checked"
    );
}

/// The particle path (`ParticleScene::likelihoods`: the hull hinted by the kinematic pose's
/// hull, reused buffers) gives bit for bit the scores of the plain path (`silhouette` → spans →
/// terms) on many particles, near the pose and far from it, including poses cut by the near
/// plane.
#[test]
fn particle_path_equals_the_plain_path_bit_for_bit() {
    let grid = Instrument::debrider().surface_grid();
    for (seed, (w, h)) in [(5u64, (161u32, 119u32)), (6, (97, 83)), (7, (160, 120))] {
        let (cam, pose, map) = random_likelihood_scene(seed, w, h);
        let map = ConfidenceMap::new(w, h, &map, "random").unwrap();
        let posed = PosedInstrument::new(&grid, &pose);
        let scene = ParticleScene::new(cam.clone(), posed, &map, 25).unwrap();
        let mut offsets = random_offsets(seed + 200, 300);
        offsets.extend(random_offsets(seed + 300, 100).iter().map(|e| *e * 0.1));
        offsets.extend(random_offsets(seed + 400, 50).iter().map(|e| *e * 6.0));
        let fast = scene.likelihoods(&offsets);
        for (e, got) in offsets.iter().zip(&fast) {
            let want = scene.context.terms(&scene.spans(*e)).likelihood();
            assert_eq!(got.to_bits(), want.to_bits(), "{w}×{h} e={e:?}");
        }
    }
}
