//! Helpers shared by the integration tests; a test binary takes them with `mod common;`.

use fusionseg::backend::gpu::{GpuBackend, GpuContext};
use std::sync::OnceLock;

/// The test binary's GPU context, opened once and shared by its tests; `None`, with a skip
/// message naming `test`, when no adapter opens. With `FUSIONSEG_REQUIRE_GPU` set (as CI sets
/// it) a missing adapter fails the test instead.
pub fn gpu_context(test: &str) -> Option<GpuContext> {
    static CTX: OnceLock<Result<GpuContext, String>> = OnceLock::new();
    match CTX.get_or_init(|| GpuContext::new().map_err(|e| e.to_string())) {
        Ok(ctx) => Some(ctx.clone()),
        Err(e) => {
            if std::env::var_os("FUSIONSEG_REQUIRE_GPU").is_some() {
                panic!("{test}: FUSIONSEG_REQUIRE_GPU is set but no GPU adapter opens: {e}");
            }
            eprintln!("{test}: skipped, no GPU adapter ({e}; set FUSIONSEG_REQUIRE_GPU=1 to fail instead)");
            None
        }
    }
}

/// The GPU backend on [`gpu_context`]'s shared context.
#[allow(dead_code)] // a test binary that needs only the context leaves it unused
pub fn gpu(test: &str) -> Option<GpuBackend> {
    gpu_context(test).map(GpuBackend::from_context)
}
