//! Where a segmentation map's errors lie on the synthetic endoscope test videos: recall, false
//! positives near the instrument (within the 25 × 25 dilation of mDSC*) and far from it.
//!
//! ```text
//! cargo run --release --example outlier_probe -- MODEL[,MODEL…] [SEEDS] [FRAMES]
//! cargo run --release --example outlier_probe -- assets/models/gbdt.json 1,2,3,4,5,6 20
//! ```
//! MODEL is a ToolNet-C / ToolNet-H weight file or a GBDT model file; SEEDS (default 1,2) name
//! the test videos (`normal` difficulty), FRAMES (default 60) the frames of each. With
//! `PROBE_PNG=DIR`, every tenth frame is written there with the prediction in green and the
//! ground truth's left and right edges in blue.
use fusionseg::backend::select::select_with_reason;
use fusionseg::demo::segmenter::Segmenter;
use fusionseg::geometry::PoseInput;
use fusionseg::metrics::segmentation::{mean_scores, seed000_image, SegImage};
use fusionseg::synth::{endoscope_sequence, Difficulty, KnobOverrides};
use fusionseg::tracking::likelihood::ConfidenceMap;
use fusionseg::tracking::tracker::{CpuEvaluator, FrameMap, Mode, Tracker, TrackerConfig};

fn main() -> fusionseg::error::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let Some(models) = args.first() else {
        return Err(fusionseg::error::Error::Invalid(
            "usage: outlier_probe MODEL[,MODEL…] [SEEDS] [FRAMES]".into(),
        ));
    };
    let models: Vec<String> = models.split(',').map(String::from).collect();
    let seeds: Vec<u64> = args
        .get(1)
        .map(|s| {
            s.split(',')
                .map(|v| v.parse().expect("seeds: comma-separated integers"))
                .collect()
        })
        .unwrap_or(vec![1, 2]);
    let frames: u64 = args
        .get(2)
        .map(|s| s.parse().expect("frames: an integer"))
        .unwrap_or(60);
    let sel = select_with_reason("cpu")?;
    println!(
        "{:<40} {:>6} {:>6} {:>6} {:>8} {:>8} {:>6}",
        "model", "mDSC", "mDSC*", "recall", "FPnear", "FPfar", "farFr"
    );
    for path in &models {
        let seg = Segmenter::load(std::path::Path::new(path))?;
        let (mut scores, mut tp, mut fnn, mut near, mut far, mut far_frames, mut n) =
            (Vec::new(), 0usize, 0usize, 0usize, 0usize, 0usize, 0usize);
        for &seed in &seeds {
            let (gen, seq) = endoscope_sequence(
                seed,
                1,
                frames,
                Difficulty::Normal,
                &KnobOverrides::default(),
            )?;
            let cam = gen.config.camera.clone();
            let (w, h) = (cam.width as usize, cam.height as usize);
            let mut c = seg.compile(sel.backend.as_ref(), None, w, h)?;
            let cfg = TrackerConfig {
                mode: Mode::Cnn,
                ..Default::default()
            };
            let mut tr = Tracker::new(
                cfg,
                cam.clone(),
                &gen.config.instrument,
                Box::new(CpuEvaluator),
            )?;
            for f in &seq {
                let conf = c.run(&fusionseg::demo::tracking::rgb_tensor(&f.image))?;
                let [_, _, mh, mw] = conf.shape();
                let map = ConfidenceMap::from_cnn_output(&conf, mw as u32, mh as u32, "m")?;
                let (mask, _) = tr.process_map(
                    f.index,
                    &PoseInput::Camera(f.measured_pose),
                    FrameMap::Host(&map),
                )?;
                let gt: Vec<bool> = f.mask.as_raw().iter().map(|&v| v > 127).collect();
                let pred: Vec<f32> = mask.data.iter().map(|&v| v as f32).collect();
                scores.push(
                    seed000_image(
                        &SegImage {
                            confidence: &pred,
                            ground_truth: &gt,
                            width: w,
                            height: h,
                        },
                        0.5,
                    )?
                    .to_vec(),
                );
                // 25 × 25 dilation of the ground truth.
                let mut dil = vec![false; w * h];
                for y in 0..h {
                    for x in 0..w {
                        if gt[y * w + x] {
                            for yy in y.saturating_sub(12)..(y + 13).min(h) {
                                for xx in x.saturating_sub(12)..(x + 13).min(w) {
                                    dil[yy * w + xx] = true;
                                }
                            }
                        }
                    }
                }
                let mut frame_far = 0;
                for i in 0..w * h {
                    let p = pred[i] > 0.5;
                    match (p, gt[i]) {
                        (true, true) => tp += 1,
                        (false, true) => fnn += 1,
                        (true, false) if dil[i] => near += 1,
                        (true, false) => frame_far += 1,
                        _ => {}
                    }
                }
                if let Ok(dir) = std::env::var("PROBE_PNG") {
                    if f.index % 10 == 0 {
                        let mut img = f.image.clone();
                        for i in 0..w * h {
                            let (x, y) = ((i % w) as u32, (i / w) as u32);
                            let edge =
                                gt[i] && (x == 0 || !gt[i - 1] || i + 1 >= w * h || !gt[i + 1]);
                            let px = img.get_pixel_mut(x, y);
                            if pred[i] > 0.5 {
                                px[1] = px[1].saturating_add(90);
                            }
                            if edge {
                                *px = image::Rgb([0, 0, 255]);
                            }
                        }
                        let name = std::path::Path::new(path)
                            .file_stem()
                            .unwrap()
                            .to_string_lossy()
                            .to_string();
                        img.save(format!("{dir}/{name}_s{seed}_f{:03}.png", f.index))
                            .unwrap();
                    }
                }
                far += frame_far;
                far_frames += (frame_far > 50) as usize;
                n += 1;
            }
        }
        let m = mean_scores(&scores);
        println!(
            "{:<40} {:>6.2} {:>6.2} {:>6.3} {:>8.0} {:>8.0} {:>5.0}%",
            path,
            100.0 * m[0],
            100.0 * m[2],
            tp as f64 / (tp + fnn) as f64,
            near as f64 / n as f64,
            far as f64 / n as f64,
            100.0 * far_frames as f64 / n as f64
        );
    }
    Ok(())
}
