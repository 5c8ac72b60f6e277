//! `eval seg` inputs from folders: pairing, PNG/.npy decoding and clear errors.

use fusionseg::metrics::seg_files::load_pairs;
use fusionseg::Tensor;
use std::path::PathBuf;

fn temp_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("fusionseg-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// A fresh temporary root with empty `pred` and `gt` folders: (root, pred, gt).
fn pred_and_gt_dirs(name: &str) -> (PathBuf, PathBuf, PathBuf) {
    let root = temp_dir(name);
    let (pred, gt) = (root.join("pred"), root.join("gt"));
    std::fs::create_dir_all(&pred).unwrap();
    std::fs::create_dir_all(&gt).unwrap();
    (root, pred, gt)
}

#[test]
fn pairs_npy_predictions_with_png_masks() {
    let (root, pred, gt) = pred_and_gt_dirs("pairs");
    let conf = Tensor::new([1, 2, 2, 3], (0..12).map(|i| i as f32 / 12.0).collect()).unwrap();
    conf.write_npy(pred.join("0001_pred.npy")).unwrap();
    let mask = image::GrayImage::from_fn(3, 2, |x, _| image::Luma([if x == 0 { 255 } else { 0 }]));
    mask.save(gt.join("0001_mask.png")).unwrap();
    let pairs = load_pairs(&pred, &gt).unwrap();
    assert_eq!(pairs.len(), 1);
    assert_eq!(pairs[0].name, "0001");
    // Channel 1 of a two-channel map is the foreground confidence.
    assert_eq!(pairs[0].confidence[0], 6.0 / 12.0);
    assert_eq!(
        pairs[0].ground_truth,
        vec![true, false, false, true, false, false]
    );
    std::fs::remove_dir_all(&root).unwrap();
}

#[test]
fn mismatched_sizes_and_missing_ground_truth_are_errors() {
    let (root, pred, gt) = pred_and_gt_dirs("mismatch");
    Tensor::zeros([1, 1, 4, 4])
        .write_npy(pred.join("a.npy"))
        .unwrap();
    image::GrayImage::new(5, 4).save(gt.join("a.png")).unwrap();
    let e = load_pairs(&pred, &gt).unwrap_err().to_string();
    assert!(
        e.contains("4×4") && e.contains("5×4") && e.contains("a.png"),
        "{e}"
    );
    Tensor::zeros([1, 1, 4, 4])
        .write_npy(pred.join("b.npy"))
        .unwrap();
    let e = load_pairs(&pred, &gt).unwrap_err().to_string();
    assert!(e.contains("b.npy") && e.contains("no ground truth"), "{e}");
    std::fs::remove_dir_all(&root).unwrap();
}

#[test]
fn detect_and_synth_folders_are_read_for_their_role_files() {
    let (root, pred, gt) = pred_and_gt_dirs("roles");
    // `detect` writes a confidence map and a binary mask per frame …
    let conf = Tensor::new([1, 1, 2, 2], vec![0.9, 0.1, 0.2, 0.8]).unwrap();
    conf.write_npy(pred.join("0003_conf.npy")).unwrap();
    image::GrayImage::new(2, 2)
        .save(pred.join("0003_mask.png"))
        .unwrap();
    // … and `synth maritime` the inputs beside the ground-truth mask.
    let mask = image::GrayImage::from_fn(2, 2, |x, y| image::Luma([if x == y { 255 } else { 0 }]));
    mask.save(gt.join("0003_mask.png")).unwrap();
    image::RgbImage::new(3, 2)
        .save(gt.join("0003_rgb.png"))
        .unwrap();
    image::GrayImage::new(2, 2)
        .save(gt.join("0003_thermal.png"))
        .unwrap();
    let pairs = load_pairs(&pred, &gt).unwrap();
    assert_eq!(pairs.len(), 1);
    assert_eq!(pairs[0].confidence, vec![0.9, 0.1, 0.2, 0.8]);
    assert_eq!(pairs[0].ground_truth, vec![true, false, false, true]);
    // Without role names, two files under one frame number stay an error.
    let plain = root.join("plain");
    std::fs::create_dir_all(&plain).unwrap();
    conf.write_npy(plain.join("0003.npy")).unwrap();
    image::GrayImage::new(2, 2)
        .save(plain.join("frame_3.png"))
        .unwrap();
    let e = load_pairs(&plain, &gt).unwrap_err().to_string();
    assert!(e.contains("both pair"), "{e}");
    std::fs::remove_dir_all(&root).unwrap();
}
