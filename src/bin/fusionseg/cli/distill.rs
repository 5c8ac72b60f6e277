//! `fusionseg distill`: dataset distillation of image trips (seed 001 §3.5, see
//! [`fusionseg::distill`]), or with `--even N` the seed's baseline of every N-th image.

use fusionseg::backend::select::select_with_reason;
use fusionseg::distill::affinity::AffinityConfig;
use fusionseg::distill::cluster::{DbscanConfig, Subclustering};
use fusionseg::distill::encoder::EncoderSource;
use fusionseg::distill::pipeline::{distill, even, DistillConfig};
use fusionseg::distill::projection::{Method, ProjectionConfig};
use fusionseg::distill::selection::SelectionFile;
use fusionseg::error::{Error, Result};
use std::path::PathBuf;

/// Arguments of `fusionseg distill`.
#[derive(clap::Args)]
pub struct Args {
    /// Folders of images, one trip each; a folder without images of its own contributes each
    /// sub-folder with images as a trip (e.g. a `fusionseg synth maritime` directory).
    #[arg(long, required = true, num_args = 1..)]
    images: Vec<PathBuf>,
    /// Only images whose file stem ends with this (e.g. `_rgb` in a synth directory).
    #[arg(long)]
    suffix: Option<String>,
    /// Output folder: embeddings.npy, projection.npy, selection.json, scatter_*.png.
    #[arg(long)]
    out: PathBuf,
    /// Encoder: a model with embedded weights (wnet-s: its RGB encoder; unet-s3; unet-s,
    /// thermal, on luma) or a .safetensors file of a known model (a GMNet file embeds with its RGB
    /// ResNet, an RTFNet file with its thermal ResNet; CMX and SA-Gate are refused).
    #[arg(long, default_value = "wnet-s")]
    encoder: String,
    /// Images are resized to WIDTHxHEIGHT before encoding.
    #[arg(long, default_value = "160x128", value_parser = parse_size)]
    size: (usize, usize),
    /// auto (t-SNE above 100 images per trip, UMAP otherwise), tsne or umap.
    #[arg(long, default_value = "auto")]
    projection: String,
    /// t-SNE perplexity.
    #[arg(long, default_value_t = 30.0)]
    perplexity: f32,
    /// UMAP neighbours.
    #[arg(long, default_value_t = 15)]
    neighbours: usize,
    /// DBSCAN ε in the projected plane (seed 001: 2.1).
    #[arg(long, default_value_t = 2.1)]
    eps: f32,
    /// DBSCAN minimum samples, the point included (seed 001: 1, outliers are kept).
    #[arg(long, default_value_t = 1)]
    min_samples: usize,
    /// Second round: affinity (Affinity Propagation) or kmeans.
    #[arg(long, default_value = "affinity")]
    subclusters: String,
    /// Affinity Propagation damping (seed 001: 0.65).
    #[arg(long, default_value_t = 0.65)]
    damping: f64,
    /// K-Means reduction factor f_r: K = ⌈N_c / f_r⌉ per cluster.
    #[arg(long, default_value_t = 10.0)]
    reduction: f32,
    /// Seed of the projections' initial layouts.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Thumbnails per scatter plot.
    #[arg(long, default_value_t = 12)]
    thumbnails: usize,
    /// Instead of distilling, select N images spread evenly over all trips (every N-th).
    #[arg(long)]
    even: Option<usize>,
    /// `cpu`, `gpu` or `auto`.
    #[arg(long, default_value = "auto")]
    backend: String,
    /// No progress bars.
    #[arg(long)]
    quiet: bool,
}

fn parse_size(s: &str) -> std::result::Result<(usize, usize), String> {
    let (w, h) = s
        .split_once(['x', 'X'])
        .ok_or_else(|| format!("size '{s}' is not WIDTHxHEIGHT"))?;
    let p = |v: &str| {
        v.trim()
            .parse::<usize>()
            .map_err(|_| format!("bad size '{s}'"))
    };
    Ok((p(w)?, p(h)?))
}

fn summary(s: &SelectionFile, out: &std::path::Path) {
    for t in &s.trips {
        let proj = t
            .projection
            .map_or("-".to_string(), |m| format!("{m:?}").to_lowercase());
        let trust = t
            .trustworthiness
            .map_or(String::new(), |v| format!(", trustworthiness {v:.3}"));
        println!(
            "{}: {} images → {} selected ({proj}, {} clusters{trust})",
            t.dir.display(),
            t.images,
            t.selected,
            t.clusters
        );
    }
    let total = s.images.len();
    let selected = s.selected().count();
    println!(
        "{selected} of {total} images selected (reduction ×{:.1}); wrote {}",
        total as f64 / selected.max(1) as f64,
        out.join("selection.json").display()
    );
}

/// Runs `fusionseg distill`.
pub fn run(a: Args) -> Result<()> {
    if let Some(n) = a.even {
        let s = even(&a.images, a.suffix.as_deref(), n, &a.out)?;
        summary(&s, &a.out);
        return Ok(());
    }
    let subclustering = match a.subclusters.to_ascii_lowercase().as_str() {
        "affinity" | "ap" | "affinity-propagation" => {
            Subclustering::AffinityPropagation(AffinityConfig {
                damping: a.damping,
                ..AffinityConfig::default()
            })
        }
        "kmeans" | "k-means" => Subclustering::KMeans {
            reduction: a.reduction,
        },
        other => {
            return Err(Error::Invalid(format!(
                "--subclusters '{other}': expected affinity or kmeans"
            )))
        }
    };
    let projection = match a.projection.to_ascii_lowercase().as_str() {
        "auto" => None,
        other => Some(Method::parse(other)?),
    };
    let cfg = DistillConfig {
        images: a.images,
        suffix: a.suffix,
        encoder: EncoderSource::parse(&a.encoder)?,
        size: a.size,
        projection,
        projection_config: ProjectionConfig {
            perplexity: a.perplexity,
            neighbours: a.neighbours,
            seed: a.seed,
        },
        dbscan: DbscanConfig {
            eps: a.eps,
            min_samples: a.min_samples,
        },
        subclustering,
        thumbnails: a.thumbnails,
        progress: !a.quiet,
    };
    let sel = select_with_reason(&a.backend)?;
    if !a.quiet {
        eprintln!("backend: {}", sel.reason);
    }
    let s = distill(&cfg, sel.backend.as_ref(), &a.out)?;
    summary(&s, &a.out);
    Ok(())
}
