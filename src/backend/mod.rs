//! Execution backends: a [`Backend`] compiles a [`Graph`] for fixed input shapes into a [`Plan`]
//! (ops, shapes, every buffer allocated once), which then runs many times.
//!
//! Both backends implement the same op semantics; the CPU one is the fallback when no adapter
//! exists and the reference the GPU is tested against.

pub mod compare;
pub mod cpu;
pub mod gpu;
pub mod select;

use crate::error::Result;
use crate::nn::graph::Graph;
use crate::tensor::{Shape, Tensor};

/// Something that can compile graphs into runnable plans.
pub trait Backend {
    /// Human-readable backend name (e.g. `cpu (2 threads)`, `gpu: llvmpipe (Vulkan)`).
    fn name(&self) -> String;
    /// Compiles `graph` (training form accepted: it is folded for inference here) for inputs
    /// of exactly `input_shapes`.
    fn compile(&self, graph: &Graph, input_shapes: &[Shape]) -> Result<Box<dyn Plan>>;
}

/// A graph compiled for one backend and one set of input shapes.
pub trait Plan {
    /// The input shapes the plan was compiled for.
    fn input_shapes(&self) -> &[Shape];
    /// The shapes of the graph outputs, in order.
    fn output_shapes(&self) -> &[Shape];
    /// Runs the plan on `inputs` (shapes must match) and returns every graph output.
    fn run(&mut self, inputs: &[&Tensor]) -> Result<Vec<Tensor>>;
}
