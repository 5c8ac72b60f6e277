//! SuperGlue (Magic Leap architecture, `nn::models::superglue`, with its optimal transport and
//! the host's mutual-threshold matching, `align::superglue`) against the reference PyTorch code
//! on formula weights and formula keypoint sets: the log assignment (scores), matches and
//! matching scores, for a small configuration (D = 64, encoder [16, 32], 4 GNN layers, 50
//! Sinkhorn iterations) and the reference one (D = 256, [32, 64, 128, 256], 18 layers, 100
//! iterations), on the CPU backend and (when an adapter opens, always in CI) the GPU backend.
//! The configuration is inferred from the checkpoint keys, as for a user's file.
//!
//! `tests/data/superglue_golden.safetensors` was written once by this script (torch 2.16,
//! safetensors; `python gen.py tests/data/superglue_golden.safetensors`):
//!
//! ```python
//! # Generates tests/data/superglue_golden.safetensors: Magic Leap's SuperGlue (the network of
//! # SuperGluePretrainedNetwork/models/superglue.py, written out here without the weight loading)
//! # on formula weights and formula keypoint sets, for a small configuration and the reference
//! # one. Run with torch + safetensors:
//! #   python gen.py tests/data/superglue_golden.safetensors
//! import math, sys
//! from copy import deepcopy
//! import torch
//! from torch import nn
//! from safetensors.torch import save_file
//!
//! torch.set_grad_enabled(False)
//!
//! def MLP(channels):
//!     layers = []
//!     for i in range(1, len(channels)):
//!         layers.append(nn.Conv1d(channels[i - 1], channels[i], kernel_size=1, bias=True))
//!         if i < len(channels) - 1:
//!             layers.append(nn.BatchNorm1d(channels[i]))
//!             layers.append(nn.ReLU())
//!     return nn.Sequential(*layers)
//!
//! def normalize_keypoints(kpts, width, height):
//!     one = kpts.new_tensor(1)
//!     size = torch.stack([one * width, one * height])[None]
//!     center = size / 2
//!     scaling = size.max(1, keepdim=True).values * 0.7
//!     return (kpts - center[:, None, :]) / scaling[:, None, :]
//!
//! class KeypointEncoder(nn.Module):
//!     def __init__(self, feature_dim, layers):
//!         super().__init__()
//!         self.encoder = MLP([3] + layers + [feature_dim])
//!     def forward(self, kpts, scores):
//!         return self.encoder(torch.cat([kpts.transpose(1, 2), scores.unsqueeze(1)], dim=1))
//!
//! def attention(query, key, value):
//!     dim = query.shape[1]
//!     scores = torch.einsum('bdhn,bdhm->bhnm', query, key) / dim**.5
//!     prob = torch.nn.functional.softmax(scores, dim=-1)
//!     return torch.einsum('bhnm,bdhm->bdhn', prob, value)
//!
//! class MultiHeadedAttention(nn.Module):
//!     def __init__(self, num_heads, d_model):
//!         super().__init__()
//!         self.dim = d_model // num_heads
//!         self.num_heads = num_heads
//!         self.merge = nn.Conv1d(d_model, d_model, kernel_size=1)
//!         self.proj = nn.ModuleList([deepcopy(self.merge) for _ in range(3)])
//!     def forward(self, query, key, value):
//!         b = query.size(0)
//!         query, key, value = [l(x).view(b, self.dim, self.num_heads, -1)
//!                              for l, x in zip(self.proj, (query, key, value))]
//!         x = attention(query, key, value)
//!         return self.merge(x.contiguous().view(b, self.dim * self.num_heads, -1))
//!
//! class AttentionalPropagation(nn.Module):
//!     def __init__(self, feature_dim, num_heads):
//!         super().__init__()
//!         self.attn = MultiHeadedAttention(num_heads, feature_dim)
//!         self.mlp = MLP([feature_dim * 2, feature_dim * 2, feature_dim])
//!     def forward(self, x, source):
//!         return self.mlp(torch.cat([x, self.attn(x, source, source)], dim=1))
//!
//! class AttentionalGNN(nn.Module):
//!     def __init__(self, feature_dim, layer_names):
//!         super().__init__()
//!         self.layers = nn.ModuleList([AttentionalPropagation(feature_dim, 4) for _ in layer_names])
//!         self.names = layer_names
//!     def forward(self, desc0, desc1):
//!         for layer, name in zip(self.layers, self.names):
//!             src0, src1 = (desc1, desc0) if name == 'cross' else (desc0, desc1)
//!             delta0, delta1 = layer(desc0, src0), layer(desc1, src1)
//!             desc0, desc1 = desc0 + delta0, desc1 + delta1
//!         return desc0, desc1
//!
//! def log_sinkhorn_iterations(Z, log_mu, log_nu, iters):
//!     u, v = torch.zeros_like(log_mu), torch.zeros_like(log_nu)
//!     for _ in range(iters):
//!         u = log_mu - torch.logsumexp(Z + v.unsqueeze(1), dim=2)
//!         v = log_nu - torch.logsumexp(Z + u.unsqueeze(2), dim=1)
//!     return Z + u.unsqueeze(2) + v.unsqueeze(1)
//!
//! def log_optimal_transport(scores, alpha, iters):
//!     b, m, n = scores.shape
//!     one = scores.new_tensor(1)
//!     ms, ns = (m * one).to(scores), (n * one).to(scores)
//!     bins0, bins1, alpha = alpha.expand(b, m, 1), alpha.expand(b, 1, n), alpha.expand(b, 1, 1)
//!     couplings = torch.cat([torch.cat([scores, bins0], -1), torch.cat([bins1, alpha], -1)], 1)
//!     norm = - (ms + ns).log()
//!     log_mu = torch.cat([norm.expand(m), ns.log()[None] + norm])
//!     log_nu = torch.cat([norm.expand(n), ms.log()[None] + norm])
//!     log_mu, log_nu = log_mu[None].expand(b, -1), log_nu[None].expand(b, -1)
//!     return log_sinkhorn_iterations(couplings, log_mu, log_nu, iters) - norm
//!
//! class SuperGlue(nn.Module):
//!     def __init__(self, d, kenc, layers, iters, threshold=0.2):
//!         super().__init__()
//!         self.d, self.iters, self.threshold = d, iters, threshold
//!         self.kenc = KeypointEncoder(d, kenc)
//!         self.gnn = AttentionalGNN(d, ['self', 'cross'] * (layers // 2))
//!         self.final_proj = nn.Conv1d(d, d, kernel_size=1, bias=True)
//!         self.register_parameter('bin_score', torch.nn.Parameter(torch.tensor(1.)))
//!     def forward(self, kpts0, scores0, desc0, size0, kpts1, scores1, desc1, size1):
//!         desc0 = desc0 + self.kenc(normalize_keypoints(kpts0, *size0), scores0)
//!         desc1 = desc1 + self.kenc(normalize_keypoints(kpts1, *size1), scores1)
//!         desc0, desc1 = self.gnn(desc0, desc1)
//!         mdesc0, mdesc1 = self.final_proj(desc0), self.final_proj(desc1)
//!         scores = torch.einsum('bdn,bdm->bnm', mdesc0, mdesc1) / self.d**.5
//!         scores = log_optimal_transport(scores, self.bin_score, self.iters)
//!         max0, max1 = scores[:, :-1, :-1].max(2), scores[:, :-1, :-1].max(1)
//!         indices0, indices1 = max0.indices, max1.indices
//!         mutual0 = torch.arange(indices0.shape[1])[None] == indices1.gather(1, indices0)
//!         mutual1 = torch.arange(indices1.shape[1])[None] == indices0.gather(1, indices1)
//!         zero = scores.new_tensor(0)
//!         mscores0 = torch.where(mutual0, max0.values.exp(), zero)
//!         mscores1 = torch.where(mutual1, mscores0.gather(1, indices1), zero)
//!         valid0 = mutual0 & (mscores0 > self.threshold)
//!         valid1 = mutual1 & valid0.gather(1, indices1)
//!         indices0 = torch.where(valid0, indices0, indices0.new_tensor(-1))
//!         indices1 = torch.where(valid1, indices1, indices1.new_tensor(-1))
//!         return scores, indices0, indices1, mscores0, mscores1
//!
//! def hash_noise(i, k):
//!     # pseudo-random values in [-1, 1): 2·fract(43758.5453·sin(12.9898·i + 78.233·k)) − 1
//!     x = 43758.5453 * torch.sin(12.9898 * i + 78.233 * k)
//!     return 2.0 * (x - torch.floor(x)) - 1.0
//!
//! def formula_weights(net):
//!     # key k of the sorted state dict (num_batches_tracked skipped), element i, s = hash_noise(i, k):
//!     # BatchNorm weight 1 + 0.3·s, bias 0.1·s, running_mean 0.1·s, running_var 1 + 0.4·s;
//!     # bin_score 1 + 0.5·s; final_proj.weight below; other conv weights and biases
//!     # 0.5·sqrt(3 / fan_in)·s
//!     sd = net.state_dict()
//!     keys = sorted(k for k in sd if not k.endswith('num_batches_tracked'))
//!     for k, name in enumerate(keys):
//!         p = sd[name]
//!         i = torch.arange(p.numel(), dtype=torch.float64)
//!         s = hash_noise(i, k)
//!         module = name.rsplit('.', 1)[0]
//!         if name == 'bin_score':
//!             v = 1.0 + 0.5 * s
//!         elif name == 'final_proj.weight':
//!             # 3·D^(1/4)·I + noise: a strong projection of the residual stream, so that real
//!             # matches stand out of the dustbins
//!             d = p.shape[0]
//!             eye = torch.eye(d, dtype=torch.float64)[:, :, None].flatten()
//!             v = 3.0 * d ** 0.25 * eye + 0.5 * math.sqrt(3.0 / d) * s
//!         elif module + '.running_mean' in sd:
//!             v = {'weight': 1.0 + 0.3 * s, 'bias': 0.1 * s, 'running_mean': 0.1 * s,
//!                  'running_var': 1.0 + 0.4 * s}[name.rsplit('.', 1)[1]]
//!         else:
//!             fan_in = p[0].numel() if p.dim() > 1 else p.numel()
//!             v = 0.5 * math.sqrt(3.0 / fan_in) * s
//!         p.copy_(v.reshape(p.shape).float())
//!
//! def keypoint_sets(d, m, n, w, h):
//!     # set 0: formula positions, scores, unit descriptors; set 1: the first n − 6 keypoints of
//!     # set 0 in another order, moved by (2.5, −1.5) px with perturbed descriptors, then 6 new ones
//!     i = torch.arange(m, dtype=torch.float64)
//!     k0 = torch.stack([(7.3 * i + 3.1) % (w - 8) + 4, (5.9 * i + 1.7) % (h - 8) + 4], 1)
//!     s0 = 0.3 + 0.25 * (torch.sin(1.7 * i) + 1)
//!     c = torch.arange(d, dtype=torch.float64)
//!     d0 = torch.sin(0.37 * c[:, None] * (i[None] + 1) + 0.5 * i[None])
//!     d0 = d0 / d0.norm(dim=0, keepdim=True)
//!     shared = n - 6
//!     perm = torch.tensor([(5 * j + 3) % m for j in range(shared)])
//!     j = torch.arange(6, dtype=torch.float64)
//!     k1 = torch.cat([k0[perm] + torch.tensor([2.5, -1.5], dtype=torch.float64),
//!                     torch.stack([(11.1 * j + 5.0) % (w - 8) + 4, (3.3 * j + 9.0) % (h - 8) + 4], 1)])
//!     s1 = torch.cat([s0[perm] * 0.9, 0.4 + 0.1 * torch.cos(j)])
//!     noise = 0.3 * torch.cos(1.3 * c[:, None] + 2.1 * torch.arange(n, dtype=torch.float64)[None])
//!     fresh = torch.cos(0.91 * c[:, None] * (j[None] + 2) + 0.3)
//!     d1 = torch.cat([d0[:, perm], fresh], 1) + noise
//!     d1 = d1 / d1.norm(dim=0, keepdim=True)
//!     return [t.float() for t in (k0, s0, d0, k1, s1, d1)]
//!
//! out = {}
//! for tag, d, kenc, layers, iters, m, n in [("small", 64, [16, 32], 4, 50, 37, 29),
//!                                           ("full", 256, [32, 64, 128, 256], 18, 100, 40, 33)]:
//!     net = SuperGlue(d, kenc, layers, iters).eval()
//!     formula_weights(net)
//!     w, h = 64, 48
//!     k0, s0, d0, k1, s1, d1 = keypoint_sets(d, m, n, w, h)
//!     z, i0, i1, ms0, ms1 = net(k0[None], s0[None], d0[None], (w, h), k1[None], s1[None], d1[None], (w, h))
//!     for name, t in [("keypoints0", k0), ("scores0", s0), ("descriptors0", d0.t()),
//!                     ("keypoints1", k1), ("scores1", s1), ("descriptors1", d1.t()),
//!                     ("log_assignment", z[0]), ("matches0", i0[0].float()), ("matches1", i1[0].float()),
//!                     ("matching_scores0", ms0[0]), ("matching_scores1", ms1[0])]:
//!         out[f"{tag}.{name}"] = t.contiguous()
//!     print(tag, "real max p", float(z[0, :-1, :-1].exp().max()), "matches", int((i0 >= 0).sum()), "of", m, "; z range", float(z.min()), float(z.max()))
//! save_file(out, sys.argv[1])
//! ```

use fusionseg::align::superglue::{KeypointSet, SuperGlue, SuperGlueOptions};
use fusionseg::backend::cpu::CpuBackend;
use fusionseg::backend::Backend;
use fusionseg::nn::models::superglue::{self, SuperGlueConfig};
use fusionseg::Error;
use safetensors::SafeTensors;
use std::collections::{BTreeSet, HashMap};

mod common;
use common::backends::Tolerance;
use common::gpu;

/// The log-assignment against PyTorch's golden, on either backend: log-domain sums over every
/// keypoint pair, once per Sinkhorn iteration, add up both implementations' rounding.
const GOLDEN_LOG_ASSIGNMENT: Tolerance = Tolerance {
    atol: 2e-4,
    rtol: 1e-4,
    peak: 0.0,
};

/// The matching scores (exponentiated log-assignments, in [0, 1]) against PyTorch's golden.
const GOLDEN_MATCHING_SCORES: Tolerance = Tolerance {
    atol: 1e-4,
    rtol: 0.0,
    peak: 0.0,
};

/// The GPU's log-assignment against the CPU's for 301 × 287 keypoints: the Sinkhorn iterations
/// over that many pairs add up the two backends' rounding, 10× the op parity's absolute part.
const LOG_ASSIGNMENT_PARITY: Tolerance = Tolerance {
    atol: 1e-4,
    ..Tolerance::GPU_PARITY
};

type Tensors = HashMap<String, (Vec<usize>, Vec<f32>)>;

fn golden() -> Tensors {
    let bytes = std::fs::read("tests/data/superglue_golden.safetensors").unwrap();
    let st = SafeTensors::deserialize(&bytes).unwrap();
    st.tensors()
        .into_iter()
        .map(|(name, v)| {
            let data = v
                .data()
                .chunks_exact(4)
                .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                .collect();
            (name, (v.shape().to_vec(), data))
        })
        .collect()
}

/// The script's `hash_noise`.
fn hash_noise(i: usize, k: usize) -> f64 {
    let x = 43758.5453 * (12.9898 * i as f64 + 78.233 * k as f64).sin();
    2.0 * (x - x.floor()) - 1.0
}

/// The script's `formula_weights` for `cfg`, as reference-named tensors.
fn formula_tensors(cfg: &SuperGlueConfig) -> Tensors {
    let graph = superglue::build(cfg, 0).unwrap();
    let shapes: HashMap<String, Vec<usize>> = superglue::state_dict(&graph)
        .into_iter()
        .map(|t| (t.name, t.shape))
        .collect();
    let names: BTreeSet<&String> = shapes.keys().collect();
    let mut out = Tensors::new();
    for (k, &name) in names.iter().enumerate() {
        let shape = &shapes[name];
        let numel: usize = shape.iter().product();
        let (module, suffix) = name.rsplit_once('.').unwrap_or(("", name));
        let is_bn = shapes.contains_key(&format!("{module}.running_mean"));
        let data = (0..numel)
            .map(|i| {
                let s = hash_noise(i, k);
                let v = if name == "bin_score" {
                    1.0 + 0.5 * s
                } else if name == "final_proj.weight" {
                    let d = shape[0];
                    let eye = if i / d == i % d { 1.0 } else { 0.0 };
                    3.0 * (d as f64).powf(0.25) * eye + 0.5 * (3.0 / d as f64).sqrt() * s
                } else if is_bn {
                    match suffix {
                        "weight" => 1.0 + 0.3 * s,
                        "running_var" => 1.0 + 0.4 * s,
                        _ => 0.1 * s,
                    }
                } else {
                    let fan_in: usize = if shape.len() > 1 {
                        shape[1..].iter().product()
                    } else {
                        numel
                    };
                    0.5 * (3.0 / fan_in as f64).sqrt() * s
                };
                v as f32
            })
            .collect();
        out.insert(name.clone(), (shape.clone(), data));
    }
    out
}

struct Case {
    tag: &'static str,
    config: SuperGlueConfig,
}

fn cases() -> [Case; 2] {
    [
        Case {
            tag: "small",
            config: SuperGlueConfig {
                descriptor_dim: 64,
                keypoint_encoder: vec![16, 32],
                layers: 4,
                sinkhorn_iterations: 50,
            },
        },
        Case {
            tag: "full",
            config: SuperGlueConfig::default(),
        },
    ]
}

/// Runs `case` on `backend` and compares with the golden; returns the largest log-assignment
/// difference.
fn check(case: &Case, backend: Box<dyn Backend>, g: &Tensors) -> f32 {
    let t = |name: &str| &g[&format!("{}.{name}", case.tag)].1;
    let opts = SuperGlueOptions {
        sinkhorn_iterations: case.config.sinkhorn_iterations,
        match_threshold: 0.2,
    };
    let mut net = SuperGlue::from_tensors(&formula_tensors(&case.config), backend, opts).unwrap();
    assert_eq!(
        net.config(),
        &case.config,
        "{}: inferred configuration",
        case.tag
    );
    let points = |name: &str| -> Vec<(f64, f64)> {
        t(name)
            .chunks_exact(2)
            .map(|p| (p[0] as f64, p[1] as f64))
            .collect()
    };
    let (k0, k1) = (points("keypoints0"), points("keypoints1"));
    let set = |k, scores, descriptors| KeypointSet {
        keypoints: k,
        scores,
        descriptors,
        image_size: (64, 48),
    };
    let a = set(&k0[..], t("scores0"), t("descriptors0"));
    let b = set(&k1[..], t("scores1"), t("descriptors1"));
    let z = net.log_assignment(&a, &b).unwrap();
    let (m, n) = (a.keypoints.len(), b.keypoints.len());
    assert_eq!(z.shape(), [1, 1, m + 1, n + 1]);
    let want = t("log_assignment");
    let mut worst = 0.0f32;
    for (k, (&got, &w)) in z.data().iter().zip(want).enumerate() {
        let diff = (got - w).abs();
        worst = worst.max(diff);
        assert!(
            GOLDEN_LOG_ASSIGNMENT.admits(got, w),
            "{}: log assignment ({}, {}): got {got}, want {w}",
            case.tag,
            k / (n + 1),
            k % (n + 1)
        );
    }
    let r = net.match_sets(&a, &b).unwrap();
    let as_index = |v: &[Option<usize>]| -> Vec<f32> {
        v.iter().map(|j| j.map_or(-1.0, |j| j as f32)).collect()
    };
    assert_eq!(
        &as_index(&r.matches0),
        t("matches0"),
        "{}: matches0",
        case.tag
    );
    assert_eq!(
        &as_index(&r.matches1),
        t("matches1"),
        "{}: matches1",
        case.tag
    );
    for (name, got) in [
        ("matching_scores0", &r.scores0),
        ("matching_scores1", &r.scores1),
    ] {
        for (g, w) in got.iter().zip(t(name)) {
            assert!(
                GOLDEN_MATCHING_SCORES.admits(*g, *w),
                "{}: {name}: got {g}, want {w}",
                case.tag
            );
        }
    }
    assert!(
        r.matches0.iter().flatten().count() >= 5,
        "{}: the golden has matches",
        case.tag
    );
    worst
}

#[test]
fn cpu_matches_the_reference() {
    let g = golden();
    for case in cases() {
        let worst = check(&case, Box::new(CpuBackend::new()), &g);
        eprintln!(
            "{} cpu: largest log-assignment difference {worst:e}",
            case.tag
        );
    }
}

#[test]
fn gpu_matches_the_reference() {
    let Some(gpu) = gpu(module_path!()) else {
        return;
    };
    let g = golden();
    for case in cases() {
        let worst = check(&case, Box::new(gpu.clone()), &g);
        eprintln!(
            "{} {}: largest log-assignment difference {worst:e}",
            case.tag,
            gpu.name()
        );
    }
}

#[test]
fn checkpoint_problems_name_the_keys() {
    let cfg = cases()[0].config.clone();
    let full = formula_tensors(&cfg);
    let load = |t: &Tensors| match SuperGlue::from_tensors(
        t,
        Box::new(CpuBackend::new()),
        Default::default(),
    ) {
        Ok(_) => panic!("loaded a broken checkpoint"),
        Err(Error::Weights(list)) => list.join("\n"),
        Err(e) => panic!("not a weights error: {e}"),
    };
    // a layer missing from the middle of the list
    let mut t = full.clone();
    t.retain(|k, _| !k.starts_with("gnn.layers.2."));
    let e = load(&t);
    assert!(
        e.contains("GNN layer list inconsistent") && e.contains("[2]"),
        "{e}"
    );
    // one tensor of a layer missing, one unexpected
    let mut t = full.clone();
    t.remove("gnn.layers.1.mlp.3.bias");
    t.insert("gnn.layers.1.extra.weight".into(), (vec![1], vec![0.0]));
    let e = load(&t);
    assert!(
        e.contains("missing tensor 'gnn.layers.1.mlp.3.bias'"),
        "{e}"
    );
    assert!(
        e.contains("unexpected tensor 'gnn.layers.1.extra.weight'"),
        "{e}"
    );
    // a keypoint encoder that does not end at the descriptor size
    let mut t = full.clone();
    t.get_mut("final_proj.weight").unwrap().0 = vec![32, 32, 1];
    let e = load(&t);
    assert!(
        e.contains("ends with 64 channels, the descriptors have 32"),
        "{e}"
    );
    // not a SuperGlue checkpoint at all
    let e = load(&Tensors::from([(
        "conv1a.weight".into(),
        (vec![64, 1, 3, 3], vec![0.0; 576]),
    )]));
    assert!(e.contains("missing tensor 'final_proj.weight'"), "{e}");
}

#[test]
fn state_dict_round_trips_through_the_head_permutation() {
    let cfg = cases()[0].config.clone();
    let t = formula_tensors(&cfg);
    let mut g = superglue::build(&cfg, 3).unwrap();
    superglue::load_state_dict(&mut g, &t).unwrap();
    for nt in superglue::state_dict(&g) {
        assert_eq!(nt.data, t[&nt.name].1, "{}", nt.name);
    }
    // set 1's twins carry set 0's values
    let q0 = g
        .nodes
        .iter()
        .find(|n| n.name == "gnn.layers.3.attn.proj.0")
        .unwrap();
    let q1 = g
        .nodes
        .iter()
        .find(|n| n.name == "image1.gnn.layers.3.attn.proj.0")
        .unwrap();
    assert_eq!(q0.op, q1.op);
}

#[test]
fn gpu_matches_cpu_on_many_keypoints() {
    // 301 + 287 random keypoints on a 640×512 image, the small configuration's formula weights:
    // large score matrices and attention over hundreds of tokens, GPU against CPU.
    let Some(gpu) = gpu(module_path!()) else {
        return;
    };
    let case = &cases()[0];
    let d = case.config.descriptor_dim;
    let set = |count: usize, seed: u64| {
        let xy = fusionseg::Tensor::random([1, 1, count, 2], seed, 0.0, 1.0).into_data();
        let keypoints: Vec<(f64, f64)> = xy
            .chunks_exact(2)
            .map(|p| (p[0] as f64 * 639.0, p[1] as f64 * 511.0))
            .collect();
        let scores = fusionseg::Tensor::random([1, 1, 1, count], seed + 1, 0.0, 1.0).into_data();
        let mut descriptors =
            fusionseg::Tensor::random([1, 1, count, d], seed + 2, -1.0, 1.0).into_data();
        for row in descriptors.chunks_exact_mut(d) {
            let n = row.iter().map(|v| v * v).sum::<f32>().sqrt();
            row.iter_mut().for_each(|v| *v /= n);
        }
        (keypoints, scores, descriptors)
    };
    let (k0, s0, d0) = set(301, 1);
    let (k1, s1, d1) = set(287, 5);
    let ks = |k, s, d| KeypointSet {
        keypoints: k,
        scores: s,
        descriptors: d,
        image_size: (640, 512),
    };
    let (a, b) = (ks(&k0, &s0, &d0), ks(&k1, &s1, &d1));
    let opts = SuperGlueOptions {
        sinkhorn_iterations: case.config.sinkhorn_iterations,
        match_threshold: 0.2,
    };
    let tensors = formula_tensors(&case.config);
    let mut on_cpu = SuperGlue::from_tensors(&tensors, Box::new(CpuBackend::new()), opts).unwrap();
    let mut on_gpu = SuperGlue::from_tensors(&tensors, Box::new(gpu), opts).unwrap();
    let want = on_cpu.log_assignment(&a, &b).unwrap();
    let got = on_gpu.log_assignment(&a, &b).unwrap();
    LOG_ASSIGNMENT_PARITY.assert_close(
        "superglue 301+287 gpu vs cpu",
        &want.shape(),
        got.data(),
        want.data(),
    );
    let (mc, mg) = (
        on_cpu.match_sets(&a, &b).unwrap(),
        on_gpu.match_sets(&a, &b).unwrap(),
    );
    assert_eq!(mc.matches0, mg.matches0);
}
