//! Embedding fusionseg as a compute backend: build a plan once, feed frames, get masks and
//! boxes. Uses the embedded default WNet-S and synthetic RGB–thermal pairs in place of a camera.
//!
//! Run: `cargo run --release --example embed_pipeline`

use fusionseg::align::raster::Raster;
use fusionseg::backend::select::select_with_reason;
use fusionseg::demo::embedded;
use fusionseg::detect::boxes_from_confidence;
use fusionseg::detect::rgbt_input::{model_inputs, prepare};
use fusionseg::nn::models::ModelKind;
use fusionseg::synth::{MaritimeConfig, MaritimeGenerator};

fn main() -> fusionseg::Result<()> {
    // Frames: a synthetic trip stands in for the cameras; H is the rig's RGB→thermal map.
    let cfg = MaritimeConfig {
        seed: 1,
        trips: 1,
        frames: 4,
        scale: 0.125,
        night_fraction: 0.0,
        ..MaritimeConfig::default()
    };
    let rig = MaritimeGenerator::new(cfg)?;
    let h = rig.true_rgb_to_thermal(0);

    // The backend (GPU when an adapter exists) and the model, compiled once for the frame size.
    let sel = select_with_reason("auto")?;
    println!("backend: {}", sel.reason);
    let kind = ModelKind::WNetS;
    let graph = embedded::load(kind)?;
    let mut plan = None;

    for f in 0..cfg.frames {
        let frame = rig.render(0, f)?;
        let rgb = Raster::from_dynamic(&image::DynamicImage::ImageRgb8(frame.rgb));
        let thermal = Raster::from_dynamic(&image::DynamicImage::ImageLuma16(frame.thermal));
        let inputs = model_inputs(
            kind,
            &prepare(&rgb, &thermal, &h, (thermal.width, thermal.height))?,
        )?;
        let plan = match &mut plan {
            Some(p) => p,
            None => plan.insert(
                sel.backend
                    .compile(&graph, &[inputs[0].shape(), inputs[1].shape()])?,
            ),
        };
        let out = plan.run(&[&inputs[0], &inputs[1]])?;
        let conf = kind.confidence(out.into_iter().next().expect("one output"));
        let boxes = boxes_from_confidence(conf.data(), conf.w(), conf.h(), 0.5, 2)?;
        let mask_pixels = conf.data().iter().filter(|&&p| p > 0.5).count();
        println!(
            "frame {f}: {mask_pixels} mask pixels, {} boxes {:?}",
            boxes.len(),
            boxes.iter().map(|b| b.bbox).collect::<Vec<_>>()
        );
    }
    Ok(())
}
