//! The training loop on a tiny hand-built network and toy data: the loss falls, a run resumed
//! from its checkpoint equals an uninterrupted one, a run does not depend on the thread count,
//! and bad input gives clear errors.

use fusionseg::nn::graph::{Activation, BatchNorm, Conv2d, ConvTranspose2d, Graph, Op};
use fusionseg::train::augment::AugmentConfig;
use fusionseg::train::data::{Dataset, Sample};
use fusionseg::train::fit::{fit, FitConfig, FitIo, Objective};
use fusionseg::train::optim::{MultiStepLr, OptimizerKind};
use fusionseg::Tensor;

fn conv(oc: usize, ic: usize, seed: u64) -> Op {
    Op::Conv2d(Conv2d {
        weight: Tensor::random([oc, ic, 3, 3], seed, -0.3, 0.3),
        bias: Some(vec![0.0; oc]),
        stride: 1,
        padding: 1,
        groups: 1,
        activation: Activation::None,
        dilation: 1,
    })
}

/// conv → BN → ReLU → dropout → conv: one logit channel.
fn tiny_net() -> Graph {
    let mut g = Graph::new();
    let x = g.input("x", 2);
    let c = g.push("body.conv", conv(6, 2, 1), vec![x]);
    let b = g.push("body.bn", Op::BatchNorm(BatchNorm::identity(6)), vec![c]);
    let a = g.push("body.act", Op::Activation(Activation::Relu), vec![b]);
    let d = g.push("drop", Op::Dropout { keep: 0.8 }, vec![a]);
    let o = g.push("head", conv(1, 6, 2), vec![d]);
    g.output(o);
    g
}

/// Images whose first channel is bright inside a random rectangle, the mask of it.
fn toy_data(count: usize, seed: u64) -> Dataset {
    use rand::{Rng, SeedableRng};
    let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
    let (h, w) = (12, 10);
    let samples = (0..count)
        .map(|i| {
            let (y0, x0) = (rng.random_range(0..6), rng.random_range(0..5));
            let mut x = Tensor::random([1, 2, h, w], seed * 100 + i as u64, 0.0, 0.4);
            let mut m = Tensor::zeros([1, 1, h, w]);
            for y in y0..y0 + 5 {
                for xx in x0..x0 + 4 {
                    x.data_mut()[y * w + xx] += 0.6;
                    m.data_mut()[y * w + xx] = 1.0;
                }
            }
            Sample {
                inputs: vec![x],
                target: m,
                group: i / 4,
            }
        })
        .collect();
    Dataset::new("toy", samples, true).unwrap()
}

fn config(epochs: usize) -> FitConfig {
    FitConfig {
        task: "toy".into(),
        epochs,
        batch_size: 4,
        schedule: MultiStepLr {
            base: 2e-2,
            milestones: vec![6],
            gamma: 0.1,
        },
        optimizer: OptimizerKind::Adam {
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
        },
        augment: AugmentConfig::flip_affine(),
        objective: Objective::BceLogits { threshold: 0.5 },
        frozen: vec![],
        max_norm: Some(("head".into(), 4.0)),
        seed: 5,
        output_weights: vec![],
        output_losses: vec![],
    }
}

#[test]
fn loss_falls_and_validation_iou_is_tracked() {
    let data = toy_data(16, 1);
    let (train, val) = data.split_by_group(0.25).unwrap();
    let out = fit(
        tiny_net(),
        &train,
        Some(&val),
        &config(8),
        &FitIo::default(),
    )
    .unwrap();
    let h = &out.progress.history;
    assert_eq!(h.len(), 8);
    assert!(
        h.last().unwrap().train_loss < 0.7 * h[0].train_loss,
        "loss did not fall: {h:?}"
    );
    assert!(h.iter().all(|r| r.val_miou.is_finite()));
    assert!(out.progress.best_epoch >= 1);
    assert!(out.progress.best_score >= h.iter().map(|r| r.val_miou).fold(0.0, f64::max) - 1e-12);
}

#[test]
fn resumed_run_equals_uninterrupted_run() {
    let dir = std::env::temp_dir().join(format!("fusionseg-resume-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let data = toy_data(8, 2);
    let (train, val) = data.split_by_group(0.25).unwrap();
    let cfg = config(4);
    let full = fit(tiny_net(), &train, Some(&val), &cfg, &FitIo::default()).unwrap();
    let ckpt = dir.join("run.ckpt.safetensors");
    let io = FitIo {
        checkpoint: Some(ckpt.clone()),
        resume: true,
        stop_after: Some(2),
        progress: false,
    };
    let first = fit(tiny_net(), &train, Some(&val), &cfg, &io).unwrap();
    assert_eq!(first.progress.epochs_done, 2);
    let resumed = fit(
        tiny_net(),
        &train,
        Some(&val),
        &cfg,
        &FitIo {
            stop_after: None,
            ..io.clone()
        },
    )
    .unwrap();
    assert_eq!(resumed.progress.epochs_done, 4);
    assert_eq!(resumed.last, full.last, "weights differ after resuming");
    assert_eq!(resumed.best, full.best);
    let losses = |o: &fusionseg::train::fit::FitOutcome| -> Vec<f64> {
        o.progress.history.iter().map(|r| r.train_loss).collect()
    };
    assert_eq!(losses(&resumed), losses(&full));
    // A different configuration refuses the checkpoint.
    let mut other = cfg.clone();
    other.seed = 6;
    let e = fit(tiny_net(), &train, Some(&val), &other, &io)
        .unwrap_err()
        .to_string();
    assert!(e.contains("different configuration"), "{e}");
    std::fs::remove_dir_all(dir).ok();
}

/// 5×5 stride-2 conv → BN → LeakyReLU → 5×5 stride-2 transposed conv (the FCAE's layers), on
/// inputs large enough for several weight-gradient tiles per image.
fn strided_net() -> Graph {
    let mut g = Graph::new();
    let x = g.input("x", 2);
    let c = g.push(
        "enc.conv",
        Op::Conv2d(Conv2d {
            weight: Tensor::random([8, 2, 5, 5], 3, -0.2, 0.2),
            bias: None,
            stride: 2,
            padding: 2,
            groups: 1,
            activation: Activation::None,
            dilation: 1,
        }),
        vec![x],
    );
    let b = g.push("enc.bn", Op::BatchNorm(BatchNorm::identity(8)), vec![c]);
    let a = g.push(
        "enc.act",
        Op::Activation(Activation::LeakyRelu(0.2)),
        vec![b],
    );
    let d = g.push(
        "dec.deconv",
        Op::ConvTranspose2d(ConvTranspose2d {
            weight: Tensor::random([8, 1, 5, 5], 4, -0.2, 0.2),
            bias: Some(vec![0.0]),
            stride: 2,
            padding: 2,
            output_padding: 1,
            activation: Activation::None,
        }),
        vec![a],
    );
    g.output(d);
    g
}

/// The same run in rayon pools of 1 and 3 threads ends with bit-identical weights and losses:
/// every parallel reduction has a fixed order.
#[test]
fn training_does_not_depend_on_thread_count() {
    let samples = (0..8)
        .map(|i| Sample {
            inputs: vec![Tensor::random([1, 2, 42, 38], 40 + i, 0.0, 1.0)],
            target: {
                let mut m = Tensor::random([1, 1, 42, 38], 60 + i, 0.0, 1.0);
                m.data_mut()
                    .iter_mut()
                    .for_each(|v| *v = (*v > 0.7) as u8 as f32);
                m
            },
            group: i as usize,
        })
        .collect();
    let data = Dataset::new("strided", samples, true).unwrap();
    let mut cfg = config(2);
    cfg.max_norm = None;
    let run = |threads: usize| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap()
            .install(|| fit(strided_net(), &data, None, &cfg, &FitIo::default()).unwrap())
    };
    let (one, three) = (run(1), run(3));
    assert_eq!(
        one.last, three.last,
        "weights differ between 1 and 3 threads"
    );
    let losses = |o: &fusionseg::train::fit::FitOutcome| -> Vec<f64> {
        o.progress.history.iter().map(|r| r.train_loss).collect()
    };
    assert_eq!(losses(&one), losses(&three));
}

#[test]
fn bad_inputs_are_clear_errors() {
    let data = toy_data(4, 3);
    let mut cfg = config(1);
    cfg.frozen = vec!["nothing".into()];
    let e = fit(tiny_net(), &data, None, &cfg, &FitIo::default())
        .unwrap_err()
        .to_string();
    assert!(e.contains("'nothing'"), "{e}");
    let mut cfg = config(1);
    cfg.max_norm = Some(("missing".into(), 4.0));
    let e = fit(tiny_net(), &data, None, &cfg, &FitIo::default())
        .unwrap_err()
        .to_string();
    assert!(e.contains("'missing'"), "{e}");
    // Three-channel images for a two-channel network.
    let s = Sample {
        inputs: vec![Tensor::zeros([1, 3, 12, 10])],
        target: Tensor::zeros([1, 1, 12, 10]),
        group: 0,
    };
    let d3 = Dataset::new("rgb", vec![s], true).unwrap();
    let e = fit(tiny_net(), &d3, None, &config(1), &FitIo::default())
        .unwrap_err()
        .to_string();
    assert!(e.contains("does not fit the model"), "{e}");
}
