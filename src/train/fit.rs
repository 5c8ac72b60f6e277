//! The training loop shared by the FCAE, the segmentor and the WNet family: seeded shuffling
//! and augmentation, mini-batches, loss, backward, optimiser step, max-norm, per-epoch
//! validation with best-checkpoint selection, resumable checkpoints, progress bar and loss
//! curves.

use super::augment::AugmentConfig;
use super::autograd::{backward, forward, ForwardOptions};
use super::checkpoint::{self, Progress};
use super::curves::CurveRow;
use super::data::Dataset;
use super::loss;
use super::optim::{apply_max_norm, MultiStepLr, Optimizer, OptimizerKind};
use super::params::nodes_under;
use crate::backend::cpu::ops;
use crate::error::{Error, Result};
use crate::nn::graph::{Graph, ResizeMode};
use crate::tensor::Tensor;
use rand::seq::SliceRandom;
use rand::SeedableRng;
use std::path::PathBuf;
use std::time::Instant;

/// What the network's first output is compared with.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub enum Objective {
    /// Seed 000 eq. (3): squared L2 between the 2-class softmax output `S` and the one-hot
    /// ground truth `G` (mask resized by nearest neighbour to the output size). Validation
    /// scores 2-class mean IoU with the foreground thresholded at `threshold`.
    SoftmaxL2 { threshold: f32 },
    /// Seed 000 eq. (2): squared L2 between the output and the target image mapped by
    /// `scale·x + shift` (the graph's own input normalisation). Validation score: −loss.
    Reconstruction { scale: f32, shift: f32 },
    /// Seed 001: binary cross-entropy with logits against the mask. Validation scores the
    /// mean foreground IoU (eq. (5.1)) with `σ(logit) > threshold`.
    BceLogits { threshold: f32 },
}

/// Everything that defines a run (stored in checkpoints and checked on resume).
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct FitConfig {
    /// Task label (`fcae`, `segmentor`, `wnet:wnet-s`).
    pub task: String,
    /// Epochs in total.
    pub epochs: usize,
    /// Samples per step (1 = stochastic gradient descent, seed 000's segmentor).
    pub batch_size: usize,
    /// Learning-rate schedule.
    pub schedule: MultiStepLr,
    /// Optimiser.
    pub optimizer: OptimizerKind,
    /// Augmentation (`AugmentConfig::none()` to disable).
    pub augment: AugmentConfig,
    /// Loss and validation metric.
    pub objective: Objective,
    /// Module-path prefixes whose nodes are frozen (e.g. `extractor` while 𝕊 trains).
    pub frozen: Vec<String>,
    /// Max-norm constraint `(conv node name, c)` applied after every step (seed 000: the
    /// segmentor's last conv, c = 4).
    pub max_norm: Option<(String, f32)>,
    /// Seed of shuffling, augmentation and dropout.
    pub seed: u64,
    /// Loss weight of each graph output, in output order; outputs past the end weigh 1
    /// (SA-Gate's and WNet-S2L's main and auxiliary outputs: `[1, 0.2]`).
    #[serde(default)]
    pub output_weights: Vec<f32>,
    /// Loss of each graph output, in output order; outputs past the end use the
    /// [`Objective`] (GMNet's semantic output: the Lovász hinge, its binary output: the
    /// objective's BCE with logits).
    #[serde(default)]
    pub output_losses: Vec<OutputLoss>,
}

/// Which loss a graph output is trained with.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum OutputLoss {
    /// The run's [`Objective`].
    Objective,
    /// Binary Lovász hinge on the output's logits against the mask, per image
    /// ([`loss::lovasz_hinge`]; seed 001 §4.1.4, GMNet's semantic loss).
    LovaszHinge,
}

/// Where a run reads and writes, and how it reports.
#[derive(Clone, Debug, Default)]
pub struct FitIo {
    /// Checkpoint written after every epoch (and read when `resume`).
    pub checkpoint: Option<PathBuf>,
    /// Continue from `checkpoint` if it exists.
    pub resume: bool,
    /// Stop after this many epochs in this invocation (the checkpoint allows continuing).
    pub stop_after: Option<usize>,
    /// Show an indicatif progress bar.
    pub progress: bool,
}

/// Result of a run.
#[derive(Clone, Debug)]
pub struct FitOutcome {
    /// The graph after the last epoch.
    pub last: Graph,
    /// The graph of the best validation epoch (the last one without validation).
    pub best: Graph,
    /// Progress record (history, best score and epoch).
    pub progress: Progress,
}

/// Validation loss and score of `graph` on `data` (eval mode).
pub fn evaluate(
    graph: &mut Graph,
    data: &Dataset,
    objective: &Objective,
    batch: usize,
) -> Result<(f64, f64)> {
    let out = *graph
        .outputs
        .first()
        .ok_or_else(|| Error::Invalid("graph has no output".into()))?;
    let (mut loss_sum, mut score_sum, mut count) = (0.0f64, 0.0f64, 0usize);
    let idx: Vec<usize> = (0..data.len()).collect();
    for chunk in idx.chunks(batch.max(1)) {
        let (inputs, target) = data.batch(chunk, None);
        let refs: Vec<&Tensor> = inputs.iter().collect();
        let tape = forward(graph, &refs, &ForwardOptions::eval())?;
        let y = &tape.values[out];
        let (l, _) = objective_loss(objective, y, &target)?;
        loss_sum += l as f64 * chunk.len() as f64;
        score_sum += objective_score(objective, y, &target, l)? * chunk.len() as f64;
        count += chunk.len();
    }
    Ok((loss_sum / count as f64, score_sum / count as f64))
}

/// Loss and gradient of the objective.
fn objective_loss(objective: &Objective, y: &Tensor, target: &Tensor) -> Result<(f32, Tensor)> {
    match *objective {
        Objective::SoftmaxL2 { .. } => loss::l2(y, &one_hot_at(target, y)?),
        Objective::Reconstruction { scale, shift } => {
            loss::l2(y, &super::layers::affine(target, scale, shift))
        }
        Objective::BceLogits { .. } => loss::bce_with_logits(y, target),
    }
}

/// Two-channel one-hot (background, foreground) of a binary mask resized to `like`'s size.
fn one_hot_at(mask: &Tensor, like: &Tensor) -> Result<Tensor> {
    if like.c() != 2 || mask.c() != 1 {
        return Err(Error::Shape(format!(
            "softmax L2 expects a 2-channel output and a 1-channel mask, got {:?} and {:?}",
            like.shape(),
            mask.shape()
        )));
    }
    let m = ops::resize(mask, ResizeMode::Nearest, like.h(), like.w())?;
    let [n, _, h, w] = like.shape();
    let mut out = Vec::with_capacity(like.len());
    for b in 0..n {
        let p = m.plane(b, 0);
        out.extend(p.iter().map(|&v| 1.0 - (v > 0.5) as u8 as f32));
        out.extend(p.iter().map(|&v| (v > 0.5) as u8 as f32));
    }
    let _ = (h, w);
    Tensor::new(like.shape(), out)
}

/// Mean per-image score of a batch.
fn objective_score(objective: &Objective, y: &Tensor, target: &Tensor, loss: f32) -> Result<f64> {
    Ok(match *objective {
        Objective::Reconstruction { .. } => -(loss as f64),
        Objective::SoftmaxL2 { threshold } => {
            let m = ops::resize(target, ResizeMode::Nearest, y.h(), y.w())?;
            let n = y.n();
            (0..n)
                .map(|b| {
                    let pred: Vec<bool> = y.plane(b, 1).iter().map(|&v| v > threshold).collect();
                    let gt: Vec<bool> = m.plane(b, 0).iter().map(|&v| v > 0.5).collect();
                    let fg = iou(&pred, &gt);
                    let inv = |v: &[bool]| v.iter().map(|x| !x).collect::<Vec<_>>();
                    let bg = iou(&inv(&pred), &inv(&gt));
                    (fg + bg) / 2.0
                })
                .sum::<f64>()
                / n as f64
        }
        Objective::BceLogits { threshold } => {
            let logit_thr = (threshold / (1.0 - threshold)).ln();
            let n = y.n();
            (0..n)
                .map(|b| {
                    let pred: Vec<bool> = y.plane(b, 0).iter().map(|&v| v > logit_thr).collect();
                    let gt: Vec<bool> = target.plane(b, 0).iter().map(|&v| v > 0.5).collect();
                    iou(&pred, &gt)
                })
                .sum::<f64>()
                / n as f64
        }
    })
}

/// `|A∩B| / |A∪B|`, 1 when both are empty.
fn iou(a: &[bool], b: &[bool]) -> f64 {
    let (mut i, mut u) = (0usize, 0usize);
    for (&x, &y) in a.iter().zip(b) {
        i += (x && y) as usize;
        u += (x || y) as usize;
    }
    if u == 0 {
        1.0
    } else {
        i as f64 / u as f64
    }
}

/// Per-epoch seed of shuffling, augmentation and dropout.
fn epoch_seed(seed: u64, epoch: usize) -> u64 {
    seed ^ (epoch as u64 + 1).wrapping_mul(0xD1B5_4A32_D192_ED03)
}

/// Trains `graph` on `train`, validating on `val` after every epoch. The training loss is the
/// sum of the objective over all of the graph's outputs; validation scores the first.
pub fn fit(
    graph: Graph,
    train: &Dataset,
    val: Option<&Dataset>,
    cfg: &FitConfig,
    io: &FitIo,
) -> Result<FitOutcome> {
    if train.is_empty() || cfg.batch_size == 0 || cfg.epochs == 0 {
        return Err(Error::Invalid(format!(
            "{}: need samples ({}), batch size ≥ 1 ({}) and epochs ≥ 1 ({})",
            cfg.task,
            train.len(),
            cfg.batch_size,
            cfg.epochs
        )));
    }
    super::heap::keep_freed_buffers();
    let mut graph = graph;
    let shapes: Vec<_> = train.input_shapes();
    graph.infer_shapes(&shapes).map_err(|e| {
        Error::Shape(format!(
            "{}: data set '{}' does not fit the model: {e}",
            cfg.task, train.name
        ))
    })?;
    if graph.outputs.is_empty() {
        return Err(Error::Invalid("graph has no output".into()));
    }
    let mut frozen = vec![false; graph.nodes.len()];
    for prefix in &cfg.frozen {
        let ids = nodes_under(&graph, prefix);
        if ids.is_empty() {
            return Err(Error::Invalid(format!(
                "{}: no node under '{prefix}' to freeze",
                cfg.task
            )));
        }
        ids.into_iter().for_each(|i| frozen[i] = true);
    }
    let max_norm = match &cfg.max_norm {
        Some((name, c)) => Some((
            graph
                .nodes
                .iter()
                .position(|n| &n.name == name)
                .ok_or_else(|| {
                    Error::Invalid(format!(
                        "{}: max-norm node '{name}' not in the model",
                        cfg.task
                    ))
                })?,
            *c,
        )),
        None => None,
    };
    let config_json = serde_json::to_value(cfg).map_err(|e| Error::Invalid(e.to_string()))?;
    let mut opt = Optimizer::new(cfg.optimizer);
    let mut progress = Progress {
        task: cfg.task.clone(),
        epochs_done: 0,
        best_score: f64::NEG_INFINITY,
        best_epoch: 0,
        history: Vec::new(),
        config: config_json.clone(),
    };
    let mut best = graph.clone();
    if let (Some(path), true) = (&io.checkpoint, io.resume) {
        if path.exists() {
            progress = checkpoint::load_checkpoint(path, &mut graph, &mut opt)?;
            let stored: Option<FitConfig> = serde_json::from_value(progress.config.clone()).ok();
            if stored.as_ref() != Some(cfg) {
                return Err(Error::format(
                    path,
                    format!(
                        "checkpoint was written by a different configuration:\n  checkpoint: {}\n  this run:   {config_json}",
                        progress.config
                    ),
                ));
            }
            best = graph.clone();
            if progress.best_epoch > 0 {
                checkpoint::load_best(path, &mut best)?;
            }
        }
    }
    let steps_per_epoch = train.len().div_ceil(cfg.batch_size);
    let remaining = cfg.epochs.saturating_sub(progress.epochs_done);
    let this_run = io.stop_after.map_or(remaining, |s| s.min(remaining));
    let bar = if io.progress {
        indicatif::ProgressBar::new((this_run * steps_per_epoch) as u64)
    } else {
        indicatif::ProgressBar::hidden()
    };
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "{prefix} [{elapsed_precise}] {bar:30} {pos}/{len} steps  {msg}",
        )
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    bar.set_prefix(cfg.task.clone());
    for epoch in progress.epochs_done..progress.epochs_done + this_run {
        let started = Instant::now();
        let lr = cfg.schedule.lr(epoch);
        let mut rng = rand::rngs::StdRng::seed_from_u64(epoch_seed(cfg.seed, epoch));
        let mut order: Vec<usize> = (0..train.len()).collect();
        order.shuffle(&mut rng);
        let mut loss_sum = 0.0f64;
        for (step, idx) in order.chunks(cfg.batch_size).enumerate() {
            let (inputs, target) = train.batch(idx, Some((&cfg.augment, &mut rng)));
            let refs: Vec<&Tensor> = inputs.iter().collect();
            let opts = ForwardOptions {
                training: true,
                frozen: frozen.clone(),
                seed: epoch_seed(cfg.seed, epoch) ^ (step as u64 + 1).wrapping_mul(0x9E37_79B9),
                input_grads: false,
            };
            let tape = forward(&mut graph, &refs, &opts)?;
            // Every output is compared with the target (one for most models; ToolNet-H's
            // training form adds its side outputs: the multi-scale loss) and the losses add.
            let mut l = 0.0f32;
            let mut seeds = Vec::with_capacity(graph.outputs.len());
            for (k, &o) in graph.outputs.iter().enumerate() {
                let y = &tape.values[o];
                let (lo, mut dy) = match cfg.output_losses.get(k) {
                    None | Some(OutputLoss::Objective) => {
                        objective_loss(&cfg.objective, y, &target)?
                    }
                    Some(OutputLoss::LovaszHinge) => loss::lovasz_hinge(y, &target)?,
                };
                let weight = cfg.output_weights.get(k).copied().unwrap_or(1.0);
                if weight != 1.0 {
                    dy.data_mut().iter_mut().for_each(|g| *g *= weight);
                }
                l += weight * lo;
                seeds.push((o, dy));
            }
            if !l.is_finite() {
                return Err(Error::Invalid(format!(
                    "{}: loss became {l} at epoch {}, step {step}; lower the learning rate",
                    cfg.task,
                    epoch + 1
                )));
            }
            let grads = backward(&graph, &tape, &seeds)?;
            opt.update(&mut graph, &grads.params, lr)?;
            if let Some((id, c)) = max_norm {
                apply_max_norm(&mut graph, id, c)?;
            }
            loss_sum += l as f64 * idx.len() as f64;
            bar.inc(1);
            bar.set_message(format!("epoch {}/{} loss {l:.4}", epoch + 1, cfg.epochs));
        }
        let train_loss = loss_sum / train.len() as f64;
        let (val_loss, score) = match val {
            Some(v) if !v.is_empty() => {
                evaluate(&mut graph, v, &cfg.objective, cfg.batch_size.max(4))?
            }
            _ => (f64::NAN, -train_loss),
        };
        let val_miou = match cfg.objective {
            Objective::Reconstruction { .. } => f64::NAN,
            _ if val.is_some() => score,
            _ => f64::NAN,
        };
        progress.history.push(CurveRow {
            epoch: epoch + 1,
            lr,
            train_loss,
            val_loss,
            val_miou,
            seconds: started.elapsed().as_secs_f64(),
        });
        progress.epochs_done = epoch + 1;
        if score > progress.best_score {
            progress.best_score = score;
            progress.best_epoch = epoch + 1;
            best = graph.clone();
        }
        if let Some(path) = &io.checkpoint {
            checkpoint::save_checkpoint(path, &graph, &best, &opt, &progress)?;
        }
    }
    bar.finish_and_clear();
    Ok(FitOutcome {
        last: graph,
        best,
        progress,
    })
}
