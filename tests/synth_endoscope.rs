//! Endoscope generator: determinism, ground truth consistent with the rendered frame and the
//! geometry's silhouette, pose error model, data-set layout.

use fusionseg::geometry::project_silhouette;
use fusionseg::synth::{
    endoscope_sequence, Difficulty, EndoscopeConfig, EndoscopeGenerator, KnobOverrides,
};
use glam::DVec3;

#[test]
fn same_seed_same_frames() {
    let (_, a) = endoscope_sequence(4, 1, 3, Difficulty::Hard, &KnobOverrides::default()).unwrap();
    let (_, b) = endoscope_sequence(4, 1, 3, Difficulty::Hard, &KnobOverrides::default()).unwrap();
    for (x, y) in a.iter().zip(&b) {
        assert_eq!(x.image, y.image);
        assert_eq!(x.mask, y.mask);
        assert_eq!(x.measured_pose, y.measured_pose);
    }
    let (_, c) = endoscope_sequence(5, 1, 1, Difficulty::Hard, &KnobOverrides::default()).unwrap();
    assert_ne!(a[0].image, c[0].image);
}

#[test]
fn easy_mask_is_the_geometry_silhouette_of_the_true_pose() {
    // Easy: no blur, no occlusion, so the mask equals the silhouette raster ∩ M_c exactly.
    let g = EndoscopeGenerator::new(EndoscopeConfig::new(2, 0, Difficulty::Easy).unwrap()).unwrap();
    let cam = &g.config.camera;
    let grid = g.config.instrument.surface_grid();
    for frame in [0u64, 17, 45] {
        let f = g.render(frame);
        assert_eq!(f.exposures, 1);
        let spans = project_silhouette(cam, &grid, &f.true_pose, DVec3::ZERO)
            .mask_spans(cam, &cam.fov_spans());
        let mut expected = image::GrayImage::new(cam.width, cam.height);
        for (y, &(x0, x1)) in spans.spans.iter().enumerate() {
            for x in x0.max(0)..x1.min(cam.width as i32) {
                expected.put_pixel(x as u32, y as u32, image::Luma([255]));
            }
        }
        assert_eq!(f.mask, expected, "frame {frame}");
        assert!(
            f.mask.pixels().any(|p| p.0[0] == 255),
            "instrument not visible"
        );
    }
}

#[test]
fn mask_pixels_look_like_metal_and_the_border_is_black() {
    // `clean`: no blood smears or smoke on the metal.
    let g =
        EndoscopeGenerator::new(EndoscopeConfig::new(3, 0, Difficulty::Clean).unwrap()).unwrap();
    let cam = g.config.camera.clone();
    let f = g.render(10);
    let (mut grey_in, mut n_in) = (0.0, 0.0);
    for (x, y, p) in f.image.enumerate_pixels() {
        if !cam.in_fov(x as i32, y as i32) {
            assert_eq!(p.0, [0, 0, 0], "pixel ({x}, {y}) outside M_c is not black");
            assert_eq!(f.mask.get_pixel(x, y).0[0], 0);
        }
        if f.mask.get_pixel(x, y).0[0] == 255 {
            // Instrument pixels are nearly grey (metal); tissue is red.
            let [r, g_, b] = p.0.map(|v| v as f64);
            grey_in += (r - b).abs() / (r + g_ + b + 1.0);
            n_in += 1.0;
        }
    }
    assert!(n_in > 50.0);
    assert!(
        grey_in / n_in < 0.12,
        "instrument colour too saturated: {}",
        grey_in / n_in
    );
}

#[test]
fn measured_poses_carry_bias_lag_and_jitter() {
    let g =
        EndoscopeGenerator::new(EndoscopeConfig::new(7, 1, Difficulty::Normal).unwrap()).unwrap();
    let e = &g.errors;
    assert!((2..=4).contains(&e.lag_frames));
    let errs: Vec<DVec3> = (0..60)
        .map(|f| g.measured_pose(f).translation - g.true_pose(f).translation)
        .collect();
    let mean = errs.iter().copied().sum::<DVec3>() / errs.len() as f64;
    // A few millimetres of systematic error: not ignorable against the Ø4 mm tip (§V).
    assert!(
        mean.length() > 0.5 && mean.length() < 8.0,
        "mean error {mean:?}"
    );
    // Consecutive errors differ (jitter) but stay close (drift is slow).
    let steps: f64 = errs.windows(2).map(|w| (w[1] - w[0]).length()).sum::<f64>() / 59.0;
    assert!(steps > 0.01 && steps < 3.0, "mean step {steps}");
}

#[test]
fn hard_sequences_contain_the_difficulties() {
    let (g, frames) =
        endoscope_sequence(1, 0, 90, Difficulty::Hard, &KnobOverrides::default()).unwrap();
    let spell = (0..900).find(|&f| g.occlusion_spell(f).is_some()).unwrap();
    assert!(
        (spell..spell + 30).step_by(6).any(|f| g.render(f).occluded),
        "no occlusion in the hard spell at frame {spell}"
    );
    assert!(
        frames.iter().any(|f| f.exposures > 1),
        "no motion blur in 90 hard frames"
    );
    // Large scale change: over 30 s the distal end's depth (hence the instrument's image
    // size, ∝ 1/depth) varies by more than a factor 1.5.
    let depths: Vec<f64> = (0..900).map(|f| g.true_pose(f).translation.z).collect();
    let lo = depths.iter().copied().fold(f64::MAX, f64::min);
    let hi = depths.iter().copied().fold(f64::MIN, f64::max);
    assert!(hi > 1.5 * lo, "depth {lo:.1}..{hi:.1} mm");
}

#[test]
fn dataset_layout_on_disk() {
    let dir = std::env::temp_dir().join(format!("fusionseg-endo-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    fusionseg::synth::write_endoscope_dataset(
        9,
        60,
        8,
        Difficulty::Easy,
        &KnobOverrides::default(),
        &dir,
        &|| {},
    )
    .unwrap();
    let count = |p: &str| std::fs::read_dir(dir.join(p)).unwrap().count();
    assert_eq!(count("unlabelled/images"), 60);
    assert_eq!(count("labelled/train/images"), 30);
    assert_eq!(count("labelled/val/masks"), 20);
    assert_eq!(count("test/images"), 8);
    assert_eq!(count("test/masks"), 8);
    let poses = fusionseg::geometry::load_poses(&dir.join("test/poses_measured.json")).unwrap();
    assert_eq!(poses.frames.len(), 8);
    fusionseg::geometry::Camera::load(&dir.join("camera.json")).unwrap();
    std::fs::remove_dir_all(&dir).unwrap();
}

/// The seed-calibrated default: occlusion in bounded spells (≤ 2 s, ≤ 30 % of the video) that
/// really hide the tip, navigation-sized pose errors.
#[test]
fn normal_occlusion_comes_in_bounded_spells() {
    let g =
        EndoscopeGenerator::new(EndoscopeConfig::new(5, 1, Difficulty::Normal).unwrap()).unwrap();
    let spell: Vec<bool> = (0..1800).map(|f| g.occlusion_spell(f).is_some()).collect();
    let share = spell.iter().filter(|&&s| s).count() as f64 / spell.len() as f64;
    assert!(share > 0.1 && share <= 0.3, "occluded share {share}");
    let (mut run, mut longest) = (0, 0);
    for &s in &spell {
        run = if s { run + 1 } else { 0 };
        longest = longest.max(run);
    }
    assert!(longest <= 61, "a spell of {longest} frames (> 2 s)");
    let in_spell: Vec<u64> = (0..1800u64)
        .filter(|&f| spell[f as usize])
        .step_by(40)
        .take(4)
        .collect();
    let hidden = in_spell.iter().filter(|&&f| g.render(f).occluded).count();
    assert!(
        hidden >= in_spell.len() / 2,
        "{hidden} of {in_spell:?} occluded"
    );
    let free = (0..1800u64).find(|&f| !spell[f as usize]).unwrap();
    assert!(!g.render(free).occluded);
    let errs: f64 = (0..300)
        .map(|f| (g.measured_pose(f).translation - g.true_pose(f).translation).length())
        .sum::<f64>()
        / 300.0;
    assert!(errs > 0.3 && errs < 2.5, "mean kinematic error {errs} mm");
}

/// Grey/bright patches and blood pools are painted on the tissue when asked for, never
/// otherwise.
#[test]
fn distractors_are_painted_on_the_tissue() {
    use fusionseg::synth::endoscope_tissue::{Distractors, TissueCanvas, TissueSample};
    let count = |d: &Distractors| {
        let c = TissueCanvas::new(&TissueSample::preset(0), 3, 320, 240, d);
        let grey = c
            .albedo
            .iter()
            .filter(|a| {
                let (lo, hi) = (a[0].min(a[1]).min(a[2]), a[0].max(a[1]).max(a[2]));
                hi > 0.3 && (hi - lo) / hi < 0.12
            })
            .count();
        let blood = c
            .albedo
            .iter()
            .filter(|a| a[0] < 0.3 && a[1] < 0.03)
            .count();
        (grey, blood)
    };
    let view_area = 80.0 * 60.0;
    let none = count(&Distractors {
        view_area,
        ..Default::default()
    });
    let some = count(&Distractors {
        grey_patches: 1.5,
        bar_share: 0.5,
        blood: 0.6,
        view_area,
        ..Default::default()
    });
    assert_eq!(none.0, 0, "grey tissue without patches");
    assert!(
        some.0 > 1000 && some.1 > none.1 + 300,
        "{none:?} → {some:?}"
    );
}

#[test]
fn pose_error_override_scales_the_kinematic_errors_and_keeps_the_images() {
    let overrides = |e| KnobOverrides {
        pose_error: Some(e),
        ..KnobOverrides::default()
    };
    let (_, base) = endoscope_sequence(3, 1, 4, Difficulty::Normal, &overrides(0.45)).unwrap();
    let (_, wide) = endoscope_sequence(3, 1, 4, Difficulty::Normal, &overrides(0.9)).unwrap();
    let (_, none) = endoscope_sequence(3, 1, 4, Difficulty::Normal, &overrides(0.0)).unwrap();
    for ((b, w), n) in base.iter().zip(&wide).zip(&none) {
        assert_eq!(
            b.image, w.image,
            "frame {}: the images must not change",
            b.index
        );
        assert_eq!(b.mask, w.mask);
        assert_eq!(b.true_pose.translation, w.true_pose.translation);
        // With no error the measured pose is the true pose a lag of 2–4 frames earlier.
        let eb = b.measured_pose.translation - n.measured_pose.translation;
        let ew = w.measured_pose.translation - n.measured_pose.translation;
        assert!(eb.length() > 0.1, "frame {}: error {eb:?}", b.index);
        assert!((ew - 2.0 * eb).length() < 1e-9, "{ew:?} vs 2 × {eb:?}");
    }
    let err = endoscope_sequence(3, 1, 1, Difficulty::Normal, &overrides(f64::NAN)).unwrap_err();
    assert!(err.to_string().contains("--pose-error"), "{err}");
}

#[test]
fn scene_variety_changes_each_videos_look_and_nothing_else() {
    let overrides = |v| KnobOverrides {
        scene_variety: Some(v),
        ..KnobOverrides::default()
    };
    let (alike, a) = endoscope_sequence(3, 1, 3, Difficulty::Normal, &overrides(0.0)).unwrap();
    let (varied, b) = endoscope_sequence(3, 1, 3, Difficulty::Normal, &overrides(1.0)).unwrap();
    assert_eq!(alike.scene.patch_metal, 0.0);
    assert_eq!(alike.scene.white_balance, [1.0; 3]);
    assert_ne!(varied.scene, alike.scene);
    for (x, y) in a.iter().zip(&b) {
        assert_ne!(x.image, y.image, "frame {}: the look must change", x.index);
        assert_eq!(x.mask, y.mask);
        assert_eq!(x.true_pose.translation, y.true_pose.translation);
        assert_eq!(x.measured_pose.translation, y.measured_pose.translation);
    }
    // Each video draws its own look.
    let (other, _) = endoscope_sequence(4, 1, 1, Difficulty::Normal, &overrides(1.0)).unwrap();
    assert_ne!(other.scene, varied.scene);
    let err = endoscope_sequence(3, 1, 1, Difficulty::Normal, &overrides(-1.0)).unwrap_err();
    assert!(err.to_string().contains("--scene-variety"), "{err}");
}
