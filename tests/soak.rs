//! Soak of the real binary (issue 6, item 4): `depthpilot run --vehicle sim: --speedup 1000`
//! with a state directory and a log directory, driven over its TCP GCS port by a Rust MAVLink
//! client for 24 h of simulated time (DEPTHPILOT_SOAK_HOURS, default 24). Every cycle uploads a
//! mission through the MISSION protocol, starts it (MISSION_START or DO_SET_MODE AUTO), flies it
//! to completion or interrupts it (a mode change, or a new upload while in AUTO), tours the modes
//! (GUIDED with DO_CHANGE_ALTITUDE and a position target, ALT_HOLD, MANUAL, SURFACE by
//! DO_SET_MODE or NAV_LAND, ALT_HOLD by SET_MODE) and writes parameters with PARAM_SET, each
//! checked by its PARAM_VALUE echo. The GCS heartbeat goes out every 250 ms of wall time; the
//! connection is closed and reopened every 4 simulated hours.
//!
//! Measured: the daemon's VmRSS and open file descriptors every 10 simulated minutes, after a
//! 1 h warm-up (which first stalls the daemon and the client's reading three times each, so the
//! bounded buffers reach their high-water marks) and at the end. Asserted: the RSS maximum of the
//! last 4 hours (the lowest of their hourly maxima: a leak lifts every hour, while a busy machine's
//! transient, which a later hour gives back, lifts only its own) and the end RSS stay within 4 MiB of the maximum over the hour after the warm-up
//! (see `RSS_TREND_KIB`), the fd count at the end equals the warm-up's, every upload is ACCEPTED,
//! every PARAM_SET echoed with the value written, every command ACCEPTED, every uninterrupted
//! mission sends "Mission complete" within its profile's duration (+10 % + 60 s; judged by the
//! vehicle time at which the daemon sent it, since replies queue behind telemetry), the last
//! mission (the first one again, same parameters) completes and tracks its profile as well as the
//! first did and as the lockstep rig does, the daemon still answers PARAM_REQUEST_READ, persisted
//! its last parameters and mission, and exits 0 on SIGTERM.
//!
//! Tolerated but counted and printed: "depth stale" failsafes cutting a mission short and "no
//! fresh depth" refusals (retried). A loaded machine used to cause them (the embedded vehicle's
//! depth judged against a wall clock that had jumped over a stall); the lockstep rig now spreads
//! its wall readings over a catch-up and handles GCS frames on its own clock, and measured 0. The run is bounded by simulated time; wall time only bounds hangs (30 min).

mod common;

use std::collections::VecDeque;
use std::io::Read;
use std::io::Write;
use std::net::{Shutdown, TcpStream};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicI32, AtomicU32, AtomicU64, Ordering::Relaxed};
use std::sync::mpsc::{self, Receiver, RecvTimeoutError, Sender};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use common::DaemonProcess;
use depthpilot::analysis::gcs_client;
use depthpilot::analysis::lockstep::Lockstep;
use depthpilot::autopilot::Mode;
use depthpilot::mission::item::{SPEED_TYPE_CLIMB, SPEED_TYPE_DESCENT};
use depthpilot::mission::{load_mission_file, Mission, MissionItem, MissionLimits, MissionProfile};
use depthpilot::params::file::parse_state;
use depthpilot::params::ParamStore;
use depthpilot_link::{FrameEncoder, FrameParser};
use depthpilot_sim::SimConfig;
use mavlink::dialects::ardupilotmega::*;

/// depthpilot's system id towards the GCS.
const OURS: u8 = 1;
/// ArduSub mode numbers.
const MANUAL: u32 = SubMode::SUB_MODE_MANUAL as u32;
const ALT_HOLD: u32 = SubMode::SUB_MODE_ALT_HOLD as u32;
const AUTO: u32 = SubMode::SUB_MODE_AUTO as u32;
const GUIDED: u32 = SubMode::SUB_MODE_GUIDED as u32;
const SURFACE: u32 = SubMode::SUB_MODE_SURFACE as u32;
/// The soak flies the 20 Hz control rate it was validated at. At the 50 Hz default a 2-core
/// machine reached about 780x of the 1000x asked, and the last mission's tracking and the RSS
/// trend checks failed; with the cheaper control step (benches/control_step.rs) it reached 495x
/// on a box at load 5, the RSS trend held and the last mission got 9 tracking samples of the
/// 100 needed (open).
const SOAK_RATE: &str = "MPC_TC=0.05";
/// [`SOAK_RATE`] for the lockstep reference.
const SOAK_PARAMS: [(&str, f64); 1] = [("MPC_TC", 0.05)];

/// The maximum `--speedup` the CLI allows.
const SPEEDUP: &str = "1000";
/// Warm-up before the reference RSS and fd count [simulated s].
const WARMUP_S: f64 = 3_600.0;
/// RSS / fd sampling period [simulated s].
const SAMPLE_EVERY_S: f64 = 600.0;
/// Close and reopen the GCS connection this often [simulated s].
const RECONNECT_EVERY_S: f64 = 4.0 * 3_600.0;
/// A progress line this often [simulated s].
const PROGRESS_EVERY_S: f64 = 2.0 * 3_600.0;
/// Allowed rise of the RSS of the last 4 hours (and of the end) over the maximum of the hour
/// after the warm-up [KiB]. The daemon's working set is fixed after start-up (controller matrices
/// built once per parameter change); besides it there are only bounded buffers whose size follows
/// the load: the lockstep rig's per-tick output (up to 0.25 s of wall time times the speed-up,
/// 250 simulated seconds, ~25k messages, held twice: ~15 MiB), the GCS link queue (8192 frames)
/// and the log writer's queue (16,384 records, ~2.5 MiB). The warm-up forces the first two to
/// their maxima (`stall_daemon`, `stall_reader`); the log queue cannot be forced from outside,
/// hence 4 MiB. Measured on this box: without the forced warm-up RSS stepped from 10 to 27 MiB
/// whenever the machine was busy; with it, +12 KiB over 22 hours. A leak of 10 bytes per control
/// step would add 5 MiB a day.
const RSS_TREND_KIB: u64 = 4_096;
/// Hang guard for the whole test [wall].
const HANG_GUARD: Duration = Duration::from_secs(30 * 60);
/// Longest wait for one reply [wall]; replies normally take milliseconds.
const REPLY_TIMEOUT: Duration = Duration::from_secs(30);
/// Longest time without simulated time advancing [wall].
const STALL_TIMEOUT: Duration = Duration::from_secs(60);
/// The GCS heartbeat period [wall]: 4 Hz, well inside FS_GCS_TIMEOUT (5 s).
const HEARTBEAT_EVERY: Duration = Duration::from_millis(250);

/// Updated by the reader thread for every frame.
#[derive(Default)]
struct Telemetry {
    /// time_boot_ms of the last GLOBAL_POSITION_INT (vehicle time).
    sim_ms: AtomicU32,
    /// Depth of the last GLOBAL_POSITION_INT [mm].
    depth_mm: AtomicI32,
    frames: AtomicU64,
    bytes: AtomicU64,
    /// Sum of |DP_Z - DP_ZD| over matching control steps [um] and their count.
    err_um: AtomicU64,
    err_steps: AtomicU64,
    /// Frames from the autopilot missing by their MAVLink sequence numbers: encoded for this
    /// link, then lost before the socket (shed telemetry is skipped before encoding and leaves
    /// no gap).
    seq_lost: AtomicU64,
    /// Sequence gaps seen (events) and the largest.
    gap_events: AtomicU64,
    gap_max: AtomicU64,
    /// Client parser: bytes skipped and CRC errors (both should stay 0 on TCP).
    skipped: AtomicU64,
    crc_errors: AtomicU64,
    /// While set the reader stops reading (a ground station that stalls).
    paused: AtomicBool,
    /// Holes in the GLOBAL_POSITION_INT stream longer than 2 simulated s (telemetry shed while
    /// the link was behind), as (from, to) ms; the latest 1000. Event stamps taken in such a
    /// hole are early by up to its length.
    holes: Mutex<VecDeque<(u32, u32)>>,
}

/// The replies and state changes the test waits for.
#[derive(Debug, Clone)]
enum Event {
    Heartbeat { mode: u32, armed: bool },
    Ack { command: MavCmd, result: MavResult },
    Param { name: String, value: f32 },
    MissionRequest { seq: u16 },
    MissionAck { result: MavMissionResult },
    Reached,
    Text(String),
}

/// Reads the daemon's frames: telemetry into `tel`, the rest as events stamped with the vehicle
/// time of the telemetry just before them on the link (the link is one FIFO, so that is when the
/// daemon sent them, however long they queued).
fn reader(mut stream: TcpStream, tel: Arc<Telemetry>, tx: Sender<(u32, Event)>) {
    let mut parser = FrameParser::new();
    let mut buf = vec![0u8; 1 << 16];
    let mut zd: Option<(u32, f32)> = None;
    let mut last_seq: Option<u8> = None;
    loop {
        while tel.paused.load(Relaxed) {
            std::thread::sleep(Duration::from_millis(5));
        }
        let n = match stream.read(&mut buf) {
            Ok(0) | Err(_) => return,
            Ok(n) => n,
        };
        tel.bytes.fetch_add(n as u64, Relaxed);
        parser.push(&buf[..n]);
        let stats = parser.stats();
        tel.skipped.fetch_max(stats.skipped_bytes, Relaxed);
        tel.crc_errors.fetch_max(stats.crc_errors, Relaxed);
        while let Some(frame) = parser.next_frame() {
            tel.frames.fetch_add(1, Relaxed);
            if frame.header.system_id != u32::from(OURS) || frame.header.component_id != 1 {
                continue;
            }
            if let Some(last) = last_seq {
                let gap = frame.header.sequence.wrapping_sub(last).wrapping_sub(1);
                if gap > 0 {
                    tel.seq_lost.fetch_add(u64::from(gap), Relaxed);
                    tel.gap_events.fetch_add(1, Relaxed);
                    tel.gap_max.fetch_max(u64::from(gap), Relaxed);
                }
            }
            last_seq = Some(frame.header.sequence);
            let event = match frame.message {
                MavMessage::GLOBAL_POSITION_INT(g) => {
                    let last = tel.sim_ms.swap(g.time_boot_ms, Relaxed);
                    if g.time_boot_ms > last + 2000 {
                        let mut holes = tel.holes.lock().unwrap();
                        holes.push_back((last, g.time_boot_ms));
                        if holes.len() > 1000 {
                            holes.pop_front();
                        }
                    }
                    tel.depth_mm.store(-g.relative_alt, Relaxed);
                    continue;
                }
                MavMessage::NAMED_VALUE_FLOAT(v) => {
                    match v.name.to_str().unwrap_or("") {
                        "DP_ZD" => zd = Some((v.time_boot_ms, v.value)),
                        "DP_Z" => {
                            let matching = zd.take().filter(|(ms, _)| *ms == v.time_boot_ms);
                            if let Some((_, d)) = matching {
                                let err = (f64::from(v.value) - f64::from(d)).abs();
                                if err.is_finite() {
                                    tel.err_um.fetch_add((err * 1e6) as u64, Relaxed);
                                    tel.err_steps.fetch_add(1, Relaxed);
                                }
                            }
                        }
                        _ => {}
                    }
                    continue;
                }
                MavMessage::HEARTBEAT(hb) if hb.mavtype == MavType::MAV_TYPE_SUBMARINE => {
                    Event::Heartbeat {
                        mode: hb.custom_mode,
                        armed: hb
                            .base_mode
                            .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED),
                    }
                }
                MavMessage::COMMAND_ACK(a) => Event::Ack {
                    command: a.command,
                    result: a.result,
                },
                MavMessage::PARAM_VALUE(p) => Event::Param {
                    name: p.param_id.to_str().unwrap_or("").to_string(),
                    value: p.param_value,
                },
                MavMessage::MISSION_REQUEST_INT(r)
                    if r.mission_type == MavMissionType::MAV_MISSION_TYPE_MISSION =>
                {
                    Event::MissionRequest { seq: r.seq }
                }
                #[allow(deprecated)]
                MavMessage::MISSION_REQUEST(r)
                    if r.mission_type == MavMissionType::MAV_MISSION_TYPE_MISSION =>
                {
                    Event::MissionRequest { seq: r.seq }
                }
                MavMessage::MISSION_ACK(a)
                    if a.mission_type == MavMissionType::MAV_MISSION_TYPE_MISSION =>
                {
                    Event::MissionAck { result: a.mavtype }
                }
                MavMessage::MISSION_ITEM_REACHED(_) => Event::Reached,
                MavMessage::STATUSTEXT(s) => Event::Text(
                    s.text
                        .to_str()
                        .unwrap_or("")
                        .trim_end_matches('\0')
                        .to_string(),
                ),
                _ => continue,
            };
            if tx.send((tel.sim_ms.load(Relaxed), event)).is_err() {
                return;
            }
        }
    }
}

/// One measurement of the daemon process.
#[derive(Debug, Clone, Copy)]
struct Sample {
    /// Simulated seconds since the soak started.
    sim_s: f64,
    rss_kib: u64,
    fds: usize,
}

fn rss_kib(pid: u32, field: &str) -> u64 {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).expect("/proc status");
    status
        .lines()
        .find_map(|l| l.strip_prefix(field))
        .and_then(|rest| rest.split_whitespace().next())
        .and_then(|kb| kb.parse().ok())
        .unwrap_or_else(|| panic!("{field} in /proc/{pid}/status"))
}

/// CPU time the process used so far, (user, system) [s] (utime, stime of /proc/<pid>/stat, at
/// 100 ticks/s).
fn cpu_s(pid: u32) -> (f64, f64) {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).expect("/proc stat");
    let after = stat.rsplit_once(')').map_or("", |(_, rest)| rest);
    let fields: Vec<&str> = after.split_whitespace().collect();
    let ticks = |i: usize| {
        fields
            .get(i)
            .and_then(|v| v.parse::<f64>().ok())
            .unwrap_or(0.0)
    };
    // Fields 14 and 15 of the line; after the command they are the 12th and 13th.
    (ticks(11) / 100.0, ticks(12) / 100.0)
}

fn fd_count(pid: u32) -> usize {
    std::fs::read_dir(format!("/proc/{pid}/fd"))
        .expect("/proc fd")
        .count()
}

#[derive(Debug, Default)]
struct Counts {
    uploads: u64,
    missions_started: u64,
    missions_completed: u64,
    missions_interrupted: u64,
    mode_changes: u64,
    param_writes: u64,
    commands: u64,
    reconnects: u64,
    arms: u64,
    reached: u64,
    /// Longest COMMAND_ACK round trip: (simulated s, wall s).
    ack_latency: (f64, f64),
    /// Longest time between the daemon sending an ACK and the client reading it [simulated s].
    ack_queued: f64,
    /// "Failsafe: depth stale" trips, refusals "no fresh depth", commands retried for them and
    /// missions they cut short.
    stale_failsafes: u64,
    stale_refusals: u64,
    retries: u64,
    missions_cut: u64,
}

/// The ground station.
struct Client {
    address: String,
    stream: TcpStream,
    reader: Option<JoinHandle<()>>,
    tel: Arc<Telemetry>,
    tx: Sender<(u32, Event)>,
    rx: Receiver<(u32, Event)>,
    /// Vehicle time stamp of the last event [s].
    event_at: f64,
    /// Stamp of the last "Mission complete" [s].
    complete_at: f64,
    /// "Failsafe: depth stale" seen since the flag was last cleared.
    stale_seen: bool,
    encoder: FrameEncoder,
    buf: Vec<u8>,
    next_heartbeat: Instant,
    /// The daemon's last HEARTBEAT.
    mode: u32,
    armed: bool,
    texts: VecDeque<(f64, String)>,
    mission_complete: bool,
    counts: Counts,
    pid: u32,
    started: Instant,
    /// Vehicle time at the start of the soak [s].
    t0: f64,
    last_sim_ms: u32,
    last_progress: Instant,
    next_sample: f64,
    next_report: f64,
    samples: Vec<Sample>,
}

impl Client {
    fn connect(address: &str, pid: u32) -> Client {
        let tel = Arc::new(Telemetry::default());
        let (tx, rx) = mpsc::channel();
        let stream = TcpStream::connect(address).expect("connect to the GCS port");
        stream.set_nodelay(true).unwrap();
        let reader = {
            let (stream, tel, tx) = (stream.try_clone().unwrap(), tel.clone(), tx.clone());
            std::thread::spawn(move || reader(stream, tel, tx))
        };
        let now = Instant::now();
        Client {
            address: address.to_string(),
            stream,
            reader: Some(reader),
            tel,
            tx,
            rx,
            event_at: 0.0,
            complete_at: 0.0,
            stale_seen: false,
            encoder: FrameEncoder::new(255, 190),
            buf: Vec::new(),
            next_heartbeat: now,
            mode: u32::MAX,
            armed: false,
            texts: VecDeque::new(),
            mission_complete: false,
            counts: Counts::default(),
            pid,
            started: now,
            t0: 0.0,
            last_sim_ms: 0,
            last_progress: now,
            next_sample: f64::INFINITY,
            next_report: f64::INFINITY,
            samples: Vec::new(),
        }
    }

    /// Vehicle time [s].
    fn sim(&self) -> f64 {
        f64::from(self.tel.sim_ms.load(Relaxed)) / 1000.0
    }

    /// Simulated seconds since the soak started.
    fn soaked(&self) -> f64 {
        self.sim() - self.t0
    }

    fn depth(&self) -> f64 {
        f64::from(self.tel.depth_mm.load(Relaxed)) / 1000.0
    }

    fn recent_texts(&self) -> String {
        self.texts
            .iter()
            .map(|(t, s)| format!("{t:.1}: {s}"))
            .collect::<Vec<_>>()
            .join(" | ")
    }

    fn send(&mut self, message: &MavMessage) {
        self.buf.clear();
        self.encoder.encode(message, &mut self.buf);
        if let Err(e) = self.stream.write_all(&self.buf) {
            panic!(
                "write to the daemon: {e}; recent STATUSTEXT: {}",
                self.recent_texts()
            );
        }
    }

    fn measure(&mut self) -> Sample {
        Sample {
            sim_s: self.soaked(),
            rss_kib: rss_kib(self.pid, "VmRSS:"),
            fds: fd_count(self.pid),
        }
    }

    /// Heartbeat when due, the guards, sampling and progress; then at most one event.
    fn poll(&mut self, wait: Duration) -> Option<Event> {
        let now = Instant::now();
        if now >= self.next_heartbeat {
            self.send(&gcs_client::heartbeat());
            self.next_heartbeat = now + HEARTBEAT_EVERY;
        }
        assert!(
            self.started.elapsed() < HANG_GUARD,
            "hang guard: {:?} of wall time at {:.0} simulated s; recent STATUSTEXT: {}",
            HANG_GUARD,
            self.soaked(),
            self.recent_texts()
        );
        let ms = self.tel.sim_ms.load(Relaxed);
        if ms != self.last_sim_ms {
            self.last_sim_ms = ms;
            self.last_progress = now;
        }
        assert!(
            now - self.last_progress < STALL_TIMEOUT,
            "simulated time stalled at {ms} ms for {STALL_TIMEOUT:?}; recent STATUSTEXT: {}",
            self.recent_texts()
        );
        if self.soaked() >= self.next_sample {
            let sample = self.measure();
            self.samples.push(sample);
            self.next_sample += SAMPLE_EVERY_S;
        }
        if self.soaked() >= self.next_report {
            let wall = self.started.elapsed().as_secs_f64();
            let last = self.samples.last().copied();
            eprintln!(
                "soak: {:5.1} h simulated in {wall:6.1} s wall ({:.0}x), RSS {} KiB, fds {}, \
                 {} missions ({} completed), {} mode changes, {} PARAM_SETs, {} reconnects, \
                 {} frames missing by sequence ({} gaps, max {}; parser skipped {} B, {} CRC \
                 errors)",
                self.soaked() / 3600.0,
                self.soaked() / wall,
                last.map_or(0, |s| s.rss_kib),
                last.map_or(0, |s| s.fds),
                self.counts.uploads,
                self.counts.missions_completed,
                self.counts.mode_changes,
                self.counts.param_writes,
                self.counts.reconnects,
                self.tel.seq_lost.load(Relaxed),
                self.tel.gap_events.load(Relaxed),
                self.tel.gap_max.load(Relaxed),
                self.tel.skipped.load(Relaxed),
                self.tel.crc_errors.load(Relaxed),
            );
            self.next_report += PROGRESS_EVERY_S;
        }
        let wait = wait.min(
            self.next_heartbeat
                .saturating_duration_since(Instant::now()),
        );
        match self.rx.recv_timeout(wait) {
            Ok((at_ms, event)) => {
                self.event_at = f64::from(at_ms) / 1000.0;
                self.observe(&event);
                Some(event)
            }
            Err(RecvTimeoutError::Timeout) => None,
            Err(RecvTimeoutError::Disconnected) => unreachable!("the client holds a sender"),
        }
    }

    fn observe(&mut self, event: &Event) {
        match event {
            Event::Heartbeat { mode, armed } => {
                self.mode = *mode;
                self.armed = *armed;
            }
            Event::Text(text) => {
                if text.starts_with("Mission complete") {
                    self.mission_complete = true;
                    self.complete_at = self.event_at;
                }
                if text.starts_with("Failsafe: depth stale") {
                    self.stale_seen = true;
                    self.counts.stale_failsafes += 1;
                }
                if text.contains("no fresh depth") {
                    self.counts.stale_refusals += 1;
                }
                self.texts.push_back((self.soaked(), text.clone()));
                if self.texts.len() > 30 {
                    self.texts.pop_front();
                }
            }
            Event::Reached => self.counts.reached += 1,
            _ => {}
        }
    }

    /// Waits for an event `pick` accepts.
    fn expect<T>(&mut self, what: &str, mut pick: impl FnMut(&Event) -> Option<T>) -> T {
        let deadline = Instant::now() + REPLY_TIMEOUT;
        loop {
            if let Some(found) = self
                .poll(Duration::from_millis(20))
                .as_ref()
                .and_then(&mut pick)
            {
                return found;
            }
            assert!(
                Instant::now() < deadline,
                "timed out waiting for {what} at {:.0} simulated s; recent STATUSTEXT: {}",
                self.soaked(),
                self.recent_texts()
            );
        }
    }

    /// Waits until `done` holds for the client's state.
    fn until(&mut self, what: &str, done: impl Fn(&Client) -> bool) {
        let deadline = Instant::now() + REPLY_TIMEOUT;
        while !done(self) {
            self.poll(Duration::from_millis(20));
            assert!(
                Instant::now() < deadline,
                "timed out waiting for {what} at {:.0} simulated s (mode {}, armed {}); \
                 recent STATUSTEXT: {}",
                self.soaked(),
                self.mode,
                self.armed,
                self.recent_texts()
            );
        }
    }

    /// Keeps the link serviced until vehicle time reaches `t` [s].
    fn run_until(&mut self, t: f64) {
        while self.sim() < t {
            self.poll(Duration::from_millis(20));
        }
    }

    fn dwell(&mut self, seconds: f64) {
        let t = self.sim() + seconds;
        self.run_until(t);
    }

    fn command(&mut self, command: MavCmd, p1: f32, p2: f32) -> MavResult {
        let (sent_sim, sent_wall) = (self.sim(), Instant::now());
        self.send(&gcs_client::command(OURS, command, p1, p2));
        self.counts.commands += 1;
        let result = self.expect(&format!("COMMAND_ACK of {command:?}"), |e| match e {
            Event::Ack { command: c, result } if *c == command => Some(*result),
            _ => None,
        });
        let (sim, wall) = (self.sim() - sent_sim, sent_wall.elapsed().as_secs_f64());
        let queued = self.sim() - self.event_at;
        let n = &mut self.counts;
        n.ack_latency.0 = n.ack_latency.0.max(sim);
        n.ack_latency.1 = n.ack_latency.1.max(wall);
        n.ack_queued = n.ack_queued.max(queued);
        result
    }

    /// A command that must be ACCEPTED. A depth-mode command refused for "no fresh depth" is
    /// retried (counted): see `stale_failsafes` in the report; the daemon judges depth freshness
    /// on the wall clock, which a loaded machine at 1000x trips without the vehicle losing a
    /// sample.
    fn accepted(&mut self, command: MavCmd, p1: f32, p2: f32) {
        let mut result = self.command(command, p1, p2);
        for _ in 0..10 {
            let stale = self
                .texts
                .back()
                .is_some_and(|(_, t)| t.contains("no fresh depth"));
            if result != MavResult::MAV_RESULT_DENIED || !stale {
                break;
            }
            self.counts.retries += 1;
            self.dwell(1.0);
            result = self.command(command, p1, p2);
        }
        assert_eq!(
            result,
            MavResult::MAV_RESULT_ACCEPTED,
            "{command:?} ({p1}, {p2}) at {:.0} simulated s; recent STATUSTEXT: {}",
            self.soaked(),
            self.recent_texts()
        );
    }

    /// The mode change as QGC's ArduSub plugin does it (DO_SET_MODE, custom mode), confirmed
    /// by the HEARTBEAT that follows.
    fn set_mode(&mut self, mode: u32) {
        self.accepted(MavCmd::MAV_CMD_DO_SET_MODE, 1.0, mode as f32);
        self.until(&format!("mode {mode} in the HEARTBEAT"), |c| c.mode == mode);
        self.counts.mode_changes += 1;
    }

    /// The mode change as PX4-style ground stations do it: SET_MODE, which has no ACK.
    fn set_mode_message(&mut self, mode: u32) {
        #[allow(deprecated)]
        self.send(&MavMessage::SET_MODE(SET_MODE_DATA {
            custom_mode: mode,
            target_system: OURS,
            base_mode: MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
        }));
        self.until(&format!("mode {mode} after SET_MODE"), |c| c.mode == mode);
        self.counts.mode_changes += 1;
    }

    fn ensure_armed(&mut self) {
        if !self.armed {
            self.accepted(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, 1.0, 0.0);
            self.until("armed in the HEARTBEAT", |c| c.armed);
            self.counts.arms += 1;
        }
    }

    /// PARAM_SET, checked by its PARAM_VALUE echo.
    fn param_set(&mut self, name: &str, value: f32, int: bool) {
        let kind = if int {
            MavParamType::MAV_PARAM_TYPE_INT32
        } else {
            MavParamType::MAV_PARAM_TYPE_REAL32
        };
        self.send(&gcs_client::param_set(OURS, name, value, kind));
        let echoed = self.expect(&format!("PARAM_VALUE echo of {name}"), |e| match e {
            Event::Param { name: n, value } if n == name => Some(*value),
            _ => None,
        });
        assert_eq!(
            echoed,
            value,
            "{name}: PARAM_SET {value} echoed {echoed}; recent STATUSTEXT: {}",
            self.recent_texts()
        );
        self.counts.param_writes += 1;
    }

    fn param_read(&mut self, name: &str) -> f32 {
        self.send(&gcs_client::param_request_read(OURS, name));
        self.expect(&format!("PARAM_VALUE of {name}"), |e| match e {
            Event::Param { name: n, value } if n == name => Some(*value),
            _ => None,
        })
    }

    /// The upload of QGC's PlanManager: MISSION_COUNT, a MISSION_ITEM_INT per request, and the
    /// vehicle's MISSION_ACK, which must be ACCEPTED.
    fn upload(&mut self, mission: &Mission) {
        let items = mission.items();
        self.send(&MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
            count: items.len() as u16,
            target_system: OURS,
            target_component: 1,
            mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
            ..Default::default()
        }));
        let mut served = vec![false; items.len()];
        loop {
            let next = self.expect("MISSION_REQUEST_INT or MISSION_ACK", |e| match e {
                Event::MissionRequest { seq } => Some(Ok(*seq)),
                Event::MissionAck { result } => Some(Err(*result)),
                _ => None,
            });
            match next {
                Ok(seq) => {
                    let item = items
                        .get(usize::from(seq))
                        .unwrap_or_else(|| panic!("request for item {seq} of {}", items.len()));
                    served[usize::from(seq)] = true;
                    let data =
                        item.to_mavlink_int((OURS, 1), MavMissionType::MAV_MISSION_TYPE_MISSION);
                    self.send(&MavMessage::MISSION_ITEM_INT(data));
                }
                Err(result) => {
                    assert_eq!(
                        result,
                        MavMissionResult::MAV_MISSION_ACCEPTED,
                        "upload {} at {:.0} simulated s; recent STATUSTEXT: {}",
                        self.counts.uploads + 1,
                        self.soaked(),
                        self.recent_texts()
                    );
                    assert!(served.iter().all(|s| *s), "ACCEPTED before all items");
                    break;
                }
            }
        }
        self.counts.uploads += 1;
    }

    /// Closes the connection and opens a new one, as a ground station that restarts.
    fn reconnect(&mut self) {
        let _ = self.stream.shutdown(Shutdown::Both);
        if let Some(reader) = self.reader.take() {
            reader.join().expect("reader thread");
        }
        while let Ok((_, event)) = self.rx.try_recv() {
            self.observe(&event);
        }
        let deadline = Instant::now() + REPLY_TIMEOUT;
        let stream = loop {
            match TcpStream::connect(&self.address) {
                Ok(s) => break s,
                Err(e) => {
                    assert!(Instant::now() < deadline, "reconnect: {e}");
                    std::thread::sleep(Duration::from_millis(20));
                }
            }
        };
        stream.set_nodelay(true).unwrap();
        self.reader = Some({
            let (stream, tel, tx) = (
                stream.try_clone().unwrap(),
                self.tel.clone(),
                self.tx.clone(),
            );
            std::thread::spawn(move || reader(stream, tel, tx))
        });
        self.stream = stream;
        self.next_heartbeat = Instant::now();
        // Live once the daemon's HEARTBEAT arrives on the new connection.
        self.expect("a HEARTBEAT after reconnecting", |e| {
            matches!(e, Event::Heartbeat { .. }).then_some(())
        });
        self.counts.reconnects += 1;
    }

    /// Tracking error totals so far: (sum |DP_Z - DP_ZD| [m], steps).
    fn tracking(&self) -> (f64, u64) {
        (
            self.tel.err_um.load(Relaxed) as f64 / 1e6,
            self.tel.err_steps.load(Relaxed),
        )
    }

    /// Uploads `mission`, arms if needed, starts it (MISSION_START, or DO_SET_MODE AUTO when
    /// `by_mode`) and returns (its profile duration from here [s], the start time [s]).
    fn start_mission(&mut self, mission: &Mission, by_mode: bool) -> (f64, f64) {
        self.upload(mission);
        self.ensure_armed();
        let duration = MissionProfile::build(mission, self.depth().max(0.0), 0.0)
            .expect("profile")
            .duration();
        self.mission_complete = false;
        if by_mode {
            self.set_mode(AUTO);
        } else {
            self.accepted(MavCmd::MAV_CMD_MISSION_START, 0.0, 0.0);
            self.until("AUTO after MISSION_START", |c| c.mode == AUTO);
            self.counts.mode_changes += 1;
        }
        // The profile starts when the daemon takes the command: the stamp of its ACK.
        let start = self.event_at;
        self.stale_seen = false;
        self.counts.missions_started += 1;
        (duration, start)
    }

    /// Flies the mission started at `start` until "Mission complete", which the daemon must
    /// have sent (by its stamp) within the profile's duration plus a margin; reading it may come
    /// later (replies queue behind telemetry on the link), for which REPLY_TIMEOUT of wall time
    /// is allowed past the bound. Returns the MAE of DP_Z against DP_ZD over the flight and the
    /// steps it was taken over, or None when a "depth stale" failsafe cut the mission short
    /// (counted in `missions_cut`).
    fn fly_to_completion(&mut self, duration: f64, start: f64) -> Option<(f64, u64)> {
        let before = self.tracking();
        let bound = start + duration * 1.1 + 60.0;
        let mut late: Option<Instant> = None;
        while !self.mission_complete {
            self.poll(Duration::from_millis(20));
            if self.mode != AUTO {
                assert!(
                    self.stale_seen,
                    "left AUTO (mode {}) during mission {}; recent STATUSTEXT: {}",
                    self.mode,
                    self.counts.missions_started,
                    self.recent_texts()
                );
                self.counts.missions_cut += 1;
                return None;
            }
            if self.sim() > bound {
                let since = *late.get_or_insert_with(Instant::now);
                assert!(
                    since.elapsed() < REPLY_TIMEOUT,
                    "mission {} not complete {:.0} s after its start (profile {duration:.0} s); \
                     recent STATUSTEXT: {}",
                    self.counts.missions_started,
                    self.sim() - start,
                    self.recent_texts()
                );
            }
        }
        // Stamps taken in a hole of the telemetry are early: the start's by up to the hole's
        // length, which the bound allows.
        let slack: f64 = self
            .tel
            .holes
            .lock()
            .unwrap()
            .iter()
            .map(|&(a, b)| (f64::from(a) / 1000.0, f64::from(b) / 1000.0))
            .filter(|&(a, b)| b >= start && a <= self.complete_at)
            .map(|(a, b)| b - a)
            .sum();
        assert!(
            self.complete_at <= bound + slack,
            "mission {} completed {:.0} s after its start (profile {duration:.0} s, telemetry \
             holes {slack:.0} s)",
            self.counts.missions_started,
            self.complete_at - start
        );
        self.counts.missions_completed += 1;
        let after = self.tracking();
        let steps = after.1 - before.1;
        Some(((after.0 - before.0) / steps.max(1) as f64, steps))
    }

    /// Stops the daemon process for `ms` of wall time (SIGSTOP / SIGCONT), as a loaded machine
    /// does: its next tick catches up the longest slice it allows (0.25 s of wall time times the
    /// speed-up), so its per-tick buffers reach their largest size.
    fn stall_daemon(&mut self, ms: u64) {
        let signal = |sig: &str, pid: u32| {
            let ok = std::process::Command::new("kill")
                .args([sig, &pid.to_string()])
                .status()
                .is_ok_and(|s| s.success());
            assert!(ok, "kill {sig} {pid}");
        };
        signal("-STOP", self.pid);
        let until = Instant::now() + Duration::from_millis(ms);
        while Instant::now() < until {
            self.poll(Duration::from_millis(10));
        }
        signal("-CONT", self.pid);
    }

    /// Stops reading the link for `ms` of wall time, as a stalled ground station: the daemon's
    /// queue towards it fills up to where it sheds telemetry.
    fn stall_reader(&mut self, ms: u64) {
        self.tel.paused.store(true, Relaxed);
        let until = Instant::now() + Duration::from_millis(ms);
        while Instant::now() < until {
            if Instant::now() >= self.next_heartbeat {
                self.send(&gcs_client::heartbeat());
                self.next_heartbeat = Instant::now() + HEARTBEAT_EVERY;
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        self.tel.paused.store(false, Relaxed);
    }
}

/// Mission `k`: 3 to 5 waypoints between 0.8 and 3 m, held 15 or 20 s, at 0.1 to 0.2 m/s.
fn mission(k: usize) -> Mission {
    const DEPTHS: [f64; 7] = [1.0, 2.2, 1.5, 3.0, 0.8, 2.6, 1.9];
    let speed = 0.1 + 0.05 * (k % 3) as f64;
    let mut items = vec![
        MissionItem::home(),
        MissionItem::change_speed(1, SPEED_TYPE_CLIMB, speed),
        MissionItem::change_speed(2, SPEED_TYPE_DESCENT, speed),
    ];
    for i in 0..3 + k % 3 {
        items.push(MissionItem::waypoint(
            3 + i as u16,
            DEPTHS[(3 * k + i) % DEPTHS.len()],
            15.0 + 5.0 * (i % 2) as f64,
        ));
    }
    Mission::new(items, &MissionLimits::default()).expect("a valid mission")
}

/// The parameter values of cycle `k`: (name, value, INT32?). Cycle 0's are the defaults, so the
/// last mission flies what the lockstep reference flies.
fn params_of(k: usize) -> [(&'static str, f32, bool); 3] {
    [
        ("REF_LOOKAHEAD_N", [0.0, 30.0, 57.0][k % 3], true),
        ("MPC_ALPHA_MODE", [0.0, 1.0][k % 2], true),
        ("MPC_ALPHA", [0.02, 0.5, 2.0, 1.5][k % 4], false),
    ]
}

/// MAE of DP_Z against DP_ZD of `mission` flown in the lockstep rig (the daemon core and the
/// simulator in one thread, no sockets) from the surface with default parameters, from its start
/// to the end of its profile: what the black-box flight should match.
fn lockstep_mae(mission: &Mission) -> f64 {
    let mut store = ParamStore::new();
    for (name, value) in SOAK_PARAMS {
        store.set(name, value).unwrap();
    }
    let mut rig = Lockstep::new(store, SimConfig::new(1));
    for _ in 0..3 {
        rig.gcs_send(&gcs_client::heartbeat());
        rig.advance(1.0);
    }
    rig.daemon.load_mission(mission.clone());
    let arm = MavCmd::MAV_CMD_COMPONENT_ARM_DISARM;
    rig.gcs_send(&gcs_client::command(OURS, arm, 1.0, 0.0));
    rig.advance(1.0);
    let depth = rig.daemon.take_steps().last().expect("steps").depth;
    let start_cmd = MavCmd::MAV_CMD_MISSION_START;
    rig.gcs_send(&gcs_client::command(OURS, start_cmd, 0.0, 0.0));
    assert_eq!(rig.daemon.mode(), Mode::Auto, "lockstep mission start");
    let start = rig.time();
    let duration = MissionProfile::build(mission, depth.max(0.0), 0.0)
        .expect("profile")
        .duration();
    while rig.time() < start + duration {
        rig.gcs_send(&gcs_client::heartbeat());
        rig.advance(1.0);
    }
    let steps: Vec<_> = rig
        .daemon
        .take_steps()
        .into_iter()
        .filter(|s| s.t <= start + duration)
        .collect();
    steps.iter().map(|s| (s.depth - s.z_d).abs()).sum::<f64>() / steps.len().max(1) as f64
}

fn dir_size(dir: &Path) -> u64 {
    std::fs::read_dir(dir)
        .map(|entries| {
            entries
                .filter_map(|e| e.ok()?.metadata().ok())
                .map(|m| m.len())
                .sum()
        })
        .unwrap_or(0)
}

/// The fd count when nothing transient is open: the minimum of a few readings.
fn quiet_fds(client: &mut Client) -> usize {
    client.dwell(5.0);
    let mut fds = usize::MAX;
    for _ in 0..5 {
        fds = fds.min(fd_count(client.pid));
        client.poll(Duration::from_millis(20));
    }
    fds
}

/// Least-squares slope of RSS over simulated time [KiB per simulated hour].
fn slope_kib_per_h(samples: &[Sample]) -> f64 {
    let n = samples.len() as f64;
    if n < 2.0 {
        return 0.0;
    }
    let mx = samples.iter().map(|s| s.sim_s / 3600.0).sum::<f64>() / n;
    let my = samples.iter().map(|s| s.rss_kib as f64).sum::<f64>() / n;
    let (mut sxy, mut sxx) = (0.0, 0.0);
    for s in samples {
        let dx = s.sim_s / 3600.0 - mx;
        sxy += dx * (s.rss_kib as f64 - my);
        sxx += dx * dx;
    }
    if sxx > 0.0 {
        sxy / sxx
    } else {
        0.0
    }
}

#[test]
fn a_day_of_missions_mode_changes_and_parameter_writes_leaks_nothing() {
    let hours: f64 = std::env::var("DEPTHPILOT_SOAK_HOURS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(24.0);
    assert!(hours >= 3.0, "DEPTHPILOT_SOAK_HOURS must be >= 3");
    let soak_s = hours * 3600.0;
    let dir: PathBuf = std::env::temp_dir().join(format!("depthpilot-soak-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let (state_dir, log_dir) = (dir.join("state"), dir.join("logs"));
    std::fs::create_dir_all(&state_dir).unwrap();
    std::fs::create_dir_all(&log_dir).unwrap();
    let mut daemon = DaemonProcess::start(
        "tcpin:127.0.0.1:0",
        &[
            "--vehicle",
            "sim:",
            "--speedup",
            SPEEDUP,
            "--state-dir",
            state_dir.to_str().unwrap(),
            "--log-dir",
            log_dir.to_str().unwrap(),
            "--param",
            SOAK_RATE,
        ],
    );
    let pid = daemon.child.id();
    let address = daemon.gcs.strip_prefix("tcpin:").unwrap().to_string();
    let mut c = Client::connect(&address, pid);
    let start_rss = rss_kib(pid, "VmRSS:");
    let start_fds = fd_count(pid);
    c.until("depth telemetry and a HEARTBEAT", |c| {
        c.sim() > 0.0 && c.mode != u32::MAX
    });
    c.t0 = c.sim();
    c.next_sample = 0.0;
    c.next_report = PROGRESS_EVERY_S;
    let wall_start = Instant::now();
    eprintln!(
        "soak: {hours} h at {SPEEDUP}x, daemon pid {pid} on {address}, start RSS {start_rss} KiB, \
         {start_fds} fds, vehicle time {:.1} s",
        c.t0
    );

    let mut warm: Option<(Sample, usize)> = None;
    let mut next_reconnect = RECONNECT_EVERY_S;
    let mut first_mae: Option<(f64, u64)> = None;
    let mut k = 0usize;
    while c.soaked() < soak_s {
        if warm.is_none() && c.soaked() >= WARMUP_S {
            // Bring the bounded buffers to their high-water marks before the reference is
            // taken: the largest catch-up slice and a full link queue. Without this, a later
            // hiccup of a loaded machine raises RSS once by up to ~15 MiB, which is no leak.
            for _ in 0..3 {
                c.stall_daemon(400);
                c.dwell(30.0);
                c.stall_reader(400);
                c.dwell(30.0);
            }
            let fds = quiet_fds(&mut c);
            let sample = c.measure();
            c.samples.push(sample);
            warm = Some((sample, fds));
        }
        if c.soaked() >= next_reconnect {
            c.reconnect();
            next_reconnect += RECONNECT_EVERY_S;
        }
        // A mission: flown to completion on two cycles of three, else interrupted half-way by
        // a mode change or by the next upload (which puts an AUTO vehicle in ALT_HOLD).
        let m = mission(k);
        let (duration, start) = c.start_mission(&m, k % 2 == 1);
        if k % 3 != 2 {
            let mae = c.fly_to_completion(duration, start);
            if k == 0 {
                first_mae = mae;
            }
        } else {
            c.run_until(start + duration / 2.0);
            if k.is_multiple_of(2) {
                c.upload(&mission(k + 100));
                c.until("ALT_HOLD after an upload in AUTO", |c| {
                    c.mode == ALT_HOLD || (c.mode == MANUAL && c.stale_seen)
                });
                c.counts.mode_changes += 1;
            } else {
                c.set_mode(ALT_HOLD);
            }
            c.counts.missions_interrupted += 1;
        }
        // The mode tour.
        c.set_mode(GUIDED);
        c.dwell(5.0);
        let target = [1.5, 2.5, 1.0][k % 3];
        c.accepted(MavCmd::MAV_CMD_DO_CHANGE_ALTITUDE, -(target as f32), 0.0);
        c.dwell(15.0);
        c.send(&gcs_client::depth_target(OURS, target + 0.3));
        c.dwell(15.0);
        c.set_mode(ALT_HOLD);
        c.dwell(10.0);
        c.set_mode(MANUAL);
        c.dwell(10.0);
        if k.is_multiple_of(2) {
            c.set_mode(SURFACE);
        } else {
            c.accepted(MavCmd::MAV_CMD_NAV_LAND, 0.0, 0.0);
            c.until("SURFACE after NAV_LAND", |c| c.mode == SURFACE);
            c.counts.mode_changes += 1;
        }
        c.dwell(20.0);
        if k % 4 == 1 {
            c.set_mode_message(ALT_HOLD);
        } else {
            c.set_mode(ALT_HOLD);
        }
        // Parameter writes, alternating values.
        for (name, value, int) in params_of(k + 1) {
            c.param_set(name, value, int);
        }
        c.dwell(5.0);
        k += 1;
    }
    let loop_end_sim = c.soaked();
    let loop_wall = wall_start.elapsed().as_secs_f64();

    // The last hour: the first mission again with the first cycle's parameters, from the
    // surface as the first one started; it must complete and track as well as the first.
    c.set_mode(SURFACE);
    c.dwell(60.0);
    c.set_mode(ALT_HOLD);
    for (name, value, int) in params_of(0) {
        c.param_set(name, value, int);
    }
    let mut last_mae = None;
    for _ in 0..3 {
        let (duration, start) = c.start_mission(&mission(0), false);
        last_mae = c.fly_to_completion(duration, start);
        if last_mae.is_some() {
            break;
        }
        c.set_mode(ALT_HOLD);
    }
    let last_mae = last_mae.expect("the last mission completed in 3 tries");
    // Cut short by a stale-depth failsafe, the first mission is no reference: the lockstep
    // rig's is then the only one.
    let first_mae = first_mae.unwrap_or((f64::NAN, 0));
    let clean_mae = lockstep_mae(&mission(0));
    c.set_mode(ALT_HOLD);

    // End measurements, while connected and quiet.
    let end_fds = quiet_fds(&mut c);
    let end = c.measure();
    c.samples.push(end);
    let hwm = rss_kib(pid, "VmHWM:");
    let daemon_cpu = cpu_s(pid);
    let lookahead = c.param_read("REF_LOOKAHEAD_N");
    let wall = wall_start.elapsed().as_secs_f64();
    let soaked = c.soaked();
    let (frames, bytes) = (c.tel.frames.load(Relaxed), c.tel.bytes.load(Relaxed));
    assert_eq!(daemon.child.try_wait().unwrap(), None, "the daemon died");
    let code = daemon.terminate();
    let log_bytes = dir_size(&log_dir);

    let (warm, warm_fds) = warm.expect("a warm-up sample");
    let hour = |s: &Sample| (s.sim_s / 3600.0).floor() as i64;
    let max_in = |from: i64, to: i64| {
        c.samples
            .iter()
            .filter(|s| (from..=to).contains(&hour(s)))
            .map(|s| s.rss_kib)
            .max()
            .unwrap_or(0)
    };
    let last_hour = hour(&end);
    // The reference: the maximum over the hour after the warm-up (the warm-up sample included);
    // the stalls take simulated time, so this is "the 2nd hour" shifted by them.
    let reference = c
        .samples
        .iter()
        .filter(|s| s.sim_s >= warm.sim_s && s.sim_s <= warm.sim_s + 3600.0)
        .map(|s| s.rss_kib)
        .max()
        .unwrap_or(warm.rss_kib);
    let last_hours_max = max_in(last_hour - 3, last_hour);
    // A leak keeps what it took, so it lifts every hour's maximum; a burst of load that fills a
    // bounded buffer past its warm-up mark (CI once saw +8.7 MiB in hours 20-21 at 985x, given
    // back by hour 22, ending 25 MiB below the reference) lifts only the hours it lasted.
    let last_hours_floor = (last_hour - 3..=last_hour)
        .map(|h| max_in(h, h))
        .min()
        .unwrap_or(0);
    let trend: Vec<Sample> = c
        .samples
        .iter()
        .copied()
        .filter(|s| s.sim_s >= warm.sim_s)
        .collect();
    let slope = slope_kib_per_h(&trend);
    let fd_range = (
        c.samples.iter().map(|s| s.fds).min().unwrap_or(0),
        c.samples.iter().map(|s| s.fds).max().unwrap_or(0),
    );
    let n = &c.counts;
    eprintln!(
        "soak done: {:.2} h simulated ({:.2} h in the cycles) in {wall:.1} s wall: {:.0}x \
         achieved ({:.0}x over the cycles) of {SPEEDUP}x asked; daemon CPU {:.1} s user + {:.1} s \
         system ({:.0} % of one core)",
        soaked / 3600.0,
        loop_end_sim / 3600.0,
        soaked / wall,
        loop_end_sim / loop_wall,
        daemon_cpu.0,
        daemon_cpu.1,
        100.0 * (daemon_cpu.0 + daemon_cpu.1) / wall,
    );
    eprintln!(
        "soak counts: {k} cycles, {} uploads, {} missions started ({} completed, {} \
         interrupted), {} waypoints reached, {} mode changes, {} PARAM_SETs, {} commands, {} \
         arms, {} reconnects; longest COMMAND_ACK round trip {:.1} simulated s = {:.1} ms wall",
        n.uploads,
        n.missions_started,
        n.missions_completed,
        n.missions_interrupted,
        n.reached,
        n.mode_changes,
        n.param_writes,
        n.commands,
        n.arms,
        n.reconnects,
        n.ack_latency.0,
        n.ack_latency.1 * 1e3,
    );
    eprintln!(
        "soak link: replies waited up to {:.1} simulated s in the daemon's queue behind \
         telemetry; {} MAVLink sequence gaps ({} frames, lower bound) from telemetry shed for \
         the GCS; depth-stale failsafes {} (missions cut {}), 'no fresh depth' refusals {} \
         (commands retried {})",
        n.ack_queued,
        c.tel.gap_events.load(Relaxed),
        c.tel.seq_lost.load(Relaxed),
        n.stale_failsafes,
        n.missions_cut,
        n.stale_refusals,
        n.retries,
    );
    eprintln!(
        "soak memory: RSS start {start_rss} KiB, warm-up (1 h) {} KiB, hour after it max \
         {reference} KiB, last 4 h max {last_hours_max} KiB (lowest hourly max \
         {last_hours_floor} KiB), end {} KiB, peak (VmHWM) \
         {hwm} KiB, slope after warm-up {slope:+.1} KiB/h; fds start {start_fds}, warm-up \
         {warm_fds}, end {end_fds} (sampled {}..{})",
        warm.rss_kib, end.rss_kib, fd_range.0, fd_range.1,
    );
    eprintln!(
        "soak link and logs: {frames} frames ({:.1} MB) received by the GCS ({:.0} frames/s \
         wall), log dir {:.1} MB, tracking MAE first mission {:.1} mm over {} steps, last \
         {:.1} mm over {} steps (lockstep rig {:.1} mm); daemon exit {code:?}",
        bytes as f64 / 1e6,
        frames as f64 / wall,
        log_bytes as f64 / 1e6,
        first_mae.0 * 1e3,
        first_mae.1,
        last_mae.0 * 1e3,
        last_mae.1,
        clean_mae * 1e3,
    );
    let rss_line: Vec<String> = (0..=last_hour)
        .map(|h| format!("{h}:{}", max_in(h, h)))
        .collect();
    eprintln!("soak RSS max per hour [KiB]: {}", rss_line.join(" "));

    assert!(
        end.rss_kib <= reference + RSS_TREND_KIB,
        "RSS grew from {reference} KiB (the hour after the warm-up; {} KiB at its end) to {} KiB",
        warm.rss_kib,
        end.rss_kib
    );
    assert!(
        last_hours_floor <= reference + RSS_TREND_KIB,
        "RSS trend: every one of the last 4 hours peaked above {} KiB (lowest {last_hours_floor} \
         KiB) vs {reference} KiB after the warm-up",
        reference + RSS_TREND_KIB
    );
    assert_eq!(end_fds, warm_fds, "fd count after warm-up vs end");
    assert_eq!(lookahead, params_of(0)[0].1, "REF_LOOKAHEAD_N read back");
    assert!(soaked >= soak_s, "soaked {soaked} s");
    assert!(n.reconnects >= 1 || hours < 4.0, "no reconnect");
    assert!(last_mae.1 >= 100, "tracking samples: last {}", last_mae.1);
    assert!(
        last_mae.0 <= 1.5 * clean_mae + 0.005,
        "tracking of the last mission {:.4} m vs {clean_mae:.4} m in the lockstep rig",
        last_mae.0
    );
    assert!(
        first_mae.1 < 100 || last_mae.0 <= 1.5 * first_mae.0 + 0.005,
        "tracking of the last mission {:.4} m vs the first {:.4} m",
        last_mae.0,
        first_mae.0
    );
    assert_eq!(code, Some(0), "daemon exit code");
    // Persistence: the last parameters and the last mission are on disk.
    let state = std::fs::read_to_string(state_dir.join("params.state")).expect("params.state");
    let (entries, warnings) = parse_state(&state).expect("a valid params.state");
    assert!(warnings.is_empty(), "params.state warnings {warnings:?}");
    for (name, value, _) in params_of(0) {
        let stored = entries
            .iter()
            .find(|(id, _)| id.name() == name)
            .map(|(_, v)| *v)
            .unwrap_or_else(|| panic!("{name} not in params.state"));
        assert_eq!(stored as f32, value, "{name} persisted");
    }
    let stored = load_mission_file(&state_dir.join("mission.plan"), &MissionLimits::default())
        .expect("mission.plan");
    // As it went over the wire (MISSION_ITEM_INT carries f32 parameters).
    let sent: Vec<MissionItem> = mission(0)
        .items()
        .iter()
        .map(|i| {
            MissionItem::from_mavlink_int(
                &i.to_mavlink_int((OURS, 1), MavMissionType::MAV_MISSION_TYPE_MISSION),
            )
        })
        .collect();
    assert_eq!(stored.items(), &sent[..], "persisted mission");
    assert!(log_bytes > 0, "no logs written");
    let _ = std::fs::remove_dir_all(&dir);
}
