//! The DCGAN of seed 000 §III.B, Fig. 2(b) ([17], Radford et al.), customised so that ToolNet-C's
//! feature extractor 𝔽 *is* the first four layers of the discriminator.
//!
//! **Discriminator** `D` (input `rgb`, 3 channels in [0, 255]): exactly ToolNet-C's `rgb`,
//! `scale` and `extractor.{0..3}.{conv,bn,act}` nodes (same names, shapes and parameter names,
//! so [`crate::train::fcae::transfer`] moves 𝔽 into ToolNet-C as it does from the FCAE), then
//! `head.conv`: one conv whose kernel covers the whole last feature map (valid padding, with
//! bias) → `[n, 1, 1, 1]`, the logit of D(I) (DCGAN's last 4×4 conv, sized to the frame). The
//! sigmoid is left to the loss (binary cross-entropy with logits is eq. (1)'s log terms).
//!
//! **Generator** `G` (input `z`, `[n, z_dim, 1, 1]`): `generator.0.deconv`, a transposed conv
//! whose kernel is the size of 𝔽's last map (the projection of z), then
//! `generator.{1..4}.deconv` (5×5, stride 2, padding 2, output padding 1), the widths mirroring
//! the extractor's down to 3 channels; BatchNorm `generator.{i}.bn` and ReLU `generator.{i}.act`
//! after all but the last, which carries a bias; `generator.resize` (bilinear, to the frame size,
//! absorbing the rounding of sizes that are not multiples of 16), `generator.tanh`, and
//! `generator.to_rgb` (`127.5·(x + 1)`), so generated images are in D's input range [0, 255].
//!
//! Initialisation as [17]: transposed-conv weights `N(0, 0.02)`, BatchNorm γ = 1, β = 0; the
//! head `N(0, 1/fan_in)` so that the first logits are of order one whatever the frame size.

use crate::error::{Error, Result};
use crate::nn::graph::{
    Activation, BatchNorm, Conv2d, ConvTranspose2d, Graph, NodeId, Op, ResizeMode, SizeRef,
};
use crate::tensor::Tensor;
use rand::rngs::StdRng;
use rand::SeedableRng;
use rand_distr::{Distribution, Normal};

/// Module prefix of the generator's nodes.
pub const GENERATOR: &str = "generator";
/// Module prefix of the discriminator's head.
pub const HEAD: &str = "head";
/// Length of the noise vector z ([17]: 100).
pub const DEFAULT_Z_DIM: usize = 100;
/// Standard deviation of [17]'s weight initialisation.
const INIT_STD: f64 = 0.02;

/// Size of 𝔽's last feature map for an `h×w` frame: every 5×5 stride-2 conv with padding 2
/// maps a side `s` to `⌈s/2⌉`.
pub fn feature_size(layers: usize, h: usize, w: usize) -> (usize, usize) {
    (0..layers).fold((h, w), |(h, w), _| (h.div_ceil(2), w.div_ceil(2)))
}

/// The extractor widths of a ToolNet-C graph (out channels of its `extractor.*` convs).
fn extractor_widths(toolnet: &Graph) -> Vec<usize> {
    toolnet
        .nodes
        .iter()
        .filter(|n| n.name.starts_with("extractor."))
        .filter_map(|n| match &n.op {
            Op::Conv2d(c) => Some(c.out_channels()),
            _ => None,
        })
        .collect()
}

fn normal(shape: [usize; 4], std: f64, rng: &mut StdRng) -> Tensor {
    let dist = Normal::new(0.0f64, std).expect("positive std");
    let data = (0..shape.iter().product::<usize>())
        .map(|_| dist.sample(rng) as f32)
        .collect();
    Tensor::new(shape, data).expect("sized by shape")
}

fn identity_bn(ch: usize) -> Op {
    Op::BatchNorm(BatchNorm::identity(ch))
}

/// The discriminator for `h×w` frames around the input, `scale` and `extractor.*` nodes of a
/// ToolNet-C graph (copied with their parameters).
pub fn discriminator(toolnet: &Graph, h: usize, w: usize, seed: u64) -> Result<Graph> {
    let keep: Vec<NodeId> = (0..toolnet.nodes.len())
        .take_while(|&i| {
            let n = &toolnet.nodes[i];
            matches!(n.op, Op::Input { .. })
                || n.name == "scale"
                || n.name.starts_with("extractor.")
        })
        .collect();
    let widths = extractor_widths(toolnet);
    let last = *widths.last().ok_or_else(|| {
        Error::Invalid("DCGAN: the graph does not start with ToolNet-C's extractor".into())
    })?;
    if toolnet.inputs.len() != 1 || keep.len() < 2 {
        return Err(Error::Invalid(
            "DCGAN: the graph does not start with ToolNet-C's input and extractor nodes".into(),
        ));
    }
    let mut g = Graph::new();
    for &i in &keep {
        let n = &toolnet.nodes[i];
        if matches!(n.op, Op::Input { .. }) {
            g.inputs.push(i);
        }
        g.nodes.push(n.clone());
    }
    let (fh, fw) = feature_size(widths.len(), h, w);
    let fan = (last * fh * fw) as f64;
    let mut rng = StdRng::seed_from_u64(seed);
    let head = g.push(
        &format!("{HEAD}.conv"),
        Op::Conv2d(Conv2d {
            weight: normal([1, last, fh, fw], (1.0 / fan).sqrt(), &mut rng),
            bias: Some(vec![0.0]),
            stride: 1,
            padding: 0,
            groups: 1,
            activation: Activation::None,
            dilation: 1,
        }),
        vec![keep.len() - 1],
    );
    g.output(head);
    g.infer_shapes(&[[1, 3, h, w]])
        .map_err(|e| Error::Shape(format!("DCGAN discriminator for {w}×{h} frames: {e}")))?;
    Ok(g)
}

/// The generator of `h×w` frames from `z_dim`-long noise, widths mirroring `widths` (the
/// extractor's).
pub fn generator(widths: &[usize], z_dim: usize, h: usize, w: usize, seed: u64) -> Result<Graph> {
    if widths.is_empty() || widths.contains(&0) || z_dim == 0 || h == 0 || w == 0 {
        return Err(Error::Invalid(format!(
            "DCGAN generator: widths {widths:?}, z length {z_dim} and frame {w}×{h} must all be non-zero"
        )));
    }
    let (fh, fw) = feature_size(widths.len(), h, w);
    let mut rng = StdRng::seed_from_u64(seed ^ 0x6A09_E667_F3BC_C908);
    let mut g = Graph::new();
    let mut x = g.input("z", z_dim);
    let count = widths.len();
    // Channels after each deconv: the extractor's widths reversed, then RGB.
    let mut chans: Vec<usize> = widths.iter().rev().copied().collect();
    chans.push(3);
    let mut ic = z_dim;
    for (step, &oc) in chans.iter().enumerate() {
        let last = step == count;
        let (kh, kw, stride, padding, output_padding) = if step == 0 {
            (fh, fw, 1, 0, 0)
        } else {
            (5, 5, 2, 2, 1)
        };
        let p = format!("{GENERATOR}.{step}");
        x = g.push(
            &format!("{p}.deconv"),
            Op::ConvTranspose2d(ConvTranspose2d {
                weight: normal([ic, oc, kh, kw], INIT_STD, &mut rng),
                bias: last.then(|| vec![0.0; oc]),
                stride,
                padding,
                output_padding,
                activation: Activation::None,
            }),
            vec![x],
        );
        if !last {
            x = g.push(&format!("{p}.bn"), identity_bn(oc), vec![x]);
            x = g.push(
                &format!("{p}.act"),
                Op::Activation(Activation::Relu),
                vec![x],
            );
        }
        ic = oc;
    }
    let x = g.push(
        &format!("{GENERATOR}.resize"),
        Op::Resize {
            mode: ResizeMode::Bilinear,
            size: SizeRef::Fixed(h, w),
        },
        vec![x],
    );
    let x = g.push(
        &format!("{GENERATOR}.tanh"),
        Op::Activation(Activation::Tanh),
        vec![x],
    );
    let out = g.push(
        &format!("{GENERATOR}.to_rgb"),
        Op::Affine {
            scale: 127.5,
            shift: 127.5,
        },
        vec![x],
    );
    g.output(out);
    g.infer_shapes(&[[1, z_dim, 1, 1]])?;
    Ok(g)
}

/// Both networks in one graph (the discriminator's nodes, then the generator's; two inputs
/// `rgb`, `z` and outputs D's logit, G's image): the form weight files and checkpoints store,
/// so the existing loaders, `transfer` and checkpoint code apply unchanged. The node names of
/// the two never collide (`generator.*` against `scale`, `extractor.*`, `head.*`).
pub fn combine(disc: &Graph, gen: &Graph) -> Result<Graph> {
    if let Some(n) = gen
        .nodes
        .iter()
        .find(|n| disc.nodes.iter().any(|d| d.name == n.name))
    {
        return Err(Error::Invalid(format!(
            "DCGAN: node name '{}' in both networks",
            n.name
        )));
    }
    let mut g = disc.clone();
    let off = g.nodes.len();
    for n in &gen.nodes {
        let mut n = n.clone();
        n.inputs.iter_mut().for_each(|i| *i += off);
        if let Op::Resize {
            size: SizeRef::Like(id),
            ..
        } = &mut n.op
        {
            *id += off;
        }
        g.nodes.push(n);
    }
    g.inputs.extend(gen.inputs.iter().map(|&i| i + off));
    g.outputs.extend(gen.outputs.iter().map(|&i| i + off));
    Ok(g)
}

/// Copies every parameterised node of `from` whose name `to` also has into `to` (the way back
/// from [`combine`]'s form); errors name a node whose shape differs.
pub fn copy_matching(from: &Graph, to: &mut Graph) -> Result<()> {
    for node in to.nodes.iter_mut() {
        let Some(src) = from.nodes.iter().find(|n| n.name == node.name) else {
            continue;
        };
        if src.op.kind() != node.op.kind() {
            return Err(Error::Shape(format!(
                "DCGAN: node '{}' is a {} in one network and a {} in the other",
                node.name,
                src.op.kind(),
                node.op.kind()
            )));
        }
        let sizes = |op: &Op| op.slots().iter().map(|s| s.data.len()).collect::<Vec<_>>();
        if sizes(&src.op) != sizes(&node.op) {
            return Err(Error::Shape(format!(
                "DCGAN: node '{}' has parameters of other sizes",
                node.name
            )));
        }
        node.op = src.op.clone();
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::models::{ModelConfig, ModelKind};

    fn toolnet(seed: u64) -> Graph {
        ModelKind::ToolNetC
            .build(&ModelConfig {
                widths: Some(vec![4, 6, 8, 10]),
                seed,
            })
            .unwrap()
    }

    #[test]
    fn generator_makes_frames_in_rgb_range_and_discriminator_one_logit() {
        let (h, w) = (30, 38);
        let g = generator(&[4, 6, 8, 10], 7, h, w, 3).unwrap();
        let s = g.infer_shapes(&[[2, 7, 1, 1]]).unwrap();
        assert_eq!(s[g.outputs[0]], [2, 3, h, w]);
        let d = discriminator(&toolnet(1), h, w, 4).unwrap();
        let s = d.infer_shapes(&[[2, 3, h, w]]).unwrap();
        assert_eq!(s[d.outputs[0]], [2, 1, 1, 1]);
        assert_eq!(feature_size(4, h, w), (2, 3));
        let mut g = g;
        let z = Tensor::random([2, 7, 1, 1], 5, -1.0, 1.0);
        let y = crate::train::forward(&mut g, &[&z], &crate::train::ForwardOptions::eval())
            .unwrap()
            .outputs(&g)
            .remove(0);
        assert!(y.data().iter().all(|v| (0.0..=255.0).contains(v)));
    }

    #[test]
    fn extractor_moves_into_toolnet_c_through_the_combined_form() {
        let t = toolnet(1);
        let d = discriminator(&t, 30, 38, 4).unwrap();
        let g = generator(&[4, 6, 8, 10], 7, 30, 38, 3).unwrap();
        let both = combine(&d, &g).unwrap();
        assert_eq!(both.inputs.len(), 2);
        assert_eq!(both.outputs.len(), 2);
        let mut t2 = toolnet(9);
        let copied = crate::train::fcae::transfer(&both, &mut t2, "extractor").unwrap();
        assert_eq!(copied, 8);
        let conv = |g: &Graph| {
            g.nodes
                .iter()
                .find(|n| n.name == "extractor.2.conv")
                .unwrap()
                .op
                .clone()
        };
        assert_eq!(conv(&t), conv(&t2));
        let mut g2 = generator(&[4, 6, 8, 10], 7, 30, 38, 99).unwrap();
        assert_ne!(g2.nodes[1].op, g.nodes[1].op);
        copy_matching(&both, &mut g2).unwrap();
        assert_eq!(g2.nodes, g.nodes);
    }
}
