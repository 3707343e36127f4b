//! Latency of the daemon from a depth sample arriving on the vehicle link to the MANUAL_CONTROL it
//! causes leaving, plus the daemon's CPU and memory at its default control rate (MPC_TC). A benchmark,
//! not a test: it prints figures and asserts nothing about speed (`cargo bench --bench daemon`).
//!
//! 1. In process: encoded GLOBAL_POSITION_INT bytes -> `FrameParser` -> `Daemon::on_vehicle`
//!    (ALT_HOLD, vehicle armed, a sample at a control-step boundary) -> `FrameEncoder` of the
//!    MANUAL_CONTROL. Only samples that run a control step are timed.
//! 2. On loopback UDP: the real binary, `depthpilot run --vehicle udpin:127.0.0.1:0 --gcs
//!    udpin:127.0.0.1:0 --no-state --quiet`. This process plays an ArduSub vehicle on one socket
//!    (HEARTBEAT type 12, armed, MANUAL; GLOBAL_POSITION_INT with `time_boot_ms` advancing 20 ms per
//!    sample; a toy heave plant that obeys the MANUAL_CONTROL it gets) and a ground station on
//!    another (1 Hz HEARTBEAT, DO_SET_MODE ALT_HOLD). A sample's latency runs from just before its
//!    `send` to the arrival of the first MANUAL_CONTROL after it. Which samples ran a control step
//!    is read from the ground station's NAMED_VALUE_FLOAT `DP_Z`, stamped with the step's vehicle
//!    time; the daemon's 10 Hz wall-clock keep-alive MANUAL_CONTROL comes ~100 ms after a step, long
//!    after its answer. Phase A flies in real time (50 Hz samples, the default control rate) for about 20 s and measures
//!    CPU (utime + stime of /proc/PID/stat) and RSS (VmRSS, VmHWM of /proc/PID/status); phase B
//!    sends the same 20 ms-spaced samples every 2 ms of wall time (10x), for many more steps.
//!
//! Output, one figure per line (`within_300us` = share of steps answered within 300 us):
//! `daemon_latency_inproc_us median=.. p99=.. max=.. n=.. within_300us=..%`,
//! `daemon_latency_udp_us median=.. p99=.. max=.. n=.. within_300us=..%` (phase B; target p99 <=
//! 300 us), `daemon_latency_udp_realtime_us ...` (phase A),
//! `daemon_cpu_percent=.. daemon_rss_mib=.. daemon_rss_peak_mib=..` (targets <= 1 % of a core,
//! <= 20 MiB), and `loopback_udp_echo_us ...`: a bare UDP echo between two threads of this
//! process, the floor any daemon on this machine's loopback stands on. The load average at start is printed too: the tail is the machine's, not the
//! daemon's, when other work competes for the cores. Run without `--bench` (as `cargo test
//! --all-targets` does) only a short in-process part runs.

use std::collections::HashSet;
use std::io::{BufRead, BufReader};
use std::net::{SocketAddr, UdpSocket};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, AtomicU32, Ordering};
use std::sync::{mpsc, Arc, Mutex};
use std::thread;
use std::time::{Duration, Instant};

use depthpilot::analysis::gcs_client::heartbeat;
use depthpilot::autopilot::Mode;
use depthpilot::daemon::{Daemon, Inbound, Link, Outgoing};
use depthpilot::params::ParamStore;
use depthpilot_link::{FrameEncoder, FrameParser};
use mavlink::dialects::ardupilotmega::{
    MavAutopilot, MavCmd, MavMessage, MavModeFlag, MavResult, MavState, MavType, COMMAND_LONG_DATA,
    GLOBAL_POSITION_INT_DATA, HEARTBEAT_DATA,
};
use mavlink::MavHeader;

/// Vehicle time between depth samples (50 Hz) [s].
const SAMPLE_DT: f64 = 0.02;
const VEHICLE_SYSID: u8 = 1;
const ALT_HOLD: u32 = 2;

// ---- the fake vehicle --------------------------------------------------------------------------

/// A toy heave plant that obeys MANUAL_CONTROL.z as ArduSub's MANUAL mode with pilot gain 0.5
/// would (full stick about 0.63 m/s), slightly buoyant with a slowly varying disturbance, and a
/// depth sensor with deterministic +-2 mm noise (so the depth never reads frozen).
struct Plant {
    t: f64,
    depth: f64,
    speed: f64,
    z: i16,
    noise: u64,
}

impl Plant {
    fn new() -> Self {
        Plant {
            t: 0.0,
            depth: 1.0,
            speed: 0.0,
            z: 500,
            noise: 0x2545_F491_4F6C_DD1D,
        }
    }

    fn step(&mut self) {
        let thrust_up = 0.5 * f64::from(self.z - 500) / 500.0;
        let effective = if thrust_up.abs() < 0.062 {
            0.0
        } else {
            thrust_up
        };
        let rise = 0.1 * (1.0 + 0.5 * (0.21 * self.t).sin());
        let target_speed = -1.26 * effective - rise;
        self.speed += (target_speed - self.speed) * SAMPLE_DT / 0.7;
        self.depth = (self.depth + self.speed * SAMPLE_DT).max(0.0);
        self.t += SAMPLE_DT;
    }

    fn measured(&mut self) -> f64 {
        self.noise ^= self.noise << 13;
        self.noise ^= self.noise >> 7;
        self.noise ^= self.noise << 17;
        let unit = (self.noise >> 11) as f64 / (1u64 << 53) as f64;
        self.depth + (unit - 0.5) * 0.004
    }

    fn time_boot_ms(&self) -> u32 {
        (self.t * 1000.0).round() as u32
    }

    fn global_position_int(&mut self) -> MavMessage {
        let depth = self.measured();
        MavMessage::GLOBAL_POSITION_INT(GLOBAL_POSITION_INT_DATA {
            time_boot_ms: self.time_boot_ms(),
            lat: 0,
            lon: 0,
            alt: (-depth * 1000.0) as i32,
            relative_alt: (-depth * 1000.0).round() as i32,
            vx: 0,
            vy: 0,
            vz: (self.speed * 100.0).round() as i16,
            hdg: u16::MAX,
        })
    }
}

fn vehicle_heartbeat() -> MavMessage {
    MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode: 19,
        mavtype: MavType::MAV_TYPE_SUBMARINE,
        autopilot: MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
        base_mode: MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
            | MavModeFlag::MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
            | MavModeFlag::MAV_MODE_FLAG_STABILIZE_ENABLED
            | MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED,
        system_status: MavState::MAV_STATE_ACTIVE,
        mavlink_version: 3,
    })
}

fn set_alt_hold() -> MavMessage {
    MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
        target_system: VEHICLE_SYSID,
        target_component: 1,
        command: MavCmd::MAV_CMD_DO_SET_MODE,
        confirmation: 0,
        param1: MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED.bits() as f32,
        param2: ALT_HOLD as f32,
        param3: 0.0,
        param4: 0.0,
        param5: 0.0,
        param6: 0.0,
        param7: 0.0,
    })
}

fn manual_control_z(message: &MavMessage) -> Option<i16> {
    match message {
        MavMessage::MANUAL_CONTROL(m) if m.target == VEHICLE_SYSID => Some(m.z),
        _ => None,
    }
}

// ---- statistics --------------------------------------------------------------------------------

fn report(name: &str, mut us: Vec<f64>) {
    if us.is_empty() {
        println!("{name} n=0 (no control step was timed)");
        return;
    }
    us.sort_by(f64::total_cmp);
    let at = |q: f64| us[((us.len() - 1) as f64 * q).round() as usize];
    let within = us.iter().filter(|&&u| u <= 300.0).count() as f64 / us.len() as f64;
    println!(
        "{name} median={:.1} p99={:.1} max={:.1} n={} within_300us={:.1}%",
        at(0.5),
        at(0.99),
        us[us.len() - 1],
        us.len(),
        100.0 * within
    );
}

// ---- 1. in process -----------------------------------------------------------------------------

struct InProcess {
    daemon: Daemon,
    plant: Plant,
    vehicle: FrameEncoder,
    parser: FrameParser,
    to_vehicle: FrameEncoder,
    out: Vec<Outgoing>,
    frame: Vec<u8>,
    wire: Vec<u8>,
    gcs_sequence: u8,
}

impl InProcess {
    fn new() -> Self {
        InProcess {
            daemon: Daemon::new(ParamStore::new(), 1.0),
            plant: Plant::new(),
            vehicle: FrameEncoder::new(VEHICLE_SYSID, 1),
            parser: FrameParser::new(),
            to_vehicle: FrameEncoder::new(255, 190),
            out: Vec::with_capacity(64),
            frame: Vec::with_capacity(300),
            wire: Vec::with_capacity(300),
            gcs_sequence: 0,
        }
    }

    fn wall(&self) -> f64 {
        self.plant.t
    }

    /// Bytes through the parser into the daemon; applies MANUAL_CONTROL to the plant. Returns the
    /// MANUAL_CONTROL frames encoded.
    fn vehicle_bytes(&mut self) -> usize {
        let wall = self.wall();
        self.parser.push(&self.frame);
        while let Some(frame) = self.parser.next_frame() {
            self.daemon.on_vehicle(wall, (&frame).into(), &mut self.out);
        }
        self.drain_out()
    }

    fn drain_out(&mut self) -> usize {
        let mut sent = 0;
        for item in self.out.drain(..) {
            if item.link == Link::Vehicle {
                if let Some(z) = manual_control_z(&item.message) {
                    self.wire.clear();
                    self.to_vehicle.encode(&item.message, &mut self.wire);
                    self.plant.z = z;
                    sent += 1;
                }
            }
        }
        sent
    }

    fn vehicle_send(&mut self, message: &MavMessage) -> usize {
        self.frame.clear();
        self.vehicle.encode(message, &mut self.frame);
        self.vehicle_bytes()
    }

    fn gcs_send(&mut self, message: &MavMessage) -> Vec<Outgoing> {
        let header = MavHeader {
            system_id: 255,
            component_id: 190,
            sequence: self.gcs_sequence,
        };
        self.gcs_sequence = self.gcs_sequence.wrapping_add(1);
        let wall = self.wall();
        let frame = Inbound {
            header: &header,
            message,
        };
        self.daemon.on_gcs(wall, frame, &mut self.out);
        let replies: Vec<Outgoing> = self
            .out
            .iter()
            .filter(|o| o.link == Link::Gcs)
            .cloned()
            .collect();
        self.drain_out();
        replies
    }

    /// One 20 ms sample period; returns the latency [us] if the sample ran a control step.
    fn sample(&mut self, k: u64) -> Option<f64> {
        if k.is_multiple_of(50) {
            self.vehicle_send(&vehicle_heartbeat());
            self.gcs_send(&heartbeat());
        }
        self.plant.step();
        let wall = self.wall();
        self.daemon.tick(wall, &mut self.out);
        self.drain_out();
        let _ = self.daemon.take_steps();
        let message = self.plant.global_position_int();
        self.frame.clear();
        self.vehicle.encode(&message, &mut self.frame);
        let started = Instant::now();
        let sent = self.vehicle_bytes();
        let elapsed = started.elapsed().as_secs_f64() * 1e6;
        (sent > 0).then_some(elapsed)
    }
}

fn bench_in_process(steps: usize) {
    let mut rig = InProcess::new();
    let mut k = 0;
    while k < 25 {
        rig.sample(k);
        k += 1;
    }
    let replies = rig.gcs_send(&set_alt_hold());
    let accepted = replies.iter().any(|o| {
        matches!(&o.message, MavMessage::COMMAND_ACK(a)
            if a.command == MavCmd::MAV_CMD_DO_SET_MODE && a.result == MavResult::MAV_RESULT_ACCEPTED)
    });
    assert!(
        accepted && rig.daemon.mode() == Mode::AltHold && rig.daemon.armed(),
        "in-process: the daemon did not take ALT_HOLD with an armed vehicle"
    );
    let mut latencies = Vec::new();
    let warmup = 6 * 60; // control steps
    let budget = Instant::now();
    while latencies.len() < warmup + steps && budget.elapsed() < Duration::from_secs(8) {
        if let Some(us) = rig.sample(k) {
            latencies.push(us);
        }
        k += 1;
    }
    assert_eq!(
        rig.daemon.mode(),
        Mode::AltHold,
        "in-process: the daemon left ALT_HOLD during the run (a failsafe?)"
    );
    let depth = rig.plant.depth;
    report(
        "daemon_latency_inproc_us",
        latencies.split_off(warmup.min(latencies.len())),
    );
    println!(
        "  (in process: {} vehicle s flown in ALT_HOLD, plant at {depth:.3} m)",
        rig.plant.t.round()
    );
}

// ---- 2. the real binary on loopback UDP ----------------------------------------------------------

/// The daemon's pid, for the watchdog in `main` (0 = none).
static DAEMON_PID: AtomicU32 = AtomicU32::new(0);

struct DaemonChild {
    child: Child,
}

impl Drop for DaemonChild {
    fn drop(&mut self) {
        let _ = Command::new("kill")
            .args(["-TERM", &self.child.id().to_string()])
            .status();
        let deadline = Instant::now() + Duration::from_secs(3);
        while Instant::now() < deadline {
            if let Ok(Some(_)) = self.child.try_wait() {
                return;
            }
            thread::sleep(Duration::from_millis(20));
        }
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// Starts the binary; returns it with its vehicle and GCS link addresses as bound.
fn start_daemon() -> (DaemonChild, SocketAddr, SocketAddr) {
    let mut child = Command::new(env!("CARGO_BIN_EXE_depthpilot"))
        .args([
            "run",
            "--vehicle",
            "udpin:127.0.0.1:0",
            "--gcs",
            "udpin:127.0.0.1:0",
            "--no-state",
            "--quiet",
        ])
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .expect("spawn depthpilot");
    let stdout = child.stdout.take().expect("stdout");
    DAEMON_PID.store(child.id(), Ordering::Relaxed);
    let child = DaemonChild { child };
    let mut lines = BufReader::new(stdout).lines();
    let (mut vehicle, mut gcs) = (None, None);
    let address = |rest: &str| -> SocketAddr {
        let word = rest.split_whitespace().next().unwrap_or_default();
        word.strip_prefix("udpin:")
            .and_then(|a| a.parse().ok())
            .unwrap_or_else(|| panic!("unexpected link address {word:?}"))
    };
    while vehicle.is_none() || gcs.is_none() {
        let line = lines
            .next()
            .expect("depthpilot exited before opening its links")
            .expect("read stdout");
        if let Some(rest) = line.strip_prefix("GCS link ") {
            gcs = Some(address(rest));
        } else if let Some(rest) = line.strip_prefix("vehicle link ") {
            vehicle = Some(address(rest));
        }
    }
    thread::spawn(move || for _ in lines.by_ref() {});
    (child, vehicle.unwrap(), gcs.unwrap())
}

/// The ground station: 1 Hz HEARTBEAT, ALT_HOLD once asked for, and the vehicle times of the
/// control steps (NAMED_VALUE_FLOAT DP_Z).
struct GroundStation {
    stop: Arc<AtomicBool>,
    want_alt_hold: Arc<AtomicBool>,
    mode: Arc<AtomicU32>,
    step_times: Arc<Mutex<HashSet<u32>>>,
    thread: Option<thread::JoinHandle<()>>,
}

impl GroundStation {
    fn start(daemon: SocketAddr) -> GroundStation {
        let socket = UdpSocket::bind("127.0.0.1:0").expect("bind GCS socket");
        socket.connect(daemon).expect("connect GCS socket");
        socket
            .set_read_timeout(Some(Duration::from_millis(20)))
            .expect("timeout");
        let stop = Arc::new(AtomicBool::new(false));
        let want_alt_hold = Arc::new(AtomicBool::new(false));
        let mode = Arc::new(AtomicU32::new(u32::MAX));
        let step_times = Arc::new(Mutex::new(HashSet::new()));
        let (s, w, m, st) = (
            stop.clone(),
            want_alt_hold.clone(),
            mode.clone(),
            step_times.clone(),
        );
        let thread = thread::spawn(move || {
            let mut encoder = FrameEncoder::new(255, 190);
            let mut parser = FrameParser::new();
            let mut bytes = Vec::new();
            let mut buf = [0u8; 2048];
            let mut next_heartbeat = Instant::now();
            let mut next_mode_request = Instant::now();
            let mut send = |message: &MavMessage, bytes: &mut Vec<u8>| {
                bytes.clear();
                encoder.encode(message, bytes);
                let _ = socket.send(bytes);
            };
            while !s.load(Ordering::Relaxed) {
                let now = Instant::now();
                if now >= next_heartbeat {
                    send(&heartbeat(), &mut bytes);
                    next_heartbeat = now + Duration::from_secs(1);
                }
                if w.load(Ordering::Relaxed)
                    && m.load(Ordering::Relaxed) != ALT_HOLD
                    && now >= next_mode_request
                {
                    send(&set_alt_hold(), &mut bytes);
                    next_mode_request = now + Duration::from_millis(500);
                }
                if let Ok(n) = socket.recv(&mut buf) {
                    parser.push(&buf[..n]);
                    while let Some(frame) = parser.next_frame() {
                        match &frame.message {
                            MavMessage::HEARTBEAT(hb) if frame.header.component_id == 1 => {
                                m.store(hb.custom_mode, Ordering::Relaxed);
                            }
                            MavMessage::NAMED_VALUE_FLOAT(nv)
                                if nv.name.to_str().map(|n| n.trim_end_matches('\0'))
                                    == Ok("DP_Z") =>
                            {
                                st.lock().unwrap().insert(nv.time_boot_ms);
                            }
                            _ => {}
                        }
                    }
                }
            }
        });
        GroundStation {
            stop,
            want_alt_hold,
            mode,
            step_times,
            thread: Some(thread),
        }
    }

    fn mode(&self) -> u32 {
        self.mode.load(Ordering::Relaxed)
    }
}

impl Drop for GroundStation {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// This process as the vehicle, on a socket talking to the daemon's vehicle link.
struct Vehicle {
    socket: UdpSocket,
    encoder: FrameEncoder,
    parser: FrameParser,
    plant: Plant,
    bytes: Vec<u8>,
    buf: [u8; 2048],
    samples: u64,
}

/// What one flight phase sent and received: each depth sample's vehicle time and send instant, and
/// the arrival instant of every MANUAL_CONTROL.
#[derive(Default)]
struct Flight {
    samples: Vec<(u32, Instant)>,
    manual_controls: Vec<Instant>,
}

impl Flight {
    /// Latencies [us] of the samples that ran a control step (`steps`: their vehicle times): to
    /// the first MANUAL_CONTROL after the sample, before the next step's sample was sent and
    /// within 50 ms. Also the number of steps without such an answer.
    fn step_latencies(&self, steps: &HashSet<u32>) -> (Vec<f64>, usize) {
        let step_sends: Vec<Instant> = self
            .samples
            .iter()
            .filter(|(t, _)| steps.contains(t))
            .map(|&(_, at)| at)
            .collect();
        let mut latencies = Vec::new();
        let mut unanswered = 0;
        let mut arrivals = self.manual_controls.iter().peekable();
        for (i, &sent) in step_sends.iter().enumerate() {
            let limit = step_sends
                .get(i + 1)
                .copied()
                .unwrap_or(sent + Duration::from_millis(50))
                .min(sent + Duration::from_millis(50));
            while arrivals.next_if(|&&a| a < sent).is_some() {}
            match arrivals.peek() {
                Some(&&a) if a < limit => {
                    latencies.push(a.duration_since(sent).as_secs_f64() * 1e6)
                }
                _ => unanswered += 1,
            }
        }
        (latencies, unanswered)
    }
}

impl Vehicle {
    fn new(daemon: SocketAddr) -> Vehicle {
        let socket = UdpSocket::bind("127.0.0.1:0").expect("bind vehicle socket");
        socket.connect(daemon).expect("connect vehicle socket");
        Vehicle {
            socket,
            encoder: FrameEncoder::new(VEHICLE_SYSID, 1),
            parser: FrameParser::new(),
            plant: Plant::new(),
            bytes: Vec::with_capacity(300),
            buf: [0; 2048],
            samples: 0,
        }
    }

    fn send(&mut self, message: &MavMessage) -> Instant {
        self.bytes.clear();
        self.encoder.encode(message, &mut self.bytes);
        let at = Instant::now();
        let _ = self.socket.send(&self.bytes);
        at
    }

    /// Reads until `deadline`, noting when each MANUAL_CONTROL arrives (and obeying it).
    fn read_until(&mut self, deadline: Instant, flight: &mut Flight) {
        loop {
            let now = Instant::now();
            if now + Duration::from_micros(20) >= deadline {
                return;
            }
            let _ = self.socket.set_read_timeout(Some(deadline - now));
            let Ok(n) = self.socket.recv(&mut self.buf) else {
                continue;
            };
            let arrived = Instant::now();
            self.parser.push(&self.buf[..n]);
            while let Some(frame) = self.parser.next_frame() {
                if let Some(z) = manual_control_z(&frame.message) {
                    self.plant.z = z;
                    flight.manual_controls.push(arrived);
                }
            }
        }
    }

    /// Sends samples every `period` of wall time (vehicle time advancing 20 ms each) for
    /// `duration`; a vehicle HEARTBEAT every 50 samples.
    fn fly(&mut self, period: Duration, duration: Duration) -> Flight {
        let start = Instant::now();
        let mut flight = Flight::default();
        let mut slot = start;
        while slot.duration_since(start) < duration {
            if self.samples.is_multiple_of(50) {
                self.send(&vehicle_heartbeat());
            }
            self.samples += 1;
            self.plant.step();
            let message = self.plant.global_position_int();
            let time_boot_ms = self.plant.time_boot_ms();
            let at = self.send(&message);
            flight.samples.push((time_boot_ms, at));
            slot += period;
            self.read_until(slot, &mut flight);
        }
        flight
    }
}

/// CPU time (user + system) of a process [s].
fn cpu_seconds(pid: u32, ticks_per_s: f64) -> Option<f64> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    let fields: Vec<&str> = stat.rsplit_once(')')?.1.split_whitespace().collect();
    // After the ")" of comm: state is field 3, utime 14 and stime 15 (1-based, proc(5)).
    let utime: f64 = fields.get(11)?.parse().ok()?;
    let stime: f64 = fields.get(12)?.parse().ok()?;
    Some((utime + stime) / ticks_per_s)
}

/// A `kB` field of /proc/PID/status, in MiB.
fn status_mib(pid: u32, field: &str) -> Option<f64> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let line = status.lines().find(|l| l.starts_with(field))?;
    let kb: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb / 1024.0)
}

fn clock_ticks() -> f64 {
    Command::new("getconf")
        .arg("CLK_TCK")
        .output()
        .ok()
        .and_then(|o| String::from_utf8_lossy(&o.stdout).trim().parse().ok())
        .unwrap_or(100.0)
}

/// The machine's own loopback round trip, for scale: a thread that echoes datagrams, pinged
/// 1000 times 2 ms apart with a GLOBAL_POSITION_INT-sized datagram.
fn bench_loopback_echo() {
    let echo = UdpSocket::bind("127.0.0.1:0").expect("bind echo");
    let echo_addr = echo.local_addr().expect("echo address");
    echo.set_read_timeout(Some(Duration::from_millis(500)))
        .expect("timeout");
    let server = thread::spawn(move || {
        let mut buf = [0u8; 512];
        while let Ok((n, from)) = echo.recv_from(&mut buf) {
            if n == 1 {
                return;
            }
            let _ = echo.send_to(&buf[..n], from);
        }
    });
    let client = UdpSocket::bind("127.0.0.1:0").expect("bind client");
    client.connect(echo_addr).expect("connect");
    client
        .set_read_timeout(Some(Duration::from_millis(100)))
        .expect("timeout");
    let payload = [0x55u8; 40];
    let mut buf = [0u8; 512];
    let mut us = Vec::new();
    for _ in 0..1000 {
        let at = Instant::now();
        let _ = client.send(&payload);
        if client.recv(&mut buf).is_ok() {
            us.push(at.elapsed().as_secs_f64() * 1e6);
        }
        thread::sleep(Duration::from_millis(2));
    }
    let _ = client.send(&[0]);
    let _ = server.join();
    report("loopback_udp_echo_us", us);
}

fn bench_udp() {
    let (daemon, vehicle_addr, gcs_addr) = start_daemon();
    let pid = daemon.child.id();
    let gcs = GroundStation::start(gcs_addr);
    let mut vehicle = Vehicle::new(vehicle_addr);

    // Depth flowing first (a depth mode needs fresh depth), then ALT_HOLD.
    vehicle.fly(Duration::from_millis(20), Duration::from_millis(600));
    gcs.want_alt_hold.store(true, Ordering::Relaxed);
    let asked = Instant::now();
    while gcs.mode() != ALT_HOLD {
        assert!(
            asked.elapsed() < Duration::from_secs(5),
            "udp: the daemon did not enter ALT_HOLD (mode {})",
            gcs.mode()
        );
        vehicle.fly(Duration::from_millis(20), Duration::from_millis(100));
    }
    vehicle.fly(Duration::from_millis(20), Duration::from_secs(1));

    // Phase A: real time, 6 Hz control; CPU and memory of the daemon meanwhile.
    let ticks = clock_ticks();
    let cpu_before = cpu_seconds(pid, ticks);
    let wall = Instant::now();
    let realtime = vehicle.fly(Duration::from_millis(20), Duration::from_secs(20));
    let elapsed = wall.elapsed().as_secs_f64();
    let cpu_after = cpu_seconds(pid, ticks);
    let rss = status_mib(pid, "VmRSS:");
    let peak = status_mib(pid, "VmHWM:");
    let mode_after_a = gcs.mode();

    // Phase B: the same samples 10x faster, for many more control steps.
    let fast = vehicle.fly(Duration::from_millis(2), Duration::from_secs(10));
    thread::sleep(Duration::from_millis(100));
    let mode_after_b = gcs.mode();
    let steps = gcs.step_times.lock().unwrap().clone();
    drop(gcs);
    drop(daemon);

    let (b, b_late) = fast.step_latencies(&steps);
    report("daemon_latency_udp_us", b);
    let (a, a_late) = realtime.step_latencies(&steps);
    report("daemon_latency_udp_realtime_us", a);
    if a_late + b_late > 0 {
        println!(
            "  ({} control steps without a MANUAL_CONTROL before the next step or within 50 ms)",
            a_late + b_late
        );
    }
    if mode_after_a != ALT_HOLD || mode_after_b != ALT_HOLD {
        println!(
            "  WARNING: the daemon left ALT_HOLD (mode {mode_after_a} after A, {mode_after_b} after B)"
        );
    }
    let fmt = |v: Option<f64>| v.map_or("n/a".to_string(), |v| format!("{v:.2}"));
    let cpu = match (cpu_before, cpu_after) {
        (Some(b), Some(a)) => Some(100.0 * (a - b) / elapsed),
        _ => None,
    };
    println!(
        "daemon_cpu_percent={} daemon_rss_mib={} daemon_rss_peak_mib={}",
        fmt(cpu),
        fmt(rss),
        fmt(peak)
    );
    println!(
        "  (phase A: {elapsed:.1} s real time, {} samples at 50 Hz; phase B: {} samples at 500 Hz)",
        realtime.samples.len(),
        fast.samples.len()
    );
}

fn main() {
    // `cargo bench` passes `--bench`; `cargo test --benches` runs this too, but briefly would not
    // measure anything: only the in-process part runs then.
    let quick = !std::env::args().any(|a| a == "--bench");
    println!(
        "load average at start: {} (on a loaded machine, waiting for a core adds up to a 4 ms scheduler tick to the tail)",
        std::fs::read_to_string("/proc/loadavg")
            .unwrap_or_default()
            .split_whitespace()
            .take(3)
            .collect::<Vec<_>>()
            .join(" ")
    );
    bench_in_process(if quick { 2_000 } else { 30_000 });
    if quick {
        println!("(not run with --bench: the loopback UDP part is skipped)");
        return;
    }
    let (tx, rx) = mpsc::channel();
    thread::spawn(move || {
        bench_loopback_echo();
        bench_udp();
        let _ = tx.send(());
    });
    // A hung daemon must not hang the bench forever.
    let failure = match rx.recv_timeout(Duration::from_secs(90)) {
        Ok(()) => return,
        Err(mpsc::RecvTimeoutError::Timeout) => "did not finish within 90 s",
        Err(mpsc::RecvTimeoutError::Disconnected) => "failed",
    };
    eprintln!("daemon bench: the loopback UDP part {failure}");
    let pid = DAEMON_PID.load(Ordering::Relaxed);
    if pid != 0 {
        let _ = Command::new("kill")
            .args(["-KILL", &pid.to_string()])
            .status();
    }
    std::process::exit(1);
}
