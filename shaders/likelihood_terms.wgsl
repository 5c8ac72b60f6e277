// Shared prelude (no entry point) of the eq. (4) kernels of seed 000, `likelihood.wgsl` and
// `likelihood_subgroup.wgsl`: many particles in ONE dispatch, one workgroup per particle.
//
// Each workgroup rasterises its particle's convex silhouette polygon into per-row spans
// (pixel centre inside, half-open edges: span [ceil(x_left), ceil(x_right))), clips them by the
// field-of-view spans M_c, dilates by the k x k square (per row: the union of the spans of the k
// rows around it, each widened by k/2; their hull when consecutive non-empty rows' widened spans
// meet, else a pixel scan of the row, as on thin slivers), sums the confidence map inside M and
// inside the ring M_c o (M (+) k - M); the kernels reduce the four sums over the workgroup and
// write one likelihood. Edge cases: empty M -> 0; empty ring -> mean inside.
//
// The confidence map is read where the caller left it: `map_offset` is the element offset of the
// plane (e.g. channel 1 of the CNN output [1, 2, h, w]) inside the bound buffer.

struct LikelihoodParams {
    width: u32,
    height: u32,
    map_offset: u32,
    n_particles: u32,
    radius: i32,
    _pad0: u32,
    _pad1: u32,
    _pad2: u32,
}

@group(0) @binding(0) var<storage, read> conf: array<f32>;
@group(0) @binding(1) var<storage, read> verts: array<vec2<f32>>;
@group(0) @binding(2) var<storage, read> ranges: array<vec2<u32>>;
@group(0) @binding(3) var<storage, read> fov: array<vec2<i32>>;
@group(0) @binding(4) var<storage, read_write> out: array<f32>;
@group(0) @binding(5) var<uniform> params: LikelihoodParams;

// Substituted by the host (tracking::gpu_likelihood::WORKGROUP, MAX_ROWS).
const WG: u32 = 64u;
const MAX_ROWS: u32 = 1024u;

var<workgroup> span_s: array<i32, MAX_ROWS>;
var<workgroup> span_e: array<i32, MAX_ROWS>;

fn row_sum(y: i32, s: i32, e: i32) -> f32 {
    var acc = 0.0;
    let base = params.map_offset + u32(y) * params.width;
    for (var x = s; x < e; x = x + 1) {
        acc = acc + conf[base + u32(x)];
    }
    return acc;
}

/// Steps 1–2 for particle `p`, this thread's share (`lid`) of the rows: the four masked sums
/// (Σ inside M, |M|, Σ ring, |ring|). Contains a workgroup barrier: call from uniform control flow.
fn particle_terms(p: u32, lid: u32) -> vec4<f32> {
    let r = ranges[p];
    let h = i32(params.height);
    let w = i32(params.width);

    // 1. Rasterise and clip by M_c.
    for (var y = i32(lid); y < h; y = y + i32(WG)) {
        let yc = f32(y);
        var lo = 3.0e38;
        var hi = -3.0e38;
        for (var k = 0u; k < r.y; k = k + 1u) {
            let a = verts[r.x + k];
            let b = verts[r.x + (k + 1u) % r.y];
            var pa = a;
            var pb = b;
            if (a.y > b.y) {
                pa = b;
                pb = a;
            }
            if (pa.y <= yc && yc < pb.y) {
                let x = pa.x + (yc - pa.y) * (pb.x - pa.x) / (pb.y - pa.y);
                lo = min(lo, x);
                hi = max(hi, x);
            }
        }
        var s = 0;
        var e = 0;
        if (r.y >= 3u && lo <= hi) {
            s = i32(clamp(ceil(lo), 0.0, f32(w)));
            e = i32(clamp(ceil(hi), 0.0, f32(w)));
            let f = fov[y];
            s = max(s, f.x);
            e = min(e, f.y);
            if (e <= s) {
                s = 0;
                e = 0;
            }
        }
        span_s[y] = s;
        span_e[y] = e;
    }
    workgroupBarrier();

    // 2. Masked sums: inside M, and the ring (dilation ∩ M_c minus M).
    var acc = vec4<f32>(0.0);
    let rad = params.radius;
    for (var y = i32(lid); y < h; y = y + i32(WG)) {
        let ms = span_s[y];
        let me = span_e[y];
        if (me > ms) {
            acc.x = acc.x + row_sum(y, ms, me);
            acc.y = acc.y + f32(me - ms);
        }
        var ds = 2147483647;
        var de = -2147483647;
        var chained = true;
        var ps = 0;
        var pe = 0;
        let y0 = max(y - rad, 0);
        let y1 = min(y + rad, h - 1);
        for (var yy = y0; yy <= y1; yy = yy + 1) {
            let a = span_s[yy];
            let b = span_e[yy];
            if (b > a) {
                if (de > ds && max(a, ps) - min(b, pe) > 2 * rad) {
                    chained = false;
                }
                ps = a;
                pe = b;
                ds = min(ds, a);
                de = max(de, b);
            }
        }
        if (de > ds && !chained) {
            // The widened spans do not form one interval: scan the row's pixels.
            let f = fov[y];
            let base = params.map_offset + u32(y) * params.width;
            for (var x = max(max(ds - rad, 0), f.x); x < min(min(de + rad, w), f.y); x = x + 1) {
                var near = false;
                for (var yy = y0; yy <= y1; yy = yy + 1) {
                    let a = span_s[yy];
                    let b = span_e[yy];
                    near = near || (b > a && a - rad <= x && x < b + rad);
                }
                if (near && !(ms <= x && x < me)) {
                    acc.z = acc.z + conf[base + u32(x)];
                    acc.w = acc.w + 1.0;
                }
            }
        } else if (de > ds) {
            let f = fov[y];
            let s = max(max(ds - rad, 0), f.x);
            let e = min(min(de + rad, w), f.y);
            if (e > s) {
                if (me > ms) {
                    acc.z = acc.z + row_sum(y, s, ms) + row_sum(y, me, e);
                    acc.w = acc.w + f32((ms - s) + (e - me));
                } else {
                    acc.z = acc.z + row_sum(y, s, e);
                    acc.w = acc.w + f32(e - s);
                }
            }
        }
    }
    return acc;
}

/// eq. (4) from the workgroup's four sums `t` (mean inside M minus mean of the ring; empty M → 0,
/// empty ring → the mean inside).
fn likelihood_from_sums(t: vec4<f32>) -> f32 {
    var l = 0.0;
    if (t.y > 0.0) {
        l = t.x / t.y;
        if (t.w > 0.0) {
            l = l - t.z / t.w;
        }
    }
    return l;
}
