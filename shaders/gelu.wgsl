// GELU in its exact erf form, x·Φ(x) = x·erfc(−x/√2)/2 (PyTorch nn.GELU()). WGSL has no erf:
// erfc is the Chebyshev fit of Numerical Recipes (`erfcc`, fractional error < 1.2e-7 for
// every argument), and writing Φ through erfc avoids the cancellation of 1 + erf(x) at
// negative x. CPU twin: backend::cpu::transformer::gelu (libm erf in f64).
// One thread per element, 2-D dispatch.

struct GeluParams {
    len: u32,
    _p0: u32,
    _p1: u32,
    _p2: u32,
}

@group(0) @binding(0) var<uniform> p: GeluParams;
@group(0) @binding(1) var<storage, read> src: array<f32>;
@group(0) @binding(2) var<storage, read_write> dst: array<f32>;

const WG: u32 = 64u;

fn erfc_approx(x: f32) -> f32 {
    let z = abs(x);
    let t = 1.0 / (1.0 + 0.5 * z);
    let poly = -1.26551223 + t * (1.00002368 + t * (0.37409196 + t * (0.09678418
        + t * (-0.18628806 + t * (0.27886807 + t * (-1.13520398 + t * (1.48851587
        + t * (-0.82215223 + t * 0.17087277))))))));
    let r = t * exp(-z * z + poly);
    return select(2.0 - r, r, x >= 0.0);
}

@compute @workgroup_size(WG)
fn gelu(@builtin(global_invocation_id) gid: vec3<u32>,
        @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = gid.x + gid.y * nwg.x * WG;
    if i >= p.len { return; }
    let x = src[i];
    dst[i] = 0.5 * x * erfc_approx(-0.70710678118654752 * x);
}
