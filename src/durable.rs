//! Durable file writes: a file is replaced atomically (temp file, fsync, rename, fsync of the
//! directory), so a crash leaves the old or the new file, never half of one. The parameter state,
//! the persisted mission and the config files `tune` writes all go through here.

use std::fs;
use std::io::{self, Write};
use std::path::{Path, PathBuf};

/// Temp-file name of [`write_atomic`] for `file_name`: hidden, and unique per process.
fn temp_name(file_name: &std::ffi::OsStr) -> std::ffi::OsString {
    let mut name = std::ffi::OsString::from(".");
    name.push(file_name);
    name.push(format!("{TEMP_MARK}{}", std::process::id()));
    name
}

/// Between the target's name and the writer's pid in a temp-file name.
pub const TEMP_MARK: &str = ".tmp";

/// Write `bytes` to `path` atomically: a temporary file in the same directory, fsync, rename over
/// `path`, fsync the directory. A crash at any point leaves either the old or the new file.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> io::Result<()> {
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
        _ => PathBuf::from("."),
    };
    fs::create_dir_all(&dir)?;
    let file_name = path
        .file_name()
        .ok_or_else(|| io::Error::new(io::ErrorKind::InvalidInput, "path has no file name"))?;
    let tmp = dir.join(temp_name(file_name));
    let result = (|| {
        let mut f = fs::File::create(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()?;
        drop(f);
        fs::rename(&tmp, path)?;
        // Make the rename itself durable.
        #[cfg(unix)]
        fs::File::open(&dir)?.sync_all()?;
        Ok(())
    })();
    if result.is_err() {
        let _ = fs::remove_file(&tmp);
    }
    result
}
