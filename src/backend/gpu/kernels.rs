//! The WGSL kernels of the NN op set and their tiling parameters (all in [`Tiling`], the one
//! place to tune for a device); their uniform blocks are in [`super::uniforms`].

use crate::error::{Error, Result};
use crate::nn::graph::Activation;

/// The activation prelude (`shaders/activate.wgsl`) that the conv and element-wise kernels call.
pub const ACTIVATE_PRELUDE: &str = include_str!("../../../shaders/activate.wgsl");
/// The conv uniform prelude (`shaders/conv_params.wgsl`) every conv kernel binds.
pub const CONV_PARAMS_PRELUDE: &str = include_str!("../../../shaders/conv_params.wgsl");

/// `shaders/{file}` with the `shaders/` preludes in `[...]` prepended in that order, composed
/// at compile time (tests/shader_validation.rs composes them the same way).
macro_rules! composed {
    ([$($prelude:literal),*], $file:literal) => {
        concat!(
            $(include_str!(concat!("../../../shaders/", $prelude)),)*
            include_str!(concat!("../../../shaders/", $file))
        )
    };
}

/// Element-wise activation / affine / add / batch norm (`shaders/elementwise.wgsl`).
pub const ELEMENTWISE: &str = composed!(["activate.wgsl"], "elementwise.wgsl");
/// Nearest / bilinear resize (`shaders/resize.wgsl`).
pub const RESIZE: &str = include_str!("../../../shaders/resize.wgsl");
/// Channel concatenation (`shaders/concat.wgsl`).
pub const CONCAT: &str = include_str!("../../../shaders/concat.wgsl");
/// Channel softmax (`shaders/softmax.wgsl`).
pub const SOFTMAX: &str = include_str!("../../../shaders/softmax.wgsl");
/// Generic conv, one output per thread (`shaders/conv2d_generic.wgsl`).
pub const CONV_GENERIC: &str =
    composed!(["activate.wgsl", "conv_params.wgsl"], "conv2d_generic.wgsl");
/// Register-blocked dense conv (`shaders/conv2d_dense.wgsl`).
pub const CONV_DENSE: &str = composed!(["activate.wgsl", "conv_params.wgsl"], "conv2d_dense.wgsl");
/// Register-blocked pointwise conv / GEMM (`shaders/conv2d_pointwise.wgsl`).
pub const CONV_POINTWISE: &str = composed!(
    ["activate.wgsl", "conv_params.wgsl"],
    "conv2d_pointwise.wgsl"
);
/// Direct depthwise conv (`shaders/conv2d_depthwise.wgsl`).
pub const CONV_DEPTHWISE: &str = composed!(
    ["activate.wgsl", "conv_params.wgsl"],
    "conv2d_depthwise.wgsl"
);
/// Transposed conv (`shaders/conv_transpose2d.wgsl`).
pub const CONV_TRANSPOSE: &str = composed!(
    ["activate.wgsl", "conv_params.wgsl"],
    "conv_transpose2d.wgsl"
);
/// LayerNorm over each token's channels (`shaders/layer_norm.wgsl`).
pub const LAYER_NORM: &str = include_str!("../../../shaders/layer_norm.wgsl");
/// Exact-erf GELU (`shaders/gelu.wgsl`).
pub const GELU: &str = include_str!("../../../shaders/gelu.wgsl");
/// Flash-style multi-head attention (`shaders/attention.wgsl`).
pub const ATTENTION: &str = include_str!("../../../shaders/attention.wgsl");

/// Channel slice (`shaders/slice.wgsl`).
pub const SLICE: &str = include_str!("../../../shaders/slice.wgsl");
/// CMX channel-context attention, two passes (`shaders/channel_attention.wgsl`).
pub const CHANNEL_ATTENTION: &str = include_str!("../../../shaders/channel_attention.wgsl");

/// Largest head size the attention kernel is specialised for (its accumulator lives in
/// registers).
pub const ATTENTION_MAX_HEAD: usize = 256;

/// Keys per workgroup-memory tile of the attention kernel for head size `d`: as many as keep
/// the key and value tiles at 8 KiB together (at most 32, at least 1).
pub fn attention_key_tile(d: usize) -> u32 {
    (1024 / d.max(1)).clamp(1, 32) as u32
}
/// Global average / max pooling (`shaders/global_pool.wgsl`).
pub const GLOBAL_POOL: &str = include_str!("../../../shaders/global_pool.wgsl");
/// Broadcast product / sum, channel and spatial gates (`shaders/broadcast.wgsl`).
pub const BROADCAST: &str = include_str!("../../../shaders/broadcast.wgsl");
/// k×k max-pool with stride and padding (`shaders/max_pool2d.wgsl`).
pub const MAX_POOL2D: &str = include_str!("../../../shaders/max_pool2d.wgsl");
/// Maximum over the channels of every pixel (`shaders/channel_max.wgsl`).
pub const CHANNEL_MAX: &str = include_str!("../../../shaders/channel_max.wgsl");
/// Spatial zero padding (`shaders/zero_pad2d.wgsl`).
pub const ZERO_PAD2D: &str = include_str!("../../../shaders/zero_pad2d.wgsl");
/// SuperGlue's optimal transport: couplings, Sinkhorn row / column passes, log assignment
/// (`shaders/sinkhorn.wgsl`).
pub const SINKHORN: &str = include_str!("../../../shaders/sinkhorn.wgsl");
/// Threads per workgroup of the element-wise Sinkhorn passes and of a row pass (`WG` there).
pub const SINKHORN_WG: u32 = 64;
/// Columns per workgroup of the Sinkhorn column pass (`TX` there).
pub const SINKHORN_TX: usize = 16;

/// Every tiling choice of the conv kernels. The defaults suit lavapipe (wide register blocks,
/// vec4 weight loads, no shared memory); real GPUs may prefer others. Values are substituted
/// into the shaders' `const` declarations before compilation.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Tiling {
    /// Threads per workgroup of the 1-D kernels (element-wise, pool, resize, generic conv).
    pub wg_1d: u32,
    /// Dense conv: output channels per thread (multiple of 4).
    pub dense_ocb: u32,
    /// Dense conv: horizontally adjacent output pixels per thread.
    pub dense_xb: u32,
    /// Dense conv: workgroup size (x, y).
    pub dense_wg: (u32, u32),
    /// Pointwise conv: output channels per thread (multiple of 4).
    pub pw_ocb: u32,
    /// Pointwise conv: pixels per thread (multiple of 4).
    pub pw_pb: u32,
    /// Pointwise conv: workgroup size.
    pub pw_wg: u32,
    /// Depthwise conv: horizontally adjacent outputs per thread.
    pub dw_xb: u32,
    /// Depthwise conv: workgroup size (x, y).
    pub dw_wg: (u32, u32),
}

impl Default for Tiling {
    fn default() -> Self {
        Self {
            wg_1d: 64,
            dense_ocb: 8,
            dense_xb: 4,
            dense_wg: (8, 8),
            pw_ocb: 32,
            pw_pb: 4,
            pw_wg: 64,
            dw_xb: 8,
            dw_wg: (8, 8),
        }
    }
}

impl Tiling {
    /// Checks the constraints the shaders rely on.
    pub fn validate(&self) -> Result<()> {
        let bad = |what: &str| Err(Error::Invalid(format!("tiling: {what} ({self:?})")));
        if self.dense_ocb == 0 || !self.dense_ocb.is_multiple_of(4) {
            return bad("dense_ocb must be a positive multiple of 4");
        }
        if self.pw_ocb == 0
            || !self.pw_ocb.is_multiple_of(4)
            || self.pw_pb == 0
            || !self.pw_pb.is_multiple_of(4)
        {
            return bad("pw_ocb and pw_pb must be positive multiples of 4");
        }
        if [self.wg_1d, self.dense_xb, self.pw_wg, self.dw_xb]
            .iter()
            .chain([self.dense_wg.0, self.dense_wg.1, self.dw_wg.0, self.dw_wg.1].iter())
            .any(|&v| v == 0)
        {
            return bad("sizes must be positive");
        }
        Ok(())
    }
}

/// Widest kernel the dense and depthwise paths specialise for (its row segment is unrolled in registers).
pub const DENSE_MAX_KW: usize = 7;
/// Largest stride the dense and depthwise paths specialise for.
pub const DENSE_MAX_STRIDE: usize = 4;

/// Which conv kernel a node runs on.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ConvPath {
    /// One output per thread; any groups.
    Generic,
    /// Register-blocked, groups = 1, kernel width ≤ [`DENSE_MAX_KW`], stride ≤
    /// [`DENSE_MAX_STRIDE`].
    Dense,
    /// 1×1 stride 1 no padding groups = 1, as a GEMM.
    Pointwise,
    /// groups = in = out channels, same kernel and stride bounds as [`ConvPath::Dense`].
    Depthwise,
}

/// A shader source with its `const NAME: u32 = …u;` declarations replaced by `values`; errors
/// when a declaration is missing (the shader and [`Tiling`] went out of step).
pub fn specialise(name: &str, src: &str, values: &[(&str, u32)]) -> Result<String> {
    let mut out = String::with_capacity(src.len());
    let mut found = vec![false; values.len()];
    for line in src.lines() {
        let mut replaced = false;
        for (i, (k, v)) in values.iter().enumerate() {
            let prefix = format!("const {k}: u32 = ");
            if line.starts_with(&prefix) {
                let comment = line.find("//").map_or("", |c| &line[c..]);
                out.push_str(&format!("{prefix}{v}u; {comment}"));
                found[i] = true;
                replaced = true;
                break;
            }
        }
        if !replaced {
            out.push_str(line);
        }
        out.push('\n');
    }
    if let Some(i) = found.iter().position(|f| !f) {
        return Err(Error::Invalid(format!(
            "shader {name} has no `const {}: u32` to specialise",
            values[i].0
        )));
    }
    Ok(out)
}

/// `(code, alpha)` of an activation as the shaders encode it.
pub fn activation_code(a: Activation) -> (u32, f32) {
    match a {
        Activation::None => (0, 0.0),
        Activation::Relu => (1, 0.0),
        Activation::LeakyRelu(alpha) => (2, alpha),
        Activation::Sigmoid => (3, 0.0),
        Activation::Tanh => (4, 0.0),
    }
}

/// Workgroup counts `(x, y, 1)` covering `threads` threads in groups of `wg` with a 2-D grid,
/// so no dimension exceeds `max_dim` (the shaders rebuild the linear id as
/// `x + y · groups_x · wg`).
pub fn grid_1d(threads: u64, wg: u32, max_dim: u32) -> Result<(u32, u32, u32)> {
    let groups = threads.div_ceil(u64::from(wg)).max(1);
    let max = u64::from(max_dim.max(1));
    if groups <= max {
        return Ok((groups as u32, 1, 1));
    }
    let y = groups.div_ceil(max);
    if y > max {
        return Err(Error::Shape(format!(
            "{threads} threads need more than {max}×{max} workgroups"
        )));
    }
    Ok((max as u32, y as u32, 1))
}

/// Checks a 3-D grid against the per-dimension limit, naming the op on failure.
pub fn check_grid(what: &str, grid: (u32, u32, u32), max_dim: u32) -> Result<(u32, u32, u32)> {
    if grid.0 > max_dim || grid.1 > max_dim || grid.2 > max_dim {
        return Err(Error::Shape(format!(
            "{what}: dispatch {grid:?} exceeds {max_dim} workgroups per dimension"
        )));
    }
    Ok(grid)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn grid_stays_under_the_dimension_limit() {
        assert_eq!(grid_1d(100, 64, 65535).unwrap(), (2, 1, 1));
        let (x, y, _) = grid_1d(64 * 70_000, 64, 65535).unwrap();
        assert!(x <= 65535 && y == 2 && u64::from(x) * u64::from(y) >= 70_000);
        assert!(grid_1d(u64::MAX / 2, 64, 65535).is_err());
        assert!(check_grid("conv", (1, 70_000, 1), 65535).is_err());
    }

    #[test]
    fn specialise_replaces_and_reports_missing_constants() {
        let s = specialise(
            "t",
            "const OCB: u32 = 8u;   // x\nfn f() {}\n",
            &[("OCB", 4)],
        )
        .unwrap();
        assert!(s.starts_with("const OCB: u32 = 4u; // x"), "{s}");
        assert!(specialise("t", "fn f() {}", &[("OCB", 4)]).is_err());
        assert!(specialise("dense", CONV_DENSE, &[("OCB", 8), ("XB", 4)]).is_ok());
    }

    #[test]
    fn default_tiling_is_valid() {
        Tiling::default().validate().unwrap();
        let t = Tiling {
            dense_ocb: 6,
            ..Tiling::default()
        };
        assert!(t.validate().is_err());
    }
}
