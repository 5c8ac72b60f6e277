//! GPU backend (wgpu compute).
