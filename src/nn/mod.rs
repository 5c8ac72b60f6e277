//! Neural-network description: the graph IR shared by inference and training, model builders
//! and weight files.

pub mod graph;
pub mod image_input;
pub mod models;
pub mod weights;

pub use graph::{Activation, Graph, NodeId, Op};
