//! The scatter plot of one trip like seed 001 Figs. 3.32–3.34: projected embeddings coloured
//! by DBSCAN cluster (noise grey), the selected images (one per sub-cluster) marked with ×, and
//! thumbnails of the representatives (the clusters in turns, largest first) beside the plot,
//! each numbered like its × and framed in its cluster's colour.

use crate::error::{Error, Result};
use plotters::prelude::*;
use std::path::{Path, PathBuf};

/// What one trip's plot shows.
pub struct TripPlot<'a> {
    /// Title.
    pub title: String,
    /// Projected points.
    pub points: &'a [[f32; 2]],
    /// DBSCAN cluster of every point.
    pub cluster: &'a [Option<usize>],
    /// Selected points.
    pub selected: &'a [usize],
    /// The image of every point.
    pub images: &'a [PathBuf],
    /// Thumbnails at most.
    pub thumbnails: usize,
}

const WIDTH: u32 = 1280;
const HEIGHT: u32 = 820;
const PLOT_W: u32 = 860;
const THUMB_COLS: u32 = 2;
const THUMB_W: u32 = 190;
const THUMB_H: u32 = 120;

fn colour(cluster: Option<usize>) -> RGBColor {
    const PALETTE: [RGBColor; 10] = [
        RGBColor(31, 119, 180),
        RGBColor(255, 127, 14),
        RGBColor(44, 160, 44),
        RGBColor(214, 39, 40),
        RGBColor(148, 103, 189),
        RGBColor(140, 86, 75),
        RGBColor(227, 119, 194),
        RGBColor(188, 189, 34),
        RGBColor(23, 190, 207),
        RGBColor(31, 60, 120),
    ];
    match cluster {
        Some(c) => PALETTE[c % PALETTE.len()],
        None => RGBColor(150, 150, 150),
    }
}

/// The points to show as thumbnails: the selected points of the clusters taken in turns,
/// largest cluster first (then noise points); at most `plot.thumbnails`.
fn thumbnail_points(plot: &TripPlot) -> Vec<usize> {
    let n_clusters = plot.cluster.iter().flatten().max().map_or(0, |m| m + 1);
    let mut sizes: Vec<(usize, usize)> = (0..n_clusters)
        .map(|c| (plot.cluster.iter().filter(|&&l| l == Some(c)).count(), c))
        .collect();
    sizes.sort_by(|a, b| b.0.cmp(&a.0).then(a.1.cmp(&b.1)));
    let per_cluster: Vec<Vec<usize>> = sizes
        .iter()
        .map(|&(_, c)| {
            plot.selected
                .iter()
                .copied()
                .filter(|&i| plot.cluster[i] == Some(c))
                .collect()
        })
        .collect();
    let rounds = per_cluster.iter().map(Vec::len).max().unwrap_or(0);
    let mut out: Vec<usize> = (0..rounds)
        .flat_map(|r| per_cluster.iter().filter_map(move |v| v.get(r).copied()))
        .collect();
    out.extend(
        plot.selected
            .iter()
            .copied()
            .filter(|&i| plot.cluster[i].is_none()),
    );
    out.truncate(plot.thumbnails);
    out
}

fn thumbnail(path: &Path) -> Result<image::RgbImage> {
    let img = image::open(path).map_err(|e| Error::Image {
        path: path.to_path_buf(),
        msg: e.to_string(),
    })?;
    Ok(img
        .resize(
            THUMB_W - 6,
            THUMB_H - 22,
            image::imageops::FilterType::Triangle,
        )
        .to_rgb8())
}

/// Renders the plot as row-major RGB bytes, `WIDTH × HEIGHT`.
pub fn render(plot: &TripPlot) -> Result<(Vec<u8>, u32, u32)> {
    crate::metrics::plot::register_font();
    let err = |e: String| Error::Invalid(format!("plotting '{}': {e}", plot.title));
    let thumbs = thumbnail_points(plot);
    let mut buf = vec![255u8; (WIDTH * HEIGHT * 3) as usize];
    let mut slots = Vec::new();
    {
        let root = BitMapBackend::with_buffer(&mut buf, (WIDTH, HEIGHT)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| err(e.to_string()))?;
        let (left, right) = root.split_horizontally(PLOT_W);
        let (mut x0, mut x1, mut y0, mut y1) = (f32::MAX, f32::MIN, f32::MAX, f32::MIN);
        for p in plot.points {
            x0 = x0.min(p[0]);
            x1 = x1.max(p[0]);
            y0 = y0.min(p[1]);
            y1 = y1.max(p[1]);
        }
        let pad = |a: f32, b: f32| ((b - a) * 0.05).max(0.5);
        let (px, py) = (pad(x0, x1), pad(y0, y1));
        let n_clusters = plot.cluster.iter().flatten().max().map_or(0, |m| m + 1);
        let caption = format!(
            "{} — {} images, {} clusters, {} selected",
            plot.title,
            plot.points.len(),
            n_clusters,
            plot.selected.len()
        );
        let mut chart = ChartBuilder::on(&left)
            .caption(caption, ("sans-serif", 18))
            .margin(12)
            .x_label_area_size(30)
            .y_label_area_size(40)
            .build_cartesian_2d((x0 - px)..(x1 + px), (y0 - py)..(y1 + py))
            .map_err(|e| err(e.to_string()))?;
        chart
            .configure_mesh()
            .light_line_style(RGBColor(235, 235, 235))
            .label_style(("sans-serif", 12))
            .draw()
            .map_err(|e| err(e.to_string()))?;
        chart
            .draw_series(
                plot.points
                    .iter()
                    .zip(plot.cluster)
                    .map(|(p, &c)| Circle::new((p[0], p[1]), 3, colour(c).mix(0.75).filled())),
            )
            .map_err(|e| err(e.to_string()))?;
        chart
            .draw_series(plot.selected.iter().map(|&i| {
                Cross::new(
                    (plot.points[i][0], plot.points[i][1]),
                    5,
                    BLACK.stroke_width(2),
                )
            }))
            .map_err(|e| err(e.to_string()))?;
        for (k, &i) in thumbs.iter().enumerate() {
            let p = plot.points[i];
            chart
                .draw_series(std::iter::once(
                    EmptyElement::at((p[0], p[1]))
                        + Text::new(
                            format!("{}", k + 1),
                            (6, -16),
                            ("sans-serif", 15).into_font().color(&BLACK),
                        ),
                ))
                .map_err(|e| err(e.to_string()))?;
        }
        right
            .draw(&Text::new(
                "representatives (× in the plot)",
                (10, 14),
                ("sans-serif", 14).into_font(),
            ))
            .map_err(|e| err(e.to_string()))?;
        for (k, &i) in thumbs.iter().enumerate() {
            let (col, row) = (k as u32 % THUMB_COLS, k as u32 / THUMB_COLS);
            let (x, y) = (10 + col * (THUMB_W + 10), 36 + row * (THUMB_H + 8));
            if y + THUMB_H > HEIGHT {
                break;
            }
            let c = colour(plot.cluster[i]);
            right
                .draw(&Rectangle::new(
                    [
                        (x as i32, y as i32),
                        ((x + THUMB_W) as i32, (y + THUMB_H) as i32),
                    ],
                    c.filled(),
                ))
                .map_err(|e| err(e.to_string()))?;
            let label = match plot.cluster[i] {
                Some(cl) => format!("{} · cluster {cl}", k + 1),
                None => format!("{} · noise", k + 1),
            };
            right
                .draw(&Text::new(
                    label,
                    (x as i32 + 4, (y + THUMB_H) as i32 - 17),
                    ("sans-serif", 13).into_font().color(&WHITE),
                ))
                .map_err(|e| err(e.to_string()))?;
            slots.push((i, PLOT_W + x + 3, y + 3));
        }
        root.present().map_err(|e| err(e.to_string()))?;
    }
    let mut canvas = image::RgbImage::from_raw(WIDTH, HEIGHT, buf).expect("buffer size");
    for (i, x, y) in slots {
        let t = thumbnail(&plot.images[i])?;
        image::imageops::overlay(&mut canvas, &t, x as i64, y as i64);
    }
    Ok((canvas.into_raw(), WIDTH, HEIGHT))
}

/// Renders the plot and writes it as a PNG, atomically.
pub fn write_png(path: &Path, plot: &TripPlot) -> Result<()> {
    let (rgb, w, h) = render(plot)?;
    crate::io::with_atomic_file(path, |tmp| {
        image::save_buffer_with_format(
            tmp,
            &rgb,
            w,
            h,
            image::ColorType::Rgb8,
            image::ImageFormat::Png,
        )
        .map_err(|e| Error::Image {
            path: path.to_path_buf(),
            msg: e.to_string(),
        })
    })
}
