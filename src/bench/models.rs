//! `fusionseg bench models`: whole-model inference timings.
//!
//! Cases: ToolNet-C at 320×240 and WNet-S, UNet-S, LNSeg-S at 640×512, each at batch 1 and 8,
//! then the ResNet baseline RTFNet18 and SAGate18 at 640×512, batch 1, on every requested backend. Each case compiles one plan (seeded random weights and inputs,
//! default widths), then reports the median of `--runs` timed runs after one warm-up; GFLOP/s
//! counts 2 FLOPs per convolution multiply-accumulate ([`crate::nn::Graph::flops`]). Peers on
//! the same graphs and weights: `benches/peer_onnxruntime.py` and `benches/peer_torch_infer.py`
//! (`--engine-json` takes this command's `--json` output and prints the ratios).
//!
//! On a software adapter (lavapipe: device type `Cpu`) the GPU rows use at most 3 timed runs
//! so the table finishes in minutes; the note says so.

use super::{BenchBackend, Row};
use crate::backend::cpu::{CpuPlan, NodeProfile};
use crate::backend::Backend;
use crate::error::{Error, Result};
use crate::nn::models::{ModelConfig, ModelKind};
use crate::tensor::Tensor;

use super::Options;

/// One benchmark case: a model at a size and batch.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Case {
    /// The architecture.
    pub kind: ModelKind,
    /// Input height.
    pub height: usize,
    /// Input width.
    pub width: usize,
    /// Batch size.
    pub batch: usize,
}

impl Case {
    /// The table label, e.g. `WNet-S 640×512 b8`.
    pub fn label(&self) -> String {
        format!(
            "{} {}×{} b{}",
            self.kind.display_name(),
            self.width,
            self.height,
            self.batch
        )
    }
}

/// The cases `bench models` runs, in table order.
pub fn cases() -> Vec<Case> {
    let sized = [
        (ModelKind::ToolNetC, 240, 320),
        (ModelKind::WNetS, 512, 640),
        (ModelKind::UNetS, 512, 640),
        (ModelKind::LNSegS, 512, 640),
    ];
    let mut out = Vec::new();
    for (kind, height, width) in sized {
        for batch in [1, 8] {
            out.push(Case {
                kind,
                height,
                width,
                batch,
            });
        }
    }
    // Seed 001 Table 5.1's ResNet and transformer baselines: batch 1 (the table's
    // single-sample timing).
    for kind in [ModelKind::RTFNet18, ModelKind::CmxB0] {
        out.push(Case {
            kind,
            height: 512,
            width: 640,
            batch: 1,
        });
    }
    // SAGate18 (seed 001 §4.1.6), batch 1; its plan runs both outputs, as the reference's
    // eval-mode forward computes the auxiliary head too.
    out.push(Case {
        kind: ModelKind::SAGate18,
        height: 512,
        width: 640,
        batch: 1,
    });
    out
}

/// The seeded random inputs of `case`, one per graph input.
fn case_inputs(case: &Case) -> Vec<Tensor> {
    case.kind
        .input_channels()
        .iter()
        .enumerate()
        .map(|(i, &c)| {
            Tensor::random(
                [case.batch, c, case.height, case.width],
                100 + i as u64,
                0.0,
                case.kind.input_max(),
            )
        })
        .collect()
}

/// Times one case on `backend`, with `runs` timed runs.
pub fn time_case(backend: &dyn Backend, case: &Case, runs: usize) -> Result<Row> {
    let graph = case.kind.build(&ModelConfig::seeded(1))?;
    let inputs = case_inputs(case);
    let shapes: Vec<_> = inputs.iter().map(Tensor::shape).collect();
    let flops = graph.flops(&shapes)?;
    let mut plan = backend.compile(&graph, &shapes)?;
    let refs: Vec<&Tensor> = inputs.iter().collect();
    let ms = super::try_median_ms(1, runs, || plan.run(&refs).map(drop))?;
    Ok(Row {
        group: "models".into(),
        name: case.label(),
        backend: backend.name(),
        median_ms: ms,
        gflops: Some(flops as f64 / 1e9 / (ms / 1e3)),
        note: format!("{:.2} GFLOP", flops as f64 / 1e9),
    })
}

/// Where the time of `case` goes on the CPU backend: every executed node of its plan with its
/// median milliseconds over `runs` runs ([`CpuPlan::profile`]), in execution order.
pub fn profile_case(case: &Case, runs: usize) -> Result<Vec<NodeProfile>> {
    let graph = case.kind.build(&ModelConfig::seeded(1))?;
    let inputs = case_inputs(case);
    let shapes: Vec<_> = inputs.iter().map(Tensor::shape).collect();
    let mut plan = CpuPlan::new(&graph, &shapes)?;
    plan.profile(&inputs.iter().collect::<Vec<_>>(), runs)
}

/// Prints, for each case, its `top` slowest nodes with their share of the summed node times.
pub fn print_profiles(profiles: &[(Case, Vec<NodeProfile>)], top: usize) {
    for (case, nodes) in profiles {
        let total: f64 = nodes.iter().map(|n| n.ms).sum();
        println!(
            "{} — {} nodes, {total:.3} ms summed",
            case.label(),
            nodes.len()
        );
        println!(
            "  {:>8}  {:>6}  {:<36} {:<18} op",
            "ms", "share", "node", "shape"
        );
        let mut order: Vec<&NodeProfile> = nodes.iter().collect();
        order.sort_by(|a, b| b.ms.total_cmp(&a.ms));
        for n in order.into_iter().take(top) {
            let shape = format!("{:?}", n.shape);
            println!(
                "  {:>8.3}  {:>5.1}%  {:<36} {:<18} {}",
                n.ms,
                100.0 * n.ms / total,
                n.name,
                shape,
                n.op
            );
        }
    }
}

/// Writes, for each of `cases` (the table's: [`cases`]), `<k>.json` into `dir` (the case's label, graph structure
/// ([`crate::nn::Graph::describe`]), input shapes and value range) and, once per model,
/// `<model>.safetensors` (the seeded weights the case runs): what the PyTorch inference peer
/// (`benches/peer_torch_infer.py`) needs to time the same networks on the same weights.
pub fn describe_cases(dir: &std::path::Path, cases: &[Case]) -> Result<()> {
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    for (k, case) in cases.iter().enumerate() {
        let graph = case.kind.build(&ModelConfig::seeded(1))?;
        let weights = format!("{}.safetensors", case.kind.name());
        let shapes: Vec<[usize; 4]> = case
            .kind
            .input_channels()
            .iter()
            .map(|&c| [case.batch, c, case.height, case.width])
            .collect();
        let value = serde_json::json!({
            "name": case.label(),
            "graph": graph.describe(),
            "weights": weights,
            "input_shapes": shapes,
            "input_max": case.kind.input_max(),
        });
        let path = dir.join(format!("{k}.json"));
        let text = serde_json::to_string_pretty(&value).expect("case description serialises");
        crate::io::write_atomic(&path, text.as_bytes())?;
        let weights = dir.join(weights);
        if !weights.exists() {
            crate::nn::weights::save(
                &graph,
                &weights,
                &Default::default(),
                crate::nn::weights::Precision::F32,
            )?;
        }
    }
    Ok(())
}

/// The GBDT map's rows' name ([`super::gbdt`]), for [`matching`].
pub(super) const GBDT_NAME: &str = "GBDT [10]";

/// The cases whose label contains `only` (ignoring case), and whether the GBDT rows do; all of
/// them without a filter. A filter that matches nothing is an error listing the cases.
pub fn matching(only: Option<&str>) -> Result<(Vec<Case>, bool)> {
    let Some(only) = only else {
        return Ok((cases(), true));
    };
    let want = only.to_lowercase();
    let hit = |label: &str| label.to_lowercase().contains(&want);
    let picked: Vec<Case> = cases().into_iter().filter(|c| hit(&c.label())).collect();
    let gbdt = hit(GBDT_NAME);
    if picked.is_empty() && !gbdt {
        let names: Vec<String> = cases().iter().map(Case::label).collect();
        return Err(Error::Invalid(format!(
            "--case '{only}' matches no case; the cases are {}, and {GBDT_NAME}",
            names.join(", ")
        )));
    }
    Ok((picked, gbdt))
}

/// Runs the `models` benchmarks and returns their rows (the GBDT map's last, [`super::gbdt`]).
pub fn run(opts: &Options) -> Result<Vec<Row>> {
    run_matching(opts, None)
}

/// [`run`] for the cases [`matching`] `only`.
pub fn run_matching(opts: &Options, only: Option<&str>) -> Result<Vec<Row>> {
    let (picked, gbdt) = matching(only)?;
    let available = super::backends(opts, "bench models")?;
    let mut rows = Vec::new();
    for case in picked {
        for BenchBackend { backend, runs, .. } in &available {
            let mut row = match time_case(backend.as_ref(), &case, *runs) {
                Ok(row) => row,
                // A case too large for this device (e.g. lavapipe's 128 MiB storage binding
                // limit at batch 8) is reported and skipped; the rest of the table still runs.
                Err(e @ Error::Gpu(_)) => {
                    eprintln!(
                        "bench models: {} skipped on {}: {e}",
                        case.label(),
                        backend.name()
                    );
                    continue;
                }
                Err(e) => return Err(e),
            };
            if *runs < opts.runs {
                row.note
                    .push_str(&format!("; software adapter: {runs} runs"));
            }
            rows.push(row);
        }
    }
    if gbdt {
        rows.extend(super::gbdt::run(&available, opts.runs)?);
    }
    Ok(rows)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cases_cover_the_issue_table() {
        let c = cases();
        assert_eq!(c.len(), 11);
        assert!(c.iter().any(|k| k.kind == ModelKind::CmxB0 && k.batch == 1));
        assert!(c.contains(&Case {
            kind: ModelKind::SAGate18,
            height: 512,
            width: 640,
            batch: 1
        }));
        assert!(c.contains(&Case {
            kind: ModelKind::ToolNetC,
            height: 240,
            width: 320,
            batch: 8
        }));
    }

    #[test]
    fn a_case_filter_picks_by_label_ignoring_case() {
        let (picked, gbdt) = matching(Some("wnet-s 640×512 B1")).unwrap();
        assert_eq!(picked.len(), 1);
        assert_eq!(picked[0].label(), "WNet-S 640×512 b1");
        assert!(!gbdt);
        let (picked, gbdt) = matching(Some("gbdt")).unwrap();
        assert!(picked.is_empty() && gbdt);
        let (picked, gbdt) = matching(None).unwrap();
        assert_eq!((picked.len(), gbdt), (cases().len(), true));
        let e = matching(Some("resnet")).unwrap_err().to_string();
        assert!(
            e.contains("--case 'resnet' matches no case") && e.contains("LNSeg-S 640×512 b8"),
            "{e}"
        );
    }

    #[test]
    fn described_cases_carry_graph_shapes_and_loadable_weights() {
        let dir = std::env::temp_dir().join(format!("fusionseg-describe-{}", std::process::id()));
        let case = Case {
            kind: ModelKind::LNSegS,
            height: 32,
            width: 48,
            batch: 2,
        };
        describe_cases(&dir, &[case, Case { batch: 1, ..case }]).unwrap();
        let text = std::fs::read_to_string(dir.join("1.json")).unwrap();
        let v: serde_json::Value = serde_json::from_str(&text).unwrap();
        assert_eq!(v["name"], "LNSeg-S 48×32 b1");
        assert_eq!(v["input_shapes"], serde_json::json!([[1, 1, 32, 48]]));
        let graph = ModelKind::LNSegS.build(&ModelConfig::seeded(1)).unwrap();
        let nodes = v["graph"]["nodes"].as_array().unwrap();
        assert_eq!(nodes.len(), graph.nodes.len());
        // The weights load into a differently seeded graph and give back the seeded values.
        let mut other = ModelKind::LNSegS.build(&ModelConfig::seeded(2)).unwrap();
        crate::nn::weights::load(&mut other, dir.join("lnseg-s.safetensors")).unwrap();
        let params = crate::nn::weights::named_tensors;
        assert_eq!(params(&other), params(&graph));
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_small_case_times_on_the_cpu() {
        let case = Case {
            kind: ModelKind::LNSegS,
            height: 32,
            width: 48,
            batch: 2,
        };
        let row = time_case(&crate::backend::cpu::CpuBackend::new(), &case, 1).unwrap();
        assert!(row.median_ms > 0.0 && row.gflops.unwrap() > 0.0);
        assert!(row.name.contains("LNSeg-S 48×32 b2"), "{}", row.name);
    }
}
