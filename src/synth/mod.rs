//! Deterministic synthetic data with ground truth: endoscope sequences (seed 000) and
//! maritime RGB–thermal trips (seed 001). Every generator takes a seed; the same seed gives
//! the same data, bit for bit, whatever the thread count.

pub mod endoscope;
pub mod endoscope_dataset;
pub mod endoscope_difficulty;
pub mod endoscope_kinematics;
pub mod endoscope_scene;
pub mod endoscope_tissue;
pub mod maritime;
pub mod maritime_calib;
pub mod maritime_coast;
pub mod maritime_scene;
pub mod maritime_weather;
pub mod noise;

pub use endoscope::{
    Difficulty, EndoscopeConfig, EndoscopeFrame, EndoscopeGenerator, KnobOverrides,
};
pub use endoscope_dataset::{endoscope_sequence, write_endoscope_dataset};
pub use maritime::{MaritimeConfig, MaritimeFrame, MaritimeGenerator};
