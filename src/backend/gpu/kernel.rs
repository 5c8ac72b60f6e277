//! The type-level tie between a WGSL kernel and its uniform struct: every kernel is a marker
//! type implementing [`Kernel`] (declared in [`super::kernels`]), whose `Uniform` is the one
//! [`Uniform`] struct its `var<uniform>` reads. A pipeline compiled from kernel `K` is a
//! [`KernelPipeline<K::Uniform>`], and the plan binds it only with a [`UniformSlot`] of that
//! same struct, so a wrong struct for a kernel does not compile. The shader validation test
//! walks [`super::kernels::ALL`], built from the same declarations.

use super::uniforms::Uniform;
use std::marker::PhantomData;
use std::sync::Arc;

/// A WGSL kernel under `shaders/`: its file, the preludes composed in front of it, the
/// composed source the engine compiles, and its uniform block.
pub trait Kernel {
    /// The kernel's file under `shaders/`.
    const FILE: &'static str;
    /// The prelude files prepended to it, in order.
    const PRELUDES: &'static [&'static str];
    /// The preludes and the file, concatenated (before tiling constants are specialised).
    const SOURCE: &'static str;
    /// The struct of its `var<uniform>` block.
    type Uniform: Uniform;

    /// The file name without `.wgsl` (names pipelines and messages).
    fn name() -> &'static str {
        Self::FILE.strip_suffix(".wgsl").unwrap_or(Self::FILE)
    }
}

/// The bytes of kernel `K`'s uniform block; only `K`'s own struct is accepted:
///
/// ```
/// use fusionseg::backend::gpu::kernels::{uniform_bytes, Gelu};
/// use fusionseg::backend::gpu::uniforms::GeluParams;
/// let params = GeluParams { len: 4, _p0: 0, _p1: 0, _p2: 0 };
/// assert_eq!(uniform_bytes::<Gelu>(&params).len(), 16);
/// ```
///
/// ```compile_fail
/// use fusionseg::backend::gpu::kernels::{uniform_bytes, Resize};
/// use fusionseg::backend::gpu::uniforms::GeluParams;
/// let params = GeluParams { len: 4, _p0: 0, _p1: 0, _p2: 0 };
/// // GeluParams is not the resize kernel's uniform.
/// uniform_bytes::<Resize>(&params);
/// ```
pub fn uniform_bytes<K: Kernel>(params: &K::Uniform) -> &[u8] {
    bytemuck::bytes_of(params)
}

/// A kernel's declaration as plain data, for checks that walk every kernel.
#[derive(Clone, Copy, Debug)]
pub struct KernelInfo {
    /// [`Kernel::FILE`].
    pub file: &'static str,
    /// [`Kernel::PRELUDES`].
    pub preludes: &'static [&'static str],
    /// [`Kernel::SOURCE`].
    pub source: &'static str,
    /// The uniform's WGSL struct name ([`Uniform::WGSL_STRUCT`]).
    pub uniform: &'static str,
    /// The uniform's `(name, WGSL scalar type, byte offset)` fields ([`Uniform::FIELDS`]).
    pub uniform_fields: &'static [(&'static str, &'static str, usize)],
    /// The uniform's size in bytes.
    pub uniform_size: usize,
}

impl KernelInfo {
    /// The declaration of kernel `K`.
    pub const fn of<K: Kernel>() -> Self {
        KernelInfo {
            file: K::FILE,
            preludes: K::PRELUDES,
            source: K::SOURCE,
            uniform: <K::Uniform as Uniform>::WGSL_STRUCT,
            uniform_fields: <K::Uniform as Uniform>::FIELDS,
            uniform_size: std::mem::size_of::<K::Uniform>(),
        }
    }
}

/// A compute pipeline of a kernel whose uniform block is `U`.
pub(crate) struct KernelPipeline<U> {
    /// The wgpu pipeline.
    pub(crate) pipeline: Arc<wgpu::ComputePipeline>,
    uniform: PhantomData<fn() -> U>,
}

impl<U> Clone for KernelPipeline<U> {
    fn clone(&self) -> Self {
        Self {
            pipeline: self.pipeline.clone(),
            uniform: PhantomData,
        }
    }
}

/// Tags a pipeline compiled from kernel `K` with `K`'s uniform struct.
pub(crate) fn pipeline_of<K: Kernel>(
    pipeline: Arc<wgpu::ComputePipeline>,
) -> KernelPipeline<K::Uniform> {
    KernelPipeline {
        pipeline,
        uniform: PhantomData,
    }
}

/// A uniform buffer holding a `U`, by its index among a plan's constant buffers.
pub(crate) struct UniformSlot<U> {
    /// Index into the plan's constant buffers.
    pub(crate) index: usize,
    uniform: PhantomData<fn() -> U>,
}

impl<U> UniformSlot<U> {
    /// The slot of a buffer holding a `U`.
    pub(crate) fn new(index: usize) -> Self {
        UniformSlot {
            index,
            uniform: PhantomData,
        }
    }
}

impl<U> Clone for UniformSlot<U> {
    fn clone(&self) -> Self {
        *self
    }
}

impl<U> Copy for UniformSlot<U> {}
