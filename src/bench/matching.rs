//! Learned matching at the thermal resolution (`fusionseg bench matching`, part of `bench
//! all`): SuperPoint on two consecutive 640×512 thermal frames of a synthetic maritime trip,
//! then SuperGlue (the reference configuration: 18 GNN layers, 100 Sinkhorn iterations) on
//! their keypoints (at most 1024 per frame), seeded weights, on every requested backend; and
//! SuperGlue alone on those keypoints.

use super::{backends, try_median_ms, Options, Row};
use crate::align::matcher::stretched;
use crate::align::raster::{Plane, Raster};
use crate::align::superglue::{KeypointSet, SuperGlue, SuperGlueOptions};
use crate::align::superpoint::{SuperPoint, SuperPointOptions};
use crate::backend::cpu::CpuBackend;
use crate::backend::gpu::GpuBackend;
use crate::backend::Backend;
use crate::error::Result;
use crate::nn::models::superglue::{self, SuperGlueConfig};
use crate::nn::models::superpoint;
use crate::synth::{MaritimeConfig, MaritimeGenerator};

/// Runs the matching benchmark and returns its two rows per backend.
pub fn run(opts: &Options) -> Result<Vec<Row>> {
    let gen = MaritimeGenerator::new(MaritimeConfig {
        seed: 11,
        trips: 1,
        frames: 2,
        scale: 1.0,
        night_fraction: 0.0,
        ..MaritimeConfig::default()
    })?;
    let frames: Vec<Plane> = (0..2)
        .map(|f| {
            let thermal = gen.render(0, f)?.thermal;
            let r = Raster::from_dynamic(&image::DynamicImage::ImageLuma16(thermal));
            Ok(stretched(&r.to_gray()))
        })
        .collect::<Result<_>>()?;
    let size = (frames[0].width, frames[0].height);
    let config = SuperGlueConfig::default();
    let sp_graph = superpoint::build(1);
    let sg_graph = superglue::build(&config, 2)?;
    let mut rows = Vec::new();
    for b in backends(opts, "bench matching")? {
        let name = b.backend.name();
        let second: Box<dyn Backend> = match &b.context {
            Some(ctx) => Box::new(GpuBackend::from_context(ctx.clone())),
            None => Box::new(CpuBackend::new()),
        };
        let mut sp = SuperPoint::new(sp_graph.clone(), b.backend, SuperPointOptions::default());
        let sg_opts = SuperGlueOptions::default();
        let mut sg = SuperGlue::new(sg_graph.clone(), config.clone(), second, sg_opts);
        let mut counts = (0, 0, 0);
        let ms = try_median_ms(1, b.runs, || {
            let f0 = sp.detect(&frames[0])?;
            let f1 = sp.detect(&frames[1])?;
            let m = sg.match_sets(&KeypointSet::of(&f0, size), &KeypointSet::of(&f1, size))?;
            let matched = m.matches0.iter().flatten().count();
            counts = (f0.keypoints.len(), f1.keypoints.len(), matched);
            Ok(())
        })?;
        rows.push(Row {
            group: "matching".into(),
            name: format!(
                "SuperPoint ×2 + SuperGlue {}×{} ({} layers)",
                size.0, size.1, config.layers
            ),
            backend: name.clone(),
            median_ms: ms,
            gflops: None,
            note: format!(
                "{} + {} keypoints, {} matches (seeded weights)",
                counts.0, counts.1, counts.2
            ),
        });
        // SuperGlue alone on the keypoints of the pair, the plan already compiled.
        let f0 = sp.detect(&frames[0])?;
        let f1 = sp.detect(&frames[1])?;
        let (a, c) = (KeypointSet::of(&f0, size), KeypointSet::of(&f1, size));
        let ms = try_median_ms(1, b.runs, || sg.match_sets(&a, &c).map(|_| ()))?;
        rows.push(Row {
            group: "matching".into(),
            name: format!(
                "SuperGlue {}+{} keypoints ({} layers, {} Sinkhorn)",
                counts.0, counts.1, config.layers, config.sinkhorn_iterations
            ),
            backend: name,
            median_ms: ms,
            gflops: None,
            note: String::new(),
        });
    }
    Ok(rows)
}
