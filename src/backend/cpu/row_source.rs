//! [`RowSource`]: an op whose output a separable unit ([`super::conv::separable_into`])
//! computes band by band from the op's input, instead of reading it from a tensor the op wrote:
//! a resize ([`ResizeRows`]) or a 2×2 max-pool. Either gives, bit for bit, the rows of the op
//! run on its own.

use super::ops::max_pool2x2_row;
use super::resize_rows::ResizeRows;
use std::ops::Range;

/// The op a separable unit reads its input through.
#[derive(Clone, Debug)]
pub(crate) enum RowSource {
    /// A resize with its taps.
    Resize(ResizeRows),
    /// A 2×2 stride-2 max-pool of planes `w` columns wide (an odd last row or column dropped).
    MaxPool2x2 { w: usize },
}

impl RowSource {
    /// Floats of the buffer [`Self::rows_into`] needs for any `count` consecutive output rows.
    pub fn buffer_floats(&self, count: usize) -> usize {
        match self {
            RowSource::Resize(r) => r.buffer_floats(count),
            RowSource::MaxPool2x2 { .. } => 0,
        }
    }

    /// Output rows `rows` of the op on one input `plane` into `dst` (`rows.len()` output rows);
    /// `buf` holds at least [`Self::buffer_floats`]`(rows.len())`.
    pub fn rows_into(&self, plane: &[f32], rows: Range<usize>, dst: &mut [f32], buf: &mut [f32]) {
        match self {
            RowSource::Resize(r) => r.rows_into(plane, rows, dst, buf),
            &RowSource::MaxPool2x2 { w } => {
                let ow = w / 2;
                for (oy, orow) in rows.zip(dst.chunks_exact_mut(ow)) {
                    let r0 = &plane[2 * oy * w..][..2 * ow];
                    let r1 = &plane[(2 * oy + 1) * w..][..2 * ow];
                    max_pool2x2_row(r0, r1, orow);
                }
            }
        }
    }
}
