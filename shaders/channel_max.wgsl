// Channel maximum: N×C×H×W → N×1×H×W, the largest of the C values of every pixel
// (GMNet's LFE spatial attention, torch.max(x, dim=1, keepdim=True)).
// CPU twin: backend::cpu::channel_max::channel_max.
// One thread per output pixel; 2-D dispatch (linear id = x + y · (groups_x · WG)).

struct ChannelMaxParams {
    len: u32,       // output elements, n · h · w
    channels: u32,  // input channels
    plane: u32,     // h · w
    _pad: u32,
}

@group(0) @binding(0) var<uniform> p: ChannelMaxParams;
@group(0) @binding(1) var<storage, read> src: array<f32>;
@group(0) @binding(2) var<storage, read_write> dst: array<f32>;

const WG: u32 = 64u;

@compute @workgroup_size(WG)
fn channel_max(@builtin(global_invocation_id) gid: vec3<u32>,
               @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = gid.x + gid.y * nwg.x * WG;
    if i >= p.len { return; }
    let n = i / p.plane;
    let base = n * p.channels * p.plane + i % p.plane;
    var m = src[base];
    for (var c = 1u; c < p.channels; c++) {
        m = max(m, src[base + c * p.plane]);
    }
    dst[i] = m;
}
