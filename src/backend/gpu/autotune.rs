//! The conv kernels' [`Tiling`] chosen per adapter: for each fast conv path (dense 3×3,
//! pointwise, depthwise 3×3) a few candidate kernels and tiles — the register-blocked lavapipe
//! defaults among them, the pointwise GEMM with its weights in storage or in uniform windows,
//! the register-blocked kernels reading texels (`super::texels`) —
//! are timed on a representative probe conv, and the fastest is kept.
//! The result is cached in-process by adapter (name, backend, driver), so only the first plan
//! compiled on an adapter pays for the tuning (about five seconds on lavapipe, less on a GPU).
//!
//! With `FUSIONSEG_GPU_TUNE_LOG=1` every candidate's time is printed to stderr.

use super::context::GpuContext;
use super::kernels::{DepthwiseTile, GemmTile, Tiling};
use super::plan::{GpuBackend, GpuPlan};
use crate::backend::Plan;
use crate::error::Result;
use crate::nn::graph::{Activation, Conv2d, Graph, Op};
use crate::tensor::{Shape, Tensor};
use std::collections::HashMap;
use std::sync::{Mutex, OnceLock};
use std::time::Instant;

/// Timed runs per candidate (after one warm-up run); the fastest run is compared (on a
/// shared machine the noise only ever adds time).
const RUNS: usize = 5;

/// A later candidate replaces the fastest so far only when it is at least this much faster
/// (the register-blocked defaults come first), so timing noise does not flip the choice.
const MARGIN: f64 = 0.9;

/// Uniform weight windows of the pointwise candidates that take them (vec4s): 64 KiB, the
/// uniform binding every WebGPU device allows.
const WINDOW: u32 = 4096;

/// The tiling for the adapter of `ctx`: tuned on the first call for that adapter in this
/// process, then taken from the cache.
pub fn tuned_tiling(ctx: &GpuContext) -> Tiling {
    static CACHE: OnceLock<Mutex<HashMap<String, Tiling>>> = OnceLock::new();
    let info = ctx.info();
    let key = format!(
        "{} ({:?}, {} {})",
        info.name, info.backend, info.driver, info.driver_info
    );
    // Held while tuning, so concurrent first compiles tune once.
    let mut cache = CACHE
        .get_or_init(Default::default)
        .lock()
        .unwrap_or_else(|e| e.into_inner());
    if let Some(t) = cache.get(&key) {
        return *t;
    }
    let tiling = tune(ctx);
    cache.insert(key, tiling);
    tiling
}

/// A conv path the tuner chooses a kernel for.
#[derive(Clone, Copy, Debug)]
enum Probe {
    Dense,
    Pointwise,
    Depthwise,
}

impl Probe {
    /// `(in channels, out channels, kernel, groups)` of the probe conv, and its spatial size
    /// on a software adapter (50 MFLOP pointwise, 450 MFLOP dense — with fewer than the models'
    /// 64 channels the wider texel blocks rank last on lavapipe although they win on the models —
    /// and a few MB of depthwise input: big enough to rank the kernels as the models' sizes do,
    /// small enough to tune in seconds).
    fn conv(self) -> ((usize, usize, usize, usize), (usize, usize)) {
        match self {
            Probe::Dense => ((64, 64, 3, 1), (96, 64)),
            Probe::Pointwise => ((64, 128, 1, 1), (64, 48)),
            Probe::Depthwise => ((64, 64, 3, 64), (128, 96)),
        }
    }

    /// The probe graph, `chain` identical convs in a row (so one dispatch's launch cost does
    /// not dominate on a fast GPU), and its input shape; spatial size `wh`, or the software
    /// size of [`Probe::conv`] when `None`.
    fn graph(self, chain: usize, wh: Option<(usize, usize)>) -> (Graph, Shape) {
        let ((ic, oc, k, groups), small) = self.conv();
        let wh = wh.unwrap_or(small);
        let mut g = Graph::new();
        let mut x = g.input("x", ic);
        for i in 0..chain {
            let cin = if i == 0 { ic } else { oc };
            let conv = Conv2d {
                weight: Tensor::random([oc, cin / groups, k, k], 11 + i as u64, -0.1, 0.1),
                bias: Some(vec![0.01; oc]),
                stride: 1,
                padding: k / 2,
                groups,
                activation: Activation::Relu,
                dilation: 1,
            };
            x = g.push(&format!("probe{i}"), Op::Conv2d(conv), vec![x]);
        }
        g.output(x);
        (g, [1, ic, wh.1, wh.0])
    }

    /// The candidates: `base` with this path's kernel and tile fields varied.
    fn candidates(self, base: Tiling) -> Vec<Tiling> {
        let gemm = |bm, bn, bk, tm, tn| Some(GemmTile { bm, bn, bk, tm, tn });
        // Workgroup tiles for GPUs: small and square, mid-size, big register blocks.
        let gemms = [
            gemm(32, 32, 32, 8, 4),
            gemm(64, 64, 16, 4, 4),
            gemm(64, 128, 8, 8, 8),
        ];
        let dw = |wg, xb, yb| Some(DepthwiseTile { wg, xb, yb });
        match self {
            Probe::Dense => {
                // Register blocks of (channels, pixels) per thread; (4, 8) is lavapipe's best.
                let blocked = [
                    (8, 4, (8, 8)),
                    (4, 8, (8, 8)),
                    (4, 8, (16, 4)),
                    (4, 4, (8, 8)),
                ];
                let blocked = blocked.map(|(ocb, xb, wg)| Tiling {
                    dense_ocb: ocb,
                    dense_xb: xb,
                    dense_wg: wg,
                    dense_gemm: None,
                    dense_texel: false,
                    ..base
                });
                // The same kernel reading texels: input fetches are cheap there, so wider
                // blocks pay off the weight fetches.
                let texel = [(4, 8, (8, 8)), (4, 12, (8, 8))];
                let texel = texel.map(|(ocb, xb, wg)| Tiling {
                    dense_ocb: ocb,
                    dense_xb: xb,
                    dense_wg: wg,
                    dense_gemm: None,
                    dense_texel: true,
                    ..base
                });
                let tiled = gemms.map(|dense_gemm| Tiling { dense_gemm, ..base });
                blocked.into_iter().chain(texel).chain(tiled).collect()
            }
            Probe::Pointwise => {
                let blocked = [
                    (32, 4, 64, None),
                    (32, 4, 128, None),
                    (16, 4, 128, None),
                    (32, 4, 64, Some(WINDOW)),
                    (32, 4, 128, Some(WINDOW)),
                ];
                let blocked = blocked.map(|(ocb, pb, wg, window)| Tiling {
                    pw_ocb: ocb,
                    pw_pb: pb,
                    pw_wg: wg,
                    pw_window: window,
                    pw_gemm: None,
                    pw_texel: false,
                    ..base
                });
                let texel = [(32, 4, 64), (32, 4, 128)];
                let texel = texel.map(|(ocb, pb, wg)| Tiling {
                    pw_ocb: ocb,
                    pw_pb: pb,
                    pw_wg: wg,
                    pw_window: None,
                    pw_gemm: None,
                    pw_texel: true,
                    ..base
                });
                let tiled = gemms.map(|pw_gemm| Tiling { pw_gemm, ..base });
                blocked.into_iter().chain(texel).chain(tiled).collect()
            }
            Probe::Depthwise => {
                let unrolled = Tiling {
                    dw_3x3: true,
                    dw_tile: None,
                    dw_texel: false,
                    ..base
                };
                let unrolled_texel = Tiling {
                    dw_texel: true,
                    ..unrolled
                };
                let direct = [8, 4].map(|xb| Tiling {
                    dw_xb: xb,
                    dw_3x3: false,
                    dw_tile: None,
                    ..base
                });
                let tiles = [
                    dw((8, 8), 4, 2),
                    dw((16, 4), 4, 2),
                    dw((8, 8), 8, 2),
                    dw((16, 16), 2, 2),
                ];
                let tiled = tiles.map(|dw_tile| Tiling {
                    dw_3x3: false,
                    dw_tile,
                    ..base
                });
                [unrolled, unrolled_texel]
                    .into_iter()
                    .chain(direct)
                    .chain(tiled)
                    .collect()
            }
        }
    }

    /// Copies this path's fields from `from` into `into`.
    fn adopt(self, into: &mut Tiling, from: &Tiling) {
        match self {
            Probe::Dense => {
                into.dense_ocb = from.dense_ocb;
                into.dense_xb = from.dense_xb;
                into.dense_wg = from.dense_wg;
                into.dense_gemm = from.dense_gemm;
                into.dense_texel = from.dense_texel;
            }
            Probe::Pointwise => {
                into.pw_ocb = from.pw_ocb;
                into.pw_pb = from.pw_pb;
                into.pw_wg = from.pw_wg;
                into.pw_window = from.pw_window;
                into.pw_gemm = from.pw_gemm;
                into.pw_texel = from.pw_texel;
            }
            Probe::Depthwise => {
                into.dw_xb = from.dw_xb;
                into.dw_wg = from.dw_wg;
                into.dw_3x3 = from.dw_3x3;
                into.dw_tile = from.dw_tile;
                into.dw_texel = from.dw_texel;
            }
        }
    }
}

/// Times every candidate of every path and combines the fastest of each. A candidate that
/// fails to compile or run on this adapter (a limit lower than the shaders assume) is
/// skipped; with none left a path keeps the defaults.
fn tune(ctx: &GpuContext) -> Tiling {
    let log = std::env::var("FUSIONSEG_GPU_TUNE_LOG").is_ok_and(|v| v == "1");
    let software = ctx.info().device_type == wgpu::DeviceType::Cpu;
    // A software rasterizer gets a probe it runs in milliseconds; a GPU a bigger chain.
    let (chain, wh) = if software {
        (1, None)
    } else {
        (8, Some((160, 128)))
    };
    let started = Instant::now();
    let mut best = Tiling::default();
    for probe in [Probe::Dense, Probe::Pointwise, Probe::Depthwise] {
        let (g, shape) = probe.graph(chain, wh);
        let x = Tensor::random(shape, 5, -1.0, 1.0);
        let mut timed: Vec<(Tiling, GpuPlan, Vec<f64>)> = Vec::new();
        for cand in probe.candidates(best) {
            match warm_plan(ctx, cand, &g, shape, &x) {
                Ok(plan) => timed.push((cand, plan, Vec::with_capacity(RUNS))),
                Err(e) if log => eprintln!("gpu tune {probe:?}: {cand:?} skipped: {e}"),
                Err(_) => {}
            }
        }
        // Round-robin, so a slow spell of a shared machine hits every candidate alike.
        for _ in 0..RUNS {
            for (_, plan, times) in &mut timed {
                let t0 = Instant::now();
                if plan
                    .run_on_device(&[&x])
                    .and_then(|()| ctx.wait_idle())
                    .is_ok()
                {
                    times.push(t0.elapsed().as_secs_f64() * 1e3);
                }
            }
        }
        let mut fastest: Option<(f64, Tiling)> = None;
        for (cand, _, times) in timed {
            if times.len() < RUNS {
                continue;
            }
            let ms = times.iter().copied().fold(f64::INFINITY, f64::min);
            if log {
                eprintln!("gpu tune {probe:?}: {ms:.3} ms {cand:?}");
            }
            if fastest.is_none_or(|(f, _)| ms < MARGIN * f) {
                fastest = Some((ms, cand));
            }
        }
        if let Some((_, t)) = fastest {
            probe.adopt(&mut best, &t);
        }
    }
    if log {
        let s = started.elapsed().as_secs_f64();
        eprintln!("gpu tune: {} -> {best:?} in {s:.1} s", ctx.describe());
    }
    best
}

/// The probe `g` compiled with `tiling` and run once (pipelines built, buffers touched).
fn warm_plan(
    ctx: &GpuContext,
    tiling: Tiling,
    g: &Graph,
    shape: Shape,
    x: &Tensor,
) -> Result<GpuPlan> {
    let backend = GpuBackend::from_context(ctx.clone()).with_tiling(tiling)?;
    let mut plan = backend.compile_gpu(g, &[shape])?;
    plan.run(&[x])?;
    Ok(plan)
}
