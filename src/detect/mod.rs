//! Object detection from a segmentation: connected components of the thresholded mask, one
//! box per component, scored by the component's mean confidence (seed 001 §5.2).

pub mod batch;
pub mod boxes;
pub mod components;
pub mod merge;
pub mod rgbt_input;

pub use boxes::{boxes_from_confidence, Detection};
pub use components::{label_components, Component, Labels};
