// Broadcast product / sum of two NCHW tensors (NumPy rules per axis: equal sizes, or 1):
// channel gates N×C×1×1 and spatial gates N×1×H×W applied to N×C×H×W feature maps.
// CPU twin: backend::cpu::gating::broadcast.
// One thread per output element; 2-D dispatch (linear id = x + y · (groups_x · WG)). Each
// operand is read through its element strides, 0 on a broadcast axis.

struct BroadcastParams {
    len: u32,      // output elements
    c: u32,        // output channels
    h: u32,        // output height
    w: u32,        // output width
    a_n: u32,      // strides of operand a (binding 1)
    a_c: u32,
    a_h: u32,
    a_w: u32,
    b_n: u32,      // strides of operand b (binding 3)
    b_c: u32,
    b_h: u32,
    b_w: u32,
}

@group(0) @binding(0) var<uniform> p: BroadcastParams;
@group(0) @binding(1) var<storage, read> a: array<f32>;
@group(0) @binding(2) var<storage, read_write> dst: array<f32>;
@group(0) @binding(3) var<storage, read> b: array<f32>;

const WG: u32 = 64u;

fn linear_id(gid: vec3<u32>, nwg: vec3<u32>) -> u32 {
    return gid.x + gid.y * nwg.x * WG;
}

// (index into a, index into b) of output element i.
fn sources(i: u32) -> vec2<u32> {
    let x = i % p.w;
    let t = i / p.w;
    let y = t % p.h;
    let u = t / p.h;
    let ch = u % p.c;
    let n = u / p.c;
    let ia = n * p.a_n + ch * p.a_c + y * p.a_h + x * p.a_w;
    let ib = n * p.b_n + ch * p.b_c + y * p.b_h + x * p.b_w;
    return vec2<u32>(ia, ib);
}

@compute @workgroup_size(WG)
fn broadcast_mul(@builtin(global_invocation_id) gid: vec3<u32>,
                 @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = linear_id(gid, nwg);
    if i >= p.len { return; }
    let s = sources(i);
    dst[i] = a[s.x] * b[s.y];
}

@compute @workgroup_size(WG)
fn broadcast_add(@builtin(global_invocation_id) gid: vec3<u32>,
                 @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = linear_id(gid, nwg);
    if i >= p.len { return; }
    let s = sources(i);
    dst[i] = a[s.x] + b[s.y];
}
