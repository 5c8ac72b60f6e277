//! `fusionseg distill` end to end: embed every image (eq. (3.13)), project each trip into the
//! plane, cluster twice, select one image per sub-cluster, and write the embeddings
//! (`embeddings.npy`, `[N, dim]` float32, rows in the order of the selection file's images),
//! the projection (`projection.npy`, `[N, 2]`), `selection.json` and one scatter PNG per trip
//! into the output folder. `even` is the seed's baseline: every N-th image.

use super::cluster::{cluster_trip, DbscanConfig, Subclustering};
use super::encoder::{Encoder, EncoderSource};
use super::images::{collect_trips, Trip};
use super::projection::{project, Method, ProjectionConfig};
use super::scatter::{write_png, TripPlot};
use super::selection::{ImageRecord, SelectionFile, TripRecord, FORMAT};
use super::trustworthiness::trustworthiness;
use crate::backend::Backend;
use crate::error::{Error, Result};
use std::path::{Path, PathBuf};

/// Options of a distillation run.
pub struct DistillConfig {
    /// The `--images` folders.
    pub images: Vec<PathBuf>,
    /// Only images whose stem ends with this (e.g. `_rgb`).
    pub suffix: Option<String>,
    /// The encoder.
    pub encoder: EncoderSource,
    /// Images are resized to this `(width, height)` before encoding.
    pub size: (usize, usize),
    /// Projection method (`None`: the seed's rule by trip length).
    pub projection: Option<Method>,
    /// Projection options.
    pub projection_config: ProjectionConfig,
    /// First round.
    pub dbscan: DbscanConfig,
    /// Second round.
    pub subclustering: Subclustering,
    /// Thumbnails per scatter plot.
    pub thumbnails: usize,
    /// Progress bars.
    pub progress: bool,
}

fn npy_2d(rows: &[Vec<f32>], cols: usize) -> Vec<u8> {
    let mut header = format!(
        "{{'descr': '<f4', 'fortran_order': False, 'shape': ({}, {cols}), }}",
        rows.len()
    );
    let unpadded = 10 + header.len() + 1;
    header.push_str(&" ".repeat((64 - unpadded % 64) % 64));
    header.push('\n');
    let mut out = Vec::with_capacity(10 + header.len() + 4 * rows.len() * cols);
    out.extend_from_slice(b"\x93NUMPY\x01\x00");
    out.extend_from_slice(&(header.len() as u16).to_le_bytes());
    out.extend_from_slice(header.as_bytes());
    for v in rows.iter().flatten() {
        out.extend_from_slice(&v.to_le_bytes());
    }
    out
}

fn absolute(p: &Path) -> Result<PathBuf> {
    std::fs::canonicalize(p).map_err(|e| Error::io(p, e))
}

fn bar(len: usize, what: &str, show: bool) -> indicatif::ProgressBar {
    if !show {
        return indicatif::ProgressBar::hidden();
    }
    let b = indicatif::ProgressBar::new(len as u64);
    b.set_style(
        indicatif::ProgressStyle::with_template("{msg:>12} [{bar:30}] {pos}/{len} {elapsed}<{eta}")
            .expect("valid template")
            .progress_chars("=> "),
    );
    b.set_message(what.to_string());
    b
}

fn scatter_name(trip_index: usize, dir: &Path) -> PathBuf {
    let name = dir
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let clean: String = name
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '_' || c == '-' {
                c
            } else {
                '_'
            }
        })
        .collect();
    PathBuf::from(format!("scatter_{trip_index:03}_{clean}.png"))
}

/// Embeds every image of `trips` (one progress bar over all of them).
pub fn embed_trips(
    trips: &[Trip],
    encoder: &mut Encoder,
    progress: bool,
) -> Result<Vec<Vec<Vec<f32>>>> {
    let total = trips.iter().map(|t| t.images.len()).sum();
    let pb = bar(total, "embedding", progress);
    let mut out = Vec::with_capacity(trips.len());
    for t in trips {
        let mut rows = Vec::with_capacity(t.images.len());
        for img in &t.images {
            rows.push(encoder.embed_file(img)?);
            pb.inc(1);
        }
        out.push(rows);
    }
    pb.finish_and_clear();
    Ok(out)
}

/// Runs the distillation and writes its outputs into `out`; returns the selection.
pub fn distill(cfg: &DistillConfig, backend: &dyn Backend, out: &Path) -> Result<SelectionFile> {
    // Check the parameters before the (long) embedding pass.
    cluster_trip(&[[0.0, 0.0]], &cfg.dbscan, &cfg.subclustering)?;
    let trips = collect_trips(&cfg.images, cfg.suffix.as_deref())?;
    let mut encoder = Encoder::new(&cfg.encoder, backend, cfg.size)?;
    let embeddings = embed_trips(&trips, &mut encoder, cfg.progress)?;
    let pb = bar(trips.len(), "clustering", cfg.progress && trips.len() > 1);
    let mut results = Vec::with_capacity(trips.len());
    for (trip, x) in trips.iter().zip(&embeddings) {
        let method = cfg.projection.unwrap_or(Method::for_trip(x.len()));
        let xy = project(x, method, &cfg.projection_config)
            .map_err(|e| Error::Invalid(format!("{}: {e}", trip.dir.display())))?;
        let clusters = cluster_trip(&xy, &cfg.dbscan, &cfg.subclustering)?;
        let trust = if x.len() > 10 {
            Some(trustworthiness(x, &xy, 5)?)
        } else {
            None
        };
        results.push((method, xy, clusters, trust));
        pb.inc(1);
    }
    pb.finish_and_clear();
    // Everything is computed: write the outputs.
    let mut trip_records = Vec::new();
    let mut images = Vec::new();
    let mut all_xy = Vec::new();
    for (t, (trip, (method, xy, clusters, trust))) in trips.iter().zip(&results).enumerate() {
        let scatter = scatter_name(t, &trip.dir);
        write_png(
            &out.join(&scatter),
            &TripPlot {
                title: trip.dir.display().to_string(),
                points: xy,
                cluster: &clusters.cluster,
                selected: &clusters.selected,
                images: &trip.images,
                thumbnails: cfg.thumbnails,
            },
        )?;
        for (i, path) in trip.images.iter().enumerate() {
            images.push(ImageRecord {
                path: absolute(path)?,
                trip: t,
                xy: Some(xy[i]),
                cluster: clusters.cluster[i],
                subcluster: clusters.cluster[i].map(|_| clusters.subcluster[i]),
                selected: clusters.selected.binary_search(&i).is_ok(),
            });
        }
        trip_records.push(TripRecord {
            dir: absolute(&trip.dir)?,
            images: trip.images.len(),
            projection: Some(*method),
            clusters: clusters.cluster.iter().flatten().max().map_or(0, |m| m + 1),
            selected: clusters.selected.len(),
            trustworthiness: *trust,
            scatter: Some(scatter),
        });
        all_xy.extend(xy.iter().map(|p| p.to_vec()));
    }
    let all: Vec<Vec<f32>> = embeddings.into_iter().flatten().collect();
    crate::io::write_atomic(&out.join("embeddings.npy"), &npy_2d(&all, encoder.dim()))?;
    crate::io::write_atomic(&out.join("projection.npy"), &npy_2d(&all_xy, 2))?;
    let selection = SelectionFile {
        format: FORMAT.into(),
        method: "distill".into(),
        encoder: Some(format!("{} ({})", cfg.encoder.describe(), encoder.kind())),
        dim: Some(encoder.dim()),
        parameters: serde_json::json!({
            "size": [cfg.size.0, cfg.size.1],
            "suffix": cfg.suffix,
            "projection": cfg.projection.map_or("auto".to_string(), |m| format!("{m:?}").to_lowercase()),
            "perplexity": cfg.projection_config.perplexity,
            "neighbours": cfg.projection_config.neighbours,
            "seed": cfg.projection_config.seed,
            "dbscan": cfg.dbscan,
            "subclustering": cfg.subclustering,
            "backend": backend.name(),
        }),
        trips: trip_records,
        images,
    };
    selection.save(&out.join("selection.json"))?;
    Ok(selection)
}

/// The seed's baseline: `count` images spread evenly over all images of the trips (every
/// N-th, `N = total / count`), written as `selection.json` into `out`.
pub fn even(
    images: &[PathBuf],
    suffix: Option<&str>,
    count: usize,
    out: &Path,
) -> Result<SelectionFile> {
    let trips = collect_trips(images, suffix)?;
    let total: usize = trips.iter().map(|t| t.images.len()).sum();
    if count == 0 || count > total {
        return Err(Error::Invalid(format!(
            "--even {count}: must be between 1 and the {total} images found"
        )));
    }
    let picks: Vec<usize> = (0..count).map(|i| i * total / count).collect();
    let mut records = Vec::new();
    let mut trip_records = Vec::new();
    let mut flat = 0;
    for (t, trip) in trips.iter().enumerate() {
        let mut selected = 0;
        for path in &trip.images {
            let sel = picks.binary_search(&flat).is_ok();
            selected += sel as usize;
            records.push(ImageRecord {
                path: absolute(path)?,
                trip: t,
                xy: None,
                cluster: None,
                subcluster: None,
                selected: sel,
            });
            flat += 1;
        }
        trip_records.push(TripRecord {
            dir: absolute(&trip.dir)?,
            images: trip.images.len(),
            projection: None,
            clusters: 0,
            selected,
            trustworthiness: None,
            scatter: None,
        });
    }
    let selection = SelectionFile {
        format: FORMAT.into(),
        method: "even".into(),
        encoder: None,
        dim: None,
        parameters: serde_json::json!({"count": count, "suffix": suffix}),
        trips: trip_records,
        images: records,
    };
    selection.save(&out.join("selection.json"))?;
    Ok(selection)
}
