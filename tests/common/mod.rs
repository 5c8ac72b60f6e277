//! Helpers shared by the integration tests; a test binary takes them with `mod common;`.

use backends::Tolerance;
use fusionseg::backend::cpu::CpuBackend;
use fusionseg::backend::gpu::{GpuBackend, GpuContext};
use fusionseg::backend::{Backend, Plan};
use fusionseg::nn::graph::Op;
use fusionseg::nn::models::{load_model_bytes, ModelConfig, ModelKind};
use fusionseg::nn::weights::{named_tensors, to_bytes};
use fusionseg::nn::Graph;
use fusionseg::tensor::Shape;
use fusionseg::Tensor;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

#[allow(dead_code)] // a test binary with no per-backend cases leaves it unused
#[macro_use]
pub mod backends;
#[allow(dead_code)] // only the per-op test files use the references
pub mod reference;
#[allow(dead_code)] // only the likelihood tests build scenes
pub mod scenes;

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
/// that each output has the CPU's shape and values within `tolerance` of the CPU's; `what`
/// names the case in the failure.
#[allow(dead_code)] // not every test binary compares whole graphs
pub fn assert_gpu_matches_cpu(
    what: &str,
    gpu: &GpuBackend,
    graph: &Graph,
    inputs: &[&Tensor],
    tolerance: Tolerance,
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
        tolerance.assert_close(
            &format!("{what} (output {k})"),
            &w.shape(),
            g.data(),
            w.data(),
        );
    }
}

/// `op` as a one-node graph (the node named after the op's kind) over inputs with `channels`
/// each, named `x0`, `x1`, ….
#[allow(dead_code)] // used by the per-op tests only
pub fn one_op_graph(op: Op, channels: &[usize]) -> Graph {
    let mut g = Graph::new();
    let ins = channels
        .iter()
        .enumerate()
        .map(|(k, &c)| g.input(&format!("x{k}"), c))
        .collect();
    let kind = op.kind().to_string();
    let out = g.push(&kind, op, ins);
    g.output(out);
    g
}

/// Path of `tests/data/{name}`.
#[allow(dead_code)] // used by the golden tests only
pub fn data(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data")
        .join(name)
}

/// `sin(0.7·i + 1.1·k + phase)` for `i < n`: the `fill` of the golden scripts pasted in the
/// ResNet-model tests.
#[allow(dead_code)] // used by the golden tests only
pub fn fill(n: usize, k: usize, phase: f64) -> impl Iterator<Item = f64> {
    (0..n).map(move |i| (0.7 * i as f64 + 1.1 * k as f64 + phase).sin())
}

/// Sets every parameter slot of `g` as the golden scripts' `set_weights` do: keys sorted, the
/// k-th key's values from `fill(·, k)` scaled by role — weights (2-D and up)
/// `conv_scale·s/√fan_in`, running variances `1 + s²/2`, running means `s/10`, biases
/// `0.1 + s/10`, other vectors (BatchNorm γ, β) `1 + s/5`.
#[allow(dead_code)] // used by the golden tests only
pub fn set_formula_weights(g: &mut Graph, conv_scale: f64) {
    let mut keys: Vec<String> = named_tensors(g).into_iter().map(|t| t.name).collect();
    keys.sort();
    for node in &mut g.nodes {
        let prefix = node.name.clone();
        for slot in node.op.slots_mut() {
            let name = format!("{prefix}.{}", slot.suffix);
            let k = keys.binary_search(&name).expect("key listed");
            let n = slot.data.len();
            let matrix = slot.shape.len() >= 2;
            let fan = n / slot.shape[0];
            for (d, s) in slot.data.iter_mut().zip(fill(n, k, 0.0)) {
                let v = if matrix {
                    s * conv_scale / (fan as f64).sqrt()
                } else if name.ends_with("running_var") {
                    1.0 + 0.5 * s * s
                } else if name.ends_with("running_mean") {
                    0.1 * s
                } else if name.ends_with("bias") {
                    0.1 + 0.1 * s
                } else {
                    1.0 + 0.2 * s
                };
                *d = v as f32;
            }
        }
    }
}

/// The ResNet-model golden scripts' `inputs(h, w)`: a thermal and an RGB image of smooth
/// sinusoids in [0, 1].
#[allow(dead_code)] // used by the golden tests only
pub fn formula_inputs(h: usize, w: usize) -> Vec<Tensor> {
    let t = |c: usize, f: f64, p: f64| {
        let v = (0..c * h * w)
            .map(|i| (0.5 + 0.5 * (f * i as f64 + p).sin()) as f32)
            .collect();
        Tensor::new([1, c, h, w], v).expect("sized by shape")
    };
    vec![t(1, 0.37, 0.3), t(3, 0.23, 1.7)]
}

/// The error of loading the checkpoint `bytes` (read from `path`) as `kind`, as text; fails
/// the test when it loads.
#[allow(dead_code)] // only the checkpoint tests load other architectures' files
pub fn load_error(bytes: &[u8], path: &Path, kind: ModelKind) -> String {
    match load_model_bytes(bytes, path, Some(kind)) {
        Ok(_) => panic!("{} loaded as {kind}", path.display()),
        Err(e) => e.to_string(),
    }
}

/// Asserts that the loading error `e` names every one of `needles` (missing or unexpected
/// tensors).
#[allow(dead_code)] // only the checkpoint tests load other architectures' files
pub fn assert_names_all(e: &str, needles: &[&str]) {
    for needle in needles {
        assert!(e.contains(needle), "'{needle}' not in:\n{e}");
    }
}

/// The safetensors bytes of `kind` built with `widths` (the model's own when `None`) and
/// initialisation `seed`: another architecture's checkpoint for the loading tests.
#[allow(dead_code)] // only the checkpoint tests load other architectures' files
pub fn checkpoint_bytes(kind: ModelKind, widths: Option<Vec<usize>>, seed: u64) -> Vec<u8> {
    let g = kind
        .build(&ModelConfig { widths, seed })
        .unwrap_or_else(|e| panic!("{kind}: {e}"));
    to_bytes(&g, &Default::default(), Default::default()).unwrap_or_else(|e| panic!("{kind}: {e}"))
}

/// The outputs of `g` on the CPU backend for inputs `xs`.
#[allow(dead_code)] // the golden tests run graphs on the CPU; others compare backends
pub fn run_cpu(g: &Graph, xs: &[Tensor]) -> Vec<Tensor> {
    let shapes: Vec<Shape> = xs.iter().map(Tensor::shape).collect();
    let refs: Vec<&Tensor> = xs.iter().collect();
    CpuBackend::new()
        .compile(g, &shapes)
        .unwrap_or_else(|e| panic!("cpu compile: {e}"))
        .run(&refs)
        .unwrap_or_else(|e| panic!("cpu run: {e}"))
}

/// Asserts that `got` is within [`Tolerance::RESNET_MODEL`] (`1e-4·max|want| + 1e-3·|want|`)
/// of `want`, a ResNet-backbone model's golden or CPU values; `what` names the case.
#[allow(dead_code)] // only the ResNet-model tests use it
pub fn check_golden(what: &str, got: &Tensor, want: &[f32]) {
    Tolerance::RESNET_MODEL.assert_close(what, &got.shape(), got.data(), want);
}
