//! File output that never leaves a half-written file: write to a temporary sibling
//! (`.NAME.PID.partial.EXT`), flush and sync it, then rename it onto the final name. Every step is
//! checked; on any failure the temporary file is removed and the final name is left untouched.

use crate::error::{Error, Result};
use std::io::Write;
use std::path::{Path, PathBuf};

/// Marker in the name of a temporary sibling: `.NAME.PID.partial.EXT`.
const PARTIAL: &str = ".partial.";

/// Writes `bytes` to `path` atomically (temp file in the same directory, written, flushed and
/// synced, then renamed).
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    with_atomic_file(path, |tmp| write_synced(tmp, bytes))
}

/// Creates `path` with `bytes`, flushed and synced to disk; every step is checked.
fn write_synced(path: &Path, bytes: &[u8]) -> Result<()> {
    let mut f = std::fs::File::create(path).map_err(|e| Error::io(path, e))?;
    f.write_all(bytes).map_err(|e| Error::io(path, e))?;
    f.flush().map_err(|e| Error::io(path, e))?;
    f.sync_all().map_err(|e| Error::io(path, e))
}

/// Saves an `image` crate buffer (8- or 16-bit, any channel layout the PNG encoder takes) as
/// PNG through [`write_png`]: encoded in memory, written, flushed, synced and renamed.
pub fn write_png_image<P>(path: &Path, img: &image::ImageBuffer<P, Vec<P::Subpixel>>) -> Result<()>
where
    P: image::PixelWithColorType,
    [P::Subpixel]: image::EncodableLayout,
{
    use image::EncodableLayout;
    write_png(
        path,
        img.as_raw().as_bytes(),
        img.width() as usize,
        img.height() as usize,
        P::COLOR_TYPE,
    )
}

/// Encodes an image as PNG in memory and writes it atomically. `data` is interleaved, one byte
/// per sample for 8-bit colour types and native-endian `u16` samples for 16-bit ones.
pub fn write_png(
    path: &Path,
    data: &[u8],
    width: usize,
    height: usize,
    color: image::ExtendedColorType,
) -> Result<()> {
    use image::ImageEncoder;
    let (w, h) = (
        u32::try_from(width).map_err(|_| too_wide(path, width, height))?,
        u32::try_from(height).map_err(|_| too_wide(path, width, height))?,
    );
    let want = (color.bits_per_pixel() as usize / 8)
        .checked_mul(width)
        .and_then(|n| n.checked_mul(height));
    if want != Some(data.len()) {
        return Err(Error::Shape(format!(
            "{}: {} bytes of {color:?} samples do not make a {width}×{height} image",
            path.display(),
            data.len()
        )));
    }
    let mut png = Vec::new();
    image::codecs::png::PngEncoder::new(&mut png)
        .write_image(data, w, h, color)
        .map_err(|e| Error::Image {
            path: path.to_path_buf(),
            msg: format!("PNG encoding failed: {e}"),
        })?;
    write_atomic(path, &png)
}

fn too_wide(path: &Path, w: usize, h: usize) -> Error {
    Error::Invalid(format!(
        "{}: a {w}×{h} image is too large for PNG",
        path.display()
    ))
}

/// Calls `write(tmp)` to produce the file at a temporary sibling path, then renames it onto
/// `path`. On error — in `write` or in the rename — the temporary file is removed and `path` is
/// left untouched. `write` should flush and sync what it writes (as [`write_atomic`] does).
pub fn with_atomic_file(path: &Path, write: impl FnOnce(&Path) -> Result<()>) -> Result<()> {
    if path.is_dir() {
        return Err(Error::Invalid(format!(
            "output {} is an existing directory; give a file name",
            path.display()
        )));
    }
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    }
    let name = path.file_name().ok_or_else(|| {
        Error::Invalid(format!("output path {} has no file name", path.display()))
    })?;
    let ext = path.extension().and_then(|e| e.to_str()).unwrap_or("tmp");
    let mut tmp_name = std::ffi::OsString::from(".");
    tmp_name.push(name);
    tmp_name.push(format!(".{}{PARTIAL}{ext}", std::process::id()));
    let tmp = path.with_file_name(tmp_name);
    let result =
        write(&tmp).and_then(|()| std::fs::rename(&tmp, path).map_err(|e| Error::io(path, e)));
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result
}

/// Removes the temporary files (`.NAME.PID.partial.EXT`) that a killed run left in `dir` and its
/// subdirectories: those whose process no longer runs. Returns the files removed. On systems
/// without `/proc` nothing is removed (a live writer cannot be told from a dead one).
pub fn remove_stale_partials(dir: &Path) -> Result<Vec<PathBuf>> {
    let mut removed = Vec::new();
    if !Path::new("/proc/self").exists() || !dir.is_dir() {
        return Ok(removed);
    }
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for entry in std::fs::read_dir(&d).map_err(|e| Error::io(&d, e))? {
            let p = entry.map_err(|e| Error::io(&d, e))?.path();
            if p.is_dir() {
                stack.push(p);
            } else if let Some(pid) = partial_pid(&p) {
                if !Path::new("/proc").join(pid.to_string()).exists() {
                    std::fs::remove_file(&p).map_err(|e| Error::io(&p, e))?;
                    removed.push(p);
                }
            }
        }
    }
    removed.sort();
    Ok(removed)
}

/// The writer's process id when `path` is named like a temporary sibling.
fn partial_pid(path: &Path) -> Option<u32> {
    let name = path.file_name()?.to_str()?;
    let head = name.strip_prefix('.')?;
    let at = head.rfind(PARTIAL)?;
    let (_, pid) = head[..at].rsplit_once('.')?;
    pid.parse().ok()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scratch(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("fusionseg-io-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    fn listing(d: &Path) -> Vec<String> {
        let mut v: Vec<String> = std::fs::read_dir(d)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        v.sort();
        v
    }

    #[test]
    fn a_directory_as_output_is_refused_and_leaves_nothing() {
        let d = scratch("dir");
        std::fs::create_dir(d.join("out.npy")).unwrap();
        let err = write_atomic(&d.join("out.npy"), b"abc").unwrap_err();
        assert!(err.to_string().contains("existing directory"), "{err}");
        assert_eq!(listing(&d), vec!["out.npy"]);
        std::fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn a_failed_rename_removes_the_temporary_file() {
        let d = scratch("rename");
        let target = d.join("x.json");
        // The target becomes a non-empty directory only after the check: the rename fails.
        let r = with_atomic_file(&target, |tmp| {
            write_synced(tmp, b"{}")?;
            std::fs::create_dir(&target).unwrap();
            std::fs::write(target.join("inner"), b"").unwrap();
            Ok(())
        });
        assert!(r.is_err());
        assert_eq!(listing(&d), vec!["x.json"]);
        std::fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn stale_partials_of_dead_processes_are_removed() {
        let d = scratch("stale");
        let live = format!(".a.png.{}.partial.png", std::process::id());
        let dead = ".b.png.4000000000.partial.png".to_string();
        for n in [&live, &dead, &"keep.png".to_string()] {
            std::fs::write(d.join(n), b"").unwrap();
        }
        assert_eq!(partial_pid(&d.join(&dead)), Some(4_000_000_000));
        assert_eq!(partial_pid(&d.join("keep.png")), None);
        let removed = remove_stale_partials(&d).unwrap();
        if Path::new("/proc/self").exists() {
            assert_eq!(removed, vec![d.join(&dead)]);
            assert_eq!(listing(&d), vec![live, "keep.png".to_string()]);
        }
        std::fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn png_round_trips_through_memory_encoding() {
        let d = scratch("png");
        let p = d.join("m.png");
        write_png(
            &p,
            &[0, 255, 7, 9, 1, 2],
            3,
            2,
            image::ExtendedColorType::L8,
        )
        .unwrap();
        let back = image::open(&p).unwrap().to_luma8();
        assert_eq!(back.into_raw(), vec![0, 255, 7, 9, 1, 2]);
        assert!(write_png(&p, &[0; 5], 3, 2, image::ExtendedColorType::L8).is_err());
        std::fs::remove_dir_all(&d).unwrap();
    }
}
