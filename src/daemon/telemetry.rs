//! Per-step telemetry to the ground station and mission progress.

use mavlink::dialects::ardupilotmega::{
    MavMessage, MavSeverity, MissionState, MISSION_ITEM_REACHED_DATA,
};

use super::{Daemon, Link, Outgoing};
use crate::control::controller::StepOutcome;
use crate::daemon::gcs::{self, DepthReport};
use crate::daemon::step_record::StepRecord;

impl Daemon {
    /// GLOBAL_POSITION_INT, VFR_HUD, ALTITUDE and the DP_* named values for one step, plus the
    /// step's CSV record and mission progress.
    pub(super) fn publish_step(
        &mut self,
        t: f64,
        outcome: Option<StepOutcome>,
        out: &mut Vec<Outgoing>,
    ) {
        let Some(estimate) = self.depth_loop.estimate() else {
            return;
        };
        let time_boot_ms = (t * 1000.0).round().clamp(0.0, f64::from(u32::MAX)) as u32;
        let report = DepthReport {
            time_boot_ms,
            depth: estimate.depth,
            speed: estimate.speed,
        };
        let (u, _) = self.last_command();
        let u_max = self.thrust_map().max_force();
        for message in [
            gcs::global_position(report),
            gcs::vfr_hud(report, gcs::throttle_percent(u, u_max)),
            gcs::altitude(report),
        ] {
            out.push(Outgoing {
                link: Link::Gcs,
                message,
            });
        }
        let (z_d, z_ref, alpha, n) = match outcome {
            Some(s) => (s.z_d, s.z_ref, s.alpha, s.n),
            None => (estimate.depth, estimate.depth, f64::NAN, 0),
        };
        if self.snapshot.tel_nvf {
            for (name, value) in [
                ("DP_ZD", z_d),
                ("DP_ZREF", z_ref),
                ("DP_Z", estimate.depth),
                ("DP_VZ", estimate.speed),
                ("DP_U", u),
                ("DP_ALPHA", alpha),
                ("DP_N", n as f64),
                ("DP_SOLVE", self.last_solve_us),
            ] {
                out.push(Outgoing {
                    link: Link::Gcs,
                    message: gcs::named_value(time_boot_ms, name, value),
                });
            }
        }
        self.steps.push(StepRecord {
            t,
            depth: estimate.depth,
            speed: estimate.speed,
            z_d,
            z_ref,
            u,
            alpha,
            n,
            solve_us: self.last_solve_us,
            mode: self.mode().name(),
        });
        self.mission_progress(t, estimate.depth, out);
    }

    /// The mission run's progress at this step (see `MissionRun::progress`).
    fn mission_progress(&mut self, t: f64, depth: f64, out: &mut Vec<Outgoing>) {
        let Some(auto) = self.active.auto_mut() else {
            return;
        };
        let progress = auto.run_mut().progress(t, depth);
        for seq in progress.reached {
            out.push(Outgoing {
                link: Link::Gcs,
                message: MavMessage::MISSION_ITEM_REACHED(MISSION_ITEM_REACHED_DATA { seq }),
            });
        }
        if let Some(text) = progress.text {
            self.say(out, MavSeverity::MAV_SEVERITY_INFO, &text);
        }
        if progress.current_changed {
            out.push(Outgoing {
                link: Link::Gcs,
                message: self.mission_current(),
            });
        }
        if progress.completed {
            self.say(
                out,
                MavSeverity::MAV_SEVERITY_INFO,
                "Mission complete, holding depth",
            );
        }
    }

    /// MISSION_CURRENT for the mission being flown or the stored one.
    pub(super) fn mission_current(&self) -> MavMessage {
        let mission = self.missions.mission();
        let total = mission.total_without_home();
        let items = (total > 0).then_some(total);
        let (seq, state) = match self.active.mission_run() {
            Some(run) if run.complete() => (total, MissionState::MISSION_STATE_COMPLETE),
            Some(run) => (run.current_seq(), MissionState::MISSION_STATE_ACTIVE),
            None if total == 0 => (0, MissionState::MISSION_STATE_NO_MISSION),
            None => match self.cursor.paused {
                Some(seq) => (seq, MissionState::MISSION_STATE_PAUSED),
                None => (
                    self.cursor.start_seq,
                    MissionState::MISSION_STATE_NOT_STARTED,
                ),
            },
        };
        gcs::mission_current(seq, items, state, mission.id())
    }
}
