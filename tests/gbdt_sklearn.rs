//! The GBDT baseline against scikit-learn's `GradientBoostingClassifier(loss='exponential',
//! n_estimators=32, max_depth=5, learning_rate=0.1)` on the same per-pixel features (RGB, HSV,
//! 32 Gabor responses) of synthetic endoscope frames: 8 labelled video-1 frames for training,
//! 8 other labelled video-1 frames for testing, 128 × 96 (64 × 48 feature images; seed 3), with
//! exact splits (`max_bins = MAX_BINS`) as scikit-learn makes them. The frames are of the
//! generator's default (calibrated) difficulty; the reference values below were regenerated
//! when that default changed.
//!
//! The two algorithms build the same trees except where two features tie (e.g. `r` and `v`
//! split the training pixels identically): scikit-learn breaks ties by a random feature order,
//! we by the lower index. Ties leave the training fit unchanged but not the predictions on new
//! pixels; scikit-learn's own test scores move with `random_state` (on the earlier, easier
//! frames, 0…3 gave accuracy 0.9859–0.9940, F1 0.835–0.935), hence the F1 tolerance. On video 2 (another tissue) the
//! ties decide much more: scikit-learn scores 0.949–0.958 there, ours 0.975.
//!
//! The reference accuracies were produced once (scikit-learn 1.9.1) by dumping the
//! features with the ignored test below and running:
//!
//! ```text
//! GBDT_DUMP=/tmp/gbdt cargo test --test gbdt_sklearn -- --ignored dump_features
//! /work/venv/bin/python - <<'PY'
//! import numpy as np
//! from sklearn.ensemble import GradientBoostingClassifier
//! from sklearn.metrics import f1_score
//! d = "/tmp/gbdt"
//! load = lambda n: np.load(f"{d}/{n}.npy")
//! xtr, ytr = load("x_train").reshape(-1, 38), load("y_train").ravel() > 0.5
//! xte, yte = load("x_test").reshape(-1, 38), load("y_test").ravel() > 0.5
//! clf = GradientBoostingClassifier(loss="exponential", n_estimators=32, max_depth=5,
//!                                  learning_rate=0.1, random_state=0).fit(xtr, ytr)
//! f1 = lambda x, y: f1_score(y, clf.predict(x))
//! print(clf.score(xtr, ytr), clf.score(xte, yte), f1(xtr, ytr), f1(xte, yte))
//! PY
//! ```

use fusionseg::gbdt::boost::{fit, BoostConfig};
use fusionseg::gbdt::model::training_pixels;
use fusionseg::gbdt::tree::MAX_BINS;
use fusionseg::gbdt::FeatureSpec;
use fusionseg::train::sources::{endoscope_labelled, Source};
use fusionseg::Tensor;

/// scikit-learn's training and test accuracy and foreground F1 on these features.
const SKLEARN_TRAIN_ACCURACY: f64 = 0.9927164713541666;
const SKLEARN_TEST_ACCURACY: f64 = 0.9876302083333334;
const SKLEARN_TRAIN_F1: f64 = 0.9218681798341336;
const SKLEARN_TEST_F1: f64 = 0.860036832412523;
/// Training pixels (4.95 % foreground; the test frames 4.77 %).
const SAMPLES: usize = 8 * 64 * 48;

type Columns = (Vec<Vec<f32>>, Vec<bool>);

fn data() -> (Columns, Columns) {
    let (train, test, _) = endoscope_labelled(&Source::Synth { seed: 3 }, 8, 8, 0, (128, 96))
        .expect("synthetic frames");
    let spec = FeatureSpec::default();
    (
        training_pixels(&spec, &train).unwrap(),
        training_pixels(&spec, &test).unwrap(),
    )
}

fn accuracy(p: &[f32], y: &[bool]) -> f64 {
    p.iter().zip(y).filter(|(p, &y)| (**p > 0.5) == y).count() as f64 / y.len() as f64
}

/// Foreground F1 (the foreground class's DSC) of the predictions `p > 0.5`.
fn f1(p: &[f32], y: &[bool]) -> f64 {
    let tp = p.iter().zip(y).filter(|(p, &y)| **p > 0.5 && y).count() as f64;
    let predicted = p.iter().filter(|p| **p > 0.5).count() as f64;
    let actual = y.iter().filter(|&&y| y).count() as f64;
    2.0 * tp / (predicted + actual)
}

#[test]
fn accuracy_is_within_one_point_of_scikit_learn() {
    let ((xtr, ytr), (xte, yte)) = data();
    assert_eq!(ytr.len(), SAMPLES);
    // Exact splits (every gap between distinct values a candidate), as scikit-learn's.
    let cfg = BoostConfig {
        max_bins: MAX_BINS,
        ..BoostConfig::default()
    };
    let m = fit(&xtr, &ytr, &cfg).unwrap();
    let (ptr, pte) = (m.probabilities(&xtr), m.probabilities(&xte));
    let (train, test) = (accuracy(&ptr, &ytr), accuracy(&pte, &yte));
    let (f1_train, f1_test) = (f1(&ptr, &ytr), f1(&pte, &yte));
    eprintln!(
        "accuracy train/test: fusionseg {train:.4}/{test:.4}, scikit-learn \
         {SKLEARN_TRAIN_ACCURACY:.4}/{SKLEARN_TEST_ACCURACY:.4}; foreground F1: fusionseg \
         {f1_train:.4}/{f1_test:.4}, scikit-learn {SKLEARN_TRAIN_F1:.4}/{SKLEARN_TEST_F1:.4}"
    );
    assert!(
        (train - SKLEARN_TRAIN_ACCURACY).abs() <= 0.01,
        "train accuracy {train}"
    );
    assert!(
        (test - SKLEARN_TEST_ACCURACY).abs() <= 0.01,
        "test accuracy {test}"
    );
    // The foreground is 5 % of the pixels, so accuracy alone says little: F1 must agree too.
    assert!(
        (f1_train - SKLEARN_TRAIN_F1).abs() <= 0.03,
        "train F1 {f1_train}"
    );
    assert!(
        (f1_test - SKLEARN_TEST_F1).abs() <= 0.06,
        "test F1 {f1_test}"
    );
}

/// Writes the features for the script above to `$GBDT_DUMP`.
#[test]
#[ignore]
fn dump_features() {
    let dir = std::path::PathBuf::from(std::env::var("GBDT_DUMP").expect("set GBDT_DUMP"));
    std::fs::create_dir_all(&dir).unwrap();
    let ((xtr, ytr), (xte, yte)) = data();
    let write = |name: &str, cols: &[Vec<f32>]| {
        let (n, d) = (cols[0].len(), cols.len());
        let mut rows = Vec::with_capacity(n * d);
        for i in 0..n {
            rows.extend(cols.iter().map(|c| c[i]));
        }
        Tensor::new([1, 1, n, d], rows)
            .unwrap()
            .write_npy(dir.join(format!("{name}.npy")))
            .unwrap();
    };
    let labels = |y: &[bool]| vec![y.iter().map(|&v| v as u8 as f32).collect::<Vec<f32>>()];
    write("x_train", &xtr);
    write("y_train", &labels(&ytr));
    write("x_test", &xte);
    write("y_test", &labels(&yte));
}
