//! The endoscope data sets on disk, shaped like seed 000 §VI.B: a long unlabelled video 1
//! (𝔻_U), 50 labelled frames of it (𝔻_S: 30 train, 20 validation), and a separate test video 2
//! (𝔻_T) with per-frame ground truth and synchronised kinematic poses. Layout in
//! `docs/datasets.md`.

use super::endoscope::{
    Difficulty, EndoscopeConfig, EndoscopeFrame, EndoscopeGenerator, KnobOverrides, ENDOSCOPE_FPS,
};
use crate::error::{Error, Result};
use crate::geometry::{PoseInput, PoseSequence};
use rayon::prelude::*;
use std::path::Path;

/// Number of labelled frames of video 1 and how many of them are for training.
pub const LABELLED: (usize, usize) = (50, 30);

/// Frame indices of video 1 that are labelled: evenly spread, `LABELLED.0` of them (fewer
/// when the video is shorter).
pub fn labelled_frames(frames: u64) -> Vec<u64> {
    let n = (LABELLED.0 as u64).min(frames);
    (0..n)
        .map(|i| (i * frames) / n + (frames / n) / 2)
        .collect()
}

/// Writes the three sets for `seed` into `dir`; `overrides` replace single knobs of the
/// difficulty's; `progress` is called once per rendered frame.
pub fn write_endoscope_dataset(
    seed: u64,
    frames: u64,
    test_frames: u64,
    difficulty: Difficulty,
    overrides: &KnobOverrides,
    dir: &Path,
    progress: &(dyn Fn() + Sync),
) -> Result<()> {
    if frames == 0 {
        return Err(Error::Invalid(
            "endoscope: --frames must be at least 1".into(),
        ));
    }
    let config = |sequence| EndoscopeConfig::with_overrides(seed, sequence, difficulty, overrides);
    let video1 = EndoscopeGenerator::new(config(0)?)?;
    let video2 = EndoscopeGenerator::new(config(1)?)?;
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    video1.config.camera.save(&dir.join("camera.json"))?;
    video1
        .config
        .instrument
        .save(&dir.join("instrument.json"))?;
    let labelled = labelled_frames(frames);
    let train: std::collections::BTreeSet<u64> =
        labelled.iter().take(LABELLED.1).copied().collect();
    let lab: std::collections::BTreeSet<u64> = labelled.iter().copied().collect();
    write_sequence(
        &video1,
        frames,
        &dir.join("unlabelled"),
        false,
        progress,
        |f| {
            if !lab.contains(&f.index) {
                return Ok(());
            }
            let split = if train.contains(&f.index) {
                "train"
            } else {
                "val"
            };
            let d = dir.join("labelled").join(split);
            write_frame_files(f, &d, true)
        },
    )?;
    if test_frames > 0 {
        write_sequence(
            &video2,
            test_frames,
            &dir.join("test"),
            true,
            progress,
            |_| Ok(()),
        )?;
    }
    let summary = serde_json::json!({
        "seed": seed,
        "difficulty": difficulty,
        "knobs": video1.config.knobs,
        "fps": ENDOSCOPE_FPS,
        "unlabelled_frames": frames,
        "labelled_train": train.iter().collect::<Vec<_>>(),
        "labelled_val": lab.difference(&train).collect::<Vec<_>>(),
        "test_frames": test_frames,
        "tissue": [video1.tissue, video2.tissue],
        "scene": [video1.scene, video2.scene],
        "pose_errors": [video1.errors, video2.errors],
    });
    let text = serde_json::to_string_pretty(&summary)
        .map_err(|e| Error::Invalid(format!("serialising the summary: {e}")))?;
    crate::io::write_atomic(&dir.join("dataset.json"), text.as_bytes())
}

fn write_frame_files(f: &EndoscopeFrame, dir: &Path, with_mask: bool) -> Result<()> {
    let img = dir.join("images").join(format!("{:05}.png", f.index));
    crate::io::write_png_image(&img, &f.image)?;
    if with_mask {
        let m = dir.join("masks").join(format!("{:05}_mask.png", f.index));
        crate::io::write_png_image(&m, &f.mask)?;
    }
    Ok(())
}

/// Renders and writes a sequence in chunks (bounded memory), then its pose files.
fn write_sequence(
    g: &EndoscopeGenerator,
    frames: u64,
    dir: &Path,
    masks: bool,
    progress: &(dyn Fn() + Sync),
    extra: impl Fn(&EndoscopeFrame) -> Result<()> + Sync,
) -> Result<()> {
    for sub in ["images", "masks"] {
        if sub == "images" || masks {
            let d = dir.join(sub);
            std::fs::create_dir_all(&d).map_err(|e| Error::io(&d, e))?;
        }
    }
    let mut truth = Vec::with_capacity(frames as usize);
    let mut measured = Vec::with_capacity(frames as usize);
    let chunk = 64u64;
    let mut start = 0;
    while start < frames {
        let end = (start + chunk).min(frames);
        let poses: Vec<_> = (start..end)
            .into_par_iter()
            .map(|i| {
                let f = g.render(i);
                write_frame_files(&f, dir, masks)?;
                extra(&f)?;
                progress();
                Ok((f.true_pose, f.measured_pose))
            })
            .collect::<Result<_>>()?;
        for (k, (t, m)) in poses.into_iter().enumerate() {
            truth.push((start + k as u64, PoseInput::Camera(t)));
            measured.push((start + k as u64, PoseInput::Camera(m)));
        }
        start = end;
    }
    let pt = dir.join("poses_true.json");
    PoseSequence::new(truth, &pt)?.save_json(&pt)?;
    let pm = dir.join("poses_measured.json");
    PoseSequence::new(measured, &pm)?.save_json(&pm)
}

/// A small labelled sequence in memory (for the demo and tests): frames `0..frames` of the
/// given sequence, each with image, mask, true and measured pose; `overrides` replace single
/// knobs of the difficulty's. Nothing touches the disk.
pub fn endoscope_sequence(
    seed: u64,
    sequence: u32,
    frames: u64,
    difficulty: Difficulty,
    overrides: &KnobOverrides,
) -> Result<(EndoscopeGenerator, Vec<EndoscopeFrame>)> {
    let g = EndoscopeGenerator::new(EndoscopeConfig::with_overrides(
        seed, sequence, difficulty, overrides,
    )?)?;
    let f = g.render_range(0..frames);
    Ok((g, f))
}
