//! A frame whose confidence map S(I)₂ is channel 1 of a GPU plan's output (ToolNet-C's
//! `[1, 2, h, w]` softmax) and stays on the GPU. [`DeviceMap`] records the plan's forward pass
//! lazily, into the command encoder of the first GPU work that reads the map, so a
//! particle-filter frame is ONE queue submission ([`DeviceMap::submit_frame`]): the CNN, a copy
//! of the map rows the host-side tip check reads, and every particle likelihood of eq. (4)
//! scored in place ([`GpuLikelihood::record`]). Only those rows and N_p floats come back; the
//! whole map is read back only when asked ([`DeviceMap::host`]: the CNN and template modes,
//! overlays, metrics).

use super::gpu_likelihood::{GpuLikelihood, GpuMap};
use super::likelihood::ConfidenceMap;
use crate::backend::gpu::{GpuContext, GpuPlan};
use crate::backend::Plan;
use crate::error::{Error, Result};
use crate::tensor::Tensor;
use glam::DVec2;
use std::ops::Range;

/// The foreground channel of the plan's output.
const FOREGROUND: usize = 1;

/// One frame's map, where `plan` leaves it for `input`.
pub struct DeviceMap<'a> {
    plan: &'a GpuPlan,
    input: &'a Tensor,
    shape: [usize; 4],
    /// The forward pass is not yet submitted.
    forward_pending: bool,
    /// The whole plane, once read back.
    host: Option<Vec<f32>>,
}

/// What one [`DeviceMap::submit_frame`] read back.
#[derive(Clone, Debug, PartialEq)]
pub struct FrameReadback {
    /// The map rows copied out.
    pub rows: Range<usize>,
    /// Those rows, row-major, full width.
    pub row_data: Vec<f32>,
    /// One likelihood per polygon, in order.
    pub scores: Vec<f32>,
}

impl FrameReadback {
    /// A full-size plane holding the rows read back and zeros elsewhere: exact wherever a
    /// computation reads only those rows (the tip check's means inside silhouettes).
    pub fn plane(&self, width: usize, height: usize) -> Vec<f32> {
        let mut out = vec![0.0; width * height];
        out[self.rows.start * width..self.rows.end * width].copy_from_slice(&self.row_data);
        out
    }
}

impl<'a> DeviceMap<'a> {
    /// The map of `plan` run on `input` (not run yet: the first use records it). The plan's
    /// first output must be `[1, C ≥ 2, h, w]` with the foreground in channel 1.
    pub fn new(plan: &'a GpuPlan, input: &'a Tensor) -> Result<Self> {
        let shape = *plan
            .output_shapes()
            .first()
            .ok_or_else(|| Error::Invalid("GPU confidence map: the plan has no output".into()))?;
        if shape[0] != 1 || shape[1] <= FOREGROUND {
            return Err(Error::Shape(format!(
                "GPU confidence map: the plan's output is {shape:?}, expected [1, 2, h, w]"
            )));
        }
        if plan.input_shapes() != [input.shape()] {
            return Err(Error::Shape(format!(
                "GPU confidence map: input {:?} for a plan compiled for {:?}",
                input.shape(),
                plan.input_shapes()
            )));
        }
        Ok(Self {
            plan,
            input,
            shape,
            forward_pending: true,
            host: None,
        })
    }

    /// Map width.
    pub fn width(&self) -> u32 {
        self.shape[3] as u32
    }

    /// Map height.
    pub fn height(&self) -> u32 {
        self.shape[2] as u32
    }

    /// Whether the whole plane has been read back ([`DeviceMap::host`]).
    pub fn read_back(&self) -> bool {
        self.host.is_some()
    }

    /// The context the plan runs on.
    pub fn context(&self) -> &GpuContext {
        self.plan.context()
    }

    /// The plane in the plan's output buffer (valid once the forward pass is recorded).
    pub fn gpu_map(&self) -> Result<GpuMap<'a>> {
        GpuMap::nchw_channel(self.plan.output_buffer(0), self.shape, 0, FOREGROUND)
    }

    /// Records the forward pass into `encoder` unless an earlier submission ran it.
    fn record_forward(&self, encoder: &mut wgpu::CommandEncoder) -> Result<()> {
        if self.forward_pending {
            self.plan.record(encoder, &[self.input])?;
        }
        Ok(())
    }

    /// Records a copy of map rows `rows` into a new readback buffer.
    fn record_rows(
        &self,
        encoder: &mut wgpu::CommandEncoder,
        rows: &Range<usize>,
    ) -> Result<wgpu::Buffer> {
        let w = self.shape[3] as u64;
        let gm = self.gpu_map()?;
        let bytes = (rows.len() as u64 * w * 4).max(4);
        let staging = self
            .context()
            .device()
            .create_buffer(&wgpu::BufferDescriptor {
                label: Some("confidence rows readback"),
                size: bytes,
                usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
                mapped_at_creation: false,
            });
        if !rows.is_empty() {
            let from = (gm.offset + rows.start as u64 * w) * 4;
            encoder.copy_buffer_to_buffer(gm.buffer, from, &staging, 0, rows.len() as u64 * w * 4);
        }
        Ok(staging)
    }

    fn encoder(&self) -> wgpu::CommandEncoder {
        self.context()
            .device()
            .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                label: Some("fused frame"),
            })
    }

    fn check_rows(&self, rows: &Range<usize>) -> Result<()> {
        if rows.start > rows.end || rows.end > self.shape[2] {
            return Err(Error::Shape(format!(
                "GPU confidence map: rows {rows:?} outside a map of height {}",
                self.shape[2]
            )));
        }
        Ok(())
    }

    /// The whole plane on the host (read back once, in one submission with the forward pass
    /// when that has not run yet; cached).
    pub fn host(&mut self) -> Result<ConfidenceMap<'_>> {
        if self.host.is_none() {
            let rows = 0..self.shape[2];
            let ctx = self.context().clone();
            let mut enc = self.encoder();
            let staging = ctx.scoped("reading the confidence map back", || -> Result<_> {
                self.record_forward(&mut enc)?;
                let staging = self.record_rows(&mut enc, &rows)?;
                ctx.submit(enc.finish());
                Ok(staging)
            })??;
            self.forward_pending = false;
            let mut plane = vec![0.0; self.shape[2] * self.shape[3]];
            ctx.read_mapped(&mut [(&staging, &mut plane[..])])?;
            self.host = Some(plane);
        }
        let data = self.host.as_deref().expect("read back above");
        ConfidenceMap::new(self.width(), self.height(), data, "GPU confidence map")
    }

    /// One submission for a particle-filter frame: the forward pass (unless it already ran),
    /// a copy of map rows `rows` and the likelihoods of `polygons` (M_c spans `fov`,
    /// `kernel × kernel` square) on `scorer`, which must share the plan's device. Rows already
    /// read back by [`DeviceMap::host`] come from the host copy; with no rows and no polygons
    /// nothing is submitted.
    pub fn submit_frame(
        &mut self,
        scorer: &mut GpuLikelihood,
        rows: Range<usize>,
        fov: &[(i32, i32)],
        kernel: usize,
        polygons: &[Vec<DVec2>],
    ) -> Result<FrameReadback> {
        self.check_rows(&rows)?;
        if !scorer.context().same_device(self.context()) {
            return Err(Error::Gpu(format!(
                "GPU confidence map: the likelihood kernel runs on another device ({}) than the CNN plan ({})",
                scorer.context().describe(),
                self.context().describe()
            )));
        }
        let w = self.shape[3];
        let cached = self
            .host
            .as_ref()
            .map(|plane| plane[rows.start * w..rows.end * w].to_vec());
        let copy_rows = cached.is_none() && !rows.is_empty();
        if !copy_rows && polygons.is_empty() {
            return Ok(FrameReadback {
                row_data: cached.unwrap_or_default(),
                rows,
                scores: Vec::new(),
            });
        }
        let ctx = self.context().clone();
        let gm = self.gpu_map()?;
        let mut enc = self.encoder();
        let (staging, pending) = ctx.scoped("submitting the fused frame", || -> Result<_> {
            self.record_forward(&mut enc)?;
            let staging = if copy_rows {
                Some(self.record_rows(&mut enc, &rows)?)
            } else {
                None
            };
            let pending = scorer.record(&mut enc, gm, fov, kernel, polygons)?;
            ctx.submit(enc.finish());
            Ok((staging, pending))
        })??;
        self.forward_pending = false;
        let scores = scorer.read(pending)?;
        let row_data = match (cached, staging) {
            (Some(c), _) => c,
            (None, Some(b)) => {
                let mut d = vec![0.0; rows.len() * w];
                ctx.read_mapped(&mut [(&b, &mut d[..])])?;
                d
            }
            (None, None) => Vec::new(),
        };
        Ok(FrameReadback {
            rows,
            row_data,
            scores,
        })
    }
}
