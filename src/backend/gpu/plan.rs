//! [`GpuBackend`] and [`GpuPlan`]: a graph compiled for the GPU with every buffer, pipeline and
//! bind group created once; a run is one upload per input, one command submission for the whole
//! graph, and a readback of the outputs only.

use super::autotune;
use super::context::GpuContext;
use super::kernel::{pipeline_of, Kernel, KernelPipeline, UniformSlot};
use super::kernels::{self, activation_code, check_grid, grid_1d, specialise, ConvPath, Tiling};
use super::texels;
use super::uniforms::*;
use crate::backend::cpu::gating::broadcast_strides;
use crate::backend::cpu::ops::{align_corners_scale, resize_scale};
use crate::backend::{Backend, Plan};
use crate::error::{Error, Result};
use crate::nn::graph::{Conv2d, ConvTranspose2d, Graph, NodeId, Op, ResizeMode};
use crate::nn::liveness::Liveness;
use crate::tensor::{Shape, Tensor};
use std::num::NonZeroU64;
use std::sync::Arc;

/// The GPU backend: compiles graphs into [`GpuPlan`]s on one [`GpuContext`].
#[derive(Clone, Debug)]
pub struct GpuBackend {
    ctx: GpuContext,
    /// `None`: the adapter's tuned tiling ([`autotune::tuned_tiling`]), resolved at compile.
    tiling: Option<Tiling>,
    generic_convs: bool,
}

impl GpuBackend {
    /// A backend on the adapter [`GpuContext::new`] selects.
    pub fn new() -> Result<Self> {
        Ok(Self::from_context(GpuContext::new()?))
    }

    /// A backend on an existing context (shared device, or a caller's own wgpu device).
    pub fn from_context(ctx: GpuContext) -> Self {
        Self {
            ctx,
            tiling: None,
            generic_convs: false,
        }
    }

    /// Uses `tiling` for the conv kernels of plans compiled from now on (instead of the
    /// adapter's tuned one; tests force each conv path this way).
    pub fn with_tiling(mut self, tiling: Tiling) -> Result<Self> {
        tiling.validate()?;
        self.tiling = Some(tiling);
        Ok(self)
    }

    /// The tiling plans compile with: the one given to [`GpuBackend::with_tiling`], else the
    /// adapter's, tuned on the first call in this process ([`autotune::tuned_tiling`]).
    pub fn tiling(&self) -> Tiling {
        self.tiling
            .unwrap_or_else(|| autotune::tuned_tiling(&self.ctx))
    }

    /// Runs every conv on the generic one-output-per-thread kernel (tests compare the fast
    /// paths against it and against the CPU).
    pub fn with_generic_convs(mut self, on: bool) -> Self {
        self.generic_convs = on;
        self
    }

    /// The context plans run on.
    pub fn context(&self) -> &GpuContext {
        &self.ctx
    }

    /// Compiles `graph` for `input_shapes` into a concrete [`GpuPlan`].
    pub fn compile_gpu(&self, graph: &Graph, input_shapes: &[Shape]) -> Result<GpuPlan> {
        Compiler::new(self)?.compile(graph, input_shapes)
    }
}

impl Backend for GpuBackend {
    fn name(&self) -> String {
        format!("gpu: {}", self.ctx.describe())
    }

    fn compile(&self, graph: &Graph, input_shapes: &[Shape]) -> Result<Box<dyn Plan>> {
        Ok(Box::new(self.compile_gpu(graph, input_shapes)?))
    }
}

/// One dispatch of the plan.
#[derive(Clone)]
struct Step {
    pipeline: Arc<wgpu::ComputePipeline>,
    bind_group: wgpu::BindGroup,
    grid: (u32, u32, u32),
}

/// One command of the plan, in recording order.
enum Command {
    Dispatch(Step),
    /// Copies the first `floats` floats of activation buffer `buf` into input texture
    /// `texture` (read by the next texel conv, [`texels`]).
    Texels {
        buf: usize,
        texture: usize,
        floats: usize,
    },
}

/// A graph compiled for the GPU. Dropping it returns its buffers to the context's pool.
pub struct GpuPlan {
    ctx: GpuContext,
    input_shapes: Vec<Shape>,
    /// Graph input names, for errors.
    input_names: Vec<String>,
    output_shapes: Vec<Shape>,
    /// Pooled activation buffers (inputs, intermediates, outputs), shared between nodes whose
    /// lifetimes do not overlap.
    bufs: Vec<wgpu::Buffer>,
    /// `bufs` index of each graph input.
    input_bufs: Vec<usize>,
    /// `bufs` index of each graph output.
    output_bufs: Vec<usize>,
    /// Readback buffers, one per output.
    staging: Vec<wgpu::Buffer>,
    steps: Vec<Command>,
    /// The texel convs' input textures, filled by [`Command::Texels`].
    input_textures: Vec<wgpu::Texture>,
    /// Weights, biases and uniforms (kept alive with the bind groups that use them).
    _constants: Vec<wgpu::Buffer>,
    /// The texel convs' weights.
    _weight_textures: Vec<wgpu::Texture>,
    conv_paths: Vec<(String, ConvPath)>,
}

impl std::fmt::Debug for GpuPlan {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("GpuPlan")
            .field("inputs", &self.input_shapes)
            .field("outputs", &self.output_shapes)
            .field("dispatches", &self.dispatch_count())
            .field("buffers", &self.bufs.len())
            .finish()
    }
}

impl GpuPlan {
    /// The context the plan runs on.
    pub fn context(&self) -> &GpuContext {
        &self.ctx
    }

    /// Number of compute dispatches per run.
    pub fn dispatch_count(&self) -> usize {
        self.steps
            .iter()
            .filter(|c| matches!(c, Command::Dispatch(_)))
            .count()
    }

    /// Number of activation buffers the plan holds (intermediates share buffers).
    pub fn buffer_count(&self) -> usize {
        self.bufs.len()
    }

    /// The kernel each conv node runs on, by node name.
    pub fn conv_paths(&self) -> &[(String, ConvPath)] {
        &self.conv_paths
    }

    /// Fills every activation buffer of the plan with `value` (tests poison with NaN so any
    /// element a kernel fails to write shows up).
    pub fn poison(&self, value: f32) {
        for b in &self.bufs {
            self.ctx.fill_f32(b, (b.size() / 4) as usize, value);
        }
    }

    /// The GPU buffer holding output `i` after [`GpuPlan::run_on_device`] (or `run`): NCHW
    /// `f32`, tightly packed, `output_shapes()[i]` elements from offset 0 (the buffer may be
    /// larger). Panics when `i` is not an output index.
    pub fn output_buffer(&self, i: usize) -> &wgpu::Buffer {
        &self.bufs[self.output_bufs[i]]
    }

    /// Uploads `inputs` and submits the whole graph, leaving the outputs on the GPU (read them
    /// with [`GpuPlan::output_buffer`] in a later submission on the same queue).
    pub fn run_on_device(&mut self, inputs: &[&Tensor]) -> Result<()> {
        self.submit(inputs, false)
    }

    /// Uploads `inputs` and records the whole graph into the caller's `encoder` (compute
    /// passes, and the texel convs' input copies between them), so other GPU work that reads [`GpuPlan::output_buffer`] can follow it in the same
    /// submission. Nothing runs until the caller submits the encoder on this plan's queue.
    pub fn record(&self, encoder: &mut wgpu::CommandEncoder, inputs: &[&Tensor]) -> Result<()> {
        if inputs.len() != self.input_shapes.len() {
            return Err(Error::Shape(format!(
                "plan run: {} inputs given, the plan was compiled for {} ({:?})",
                inputs.len(),
                self.input_shapes.len(),
                self.input_shapes
            )));
        }
        for (k, ((t, want), name)) in inputs
            .iter()
            .zip(&self.input_shapes)
            .zip(&self.input_names)
            .enumerate()
        {
            if t.shape() != *want {
                return Err(Error::Shape(format!(
                    "plan run: input {k} ('{name}') has shape {:?}, the plan was compiled for {want:?}",
                    t.shape()
                )));
            }
        }
        for (t, &b) in inputs.iter().zip(&self.input_bufs) {
            self.ctx.upload_f32(&self.bufs[b], t.data());
        }
        let mut next = 0;
        while next < self.steps.len() {
            if let Command::Texels {
                buf,
                texture,
                floats,
            } = self.steps[next]
            {
                let texture = &self.input_textures[texture];
                texels::record_copy(encoder, &self.bufs[buf], texture, floats);
                next += 1;
                continue;
            }
            // The dispatches up to the next copy share one pass.
            let mut pass = encoder.begin_compute_pass(&wgpu::ComputePassDescriptor {
                label: Some("plan"),
                timestamp_writes: None,
            });
            while let Some(Command::Dispatch(s)) = self.steps.get(next) {
                pass.set_pipeline(&s.pipeline);
                pass.set_bind_group(0, &s.bind_group, &[]);
                pass.dispatch_workgroups(s.grid.0, s.grid.1, s.grid.2);
                next += 1;
            }
        }
        Ok(())
    }

    fn submit(&self, inputs: &[&Tensor], readback: bool) -> Result<()> {
        let ctx = &self.ctx;
        let mut enc = ctx
            .device()
            .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                label: Some("plan"),
            });
        ctx.scoped("running the plan", || {
            self.record(&mut enc, inputs)?;
            if readback {
                for (k, (&b, shape)) in self.output_bufs.iter().zip(&self.output_shapes).enumerate()
                {
                    let bytes = numel(shape) as u64 * 4;
                    enc.copy_buffer_to_buffer(&self.bufs[b], 0, &self.staging[k], 0, bytes);
                }
            }
            ctx.submit(enc.finish());
            Ok(())
        })?
    }
}

impl Plan for GpuPlan {
    fn input_shapes(&self) -> &[Shape] {
        &self.input_shapes
    }

    fn output_shapes(&self) -> &[Shape] {
        &self.output_shapes
    }

    fn run(&mut self, inputs: &[&Tensor]) -> Result<Vec<Tensor>> {
        self.submit(inputs, true)?;
        let mut outs: Vec<Vec<f32>> = self
            .output_shapes
            .iter()
            .map(|s| vec![0.0; numel(s)])
            .collect();
        let mut targets: Vec<(&wgpu::Buffer, &mut [f32])> = self
            .staging
            .iter()
            .zip(outs.iter_mut())
            .map(|(b, o)| (b, &mut o[..]))
            .collect();
        self.ctx.read_mapped(&mut targets)?;
        outs.into_iter()
            .zip(&self.output_shapes)
            .map(|(d, s)| Tensor::new(*s, d))
            .collect()
    }
}

impl Drop for GpuPlan {
    fn drop(&mut self) {
        for b in self.bufs.drain(..) {
            self.ctx.release_buffer(b);
        }
    }
}

fn numel(s: &Shape) -> usize {
    s.iter().product()
}

/// What the uniform-weight windows of one pointwise conv share (`Compiler::pointwise_windows`):
/// the conv, its uniform (the window fields aside), its bias constant and its input and output
/// bindings.
struct Windows<'c> {
    conv: &'c Conv2d,
    params: ConvParams,
    bias: usize,
    acts: [(u32, usize, usize); 2],
}

/// Builds a [`GpuPlan`] node by node.
struct Compiler<'a> {
    backend: &'a GpuBackend,
    tiling: Tiling,
    ctx: &'a GpuContext,
    max_dim: u32,
    bufs: Vec<wgpu::Buffer>,
    /// `bufs` indices free for reuse by later nodes of this plan.
    free: Vec<usize>,
    steps: Vec<Command>,
    constants: Vec<wgpu::Buffer>,
    /// Input textures of the texel convs, shared by every conv whose input fits one (the
    /// copy into it comes just before each conv's dispatch), and their row counts.
    input_textures: Vec<(wgpu::Texture, u32)>,
    weight_textures: Vec<wgpu::Texture>,
    conv_paths: Vec<(String, ConvPath)>,
}

/// A bind-group entry: binding index, buffer, bytes bound from offset 0.
type Binding<'b> = (u32, &'b wgpu::Buffer, u64);

impl<'a> Compiler<'a> {
    fn new(backend: &'a GpuBackend) -> Result<Self> {
        let tiling = backend.tiling();
        tiling.validate()?;
        let ctx = &backend.ctx;
        Ok(Self {
            backend,
            tiling,
            ctx,
            max_dim: ctx.limits().max_compute_workgroups_per_dimension,
            bufs: Vec::new(),
            free: Vec::new(),
            steps: Vec::new(),
            constants: Vec::new(),
            input_textures: Vec::new(),
            weight_textures: Vec::new(),
            conv_paths: Vec::new(),
        })
    }

    fn compile(mut self, graph: &Graph, input_shapes: &[Shape]) -> Result<GpuPlan> {
        // The training form is checked first, so a malformed graph is refused before folding.
        graph.infer_shapes(input_shapes)?;
        let g = graph.fold_for_inference()?;
        let shapes = g.infer_shapes(input_shapes)?;
        for (id, s) in shapes.iter().enumerate() {
            if numel(s) > (u32::MAX / 4) as usize {
                return Err(Error::Shape(format!(
                    "{} '{}': tensor {s:?} too large for 32-bit GPU indexing",
                    g.nodes[id].op.kind(),
                    g.nodes[id].name
                )));
            }
        }
        // Inputs (uploaded once per run) and outputs stay live for the whole plan.
        let liveness = Liveness::new(&g, true);
        let mut node_buf: Vec<usize> = Vec::with_capacity(g.nodes.len());
        for (id, node) in g.nodes.iter().enumerate() {
            let what = format!("{} '{}'", node.op.kind(), node.name);
            let out = self.alloc(numel(&shapes[id]) as u64 * 4, &what)?;
            node_buf.push(out);
            let ins: Vec<(usize, Shape)> = node
                .inputs
                .iter()
                .map(|&i| (node_buf[i], shapes[i]))
                .collect();
            self.node(&g, id, &what, &ins, (out, shapes[id]))?;
            for &i in liveness.released_after(id) {
                self.free.push(node_buf[i]);
            }
        }
        let input_bufs = g.inputs.iter().map(|&i| node_buf[i]).collect();
        let output_bufs: Vec<usize> = g.outputs.iter().map(|&o| node_buf[o]).collect();
        let output_shapes: Vec<Shape> = g.outputs.iter().map(|&o| shapes[o]).collect();
        let staging = output_shapes
            .iter()
            .map(|s| {
                self.ctx.device().create_buffer(&wgpu::BufferDescriptor {
                    label: Some("plan readback"),
                    size: (numel(s) as u64 * 4).max(4),
                    usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
                    mapped_at_creation: false,
                })
            })
            .collect();
        Ok(GpuPlan {
            ctx: self.ctx.clone(),
            input_shapes: input_shapes.to_vec(),
            input_names: g.inputs.iter().map(|&i| g.nodes[i].name.clone()).collect(),
            output_shapes,
            bufs: std::mem::take(&mut self.bufs),
            input_bufs,
            output_bufs,
            staging,
            steps: std::mem::take(&mut self.steps),
            input_textures: self.input_textures.drain(..).map(|(t, _)| t).collect(),
            _constants: std::mem::take(&mut self.constants),
            _weight_textures: std::mem::take(&mut self.weight_textures),
            conv_paths: std::mem::take(&mut self.conv_paths),
        })
    }

    /// A buffer of at least `bytes` for a node's output: a free one of this plan when one fits
    /// (no more than twice the size), else a new one from the context's pool.
    fn alloc(&mut self, bytes: u64, what: &str) -> Result<usize> {
        let need = bytes.max(4);
        let best = self
            .free
            .iter()
            .enumerate()
            .filter(|(_, &b)| self.bufs[b].size() >= need && self.bufs[b].size() <= 2 * need + 256)
            .min_by_key(|(_, &b)| self.bufs[b].size())
            .map(|(k, _)| k);
        if let Some(k) = best {
            return Ok(self.free.swap_remove(k));
        }
        self.bufs.push(self.ctx.acquire_buffer(need, what)?);
        Ok(self.bufs.len() - 1)
    }

    /// A pipeline for `entry` of kernel `K` with its `const`s specialised to `values`.
    fn pipeline<K: Kernel>(
        &self,
        entry: &str,
        values: &[(&str, u32)],
    ) -> Result<KernelPipeline<K::Uniform>> {
        let name = K::name();
        let key: Vec<String> = values.iter().map(|(k, v)| format!("{k}={v}")).collect();
        let key = format!("{name}[{}]", key.join(","));
        let src = specialise(name, K::SOURCE, values)?;
        let pipeline = self.ctx.audited_pipeline(&key, &src, entry)?;
        Ok(pipeline_of::<K>(pipeline))
    }

    fn uniform<U: Uniform>(&mut self, params: &U) -> UniformSlot<U> {
        let b = self.ctx.buffer_init(
            U::WGSL_STRUCT,
            bytemuck::bytes_of(params),
            wgpu::BufferUsages::UNIFORM,
        );
        self.constants.push(b);
        UniformSlot::new(self.constants.len() - 1)
    }

    fn constant(&mut self, what: &str, data: &[f32]) -> usize {
        let b = self.ctx.storage_f32(what, data);
        self.constants.push(b);
        self.constants.len() - 1
    }

    /// Records a dispatch of `pipeline` with its kernel's uniform `uniform`; `consts` index
    /// `self.constants`, `acts` (binding, activation buffer, element count) index `self.bufs`.
    fn step<U: Uniform>(
        &mut self,
        what: &str,
        pipeline: KernelPipeline<U>,
        uniform: UniformSlot<U>,
        consts: &[(u32, usize)],
        acts: &[(u32, usize, usize)],
        grid: (u32, u32, u32),
    ) -> Result<()> {
        self.step_with_textures(what, pipeline, uniform, consts, acts, &[], grid)
    }

    /// [`Compiler::step`] with texture views bound too (binding, view).
    #[allow(clippy::too_many_arguments)]
    fn step_with_textures<U: Uniform>(
        &mut self,
        what: &str,
        pipeline: KernelPipeline<U>,
        uniform: UniformSlot<U>,
        consts: &[(u32, usize)],
        acts: &[(u32, usize, usize)],
        textures: &[(u32, wgpu::TextureView)],
        grid: (u32, u32, u32),
    ) -> Result<()> {
        let grid = check_grid(what, grid, self.max_dim)?;
        let mut entries: Vec<Binding> = vec![(0, &self.constants[uniform.index], 0)];
        for &(binding, c) in consts {
            entries.push((binding, &self.constants[c], 0));
        }
        for &(binding, b, len) in acts {
            entries.push((binding, &self.bufs[b], len as u64 * 4));
        }
        let pipeline = pipeline.pipeline;
        let layout = pipeline.get_bind_group_layout(0);
        let bind_group = self.ctx.scoped(&format!("bind group for {what}"), || {
            let buffers = entries
                .iter()
                .map(|&(binding, buffer, bytes)| wgpu::BindGroupEntry {
                    binding,
                    resource: wgpu::BindingResource::Buffer(wgpu::BufferBinding {
                        buffer,
                        offset: 0,
                        size: NonZeroU64::new(bytes),
                    }),
                });
            let views = textures.iter().map(|(binding, view)| wgpu::BindGroupEntry {
                binding: *binding,
                resource: wgpu::BindingResource::TextureView(view),
            });
            let e: Vec<wgpu::BindGroupEntry> = buffers.chain(views).collect();
            self.ctx
                .device()
                .create_bind_group(&wgpu::BindGroupDescriptor {
                    label: Some(what),
                    layout: &layout,
                    entries: &e,
                })
        })?;
        self.steps.push(Command::Dispatch(Step {
            pipeline,
            bind_group,
            grid,
        }));
        Ok(())
    }

    fn grid(&self, threads: usize) -> Result<(u32, u32, u32)> {
        grid_1d(threads as u64, self.tiling.wg_1d, self.max_dim)
    }

    /// Records the dispatches of node `id`.
    fn node(
        &mut self,
        g: &Graph,
        id: NodeId,
        what: &str,
        ins: &[(usize, Shape)],
        out: (usize, Shape),
    ) -> Result<()> {
        let wg = self.tiling.wg_1d;
        let (ob, oshape) = out;
        let len = numel(&oshape);
        let [_, c, h, w] = oshape;
        let ew = |s: &Self, entry: &str| s.pipeline::<kernels::Elementwise>(entry, &[("WG", wg)]);
        match &g.nodes[id].op {
            Op::Input { .. } => Ok(()),
            Op::Conv2d(conv) => self.conv2d(&g.nodes[id].name, what, conv, ins[0], out),
            Op::ConvTranspose2d(conv) => self.conv_transpose(what, conv, ins[0], out),
            Op::BatchNorm(bn) => {
                let pairs: Vec<f32> = bn.affine().iter().flat_map(|&(s, t)| [s, t]).collect();
                let u = self.uniform(&ElementwiseParams::over(oshape));
                let k = self.constant("batch norm affine", &pairs);
                let p = ew(self, "batch_norm")?;
                let grid = self.grid(len)?;
                self.step(
                    what,
                    p,
                    u,
                    &[(3, k)],
                    &[(1, ins[0].0, len), (2, ob, len)],
                    grid,
                )
            }
            Op::Activation(a) => self.activation(what, *a, ins[0].0, ob, oshape),
            Op::Dropout { .. } => self.activation(
                what,
                crate::nn::graph::Activation::None,
                ins[0].0,
                ob,
                oshape,
            ),
            Op::Affine { scale, shift } => {
                let u = self.uniform(&ElementwiseParams {
                    scale: *scale,
                    shift: *shift,
                    ..ElementwiseParams::over(oshape)
                });
                let p = ew(self, "affine")?;
                let grid = self.grid(len)?;
                self.step(what, p, u, &[], &[(1, ins[0].0, len), (2, ob, len)], grid)
            }
            Op::Add => {
                let u = self.uniform(&ElementwiseParams::over(oshape));
                let p = ew(self, "add")?;
                let grid = self.grid(len)?;
                let acts = [(1, ins[0].0, len), (2, ob, len), (3, ins[1].0, len)];
                self.step(what, p, u, &[], &acts, grid)
            }
            Op::Resize { mode, .. } => {
                let [_, _, ih, iw] = ins[0].1;
                let (m, scale): (u32, fn(usize, usize) -> f32) = match mode {
                    ResizeMode::Nearest => (0, resize_scale),
                    ResizeMode::Bilinear => (1, resize_scale),
                    ResizeMode::BilinearAlignCorners => (2, align_corners_scale),
                };
                let (sh, sw) = (scale(ih, h), scale(iw, w));
                let u = self.uniform(&ResizeParams {
                    len: len as u32,
                    ih: ih as u32,
                    iw: iw as u32,
                    oh: h as u32,
                    ow: w as u32,
                    mode: m,
                    scale_h: sh,
                    scale_w: sw,
                });
                let p = self.pipeline::<kernels::Resize>("resize", &[("WG", wg)])?;
                let grid = self.grid(len)?;
                let acts = [(1, ins[0].0, numel(&ins[0].1)), (2, ob, len)];
                self.step(what, p, u, &[], &acts, grid)
            }
            Op::Concat => {
                let hw = h * w;
                let mut offset = 0;
                for &(ib, ishape) in ins {
                    let ilen = numel(&ishape);
                    let u = self.uniform(&ConcatParams {
                        len: ilen as u32,
                        in_chw: (ishape[1] * hw) as u32,
                        out_chw: (c * hw) as u32,
                        offset: (offset * hw) as u32,
                    });
                    let p = self.pipeline::<kernels::Concat>("concat_copy", &[("WG", wg)])?;
                    let grid = self.grid(ilen)?;
                    self.step(what, p, u, &[], &[(1, ib, ilen), (2, ob, len)], grid)?;
                    offset += ishape[1];
                }
                Ok(())
            }
            Op::Softmax => {
                let n = oshape[0];
                let u = self.uniform(&SoftmaxParams {
                    len: (n * h * w) as u32,
                    c: c as u32,
                    hw: (h * w) as u32,
                    _pad: 0,
                });
                let p = self.pipeline::<kernels::Softmax>("softmax_channels", &[("WG", wg)])?;
                let grid = self.grid(n * h * w)?;
                self.step(what, p, u, &[], &[(1, ins[0].0, len), (2, ob, len)], grid)
            }
            Op::Linear(conv) => self.conv2d(&g.nodes[id].name, what, conv, ins[0], out),
            Op::LayerNorm(ln) => {
                let tokens = oshape[0] * h * w;
                let pairs: Vec<f32> = ln
                    .gamma
                    .iter()
                    .zip(&ln.beta)
                    .flat_map(|(&g, &b)| [g, b])
                    .collect();
                let u = self.uniform(&LayerNormParams {
                    len: tokens as u32,
                    c: c as u32,
                    hw: (h * w) as u32,
                    eps: ln.eps,
                });
                let k = self.constant("layer norm affine", &pairs);
                let p = self.pipeline::<kernels::LayerNorm>("layer_norm", &[("WG", wg)])?;
                let grid = self.grid(tokens)?;
                self.step(
                    what,
                    p,
                    u,
                    &[(3, k)],
                    &[(1, ins[0].0, len), (2, ob, len)],
                    grid,
                )
            }
            Op::Gelu => {
                let u = self.uniform(&GeluParams {
                    len: len as u32,
                    _p0: 0,
                    _p1: 0,
                    _p2: 0,
                });
                let p = self.pipeline::<kernels::Gelu>("gelu", &[("WG", wg)])?;
                let grid = self.grid(len)?;
                self.step(what, p, u, &[], &[(1, ins[0].0, len), (2, ob, len)], grid)
            }
            Op::Attention { heads } => {
                let d = c / heads;
                if d > kernels::ATTENTION_MAX_HEAD {
                    return Err(Error::Shape(format!(
                        "{what}: head size {d} exceeds the {} the GPU attention kernel supports",
                        kernels::ATTENTION_MAX_HEAD
                    )));
                }
                let (kvb, kvs) = ins[1];
                let (l, s) = (h * w, kvs[2] * kvs[3]);
                let scale = 1.0 / (d as f32).sqrt();
                let u = self.uniform(&AttentionParams {
                    l: l as u32,
                    s: s as u32,
                    c: c as u32,
                    scale,
                });
                let tk = kernels::attention_key_tile(d);
                let p = self.pipeline::<kernels::Attention>(
                    "attention",
                    &[("WG", wg), ("D", d as u32), ("TK", tk)],
                )?;
                let grid = (
                    l.div_ceil(wg as usize) as u32,
                    *heads as u32,
                    oshape[0] as u32,
                );
                let acts = [(1, ins[0].0, len), (2, ob, len), (3, kvb, numel(&kvs))];
                self.step(what, p, u, &[], &acts, grid)
            }
            Op::Slice { start, .. } => {
                let ic = ins[0].1[1];
                let u = self.uniform(&SliceParams {
                    len: len as u32,
                    hw: (h * w) as u32,
                    out_c: c as u32,
                    in_c: ic as u32,
                    start: *start as u32,
                    _p0: 0,
                    _p1: 0,
                    _p2: 0,
                });
                let p = self.pipeline::<kernels::Slice>("slice_channels", &[("WG", wg)])?;
                let grid = self.grid(len)?;
                let acts = [(1, ins[0].0, numel(&ins[0].1)), (2, ob, len)];
                self.step(what, p, u, &[], &acts, grid)
            }
            Op::ChannelAttention { heads } => {
                let n = oshape[0];
                let d = c / heads;
                let (kvb, kvs) = ins[1];
                let (l, s) = (h * w, kvs[2] * kvs[3]);
                let scale = 1.0 / (d as f32).sqrt();
                let ctx_len = n * heads * d * d;
                let ctx = self.alloc(ctx_len as u64 * 4, &format!("{what} context"))?;
                let params = |threads: usize| ChannelAttentionParams {
                    threads: threads as u32,
                    l: l as u32,
                    s: s as u32,
                    c: c as u32,
                    heads: *heads as u32,
                    d: d as u32,
                    scale,
                    _pad: 0,
                };
                let u = self.uniform(&params(n * heads * d));
                let p =
                    self.pipeline::<kernels::ChannelAttention>("channel_context", &[("WG", wg)])?;
                let grid = self.grid(n * heads * d)?;
                let acts = [(1, kvb, numel(&kvs)), (2, ctx, ctx_len)];
                self.step(what, p, u, &[], &acts, grid)?;
                let u = self.uniform(&params(len));
                let p =
                    self.pipeline::<kernels::ChannelAttention>("channel_apply", &[("WG", wg)])?;
                let grid = self.grid(len)?;
                let acts = [(2, ctx, ctx_len), (3, ins[0].0, len), (4, ob, len)];
                self.step(what, p, u, &[], &acts, grid)?;
                // The context is dead once the second pass is recorded.
                self.free.push(ctx);
                Ok(())
            }
            Op::GlobalAvgPool | Op::GlobalMaxPool => {
                let entry = match g.nodes[id].op {
                    Op::GlobalAvgPool => "global_avg_pool",
                    _ => "global_max_pool",
                };
                let [_, _, ih, iw] = ins[0].1;
                let u = self.uniform(&GlobalPoolParams {
                    planes: len as u32,
                    plane: (ih * iw) as u32,
                    _pad0: 0,
                    _pad1: 0,
                });
                let p = self.pipeline::<kernels::GlobalPool>(entry, &[("WG", wg)])?;
                // One workgroup per plane.
                let grid = grid_1d(len as u64 * u64::from(wg), wg, self.max_dim)?;
                let acts = [(1, ins[0].0, numel(&ins[0].1)), (2, ob, len)];
                self.step(what, p, u, &[], &acts, grid)
            }
            Op::BroadcastMul | Op::BroadcastAdd => {
                let entry = match g.nodes[id].op {
                    Op::BroadcastMul => "broadcast_mul",
                    _ => "broadcast_add",
                };
                let (ta, tb) = (
                    broadcast_strides(ins[0].1, oshape),
                    broadcast_strides(ins[1].1, oshape),
                );
                let [a_n, a_c, a_h, a_w] = ta.map(|s| s as u32);
                let [b_n, b_c, b_h, b_w] = tb.map(|s| s as u32);
                let u = self.uniform(&BroadcastParams {
                    len: len as u32,
                    c: c as u32,
                    h: h as u32,
                    w: w as u32,
                    a_n,
                    a_c,
                    a_h,
                    a_w,
                    b_n,
                    b_c,
                    b_h,
                    b_w,
                });
                let p = self.pipeline::<kernels::Broadcast>(entry, &[("WG", wg)])?;
                let grid = self.grid(len)?;
                let acts = [
                    (1, ins[0].0, numel(&ins[0].1)),
                    (2, ob, len),
                    (3, ins[1].0, numel(&ins[1].1)),
                ];
                self.step(what, p, u, &[], &acts, grid)
            }
            Op::MaxPool2x2 | Op::MaxPool2d { .. } => {
                // the 2×2 stride-2 pool is the general kernel's (2, 2, 0) case
                let (kernel, stride, padding) = match g.nodes[id].op {
                    Op::MaxPool2d {
                        kernel,
                        stride,
                        padding,
                    } => (kernel, stride, padding),
                    _ => (2, 2, 0),
                };
                let [_, _, ih, iw] = ins[0].1;
                let u = self.uniform(&MaxPool2dParams {
                    len: len as u32,
                    ih: ih as u32,
                    iw: iw as u32,
                    oh: h as u32,
                    ow: w as u32,
                    kernel: kernel as u32,
                    stride: stride as u32,
                    padding: padding as u32,
                });
                let p = self.pipeline::<kernels::MaxPool2d>("max_pool2d", &[("WG", wg)])?;
                let grid = self.grid(len)?;
                let acts = [(1, ins[0].0, numel(&ins[0].1)), (2, ob, len)];
                self.step(what, p, u, &[], &acts, grid)
            }
            Op::ChannelMax => {
                let [_, ic, ih, iw] = ins[0].1;
                let u = self.uniform(&ChannelMaxParams {
                    len: len as u32,
                    channels: ic as u32,
                    plane: (ih * iw) as u32,
                    _pad: 0,
                });
                let p = self.pipeline::<kernels::ChannelMax>("channel_max", &[("WG", wg)])?;
                let grid = self.grid(len)?;
                let acts = [(1, ins[0].0, numel(&ins[0].1)), (2, ob, len)];
                self.step(what, p, u, &[], &acts, grid)
            }
            &Op::ZeroPad2d { left, top, .. } => {
                let [_, _, ih, iw] = ins[0].1;
                let u = self.uniform(&ZeroPad2dParams {
                    len: len as u32,
                    ih: ih as u32,
                    iw: iw as u32,
                    oh: h as u32,
                    ow: w as u32,
                    left: left as u32,
                    top: top as u32,
                    _pad: 0,
                });
                let p = self.pipeline::<kernels::ZeroPad2d>("zero_pad2d", &[("WG", wg)])?;
                let grid = self.grid(len)?;
                let acts = [(1, ins[0].0, numel(&ins[0].1)), (2, ob, len)];
                self.step(what, p, u, &[], &acts, grid)
            }
            Op::OptimalTransport(ot) => self.optimal_transport(what, ot, ins, out),
        }
    }

    /// The dispatches of [`Op::OptimalTransport`] (`shaders/sinkhorn.wgsl`): couplings, then
    /// `iterations` row and column passes (one bind group each, recorded once and repeated),
    /// then the log assignment, in place in the output buffer.
    fn optimal_transport(
        &mut self,
        what: &str,
        ot: &crate::nn::graph::OptimalTransport,
        ins: &[(usize, Shape)],
        (ob, oshape): (usize, Shape),
    ) -> Result<()> {
        let ((ab, sa), (bb, sb)) = (ins[0], ins[1]);
        let [batch, d, _, _] = sa;
        let (m, n) = (sa[2] * sa[3], sb[2] * sb[3]);
        let len = numel(&oshape);
        let (ulen, vlen) = (batch * (m + 1), batch * (n + 1));
        let ub = self.alloc(ulen as u64 * 4, &format!("{what} u"))?;
        let vb = self.alloc(vlen as u64 * 4, &format!("{what} v"))?;
        let u = self.uniform(&SinkhornParams {
            m: m as u32,
            n: n as u32,
            d: d as u32,
            total: len as u32,
            scale: 1.0 / (d as f32).sqrt(),
            bin: ot.bin_score,
            log_norm: -((m + n) as f32).ln(),
            log_m: (m as f32).ln(),
            log_n: (n as f32).ln(),
            _p0: 0,
            _p1: 0,
            _p2: 0,
        });
        let wg = kernels::SINKHORN_WG;
        let consts = [("WG", wg), ("TX", kernels::SINKHORN_TX as u32)];
        let grid = grid_1d(len as u64, wg, self.max_dim)?;
        let p = self.pipeline::<kernels::Sinkhorn>("couplings", &consts)?;
        let acts = [
            (1, ab, numel(&sa)),
            (2, bb, numel(&sb)),
            (3, ob, len),
            (4, ub, ulen),
            (5, vb, vlen),
        ];
        self.step(what, p, u, &[], &acts, grid)?;
        let passes = [
            ("rows", ((m + 1) as u32, batch as u32, 1)),
            (
                "cols",
                (
                    (n + 1).div_ceil(kernels::SINKHORN_TX) as u32,
                    batch as u32,
                    1,
                ),
            ),
        ];
        let first = self.steps.len();
        for (entry, grid) in passes
            .into_iter()
            .take(if ot.iterations > 0 { 2 } else { 0 })
        {
            let p = self.pipeline::<kernels::Sinkhorn>(entry, &consts)?;
            let acts = [(3, ob, len), (4, ub, ulen), (5, vb, vlen)];
            self.step(what, p, u, &[], &acts, grid)?;
        }
        for _ in 1..ot.iterations {
            for k in first..first + 2 {
                if let Command::Dispatch(s) = &self.steps[k] {
                    let repeat = Command::Dispatch(s.clone());
                    self.steps.push(repeat);
                }
            }
        }
        let p = self.pipeline::<kernels::Sinkhorn>("finish", &consts)?;
        let acts = [(3, ob, len), (4, ub, ulen), (5, vb, vlen)];
        self.step(what, p, u, &[], &acts, grid)?;
        // The potentials are dead once the last pass is recorded.
        self.free.push(ub);
        self.free.push(vb);
        Ok(())
    }

    fn activation(
        &mut self,
        what: &str,
        a: crate::nn::graph::Activation,
        src: usize,
        dst: usize,
        shape: Shape,
    ) -> Result<()> {
        let len = numel(&shape);
        let (code, alpha) = activation_code(a);
        let u = self.uniform(&ElementwiseParams {
            act: code,
            alpha,
            ..ElementwiseParams::over(shape)
        });
        let p =
            self.pipeline::<kernels::Elementwise>("activation", &[("WG", self.tiling.wg_1d)])?;
        let grid = self.grid(len)?;
        self.step(what, p, u, &[], &[(1, src, len), (2, dst, len)], grid)
    }

    fn conv2d(
        &mut self,
        name: &str,
        what: &str,
        conv: &Conv2d,
        (ib, ishape): (usize, Shape),
        (ob, oshape): (usize, Shape),
    ) -> Result<()> {
        let t = self.tiling;
        let [n, ic, _, _] = ishape;
        let [_, oc, oh, ow] = oshape;
        let (kh, kw) = conv.kernel();
        let groups = conv.groups;
        // Dilated convs (DeepLab's atrous ones) run on the generic kernel only.
        let bounded = kw <= kernels::DENSE_MAX_KW && conv.stride <= kernels::DENSE_MAX_STRIDE;
        // The texel kernels read the input 4 floats at a time from the start of a row (of a
        // plane for the pointwise GEMM), and the input and weights must fit a texture.
        let limits = self.ctx.limits();
        let texel_input = |aligned: usize, weights: usize| {
            aligned.is_multiple_of(4)
                && texels::fits(&limits, numel(&ishape))
                && texels::fits(&limits, weights)
        };
        let [_, _, ih, iw] = ishape;
        let path = if self.backend.generic_convs || conv.dilation > 1 {
            ConvPath::Generic
        } else if groups == 1 && kh == 1 && kw == 1 && conv.stride == 1 && conv.padding == 0 {
            let pw_weights = ic * oc.div_ceil(t.pw_ocb as usize) * t.pw_ocb as usize;
            let texel = t.pw_texel && texel_input(ih * iw, pw_weights);
            match (
                t.pw_gemm,
                texel,
                self.window_blocks(t.pw_window, ic, t.pw_ocb),
            ) {
                (Some(_), _, _) => ConvPath::PointwiseTiled,
                (None, true, _) => ConvPath::PointwiseTexel,
                (None, false, Some(_)) => ConvPath::PointwiseUniform,
                (None, false, None) => ConvPath::Pointwise,
            }
        } else if groups == ic && groups == oc && bounded {
            let window_fits = |d: &kernels::DepthwiseTile| {
                kh <= kernels::DENSE_MAX_KW
                    && d.window_bytes((kh, kw), conv.stride)
                        <= u64::from(self.ctx.limits().max_compute_workgroup_storage_size)
            };
            if t.dw_3x3 && (kh, kw, conv.stride) == (3, 3, 1) {
                if t.dw_texel && conv.padding == 1 && texel_input(iw, 12 * oc) {
                    ConvPath::Depthwise3x3Texel
                } else {
                    ConvPath::Depthwise3x3
                }
            } else {
                match t.dw_tile {
                    Some(d) if window_fits(&d) => ConvPath::DepthwiseTiled,
                    _ => ConvPath::Depthwise,
                }
            }
        } else if groups == 1 && bounded {
            let dense_weights =
                ic * kh * kw * oc.div_ceil(t.dense_ocb as usize) * t.dense_ocb as usize;
            match t.dense_gemm {
                Some(_) => ConvPath::DenseTiled,
                None if t.dense_texel && texel_input(iw, dense_weights) => ConvPath::DenseTexel,
                None => ConvPath::Dense,
            }
        } else {
            ConvPath::Generic
        };
        self.conv_paths.push((name.to_string(), path));
        let params = ConvParams::new(
            ishape,
            oshape,
            [kh, kw],
            [conv.stride, conv.padding, groups, conv.dilation],
            conv.activation,
        );
        let bias = conv.bias.clone().unwrap_or_else(|| vec![0.0; oc]);
        let bk = self.constant(&format!("{what} bias"), &bias);
        let acts = [(1, ib, numel(&ishape)), (4, ob, numel(&oshape))];
        if path == ConvPath::PointwiseUniform {
            let blocks = self.window_blocks(t.pw_window, ic, t.pw_ocb);
            let window = Windows {
                conv,
                params,
                bias: bk,
                acts,
            };
            let blocks = blocks.expect("the uniform path has its window");
            return self.pointwise_windows(what, &window, blocks);
        }
        if matches!(
            path,
            ConvPath::DenseTexel | ConvPath::PointwiseTexel | ConvPath::Depthwise3x3Texel
        ) {
            let input = (ib, numel(&ishape));
            return self.texel_conv(what, conv, path, params, bk, input, acts[1]);
        }
        // The storage-weight GEMM: one window of every channel block.
        let u = self.uniform(&match path {
            ConvPath::Pointwise => ConvParams {
                w_ocv: (oc.div_ceil(t.pw_ocb as usize) * t.pw_ocb as usize / 4) as u32,
                ..params
            },
            _ => params,
        });
        let (wk, pipeline, grid) = match path {
            ConvPath::Generic => {
                let wk = self.constant(&format!("{what} weight"), conv.weight.data());
                let p =
                    self.pipeline::<kernels::ConvGeneric>("conv2d_generic", &[("WG", t.wg_1d)])?;
                (wk, p, self.grid(n * oc * oh * ow)?)
            }
            ConvPath::Dense => {
                let wt = relayout_oc_last(conv, t.dense_ocb as usize);
                let wk = self.constant(&format!("{what} weight"), &wt);
                let p = self.pipeline::<kernels::ConvDense>(
                    "conv2d_dense",
                    &[
                        ("OCB", t.dense_ocb),
                        ("XB", t.dense_xb),
                        ("WGX", t.dense_wg.0),
                        ("WGY", t.dense_wg.1),
                        ("KW", kw as u32),
                        ("SX", conv.stride as u32),
                    ],
                )?;
                (wk, p, t.dense_grid(n, oc, (oh, ow)))
            }
            ConvPath::Pointwise => {
                let wt = relayout_oc_last(conv, t.pw_ocb as usize);
                let wk = self.constant(&format!("{what} weight"), &wt);
                let p = self.pipeline::<kernels::ConvPointwise>(
                    "conv2d_pointwise",
                    &[("OCB", t.pw_ocb), ("PB", t.pw_pb), ("WG", t.pw_wg)],
                )?;
                (wk, p, t.pointwise_grid(n, oc, oh * ow))
            }
            ConvPath::Depthwise => {
                let wk = self.constant(&format!("{what} weight"), conv.weight.data());
                let p = self.pipeline::<kernels::ConvDepthwise>(
                    "conv2d_depthwise",
                    &[
                        ("XB", t.dw_xb),
                        ("WGX", t.dw_wg.0),
                        ("WGY", t.dw_wg.1),
                        ("KW", kw as u32),
                        ("SX", conv.stride as u32),
                    ],
                )?;
                let gx = ow.div_ceil(t.dw_xb as usize).div_ceil(t.dw_wg.0 as usize);
                let gy = oh.div_ceil(t.dw_wg.1 as usize);
                (wk, p, (gx as u32, gy as u32, (n * oc) as u32))
            }
            ConvPath::Depthwise3x3 => {
                let wk = self.constant(&format!("{what} weight"), conv.weight.data());
                let p = self.pipeline::<kernels::ConvDepthwise3x3>(
                    "conv2d_depthwise3x3",
                    &[("WGX", t.dw_wg.0), ("WGY", t.dw_wg.1)],
                )?;
                let gx = ow.div_ceil(8).div_ceil(t.dw_wg.0 as usize);
                let gy = oh.div_ceil(4).div_ceil(t.dw_wg.1 as usize);
                (wk, p, (gx as u32, gy as u32, (n * oc) as u32))
            }
            ConvPath::DenseTiled | ConvPath::PointwiseTiled => {
                let g = match path {
                    ConvPath::DenseTiled => t.dense_gemm,
                    _ => t.pw_gemm,
                }
                .expect("a tiled GEMM path has its tile");
                let mut wt = relayout_oc_last(conv, g.bm as usize);
                // Zero rows up to a whole number of bk-tap steps: the shader reads them unguarded.
                let ocp = oc.div_ceil(g.bm as usize) * g.bm as usize;
                let taps = ic * kh * kw;
                wt.resize(taps.div_ceil(g.bk as usize) * g.bk as usize * ocp, 0.0);
                let wk = self.constant(&format!("{what} weight"), &wt);
                let p = self.pipeline::<kernels::ConvGemmTiled>(
                    "conv2d_gemm_tiled",
                    &[
                        ("BM", g.bm),
                        ("BN", g.bn),
                        ("BK", g.bk),
                        ("TM", g.tm),
                        ("TN", g.tn),
                        ("KH", kh as u32),
                        ("KW", kw as u32),
                        ("SX", conv.stride as u32),
                    ],
                )?;
                let gx = (n * oh * ow).div_ceil(g.bn as usize);
                let gy = oc.div_ceil(g.bm as usize);
                (wk, p, (gx as u32, gy as u32, 1))
            }
            ConvPath::DepthwiseTiled => {
                let d = t.dw_tile.expect("the tiled depthwise path has its tile");
                let wk = self.constant(&format!("{what} weight"), conv.weight.data());
                let p = self.pipeline::<kernels::ConvDepthwiseTiled>(
                    "conv2d_depthwise_tiled",
                    &[
                        ("WGX", d.wg.0),
                        ("WGY", d.wg.1),
                        ("XB", d.xb),
                        ("YB", d.yb),
                        ("KH", kh as u32),
                        ("KW", kw as u32),
                        ("SX", conv.stride as u32),
                    ],
                )?;
                let gx = ow.div_ceil((d.wg.0 * d.xb) as usize);
                let gy = oh.div_ceil((d.wg.1 * d.yb) as usize);
                (wk, p, (gx as u32, gy as u32, (n * oc) as u32))
            }
            ConvPath::PointwiseUniform
            | ConvPath::DenseTexel
            | ConvPath::PointwiseTexel
            | ConvPath::Depthwise3x3Texel => unreachable!("recorded above"),
        };
        self.step(what, pipeline, u, &[(2, wk), (3, bk)], &acts, grid)
    }

    /// Records a conv on a texel kernel ([`texels`]): the copy of its input `(buffer, floats)`
    /// into an input texture of the plan, then the dispatch, which writes `output`
    /// (binding, buffer, floats).
    #[allow(clippy::too_many_arguments)]
    fn texel_conv(
        &mut self,
        what: &str,
        conv: &Conv2d,
        path: ConvPath,
        params: ConvParams,
        bias: usize,
        (ib, floats): (usize, usize),
        output: (u32, usize, usize),
    ) -> Result<()> {
        let t = self.tiling;
        let (n, oc, oh, ow) = (
            params.n as usize,
            params.oc as usize,
            params.oh as usize,
            params.ow as usize,
        );
        let (weights, uniform, pipeline, grid) = match path {
            ConvPath::DenseTexel => {
                let p = self.pipeline::<kernels::ConvDenseTexel>(
                    "conv2d_dense_texel",
                    &[
                        ("OCB", t.dense_ocb),
                        ("XB", t.dense_xb),
                        ("WGX", t.dense_wg.0),
                        ("WGY", t.dense_wg.1),
                        ("KW", params.kw),
                        ("SX", params.stride),
                        ("PAD", params.pad),
                    ],
                )?;
                let w = relayout_oc_last(conv, t.dense_ocb as usize);
                (w, self.uniform(&params), p, t.dense_grid(n, oc, (oh, ow)))
            }
            ConvPath::PointwiseTexel => {
                let p = self.pipeline::<kernels::ConvPointwiseTexel>(
                    "conv2d_pointwise_texel",
                    &[("OCB", t.pw_ocb), ("PB", t.pw_pb), ("WG", t.pw_wg)],
                )?;
                let u = self.uniform(&ConvParams {
                    w_ocv: (oc.div_ceil(t.pw_ocb as usize) * t.pw_ocb as usize / 4) as u32,
                    ..params
                });
                let w = relayout_oc_last(conv, t.pw_ocb as usize);
                (w, u, p, t.pointwise_grid(n, oc, oh * ow))
            }
            ConvPath::Depthwise3x3Texel => {
                let p = self.pipeline::<kernels::ConvDepthwise3x3Texel>(
                    "conv2d_depthwise3x3_texel",
                    &[("WGX", t.dw_wg.0), ("WGY", t.dw_wg.1)],
                )?;
                let gx = ow.div_ceil(8).div_ceil(t.dw_wg.0 as usize);
                let gy = oh.div_ceil(4).div_ceil(t.dw_wg.1 as usize);
                // One texel per kernel row: [w0, w1, w2, 0].
                let w: Vec<f32> = conv
                    .weight
                    .data()
                    .chunks(3)
                    .flat_map(|row| [row[0], row[1], row[2], 0.0])
                    .collect();
                (
                    w,
                    self.uniform(&params),
                    p,
                    (gx as u32, gy as u32, (n * oc) as u32),
                )
            }
            other => unreachable!("{other:?} is not a texel path"),
        };
        let w_texture = texels::with_data(self.ctx, &format!("{what} weight texels"), &weights);
        let w_view = w_texture.create_view(&Default::default());
        self.weight_textures.push(w_texture);
        let x_view = self.input_texels(what, ib, floats);
        let views = [(1, x_view), (2, w_view)];
        self.step_with_textures(
            what,
            pipeline,
            uniform,
            &[(3, bias)],
            &[output],
            &views,
            grid,
        )
    }

    /// Records the copy of the first `floats` floats of activation buffer `buf` into an input
    /// texture (the smallest of the plan's with room, else a new one) and returns its view.
    fn input_texels(&mut self, what: &str, buf: usize, floats: usize) -> wgpu::TextureView {
        let rows = texels::rows(floats);
        let roomy = self
            .input_textures
            .iter()
            .enumerate()
            .filter(|(_, (_, r))| *r >= rows)
            .min_by_key(|(_, (_, r))| *r)
            .map(|(k, _)| k);
        let texture = roomy.unwrap_or_else(|| {
            let t = texels::create(self.ctx, &format!("{what} input texels"), rows);
            self.input_textures.push((t, rows));
            self.input_textures.len() - 1
        });
        self.steps.push(Command::Texels {
            buf,
            texture,
            floats,
        });
        self.input_textures[texture]
            .0
            .create_view(&Default::default())
    }

    /// Blocks of `ocb` output channels per uniform weight window of at most `cap` vec4s (and
    /// the device's uniform binding limit) for a conv of `taps` taps per output channel;
    /// `None` without a window or when one block does not fit.
    fn window_blocks(&self, cap: Option<u32>, taps: usize, ocb: u32) -> Option<usize> {
        let limit = self.ctx.limits().max_uniform_buffer_binding_size / 16;
        let cap = u64::from(cap?).min(limit);
        let block = (taps * ocb as usize / 4) as u64;
        (block <= cap).then_some((cap / block) as usize)
    }

    /// Records a pointwise conv on the uniform-weight GEMM: one dispatch per window of at most
    /// `max_blocks` blocks of `pw_ocb` output channels, each with its weights
    /// ([`weight_window`], zero-padded to the window size the pipeline declares) and its
    /// uniform.
    fn pointwise_windows(&mut self, what: &str, win: &Windows, max_blocks: usize) -> Result<()> {
        let t = self.tiling;
        let ocb = t.pw_ocb as usize;
        let [oc, ic, _, _] = win.conv.weight.shape();
        let total = oc.div_ceil(ocb);
        let windows = total.div_ceil(max_blocks);
        // Blocks spread evenly, so the last window is not a sliver.
        let per = total.div_ceil(windows);
        let cap = ic * per * ocb / 4;
        let values = [
            ("OCB", t.pw_ocb),
            ("PB", t.pw_pb),
            ("WG", t.pw_wg),
            ("WCAP", cap as u32),
        ];
        let pipeline =
            self.pipeline::<kernels::ConvPointwiseUniform>("conv2d_pointwise", &values)?;
        let hw = win.params.oh * win.params.ow;
        let gx = hw.div_ceil(t.pw_pb).div_ceil(t.pw_wg);
        for first in (0..total).step_by(per) {
            let blocks = per.min(total - first);
            let ocw = blocks * ocb;
            let mut wt = weight_window(win.conv, first * ocb, ocw);
            wt.resize(cap * 4, 0.0);
            let label = format!("{what} weight window {}", first / per);
            let wb = self.ctx.buffer_init(
                &label,
                bytemuck::cast_slice(&wt),
                wgpu::BufferUsages::UNIFORM,
            );
            self.constants.push(wb);
            let wk = self.constants.len() - 1;
            let u = self.uniform(&ConvParams {
                w_oc0: (first * ocb) as u32,
                w_ocv: (ocw / 4) as u32,
                ..win.params
            });
            let p = pipeline.clone();
            self.step(
                what,
                p,
                u,
                &[(2, wk), (3, win.bias)],
                &win.acts,
                (gx, blocks as u32, win.params.n),
            )?;
        }
        Ok(())
    }

    fn conv_transpose(
        &mut self,
        what: &str,
        conv: &ConvTranspose2d,
        (ib, ishape): (usize, Shape),
        (ob, oshape): (usize, Shape),
    ) -> Result<()> {
        let oc = oshape[1];
        let [_, _, kh, kw] = conv.weight.shape();
        // groups = 1, no dilation: the transposed kernel reads neither.
        let u = self.uniform(&ConvParams::new(
            ishape,
            oshape,
            [kh, kw],
            [conv.stride, conv.padding, 1, 1],
            conv.activation,
        ));
        let bias = conv.bias.clone().unwrap_or_else(|| vec![0.0; oc]);
        let bk = self.constant(&format!("{what} bias"), &bias);
        let wk = self.constant(&format!("{what} weight"), conv.weight.data());
        let p = self
            .pipeline::<kernels::ConvTranspose>("conv_transpose2d", &[("WG", self.tiling.wg_1d)])?;
        let grid = self.grid(numel(&oshape))?;
        let acts = [(1, ib, numel(&ishape)), (4, ob, numel(&oshape))];
        self.step(what, p, u, &[(2, wk), (3, bk)], &acts, grid)
    }
}

/// Re-lays a groups = 1 conv weight `[oc, ic, kh, kw]` out as `[ic, kh, kw, oc_padded]`, the
/// output channels padded with zeros to a multiple of `ocb`, so a thread reads its `ocb`
/// weights of one tap as `ocb / 4` vec4s.
pub fn relayout_oc_last(conv: &Conv2d, ocb: usize) -> Vec<f32> {
    let oc = conv.weight.shape()[0];
    weight_window(conv, 0, oc.div_ceil(ocb) * ocb)
}

/// The weights of output channels `oc0 .. oc0 + ocw` as `[ic, kh, kw, ocw]` (channels
/// fastest, zeros for channels past the conv's), the layout of the pointwise kernel's weight
/// window.
pub fn weight_window(conv: &Conv2d, oc0: usize, ocw: usize) -> Vec<f32> {
    let [oc, ic, kh, kw] = conv.weight.shape();
    let src = conv.weight.data();
    let mut out = vec![0.0; ic * kh * kw * ocw];
    for o in oc0..oc.min(oc0 + ocw) {
        for ci in 0..ic {
            for k in 0..kh * kw {
                out[(ci * kh * kw + k) * ocw + o - oc0] = src[(o * ic + ci) * kh * kw + k];
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::graph::Activation;

    #[test]
    fn relayout_puts_output_channels_last_and_pads() {
        let weight = Tensor::new([3, 2, 1, 2], (0..12).map(|v| v as f32).collect()).unwrap();
        let conv = Conv2d {
            weight,
            bias: None,
            stride: 1,
            padding: 0,
            groups: 1,
            activation: Activation::None,
            dilation: 1,
        };
        let r = relayout_oc_last(&conv, 4);
        assert_eq!(r.len(), 2 * 2 * 4);
        // [ci=0,k=0] row: w[o,0,0,0] for o = 0..3, then padding.
        assert_eq!(&r[..4], &[0.0, 4.0, 8.0, 0.0]);
        // [ci=1,k=1]: w[o,1,0,1] = o·4 + 3.
        assert_eq!(&r[12..16], &[3.0, 7.0, 11.0, 0.0]);
        // A window of channels 2 … 3: channel 2, then zeros past the conv's 3.
        let w = weight_window(&conv, 2, 2);
        assert_eq!(w, vec![8.0, 0.0, 9.0, 0.0, 10.0, 0.0, 11.0, 0.0]);
    }
}
