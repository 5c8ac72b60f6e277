// Shared prelude (no entry point): the uniform block of every conv kernel (generic, dense,
// pointwise, depthwise, transposed), `backend::gpu::uniforms::ConvParams` on the host. `icg` and
// `ocg` are the input and output channels per group, `act` / `alpha` the fused activation
// (activate.wgsl), `dil` the dilation (the generic kernel is the only one that runs dilated
// convs); `w_oc0` / `w_ocv` the first output channel and the vec4s per input channel of the
// pointwise kernel's weight binding (conv_weights*.wgsl). Prepended at load time by
// `backend::gpu::kernels` and, the same way, by tests/shader_validation.rs.
struct ConvParams {
    n: u32, ic: u32, ih: u32, iw: u32,
    oc: u32, oh: u32, ow: u32, kh: u32,
    kw: u32, stride: u32, pad: u32, groups: u32,
    icg: u32, ocg: u32, act: u32, alpha: f32,
    dil: u32, w_oc0: u32, w_ocv: u32, _p2: u32,
}
