//! CPU backend: the op set on the host, multi-threaded with rayon; convolution products on
//! kernels of our own for AVX-512 (`epilogue_gemm`) and AVX2 + FMA (`panel_gemm`), deep
//! dense convs without im2col on either (`direct_conv`), else on the `gemm` crate. It needs
//! no adapter, and it is the reference the GPU backend is tested against.
//!
//! [`CpuBackend::compile`] folds a graph for inference, infers its shapes and returns a
//! [`CpuPlan`] that owns every intermediate buffer (allocated once, reused after each value's
//! last reader) and runs the nodes in order.

pub(crate) mod attention_heads;
pub mod channel_max;
pub(crate) mod conv;
pub(crate) mod depthwise_panels;
pub(crate) mod direct_conv;
pub(crate) mod dot_gemm;
pub(crate) mod epilogue_gemm;
pub mod gating;
pub(crate) mod gemm;
pub mod isa;
pub(crate) mod narrow_conv;
pub mod ops;
pub mod optimal_transport;
pub(crate) mod panel_gemm;
pub(crate) mod phases;
mod plan;
pub mod pool;
pub(crate) mod pool2x2;
pub(crate) mod resize_rows;
pub mod transformer;
pub(crate) mod winograd;
pub mod zero_pad;

pub use conv::ConvScratch;
pub use plan::{CpuPlan, NodeProfile};

use crate::backend::{Backend, Plan};
use crate::error::Result;
use crate::nn::graph::Graph;
use crate::tensor::Shape;

/// The CPU backend (uses rayon's global thread pool).
#[derive(Clone, Copy, Debug, Default)]
pub struct CpuBackend;

impl CpuBackend {
    /// A CPU backend on rayon's global thread pool.
    pub fn new() -> Self {
        Self
    }
}

impl Backend for CpuBackend {
    fn name(&self) -> String {
        format!("cpu ({} threads)", rayon::current_num_threads())
    }

    fn compile(&self, graph: &Graph, input_shapes: &[Shape]) -> Result<Box<dyn Plan>> {
        Ok(Box::new(CpuPlan::new(graph, input_shapes)?))
    }
}
