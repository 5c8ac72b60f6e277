//! Measures RGB–thermal alignment on synthetic maritime trips against the generator's ground
//! truth (`MaritimeGenerator::true_rgb_to_thermal`): per trip the mean corner error of the
//! calibration pre-alignment and of trip accumulation (features only; features + stacked
//! orientation patches, the default; features + stacked intensity patches), how many of the
//! collected correspondences lie within 0.5 px of the truth, and per method the single-pair
//! success rate (accepted and mean corner error < 1 px at thermal resolution). Corner errors are
//! measured at the thermal image's corners: `mean |H·H_true⁻¹(c) − c|`.
//!
//! ```text
//! cargo run --release --example align_report -- [SCALE] [FRAMES] [SEED] [TRIPS] \
//!     [MIN_SCORE] [SIGMA] [MAX_CORNER_SIGMA] [AMBIGUITY] [COAST_FRACTION] [PATCH_SIZE]
//! cargo run --release --example align_report -- 0.25 16 7 8     # 8 trips at the demo's 160×128
//! ```
//!
//! The optional arguments override `PatchOptions::{min_score, sigma, ambiguity_ratio, patch_size}` and, for
//! the default variant, `TripOptions::max_corner_sigma_px` (e.g. `1e9` accepts fits that
//! leave parameters at the prior); `COAST_FRACTION` sets `MaritimeConfig::coast_fraction`
//! (0: open sea only, 1: every trip along a coast).

use fusionseg::align::homography::Homography;
use fusionseg::align::raster::Raster;
use fusionseg::align::{
    align_pair, AlignOptions, Method, PatchOptions, PatchRepresentation, TripAligner, TripOptions,
};
use fusionseg::synth::{MaritimeConfig, MaritimeFrame, MaritimeGenerator};

fn to_rasters(f: &MaritimeFrame) -> (Raster, Raster) {
    (
        Raster::from_dynamic(&image::DynamicImage::ImageRgb8(f.rgb.clone())),
        Raster::from_dynamic(&image::DynamicImage::ImageLuma16(f.thermal.clone())),
    )
}

fn arg<T: std::str::FromStr>(i: usize, default: T) -> T {
    std::env::args()
        .nth(i)
        .and_then(|s| s.parse().ok())
        .unwrap_or(default)
}

fn main() -> fusionseg::Result<()> {
    let (scale, frames, seed, trips) = (arg(1, 0.125), arg(2, 8usize), arg(3, 7u64), arg(4, 2));
    let popts = PatchOptions {
        min_score: arg(5, PatchOptions::default().min_score),
        sigma: arg(6, PatchOptions::default().sigma),
        ambiguity_ratio: arg(8, PatchOptions::default().ambiguity_ratio),
        patch_size: arg(10, PatchOptions::default().patch_size),
        ..PatchOptions::default()
    };
    let gen = MaritimeGenerator::new(MaritimeConfig {
        seed,
        trips,
        frames,
        scale,
        night_fraction: 0.3,
        coast_fraction: arg(9, MaritimeConfig::default().coast_fraction),
        ..MaritimeConfig::default()
    })?;
    let cal = gen.calibration.clone();
    let pre = cal.homography_rgb_to_thermal()?;
    let (tw, th) = (
        gen.calibration.thermal.width as usize,
        gen.calibration.thermal.height as usize,
    );
    println!("synthetic maritime: seed {seed}, {trips} trips × {frames} frames, thermal {tw}×{th}");
    let methods = [
        Method::Phase,
        Method::Logpolar,
        Method::Features,
        Method::Patches,
    ];
    let mut ok = [0usize; 4];
    let mut total = 0usize;
    for t in 0..gen.trips.len() {
        let truth = gen.true_rgb_to_thermal(t);
        let err = |h: &Homography| {
            h.target_corner_error(&truth, tw, th)
                .unwrap_or(f64::INFINITY)
        };
        let pairs: Vec<(Raster, Raster)> = (0..frames)
            .map(|f| gen.render(t, f).map(|fr| to_rasters(&fr)))
            .collect::<fusionseg::Result<_>>()?;
        let base = AlignOptions {
            calibration: Some(cal.clone()),
            patches: popts,
            ..AlignOptions::default()
        };
        // the fine map the correspondences should follow: pre-aligned RGB → thermal
        let fine_truth = truth.compose(&pre.inverse()?);
        let min_corr = ((3500.0 * scale * scale) as usize).max(200);
        let variants: [(&str, AlignOptions, TripOptions); 3] = [
            (
                "features only",
                base.clone(),
                TripOptions {
                    min_correspondences: min_corr,
                    use_patches: false,
                    ..TripOptions::default()
                },
            ),
            (
                "features + stacked orientation patches (default)",
                base.clone(),
                TripOptions {
                    min_correspondences: min_corr,
                    use_patches: true,
                    max_corner_sigma_px: arg(7, 1.0),
                    ..TripOptions::default()
                },
            ),
            (
                "features + stacked intensity patches",
                AlignOptions {
                    patches: PatchOptions {
                        representation: PatchRepresentation::Intensity,
                        ..popts
                    },
                    ..base.clone()
                },
                TripOptions {
                    min_correspondences: min_corr,
                    use_patches: true,
                    ..TripOptions::default()
                },
            ),
        ];
        let sea = &gen.trips[t].sea;
        let coast = gen.trips[t]
            .coast
            .as_ref()
            .map_or("open sea".to_string(), |c| {
                format!(
                    "coast at {:.1} km over azimuths {:.1}°..{:.1}°, ridge {:.0} m, {} buildings",
                    c.distance / 1000.0,
                    c.azimuth.0.to_degrees(),
                    c.azimuth.1.to_degrees(),
                    c.ridge,
                    c.buildings.len()
                )
            });
        println!(
            "trip {t} ({}, visibility {:.1} km, {coast}): pre-alignment corner error {:.3} px",
            if sea.night { "night" } else { "day" },
            sea.visibility / 1000.0,
            err(&pre)
        );
        for (name, ao, to) in &variants {
            let mut acc = TripAligner::new(ao.clone(), *to);
            let mut per_pair = Vec::new();
            for (r, th_) in &pairs {
                let rep = acc.add_pair(r, th_)?;
                per_pair.push(format!(
                    "{}m/{}i/{}p",
                    rep.matches, rep.collected, rep.patches
                ));
            }
            let est = acc.estimate()?;
            let res: Vec<f64> = acc
                .constraints()
                .iter()
                .map(|c| c.residual(&fine_truth))
                .collect();
            let good = res.iter().filter(|&&r| r < 0.5).count();
            let xinfo = acc.constraints().iter().filter(|c| c.info[0] > 0.3).count();
            println!(
                "    collected correspondences within 0.5 px of the truth: {good}/{} ({xinfo} with x information)",
                res.len()
            );
            let (e, tr) = (est.fine.decompose(), fine_truth.decompose());
            println!(
                "    fine estimate: scale {:.4} rot {:.3}° t ({:.2}, {:.2}); truth: scale {:.4} rot {:.3}° t ({:.2}, {:.2})",
                e.scale, e.rotation_deg, e.tx, e.ty, tr.scale, tr.rotation_deg, tr.tx, tr.ty
            );
            println!(
                "  trip accumulation, {name}: {:.3} px (accepted {}, {} correspondences, {} patches, {} inliers{}); per pair matches/collected inliers/stacked patches: {}",
                err(&est.full),
                est.accepted,
                est.correspondences,
                est.patch_correspondences,
                est.inliers,
                est.reason.as_deref().map(|r| format!("; {r}")).unwrap_or_default(),
                per_pair.join(" ")
            );
        }
        for (k, method) in methods.iter().enumerate() {
            let o = AlignOptions {
                method: *method,
                ..base.clone()
            };
            let mut errs = Vec::new();
            for (r, th_) in &pairs {
                match align_pair(r, th_, &o) {
                    Ok(al) => {
                        let e = err(&al.full);
                        if al.accepted && e < 1.0 {
                            ok[k] += 1;
                        }
                        errs.push(format!("{e:.2}{}", if al.accepted { "" } else { "r" }));
                    }
                    Err(_) => errs.push("err".into()),
                }
            }
            println!(
                "  single pairs, {method:?}: corner errors [{}] (r = rejected, pre-alignment kept)",
                errs.join(" ")
            );
        }
        total += pairs.len();
    }
    println!("single-pair success (accepted and < 1 px) over {total} pairs:");
    for (k, m) in methods.iter().enumerate() {
        println!(
            "  {m:?}: {}/{total} = {:.0}%",
            ok[k],
            100.0 * ok[k] as f64 / total as f64
        );
    }
    Ok(())
}
