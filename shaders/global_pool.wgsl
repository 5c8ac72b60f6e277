// Global average / max pooling: N×C×H×W → N×C×1×1.
// CPU twins: backend::cpu::gating::{global_avg_pool, global_max_pool}.
// One workgroup per (n, c) plane (2-D grid: plane = x + y · groups_x); each thread folds a
// strided share of the plane, then thread 0 folds the WG partial results.

struct GlobalPoolParams {
    planes: u32,   // n · c
    plane: u32,    // h · w
    _pad0: u32,
    _pad1: u32,
}

@group(0) @binding(0) var<uniform> p: GlobalPoolParams;
@group(0) @binding(1) var<storage, read> src: array<f32>;
@group(0) @binding(2) var<storage, read_write> dst: array<f32>;

const WG: u32 = 64u;

var<workgroup> part: array<f32, WG>;

fn plane_id(wid: vec3<u32>, nwg: vec3<u32>) -> u32 {
    return wid.x + wid.y * nwg.x;
}

@compute @workgroup_size(WG)
fn global_avg_pool(@builtin(workgroup_id) wid: vec3<u32>,
                   @builtin(num_workgroups) nwg: vec3<u32>,
                   @builtin(local_invocation_index) li: u32) {
    let q = plane_id(wid, nwg);
    if q >= p.planes { return; }
    let base = q * p.plane;
    var s = 0.0;
    for (var i = li; i < p.plane; i += WG) {
        s += src[base + i];
    }
    part[li] = s;
    workgroupBarrier();
    if li == 0u {
        var t = 0.0;
        for (var k = 0u; k < WG; k++) {
            t += part[k];
        }
        dst[q] = t / f32(p.plane);
    }
}

@compute @workgroup_size(WG)
fn global_max_pool(@builtin(workgroup_id) wid: vec3<u32>,
                   @builtin(num_workgroups) nwg: vec3<u32>,
                   @builtin(local_invocation_index) li: u32) {
    let q = plane_id(wid, nwg);
    if q >= p.planes { return; }
    let base = q * p.plane;
    var m = src[base];
    for (var i = li; i < p.plane; i += WG) {
        m = max(m, src[base + i]);
    }
    part[li] = m;
    workgroupBarrier();
    if li == 0u {
        var t = part[0];
        for (var k = 1u; k < WG; k++) {
            t = max(t, part[k]);
        }
        dst[q] = t;
    }
}
