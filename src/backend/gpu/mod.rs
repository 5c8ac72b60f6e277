//! GPU backend (wgpu compute).
//!
//! * [`GpuContext`]: the device, its pipeline cache and buffer pool (shareable, or built from a
//!   caller's own `wgpu::Device` for embedding).
//! * [`list_adapters`]: what `fusionseg info` prints.
//! * [`GpuBackend`] / [`GpuPlan`]: graphs compiled once (buffers, pipelines, bind groups), run
//!   with one submission; outputs can stay on the GPU ([`GpuPlan::run_on_device`]), and a
//!   plan can record into a caller's encoder ([`GpuPlan::record`]) so the work reading its
//!   outputs shares the submission.
//! * [`kernels`]: every WGSL kernel as a marker type tied to its uniform struct
//!   ([`kernels::Kernel`]), and the [`Tiling`] that parameterises them.
//! * [`tuned_tiling`]: the [`Tiling`] timed best on an adapter, chosen once per process.
//! * [`uniforms`]: each kernel's uniform block as a `#[repr(C)]` Pod struct.
//! * `texels`: buffers of floats held in `Rgba32Float` textures, which the texel conv kernels
//!   read (on lavapipe a texel fetch is far cheaper than a storage-buffer load).

mod autotune;
mod context;
mod kernel;
pub mod kernels;
mod plan;
mod texels;
pub mod uniforms;

pub use autotune::tuned_tiling;
pub use context::{
    choose_adapter, instance_backends, list_adapters, requested_limits, AdapterSummary, GpuContext,
    PoolStats, ADAPTER_ENV,
};
pub use kernels::{ConvPath, DepthwiseTile, GemmTile, Tiling};
pub use plan::{relayout_oc_last, GpuBackend, GpuPlan};
