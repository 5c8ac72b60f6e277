// Shared prelude (no entry point): the weight binding of the register-blocked pointwise conv
// as a storage buffer holding every output channel ([ic, ocp / 4] vec4s,
// `backend::gpu::plan::weight_window`); `p.w_oc0` is 0 and `p.w_ocv` is ocp / 4.

@group(0) @binding(2) var<storage, read> w: array<vec4<f32>>;
