//! Overlays for figures like seed 000 Figs 5–6 and seed 001 Figs 5.4/5.8: the contours of a
//! prediction and of the ground truth drawn on the frame, and detection boxes.

use image::{Rgb, RgbImage};

/// Colour of predicted contours and boxes (green).
pub const PREDICTION: Rgb<u8> = Rgb([40, 230, 60]);
/// Colour of ground-truth contours and boxes (magenta).
pub const GROUND_TRUTH: Rgb<u8> = Rgb([240, 40, 220]);

/// Whether pixel `(x, y)` of a `w × h` mask lies on the mask's boundary (foreground with a
/// 4-neighbour outside the mask or the image).
fn on_boundary(mask: &[bool], w: usize, h: usize, x: usize, y: usize) -> bool {
    if !mask[y * w + x] {
        return false;
    }
    x == 0
        || y == 0
        || x + 1 == w
        || y + 1 == h
        || !mask[y * w + x - 1]
        || !mask[y * w + x + 1]
        || !mask[(y - 1) * w + x]
        || !mask[(y + 1) * w + x]
}

/// Draws the contour of `mask` (`mask_w × mask_h`, any resolution: it is scaled to the image
/// by nearest neighbour) onto `img` in `colour`.
pub fn draw_contour(
    img: &mut RgbImage,
    mask: &[bool],
    mask_w: usize,
    mask_h: usize,
    colour: Rgb<u8>,
) {
    let (iw, ih) = (img.width() as usize, img.height() as usize);
    if mask.len() != mask_w * mask_h || mask_w == 0 || mask_h == 0 {
        return;
    }
    for y in 0..ih {
        let my = y * mask_h / ih;
        for x in 0..iw {
            let mx = x * mask_w / iw;
            if on_boundary(mask, mask_w, mask_h, mx, my) {
                img.put_pixel(x as u32, y as u32, colour);
            }
        }
    }
}

/// Draws the outline of box `[x, y, w, h]` (image pixels) in `colour`, clipped to the image.
pub fn draw_box(img: &mut RgbImage, bbox: [f64; 4], colour: Rgb<u8>) {
    let (iw, ih) = (img.width() as i64, img.height() as i64);
    if iw == 0 || ih == 0 {
        return;
    }
    let x0 = (bbox[0].floor() as i64).clamp(0, iw - 1);
    let y0 = (bbox[1].floor() as i64).clamp(0, ih - 1);
    let x1 = ((bbox[0] + bbox[2]).ceil() as i64 - 1).clamp(0, iw - 1);
    let y1 = ((bbox[1] + bbox[3]).ceil() as i64 - 1).clamp(0, ih - 1);
    for x in x0..=x1 {
        img.put_pixel(x as u32, y0 as u32, colour);
        img.put_pixel(x as u32, y1 as u32, colour);
    }
    for y in y0..=y1 {
        img.put_pixel(x0 as u32, y as u32, colour);
        img.put_pixel(x1 as u32, y as u32, colour);
    }
}

/// A grey image (values in [0, 1]) as RGB, for drawing on thermal frames.
pub fn gray_to_rgb(values: &[f32], w: u32, h: u32) -> RgbImage {
    RgbImage::from_fn(w, h, |x, y| {
        let v = (values[(y * w + x) as usize].clamp(0.0, 1.0) * 255.0).round() as u8;
        Rgb([v, v, v])
    })
}

/// Places images side by side (same height expected; shorter ones are top-aligned on black).
pub fn side_by_side(images: &[RgbImage]) -> RgbImage {
    let w: u32 = images.iter().map(|i| i.width()).sum();
    let h = images.iter().map(|i| i.height()).max().unwrap_or(0);
    let mut out = RgbImage::new(w.max(1), h.max(1));
    let mut x0 = 0;
    for img in images {
        image::imageops::replace(&mut out, img, x0 as i64, 0);
        x0 += img.width();
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn contour_of_a_square_is_its_border_only() {
        let (w, h) = (6, 6);
        let mut mask = vec![false; w * h];
        for y in 1..5 {
            for x in 1..5 {
                mask[y * w + x] = true;
            }
        }
        let mut img = RgbImage::new(6, 6);
        draw_contour(&mut img, &mask, w, h, PREDICTION);
        let drawn = |x, y| *img.get_pixel(x, y) == PREDICTION;
        assert!(drawn(1, 1) && drawn(4, 2) && drawn(2, 4));
        assert!(!drawn(2, 2) && !drawn(3, 3) && !drawn(0, 0));
    }

    #[test]
    fn boxes_are_clipped_to_the_image() {
        let mut img = RgbImage::new(10, 8);
        draw_box(&mut img, [-3.0, 2.0, 20.0, 3.0], GROUND_TRUTH);
        assert_eq!(*img.get_pixel(0, 2), GROUND_TRUTH);
        assert_eq!(*img.get_pixel(9, 4), GROUND_TRUTH);
        assert_eq!(*img.get_pixel(5, 3), Rgb([0, 0, 0]));
    }
}
