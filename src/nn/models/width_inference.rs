//! Channel widths read off a weight file's tensor shapes, for files that carry no `widths`
//! metadata (a `state_dict` saved from PyTorch with `safetensors.torch.save_file`).
//!
//! For each width of the architecture the model is built twice — at its default widths and
//! with that one width changed — and the first tensor dimension that follows the change alone
//! tells where the width is stored. Loading afterwards checks every other shape, so widths
//! that are inconsistent across tensors are still refused.

use super::{ModelConfig, ModelKind};
use crate::error::{Error, Result};
use crate::nn::weights::named_tensors;
use safetensors::SafeTensors;
use std::collections::HashMap;

/// The widths of `kind` that the tensors in the safetensors `bytes` imply; a width whose
/// tensor the file lacks keeps its default (loading then names the missing tensor).
pub fn infer_widths(kind: ModelKind, bytes: &[u8]) -> Result<Vec<usize>> {
    let st = SafeTensors::deserialize(bytes)
        .map_err(|e| Error::Invalid(format!("not a safetensors file: {e}")))?;
    let file: HashMap<String, Vec<usize>> = st
        .tensors()
        .into_iter()
        .map(|(name, view)| (name, view.shape().to_vec()))
        .collect();
    let base = kind.default_widths();
    let shapes_at = |widths: Vec<usize>| -> Result<HashMap<String, Vec<usize>>> {
        let g = kind.build(&ModelConfig {
            widths: Some(widths),
            seed: 0,
        })?;
        Ok(named_tensors(&g)
            .into_iter()
            .map(|t| (t.name, t.shape))
            .collect())
    };
    let base_shapes = shapes_at(base.clone())?;
    let mut widths = base.clone();
    for k in 0..base.len() {
        let mut probe = base.clone();
        probe[k] += 1;
        let probe_shapes = shapes_at(probe)?;
        // Tensors in a fixed order so the choice does not depend on hash order.
        let mut names: Vec<&String> = base_shapes.keys().collect();
        names.sort();
        let carrier = names.into_iter().find_map(|name| {
            let (b, p) = (&base_shapes[name], probe_shapes.get(name)?);
            let dim = (0..b.len()).find(|&d| b[d] == base[k] && p[d] == base[k] + 1)?;
            Some((name, dim))
        });
        if let Some((name, dim)) = carrier {
            if let Some(&found) = file.get(name).and_then(|s| s.get(dim)) {
                widths[k] = found;
            }
        }
    }
    Ok(widths)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::weights::{to_bytes, Precision};
    use std::collections::BTreeMap;

    #[test]
    fn widths_come_back_from_a_file_without_metadata() {
        for (kind, widths) in [
            (ModelKind::ToolNetC, vec![16, 32, 64, 128]),
            (ModelKind::WNetS, vec![8, 16, 24, 32, 40]),
            (ModelKind::UNetS4, vec![4, 8, 8, 16, 32]),
            (ModelKind::CmxB0, vec![8, 8, 10, 16, 24]),
            (ModelKind::WNetCMX, vec![8, 16, 16, 24, 32, 12]),
            (ModelKind::WNetCX, vec![8, 16, 16, 24, 32]),
        ] {
            let g = kind
                .build(&ModelConfig {
                    widths: Some(widths.clone()),
                    seed: 3,
                })
                .unwrap();
            let bytes = to_bytes(&g, &BTreeMap::new(), Precision::F32).unwrap();
            assert_eq!(infer_widths(kind, &bytes).unwrap(), widths, "{kind}");
        }
    }
}
