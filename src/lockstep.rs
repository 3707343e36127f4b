//! The daemon core and the bundled simulator in one thread, exchanging real encoded MAVLink frames
//! in memory, with simulated time as the only clock. The `sim:` vehicle of `depthpilot run`, the
//! experiments and the integration tests all fly through this rig, so they take the same code
//! path as a daemon on sockets: frames -> parser -> daemon -> encoder -> frames.

use depthpilot_sim::link::{FrameEncoder, FrameParser};
use depthpilot_sim::{SimConfig, Simulator};
use mavlink::dialects::ardupilotmega::MavMessage;
use mavlink::MavHeader;

use crate::daemon::{Daemon, Link, Outgoing, AUTOPILOT_COMPID, PILOT_COMPID};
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
    to_gcs: FrameEncoder,
    gcs_frames: Vec<u8>,
    gcs_messages: Vec<(MavHeader, MavMessage)>,
    outgoing: Vec<Outgoing>,
    scratch: Vec<u8>,
    /// Raw frames of both directions (vehicle side), for a tlog, when enabled.
    pub capture: Option<Vec<(f64, Vec<u8>)>>,
    gcs_sequence: u8,
}

impl Lockstep {
    /// A daemon with `params` and a simulator with `sim_config`, both at time 0.
    pub fn new(params: ParamStore, sim_config: SimConfig) -> Lockstep {
        let snapshot = params.snapshot();
        Lockstep {
            daemon: Daemon::new(params, 1.0),
            sim: Simulator::new(sim_config),
            from_vehicle: FrameParser::new(),
            to_vehicle: FrameEncoder::new(snapshot.sysid_mygcs, PILOT_COMPID),
            to_gcs: FrameEncoder::new(snapshot.sysid_thismav, AUTOPILOT_COMPID),
            gcs_frames: Vec::new(),
            gcs_messages: Vec::new(),
            outgoing: Vec::new(),
            scratch: Vec::new(),
            capture: None,
            gcs_sequence: 0,
        }
    }

    /// Simulated time [s].
    pub fn time(&self) -> f64 {
        self.sim.time_s()
    }

    /// Sends `message` to the daemon as the ground station (sysid 255, compid 190 unless given).
    pub fn gcs_send(&mut self, message: &MavMessage) {
        self.gcs_send_as(255, 190, message);
    }

    /// Sends `message` to the daemon from a given ground-station identity.
    pub fn gcs_send_as(&mut self, sysid: u8, compid: u8, message: &MavMessage) {
        let header = MavHeader {
            system_id: u32::from(sysid),
            component_id: compid,
            sequence: self.gcs_sequence,
        };
        self.gcs_sequence = self.gcs_sequence.wrapping_add(1);
        let wall = self.time();
        self.daemon
            .on_gcs(wall, &header, message, &mut self.outgoing);
        self.flush();
    }

    /// Messages the daemon sent the ground station since the last call.
    pub fn take_gcs_messages(&mut self) -> Vec<(MavHeader, MavMessage)> {
        std::mem::take(&mut self.gcs_messages)
    }

    /// Encoded frames the daemon sent the ground station since the last call.
    pub fn take_gcs_frames(&mut self) -> Vec<u8> {
        std::mem::take(&mut self.gcs_frames)
    }

    /// Advances both sides by `duration` simulated seconds in [`TICK`] steps.
    pub fn advance(&mut self, duration: f64) {
        let end = self.time() + duration;
        while self.time() < end - 1e-9 {
            let dt = TICK.min(end - self.time());
            self.sim.advance(dt);
            self.scratch.clear();
            self.sim.drain_output_into(&mut self.scratch);
            if let Some(capture) = &mut self.capture {
                capture.push((self.sim.time_s(), self.scratch.clone()));
            }
            self.from_vehicle.push(&self.scratch);
            let wall = self.time();
            while let Some(frame) = self.from_vehicle.next_frame() {
                self.daemon
                    .on_vehicle(wall, &frame.header, &frame.message, &mut self.outgoing);
            }
            self.daemon.tick(wall, &mut self.outgoing);
            self.flush();
        }
    }

    fn flush(&mut self) {
        for out in self.outgoing.drain(..) {
            match out.link {
                Link::Vehicle => {
                    self.scratch.clear();
                    self.to_vehicle.encode(&out.message, &mut self.scratch);
                    if let Some(capture) = &mut self.capture {
                        capture.push((self.sim.time_s(), self.scratch.clone()));
                    }
                    self.sim.receive_bytes(&self.scratch);
                }
                Link::Gcs => {
                    let header = MavHeader {
                        system_id: u32::from(self.to_gcs.system_id()),
                        component_id: self.to_gcs.component_id(),
                        sequence: self.to_gcs.next_sequence(),
                    };
                    self.to_gcs.encode(&out.message, &mut self.gcs_frames);
                    self.gcs_messages.push((header, out.message));
                }
            }
        }
        // Bound what nobody reads: a rig without a GCS consumer keeps the last minute or so.
        if self.gcs_messages.len() > 200_000 {
            self.gcs_messages.drain(..100_000);
        }
        if self.gcs_frames.len() > 16 << 20 {
            self.gcs_frames.clear();
        }
    }
}
