// Softmax over the channel dimension of an NCHW tensor, max-subtracted for stability.
// CPU twin: backend::cpu::ops::softmax_channels. One thread per (batch, pixel), 2-D dispatch.

struct SoftmaxParams {
    len: u32,   // n · h · w
    c: u32,
    hw: u32,
    _pad: u32,
}

@group(0) @binding(0) var<uniform> p: SoftmaxParams;
@group(0) @binding(1) var<storage, read> src: array<f32>;
@group(0) @binding(2) var<storage, read_write> dst: array<f32>;

const WG: u32 = 64u;

@compute @workgroup_size(WG)
fn softmax_channels(@builtin(global_invocation_id) gid: vec3<u32>,
                    @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = gid.x + gid.y * nwg.x * WG;
    if i >= p.len { return; }
    let b = i / p.hw;
    let px = i % p.hw;
    let base = b * p.c * p.hw + px;
    var m = src[base];
    for (var c = 1u; c < p.c; c++) {
        m = max(m, src[base + c * p.hw]);
    }
    var sum = 0.0;
    for (var c = 0u; c < p.c; c++) {
        let e = exp(src[base + c * p.hw] - m);
        dst[base + c * p.hw] = e;
        sum += e;
    }
    let inv = 1.0 / sum;
    for (var c = 0u; c < p.c; c++) {
        dst[base + c * p.hw] *= inv;
    }
}
