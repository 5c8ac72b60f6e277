//! `fusionseg demo`, the main job on embedded defaults: instrument tracking (seed 000) and
//! RGB–thermal detection (seed 001) on freshly synthesised data with the weights committed under
//! `assets/models/`, printing the results in the seeds' table layouts and writing overlays and
//! the metric-vs-threshold plot. Every number printed is computed in the run.

pub mod detection;
pub mod embedded;
pub mod overlay;
pub mod segmenter;
pub mod tables;
pub mod tracking;

use crate::backend::select::select_with_reason;
use crate::error::{Error, Result};
use crate::nn::models::{ModelKind, OutputKind};
use indicatif::{ProgressBar, ProgressStyle};
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// What the demo runs.
#[derive(Clone, Debug)]
pub struct DemoConfig {
    /// Where overlays, plots and the JSON report go.
    pub out_dir: PathBuf,
    /// `cpu`, `gpu` or `auto`.
    pub backend: String,
    /// Seed of the maritime data (seed 001 part).
    pub seed: u64,
    /// Seeds of the endoscope test videos (seed 000 part); keep them apart from the seeds the
    /// weights were trained on (0) and the data and filter calibrated on (1–6,
    /// docs/tracking.md). The default, five videos of 100 frames, matches the 500 frames of
    /// the seed's test set 𝔻_T.
    pub tracking_seeds: Vec<u64>,
    /// Endoscope test frames per video.
    pub tracking_frames: u64,
    /// Difficulty of the endoscope videos.
    pub difficulty: crate::synth::Difficulty,
    /// Single knobs of the endoscope videos set over the difficulty's (e.g. `--pose-error`).
    pub knob_overrides: crate::synth::KnobOverrides,
    /// Weights for the "ToolNet-C with DCGAN" row instead of the embedded default (any
    /// instrument segmentation model `track --weights` accepts).
    pub toolnet: Option<PathBuf>,
    /// Run the seed 000 part.
    pub tracking: bool,
    /// Run the seed 001 part.
    pub detection: bool,
    /// Maritime trips (seed 001 part); the second one is a night trip.
    pub trips: usize,
    /// Frame pairs per trip.
    pub frames_per_trip: usize,
    /// Resolution scale of the maritime cameras (1 = thermal 640×512).
    pub maritime_scale: f64,
    /// Show a progress bar.
    pub progress: bool,
}

impl Default for DemoConfig {
    fn default() -> Self {
        Self {
            out_dir: PathBuf::from("out/demo"),
            backend: "auto".into(),
            seed: 7,
            tracking_seeds: vec![7, 8, 9, 10, 11],
            tracking_frames: 100,
            difficulty: crate::synth::Difficulty::Normal,
            knob_overrides: crate::synth::KnobOverrides::default(),
            toolnet: None,
            tracking: true,
            detection: true,
            trips: 6,
            frames_per_trip: 4,
            maritime_scale: 0.25,
            progress: true,
        }
    }
}

/// Everything the demo measured.
#[derive(Clone, Debug, Serialize)]
pub struct DemoReport {
    /// Backend the networks ran on, and why.
    pub backend: String,
    /// Seed 000 part (when run).
    pub tracking: Option<tracking::TrackingReport>,
    /// Seed 001 part (when run).
    pub detection: Option<detection::DetectionReport>,
    /// Wall time of the whole run (s).
    pub seconds: f64,
    /// Files written.
    pub outputs: Vec<PathBuf>,
}

/// Median-of-samples wall-clock timer for per-frame costs.
#[derive(Clone, Debug, Default)]
pub struct Stopwatch {
    samples: Vec<f64>,
}

impl Stopwatch {
    /// Runs `f`, recording its wall time.
    pub fn time<T>(&mut self, f: impl FnOnce() -> T) -> T {
        let t = Instant::now();
        let out = f();
        self.samples.push(t.elapsed().as_secs_f64() * 1e3);
        out
    }
    /// Median of the recorded times in ms (0 when none).
    pub fn median_ms(&self) -> f64 {
        let mut s = self.samples.clone();
        s.sort_by(f64::total_cmp);
        match s.len() {
            0 => 0.0,
            n if n % 2 == 1 => s[n / 2],
            n => 0.5 * (s[n / 2 - 1] + s[n / 2]),
        }
    }
}

/// Saves an RGB image as PNG atomically ([`crate::io::write_png_image`]).
pub fn save_png(img: &image::RgbImage, path: &Path) -> Result<()> {
    crate::io::write_png_image(path, img)
}

/// Runs both parts and writes `report.json` beside the figures.
pub fn run(cfg: &DemoConfig) -> Result<DemoReport> {
    let start = Instant::now();
    if !cfg.tracking && !cfg.detection {
        return Err(Error::Invalid(
            "demo: nothing to run (neither tracking nor detection)".into(),
        ));
    }
    if cfg.tracking_frames == 0
        || cfg.tracking_seeds.is_empty()
        || cfg.trips == 0
        || cfg.frames_per_trip == 0
    {
        return Err(Error::Invalid(
            "demo: tracking frames, tracking seeds, trips and frames per trip must all be at least 1".into(),
        ));
    }
    cfg.knob_overrides.apply(cfg.difficulty.knobs())?;
    std::fs::create_dir_all(&cfg.out_dir).map_err(|e| Error::io(&cfg.out_dir, e))?;
    let selection = select_with_reason(&cfg.backend)?;
    let backend_line = format!("{} ({})", selection.backend.name(), selection.reason);

    let sources = tracking::default_sources(cfg.toolnet.as_deref())?;
    let methods = tracking::table_methods(&sources);
    // Every seed-001 model with embedded weights is scored for Table 5.1.
    let rgbt_models: Vec<_> = if cfg.detection {
        embedded::available()
            .into_iter()
            .filter(|k| k.output_kind() == OutputKind::Logit)
            .map(|k| Ok((k, embedded::load(k)?)))
            .collect::<Result<_>>()?
    } else {
        Vec::new()
    };

    // Every other seed-001 architecture is timed on seeded weights for Table 5.1.
    let weightless: Vec<ModelKind> = if cfg.detection {
        ModelKind::ALL
            .into_iter()
            .filter(|k| k.output_kind() == OutputKind::Logit)
            .filter(|k| !rgbt_models.iter().any(|(m, _)| m == k))
            .collect()
    } else {
        Vec::new()
    };
    let detection_steps = if cfg.detection {
        cfg.trips as u64 + rgbt_models.len() as u64 + weightless.len() as u64
    } else {
        0
    };
    let tracking_steps = if cfg.tracking {
        cfg.tracking_frames * cfg.tracking_seeds.len() as u64
    } else {
        0
    };
    let steps = tracking_steps + detection_steps;
    let bar = if cfg.progress {
        ProgressBar::new(steps)
    } else {
        ProgressBar::hidden()
    };
    bar.set_style(
        ProgressStyle::with_template("demo [{bar:30}] {pos}/{len} {msg} ({elapsed})")
            .expect("valid template")
            .progress_chars("=> "),
    );
    bar.set_message("instrument tracking");
    let tick = || bar.inc(1);
    let tracking = if cfg.tracking {
        Some(tracking::run(
            selection.backend.as_ref(),
            selection.context.as_ref(),
            &sources,
            &methods,
            cfg.tracking_frames,
            &cfg.tracking_seeds,
            cfg.difficulty,
            &cfg.knob_overrides,
            Some(&cfg.out_dir),
            &tick,
        )?)
    } else {
        None
    };
    let detection = if cfg.detection {
        bar.set_message("RGB–thermal detection");
        Some(detection::run(
            selection.backend.as_ref(),
            &rgbt_models,
            &weightless,
            detection::DetectionSettings {
                seed: cfg.seed,
                trips: cfg.trips,
                frames: cfg.frames_per_trip,
                scale: cfg.maritime_scale,
            },
            &cfg.out_dir,
            &tick,
        )?)
    } else {
        None
    };
    bar.finish_and_clear();

    let mut outputs: Vec<PathBuf> = std::fs::read_dir(&cfg.out_dir)
        .map_err(|e| Error::io(&cfg.out_dir, e))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "png" || x == "csv"))
        .collect();
    outputs.sort();
    let report_path = cfg.out_dir.join("report.json");
    outputs.push(report_path.clone());
    let report = DemoReport {
        backend: backend_line,
        tracking,
        detection,
        seconds: start.elapsed().as_secs_f64(),
        outputs,
    };
    let json = serde_json::to_vec_pretty(&report)
        .map_err(|e| Error::Invalid(format!("report does not serialise: {e}")))?;
    crate::io::write_atomic(&report_path, &json)?;
    Ok(report)
}
