//! `fusionseg warp`: warp an image by a homography, optionally writing an overlay with a
//! reference image (Figs 3.3–3.6 of seed 001).

use fusionseg::align::homography::Homography;
use fusionseg::align::raster::Raster;
use fusionseg::align::warp::{overlay, warp_image_with_mask};
use fusionseg::error::{Error, Result};
use std::path::PathBuf;

/// Arguments of `fusionseg warp`.
#[derive(clap::Args)]
pub struct Args {
    /// Image to warp.
    #[arg(long)]
    image: PathBuf,
    /// Homography JSON: a 3×3 array or `{"homography": [[..],[..],[..]]}` mapping input
    /// pixels to output pixels.
    #[arg(long)]
    homography: PathBuf,
    /// Output PNG (written atomically; 16-bit when the input is 16-bit grey).
    #[arg(long)]
    out: PathBuf,
    /// Image of the target frame: sets the output size and is blended into the overlay.
    #[arg(long)]
    reference: Option<PathBuf>,
    /// Write an overlay PNG here (reference in red, warped image in cyan); needs --reference.
    #[arg(long)]
    overlay: Option<PathBuf>,
    /// Output width (default: the reference's, else the input's).
    #[arg(long)]
    width: Option<usize>,
    /// Output height (default: the reference's, else the input's).
    #[arg(long)]
    height: Option<usize>,
}

/// Runs `fusionseg warp`. Every flag is checked before anything is written.
pub fn run(a: Args) -> Result<()> {
    if a.overlay.is_some() && a.reference.is_none() {
        return Err(Error::Invalid(
            "--overlay needs --reference (the image to blend with)".into(),
        ));
    }
    for (flag, p) in [("--out", Some(&a.out)), ("--overlay", a.overlay.as_ref())] {
        if let Some(p) = p.filter(|p| p.is_dir()) {
            return Err(Error::Invalid(format!(
                "{flag} {} is an existing directory; give a file name",
                p.display()
            )));
        }
    }
    let dynamic = image::open(&a.image).map_err(|e| Error::Image {
        path: a.image.clone(),
        msg: e.to_string(),
    })?;
    let is16 = dynamic.color() == image::ColorType::L16;
    let img = Raster::from_dynamic(&dynamic);
    let h = Homography::load_json(&a.homography)?;
    let reference = a.reference.as_deref().map(Raster::load).transpose()?;
    let (dw, dh) = reference
        .as_ref()
        .map(|r| (r.width, r.height))
        .unwrap_or((img.width, img.height));
    let (w, ht) = (a.width.unwrap_or(dw), a.height.unwrap_or(dh));
    fusionseg::tensor::check_image_size("--width/--height (the output size)", w, ht)?;
    if let (Some(_), Some(r)) = (&a.overlay, &reference) {
        if (r.width, r.height) != (w, ht) {
            return Err(Error::Shape(format!(
                "--overlay: the reference is {}x{} but the output is {w}x{ht}",
                r.width, r.height
            )));
        }
    }
    let (warped, valid) = warp_image_with_mask(&img, &h, w, ht)?;
    let overlay_img = match (&a.overlay, &reference) {
        (Some(_), Some(r)) => Some(overlay(&r.to_gray(), &warped.to_gray(), &valid)?),
        _ => None,
    };
    if is16 {
        warped.save_png16(&a.out)?;
    } else {
        warped.save_png(&a.out)?;
    }
    if let (Some(ov), Some(img)) = (&a.overlay, overlay_img) {
        img.save_png(ov)?;
    }
    println!(
        "wrote {} ({w}x{ht}){}",
        a.out.display(),
        a.overlay
            .as_ref()
            .map(|o| format!(" and overlay {}", o.display()))
            .unwrap_or_default()
    );
    Ok(())
}
