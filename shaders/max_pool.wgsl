// 2×2 max-pool, stride 2; an odd trailing row/column is dropped (PyTorch floor mode).
// CPU twin: backend::cpu::ops::max_pool2x2. One thread per output element, 2-D dispatch.

struct Params {
    len: u32,   // output elements (planes · oh · ow)
    ih: u32,
    iw: u32,
    oh: u32,
    ow: u32,
    _p0: u32,
    _p1: u32,
    _p2: u32,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> src: array<f32>;
@group(0) @binding(2) var<storage, read_write> dst: array<f32>;

const WG: u32 = 64u;

@compute @workgroup_size(WG)
fn max_pool2x2(@builtin(global_invocation_id) gid: vec3<u32>,
               @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = gid.x + gid.y * nwg.x * WG;
    if i >= p.len { return; }
    let ox = i % p.ow;
    let oy = (i / p.ow) % p.oh;
    let plane = i / (p.ow * p.oh);
    let base = (plane * p.ih + 2u * oy) * p.iw + 2u * ox;
    let a = max(src[base], src[base + 1u]);
    let b = max(src[base + p.iw], src[base + p.iw + 1u]);
    dst[i] = max(a, b);
}
