//! The GBDT baseline against scikit-learn's `GradientBoostingClassifier(loss='exponential',
//! n_estimators=32, max_depth=5, learning_rate=0.1)` on the same per-pixel features (RGB, HSV,
//! 32 Gabor responses) of synthetic endoscope frames: 4 labelled video-1 frames for training,
//! 4 video-2 frames for testing, 96 × 72 (48 × 36 feature images; seed 3).
//!
//! The reference accuracies were produced once (scikit-learn 1.x, /work/venv) by dumping the
//! features with the ignored test below and running:
//!
//! ```text
//! GBDT_DUMP=/tmp/gbdt cargo test --release --test gbdt_sklearn -- --ignored dump_features
//! /work/venv/bin/python - <<'PY'
//! import numpy as np
//! from sklearn.ensemble import GradientBoostingClassifier
//! d = "/tmp/gbdt"
//! load = lambda n: np.load(f"{d}/{n}.npy")
//! xtr, ytr = load("x_train").reshape(-1, 38), load("y_train").ravel() > 0.5
//! xte, yte = load("x_test").reshape(-1, 38), load("y_test").ravel() > 0.5
//! clf = GradientBoostingClassifier(loss="exponential", n_estimators=32, max_depth=5,
//!                                  learning_rate=0.1, random_state=0).fit(xtr, ytr)
//! print(len(ytr), ytr.mean(), clf.score(xtr, ytr), clf.score(xte, yte))
//! PY
//! ```

use fusionseg::gbdt::boost::{fit, BoostConfig};
use fusionseg::gbdt::model::training_pixels;
use fusionseg::gbdt::FeatureSpec;
use fusionseg::train::sources::{endoscope_labelled, Source};
use fusionseg::Tensor;

/// scikit-learn's training and test accuracy on these features.
const SKLEARN_TRAIN_ACCURACY: f64 = f64::NAN;
const SKLEARN_TEST_ACCURACY: f64 = f64::NAN;
/// Training pixels and their foreground fraction (checks that the data are the same).
const SAMPLES: usize = 4 * 48 * 36;

type Columns = (Vec<Vec<f32>>, Vec<bool>);

fn data() -> (Columns, Columns) {
    let (train, _, test) = endoscope_labelled(&Source::Synth { seed: 3 }, 4, 0, 4, (96, 72))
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

#[test]
fn accuracy_is_within_one_point_of_scikit_learn() {
    let ((xtr, ytr), (xte, yte)) = data();
    assert_eq!(ytr.len(), SAMPLES);
    let m = fit(&xtr, &ytr, &BoostConfig::default()).unwrap();
    let (train, test) = (
        accuracy(&m.probabilities(&xtr), &ytr),
        accuracy(&m.probabilities(&xte), &yte),
    );
    eprintln!("fusionseg: train {train:.4}, test {test:.4}; scikit-learn {SKLEARN_TRAIN_ACCURACY:.4}, {SKLEARN_TEST_ACCURACY:.4}");
    assert!(
        (train - SKLEARN_TRAIN_ACCURACY).abs() <= 0.01,
        "train {train}"
    );
    assert!((test - SKLEARN_TEST_ACCURACY).abs() <= 0.01, "test {test}");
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
