//! One tracked sequence for `fusionseg track`: where its maps come from, the state shared by the
//! sequences of a run (tracker settings, GPU context, ToolNet-C plans per camera size), and the
//! per-sequence loop that writes masks, `results.csv` and — last — `results.json`.

use fusionseg::backend::gpu::GpuContext;
use fusionseg::demo::segmenter::{Compiled, Segmenter};
use fusionseg::error::{Error, Result};
use fusionseg::geometry::{load_poses, Camera, Instrument};
use fusionseg::metrics::seg_files::read_confidence;
use fusionseg::tensor::Tensor;
use fusionseg::tracking::gpu_likelihood::GpuEvaluator;
use fusionseg::tracking::likelihood::ConfidenceMap;
use fusionseg::tracking::tracker::{
    CpuEvaluator, FrameMap, FrameRecord, LikelihoodEvaluator, Tracker, TrackerConfig,
};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// Frame index = the trailing decimal digits of the file stem.
fn frame_index(path: &Path) -> Option<u64> {
    let stem = path.file_stem()?.to_str()?;
    let digits: String = stem
        .chars()
        .rev()
        .take_while(|c| c.is_ascii_digit())
        .collect::<Vec<_>>()
        .into_iter()
        .rev()
        .collect();
    digits.parse().ok()
}

/// Files of `dir` with one of `exts`, keyed by frame index (duplicates are an error, and so is
/// a directory without any such file: `what` names the files sought).
fn index_dir(dir: &Path, exts: &[&str], what: &str) -> Result<BTreeMap<u64, PathBuf>> {
    let mut out = BTreeMap::new();
    for entry in std::fs::read_dir(dir).map_err(|e| Error::io(dir, e))? {
        let p = entry.map_err(|e| Error::io(dir, e))?.path();
        let ext = p
            .extension()
            .and_then(|e| e.to_str())
            .map(|e| e.to_ascii_lowercase());
        if !ext.is_some_and(|e| exts.contains(&e.as_str())) {
            continue;
        }
        if let Some(f) = frame_index(&p) {
            if let Some(prev) = out.insert(f, p.clone()) {
                return Err(Error::Invalid(format!(
                    "frame {f} has two files: {} and {}",
                    prev.display(),
                    p.display()
                )));
            }
        }
    }
    if out.is_empty() {
        return Err(Error::Invalid(format!(
            "{}: no {what} named with a frame index",
            dir.display()
        )));
    }
    Ok(out)
}

fn load_rgb(path: &Path, (cw, ch): (u32, u32)) -> Result<Tensor> {
    let img = image::open(path)
        .map_err(|e| Error::Image {
            path: path.into(),
            msg: e.to_string(),
        })?
        .to_rgb8();
    if img.width() != cw || img.height() != ch {
        return Err(Error::Shape(format!(
            "{}: image is {}×{}, the camera is {}×{}",
            path.display(),
            img.width(),
            img.height(),
            cw,
            ch
        )));
    }
    let (w, h) = (img.width() as usize, img.height() as usize);
    let mut data = vec![0.0f32; 3 * w * h];
    for (i, px) in img.pixels().enumerate() {
        for c in 0..3 {
            data[c * w * h + i] = px[c] as f32;
        }
    }
    Tensor::new([1, 3, h, w], data)
}

/// Writes the CSV of per-frame records.
fn records_csv(records: &[FrameRecord]) -> String {
    let mut s = String::from("frame,mode,err_x_mm,err_y_mm,err_z_mm,pos_x_mm,pos_y_mm,pos_z_mm,max_weight,initialised,unreliable,template_dx,template_dy,template_scale,template_score,mask_pixels,held,tip_occluded\n");
    for r in records {
        let f = r.filter.as_ref();
        let t = r.template.as_ref();
        let opt = |v: Option<String>| v.unwrap_or_default();
        s.push_str(&format!(
            "{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{}\n",
            r.frame,
            serde_json::to_value(r.mode)
                .ok()
                .and_then(|v| v.as_str().map(String::from))
                .unwrap_or_default(),
            r.error_mm[0],
            r.error_mm[1],
            r.error_mm[2],
            r.position_mm[0],
            r.position_mm[1],
            r.position_mm[2],
            opt(f.and_then(|f| f.max_weight).map(|v| v.to_string())),
            opt(f.map(|f| f.initialised.to_string())),
            opt(f.map(|f| f.unreliable.to_string())),
            opt(t.map(|t| t.dx.to_string())),
            opt(t.map(|t| t.dy.to_string())),
            opt(t.map(|t| t.scale.to_string())),
            opt(t.map(|t| t.score.to_string())),
            r.mask_pixels,
            opt(f.map(|f| f.held.to_string())),
            opt(r.tip.map(|c| c.occluded.to_string())),
        ));
    }
    s
}

/// Where the confidence maps of a sequence come from.
pub(super) enum MapSource {
    /// `.npy` maps in a directory.
    Npy(PathBuf),
    /// The segmentation method of `--weights` on the images of a directory.
    Cnn(PathBuf),
    /// No map: the silhouette mode projects the kinematic pose alone.
    Nothing,
}

/// One sequence to track: its inputs and the directory its outputs go to.
pub(super) struct SequenceSpec {
    pub(super) poses: PathBuf,
    pub(super) camera: PathBuf,
    pub(super) instrument: PathBuf,
    pub(super) maps: MapSource,
    pub(super) out: PathBuf,
}

/// What is shared by every sequence of a run: the tracker settings, the backend, the CNN (its
/// plans compiled once per camera size) and the likelihood evaluator's device.
pub(super) struct Session {
    pub(super) cfg: TrackerConfig,
    pub(super) gpu: Option<GpuContext>,
    pub(super) cnn: Option<Segmenter>,
    pub(super) plans: BTreeMap<(u32, u32), Compiled>,
}

/// What one sequence gave.
pub(super) struct SequenceOutcome {
    pub(super) tracked: usize,
    pub(super) skipped: Vec<(u64, String)>,
    pub(super) unreliable: usize,
    pub(super) backend: String,
}

impl Session {
    fn plan(&mut self, (w, h): (u32, u32)) -> Result<&mut Compiled> {
        let seg = self.cnn.as_ref().ok_or_else(|| {
            Error::Invalid("images given but no --weights to segment them".into())
        })?;
        if !self.plans.contains_key(&(w, h)) {
            let (w, h) = (w as usize, h as usize);
            let plan = match &self.gpu {
                Some(ctx) => seg.compile_gpu(ctx, w, h)?,
                None => seg.compile(&fusionseg::backend::cpu::CpuBackend::new(), None, w, h)?,
            };
            self.plans.insert((w as u32, h as u32), plan);
        }
        Ok(self.plans.get_mut(&(w, h)).expect("inserted above"))
    }

    /// Tracks one sequence: per-frame masks, then `results.csv` and `results.json` (written
    /// last, so its presence marks the sequence finished). Bad frames are reported and skipped.
    pub(super) fn track(
        &mut self,
        spec: &SequenceSpec,
        bar: &indicatif::ProgressBar,
    ) -> Result<SequenceOutcome> {
        let camera = Camera::load(&spec.camera)?;
        let instrument = Instrument::load(&spec.instrument)?;
        let poses = load_poses(&spec.poses)?;
        let evaluator: Box<dyn LikelihoodEvaluator> = match &self.gpu {
            Some(ctx) => Box::new(GpuEvaluator::new(ctx.clone())?),
            None => Box::new(CpuEvaluator),
        };
        let cam_size = (camera.width, camera.height);
        let files = match &spec.maps {
            MapSource::Npy(d) => index_dir(d, &["npy", "png"], "confidence maps (.npy, .png)")?,
            MapSource::Cnn(d) => index_dir(
                d,
                &["png", "jpg", "jpeg", "tif", "tiff"],
                "images (.png, .jpg, .tif)",
            )?,
            MapSource::Nothing => BTreeMap::new(),
        };
        let mut tracker = Tracker::new(self.cfg.clone(), camera, &instrument, evaluator)?;
        let masks = spec.out.join("masks");
        std::fs::create_dir_all(&masks).map_err(|e| Error::io(&masks, e))?;
        let mut records = Vec::new();
        let mut skipped: Vec<(u64, String)> = Vec::new();
        for (frame, pose) in &poses.frames {
            let result = (|| -> Result<(fusionseg::geometry::Mask, FrameRecord)> {
                let (w, h, data) = match &spec.maps {
                    MapSource::Npy(d) => {
                        let p = files.get(frame).ok_or_else(|| {
                            Error::Invalid(format!(
                                "no confidence map for frame {frame} in {}",
                                d.display()
                            ))
                        })?;
                        let (v, w, h) = read_confidence(p)?;
                        (w as u32, h as u32, v)
                    }
                    MapSource::Cnn(d) => {
                        let p = files.get(frame).ok_or_else(|| {
                            Error::Invalid(format!("no image for frame {frame} in {}", d.display()))
                        })?;
                        let rgb = load_rgb(p, cam_size)?;
                        let compiled = self.plan(cam_size)?;
                        // A GPU CNN's map stays on the GPU: the particle filter scores it in
                        // place; the CNN and template modes read it back.
                        if compiled.keeps_map_on_gpu() {
                            let mut map = compiled.device_map(&rgb)?;
                            return tracker.process_map(*frame, pose, FrameMap::Device(&mut map));
                        }
                        let out = compiled.run(&rgb)?;
                        let s = out.shape();
                        (s[3] as u32, s[2] as u32, out.plane(0, 1).to_vec())
                    }
                    MapSource::Nothing => {
                        let (w, h) = (cam_size.0.div_ceil(2), cam_size.1.div_ceil(2));
                        (w, h, vec![0.0; (w * h) as usize])
                    }
                };
                let map = ConfidenceMap::new(w, h, &data, &format!("frame {frame}"))?;
                tracker.process(*frame, pose, &map)
            })();
            match result {
                // A mask that cannot be written (full disk) ends the sequence: it is no bad frame.
                Ok((mask, r)) => {
                    mask.write_png(&masks.join(format!("frame_{frame:06}.png")))?;
                    records.push(r)
                }
                Err(e) => {
                    bar.suspend(|| eprintln!("frame {frame}: skipped: {e}"));
                    skipped.push((*frame, e.to_string()));
                }
            }
            bar.inc(1);
        }
        if records.is_empty() {
            return Err(Error::Invalid(format!(
                "no frame could be tracked ({} skipped; first: {})",
                skipped.len(),
                skipped.first().map(|s| s.1.as_str()).unwrap_or("no frames")
            )));
        }
        fusionseg::io::write_atomic(
            &spec.out.join("results.csv"),
            records_csv(&records).as_bytes(),
        )?;
        let json = serde_json::json!({
            "mode": self.cfg.mode,
            "backend": tracker.backend_name(),
            "frames": records,
            "skipped": skipped.iter().map(|(f, e)| serde_json::json!({"frame": f, "error": e})).collect::<Vec<_>>(),
        });
        fusionseg::io::write_atomic(
            &spec.out.join("results.json"),
            serde_json::to_string_pretty(&json)
                .map_err(|e| Error::Invalid(e.to_string()))?
                .as_bytes(),
        )?;
        let unreliable = records
            .iter()
            .filter(|r| r.filter.as_ref().is_some_and(|f| f.unreliable))
            .count();
        Ok(SequenceOutcome {
            tracked: records.len(),
            skipped,
            unreliable,
            backend: tracker.backend_name(),
        })
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn frame_index_from_trailing_digits() {
        use std::path::Path;
        assert_eq!(
            super::frame_index(Path::new("d/frame_000123.npy")),
            Some(123)
        );
        assert_eq!(super::frame_index(Path::new("7.png")), Some(7));
        assert_eq!(super::frame_index(Path::new("x.png")), None);
    }
}
