//! GPU backend (wgpu compute).
//!
//! * [`GpuContext`]: the device, its pipeline cache and buffer pool (shareable, or built from a
//!   caller's own `wgpu::Device` for embedding).
//! * [`list_adapters`]: what `fusionseg info` prints.

mod context;

pub use context::{
    choose_adapter, list_adapters, requested_limits, AdapterSummary, GpuContext, PoolStats,
    ADAPTER_ENV,
};
