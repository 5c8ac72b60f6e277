//! `fusionseg synth endoscope|maritime`: deterministic synthetic data sets with ground truth.

use clap::Subcommand;
use fusionseg::error::{Error, Result};
use fusionseg::synth::endoscope::{KnobOverrides, OcclusionSpells};
use fusionseg::synth::{write_endoscope_dataset, Difficulty, MaritimeConfig, MaritimeGenerator};
use indicatif::{ProgressBar, ProgressStyle};
use std::path::PathBuf;

/// Arguments of `fusionseg synth`.
#[derive(clap::Args)]
pub struct Args {
    #[command(subcommand)]
    which: Which,
}

#[derive(Subcommand)]
enum Which {
    /// Endoscope sequences (seed 000 §VI.B): unlabelled video, 50 labelled frames, test video.
    Endoscope(EndoscopeArgs),
    /// Maritime RGB–thermal trips (seed 001 §3): calib.json, trip_000/…, gt_*.json.
    Maritime(MaritimeArgs),
}

#[derive(clap::Args)]
struct MaritimeArgs {
    /// Seed: the same seed gives the same data set.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Number of trips.
    #[arg(long, default_value_t = 2)]
    trips: usize,
    /// Frames per trip.
    #[arg(long, default_value_t = 10)]
    frames: usize,
    /// Resolution scale (1: thermal 640×512, RGB 960×540).
    #[arg(long, default_value_t = 1.0)]
    scale: f64,
    /// Fraction of night trips.
    #[arg(long, default_value_t = 0.3)]
    night_fraction: f64,
    /// Fraction of trips along a coast (land on the horizon); the rest are on the open sea.
    #[arg(long, default_value_t = 0.7)]
    coast_fraction: f64,
    /// Fraction of day trips in fog (RGB blind beyond a few hundred metres, thermal sees on).
    #[arg(long, default_value_t = 0.2)]
    fog_fraction: f64,
    /// Fraction of day trips with a low sun in view (RGB veiled by glare).
    #[arg(long, default_value_t = 0.2)]
    glare_fraction: f64,
    /// Fraction of day-time buoys and debris in thermal crossover (half as many boats):
    /// invisible in thermal, seen in RGB.
    #[arg(long, default_value_t = 0.5)]
    crossover_fraction: f64,
    /// Output folder.
    #[arg(long)]
    out: PathBuf,
}

#[derive(clap::Args)]
struct EndoscopeArgs {
    /// Seed: the same seed gives the same data set.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Frames of the unlabelled video 1 (the labelled frames, 50 or all when fewer, are drawn
    /// from it).
    #[arg(long, default_value_t = 300)]
    frames: u64,
    /// Frames of the test video 2 (default: half of --frames).
    #[arg(long)]
    test_frames: Option<u64>,
    /// Difficulty: motion, light, pose errors and the failure modes of instrument segmentation
    /// (`normal` is calibrated against seed 000 Table I; `clean` is the look before that).
    #[arg(long, value_enum, default_value = "normal")]
    difficulty: Difficulty,
    /// Upper bound of the share of the video with the tip occluded by tissue (default: the
    /// difficulty's, 0.3 for normal); 0 disables occlusion.
    #[arg(long)]
    occlusion_share: Option<f64>,
    /// Longest occlusion spell in seconds (default: the difficulty's, 2 for normal).
    #[arg(long)]
    occlusion_max_s: Option<f64>,
    /// Magnitude of the kinematic (navigation) errors: bias 2·X mm, drift 1·X mm, jitter
    /// 0.2·X mm, rotation bias 0.012·X rad, with a lag of 2–4 frames (default: the
    /// difficulty's, 0.65 for normal). The images do not change with it.
    #[arg(long)]
    pose_error: Option<f64>,
    /// How far one video's look differs from another's: the grey patches' likeness to metal,
    /// their number and shape, the camera's white balance, drawn per video (0 = every video
    /// alike; default: the difficulty's). The motion and the kinematic errors do not change.
    #[arg(long)]
    scene_variety: Option<f64>,
    /// Output folder.
    #[arg(long)]
    out: PathBuf,
}

fn progress(total: u64) -> ProgressBar {
    let pb = ProgressBar::new(total);
    if let Ok(style) = ProgressStyle::with_template("{bar:40} {pos}/{len} frames {elapsed}") {
        pb.set_style(style);
    }
    pb
}

/// Runs `fusionseg synth`.
pub fn run(args: Args) -> Result<()> {
    match args.which {
        Which::Endoscope(a) => {
            let test = a.test_frames.unwrap_or(a.frames.div_ceil(2));
            let pb = progress(a.frames + test);
            let occlusion = match (a.occlusion_share, a.occlusion_max_s) {
                (None, None) => None,
                (share, max) => {
                    let d = a.difficulty.knobs().occlusion;
                    Some(OcclusionSpells {
                        share: share.unwrap_or(d.share),
                        max_spell_s: max.unwrap_or(if d.max_spell_s > 0.0 {
                            d.max_spell_s
                        } else {
                            2.0
                        }),
                    })
                }
            };
            let overrides = KnobOverrides {
                occlusion,
                pose_error: a.pose_error,
                scene_variety: a.scene_variety,
            };
            write_endoscope_dataset(
                a.seed,
                a.frames,
                test,
                a.difficulty,
                &overrides,
                &a.out,
                &|| pb.inc(1),
            )?;
            pb.finish_and_clear();
            eprintln!(
                "video 1: {} frames ({} labelled), test video: {test} frames → {}",
                a.frames,
                fusionseg::synth::endoscope_dataset::labelled_frames(a.frames).len(),
                a.out.display()
            );
            Ok(())
        }
        Which::Maritime(a) => {
            for (flag, v) in [("--trips", a.trips), ("--frames", a.frames)] {
                if v == 0 {
                    return Err(Error::Invalid(format!("{flag} 0: expected at least 1")));
                }
            }
            // The RGB frame (960×540 at scale 1) is the larger of the two.
            let side = |base: f64| (base * a.scale).round();
            if !(a.scale.is_finite() && a.scale > 0.0)
                || side(960.0) * side(540.0) > fusionseg::tensor::MAX_PIXELS as f64
            {
                return Err(Error::Invalid(format!(
                    "--scale {}: expected a positive scale whose 960×540 RGB frame stays within \
                     {} pixels",
                    a.scale,
                    fusionseg::tensor::MAX_PIXELS
                )));
            }
            let g = MaritimeGenerator::new(MaritimeConfig {
                seed: a.seed,
                trips: a.trips,
                frames: a.frames,
                scale: a.scale,
                night_fraction: a.night_fraction,
                coast_fraction: a.coast_fraction,
                fog_fraction: a.fog_fraction,
                glare_fraction: a.glare_fraction,
                crossover_fraction: a.crossover_fraction,
            })?;
            let pb = progress(a.trips.saturating_mul(a.frames) as u64);
            g.write(&a.out, &|| pb.inc(1))?;
            pb.finish_and_clear();
            eprintln!(
                "{} trips × {} frames → {}",
                a.trips,
                a.frames,
                a.out.display()
            );
            Ok(())
        }
    }
}
