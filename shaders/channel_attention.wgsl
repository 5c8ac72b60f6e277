// CMX's channel-context attention (the CrossAttention of its feature fusion module), two
// passes. `channel_context`: one thread per (batch, head, value channel b) forms the column
// z_{·,b} = Σ_t k_{t,·}·v_{t,b}·scale of the d×d context and soft-maxes it over the key channel
// (PyTorch dim=-2) into `ctx`. `channel_apply`: one thread per output element,
// out_{t,b} = Σ_a q_{t,a}·ctx_{a,b}. q: N×C×H×W (L tokens); kv: N×2C×h×w (S tokens; keys
// then values); head k = channels k·d..(k+1)·d. CPU twin:
// backend::cpu::transformer::channel_attention. 2-D dispatches.

struct ChannelAttentionParams {
    threads: u32,   // threads of this pass
    l: u32,
    s: u32,
    c: u32,
    heads: u32,
    d: u32,
    scale: f32,
    _pad: u32,
}

@group(0) @binding(0) var<uniform> p: ChannelAttentionParams;
@group(0) @binding(1) var<storage, read> kv: array<f32>;
// [N, heads, d, d], row = key channel a, column = value channel b.
@group(0) @binding(2) var<storage, read_write> ctx: array<f32>;
@group(0) @binding(3) var<storage, read> q: array<f32>;
@group(0) @binding(4) var<storage, read_write> dst: array<f32>;

const WG: u32 = 64u;

@compute @workgroup_size(WG)
fn channel_context(@builtin(global_invocation_id) gid: vec3<u32>,
                   @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = gid.x + gid.y * nwg.x * WG;
    if i >= p.threads { return; }
    let col = i % p.d;
    let hd = (i / p.d) % p.heads;
    let b = i / (p.d * p.heads);
    let kbase = (b * 2u * p.c + hd * p.d) * p.s;
    let vrow = (b * 2u * p.c + p.c + hd * p.d + col) * p.s;
    let cbase = (b * p.heads + hd) * p.d * p.d + col;
    var m = -3.0e38;
    for (var a = 0u; a < p.d; a++) {
        var z = 0.0;
        let krow = kbase + a * p.s;
        for (var t = 0u; t < p.s; t++) {
            z += kv[krow + t] * kv[vrow + t];
        }
        z *= p.scale;
        ctx[cbase + a * p.d] = z;
        m = max(m, z);
    }
    var sum = 0.0;
    for (var a = 0u; a < p.d; a++) {
        let e = exp(ctx[cbase + a * p.d] - m);
        ctx[cbase + a * p.d] = e;
        sum += e;
    }
    let inv = 1.0 / sum;
    for (var a = 0u; a < p.d; a++) {
        ctx[cbase + a * p.d] *= inv;
    }
}

@compute @workgroup_size(WG)
fn channel_apply(@builtin(global_invocation_id) gid: vec3<u32>,
                 @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = gid.x + gid.y * nwg.x * WG;
    if i >= p.threads { return; }
    let t = i % p.l;
    let ch = (i / p.l) % p.c;
    let b = i / (p.l * p.c);
    let hd = ch / p.d;
    let col = ch % p.d;
    let qbase = (b * p.c + hd * p.d) * p.l + t;
    let cbase = (b * p.heads + hd) * p.d * p.d + col;
    var acc = 0.0;
    for (var a = 0u; a < p.d; a++) {
        acc += q[qbase + a * p.l] * ctx[cbase + a * p.d];
    }
    dst[i] = acc;
}
