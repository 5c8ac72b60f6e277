// Channel slice of an NCHW tensor: dst = src[:, start:start + len].
// CPU twin: backend::cpu::transformer::slice. One thread per output element, 2-D dispatch.

struct SliceParams {
    len: u32,       // output elements
    hw: u32,
    out_c: u32,     // channels of the output
    in_c: u32,      // channels of the input
    start: u32,
    _p0: u32,
    _p1: u32,
    _p2: u32,
}

@group(0) @binding(0) var<uniform> p: SliceParams;
@group(0) @binding(1) var<storage, read> src: array<f32>;
@group(0) @binding(2) var<storage, read_write> dst: array<f32>;

const WG: u32 = 64u;

@compute @workgroup_size(WG)
fn slice_channels(@builtin(global_invocation_id) gid: vec3<u32>,
                  @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = gid.x + gid.y * nwg.x * WG;
    if i >= p.len { return; }
    let t = i % p.hw;
    let ch = (i / p.hw) % p.out_c;
    let b = i / (p.hw * p.out_c);
    dst[i] = src[(b * p.in_c + p.start + ch) * p.hw + t];
}
