// Channel concatenation: copies one input into its channel slice of the output.
// The plan issues one dispatch per input. CPU twin: backend::cpu::ops::concat.

struct ConcatParams {
    len: u32,       // elements of this input (n · c_in · h · w)
    in_chw: u32,    // c_in · h · w
    out_chw: u32,   // c_total · h · w
    offset: u32,    // c_offset · h · w
}

@group(0) @binding(0) var<uniform> p: ConcatParams;
@group(0) @binding(1) var<storage, read> src: array<f32>;
@group(0) @binding(2) var<storage, read_write> dst: array<f32>;

const WG: u32 = 64u;

@compute @workgroup_size(WG)
fn concat_copy(@builtin(global_invocation_id) gid: vec3<u32>,
               @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = gid.x + gid.y * nwg.x * WG;
    if i >= p.len { return; }
    let b = i / p.in_chw;
    dst[b * p.out_chw + p.offset + i % p.in_chw] = src[i];
}
