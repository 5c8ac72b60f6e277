// Multi-head scaled dot-product attention, flash style: the L×S score matrix is never
// materialised. Each thread owns one query of one head and keeps a running maximum m, a
// running sum l and a D-wide accumulator (online softmax); the workgroup walks the keys in
// tiles of TK, loading each tile's keys and values into workgroup memory once for all its
// queries, and rescales its partial sums by exp(m_old − m_new) when a tile raises the maximum.
// q: N×C×H×W (L = H·W tokens); kv: N×2C×h×w (S = h·w tokens; channels 0..C keys, C..2C values);
// head k uses channels k·D..(k+1)·D. out_i = Σ_j softmax_j(q_i·k_j·scale)·v_j.
// CPU twin: backend::cpu::transformer::attention. Grid: (⌈L/WG⌉, heads, N).

struct AttentionParams {
    l: u32,
    s: u32,
    c: u32,
    scale: f32,
}

@group(0) @binding(0) var<uniform> p: AttentionParams;
@group(0) @binding(1) var<storage, read> q: array<f32>;
@group(0) @binding(2) var<storage, read_write> dst: array<f32>;
@group(0) @binding(3) var<storage, read> kv: array<f32>;

const WG: u32 = 64u;
const D: u32 = 32u;  // head size (channels per head)
const TK: u32 = 16u; // keys per tile

var<workgroup> ktile: array<f32, TK * D>;
var<workgroup> vtile: array<f32, TK * D>;

@compute @workgroup_size(WG)
fn attention(@builtin(global_invocation_id) gid: vec3<u32>,
             @builtin(local_invocation_id) lid: vec3<u32>,
             @builtin(workgroup_id) wid: vec3<u32>) {
    let head = wid.y;
    let b = wid.z;
    let i = min(gid.x, p.l - 1u); // threads past the last query still help load tiles
    let qbase = (b * p.c + head * D) * p.l + i;
    var qv: array<f32, D>;
    var acc: array<f32, D>;
    for (var e = 0u; e < D; e++) {
        qv[e] = q[qbase + e * p.l] * p.scale;
        acc[e] = 0.0;
    }
    let kbase = (b * 2u * p.c + head * D) * p.s;
    let vbase = kbase + p.c * p.s;
    var m = -3.0e38;
    var sum = 0.0;
    for (var j0 = 0u; j0 < p.s; j0 += TK) {
        workgroupBarrier();
        // Adjacent threads load adjacent keys of one channel (coalesced).
        for (var t = lid.x; t < TK * D; t += WG) {
            let jj = t % TK;
            let e = t / TK;
            let j = j0 + jj;
            var kval = 0.0;
            var vval = 0.0;
            if j < p.s {
                kval = kv[kbase + e * p.s + j];
                vval = kv[vbase + e * p.s + j];
            }
            ktile[jj * D + e] = kval;
            vtile[jj * D + e] = vval;
        }
        workgroupBarrier();
        let count = min(TK, p.s - j0);
        var sc: array<f32, TK>;
        var tile_max = m;
        for (var jj = 0u; jj < count; jj++) {
            var qk = 0.0;
            for (var e = 0u; e < D; e++) {
                qk += qv[e] * ktile[jj * D + e];
            }
            sc[jj] = qk;
            tile_max = max(tile_max, qk);
        }
        let corr = exp(m - tile_max);
        sum *= corr;
        for (var e = 0u; e < D; e++) {
            acc[e] *= corr;
        }
        for (var jj = 0u; jj < count; jj++) {
            let pj = exp(sc[jj] - tile_max);
            sum += pj;
            for (var e = 0u; e < D; e++) {
                acc[e] += pj * vtile[jj * D + e];
            }
        }
        m = tile_max;
    }
    if gid.x < p.l {
        let inv = 1.0 / sum;
        for (var e = 0u; e < D; e++) {
            dst[qbase + e * p.l] = acc[e] * inv;
        }
    }
}
