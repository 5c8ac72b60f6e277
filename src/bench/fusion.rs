//! `fusionseg bench fusion`: eq. (4) for N_p = 50, 1000, 10000 particles on a 160×120 map
//! (literal CPU reference for 50 and 1000 only, fast CPU path, GPU kernel with the map already on
//! the GPU), and one whole particle-filter step (proposal, likelihood, suppression, estimate,
//! resampling) with 50 particles.

use super::{median_ms, Row};
use crate::backend::gpu::GpuContext;
use crate::error::{Error, Result};
use crate::geometry::projection::PosedInstrument;
use crate::geometry::{Camera, FieldOfView, Instrument, RigidTransform};
use crate::tracking::filter::{FilterConfig, ParticleFilter};
use crate::tracking::gpu_likelihood::{GpuLikelihood, GpuMap};
use crate::tracking::likelihood::{ConfidenceMap, ParticleScene, DEFAULT_KERNEL};
use glam::{DMat3, DQuat, DVec3};
use rand::{Rng, SeedableRng};

use super::Options;

fn setup() -> (Camera, PosedInstrument, Vec<f32>) {
    let mut cam = Camera::pinhole(160, 120, 140.0, 140.0, 79.5, 59.5);
    cam.fov = Some(FieldOfView {
        cx: 79.5,
        cy: 59.5,
        radius: 58.0,
    });
    let pose = RigidTransform::new(
        DMat3::from_quat(DQuat::from_rotation_y(0.9) * DQuat::from_rotation_x(-0.6)),
        DVec3::new(-3.0, 2.0, 45.0),
        "bench pose",
    )
    .expect("rigid");
    let posed = PosedInstrument::new(&Instrument::debrider().surface_grid(), &pose);
    let truth = posed
        .silhouette(&cam, DVec3::new(0.8, -0.5, 0.2))
        .mask_spans(&cam, &cam.fov_spans())
        .to_mask();
    let mut rng = rand::rngs::StdRng::seed_from_u64(1);
    let map = truth
        .data
        .iter()
        .map(|&v| (0.85 * v as f32 + rng.random_range(0.0..0.15)).min(1.0))
        .collect();
    (cam, posed, map)
}

fn offsets(n: usize) -> Vec<DVec3> {
    let mut rng = rand::rngs::StdRng::seed_from_u64(n as u64);
    (0..n)
        .map(|_| {
            DVec3::new(
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
            )
        })
        .collect()
}

/// Runs the `fusion` benchmarks and returns their rows.
pub fn run(opts: &Options) -> Result<Vec<Row>> {
    let (cpu, gpu) = match opts.backend.as_str() {
        "cpu" => (true, false),
        "gpu" => (false, true),
        "all" | "auto" => (true, true),
        b => {
            return Err(Error::Invalid(format!(
                "--backend {b:?}: expected cpu, gpu or all"
            )))
        }
    };
    let (cam, posed, data) = setup();
    let map = ConfidenceMap::new(160, 120, &data, "bench map")?;
    let scene = ParticleScene::new(cam.clone(), posed, &map, DEFAULT_KERNEL)?;
    let runs = opts.runs.max(1);
    let mut rows = Vec::new();
    let row = |name: String, backend: String, ms: f64, note: String| Row {
        group: "fusion".into(),
        name,
        backend,
        median_ms: ms,
        gflops: None,
        note,
    };
    let cpu_name = format!("cpu ({} threads)", rayon::current_num_threads());
    if cpu {
        for n in [50usize, 1000, 10000] {
            let off = offsets(n);
            if n <= 1000 {
                let (warm, r) = if n == 50 { (1, runs) } else { (0, 1) };
                let ms = median_ms(warm, r, || {
                    std::hint::black_box(scene.likelihoods_literal(&map, &off));
                });
                rows.push(row(
                    format!("likelihood literal N_p={n} 160×120"),
                    cpu_name.clone(),
                    ms,
                    format!("{:.4} ms/particle", ms / n as f64),
                ));
            }
            let (ms, cpu_s) = super::ops::timed(runs, || {
                std::hint::black_box(scene.likelihoods(&off));
            });
            // CPU time per run: on a shared, oversubscribed machine the wall clock mostly
            // measures the neighbours.
            let cpu_note = cpu_s.map_or(String::new(), |c| {
                format!("; {:.1} CPU-ms per run", c * 1e3)
            });
            rows.push(row(
                format!("likelihood fast N_p={n} 160×120"),
                cpu_name.clone(),
                ms,
                format!("{:.2} µs/particle{cpu_note}", 1e3 * ms / n as f64),
            ));
        }
        let mut filter = ParticleFilter::new(FilterConfig::default())?;
        filter.step(|o| Ok(scene.likelihoods(o)))?;
        let ms = median_ms(2, runs, || {
            let mut f = ParticleFilter::new(FilterConfig::default()).expect("config");
            f.step(|o| Ok(scene.likelihoods(o))).expect("init");
            std::hint::black_box(f.step(|o| Ok(scene.likelihoods(o))).expect("step"));
        });
        // The timed closure runs an initialisation step (no likelihood) plus one update step.
        rows.push(row(
            "filter step N_p=50 (fast likelihood)".into(),
            cpu_name.clone(),
            ms,
            "proposal + eq. (4) + eq. (5) + estimate + resampling".into(),
        ));
    }
    if gpu {
        let opened = if opts.backend == "auto" {
            crate::backend::select::auto_context()
        } else {
            GpuContext::new()
        };
        match opened {
            Err(e) if opts.backend == "gpu" => return Err(e),
            Err(e) => eprintln!("bench fusion: no GPU ({e}); GPU rows skipped"),
            Ok(ctx) => {
                let name = ctx.describe();
                let buf = ctx.storage_f32("bench map", &data);
                let gm = GpuMap {
                    buffer: &buf,
                    offset: 0,
                    width: 160,
                    height: 120,
                };
                let mut g = GpuLikelihood::new(ctx.clone())?;
                for n in [50usize, 1000, 10000] {
                    let off = offsets(n);
                    let polys: Vec<Vec<glam::DVec2>> = off
                        .iter()
                        .map(|&e| scene.posed.silhouette(&cam, e).polygon)
                        .collect();
                    let mut err = None;
                    let ms = median_ms(2, runs, || {
                        if let Err(e) = g.score(gm, &scene, &off) {
                            err = Some(e);
                        }
                    });
                    if let Some(e) = err {
                        return Err(e);
                    }
                    rows.push(row(
                        format!("likelihood gpu N_p={n} 160×120"),
                        name.clone(),
                        ms,
                        "incl. CPU projection+hull, upload, readback".into(),
                    ));
                    let ms = median_ms(2, runs, || {
                        if let Err(e) =
                            g.score_polygons(gm, scene.context.fov_spans(), DEFAULT_KERNEL, &polys)
                        {
                            err = Some(e);
                        }
                    });
                    if let Some(e) = err {
                        return Err(e);
                    }
                    rows.push(row(
                        format!("likelihood gpu kernel N_p={n} 160×120"),
                        name.clone(),
                        ms,
                        "polygons given: upload+dispatch+readback".into(),
                    ));
                }
                let ms = median_ms(2, runs, || {
                    let mut f = ParticleFilter::new(FilterConfig::default()).expect("config");
                    f.step(|o| g.score(gm, &scene, o)).expect("init");
                    std::hint::black_box(f.step(|o| g.score(gm, &scene, o)).expect("step"));
                });
                rows.push(row(
                    "filter step N_p=50 (gpu likelihood)".into(),
                    name,
                    ms,
                    "proposal + eq. (4) + eq. (5) + estimate + resampling".into(),
                ));
            }
        }
    }
    Ok(rows)
}
