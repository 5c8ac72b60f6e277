//! `fusionseg eval coco|seg`: COCO bbox AP and segmentation metrics.

use clap::Subcommand;
use fusionseg::error::{Error, Result};
use fusionseg::metrics::coco::{read_detections, AreaRanges, CocoGroundTruth};
use fusionseg::metrics::seg_files::load_pairs;
use fusionseg::metrics::segmentation::SegImage;
use fusionseg::metrics::sweep::{default_thresholds, sweep};
use fusionseg::metrics::{evaluate_bbox, Protocol};
use std::path::PathBuf;

/// Arguments of `fusionseg eval`.
#[derive(clap::Args)]
pub struct Args {
    #[command(subcommand)]
    which: Which,
}

#[derive(Subcommand)]
enum Which {
    /// COCO bbox AP (pycocotools-exact) plus TP/FP/FN, P/R/F1 at IoU 0.5 per size class.
    Coco(CocoArgs),
    /// Per-image segmentation metrics averaged over a folder (seed 000 or seed 001).
    Seg(SegArgs),
}

#[derive(clap::Args)]
struct CocoArgs {
    /// Ground-truth COCO JSON.
    #[arg(long)]
    gt: PathBuf,
    /// Detections (COCO results JSON array).
    #[arg(long)]
    dt: PathBuf,
    /// Size classes: COCO's or the thesis' (valid ≥ 1.75², small < 8², medium < 20²).
    #[arg(long, value_enum, default_value = "coco")]
    area_ranges: AreaRanges,
    /// Print JSON instead of a table.
    #[arg(long)]
    json: bool,
}

#[derive(clap::Args)]
struct SegArgs {
    /// Folder of predictions (.npy confidence or PNG).
    #[arg(long)]
    pred: PathBuf,
    /// Folder of ground-truth masks (PNG or .npy).
    #[arg(long)]
    gt: PathBuf,
    /// Binarisation threshold (default: 0.7 for seed000, 0.5 for seed001).
    #[arg(long, conflicts_with = "sweep")]
    threshold: Option<f32>,
    /// Sweep thresholds 0.02…0.98 and choose the one with the highest mean IoU; writes
    /// `sweep.csv` and `sweep.png` into --out.
    #[arg(long)]
    sweep: bool,
    /// Folder for the sweep CSV and PNG.
    #[arg(long, default_value = ".")]
    out: PathBuf,
    /// Metric set.
    #[arg(long, value_enum, default_value = "seed001")]
    protocol: Protocol,
    /// Print JSON instead of a table.
    #[arg(long)]
    json: bool,
}

/// Runs `fusionseg eval`.
pub fn run(args: Args) -> Result<()> {
    match args.which {
        Which::Coco(a) => run_coco(a),
        Which::Seg(a) => run_seg(a),
    }
}

fn run_coco(a: CocoArgs) -> Result<()> {
    let gt = CocoGroundTruth::read(&a.gt)?;
    let dets = read_detections(&a.dt, &gt)?;
    let s = evaluate_bbox(&gt, &dets, a.area_ranges);
    if a.json {
        let text = serde_json::to_string_pretty(&s)
            .map_err(|e| Error::Invalid(format!("serialising the summary: {e}")))?;
        println!("{text}");
    } else {
        print!("{}", s.to_text());
    }
    Ok(())
}

fn run_seg(a: SegArgs) -> Result<()> {
    let pairs = load_pairs(&a.pred, &a.gt)?;
    let images: Vec<SegImage<'_>> = pairs
        .iter()
        .map(|p| SegImage {
            confidence: &p.confidence,
            ground_truth: &p.ground_truth,
            width: p.width,
            height: p.height,
        })
        .collect();
    let names: Vec<String> = pairs.iter().map(|p| p.name.clone()).collect();
    let thresholds = if a.sweep {
        default_thresholds()
    } else {
        let t = a.threshold.unwrap_or(a.protocol.default_threshold());
        if !(0.0..=1.0).contains(&t) {
            return Err(Error::Invalid(format!("--threshold {t} is outside [0, 1]")));
        }
        vec![t]
    };
    let r = sweep(&images, &names, &thresholds, a.protocol)?;
    if a.sweep {
        r.write_csv(&a.out.join("sweep.csv"))?;
        fusionseg::metrics::plot::write_sweep_png(&r, &a.out.join("sweep.png"))?;
    }
    if a.json {
        #[derive(serde::Serialize)]
        struct Out<'a> {
            protocol: Protocol,
            images: usize,
            threshold: f32,
            metrics: std::collections::BTreeMap<&'a str, f64>,
            sweep: Option<&'a fusionseg::metrics::sweep::SweepResult>,
        }
        let metrics = r
            .metrics
            .iter()
            .map(String::as_str)
            .zip(r.best_means().iter().copied())
            .collect();
        let out = Out {
            protocol: a.protocol,
            images: r.images,
            threshold: r.best_threshold(),
            metrics,
            sweep: a.sweep.then_some(&r),
        };
        let text = serde_json::to_string_pretty(&out)
            .map_err(|e| Error::Invalid(format!("serialising the result: {e}")))?;
        println!("{text}");
    } else {
        println!(
            "{} images, protocol {:?}, threshold {:.2}{}",
            r.images,
            a.protocol,
            r.best_threshold(),
            if a.sweep { " (max mean IoU)" } else { "" }
        );
        for (n, v) in r.metrics.iter().zip(r.best_means()) {
            println!("  m{n:<10} {:>7.2} %", 100.0 * v);
        }
        if a.sweep {
            println!(
                "sweep written to {} and {}",
                a.out.join("sweep.csv").display(),
                a.out.join("sweep.png").display()
            );
        }
    }
    Ok(())
}
