//! Durable state of `depthpilot run`: the parameters set from a ground station and the accepted
//! mission, each rewritten atomically (temp file, fsync, rename) when it changes.

use std::fs;
use std::io;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use crate::daemon::Daemon;
use crate::durable::{write_atomic, TEMP_MARK};
use crate::params::file::save_state;

/// File of the persisted parameters inside the state directory.
pub const PARAMS_FILE: &str = "params.state";
/// File of the persisted mission inside the state directory.
pub const MISSION_FILE: &str = "mission.plan";

/// Written and removed at start to learn whether the state directory takes writes.
const PROBE_FILE: &str = "write.probe";
/// First and longest wait before saving again into a state directory that refused a write.
const RETRY_MIN: Duration = Duration::from_secs(1);
const RETRY_MAX: Duration = Duration::from_secs(4);
/// The ground station is told at most this often that changes are not persisted.
const NOTICE_INTERVAL: Duration = Duration::from_secs(2);

/// Text to the ground station when a change could not be saved.
pub const NOT_PERSISTED: &str = "Change not persisted: state dir not writable";
/// Text to the ground station when saving works again.
pub const PERSISTED_AGAIN: &str = "State dir writable again: changes saved";

/// Watches the revision of the daemon's GCS-set parameters and its mission id, and saves what changed.
pub struct Persistence {
    dir: Option<PathBuf>,
    saved_params: u64,
    saved_mission: u32,
    /// Set while the directory refuses writes.
    failing: Option<Failing>,
}

/// A state directory that refuses writes: retried with backoff, not on every tick, and the
/// in-memory state is what the daemon flies with meanwhile.
struct Failing {
    retry_at: Instant,
    backoff: Duration,
    /// The (parameter revision, mission id) last attempted, so a new change is tried at once.
    attempted: (u64, u32),
    last_notice: Option<Instant>,
}

impl Persistence {
    /// Starts watching; what the daemon holds now counts as saved. Temp files a killed writer
    /// left in the state directory are removed, and the directory is checked once: one warning
    /// if it does not take writes (the daemon runs on, changes stay in memory).
    pub fn new(dir: Option<PathBuf>, daemon: &Daemon) -> Self {
        let mut failing = None;
        if let Some(dir) = &dir {
            remove_stale_temps(dir);
            if let Err(e) = probe(dir) {
                tracing::warn!(
                    "state dir {} is not writable ({e}): changes will not persist until it is",
                    dir.display()
                );
                failing = Some(Failing {
                    retry_at: Instant::now(),
                    backoff: RETRY_MIN,
                    attempted: (u64::MAX, u32::MAX),
                    last_notice: None,
                });
            }
        }
        Self {
            dir,
            saved_params: daemon.params().stored_revision(),
            saved_mission: daemon.missions().mission().id(),
            failing,
        }
    }

    /// Saves the parameters and the mission if they changed since the last save. A directory
    /// that refuses the write is warned about once and retried with backoff (a new change is
    /// tried at once); it never stops the daemon. Returns a text for the ground station: that a
    /// change is not persisted (at most every 2 s), or that saving works again.
    pub fn save_if_changed(&mut self, daemon: &Daemon) -> Option<&'static str> {
        let dir = self.dir.as_ref()?;
        let revision = daemon.params().stored_revision();
        let mission = daemon.missions().mission();
        if revision == self.saved_params && mission.id() == self.saved_mission {
            return None;
        }
        let now = Instant::now();
        let changes = (revision, mission.id());
        if let Some(f) = &self.failing {
            if now < f.retry_at && f.attempted == changes {
                return None;
            }
        }
        let mut result = Ok(());
        if revision != self.saved_params {
            match save_state(daemon.params(), &dir.join(PARAMS_FILE)) {
                Ok(()) => self.saved_params = revision,
                Err(e) => result = Err(format!("saving parameters failed: {e}")),
            }
        }
        if mission.id() != self.saved_mission {
            match crate::mission::file::save_mission_file(&dir.join(MISSION_FILE), mission) {
                Ok(()) => self.saved_mission = mission.id(),
                Err(e) => result = result.and(Err(format!("saving the mission failed: {e}"))),
            }
        }
        match (result, self.failing.as_mut()) {
            (Ok(()), None) => None,
            (Ok(()), Some(_)) => {
                self.failing = None;
                tracing::warn!("state dir {} writable again: saved", dir.display());
                Some(PERSISTED_AGAIN)
            }
            (Err(e), failing) => {
                let f = match failing {
                    Some(f) => f,
                    None => {
                        tracing::warn!("{e}; kept in memory, retrying with backoff");
                        self.failing.insert(Failing {
                            retry_at: now,
                            backoff: RETRY_MIN,
                            attempted: changes,
                            last_notice: None,
                        })
                    }
                };
                tracing::debug!("{e}");
                let new_change = f.attempted != changes;
                f.attempted = changes;
                f.retry_at = now + f.backoff;
                f.backoff = (f.backoff * 2).min(RETRY_MAX);
                let notice_due = f
                    .last_notice
                    .is_none_or(|t| now.duration_since(t) >= NOTICE_INTERVAL);
                (notice_due && (new_change || f.last_notice.is_none())).then(|| {
                    f.last_notice = Some(now);
                    NOT_PERSISTED
                })
            }
        }
    }

    /// A last save at shutdown, whatever the backoff says.
    pub fn flush(&mut self, daemon: &Daemon) {
        if let Some(f) = &mut self.failing {
            f.attempted = (u64::MAX, u32::MAX);
        }
        let _ = self.save_if_changed(daemon);
    }
}

/// Whether `dir` takes an atomic write (created if missing).
fn probe(dir: &Path) -> io::Result<()> {
    let path = dir.join(PROBE_FILE);
    write_atomic(&path, b"")?;
    fs::remove_file(&path)
}

/// Temp files of a writer killed between create and rename: never read, only removed (each
/// process writes its own, so nothing else would ever clean them up).
fn remove_stale_temps(dir: &Path) {
    let Ok(entries) = fs::read_dir(dir) else {
        return;
    };
    let prefixes = [PARAMS_FILE, MISSION_FILE, PROBE_FILE].map(|f| format!(".{f}{TEMP_MARK}"));
    for entry in entries.flatten() {
        let name = entry.file_name().to_string_lossy().into_owned();
        if prefixes.iter().any(|p| name.starts_with(p)) {
            if let Err(e) = fs::remove_file(entry.path()) {
                tracing::warn!("stale temp file {}: {e}", entry.path().display());
            }
        }
    }
}
