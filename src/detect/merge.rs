//! Joining the output folders of a sharded `fusionseg detect` (`--shard i/n`, one folder per
//! shard) into one COCO results file and one image list, checked for overlaps and gaps.
//!
//! Every shard lists the same pairs in the same order, so image ids are global: shard `i/n`
//! owns the ids `k` with `k mod n = i`. Each folder's `shard.json` says which slice it was and
//! how many pairs the listing held; `detect_config.json` says which model and settings made it.
//! The merge refuses folders made with different settings, a shard given twice or missing, and
//! any image id that is finished in no folder (a failed or unfinished pair) or in two.

use super::batch::ShardRecord;
use crate::batch::Shard;
use crate::error::{Error, Result};
use crate::metrics::coco::{write_detections, CocoDetection};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// What a merge produced.
#[derive(Clone, Debug, serde::Serialize)]
pub struct MergeOutcome {
    /// Shard folders merged.
    pub shards: usize,
    /// Images in the merged list (= pairs of the listing).
    pub images: usize,
    /// Detections in the merged `detections.json`.
    pub detections: usize,
}

/// One shard folder, read and checked on its own.
struct ShardDir {
    dir: PathBuf,
    shard: Shard,
    record: ShardRecord,
    config: serde_json::Value,
    images: Vec<serde_json::Value>,
    detections: Vec<CocoDetection>,
}

fn read_json<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    serde_json::from_str(&text).map_err(|e| Error::format(path, e.to_string()))
}

impl ShardDir {
    fn read(dir: &Path) -> Result<Self> {
        let record: ShardRecord = read_json(&dir.join("shard.json"))?;
        let shard: Shard = record
            .shard
            .parse()
            .map_err(|e: Error| Error::format(dir.join("shard.json"), e.to_string()))?;
        let images: Vec<serde_json::Value> = read_json(&dir.join("images.json"))?;
        let detections: Vec<CocoDetection> = read_json(&dir.join("detections.json"))?;
        let config = read_json(&dir.join("detect_config.json"))?;
        Ok(Self {
            dir: dir.to_path_buf(),
            shard,
            record,
            config,
            images,
            detections,
        })
    }

    /// Image ids listed in `images.json`, each checked to belong to this shard.
    fn image_ids(&self) -> Result<Vec<u64>> {
        let path = self.dir.join("images.json");
        self.images
            .iter()
            .map(|im| {
                let id = im
                    .get("id")
                    .and_then(serde_json::Value::as_u64)
                    .ok_or_else(|| {
                        Error::format(&path, format!("an entry without an integer id: {im}"))
                    })?;
                if id as usize >= self.record.pairs_total || !self.shard.contains(id as usize) {
                    return Err(Error::format(
                        &path,
                        format!(
                            "image id {id} does not belong to shard {} of {} pairs",
                            self.shard, self.record.pairs_total
                        ),
                    ));
                }
                Ok(id)
            })
            .collect()
    }
}

/// Merges the shard folders `dirs` into `out/detections.json` and `out/images.json` (both
/// sorted by image id, written atomically once every check has passed).
pub fn merge(dirs: &[PathBuf], out: &Path) -> Result<MergeOutcome> {
    if dirs.is_empty() {
        return Err(Error::Invalid("merge: no shard folder given".into()));
    }
    let shards = dirs
        .iter()
        .map(|d| ShardDir::read(d))
        .collect::<Result<Vec<_>>>()?;
    let first = &shards[0];
    let (count, total) = (first.shard.count, first.record.pairs_total);
    let mut by_index: BTreeMap<usize, &ShardDir> = BTreeMap::new();
    for s in &shards {
        if s.config != first.config {
            return Err(Error::Invalid(format!(
                "merge: {} and {} were made with different settings (detect_config.json differs)",
                first.dir.display(),
                s.dir.display()
            )));
        }
        if s.shard.count != count || s.record.pairs_total != total {
            return Err(Error::Invalid(format!(
                "merge: {} is shard {} of {} pairs, but {} is shard {} of {} pairs",
                s.dir.display(),
                s.shard,
                s.record.pairs_total,
                first.dir.display(),
                first.shard,
                total
            )));
        }
        if let Some(other) = by_index.insert(s.shard.index, s) {
            return Err(Error::Invalid(format!(
                "merge: {} and {} are both shard {} (overlap)",
                other.dir.display(),
                s.dir.display(),
                s.shard
            )));
        }
    }
    let missing: Vec<String> = (0..count)
        .filter(|i| !by_index.contains_key(i))
        .map(|i| format!("{i}/{count}"))
        .collect();
    if !missing.is_empty() {
        return Err(Error::Invalid(format!(
            "merge: shard(s) {} are missing (gap)",
            missing.join(", ")
        )));
    }
    let mut owner: BTreeMap<u64, &ShardDir> = BTreeMap::new();
    let mut images = Vec::new();
    for s in &shards {
        for (id, im) in s.image_ids()?.into_iter().zip(&s.images) {
            if let Some(o) = owner.insert(id, s) {
                return Err(Error::Invalid(format!(
                    "merge: image id {id} is listed twice ({} and {})",
                    o.dir.display(),
                    s.dir.display()
                )));
            }
            images.push((id, im.clone()));
        }
    }
    let unfinished: Vec<String> = (0..total as u64)
        .filter(|id| !owner.contains_key(id))
        .map(|id| format!("{id} (shard {}/{count})", id as usize % count))
        .collect();
    if !unfinished.is_empty() {
        return Err(Error::Invalid(format!(
            "merge: {} image(s) have no results (failed or unfinished pairs; rerun detect for \
             their shard): {}{}",
            unfinished.len(),
            unfinished
                .iter()
                .take(10)
                .cloned()
                .collect::<Vec<_>>()
                .join(", "),
            if unfinished.len() > 10 { ", …" } else { "" }
        )));
    }
    let mut detections = Vec::new();
    for s in &shards {
        let path = s.dir.join("detections.json");
        for d in &s.detections {
            if owner.get(&d.image_id).map(|o| o.shard.index) != Some(s.shard.index) {
                return Err(Error::format(
                    &path,
                    format!(
                        "a detection for image id {}, which is not in this shard's images.json",
                        d.image_id
                    ),
                ));
            }
            detections.push(d.clone());
        }
    }
    // Stable: within an image, each shard's order (by score, as detect wrote it) is kept.
    detections.sort_by_key(|d| d.image_id);
    images.sort_by_key(|(id, _)| *id);
    let list: Vec<serde_json::Value> = images.into_iter().map(|(_, im)| im).collect();
    let json = serde_json::to_vec_pretty(&list)
        .map_err(|e| Error::Invalid(format!("image list does not serialise: {e}")))?;
    write_detections(&detections, &out.join("detections.json"))?;
    crate::io::write_atomic(&out.join("images.json"), &json)?;
    Ok(MergeOutcome {
        shards: shards.len(),
        images: list.len(),
        detections: detections.len(),
    })
}
