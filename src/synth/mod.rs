//! Deterministic synthetic data with ground truth: endoscope sequences (seed 000) and
//! maritime RGB–thermal trips (seed 001). Every generator takes a seed; the same seed gives
//! the same data, bit for bit, whatever the thread count.

pub mod maritime;
pub mod maritime_calib;
pub mod maritime_scene;
pub mod noise;

pub use maritime::{MaritimeConfig, MaritimeFrame, MaritimeGenerator};
pub use maritime_calib::{CameraCalib, MaritimeCalibration};
