//! Maritime generator: determinism, ground truth consistent with the rendered frames, and
//! the documented calibration/residual convention.

use fusionseg::synth::maritime_calib::{apply_homography, rgb_to_thermal};
use fusionseg::synth::maritime_scene::ObjectKind;
use fusionseg::synth::{MaritimeConfig, MaritimeGenerator};

fn small(seed: u64) -> MaritimeGenerator {
    MaritimeGenerator::new(MaritimeConfig {
        seed,
        trips: 2,
        frames: 2,
        scale: 0.3,
        night_fraction: 0.5,
        coast_fraction: 0.7,
        ..MaritimeConfig::default()
    })
    .unwrap()
}

#[test]
fn same_seed_same_data_other_seed_other_data() {
    let a = small(11).render(0, 1).unwrap();
    let b = small(11).render(0, 1).unwrap();
    assert_eq!(a.rgb, b.rgb);
    assert_eq!(a.thermal, b.thermal);
    assert_eq!(a.mask, b.mask);
    assert_eq!(a.thermal_boxes, b.thermal_boxes);
    let c = small(12).render(0, 1).unwrap();
    assert_ne!(a.thermal, c.thermal);
}

#[test]
fn boxes_are_tight_around_the_mask() {
    let g = small(5);
    let mut objects = 0;
    for trip in 0..2 {
        let f = g.render(trip, 0).unwrap();
        let (w, h) = f.mask.dimensions();
        let mut covered = vec![false; (w * h) as usize];
        let mut area_sum = 0.0;
        for b in &f.thermal_boxes {
            objects += 1;
            let [x, y, bw, bh] = b.bbox.map(|v| v as u32);
            area_sum += b.area;
            // Every edge row/column of the box holds a mask pixel (tight box).
            let has = |xx: u32, yy: u32| f.mask.get_pixel(xx, yy).0[0] == 255;
            assert!((x..x + bw).any(|xx| has(xx, y)), "top edge of {b:?}");
            assert!(
                (x..x + bw).any(|xx| has(xx, y + bh - 1)),
                "bottom edge of {b:?}"
            );
            assert!((y..y + bh).any(|yy| has(x, yy)), "left edge of {b:?}");
            assert!(
                (y..y + bh).any(|yy| has(x + bw - 1, yy)),
                "right edge of {b:?}"
            );
            for yy in y..y + bh {
                for xx in x..x + bw {
                    covered[(yy * w + xx) as usize] = true;
                }
            }
        }
        // Every mask pixel lies in some box and the areas add up to the mask (objects are
        // drawn nearest-first, so each pixel belongs to exactly one object).
        let mask_px = f.mask.pixels().filter(|p| p.0[0] == 255).count();
        assert_eq!(area_sum as usize, mask_px);
        for (i, p) in f.mask.pixels().enumerate() {
            if p.0[0] == 255 {
                assert!(covered[i], "mask pixel {i} outside every box");
            }
        }
    }
    assert!(objects > 0, "no objects rendered at all");
}

#[test]
fn rgb_boxes_map_onto_thermal_boxes_through_residual_and_calibration() {
    // Same object, two frames of reference: its RGB box centre mapped by A · H_R→T lands
    // within a few pixels of its thermal box centre (boxes are pixel-quantised).
    let g = MaritimeGenerator::new(MaritimeConfig {
        seed: 21,
        trips: 1,
        frames: 1,
        scale: 0.5,
        night_fraction: 0.0,
        coast_fraction: 0.7,
        ..MaritimeConfig::default()
    })
    .unwrap();
    let f = g.render(0, 0).unwrap();
    let h = g.trips[0].residual * rgb_to_thermal(&g.calibration);
    let mut checked = 0;
    for rb in &f.rgb_boxes {
        let Some(tb) = f.thermal_boxes.iter().find(|t| t.object_id == rb.object_id) else {
            continue;
        };
        let (tw, th) = (
            g.calibration.thermal.width as f64,
            g.calibration.thermal.height as f64,
        );
        let inside = |b: &[f64; 4], w: f64, hh: f64| {
            b[0] > 0.0 && b[1] > 0.0 && b[0] + b[2] < w - 1.0 && b[1] + b[3] < hh - 1.0
        };
        let rcal = &g.calibration.rgb;
        // Sail boats' thin masts are sampled differently by the two cameras: skip them.
        let obj = &g.trips[0].objects[rb.object_id as usize - 1];
        let mast = obj.kind == ObjectKind::Boat && obj.shape[1] > 0.6;
        if mast
            || tb.area < 30.0
            || !inside(&tb.bbox, tw, th)
            || !inside(&rb.bbox, rcal.width as f64, rcal.height as f64)
        {
            continue;
        }
        let (cx, cy) = (
            rb.bbox[0] + (rb.bbox[2] - 1.0) / 2.0,
            rb.bbox[1] + (rb.bbox[3] - 1.0) / 2.0,
        );
        let (mx, my) = apply_homography(&h, cx, cy);
        let (tx, ty) = (
            tb.bbox[0] + (tb.bbox[2] - 1.0) / 2.0,
            tb.bbox[1] + (tb.bbox[3] - 1.0) / 2.0,
        );
        assert!(
            (mx - tx).abs() < 2.0 && (my - ty).abs() < 2.0,
            "object {}: RGB centre maps to ({mx:.1}, {my:.1}), thermal centre ({tx:.1}, {ty:.1})",
            rb.object_id
        );
        checked += 1;
    }
    assert!(
        checked > 0,
        "no object large enough in both frames to check"
    );
}

#[test]
fn coast_fraction_chooses_coastal_trips_and_leaves_the_rest_of_a_trip_alone() {
    let with = |coast_fraction| {
        MaritimeGenerator::new(MaritimeConfig {
            seed: 4,
            trips: 6,
            frames: 1,
            scale: 0.25,
            night_fraction: 0.3,
            coast_fraction,
            ..MaritimeConfig::default()
        })
        .unwrap()
    };
    let (all, none, some) = (with(1.0), with(0.0), with(0.5));
    assert!(all.trips.iter().all(|t| t.coast.is_some()));
    assert!(none.trips.iter().all(|t| t.coast.is_none()));
    assert!(some.trips[0].coast.is_some(), "trip 0 has a coast");
    // The coast draws from its own stream: objects, residual and sea are the same.
    for (a, b) in all.trips.iter().zip(&none.trips) {
        assert_eq!(a.residual_params, b.residual_params);
        assert_eq!(a.objects.len(), b.objects.len());
        assert_eq!(a.sea.water_temp, b.sea.water_temp);
    }
    // Land shows in both cameras, so the frames differ from the open-sea ones; the object
    // masks (the ground truth) are the same, every object standing in front of the land.
    let (fa, fb) = (all.render(0, 0).unwrap(), none.render(0, 0).unwrap());
    assert_ne!(fa.rgb, fb.rgb);
    assert_ne!(fa.thermal, fb.thermal);
    assert_eq!(fa.mask, fb.mask);
}

#[test]
fn bad_configuration_is_an_error() {
    let e = MaritimeGenerator::new(MaritimeConfig {
        scale: 0.0,
        ..MaritimeConfig::default()
    })
    .unwrap_err();
    assert!(e.to_string().contains("scale"));
    assert!(MaritimeGenerator::new(MaritimeConfig {
        frames: 0,
        ..MaritimeConfig::default()
    })
    .is_err());
    let e = MaritimeGenerator::new(MaritimeConfig {
        coast_fraction: 1.5,
        ..MaritimeConfig::default()
    })
    .unwrap_err();
    assert!(e.to_string().contains("coast_fraction"), "{e}");
}

#[test]
fn coco_ground_truth_is_valid() {
    let g = small(3);
    let frames = g.generate_all().unwrap();
    let gt = g.coco(&frames, true);
    gt.validate().unwrap();
    assert_eq!(gt.images.len(), 4);
    let gr = g.coco(&frames, false);
    gr.validate().unwrap();
    assert_eq!(gr.images[0].width, g.calibration.rgb.width);
}

#[test]
fn objects_change_the_thermal_image_exactly_inside_the_mask() {
    // The same frame rendered without objects has identical noise, so the two thermal
    // images differ only where objects were drawn — which must be exactly the mask.
    let g = small(8);
    let with = g.render(0, 0).unwrap();
    let mut empty = g.clone();
    empty.trips[0].objects.clear();
    let without = empty.render(0, 0).unwrap();
    let (mut inside, mut inside_changed) = (0, 0);
    for ((m, a), b) in with
        .mask
        .pixels()
        .zip(with.thermal.pixels())
        .zip(without.thermal.pixels())
    {
        if m.0[0] == 255 {
            inside += 1;
            inside_changed += (a != b) as usize;
        } else {
            assert_eq!(a, b, "a pixel outside the mask changed");
        }
    }
    assert!(inside > 0);
    assert!(
        inside_changed * 10 >= inside * 9,
        "{inside_changed} of {inside} changed"
    );
}

/// Day trips in clear weather with no crossover: the baseline the weather tests change one
/// thing of.
fn day(seed: u64) -> MaritimeConfig {
    MaritimeConfig {
        seed,
        trips: 4,
        frames: 1,
        scale: 0.25,
        night_fraction: 0.0,
        fog_fraction: 0.0,
        glare_fraction: 0.0,
        crossover_fraction: 0.0,
        ..MaritimeConfig::default()
    }
}

/// Per object of frame 0 of `trip`: the mean absolute change it makes inside its thermal box
/// (counts) and inside its RGB box (0–255, mean over channels), from the frame rendered
/// without objects (same noise), keyed by object id.
fn object_contrast(g: &MaritimeGenerator, trip: usize) -> Vec<(u32, f64, f64)> {
    let with = g.render(trip, 0).unwrap();
    let mut empty = g.clone();
    empty.trips[trip].objects.clear();
    let without = empty.render(trip, 0).unwrap();
    let mean_change = |bbox: &[f64; 4], diff: &dyn Fn(u32, u32) -> f64| {
        let [x, y, w, h] = bbox.map(|v| v as u32);
        let mut sum = 0.0;
        for yy in y..y + h {
            for xx in x..x + w {
                sum += diff(xx, yy);
            }
        }
        sum / (w * h) as f64
    };
    let thermal_diff = |x: u32, y: u32| {
        (with.thermal.get_pixel(x, y).0[0] as f64 - without.thermal.get_pixel(x, y).0[0] as f64)
            .abs()
    };
    let rgb_diff = |x: u32, y: u32| {
        let (a, b) = (with.rgb.get_pixel(x, y).0, without.rgb.get_pixel(x, y).0);
        (0..3)
            .map(|c| (a[c] as f64 - b[c] as f64).abs())
            .sum::<f64>()
            / 3.0
    };
    with.thermal_boxes
        .iter()
        .filter_map(|tb| {
            let rb = with
                .rgb_boxes
                .iter()
                .find(|r| r.object_id == tb.object_id)?;
            Some((
                tb.object_id,
                mean_change(&tb.bbox, &thermal_diff),
                mean_change(&rb.bbox, &rgb_diff),
            ))
        })
        .collect()
}

/// Sums of the thermal and RGB contrasts of the objects `keep` selects, over every trip, in
/// the two generators (same objects in both).
fn contrast_sums(
    a: &MaritimeGenerator,
    b: &MaritimeGenerator,
    keep: impl Fn(usize, u32) -> bool,
) -> ([f64; 2], [f64; 2], usize) {
    let (mut sa, mut sb, mut n) = ([0.0; 2], [0.0; 2], 0);
    for trip in 0..a.trips.len() {
        let cb = object_contrast(b, trip);
        for (id, t, r) in object_contrast(a, trip) {
            let Some(&(_, tb, rb)) = cb.iter().find(|c| c.0 == id) else {
                continue;
            };
            if keep(trip, id) {
                sa = [sa[0] + t, sa[1] + r];
                sb = [sb[0] + tb, sb[1] + rb];
                n += 1;
            }
        }
    }
    (sa, sb, n)
}

#[test]
fn weather_and_crossover_leave_the_geometry_and_the_ground_truth_alone() {
    let base = MaritimeGenerator::new(day(4)).unwrap();
    for changed in [
        MaritimeConfig {
            fog_fraction: 1.0,
            ..day(4)
        },
        MaritimeConfig {
            glare_fraction: 1.0,
            ..day(4)
        },
        MaritimeConfig {
            crossover_fraction: 1.0,
            ..day(4)
        },
    ] {
        let g = MaritimeGenerator::new(changed).unwrap();
        for trip in 0..4 {
            let (a, b) = (base.render(trip, 0).unwrap(), g.render(trip, 0).unwrap());
            assert_eq!(a.mask, b.mask);
            assert_eq!(a.thermal_boxes, b.thermal_boxes);
            assert_eq!(
                base.trips[trip].residual_params,
                g.trips[trip].residual_params
            );
        }
    }
}

#[test]
fn crossover_objects_vanish_in_thermal_and_stay_in_rgb() {
    let clear = MaritimeGenerator::new(day(4)).unwrap();
    let crossed = MaritimeGenerator::new(MaritimeConfig {
        crossover_fraction: 1.0,
        ..day(4)
    })
    .unwrap();
    let in_crossover = |trip: usize, id: u32| {
        crossed.trips[trip].objects[id as usize - 1].thermal_visibility < 1.0
    };
    let (before, after, n) = contrast_sums(&clear, &crossed, in_crossover);
    assert!(n >= 3, "only {n} crossover objects in view");
    assert!(
        after[0] < 0.3 * before[0],
        "thermal contrast {} → {} counts",
        before[0],
        after[0]
    );
    assert_eq!(before[1], after[1], "RGB unchanged");
}

#[test]
fn fog_blinds_rgb_and_not_thermal() {
    let clear = MaritimeGenerator::new(day(5)).unwrap();
    let fog = MaritimeGenerator::new(MaritimeConfig {
        fog_fraction: 1.0,
        ..day(5)
    })
    .unwrap();
    let (before, after, n) = contrast_sums(&clear, &fog, |_, _| true);
    assert!(n >= 5, "only {n} objects in view");
    assert!(
        after[1] < 0.4 * before[1],
        "RGB contrast {} → {}",
        before[1],
        after[1]
    );
    assert!(
        after[0] > 0.6 * before[0],
        "thermal contrast {} → {} counts",
        before[0],
        after[0]
    );
}

#[test]
fn glare_saturates_the_rgb_image_around_the_sun() {
    let saturated = |g: &MaritimeGenerator| {
        let (mut sat, mut all) = (0usize, 0usize);
        for trip in 0..g.trips.len() {
            let f = g.render(trip, 0).unwrap();
            sat += f.rgb.pixels().filter(|p| p.0.contains(&255)).count();
            all += f.rgb.pixels().count();
        }
        sat as f64 / all as f64
    };
    let clear = saturated(&MaritimeGenerator::new(day(6)).unwrap());
    let glare = saturated(
        &MaritimeGenerator::new(MaritimeConfig {
            glare_fraction: 1.0,
            ..day(6)
        })
        .unwrap(),
    );
    assert!(glare > clear + 0.1, "saturated share {clear} → {glare}");
}

#[test]
fn weather_fractions_beyond_one_are_an_error() {
    let e = MaritimeGenerator::new(MaritimeConfig {
        fog_fraction: 0.6,
        glare_fraction: 0.6,
        ..MaritimeConfig::default()
    })
    .unwrap_err();
    assert!(e.to_string().contains("fog_fraction"), "{e}");
    let e = MaritimeGenerator::new(MaritimeConfig {
        crossover_fraction: -0.1,
        ..MaritimeConfig::default()
    })
    .unwrap_err();
    assert!(e.to_string().contains("crossover_fraction"), "{e}");
}
