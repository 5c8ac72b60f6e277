//! The WGSL kernels (the NN op set, the Gabor features and the tracking likelihood), each a
//! marker type whose [`Kernel`] impl ties its composed source to its uniform struct, and the
//! tiling parameters of the NN kernels (all in [`Tiling`], the one place to tune for a device);
//! the uniform blocks are in [`super::uniforms`].

pub use super::kernel::{uniform_bytes, Kernel, KernelInfo};
use super::uniforms::*;
use crate::error::{Error, Result};
use crate::nn::graph::Activation;

/// Declares every kernel from one list, `Marker: [preludes] "file.wgsl" => UniformStruct;`: its
/// marker type with the [`Kernel`] impl (source = `shaders/` preludes then the file, composed
/// at compile time; tests/shader_validation.rs recomposes them from the files) and [`ALL`].
macro_rules! kernels {
    ($($(#[$doc:meta])* $name:ident: [$($prelude:literal),*] $file:literal => $uniform:ty;)*) => {
        $(
            $(#[$doc])*
            #[derive(Clone, Copy, Debug)]
            pub struct $name;

            impl Kernel for $name {
                const FILE: &'static str = $file;
                const PRELUDES: &'static [&'static str] = &[$($prelude),*];
                const SOURCE: &'static str = concat!(
                    $(include_str!(concat!("../../../shaders/", $prelude)),)*
                    include_str!(concat!("../../../shaders/", $file))
                );
                type Uniform = $uniform;
            }
        )*

        /// Every kernel's declaration, in the order above.
        pub const ALL: &[KernelInfo] = &[$(KernelInfo::of::<$name>()),*];
    };
}

kernels! {
    /// Element-wise activation / affine / add / batch norm.
    Elementwise: ["activate.wgsl"] "elementwise.wgsl" => ElementwiseParams;
    /// Nearest / bilinear resize.
    Resize: [] "resize.wgsl" => ResizeParams;
    /// Channel concatenation.
    Concat: [] "concat.wgsl" => ConcatParams;
    /// Channel softmax.
    Softmax: [] "softmax.wgsl" => SoftmaxParams;
    /// Generic conv, one output per thread.
    ConvGeneric: ["activate.wgsl", "conv_params.wgsl"] "conv2d_generic.wgsl" => ConvParams;
    /// Register-blocked dense conv.
    ConvDense: ["activate.wgsl", "conv_params.wgsl"] "conv2d_dense.wgsl" => ConvParams;
    /// Register-blocked pointwise conv / GEMM.
    ConvPointwise: ["activate.wgsl", "conv_params.wgsl", "conv_weights.wgsl"] "conv2d_pointwise.wgsl" => ConvParams;
    /// Register-blocked pointwise conv / GEMM, weights in uniform-buffer windows.
    ConvPointwiseUniform: ["activate.wgsl", "conv_params.wgsl", "conv_weights_uniform.wgsl"] "conv2d_pointwise.wgsl" => ConvParams;
    /// Direct depthwise conv.
    ConvDepthwise: ["activate.wgsl", "conv_params.wgsl"] "conv2d_depthwise.wgsl" => ConvParams;
    /// Dense / pointwise conv as an implicit GEMM tiled in workgroup memory.
    ConvGemmTiled: ["activate.wgsl", "conv_params.wgsl"] "conv2d_gemm_tiled.wgsl" => ConvParams;
    /// Depthwise 3×3 stride-1 conv, unrolled over an 8 × 4 block per thread.
    ConvDepthwise3x3: ["activate.wgsl", "conv_params.wgsl"] "conv2d_depthwise3x3.wgsl" => ConvParams;
    /// Depthwise conv with its input window in workgroup memory.
    ConvDepthwiseTiled: ["activate.wgsl", "conv_params.wgsl"] "conv2d_depthwise_tiled.wgsl" => ConvParams;
    /// Register-blocked dense conv reading its input and weights as texels.
    ConvDenseTexel: ["activate.wgsl", "conv_params.wgsl", "conv_texels.wgsl"] "conv2d_dense_texel.wgsl" => ConvParams;
    /// Register-blocked pointwise conv / GEMM reading its input and weights as texels.
    ConvPointwiseTexel: ["activate.wgsl", "conv_params.wgsl", "conv_texels.wgsl"] "conv2d_pointwise_texel.wgsl" => ConvParams;
    /// Unrolled depthwise 3×3 conv reading its input and weights as texels.
    ConvDepthwise3x3Texel: ["activate.wgsl", "conv_params.wgsl", "conv_texels.wgsl"] "conv2d_depthwise3x3_texel.wgsl" => ConvParams;
    /// Transposed conv.
    ConvTranspose: ["activate.wgsl", "conv_params.wgsl"] "conv_transpose2d.wgsl" => ConvParams;
    /// LayerNorm over each token's channels.
    LayerNorm: [] "layer_norm.wgsl" => LayerNormParams;
    /// Exact-erf GELU.
    Gelu: [] "gelu.wgsl" => GeluParams;
    /// Flash-style multi-head attention.
    Attention: [] "attention.wgsl" => AttentionParams;
    /// Channel slice.
    Slice: [] "slice.wgsl" => SliceParams;
    /// CMX channel-context attention, two passes.
    ChannelAttention: [] "channel_attention.wgsl" => ChannelAttentionParams;
    /// Global average / max pooling.
    GlobalPool: [] "global_pool.wgsl" => GlobalPoolParams;
    /// Broadcast product / sum, channel and spatial gates.
    Broadcast: [] "broadcast.wgsl" => BroadcastParams;
    /// k×k max-pool with stride and padding.
    MaxPool2d: [] "max_pool2d.wgsl" => MaxPool2dParams;
    /// Maximum over the channels of every pixel.
    ChannelMax: [] "channel_max.wgsl" => ChannelMaxParams;
    /// Spatial zero padding.
    ZeroPad2d: [] "zero_pad2d.wgsl" => ZeroPad2dParams;
    /// SuperGlue's optimal transport: couplings, Sinkhorn row / column passes, log assignment.
    Sinkhorn: [] "sinkhorn.wgsl" => SinkhornParams;
    /// The Gabor filter bank of the GBDT features (`crate::gbdt::gpu`).
    Gabor: [] "gabor.wgsl" => GaborParams;
    /// The particle filter's shape-matching likelihood (`crate::tracking::gpu_likelihood`),
    /// its sums reduced by a workgroup-memory tree.
    Likelihood: ["likelihood_terms.wgsl"] "likelihood.wgsl" => LikelihoodParams;
    /// The same likelihood reduced with subgroup operations (devices with
    /// `wgpu::Features::SUBGROUP`).
    LikelihoodSubgroup: ["likelihood_terms.wgsl"] "likelihood_subgroup.wgsl" => LikelihoodParams;
}

/// How a kernel adds its threads' partial results within a workgroup.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum WorkgroupReduction {
    /// A tree in workgroup memory, a barrier per level: runs everywhere.
    Tree,
    /// Subgroup adds in registers, then one barrier: needs `wgpu::Features::SUBGROUP`.
    Subgroup,
}

impl WorkgroupReduction {
    /// The fastest reduction the device of `ctx` runs.
    pub fn best_for(ctx: &super::GpuContext) -> Self {
        if ctx.has_subgroups() {
            Self::Subgroup
        } else {
            Self::Tree
        }
    }
}

/// Largest head size the attention kernel is specialised for (its accumulator lives in
/// registers).
pub const ATTENTION_MAX_HEAD: usize = 256;

/// Keys per workgroup-memory tile of the attention kernel for head size `d`: as many as keep
/// the key and value tiles at 8 KiB together (at most 32, at least 1).
pub fn attention_key_tile(d: usize) -> u32 {
    (1024 / d.max(1)).clamp(1, 32) as u32
}
/// Threads per workgroup of the element-wise Sinkhorn passes and of a row pass (`WG` there).
pub const SINKHORN_WG: u32 = 64;
/// Columns per workgroup of the Sinkhorn column pass (`TX` there).
pub const SINKHORN_TX: usize = 16;

/// Every tiling choice of the conv kernels. The defaults are the register-blocked kernels'
/// original lavapipe tiles (wide register blocks, vec4 weight loads, no workgroup memory);
/// [`super::autotune::tuned_tiling`] picks per adapter among candidates around them and the
/// workgroup-tiled kernels. Values are substituted into the shaders' `const` declarations
/// before compilation.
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
    /// Pointwise convs on the register-blocked GEMM read their weights from uniform buffers
    /// of at most this many vec4s (one dispatch per window of whole `pw_ocb` channel blocks;
    /// [`ConvPath::PointwiseUniform`]), when one block fits it and the device's uniform
    /// binding limit; `None`: from one storage buffer.
    pub pw_window: Option<u32>,
    /// Depthwise conv: horizontally adjacent outputs per thread.
    pub dw_xb: u32,
    /// Depthwise conv: workgroup size (x, y) of the direct and the unrolled 3×3 kernels.
    pub dw_wg: (u32, u32),
    /// Depthwise 3×3 stride-1 convs on the unrolled kernel ([`ConvPath::Depthwise3x3`]); the
    /// other depthwise convs, and these when `false`, take the `dw_tile` or direct path.
    pub dw_3x3: bool,
    /// Dense convs on the workgroup-tiled implicit GEMM with this tile ([`ConvPath::DenseTiled`]);
    /// `None`: the register-blocked kernel of the `dense_*` fields.
    pub dense_gemm: Option<GemmTile>,
    /// Pointwise convs on the workgroup-tiled implicit GEMM with this tile
    /// ([`ConvPath::PointwiseTiled`]); `None`: the register-blocked GEMM of the `pw_*` fields.
    pub pw_gemm: Option<GemmTile>,
    /// Depthwise convs on the workgroup-memory kernel with this tile
    /// ([`ConvPath::DepthwiseTiled`]); `None`: the direct kernel of the `dw_*` fields.
    pub dw_tile: Option<DepthwiseTile>,
    /// Register-blocked dense convs read their input and weights as texels
    /// ([`ConvPath::DenseTexel`]) where the input fits a texture ([`super::texels`]).
    pub dense_texel: bool,
    /// Register-blocked pointwise convs read their input and weights as texels
    /// ([`ConvPath::PointwiseTexel`]) where the input fits a texture.
    pub pw_texel: bool,
    /// Unrolled depthwise 3×3 convs read their input and weights as texels
    /// ([`ConvPath::Depthwise3x3Texel`]) where the input fits a texture.
    pub dw_texel: bool,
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
            pw_window: None,
            dw_xb: 8,
            dw_wg: (8, 8),
            dw_3x3: true,
            dense_gemm: None,
            pw_gemm: None,
            dw_tile: None,
            dense_texel: false,
            pw_texel: false,
            dw_texel: false,
        }
    }
}

/// Workgroup memory every WebGPU device offers a compute shader (bytes); the tiles are held
/// to it so a tiling valid on one adapter is valid on all.
pub const MIN_WORKGROUP_STORAGE: u32 = 16384;
/// Invocations per workgroup every WebGPU device allows.
pub const MIN_WORKGROUP_INVOCATIONS: u32 = 256;

/// The tile of the implicit-GEMM conv kernel (`shaders/conv2d_gemm_tiled.wgsl`): a workgroup
/// computes `bm` output channels × `bn` output pixels, staging `bk` taps of weights and inputs
/// per step in workgroup memory; each of its `(bn / tn) · (bm / tm)` threads computes `tm × tn`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct GemmTile {
    /// Output channels per workgroup (multiple of `tm`).
    pub bm: u32,
    /// Output pixels per workgroup (multiple of `tn`).
    pub bn: u32,
    /// Taps (input channel × kernel position) per workgroup-memory step.
    pub bk: u32,
    /// Output channels per thread (multiple of 4).
    pub tm: u32,
    /// Output pixels per thread (multiple of 4).
    pub tn: u32,
}

impl GemmTile {
    /// Threads per workgroup.
    pub fn threads(&self) -> u32 {
        (self.bn / self.tn) * (self.bm / self.tm)
    }

    /// Checks the constraints the shader relies on.
    pub fn validate(&self) -> Result<()> {
        let bad = |what: &str| Err(Error::Invalid(format!("GEMM tile: {what} ({self:?})")));
        if self.tm == 0 || self.tn == 0 || !self.tm.is_multiple_of(4) || !self.tn.is_multiple_of(4)
        {
            return bad("tm and tn must be positive multiples of 4");
        }
        if self.bk == 0 || !self.bm.is_multiple_of(self.tm) || !self.bn.is_multiple_of(self.tn) {
            return bad("bk must be positive, bm a multiple of tm and bn one of tn");
        }
        let threads = self.threads();
        if threads > MIN_WORKGROUP_INVOCATIONS || !threads.is_multiple_of(self.bn / 4) {
            return bad(
                "the (bn / tn)·(bm / tm) threads must be at most 256 and a multiple of bn / 4",
            );
        }
        if (self.bm + self.bn) * self.bk * 4 > MIN_WORKGROUP_STORAGE {
            return bad("the (bm + bn)·bk tiles must fit 16 KiB of workgroup memory");
        }
        Ok(())
    }
}

/// The tile of the workgroup-memory depthwise kernel (`shaders/conv2d_depthwise_tiled.wgsl`):
/// `wg` threads, each computing `xb × yb` adjacent outputs of one channel.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct DepthwiseTile {
    /// Workgroup size (x, y).
    pub wg: (u32, u32),
    /// Horizontally adjacent outputs per thread.
    pub xb: u32,
    /// Vertically adjacent outputs per thread.
    pub yb: u32,
}

impl DepthwiseTile {
    /// Bytes of workgroup memory the input window of a `kh × kw` stride-`stride` conv takes.
    pub fn window_bytes(&self, (kh, kw): (usize, usize), stride: usize) -> u64 {
        let span = |outs: u32, k: usize| (u64::from(outs) - 1) * stride as u64 + k as u64;
        span(self.wg.0 * self.xb, kw) * span(self.wg.1 * self.yb, kh) * 4
    }

    /// Checks the constraints the shader relies on.
    pub fn validate(&self) -> Result<()> {
        if [self.wg.0, self.wg.1, self.xb, self.yb].contains(&0)
            || self.wg.0 * self.wg.1 > MIN_WORKGROUP_INVOCATIONS
        {
            return Err(Error::Invalid(format!(
                "depthwise tile: sizes must be positive, at most 256 threads ({self:?})"
            )));
        }
        Ok(())
    }
}

impl Tiling {
    /// Workgroups of the register-blocked dense kernels (storage or texel input) for an
    /// output of `n` images, `oc` channels, `oh × ow`.
    pub(crate) fn dense_grid(
        &self,
        n: usize,
        oc: usize,
        (oh, ow): (usize, usize),
    ) -> (u32, u32, u32) {
        let gx = ow
            .div_ceil(self.dense_xb as usize)
            .div_ceil(self.dense_wg.0 as usize);
        let gy = oh.div_ceil(self.dense_wg.1 as usize);
        let gz = n * oc.div_ceil(self.dense_ocb as usize);
        (gx as u32, gy as u32, gz as u32)
    }

    /// Workgroups of the register-blocked pointwise kernels (storage or texel input) for an
    /// output of `n` images, `oc` channels, `hw` pixels each.
    pub(crate) fn pointwise_grid(&self, n: usize, oc: usize, hw: usize) -> (u32, u32, u32) {
        let gx = hw
            .div_ceil(self.pw_pb as usize)
            .div_ceil(self.pw_wg as usize);
        let gy = oc.div_ceil(self.pw_ocb as usize);
        (gx as u32, gy as u32, n as u32)
    }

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
        if self.pw_window == Some(0) {
            return bad("pw_window must hold at least one vec4");
        }
        if self.dense_texel && !self.dense_xb.is_multiple_of(4) {
            return bad("dense_texel needs dense_xb a multiple of 4");
        }
        for g in self.dense_gemm.iter().chain(&self.pw_gemm) {
            g.validate()?;
        }
        if let Some(d) = &self.dw_tile {
            d.validate()?;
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
    /// [`ConvPath::Pointwise`] with the weights in uniform-buffer windows ([`Tiling::pw_window`]).
    PointwiseUniform,
    /// groups = in = out channels, same kernel and stride bounds as [`ConvPath::Dense`].
    Depthwise,
    /// [`ConvPath::Depthwise`]'s 3×3 stride-1 convs on the unrolled 8 × 4-per-thread kernel.
    Depthwise3x3,
    /// [`ConvPath::Dense`]'s convs on the workgroup-tiled implicit GEMM ([`GemmTile`]).
    DenseTiled,
    /// [`ConvPath::Pointwise`]'s convs on the workgroup-tiled implicit GEMM ([`GemmTile`]).
    PointwiseTiled,
    /// [`ConvPath::Dense`]'s convs with the input and weights read as texels
    /// ([`Tiling::dense_texel`]; `dense_xb` a multiple of 4, the input width too).
    DenseTexel,
    /// [`ConvPath::Pointwise`]'s convs with the input and weights read as texels
    /// ([`Tiling::pw_texel`]; the input width a multiple of 4).
    PointwiseTexel,
    /// [`ConvPath::Depthwise3x3`]'s convs with padding 1, the input and weights read as texels
    /// ([`Tiling::dw_texel`]; the input width a multiple of 4).
    Depthwise3x3Texel,
    /// [`ConvPath::Depthwise`]'s convs with the input window in workgroup memory
    /// ([`DepthwiseTile`]), when the window fits the device's workgroup memory and the kernel
    /// height is within [`DENSE_MAX_KW`].
    DepthwiseTiled,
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
        assert!(specialise("dense", ConvDense::SOURCE, &[("OCB", 8), ("XB", 4)]).is_ok());
    }

    #[test]
    fn workgroup_tiles_are_checked() {
        let g = GemmTile {
            bm: 64,
            bn: 64,
            bk: 16,
            tm: 4,
            tn: 4,
        };
        g.validate().unwrap();
        assert_eq!(g.threads(), 256);
        // 512 threads; tn not a multiple of 4; tiles over 16 KiB; 16 threads, bn / 4 = 32.
        assert!(GemmTile { bm: 128, ..g }.validate().is_err());
        assert!(GemmTile { tn: 2, ..g }.validate().is_err());
        assert!(GemmTile { bk: 64, ..g }.validate().is_err());
        assert!(GemmTile {
            bm: 4,
            bn: 128,
            tn: 8,
            ..g
        }
        .validate()
        .is_err());
        let d = DepthwiseTile {
            wg: (8, 8),
            xb: 4,
            yb: 2,
        };
        d.validate().unwrap();
        // (32 − 1)·1 + 3 by (16 − 1)·1 + 3 floats.
        assert_eq!(d.window_bytes((3, 3), 1), 34 * 18 * 4);
        assert_eq!(d.window_bytes((5, 5), 2), 67 * 35 * 4);
        assert!(DepthwiseTile { wg: (32, 16), ..d }.validate().is_err());
        let t = Tiling {
            pw_gemm: Some(GemmTile { tm: 3, ..g }),
            ..Tiling::default()
        };
        assert!(t.validate().is_err());
    }

    #[test]
    fn default_tiling_is_valid() {
        Tiling::default().validate().unwrap();
        let t = Tiling {
            dense_ocb: 6,
            ..Tiling::default()
        };
        assert!(t.validate().is_err());
        let t = Tiling {
            pw_window: Some(0),
            ..Tiling::default()
        };
        assert!(t.validate().is_err());
    }
}
