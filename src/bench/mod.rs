//! Benchmarks printing tables of medians (never timed assertions: these machines are shared and
//! noisy). Each family lives in its own file and returns [`Row`]s; [`print_rows`] renders them.

pub mod fusion;
pub mod models;
pub mod ops;

use serde::Serialize;
use std::time::Instant;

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
    times.sort_by(f64::total_cmp);
    let m = times.len() / 2;
    if times.len() % 2 == 1 {
        times[m]
    } else {
        0.5 * (times[m - 1] + times[m])
    }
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
