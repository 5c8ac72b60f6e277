//! PNG plot of a threshold sweep (seed 001 Fig 5.1): every metric against the confidence
//! threshold with each curve's maximum marked and the chosen threshold drawn as a vertical
//! line. Text uses the DejaVu Sans Mono font compiled into the binary, so plotting needs no
//! system fonts.

use super::sweep::SweepResult;
use crate::error::{Error, Result};
use plotters::prelude::*;
use std::path::Path;
use std::sync::Once;

static FONT: &[u8] = include_bytes!("../../assets/fonts/DejaVuSansMono.ttf");
static REGISTER: Once = Once::new();

/// Registers the embedded font under the family name "sans-serif" (once per process). Any
/// plotters drawing with text must call this first: the crate uses plotters' `ab_glyph` text
/// backend, which knows no system fonts.
pub fn register_font() {
    REGISTER.call_once(|| {
        // The embedded font is a valid TrueType file, so registration cannot fail; if it did,
        // text drawing would report the error below.
        let _ = plotters::style::register_font("sans-serif", FontStyle::Normal, FONT);
    });
}

/// Renders the sweep as an RGB image `width × height` (row-major RGB bytes).
pub fn render_sweep(sweep: &SweepResult, width: u32, height: u32) -> Result<Vec<u8>> {
    register_font();
    let mut buf = vec![255u8; (width * height * 3) as usize];
    let err = |e: String| Error::Invalid(format!("plotting the sweep: {e}"));
    {
        let root = BitMapBackend::with_buffer(&mut buf, (width, height)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| err(e.to_string()))?;
        let lo = sweep
            .metrics
            .iter()
            .enumerate()
            .fold(0.0f64, |acc, (m, _)| {
                sweep.means.iter().map(|r| r[m]).fold(acc, f64::min)
            });
        let t0 = *sweep.thresholds.first().unwrap_or(&0.0) as f64;
        let t1 = *sweep.thresholds.last().unwrap_or(&1.0) as f64;
        let mut chart = ChartBuilder::on(&root)
            .caption(
                format!(
                    "{} metrics vs threshold ({} images), best t = {:.2}",
                    match sweep.protocol {
                        super::Protocol::Seed000 => "seed000",
                        super::Protocol::Seed001 => "seed001",
                    },
                    sweep.images,
                    sweep.best_threshold()
                ),
                ("sans-serif", 18),
            )
            .margin(12)
            .x_label_area_size(36)
            .y_label_area_size(48)
            .build_cartesian_2d(t0.min(t1 - 1e-3)..t1.max(t0 + 1e-3), lo.min(0.0)..1.0f64)
            .map_err(|e| err(e.to_string()))?;
        chart
            .configure_mesh()
            .x_desc("confidence threshold")
            .y_desc("mean metric")
            .label_style(("sans-serif", 13))
            .draw()
            .map_err(|e| err(e.to_string()))?;
        let palette = [
            RGBColor(31, 119, 180),
            RGBColor(255, 127, 14),
            RGBColor(44, 160, 44),
            RGBColor(214, 39, 40),
            RGBColor(148, 103, 189),
        ];
        for (m, name) in sweep.metrics.iter().enumerate() {
            let color = palette[m % palette.len()];
            let pts: Vec<(f64, f64)> = sweep
                .thresholds
                .iter()
                .zip(&sweep.means)
                .map(|(&t, r)| (t as f64, r[m]))
                .collect();
            chart
                .draw_series(LineSeries::new(pts.clone(), color.stroke_width(2)))
                .map_err(|e| err(e.to_string()))?
                .label(name.as_str())
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 18, y)], color.stroke_width(2))
                });
            let best = pts
                .iter()
                .copied()
                .fold(pts[0], |b, p| if p.1 > b.1 { p } else { b });
            chart
                .draw_series(std::iter::once(Circle::new(best, 5, color.filled())))
                .map_err(|e| err(e.to_string()))?;
        }
        let bt = sweep.best_threshold() as f64;
        chart
            .draw_series(std::iter::once(PathElement::new(
                vec![(bt, lo.min(0.0)), (bt, 1.0)],
                BLACK.stroke_width(1),
            )))
            .map_err(|e| err(e.to_string()))?;
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .label_font(("sans-serif", 13))
            .position(SeriesLabelPosition::LowerLeft)
            .draw()
            .map_err(|e| err(e.to_string()))?;
        root.present().map_err(|e| err(e.to_string()))?;
    }
    Ok(buf)
}

/// Writes the sweep plot as a PNG (800×500), atomically.
pub fn write_sweep_png(sweep: &SweepResult, path: &Path) -> Result<()> {
    let (w, h) = (800, 500);
    let buf = render_sweep(sweep, w, h)?;
    crate::io::write_png(
        path,
        &buf,
        w as usize,
        h as usize,
        image::ExtendedColorType::Rgb8,
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::metrics::segmentation::SegImage;
    use crate::metrics::sweep::sweep;
    use crate::metrics::Protocol;

    #[test]
    fn renders_with_embedded_font_and_draws_curves() {
        let gt = [true, true, false, false];
        let conf = [0.6f32, 0.9, 0.3, 0.8];
        let im = SegImage {
            confidence: &conf,
            ground_truth: &gt,
            width: 4,
            height: 1,
        };
        let s = sweep(
            &[im],
            &["a".into()],
            &[0.1, 0.5, 0.7, 0.85],
            Protocol::Seed001,
        )
        .unwrap();
        let buf = render_sweep(&s, 400, 300).unwrap();
        // Coloured (non-grey) pixels exist: the curves were drawn.
        let coloured = buf
            .chunks(3)
            .filter(|p| p[0] != p[1] || p[1] != p[2])
            .count();
        assert!(coloured > 100, "only {coloured} coloured pixels");
    }
}
