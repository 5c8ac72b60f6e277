//! Connected-component labelling with 8-connectivity.

/// One connected component of a binary mask.
#[derive(Debug, Clone, PartialEq)]
pub struct Component {
    /// Label in [`Labels::labels`] (1-based; 0 is background).
    pub label: u32,
    /// Number of pixels.
    pub pixels: u64,
    /// Leftmost column.
    pub x_min: usize,
    /// Topmost row.
    pub y_min: usize,
    /// Rightmost column (inclusive).
    pub x_max: usize,
    /// Bottom row (inclusive).
    pub y_max: usize,
}

impl Component {
    /// The pixel-extent box `[x, y, w, h]` (COCO convention: covers whole pixels).
    pub fn bbox(&self) -> [f64; 4] {
        [
            self.x_min as f64,
            self.y_min as f64,
            (self.x_max - self.x_min + 1) as f64,
            (self.y_max - self.y_min + 1) as f64,
        ]
    }
}

/// A label image and its components, in raster order of each component's first pixel.
#[derive(Debug, Clone)]
pub struct Labels {
    /// Per pixel: 0 for background, else the component label.
    pub labels: Vec<u32>,
    /// The components; `components[i].label == i + 1`.
    pub components: Vec<Component>,
}

/// Labels the 8-connected components of `mask` (`width × height`, row-major) by a flood fill
/// with an explicit stack (no recursion, so any component size is fine).
pub fn label_components(mask: &[bool], width: usize, height: usize) -> Labels {
    let mut labels = vec![0u32; width * height];
    let mut components = Vec::new();
    let mut stack: Vec<usize> = Vec::new();
    for start in 0..mask.len().min(width * height) {
        if !mask[start] || labels[start] != 0 {
            continue;
        }
        let label = components.len() as u32 + 1;
        let mut c = Component {
            label,
            pixels: 0,
            x_min: usize::MAX,
            y_min: usize::MAX,
            x_max: 0,
            y_max: 0,
        };
        labels[start] = label;
        stack.push(start);
        while let Some(i) = stack.pop() {
            let (x, y) = (i % width, i / width);
            c.pixels += 1;
            c.x_min = c.x_min.min(x);
            c.x_max = c.x_max.max(x);
            c.y_min = c.y_min.min(y);
            c.y_max = c.y_max.max(y);
            let y0 = y.saturating_sub(1);
            let y1 = (y + 1).min(height - 1);
            let x0 = x.saturating_sub(1);
            let x1 = (x + 1).min(width - 1);
            for ny in y0..=y1 {
                for nx in x0..=x1 {
                    let j = ny * width + nx;
                    if mask[j] && labels[j] == 0 {
                        labels[j] = label;
                        stack.push(j);
                    }
                }
            }
        }
        components.push(c);
    }
    Labels { labels, components }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(rows: &[&str]) -> (Vec<bool>, usize, usize) {
        let w = rows[0].len();
        let m = rows
            .iter()
            .flat_map(|r| r.chars().map(|c| c == '#'))
            .collect();
        (m, w, rows.len())
    }

    #[test]
    fn diagonal_chain_is_one_component() {
        let (m, w, h) = parse(&["#...", ".#..", "..#.", "...#"]);
        let l = label_components(&m, w, h);
        assert_eq!(l.components.len(), 1);
        assert_eq!(l.components[0].bbox(), [0.0, 0.0, 4.0, 4.0]);
        assert_eq!(l.components[0].pixels, 4);
    }

    #[test]
    fn anti_diagonal_and_separate_blobs() {
        let (m, w, h) = parse(&["...#..#", "..#...#", ".#.....", "#....##"]);
        let l = label_components(&m, w, h);
        // Anti-diagonal chain; the right column pair; the bottom-right pair (not touching
        // the column: row 1 → row 3 skips row 2).
        assert_eq!(l.components.len(), 3);
        assert_eq!(l.components[0].bbox(), [0.0, 0.0, 4.0, 4.0]);
    }

    #[test]
    fn ring_with_hole_and_inner_dot() {
        let (m, w, h) = parse(&["#####", "#...#", "#.#.#", "#...#", "#####"]);
        let l = label_components(&m, w, h);
        assert_eq!(l.components.len(), 2);
        assert_eq!(l.components[0].pixels, 16);
        assert_eq!(l.components[1].pixels, 1);
        assert_eq!(l.labels[2 * 5 + 2], 2);
        assert_eq!(l.labels[5 + 1], 0);
    }

    #[test]
    fn components_touching_every_border() {
        let (m, w, h) = parse(&["#..#", "....", "....", "#..#"]);
        let l = label_components(&m, w, h);
        assert_eq!(l.components.len(), 4);
        let (m, w, h) = parse(&["####", "#..#", "#..#", "####"]);
        assert_eq!(label_components(&m, w, h).components.len(), 1);
    }

    #[test]
    fn empty_and_full_masks() {
        assert!(label_components(&[false; 12], 4, 3).components.is_empty());
        let l = label_components(&[true; 12], 4, 3);
        assert_eq!(l.components.len(), 1);
        assert_eq!(l.components[0].pixels, 12);
    }
}
