//! The uniform block of every WGSL kernel as a `#[repr(C)]` [`bytemuck::Pod`] struct, named
//! like the shader's `struct` and with its fields in the same order under the same names
//! (padding fields included, so each struct is a multiple of 16 bytes as WGSL uniform layout
//! requires). `tests/shader_validation.rs` compares every struct's names, types, offsets and
//! size with the layout naga computes for the shader, so the two cannot drift.

/// A kernel's uniform block: its bytes are what the shader's `var<uniform>` reads.
pub trait Uniform: bytemuck::Pod {
    /// The WGSL `struct` this mirrors (same name in the shader).
    const WGSL_STRUCT: &'static str;
    /// `(name, WGSL scalar type, byte offset)` of every field, in declaration order.
    const FIELDS: &'static [(&'static str, &'static str, usize)];
}

/// Declares a uniform struct and its [`Uniform`] impl from one field list.
macro_rules! uniform {
    ($(#[$doc:meta])* $name:ident { $($field:ident: $ty:ident),* $(,)? }) => {
        $(#[$doc])*
        #[repr(C)]
        #[derive(Clone, Copy, Debug, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
        pub struct $name {
            $(pub $field: $ty),*
        }

        impl Uniform for $name {
            const WGSL_STRUCT: &'static str = stringify!($name);
            const FIELDS: &'static [(&'static str, &'static str, usize)] =
                &[$((stringify!($field), stringify!($ty), std::mem::offset_of!($name, $field))),*];
        }

        const _: () = assert!(std::mem::size_of::<$name>() % 16 == 0);
    };
}

uniform!(
    /// `shaders/attention.wgsl`: query tokens `l`, key tokens `s`, channels `c`, `1/√d`.
    AttentionParams { l: u32, s: u32, c: u32, scale: f32 }
);

uniform!(
    /// `shaders/broadcast.wgsl`: output extent and the NCHW strides of both operands (0 on a
    /// broadcast axis).
    BroadcastParams {
        len: u32, c: u32, h: u32, w: u32,
        a_n: u32, a_c: u32, a_h: u32, a_w: u32,
        b_n: u32, b_c: u32, b_h: u32, b_w: u32,
    }
);

uniform!(
    /// `shaders/channel_attention.wgsl`, both passes (`threads` differs between them).
    ChannelAttentionParams {
        threads: u32, l: u32, s: u32, c: u32,
        heads: u32, d: u32, scale: f32, _pad: u32,
    }
);

uniform!(
    /// `shaders/channel_max.wgsl`.
    ChannelMaxParams { len: u32, channels: u32, plane: u32, _pad: u32 }
);

uniform!(
    /// `shaders/concat.wgsl`, one copy per input.
    ConcatParams { len: u32, in_chw: u32, out_chw: u32, offset: u32 }
);

uniform!(
    /// `shaders/conv_params.wgsl`: every conv kernel (generic, dense, pointwise, depthwise,
    /// transposed). `act`/`alpha` as [`super::kernels::activation_code`] encodes them;
    /// `w_oc0`, `w_ocv`: the pointwise kernel's weight window (first output channel, vec4s
    /// per input channel), set by the plan.
    ConvParams {
        n: u32, ic: u32, ih: u32, iw: u32,
        oc: u32, oh: u32, ow: u32, kh: u32,
        kw: u32, stride: u32, pad: u32, groups: u32,
        icg: u32, ocg: u32, act: u32, alpha: f32,
        dil: u32, w_oc0: u32, w_ocv: u32, _p2: u32,
    }
);

impl ConvParams {
    /// The uniform of a conv from its input and output shapes, kernel `[kh, kw]`,
    /// `[stride, padding, groups, dilation]` and fused activation.
    pub fn new(
        [n, ic, ih, iw]: [usize; 4],
        [_, oc, oh, ow]: [usize; 4],
        [kh, kw]: [usize; 2],
        [stride, pad, groups, dil]: [usize; 4],
        activation: crate::nn::graph::Activation,
    ) -> Self {
        let (act, alpha) = super::kernels::activation_code(activation);
        let u = |v: usize| v as u32;
        ConvParams {
            n: u(n),
            ic: u(ic),
            ih: u(ih),
            iw: u(iw),
            oc: u(oc),
            oh: u(oh),
            ow: u(ow),
            kh: u(kh),
            kw: u(kw),
            stride: u(stride),
            pad: u(pad),
            groups: u(groups),
            icg: u(ic / groups),
            ocg: u(oc / groups),
            act,
            alpha,
            dil: u(dil),
            w_oc0: 0,
            w_ocv: 0,
            _p2: 0,
        }
    }
}

uniform!(
    /// `shaders/elementwise.wgsl`: activation, affine, add and batch norm.
    ElementwiseParams {
        len: u32, hw: u32, channels: u32, act: u32,
        alpha: f32, scale: f32, shift: f32, _pad: u32,
    }
);

impl ElementwiseParams {
    /// The uniform of an element-wise pass over a tensor of shape `[n, c, h, w]`, no
    /// activation and a zero affine (callers set the fields their entry point reads).
    pub fn over([n, c, h, w]: [usize; 4]) -> Self {
        ElementwiseParams {
            len: (n * c * h * w) as u32,
            hw: (h * w) as u32,
            channels: c as u32,
            act: 0,
            alpha: 0.0,
            scale: 0.0,
            shift: 0.0,
            _pad: 0,
        }
    }
}

uniform!(
    /// `shaders/gabor.wgsl`.
    GaborParams { width: u32, height: u32, filters: u32, groups_x: u32 }
);

uniform!(
    /// `shaders/gelu.wgsl`.
    GeluParams { len: u32, _p0: u32, _p1: u32, _p2: u32 }
);

uniform!(
    /// `shaders/global_pool.wgsl`.
    GlobalPoolParams { planes: u32, plane: u32, _pad0: u32, _pad1: u32 }
);

uniform!(
    /// `shaders/layer_norm.wgsl`.
    LayerNormParams { len: u32, c: u32, hw: u32, eps: f32 }
);

uniform!(
    /// `shaders/likelihood.wgsl`.
    LikelihoodParams {
        width: u32, height: u32, map_offset: u32, n_particles: u32,
        radius: i32, _pad0: u32, _pad1: u32, _pad2: u32,
    }
);

uniform!(
    /// `shaders/max_pool2d.wgsl`.
    MaxPool2dParams {
        len: u32, ih: u32, iw: u32, oh: u32,
        ow: u32, kernel: u32, stride: u32, padding: u32,
    }
);

uniform!(
    /// `shaders/resize.wgsl`.
    ResizeParams {
        len: u32, ih: u32, iw: u32, oh: u32,
        ow: u32, mode: u32, scale_h: f32, scale_w: f32,
    }
);

uniform!(
    /// `shaders/sinkhorn.wgsl`, every pass.
    SinkhornParams {
        m: u32, n: u32, d: u32, total: u32,
        scale: f32, bin: f32, log_norm: f32, log_m: f32,
        log_n: f32, _p0: u32, _p1: u32, _p2: u32,
    }
);

uniform!(
    /// `shaders/slice.wgsl`.
    SliceParams {
        len: u32, hw: u32, out_c: u32, in_c: u32,
        start: u32, _p0: u32, _p1: u32, _p2: u32,
    }
);

uniform!(
    /// `shaders/softmax.wgsl`.
    SoftmaxParams { len: u32, c: u32, hw: u32, _pad: u32 }
);

uniform!(
    /// `shaders/zero_pad2d.wgsl`.
    ZeroPad2dParams {
        len: u32, ih: u32, iw: u32, oh: u32,
        ow: u32, left: u32, top: u32, _pad: u32,
    }
);
