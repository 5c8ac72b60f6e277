//! Neural-network description: the graph IR shared by inference and training, model builders
//! and weight files.

pub mod graph;
pub mod graph_describe;
pub mod image_input;
pub mod liveness;
pub mod models;
pub mod op;
pub mod weights;

pub use graph::{Activation, Graph, NodeId, Op};
