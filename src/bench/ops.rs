//! `fusionseg bench ops`: the four convolution shapes the engine's models are built from, timed
//! on each backend asked for (median ms after warm-up, achieved GFLOP/s at 2 FLOP per MAC).
//! GPU timings include the input upload and wait for the queue to finish; outputs stay on the
//! device (as in the fusion loop).
//!
//! On Linux each row's note also gives the work per CPU-second the process spent (lavapipe's
//! and rayon's worker threads included): on a shared, oversubscribed machine wall-clock
//! GFLOP/s mostly measure the neighbours, while GFLOP per CPU-second stays comparable.

use super::{median_ms, Row};
use crate::backend::cpu::CpuBackend;
use crate::backend::gpu::GpuBackend;
use crate::backend::Backend;
use crate::error::{Error, Result};
use crate::nn::graph::{Activation, Conv2d, Graph, Op};
use crate::tensor::{Shape, Tensor};

use super::Options;

/// Warm-up runs before timing.
const WARMUP: usize = 2;

/// One benchmarked convolution.
#[derive(Clone, Copy, Debug)]
pub struct ConvCase {
    /// Row name, e.g. `conv3x3 64→64 160×128`.
    pub name: &'static str,
    /// Input channels.
    pub ic: usize,
    /// Output channels.
    pub oc: usize,
    /// Square kernel size.
    pub k: usize,
    /// Stride.
    pub stride: usize,
    /// Zero padding.
    pub padding: usize,
    /// Groups (`ic` for depthwise).
    pub groups: usize,
    /// Input width × height.
    pub wh: (usize, usize),
}

/// The kernel shapes the seed models are bound by: conv 3×3 64→64 at 160×128, depthwise 3×3 64
/// at 320×256, pointwise 64→128 at 160×128 and 32→32 at 320×256 (the product of the 640×512
/// models' full-resolution separable units, on a quarter of their area: a 640×512 output, 42 MB,
/// would time the allocator's fresh pages more than the product), 5×5 stride 2 3→64 at 320×240.
pub const CASES: [ConvCase; 5] = [
    ConvCase {
        name: "conv3x3 64→64 160×128",
        ic: 64,
        oc: 64,
        k: 3,
        stride: 1,
        padding: 1,
        groups: 1,
        wh: (160, 128),
    },
    ConvCase {
        name: "depthwise3x3 64 320×256",
        ic: 64,
        oc: 64,
        k: 3,
        stride: 1,
        padding: 1,
        groups: 64,
        wh: (320, 256),
    },
    ConvCase {
        name: "pointwise 64→128 160×128",
        ic: 64,
        oc: 128,
        k: 1,
        stride: 1,
        padding: 0,
        groups: 1,
        wh: (160, 128),
    },
    ConvCase {
        name: "pointwise 32→32 320×256",
        ic: 32,
        oc: 32,
        k: 1,
        stride: 1,
        padding: 0,
        groups: 1,
        wh: (320, 256),
    },
    ConvCase {
        name: "conv5x5/2 3→64 320×240",
        ic: 3,
        oc: 64,
        k: 5,
        stride: 2,
        padding: 2,
        groups: 1,
        wh: (320, 240),
    },
];

impl ConvCase {
    /// A one-conv graph (bias, fused ReLU) with seeded weights, and its input shape.
    pub fn graph(&self) -> (Graph, Shape) {
        let mut g = Graph::new();
        let x = g.input("x", self.ic);
        let conv = Conv2d {
            weight: Tensor::random(
                [self.oc, self.ic / self.groups, self.k, self.k],
                7,
                -0.1,
                0.1,
            ),
            bias: Some(vec![0.01; self.oc]),
            stride: self.stride,
            padding: self.padding,
            groups: self.groups,
            activation: Activation::Relu,
            dilation: 1,
        };
        let y = g.push("conv", Op::Conv2d(conv), vec![x]);
        g.output(y);
        (g, [1, self.ic, self.wh.1, self.wh.0])
    }
}

/// Runs the `ops` benchmarks on `opts.backend` (`cpu`, `gpu`, `all`: the CPU plus the GPU
/// when an adapter opens, or `auto`: the CPU plus a hardware GPU) and returns their rows.
pub fn run(opts: &Options) -> Result<Vec<Row>> {
    let (cpu, gpu) = match opts.backend.trim().to_ascii_lowercase().as_str() {
        "cpu" => (true, Some(false)),
        "gpu" => (false, Some(true)),
        "all" | "auto" => (true, None),
        other => {
            return Err(Error::Invalid(format!(
                "--backend '{other}': expected cpu, gpu or all"
            )))
        }
    };
    let runs = opts.runs.max(1);
    let mut rows = Vec::new();
    if cpu {
        rows.extend(bench_cpu(runs)?);
    }
    match gpu {
        Some(false) => {}
        Some(true) => rows.extend(bench_gpu(&GpuBackend::new()?, runs)?),
        None if opts.backend == "auto" => match crate::backend::select::auto_context() {
            Ok(ctx) => rows.extend(bench_gpu(&GpuBackend::from_context(ctx), runs)?),
            Err(e) => eprintln!("bench ops: GPU skipped: {e}"),
        },
        None => match GpuBackend::new() {
            Ok(b) => rows.extend(bench_gpu(&b, runs)?),
            Err(e) => eprintln!("bench ops: GPU skipped: {e}"),
        },
    }
    Ok(rows)
}

/// CPU time (user + system, all threads) this process has used, in seconds, from
/// `/proc/self/stat` (Linux reports it in USER_HZ = 100 ticks per second); `None` elsewhere.
pub fn process_cpu_seconds() -> Option<f64> {
    let stat = std::fs::read_to_string("/proc/self/stat").ok()?;
    // Fields after the parenthesised command name; utime and stime are the 12th and 13th.
    let rest = stat.rsplit(')').next()?;
    let f: Vec<&str> = rest.split_whitespace().collect();
    let ticks = f.get(11)?.parse::<f64>().ok()? + f.get(12)?.parse::<f64>().ok()?;
    Some(ticks / 100.0)
}

/// Times `f` like [`median_ms`] (after [`WARMUP`] runs) and also returns the CPU seconds per
/// run, when known.
pub(crate) fn timed(runs: usize, f: impl FnMut()) -> (f64, Option<f64>) {
    let before = process_cpu_seconds();
    let ms = median_ms(WARMUP, runs, f);
    // At 10 ms ticks, fewer than 10 ticks in total is too coarse to report.
    let cpu = match (before, process_cpu_seconds()) {
        (Some(a), Some(b)) if b - a >= 0.1 => Some((b - a) / (runs + WARMUP) as f64),
        _ => None,
    };
    (ms, cpu)
}

/// `"<what>; 5.4 GFLOP per CPU-s"` (or just `what` when CPU time is unknown).
fn note(what: &str, flops: u64, cpu_s: Option<f64>) -> String {
    match cpu_s {
        Some(c) if c > 0.0 => format!("{what}; {:.2} GFLOP per CPU-s", flops as f64 / c / 1e9),
        _ => what.to_string(),
    }
}

fn row(case: &ConvCase, backend: String, ms: f64, flops: u64, note: String) -> Row {
    Row {
        group: "ops".into(),
        name: case.name.into(),
        backend,
        median_ms: ms,
        gflops: Some(flops as f64 / (ms * 1e6)),
        note,
    }
}

/// Times every case on the CPU backend.
pub fn bench_cpu(runs: usize) -> Result<Vec<Row>> {
    let be = CpuBackend::new();
    let mut rows = Vec::new();
    for case in &CASES {
        let (g, shape) = case.graph();
        let flops = g.flops(&[shape])?;
        let x = Tensor::random(shape, 1, -1.0, 1.0);
        let mut plan = be.compile(&g, &[shape])?;
        let mut err = None;
        let (ms, cpu_s) = timed(runs, || {
            if let Err(e) = plan.run(&[&x]) {
                err = Some(e);
            }
        });
        if let Some(e) = err {
            return Err(e);
        }
        let n = note(&be.name(), flops, cpu_s);
        rows.push(row(case, "cpu".into(), ms, flops, n));
    }
    Ok(rows)
}

/// Times every case on `be`, waiting for the queue after each run.
pub fn bench_gpu(be: &GpuBackend, runs: usize) -> Result<Vec<Row>> {
    let mut rows = Vec::new();
    for case in &CASES {
        let (g, shape) = case.graph();
        let flops = g.flops(&[shape])?;
        let x = Tensor::random(shape, 1, -1.0, 1.0);
        let mut plan = be.compile_gpu(&g, &[shape])?;
        let path = plan
            .conv_paths()
            .first()
            .map_or("-".to_string(), |(_, p)| format!("{p:?} kernel"));
        let ctx = plan.context().clone();
        let mut err = None;
        let (ms, cpu_s) = timed(runs, || {
            if let Err(e) = plan.run_on_device(&[&x]).and_then(|()| ctx.wait_idle()) {
                err = Some(e);
            }
        });
        if let Some(e) = err {
            return Err(e);
        }
        let n = note(&path, flops, cpu_s);
        rows.push(row(case, ctx.info().name.clone(), ms, flops, n));
    }
    Ok(rows)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cases_have_their_flop_counts() {
        let (g, s) = CASES[0].graph();
        assert_eq!(g.flops(&[s]).unwrap(), 2 * 64 * 64 * 9 * 160 * 128);
        let (g, s) = CASES[4].graph();
        assert_eq!(g.flops(&[s]).unwrap(), 2 * 64 * 3 * 25 * 160 * 120);
    }

    #[test]
    fn process_cpu_time_is_monotonic_where_available() {
        if let Some(a) = process_cpu_seconds() {
            let mut v = 0u64;
            for i in 0..5_000_000u64 {
                v = v.wrapping_mul(31).wrapping_add(std::hint::black_box(i));
            }
            std::hint::black_box(v);
            let b = process_cpu_seconds().unwrap();
            assert!(b >= a && a >= 0.0);
        }
        assert_eq!(note("k", 10, None), "k");
        assert_eq!(
            note("k", 2_000_000_000, Some(1.0)),
            "k; 2.00 GFLOP per CPU-s"
        );
    }

    #[test]
    fn unknown_backend_is_rejected() {
        let opts = Options {
            backend: "tpu".into(),
            runs: 1,
            json: false,
        };
        assert!(run(&opts).is_err());
    }
}
