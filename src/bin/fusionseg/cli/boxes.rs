//! `fusionseg boxes`: boxes from a confidence map (connected components, seed 001 §5.2).

use fusionseg::detect::boxes_from_confidence;
use fusionseg::error::{Error, Result};
use fusionseg::metrics::coco::{write_detections, CocoDetection};
use fusionseg::metrics::seg_files::read_confidence;
use std::path::PathBuf;

/// Arguments of `fusionseg boxes`.
#[derive(clap::Args)]
pub struct Args {
    /// Confidence map: `.npy` (`[h, w]`, `[n, 1, h, w]` or `[n, 2, h, w]`, channel 1 =
    /// foreground) or a grey PNG.
    #[arg(long)]
    conf: PathBuf,
    /// Foreground where confidence > threshold.
    #[arg(long, default_value_t = 0.5)]
    threshold: f32,
    /// Image id of the first map (a batch of n maps gets consecutive ids).
    #[arg(long, default_value_t = 1)]
    image_id: u64,
    /// Category id written on every box.
    #[arg(long, default_value_t = 1)]
    category_id: u64,
    /// Drop components with fewer pixels.
    #[arg(long, default_value_t = 1)]
    min_pixels: u64,
    /// Output COCO results JSON.
    #[arg(long)]
    out: PathBuf,
}

/// Runs `fusionseg boxes`.
pub fn run(args: Args) -> Result<()> {
    if !(0.0..=1.0).contains(&args.threshold) {
        return Err(Error::Invalid(format!(
            "--threshold {} is outside [0, 1]",
            args.threshold
        )));
    }
    let mut maps: Vec<(Vec<f32>, usize, usize)> = Vec::new();
    let is_npy = args
        .conf
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("npy"));
    if is_npy {
        let t = fusionseg::tensor::Tensor::read_npy(&args.conf)?;
        if !(t.c() == 1 || t.c() == 2) {
            return Err(Error::format(
                &args.conf,
                format!("shape {:?}: expected 1 or 2 channels", t.shape()),
            ));
        }
        if let Some(v) = t.data().iter().find(|v| !v.is_finite()) {
            return Err(Error::format(
                &args.conf,
                format!("confidence map holds a non-finite value ({v})"),
            ));
        }
        for n in 0..t.n() {
            maps.push((t.plane(n, t.c() - 1).to_vec(), t.w(), t.h()));
        }
    } else {
        maps.push(read_confidence(&args.conf)?);
    }
    let mut dets: Vec<CocoDetection> = Vec::new();
    for (i, (conf, w, h)) in maps.iter().enumerate() {
        let image_id = args.image_id + i as u64;
        let boxes = boxes_from_confidence(conf, *w, *h, args.threshold, args.min_pixels)
            .map_err(|e| Error::Invalid(format!("{} map {i}: {e}", args.conf.display())))?;
        dets.extend(boxes.iter().map(|b| b.to_coco(image_id, args.category_id)));
    }
    write_detections(&dets, &args.out)?;
    eprintln!(
        "{} boxes from {} map(s) → {}",
        dets.len(),
        maps.len(),
        args.out.display()
    );
    Ok(())
}
