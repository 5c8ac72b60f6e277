// Shared prelude (no entry point): the weight binding of the register-blocked pointwise conv
// as a uniform buffer holding a window of output channel blocks ([ic, w_ocv] vec4s for
// channels p.w_oc0 …; one dispatch per window). On lavapipe a storage load
// is a per-lane loop with a bounds check per component, a uniform load one gather: the
// weights, read by every thread, then cost a tenth as much. WCAP (vec4s) is the window size
// (`backend::gpu::kernels::Tiling::pw_window`), substituted by the host.

const WCAP: u32 = 4096u;
@group(0) @binding(2) var<uniform> w: array<vec4<f32>, WCAP>;
