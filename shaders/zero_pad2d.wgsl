// Spatial zero padding (PyTorch nn.ZeroPad2d): N×C×H×W → N×C×(top+H+bottom)×(left+W+right).
// CPU twin: backend::cpu::zero_pad::zero_pad2d.
// One thread per output element; 2-D dispatch (linear id = x + y · (groups_x · WG)).

struct ZeroPad2dParams {
    len: u32,   // output elements
    ih: u32,    // input height
    iw: u32,    // input width
    oh: u32,    // output height
    ow: u32,    // output width
    left: u32,
    top: u32,
    _pad: u32,
}

@group(0) @binding(0) var<uniform> p: ZeroPad2dParams;
@group(0) @binding(1) var<storage, read> src: array<f32>;
@group(0) @binding(2) var<storage, read_write> dst: array<f32>;

const WG: u32 = 64u;

@compute @workgroup_size(WG)
fn zero_pad2d(@builtin(global_invocation_id) gid: vec3<u32>,
              @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = gid.x + gid.y * nwg.x * WG;
    if i >= p.len { return; }
    let x = i % p.ow;
    let t = i / p.ow;
    let y = t % p.oh;
    let plane = t / p.oh;
    // Unsigned wrap-around makes sides left of / above the input fail the bounds test.
    let sx = x - p.left;
    let sy = y - p.top;
    if x >= p.left && y >= p.top && sx < p.iw && sy < p.ih {
        dst[i] = src[(plane * p.ih + sy) * p.iw + sx];
    } else {
        dst[i] = 0.0;
    }
}
