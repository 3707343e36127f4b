//! Durable state of `depthpilot run`: the parameters set from a ground station and the accepted
//! mission, each rewritten atomically (temp file, fsync, rename) when it changes.

use std::path::PathBuf;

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
    /// Starts watching; what the daemon holds now counts as saved.
    pub fn new(dir: Option<PathBuf>, daemon: &Daemon) -> Self {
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
