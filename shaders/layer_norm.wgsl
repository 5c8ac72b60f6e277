// LayerNorm over the channels of every token of an NCHW tensor (token = pixel), two passes
// (mean, then biased variance) in f32: y = γ·(x − μ)/√(σ² + ε) + β.
// CPU twin: backend::cpu::transformer::layer_norm. One thread per (batch, token), 2-D dispatch;
// adjacent threads read adjacent tokens of the same channel plane.

struct LayerNormParams {
    len: u32,   // n · h · w tokens
    c: u32,
    hw: u32,
    eps: f32,
}

@group(0) @binding(0) var<uniform> p: LayerNormParams;
@group(0) @binding(1) var<storage, read> src: array<f32>;
@group(0) @binding(2) var<storage, read_write> dst: array<f32>;
// (γ, β) pairs, one per channel.
@group(0) @binding(3) var<storage, read> affine: array<f32>;

const WG: u32 = 64u;

@compute @workgroup_size(WG)
fn layer_norm(@builtin(global_invocation_id) gid: vec3<u32>,
              @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = gid.x + gid.y * nwg.x * WG;
    if i >= p.len { return; }
    let b = i / p.hw;
    let t = i % p.hw;
    let base = b * p.c * p.hw + t;
    var sum = 0.0;
    for (var c = 0u; c < p.c; c++) {
        sum += src[base + c * p.hw];
    }
    let mean = sum / f32(p.c);
    var var_sum = 0.0;
    for (var c = 0u; c < p.c; c++) {
        let d = src[base + c * p.hw] - mean;
        var_sum += d * d;
    }
    let inv = inverseSqrt(var_sum / f32(p.c) + p.eps);
    for (var c = 0u; c < p.c; c++) {
        let k = base + c * p.hw;
        dst[k] = (src[k] - mean) * inv * affine[2u * c] + affine[2u * c + 1u];
    }
}
