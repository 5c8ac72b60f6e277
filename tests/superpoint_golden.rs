//! SuperPoint (Magic Leap architecture, `nn::models::superpoint`) and its keypoint extraction
//! (`align::superpoint`) against the reference PyTorch code on formula weights and a formula
//! image: detector probabilities, keypoints, scores and descriptors, on the CPU backend and (when
//! an adapter opens, always in CI) the GPU backend.
//!
//! `tests/data/superpoint_golden.safetensors` was written once by this script (torch 2.15,
//! safetensors; `python gen.py tests/data/superpoint_golden.safetensors`):
//!
//! ```python
//! # Generates tests/data/superpoint_golden.safetensors: Magic Leap's SuperPoint (the network of
//! # SuperGluePretrainedNetwork/models/superpoint.py, written out here) on formula weights and a
//! # formula image, with the reference keypoint extraction. Run with torch + safetensors:
//! #   python gen.py tests/data/superpoint_golden.safetensors
//! import math, sys
//! import torch
//! import torch.nn.functional as F
//! from safetensors.torch import save_file
//!
//! torch.set_grad_enabled(False)
//!
//! class SuperPointNet(torch.nn.Module):
//!     def __init__(self):
//!         super().__init__()
//!         c1, c2, c3, c4, c5 = 64, 64, 128, 128, 256
//!         conv = lambda i, o, k: torch.nn.Conv2d(i, o, k, stride=1, padding=k // 2)
//!         self.conv1a, self.conv1b = conv(1, c1, 3), conv(c1, c1, 3)
//!         self.conv2a, self.conv2b = conv(c1, c2, 3), conv(c2, c2, 3)
//!         self.conv3a, self.conv3b = conv(c2, c3, 3), conv(c3, c3, 3)
//!         self.conv4a, self.conv4b = conv(c3, c4, 3), conv(c4, c4, 3)
//!         self.convPa, self.convPb = conv(c4, c5, 3), conv(c5, 65, 1)
//!         self.convDa, self.convDb = conv(c4, c5, 3), conv(c5, 256, 1)
//!
//!     def forward(self, x):
//!         r, pool = F.relu, lambda t: F.max_pool2d(t, 2, 2)
//!         x = pool(r(self.conv1b(r(self.conv1a(x)))))
//!         x = pool(r(self.conv2b(r(self.conv2a(x)))))
//!         x = pool(r(self.conv3b(r(self.conv3a(x)))))
//!         x = r(self.conv4b(r(self.conv4a(x))))
//!         scores = self.convPb(r(self.convPa(x)))
//!         desc = self.convDb(r(self.convDa(x)))
//!         return scores, desc
//!
//! def simple_nms(scores, r):
//!     mp = lambda t: F.max_pool2d(t, kernel_size=r * 2 + 1, stride=1, padding=r)
//!     zeros = torch.zeros_like(scores)
//!     max_mask = scores == mp(scores)
//!     for _ in range(2):
//!         supp_mask = mp(max_mask.float()) > 0
//!         supp_scores = torch.where(supp_mask, zeros, scores)
//!         new_max_mask = supp_scores == mp(supp_scores)
//!         max_mask = max_mask | (new_max_mask & (~supp_mask))
//!     return torch.where(max_mask, scores, zeros)
//!
//! def formula_weights(net):
//!     # tensor k (state_dict order), element i: sqrt(6 / fan_in) · sin(2.3·i + 1.3·k)
//!     for k, (name, p) in enumerate(net.state_dict().items()):
//!         fan_in = p[0].numel() if p.dim() > 1 else p.numel()
//!         i = torch.arange(p.numel(), dtype=torch.float64)
//!         v = math.sqrt(6.0 / fan_in) * torch.sin(2.3 * i + 1.3 * k)
//!         p.copy_(v.reshape(p.shape).float())
//!
//! net = SuperPointNet().eval()
//! formula_weights(net)
//! h, w = 48, 64
//! ys, xs = torch.meshgrid(torch.arange(h, dtype=torch.float64), torch.arange(w, dtype=torch.float64), indexing="ij")
//! img = 0.5 + 0.3 * torch.sin(0.37 * xs) * torch.cos(0.23 * ys) + 0.2 * torch.sin(0.05 * xs * ys / 7.0)
//! img = img.float()[None, None]
//! scores, desc = net(img)
//! prob = F.softmax(scores, 1)[:, :-1]
//! b, _, hc, wc = prob.shape
//! s = prob.permute(0, 2, 3, 1).reshape(b, hc, wc, 8, 8).permute(0, 1, 3, 2, 4).reshape(b, hc * 8, wc * 8)
//! s = simple_nms(s, 4)[0]
//! kp = torch.nonzero(s > 0.005)
//! border = 4
//! keep = (kp[:, 0] >= border) & (kp[:, 0] < hc * 8 - border) & (kp[:, 1] >= border) & (kp[:, 1] < wc * 8 - border)
//! kp = kp[keep]
//! sc = s[tuple(kp.t())]
//! kxy = torch.flip(kp, [1]).float()
//! d = F.normalize(desc, p=2, dim=1)
//! kk = kxy - 8 / 2 + 0.5
//! kk = kk / torch.tensor([(wc * 8 - 8 / 2 - 0.5), (hc * 8 - 8 / 2 - 0.5)])
//! kk = kk * 2 - 1
//! sd = F.grid_sample(d, kk.view(1, 1, -1, 2), mode="bilinear", align_corners=True)
//! sd = F.normalize(sd.reshape(1, 256, -1), p=2, dim=1)[0].t().contiguous()
//! save_file({"image": img[0, 0].contiguous(), "keypoints": kxy.contiguous(), "scores": sc.contiguous(),
//!            "descriptors": sd, "probabilities": F.softmax(scores, 1)[0].contiguous()}, sys.argv[1])
//! print(kxy.shape[0], "keypoints")
//! ```

use fusionseg::align::raster::Plane;
use fusionseg::align::superpoint::{extract, SuperPoint, SuperPointOptions};
use fusionseg::backend::cpu::CpuBackend;
use fusionseg::backend::Backend;
use fusionseg::nn::graph::Graph;
use fusionseg::nn::models::superpoint;
use fusionseg::Tensor;
use safetensors::SafeTensors;

mod common;
use common::gpu;

fn golden() -> Vec<(String, Vec<usize>, Vec<f32>)> {
    let bytes = std::fs::read("tests/data/superpoint_golden.safetensors").unwrap();
    let st = SafeTensors::deserialize(&bytes).unwrap();
    let mut out: Vec<_> = st
        .tensors()
        .into_iter()
        .map(|(name, v)| {
            let data = v
                .data()
                .chunks_exact(4)
                .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                .collect();
            (name, v.shape().to_vec(), data)
        })
        .collect();
    out.sort_by(|a, b| a.0.cmp(&b.0));
    out
}

fn tensor<'a>(g: &'a [(String, Vec<usize>, Vec<f32>)], name: &str) -> (&'a [usize], &'a [f32]) {
    let t = g.iter().find(|t| t.0 == name).unwrap();
    (&t.1, &t.2)
}

/// The script's weights: tensor `k` (state-dict order), element `i`:
/// `sqrt(6 / fan_in) · sin(2.3·i + 1.3·k)`.
fn formula_graph() -> Graph {
    let mut g = superpoint::build(0);
    let mut k = 0usize;
    for node in &mut g.nodes {
        for slot in node.op.slots_mut() {
            let fan_in = if slot.shape.len() > 1 {
                slot.shape[1..].iter().product::<usize>()
            } else {
                slot.shape[0]
            };
            for (i, v) in slot.data.iter_mut().enumerate() {
                *v =
                    ((6.0 / fan_in as f64).sqrt() * (2.3 * i as f64 + 1.3 * k as f64).sin()) as f32;
            }
            k += 1;
        }
    }
    assert_eq!(k, 24, "12 convs with weight and bias");
    g
}

fn check_backend(backend: Box<dyn Backend>) {
    let g = golden();
    let (shape, image) = tensor(&g, "image");
    let plane = Plane {
        width: shape[1],
        height: shape[0],
        data: image.to_vec(),
    };
    let graph = formula_graph();
    // the network's detector probabilities
    let mut plan = backend
        .compile(&graph, &[[1, 1, plane.height, plane.width]])
        .unwrap();
    let input = Tensor::new([1, 1, plane.height, plane.width], plane.data.clone()).unwrap();
    let out = plan.run(&[&input]).unwrap();
    let (pshape, prob) = tensor(&g, "probabilities");
    assert_eq!(&out[0].shape()[1..], pshape);
    let worst = out[0]
        .data()
        .iter()
        .zip(prob)
        .map(|(a, b)| (a - b).abs() / (1e-6 + b.abs()))
        .fold(0.0f32, f32::max);
    assert!(worst < 1e-3, "probabilities differ by {worst} (relative)");
    // keypoints, scores and descriptors through the detector
    let options = SuperPointOptions {
        max_keypoints: None,
        ..Default::default()
    };
    let mut net = SuperPoint::new(graph, backend, options);
    let f = net.detect(&plane).unwrap();
    let same = extract(&out[0], &out[1], &options);
    assert_eq!(f, same, "detect = extract of the network outputs");
    let (_, kps) = tensor(&g, "keypoints");
    let want: Vec<(f64, f64)> = kps
        .chunks_exact(2)
        .map(|c| (c[0] as f64, c[1] as f64))
        .collect();
    assert!(want.len() > 10, "the golden has keypoints");
    assert_eq!(
        f.keypoints, want,
        "keypoints (row-major order, as torch.nonzero)"
    );
    let (_, scores) = tensor(&g, "scores");
    for (a, b) in f.scores.iter().zip(scores) {
        assert!((a - b).abs() <= 1e-4 * b.abs(), "score {a} vs {b}");
    }
    let (_, desc) = tensor(&g, "descriptors");
    let worst = f
        .descriptors
        .iter()
        .zip(desc)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0f32, f32::max);
    assert!(worst < 1e-4, "descriptors differ by {worst}");
}

#[test]
fn cpu_matches_the_pytorch_reference() {
    check_backend(Box::new(CpuBackend::new()));
}

#[test]
fn gpu_matches_the_pytorch_reference() {
    if let Some(gpu) = gpu(module_path!()) {
        check_backend(Box::new(gpu));
    }
}

#[test]
fn weights_of_another_network_are_refused_naming_the_keys() {
    let dir = std::env::temp_dir().join(format!("fusionseg-sp-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("toolnet.safetensors");
    let other = fusionseg::nn::models::ModelKind::ToolNetC
        .build(&Default::default())
        .unwrap();
    fusionseg::nn::weights::save(&other, &path, &Default::default(), Default::default()).unwrap();
    let err = SuperPoint::load(&path, Box::new(CpuBackend::new()), Default::default())
        .err()
        .expect("another network's weights are refused")
        .to_string();
    assert!(err.contains("toolnet.safetensors"), "{err}");
    assert!(err.contains("missing tensor 'conv1a.weight'"), "{err}");
    assert!(err.contains("unexpected tensor"), "{err}");
    std::fs::remove_dir_all(&dir).unwrap();
}
