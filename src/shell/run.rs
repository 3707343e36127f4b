//! The async shell of `depthpilot run`: links, clocks, persistence and logs around the sans-IO
//! [`Daemon`]. Everything that decides anything lives in the daemon core; this file moves bytes.

use std::future::Future;
use std::io::IsTerminal;
use std::path::PathBuf;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use depthpilot_link::signing::{self, SigningKey};
use depthpilot_link::{ByteLink, FrameEncoder, FrameParser, LinkAddress, LinkEvent, Parsed};
use depthpilot_sim::SimConfig;
use mavlink::dialects::ardupilotmega::{MavMessage, MavSeverity};
use mavlink::MavHeader;
use tokio::sync::mpsc;

use crate::analysis::lockstep::Lockstep;
use crate::daemon::gcs;
use crate::daemon::port::{self, GcsPort, GcsSide, Refusal};
use crate::daemon::{Daemon, Link, Outgoing, AUTOPILOT_COMPID, PILOT_COMPID};
use crate::mission::Mission;
use crate::params::ParamStore;
use crate::shell::log::RunLog;

/// Prints a line to stdout for the operator, never panicking: a closed stdout (`run | head`, a
/// terminal gone) must not stop the daemon flying, so write errors are dropped.
macro_rules! say {
    () => {{
        use std::io::Write as _;
        let _ = writeln!(std::io::stdout());
    }};
    ($($arg:tt)*) => {{
        use std::io::Write as _;
        let _ = writeln!(std::io::stdout(), $($arg)*);
    }};
}

/// [`say!`] without the newline (the status line redrawn in place).
macro_rules! say_inline {
    ($($arg:tt)*) => {{
        use std::io::Write as _;
        let _ = write!(std::io::stdout(), $($arg)*);
    }};
}

/// Everything `depthpilot run` needs besides the parameters.
#[derive(Debug, Clone)]
pub struct RunOptions {
    /// The vehicle link (`sim:` for the embedded simulator).
    pub vehicle: LinkAddress,
    /// Ground-station links.
    pub gcs: Vec<LinkAddress>,
    /// Speed-up of the embedded simulator.
    pub speedup: f64,
    /// Simulator settings for `sim:`.
    pub sim: SimConfig,
    /// A mission loaded at start.
    pub mission: Option<Mission>,
    /// Where the tlog and step CSV go.
    pub log_dir: Option<PathBuf>,
    /// Where parameters and the mission persist.
    pub state_dir: Option<PathBuf>,
    /// Print the live one-line state.
    pub status_line: bool,
    /// MAVLink 2 signing key for the GCS links (`depthpilot_link::signing`).
    pub signing_key: Option<SigningKey>,
}

enum Incoming {
    /// Bytes as they came from a link.
    Bytes {
        link: usize,
        bytes: Vec<u8>,
    },
    Event {
        link: usize,
        event: LinkEvent,
    },
}

/// Index of the vehicle link in [`Incoming`]; GCS links are 1..
const VEHICLE: usize = 0;

/// A link's task: where to queue bytes for it.
struct LinkHandle {
    to_link: mpsc::Sender<Vec<u8>>,
    /// The address as bound (port 0 resolved), for the start-up message.
    bound: LinkAddress,
}

/// A ground-station link: its task and its port (framing, signing, pacing).
struct GcsLink {
    handle: LinkHandle,
    port: GcsPort,
}

fn unix_us() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_micros() as u64)
}

fn encode_for_log(header: &MavHeader, message: &MavMessage) -> Vec<u8> {
    let mut raw = mavlink::MAVLinkV2MessageRaw::new();
    raw.serialize_message(*header, message);
    raw.raw_bytes().to_vec()
}

/// Opens `address` and moves its bytes: what arrives to `incoming`, what is queued to the wire.
async fn spawn_link(
    index: usize,
    address: LinkAddress,
    incoming: mpsc::Sender<Incoming>,
) -> std::io::Result<LinkHandle> {
    let mut link = ByteLink::open(&address).await?;
    let bound = match (&address, link.local_addr()) {
        (LinkAddress::UdpIn(_), Some(a)) => LinkAddress::UdpIn(a),
        (LinkAddress::TcpIn(_), Some(a)) => LinkAddress::TcpIn(a),
        _ => address.clone(),
    };
    let (to_link, mut outgoing) = mpsc::channel::<Vec<u8>>(LINK_QUEUE);
    tokio::spawn(async move {
        let mut buf = vec![0; 4096];
        loop {
            for event in link.take_events() {
                if incoming
                    .send(Incoming::Event { link: index, event })
                    .await
                    .is_err()
                {
                    return;
                }
            }
            tokio::select! {
                read = link.recv(&mut buf) => match read {
                    Ok(n) => {
                        let item = Incoming::Bytes { link: index, bytes: buf[..n].to_vec() };
                        if incoming.send(item).await.is_err() {
                            return;
                        }
                    }
                    Err(e) => {
                        tracing::warn!("link {address}: {e}");
                        tokio::time::sleep(Duration::from_millis(200)).await;
                    }
                },
                bytes = outgoing.recv() => match bytes {
                    Some(bytes) => {
                        if let Err(e) = link.send(&bytes).await {
                            tracing::debug!("link {address}: send failed: {e}");
                        }
                    }
                    None => return,
                },
            }
        }
    });
    Ok(LinkHandle { to_link, bound })
}

/// Moves the embedded vehicle link's captured frames into the tlog.
fn log_capture(rig: &mut Lockstep, log: Option<&RunLog>) {
    if let (Some(log), Some(capture)) = (log, rig.capture.as_mut()) {
        let now_us = unix_us();
        for (_, bytes) in capture.drain(..) {
            // A captured chunk is one tick's output: zero or more whole frames, and a tlog record
            // holds exactly one.
            for frame in split_frames(&bytes) {
                log.vehicle_frame(now_us, frame);
            }
        }
    }
}

/// Splits concatenated MAVLink v1/v2 frames (as the embedded simulator emits them per tick) into
/// single frames, for tlog records; bytes that are not a frame start, and a truncated tail, are
/// skipped.
fn split_frames(mut bytes: &[u8]) -> impl Iterator<Item = &[u8]> {
    std::iter::from_fn(move || loop {
        let &magic = bytes.first()?;
        match depthpilot_link::frame_len(bytes) {
            Some(len) if len <= bytes.len() => {
                let (frame, rest) = bytes.split_at(len);
                bytes = rest;
                return Some(frame);
            }
            _ if magic == mavlink::MAV_STX_V2 || magic == mavlink::MAV_STX => {
                bytes = &[];
                return None;
            }
            _ => bytes = &bytes[1..],
        }
    })
}

/// The daemon core, with its vehicle either embedded (`sim:`, in lockstep slices) or remote.
enum Core {
    Embedded {
        rig: Box<Lockstep>,
        speedup: f64,
        started: Instant,
    },
    Remote {
        daemon: Box<Daemon>,
        link: LinkHandle,
        parser: FrameParser,
        encoder: FrameEncoder,
    },
}

impl GcsSide for Core {
    fn daemon(&mut self) -> &mut Daemon {
        match self {
            Core::Embedded { rig, .. } => &mut rig.daemon,
            Core::Remote { daemon, .. } => daemon,
        }
    }

    fn on_frame(&mut self, wall: f64, frame: &Parsed, out: &mut Vec<Outgoing>) -> Option<Refusal> {
        match self {
            Core::Embedded { rig, .. } => rig.on_frame(wall, frame, out),
            Core::Remote { daemon, .. } => port::deliver(daemon, wall, frame, out),
        }
    }
}

impl Core {
    /// Time passes. The embedded simulator catches up with the wall clock times the speed-up in
    /// lockstep slices, so the daemon answers every slice as a remote vehicle's daemon would.
    fn tick(&mut self, now: Instant, wall: f64, out: &mut Vec<Outgoing>, log: Option<&RunLog>) {
        match self {
            Core::Embedded {
                rig,
                speedup,
                started,
            } => {
                let target = now.duration_since(*started).as_secs_f64() * *speedup;
                // Bound one catch-up so a stalled process does not fly seconds unattended.
                let lag = (target - rig.time()).min(0.25 * speedup.max(1.0));
                if lag > 0.0 {
                    rig.advance_with_wall(lag, Some(wall));
                }
                log_capture(rig, log);
            }
            Core::Remote { daemon, .. } => daemon.tick(wall, out),
        }
        if let Core::Embedded { rig, .. } = self {
            out.extend(rig.drain_gcs_messages().map(|message| Outgoing {
                link: Link::Gcs,
                message,
            }));
        }
    }

    fn shutdown(&mut self, wall: f64, out: &mut Vec<Outgoing>, log: Option<&RunLog>) {
        match self {
            Core::Embedded { rig, .. } => {
                rig.shutdown(wall);
                // The neutral MANUAL_CONTROL of the shutdown goes into the tlog too.
                log_capture(rig, log);
                out.extend(rig.take_gcs_messages().into_iter().map(|message| Outgoing {
                    link: Link::Gcs,
                    message,
                }));
            }
            Core::Remote { daemon, .. } => daemon.shutdown(wall, out),
        }
    }
}

/// Runs the daemon until `shutdown` completes. Returns an error only for start-up failures
/// (a link that cannot be opened).
pub async fn run(
    options: RunOptions,
    params: ParamStore,
    shutdown: impl Future<Output = ()>,
) -> Result<(), String> {
    let snapshot = params.snapshot();
    let (incoming_tx, mut incoming) = mpsc::channel::<Incoming>(4096);
    let mut gcs_links = Vec::new();
    for (i, address) in options.gcs.iter().enumerate() {
        let handle = spawn_link(i + 1, address.clone(), incoming_tx.clone())
            .await
            .map_err(|e| format!("cannot open GCS link {address}: {e}"))?;
        say!(
            "GCS link {} open (a ground station can attach there)",
            handle.bound
        );
        let mut port = GcsPort::new((i + 1) as u8, snapshot.sysid_thismav, AUTOPILOT_COMPID);
        if let Some(key) = &options.signing_key {
            port = port.with_signing(key, signing::wall_clock());
        }
        gcs_links.push(GcsLink { handle, port });
    }
    let mut core = if options.vehicle == LinkAddress::Sim {
        let mut rig = Lockstep::with_speedup(params, options.sim.clone(), options.speedup);
        if options.log_dir.is_some() {
            rig.capture = Some(Vec::new());
        }
        say!(
            "vehicle: embedded simulator (sim:) at {}x real time",
            options.speedup
        );
        Core::Embedded {
            rig: Box::new(rig),
            speedup: options.speedup,
            started: Instant::now(),
        }
    } else {
        let link = spawn_link(VEHICLE, options.vehicle.clone(), incoming_tx.clone())
            .await
            .map_err(|e| format!("cannot open vehicle link {}: {e}", options.vehicle))?;
        say!("vehicle link {} open", link.bound);
        let mut daemon = Daemon::new(params, 1.0);
        // The embedded simulator flies the defaults' vehicle; a remote one may not.
        daemon.enable_model_hint();
        Core::Remote {
            daemon: Box::new(daemon),
            link,
            parser: FrameParser::new(),
            encoder: FrameEncoder::new(snapshot.sysid_mygcs, PILOT_COMPID),
        }
    };
    drop(incoming_tx);
    if let Some(mission) = options.mission.clone() {
        core.daemon().load_mission(mission);
    }
    let log = match &options.log_dir {
        Some(dir) => {
            let stem = format!("depthpilot-{}", unix_us() / 1_000_000);
            let log = RunLog::create(dir, &stem)
                .map_err(|e| format!("cannot create logs in {}: {e}", dir.display()))?;
            say!(
                "logging to {}, {} and {}",
                log.tlog_path().display(),
                log.vehicle_tlog_path().display(),
                log.csv_path().display()
            );
            Some(log)
        }
        None => None,
    };
    let mut persist =
        crate::shell::persist::Persistence::new(options.state_dir.clone(), core.daemon());

    let start = Instant::now();
    let wall = |now: Instant| now.duration_since(start).as_secs_f64();
    // The embedded simulator advances in 5 ms slices. For a remote vehicle the tick only serves
    // timeouts, heartbeats, keep-alives and paced streaming (which catches up several items per
    // tick), and every wake-up costs CPU: 20 ms keeps an idle daemon well under 1 % of a core.
    let tick_ms = if matches!(core, Core::Embedded { .. }) {
        5
    } else {
        20
    };
    let mut ticker = tokio::time::interval(Duration::from_millis(tick_ms));
    ticker.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    let mut status_every = tokio::time::interval(Duration::from_secs(1));
    let tty = std::io::stdout().is_terminal();
    let mut out: Vec<Outgoing> = Vec::new();
    let mut link_reports = LinkReports::default();
    tokio::pin!(shutdown);

    loop {
        tokio::select! {
            _ = &mut shutdown => break,
            item = incoming.recv() => {
                let Some(item) = item else { break };
                let now = wall(Instant::now());
                match item {
                    Incoming::Bytes { link: VEHICLE, bytes } => {
                        if let Core::Remote { daemon, parser, .. } = &mut core {
                            parser.push(&bytes);
                            while let Some(frame) = parser.next_frame() {
                                if let Some(log) = &log {
                                    log.vehicle_frame(unix_us(), &encode_for_log(&frame.header, &frame.message));
                                }
                                daemon.on_vehicle(now, (&frame).into(), &mut out);
                            }
                        }
                    }
                    Incoming::Bytes { link, bytes } => {
                        let gcs = &mut gcs_links[link - 1];
                        let mut log_frame = log.as_ref().map(|log| move |frame: &[u8]| log.frame(unix_us(), frame));
                        let heard = log_frame.as_mut().map(|f| f as &mut dyn FnMut(&[u8]));
                        let mut wire = Vec::new();
                        gcs.port.receive(now, &bytes, &mut core, &mut out, &mut wire, heard);
                        if !wire.is_empty() {
                            let _ = gcs.handle.to_link.try_send(wire);
                        }
                    }
                    Incoming::Event { link, event } => {
                        if let Some(text) = link_reports.text(link, &event, now) {
                            say!("{text}");
                            let severity = match event {
                                LinkEvent::Up { .. } | LinkEvent::DeviceBack { .. } => MavSeverity::MAV_SEVERITY_INFO,
                                _ => MavSeverity::MAV_SEVERITY_WARNING,
                            };
                            core.daemon().tell(&mut out, severity, &text);
                        }
                    }
                }
            }
            _ = ticker.tick() => {
                let now = Instant::now();
                core.tick(now, wall(now), &mut out, log.as_ref());
                let steps = core.daemon().take_steps();
                if let Some(log) = &log {
                    for step in steps {
                        log.step(step);
                    }
                }
                if let Some(text) = persist.save_if_changed(core.daemon()) {
                    core.daemon().tell(&mut out, MavSeverity::MAV_SEVERITY_WARNING, text);
                }
            }
            _ = status_every.tick() => {
                report_signing_rejects(&mut gcs_links, core.daemon(), &mut out);
                if let Some(e) = log.as_ref().and_then(RunLog::take_failure) {
                    // A full disk: say so where the operator looks, once; the run goes on.
                    let text = format!("Logs stopped: {e}");
                    eprintln!("log: {text}");
                    core.daemon().tell(&mut out, MavSeverity::MAV_SEVERITY_WARNING, &text);
                }
                if options.status_line {
                    let line = core.daemon().status_line();
                    if tty {
                        say_inline!("\r{line}   ");
                        use std::io::Write;
                        let _ = std::io::stdout().flush();
                    } else {
                        say!("{line}");
                    }
                }
            }
        }
        send_all(&mut out, &mut core, &mut gcs_links, log.as_ref());
    }
    // Shutdown: neutral thrust first, then a clean stop.
    core.shutdown(wall(Instant::now()), &mut out, log.as_ref());
    send_all(&mut out, &mut core, &mut gcs_links, log.as_ref());
    // Give link tasks a moment to put the last frames on the wire.
    tokio::time::sleep(Duration::from_millis(100)).await;
    persist.flush(core.daemon());
    if tty && options.status_line {
        say!();
    }
    if let Some(log) = log {
        if let Err(e) = log.close() {
            eprintln!("log: {e}");
        }
    }
    say!("depthpilot stopped");
    Ok(())
}

/// A failing connect is told at most this often per link [s]; with the reconnect backoff
/// starting at 0.25 s it would otherwise repeat several times a second.
const CONNECT_FAILED_REPEAT: f64 = 10.0;
/// Peers remembered per link for "link up" (a `udpin` link answers the last sender, and may
/// see any number of them).
const PEERS_REMEMBERED: usize = 16;

/// Which link events are told to the operator (printed and sent as STATUSTEXT): every loss; a
/// peer's arrival once until it goes away (two senders on one `udpin` link would otherwise say
/// "link up" at every switch); a failing connect at most once per [`CONNECT_FAILED_REPEAT`] per
/// link, saying how many failures were not told.
#[derive(Default)]
struct LinkReports {
    peers: std::collections::HashMap<usize, Vec<std::net::SocketAddr>>,
    failed: std::collections::HashMap<usize, (f64, u32)>,
}

impl LinkReports {
    fn text(&mut self, link: usize, event: &LinkEvent, now: f64) -> Option<String> {
        let side = if link == VEHICLE { "vehicle" } else { "GCS" };
        let peers = self.peers.entry(link).or_default();
        match event {
            LinkEvent::Up { peer } => {
                self.failed.remove(&link);
                if peers.contains(peer) {
                    return None;
                }
                if peers.len() >= PEERS_REMEMBERED {
                    peers.remove(0);
                }
                peers.push(*peer);
            }
            LinkEvent::Down { peer, .. } => peers.retain(|p| p != peer),
            // Each said once by the link itself (retries stay quiet).
            LinkEvent::DeviceLost { .. } | LinkEvent::DeviceBack { .. } => {}
            LinkEvent::ConnectFailed { .. } => {
                let (told, held) = self.failed.entry(link).or_insert((f64::NEG_INFINITY, 0));
                if now - *told < CONNECT_FAILED_REPEAT {
                    *held += 1;
                    return None;
                }
                let more = std::mem::take(held);
                *told = now;
                if more > 0 {
                    return Some(format!("{side} {event} ({more} more failed)"));
                }
            }
        }
        Some(format!("{side} {event}"))
    }
}

/// Tells the GCS when signing refused frames: NAMED_VALUE_FLOAT `DP_SIGREJ` (the link's total)
/// and a STATUSTEXT naming the reasons, once per second while the count grows.
fn report_signing_rejects(gcs_links: &mut [GcsLink], daemon: &mut Daemon, out: &mut Vec<Outgoing>) {
    for link in gcs_links {
        if let Some(report) = link.port.signing_report() {
            daemon.tell(out, MavSeverity::MAV_SEVERITY_WARNING, &report.text);
            out.push(Outgoing {
                link: Link::Gcs,
                message: gcs::named_value(0, "DP_SIGREJ", report.total as f64),
            });
        }
    }
}

/// Frames queued towards one link.
const LINK_QUEUE: usize = 8192;

fn send_all(
    out: &mut Vec<Outgoing>,
    core: &mut Core,
    gcs_links: &mut [GcsLink],
    log: Option<&RunLog>,
) {
    let mut bytes = Vec::with_capacity(280);
    for item in out.drain(..) {
        match (item.link, &mut *core) {
            (Link::Vehicle, Core::Remote { link, encoder, .. }) => {
                bytes.clear();
                encoder.encode(&item.message, &mut bytes);
                if let Some(log) = log {
                    log.vehicle_frame(unix_us(), &bytes);
                }
                // A full queue means the link is gone; the frame is dropped, not waited for.
                let _ = link.to_link.try_send(bytes.clone());
            }
            // The embedded rig delivers its vehicle frames itself.
            (Link::Vehicle, Core::Embedded { .. }) => {}
            (Link::Gcs, _) => {
                for (i, link) in gcs_links.iter_mut().enumerate() {
                    let backlog = LINK_QUEUE - link.handle.to_link.capacity();
                    let send = link.port.frame(&item.message, backlog, &mut bytes);
                    // The tlog holds each message once (as the first GCS link frames it), sent
                    // or shed, so a slow ground station does not leave holes in the log.
                    if i == 0 {
                        if let Some(log) = log {
                            log.frame(unix_us(), &bytes);
                        }
                    }
                    if send {
                        let _ = link.handle.to_link.try_send(bytes.clone());
                    }
                }
            }
        }
    }
}
