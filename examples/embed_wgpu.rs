//! Embedding fusionseg in a program that already owns a wgpu device.
//!
//! The program creates its own instance, adapter, device and queue (as a renderer would), wraps
//! them with `GpuContext::from_device_queue`, compiles a small segmentation head into a plan,
//! runs it with the output left on the GPU, and then consumes that output buffer in a compute
//! pass of its own, on the same queue, without a CPU round trip.
//!
//! Run: `cargo run --example embed_wgpu` (needs a GPU adapter; lavapipe works).

use fusionseg::backend::gpu::{GpuBackend, GpuContext};
use fusionseg::nn::graph::{Activation, Conv2d, Graph, Op};
use fusionseg::Tensor;

/// The host program's own kernel: thresholds the engine's confidence map into a mask.
const THRESHOLD_WGSL: &str = r#"
@group(0) @binding(0) var<storage, read> conf: array<f32>;
@group(0) @binding(1) var<storage, read_write> mask: array<f32>;
@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    if gid.x < arrayLength(&mask) {
        mask[gid.x] = select(0.0, 1.0, conf[gid.x] > 0.5);
    }
}
"#;

fn main() -> fusionseg::Result<()> {
    // 1. The host program's own wgpu set-up.
    let instance = wgpu::Instance::new(wgpu::InstanceDescriptor::new_without_display_handle());
    let adapter =
        match pollster::block_on(instance.request_adapter(&wgpu::RequestAdapterOptions::default()))
        {
            Ok(a) => a,
            Err(e) => {
                eprintln!("no GPU adapter on this machine ({e}); nothing to embed into");
                return Ok(());
            }
        };
    let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
        label: Some("host program"),
        // The engine binds up to 5 storage buffers per kernel; ask for the adapter's limits.
        required_limits: adapter.limits(),
        ..Default::default()
    }))
    .map_err(|e| fusionseg::Error::Gpu(format!("request_device: {e}")))?;

    // 2. Hand clones of the device and queue to fusionseg.
    let ctx = GpuContext::from_device_queue(device.clone(), queue.clone(), adapter.get_info());
    let backend = GpuBackend::from_context(ctx);

    // 3. A tiny network: 3×3 conv + ReLU, 1×1 conv + sigmoid → one confidence channel.
    let mut g = Graph::new();
    let x = g.input("image", 3);
    let c1 = Conv2d {
        weight: Tensor::random([8, 3, 3, 3], 1, -0.5, 0.5),
        bias: Some(vec![0.0; 8]),
        stride: 1,
        padding: 1,
        groups: 1,
        activation: Activation::Relu,
        dilation: 1,
    };
    let c2 = Conv2d {
        weight: Tensor::random([1, 8, 1, 1], 2, -0.5, 0.5),
        bias: Some(vec![0.1]),
        stride: 1,
        padding: 0,
        groups: 1,
        activation: Activation::Sigmoid,
        dilation: 1,
    };
    let h = g.push("head.0", Op::Conv2d(c1), vec![x]);
    let y = g.push("head.1", Op::Conv2d(c2), vec![h]);
    g.output(y);

    let shape = [1, 3, 48, 64];
    let mut plan = backend.compile_gpu(&g, &[shape])?;
    let image = Tensor::random(shape, 3, 0.0, 1.0);
    plan.run_on_device(&[&image])?;

    // 4. The host's own pass reads the engine's output buffer directly.
    let n = 48 * 64;
    let mask = device.create_buffer(&wgpu::BufferDescriptor {
        label: Some("mask"),
        size: n as u64 * 4,
        usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_SRC,
        mapped_at_creation: false,
    });
    let module = device.create_shader_module(wgpu::ShaderModuleDescriptor {
        label: Some("threshold"),
        source: wgpu::ShaderSource::Wgsl(THRESHOLD_WGSL.into()),
    });
    let pipeline = device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
        label: Some("threshold"),
        layout: None,
        module: &module,
        entry_point: Some("main"),
        compilation_options: Default::default(),
        cache: None,
    });
    let bind = device.create_bind_group(&wgpu::BindGroupDescriptor {
        label: Some("threshold"),
        layout: &pipeline.get_bind_group_layout(0),
        entries: &[
            wgpu::BindGroupEntry {
                binding: 0,
                resource: wgpu::BindingResource::Buffer(wgpu::BufferBinding {
                    buffer: plan.output_buffer(0),
                    offset: 0,
                    size: wgpu::BufferSize::new(n as u64 * 4),
                }),
            },
            wgpu::BindGroupEntry {
                binding: 1,
                resource: mask.as_entire_binding(),
            },
        ],
    });
    let mut enc = device.create_command_encoder(&Default::default());
    {
        let mut pass = enc.begin_compute_pass(&Default::default());
        pass.set_pipeline(&pipeline);
        pass.set_bind_group(0, &bind, &[]);
        pass.dispatch_workgroups((n as u32).div_ceil(64), 1, 1);
    }
    queue.submit([enc.finish()]);

    let conf = plan.context().read_buffer_f32(plan.output_buffer(0), n)?;
    let mask = plan.context().read_buffer_f32(&mask, n)?;
    let fg = mask.iter().filter(|&&m| m > 0.5).count();
    let mean = conf.iter().sum::<f32>() / n as f32;
    println!(
        "adapter: {}; confidence map {}×{} (mean {mean:.3}); host mask: {fg} of {n} pixels foreground",
        plan.context().info().name,
        shape[3],
        shape[2]
    );
    Ok(())
}
