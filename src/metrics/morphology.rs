//! Binary dilation with a square structuring element (the 25×25 κ of seed 000).

/// Dilates `mask` (`width × height`, row-major) with a `size × size` square structuring
/// element centred on each pixel (`size` odd; an even size is treated as `size + 1`).
/// Pixels outside the image count as background. Separable: a running window per row, then
/// per column, so the cost does not depend on `size`.
pub fn dilate_square(mask: &[bool], width: usize, height: usize, size: usize) -> Vec<bool> {
    let r = size / 2;
    if width == 0 || height == 0 {
        return Vec::new();
    }
    let horizontal = dilate_lines(mask, width, height, r, true);
    dilate_lines(&horizontal, width, height, r, false)
}

/// One separable pass: for every line (rows if `along_x`, else columns), a pixel is set when
/// any pixel within `r` of it along the line is set.
fn dilate_lines(src: &[bool], width: usize, height: usize, r: usize, along_x: bool) -> Vec<bool> {
    let mut out = vec![false; width * height];
    let (lines, len) = if along_x {
        (height, width)
    } else {
        (width, height)
    };
    let index = |line: usize, i: usize| {
        if along_x {
            line * width + i
        } else {
            i * width + line
        }
    };
    for line in 0..lines {
        // Distance-to-last-set scan forward and backward.
        let mut last: Option<usize> = None;
        for i in 0..len {
            if src[index(line, i)] {
                last = Some(i);
            }
            if let Some(l) = last {
                if i - l <= r {
                    out[index(line, i)] = true;
                }
            }
        }
        let mut next: Option<usize> = None;
        for i in (0..len).rev() {
            if src[index(line, i)] {
                next = Some(i);
            }
            if let Some(n) = next {
                if n - i <= r {
                    out[index(line, i)] = true;
                }
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Deliberately simple reference: test every offset of the square.
    fn naive(mask: &[bool], w: usize, h: usize, size: usize) -> Vec<bool> {
        let r = (size / 2) as isize;
        let mut out = vec![false; w * h];
        for y in 0..h as isize {
            for x in 0..w as isize {
                'o: for dy in -r..=r {
                    for dx in -r..=r {
                        let (sx, sy) = (x + dx, y + dy);
                        if sx >= 0
                            && sy >= 0
                            && sx < w as isize
                            && sy < h as isize
                            && mask[(sy * w as isize + sx) as usize]
                        {
                            out[(y * w as isize + x) as usize] = true;
                            break 'o;
                        }
                    }
                }
            }
        }
        out
    }

    #[test]
    fn matches_naive_reference_on_random_masks() {
        let (w, h) = (37, 23);
        let mut state = 12345u64;
        for size in [1, 3, 5, 25] {
            let mask: Vec<bool> = (0..w * h)
                .map(|_| {
                    state = state.wrapping_mul(6364136223846793005).wrapping_add(1);
                    (state >> 33).is_multiple_of(17)
                })
                .collect();
            assert_eq!(
                dilate_square(&mask, w, h, size),
                naive(&mask, w, h, size),
                "size {size}"
            );
        }
    }

    #[test]
    fn single_pixel_grows_to_square_clipped_at_border() {
        let (w, h) = (30, 30);
        let mut mask = vec![false; w * h];
        mask[0] = true;
        let d = dilate_square(&mask, w, h, 25);
        // Corner pixel: 13×13 quarter of the 25×25 square stays inside the image.
        assert_eq!(d.iter().filter(|&&b| b).count(), 13 * 13);
    }
}
