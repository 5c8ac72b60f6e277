//! Per-frame kinematic pose files (JSON or CSV, format in `docs/tracking.md`).
//!
//! Every record carries a frame index. Frames must be unique and contiguous from the first to
//! the last index: a gap is reported as an error naming the missing frame(s), never silently
//! interpolated.

use super::pose::{MatrixJson, PoseInput, RigidTransform};
use crate::error::{Error, Result};
use glam::{DQuat, DVec3};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// One JSON record: a frame index plus either `camera_from_instrument` or both
/// `localizer_from_endoscope` and `localizer_from_tracker` (row-major 4×4 matrices).
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct PoseRecord {
    /// Frame index.
    pub frame: u64,
    /// ᶜT_I.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub camera_from_instrument: Option<MatrixJson>,
    /// ᴸT_E.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub localizer_from_endoscope: Option<MatrixJson>,
    /// ᴸT_R.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub localizer_from_tracker: Option<MatrixJson>,
}

#[derive(Serialize, Deserialize)]
struct PosesJson {
    poses: Vec<PoseRecord>,
}

/// A validated, contiguous sequence of poses.
#[derive(Clone, Debug, PartialEq)]
pub struct PoseSequence {
    /// `(frame index, pose)` in increasing, contiguous frame order.
    pub frames: Vec<(u64, PoseInput)>,
}

impl PoseSequence {
    /// Sorts, rejects duplicates and gaps; `source` names the file in errors.
    pub fn new(mut frames: Vec<(u64, PoseInput)>, source: &Path) -> Result<Self> {
        if frames.is_empty() {
            return Err(Error::format(source, "no poses"));
        }
        frames.sort_by_key(|f| f.0);
        // Only the count and the first ten missing frames are kept: a gap may be ~2⁶⁴ long.
        let (mut missing, mut first_missing) = (0u64, Vec::new());
        for w in frames.windows(2) {
            if w[0].0 == w[1].0 {
                return Err(Error::format(
                    source,
                    format!("frame {} appears twice", w[0].0),
                ));
            }
            let gap = w[1].0 - w[0].0 - 1;
            missing = missing.saturating_add(gap);
            let room = 10 - first_missing.len() as u64;
            first_missing.extend(w[0].0 + 1..w[0].0 + 1 + gap.min(room));
        }
        if missing > 0 {
            let list: Vec<String> = first_missing.iter().map(|f| f.to_string()).collect();
            return Err(Error::format(
                source,
                format!(
                    "{missing} frame(s) missing between {} and {}: {}{}",
                    frames[0].0,
                    frames.last().unwrap().0,
                    list.join(", "),
                    if missing > 10 { ", …" } else { "" }
                ),
            ));
        }
        Ok(Self { frames })
    }

    /// The pose of `frame`, if present.
    pub fn get(&self, frame: u64) -> Option<&PoseInput> {
        let first = self.frames[0].0;
        frame
            .checked_sub(first)
            .and_then(|i| self.frames.get(i as usize))
            .map(|f| &f.1)
    }

    /// Writes the sequence as JSON (the format [`load_poses`] reads), atomically.
    pub fn save_json(&self, path: &Path) -> Result<()> {
        let poses = self
            .frames
            .iter()
            .map(|&(frame, p)| match p {
                PoseInput::Camera(t) => PoseRecord {
                    frame,
                    camera_from_instrument: Some(t.into()),
                    localizer_from_endoscope: None,
                    localizer_from_tracker: None,
                },
                PoseInput::Navigation {
                    localizer_from_endoscope,
                    localizer_from_tracker,
                } => PoseRecord {
                    frame,
                    camera_from_instrument: None,
                    localizer_from_endoscope: Some(localizer_from_endoscope.into()),
                    localizer_from_tracker: Some(localizer_from_tracker.into()),
                },
            })
            .collect();
        let text = serde_json::to_string_pretty(&PosesJson { poses })
            .map_err(|e| Error::format(path, e.to_string()))?;
        crate::io::write_atomic(path, text.as_bytes())
    }

    /// Writes the sequence as CSV (camera-frame or navigation columns, whichever the first
    /// frame uses; a mixed sequence is an error), atomically.
    pub fn save_csv(&self, path: &Path) -> Result<()> {
        let nav = matches!(self.frames[0].1, PoseInput::Navigation { .. });
        let mut s = String::new();
        s.push_str(if nav { NAV_HEADER } else { CAM_HEADER });
        s.push('\n');
        let fmt = |t: &RigidTransform| {
            let q = t.quat();
            let v = t.translation;
            format!("{},{},{},{},{},{},{}", v.x, v.y, v.z, q.w, q.x, q.y, q.z)
        };
        for (frame, p) in &self.frames {
            match (p, nav) {
                (PoseInput::Camera(t), false) => s.push_str(&format!("{frame},{}\n", fmt(t))),
                (
                    PoseInput::Navigation {
                        localizer_from_endoscope: e,
                        localizer_from_tracker: r,
                    },
                    true,
                ) => s.push_str(&format!("{frame},{},{}\n", fmt(e), fmt(r))),
                _ => {
                    return Err(Error::Invalid(format!(
                        "{}: frame {frame} mixes pose kinds; use JSON",
                        path.display()
                    )))
                }
            }
        }
        crate::io::write_atomic(path, s.as_bytes())
    }
}

/// CSV header for camera-frame poses ᶜT_I (translation in mm, unit quaternion w-first).
pub const CAM_HEADER: &str = "frame,tx,ty,tz,qw,qx,qy,qz";
/// CSV header for navigation poses: `e_*` = ᴸT_E, `r_*` = ᴸT_R.
pub const NAV_HEADER: &str =
    "frame,e_tx,e_ty,e_tz,e_qw,e_qx,e_qy,e_qz,r_tx,r_ty,r_tz,r_qw,r_qx,r_qy,r_qz";

/// Loads a `.json` or `.csv` pose file and validates every transform and the frame sequence.
pub fn load_poses(path: &Path) -> Result<PoseSequence> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .unwrap_or("")
        .to_ascii_lowercase();
    let frames = match ext.as_str() {
        "json" => parse_json(&text, path)?,
        "csv" => parse_csv(&text, path)?,
        _ => return Err(Error::format(path, "pose files must end in .json or .csv")),
    };
    PoseSequence::new(frames, path)
}

fn parse_json(text: &str, path: &Path) -> Result<Vec<(u64, PoseInput)>> {
    let file: PosesJson =
        serde_json::from_str(text).map_err(|e| Error::format(path, e.to_string()))?;
    file.poses
        .iter()
        .map(|r| {
            let what = |f: &str| format!("{}: frame {} `{f}`", path.display(), r.frame);
            let pose = match (
                &r.camera_from_instrument,
                &r.localizer_from_endoscope,
                &r.localizer_from_tracker,
            ) {
                (Some(c), None, None) => {
                    PoseInput::Camera(c.to_transform(&what("camera_from_instrument"))?)
                }
                (None, Some(e), Some(t)) => PoseInput::Navigation {
                    localizer_from_endoscope: e.to_transform(&what("localizer_from_endoscope"))?,
                    localizer_from_tracker: t.to_transform(&what("localizer_from_tracker"))?,
                },
                _ => {
                    return Err(Error::format(
                        path,
                        format!(
                            "frame {}: give either `camera_from_instrument` or both \
                             `localizer_from_endoscope` and `localizer_from_tracker`",
                            r.frame
                        ),
                    ))
                }
            };
            Ok((r.frame, pose))
        })
        .collect()
}

fn parse_csv(text: &str, path: &Path) -> Result<Vec<(u64, PoseInput)>> {
    let mut lines = text
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty() && !l.starts_with('#'));
    let (_, header) = lines
        .next()
        .ok_or_else(|| Error::format(path, "empty CSV"))?;
    let cols: Vec<&str> = header.split(',').map(|c| c.trim()).collect();
    let find = |name: &str| cols.iter().position(|c| *c == name);
    let nav = find("e_tx").is_some();
    let want: Vec<&str> = if nav { NAV_HEADER } else { CAM_HEADER }
        .split(',')
        .collect();
    let idx: Vec<usize> = want
        .iter()
        .map(|w| {
            find(w).ok_or_else(|| {
                Error::format(
                    path,
                    format!("CSV header lacks column `{w}` (need {})", want.join(",")),
                )
            })
        })
        .collect::<Result<_>>()?;
    let mut out = Vec::new();
    for (lineno, line) in lines {
        let fields: Vec<&str> = line.split(',').map(|f| f.trim()).collect();
        let at = |k: usize| -> Result<&str> {
            fields.get(idx[k]).copied().ok_or_else(|| {
                Error::format(
                    path,
                    format!(
                        "line {}: {} fields, column `{}` missing",
                        lineno + 1,
                        fields.len(),
                        want[k]
                    ),
                )
            })
        };
        let frame: u64 = at(0)?.parse().map_err(|_| {
            Error::format(
                path,
                format!(
                    "line {}: bad frame index {:?}",
                    lineno + 1,
                    fields.get(idx[0])
                ),
            )
        })?;
        let num = |k: usize| -> Result<f64> {
            let s = at(k)?;
            s.parse::<f64>().map_err(|_| {
                Error::format(
                    path,
                    format!(
                        "line {} (frame {frame}): `{}` = {s:?} is not a number",
                        lineno + 1,
                        want[k]
                    ),
                )
            })
        };
        let tf = |base: usize, what: &str| -> Result<RigidTransform> {
            let v: Vec<f64> = (base..base + 7).map(num).collect::<Result<_>>()?;
            RigidTransform::from_quat(
                DQuat::from_xyzw(v[4], v[5], v[6], v[3]),
                DVec3::new(v[0], v[1], v[2]),
                &format!("{}: frame {frame} {what}", path.display()),
            )
        };
        let pose = if nav {
            PoseInput::Navigation {
                localizer_from_endoscope: tf(1, "ᴸT_E (e_*)")?,
                localizer_from_tracker: tf(8, "ᴸT_R (r_*)")?,
            }
        } else {
            PoseInput::Camera(tf(1, "ᶜT_I")?)
        };
        out.push((frame, pose));
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tmp(name: &str) -> std::path::PathBuf {
        let d = std::env::temp_dir().join(format!("fusionseg-poses-{}", std::process::id()));
        std::fs::create_dir_all(&d).unwrap();
        d.join(name)
    }

    fn seq() -> PoseSequence {
        let frames = (3..7)
            .map(|f| {
                let t = RigidTransform::from_quat(
                    DQuat::from_rotation_z(0.1 * f as f64),
                    DVec3::new(f as f64, 0.5, 40.0),
                    "t",
                )
                .unwrap();
                (f, PoseInput::Camera(t))
            })
            .collect();
        PoseSequence::new(frames, Path::new("mem")).unwrap()
    }

    #[test]
    fn json_and_csv_round_trip() {
        let s = seq();
        for name in ["p.json", "p.csv"] {
            let p = tmp(name);
            if name.ends_with("json") {
                s.save_json(&p).unwrap()
            } else {
                s.save_csv(&p).unwrap()
            }
            let back = load_poses(&p).unwrap();
            assert_eq!(back.frames.len(), 4);
            for ((fa, a), (fb, b)) in s.frames.iter().zip(&back.frames) {
                assert_eq!(fa, fb);
                let (PoseInput::Camera(a), PoseInput::Camera(b)) = (a, b) else {
                    panic!()
                };
                assert!((a.apply(DVec3::X) - b.apply(DVec3::X)).length() < 1e-9);
            }
            assert!(back.get(5).is_some() && back.get(7).is_none() && back.get(2).is_none());
        }
    }

    #[test]
    fn missing_frame_nan_and_non_rigid_are_reported() {
        let p = tmp("gap.csv");
        std::fs::write(
            &p,
            format!("{CAM_HEADER}\n0,0,0,40,1,0,0,0\n1,0,0,40,1,0,0,0\n3,0,0,40,1,0,0,0\n"),
        )
        .unwrap();
        let e = load_poses(&p).unwrap_err().to_string();
        assert!(e.contains("missing") && e.contains('2'), "{e}");
        std::fs::write(&p, format!("{CAM_HEADER}\n0,NaN,0,40,1,0,0,0\n")).unwrap();
        let e = load_poses(&p).unwrap_err().to_string();
        assert!(e.contains("non-finite") && e.contains("frame 0"), "{e}");
        let p = tmp("bad.json");
        std::fs::write(&p, r#"{"poses":[{"frame":0,"camera_from_instrument":[[2,0,0,0],[0,1,0,0],[0,0,1,40],[0,0,0,1]]}]}"#).unwrap();
        let e = load_poses(&p).unwrap_err().to_string();
        assert!(
            e.contains("not a rigid transform") && e.contains("frame 0"),
            "{e}"
        );
    }
}
