// k×k max-pool with stride and implicit −∞ padding (PyTorch MaxPool2d, floor mode).
// CPU twin: backend::cpu::pool::max_pool2d. One thread per output element, 2-D dispatch
// (linear id = x + y · (groups_x · WG)); the window is clipped to the input, and every
// window holds at least one input element (padding ≤ kernel / 2).

struct MaxPool2dParams {
    len: u32,   // output elements (planes · oh · ow)
    ih: u32,
    iw: u32,
    oh: u32,
    ow: u32,
    kernel: u32,
    stride: u32,
    padding: u32,
}

@group(0) @binding(0) var<uniform> p: MaxPool2dParams;
@group(0) @binding(1) var<storage, read> src: array<f32>;
@group(0) @binding(2) var<storage, read_write> dst: array<f32>;

const WG: u32 = 64u;

@compute @workgroup_size(WG)
fn max_pool2d(@builtin(global_invocation_id) gid: vec3<u32>,
              @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = gid.x + gid.y * nwg.x * WG;
    if i >= p.len { return; }
    let ox = i % p.ow;
    let oy = (i / p.ow) % p.oh;
    let plane = i / (p.ow * p.oh);
    // Window [start, start + kernel) in padded coordinates, clipped to the input.
    let sy = oy * p.stride;
    let sx = ox * p.stride;
    let y0 = select(sy - p.padding, 0u, sy < p.padding);
    let x0 = select(sx - p.padding, 0u, sx < p.padding);
    let y1 = min(sy + p.kernel - p.padding, p.ih);
    let x1 = min(sx + p.kernel - p.padding, p.iw);
    let base = plane * p.ih * p.iw;
    var m = src[base + y0 * p.iw + x0];
    for (var y = y0; y < y1; y++) {
        for (var x = x0; x < x1; x++) {
            m = max(m, src[base + y * p.iw + x]);
        }
    }
    dst[i] = m;
}
