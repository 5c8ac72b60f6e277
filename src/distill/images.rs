//! The trips to distil: each `--images` folder is one trip (its images sorted by name), or,
//! when it holds no images itself, each of its sub-folders with images is one (a
//! `fusionseg synth maritime` directory with `trip_NNN/` folders).

use crate::error::{Error, Result};
use std::path::{Path, PathBuf};

/// File extensions read as images (case-insensitive).
pub const IMAGE_EXTENSIONS: [&str; 5] = ["png", "jpg", "jpeg", "tif", "tiff"];

/// One trip: a folder and its images, sorted by file name.
#[derive(Clone, Debug, PartialEq)]
pub struct Trip {
    /// The folder.
    pub dir: PathBuf,
    /// Its images, sorted by name.
    pub images: Vec<PathBuf>,
}

fn is_image(path: &Path, suffix: Option<&str>) -> bool {
    let ext_ok = path
        .extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| IMAGE_EXTENSIONS.contains(&e.to_ascii_lowercase().as_str()));
    let stem_ok = match suffix {
        Some(s) => path
            .file_stem()
            .and_then(|n| n.to_str())
            .is_some_and(|n| n.ends_with(s)),
        None => true,
    };
    ext_ok && stem_ok && path.is_file()
}

fn entries(dir: &Path) -> Result<Vec<PathBuf>> {
    let rd = std::fs::read_dir(dir).map_err(|e| Error::io(dir, e))?;
    let mut v = Vec::new();
    for e in rd {
        v.push(e.map_err(|e| Error::io(dir, e))?.path());
    }
    v.sort();
    Ok(v)
}

/// The trips of the `--images` folders; images are the files with an image extension whose
/// stem ends with `suffix` (e.g. `_rgb`), when given. A folder with neither images nor
/// sub-folders with images is an error naming it.
pub fn collect_trips(dirs: &[PathBuf], suffix: Option<&str>) -> Result<Vec<Trip>> {
    if dirs.is_empty() {
        return Err(Error::Invalid("--images: no folder given".into()));
    }
    let mut trips = Vec::new();
    for dir in dirs {
        if !dir.is_dir() {
            return Err(Error::Invalid(format!(
                "--images {}: not a folder",
                dir.display()
            )));
        }
        let all = entries(dir)?;
        let images: Vec<PathBuf> = all
            .iter()
            .filter(|p| is_image(p, suffix))
            .cloned()
            .collect();
        if !images.is_empty() {
            trips.push(Trip {
                dir: dir.clone(),
                images,
            });
            continue;
        }
        let before = trips.len();
        for sub in all.iter().filter(|p| p.is_dir()) {
            let images: Vec<PathBuf> = entries(sub)?
                .into_iter()
                .filter(|p| is_image(p, suffix))
                .collect();
            if !images.is_empty() {
                trips.push(Trip {
                    dir: sub.clone(),
                    images,
                });
            }
        }
        if trips.len() == before {
            let what = match suffix {
                Some(s) => format!(
                    "no images ({}) whose name ends with '{s}'",
                    IMAGE_EXTENSIONS.join(", ")
                ),
                None => format!("no images ({})", IMAGE_EXTENSIONS.join(", ")),
            };
            return Err(Error::Invalid(format!(
                "--images {}: {what}, in it or in its sub-folders",
                dir.display()
            )));
        }
    }
    Ok(trips)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn touch(p: &Path) {
        std::fs::create_dir_all(p.parent().unwrap()).unwrap();
        std::fs::write(p, b"x").unwrap();
    }

    #[test]
    fn flat_folder_and_trip_folders() {
        let root = std::env::temp_dir().join(format!("fs_distill_images_{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&root);
        touch(&root.join("flat/b.png"));
        touch(&root.join("flat/a.JPG"));
        touch(&root.join("flat/notes.txt"));
        touch(&root.join("synth/trip_001/0000_rgb.png"));
        touch(&root.join("synth/trip_001/0000_mask.png"));
        touch(&root.join("synth/trip_000/0001_rgb.png"));
        touch(&root.join("synth/trip_000/0000_rgb.png"));
        touch(&root.join("synth/calib.json"));
        std::fs::create_dir_all(root.join("empty")).unwrap();

        let flat = collect_trips(&[root.join("flat")], None).unwrap();
        assert_eq!(flat.len(), 1);
        assert_eq!(
            flat[0].images,
            vec![root.join("flat/a.JPG"), root.join("flat/b.png")]
        );

        let synth = collect_trips(&[root.join("synth")], Some("_rgb")).unwrap();
        assert_eq!(synth.len(), 2);
        assert_eq!(synth[0].dir, root.join("synth/trip_000"));
        assert_eq!(
            synth[0].images,
            vec![
                root.join("synth/trip_000/0000_rgb.png"),
                root.join("synth/trip_000/0001_rgb.png")
            ]
        );
        assert_eq!(
            synth[1].images,
            vec![root.join("synth/trip_001/0000_rgb.png")]
        );

        let e = collect_trips(&[root.join("empty")], None)
            .unwrap_err()
            .to_string();
        assert!(e.contains("empty") && e.contains("no images"), "{e}");
        let e = collect_trips(&[root.join("flat")], Some("_rgb"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("'_rgb'"), "{e}");
        let e = collect_trips(&[root.join("missing")], None)
            .unwrap_err()
            .to_string();
        assert!(e.contains("missing") && e.contains("not a folder"), "{e}");
        std::fs::remove_dir_all(&root).unwrap();
    }
}
