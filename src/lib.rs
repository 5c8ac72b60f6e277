//! # fusionseg
//!
//! A sensor-fusion segmentation engine on wgpu compute shaders, with a CPU twin of every kernel:
//!
//! * **Instrument tracking** (seed 000): the ToolNet-C CNN's foreground confidence map fused with
//!   the silhouette projected from the instrument's kinematic pose by a particle filter.
//! * **RGB–thermal detection** (seed 001): calibration homography and fine alignment, dual-encoder
//!   segmentation (WNet-S family), boxes from connected components, COCO-style AP.
//!
//! Models are [`nn::Graph`]s compiled by a [`backend::Backend`] into a [`backend::Plan`] for an
//! input size, then run many times.
//!
//! The `fusionseg` command line is the binary's own (`src/bin/fusionseg/`), not library API.
//! [`bench`] and [`demo`] stay public: they are the benchmark tables and the main job as
//! functions, which the binary, the examples and the integration tests call, and a program can
//! run them the same way.

pub mod align;
pub mod backend;
pub mod batch;
pub mod bench;
pub mod bilinear;
pub mod demo;
pub mod detect;
pub mod distill;
pub mod error;
pub mod gbdt;
pub mod geometry;
pub mod io;
pub mod linalg;
pub mod metrics;
pub mod nn;
pub mod synth;
pub mod tensor;
pub mod tracking;
pub mod train;

pub use error::{Error, Result};
pub use tensor::{Shape, Tensor};
