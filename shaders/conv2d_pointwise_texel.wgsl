// Pointwise (1×1, stride 1, no padding, groups = 1) convolution as the register-blocked GEMM
// of conv2d_pointwise.wgsl (OCB output channels × PB pixels per thread, weights [ic, ocp / 4]
// vec4s), with its input and weights read as texels (conv_texels.wgsl): one fetch holds four
// adjacent pixels of a channel (the plane size is a multiple of 4). Bias and activation fused.
// CPU twin: backend::cpu::ops::conv2d.
//
// Dispatch: x = ceil(ceil(hw / PB) / WG), y = ceil(oc / OCB), z = n.

const OCB: u32 = 32u;  // output channels per thread (multiple of 4)
const PB: u32 = 4u;    // pixels per thread (multiple of 4)
const WG: u32 = 64u;
const OCV: u32 = OCB / 4u;
const PV: u32 = PB / 4u;

@group(0) @binding(0) var<uniform> p: ConvParams;
@group(0) @binding(3) var<storage, read> bias: array<f32>;     // [oc]
@group(0) @binding(4) var<storage, read_write> y: array<f32>;

@compute @workgroup_size(WG)
fn conv2d_pointwise_texel(@builtin(global_invocation_id) gid: vec3<u32>,
                          @builtin(workgroup_id) wid: vec3<u32>) {
    let hw = p.oh * p.ow;
    let p0 = gid.x * PB;
    // Channel block and batch from the workgroup id: uniform weight addresses.
    let vbase = wid.y * OCV;
    let oc0 = wid.y * OCB;
    let b = wid.z;
    if p0 >= hw || oc0 >= p.oc || b >= p.n { return; }
    let ocv_total = p.w_ocv;

    // acc[o * PV + v][lane] = output channel oc0 + o, pixel p0 + 4v + lane.
    var acc: array<vec4<f32>, OCB * PV>;
    for (var k = 0u; k < OCB * PV; k++) {
        acc[k] = vec4<f32>(0.0);
    }
    for (var ci = 0u; ci < p.ic; ci++) {
        let xb = ((b * p.ic + ci) * hw + p0) / 4u;
        var xv: array<vec4<f32>, PV>;
        for (var v = 0u; v < PV; v++) {
            // Texels past the plane's end (the last thread's ragged block) read as zero.
            xv[v] = select(vec4<f32>(0.0), x_texel(xb + v), p0 + 4u * v < hw);
        }
        let wi = ci * ocv_total + vbase;
        for (var q = 0u; q < OCV; q++) {
            let wq = w_texel(wi + q);
            for (var l = 0u; l < 4u; l++) {
                let o = 4u * q + l;
                for (var v = 0u; v < PV; v++) {
                    acc[o * PV + v] += wq[l] * xv[v];
                }
            }
        }
    }
    for (var o = 0u; o < OCB; o++) {
        let oc = oc0 + o;
        if oc >= p.oc { break; }
        let bo = bias[oc];
        let ybase = (b * p.oc + oc) * hw + p0;
        for (var v = 0u; v < PV; v++) {
            for (var l = 0u; l < 4u; l++) {
                if p0 + 4u * v + l < hw {
                    y[ybase + 4u * v + l] = activate(acc[o * PV + v][l] + bo, p.act, p.alpha);
                }
            }
        }
    }
}
