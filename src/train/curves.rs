//! Loss curves: one row per epoch, written as CSV and plotted as a PNG (plotters).

use crate::error::{Error, Result};
use std::path::Path;
use std::sync::Once;

/// The font compiled into the binary (the one `metrics::plot` uses), so plots need no system
/// fonts.
static FONT: &[u8] = include_bytes!("../../assets/fonts/DejaVuSansMono.ttf");
static REGISTER: Once = Once::new();

/// Registers the embedded font as "sans-serif" once per process.
fn register_font() {
    REGISTER.call_once(|| {
        // A valid TrueType file cannot fail to register; if it did, drawing text reports it.
        let _ =
            plotters::style::register_font("sans-serif", plotters::style::FontStyle::Normal, FONT);
    });
}

/// One epoch of a training run.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct CurveRow {
    /// Epoch number (1-based).
    pub epoch: usize,
    /// Learning rate used.
    pub lr: f32,
    /// Mean training loss over the epoch.
    pub train_loss: f64,
    /// Validation loss (NaN when there is no validation set).
    pub val_loss: f64,
    /// Validation mean IoU of the foreground (NaN when not applicable).
    pub val_miou: f64,
    /// Wall-clock seconds of the epoch.
    pub seconds: f64,
}

/// The CSV text of `rows` (header `epoch,lr,train_loss,val_loss,val_miou,seconds`).
pub fn to_csv(rows: &[CurveRow]) -> String {
    let mut s = String::from("epoch,lr,train_loss,val_loss,val_miou,seconds\n");
    for r in rows {
        s.push_str(&format!(
            "{},{},{:.6},{:.6},{:.6},{:.3}\n",
            r.epoch, r.lr, r.train_loss, r.val_loss, r.val_miou, r.seconds
        ));
    }
    s
}

/// Writes the CSV atomically.
pub fn write_csv(path: &Path, rows: &[CurveRow]) -> Result<()> {
    crate::io::write_atomic(path, to_csv(rows).as_bytes())
}

/// Plots training and validation loss (and validation mIoU when present) against the epoch
/// into a 640×400 PNG, rendered in memory and written atomically ([`crate::io::write_png`]).
pub fn write_png(path: &Path, title: &str, rows: &[CurveRow]) -> Result<()> {
    use plotters::prelude::*;
    register_font();
    if rows.is_empty() {
        return Err(Error::Invalid(format!(
            "{}: no epochs to plot",
            path.display()
        )));
    }
    let fail = |e: String| Error::Image {
        path: path.to_path_buf(),
        msg: e,
    };
    let (w, h) = (640u32, 400u32);
    let mut pixels = vec![0u8; (w * h * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut pixels, (w, h)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| fail(e.to_string()))?;
        let finite = |v: f64| v.is_finite();
        let mut ymax = rows
            .iter()
            .flat_map(|r| [r.train_loss, r.val_loss, r.val_miou])
            .filter(|v| finite(*v))
            .fold(0.0f64, f64::max);
        if ymax <= 0.0 {
            ymax = 1.0;
        }
        let xmax = rows.last().map_or(1, |r| r.epoch).max(2);
        let mut chart = ChartBuilder::on(&root)
            .caption(title, ("sans-serif", 20))
            .margin(12)
            .x_label_area_size(32)
            .y_label_area_size(48)
            .build_cartesian_2d(1usize..xmax, 0.0f64..ymax * 1.05)
            .map_err(|e| fail(e.to_string()))?;
        chart
            .configure_mesh()
            .x_desc("epoch")
            .draw()
            .map_err(|e| fail(e.to_string()))?;
        type Series = (&'static str, RGBColor, fn(&CurveRow) -> f64);
        let series: [Series; 3] = [
            ("train loss", BLUE, |r| r.train_loss),
            ("val loss", RED, |r| r.val_loss),
            ("val mIoU", GREEN, |r| r.val_miou),
        ];
        for (name, color, get) in series {
            let pts: Vec<(usize, f64)> = rows
                .iter()
                .map(|r| (r.epoch, get(r)))
                .filter(|p| p.1.is_finite())
                .collect();
            if pts.is_empty() {
                continue;
            }
            chart
                .draw_series(LineSeries::new(pts, color.stroke_width(2)))
                .map_err(|e| fail(e.to_string()))?
                .label(name)
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], color));
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .draw()
            .map_err(|e| fail(e.to_string()))?;
        root.present().map_err(|e| fail(e.to_string()))?;
    }
    // Rendered in memory, then encoded, written, synced and renamed in one checked step.
    crate::io::write_png(
        path,
        &pixels,
        w as usize,
        h as usize,
        image::ExtendedColorType::Rgb8,
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn csv_and_png_are_written() {
        let dir = std::env::temp_dir().join(format!("fusionseg-curves-{}", std::process::id()));
        let rows: Vec<CurveRow> = (1..=4)
            .map(|e| CurveRow {
                epoch: e,
                lr: 1e-3,
                train_loss: 1.0 / e as f64,
                val_loss: 1.2 / e as f64,
                val_miou: if e > 1 { 0.2 * e as f64 } else { f64::NAN },
                seconds: 0.5,
            })
            .collect();
        let csv = to_csv(&rows);
        assert!(csv.starts_with("epoch,lr,train_loss") && csv.lines().count() == 5);
        write_csv(&dir.join("c.csv"), &rows).unwrap();
        write_png(&dir.join("c.png"), "test", &rows).unwrap();
        let png = std::fs::read(dir.join("c.png")).unwrap();
        assert_eq!(&png[1..4], b"PNG");
        assert!(write_png(&dir.join("d.png"), "empty", &[]).is_err());
        std::fs::remove_dir_all(dir).ok();
    }
}
