//! `fusionseg train fcae|segmentor|wnet|dcgan`: the FCAE (seed 000 eq. (2)), ToolNet-C's
//! few-label segmentor with the extractor frozen (eq. (3)), the WNet family (seed 001 §4.2) and
//! the DCGAN (seed 000 eq. (1), `cli/dcgan.rs`). Each
//! writes a safetensors weight file, its loss curves (CSV + PNG) and, with `--checkpoint`, a
//! checkpoint after every epoch that `--resume` continues from.

use fusionseg::error::{Error, Result};
use fusionseg::nn::models::{ModelKind, OutputResolution};
use fusionseg::nn::weights::Precision;
use fusionseg::train::commands::{self, FcaeJob, JobOutput, JobReport, SegmentorJob, WnetJob};
use fusionseg::train::fit::FitIo;
use fusionseg::train::sources::Source;
use std::path::PathBuf;

/// Arguments of `fusionseg train`.
#[derive(clap::Args)]
pub struct Args {
    #[command(subcommand)]
    job: Job,
}

#[derive(clap::Subcommand)]
enum Job {
    /// Train the FCAE on unlabelled endoscope frames (ToolNet-C's extractor as encoder).
    Fcae(FcaeArgs),
    /// Train ToolNet-C's segmentor on few labelled frames, extractor from an FCAE, frozen.
    Segmentor(SegmentorArgs),
    /// Train a WNet-family model (or a UNet baseline) on maritime RGB–thermal trips.
    Wnet(WnetArgs),
    /// Train the GBDT baseline (RGB, HSV, Gabor features) on few labelled endoscope frames.
    Gbdt(super::gbdt::TrainArgs),
    /// Train ToolNet-H [14] on few labelled endoscope frames (multi-scale loss).
    #[command(name = "toolnet-h")]
    ToolnetH(super::toolnet_h::Args),
    /// Train the DCGAN (eq. (1)) on unlabelled endoscope frames (ToolNet-C's extractor as the
    /// discriminator's first layers).
    Dcgan(super::dcgan::Args),
}

/// Data source and outputs shared by every job.
#[derive(clap::Args, Clone)]
pub(super) struct Common {
    /// Read data from a directory written by `fusionseg synth …` (default: render in memory).
    #[arg(long)]
    data: Option<PathBuf>,
    /// Seed of the in-memory synthetic data set (when no --data).
    #[arg(long, default_value_t = 0)]
    data_seed: u64,
    /// Seed of initialisation, shuffling, augmentation and dropout.
    #[arg(long, default_value_t = 0)]
    pub(super) seed: u64,
    /// Output weight file (.safetensors).
    #[arg(long)]
    out: PathBuf,
    /// Store the weights as f16 (half the size).
    #[arg(long)]
    f16: bool,
    /// Loss-curve prefix: writes PREFIX.csv and PREFIX.png (default: beside --out).
    #[arg(long)]
    curves: Option<PathBuf>,
    /// Checkpoint written after every epoch.
    #[arg(long)]
    checkpoint: Option<PathBuf>,
    /// Continue from --checkpoint when it exists.
    #[arg(long, requires = "checkpoint")]
    resume: bool,
    /// Stop after this many epochs in this invocation (resume later with --resume).
    #[arg(long)]
    stop_after: Option<usize>,
    /// No progress bar.
    #[arg(long)]
    quiet: bool,
    /// Print the report as JSON.
    #[arg(long)]
    pub(super) json: bool,
}

#[derive(clap::Args)]
struct FcaeArgs {
    #[command(flatten)]
    common: Common,
    /// Unlabelled frames, spread evenly over video 1 (with `--data-seed`: its 1800 frames;
    /// more than that draws frames again, each time with its own augmentation).
    #[arg(long, default_value_t = 200)]
    frames: usize,
    /// Frame size WIDTHxHEIGHT.
    #[arg(long, default_value = "160x120", value_parser = parse_size)]
    size: (usize, usize),
    /// ToolNet-C extractor widths.
    #[arg(long, default_value = "16,32,64,128")]
    widths: String,
    /// Epochs (seed 000: 8 over 18 780 frames).
    #[arg(long, default_value_t = 4)]
    epochs: usize,
    /// Mini-batch size (seed 000: 16).
    #[arg(long, default_value_t = 16)]
    batch: usize,
    /// Learning rate (seed 000: 0.0005).
    #[arg(long, default_value_t = 5e-4)]
    lr: f32,
}

#[derive(clap::Args)]
struct SegmentorArgs {
    #[command(flatten)]
    common: Common,
    /// Feature-learning weights, from `fusionseg train fcae` or `fusionseg train dcgan`, or a
    /// trained ToolNet-C whose 𝔽 to reuse (the frozen extractor and its widths; the file's
    /// metadata says which).
    #[arg(long, visible_alias = "dcgan")]
    fcae: PathBuf,
    /// Labelled training frames (seed 000: 30).
    #[arg(long, default_value_t = 30)]
    train_frames: usize,
    /// Labelled validation frames (seed 000: 20).
    #[arg(long, default_value_t = 20)]
    val_frames: usize,
    /// Held-out frames scored after training.
    #[arg(long, default_value_t = 0)]
    test_frames: usize,
    /// Frame size WIDTHxHEIGHT.
    #[arg(long, default_value = "160x120", value_parser = parse_size)]
    size: (usize, usize),
    /// Epochs (seed 000: 50).
    #[arg(long, default_value_t = 50)]
    epochs: usize,
    /// Learning rate (seed 000: 0.001).
    #[arg(long, default_value_t = 1e-3)]
    lr: f32,
}

#[derive(clap::Args)]
struct WnetArgs {
    #[command(flatten)]
    common: Common,
    /// Model: any seed-001 architecture of `fusionseg models` (UNet, LNSeg and WNet families,
    /// RTFNet18, CMX, SA-Gate, the WNet crossovers).
    #[arg(long, default_value = "wnet-s")]
    model: String,
    /// Channel widths (default: the model's).
    #[arg(long)]
    widths: Option<String>,
    /// Thermal-frame size WIDTHxHEIGHT.
    #[arg(long, default_value = "160x128", value_parser = parse_size)]
    size: (usize, usize),
    /// Trips for training + validation (split by whole trips, ~25 % validation).
    #[arg(long, default_value_t = 4)]
    trips: usize,
    /// Extra held-out trips scored after training.
    #[arg(long, default_value_t = 0)]
    test_trips: usize,
    /// Frames per trip.
    #[arg(long, default_value_t = 10)]
    frames: usize,
    /// Epochs (seed 001: 60; the ×0.1 milestones scale with it).
    #[arg(long, default_value_t = 12)]
    epochs: usize,
    /// Mini-batch size (seed 001: 4).
    #[arg(long, default_value_t = 4)]
    batch: usize,
    /// Learning rate (seed 001: 5e-4).
    #[arg(long, default_value_t = 5e-4)]
    lr: f32,
    /// Probability of blanking a training sample's RGB (modality dropout), so a fusion model
    /// also learns to segment from thermal alone; 0 is the seed's recipe.
    #[arg(long, default_value_t = 0.0)]
    modality_dropout: f32,
    /// Probability of veiling a training sample's RGB with drawn fog, sun glare or night, so a
    /// fusion model learns to fall back on thermal where RGB is blind; 0 is the seed's recipe.
    #[arg(long, default_value_t = 0.0)]
    rgb_weather: f32,
    /// WNet-S / WNet-NS / WNet-S-DP: keep the decoder's last upsampling block, so the logit is
    /// at the input's resolution as in UNet-S (the seed omits it; docs/models.md). Written to
    /// the weight file's metadata, so `infer`, `detect` and the demo build the same graph.
    #[arg(long)]
    full_resolution: bool,
    /// A trained thermal UNet-S weight file to start the thermal encoder and the decoder from
    /// (WNet-S; its third unit per level starts as the identity); random when absent, the
    /// seed's recipe.
    #[arg(long)]
    init_thermal: Option<PathBuf>,
}

pub(super) fn parse_size(s: &str) -> std::result::Result<(usize, usize), String> {
    let (w, h) = s
        .split_once(['x', 'X'])
        .ok_or_else(|| format!("size '{s}' is not WIDTHxHEIGHT"))?;
    let p = |v: &str| {
        v.trim()
            .parse::<usize>()
            .map_err(|_| format!("bad size '{s}'"))
    };
    let (w, h) = (p(w)?, p(h)?);
    if w == 0 || h == 0 || w.saturating_mul(h) > MAX_TRAIN_PIXELS {
        return Err(format!(
            "{w}×{h}: both sides must be ≥ 1 and the frame at most {MAX_TRAIN_PIXELS} pixels \
             (2048×2048)"
        ));
    }
    Ok((w, h))
}

/// Largest training frame (`--size`), in pixels: every frame of the set is held in memory.
const MAX_TRAIN_PIXELS: usize = 1 << 22;

pub(super) fn parse_widths(s: &str) -> Result<Vec<usize>> {
    fusionseg::nn::weights::parse_widths(s).map_err(|e| Error::Invalid(format!("--widths: {e}")))
}

pub(super) fn output(c: &Common) -> (Source, JobOutput) {
    let source = match &c.data {
        Some(d) => Source::Dir(d.clone()),
        None => Source::Synth { seed: c.data_seed },
    };
    let o = JobOutput {
        out: c.out.clone(),
        precision: if c.f16 {
            Precision::F16
        } else {
            Precision::F32
        },
        curves: c.curves.clone(),
        io: FitIo {
            checkpoint: c.checkpoint.clone(),
            resume: c.resume,
            stop_after: c.stop_after,
            progress: !c.quiet,
        },
        command: std::env::args().collect::<Vec<_>>().join(" "),
    };
    (source, o)
}

fn print(report: &JobReport, json: bool) -> Result<()> {
    if json {
        let s = serde_json::to_string_pretty(report).map_err(|e| Error::Invalid(e.to_string()))?;
        println!("{s}");
    } else {
        // GBDT reports no training loss (NaN): say nothing rather than "NaN".
        let loss = if report.final_train_loss.is_finite() {
            format!("; final train loss {:.5}", report.final_train_loss)
        } else {
            String::new()
        };
        println!(
            "{}: {} epochs in {:.1} s; best epoch {} (score {:.4}){loss}",
            report.task, report.epochs, report.seconds, report.best_epoch, report.best_score,
        );
        if let Some(t) = &report.test {
            println!("test: {t}");
        }
        for f in &report.files {
            println!("wrote {}", f.display());
        }
    }
    Ok(())
}

/// Runs `fusionseg train`.
pub fn run(args: Args) -> Result<()> {
    let (report, json) = match args.job {
        Job::Fcae(a) => {
            let (source, o) = output(&a.common);
            let job = FcaeJob {
                source,
                frames: a.frames,
                size: a.size,
                widths: parse_widths(&a.widths)?,
                epochs: a.epochs,
                batch: a.batch,
                lr: a.lr,
                seed: a.common.seed,
            };
            (commands::run_fcae(&job, &o)?, a.common.json)
        }
        Job::Segmentor(a) => {
            let (source, o) = output(&a.common);
            let job = SegmentorJob {
                source,
                fcae: a.fcae,
                train_frames: a.train_frames,
                val_frames: a.val_frames,
                test_frames: a.test_frames,
                size: a.size,
                epochs: a.epochs,
                lr: a.lr,
                seed: a.common.seed,
            };
            (commands::run_segmentor(&job, &o)?, a.common.json)
        }
        Job::Wnet(a) => {
            let (source, o) = output(&a.common);
            let job = WnetJob {
                source,
                model: ModelKind::parse(&a.model)?,
                widths: a.widths.as_deref().map(parse_widths).transpose()?,
                size: a.size,
                trips: a.trips,
                test_trips: a.test_trips,
                frames: a.frames,
                epochs: a.epochs,
                batch: a.batch,
                lr: a.lr,
                modality_dropout: a.modality_dropout,
                rgb_weather: a.rgb_weather,
                output_resolution: if a.full_resolution {
                    OutputResolution::Full
                } else {
                    OutputResolution::Half
                },
                init_thermal: a.init_thermal.clone(),
                seed: a.common.seed,
            };
            (commands::run_wnet(&job, &o)?, a.common.json)
        }
        Job::Gbdt(a) => super::gbdt::train(a)?,
        Job::ToolnetH(a) => super::toolnet_h::train(a)?,
        Job::Dcgan(a) => super::dcgan::train(a)?,
    };
    print(&report, json)
}
