//! The fully convolutional auto-encoder of seed 000 Fig. 2(c), eq. (2): ToolNet-C's feature
//! extractor 𝔽 as the encoder, a transposed-conv decoder mirroring it, trained to reconstruct
//! unlabelled frames; 𝔽's weights are then moved into ToolNet-C and frozen.
//!
//! Graph: `rgb` → `scale` → `extractor.{0..3}.{conv,bn,act}` (exactly ToolNet-C's nodes) →
//! `decoder.{0..3}.deconv` (5×5, stride 2, padding 2, output padding 1; widths mirror the
//! extractor's, the last one to 3 channels) with `decoder.{i}.bn` + ReLU `decoder.{i}.act`
//! after all but the last → `decoder.resize` (bilinear, to the input size, which absorbs the
//! rounding of odd sizes). The output is compared with the input mapped to [−1, 1].

use crate::error::{Error, Result};
use crate::nn::graph::{
    Activation, BatchNorm, ConvTranspose2d, Graph, NodeId, Op, ResizeMode, SizeRef,
};
use crate::tensor::Tensor;

/// Module prefix of ToolNet-C's feature extractor.
pub const EXTRACTOR: &str = "extractor";

/// Builds the FCAE around the input, `scale` and `extractor.*` nodes of a ToolNet-C graph.
pub fn build(toolnet: &Graph, seed: u64) -> Result<Graph> {
    let keep: Vec<NodeId> = (0..toolnet.nodes.len())
        .take_while(|&i| {
            let n = &toolnet.nodes[i];
            matches!(n.op, Op::Input { .. })
                || n.name == "scale"
                || n.name.starts_with(&format!("{EXTRACTOR}."))
        })
        .collect();
    let convs: Vec<usize> = keep
        .iter()
        .filter_map(|&i| match &toolnet.nodes[i].op {
            Op::Conv2d(c) => Some(c.out_channels()),
            _ => None,
        })
        .collect();
    if convs.is_empty() || toolnet.inputs.len() != 1 {
        return Err(Error::Invalid(
            "FCAE: the graph does not start with ToolNet-C's input and extractor nodes".into(),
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
    let input = g.inputs[0];
    let Op::Input { channels } = g.nodes[input].op else {
        return Err(Error::Invalid("FCAE: first node is not an input".into()));
    };
    let mut x = keep.len() - 1;
    let mut rng_seed = seed;
    let count = convs.len();
    for step in 0..count {
        let ic = convs[count - 1 - step];
        let last = step + 1 == count;
        let oc = if last {
            channels
        } else {
            convs[count - 2 - step]
        };
        let fan = (ic * 25 / 4).max(1) as f32;
        let bound = (6.0 / fan).sqrt();
        rng_seed = rng_seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        let weight = Tensor::random([ic, oc, 5, 5], rng_seed, -bound, bound);
        let p = format!("decoder.{step}");
        x = g.push(
            &format!("{p}.deconv"),
            Op::ConvTranspose2d(ConvTranspose2d {
                weight,
                bias: last.then(|| vec![0.0; oc]),
                stride: 2,
                padding: 2,
                output_padding: 1,
                activation: Activation::None,
            }),
            vec![x],
        );
        if !last {
            x = g.push(
                &format!("{p}.bn"),
                Op::BatchNorm(BatchNorm::identity(oc)),
                vec![x],
            );
            x = g.push(
                &format!("{p}.act"),
                Op::Activation(Activation::Relu),
                vec![x],
            );
        }
    }
    let out = g.push(
        "decoder.resize",
        Op::Resize {
            mode: ResizeMode::Bilinear,
            size: SizeRef::Like(input),
        },
        vec![x],
    );
    g.output(out);
    Ok(g)
}

/// The input normalisation `(scale, shift)` of the graph's `scale` node (ToolNet-C: [0,255] →
/// [−1,1]), the map the reconstruction target goes through.
pub fn input_affine(g: &Graph) -> Result<(f32, f32)> {
    g.nodes
        .iter()
        .find_map(|n| match n.op {
            Op::Affine { scale, shift } if n.name == "scale" => Some((scale, shift)),
            _ => None,
        })
        .ok_or_else(|| Error::Invalid("FCAE: no 'scale' affine node".into()))
}

/// Copies the parameters and BatchNorm statistics of every node under `prefix` from `from`
/// into the node of the same name in `to`; errors name the node that is missing or differs.
pub fn transfer(from: &Graph, to: &mut Graph, prefix: &str) -> Result<usize> {
    let mut copied = 0;
    for node in to
        .nodes
        .iter_mut()
        .filter(|n| n.name.starts_with(&format!("{prefix}.")))
    {
        let src = from
            .nodes
            .iter()
            .find(|n| n.name == node.name)
            .ok_or_else(|| {
                Error::Invalid(format!(
                    "transfer: node '{}' not in the source model",
                    node.name
                ))
            })?;
        let same = match (&src.op, &node.op) {
            (Op::Conv2d(a), Op::Conv2d(b)) => {
                a.weight.shape() == b.weight.shape() && a.groups == b.groups
            }
            (Op::BatchNorm(a), Op::BatchNorm(b)) => a.gamma.len() == b.gamma.len(),
            (a, b) => a.kind() == b.kind(),
        };
        if !same {
            return Err(Error::Shape(format!(
                "transfer: node '{}' differs between the models",
                node.name
            )));
        }
        if super::params::has_params(&node.op) {
            node.op = src.op.clone();
            copied += 1;
        }
    }
    Ok(copied)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::models::{ModelConfig, ModelKind};

    #[test]
    fn fcae_reconstructs_at_input_size_and_shares_extractor_names() {
        let cfg = ModelConfig {
            widths: Some(vec![4, 6, 8, 10]),
            seed: 1,
        };
        let t = ModelKind::ToolNetC.build(&cfg).unwrap();
        let f = build(&t, 2).unwrap();
        let s = f.infer_shapes(&[[1, 3, 30, 38]]).unwrap();
        assert_eq!(s[f.outputs[0]], [1, 3, 30, 38]);
        assert!(f.nodes.iter().any(|n| n.name == "extractor.3.conv"));
        let mut t2 = ModelKind::ToolNetC
            .build(&ModelConfig {
                seed: 9,
                ..cfg.clone()
            })
            .unwrap();
        assert_eq!(transfer(&f, &mut t2, EXTRACTOR).unwrap(), 8);
        let a = t
            .nodes
            .iter()
            .find(|n| n.name == "extractor.0.conv")
            .unwrap();
        let b = t2
            .nodes
            .iter()
            .find(|n| n.name == "extractor.0.conv")
            .unwrap();
        assert_eq!(a.op, b.op);
        assert_eq!(input_affine(&f).unwrap(), (1.0 / 127.5, -1.0));
    }
}
