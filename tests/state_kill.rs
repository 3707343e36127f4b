//! SIGKILL of the real binary while it rewrites its state (issue 6, item 2): "a SIGKILL mid-write
//! must leave the parameter and mission files readable and either old or new, never torn; the log
//! must stay readable up to the last flush."
//!
//! Each round starts `depthpilot run --vehicle sim: --speedup 10 --state-dir S --log-dir L` on the
//! same state directory and checks over MAVLink that what it loaded equals the files the previous
//! round left (PARAM_REQUEST_READ of each parameter; MISSION_REQUEST_LIST: the count and the
//! opaque id, a hash of every field, and every 4th round a full download). Then a Rust client
//! hammers it with state changes that make it rewrite `params.state` and `mission.plan`: runs of
//! PARAM_SETs of five parameters with distinct valid values (each entered in a journal before it
//! is sent, its PARAM_VALUE echo noted) and mission uploads through the mission protocol
//! alternating between a large mission (DEPTHPILOT_KILL_BIG_ITEMS, default 300) and a 2-item one,
//! each with its own content. Then SIGKILL, timed by a seeded choice per round:
//!
//! - `random`: after a random delay (up to DEPTHPILOT_KILL_RANDOM_MS, default 1500);
//! - `params` / `mission` / `mission2`: after a random warm-up, the test polls the state directory
//!   (spinning while the client says a rewrite is due, idle otherwise) and kills the moment the
//!   temp file of that writer appears (`mission2`: not before the second upload, a small one).
//!
//! After the kill:
//!
//! - `params.state` parses (`params::file::parse_state`, checksum included; `load_state` takes
//!   it without a warning) and every parameter holds a value that was sent to it (acked or in
//!   flight) or its value before the round, never anything else;
//! - `mission.plan` loads (`mission::file::load_mission_file`) and is exactly one of the missions
//!   uploaded in the round or the previous one, never a mix;
//! - the tlog decodes with `depthpilot::analysis::tlog::parse_tlog` with at most a cut-off last record, and
//!   every CSV line but possibly a cut-off last one is a whole step record (csv crate);
//! - a temp file of the writers still there proves the kill landed mid-write (between create and
//!   rename); such kills are counted and at least one is required; the next round must start on
//!   the directory as it is and load exactly the files.
//!
//! The last start is stopped with SIGTERM (exit 0). DEPTHPILOT_KILL_ROUNDS (default 24),
//! DEPTHPILOT_KILL_SEED and DEPTHPILOT_KILL_SPEEDUP (default 10) choose the rounds. Wall-clock
//! limits are hang guards only. The embedded simulator's rig takes GCS messages once per 5 ms
//! tick, so a 300-item upload or download takes ~1.5 s.

mod common;

use std::collections::{BTreeMap, BTreeSet};
use std::io::{self, Read, Write};
use std::net::{Shutdown, TcpStream};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant, SystemTime};

use common::DaemonProcess;
use depthpilot::analysis::gcs_client::{self, heartbeat};
use depthpilot::daemon::step_record::STEP_CSV_HEADER;
use depthpilot::mission::file::load_mission_file;
use depthpilot::mission::{Mission, MissionItem, MissionLimits};
use depthpilot::params::file::parse_state;
use depthpilot::params::{find, ParamStore};
use depthpilot::shell::persist::{MISSION_FILE, PARAMS_FILE};
use depthpilot_link::{FrameEncoder, FrameParser};
use mavlink::dialects::ardupilotmega::*;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Our vehicle (SYSID_THISMAV default, autopilot component).
const OURS: (u8, u8) = (1, 1);
/// Hang guard of every single exchange with the daemon.
const HANG_GUARD: Duration = Duration::from_secs(60);
const MISSION: MavMissionType = MavMissionType::MAV_MISSION_TYPE_MISSION;

/// The parameters set by the client, each with a sequence of distinct valid values (exact in
/// f32, so what goes on the wire, what the file holds and what comes back compare exactly).
const PARAMS: [&str; 5] = [
    "MPC_ALPHA",
    "PILOT_SPEED",
    "EST_ACC_NOISE",
    "MPC_QP_ITER",
    "DEPTH_RHO",
];

/// The `n`-th value of parameter `p` (distinct for n below [`DISTINCT`]).
fn param_value(p: usize, n: u32) -> f32 {
    let n = n % DISTINCT;
    match p {
        0 => n as f32 / 16.0,          // 0 .. 62.4 (range 0..100)
        1 => (8.0 + n as f32) / 512.0, // 0.0156 .. 1.97 (range 0.01..2)
        2 => (1.0 + n as f32) / 64.0,  // 0.0156 .. 15.6 (range 0.0001..100)
        3 => 5.0 + n as f32,           // 5 .. 999 (range 5..1000)
        _ => 900.0 + n as f32 / 8.0,   // 900 .. 1025 (range 900..1100)
    }
}

/// Distinct values per parameter; more sets than this per run wrap (still valid, less sharp).
const DISTINCT: u32 = 995;

/// A mission with its own content: `round` and `upload` pick the depths and hold times.
fn mission(items: usize, round: u32, upload: u32) -> Mission {
    let mut all = vec![MissionItem::home()];
    for k in 1..items {
        // Depths on a 1/16 m grid (exact in f32), hold times carry the round and upload.
        let depth = 0.5 + ((k as u32 * 7 + round * 13 + upload * 5) % 120) as f64 / 16.0;
        let hold = 1.0 + f64::from(round) + f64::from(upload % 64) / 64.0;
        all.push(MissionItem::waypoint(k as u16, depth, hold));
    }
    Mission::new(all, &MissionLimits::default()).expect("a valid mission")
}

/// What the client sent in one round, recorded before each send.
#[derive(Default)]
struct Journal {
    /// Parameter -> values sent (in order), with whether the echo came back.
    params: BTreeMap<&'static str, Vec<(f32, bool)>>,
    /// Missions uploaded (in order), with whether MISSION_ACK accepted them.
    missions: Vec<(Mission, bool)>,
    sets: u32,
    uploads: u32,
    /// Wall time of each completed big upload [s].
    big_upload_s: Vec<f64>,
}

/// When the main thread should poll the state directory hard: the hammer opens a window just
/// before it sends something that makes the daemon rewrite a file, and closes it a little after
/// the reply (the daemon saves on its next 5 ms tick after the change).
struct Hints {
    epoch: Instant,
    /// Microseconds since `epoch` until which a params.state rewrite is expected.
    params_until: AtomicU64,
    /// The same for mission.plan.
    mission_until: AtomicU64,
    /// Mission windows opened so far.
    mission_windows: AtomicU64,
}

impl Hints {
    fn new() -> Hints {
        Hints {
            epoch: Instant::now(),
            params_until: AtomicU64::new(0),
            mission_until: AtomicU64::new(0),
            mission_windows: AtomicU64::new(0),
        }
    }
    fn now_us(&self) -> u64 {
        self.epoch.elapsed().as_micros() as u64
    }
    fn open(slot: &AtomicU64) {
        slot.store(u64::MAX, Ordering::SeqCst);
    }
    fn open_mission(&self) {
        self.mission_windows.fetch_add(1, Ordering::SeqCst);
        Hints::open(&self.mission_until);
    }
    /// Closes the window `AFTER_REPLY` from now.
    fn close_soon(&self, slot: &AtomicU64) {
        slot.store(self.now_us() + AFTER_REPLY_US, Ordering::SeqCst);
    }
    fn is_open(&self, slot: &AtomicU64) -> bool {
        self.now_us() < slot.load(Ordering::SeqCst)
    }
}

/// How long after the reply a rewrite is still expected [us]: a few ticks, generous for a
/// loaded machine.
const AFTER_REPLY_US: u64 = 40_000;

/// A blocking MAVLink client on the daemon's TCP GCS port (sysid 255, compid 190).
struct Client {
    stream: TcpStream,
    parser: FrameParser,
    encoder: FrameEncoder,
    buf: Vec<u8>,
    next_heartbeat: Instant,
}

impl Client {
    fn connect(gcs: &str) -> Client {
        let address = gcs.strip_prefix("tcpin:").expect("a tcpin: GCS link");
        let stream = TcpStream::connect(address).expect("connect to the GCS port");
        stream.set_nodelay(true).expect("nodelay");
        stream
            .set_read_timeout(Some(Duration::from_millis(20)))
            .expect("read timeout");
        Client {
            stream,
            parser: FrameParser::new(),
            encoder: FrameEncoder::new(255, 190),
            buf: Vec::new(),
            next_heartbeat: Instant::now(),
        }
    }

    fn send(&mut self, message: &MavMessage) -> io::Result<()> {
        self.buf.clear();
        self.encoder.encode(message, &mut self.buf);
        self.stream.write_all(&self.buf)
    }

    /// The next message from our vehicle; `Ok(None)` after the hang guard. I/O errors (the
    /// daemon was killed) are returned as such.
    fn recv(&mut self) -> io::Result<Option<MavMessage>> {
        let deadline = Instant::now() + HANG_GUARD;
        let mut chunk = [0u8; 16384];
        loop {
            while let Some(frame) = self.parser.next_frame() {
                if frame.header.system_id == u32::from(OURS.0)
                    && frame.header.component_id == OURS.1
                {
                    return Ok(Some(frame.message));
                }
            }
            if Instant::now() >= self.next_heartbeat {
                self.send(&heartbeat())?;
                self.next_heartbeat = Instant::now() + Duration::from_millis(200);
            }
            if Instant::now() >= deadline {
                return Ok(None);
            }
            match self.stream.read(&mut chunk) {
                Ok(0) => return Err(io::ErrorKind::UnexpectedEof.into()),
                Ok(n) => self.parser.push(&chunk[..n]),
                Err(e)
                    if matches!(
                        e.kind(),
                        io::ErrorKind::WouldBlock | io::ErrorKind::TimedOut
                    ) => {}
                Err(e) => return Err(e),
            }
        }
    }

    /// Waits for a message `pick` accepts; panics after the hang guard.
    fn wait<T>(
        &mut self,
        what: &str,
        mut pick: impl FnMut(&MavMessage) -> Option<T>,
    ) -> io::Result<T> {
        let deadline = Instant::now() + HANG_GUARD;
        loop {
            if let Some(t) = self.recv()?.as_ref().and_then(&mut pick) {
                return Ok(t);
            }
            assert!(
                Instant::now() < deadline,
                "hang guard: no {what} within {HANG_GUARD:?}"
            );
        }
    }

    fn read_param(&mut self, name: &str) -> io::Result<f32> {
        self.send(&gcs_client::param_request_read(OURS.0, name))?;
        self.wait(&format!("PARAM_VALUE {name}"), |m| match m {
            MavMessage::PARAM_VALUE(p) if p.param_id.to_str().unwrap_or("") == name => {
                Some(p.param_value)
            }
            _ => None,
        })
    }

    /// Sets `name` to `value`; `Ok(true)` if the echo carries it.
    fn set_param(&mut self, name: &str, value: f32, kind: MavParamType) -> io::Result<bool> {
        self.send(&gcs_client::param_set(OURS.0, name, value, kind))?;
        self.wait(&format!("the PARAM_VALUE echo of {name}"), |m| match m {
            MavMessage::PARAM_VALUE(p) if p.param_id.to_str().unwrap_or("") == name => {
                Some(p.param_value == value)
            }
            _ => None,
        })
    }

    /// Uploads `mission` through MISSION_COUNT / MISSION_REQUEST_INT / MISSION_ITEM_INT; returns
    /// the MISSION_ACK result.
    fn upload(
        &mut self,
        mission: &Mission,
        before_last: &dyn Fn(),
    ) -> io::Result<MavMissionResult> {
        self.send(&MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
            count: mission.len() as u16,
            target_system: OURS.0,
            target_component: OURS.1,
            mission_type: MISSION,
            opaque_id: 0,
        }))?;
        loop {
            let step = self.wait("a mission request or ack", |m| match m {
                MavMessage::MISSION_REQUEST_INT(r) if r.mission_type == MISSION => Some(Ok(r.seq)),
                MavMessage::MISSION_ACK(a) if a.mission_type == MISSION => Some(Err(a.mavtype)),
                _ => None,
            })?;
            match step {
                Ok(seq) => {
                    let item = mission.items().get(usize::from(seq)).unwrap_or_else(|| {
                        panic!("the daemon requested item {seq} of {}", mission.len())
                    });
                    if usize::from(seq) + 1 == mission.len() {
                        before_last();
                    }
                    self.send(&MavMessage::MISSION_ITEM_INT(
                        item.to_mavlink_int((OURS.0, OURS.1), MISSION),
                    ))?;
                }
                Err(result) => return Ok(result),
            }
        }
    }

    /// MISSION_REQUEST_LIST: (count, opaque id) of MISSION_COUNT, then with `items` every item.
    fn download(&mut self, items: bool) -> io::Result<(u16, u32, Vec<MissionItem>)> {
        self.send(&MavMessage::MISSION_REQUEST_LIST(
            MISSION_REQUEST_LIST_DATA {
                target_system: OURS.0,
                target_component: OURS.1,
                mission_type: MISSION,
            },
        ))?;
        let (count, id) = self.wait("MISSION_COUNT", |m| match m {
            MavMessage::MISSION_COUNT(c) if c.mission_type == MISSION => {
                Some((c.count, c.opaque_id))
            }
            _ => None,
        })?;
        if !items {
            return Ok((count, id, Vec::new()));
        }
        let mut items = Vec::with_capacity(usize::from(count));
        for seq in 0..count {
            self.send(&MavMessage::MISSION_REQUEST_INT(MISSION_REQUEST_INT_DATA {
                seq,
                target_system: OURS.0,
                target_component: OURS.1,
                mission_type: MISSION,
            }))?;
            let item = self.wait(&format!("MISSION_ITEM_INT {seq}"), |m| match m {
                MavMessage::MISSION_ITEM_INT(d) if d.seq == seq => {
                    Some(MissionItem::from_mavlink_int(d))
                }
                _ => None,
            })?;
            items.push(item);
        }
        if count > 0 {
            self.send(&MavMessage::MISSION_ACK(MISSION_ACK_DATA {
                target_system: OURS.0,
                target_component: OURS.1,
                mavtype: MavMissionResult::MAV_MISSION_ACCEPTED,
                mission_type: MISSION,
                opaque_id: 0,
            }))?;
        }
        Ok((count, id, items))
    }
}

fn param_type(name: &str) -> MavParamType {
    match find(name).expect("a known parameter").def().kind {
        depthpilot::params::ParamKind::Int32 => MavParamType::MAV_PARAM_TYPE_INT32,
        depthpilot::params::ParamKind::Real32 => MavParamType::MAV_PARAM_TYPE_REAL32,
    }
}

/// PARAM_SETs between two uploads.
const SETS_PER_UPLOAD: usize = 8;

/// The hammer: runs of PARAM_SETs and uploads alternating between a big and a 2-item mission,
/// until the connection dies. Everything is entered in the journal before it is sent.
fn hammer(
    mut client: Client,
    journal: Arc<Mutex<Journal>>,
    hints: Arc<Hints>,
    counters: Arc<Mutex<[u32; PARAMS.len()]>>,
    round: u32,
    big_items: usize,
) -> Result<(), String> {
    let mut upload = 0u32;
    let mut next = 0usize;
    let result: io::Result<()> = (|| loop {
        for _ in 0..SETS_PER_UPLOAD {
            let p = next % PARAMS.len();
            next += 1;
            let name = PARAMS[p];
            let value = {
                let mut c = counters.lock().unwrap();
                c[p] += 1;
                param_value(p, c[p])
            };
            {
                let mut j = journal.lock().unwrap();
                j.params.entry(name).or_default().push((value, false));
                j.sets += 1;
            }
            Hints::open(&hints.params_until);
            let echoed = client.set_param(name, value, param_type(name))?;
            hints.close_soon(&hints.params_until);
            if !echoed {
                return Err(io::Error::other(format!(
                    "PARAM_SET {name} = {value} refused"
                )));
            }
            let mut j = journal.lock().unwrap();
            if let Some(last) = j.params.get_mut(name).and_then(|v| v.last_mut()) {
                last.1 = true;
            }
        }
        upload += 1;
        let size = if upload % 2 == 1 { big_items } else { 2 };
        let m = mission(size, round, upload);
        {
            let mut j = journal.lock().unwrap();
            j.missions.push((m.clone(), false));
            j.uploads += 1;
        }
        let began = Instant::now();
        let result = client.upload(&m, &|| hints.open_mission())?;
        hints.close_soon(&hints.mission_until);
        if result != MavMissionResult::MAV_MISSION_ACCEPTED {
            return Err(io::Error::other(format!(
                "upload of {size} items: {result:?}"
            )));
        }
        let mut j = journal.lock().unwrap();
        if let Some(last) = j.missions.last_mut() {
            last.1 = true;
        }
        if size == big_items {
            j.big_upload_s.push(began.elapsed().as_secs_f64());
        }
    })();
    match result {
        Err(e) if e.kind() == io::ErrorKind::Other => Err(e.to_string()),
        // Any other I/O error is the connection dying with the daemon.
        _ => Ok(()),
    }
}

/// How a round's SIGKILL is timed.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Kill {
    /// After a random delay.
    Random,
    /// The moment params.state's temp file appears.
    Params,
    /// The moment mission.plan's temp file appears, after `skip` uploads (0: the big one).
    Mission { skip: u64 },
}

impl Kill {
    fn skip(self) -> u64 {
        match self {
            Kill::Mission { skip } => skip,
            _ => 0,
        }
    }
    fn label(self) -> &'static str {
        match self {
            Kill::Random => "random",
            Kill::Params => "params",
            Kill::Mission { skip: 0 } => "mission",
            Kill::Mission { .. } => "mission2",
        }
    }
}

/// What the state directory held after a round (the expectation of the next start).
#[derive(Clone, Default)]
struct State {
    params: BTreeMap<String, f64>,
    mission: Option<Mission>,
}

fn temp_files(dir: &Path) -> Vec<String> {
    let mut names: Vec<String> = std::fs::read_dir(dir)
        .map(|rd| {
            rd.filter_map(|e| e.ok())
                .map(|e| e.file_name().to_string_lossy().into_owned())
                .filter(|n| n.contains(".tmp"))
                .collect()
        })
        .unwrap_or_default();
    names.sort();
    names
}

/// Checks the files after a kill against what was sent; returns what they hold and how many
/// acknowledged changes (echo / MISSION_ACK seen) they do not hold yet (allowed: the daemon may
/// answer before its next save; counted for the report).
fn check_state(dir: &Path, before: &State, journal: &Journal, round: u32) -> (State, u32) {
    let mut after = State::default();
    let mut acked_unsaved = 0u32;
    let params_path = dir.join(PARAMS_FILE);
    match std::fs::read(&params_path) {
        Ok(bytes) => {
            let text = String::from_utf8(bytes)
                .unwrap_or_else(|_| panic!("round {round}: params.state is not UTF-8"));
            let (entries, warnings) = parse_state(&text)
                .unwrap_or_else(|e| panic!("round {round}: params.state torn: {e}\n{text}"));
            assert!(
                warnings.is_empty(),
                "round {round}: params.state warnings {warnings:?}"
            );
            // And the loader takes every entry.
            let mut store = ParamStore::new();
            let load = depthpilot::params::file::load_state(&mut store, &params_path);
            assert!(
                load.is_empty(),
                "round {round}: load_state warnings {load:?}"
            );
            for (id, value) in entries {
                assert!(
                    PARAMS.contains(&id.name()),
                    "round {round}: params.state holds {} which was never set",
                    id.name()
                );
                after.params.insert(id.name().to_string(), value);
            }
        }
        Err(e) if e.kind() == io::ErrorKind::NotFound => {}
        Err(e) => panic!("round {round}: params.state unreadable: {e}"),
    }
    for name in PARAMS {
        let old = before.params.get(name).copied();
        let new = after.params.get(name).copied();
        let sent = journal.params.get(name).map(Vec::as_slice).unwrap_or(&[]);
        match new {
            None => assert!(
                old.is_none(),
                "round {round}: {name} vanished from params.state (was {old:?})"
            ),
            Some(v) => {
                // The file holds the shortest decimal of the f32, so compare as f32.
                let ok = old == Some(v) || sent.iter().any(|(s, _)| *s == v as f32);
                assert!(
                    ok,
                    "round {round}: {name} = {v} in params.state: neither its previous value {old:?} \
                     nor one of the {} values sent",
                    sent.len()
                );
            }
        }
        let last_acked = sent.iter().rposition(|(_, acked)| *acked);
        let held = new.and_then(|v| sent.iter().rposition(|(s, _)| *s == v as f32));
        if last_acked.is_some() && held < last_acked {
            acked_unsaved += 1;
        }
    }

    let mission_path = dir.join(MISSION_FILE);
    if mission_path.exists() {
        let m = load_mission_file(&mission_path, &MissionLimits::default())
            .unwrap_or_else(|e| panic!("round {round}: mission.plan does not load: {e}"));
        let known =
            before.mission.as_ref() == Some(&m) || journal.missions.iter().any(|(u, _)| *u == m);
        assert!(
            known,
            "round {round}: mission.plan ({} items, id {:08x}) is neither the previous mission nor \
             one of the {} uploaded",
            m.len(),
            m.id(),
            journal.missions.len()
        );
        after.mission = Some(m);
    } else {
        assert!(
            before.mission.is_none(),
            "round {round}: mission.plan vanished"
        );
    }
    let last_accepted = journal.missions.iter().rposition(|(_, ok)| *ok);
    let held = after
        .mission
        .as_ref()
        .and_then(|m| journal.missions.iter().rposition(|(u, _)| u == m));
    if last_accepted.is_some() && held < last_accepted {
        acked_unsaved += 1;
    }
    (after, acked_unsaved)
}

/// (whole records, their end) of tlog bytes by the framing alone; `Err(offset)` where a record
/// does not start with a MAVLink magic byte.
fn complete_records(bytes: &[u8]) -> Result<(usize, usize), usize> {
    let (mut n, mut at) = (0, 0);
    while bytes.len() - at >= 8 + 3 {
        let (magic, len, flags) = (bytes[at + 8], usize::from(bytes[at + 9]), bytes[at + 10]);
        let size = match magic {
            0xFD => 12 + len + if flags & 1 != 0 { 13 } else { 0 },
            0xFE => 8 + len,
            _ => return Err(at),
        };
        if at + 8 + size > bytes.len() {
            break;
        }
        at += 8 + size;
        n += 1;
    }
    Ok((n, at))
}

/// The tlog and step CSV of a killed run: readable up to their last complete record.
fn check_logs(tlog: &Path, csv_path: &Path, round: u32) -> (usize, usize) {
    let bytes =
        std::fs::read(tlog).unwrap_or_else(|e| panic!("round {round}: tlog unreadable: {e}"));
    // A SIGKILL may cut the last record (the writer hands the file a buffer at a time, which
    // can end between a stamp and its frame too). The format's framing (8-byte stamp, frame
    // length from its header, as tests/python/read_tlog.py walks it) gives the complete
    // records; all of them must decode with the library, and what follows is less than one.
    let (complete, end) = complete_records(&bytes).unwrap_or_else(|at| {
        panic!(
            "round {round}: tlog {}: no frame start at byte {at}",
            tlog.display()
        )
    });
    assert!(
        bytes.len() - end < 8 + 280,
        "round {round}: tlog {}: {} bytes after the last whole record",
        tlog.display(),
        bytes.len() - end
    );
    let parsed = depthpilot::analysis::tlog::parse_tlog(&bytes[..end]);
    assert!(
        parsed.bad_records == 0 && parsed.skipped_bytes == 0 && parsed.records.len() == complete,
        "round {round}: tlog {}: {} of {complete} whole records decode ({} bad, {} bytes skipped)",
        tlog.display(),
        parsed.records.len(),
        parsed.bad_records,
        parsed.skipped_bytes,
    );
    let last_us = SystemTime::now()
        .duration_since(SystemTime::UNIX_EPOCH)
        .expect("clock")
        .as_secs_f64();
    assert!(
        parsed.records.windows(2).all(|w| w[1].wall >= w[0].wall)
            && parsed
                .records
                .iter()
                .all(|r| r.wall > last_us - 3600.0 && r.wall < last_us + 60.0),
        "round {round}: tlog timestamps out of order or not of this run"
    );
    assert!(
        bytes.len() < 16 * 1024 || !parsed.records.is_empty(),
        "round {round}: {} tlog bytes and no record",
        bytes.len()
    );

    let text = std::fs::read_to_string(csv_path)
        .unwrap_or_else(|e| panic!("round {round}: CSV unreadable: {e}"));
    let whole = match text.rfind('\n') {
        Some(end) => &text[..=end],
        None => panic!("round {round}: the CSV lacks even its header line"),
    };
    let mut reader = csv::ReaderBuilder::new()
        .has_headers(true)
        .from_reader(whole.as_bytes());
    let header = reader
        .headers()
        .expect("CSV header")
        .iter()
        .collect::<Vec<_>>()
        .join(",");
    assert_eq!(header, STEP_CSV_HEADER, "round {round}: CSV header");
    let mut rows = 0usize;
    let mut last_t = f64::NEG_INFINITY;
    for record in reader.records() {
        let record = record.unwrap_or_else(|e| panic!("round {round}: CSV row {rows}: {e}"));
        assert_eq!(
            record.len(),
            10,
            "round {round}: CSV row {rows}: {record:?}"
        );
        for field in record.iter().take(9) {
            assert!(
                field.parse::<f64>().is_ok(),
                "round {round}: CSV row {rows}: {field:?} is no number"
            );
        }
        let t: f64 = record[0].parse().expect("t");
        assert!(
            t > last_t,
            "round {round}: CSV t not increasing at row {rows}"
        );
        last_t = t;
        assert!(
            ["MANUAL", "ALT_HOLD", "GUIDED", "AUTO", "SURFACE"].contains(&&record[9]),
            "round {round}: CSV mode {:?}",
            &record[9]
        );
        rows += 1;
    }
    (parsed.records.len(), rows)
}

/// Start-up check: the daemon loaded exactly what the files hold.
fn check_loaded(client: &mut Client, state: &State, round: u32, full: bool) {
    let defaults = ParamStore::new();
    for name in PARAMS {
        let want = state
            .params
            .get(name)
            .copied()
            .unwrap_or_else(|| defaults.get(name).expect("known"));
        let got = client
            .read_param(name)
            .expect("PARAM_VALUE from the restarted daemon");
        assert_eq!(
            got, want as f32,
            "round {round}: {name} after restart vs params.state"
        );
    }
    // MISSION_COUNT and its opaque id (a hash of every field) every round; all items on
    // `full` rounds (a 300-item download takes ~1.5 s: the embedded rig answers once per tick).
    let (count, id, items) = client
        .download(full)
        .expect("mission download from the restarted daemon");
    let (want_count, want_id) = state.mission.as_ref().map_or((0, 0), |m| (m.len(), m.id()));
    assert_eq!(
        usize::from(count),
        want_count,
        "round {round}: mission size after restart vs mission.plan"
    );
    assert_eq!(
        id, want_id,
        "round {round}: mission opaque id vs mission.plan"
    );
    if full {
        let want: &[MissionItem] = state.mission.as_ref().map_or(&[], |m| m.items());
        assert!(
            items == want,
            "round {round}: downloaded mission differs from mission.plan"
        );
    }
}

fn env<T: std::str::FromStr>(name: &str, default: T) -> T {
    std::env::var(name)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

fn start(state: &Path, logs: &Path) -> DaemonProcess {
    let speedup: String = env("DEPTHPILOT_KILL_SPEEDUP", "10".to_string());
    DaemonProcess::start(
        "tcpin:127.0.0.1:0",
        &[
            "--vehicle",
            "sim:",
            "--speedup",
            &speedup,
            "--state-dir",
            state.to_str().expect("utf-8 path"),
            "--log-dir",
            logs.to_str().expect("utf-8 path"),
        ],
    )
}

fn files(dir: &Path) -> BTreeSet<PathBuf> {
    std::fs::read_dir(dir)
        .map(|rd| rd.filter_map(|e| e.ok()).map(|e| e.path()).collect())
        .unwrap_or_default()
}

#[test]
fn sigkill_mid_write_leaves_old_or_new_state_and_readable_logs() {
    let rounds: u32 = env("DEPTHPILOT_KILL_ROUNDS", 24);
    let seed: u64 = env("DEPTHPILOT_KILL_SEED", 0x6b69_6c6c);
    let big_items: usize = env("DEPTHPILOT_KILL_BIG_ITEMS", 300);
    // Random kills fall within about one hammer cycle (sets, a big and a small upload).
    let random_ms: u64 = env("DEPTHPILOT_KILL_RANDOM_MS", 1500).max(10);
    let base = std::env::temp_dir().join(format!("depthpilot-state-kill-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&base);
    let (state_dir, log_dir) = (base.join("state"), base.join("logs"));
    std::fs::create_dir_all(&state_dir).unwrap();
    println!(
        "state kill: seed {seed:#x}, {rounds} rounds, in {}",
        base.display()
    );
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let counters = Arc::new(Mutex::new([0u32; PARAMS.len()]));
    let began = Instant::now();
    let mut state = State::default();
    let (mut acked_unsaved, mut torn_temps) = (0u32, 0u32);
    let mut by_mode: BTreeMap<&str, (u32, u32)> = BTreeMap::new();
    let mut big_upload_s: Vec<f64> = Vec::new();
    let (mut mid_write, mut mid_params, mut mid_mission, mut seen_by_poll) = (0, 0, 0, 0);
    let (mut total_sets, mut total_uploads, mut tlog_records, mut csv_rows) =
        (0u32, 0u32, 0usize, 0usize);

    for round in 0..rounds {
        let round_began = Instant::now();
        let logs_before = files(&log_dir);
        let mut daemon = start(&state_dir, &log_dir);
        let pid = daemon.child.id();
        let mut client = Client::connect(&daemon.gcs);
        check_loaded(&mut client, &state, round, round % 4 == 1);

        let journal = Arc::new(Mutex::new(Journal::default()));
        let loaded_s = round_began.elapsed().as_secs_f64();
        let killer_handle = client.stream.try_clone().expect("clone the stream");
        let hints = Arc::new(Hints::new());
        let worker = {
            let (journal, hints, counters) = (journal.clone(), hints.clone(), counters.clone());
            std::thread::spawn(move || hammer(client, journal, hints, counters, round, big_items))
        };

        // Random rounds: SIGKILL after a random delay. Watch rounds: after a random warm-up,
        // poll the state directory while the hammer says a rewrite is due (spinning then, idle
        // otherwise) and SIGKILL the moment the temp file of the chosen writer appears.
        let mode = match rng.gen_range(0..10) {
            0..=3 => Kill::Random,
            4..=6 => Kill::Params,
            _ => Kill::Mission {
                skip: rng.gen_range(0..2),
            },
        };
        // write_atomic's temp files of this process.
        let params_tmp = state_dir.join(format!(".{PARAMS_FILE}.tmp{pid}"));
        let mission_tmp = state_dir.join(format!(".{MISSION_FILE}.tmp{pid}"));
        let mission_fresh = || mission_tmp.exists();
        let delay_ms = match mode {
            Kill::Random => rng.gen_range(5..random_ms),
            _ => rng.gen_range(0..200),
        };
        let kill_at = Instant::now() + Duration::from_millis(delay_ms);
        while Instant::now() < kill_at && !worker.is_finished() {
            std::thread::sleep(Duration::from_millis(1));
        }
        // Not seen within the guard (a machine too slow to catch one): killed anyway.
        let guard = Instant::now() + Duration::from_secs(8);
        while mode != Kill::Random && !worker.is_finished() && Instant::now() < guard {
            let armed = match mode {
                Kill::Params => hints.is_open(&hints.params_until),
                _ => {
                    hints.mission_windows.load(Ordering::SeqCst) > mode.skip()
                        && hints.is_open(&hints.mission_until)
                }
            };
            let fresh = || match mode {
                Kill::Params => params_tmp.exists(),
                _ => mission_fresh(),
            };
            if !armed {
                std::thread::sleep(Duration::from_micros(200));
            } else if fresh() {
                seen_by_poll += 1;
                break;
            } else {
                std::hint::spin_loop();
            }
        }
        let hammer_s = round_began.elapsed().as_secs_f64() - loaded_s;
        daemon.child.kill().expect("SIGKILL");
        daemon.child.wait().expect("reap");
        let _ = killer_handle.shutdown(Shutdown::Both);
        match worker.join() {
            Ok(Ok(())) => {}
            Ok(Err(e)) => panic!("round {round}: the client failed: {e}"),
            Err(p) => std::panic::resume_unwind(p),
        }

        // Post mortem. A temp file of this pid proves the kill landed between its creation and
        // its rename.
        let temps = temp_files(&state_dir);
        let p_mid = params_tmp.exists();
        let m_mid = mission_fresh();
        mid_params += u32::from(p_mid);
        mid_mission += u32::from(m_mid);
        mid_write += u32::from(p_mid || m_mid);
        // A temp file that does not parse whole was cut inside the data write itself.
        let cut = (p_mid
            && std::fs::read_to_string(&params_tmp).map_or(true, |t| parse_state(&t).is_err()))
            || (m_mid && load_mission_file(&mission_tmp, &MissionLimits::default()).is_err());
        torn_temps += u32::from(cut);
        let tally = by_mode.entry(mode.label()).or_insert((0, 0));
        tally.0 += 1;
        tally.1 += u32::from(p_mid || m_mid);
        let j = journal.lock().unwrap();
        total_sets += j.sets;
        total_uploads += j.uploads;
        big_upload_s.extend(&j.big_upload_s);
        let (after, unsaved) = check_state(&state_dir, &state, &j, round);
        acked_unsaved += unsaved;
        let new_logs: Vec<PathBuf> = files(&log_dir).difference(&logs_before).cloned().collect();
        let tlog = new_logs
            .iter()
            .find(|p| p.extension().is_some_and(|e| e == "tlog"));
        let csv_file = new_logs
            .iter()
            .find(|p| p.extension().is_some_and(|e| e == "csv"));
        let (Some(tlog), Some(csv_file)) = (tlog, csv_file) else {
            panic!(
                "round {round}: no new tlog and CSV in {}: {new_logs:?}",
                log_dir.display()
            );
        };
        let (records, rows) = check_logs(tlog, csv_file, round);
        tlog_records += records;
        csv_rows += rows;
        println!(
            "round {round:2}: {:8} start+check {loaded_s:.2} s, SIGKILL after {hammer_s:.2} s, {} sets, \
             {} uploads; mid-write: params {p_mid} mission {m_mid} (temp torn {cut}); files: {} params, mission {} \
             items; temp files {}; tlog {records} records, csv {rows} rows",
            mode.label(),
            j.sets,
            j.uploads,
            after.params.len(),
            after.mission.as_ref().map_or(0, Mission::len),
            temps.len(),
        );
        drop(j);
        state = after;
    }

    // The last start on what the last kill left, then a clean stop.
    let mut daemon = start(&state_dir, &log_dir);
    let mut client = Client::connect(&daemon.gcs);
    check_loaded(&mut client, &state, rounds, true);
    drop(client);
    assert_eq!(
        daemon.terminate(),
        Some(0),
        "SIGTERM after the last round gives exit 0"
    );
    let leftover = temp_files(&state_dir);
    let wall = began.elapsed().as_secs_f64();
    let mean_upload = big_upload_s.iter().sum::<f64>() / big_upload_s.len().max(1) as f64;
    println!(
        "state kill: {rounds} rounds in {wall:.1} s; {total_sets} PARAM_SETs and {total_uploads} \
         mission uploads ({big_items}/2 items, {} big ones completed, {:.0} ms each); kills that landed \
         mid-write (temp file left behind): {mid_write} of {rounds} ({mid_params} params.state, \
         {mid_mission} mission.plan; {torn_temps} of them left a torn temp file); per mode (rounds, mid-write): {by_mode:?}; the poll saw a temp \
         file {seen_by_poll} times; acknowledged changes not yet in the files at the kill: {acked_unsaved}; tlog records {tlog_records}, CSV rows {csv_rows}; temp files \
         left in the state dir at the end: {leftover:?}",
        big_upload_s.len(),
        mean_upload * 1e3,
    );
    assert!(
        total_sets > rounds && total_uploads > 0,
        "the client changed state every round"
    );
    assert!(
        mid_write > 0,
        "no kill landed while a temp file existed: the test proved nothing"
    );
    // Each start removes the temp files killed writers left; a clean stop leaves none.
    assert!(leftover.is_empty(), "temp files left: {leftover:?}");
    let _ = std::fs::remove_dir_all(&base);
}

/// The checks of the kill test reject what they must: a torn or foreign params.state, a value
/// never sent, a mission that is not one of those uploaded, a torn tlog or CSV in the middle.
#[test]
fn the_post_mortem_checks_reject_torn_or_foreign_state() {
    use depthpilot::mission::file::{mission_to_string, MissionFormat};
    use depthpilot::params::file::state_text;
    use depthpilot::params::Source;
    use std::panic::{catch_unwind, AssertUnwindSafe};

    let dir =
        std::env::temp_dir().join(format!("depthpilot-state-kill-self-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    // The expected panics (inside `fails`) are not printed; any other is, as usual.
    let this = std::thread::current().id();
    let expecting = Arc::new(std::sync::atomic::AtomicBool::new(false));
    let default_hook = std::panic::take_hook();
    {
        let expecting = expecting.clone();
        std::panic::set_hook(Box::new(move |info| {
            if std::thread::current().id() != this || !expecting.load(Ordering::SeqCst) {
                default_hook(info);
            }
        }));
    }
    let fails = |what: &str, f: &dyn Fn()| {
        expecting.store(true, Ordering::SeqCst);
        let result = catch_unwind(AssertUnwindSafe(f));
        expecting.store(false, Ordering::SeqCst);
        assert!(result.is_err(), "the check accepted {what}");
    };

    // A journal: MPC_ALPHA sent 2.5 and 3.0, one big and one small mission uploaded.
    let sent = [mission(300, 1, 1), mission(2, 1, 2)];
    let mut journal = Journal::default();
    journal
        .params
        .insert("MPC_ALPHA", vec![(2.5, true), (3.0, false)]);
    journal.missions = sent.iter().map(|m| (m.clone(), true)).collect();
    let state_with = |value: f64| {
        let mut store = ParamStore::new();
        store
            .set_id(find("MPC_ALPHA").unwrap(), value, Source::Gcs)
            .unwrap();
        state_text(&store)
    };
    let params = dir.join(PARAMS_FILE);
    let plan = dir.join(MISSION_FILE);
    let before = State::default();

    // Accepted: a sent value and one of the uploaded missions.
    std::fs::write(&params, state_with(3.0)).unwrap();
    std::fs::write(&plan, mission_to_string(&sent[0], MissionFormat::Plan)).unwrap();
    let (after, _) = check_state(&dir, &before, &journal, 0);
    assert_eq!(after.params.get("MPC_ALPHA"), Some(&3.0));
    assert_eq!(after.mission.as_ref(), Some(&sent[0]));

    // A value never sent, a torn params.state, a parameter nobody set.
    std::fs::write(&params, state_with(7.0)).unwrap();
    fails("a value never sent", &|| {
        check_state(&dir, &before, &journal, 0);
    });
    let full = state_with(3.0);
    std::fs::write(&params, &full[..full.len() - 5]).unwrap();
    fails("a torn params.state", &|| {
        check_state(&dir, &before, &journal, 0);
    });
    let mut store = ParamStore::new();
    store
        .set_id(find("MPC_P").unwrap(), 90.0, Source::Gcs)
        .unwrap();
    std::fs::write(&params, state_text(&store)).unwrap();
    fails("a parameter nobody set", &|| {
        check_state(&dir, &before, &journal, 0);
    });
    std::fs::write(&params, state_with(2.5)).unwrap();

    // A mission nobody uploaded (the big one cut to its first 150 items), a torn plan.
    let half = Mission::new(sent[0].items()[..150].to_vec(), &MissionLimits::default()).unwrap();
    std::fs::write(&plan, mission_to_string(&half, MissionFormat::Plan)).unwrap();
    fails("a mission nobody uploaded", &|| {
        check_state(&dir, &before, &journal, 0);
    });
    let text = mission_to_string(&sent[0], MissionFormat::Plan);
    std::fs::write(&plan, &text[..text.len() / 2]).unwrap();
    fails("a torn mission.plan", &|| {
        check_state(&dir, &before, &journal, 0);
    });
    std::fs::remove_file(&plan).unwrap();
    let had = State {
        mission: Some(sent[1].clone()),
        ..State::default()
    };
    fails("a vanished mission.plan", &|| {
        check_state(&dir, &had, &journal, 0);
    });

    // Logs: whole records then a cut-off one pass; garbage in the middle does not.
    let mut encoder = FrameEncoder::new(1, 1);
    let mut tlog = Vec::new();
    let now_us = SystemTime::now()
        .duration_since(SystemTime::UNIX_EPOCH)
        .unwrap()
        .as_micros() as u64;
    for k in 0..50u64 {
        tlog.extend_from_slice(&(now_us + k).to_be_bytes());
        encoder.encode(&heartbeat(), &mut tlog);
    }
    let csv_text = format!("{STEP_CSV_HEADER}\n1.0000,0.1,0,0,0,0,NaN,0,0.00,MANUAL\n1.1667,0.1,0,0,0,0,NaN,0,0.00,MANUAL\n1.33");
    let (tlog_path, csv_path) = (dir.join("run.tlog"), dir.join("run.csv"));
    std::fs::write(&tlog_path, &tlog[..tlog.len() - 7]).unwrap();
    std::fs::write(&csv_path, &csv_text).unwrap();
    assert_eq!(check_logs(&tlog_path, &csv_path, 0), (49, 2));
    let mut broken = tlog.clone();
    for b in &mut broken[400..700] {
        *b = 0x55;
    }
    std::fs::write(&tlog_path, &broken).unwrap();
    fails("a tlog torn in the middle", &|| {
        check_logs(&tlog_path, &csv_path, 0);
    });
    let mut flipped = tlog.clone();
    flipped[8 * 21 + 17 * 20 + 9] ^= 0x40;
    std::fs::write(&tlog_path, &flipped).unwrap();
    fails("a tlog with a bad record in the middle", &|| {
        check_logs(&tlog_path, &csv_path, 0);
    });
    std::fs::write(&tlog_path, &tlog).unwrap();
    std::fs::write(
        &csv_path,
        csv_text.replace("1.1667,0.1,0,0,0,0,NaN,0,0.00,MANUAL", "1.1667,0.1,0"),
    )
    .unwrap();
    fails("a CSV torn in the middle", &|| {
        check_logs(&tlog_path, &csv_path, 0);
    });
    let _ = std::fs::remove_dir_all(&dir);
}
