//! The wgpu device the GPU backend runs on: headless adapter selection, explicit limits, a
//! pipeline cache, a buffer pool and upload/readback helpers.
//!
//! [`GpuContext`] is cheap to clone (an `Arc` inside) so plans, the particle-filter likelihood
//! kernel and callers can share one device.

use crate::error::{Error, Result};
use std::collections::HashMap;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};

/// Environment variable that picks an adapter by a case-insensitive substring of its name.
pub const ADAPTER_ENV: &str = "FUSIONSEG_ADAPTER";

/// One adapter wgpu can see, as printed by `fusionseg info`.
#[derive(Clone, Debug, PartialEq, Eq, serde::Serialize)]
pub struct AdapterSummary {
    /// Adapter name (e.g. `llvmpipe (LLVM 15.0.6, 256 bits)`).
    pub name: String,
    /// Backend API (`Vulkan`, `Gl`, `Metal`, `Dx12`).
    pub backend: String,
    /// `DiscreteGpu`, `IntegratedGpu`, `VirtualGpu`, `Cpu` or `Other`.
    pub device_type: String,
    /// Driver name.
    pub driver: String,
    /// Driver version string.
    pub driver_info: String,
    /// Whether the adapter runs compute shaders (adapters without are never selected).
    pub compute: bool,
}

impl AdapterSummary {
    fn from_adapter(a: &wgpu::Adapter) -> Self {
        let info = a.get_info();
        Self {
            name: info.name.clone(),
            backend: format!("{:?}", info.backend),
            device_type: format!("{:?}", info.device_type),
            driver: info.driver.clone(),
            driver_info: info.driver_info.clone(),
            compute: supports_compute(a),
        }
    }

    /// Whether the adapter is a software rasterizer running on the CPU (llvmpipe/lavapipe,
    /// SwiftShader, WARP): `--backend auto` never picks one.
    pub fn is_software(&self) -> bool {
        self.device_type == "Cpu"
    }
}

fn supports_compute(a: &wgpu::Adapter) -> bool {
    a.get_downlevel_capabilities()
        .flags
        .contains(wgpu::DownlevelFlags::COMPUTE_SHADERS)
        && a.limits().max_storage_buffers_per_shader_stage >= 4
}

/// The wgpu backends the engine opens: the ones `WGPU_BACKEND` names (e.g. `gl`,
/// `vulkan,gl`) when `env` (its value) is set, else the native APIs that need no display server
/// (Vulkan, Metal, DX12). OpenGL comes only on request: its EGL probe needs a display and
/// prints `XDG_RUNTIME_DIR` errors on headless machines.
pub fn instance_backends(env: Option<&str>) -> wgpu::Backends {
    match env.map(str::trim).filter(|v| !v.is_empty()) {
        Some(v) => wgpu::Backends::from_comma_list(v),
        None => wgpu::Backends::VULKAN | wgpu::Backends::METAL | wgpu::Backends::DX12,
    }
}

/// Mesa's implicit Vulkan layer `VK_LAYER_MESA_device_select` looks for the GPU driving the
/// display and, on a machine without a display server, prints `error: XDG_RUNTIME_DIR is
/// invalid or not set` twice per instance. When neither `WAYLAND_DISPLAY` nor `DISPLAY` is set
/// and the user has not set it, the layer's documented switch `NODEVICE_SELECT=1` turns it off
/// (once, before this process creates its first instance; it has nothing to select there).
fn quiet_headless_device_select() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        let headless =
            std::env::var_os("WAYLAND_DISPLAY").is_none() && std::env::var_os("DISPLAY").is_none();
        if headless && std::env::var_os("NODEVICE_SELECT").is_none() {
            std::env::set_var("NODEVICE_SELECT", "1");
        }
    });
}

/// A headless wgpu instance over [`instance_backends`], and those backends.
fn instance() -> (wgpu::Instance, wgpu::Backends) {
    quiet_headless_device_select();
    let backends = instance_backends(std::env::var("WGPU_BACKEND").ok().as_deref());
    let mut desc = wgpu::InstanceDescriptor::new_without_display_handle();
    desc.backends = backends;
    (wgpu::Instance::new(desc), backends)
}

/// Every adapter wgpu finds on this machine over [`instance_backends`], in enumeration order.
pub fn list_adapters() -> Vec<AdapterSummary> {
    let (instance, backends) = instance();
    let adapters = pollster::block_on(instance.enumerate_adapters(backends));
    adapters.iter().map(AdapterSummary::from_adapter).collect()
}

/// Preference rank of an adapter (lower is better): discrete > integrated > virtual > cpu >
/// other, native APIs before OpenGL at equal type.
fn rank(s: &AdapterSummary) -> (u8, u8) {
    let ty = match s.device_type.as_str() {
        "DiscreteGpu" => 0,
        "IntegratedGpu" => 1,
        "VirtualGpu" => 2,
        "Cpu" => 3,
        _ => 4,
    };
    (ty, u8::from(s.backend == "Gl"))
}

/// Picks the adapter to use among `adapters`: the first whose name contains `wanted`
/// (case-insensitive) when given, else the best-ranked compute-capable one. The error lists
/// every adapter found.
pub fn choose_adapter(adapters: &[AdapterSummary], wanted: Option<&str>) -> Result<usize> {
    let listing = || {
        if adapters.is_empty() {
            "no adapters found".to_string()
        } else {
            let names: Vec<String> = adapters
                .iter()
                .map(|a| format!("'{}' ({}, {})", a.name, a.backend, a.device_type))
                .collect();
            format!("adapters found: {}", names.join(", "))
        }
    };
    let usable = |a: &AdapterSummary| a.compute;
    match wanted.map(str::trim).filter(|w| !w.is_empty()) {
        Some(w) => {
            let needle = w.to_lowercase();
            adapters
                .iter()
                .position(|a| usable(a) && a.name.to_lowercase().contains(&needle))
                .ok_or_else(|| {
                    Error::Gpu(format!(
                        "{ADAPTER_ENV}='{w}' matches no compute-capable adapter; {}",
                        listing()
                    ))
                })
        }
        None => adapters
            .iter()
            .enumerate()
            .filter(|(_, a)| usable(a))
            .min_by_key(|(i, a)| (rank(a), *i))
            .map(|(i, _)| i)
            .ok_or_else(|| Error::Gpu(format!("no compute-capable GPU adapter; {}", listing()))),
    }
}

/// The limits requested from an adapter: WebGPU's downlevel defaults raised to the adapter's
/// own values for everything the engine depends on (storage binding and buffer sizes, storage
/// buffers per stage, workgroup sizes and counts, workgroup memory).
pub fn requested_limits(adapter: &wgpu::Limits) -> wgpu::Limits {
    let mut l = wgpu::Limits::downlevel_defaults();
    l.max_storage_buffer_binding_size = adapter.max_storage_buffer_binding_size;
    l.max_buffer_size = adapter.max_buffer_size;
    l.max_storage_buffers_per_shader_stage = adapter.max_storage_buffers_per_shader_stage;
    l.max_uniform_buffer_binding_size = adapter.max_uniform_buffer_binding_size;
    l.max_texture_dimension_2d = adapter.max_texture_dimension_2d;
    l.max_bindings_per_bind_group = adapter.max_bindings_per_bind_group;
    l.max_compute_workgroup_storage_size = adapter.max_compute_workgroup_storage_size;
    l.max_compute_invocations_per_workgroup = adapter.max_compute_invocations_per_workgroup;
    l.max_compute_workgroup_size_x = adapter.max_compute_workgroup_size_x;
    l.max_compute_workgroup_size_y = adapter.max_compute_workgroup_size_y;
    l.max_compute_workgroup_size_z = adapter.max_compute_workgroup_size_z;
    l.max_compute_workgroups_per_dimension = adapter.max_compute_workgroups_per_dimension;
    l.min_storage_buffer_offset_alignment = adapter.min_storage_buffer_offset_alignment;
    l.min_uniform_buffer_offset_alignment = adapter.min_uniform_buffer_offset_alignment;
    l
}

/// Usage of every pooled storage buffer: bound in shaders, uploaded to, copied from.
const POOL_USAGE: wgpu::BufferUsages = wgpu::BufferUsages::STORAGE
    .union(wgpu::BufferUsages::COPY_SRC)
    .union(wgpu::BufferUsages::COPY_DST);

/// Free storage buffers kept for reuse by later plans (and by later nodes of the same plan).
#[derive(Default)]
struct BufferPool {
    free: Vec<wgpu::Buffer>,
    created: usize,
}

/// Counters of the buffer pool, for tests and diagnostics.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct PoolStats {
    /// Buffers ever created by the pool.
    pub created: usize,
    /// Buffers currently free for reuse.
    pub free: usize,
}

struct Inner {
    device: wgpu::Device,
    queue: wgpu::Queue,
    info: wgpu::AdapterInfo,
    modules: Mutex<HashMap<String, wgpu::ShaderModule>>,
    pipelines: Mutex<HashMap<String, Arc<wgpu::ComputePipeline>>>,
    pool: Mutex<BufferPool>,
    /// Command submissions made through [`GpuContext::submit`].
    submissions: AtomicU64,
}

/// A wgpu device and queue with the engine's caches. Clones share everything.
#[derive(Clone)]
pub struct GpuContext {
    inner: Arc<Inner>,
}

impl std::fmt::Debug for GpuContext {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("GpuContext")
            .field("adapter", &self.inner.info.name)
            .field("backend", &self.inner.info.backend)
            .finish()
    }
}

impl GpuContext {
    /// Opens the adapter chosen by [`choose_adapter`] (honouring `FUSIONSEG_ADAPTER`) with the
    /// limits of [`requested_limits`]. Errors when no adapter fits, naming those found.
    pub fn new() -> Result<Self> {
        let wanted = std::env::var(ADAPTER_ENV).ok();
        Self::with_adapter_name(wanted.as_deref())
    }

    /// Like [`GpuContext::new`] but with the adapter-name substring given explicitly
    /// (`None`: best adapter by type).
    pub fn with_adapter_name(wanted: Option<&str>) -> Result<Self> {
        Self::open(|adapters| choose_adapter(adapters, wanted))
    }

    /// Opens the adapter that `pick` chooses among every adapter found (an error from `pick`
    /// is returned as is), with the limits of [`requested_limits`].
    pub fn open(pick: impl FnOnce(&[AdapterSummary]) -> Result<usize>) -> Result<Self> {
        let (instance, backends) = instance();
        let adapters = pollster::block_on(instance.enumerate_adapters(backends));
        let summaries: Vec<AdapterSummary> =
            adapters.iter().map(AdapterSummary::from_adapter).collect();
        let idx = pick(&summaries)?;
        if idx >= adapters.len() {
            return Err(Error::Gpu(format!(
                "adapter {idx} picked among {} found",
                adapters.len()
            )));
        }
        let adapter = &adapters[idx];
        let limits = requested_limits(&adapter.limits());
        let desc = wgpu::DeviceDescriptor {
            label: Some("fusionseg"),
            // Subgroup operations where the adapter has them (kernels check `has_subgroups`).
            required_features: adapter.features() & wgpu::Features::SUBGROUP,
            required_limits: limits,
            experimental_features: wgpu::ExperimentalFeatures::disabled(),
            memory_hints: wgpu::MemoryHints::Performance,
            trace: wgpu::Trace::Off,
        };
        let (device, queue) = pollster::block_on(adapter.request_device(&desc)).map_err(|e| {
            Error::Gpu(format!(
                "could not open a device on '{}': {e}",
                summaries[idx].name
            ))
        })?;
        Ok(Self::from_device_queue(device, queue, adapter.get_info()))
    }

    /// Wraps a device and queue the caller already owns (a program that renders or computes
    /// with wgpu itself). The device's limits must allow the plans compiled on it; compile
    /// errors name the limit exceeded.
    pub fn from_device_queue(
        device: wgpu::Device,
        queue: wgpu::Queue,
        info: wgpu::AdapterInfo,
    ) -> Self {
        Self {
            inner: Arc::new(Inner {
                device,
                queue,
                info,
                modules: Mutex::new(HashMap::new()),
                pipelines: Mutex::new(HashMap::new()),
                pool: Mutex::new(BufferPool::default()),
                submissions: AtomicU64::new(0),
            }),
        }
    }

    /// The wgpu device.
    pub fn device(&self) -> &wgpu::Device {
        &self.inner.device
    }
    /// The wgpu queue.
    pub fn queue(&self) -> &wgpu::Queue {
        &self.inner.queue
    }
    /// Submits `commands` to the queue and counts the submission (every submission of the
    /// engine goes through here, so tests can assert how many a frame takes).
    pub fn submit(&self, commands: wgpu::CommandBuffer) {
        self.inner.submissions.fetch_add(1, Ordering::Relaxed);
        self.queue().submit([commands]);
    }
    /// Queue submissions made so far through [`GpuContext::submit`] by every clone of this
    /// context.
    pub fn submission_count(&self) -> u64 {
        self.inner.submissions.load(Ordering::Relaxed)
    }
    /// Whether `other` is a clone of this context (the same device: buffers of one may be
    /// bound by the other's pipelines).
    pub fn same_device(&self, other: &GpuContext) -> bool {
        Arc::ptr_eq(&self.inner, &other.inner)
    }
    /// The adapter's description.
    pub fn info(&self) -> &wgpu::AdapterInfo {
        &self.inner.info
    }
    /// Whether the device runs kernels with subgroup operations (`wgpu::Features::SUBGROUP`).
    pub fn has_subgroups(&self) -> bool {
        self.device().features().contains(wgpu::Features::SUBGROUP)
    }
    /// The limits the device was opened with.
    pub fn limits(&self) -> wgpu::Limits {
        self.inner.device.limits()
    }
    /// `"<adapter name> (<backend>)"`, for messages and benchmark rows.
    pub fn describe(&self) -> String {
        format!("{} ({:?})", self.inner.info.name, self.inner.info.backend)
    }

    /// Runs `f` inside a validation + out-of-memory error scope and turns a captured error into
    /// `Err(Error::Gpu)` prefixed with `what`.
    pub fn scoped<T>(&self, what: &str, f: impl FnOnce() -> T) -> Result<T> {
        let oom = self
            .device()
            .push_error_scope(wgpu::ErrorFilter::OutOfMemory);
        let val = self
            .device()
            .push_error_scope(wgpu::ErrorFilter::Validation);
        let out = f();
        let v = pollster::block_on(val.pop());
        let o = pollster::block_on(oom.pop());
        match v.or(o) {
            None => Ok(out),
            Some(e) => Err(Error::Gpu(format!("{what}: {e}"))),
        }
    }

    /// The compute pipeline for `entry_point` of the WGSL module `key` (source `wgsl_source`),
    /// created once and cached. Shader compile and pipeline validation errors are returned as
    /// `Err(Error::Gpu)` naming the module and entry point.
    pub fn pipeline(
        &self,
        key: &str,
        wgsl_source: &str,
        entry_point: &str,
    ) -> Result<Arc<wgpu::ComputePipeline>> {
        self.pipeline_with_constants(key, wgsl_source, entry_point, &[])
    }

    /// [`GpuContext::pipeline`] with WGSL `override` constants set (part of the cache key).
    pub fn pipeline_with_constants(
        &self,
        key: &str,
        wgsl_source: &str,
        entry_point: &str,
        constants: &[(&str, f64)],
    ) -> Result<Arc<wgpu::ComputePipeline>> {
        self.cached_pipeline(key, wgsl_source, entry_point, constants, false)
    }

    /// A pipeline of one of the engine's own audited NN kernels: compiled without naga's
    /// runtime bounds checks and loop bounding (3–4× faster on lavapipe), unless the
    /// environment sets `FUSIONSEG_GPU_CHECKS=1`.
    pub(crate) fn audited_pipeline(
        &self,
        key: &str,
        wgsl_source: &str,
        entry_point: &str,
    ) -> Result<Arc<wgpu::ComputePipeline>> {
        let checks = std::env::var("FUSIONSEG_GPU_CHECKS").is_ok_and(|v| v == "1");
        self.cached_pipeline(key, wgsl_source, entry_point, &[], !checks)
    }

    fn cached_pipeline(
        &self,
        key: &str,
        wgsl_source: &str,
        entry_point: &str,
        constants: &[(&str, f64)],
        audited: bool,
    ) -> Result<Arc<wgpu::ComputePipeline>> {
        let mut pkey = format!(
            "{key}::{entry_point}{}",
            if audited { "#audited" } else { "" }
        );
        for (k, v) in constants {
            pkey.push_str(&format!(";{k}={v}"));
        }
        if let Some(p) = self
            .inner
            .pipelines
            .lock()
            .expect("pipeline cache")
            .get(&pkey)
        {
            return Ok(p.clone());
        }
        let module = self.module(key, wgsl_source, audited)?;
        let pipeline = self.scoped(&format!("pipeline {pkey}"), || {
            self.device()
                .create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
                    label: Some(&pkey),
                    layout: None,
                    module: &module,
                    entry_point: Some(entry_point),
                    compilation_options: wgpu::PipelineCompilationOptions {
                        constants,
                        zero_initialize_workgroup_memory: false,
                    },
                    cache: None,
                })
        })?;
        let pipeline = Arc::new(pipeline);
        self.inner
            .pipelines
            .lock()
            .expect("pipeline cache")
            .insert(pkey, pipeline.clone());
        Ok(pipeline)
    }

    /// The shader module `key`, compiled once from `wgsl_source`.
    fn module(&self, key: &str, wgsl_source: &str, audited: bool) -> Result<wgpu::ShaderModule> {
        let cache_key = format!("{key}{}", if audited { "#audited" } else { "" });
        if let Some(m) = self
            .inner
            .modules
            .lock()
            .expect("module cache")
            .get(&cache_key)
        {
            return Ok(m.clone());
        }
        let module = self.scoped(&format!("shader module '{key}'"), || {
            let desc = wgpu::ShaderModuleDescriptor {
                label: Some(key),
                source: wgpu::ShaderSource::Wgsl(wgsl_source.into()),
            };
            if audited {
                // SAFETY: only the engine's own NN kernels come here (`audited_pipeline`). Every
                // storage access in them is in bounds by construction: reads use indices clamped
                // to the tensor (or guarded by the same bounds the plan compiler checked against
                // the buffer sizes it binds), writes are guarded by the output extent, and every
                // loop is bounded by uniform shape constants. The parity tests run each kernel
                // with poisoned outputs on odd shapes; FUSIONSEG_GPU_CHECKS=1 restores checks.
                unsafe {
                    self.device()
                        .create_shader_module_trusted(desc, wgpu::ShaderRuntimeChecks::unchecked())
                }
            } else {
                self.device().create_shader_module(desc)
            }
        })?;
        self.inner
            .modules
            .lock()
            .expect("module cache")
            .insert(cache_key, module.clone());
        Ok(module)
    }

    /// A storage buffer (`STORAGE | COPY_SRC | COPY_DST`) of at least `bytes` bytes from the
    /// pool, created when no free one fits. `what` names the tensor for error messages.
    pub fn acquire_buffer(&self, bytes: u64, what: &str) -> Result<wgpu::Buffer> {
        let limits = self.limits();
        let bytes = bytes.max(4);
        if bytes > limits.max_storage_buffer_binding_size || bytes > limits.max_buffer_size {
            return Err(Error::Gpu(format!(
                "{what}: {bytes} bytes exceed the device's storage binding limit ({} bytes) or \
                 buffer limit ({} bytes)",
                limits.max_storage_buffer_binding_size, limits.max_buffer_size
            )));
        }
        let size = bytes.div_ceil(256) * 256;
        let mut pool = self.inner.pool.lock().expect("buffer pool");
        // Best fit among free buffers no more than twice the size asked for.
        let best = pool
            .free
            .iter()
            .enumerate()
            .filter(|(_, b)| b.size() >= size && b.size() <= 2 * size)
            .min_by_key(|(_, b)| b.size())
            .map(|(i, _)| i);
        if let Some(i) = best {
            return Ok(pool.free.swap_remove(i));
        }
        pool.created += 1;
        drop(pool);
        self.scoped(&format!("allocating {what} ({size} bytes)"), || {
            self.device().create_buffer(&wgpu::BufferDescriptor {
                label: Some(what),
                size,
                usage: POOL_USAGE,
                mapped_at_creation: false,
            })
        })
    }

    /// Returns a buffer obtained from [`GpuContext::acquire_buffer`] to the pool.
    pub fn release_buffer(&self, buffer: wgpu::Buffer) {
        self.inner
            .pool
            .lock()
            .expect("buffer pool")
            .free
            .push(buffer);
    }

    /// Pool counters.
    pub fn pool_stats(&self) -> PoolStats {
        let pool = self.inner.pool.lock().expect("buffer pool");
        PoolStats {
            created: pool.created,
            free: pool.free.len(),
        }
    }

    /// A new (unpooled) buffer with `usage` initialised with `data`.
    pub fn buffer_init(&self, what: &str, data: &[u8], usage: wgpu::BufferUsages) -> wgpu::Buffer {
        use wgpu::util::DeviceExt;
        self.device()
            .create_buffer_init(&wgpu::util::BufferInitDescriptor {
                label: Some(what),
                contents: data,
                usage,
            })
    }

    /// A storage buffer holding `data` (at least 4 bytes, so empty arrays still bind).
    pub fn storage_f32(&self, what: &str, data: &[f32]) -> wgpu::Buffer {
        let bytes: &[u8] = if data.is_empty() {
            &[0; 4]
        } else {
            bytemuck::cast_slice(data)
        };
        self.buffer_init(
            what,
            bytes,
            wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_DST,
        )
    }

    /// Writes `data` at the start of `buffer` (queued; visible to the next submission).
    pub fn upload_f32(&self, buffer: &wgpu::Buffer, data: &[f32]) {
        self.queue()
            .write_buffer(buffer, 0, bytemuck::cast_slice(data));
    }

    /// Fills the first `len` floats of `buffer` with `value` (tests poison outputs with NaN).
    pub fn fill_f32(&self, buffer: &wgpu::Buffer, len: usize, value: f32) {
        self.upload_f32(buffer, &vec![value; len]);
    }

    /// Copies the first `len` floats of `buffer` (needs `COPY_SRC`) back to the host, waiting
    /// for all submitted work.
    pub fn read_buffer_f32(&self, buffer: &wgpu::Buffer, len: usize) -> Result<Vec<f32>> {
        let bytes = (len as u64 * 4).div_ceil(4) * 4;
        if bytes > buffer.size() {
            return Err(Error::Gpu(format!(
                "read_buffer_f32: {len} floats requested from a {}-byte buffer",
                buffer.size()
            )));
        }
        if len == 0 {
            return Ok(Vec::new());
        }
        let staging = self.device().create_buffer(&wgpu::BufferDescriptor {
            label: Some("readback"),
            size: bytes,
            usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let mut enc = self
            .device()
            .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                label: Some("readback"),
            });
        enc.copy_buffer_to_buffer(buffer, 0, &staging, 0, bytes);
        self.submit(enc.finish());
        let mut out = vec![0.0; len];
        self.read_mapped(&mut [(&staging, &mut out[..])])?;
        Ok(out)
    }

    /// Maps every `MAP_READ` staging buffer (already filled by a submitted copy), waits, and
    /// copies each into its destination slice, then unmaps.
    pub fn read_mapped(&self, targets: &mut [(&wgpu::Buffer, &mut [f32])]) -> Result<()> {
        type MapResult = Option<std::result::Result<(), wgpu::BufferAsyncError>>;
        let results: Arc<Mutex<Vec<MapResult>>> = Arc::new(Mutex::new(vec![None; targets.len()]));
        for (i, (buf, dst)) in targets.iter().enumerate() {
            let bytes = dst.len() as u64 * 4;
            if bytes > buf.size() {
                return Err(Error::Gpu(format!(
                    "readback of {} floats from a {}-byte staging buffer",
                    dst.len(),
                    buf.size()
                )));
            }
            let r = results.clone();
            buf.map_async(wgpu::MapMode::Read, ..bytes.max(4), move |res| {
                r.lock().expect("map results")[i] = Some(res);
            });
        }
        // Another thread polling the same device at the same time may be the one that runs our
        // map callbacks, and our own poll can return before it has: wait for every callback.
        let mut waits = 0;
        loop {
            self.device()
                .poll(wgpu::PollType::wait_indefinitely())
                .map_err(|e| Error::Gpu(format!("waiting for the GPU: {e}")))?;
            let pending = results
                .lock()
                .expect("map results")
                .iter()
                .any(Option::is_none);
            if !pending || waits == 1000 {
                break;
            }
            waits += 1;
            std::thread::sleep(std::time::Duration::from_millis(1));
        }
        let results = results.lock().expect("map results").clone();
        for r in &results {
            match r {
                Some(Ok(())) => {}
                Some(Err(e)) => return Err(Error::Gpu(format!("mapping readback buffer: {e}"))),
                None => return Err(Error::Gpu("readback buffer was never mapped".into())),
            }
        }
        for (buf, dst) in targets.iter_mut() {
            let bytes = dst.len() as u64 * 4;
            {
                let view = buf
                    .get_mapped_range(..bytes.max(4))
                    .map_err(|e| Error::Gpu(format!("reading mapped buffer: {e}")))?;
                let src: &[u8] = &view[..bytes as usize];
                for (d, b) in dst.iter_mut().zip(src.chunks_exact(4)) {
                    *d = f32::from_le_bytes([b[0], b[1], b[2], b[3]]);
                }
            }
            buf.unmap();
        }
        Ok(())
    }

    /// Blocks until all submitted work has finished (benchmarks call this before reading the
    /// clock).
    pub fn wait_idle(&self) -> Result<()> {
        self.device()
            .poll(wgpu::PollType::wait_indefinitely())
            .map(|_| ())
            .map_err(|e| Error::Gpu(format!("waiting for the GPU: {e}")))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn summary(name: &str, ty: &str, backend: &str) -> AdapterSummary {
        AdapterSummary {
            name: name.into(),
            backend: backend.into(),
            device_type: ty.into(),
            driver: String::new(),
            driver_info: String::new(),
            compute: true,
        }
    }

    #[test]
    fn prefers_discrete_then_integrated_then_cpu() {
        let a = vec![
            summary("llvmpipe", "Cpu", "Vulkan"),
            summary("Intel UHD", "IntegratedGpu", "Vulkan"),
            summary("RTX 4090", "DiscreteGpu", "Vulkan"),
        ];
        assert_eq!(choose_adapter(&a, None).unwrap(), 2);
        assert_eq!(choose_adapter(&a[..2], None).unwrap(), 1);
        let gl = vec![
            summary("llvmpipe gl", "Cpu", "Gl"),
            summary("llvmpipe", "Cpu", "Vulkan"),
        ];
        assert_eq!(choose_adapter(&gl, None).unwrap(), 1);
    }

    #[test]
    fn name_substring_is_case_insensitive() {
        let a = vec![
            summary("RTX 4090", "DiscreteGpu", "Vulkan"),
            summary("llvmpipe (LLVM 15)", "Cpu", "Vulkan"),
        ];
        assert_eq!(choose_adapter(&a, Some("LLVMpipe")).unwrap(), 1);
    }

    #[test]
    fn unmatched_name_lists_adapters() {
        let a = vec![summary("llvmpipe (LLVM 15)", "Cpu", "Vulkan")];
        let err = choose_adapter(&a, Some("no-such-gpu"))
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("no-such-gpu") && err.contains("llvmpipe"),
            "{err}"
        );
        let err = choose_adapter(&[], None).unwrap_err().to_string();
        assert!(err.contains("no adapters found"), "{err}");
    }

    #[test]
    fn opening_an_unknown_adapter_is_a_clear_error() {
        let err = GpuContext::with_adapter_name(Some("no-such-adapter-xyz"))
            .unwrap_err()
            .to_string();
        assert!(err.contains("no-such-adapter-xyz"), "{err}");
    }

    #[test]
    fn gl_only_on_request() {
        let native = instance_backends(None);
        assert!(!native.contains(wgpu::Backends::GL));
        assert!(native.contains(wgpu::Backends::VULKAN | wgpu::Backends::METAL));
        assert_eq!(instance_backends(Some("  ")), native);
        assert_eq!(instance_backends(Some("gl")), wgpu::Backends::GL);
        assert_eq!(
            instance_backends(Some("vulkan, gl")),
            wgpu::Backends::VULKAN | wgpu::Backends::GL
        );
    }

    #[test]
    fn adapters_without_compute_are_skipped() {
        let mut a = vec![summary("old gl", "DiscreteGpu", "Gl")];
        a[0].compute = false;
        assert!(choose_adapter(&a, None).is_err());
        assert!(choose_adapter(&a, Some("old")).is_err());
    }
}
