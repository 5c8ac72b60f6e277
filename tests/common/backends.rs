//! One test body per backend: [`TestBackend`] (the CPU, or the GPU on the shared context), the
//! [`Tolerance`] each backend is held to against an f64 reference (and the named tolerances of
//! the other comparisons), and [`for_each_backend!`], which instantiates a body once per backend
//! (as candle's `test_device!` does).

use super::gpu;
use fusionseg::backend::compare::compare;
use fusionseg::backend::cpu::CpuBackend;
use fusionseg::backend::gpu::GpuBackend;
use fusionseg::backend::{Backend, Plan};
use fusionseg::nn::Graph;
use fusionseg::{Shape, Tensor};

/// How far `f32` results may be from their reference:
/// `|got − want| ≤ atol + rtol·|want| + peak·max|want|`, the maximum over the whole comparison.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Tolerance {
    /// Absolute part.
    pub atol: f32,
    /// Relative part (times `|want|`).
    pub rtol: f32,
    /// Part relative to the reference's peak (times `max|want|`).
    pub peak: f32,
}

impl Tolerance {
    /// The CPU backend's `f32` kernels against an f64 reference.
    pub const CPU: Self = Self {
        atol: 1e-5,
        rtol: 1e-4,
        peak: 0.0,
    };
    /// The GPU backend's `f32` kernels against an f64 reference: they meet the CPU's bound
    /// (the worst case in `tests/reference_ops.rs` is 2e-6 off, on lavapipe).
    pub const GPU: Self = Self::CPU;
    /// Bit-for-bit: kernels that only select or copy values, and buffers read back twice.
    pub const EXACT: Self = Self {
        atol: 0.0,
        rtol: 0.0,
        peak: 0.0,
    };
    /// The GPU against the CPU on one op, a few-node graph or a model graph whose outputs
    /// stay near 1: the same `f32` arithmetic summed in another order.
    pub const GPU_PARITY: Self = Self {
        atol: 1e-5,
        rtol: 1e-4,
        peak: 0.0,
    };
    /// A model's outputs against the float32 goldens PyTorch saved (`tests/data/*`): the same
    /// network summed in another order, through a whole model.
    pub const PYTORCH_GOLDEN: Self = Self {
        atol: 1e-4,
        rtol: 1e-3,
        peak: 0.0,
    };
    /// A ResNet-backbone model (GMNet, SA-Gate, RTFNet) against PyTorch's goldens, or on the
    /// GPU against the CPU: after dozens of convs the rounding scales with the output's peak.
    pub const RESNET_MODEL: Self = Self {
        atol: 0.0,
        rtol: 1e-3,
        peak: 1e-4,
    };

    /// Whether the single value `got` is within the tolerance of `want` (then its own peak).
    pub fn admits(&self, got: f32, want: f32) -> bool {
        let (g, w) = (got as f64, want as f64);
        let bound = self.atol as f64 + (self.rtol as f64 + self.peak as f64) * w.abs();
        g == w || (g - w).abs() <= bound
    }

    /// Asserts that `got` is within the tolerance of `want`, both of NCHW shape `shape`; the
    /// failure names `what` and the worst element.
    pub fn assert_close(&self, what: &str, shape: &Shape, got: &[f32], want: &[f32]) {
        let atol = if self.peak == 0.0 {
            self.atol
        } else {
            let peak = want.iter().fold(0f32, |m, v| m.max(v.abs()));
            self.atol + self.peak * peak
        };
        compare(what, shape, got, want, atol, self.rtol).unwrap_or_else(|e| panic!("{e}"));
    }

    /// Asserts that `got` has `want_shape` and values within the tolerance of `want`; `what`
    /// names the case in the failure.
    pub fn check(&self, what: &str, got: &Tensor, want_shape: Shape, want: &[f32]) {
        assert_eq!(got.shape(), want_shape, "{what}: output shape");
        self.assert_close(what, &want_shape, got.data(), want);
    }

    /// [`Tolerance::check`] against an f64 reference, rounded to `f32` first.
    pub fn check_f64(&self, what: &str, got: &Tensor, want_shape: Shape, want: &[f64]) {
        let want: Vec<f32> = want.iter().map(|&v| v as f32).collect();
        self.check(what, got, want_shape, &want);
    }
}

/// A backend under test.
pub enum TestBackend {
    /// The CPU backend.
    Cpu(CpuBackend),
    /// The GPU backend on the test binary's shared context.
    Gpu(GpuBackend),
}

impl TestBackend {
    /// The CPU backend.
    pub fn cpu() -> Self {
        Self::Cpu(CpuBackend::new())
    }

    /// The GPU backend, or `None` (with the skip policy of [`super::gpu_context`]) when no
    /// adapter opens; `test` names the test in the skip message.
    pub fn gpu(test: &str) -> Option<Self> {
        gpu(test).map(Self::Gpu)
    }

    /// `cpu` or `gpu`, for failure messages.
    pub fn label(&self) -> &'static str {
        match self {
            Self::Cpu(_) => "cpu",
            Self::Gpu(_) => "gpu",
        }
    }

    /// The tolerance this backend is held to against an f64 reference.
    pub fn tolerance(&self) -> Tolerance {
        match self {
            Self::Cpu(_) => Tolerance::CPU,
            Self::Gpu(_) => Tolerance::GPU,
        }
    }

    /// `graph` compiled for `shapes`, or the compiler's error; on the GPU every buffer is
    /// poisoned with NaN first, so an element a kernel fails to write fails a comparison.
    pub fn try_plan(&self, graph: &Graph, shapes: &[Shape]) -> fusionseg::Result<Box<dyn Plan>> {
        match self {
            Self::Cpu(b) => b.compile(graph, shapes),
            Self::Gpu(b) => b.compile_gpu(graph, shapes).map(|plan| {
                plan.poison(f32::NAN);
                Box::new(plan) as Box<dyn Plan>
            }),
        }
    }

    /// [`TestBackend::try_plan`], failing the test (naming `what`) on an error.
    pub fn plan(&self, what: &str, graph: &Graph, shapes: &[Shape]) -> Box<dyn Plan> {
        self.try_plan(graph, shapes)
            .unwrap_or_else(|e| panic!("{what}: {} compile: {e}", self.label()))
    }

    /// The outputs of one run of `graph` on `inputs` (see [`TestBackend::plan`]).
    pub fn run(&self, what: &str, graph: &Graph, inputs: &[&Tensor]) -> Vec<Tensor> {
        let shapes: Vec<Shape> = inputs.iter().map(|t| t.shape()).collect();
        self.plan(what, graph, &shapes)
            .run(inputs)
            .unwrap_or_else(|e| panic!("{what}: {} run: {e}", self.label()))
    }
}

/// For each `body => cpu_name, gpu_name;`, where `body` is a `fn(&TestBackend)`, the tests
/// `cpu_name` (body on [`TestBackend::cpu`]) and `gpu_name` (body on [`TestBackend::gpu`],
/// skipped or failed per [`super::gpu_context`] when no adapter opens).
#[allow(unused_macros)] // only the binaries with per-backend cases use it
macro_rules! for_each_backend {
    ($($body:ident => $cpu:ident, $gpu:ident;)+) => {$(
        #[test]
        fn $cpu() {
            $body(&$crate::common::backends::TestBackend::cpu());
        }

        #[test]
        fn $gpu() {
            let test = concat!(module_path!(), "::", stringify!($gpu));
            if let Some(backend) = $crate::common::backends::TestBackend::gpu(test) {
                $body(&backend);
            }
        }
    )+};
}
