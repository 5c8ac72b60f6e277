//! Training data sources: in-memory synthetic sets have the shapes the trainers need, and a
//! wrong directory or a mask of the wrong size is a clear error naming the file.

use fusionseg::train::sources::{endoscope_labelled, endoscope_unlabelled, maritime_pairs, Source};

#[test]
fn in_memory_sets_have_model_ready_shapes() {
    let pairs = maritime_pairs(&Source::Synth { seed: 3 }, 2, 1, (32, 26)).unwrap();
    assert_eq!(pairs.len(), 2);
    for p in &pairs {
        assert_eq!(p.inputs.rgb.shape(), [1, 3, 26, 32]);
        assert_eq!(p.inputs.thermal.shape(), [1, 1, 26, 32]);
        assert!(p.mask.data().iter().all(|&v| v == 0.0 || v == 1.0));
        assert!(p
            .inputs
            .thermal
            .data()
            .iter()
            .all(|&v| (0.0..=1.0).contains(&v)));
    }
    assert_eq!((pairs[0].trip, pairs[1].trip), (0, 1));
    let (tr, va, te) = endoscope_labelled(&Source::Synth { seed: 3 }, 2, 1, 1, (40, 30)).unwrap();
    assert_eq!((tr.len(), va.len(), te.len()), (2, 1, 1));
    assert_eq!(tr[0].0.shape(), [1, 3, 30, 40]);
    assert!(
        tr[0].0.data().iter().any(|&v| v > 1.0),
        "RGB must be in [0, 255]"
    );
    let un = endoscope_unlabelled(&Source::Synth { seed: 3 }, 2, (40, 30)).unwrap();
    assert_eq!(un.len(), 2);
}

#[test]
fn wrong_directory_and_mismatched_mask_are_clear_errors() {
    let missing = std::path::PathBuf::from("/nonexistent/fusionseg-data");
    let e = endoscope_unlabelled(&Source::Dir(missing.clone()), 4, (40, 30))
        .unwrap_err()
        .to_string();
    assert!(e.contains("/nonexistent/fusionseg-data"), "{e}");
    let e = maritime_pairs(&Source::Dir(missing), 1, 1, (32, 26))
        .unwrap_err()
        .to_string();
    assert!(e.contains("calib.json"), "{e}");

    let dir = std::env::temp_dir().join(format!("fusionseg-src-{}", std::process::id()));
    let split = dir.join("labelled").join("train");
    std::fs::create_dir_all(split.join("images")).unwrap();
    std::fs::create_dir_all(split.join("masks")).unwrap();
    image::RgbImage::new(8, 8)
        .save(split.join("images").join("00001.png"))
        .unwrap();
    image::GrayImage::new(8, 9)
        .save(split.join("masks").join("00001_mask.png"))
        .unwrap();
    let e = endoscope_labelled(&Source::Dir(dir.clone()), 1, 0, 0, (8, 8))
        .unwrap_err()
        .to_string();
    assert!(e.contains("00001_mask.png") && e.contains("8×9"), "{e}");
    std::fs::remove_dir_all(dir).ok();
}
