// Shared prelude (no entry point) of the texel-input conv kernels: the conv's input and its
// re-laid-out weights as linear rgba32float textures (`backend::gpu::texels`): texel i holds
// floats 4i … 4i + 3 of the buffer, TEXEL_ROW texels per texture row. On Mesa 22.3's lavapipe
// a storage-buffer load is a loop over the SIMD lanes with a bounds check per component, a
// texel fetch one gather of four floats: about ten times the components per second in a WGSL
// probe. The host copies the input buffer into the texture just before the dispatch.

const TEXEL_ROW: u32 = 1024u;

@group(0) @binding(1) var x_texels: texture_2d<f32>;
@group(0) @binding(2) var w_texels: texture_2d<f32>;

/// Floats 4i … 4i + 3 of the conv's input.
fn x_texel(i: u32) -> vec4<f32> {
    return textureLoad(x_texels, vec2<u32>(i % TEXEL_ROW, i / TEXEL_ROW), 0);
}

/// Floats 4i … 4i + 3 of the conv's re-laid-out weights.
fn w_texel(i: u32) -> vec4<f32> {
    return textureLoad(w_texels, vec2<u32>(i % TEXEL_ROW, i / TEXEL_ROW), 0);
}
