//! In-memory training sets: samples of one or more input tensors and a target, grouped (a
//! video or a trip) so that train/validation splits never share a group.

use super::augment::{AugmentConfig, ModalityDropout, RgbWeather, Transform, Veil};
use super::zeroed::zeroed;
use crate::error::{Error, Result};
use crate::tensor::Tensor;
use rand::{Rng, RngCore};
use rayon::prelude::*;

/// One training example.
#[derive(Clone, Debug, PartialEq)]
pub struct Sample {
    /// The network inputs, each `[1, c, h, w]` with the same `h×w`.
    pub inputs: Vec<Tensor>,
    /// The target, `[1, c, h, w]` at the inputs' size: a binary mask, or an image to
    /// reconstruct.
    pub target: Tensor,
    /// Group id (trip or video); splits keep whole groups together.
    pub group: usize,
}

/// A set of samples of equal shapes.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Dataset {
    /// Where the samples come from (for messages).
    pub name: String,
    /// The samples.
    pub samples: Vec<Sample>,
    /// True when the target is a mask (nearest-neighbour augmentation), false for images.
    pub target_is_mask: bool,
}

impl Dataset {
    /// Builds a dataset and checks that every sample has the same input count, channels and
    /// size, and a target of that size; errors name the sample and shapes at fault.
    pub fn new(name: &str, samples: Vec<Sample>, target_is_mask: bool) -> Result<Self> {
        let first = samples
            .first()
            .ok_or_else(|| Error::Invalid(format!("data set '{name}' has no samples")))?;
        let in_shapes: Vec<_> = first.inputs.iter().map(Tensor::shape).collect();
        let t_shape = first.target.shape();
        for (i, s) in samples.iter().enumerate() {
            let shapes: Vec<_> = s.inputs.iter().map(Tensor::shape).collect();
            if shapes != in_shapes || s.target.shape() != t_shape {
                return Err(Error::Shape(format!(
                    "data set '{name}': sample {i} has inputs {shapes:?} and target {:?}; \
                     sample 0 has {in_shapes:?} and {t_shape:?}",
                    s.target.shape()
                )));
            }
            for (k, x) in s.inputs.iter().enumerate() {
                if x.n() != 1 || x.h() != t_shape[2] || x.w() != t_shape[3] || t_shape[0] != 1 {
                    return Err(Error::Shape(format!(
                        "data set '{name}': sample {i} input {k} {:?} does not match its \
                         target {:?} (one image per sample, same height and width)",
                        x.shape(),
                        s.target.shape()
                    )));
                }
            }
        }
        Ok(Self {
            name: name.to_string(),
            samples,
            target_is_mask,
        })
    }

    /// Number of samples.
    pub fn len(&self) -> usize {
        self.samples.len()
    }

    /// True when there are no samples.
    pub fn is_empty(&self) -> bool {
        self.samples.is_empty()
    }

    /// Shapes of one sample's inputs.
    pub fn input_shapes(&self) -> Vec<[usize; 4]> {
        self.samples
            .first()
            .map(|s| s.inputs.iter().map(Tensor::shape).collect())
            .unwrap_or_default()
    }

    /// Stacks the samples `idx` into batched inputs and target, each sample transformed by
    /// its own random augmentation when `augment` is given.
    pub fn batch(
        &self,
        idx: &[usize],
        augment: Option<(&AugmentConfig, &mut dyn RngCore)>,
    ) -> (Vec<Tensor>, Tensor) {
        let s0 = &self.samples[idx[0]];
        let (h, w) = (s0.target.h(), s0.target.w());
        let mut augment = augment;
        // One random stream, drawn in sample order: per sample its transform, then (only when
        // configured, so the seeds' recipes keep their streams) whether a sensor is blanked and
        // whether and how its RGB is veiled.
        type Drawn = (
            Transform,
            Option<ModalityDropout>,
            Option<(RgbWeather, Veil)>,
        );
        let drawn: Vec<Drawn> = idx
            .iter()
            .map(|_| match augment.as_mut() {
                Some((cfg, rng)) => {
                    let t = Transform::random(cfg, w, h, &mut **rng);
                    let blank = cfg
                        .modality_dropout
                        .filter(|md| md.prob > 0.0 && rng.random::<f32>() < md.prob);
                    let veil = cfg
                        .rgb_weather
                        .filter(|rw| rw.prob > 0.0 && rng.random::<f32>() < rw.prob)
                        .map(|rw| (rw, Veil::random(&mut **rng)));
                    (t, blank, veil)
                }
                None => (Transform::identity(), None, None),
            })
            .collect();
        let b = idx.len();
        // Samples in parallel, each resampled straight into its place in the batch.
        let inputs: Vec<Tensor> = s0
            .inputs
            .iter()
            .enumerate()
            .map(|(k, x0)| {
                let mut stacked = zeroed([b, x0.c(), h, w]);
                stacked
                    .data_mut()
                    .par_chunks_mut(x0.len())
                    .zip(idx)
                    .zip(&drawn)
                    .for_each(|((dst, &i), (t, blank, veil))| {
                        t.apply_into(&self.samples[i].inputs[k], true, dst);
                        if let Some((rw, v)) = veil.filter(|(rw, _)| rw.input == k) {
                            v.apply(&mut dst[rw.first_channel * h * w..][..3 * h * w], w, h);
                        }
                        if let Some(md) = blank.filter(|md| md.input == k) {
                            dst[md.channels.0 * h * w..md.channels.1 * h * w].fill(0.0);
                        }
                    });
                stacked
            })
            .collect();
        let per = s0.target.len();
        let mut target = zeroed([b, s0.target.c(), h, w]);
        target
            .data_mut()
            .par_chunks_mut(per)
            .enumerate()
            .zip(idx)
            .zip(&drawn)
            .for_each(|(((j, dst), &i), (t, _, _))| {
                let s = &self.samples[i];
                // An auto-encoder's target is its input: resampled the same way, it is the
                // resampled input (no second pass).
                let same = (!self.target_is_mask)
                    .then(|| s.inputs.iter().position(|x| *x == s.target))
                    .flatten();
                match same {
                    Some(k) => dst.copy_from_slice(&inputs[k].data()[j * per..][..per]),
                    None => t.apply_into(&s.target, !self.target_is_mask, dst),
                }
            });
        (inputs, target)
    }

    /// Splits by whole groups (seed 001 §4.2: whole trips to train or validation): groups are
    /// taken in order of id and the last ones, holding about `val_fraction` of the samples,
    /// go to validation. Errors when either side would be empty.
    pub fn split_by_group(&self, val_fraction: f64) -> Result<(Dataset, Dataset)> {
        let mut groups: Vec<usize> = self.samples.iter().map(|s| s.group).collect();
        groups.sort_unstable();
        groups.dedup();
        if groups.len() < 2 {
            return Err(Error::Invalid(format!(
                "data set '{}' has {} group(s); a split by whole groups needs at least 2",
                self.name,
                groups.len()
            )));
        }
        let want = (self.len() as f64 * val_fraction).round().max(1.0) as usize;
        let mut val_groups = Vec::new();
        let mut count = 0;
        for &g in groups.iter().rev() {
            if count >= want || val_groups.len() + 1 == groups.len() {
                break;
            }
            count += self.samples.iter().filter(|s| s.group == g).count();
            val_groups.push(g);
        }
        let part = |val: bool, suffix: &str| Dataset {
            name: format!("{} ({suffix})", self.name),
            samples: self
                .samples
                .iter()
                .filter(|s| val_groups.contains(&s.group) == val)
                .cloned()
                .collect(),
            target_is_mask: self.target_is_mask,
        };
        Ok((part(false, "train"), part(true, "validation")))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(group: usize, h: usize, w: usize) -> Sample {
        Sample {
            inputs: vec![Tensor::random([1, 3, h, w], group as u64, 0.0, 1.0)],
            target: Tensor::zeros([1, 1, h, w]),
            group,
        }
    }

    /// 200 samples of a one-channel thermal input and a `channels`-channel second input, values
    /// uniform in `range`.
    fn two_sensors(h: usize, w: usize, channels: usize, (lo, hi): (f32, f32)) -> Dataset {
        let samples: Vec<Sample> = (0..200)
            .map(|i| Sample {
                inputs: vec![
                    Tensor::random([1, 1, h, w], 2 * i, lo, hi),
                    Tensor::random([1, channels, h, w], 2 * i + 1, lo, hi),
                ],
                target: Tensor::zeros([1, 1, h, w]),
                group: 0,
            })
            .collect();
        Dataset::new("two sensors", samples, true).unwrap()
    }

    /// Modality dropout blanks exactly the configured channels of the configured input, for
    /// about `prob` of the samples, and leaves the rest of the batch as without it.
    #[test]
    fn modality_dropout_blanks_one_sensor_of_some_samples() {
        use crate::train::augment::{AugmentConfig, ModalityDropout};
        use rand::SeedableRng;
        let (h, w) = (5, 7);
        let d = two_sensors(h, w, 4, (0.5, 1.0));
        let idx: Vec<usize> = (0..200).collect();
        let plain = AugmentConfig::none();
        let dropping = AugmentConfig {
            modality_dropout: Some(ModalityDropout {
                prob: 0.3,
                input: 1,
                channels: (0, 3),
            }),
            ..plain
        };
        let rng = || rand::rngs::StdRng::seed_from_u64(5);
        let (want, _) = d.batch(&idx, Some((&plain, &mut rng())));
        let (got, _) = d.batch(&idx, Some((&dropping, &mut rng())));
        assert_eq!(got[0], want[0], "the thermal input is never touched");
        let plane = h * w;
        let mut blanked = 0;
        for (g, x) in got[1]
            .data()
            .chunks(4 * plane)
            .zip(want[1].data().chunks(4 * plane))
        {
            assert_eq!(
                g[3 * plane..],
                x[3 * plane..],
                "channel 3 is not in the range"
            );
            if g[..3 * plane].iter().all(|&v| v == 0.0) {
                blanked += 1;
            } else {
                assert_eq!(g[..3 * plane], x[..3 * plane]);
            }
        }
        assert!(
            (40..80).contains(&blanked),
            "{blanked} of 200 blanked at p = 0.3"
        );
    }

    /// RGB weather veils the three configured channels of about `prob` of the samples and
    /// leaves the thermal input and the other samples as without it.
    #[test]
    fn rgb_weather_veils_the_rgb_of_some_samples() {
        use crate::train::augment::{AugmentConfig, RgbWeather};
        use rand::SeedableRng;
        let (h, w) = (5, 7);
        let d = two_sensors(h, w, 3, (0.2, 0.8));
        let idx: Vec<usize> = (0..200).collect();
        let plain = AugmentConfig::none();
        let veiling = AugmentConfig {
            rgb_weather: Some(RgbWeather {
                prob: 0.4,
                input: 1,
                first_channel: 0,
            }),
            ..plain
        };
        let rng = || rand::rngs::StdRng::seed_from_u64(5);
        let (want, want_t) = d.batch(&idx, Some((&plain, &mut rng())));
        let (got, got_t) = d.batch(&idx, Some((&veiling, &mut rng())));
        assert_eq!(
            (&got[0], &got_t),
            (&want[0], &want_t),
            "thermal and mask untouched"
        );
        let per = 3 * h * w;
        let veiled = got[1]
            .data()
            .chunks(per)
            .zip(want[1].data().chunks(per))
            .filter(|(g, x)| g != x)
            .count();
        assert!(
            (55..105).contains(&veiled),
            "{veiled} of 200 veiled at p = 0.4"
        );
    }

    /// An auto-encoder batch (target = input) gets the same augmented images as target and
    /// input, equal to resampling the target separately.
    #[test]
    fn augmented_autoencoder_target_is_the_augmented_input() {
        use crate::train::augment::{AugmentConfig, Transform};
        use rand::SeedableRng;
        let frames: Vec<Sample> = (0..2)
            .map(|i| {
                let f = Tensor::random([1, 3, 9, 11], 30 + i, 0.0, 1.0);
                Sample {
                    inputs: vec![f.clone()],
                    target: f,
                    group: i as usize,
                }
            })
            .collect();
        let d = Dataset::new("ae", frames.clone(), false).unwrap();
        let cfg = AugmentConfig::flip_scale_rotate();
        let (inputs, target) = d.batch(
            &[0, 1],
            Some((&cfg, &mut rand::rngs::StdRng::seed_from_u64(3))),
        );
        assert_eq!(inputs[0], target);
        let mut rng = rand::rngs::StdRng::seed_from_u64(3);
        for (b, f) in frames.iter().enumerate() {
            let t = Transform::random(&cfg, 11, 9, &mut rng);
            assert_ne!(t, Transform::identity());
            let want = t.apply(&f.target, true);
            assert_eq!(&target.data()[b * 297..][..297], want.data());
        }
    }

    #[test]
    fn mismatched_mask_size_is_a_clear_error() {
        let mut bad = sample(0, 8, 8);
        bad.target = Tensor::zeros([1, 1, 8, 9]);
        let e = Dataset::new("t", vec![bad], true).unwrap_err().to_string();
        assert!(e.contains("sample 0") && e.contains("[1, 1, 8, 9]"), "{e}");
        let e = Dataset::new("t", vec![sample(0, 8, 8), sample(1, 8, 9)], true)
            .unwrap_err()
            .to_string();
        assert!(e.contains("sample 1"), "{e}");
        assert!(Dataset::new("t", vec![], true).is_err());
    }

    #[test]
    fn split_keeps_groups_whole_and_batches_stack() {
        let samples = (0..12).map(|i| sample(i / 3, 6, 5)).collect();
        let d = Dataset::new("t", samples, true).unwrap();
        let (tr, va) = d.split_by_group(0.25).unwrap();
        assert_eq!((tr.len(), va.len()), (9, 3));
        assert!(va.samples.iter().all(|s| s.group == 3));
        let (x, t) = d.batch(&[0, 4], None);
        assert_eq!(x[0].shape(), [2, 3, 6, 5]);
        assert_eq!(t.shape(), [2, 1, 6, 5]);
        assert_eq!(&x[0].data()[90..], d.samples[4].inputs[0].data());
        let one = Dataset::new("t", vec![sample(0, 6, 5)], true).unwrap();
        assert!(one.split_by_group(0.25).is_err());
    }
}
