//! The particle-filter ablation of docs/tracking.md: filter configurations from Algorithm 1 to
//! the default and beyond, on the synthetic endoscope test videos, each fused with any of the
//! four default seed-000 maps (the maps computed once per frame), next to each map alone and
//! template matching [21]. Per configuration and map: mDSC / mDSC*, the image-plane tip error
//! (kinematic → refined, share of frames lowered, on the frames with and without tissue hiding
//! part of the instrument), its mean |along| / |across| parts relative to the projected shaft,
//! and the mean |depth error|.
//!
//! ```text
//! cargo run --release --example filter_ablation -- [--maps all|dcgan,fcae,toolneth,gbdt]
//!     [--seeds 1,2] [--frames 300] [--difficulty normal] [--pose-error X] [--scene-variety V]
//!     [--variants all|NAME,…]
//!     [--per-frame FILE.csv]
//! cargo run --release --example filter_ablation -- --maps all --seeds 1,2,3,4,5,6 --frames 40
//! ```
//! `--variants list` prints the configuration names. `--per-frame` writes one CSV row per frame,
//! configuration and map (tip errors split along / across the shaft, depth, occlusion, held).
//! Choose configurations on calibration seeds (1–6) only.

use fusionseg::backend::select::select_with_reason;
use fusionseg::demo::tracking::{default_sources, run, Method, TipErrors, TipSample};
use fusionseg::synth::{Difficulty, KnobOverrides};
use fusionseg::tracking::filter::{CovarianceFrame, Estimate, FilterConfig};
use fusionseg::tracking::occlusion::{OcclusionConfig, OcclusionPolicy};
use fusionseg::tracking::tracker::{Mode, TrackerConfig};
use glam::{DMat3, DVec3};
use std::fmt::Write;

/// C = diag(`along`, 0.1, 0.01) mm² in the shaft frame (along the shaft's image direction,
/// across it, along the viewing ray), ρ 0.98, bound 4 mm, with `policy`, `estimate`, τ and
/// (`stationary`) initialisation from the error model's stationary spread.
fn shaft(
    along: f64,
    policy: OcclusionPolicy,
    estimate: Estimate,
    tau: f64,
    stationary: bool,
) -> TrackerConfig {
    TrackerConfig {
        filter: FilterConfig {
            covariance: DMat3::from_diagonal(DVec3::new(along, 0.1, 0.01)),
            covariance_frame: CovarianceFrame::Shaft,
            persistence: 0.98,
            max_error_mm: Some(4.0),
            threshold: tau,
            estimate,
            stationary_start: stationary,
            ..FilterConfig::algorithm1()
        },
        occlusion: OcclusionConfig {
            policy,
            ..OcclusionConfig::default()
        },
        ..TrackerConfig::default()
    }
}

/// The configurations, in ablation order: `(name, description, configuration)`.
fn variants() -> Vec<(&'static str, &'static str, TrackerConfig)> {
    use Estimate::{Best, Mean};
    use OcclusionPolicy::{Hold, Ignore, Shaft};
    let a1 = TrackerConfig::algorithm1(Mode::Pf);
    let with = |f: FilterConfig, policy: OcclusionPolicy| TrackerConfig {
        filter: f,
        occlusion: OcclusionConfig {
            policy,
            ..OcclusionConfig::default()
        },
        ..a1.clone()
    };
    let ray = FilterConfig {
        covariance: DMat3::from_diagonal(DVec3::new(0.1, 0.1, 0.01)),
        covariance_frame: CovarianceFrame::ViewingRay,
        ..FilterConfig::algorithm1()
    };
    let persistent = FilterConfig {
        persistence: 0.98,
        ..ray.clone()
    };
    let bounded = FilterConfig {
        max_error_mm: Some(4.0),
        ..persistent.clone()
    };
    let bounded_best = FilterConfig {
        estimate: Best,
        ..bounded.clone()
    };
    vec![
        ("alg1", "Algorithm 1 (§VI.E)", a1.clone()),
        (
            "alg1+hold",
            "Algorithm 1, hold on occlusion",
            with(FilterConfig::algorithm1(), Hold),
        ),
        (
            "ray",
            "C (0.1, 0.1, 0.01) in the viewing-ray frame",
            with(ray, Ignore),
        ),
        ("ray+rho", "… + ρ 0.98", with(persistent, Ignore)),
        (
            "ray+rho+bound",
            "… + bound 4 mm",
            with(bounded.clone(), Ignore),
        ),
        (
            "ray+rho+bound+shaft",
            "… + shaft on occlusion",
            with(bounded.clone(), Shaft),
        ),
        (
            "ray+rho+bound+hold",
            "… + hold on occlusion (the default before 2026-12-24)",
            with(bounded, Hold),
        ),
        (
            "ray+rho+bound+hold+best",
            "… + the best particle as the estimate",
            with(bounded_best, Hold),
        ),
        (
            "shaft.03",
            "C (0.03, 0.1, 0.01) in the shaft frame, ρ 0.98, bound 4, hold",
            shaft(0.03, Hold, Mean, 0.3, false),
        ),
        (
            "shaft.01",
            "C (0.01, 0.1, 0.01) in the shaft frame, hold",
            shaft(0.01, Hold, Mean, 0.3, false),
        ),
        (
            "shaft.01+ignore",
            "shaft C 0.01, ignore occlusion",
            shaft(0.01, Ignore, Mean, 0.3, false),
        ),
        (
            "shaft.01+shaftocc",
            "shaft C 0.01, shaft on occlusion",
            shaft(0.01, Shaft, Mean, 0.3, false),
        ),
        (
            "shaft.01+best",
            "shaft C 0.01, hold, best particle",
            shaft(0.01, Hold, Best, 0.3, false),
        ),
        (
            "shaft.003",
            "C (0.003, 0.1, 0.01) in the shaft frame, hold",
            shaft(0.003, Hold, Mean, 0.3, false),
        ),
        (
            "shaft.003+ignore",
            "shaft C 0.003, ignore occlusion",
            shaft(0.003, Ignore, Mean, 0.3, false),
        ),
        (
            "shaft.003+shaftocc",
            "shaft C 0.003, shaft on occlusion",
            shaft(0.003, Shaft, Mean, 0.3, false),
        ),
        (
            "shaft.003+best",
            "shaft C 0.003, hold, best particle",
            shaft(0.003, Hold, Best, 0.3, false),
        ),
        (
            "shaft.003+tau.15",
            "shaft C 0.003, hold, τ 0.15",
            shaft(0.003, Hold, Mean, 0.15, false),
        ),
        (
            "shaft.003+shaftocc+tau.15",
            "shaft C 0.003, shaft on occlusion, τ 0.15 (= default)",
            shaft(0.003, Shaft, Mean, 0.15, false),
        ),
        (
            "shaft.003+hold+tau.15+start",
            "shaft C 0.003, hold, τ 0.15, stationary start",
            shaft(0.003, Hold, Mean, 0.15, true),
        ),
        (
            "shaft.003+shaftocc+start",
            "shaft C 0.003, shaft on occlusion, stationary start",
            shaft(0.003, Shaft, Mean, 0.3, true),
        ),
        (
            "shaft.003+shaftocc+tau.15+start",
            "shaft C 0.003, shaft on occlusion, τ 0.15, stationary start",
            shaft(0.003, Shaft, Mean, 0.15, true),
        ),
        (
            "shaft.003+shaftocc+tau.15+start+best",
            "… + best particle",
            shaft(0.003, Shaft, Best, 0.15, true),
        ),
        (
            "shaft.01+shaftocc+tau.15+start",
            "shaft C 0.01, shaft on occlusion, τ 0.15, stationary start",
            shaft(0.01, Shaft, Mean, 0.15, true),
        ),
        (
            "default",
            "TrackerConfig::default()",
            TrackerConfig::default(),
        ),
    ]
}

struct Args {
    maps: Vec<String>,
    seeds: Vec<u64>,
    frames: u64,
    difficulty: Difficulty,
    overrides: KnobOverrides,
    variants: Vec<String>,
    per_frame: Option<String>,
}

fn parse_args() -> Result<Args, String> {
    let mut a = Args {
        maps: vec!["all".into()],
        seeds: vec![1, 2],
        frames: 300,
        difficulty: Difficulty::Normal,
        overrides: KnobOverrides::default(),
        variants: vec!["all".into()],
        per_frame: None,
    };
    let list = |v: &str| v.split(',').map(str::to_string).collect::<Vec<_>>();
    let mut it = std::env::args().skip(1);
    while let Some(flag) = it.next() {
        let v = it.next().ok_or_else(|| format!("{flag} needs a value"))?;
        match flag.as_str() {
            "--maps" => a.maps = list(&v),
            "--seeds" => {
                a.seeds = v
                    .split(',')
                    .map(|s| s.parse().map_err(|_| format!("--seeds: bad seed {s:?}")))
                    .collect::<Result<_, _>>()?
            }
            "--frames" => a.frames = v.parse().map_err(|_| format!("--frames: bad {v:?}"))?,
            "--difficulty" => {
                a.difficulty = match v.as_str() {
                    "easy" => Difficulty::Easy,
                    "clean" => Difficulty::Clean,
                    "hard" => Difficulty::Hard,
                    "normal" => Difficulty::Normal,
                    _ => return Err(format!("--difficulty: unknown {v:?}")),
                }
            }
            "--pose-error" => {
                a.overrides.pose_error =
                    Some(v.parse().map_err(|_| format!("--pose-error: bad {v:?}"))?)
            }
            "--scene-variety" => {
                a.overrides.scene_variety = Some(
                    v.parse()
                        .map_err(|_| format!("--scene-variety: bad {v:?}"))?,
                )
            }
            "--variants" => a.variants = list(&v),
            "--per-frame" => a.per_frame = Some(v),
            _ => return Err(format!("unknown flag {flag}")),
        }
    }
    Ok(a)
}

/// The map names `--maps` takes, in the order of [`default_sources`].
const MAP_NAMES: [&str; 4] = ["dcgan", "fcae", "toolneth", "gbdt"];

fn main() -> fusionseg::error::Result<()> {
    let args = parse_args().map_err(fusionseg::error::Error::Invalid)?;
    let all = variants();
    if args.variants == ["list"] {
        for (name, what, _) in &all {
            println!("{name:<38} {what}");
        }
        return Ok(());
    }
    let all: Vec<(&str, TrackerConfig)> = all.into_iter().map(|(n, _, c)| (n, c)).collect();
    let chosen: Vec<(&str, TrackerConfig)> = if args.variants == ["all"] {
        all
    } else {
        args.variants
            .iter()
            .map(|v| {
                all.iter().find(|(n, _)| n == v).cloned().ok_or_else(|| {
                    fusionseg::error::Error::Invalid(format!(
                        "unknown variant {v:?} (--variants list)"
                    ))
                })
            })
            .collect::<Result<_, _>>()?
    };
    let wanted: Vec<usize> = if args.maps == ["all"] {
        (0..4).collect()
    } else {
        args.maps
            .iter()
            .map(|m| {
                MAP_NAMES.iter().position(|n| n == m).ok_or_else(|| {
                    fusionseg::error::Error::Invalid(format!(
                        "unknown map {m:?} (one of {MAP_NAMES:?})"
                    ))
                })
            })
            .collect::<Result<_, _>>()?
    };
    let mut sources = default_sources(None)?;
    let mut kept = Vec::new();
    for (i, s) in sources.drain(..).enumerate() {
        if wanted.contains(&i) {
            kept.push(s);
        }
    }
    let sources = kept;
    let sel = select_with_reason("cpu")?;

    let plain = |mode| TrackerConfig {
        mode,
        ..Default::default()
    };
    let mut methods = vec![Method {
        name: "silhouette".into(),
        source: 0,
        config: plain(Mode::Silhouette),
    }];
    for (k, s) in sources.iter().enumerate() {
        let m = |name: String, config| Method {
            name,
            source: k,
            config,
        };
        methods.push(m(format!("{} alone", s.name), plain(Mode::Cnn)));
        methods.push(m(format!("TM | {}", s.name), plain(Mode::Template)));
        for (v, cfg) in &chosen {
            methods.push(m(format!("{v} | {}", s.name), cfg.clone()));
        }
    }
    let report = run(
        sel.backend.as_ref(),
        None,
        &sources,
        &methods,
        args.frames,
        &args.seeds,
        args.difficulty,
        &args.overrides,
        None,
        &|| {},
    )?;
    println!(
        "{} frames (seeds {:?}, {:?}), part of the instrument hidden in {}",
        report.frames, args.seeds, args.difficulty, report.occluded_frames
    );
    println!(
        "{:<44} {:>6} {:>6} {:>12} {:>5} {:>5} {:>5} {:>11} {:>11} {:>5}",
        "method | map",
        "mDSC",
        "mDSC*",
        "tip kin→px",
        "lower",
        "occl",
        "vis",
        "|along|",
        "|across|",
        "dz"
    );
    let tip_of = |name: &str| report.tips.iter().find(|(n, _)| n == name).map(|(_, e)| e);
    for r in report.single_sources.iter().chain(&report.fusion) {
        match tip_of(&r.method) {
            Some(e) => println!(
                "{:<44} {:>6.2} {:>6.2} {}",
                r.method,
                r.dsc,
                r.dsc_star,
                tip_columns(e)
            ),
            None => println!("{:<44} {:>6.2} {:>6.2}", r.method, r.dsc, r.dsc_star),
        }
    }
    if let Some(path) = &args.per_frame {
        let mut f = String::new();
        writeln!(
            f,
            "method,seed,frame,occluded,judged_occluded,held,unreliable,kin_px,kin_along_px,kin_across_px,kin_dz_mm,ref_px,ref_along_px,ref_across_px,ref_dz_mm"
        )
        .expect("writing to a String");
        for (name, e) in &report.tips {
            for s in &e.samples {
                let (k, r) = (s.kinematic, s.refined);
                writeln!(
                    f,
                    "{name},{},{},{},{},{},{},{:.3},{:.3},{:.3},{:.3},{:.3},{:.3},{:.3},{:.3}",
                    s.seed,
                    s.frame,
                    s.occluded as u8,
                    s.judged_occluded as u8,
                    s.held as u8,
                    s.unreliable as u8,
                    k.px,
                    k.along_px,
                    k.across_px,
                    k.depth_mm,
                    r.px,
                    r.along_px,
                    r.across_px,
                    r.depth_mm
                )
                .expect("writing to a String");
            }
        }
        std::fs::write(path, f).map_err(|e| fusionseg::error::Error::io(path, e))?;
        println!("per-frame tip errors written to {path}");
    }
    Ok(())
}

/// The tip columns of one particle-filter row.
fn tip_columns(e: &TipErrors) -> String {
    let lower = |f: &dyn Fn(&TipSample) -> bool| {
        let s: Vec<&TipSample> = e.samples.iter().filter(|s| f(s)).collect();
        let n = s.len().max(1) as f64;
        100.0 * s.iter().filter(|s| s.refined.px < s.kinematic.px).count() as f64 / n
    };
    let n = e.samples.len().max(1) as f64;
    let mean = |f: &dyn Fn(&TipSample) -> f64| e.samples.iter().map(f).sum::<f64>() / n;
    format!(
        "{:>5.2}→{:>5.2} {:>4.0}% {:>4.0}% {:>4.0}% {:>5.2}→{:>4.2} {:>5.2}→{:>4.2} {:>5.2}",
        e.kinematic_px,
        e.refined_px,
        100.0 * e.improved_share,
        lower(&|s| s.occluded),
        lower(&|s| !s.occluded),
        mean(&|s| s.kinematic.along_px.abs()),
        mean(&|s| s.refined.along_px.abs()),
        mean(&|s| s.kinematic.across_px.abs()),
        mean(&|s| s.refined.across_px.abs()),
        e.refined_depth_mm
    )
}
