//! The MAVLink parameter service as a pure state machine (no sockets, no clock).
//!
//! The shell passes every message from a ground station to [`ParamService::handle`], broadcasts
//! the returned PARAM_VALUE / STATUSTEXT on all GCS links, re-saves the state file when
//! [`ParamReply::changed`] is set, and drains the PARAM_REQUEST_LIST stream with
//! [`ParamService::next_streamed`] every [`STREAM_INTERVAL_MS`] (the protocol asks for pacing).
//!
//! Encoding is C-cast, as ArduPilot's: INT32 values travel as the float holding the integer, with
//! `param_type = MAV_PARAM_TYPE_INT32`. The `param_type` of a PARAM_SET is ignored (ArduPilot
//! does the same); the table decides the type.

use mavlink::dialects::ardupilotmega::{
    MavMessage, MavParamType, MavSeverity, PARAM_REQUEST_LIST_DATA, PARAM_REQUEST_READ_DATA,
    PARAM_SET_DATA, PARAM_VALUE_DATA, STATUSTEXT_DATA,
};

use super::{find, ParamError, ParamId, ParamKind, ParamStore, Source, PARAM_COUNT};

/// Suggested spacing of streamed PARAM_VALUEs: ~40 parameters in well under a second, far below
/// QGC's 3 s per-message timeout, and a small share of a 57600 baud radio.
pub const STREAM_INTERVAL_MS: u64 = 10;

/// A STATUSTEXT to broadcast.
#[derive(Debug, Clone, PartialEq)]
pub struct StatusText {
    /// Severity.
    pub severity: MavSeverity,
    /// Text, at most 50 bytes.
    pub text: String,
}

impl StatusText {
    /// The MAVLink message (text NUL-padded to 50 bytes).
    // The update fills the MAVLink 2 extension fields (id, chunk_seq) when that feature is on.
    #[allow(clippy::needless_update)]
    pub fn to_mavlink(&self) -> STATUSTEXT_DATA {
        STATUSTEXT_DATA {
            severity: self.severity,
            text: self.text.as_str().into(),
            ..STATUSTEXT_DATA::DEFAULT
        }
    }
}

/// What the shell must do after one incoming message.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ParamReply {
    /// Broadcast this PARAM_VALUE now (answer to a read or a set).
    pub value: Option<PARAM_VALUE_DATA>,
    /// Broadcast this STATUSTEXT (refusals, unknown names).
    pub status: Option<StatusText>,
    /// An accepted PARAM_SET: save the state file; compare generations to react.
    pub changed: Option<ParamId>,
    /// The refusal of a PARAM_SET, for logs.
    pub refused: Option<ParamError>,
    /// A PARAM_REQUEST_LIST (re)started the stream: drain [`ParamService::next_streamed`].
    pub stream_started: bool,
}

/// C-cast encoding of a stored value for `param_value`.
pub fn encode_value(value: f64) -> f32 {
    value as f32
}

/// The MAVLink type of a table kind.
pub fn mav_param_type(kind: ParamKind) -> MavParamType {
    match kind {
        ParamKind::Real32 => MavParamType::MAV_PARAM_TYPE_REAL32,
        ParamKind::Int32 => MavParamType::MAV_PARAM_TYPE_INT32,
    }
}

/// Decode a `param_id`: up to the first NUL, all 16 bytes when there is none.
pub fn decode_param_id(id: &[u8; 16]) -> Option<&str> {
    let len = id.iter().position(|&b| b == 0).unwrap_or(16);
    std::str::from_utf8(&id[..len]).ok()
}

/// The PARAM_VALUE carrying the current value of `id`, with its real index.
pub fn param_value(store: &ParamStore, id: ParamId) -> PARAM_VALUE_DATA {
    let def = id.def();
    PARAM_VALUE_DATA {
        param_value: encode_value(store.value(id)),
        param_count: PARAM_COUNT as u16,
        param_index: id.index() as u16,
        param_id: def.name.into(),
        param_type: mav_param_type(def.kind),
    }
}

/// The parameter service of one component.
#[derive(Debug, Clone)]
pub struct ParamService {
    system_id: u8,
    component_id: u8,
    /// Next index of a running PARAM_REQUEST_LIST stream.
    stream_next: Option<usize>,
}

impl ParamService {
    /// A service answering for `system_id` / `component_id` (depthpilot: SYSID_THISMAV, 1).
    pub fn new(system_id: u8, component_id: u8) -> Self {
        Self {
            system_id,
            component_id,
            stream_next: None,
        }
    }

    /// True when a message with these targets is for us: our ids, or 0 (broadcast), as the
    /// protocol requires (QGC sends target_component 0).
    pub fn addressed_to_us(&self, target_system: u8, target_component: u8) -> bool {
        (target_system == 0 || target_system == self.system_id)
            && (target_component == 0 || target_component == self.component_id)
    }

    /// Whether a stream is being sent.
    pub fn streaming(&self) -> bool {
        self.stream_next.is_some()
    }

    /// Handle one message from a ground station. Non-parameter messages and parameter messages for
    /// another system/component give an empty reply.
    pub fn handle(&mut self, store: &mut ParamStore, msg: &MavMessage) -> ParamReply {
        match msg {
            MavMessage::PARAM_REQUEST_LIST(m) => self.request_list(m),
            MavMessage::PARAM_REQUEST_READ(m) => self.request_read(store, m),
            MavMessage::PARAM_SET(m) => self.set(store, m),
            _ => ParamReply::default(),
        }
    }

    fn request_list(&mut self, m: &PARAM_REQUEST_LIST_DATA) -> ParamReply {
        if !self.addressed_to_us(m.target_system, m.target_component) {
            return ParamReply::default();
        }
        // A repeated request (QGC retries after 5 s) restarts from index 0.
        self.stream_next = Some(0);
        ParamReply {
            stream_started: true,
            ..ParamReply::default()
        }
    }

    /// The next PARAM_VALUE of a running list stream, or None when it is done or none runs.
    pub fn next_streamed(&mut self, store: &ParamStore) -> Option<PARAM_VALUE_DATA> {
        let i = self.stream_next?;
        match ParamId::from_index(i) {
            Some(id) => {
                self.stream_next = (i + 1 < PARAM_COUNT).then_some(i + 1);
                Some(param_value(store, id))
            }
            None => {
                self.stream_next = None;
                None
            }
        }
    }

    fn request_read(&mut self, store: &ParamStore, m: &PARAM_REQUEST_READ_DATA) -> ParamReply {
        if !self.addressed_to_us(m.target_system, m.target_component) {
            return ParamReply::default();
        }
        let found = if m.param_index >= 0 {
            ParamId::from_index(m.param_index as usize).ok_or_else(|| {
                format!(
                    "Param index {} out of 0..{}",
                    m.param_index,
                    PARAM_COUNT - 1
                )
            })
        } else {
            // -1 (and, leniently, any negative index) means "use the name".
            match decode_param_id(&m.param_id) {
                Some(name) => find(name).ok_or_else(|| format!("Unknown param {name}")),
                None => Err("Unknown param (bad name bytes)".to_string()),
            }
        };
        match found {
            Ok(id) => ParamReply {
                value: Some(param_value(store, id)),
                ..ParamReply::default()
            },
            Err(text) => ParamReply {
                status: Some(StatusText {
                    severity: MavSeverity::MAV_SEVERITY_WARNING,
                    text: truncate(text),
                }),
                ..ParamReply::default()
            },
        }
    }

    fn set(&mut self, store: &mut ParamStore, m: &PARAM_SET_DATA) -> ParamReply {
        if !self.addressed_to_us(m.target_system, m.target_component) {
            return ParamReply::default();
        }
        let Some(name) = decode_param_id(&m.param_id) else {
            return refusal(None, "Unknown param (bad name bytes)".to_string(), None);
        };
        let Some(id) = find(name) else {
            let err = ParamError::Unknown {
                name: name.to_string(),
                suggestion: super::suggest(name),
            };
            // No value exists to echo; the protocol's answer is a STATUSTEXT.
            return refusal(None, err.short(), Some(err));
        };
        match store.set_id(id, f64::from(m.param_value), Source::Gcs) {
            Ok(_) => ParamReply {
                value: Some(param_value(store, id)),
                changed: Some(id),
                ..ParamReply::default()
            },
            // Always echo PARAM_VALUE, here with the unchanged value, so every client completes.
            Err(err) => refusal(Some(param_value(store, id)), err.short(), Some(err)),
        }
    }
}

fn refusal(value: Option<PARAM_VALUE_DATA>, text: String, err: Option<ParamError>) -> ParamReply {
    ParamReply {
        value,
        status: Some(StatusText {
            severity: MavSeverity::MAV_SEVERITY_WARNING,
            text: truncate(text),
        }),
        refused: err,
        ..ParamReply::default()
    }
}

fn truncate(s: String) -> String {
    super::truncate_utf8(s, 50)
}
