//! The async shell of `depthpilot run`: links, clocks, persistence and logs around the sans-IO
//! [`Daemon`]. Everything that decides anything lives in the daemon core; this file moves bytes.

use std::future::Future;
use std::io::IsTerminal;
use std::path::PathBuf;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use depthpilot_sim::link::{FrameEncoder, FrameParser, FramedLink, LinkAddress, LinkEvent};
use depthpilot_sim::{SimConfig, Simulator};
use mavlink::dialects::ardupilotmega::{MavMessage, MavSeverity};
use mavlink::MavHeader;
use tokio::sync::mpsc;

use crate::daemon::{Daemon, Link, Outgoing, AUTOPILOT_COMPID, PILOT_COMPID};
use crate::gcs;
use crate::log::RunLog;
use crate::mission::Mission;
use crate::params::ParamStore;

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
}

enum Incoming {
    Frame {
        link: usize,
        header: MavHeader,
        message: MavMessage,
        raw: Vec<u8>,
    },
    Event {
        link: usize,
        event: LinkEvent,
    },
}

/// Index of the vehicle link in [`Incoming`]; GCS links are 1..
const VEHICLE: usize = 0;

struct LinkHandle {
    to_link: mpsc::Sender<Vec<u8>>,
    encoder: FrameEncoder,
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

async fn spawn_link(
    index: usize,
    address: LinkAddress,
    sysid: u8,
    compid: u8,
    incoming: mpsc::Sender<Incoming>,
) -> std::io::Result<LinkHandle> {
    let mut link = FramedLink::open(&address, sysid, compid).await?;
    let (to_link, mut outgoing) = mpsc::channel::<Vec<u8>>(1024);
    tokio::spawn(async move {
        loop {
            for event in link.link.take_events() {
                if incoming
                    .send(Incoming::Event { link: index, event })
                    .await
                    .is_err()
                {
                    return;
                }
            }
            tokio::select! {
                frame = link.recv() => match frame {
                    Ok(frame) => {
                        let raw = encode_for_log(&frame.header, &frame.message);
                        let item = Incoming::Frame { link: index, header: frame.header, message: frame.message, raw };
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
                        if let Err(e) = link.link.send(&bytes).await {
                            tracing::debug!("link {address}: send failed: {e}");
                        }
                    }
                    None => return,
                },
            }
        }
    });
    Ok(LinkHandle {
        to_link,
        encoder: FrameEncoder::new(sysid, compid),
    })
}

/// The embedded simulator, advanced by the wall clock times the speed-up.
struct EmbeddedSim {
    sim: Simulator,
    parser: FrameParser,
    encoder: FrameEncoder,
    speedup: f64,
    last: Instant,
    bytes: Vec<u8>,
}

impl EmbeddedSim {
    fn advance(&mut self, now: Instant) {
        let elapsed = now.duration_since(self.last).as_secs_f64() * self.speedup;
        self.last = now;
        // Bound one catch-up so a stalled process does not integrate a huge step.
        let mut left = elapsed.min(2.0 * self.speedup);
        while left > 1e-9 {
            let dt = left.min(crate::lockstep::TICK);
            self.sim.advance(dt);
            left -= dt;
        }
        self.bytes.clear();
        self.sim.drain_output_into(&mut self.bytes);
        self.parser.push(&self.bytes);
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
    let mut daemon = Daemon::new(
        params,
        if options.vehicle == LinkAddress::Sim {
            options.speedup
        } else {
            1.0
        },
    );
    if let Some(mission) = options.mission.clone() {
        daemon.load_mission(mission);
    }
    let (incoming_tx, mut incoming) = mpsc::channel::<Incoming>(4096);
    let mut gcs_links = Vec::new();
    for (i, address) in options.gcs.iter().enumerate() {
        let handle = spawn_link(
            i + 1,
            address.clone(),
            snapshot.sysid_thismav,
            AUTOPILOT_COMPID,
            incoming_tx.clone(),
        )
        .await
        .map_err(|e| format!("cannot open GCS link {address}: {e}"))?;
        println!("GCS link {address} open (a ground station can attach there)");
        gcs_links.push(handle);
    }
    let mut embedded = None;
    let mut vehicle_link = None;
    if options.vehicle == LinkAddress::Sim {
        embedded = Some(EmbeddedSim {
            sim: Simulator::new(options.sim.clone()),
            parser: FrameParser::new(),
            encoder: FrameEncoder::new(snapshot.sysid_mygcs, PILOT_COMPID),
            speedup: options.speedup,
            last: Instant::now(),
            bytes: Vec::new(),
        });
        println!(
            "vehicle: embedded simulator (sim:) at {}x real time",
            options.speedup
        );
    } else {
        let handle = spawn_link(
            VEHICLE,
            options.vehicle.clone(),
            snapshot.sysid_mygcs,
            PILOT_COMPID,
            incoming_tx.clone(),
        )
        .await
        .map_err(|e| format!("cannot open vehicle link {}: {e}", options.vehicle))?;
        println!("vehicle link {} open", options.vehicle);
        vehicle_link = Some(handle);
    }
    drop(incoming_tx);
    let log = match &options.log_dir {
        Some(dir) => {
            let stem = format!("depthpilot-{}", unix_us() / 1_000_000);
            let log = RunLog::create(dir, &stem)
                .map_err(|e| format!("cannot create logs in {}: {e}", dir.display()))?;
            println!(
                "logging to {} and {}",
                log.tlog_path().display(),
                log.csv_path().display()
            );
            Some(log)
        }
        None => None,
    };
    let mut persist = crate::persist::Persistence::new(options.state_dir.clone(), &daemon);

    let start = Instant::now();
    let wall = |now: Instant| now.duration_since(start).as_secs_f64();
    let mut ticker = tokio::time::interval(Duration::from_millis(5));
    ticker.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    let mut status_every = tokio::time::interval(Duration::from_secs(1));
    let tty = std::io::stdout().is_terminal();
    let mut out: Vec<Outgoing> = Vec::new();
    tokio::pin!(shutdown);

    loop {
        tokio::select! {
            _ = &mut shutdown => break,
            item = incoming.recv() => {
                let Some(item) = item else { break };
                let now = wall(Instant::now());
                match item {
                    Incoming::Frame { link, header, message, raw } => {
                        if let Some(log) = &log {
                            log.frame(unix_us(), &raw);
                        }
                        if link == VEHICLE {
                            daemon.on_vehicle(now, &header, &message, &mut out);
                        } else {
                            daemon.on_gcs(now, &header, &message, &mut out);
                        }
                    }
                    Incoming::Event { link, event } => {
                        let side = if link == VEHICLE { "vehicle" } else { "GCS" };
                        let text = format!("{side} {event}");
                        println!("{text}");
                        let severity = match event {
                            LinkEvent::Up { .. } => MavSeverity::MAV_SEVERITY_INFO,
                            _ => MavSeverity::MAV_SEVERITY_WARNING,
                        };
                        out.push(Outgoing { link: Link::Gcs, message: gcs::status_text(severity, &text) });
                    }
                }
            }
            _ = ticker.tick() => {
                let now_instant = Instant::now();
                let now = wall(now_instant);
                if let Some(sim) = &mut embedded {
                    sim.advance(now_instant);
                    while let Some(frame) = sim.parser.next_frame() {
                        if let Some(log) = &log {
                            log.frame(unix_us(), &encode_for_log(&frame.header, &frame.message));
                        }
                        daemon.on_vehicle(now, &frame.header, &frame.message, &mut out);
                    }
                }
                daemon.tick(now, &mut out);
                if let Some(log) = &log {
                    for step in daemon.take_steps() {
                        log.step(step);
                    }
                } else {
                    daemon.take_steps();
                }
                persist.save_if_changed(&daemon);
            }
            _ = status_every.tick() => {
                if options.status_line {
                    if tty {
                        print!("\r{}   ", daemon.status_line());
                        use std::io::Write;
                        let _ = std::io::stdout().flush();
                    } else {
                        println!("{}", daemon.status_line());
                    }
                }
            }
        }
        send_all(
            &mut out,
            &mut embedded,
            &mut vehicle_link,
            &mut gcs_links,
            log.as_ref(),
        )
        .await;
    }
    // Shutdown: neutral thrust first, then a clean stop.
    daemon.shutdown(wall(Instant::now()), &mut out);
    send_all(
        &mut out,
        &mut embedded,
        &mut vehicle_link,
        &mut gcs_links,
        log.as_ref(),
    )
    .await;
    // Give link tasks a moment to put the last frames on the wire.
    tokio::time::sleep(Duration::from_millis(100)).await;
    persist.save_if_changed(&daemon);
    if tty && options.status_line {
        println!();
    }
    if let Some(log) = log {
        if let Err(e) = log.close() {
            eprintln!("log: {e}");
        }
    }
    println!("depthpilot stopped");
    Ok(())
}

async fn send_all(
    out: &mut Vec<Outgoing>,
    embedded: &mut Option<EmbeddedSim>,
    vehicle_link: &mut Option<LinkHandle>,
    gcs_links: &mut [LinkHandle],
    log: Option<&RunLog>,
) {
    let mut bytes = Vec::with_capacity(280);
    for item in out.drain(..) {
        match item.link {
            Link::Vehicle => {
                bytes.clear();
                if let Some(sim) = embedded {
                    sim.encoder.encode(&item.message, &mut bytes);
                    sim.sim.receive_bytes(&bytes);
                } else if let Some(link) = vehicle_link {
                    link.encoder.encode(&item.message, &mut bytes);
                    // A full queue means the link is gone; the frame is dropped, not waited for.
                    let _ = link.to_link.try_send(bytes.clone());
                }
                if let Some(log) = log {
                    log.frame(unix_us(), &bytes);
                }
            }
            Link::Gcs => {
                for (i, link) in gcs_links.iter_mut().enumerate() {
                    bytes.clear();
                    link.encoder.encode(&item.message, &mut bytes);
                    if i == 0 {
                        if let Some(log) = log {
                            log.frame(unix_us(), &bytes);
                        }
                    }
                    let _ = link.to_link.try_send(bytes.clone());
                }
            }
        }
    }
}
