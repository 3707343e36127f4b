//! The daemon core and the bundled simulator in one thread, exchanging real encoded MAVLink frames
//! in memory, with simulated time as the only clock. The `sim:` vehicle of `depthpilot run`, the
//! experiments and the integration tests all fly through this rig, so they take the same code
//! path as a daemon on sockets: frames -> parser -> daemon -> encoder -> frames.

use depthpilot_link::{FrameEncoder, FrameParser, Parsed};
use depthpilot_sim::{SimConfig, Simulator};
use mavlink::dialects::ardupilotmega::MavMessage;
use mavlink::MavHeader;

use crate::daemon::port::{self, GcsSide, Refusal};
use crate::daemon::{Daemon, Inbound, Link, Outgoing, PILOT_COMPID};
use crate::params::ParamStore;

/// Simulated time between daemon ticks [s]: fine enough for 100 Hz telemetry.
pub const TICK: f64 = 0.005;

/// The daemon core flying the embedded simulator.
pub struct Lockstep {
    /// The daemon core.
    pub daemon: Daemon,
    /// The simulator.
    pub sim: Simulator,
    from_vehicle: FrameParser,
    to_vehicle: FrameEncoder,
    gcs_messages: Vec<MavMessage>,
    outgoing: Vec<Outgoing>,
    scratch: Vec<u8>,
    /// Raw frames the vehicle sent and received, with simulated time, for a tlog; off unless set.
    pub capture: Option<Vec<(f64, Vec<u8>)>>,
    gcs_sequence: u8,
    /// The real wall-clock reading of the last `advance_with_wall`: the next catch-up spreads
    /// its slices from here to its own reading.
    last_wall: Option<f64>,
}

/// GCS messages whose buffer [`Lockstep::drain_gcs_messages`] keeps between ticks.
const GCS_KEEP: usize = 1024;

impl Lockstep {
    /// A daemon with `params` and a simulator with `sim_config`, both at time 0.
    pub fn new(params: ParamStore, sim_config: SimConfig) -> Lockstep {
        Self::with_speedup(params, sim_config, 1.0)
    }

    /// As [`Lockstep::new`] for a run whose wall clock is simulated time divided by `speedup`.
    pub fn with_speedup(params: ParamStore, sim_config: SimConfig, speedup: f64) -> Lockstep {
        let snapshot = params.snapshot();
        Lockstep {
            daemon: Daemon::new(params, speedup),
            sim: Simulator::new(sim_config),
            from_vehicle: FrameParser::new(),
            to_vehicle: FrameEncoder::new(snapshot.sysid_mygcs, PILOT_COMPID),
            gcs_messages: Vec::new(),
            outgoing: Vec::new(),
            scratch: Vec::new(),
            capture: None,
            gcs_sequence: 0,
            last_wall: None,
        }
    }

    /// Simulated time [s].
    pub fn time(&self) -> f64 {
        self.sim.time_s()
    }

    /// Sends `message` to the daemon as the ground station (sysid 255, compid 190), at
    /// simulated time.
    pub fn gcs_send(&mut self, message: &MavMessage) {
        self.gcs_send_as(255, 190, message);
    }

    /// Sends `message` to the daemon from a given ground-station identity, at simulated time.
    pub fn gcs_send_as(&mut self, sysid: u8, compid: u8, message: &MavMessage) {
        let header = MavHeader {
            system_id: u32::from(sysid),
            component_id: compid,
            sequence: self.gcs_sequence,
        };
        self.gcs_sequence = self.gcs_sequence.wrapping_add(1);
        let wall = self.time();
        self.gcs_receive(wall, &header, message);
    }

    /// A frame from a real ground-station link, at wall time `wall`.
    pub fn gcs_receive(&mut self, wall: f64, header: &MavHeader, message: &MavMessage) {
        // On the rig's clock: a frame that arrives after a stall, before the catch-up, is
        // handled at the time the vehicle's last samples came (so its depth is still fresh
        // for a mode change), and the daemon's wall clock never goes backwards.
        let wall = self.last_wall.map_or(wall, |last| wall.min(last));
        let frame = Inbound { header, message };
        self.daemon.on_gcs(wall, frame, &mut self.outgoing);
        self.flush();
    }

    /// Messages the daemon sent the ground station since the last call.
    pub fn take_gcs_messages(&mut self) -> Vec<MavMessage> {
        std::mem::take(&mut self.gcs_messages)
    }

    /// As [`Lockstep::take_gcs_messages`], keeping the buffer: at `--speedup 1000` every shell
    /// tick queues many control steps' telemetry, and growing a fresh buffer each time
    /// (reallocations, page faults) took about 5 % of the daemon's CPU. A buffer grown past
    /// [`GCS_KEEP`] by a long catch-up is given back at the next ordinary tick.
    pub fn drain_gcs_messages(&mut self) -> std::vec::Drain<'_, MavMessage> {
        if self.gcs_messages.capacity() > GCS_KEEP && self.gcs_messages.len() <= GCS_KEEP {
            self.gcs_messages.shrink_to(GCS_KEEP);
        }
        self.gcs_messages.drain(..)
    }

    /// Advances both sides by `duration` simulated seconds in [`TICK`] steps; the daemon's wall
    /// clock is simulated time (experiments and tests).
    pub fn advance(&mut self, duration: f64) {
        self.advance_with_wall(duration, None);
    }

    /// As [`Lockstep::advance`], but with the daemon's wall clock reading `wall` (a real clock:
    /// `depthpilot run --vehicle sim:`), so link-liveness timeouts stay in real seconds.
    ///
    /// The slices of one catch-up get wall readings spread evenly from the previous reading to
    /// `wall`: the simulated vehicle produced its samples over that interval, so a process that
    /// was not scheduled for a while (a loaded machine) does not see its own embedded vehicle's
    /// depth as stale.
    pub fn advance_with_wall(&mut self, duration: f64, wall: Option<f64>) {
        let start = self.time();
        let end = start + duration;
        let wall_from = self.last_wall.or(wall).unwrap_or(0.0);
        let wall = wall.map(|now| now.max(wall_from));
        if wall.is_some() {
            self.last_wall = wall;
        }
        while self.time() < end - 1e-9 {
            let dt = TICK.min(end - self.time());
            self.sim.advance(dt);
            self.scratch.clear();
            self.sim.drain_output_into(&mut self.scratch);
            if let Some(capture) = &mut self.capture {
                capture.push((self.sim.time_s(), self.scratch.clone()));
            }
            if self.sim.link_up() {
                self.from_vehicle.push(&self.scratch);
            } else {
                // The link-closed fault: nothing crosses, half-received frames are lost.
                self.from_vehicle.clear();
            }
            let now = match wall {
                Some(wall) if duration > 0.0 => {
                    wall_from + (wall - wall_from) * ((self.time() - start) / duration).min(1.0)
                }
                Some(wall) => wall,
                None => self.sim.time_s(),
            };
            while let Some(frame) = self.from_vehicle.next_frame() {
                self.daemon
                    .on_vehicle(now, (&frame).into(), &mut self.outgoing);
            }
            self.daemon.tick(now, &mut self.outgoing);
            self.flush();
        }
    }

    /// Shutdown of the daemon (neutral thrust reaches the simulator).
    pub fn shutdown(&mut self, wall: f64) {
        self.daemon.shutdown(wall, &mut self.outgoing);
        self.flush();
    }

    fn flush(&mut self) {
        for out in self.outgoing.drain(..) {
            match out.link {
                Link::Vehicle if !self.sim.link_up() => {}
                Link::Vehicle => {
                    self.scratch.clear();
                    self.to_vehicle.encode(&out.message, &mut self.scratch);
                    if let Some(capture) = &mut self.capture {
                        capture.push((self.sim.time_s(), self.scratch.clone()));
                    }
                    self.sim.receive_bytes(&self.scratch);
                }
                Link::Gcs => self.gcs_messages.push(out.message),
            }
        }
        // Bound what nobody reads: a rig without a GCS consumer keeps its recent output only.
        if self.gcs_messages.len() > 200_000 {
            self.gcs_messages.drain(..100_000);
        }
    }
}

/// Behind a [`crate::daemon::port::GcsPort`]: decoded frames go in as [`Lockstep::gcs_receive`]
/// (replies through [`Lockstep::take_gcs_messages`]), undecodable ones to the daemon.
impl GcsSide for Lockstep {
    fn daemon(&mut self) -> &mut Daemon {
        &mut self.daemon
    }

    fn on_frame(&mut self, wall: f64, frame: &Parsed, out: &mut Vec<Outgoing>) -> Option<Refusal> {
        match frame {
            Parsed::Frame(f) => {
                self.gcs_receive(wall, &f.header, &f.message);
                None
            }
            Parsed::Undecodable(_) => port::deliver(&mut self.daemon, wall, frame, out),
        }
    }
}
