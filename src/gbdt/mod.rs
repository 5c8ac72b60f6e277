//! The GBDT baseline of seed 000 (§VI.C, [10]): per-pixel hand-crafted features (RGB, HSV and 32
//! Gabor responses) classified by gradient-boosted decision trees with the exponential loss
//! (32 weak classifiers, depth 5, learning rate 0.1).
//!
//! * [`gabor`]: the filter bank and its CPU filtering, by FFT convolution in [`gabor_fft`]
//!   (`shaders/gabor.wgsl` is the GPU twin, direct taps, [`gpu`]);
//! * [`features`]: the 38 features of every pixel of the half-resolution image;
//! * [`tree`], [`boost`]: histogram regression trees and the boosting (scikit-learn's
//!   algorithm; `tests/gbdt_sklearn.rs` compares the two);
//! * [`predict`]: the ensemble evaluated over every pixel at once;
//! * [`model`]: the segmenter, its confidence map and its JSON model file;
//! * [`job`]: `fusionseg train gbdt` on the synthetic labelled frames.

pub mod boost;
pub mod features;
pub mod gabor;
pub mod gabor_fft;
pub mod gpu;
pub mod job;
pub mod model;
pub mod predict;
pub mod tree;

pub use boost::BoostConfig;
pub use features::FeatureSpec;
pub use model::GbdtModel;
