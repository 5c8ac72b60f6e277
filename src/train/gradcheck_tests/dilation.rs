//! Gradient checks of the DeepLab / SA-Gate ops: dilated convolutions (dense, strided, grouped,
//! depthwise) and the align-corners bilinear resize, on small odd shapes.

use super::{check, single};
use crate::nn::graph::{Activation, Conv2d, Op, ResizeMode, SizeRef};
use crate::tensor::Tensor;
use crate::train::autograd::ForwardOptions;

fn dilated(oc: usize, icg: usize, groups: usize, stride: usize, pad: usize, d: usize) -> Op {
    Op::Conv2d(Conv2d {
        weight: Tensor::random([oc, icg, 3, 3], 40 + d as u64, -0.5, 0.5),
        bias: Some(vec![0.1; oc]),
        stride,
        padding: pad,
        groups,
        activation: Activation::None,
        dilation: d,
    })
}

#[test]
fn dilated_conv2d_dense_strided_grouped_depthwise() {
    // (oc, icg, groups, stride, padding, dilation, in channels)
    for (oc, icg, groups, stride, pad, d, ic) in [
        (3, 2, 1, 1, 2, 2, 2),
        (2, 3, 1, 2, 3, 3, 3),
        (4, 1, 2, 1, 1, 2, 2),
        (3, 1, 3, 1, 2, 2, 3),
        (2, 2, 1, 1, 0, 2, 2),
    ] {
        check(
            &format!("dilated conv oc {oc} groups {groups} stride {stride} pad {pad} d {d}"),
            single(dilated(oc, icg, groups, stride, pad, d), ic),
            vec![Tensor::random([2, ic, 9, 7], 41, -1.0, 1.0)],
            ForwardOptions::train(0),
        );
    }
}

#[test]
fn resize_bilinear_align_corners() {
    for size in [
        SizeRef::Fixed(11, 7),
        SizeRef::Fixed(3, 2),
        SizeRef::Fixed(1, 5),
        SizeRef::Scale(2),
    ] {
        let op = Op::Resize {
            mode: ResizeMode::BilinearAlignCorners,
            size,
        };
        check(
            &format!("resize align corners {size:?}"),
            single(op, 2),
            vec![Tensor::random([2, 2, 5, 4], 16, -1.0, 1.0)],
            ForwardOptions::train(0),
        );
    }
}
