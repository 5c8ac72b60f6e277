// Element-wise ops on NCHW f32 tensors: activation, affine, add, eval-mode batch norm.
// CPU twins: backend::cpu::ops::{activation, affine, add, batch_norm_eval}.
// One thread per element; the dispatch is 2-D so large tensors stay under the 65535
// workgroups-per-dimension limit (linear id = x + y · (groups_x · WG)).

struct ElementwiseParams {
    len: u32,       // elements
    hw: u32,        // h · w (batch norm: channel = (i / hw) % channels)
    channels: u32,
    act: u32,       // 0 none, 1 relu, 2 leaky relu, 3 sigmoid
    alpha: f32,     // leaky-relu slope
    scale: f32,     // affine
    shift: f32,     // affine
    _pad: u32,
}

@group(0) @binding(0) var<uniform> p: ElementwiseParams;
@group(0) @binding(1) var<storage, read> src: array<f32>;
@group(0) @binding(2) var<storage, read_write> dst: array<f32>;
// add: the second operand; batch_norm: per-channel (scale, shift) pairs.
@group(0) @binding(3) var<storage, read> src2: array<f32>;

const WG: u32 = 64u;

fn linear_id(gid: vec3<u32>, nwg: vec3<u32>) -> u32 {
    return gid.x + gid.y * nwg.x * WG;
}

@compute @workgroup_size(WG)
fn activation(@builtin(global_invocation_id) gid: vec3<u32>,
              @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = linear_id(gid, nwg);
    if i >= p.len { return; }
    dst[i] = activate(src[i], p.act, p.alpha);
}

@compute @workgroup_size(WG)
fn affine(@builtin(global_invocation_id) gid: vec3<u32>,
          @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = linear_id(gid, nwg);
    if i >= p.len { return; }
    dst[i] = p.scale * src[i] + p.shift;
}

@compute @workgroup_size(WG)
fn add(@builtin(global_invocation_id) gid: vec3<u32>,
       @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = linear_id(gid, nwg);
    if i >= p.len { return; }
    dst[i] = src[i] + src2[i];
}

@compute @workgroup_size(WG)
fn batch_norm(@builtin(global_invocation_id) gid: vec3<u32>,
              @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = linear_id(gid, nwg);
    if i >= p.len { return; }
    let c = (i / p.hw) % p.channels;
    dst[i] = src2[2u * c] * src[i] + src2[2u * c + 1u];
}
