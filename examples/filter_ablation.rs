//! The particle-filter ablation of docs/tracking.md: every step from Algorithm 1 to the default
//! configuration, on the synthetic endoscope test videos, with the CNN run once per frame.
//!
//! ```text
//! cargo run --release --example filter_ablation -- [WEIGHTS|-] [SEEDS] [FRAMES] [DIFFICULTY]
//! cargo run --release --example filter_ablation -- - 1,2 300 normal
//! ```
//! `-` (the default) takes the embedded ToolNet-C; SEEDS defaults to 1,2 and FRAMES to 300.

use fusionseg::backend::select::select_with_reason;
use fusionseg::demo::segmenter::Segmenter;
use fusionseg::demo::tracking::{run, Method, Source};
use fusionseg::nn::models::ModelKind;
use fusionseg::synth::Difficulty;
use fusionseg::tracking::filter::{CovarianceFrame, FilterConfig};
use fusionseg::tracking::occlusion::{OcclusionConfig, OcclusionPolicy};
use fusionseg::tracking::tracker::{Mode, TrackerConfig};
use glam::{DMat3, DVec3};

fn main() -> fusionseg::error::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let arg = |i: usize, d: &str| args.get(i).cloned().unwrap_or_else(|| d.to_string());
    let weights = arg(0, "-");
    let seeds: Vec<u64> = arg(1, "1,2")
        .split(',')
        .map(|s| s.parse().expect("seeds: comma-separated integers"))
        .collect();
    let frames: u64 = arg(2, "300").parse().expect("frames: an integer");
    let difficulty = match arg(3, "normal").as_str() {
        "easy" => Difficulty::Easy,
        "clean" => Difficulty::Clean,
        "hard" => Difficulty::Hard,
        _ => Difficulty::Normal,
    };
    let toolnet = if weights == "-" {
        fusionseg::demo::embedded::load(ModelKind::ToolNetC)?
    } else {
        fusionseg::nn::models::load_model(
            std::path::Path::new(&weights),
            Some(ModelKind::ToolNetC),
        )?
        .1
    };
    let sel = select_with_reason("cpu")?;

    let plain = |mode| TrackerConfig {
        mode,
        ..Default::default()
    };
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
    let m = |name: &str, config| Method {
        name: name.into(),
        source: 0,
        config,
    };
    let methods = vec![
        m("ToolNet-C (CNN only)", plain(Mode::Cnn)),
        m("Silhouette projection", plain(Mode::Silhouette)),
        m("Algorithm 1", a1.clone()),
        m(
            "+ hold on occlusion",
            with(FilterConfig::algorithm1(), OcclusionPolicy::Hold),
        ),
        m(
            "ray C (0.1,0.1,0.01)",
            with(ray.clone(), OcclusionPolicy::Ignore),
        ),
        m(
            "ray C + rho 0.98",
            with(persistent.clone(), OcclusionPolicy::Ignore),
        ),
        m(
            "ray C + rho + bound 4",
            with(bounded.clone(), OcclusionPolicy::Ignore),
        ),
        m(
            "... + shaft on occl.",
            with(bounded.clone(), OcclusionPolicy::Shaft),
        ),
        m(
            "... + hold on occl.",
            with(bounded.clone(), OcclusionPolicy::Hold),
        ),
        m("default", plain(Mode::Pf)),
    ];
    let sources = [Source {
        name: "ToolNet-C".into(),
        segmenter: Segmenter::Cnn {
            kind: ModelKind::ToolNetC,
            graph: toolnet,
        },
    }];
    let report = run(
        sel.backend.as_ref(),
        None,
        &sources,
        &methods,
        frames,
        &seeds,
        difficulty,
        None,
        &|| {},
    )?;
    println!(
        "{} frames (seeds {:?}, {:?}), tip occluded in {}",
        report.frames, seeds, difficulty, report.occluded_frames
    );
    println!(
        "{:<24} {:>6} {:>6} {:>6} {:>7} {:>7} {:>6} {:>7}",
        "method", "mDSC", "mDSC*", "mIoU", "tip px", "kin px", "lower", "dz mm"
    );
    let rows = report.single_sources.iter().chain(&report.fusion);
    for r in rows {
        let tip = report.tips.iter().find(|(n, _)| *n == r.method);
        match tip {
            Some((_, e)) => println!(
                "{:<24} {:>6.2} {:>6.2} {:>6.2} {:>7.2} {:>7.2} {:>5.0}% {:>7.2}",
                r.method,
                r.dsc,
                r.dsc_star,
                r.iou,
                e.refined_px,
                e.kinematic_px,
                100.0 * e.improved_share,
                e.refined_depth_mm
            ),
            None => println!(
                "{:<24} {:>6.2} {:>6.2} {:>6.2}",
                r.method, r.dsc, r.dsc_star, r.iou
            ),
        }
    }
    Ok(())
}
