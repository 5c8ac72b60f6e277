//! Zero-filled buffers written by all of rayon's threads. A training step allocates tens of
//! megabytes of activations and gradients per layer; the allocator zeroes reused memory on the
//! calling thread, which made these fills the largest serial part of a 2-thread FCAE step.

use crate::tensor::{Shape, Tensor};
use rayon::prelude::*;
use std::mem::MaybeUninit;

/// Floats zeroed per rayon task.
const CHUNK: usize = 64 * 1024;

/// `len` zeros, the fill shared out over the threads.
pub(crate) fn zeroed_vec(len: usize) -> Vec<f32> {
    let mut data: Vec<f32> = Vec::with_capacity(len);
    data.spare_capacity_mut()[..len]
        .par_chunks_mut(CHUNK)
        .for_each(|c| c.fill(MaybeUninit::new(0.0)));
    // SAFETY: the fill above initialised the first `len` elements, within the capacity.
    unsafe { data.set_len(len) };
    data
}

/// A zero tensor of `shape` (see [`zeroed_vec`]).
pub(crate) fn zeroed(shape: Shape) -> Tensor {
    Tensor::new(shape, zeroed_vec(shape.iter().product())).expect("length is the shape's")
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every element is zero, on lengths below, at and above one task's chunk.
    #[test]
    fn zeroed_vec_is_all_zeros() {
        for len in [0, 1, CHUNK - 1, CHUNK, 3 * CHUNK + 5] {
            let v = zeroed_vec(len);
            assert_eq!(v.len(), len);
            assert!(v.iter().all(|&x| x == 0.0), "len {len}");
        }
    }
}
