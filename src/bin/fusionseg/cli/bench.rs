//! `fusionseg bench ops|models|fusion|train|e2e|all|matching`.

use clap::Subcommand;
use fusionseg::bench;
use fusionseg::bench::Options as BenchOptions;
use fusionseg::error::Result;

/// Arguments of `fusionseg bench`.
#[derive(clap::Args)]
pub struct Args {
    #[command(subcommand)]
    which: Which,
}

#[derive(Subcommand)]
enum Which {
    /// Single ops: conv2d 3×3, depthwise, pointwise, 5×5 stride 2.
    Ops(BenchOptions),
    /// Whole models: ToolNet-C, WNet-S, UNet-S, LNSeg-S, RTFNet18, CMX-B0, SAGate18; the GBDT map.
    Models(ModelsArgs),
    /// Particle likelihoods and filter steps.
    Fusion(BenchOptions),
    /// CPU training steps of the `train` jobs, extrapolated to whole runs, with peak memory.
    Train(TrainArgs),
    /// End-to-end frames per second: instrument tracking (the map read back, and on a GPU the
    /// fused one-submission frame), RGB–thermal detection, trip alignment.
    E2e(BenchOptions),
    /// Everything above and the matching row below.
    All(BenchOptions),
    /// SuperPoint on two 640×512 thermal frames + SuperGlue on their keypoints.
    Matching(BenchOptions),
}

/// Arguments of `bench train`.
#[derive(clap::Args, Clone, Debug)]
pub struct TrainArgs {
    #[command(flatten)]
    options: BenchOptions,
    /// Instead of timing, write each job's graph, configuration and shapes as JSON into this
    /// folder (the input of `benches/peer_torch_train.py`).
    #[arg(long)]
    describe: Option<std::path::PathBuf>,
}

/// Arguments of `bench models`.
#[derive(clap::Args, Clone, Debug)]
pub struct ModelsArgs {
    #[command(flatten)]
    options: BenchOptions,
    /// Instead of timing, write each case's graph, shapes and weights into this folder (the
    /// input of `benches/peer_torch_infer.py`).
    #[arg(long)]
    describe: Option<std::path::PathBuf>,
    /// Instead of timing whole models, time every node of each case's CPU plan and print the
    /// PROFILE slowest per case (`--runs` runs, medians; `--json` prints every node).
    #[arg(long, value_name = "PROFILE")]
    profile: Option<usize>,
    /// Only the cases whose name contains this text, ignoring case (e.g. `WNet-S`,
    /// `640×512 b1`, `GBDT`); every case without it.
    #[arg(long, value_name = "TEXT")]
    case: Option<String>,
}

/// Runs `fusionseg bench`.
pub fn run(args: Args) -> Result<()> {
    let (opts, rows) = match args.which {
        Which::Ops(o) => {
            let r = bench::ops::run(&o)?;
            (o, r)
        }
        Which::Models(ModelsArgs {
            describe: Some(dir),
            case,
            ..
        }) => {
            let (cases, _) = bench::models::matching(case.as_deref())?;
            return bench::models::describe_cases(&dir, &cases);
        }
        Which::Models(ModelsArgs {
            options: o,
            profile: Some(top),
            case,
            ..
        }) => {
            let (cases, _) = bench::models::matching(case.as_deref())?;
            if cases.is_empty() {
                return Err(fusionseg::error::Error::Invalid(
                    "--profile times the nodes of network plans; --case picks only the GBDT map"
                        .into(),
                ));
            }
            let mut profiles = Vec::new();
            for case in cases {
                profiles.push((case, bench::models::profile_case(&case, o.runs)?));
            }
            if o.json {
                let value: Vec<_> = profiles
                    .iter()
                    .map(
                        |(case, nodes)| serde_json::json!({ "case": case.label(), "nodes": nodes }),
                    )
                    .collect();
                println!(
                    "{}",
                    serde_json::to_string_pretty(&value).expect("profiles serialise")
                );
            } else {
                bench::models::print_profiles(&profiles, top);
            }
            return Ok(());
        }
        Which::Models(ModelsArgs {
            options: o, case, ..
        }) => {
            let r = bench::models::run_matching(&o, case.as_deref())?;
            (o, r)
        }
        Which::Fusion(o) => {
            let r = bench::fusion::run(&o)?;
            (o, r)
        }
        Which::Train(TrainArgs {
            describe: Some(dir),
            ..
        }) => return bench::train::describe_jobs(&dir),
        Which::Train(TrainArgs { options: o, .. }) => {
            let r = bench::train::run(&o)?;
            (o, r)
        }
        Which::E2e(o) => {
            let r = bench::e2e::run(&o)?;
            (o, r)
        }
        Which::All(o) => {
            let mut r = bench::ops::run(&o)?;
            r.extend(bench::models::run(&o)?);
            r.extend(bench::fusion::run(&o)?);
            r.extend(bench::e2e::run(&o)?);
            r.extend(bench::train::run(&o)?);
            r.extend(bench::matching::run(&o)?);
            (o, r)
        }
        Which::Matching(o) => {
            let r = bench::matching::run(&o)?;
            (o, r)
        }
    };
    bench::print_rows(&rows, opts.json);
    Ok(())
}
