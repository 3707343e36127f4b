//! Durable state of `depthpilot run`: the parameters set from a ground station and the accepted
//! mission, each rewritten atomically (temp file, fsync, rename) when it changes.

use std::fs;
use std::io::{self, Write};
use std::path::{Path, PathBuf};

use crate::daemon::Daemon;
use crate::params::file::save_state;

/// File of the persisted parameters inside the state directory.
pub const PARAMS_FILE: &str = "params.state";
/// File of the persisted mission inside the state directory.
pub const MISSION_FILE: &str = "mission.plan";

/// Watches the revision of the daemon's GCS-set parameters and its mission id, and saves what changed.
pub struct Persistence {
    dir: Option<PathBuf>,
    saved_params: u64,
    saved_mission: u32,
}

impl Persistence {
    /// Starts watching; what the daemon holds now counts as saved. Temp files a killed writer
    /// left in the state directory are removed.
    pub fn new(dir: Option<PathBuf>, daemon: &Daemon) -> Self {
        if let Some(dir) = &dir {
            remove_stale_temps(dir);
        }
        Self {
            dir,
            saved_params: daemon.params().stored_revision(),
            saved_mission: daemon.missions().mission().id(),
        }
    }

    /// Saves the parameters and the mission if they changed since the last save. Failures are
    /// logged and retried at the next change; they never stop the daemon.
    pub fn save_if_changed(&mut self, daemon: &Daemon) {
        let Some(dir) = &self.dir else {
            return;
        };
        let revision = daemon.params().stored_revision();
        if revision != self.saved_params {
            match save_state(daemon.params(), &dir.join(PARAMS_FILE)) {
                Ok(()) => self.saved_params = revision,
                Err(e) => tracing::warn!("saving parameters failed: {e}"),
            }
        }
        let mission = daemon.missions().mission();
        if mission.id() != self.saved_mission {
            match crate::mission::file::save_mission_file(&dir.join(MISSION_FILE), mission) {
                Ok(()) => self.saved_mission = mission.id(),
                Err(e) => tracing::warn!("saving the mission failed: {e}"),
            }
        }
    }
}

/// Temp-file name of [`write_atomic`] for `file_name`: hidden, and unique per process.
fn temp_name(file_name: &std::ffi::OsStr) -> std::ffi::OsString {
    let mut name = std::ffi::OsString::from(".");
    name.push(file_name);
    name.push(format!("{TEMP_MARK}{}", std::process::id()));
    name
}

/// Between the target's name and the writer's pid in a temp-file name.
const TEMP_MARK: &str = ".tmp";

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

/// Temp files of a writer killed between create and rename: never read, only removed (each
/// process writes its own, so nothing else would ever clean them up).
fn remove_stale_temps(dir: &Path) {
    let Ok(entries) = fs::read_dir(dir) else {
        return;
    };
    let prefixes = [PARAMS_FILE, MISSION_FILE].map(|f| format!(".{f}{TEMP_MARK}"));
    for entry in entries.flatten() {
        let name = entry.file_name().to_string_lossy().into_owned();
        if prefixes.iter().any(|p| name.starts_with(p)) {
            if let Err(e) = fs::remove_file(entry.path()) {
                tracing::warn!("stale temp file {}: {e}", entry.path().display());
            }
        }
    }
}
