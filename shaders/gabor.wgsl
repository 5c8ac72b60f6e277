// Gabor filter bank of the GBDT baseline (seed 000 [10]): the magnitude of every complex
// kernel's response on a grey image, one thread per (pixel, filter).
//
// out[f * w * h + y * w + x] = | sum_{v,u} k_f(u, v) * grey(clamp(x + u), clamp(y + v)) |
// with k_f's taps (re, im) at taps[offset_f + (v + r_f) * (2 r_f + 1) + (u + r_f)] and
// clamp-to-edge addressing. CPU twin: `gbdt::gabor::filter_cpu`.

struct GaborParams {
    width: u32,
    height: u32,
    filters: u32,
    groups_x: u32,
}

@group(0) @binding(0) var<storage, read> grey: array<f32>;
@group(0) @binding(1) var<storage, read> taps: array<vec2<f32>>;
// Per filter: (tap offset, radius).
@group(0) @binding(2) var<storage, read> table: array<vec2<u32>>;
@group(0) @binding(3) var<storage, read_write> out: array<f32>;
@group(0) @binding(4) var<uniform> params: GaborParams;

const WG: u32 = 64u; // substituted by the host (gbdt::gpu)

@compute @workgroup_size(WG)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let pixels = params.width * params.height;
    let pixel = (wid.x + wid.y * params.groups_x) * WG + lid;
    let f = wid.z;
    if (pixel >= pixels || f >= params.filters) {
        return;
    }
    let x = i32(pixel % params.width);
    let y = i32(pixel / params.width);
    let entry = table[f];
    let r = i32(entry.y);
    let side = 2 * r + 1;
    let w = i32(params.width);
    let h = i32(params.height);
    var acc = vec2<f32>(0.0, 0.0);
    for (var dv = -r; dv <= r; dv = dv + 1) {
        let row = clamp(y + dv, 0, h - 1) * w;
        let base = entry.x + u32((dv + r) * side);
        for (var du = -r; du <= r; du = du + 1) {
            let p = grey[u32(row + clamp(x + du, 0, w - 1))];
            acc = acc + taps[base + u32(du + r)] * p;
        }
    }
    out[f * pixels + pixel] = length(acc);
}
