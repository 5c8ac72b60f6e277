//! Batch detection over a directory of RGB–thermal pairs (`fusionseg detect`): per trip, the
//! fine alignment is accumulated over the trip's pairs (seed 001 §3.6) and cached; each pair is
//! then warped into the thermal frame, segmented, thresholded and turned into boxes (§5.2).
//! Outputs per pair: `<trip>/<stem>_mask.png`, `<trip>/<stem>_conf.npy` and
//! `<trip>/<stem>_dets.json`; at the end every pair's boxes are gathered into
//! `detections.json` (COCO results) with `images.json` mapping image ids to files, and
//! `shard.json` recording the slice (`fusionseg merge` joins the folders of separate shards).
//! Unreadable images and unpaired files are reported and skipped; finished pairs are skipped
//! on a rerun; `--shard i/n` splits the pairs across machines.

use super::boxes_from_confidence;
use super::rgbt_input::{model_inputs, prepare};
use crate::align::calibration::Calibration;
use crate::align::homography::Homography;
use crate::align::pair::AlignOptions;
use crate::align::raster::Raster;
use crate::align::trip::{TripAligner, TripOptions};
use crate::backend::{Backend, Plan};
use crate::batch::{self, Item, Shard, Summary};
use crate::error::{Error, Result};
use crate::metrics::coco::CocoDetection;
use crate::nn::graph::Graph;
use crate::nn::models::ModelKind;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// One RGB–thermal pair to process.
#[derive(Clone, Debug, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
pub struct PairFiles {
    /// Trip (group sharing one alignment), e.g. the trip directory's name.
    pub trip: String,
    /// File stem used for the outputs.
    pub stem: String,
    /// RGB image.
    pub rgb: PathBuf,
    /// Thermal image (8- or 16-bit).
    pub thermal: PathBuf,
}

/// Pairs found in `input` and problems found while listing.
#[derive(Clone, Debug, Default)]
pub struct PairListing {
    /// Complete pairs, sorted by trip and stem.
    pub pairs: Vec<PairFiles>,
    /// Files without a partner: `(file, what is missing)`.
    pub unpaired: Vec<(String, String)>,
}

/// Lists pairs from a directory (`NNNN_rgb.png` + `NNNN_thermal.png` in the directory itself or
/// in `trip_*` subdirectories, as `fusionseg synth maritime` writes) or from a manifest file
/// with lines `trip,rgb_path,thermal_path` (relative paths are relative to the manifest;
/// `#` starts a comment).
pub fn list_pairs(input: &Path) -> Result<PairListing> {
    if input.is_file() {
        return list_manifest(input);
    }
    let mut listing = PairListing::default();
    let mut dirs = vec![input.to_path_buf()];
    let mut subdirs: Vec<PathBuf> = read_dir_sorted(input)?
        .into_iter()
        .filter(|p| p.is_dir())
        .collect();
    subdirs.sort();
    dirs.extend(subdirs);
    for dir in dirs {
        let Some(trip) = dir.file_name().map_or(Some("trip"), |n| n.to_str()) else {
            listing.unpaired.push((
                dir.to_string_lossy().into_owned(),
                "directory name is not valid UTF-8; rename it".into(),
            ));
            continue;
        };
        let trip = trip.to_string();
        let mut names = std::collections::BTreeSet::new();
        for p in read_dir_sorted(&dir)? {
            match p.file_name().map(|n| n.to_str()) {
                Some(Some(n)) => {
                    names.insert(n.to_string());
                }
                Some(None) => listing.unpaired.push((
                    p.to_string_lossy().into_owned(),
                    "file name is not valid UTF-8; rename it".into(),
                )),
                None => {}
            }
        }
        for name in &names {
            let (stem, other) = if let Some(s) = name.strip_suffix("_rgb.png") {
                (s, format!("{s}_thermal.png"))
            } else if let Some(s) = name.strip_suffix("_thermal.png") {
                (s, format!("{s}_rgb.png"))
            } else {
                continue;
            };
            if !names.contains(&other) {
                listing
                    .unpaired
                    .push((dir.join(name).display().to_string(), format!("no {other}")));
            } else if name.ends_with("_rgb.png") {
                listing.pairs.push(PairFiles {
                    trip: trip.clone(),
                    stem: stem.to_string(),
                    rgb: dir.join(name),
                    thermal: dir.join(other),
                });
            }
        }
    }
    listing.pairs.sort();
    if listing.pairs.is_empty() && listing.unpaired.is_empty() {
        return Err(Error::Invalid(format!(
            "{}: no NNNN_rgb.png / NNNN_thermal.png pairs found",
            input.display()
        )));
    }
    checked(listing, input)
}

/// Refuses a listing without any complete pair (naming what was wrong with the first files) or
/// with two pairs that would write the same outputs (same trip and stem).
fn checked(listing: PairListing, input: &Path) -> Result<PairListing> {
    if listing.pairs.is_empty() {
        let why: Vec<String> = listing
            .unpaired
            .iter()
            .take(3)
            .map(|(f, w)| format!("{f}: {w}"))
            .collect();
        return Err(Error::Invalid(format!(
            "{}: no complete RGB–thermal pair ({} problem(s); {}{})",
            input.display(),
            listing.unpaired.len(),
            why.join("; "),
            if listing.unpaired.len() > 3 {
                "; …"
            } else {
                ""
            }
        )));
    }
    let mut seen: BTreeMap<(&str, &str), &PairFiles> = BTreeMap::new();
    for p in &listing.pairs {
        if let Some(first) = seen.insert((&p.trip, &p.stem), p) {
            return Err(Error::Invalid(format!(
                "{}: {} and {} would both write trip {}, stem {} (rename one)",
                input.display(),
                first.rgb.display(),
                p.rgb.display(),
                p.trip,
                p.stem
            )));
        }
    }
    Ok(listing)
}

fn read_dir_sorted(dir: &Path) -> Result<Vec<PathBuf>> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(dir)
        .map_err(|e| Error::io(dir, e))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .collect();
    v.sort();
    Ok(v)
}

fn list_manifest(path: &Path) -> Result<PairListing> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    let text = String::from_utf8(bytes).map_err(|_| {
        Error::format(
            path,
            "--pairs is neither a directory nor a text manifest (the file is not UTF-8 text); \
             give a directory of NNNN_rgb.png / NNNN_thermal.png pairs or a manifest of \
             'trip,rgb_path,thermal_path' lines",
        )
    })?;
    let base = path.parent().unwrap_or(Path::new("."));
    let mut listing = PairListing::default();
    for (i, line) in text.lines().enumerate() {
        let line = line.split('#').next().unwrap_or("").trim();
        if line.is_empty() {
            continue;
        }
        let f: Vec<&str> = line.split(',').map(str::trim).collect();
        if f.len() != 3 || f.iter().any(|s| s.is_empty()) {
            return Err(Error::format(
                path,
                format!(
                    "line {}: expected 'trip,rgb_path,thermal_path', got '{line}'",
                    i + 1
                ),
            ));
        }
        if f[0] == "." || f[0] == ".." || f[0].contains(['/', '\\']) {
            return Err(Error::format(
                path,
                format!(
                    "line {}: trip '{}' must be a plain name (it names an output folder)",
                    i + 1,
                    f[0]
                ),
            ));
        }
        let (rgb, thermal) = (base.join(f[1]), base.join(f[2]));
        let missing: Vec<&Path> = [&rgb, &thermal]
            .into_iter()
            .filter(|p| !p.exists())
            .map(PathBuf::as_path)
            .collect();
        if !missing.is_empty() {
            let m: Vec<String> = missing.iter().map(|p| p.display().to_string()).collect();
            listing.unpaired.push((
                format!("line {}", i + 1),
                format!("missing {}", m.join(", ")),
            ));
            continue;
        }
        let stem = rgb
            .file_stem()
            .map(|s| s.to_string_lossy().trim_end_matches("_rgb").to_string())
            .unwrap_or_else(|| format!("pair{i:05}"));
        listing.pairs.push(PairFiles {
            trip: f[0].to_string(),
            stem,
            rgb,
            thermal,
        });
    }
    if listing.pairs.is_empty() && listing.unpaired.is_empty() {
        return Err(Error::format(
            path,
            "the manifest lists no pair (expected 'trip,rgb_path,thermal_path' lines)",
        ));
    }
    checked(listing, path)
}

/// Settings of a batch detection run.
#[derive(Clone, Debug)]
pub struct DetectSettings {
    /// Rig calibration for the pre-alignment.
    pub calibration: Calibration,
    /// Binarisation threshold of the confidence map.
    pub threshold: f32,
    /// Smallest component kept as a box (pixels).
    pub min_pixels: u64,
    /// Trip-accumulation options.
    pub trip: TripOptions,
    /// Job-array slice.
    pub shard: Shard,
    /// Show progress bars.
    pub progress: bool,
}

/// Result of a batch detection run.
#[derive(Debug, Serialize)]
pub struct DetectOutcome {
    /// Per-pair processing summary (processed, skipped, failed).
    pub summary: Summary,
    /// Files without a partner, reported and skipped.
    pub unpaired: Vec<(String, String)>,
    /// Trips whose alignment failed (their pairs use the calibration alone).
    pub alignment_failures: Vec<(String, String)>,
    /// Detections gathered into `detections.json`.
    pub detections: usize,
}

/// Runs batch detection of `listing` with `model` (`kind`, loaded graph) into `out`.
pub fn run(
    listing: &PairListing,
    kind: ModelKind,
    model: &Graph,
    backend: &dyn Backend,
    s: &DetectSettings,
    out: &Path,
) -> Result<DetectOutcome> {
    super::rgbt_input::check_model(kind)?;
    std::fs::create_dir_all(out).map_err(|e| Error::io(out, e))?;
    crate::io::remove_stale_partials(out)?;
    RunConfig::new(kind, model, s).check_or_store(out)?;
    let mut by_trip: BTreeMap<&str, Vec<&PairFiles>> = BTreeMap::new();
    for p in &listing.pairs {
        by_trip.entry(&p.trip).or_default().push(p);
    }
    let mut alignments: BTreeMap<String, Homography> = BTreeMap::new();
    let mut alignment_failures = Vec::new();
    let prealign = s.calibration.homography_rgb_to_thermal()?;
    for (trip, pairs) in &by_trip {
        match trip_alignment(trip, pairs, s, out) {
            Ok(h) => {
                alignments.insert(trip.to_string(), h);
            }
            Err(e) => {
                alignment_failures.push((trip.to_string(), e.to_string()));
                alignments.insert(trip.to_string(), prealign);
            }
        }
    }
    let items: Vec<Item<&PairFiles>> = listing
        .pairs
        .iter()
        .map(|p| Item {
            name: format!("{}/{}", p.trip, p.stem),
            outputs: outputs_of(out, p).to_vec(),
            payload: p,
        })
        .collect();
    let mut plans: BTreeMap<(usize, usize), Box<dyn Plan>> = BTreeMap::new();
    let summary = batch::run(items, s.shard, "detect", s.progress, |item| {
        let p = item.payload;
        let rgb = Raster::load(&p.rgb)?;
        let thermal = Raster::load(&p.thermal)?;
        check_camera_size(&p.rgb, &rgb, &s.calibration.rgb, "rgb")?;
        check_camera_size(&p.thermal, &thermal, &s.calibration.thermal, "thermal")?;
        let h = &alignments[&p.trip];
        let size = (thermal.width, thermal.height);
        let prepared = prepare(&rgb, &thermal, h, size)?;
        let x = model_inputs(kind, &prepared)?;
        let plan = match plans.entry(size) {
            std::collections::btree_map::Entry::Occupied(e) => e.into_mut(),
            std::collections::btree_map::Entry::Vacant(e) => {
                let shapes: Vec<_> = x.iter().map(|t| t.shape()).collect();
                e.insert(backend.compile(model, &shapes)?)
            }
        };
        let refs: Vec<_> = x.iter().collect();
        let y = plan.run(&refs)?;
        let conf = kind.confidence(y.into_iter().next().expect("one output"));
        let (w, hh) = (conf.w(), conf.h());
        let boxes = boxes_from_confidence(conf.data(), w, hh, s.threshold, s.min_pixels)?;
        let [mask_path, conf_path, dets_path] = outputs_of(out, p);
        // From here on only writes: an error is no bad pair but a full disk or the like.
        let abort = batch::ItemError::Abort;
        let mask: Vec<u8> = conf
            .data()
            .iter()
            .map(|&v| if v > s.threshold { 255 } else { 0 })
            .collect();
        crate::io::write_png(&mask_path, &mask, w, hh, image::ExtendedColorType::L8)
            .map_err(abort)?;
        conf.write_npy(&conf_path).map_err(abort)?;
        // The dets file is written last: its presence marks the pair finished.
        let json = serde_json::to_vec(&boxes.iter().map(|b| (b.bbox, b.score)).collect::<Vec<_>>())
            .map_err(|e| Error::Invalid(format!("detections do not serialise: {e}")))?;
        crate::io::write_atomic(&dets_path, &json).map_err(abort)
    });
    // A run that stopped, or in which every pair failed, leaves the gathered files as they were.
    if let Some((pair, e)) = &summary.aborted {
        return Err(Error::Invalid(format!("detect stopped at {pair}: {e}")));
    }
    if summary.done == 0 && summary.skipped_existing == 0 && !summary.failed.is_empty() {
        return Err(Error::Invalid(format!(
            "detect: every one of the {} pair(s) failed; first: {}: {}",
            summary.failed.len(),
            summary.failed[0].0,
            summary.failed[0].1
        )));
    }
    let detections = gather(listing, s.shard, out)?;
    Ok(DetectOutcome {
        summary,
        unpaired: listing.unpaired.clone(),
        alignment_failures,
        detections,
    })
}

/// The settings that shape a run's outputs, stored as `<out>/detect_config.json` by the first
/// run into a folder; a later run (a resume, another shard) with other settings is refused so
/// that one folder never mixes results of different models or thresholds.
#[derive(Serialize)]
struct RunConfig {
    model: String,
    /// CRC-32 of the parameters' names, shapes and values.
    weights_crc32: String,
    threshold: f32,
    min_pixels: u64,
    min_correspondences: usize,
    calibration: Calibration,
}

impl RunConfig {
    fn new(kind: ModelKind, model: &Graph, s: &DetectSettings) -> Self {
        let mut crc = crc32fast::Hasher::new();
        for t in crate::nn::weights::named_tensors(model) {
            crc.update(t.name.as_bytes());
            for d in &t.shape {
                crc.update(&(*d as u64).to_le_bytes());
            }
            for v in &t.data {
                crc.update(&v.to_le_bytes());
            }
        }
        Self {
            model: kind.name().to_string(),
            weights_crc32: format!("{:08x}", crc.finalize()),
            threshold: s.threshold,
            min_pixels: s.min_pixels,
            min_correspondences: s.trip.min_correspondences,
            calibration: s.calibration.clone(),
        }
    }

    /// Stores the configuration in `out`, or checks it against the one stored there.
    fn check_or_store(&self, out: &Path) -> Result<()> {
        let path = out.join("detect_config.json");
        let mine = serde_json::to_value(self)
            .map_err(|e| Error::Invalid(format!("run configuration does not serialise: {e}")))?;
        if !path.exists() {
            let text = serde_json::to_vec_pretty(&mine)
                .map_err(|e| Error::Invalid(format!("run configuration: {e}")))?;
            return crate::io::write_atomic(&path, &text);
        }
        let text = std::fs::read_to_string(&path).map_err(|e| Error::io(&path, e))?;
        let stored: serde_json::Value = serde_json::from_str(&text)
            .map_err(|e| Error::format(&path, format!("bad run configuration: {e}")))?;
        let differ: Vec<String> = mine
            .as_object()
            .into_iter()
            .flatten()
            .filter(|(k, v)| stored.get(k.as_str()) != Some(v))
            .map(|(k, v)| {
                let was = stored.get(k.as_str()).map_or("nothing".into(), short);
                format!("{k}: {was} there, {} now", short(v))
            })
            .collect();
        if differ.is_empty() {
            return Ok(());
        }
        Err(Error::format(
            &path,
            format!(
                "this output folder was made with other settings ({}); give a new --out, or \
                 the settings it was made with",
                differ.join("; ")
            ),
        ))
    }
}

/// A JSON value for a message: numbers and strings as they are, objects as `{…}`.
fn short(v: &serde_json::Value) -> String {
    match v {
        serde_json::Value::Object(_) => "{…}".into(),
        other => other.to_string(),
    }
}

/// Refuses an image whose size is not the one the calibration gives its camera.
fn check_camera_size(
    path: &Path,
    img: &Raster,
    cam: &crate::align::calibration::CameraParams,
    which: &str,
) -> Result<()> {
    if (img.width, img.height) != (cam.width as usize, cam.height as usize) {
        return Err(Error::Shape(format!(
            "{}: image is {}×{} but the calibration's {which} camera is {}×{}",
            path.display(),
            img.width,
            img.height,
            cam.width,
            cam.height
        )));
    }
    Ok(())
}

/// `[mask.png, conf.npy, dets.json]` of a pair.
fn outputs_of(out: &Path, p: &PairFiles) -> [PathBuf; 3] {
    let dir = out.join(&p.trip);
    [
        dir.join(format!("{}_mask.png", p.stem)),
        dir.join(format!("{}_conf.npy", p.stem)),
        dir.join(format!("{}_dets.json", p.stem)),
    ]
}

/// The trip's RGB→thermal homography, from `<out>/<trip>/alignment.json` when a previous run
/// cached it, else accumulated over the trip's readable pairs (eq. (3.10)) and cached.
fn trip_alignment(
    trip: &str,
    pairs: &[&PairFiles],
    s: &DetectSettings,
    out: &Path,
) -> Result<Homography> {
    let cache = out.join(trip).join("alignment.json");
    if cache.exists() {
        return Homography::load_json(&cache);
    }
    let mut aligner = TripAligner::new(
        AlignOptions {
            calibration: Some(s.calibration.clone()),
            ..AlignOptions::default()
        },
        s.trip,
    );
    // Unreadable pairs are also reported by the per-pair pass; here they add nothing, but the
    // first reason is kept for the message when no pair could be used.
    let mut first_error: Option<String> = None;
    for p in pairs {
        let added = Raster::load(&p.rgb)
            .and_then(|rgb| Ok((rgb, Raster::load(&p.thermal)?)))
            .and_then(|(rgb, thermal)| aligner.add_pair(&rgb, &thermal));
        match added {
            Ok(_) if aligner.is_ready() => break,
            Ok(_) => {}
            Err(e) => {
                first_error.get_or_insert_with(|| format!("{}: {e}", p.stem));
            }
        }
    }
    if aligner.is_empty() {
        return Err(Error::Invalid(format!(
            "trip {trip}: no pair could be aligned (first problem: {})",
            first_error.as_deref().unwrap_or("no pairs")
        )));
    }
    let est = aligner.estimate()?;
    est.full.save_json(&cache)?;
    Ok(est.full)
}

/// What `shard.json` records of a run, for `fusionseg merge`: which slice of how many pairs
/// this folder was asked for.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ShardRecord {
    /// The `--shard` of the run (`i/n`).
    pub shard: String,
    /// Pairs in the whole listing (image ids are `0..pairs_total`).
    pub pairs_total: usize,
    /// The image ids this shard is responsible for.
    pub image_ids: Vec<u64>,
}

/// Gathers every finished pair's boxes into `detections.json` (COCO results, image ids in
/// listing order) and `images.json` (id → files), and records the shard in `shard.json`;
/// returns the number of detections.
fn gather(listing: &PairListing, shard: Shard, out: &Path) -> Result<usize> {
    let mut dets = Vec::new();
    let mut images = Vec::new();
    for (id, p) in listing.pairs.iter().enumerate() {
        let path = &outputs_of(out, p)[2];
        if !path.exists() {
            continue;
        }
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        let boxes: Vec<([f64; 4], f64)> = serde_json::from_str(&text)
            .map_err(|e| Error::format(path, format!("bad detections: {e}")))?;
        for (bbox, score) in boxes {
            dets.push(CocoDetection {
                image_id: id as u64,
                category_id: 1,
                bbox,
                score,
            });
        }
        images.push(
            serde_json::json!({"id": id, "trip": p.trip, "rgb": p.rgb, "thermal": p.thermal}),
        );
    }
    crate::metrics::coco::write_detections(&dets, &out.join("detections.json"))?;
    let json = serde_json::to_vec_pretty(&images)
        .map_err(|e| Error::Invalid(format!("image list does not serialise: {e}")))?;
    crate::io::write_atomic(&out.join("images.json"), &json)?;
    let record = ShardRecord {
        shard: shard.to_string(),
        pairs_total: listing.pairs.len(),
        image_ids: (0..listing.pairs.len())
            .filter(|&i| shard.contains(i))
            .map(|i| i as u64)
            .collect(),
    };
    let json = serde_json::to_vec_pretty(&record)
        .map_err(|e| Error::Invalid(format!("shard record does not serialise: {e}")))?;
    crate::io::write_atomic(&out.join("shard.json"), &json)?;
    Ok(dets.len())
}
