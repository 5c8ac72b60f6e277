//! The DCGAN generator (seed 000 Fig. 2(b)) on both backends: GPU against CPU on a tiny,
//! odd-sized configuration with every GPU buffer poisoned first ([`GENERATOR_PARITY`] on images
//! in [0, 255]), plus the tanh activation alone ([`Tolerance::GPU_PARITY`]). Without an adapter
//! the tests print a skip message and pass, unless `FUSIONSEG_REQUIRE_GPU` is set.

use fusionseg::nn::graph::{Activation, Graph, Op};
use fusionseg::nn::models::dcgan;
use fusionseg::Tensor;

mod common;
use common::backends::Tolerance;
use common::{assert_gpu_matches_cpu, gpu};

/// The generator's images span [0, 255], so its absolute part is 100× the op parity's.
const GENERATOR_PARITY: Tolerance = Tolerance {
    atol: 1e-3,
    rtol: 1e-4,
    peak: 0.0,
};

#[test]
fn generator_gpu_matches_cpu_on_an_odd_size() {
    let Some(gpu) = gpu("generator parity") else {
        return;
    };
    // 21×27 frames: 𝔽's last map is 2×2, the deconvs give 32×32, resized to 21×27.
    let mut g = dcgan::generator(&[3, 5, 4, 6], 7, 21, 27, 11).unwrap();
    // Trained-looking BatchNorm statistics, so folding them is exercised.
    for n in &mut g.nodes {
        if let Op::BatchNorm(bn) = &mut n.op {
            for (c, v) in bn.running_var.iter_mut().enumerate() {
                *v = 0.5 + 0.1 * c as f32;
                bn.running_mean[c] = 0.05 * c as f32 - 0.1;
            }
        }
    }
    let z = Tensor::random([3, 7, 1, 1], 12, -2.0, 2.0);
    assert_gpu_matches_cpu("generator", &gpu, &g, &[&z], GENERATOR_PARITY);
}

#[test]
fn tanh_gpu_matches_cpu() {
    let Some(gpu) = gpu("tanh parity") else {
        return;
    };
    let mut g = Graph::new();
    let x = g.input("x", 3);
    let y = g.push("tanh", Op::Activation(Activation::Tanh), vec![x]);
    g.output(y);
    // Far into saturation too, where a naive exp-based tanh overflows.
    let x = Tensor::random([2, 3, 7, 5], 13, -40.0, 40.0);
    assert_gpu_matches_cpu("tanh", &gpu, &g, &[&x], Tolerance::GPU_PARITY);
}
