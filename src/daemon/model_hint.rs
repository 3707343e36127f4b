//! A first-time user who runs `depthpilot run --vehicle <ArduSub>` without a config flies the
//! bundled model (UVIC-I, 135 kg); on a 9 kg BlueROV2 that holds centimetres off in a slow swing.
//! When the vehicle's heartbeat says ArduSub and every model parameter is still its default,
//! depthpilot says so once (log and STATUSTEXT), as soon as a ground station can hear it.

use mavlink::dialects::ardupilotmega::{MavAutopilot, MavSeverity, MavType, HEARTBEAT_DATA};

use super::{Daemon, Outgoing};
use crate::params::{Group, ParamId, ParamStore};

/// What the operator is told.
pub const TEXT: &str = "Model is the defaults' (UVIC-I, 135 kg), not this ArduSub vehicle's: \
run depthpilot autotune, or --config config/bluerov2-ardusub.toml (BlueROV2)";

/// Whether the hint is still to be given, and what has been seen towards it.
#[derive(Debug, Default)]
pub(crate) struct ModelHint {
    /// Off for the embedded simulator, whose plant is the defaults' vehicle.
    enabled: bool,
    ardusub: bool,
    gcs_heard: bool,
    given: bool,
}

impl ModelHint {
    /// Notes a heartbeat from the vehicle's autopilot.
    pub(crate) fn vehicle_heartbeat(&mut self, hb: &HEARTBEAT_DATA) {
        self.ardusub = hb.autopilot == MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA
            && hb.mavtype == MavType::MAV_TYPE_SUBMARINE;
    }

    /// Notes our ground station's heartbeat.
    pub(crate) fn gcs_heard(&mut self) {
        self.gcs_heard = true;
    }
}

/// Every model parameter at its default value.
fn model_is_default(params: &ParamStore) -> bool {
    let defaults = ParamStore::new();
    ParamId::ALL
        .iter()
        .filter(|id| id.def().group == Group::Model)
        .all(|&id| params.value(id) == defaults.value(id))
}

impl Daemon {
    /// Turns the hint on (`depthpilot run` with a remote vehicle).
    pub fn enable_model_hint(&mut self) {
        self.model_hint.enabled = true;
    }

    /// Gives the hint once when it applies (called once a second).
    pub(super) fn model_hint_check(&mut self, out: &mut Vec<Outgoing>) {
        let hint = &self.model_hint;
        if !hint.enabled || hint.given || !hint.ardusub || !hint.gcs_heard {
            return;
        }
        self.model_hint.given = true;
        if model_is_default(&self.params) {
            tracing::warn!(target: "depthpilot", "{TEXT}");
            self.tell(out, MavSeverity::MAV_SEVERITY_WARNING, TEXT);
        }
    }
}
