//! `fusionseg bench train`: the CPU trainer's step times for the jobs of `fusionseg train`
//! (the ToolNet-C segmentor, the FCAE, UNet-S and WNet-S), extrapolated to whole runs and set
//! against the training budgets on a 2-core machine (segmentor on 30 frames ≤ 5 min, FCAE ≤
//! 30 min, the seed-001 models ≤ 60 min), with the peak resident memory of each job.
//!
//! A step is one mini-batch through [`crate::train::fit::fit`] itself (augmentation, training
//! forward, loss, backward, optimiser, max-norm), timed over a one-epoch fit on random data of
//! the job's shapes; a validation pass is [`crate::train::fit::evaluate`] on one sample. The
//! full-run estimate multiplies them by the step and validation counts of the configuration
//! named in the row (the seed's epochs, or those of the default weights' commands in
//! docs/training.md).

use super::{try_median_ms, Row};
use crate::error::Result;
use crate::nn::graph::Graph;
use crate::nn::models::{ModelConfig, ModelKind, OutputResolution};
use crate::tensor::Tensor;
use crate::train::data::{Dataset, Sample};
use crate::train::fit::{evaluate, fit, FitConfig, FitIo};
use crate::train::{fcae, toolnet, wnet};
use rand::{Rng, SeedableRng};

/// Steps timed per measurement.
const STEPS: usize = 3;

/// One training job to time and the run it extrapolates to.
struct Job {
    name: String,
    graph: Graph,
    config: FitConfig,
    /// One sample's inputs and target.
    sample: fn(&mut rand::rngs::StdRng) -> (Vec<Tensor>, Tensor),
    /// The target is a mask (else an image to reconstruct).
    target_is_mask: bool,
    /// Steps of the full run.
    run_steps: usize,
    /// Validation samples evaluated over the full run.
    run_val_samples: usize,
    /// What the full run is.
    run: &'static str,
    /// Budget in minutes.
    budget_min: f64,
}

fn uniform(rng: &mut rand::rngs::StdRng, shape: [usize; 4], scale: f32) -> Tensor {
    let n = shape.iter().product();
    let data = (0..n).map(|_| rng.random_range(0.0..scale)).collect();
    Tensor::new(shape, data).expect("shape and data agree")
}

fn mask(rng: &mut rand::rngs::StdRng, shape: [usize; 4]) -> Tensor {
    let n = shape.iter().product();
    let data = (0..n)
        .map(|_| (rng.random_range(0.0..1.0f32) < 0.1) as u8 as f32)
        .collect();
    Tensor::new(shape, data).expect("shape and data agree")
}

fn frame_320(rng: &mut rand::rngs::StdRng) -> (Vec<Tensor>, Tensor) {
    let f = uniform(rng, [1, 3, 240, 320], 255.0);
    (vec![f.clone()], f)
}

fn labelled_320(rng: &mut rand::rngs::StdRng) -> (Vec<Tensor>, Tensor) {
    (
        vec![uniform(rng, [1, 3, 240, 320], 255.0)],
        mask(rng, [1, 1, 240, 320]),
    )
}

fn pair_160(rng: &mut rand::rngs::StdRng) -> (Vec<Tensor>, Tensor) {
    (
        vec![
            uniform(rng, [1, 1, 128, 160], 1.0),
            uniform(rng, [1, 3, 128, 160], 1.0),
        ],
        mask(rng, [1, 1, 128, 160]),
    )
}

fn thermal_160(rng: &mut rand::rngs::StdRng) -> (Vec<Tensor>, Tensor) {
    (
        vec![uniform(rng, [1, 1, 128, 160], 1.0)],
        mask(rng, [1, 1, 128, 160]),
    )
}

/// Resets the process's peak resident set (Linux `clear_refs` 5) so the next [`peak_rss_mib`]
/// reads the peak of what runs in between; false where the platform cannot.
fn reset_peak_rss() -> bool {
    std::fs::write("/proc/self/clear_refs", "5").is_ok()
}

/// Peak resident set (`VmHWM`) since the last reset, in MiB, where the platform reports it.
fn peak_rss_mib() -> Option<f64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kib: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib / 1024.0)
}

fn jobs() -> Result<Vec<Job>> {
    let small = ModelConfig {
        widths: Some(vec![16, 32, 64, 128]),
        seed: 0,
    };
    let toolnet_graph = ModelKind::ToolNetC.build(&small)?;
    let fcae_graph = fcae::build(&toolnet_graph, 0)?;
    // The shipped WNet-S keeps its last decoder block (`train wnet --full-resolution`).
    let wnet_graph =
        ModelKind::WNetS.build_with_output(&ModelConfig::seeded(0), OutputResolution::Full)?;
    // The default weights' recipe (docs/training.md): 84 trips × 4 pairs, 63 trips for
    // training and 21 for validation.
    let (wnet_train, wnet_val) = (252usize, 84usize);
    Ok(vec![
        Job {
            name: "segmentor step 320×240 b1 (𝔽 frozen)".into(),
            graph: toolnet_graph,
            config: toolnet::segmentor_config(1, 1e-3, 0),
            sample: labelled_320,
            target_is_mask: true,
            run_steps: 30 * 50,
            run_val_samples: 20 * 50,
            run: "30 frames × 50 epochs, 20 val",
            budget_min: 5.0,
        },
        Job {
            name: "FCAE step 320×240 b8".into(),
            graph: fcae_graph,
            config: toolnet::fcae_config(1, 8, 2e-3, 0),
            sample: frame_320,
            target_is_mask: false,
            run_steps: 3200usize.div_ceil(8) * 8,
            run_val_samples: 0,
            run: "3200 frames × 8 epochs (as b8 steps; the recipe's are b16)",
            budget_min: 30.0,
        },
        Job {
            name: "UNet-S step 160×128 b4".into(),
            graph: ModelKind::UNetS.build(&ModelConfig::seeded(0))?,
            config: wnet::config(ModelKind::UNetS, 1, 4, 2e-3, vec![], 0),
            sample: thermal_160,
            target_is_mask: true,
            run_steps: wnet_train.div_ceil(4) * 20,
            run_val_samples: wnet_val * 20,
            run: "252 frames × 20 epochs, 84 val",
            budget_min: 60.0,
        },
        Job {
            name: "WNet-S step 160×128 b4".into(),
            graph: wnet_graph,
            config: wnet::config(ModelKind::WNetS, 1, 4, 2e-3, vec![], 0),
            sample: pair_160,
            target_is_mask: true,
            run_steps: wnet_train.div_ceil(4) * 10,
            run_val_samples: wnet_val * 10,
            run: "252 pairs × 10 epochs after a 10-epoch UNet-S, 84 val",
            budget_min: 60.0,
        },
    ])
}

/// Writes, per training job, `<n>.json` into `dir`: the job's name, graph structure
/// ([`Graph::describe`]), fit configuration (loss, optimiser, learning rate, frozen modules,
/// max-norm), and one sample's input and target shapes — what the PyTorch training peer
/// (`benches/peer_torch_train.py`) needs to time the same steps.
pub fn describe_jobs(dir: &std::path::Path) -> Result<()> {
    std::fs::create_dir_all(dir).map_err(|e| crate::error::Error::io(dir, e))?;
    for (k, job) in jobs()?.into_iter().enumerate() {
        let mut rng = rand::rngs::StdRng::seed_from_u64(7);
        let (inputs, target) = (job.sample)(&mut rng);
        let value = serde_json::json!({
            "name": job.name,
            "graph": job.graph.describe(),
            "config": job.config,
            "input_shapes": inputs.iter().map(|t| t.shape()).collect::<Vec<_>>(),
            "target_shape": target.shape(),
            "target_is_mask": job.target_is_mask,
        });
        let path = dir.join(format!("{k}.json"));
        let text = serde_json::to_string_pretty(&value).expect("job description serialises");
        crate::io::write_atomic(&path, text.as_bytes())?;
    }
    Ok(())
}

/// Runs the `train` benchmarks (always on the CPU: the trainer is CPU-only).
pub fn run(opts: &super::Options) -> Result<Vec<Row>> {
    let runs = opts.runs.clamp(1, 3);
    let threads = rayon::current_num_threads();
    let mut rows = Vec::new();
    for job in jobs()? {
        let mut rng = rand::rngs::StdRng::seed_from_u64(7);
        let samples: Vec<Sample> = (0..STEPS * job.config.batch_size)
            .map(|i| {
                let (inputs, target) = (job.sample)(&mut rng);
                Sample {
                    inputs,
                    target,
                    group: i,
                }
            })
            .collect();
        let one = Dataset::new(&job.name, samples[..1].to_vec(), job.target_is_mask)?;
        let data = Dataset::new(&job.name, samples, job.target_is_mask)?;
        let io = FitIo::default();
        let reset = reset_peak_rss();
        let total_ms = try_median_ms(0, runs, || {
            fit(job.graph.clone(), &data, None, &job.config, &io).map(|_| ())
        })?;
        let peak = peak_rss_mib().filter(|_| reset);
        let step_ms = total_ms / STEPS as f64;
        let val_ms = if job.run_val_samples > 0 {
            let mut g = job.graph.clone();
            try_median_ms(1, runs, || {
                evaluate(&mut g, &one, &job.config.objective, 1).map(|_| ())
            })?
        } else {
            0.0
        };
        let run_min =
            (job.run_steps as f64 * step_ms + job.run_val_samples as f64 * val_ms) / 60_000.0;
        rows.push(Row {
            group: "train".into(),
            name: job.name,
            backend: format!("cpu ({threads} threads)"),
            median_ms: step_ms,
            gflops: None,
            note: format!(
                "{}: ≈ {run_min:.1} min (budget {} min{}); peak RSS {}",
                job.run,
                job.budget_min,
                if run_min <= job.budget_min {
                    ""
                } else {
                    ", over"
                },
                peak.map_or("n/a".into(), |m| format!("{m:.0} MiB"))
            ),
        });
    }
    Ok(rows)
}
