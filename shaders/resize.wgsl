// Spatial resize with PyTorch `F.interpolate` semantics, align_corners = False.
// The scales in/out come from the host as f32 (backend::cpu::ops::resize_scale), so both
// backends compute identical source indices.
// nearest:  src = min(floor(dst · scale), in − 1); identity for equal sizes, dst / 2 for 2×.
// bilinear: src = max((dst + 0.5) · scale − 0.5, 0), neighbours clamped to the edge.
// bilinear, align_corners = True (mode 2): src = dst · scale, scale = (in − 1)/(out − 1)
// (backend::cpu::ops::align_corners_scale).
// CPU twin: backend::cpu::ops::resize. One thread per output element, 2-D dispatch.

struct ResizeParams {
    len: u32,   // output elements (planes · oh · ow)
    ih: u32,
    iw: u32,
    oh: u32,
    ow: u32,
    mode: u32,      // 0 nearest, 1 bilinear, 2 bilinear with align_corners
    scale_h: f32,   // ih / oh ((ih − 1)/(oh − 1) for mode 2)
    scale_w: f32,   // iw / ow ((iw − 1)/(ow − 1) for mode 2)
}

@group(0) @binding(0) var<uniform> p: ResizeParams;
@group(0) @binding(1) var<storage, read> src: array<f32>;
@group(0) @binding(2) var<storage, read_write> dst: array<f32>;

const WG: u32 = 64u;

// Source coordinate, lower index, upper index and weight of the upper one along one axis.
fn axis(d: u32, n_in: u32, scale: f32, corners: bool) -> vec3<f32> {
    let s = select(max((f32(d) + 0.5) * scale - 0.5, 0.0), f32(d) * scale, corners);
    let lo = min(u32(floor(s)), n_in - 1u);
    let hi = min(lo + 1u, n_in - 1u);
    return vec3<f32>(f32(lo), f32(hi), clamp(s - f32(lo), 0.0, 1.0));
}

fn nearest(d: u32, n_in: u32, n_out: u32, scale: f32) -> u32 {
    if n_out == n_in { return d; }
    if n_out == 2u * n_in { return d >> 1u; }
    return min(u32(floor(f32(d) * scale)), n_in - 1u);
}

@compute @workgroup_size(WG)
fn resize(@builtin(global_invocation_id) gid: vec3<u32>,
          @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = gid.x + gid.y * nwg.x * WG;
    if i >= p.len { return; }
    let ox = i % p.ow;
    let oy = (i / p.ow) % p.oh;
    let plane = i / (p.ow * p.oh);
    let base = plane * p.ih * p.iw;
    if p.mode == 0u {
        let sy = nearest(oy, p.ih, p.oh, p.scale_h);
        let sx = nearest(ox, p.iw, p.ow, p.scale_w);
        dst[i] = src[base + sy * p.iw + sx];
        return;
    }
    let corners = p.mode == 2u;
    let ay = axis(oy, p.ih, p.scale_h, corners);
    let ax = axis(ox, p.iw, p.scale_w, corners);
    let y0 = u32(ay.x);
    let y1 = u32(ay.y);
    let x0 = u32(ax.x);
    let x1 = u32(ax.y);
    let ly = ay.z;
    let lx = ax.z;
    let top = (1.0 - lx) * src[base + y0 * p.iw + x0] + lx * src[base + y0 * p.iw + x1];
    let bot = (1.0 - lx) * src[base + y1 * p.iw + x0] + lx * src[base + y1 * p.iw + x1];
    dst[i] = (1.0 - ly) * top + ly * bot;
}
