//! Helpers shared by the integration tests; a test binary takes them with `mod common;`.

use fusionseg::backend::compare::compare;
use fusionseg::backend::cpu::CpuBackend;
use fusionseg::backend::gpu::{GpuBackend, GpuContext};
use fusionseg::backend::{Backend, Plan};
use fusionseg::nn::Graph;
use fusionseg::tensor::Shape;
use fusionseg::Tensor;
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

/// Runs `graph` on the CPU and on `gpu`, every GPU buffer poisoned with NaN first, and asserts
/// that each output has the CPU's shape and values within `atol + rtol·|cpu|`; `what` names the
/// case in the failure.
#[allow(dead_code)] // not every test binary compares whole graphs
pub fn assert_gpu_matches_cpu(
    what: &str,
    gpu: &GpuBackend,
    graph: &Graph,
    inputs: &[&Tensor],
    atol: f32,
    rtol: f32,
) {
    let shapes: Vec<Shape> = inputs.iter().map(|t| t.shape()).collect();
    let want = CpuBackend::new()
        .compile(graph, &shapes)
        .unwrap_or_else(|e| panic!("{what}: cpu compile: {e}"))
        .run(inputs)
        .unwrap_or_else(|e| panic!("{what}: cpu run: {e}"));
    let mut plan = gpu
        .compile_gpu(graph, &shapes)
        .unwrap_or_else(|e| panic!("{what}: gpu compile: {e}"));
    plan.poison(f32::NAN);
    let got = plan
        .run(inputs)
        .unwrap_or_else(|e| panic!("{what}: gpu run: {e}"));
    assert_eq!(got.len(), want.len(), "{what}: output count");
    for (k, (g, w)) in got.iter().zip(&want).enumerate() {
        assert_eq!(g.shape(), w.shape(), "{what}: output {k} shape");
        compare(
            &format!("{what} (output {k})"),
            &w.shape(),
            g.data(),
            w.data(),
            atol,
            rtol,
        )
        .unwrap_or_else(|e| panic!("{e}"));
    }
}
