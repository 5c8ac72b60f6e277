//! File output that never leaves a half-written file: write to a temporary sibling, then rename.

use crate::error::{Error, Result};
use std::path::Path;

/// Writes `bytes` to `path` atomically (temp file in the same directory + rename).
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    with_atomic_file(path, |tmp| {
        std::fs::write(tmp, bytes).map_err(|e| Error::io(tmp, e))
    })
}

/// Calls `write(tmp)` to produce the file at a temporary sibling path, then renames it onto
/// `path`. On error the temporary file is removed and `path` is left untouched.
pub fn with_atomic_file(path: &Path, write: impl FnOnce(&Path) -> Result<()>) -> Result<()> {
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    }
    let name = path.file_name().ok_or_else(|| {
        Error::Invalid(format!("output path {} has no file name", path.display()))
    })?;
    let ext = path.extension().and_then(|e| e.to_str()).unwrap_or("tmp");
    let mut tmp_name = std::ffi::OsString::from(".");
    tmp_name.push(name);
    tmp_name.push(format!(".{}.partial.{ext}", std::process::id()));
    let tmp = path.with_file_name(tmp_name);
    match write(&tmp) {
        Ok(()) => std::fs::rename(&tmp, path).map_err(|e| Error::io(path, e)),
        Err(e) => {
            let _ = std::fs::remove_file(&tmp);
            Err(e)
        }
    }
}
