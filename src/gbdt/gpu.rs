//! The Gabor filter bank on the GPU: `shaders/gabor.wgsl`, one dispatch for every filter, the
//! GPU twin of [`super::gabor::filter_cpu`] (same taps, same clamp-to-edge addressing, summed
//! directly where the CPU uses FFTs; the parity test in `tests/gbdt_model.rs` compares them on
//! odd sizes with poisoned outputs).

use super::gabor::GaborKernel;
use crate::backend::gpu::kernels::{specialise, uniform_bytes, Gabor, Kernel};
use crate::backend::gpu::uniforms::GaborParams;
use crate::backend::gpu::GpuContext;
use crate::error::{Error, Result};
use std::sync::Arc;

/// Pixels per workgroup (the shader's `WG`).
pub const WORKGROUP: u32 = 64;

/// The bank's taps on the GPU and the compiled kernel.
pub struct GpuGabor {
    ctx: GpuContext,
    pipeline: Arc<wgpu::ComputePipeline>,
    taps: wgpu::Buffer,
    table: wgpu::Buffer,
    filters: usize,
    /// Value written into the output before each dispatch (tests: NaN).
    pub poison: Option<f32>,
}

impl GpuGabor {
    /// Uploads `kernels` and compiles the shader on `ctx`.
    pub fn new(ctx: GpuContext, kernels: &[GaborKernel]) -> Result<Self> {
        if kernels.is_empty() {
            return Err(Error::Invalid("GPU Gabor: no kernels".into()));
        }
        let src = specialise(Gabor::name(), Gabor::SOURCE, &[("WG", WORKGROUP)])?;
        let pipeline = ctx.pipeline(Gabor::name(), &src, "main")?;
        let mut taps: Vec<f32> = Vec::new();
        let mut table: Vec<u32> = Vec::with_capacity(2 * kernels.len());
        for k in kernels {
            table.push((taps.len() / 2) as u32);
            table.push(k.radius as u32);
            for (r, i) in k.re.iter().zip(&k.im) {
                taps.push(*r);
                taps.push(*i);
            }
        }
        let taps = ctx.storage_f32("gabor taps", &taps);
        let table = ctx.buffer_init(
            "gabor table",
            bytemuck::cast_slice(&table),
            wgpu::BufferUsages::STORAGE,
        );
        Ok(Self {
            ctx,
            pipeline,
            taps,
            table,
            filters: kernels.len(),
            poison: None,
        })
    }

    /// Responses of every filter on the `width × height` grey plane: one plane per filter.
    pub fn filter(&self, grey: &[f32], width: usize, height: usize) -> Result<Vec<Vec<f32>>> {
        let pixels = width * height;
        if grey.len() != pixels || pixels == 0 {
            return Err(Error::Shape(format!(
                "GPU Gabor: {} grey values for a {width}×{height} image",
                grey.len()
            )));
        }
        let ctx = &self.ctx;
        let lim = ctx.limits();
        let out_len = pixels * self.filters;
        if out_len as u64 * 4 > lim.max_storage_buffer_binding_size {
            return Err(Error::Gpu(format!(
                "GPU Gabor: {width}×{height}×{} responses exceed the storage binding limit",
                self.filters
            )));
        }
        let groups = (pixels as u64).div_ceil(WORKGROUP as u64);
        let max = lim.max_compute_workgroups_per_dimension as u64;
        let (gx, gy) = if groups <= max {
            (groups, 1)
        } else {
            (max, groups.div_ceil(max))
        };
        if gy > max || self.filters as u64 > max {
            return Err(Error::Shape(format!(
                "GPU Gabor: a {width}×{height} image needs too many workgroups"
            )));
        }
        let input = ctx.storage_f32("gabor grey", grey);
        let out = ctx.device().create_buffer(&wgpu::BufferDescriptor {
            label: Some("gabor out"),
            size: out_len as u64 * 4,
            usage: wgpu::BufferUsages::STORAGE
                | wgpu::BufferUsages::COPY_SRC
                | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        if let Some(v) = self.poison {
            ctx.fill_f32(&out, out_len, v);
        }
        let params = ctx.buffer_init(
            "gabor params",
            uniform_bytes::<Gabor>(&GaborParams {
                width: width as u32,
                height: height as u32,
                filters: self.filters as u32,
                groups_x: gx as u32,
            }),
            wgpu::BufferUsages::UNIFORM,
        );
        ctx.scoped("gabor dispatch", || {
            let entries = [&input, &self.taps, &self.table, &out, &params];
            let entries: Vec<wgpu::BindGroupEntry> = entries
                .iter()
                .enumerate()
                .map(|(i, b)| wgpu::BindGroupEntry {
                    binding: i as u32,
                    resource: b.as_entire_binding(),
                })
                .collect();
            let bg = ctx.device().create_bind_group(&wgpu::BindGroupDescriptor {
                label: Some("gabor"),
                layout: &self.pipeline.get_bind_group_layout(0),
                entries: &entries,
            });
            let mut enc = ctx
                .device()
                .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                    label: Some("gabor"),
                });
            {
                let mut pass = enc.begin_compute_pass(&wgpu::ComputePassDescriptor {
                    label: Some("gabor"),
                    timestamp_writes: None,
                });
                pass.set_pipeline(&self.pipeline);
                pass.set_bind_group(0, &bg, &[]);
                pass.dispatch_workgroups(gx as u32, gy as u32, self.filters as u32);
            }
            ctx.submit(enc.finish());
        })?;
        let flat = ctx.read_buffer_f32(&out, out_len)?;
        Ok(flat.chunks(pixels).map(<[f32]>::to_vec).collect())
    }
}
