//! Deliberately simple f64 references of ops, written from the PyTorch definitions (nested
//! loops), shared by the per-op test files.

use fusionseg::nn::graph::{Activation, Conv2d};
use fusionseg::{Shape, Tensor};

/// PyTorch's activations in f64.
pub fn act_ref(a: Activation, v: f64) -> f64 {
    match a {
        Activation::None => v,
        Activation::Relu => v.max(0.0),
        Activation::LeakyRelu(al) => {
            if v >= 0.0 {
                v
            } else {
                al as f64 * v
            }
        }
        Activation::Sigmoid => 1.0 / (1.0 + (-v).exp()),
        Activation::Tanh => v.tanh(),
    }
}

/// Flat index of `(n, c, y, x)` in an NCHW tensor of shape `s`.
pub fn idx(s: Shape, n: usize, c: usize, y: usize, x: usize) -> usize {
    ((n * s[1] + c) * s[2] + y) * s[3] + x
}

/// Direct definition of PyTorch's Conv2d: `y[n, o, oy, ox] = act(b[o] + Σ w[o, c, ky, kx]·x[n,
/// g·icg + c, oy·s + ky·d − p, ox·s + kx·d − p])`, zero outside the image, in f64 with nested
/// loops.
pub fn conv2d_ref(x: &Tensor, c: &Conv2d) -> (Shape, Vec<f64>) {
    let [n, ic, h, w] = x.shape();
    let [oc, icg, kh, kw] = c.weight.shape();
    let (s, p, d, g) = (
        c.stride as i64,
        c.padding as i64,
        c.dilation as i64,
        c.groups,
    );
    let side =
        |len: usize, k: usize| ((len as i64 + 2 * p - (k as i64 - 1) * d - 1) / s + 1) as usize;
    let (oh, ow) = (side(h, kh), side(w, kw));
    let ocg = oc / g;
    assert_eq!(ic, icg * g);
    let os = [n, oc, oh, ow];
    let mut out = vec![0.0; n * oc * oh * ow];
    for b in 0..n {
        for o in 0..oc {
            let gi = o / ocg;
            for oy in 0..oh {
                for ox in 0..ow {
                    let mut acc = c.bias.as_ref().map_or(0.0, |bv| bv[o] as f64);
                    for ci in 0..icg {
                        for ky in 0..kh {
                            for kx in 0..kw {
                                let iy = oy as i64 * s + ky as i64 * d - p;
                                let ix = ox as i64 * s + kx as i64 * d - p;
                                if iy < 0 || ix < 0 || iy >= h as i64 || ix >= w as i64 {
                                    continue;
                                }
                                acc += x.at(b, gi * icg + ci, iy as usize, ix as usize) as f64
                                    * c.weight.at(o, ci, ky, kx) as f64;
                            }
                        }
                    }
                    out[idx(os, b, o, oy, ox)] = act_ref(c.activation, acc);
                }
            }
        }
    }
    (os, out)
}
