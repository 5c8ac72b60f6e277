//! DCGAN feature learning (seed 000 §III.B, eq. (1), §VI.C): the generator `G` and the
//! discriminator `D` (whose first four layers are ToolNet-C's extractor 𝔽,
//! [`crate::nn::models::dcgan`]) trained against each other on unlabelled frames.
//!
//! eq. (1), `min_G max_D E_I[log D(I)] + E_z[log(1 − D(G(z)))]`, alternating per mini-batch as
//! [17] does:
//! * **D step**: ascend eq. (1), i.e. minimise the binary cross-entropy of D's logit against 1
//!   on a batch of real frames plus against 0 on a batch of generated ones (`G` fixed);
//! * **G step**: the *non-saturating* form of eq. (1)'s generator term (Goodfellow et al.'s
//!   recommendation, used by [17]): minimise `−log D(G(z))` rather than `log(1 − D(G(z)))`,
//!   which has the same fixed point and does not vanish while D wins.
//!
//! Both with Adam(β₁ 0.5, β₂ 0.99) at α (seed: 0.0005), batch 16, random flip/scale/rotation
//! of the real frames, `z ~ N(0, I)`. BatchNorm runs on batch statistics in both steps; D's
//! running statistics are updated by the real batches only (the passes over generated images
//! restore them), since they are what the frozen 𝔽 uses inside ToolNet-C later.

use super::augment::AugmentConfig;
use super::autograd::{backward, forward, ForwardOptions, Tape};
use super::data::Dataset;
use super::fit::FitIo;
use super::loss::bce_with_logits;
use super::optim::{Optimizer, OptimizerKind};
use super::params::Gradients;
use crate::error::{Error, Result};
use crate::nn::graph::{Graph, Op};
use crate::tensor::Tensor;
use rand::rngs::StdRng;
use rand::seq::SliceRandom;
use rand::SeedableRng;
use rand_distr::{Distribution, StandardNormal};
use std::path::PathBuf;
use std::time::Instant;

/// Everything that defines a DCGAN run (stored in checkpoints and checked on resume).
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct DcganConfig {
    /// Epochs in total (seed: 8).
    pub epochs: usize,
    /// Real frames (and generated ones) per step (seed: 16).
    pub batch_size: usize,
    /// Learning rate of both networks (seed: 0.0005).
    pub lr: f32,
    /// Length of z.
    pub z_dim: usize,
    /// Optimiser of both networks.
    pub optimizer: OptimizerKind,
    /// Augmentation of the real frames.
    pub augment: AugmentConfig,
    /// Seed of shuffling, augmentation and noise.
    pub seed: u64,
}

/// One epoch of a DCGAN run.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct GanRow {
    /// Epoch (1-based).
    pub epoch: usize,
    /// Learning rate.
    pub lr: f32,
    /// Mean discriminator loss (BCE on real + BCE on generated).
    pub d_loss: f64,
    /// Mean generator loss `−log D(G(z))`.
    pub g_loss: f64,
    /// Mean D(I) on the real frames (before the D step).
    pub d_real: f64,
    /// Mean D(G(z)) on the generated frames (before the D step).
    pub d_fake: f64,
    /// Wall-clock seconds of the epoch.
    pub seconds: f64,
}

/// The CSV text of the rows.
pub fn rows_csv(rows: &[GanRow]) -> String {
    let mut s = String::from("epoch,lr,d_loss,g_loss,d_real,d_fake,seconds\n");
    for r in rows {
        s.push_str(&format!(
            "{},{},{:.6},{:.6},{:.6},{:.6},{:.3}\n",
            r.epoch, r.lr, r.d_loss, r.g_loss, r.d_real, r.d_fake, r.seconds
        ));
    }
    s
}

/// State of a run: both networks, their optimisers and the history.
#[derive(Clone, Debug)]
pub struct GanState {
    /// Generator.
    pub gen: Graph,
    /// Discriminator.
    pub disc: Graph,
    /// Generator optimiser.
    pub opt_g: Optimizer,
    /// Discriminator optimiser.
    pub opt_d: Optimizer,
    /// One row per epoch done.
    pub history: Vec<GanRow>,
}

/// Where a run writes besides its checkpoint.
#[derive(Clone, Debug, Default)]
pub struct GanIo {
    /// Checkpoint, resume, stop-after and progress bar, as the other trainers.
    pub fit: FitIo,
    /// Sample-grid prefix: `<prefix>.epochNN.png` after every epoch (none when `None`).
    pub samples: Option<PathBuf>,
}

/// Samples in the per-epoch grid (4 × 4).
pub const GRID: usize = 4;

/// `count` noise vectors `[count, z_dim, 1, 1]` drawn from `N(0, 1)`.
pub fn noise(count: usize, z_dim: usize, rng: &mut StdRng) -> Tensor {
    let data = (0..count * z_dim)
        .map(|_| StandardNormal.sample(rng))
        .collect();
    Tensor::new([count, z_dim, 1, 1], data).expect("sized by shape")
}

type Stats = Vec<(usize, Vec<f32>, Vec<f32>)>;

fn running_stats(g: &Graph) -> Stats {
    g.nodes
        .iter()
        .enumerate()
        .filter_map(|(i, n)| match &n.op {
            Op::BatchNorm(bn) => Some((i, bn.running_mean.clone(), bn.running_var.clone())),
            _ => None,
        })
        .collect()
}

fn restore_stats(g: &mut Graph, stats: Stats) {
    for (i, mean, var) in stats {
        if let Op::BatchNorm(bn) = &mut g.nodes[i].op {
            bn.running_mean = mean;
            bn.running_var = var;
        }
    }
}

fn sigmoid_mean(logits: &Tensor) -> f64 {
    let d = logits.data();
    d.iter()
        .map(|&x| 1.0 / (1.0 + (-(x as f64)).exp()))
        .sum::<f64>()
        / d.len().max(1) as f64
}

fn output_of(g: &Graph, what: &str) -> Result<usize> {
    g.outputs
        .first()
        .copied()
        .ok_or_else(|| Error::Invalid(format!("DCGAN: the {what} has no output")))
}

/// Per-epoch seed of shuffling, augmentation and noise.
fn epoch_seed(seed: u64, epoch: usize) -> u64 {
    seed ^ (epoch as u64 + 1).wrapping_mul(0xA24B_AED4_963E_E407)
}

/// What one step measured: `(d_loss, g_loss, mean D(I), mean D(G(z)))`.
type StepLosses = (f32, f32, f64, f64);

/// One D step and one G step on the real batch `real` with noise `z`.
fn step(st: &mut GanState, real: &Tensor, z: &Tensor, lr: f32, seed: u64) -> Result<StepLosses> {
    let (g_out, d_out) = (
        output_of(&st.gen, "generator")?,
        output_of(&st.disc, "discriminator")?,
    );
    let b = real.n();
    let ones = Tensor::new([b, 1, 1, 1], vec![1.0; b])?;
    let zeros = Tensor::new([b, 1, 1, 1], vec![0.0; b])?;
    let g_tape = forward(&mut st.gen, &[z], &ForwardOptions::train(seed))?;
    let fake = g_tape.values[g_out].clone();

    // D step: eq. (1) ascended, as BCE against 1 (real) and 0 (generated).
    let real_tape = forward(&mut st.disc, &[real], &ForwardOptions::train(seed))?;
    let (l_real, dy) = bce_with_logits(&real_tape.values[d_out], &ones)?;
    let d_real = sigmoid_mean(&real_tape.values[d_out]);
    let mut grads = backward(&st.disc, &real_tape, &[(d_out, dy)])?.params;
    drop(real_tape);
    let kept = running_stats(&st.disc);
    let fake_tape = forward(&mut st.disc, &[&fake], &ForwardOptions::train(seed));
    restore_stats(&mut st.disc, kept);
    let fake_tape = fake_tape?;
    let (l_fake, dy) = bce_with_logits(&fake_tape.values[d_out], &zeros)?;
    let d_fake = sigmoid_mean(&fake_tape.values[d_out]);
    grads.add(&backward(&st.disc, &fake_tape, &[(d_out, dy)])?.params);
    drop(fake_tape);
    st.opt_d.update(&mut st.disc, &grads, lr)?;

    // G step: the non-saturating −log D(G(z)), back through D (as updated) into G.
    let (l_gen, g_grads) = generator_loss(&st.gen, &g_tape, &mut st.disc, seed)?;
    st.opt_g.update(&mut st.gen, &g_grads, lr)?;
    Ok((l_real + l_fake, l_gen, d_real, d_fake))
}

/// The non-saturating generator loss `−log D(G(z))` (mean over the batch) of the recorded
/// generator pass `g_tape`, and its gradients for G's parameters: D runs in training mode on
/// G's images (its running statistics restored afterwards), the gradient of its input is
/// carried back through `g_tape`.
fn generator_loss(
    gen: &Graph,
    g_tape: &Tape,
    disc: &mut Graph,
    seed: u64,
) -> Result<(f32, Gradients)> {
    let (g_out, d_out) = (
        output_of(gen, "generator")?,
        output_of(disc, "discriminator")?,
    );
    let fake = &g_tape.values[g_out];
    let b = fake.n();
    let ones = Tensor::new([b, 1, 1, 1], vec![1.0; b])?;
    let kept = running_stats(disc);
    let opts = ForwardOptions {
        input_grads: true,
        ..ForwardOptions::train(seed)
    };
    let tape = forward(disc, &[fake], &opts);
    restore_stats(disc, kept);
    let tape = tape?;
    let (loss, dy) = bce_with_logits(&tape.values[d_out], &ones)?;
    let dfake = backward(disc, &tape, &[(d_out, dy)])?
        .inputs
        .into_iter()
        .next()
        .flatten()
        .ok_or_else(|| Error::Invalid("DCGAN: no gradient reached D's input".into()))?;
    Ok((loss, backward(gen, g_tape, &[(g_out, dfake)])?.params))
}

/// Writes the `GRID × GRID` samples of the generator (eval mode) for the fixed noise `z` as
/// one PNG.
pub fn write_grid(gen: &mut Graph, z: &Tensor, path: &std::path::Path) -> Result<()> {
    let tape = forward(gen, &[z], &ForwardOptions::eval())?;
    let img = &tape.values[output_of(gen, "generator")?];
    let [n, c, h, w] = img.shape();
    if c != 3 {
        return Err(Error::Shape(format!(
            "DCGAN: generator output {:?} is not RGB",
            img.shape()
        )));
    }
    let cols = GRID.min(n.max(1));
    let rows = n.div_ceil(cols);
    let (gw, gh) = (cols * w, rows * h);
    let mut bytes = vec![0u8; gw * gh * 3];
    for k in 0..n {
        let (ox, oy) = ((k % cols) * w, (k / cols) * h);
        for ch in 0..3 {
            let plane = img.plane(k, ch);
            for y in 0..h {
                for x in 0..w {
                    let v = plane[y * w + x].round().clamp(0.0, 255.0) as u8;
                    bytes[((oy + y) * gw + ox + x) * 3 + ch] = v;
                }
            }
        }
    }
    crate::io::write_png(path, &bytes, gw, gh, image::ExtendedColorType::Rgb8)
}

/// Path of the sample grid after `epoch` (1-based).
pub fn grid_path(prefix: &std::path::Path, epoch: usize) -> PathBuf {
    let mut s = prefix.as_os_str().to_os_string();
    s.push(format!(".epoch{epoch:02}.png"));
    PathBuf::from(s)
}

/// Trains `gen` and `disc` on the real frames of `data` (its inputs; targets unused) from
/// `state` (fresh, or loaded from a checkpoint by the caller). After every epoch the
/// checkpoint is written by `save` and the sample grid drawn.
pub fn train(
    mut st: GanState,
    data: &Dataset,
    cfg: &DcganConfig,
    io: &GanIo,
    save: &dyn Fn(&GanState) -> Result<()>,
) -> Result<GanState> {
    if data.is_empty() || cfg.batch_size == 0 || cfg.epochs == 0 || cfg.z_dim == 0 {
        return Err(Error::Invalid(format!(
            "dcgan: need frames ({}), batch size ≥ 1 ({}), epochs ≥ 1 ({}) and z length ≥ 1 ({})",
            data.len(),
            cfg.batch_size,
            cfg.epochs,
            cfg.z_dim
        )));
    }
    let shapes = data.input_shapes();
    st.disc.infer_shapes(&shapes).map_err(|e| {
        Error::Shape(format!(
            "dcgan: data set '{}' does not fit the discriminator: {e}",
            data.name
        ))
    })?;
    let g_shapes = st.gen.infer_shapes(&[[1, cfg.z_dim, 1, 1]])?;
    let g_out = output_of(&st.gen, "generator")?;
    if g_shapes[g_out][1..] != shapes[0][1..] {
        return Err(Error::Shape(format!(
            "dcgan: the generator makes {:?} images, the frames are {:?}",
            g_shapes[g_out], shapes[0]
        )));
    }
    let grid_z = noise(
        GRID * GRID,
        cfg.z_dim,
        &mut StdRng::seed_from_u64(cfg.seed ^ 0x5DEE_CE66),
    );
    let done = st.history.len();
    let remaining = cfg.epochs.saturating_sub(done);
    let this_run = io.fit.stop_after.map_or(remaining, |s| s.min(remaining));
    let steps_per_epoch = data.len().div_ceil(cfg.batch_size);
    let bar = if io.fit.progress {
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
    bar.set_prefix("dcgan");
    for epoch in done..done + this_run {
        let started = Instant::now();
        let mut rng = StdRng::seed_from_u64(epoch_seed(cfg.seed, epoch));
        let mut order: Vec<usize> = (0..data.len()).collect();
        order.shuffle(&mut rng);
        let mut sums = [0.0f64; 4];
        for (k, idx) in order.chunks(cfg.batch_size).enumerate() {
            let (inputs, _) = data.batch(idx, Some((&cfg.augment, &mut rng)));
            let z = noise(idx.len(), cfg.z_dim, &mut rng);
            let seed = epoch_seed(cfg.seed, epoch) ^ (k as u64 + 1).wrapping_mul(0x9E37_79B9);
            let (ld, lg, dr, df) = step(&mut st, &inputs[0], &z, cfg.lr, seed)?;
            if !(ld.is_finite() && lg.is_finite()) {
                return Err(Error::Invalid(format!(
                    "dcgan: loss became D {ld}, G {lg} at epoch {}, step {k}; lower the learning rate",
                    epoch + 1
                )));
            }
            let b = idx.len() as f64;
            for (s, v) in sums.iter_mut().zip([ld as f64, lg as f64, dr, df]) {
                *s += v * b;
            }
            bar.inc(1);
            bar.set_message(format!(
                "epoch {}/{} D {ld:.3} G {lg:.3} D(I) {dr:.2} D(G(z)) {df:.2}",
                epoch + 1,
                cfg.epochs
            ));
        }
        let n = data.len() as f64;
        st.history.push(GanRow {
            epoch: epoch + 1,
            lr: cfg.lr,
            d_loss: sums[0] / n,
            g_loss: sums[1] / n,
            d_real: sums[2] / n,
            d_fake: sums[3] / n,
            seconds: started.elapsed().as_secs_f64(),
        });
        save(&st)?;
        if let Some(prefix) = &io.samples {
            write_grid(&mut st.gen, &grid_z, &grid_path(prefix, epoch + 1))?;
        }
    }
    bar.finish_and_clear();
    Ok(st)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::models::dcgan;
    use crate::nn::models::{ModelConfig, ModelKind};

    fn tiny() -> (GanState, Dataset) {
        let t = ModelKind::ToolNetC
            .build(&ModelConfig {
                widths: Some(vec![3, 4, 5, 6]),
                seed: 1,
            })
            .unwrap();
        let (h, w) = (17, 22);
        let st = GanState {
            gen: dcgan::generator(&[3, 4, 5, 6], 5, h, w, 2).unwrap(),
            disc: dcgan::discriminator(&t, h, w, 3).unwrap(),
            opt_g: Optimizer::adam(0.5, 0.99),
            opt_d: Optimizer::adam(0.5, 0.99),
            history: vec![],
        };
        let frames = (0..6)
            .map(|i| Tensor::random([1, 3, h, w], 10 + i, 0.0, 255.0))
            .collect();
        (
            st,
            super::super::toolnet::unlabelled("frames", frames).unwrap(),
        )
    }

    fn cfg() -> DcganConfig {
        DcganConfig {
            epochs: 2,
            batch_size: 4,
            lr: 5e-4,
            z_dim: 5,
            optimizer: super::super::toolnet::adam(),
            augment: AugmentConfig::flip_scale_rotate(),
            seed: 7,
        }
    }

    #[test]
    fn a_step_moves_both_networks_and_keeps_real_statistics() {
        let (mut st, data) = tiny();
        let (g0, d0) = (st.gen.clone(), st.disc.clone());
        let (inputs, _) = data.batch(&[0, 1, 2], None);
        let z = noise(3, 5, &mut StdRng::seed_from_u64(1));
        // Running statistics after a plain training pass on the real batch alone.
        let mut only_real = d0.clone();
        forward(&mut only_real, &[&inputs[0]], &ForwardOptions::train(9)).unwrap();
        let (ld, lg, dr, df) = step(&mut st, &inputs[0], &z, 5e-4, 9).unwrap();
        assert!(ld.is_finite() && lg.is_finite() && ld > 0.0 && lg > 0.0);
        assert!((0.0..=1.0).contains(&dr) && (0.0..=1.0).contains(&df));
        assert_ne!(st.gen.nodes[1].op, g0.nodes[1].op);
        let changed = |a: &Graph, b: &Graph, name: &str| {
            let f = |g: &Graph| g.nodes.iter().find(|n| n.name == name).unwrap().op.clone();
            f(a) != f(b)
        };
        assert!(changed(&st.disc, &d0, "extractor.0.conv"));
        assert!(changed(&st.disc, &d0, "head.conv"));
        assert_eq!(running_stats(&st.disc), running_stats(&only_real));
    }

    /// `−log D(G(z))` with G's parameter `(node, slot, i)` moved by `delta` (training mode).
    fn perturbed_loss(st: &GanState, z: &Tensor, at: (usize, usize, usize), delta: f32) -> f64 {
        let (mut gen, mut disc) = (st.gen.clone(), st.disc.clone());
        super::super::params::slots_mut(&mut gen.nodes[at.0].op)[at.1][at.2] += delta;
        let tape = forward(&mut gen, &[z], &ForwardOptions::train(1)).unwrap();
        let fake = tape.values[gen.outputs[0]].clone();
        let d = forward(&mut disc, &[&fake], &ForwardOptions::train(1)).unwrap();
        let logits = &d.values[disc.outputs[0]];
        let ones = Tensor::new(logits.shape(), vec![1.0; logits.len()]).unwrap();
        bce_with_logits(logits, &ones).unwrap().0 as f64
    }

    /// Central differences (step 10⁻³) of `−log D(G(z))` against the analytic gradient of every
    /// sixth value of every G parameter. BatchNorm over a batch of 3 and the (leaky) ReLUs of
    /// both tiny networks make the loss kinked at this scale, so a difference that straddles a
    /// kink is off: 90 % of the values must agree within 10 % + 10⁻³ (a wrong chain rule — a
    /// missing D input gradient, a transposed kernel — fails nearly all of them).
    #[test]
    fn generator_gradient_through_the_discriminator_matches_finite_differences() {
        let (mut st, _) = tiny();
        let z = noise(3, 5, &mut StdRng::seed_from_u64(4));
        let tape = forward(&mut st.gen, &[&z], &ForwardOptions::train(1)).unwrap();
        let (loss, grads) = generator_loss(&st.gen, &tape, &mut st.disc, 1).unwrap();
        assert!((loss as f64 - perturbed_loss(&st, &z, (1, 0, 0), 0.0)).abs() < 1e-6);
        let eps = 1e-3f32;
        let (mut checked, mut agree, mut worst) = (0, 0, String::new());
        for id in 0..st.gen.nodes.len() {
            for (slot, values) in super::super::params::slots(&st.gen.nodes[id].op)
                .iter()
                .enumerate()
            {
                let g = grads
                    .get(id, slot)
                    .expect("generator parameters are trained");
                for i in (0..values.len()).step_by((values.len() / 6).max(1)) {
                    let numeric = (perturbed_loss(&st, &z, (id, slot, i), eps)
                        - perturbed_loss(&st, &z, (id, slot, i), -eps))
                        / (2.0 * eps as f64);
                    let tol = 0.1 * (g[i].abs() as f64).max(numeric.abs()) + 1e-3;
                    if (g[i] as f64 - numeric).abs() <= tol {
                        agree += 1;
                    } else {
                        worst.push_str(&format!(
                            "\n  {}[{slot}][{i}]: analytic {} vs numeric {numeric}",
                            st.gen.nodes[id].name, g[i]
                        ));
                    }
                    checked += 1;
                }
            }
        }
        assert!(checked > 30, "{checked} values checked");
        assert!(
            agree * 10 >= checked * 9,
            "{agree} of {checked} agree:{worst}"
        );
    }

    #[test]
    fn training_writes_grids_and_stops_after() {
        let (st, data) = tiny();
        let dir = std::env::temp_dir().join(format!("fusionseg-dcgan-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let io = GanIo {
            fit: FitIo {
                stop_after: Some(1),
                ..FitIo::default()
            },
            samples: Some(dir.join("s")),
        };
        let saves = std::cell::Cell::new(0);
        let st = train(st, &data, &cfg(), &io, &|_| {
            saves.set(saves.get() + 1);
            Ok(())
        })
        .unwrap();
        assert_eq!(st.history.len(), 1);
        assert_eq!(saves.get(), 1);
        let png = image::open(grid_path(&dir.join("s"), 1)).unwrap();
        assert_eq!((png.width(), png.height()), (4 * 22, 4 * 17));
        assert_eq!(rows_csv(&st.history).lines().count(), 2);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
