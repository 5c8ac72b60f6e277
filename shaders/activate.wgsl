// Shared prelude (no entry point): the activations fused into the conv and element-wise
// kernels, codes as `Activation` in src/nn/graph.rs: 0 none, 1 ReLU, 2 LeakyReLU(alpha),
// 3 sigmoid, 4 tanh (clamped to ±15, where f32 tanh is ±1 already). Prepended at load time by
// `backend::gpu::kernels` and, the same way, by tests/shader_validation.rs.
fn activate(v: f32, act: u32, alpha: f32) -> f32 {
    switch act {
        case 1u: { return max(v, 0.0); }
        case 2u: { return select(alpha * v, v, v >= 0.0); }
        case 3u: { return 1.0 / (1.0 + exp(-v)); }
        case 4u: { return tanh(clamp(v, -15.0, 15.0)); }
        default: { return v; }
    }
}
