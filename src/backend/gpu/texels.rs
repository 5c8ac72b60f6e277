//! Linear texel textures: a buffer of `f32`s held in an `Rgba32Float` texture, texel `i` = floats
//! `4i … 4i + 3`, [`TEXEL_ROW`] texels per texture row. The texel conv kernels
//! (`shaders/conv_texels.wgsl`) read their input and weights this way: on Mesa 22.3's lavapipe a
//! texel fetch is one gather of four floats where a storage-buffer load is a per-lane loop. A
//! plan copies a conv's input buffer into its texture just before the dispatch
//! ([`record_copy`]); weights are written once at compile ([`with_data`]).

use super::context::GpuContext;

/// Texels per texture row (`TEXEL_ROW` in `shaders/conv_texels.wgsl`).
pub const TEXEL_ROW: u32 = 1024;

/// Floats per texture row.
const ROW_FLOATS: usize = TEXEL_ROW as usize * 4;

/// Bytes per texture row (a multiple of the 256-byte copy alignment).
const ROW_BYTES: u32 = TEXEL_ROW * 16;

/// Texture rows that hold `floats` floats (at least one).
pub fn rows(floats: usize) -> u32 {
    floats.div_ceil(ROW_FLOATS).max(1) as u32
}

/// Whether `floats` floats fit a texel texture on a device with `limits`: whole texels, and
/// no more rows than a 2-D texture may have.
pub fn fits(limits: &wgpu::Limits, floats: usize) -> bool {
    let max = limits.max_texture_dimension_2d;
    floats.is_multiple_of(4) && TEXEL_ROW <= max && rows(floats) <= max
}

/// An uninitialised texel texture of `rows` rows that copies can fill.
pub fn create(ctx: &GpuContext, what: &str, rows: u32) -> wgpu::Texture {
    ctx.device().create_texture(&wgpu::TextureDescriptor {
        label: Some(what),
        size: wgpu::Extent3d {
            width: TEXEL_ROW,
            height: rows,
            depth_or_array_layers: 1,
        },
        mip_level_count: 1,
        sample_count: 1,
        dimension: wgpu::TextureDimension::D2,
        format: wgpu::TextureFormat::Rgba32Float,
        usage: wgpu::TextureUsages::TEXTURE_BINDING | wgpu::TextureUsages::COPY_DST,
        view_formats: &[],
    })
}

/// A texel texture holding `data`, zero-padded to whole rows (written through the queue, so
/// it is in place for the next submission).
pub fn with_data(ctx: &GpuContext, what: &str, data: &[f32]) -> wgpu::Texture {
    let rows = rows(data.len());
    let texture = create(ctx, what, rows);
    let mut padded = data.to_vec();
    padded.resize(rows as usize * ROW_FLOATS, 0.0);
    ctx.queue().write_texture(
        texture.as_image_copy(),
        bytemuck::cast_slice(&padded),
        wgpu::TexelCopyBufferLayout {
            offset: 0,
            bytes_per_row: Some(ROW_BYTES),
            rows_per_image: None,
        },
        wgpu::Extent3d {
            width: TEXEL_ROW,
            height: rows,
            depth_or_array_layers: 1,
        },
    );
    texture
}

/// Records copying the first `floats` floats of `buffer` (a multiple of 4) into `texture`:
/// the whole rows in one copy, the ragged last row in another.
pub fn record_copy(
    encoder: &mut wgpu::CommandEncoder,
    buffer: &wgpu::Buffer,
    texture: &wgpu::Texture,
    floats: usize,
) {
    let full = (floats / ROW_FLOATS) as u32;
    let tail = ((floats % ROW_FLOATS) / 4) as u32;
    let copy = |encoder: &mut wgpu::CommandEncoder, row: u32, width: u32, height: u32| {
        encoder.copy_buffer_to_texture(
            wgpu::TexelCopyBufferInfo {
                buffer,
                layout: wgpu::TexelCopyBufferLayout {
                    offset: u64::from(row) * u64::from(ROW_BYTES),
                    bytes_per_row: Some(ROW_BYTES),
                    rows_per_image: None,
                },
            },
            wgpu::TexelCopyTextureInfo {
                texture,
                mip_level: 0,
                origin: wgpu::Origin3d { x: 0, y: row, z: 0 },
                aspect: wgpu::TextureAspect::All,
            },
            wgpu::Extent3d {
                width,
                height,
                depth_or_array_layers: 1,
            },
        );
    };
    if full > 0 {
        copy(encoder, 0, TEXEL_ROW, full);
    }
    if tail > 0 {
        copy(encoder, full, tail, 1);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rows_and_fit() {
        assert_eq!(rows(0), 1);
        assert_eq!(rows(4096), 1);
        assert_eq!(rows(4100), 2);
        let limits = wgpu::Limits::downlevel_defaults();
        assert!(fits(&limits, 2048 * 4096));
        assert!(!fits(&limits, 2048 * 4096 + 4));
        assert!(!fits(&limits, 18), "a ragged texel does not fit");
    }
}
