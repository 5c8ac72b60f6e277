//! GPU eq. (4) (seed 000 §V): `shaders/likelihood.wgsl` scores every particle in ONE dispatch
//! against a confidence map that is already on the GPU (e.g. [`GpuPlan::output_buffer`] of the
//! ToolNet-C plan: channel 1 of `[1, 2, h, w]`). The host sends each particle's convex silhouette
//! polygon (projection and hull are cheap on the CPU) and reads back only N_p likelihoods.
//!
//! [`gpu_twin_likelihood`] is the kernel's CPU twin (same f32 rasterisation arithmetic, same
//! span dilation), used by the parity tests; the fast CPU path of
//! [`super::likelihood::LikelihoodContext`] agrees with both within 1e-3.
//!
//! [`GpuPlan::output_buffer`]: crate::backend::gpu::GpuPlan::output_buffer

use super::likelihood::{ConfidenceMap, ParticleScene};
use super::tracker::LikelihoodEvaluator;
use crate::backend::gpu::kernels::{
    grid_1d, specialise, uniform_bytes, Kernel, Likelihood, LikelihoodSubgroup, WorkgroupReduction,
};
use crate::backend::gpu::uniforms::LikelihoodParams;
use crate::backend::gpu::GpuContext;
use crate::error::{Error, Result};
use crate::geometry::projection::PosedInstrument;
use crate::geometry::Camera;
use glam::{DVec2, DVec3};
use rayon::prelude::*;
use std::sync::Arc;

/// Workgroup size of the kernel (threads per particle; the shader's `WG`).
pub const WORKGROUP: u32 = 64;
/// Largest map height the kernel's workgroup span arrays hold (the shader's `MAX_ROWS`).
pub const MAX_ROWS: u32 = 1024;

/// Where the confidence plane lives on the GPU: `buffer[offset .. offset + width·height]`,
/// row-major f32.
#[derive(Clone, Copy, Debug)]
pub struct GpuMap<'a> {
    /// A storage buffer holding the plane.
    pub buffer: &'a wgpu::Buffer,
    /// Element (f32) offset of the plane; for channel `c` of an NCHW tensor with batch index
    /// `n`: `(n · C + c) · h · w`.
    pub offset: u64,
    /// Plane width.
    pub width: u32,
    /// Plane height.
    pub height: u32,
}

impl<'a> GpuMap<'a> {
    /// Channel `channel` of batch item `n` of an NCHW tensor of `shape` in `buffer`, checked
    /// against the buffer's size.
    pub fn nchw_channel(
        buffer: &'a wgpu::Buffer,
        shape: [usize; 4],
        n: usize,
        channel: usize,
    ) -> Result<Self> {
        let [bn, c, h, w] = shape;
        if n >= bn || channel >= c {
            return Err(Error::Shape(format!(
                "GPU map: item {n}, channel {channel} outside tensor {shape:?}"
            )));
        }
        let offset = ((n * c + channel) * h * w) as u64;
        let m = Self {
            buffer,
            offset,
            width: w as u32,
            height: h as u32,
        };
        m.check()?;
        Ok(m)
    }

    fn check(&self) -> Result<()> {
        let end = (self.offset + self.width as u64 * self.height as u64) * 4;
        if end > self.buffer.size() {
            return Err(Error::Shape(format!(
                "GPU map {}×{} at offset {} needs {end} bytes, the buffer has {}",
                self.width,
                self.height,
                self.offset,
                self.buffer.size()
            )));
        }
        if self.offset > u32::MAX as u64 {
            return Err(Error::Shape(format!(
                "GPU map offset {} exceeds u32",
                self.offset
            )));
        }
        if self.height > MAX_ROWS {
            return Err(Error::Shape(format!(
                "GPU likelihood: map height {} exceeds {MAX_ROWS} rows",
                self.height
            )));
        }
        Ok(())
    }
}

/// Persistent buffers and pipeline of the GPU likelihood.
pub struct GpuLikelihood {
    ctx: GpuContext,
    pipeline: Arc<wgpu::ComputePipeline>,
    verts: Option<wgpu::Buffer>,
    ranges: Option<wgpu::Buffer>,
    out: Option<wgpu::Buffer>,
    staging: Option<wgpu::Buffer>,
    fov: Option<wgpu::Buffer>,
    params: wgpu::Buffer,
    /// Poison written into the output before each dispatch (tests: NaN).
    pub poison: Option<f32>,
}

fn grow(
    ctx: &GpuContext,
    slot: &mut Option<wgpu::Buffer>,
    bytes: u64,
    usage: wgpu::BufferUsages,
    what: &str,
) -> Result<()> {
    let bytes = bytes.max(16).div_ceil(256) * 256;
    if slot.as_ref().is_some_and(|b| b.size() >= bytes) {
        return Ok(());
    }
    let lim = ctx.limits();
    if bytes > lim.max_storage_buffer_binding_size {
        return Err(Error::Gpu(format!(
            "{what}: {bytes} bytes exceed the storage binding limit {}",
            lim.max_storage_buffer_binding_size
        )));
    }
    *slot = Some(ctx.scoped(&format!("allocating {what}"), || {
        ctx.device().create_buffer(&wgpu::BufferDescriptor {
            label: Some(what),
            size: bytes,
            usage,
            mapped_at_creation: false,
        })
    })?);
    Ok(())
}

impl GpuLikelihood {
    /// Compiles the kernel on `ctx`, with the fastest workgroup reduction its device runs.
    pub fn new(ctx: GpuContext) -> Result<Self> {
        let reduction = WorkgroupReduction::best_for(&ctx);
        Self::with_reduction(ctx, reduction)
    }

    /// Compiles the kernel on `ctx` with the given reduction of its per-thread sums (the
    /// parity tests run both); [`WorkgroupReduction::Subgroup`] on a device without subgroups
    /// is an error.
    pub fn with_reduction(ctx: GpuContext, reduction: WorkgroupReduction) -> Result<Self> {
        let consts = [("WG", WORKGROUP), ("MAX_ROWS", MAX_ROWS)];
        let (name, src) = match reduction {
            WorkgroupReduction::Tree => (Likelihood::name(), Likelihood::SOURCE),
            WorkgroupReduction::Subgroup if ctx.has_subgroups() => {
                (LikelihoodSubgroup::name(), LikelihoodSubgroup::SOURCE)
            }
            WorkgroupReduction::Subgroup => {
                return Err(Error::Gpu(format!(
                    "GPU likelihood: the subgroup reduction needs subgroup operations, which '{}' \
                     was not opened with",
                    ctx.info().name
                )))
            }
        };
        let src = specialise(name, src, &consts)?;
        let pipeline = ctx.pipeline(name, &src, "main")?;
        let params = ctx.buffer_init(
            "likelihood params",
            &[0u8; std::mem::size_of::<LikelihoodParams>()],
            wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
        );
        Ok(Self {
            ctx,
            pipeline,
            verts: None,
            ranges: None,
            out: None,
            staging: None,
            fov: None,
            params,
            poison: None,
        })
    }

    /// The context.
    pub fn context(&self) -> &GpuContext {
        &self.ctx
    }

    /// Scores convex `polygons` (map pixel coordinates) against `map` with M_c spans `fov`
    /// (one per map row) and a `kernel × kernel` square; one dispatch in one submission, N_p
    /// floats read back.
    pub fn score_polygons(
        &mut self,
        map: GpuMap,
        fov: &[(i32, i32)],
        kernel: usize,
        polygons: &[Vec<DVec2>],
    ) -> Result<Vec<f32>> {
        let ctx = self.ctx.clone();
        let mut enc = ctx
            .device()
            .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                label: Some("likelihood"),
            });
        let pending = self.record(&mut enc, map, fov, kernel, polygons)?;
        if pending.n == 0 {
            return Ok(Vec::new());
        }
        ctx.scoped("likelihood submission", || ctx.submit(enc.finish()))?;
        self.read(pending)
    }

    /// Uploads `polygons` and records their one likelihood dispatch, and the copy of the
    /// scores to the readback buffer, into the caller's `encoder` (see
    /// [`GpuLikelihood::score_polygons`]); after the caller has submitted it,
    /// [`GpuLikelihood::read`] returns the scores. `map` may be written earlier in the same
    /// encoder (a CNN plan recorded just before, [`crate::backend::gpu::GpuPlan::record`]).
    pub fn record(
        &mut self,
        encoder: &mut wgpu::CommandEncoder,
        map: GpuMap,
        fov: &[(i32, i32)],
        kernel: usize,
        polygons: &[Vec<DVec2>],
    ) -> Result<PendingScores> {
        map.check()?;
        if fov.len() != map.height as usize {
            return Err(Error::Shape(format!(
                "GPU likelihood: {} M_c rows for a map of height {}",
                fov.len(),
                map.height
            )));
        }
        if kernel.is_multiple_of(2) {
            return Err(Error::Invalid(format!(
                "likelihood kernel size must be odd, got {kernel}"
            )));
        }
        let n = polygons.len();
        if n == 0 {
            return Ok(PendingScores { n });
        }
        let mut verts: Vec<f32> = Vec::new();
        let mut ranges: Vec<u32> = Vec::with_capacity(2 * n);
        for p in polygons {
            ranges.push((verts.len() / 2) as u32);
            ranges.push(p.len() as u32);
            for v in p {
                verts.push(v.x as f32);
                verts.push(v.y as f32);
            }
        }
        if verts.is_empty() {
            verts.extend([0.0, 0.0]);
        }
        let fov_words: Vec<i32> = fov.iter().flat_map(|&(s, e)| [s, e]).collect();
        let st = wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_DST;
        let ctx = self.ctx.clone();
        grow(
            &ctx,
            &mut self.verts,
            verts.len() as u64 * 4,
            st,
            "likelihood vertices",
        )?;
        grow(
            &ctx,
            &mut self.ranges,
            ranges.len() as u64 * 4,
            st,
            "likelihood ranges",
        )?;
        grow(
            &ctx,
            &mut self.fov,
            fov_words.len() as u64 * 4,
            st,
            "likelihood fov",
        )?;
        grow(
            &ctx,
            &mut self.out,
            n as u64 * 4,
            st | wgpu::BufferUsages::COPY_SRC,
            "likelihood out",
        )?;
        grow(
            &ctx,
            &mut self.staging,
            n as u64 * 4,
            wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
            "likelihood staging",
        )?;
        let (vb, rb, fb, ob, sb) = (
            self.verts.as_ref().unwrap(),
            self.ranges.as_ref().unwrap(),
            self.fov.as_ref().unwrap(),
            self.out.as_ref().unwrap(),
            self.staging.as_ref().unwrap(),
        );
        let q = ctx.queue();
        q.write_buffer(vb, 0, bytemuck::cast_slice(&verts));
        q.write_buffer(rb, 0, bytemuck::cast_slice(&ranges));
        q.write_buffer(fb, 0, bytemuck::cast_slice(&fov_words));
        let params = LikelihoodParams {
            width: map.width,
            height: map.height,
            map_offset: map.offset as u32,
            n_particles: n as u32,
            radius: (kernel / 2) as i32,
            _pad0: 0,
            _pad1: 0,
            _pad2: 0,
        };
        q.write_buffer(&self.params, 0, uniform_bytes::<Likelihood>(&params));
        if let Some(v) = self.poison {
            ctx.fill_f32(ob, n, v);
        }
        let grid = grid_1d(
            n as u64 * WORKGROUP as u64,
            WORKGROUP,
            ctx.limits().max_compute_workgroups_per_dimension,
        )?;
        let pipeline = self.pipeline.clone();
        let params = &self.params;
        ctx.scoped("likelihood dispatch", || {
            let bg = ctx.device().create_bind_group(&wgpu::BindGroupDescriptor {
                label: Some("likelihood"),
                layout: &pipeline.get_bind_group_layout(0),
                entries: &[
                    wgpu::BindGroupEntry {
                        binding: 0,
                        resource: map.buffer.as_entire_binding(),
                    },
                    wgpu::BindGroupEntry {
                        binding: 1,
                        resource: vb.as_entire_binding(),
                    },
                    wgpu::BindGroupEntry {
                        binding: 2,
                        resource: rb.as_entire_binding(),
                    },
                    wgpu::BindGroupEntry {
                        binding: 3,
                        resource: fb.as_entire_binding(),
                    },
                    wgpu::BindGroupEntry {
                        binding: 4,
                        resource: ob.as_entire_binding(),
                    },
                    wgpu::BindGroupEntry {
                        binding: 5,
                        resource: params.as_entire_binding(),
                    },
                ],
            });
            {
                let mut pass = encoder.begin_compute_pass(&wgpu::ComputePassDescriptor {
                    label: Some("likelihood"),
                    timestamp_writes: None,
                });
                pass.set_pipeline(&pipeline);
                pass.set_bind_group(0, &bg, &[]);
                pass.dispatch_workgroups(grid.0, grid.1, grid.2);
            }
            encoder.copy_buffer_to_buffer(ob, 0, sb, 0, n as u64 * 4);
        })?;
        Ok(PendingScores { n })
    }

    /// The scores of a [`GpuLikelihood::record`] whose encoder has been submitted (waits for
    /// the GPU).
    pub fn read(&self, pending: PendingScores) -> Result<Vec<f32>> {
        let mut out = vec![0.0f32; pending.n];
        if let (Some(sb), true) = (self.staging.as_ref(), pending.n > 0) {
            self.ctx.read_mapped(&mut [(sb, &mut out[..])])?;
        }
        Ok(out)
    }

    /// Scores particle `offsets` of `scene` (polygons built on the CPU with rayon).
    pub fn score(
        &mut self,
        map: GpuMap,
        scene: &ParticleScene,
        offsets: &[DVec3],
    ) -> Result<Vec<f64>> {
        if map.width != scene.camera.width || map.height != scene.camera.height {
            return Err(Error::Shape(format!(
                "GPU map is {}×{} but the scene camera is {}×{}",
                map.width, map.height, scene.camera.width, scene.camera.height
            )));
        }
        let polys = silhouettes(&scene.camera, &scene.posed, offsets);
        let kernel = scene.context.kernel();
        Ok(self
            .score_polygons(map, scene.context.fov_spans(), kernel, &polys)?
            .into_iter()
            .map(f64::from)
            .collect())
    }
}

/// The scores a [`GpuLikelihood::record`] will read back once its encoder is submitted.
#[derive(Debug)]
#[must_use = "read the scores with GpuLikelihood::read after submitting"]
pub struct PendingScores {
    n: usize,
}

/// The silhouette polygons (camera pixel coordinates) of `posed` shifted by each of `offsets`
/// (rayon over offsets), as [`GpuLikelihood::record`] takes them.
pub fn silhouettes(camera: &Camera, posed: &PosedInstrument, offsets: &[DVec3]) -> Vec<Vec<DVec2>> {
    offsets
        .par_iter()
        .map(|&e| posed.silhouette(camera, e).polygon)
        .collect()
}

/// CPU twin of the kernel for one polygon: identical f32 rasterisation, span dilation (hull of
/// the window's widened spans, or the pixel scan where they do not meet) and masked sums (f64
/// accumulation), eq. (4) edge cases included.
pub fn gpu_twin_likelihood(
    poly: &[DVec2],
    map: &ConfidenceMap,
    fov: &[(i32, i32)],
    kernel: usize,
) -> f64 {
    let (w, h) = (map.width as i32, map.height as i32);
    let p32: Vec<[f32; 2]> = poly.iter().map(|v| [v.x as f32, v.y as f32]).collect();
    let mut spans = vec![(0i32, 0i32); h as usize];
    for y in 0..h {
        let yc = y as f32;
        let (mut lo, mut hi) = (3.0e38f32, -3.0e38f32);
        let n = p32.len();
        for k in 0..n {
            let (a, b) = (p32[k], p32[(k + 1) % n]);
            let (pa, pb) = if a[1] > b[1] { (b, a) } else { (a, b) };
            if pa[1] <= yc && yc < pb[1] {
                let x = pa[0] + (yc - pa[1]) * (pb[0] - pa[0]) / (pb[1] - pa[1]);
                lo = lo.min(x);
                hi = hi.max(x);
            }
        }
        if n >= 3 && lo <= hi {
            let s = lo.ceil().clamp(0.0, w as f32) as i32;
            let e = hi.ceil().clamp(0.0, w as f32) as i32;
            let (s, e) = (s.max(fov[y as usize].0), e.min(fov[y as usize].1));
            if e > s {
                spans[y as usize] = (s, e);
            }
        }
    }
    let row = |y: i32, s: i32, e: i32| -> f64 {
        (s..e).map(|x| map.data[(y * w + x) as usize] as f64).sum()
    };
    let r = (kernel / 2) as i32;
    let (mut si, mut ci, mut sr, mut cr) = (0.0, 0i64, 0.0, 0i64);
    for y in 0..h {
        let (ms, me) = spans[y as usize];
        if me > ms {
            si += row(y, ms, me);
            ci += (me - ms) as i64;
        }
        let (mut ds, mut de) = (i32::MAX, -i32::MAX);
        let mut chained = true;
        let (mut ps, mut pe) = (0, 0);
        let window = (y - r).max(0)..=(y + r).min(h - 1);
        for yy in window.clone() {
            let (a, b) = spans[yy as usize];
            if b > a {
                if de > ds && a.max(ps) - b.min(pe) > 2 * r {
                    chained = false;
                }
                (ps, pe) = (a, b);
                ds = ds.min(a);
                de = de.max(b);
            }
        }
        if de > ds && !chained {
            // The widened spans do not form one interval: scan the row's pixels.
            let f = fov[y as usize];
            for x in (ds - r).max(0).max(f.0)..(de + r).min(w).min(f.1) {
                let near = window.clone().any(|yy| {
                    let (a, b) = spans[yy as usize];
                    b > a && a - r <= x && x < b + r
                });
                if near && !(ms <= x && x < me) {
                    sr += map.data[(y * w + x) as usize] as f64;
                    cr += 1;
                }
            }
        } else if de > ds {
            let f = fov[y as usize];
            let s = (ds - r).max(0).max(f.0);
            let e = (de + r).min(w).min(f.1);
            if e > s {
                if me > ms {
                    sr += row(y, s, ms) + row(y, me, e);
                    cr += ((ms - s) + (e - me)) as i64;
                } else {
                    sr += row(y, s, e);
                    cr += (e - s) as i64;
                }
            }
        }
    }
    if ci == 0 {
        return 0.0;
    }
    let inside = si / ci as f64;
    if cr == 0 {
        inside
    } else {
        inside - sr / cr as f64
    }
}

/// A [`LikelihoodEvaluator`] that uploads each frame's host map into its own GPU buffer and
/// scores on the GPU (the `--confidence DIR` path); a CNN plan's output buffer is scored in
/// place ([`super::device_map::DeviceMap`], through [`LikelihoodEvaluator::device_scorer`]).
pub struct GpuEvaluator {
    gpu: GpuLikelihood,
    map: Option<wgpu::Buffer>,
}

impl GpuEvaluator {
    /// Opens the kernel on `ctx`.
    pub fn new(ctx: GpuContext) -> Result<Self> {
        Ok(Self {
            gpu: GpuLikelihood::new(ctx)?,
            map: None,
        })
    }
}

impl LikelihoodEvaluator for GpuEvaluator {
    fn name(&self) -> String {
        format!("gpu: {}", self.gpu.context().describe())
    }
    fn evaluate(
        &mut self,
        scene: &ParticleScene,
        map: &ConfidenceMap,
        offsets: &[DVec3],
    ) -> Result<Vec<f64>> {
        let ctx = self.gpu.context().clone();
        grow(
            &ctx,
            &mut self.map,
            map.data.len() as u64 * 4,
            wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_DST,
            "confidence map",
        )?;
        let buf = self.map.as_ref().unwrap();
        ctx.upload_f32(buf, map.data);
        let gm = GpuMap {
            buffer: buf,
            offset: 0,
            width: map.width,
            height: map.height,
        };
        self.gpu.score(gm, scene, offsets)
    }
    fn device_scorer(&mut self) -> Option<&mut GpuLikelihood> {
        Some(&mut self.gpu)
    }
}
