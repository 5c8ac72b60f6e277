//! Benchmarks printing tables of medians (never timed assertions: these machines are shared and
//! noisy). Each family lives in its own file and returns [`Row`]s; [`print_rows`] renders them.

pub mod e2e;
pub mod fusion;
pub mod gbdt;
pub mod models;
pub mod ops;
pub mod train;
// SuperPoint + SuperGlue (seed 001 §3.4.2).
pub mod matching;

use crate::backend::cpu::CpuBackend;
use crate::backend::gpu::{GpuBackend, GpuContext};
use crate::backend::Backend;
use crate::error::{Error, Result};
use serde::Serialize;
use std::time::Instant;

/// Options every benchmark family takes (the CLI flattens them into each `bench` subcommand).
#[derive(clap::Args, Clone, Debug)]
pub struct Options {
    /// `cpu`, `gpu`, or `all` (every backend available).
    #[arg(long, default_value = "all")]
    pub backend: String,
    /// Timed runs per case (after warm-up); the median is reported.
    #[arg(long, default_value_t = 10)]
    pub runs: usize,
    /// Print JSON instead of a table.
    #[arg(long)]
    pub json: bool,
}

/// One benchmark result line.
#[derive(Clone, Debug, Serialize)]
pub struct Row {
    /// Benchmark family (`ops`, `models`, `fusion`, `e2e`).
    pub group: String,
    /// What was measured (e.g. `conv3x3 64→64 160×128`).
    pub name: String,
    /// Backend that ran it (`cpu`, or the GPU adapter's name).
    pub backend: String,
    /// Median wall time in milliseconds.
    pub median_ms: f64,
    /// Achieved GFLOP/s where the work has a FLOP count.
    pub gflops: Option<f64>,
    /// Free-form extra figure (e.g. `frames/s 31.2`).
    pub note: String,
}

/// A backend to benchmark, with its GPU context (for the fusion kernels) and run count.
pub struct BenchBackend {
    /// The backend plans compile on.
    pub backend: Box<dyn Backend>,
    /// The GPU context, for GPU backends.
    pub context: Option<GpuContext>,
    /// Timed runs (capped at 3 on a software adapter such as lavapipe).
    pub runs: usize,
}

/// The backends `opts.backend` asks for (`cpu`, `gpu` or `all`); with `all` a missing GPU is
/// reported on stderr (prefixed by `what`) and skipped.
pub fn backends(opts: &Options, what: &str) -> Result<Vec<BenchBackend>> {
    let want_cpu = matches!(opts.backend.as_str(), "cpu" | "all");
    let want_gpu = matches!(opts.backend.as_str(), "gpu" | "all");
    if !want_cpu && !want_gpu {
        return Err(Error::Invalid(format!(
            "unknown backend '{}'; expected cpu, gpu or all",
            opts.backend
        )));
    }
    let mut out = Vec::new();
    if want_cpu {
        out.push(BenchBackend {
            backend: Box::new(CpuBackend::new()),
            context: None,
            runs: opts.runs,
        });
    }
    if want_gpu {
        match GpuBackend::new() {
            Ok(g) => {
                let software = g.context().info().device_type == wgpu::DeviceType::Cpu;
                out.push(BenchBackend {
                    context: Some(g.context().clone()),
                    backend: Box::new(g),
                    runs: if software {
                        opts.runs.min(3)
                    } else {
                        opts.runs
                    },
                });
            }
            Err(e) if opts.backend == "all" => eprintln!("{what}: no GPU rows ({e})"),
            Err(e) => return Err(e),
        }
    }
    Ok(out)
}

/// Runs `f` `warmup` times, then `runs` times, and returns the median wall time in ms. `f` must
/// wait for any asynchronous work (GPU submissions) before returning.
pub fn median_ms(warmup: usize, runs: usize, mut f: impl FnMut()) -> f64 {
    for _ in 0..warmup {
        f();
    }
    let mut times: Vec<f64> = (0..runs.max(1))
        .map(|_| {
            let t = Instant::now();
            f();
            t.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    median(&mut times)
}

/// The median of `values` (sorted in place; the mean of the two middle values for an even
/// count, NaN for none).
pub fn median(values: &mut [f64]) -> f64 {
    values.sort_by(f64::total_cmp);
    let m = values.len() / 2;
    match values.len() {
        0 => f64::NAN,
        n if n % 2 == 1 => values[m],
        _ => 0.5 * (values[m - 1] + values[m]),
    }
}

/// [`median_ms`] for work that can fail: the first error stops the timing and is returned.
pub fn try_median_ms(warmup: usize, runs: usize, mut f: impl FnMut() -> Result<()>) -> Result<f64> {
    let mut failure = None;
    let ms = median_ms(warmup, runs, || {
        if failure.is_none() {
            if let Err(e) = f() {
                failure = Some(e);
            }
        }
    });
    failure.map_or(Ok(ms), Err)
}

/// Prints rows as an aligned table, or as JSON when `json` is set.
pub fn print_rows(rows: &[Row], json: bool) {
    if json {
        println!(
            "{}",
            serde_json::to_string_pretty(rows).expect("rows serialise")
        );
        return;
    }
    let name_w = rows.iter().map(|r| r.name.len()).max().unwrap_or(4).max(4);
    let be_w = rows
        .iter()
        .map(|r| r.backend.len())
        .max()
        .unwrap_or(7)
        .max(7);
    println!(
        "{:<7} {:<name_w$} {:<be_w$} {:>11} {:>9}  note",
        "group", "name", "backend", "median ms", "GFLOP/s"
    );
    for r in rows {
        let g = r.gflops.map_or("-".to_string(), |g| format!("{g:.2}"));
        println!(
            "{:<7} {:<name_w$} {:<be_w$} {:>11.3} {:>9}  {}",
            r.group, r.name, r.backend, r.median_ms, g, r.note
        );
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn median_of_constant_work_is_finite() {
        let m = super::median_ms(1, 5, || std::hint::black_box(()));
        assert!(m >= 0.0 && m.is_finite());
    }
}
