//! The selection file `selection.json` that `fusionseg distill` writes and `fusionseg train
//! wnet --data` reads: every image of every trip with its 2-D position, DBSCAN cluster and
//! sub-cluster, and the selected images (one per sub-cluster, closest to its centroid).

use super::projection::Method;
use crate::error::{Error, Result};
use std::path::{Path, PathBuf};

/// Value of the `format` field.
pub const FORMAT: &str = "fusionseg-distill/1";

/// One trip of the selection.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TripRecord {
    /// The trip's folder (absolute).
    pub dir: PathBuf,
    /// Images in the trip.
    pub images: usize,
    /// Projection used (`None` for an even subsample).
    pub projection: Option<Method>,
    /// DBSCAN clusters (noise points not counted).
    pub clusters: usize,
    /// Images selected from the trip.
    pub selected: usize,
    /// Trustworthiness `T(5)` of the projection (when the trip has more than 10 images).
    pub trustworthiness: Option<f64>,
    /// The scatter plot written for the trip, relative to the selection file.
    pub scatter: Option<PathBuf>,
}

/// One image of the selection.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ImageRecord {
    /// The image file (absolute).
    pub path: PathBuf,
    /// Index into [`SelectionFile::trips`].
    pub trip: usize,
    /// Position in the plane (`None` for an even subsample).
    pub xy: Option<[f32; 2]>,
    /// DBSCAN cluster (`None`: noise, or an even subsample).
    pub cluster: Option<usize>,
    /// Sub-cluster within the DBSCAN cluster.
    pub subcluster: Option<usize>,
    /// Whether the image is selected.
    pub selected: bool,
}

/// The whole selection file.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SelectionFile {
    /// [`FORMAT`].
    pub format: String,
    /// `distill` (embeddings and clustering) or `even` (every N-th image).
    pub method: String,
    /// The encoder (`embedded:wnet-s`, `file:…`), for `distill`.
    pub encoder: Option<String>,
    /// Embedding dimension, for `distill`.
    pub dim: Option<usize>,
    /// The parameters of the run.
    pub parameters: serde_json::Value,
    /// The trips.
    pub trips: Vec<TripRecord>,
    /// Every image, trips in order, images by name.
    pub images: Vec<ImageRecord>,
}

impl SelectionFile {
    /// The selected images, in order.
    pub fn selected(&self) -> impl Iterator<Item = &ImageRecord> {
        self.images.iter().filter(|i| i.selected)
    }

    /// Writes the file as pretty JSON, atomically.
    pub fn save(&self, path: &Path) -> Result<()> {
        let text = serde_json::to_string_pretty(self)
            .map_err(|e| Error::Invalid(format!("selection JSON: {e}")))?;
        crate::io::write_atomic(path, text.as_bytes())
    }

    /// Reads and checks a selection file.
    pub fn load(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        let s: SelectionFile = serde_json::from_str(&text)
            .map_err(|e| Error::format(path, format!("not a selection file: {e}")))?;
        if s.format != FORMAT {
            return Err(Error::format(
                path,
                format!("format '{}', expected '{FORMAT}'", s.format),
            ));
        }
        if let Some(bad) = s.images.iter().find(|i| i.trip >= s.trips.len()) {
            return Err(Error::format(
                path,
                format!(
                    "{} names trip {} of {}",
                    bad.path.display(),
                    bad.trip,
                    s.trips.len()
                ),
            ));
        }
        Ok(s)
    }
}
