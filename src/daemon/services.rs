//! The GCS services' own state: the heartbeat's schedule, the parameter service with its paced
//! list stream, and the numbering of STATUSTEXTs. The daemon decides what to say; this says it
//! on time and numbered.

use mavlink::dialects::ardupilotmega::{MavMessage, MavSeverity};

use super::{gcs, Link, Outgoing, AUTOPILOT_COMPID};
use crate::params::service::{ParamService, STREAM_INTERVAL_MS};
use crate::params::{ParamId, ParamStore};

/// AUTOPILOT_VERSION's uid: "dpilot" and 1, the same on every run.
pub(super) const UID: u64 = 0x6470_696c_6f74_0001;

/// Parameter values a slow tick may catch up with in one call.
const STREAM_CATCH_UP: usize = 8;

/// Heartbeat, parameters and texts towards every GCS link.
pub(super) struct GcsServices {
    params: ParamService,
    next_heartbeat: f64,
    next_param_stream: f64,
    statustexts_sent: u64,
    /// Id of the last chunked STATUSTEXT.
    text_id: u16,
}

impl GcsServices {
    /// Services answering as `system_id`'s autopilot; the first heartbeat is due at once.
    pub(super) fn new(system_id: u8) -> GcsServices {
        GcsServices {
            params: ParamService::new(system_id, AUTOPILOT_COMPID),
            next_heartbeat: f64::NEG_INFINITY,
            next_param_stream: f64::NEG_INFINITY,
            statustexts_sent: 0,
            text_id: 0,
        }
    }

    /// Whether the once-a-second HEARTBEAT is due.
    pub(super) fn heartbeat_due(&self, wall: f64) -> bool {
        wall >= self.next_heartbeat
    }

    /// A HEARTBEAT went out at `wall`: the next is due a second later.
    pub(super) fn heartbeat_sent(&mut self, wall: f64) {
        self.next_heartbeat = wall + 1.0;
    }

    /// `text` as STATUSTEXTs to every GCS link (in MAVLink 2 chunks when longer than one frame).
    pub(super) fn say(&mut self, out: &mut Vec<Outgoing>, severity: MavSeverity, text: &str) {
        self.statustexts_sent += 1;
        // Ids of chunked texts only need to differ from the previous ones; 0 means unchunked.
        self.text_id = self.text_id.wrapping_add(1).max(1);
        for message in gcs::status_texts(severity, text, self.text_id) {
            out.push(Outgoing {
                link: Link::Gcs,
                message,
            });
        }
    }

    /// Number of STATUSTEXTs sent so far.
    pub(super) fn statustexts_sent(&self) -> u64 {
        self.statustexts_sent
    }

    /// A PARAM_* request: its PARAM_VALUE or STATUSTEXT go to `out`, a list request starts the
    /// stream at `wall`. Returns the parameter it changed, if any.
    pub(super) fn param_request(
        &mut self,
        wall: f64,
        store: &mut ParamStore,
        message: &MavMessage,
        out: &mut Vec<Outgoing>,
    ) -> Option<ParamId> {
        let reply = self.params.handle(store, message);
        if let Some(value) = reply.value {
            out.push(Outgoing {
                link: Link::Gcs,
                message: MavMessage::PARAM_VALUE(value),
            });
        }
        if let Some(status) = reply.status {
            self.statustexts_sent += 1;
            out.push(Outgoing {
                link: Link::Gcs,
                message: MavMessage::STATUSTEXT(status.to_mavlink()),
            });
        }
        if reply.stream_started {
            self.next_param_stream = wall;
        }
        reply.changed
    }

    /// The list stream's PARAM_VALUEs due by `wall`, paced.
    pub(super) fn stream_params(&mut self, wall: f64, store: &ParamStore, out: &mut Vec<Outgoing>) {
        let interval = STREAM_INTERVAL_MS as f64 / 1000.0;
        // Pace the list, but let a slow tick catch up with a few per call.
        for _ in 0..STREAM_CATCH_UP {
            if !self.params.streaming() || wall < self.next_param_stream {
                return;
            }
            if let Some(value) = self.params.next_streamed(store) {
                out.push(Outgoing {
                    link: Link::Gcs,
                    message: MavMessage::PARAM_VALUE(value),
                });
            }
            self.next_param_stream += interval;
            if self.next_param_stream < wall - 1.0 {
                self.next_param_stream = wall;
            }
        }
    }
}
