//! The GBDT baseline's map (seed 000 [10]; part of `fusionseg bench models`): one 320×240
//! endoscope frame through the embedded default model, split into the Gabor bank (FFT
//! convolution on the 160×120 grey image), the trees (32 of depth 5 over every pixel) and the
//! whole confidence map; on a GPU the whole map with the bank filtered there (the demo's path).

use super::{try_median_ms, BenchBackend, Row};
use crate::demo::tracking::rgb_tensor;
use crate::error::{Error, Result};
use crate::gbdt::features::{extract, grey, half_resolution};
use crate::gbdt::gabor::filter_cpu;
use crate::gbdt::gpu::GpuGabor;
use crate::gbdt::GbdtModel;
use crate::synth::{endoscope_sequence, Difficulty, KnobOverrides};
use std::path::Path;

/// The rows for each backend of `backends` (the CPU's three, a GPU's one); `runs` is the
/// requested run count (a software adapter's row says when it ran fewer).
pub fn run(backends: &[BenchBackend], runs: usize) -> Result<Vec<Row>> {
    let path = Path::new("assets/models/gbdt.json");
    let model = GbdtModel::from_bytes(include_bytes!("../../assets/models/gbdt.json"))
        .map_err(|msg| Error::format(path, msg))?;
    let (_, frames) = endoscope_sequence(11, 1, 1, Difficulty::Normal, &KnobOverrides::default())?;
    let rgb = rgb_tensor(&frames[0].image);
    let what = format!("{} {}×{}", super::models::GBDT_NAME, rgb.w(), rgb.h());
    let row = |name: String, backend: String, ms: f64, note: String| Row {
        group: "models".into(),
        name,
        backend,
        median_ms: ms,
        gflops: None,
        note,
    };
    let mut rows = Vec::new();
    for b in backends {
        match &b.context {
            None => {
                let half = half_resolution(&rgb)?;
                let g = grey(&half);
                let bank = &model.features.gabor;
                let ms = try_median_ms(1, b.runs, || {
                    std::hint::black_box(filter_cpu(&g, half.w(), half.h(), bank));
                    Ok(())
                })?;
                let note = format!("{} filters, FFT", bank.len());
                rows.push(row(format!("{what}: Gabor bank"), "cpu".into(), ms, note));
                let features = extract(&model.features, &rgb)?;
                let ms = try_median_ms(1, b.runs, || model.map(&features).map(drop))?;
                let note = format!("{} trees", model.ensemble.trees.len());
                rows.push(row(format!("{what}: trees"), "cpu".into(), ms, note));
                let ms = try_median_ms(1, b.runs, || model.confidence(&rgb).map(drop))?;
                let note = format!("{:.1} frames/s", 1e3 / ms);
                rows.push(row(format!("{what}: map"), "cpu".into(), ms, note));
            }
            Some(ctx) => {
                let gabor = GpuGabor::new(ctx.clone(), &model.features.gabor.kernels())?;
                let ms = try_median_ms(1, b.runs, || {
                    model
                        .confidence_with(&rgb, |g, w, h| gabor.filter(g, w, h))
                        .map(drop)
                })?;
                let mut note = format!("Gabor on the GPU; {:.1} frames/s", 1e3 / ms);
                if b.runs < runs {
                    note.push_str(&format!("; software adapter: {} runs", b.runs));
                }
                rows.push(row(format!("{what}: map"), b.backend.name(), ms, note));
            }
        }
    }
    Ok(rows)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::backend::cpu::CpuBackend;

    #[test]
    fn the_cpu_rows_time_the_bank_the_trees_and_the_map() {
        let cpu = BenchBackend {
            backend: Box::new(CpuBackend::new()),
            context: None,
            runs: 1,
        };
        let rows = run(&[cpu], 1).unwrap();
        let names: Vec<&str> = rows.iter().map(|r| r.name.as_str()).collect();
        assert_eq!(
            names,
            [
                "GBDT [10] 320×240: Gabor bank",
                "GBDT [10] 320×240: trees",
                "GBDT [10] 320×240: map"
            ]
        );
        assert!(rows.iter().all(|r| r.median_ms > 0.0 && r.backend == "cpu"));
    }
}
