//! The general max-pool (`Op::MaxPool2d`, ResNet's 3×3/2 stem pool among others): the CPU
//! kernel against an f64 reference written from PyTorch's definition, and the GPU kernel
//! against the CPU on odd shapes with every GPU buffer poisoned with NaN first.
//!
//! Without an adapter the GPU test prints a skip message and passes, unless
//! `FUSIONSEG_REQUIRE_GPU` is set (CI installs lavapipe, so it runs there).

use fusionseg::backend::cpu::pool::{max_pool2d, PoolWindow};
use fusionseg::backend::cpu::CpuPlan;
use fusionseg::backend::Plan;
use fusionseg::nn::graph::Graph;
use fusionseg::{Shape, Tensor};

mod common;
use common::backends::Tolerance;
use common::{assert_gpu_matches_cpu, gpu};

/// (kernel, stride, padding, input shape).
const CASES: &[(usize, usize, usize, Shape)] = &[
    (3, 2, 1, [2, 3, 7, 9]),
    (3, 2, 1, [1, 2, 16, 15]),
    (3, 1, 1, [1, 2, 5, 4]),
    (2, 2, 0, [2, 3, 5, 7]),
    (5, 3, 2, [1, 2, 11, 8]),
    (1, 1, 0, [1, 1, 3, 3]),
];

fn win(k: usize, s: usize, p: usize) -> PoolWindow {
    PoolWindow {
        kernel: k,
        stride: s,
        padding: p,
    }
}

/// PyTorch `MaxPool2d` by definition: windows over the −∞-padded input, floor mode.
fn max_pool_ref(x: &Tensor, k: usize, s: usize, p: usize) -> (Shape, Vec<f64>) {
    let [n, c, h, w] = x.shape();
    let (hp, wp) = ((h + 2 * p) as i64, (w + 2 * p) as i64);
    let oh = ((hp - k as i64) / s as i64 + 1) as usize;
    let ow = ((wp - k as i64) / s as i64 + 1) as usize;
    let mut out = Vec::new();
    for q in 0..n * c {
        for oy in 0..oh {
            for ox in 0..ow {
                let mut m = f64::NEG_INFINITY;
                for ky in 0..k {
                    for kx in 0..k {
                        let y = (oy * s + ky) as i64 - p as i64;
                        let xx = (ox * s + kx) as i64 - p as i64;
                        if y >= 0 && xx >= 0 && (y as usize) < h && (xx as usize) < w {
                            let v = x.data()[q * h * w + y as usize * w + xx as usize];
                            m = m.max(v as f64);
                        }
                    }
                }
                out.push(m);
            }
        }
    }
    ([n, c, oh, ow], out)
}

#[test]
fn max_pool2d_matches_f64_reference() {
    for (i, &(k, s, p, shape)) in CASES.iter().enumerate() {
        let x = Tensor::random(shape, 700 + i as u64, -2.0, -0.5);
        let (os, want) = max_pool_ref(&x, k, s, p);
        let (got, _) = max_pool2d(&x, win(k, s, p)).unwrap();
        let what = format!("max_pool2d {k}/{s}/{p} {shape:?}");
        Tolerance::CPU.check_f64(&what, &got, os, &want);
        // A plan runs the pool without the argmax (a separate path).
        let g = common::one_op_graph(win(k, s, p).op(), &[shape[1]]);
        let planned = CpuPlan::new(&g, &[shape]).unwrap().run(&[&x]).unwrap();
        Tolerance::CPU.check_f64(&format!("{what} in a plan"), &planned[0], os, &want);
    }
}

#[test]
fn windows_that_do_not_fit_are_refused_with_the_node_named() {
    let mut g = Graph::new();
    let x = g.input("x", 1);
    let y = g.push("stem.maxpool", win(5, 1, 0).op(), vec![x]);
    g.output(y);
    let e = g.infer_shapes(&[[1, 1, 3, 9]]).unwrap_err().to_string();
    assert!(
        e.contains("stem.maxpool") && e.contains("does not fit"),
        "{e}"
    );
}

#[test]
fn max_pool2d_matches_cpu_on_gpu() {
    let Some(gpu) = gpu(module_path!()) else {
        return;
    };
    for (i, &(k, s, p, shape)) in CASES.iter().enumerate() {
        let mut g = Graph::new();
        let x = g.input("x", shape[1]);
        let y = g.push("pool", win(k, s, p).op(), vec![x]);
        g.output(y);
        let input = Tensor::random(shape, 800 + i as u64, -2.0, 1.0);
        let what = format!("max_pool2d {k}/{s}/{p} {shape:?}");
        assert_gpu_matches_cpu(&what, &gpu, &g, &[&input], Tolerance::GPU_PARITY);
    }
}
