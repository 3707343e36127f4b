//! Per-step telemetry to the ground station and mission progress.

use mavlink::dialects::ardupilotmega::{
    MavMessage, MavSeverity, MissionState, MISSION_ITEM_REACHED_DATA,
};

use super::{Daemon, Link, Outgoing};
use crate::autopilot::Mode;
use crate::control::controller::StepOutcome;
use crate::daemon::gcs::{self, DepthReport};
use crate::daemon::step_record::StepRecord;

/// How close the estimated depth must come to an item's depth to reach it [m]: twice the 5 %
/// settling band of the paper's 1 m steps.
const REACH_RADIUS: f64 = 0.1;
/// At most one "Reached waypoint" STATUSTEXT per this much mission time [s]; a dense mission
/// (waypoints every 2 s) otherwise floods the GCS's message list.
const REACH_TEXT_INTERVAL: f64 = 10.0;

/// Whether `depth` counts as at `target`. At the surface the MPC's depth envelope keeps the
/// vehicle about 0.1 m down, so there anything above the surfaced depth counts.
fn at_depth(depth: f64, target: f64) -> bool {
    (depth - target).abs() <= REACH_RADIUS
        || (target <= super::SURFACED_DEPTH && depth <= super::SURFACED_DEPTH)
}

impl Daemon {
    /// GLOBAL_POSITION_INT, VFR_HUD, ALTITUDE and the DP_* named values for one step, plus the
    /// step's CSV record and mission progress.
    pub(super) fn publish_step(
        &mut self,
        t: f64,
        outcome: Option<StepOutcome>,
        out: &mut Vec<Outgoing>,
    ) {
        let Some(estimate) = self.controller.as_ref().and_then(|c| c.estimate()) else {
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
            mode: self.mode.name(),
        });
        self.mission_progress(t, estimate.depth, out);
    }

    /// MISSION_ITEM_REACHED for each item once, in order, when the vehicle's estimated depth
    /// gets within [`REACH_RADIUS`] of it after the profile has arrived there (as ArduPilot
    /// reports a waypoint when the vehicle is at it, not when its time comes). An item the
    /// vehicle went past without meeting (it met a later one first) is reported then. The
    /// "Reached" STATUSTEXT is held to one per [`REACH_TEXT_INTERVAL`], naming every item since.
    fn mission_progress(&mut self, t: f64, depth: f64, out: &mut Vec<Outgoing>) {
        if self.mode != Mode::Auto {
            return;
        }
        let Some(run) = &mut self.mission_run else {
            return;
        };
        let now = t - run.start;
        let nav = run.profile.nav_timings();
        let met = nav
            .iter()
            .enumerate()
            .skip(run.next_reach)
            .take_while(|(_, n)| n.t_reached <= now)
            .filter(|(_, n)| at_depth(depth, n.depth))
            .map(|(i, _)| i)
            .last();
        let mut reached = Vec::new();
        if let Some(last) = met {
            reached.extend(nav[run.next_reach..=last].iter().map(|n| (n.seq, n.depth)));
            run.next_reach = last + 1;
        }
        if let (Some(&(first, _)), Some(&(last, d))) = (reached.first(), reached.last()) {
            let from = run.untold.map_or(first, |u| u.0);
            run.untold = Some((from, last, d));
        }
        let all_reached = run.next_reach >= nav.len();
        let current = run.profile.current_seq(now).unwrap_or(run.current_seq);
        let changed = current != run.current_seq;
        run.current_seq = current;
        let announce_complete = run.profile.is_finished(now) && all_reached && !run.complete;
        run.complete |= announce_complete;
        let mut text = None;
        if let Some((first, last, d)) = run.untold {
            if now >= run.next_reach_text || announce_complete {
                run.untold = None;
                run.next_reach_text = now + REACH_TEXT_INTERVAL;
                text = Some(if first == last {
                    format!("Reached waypoint #{last} at {d:.2} m")
                } else {
                    format!("Reached waypoints #{first}-#{last}")
                });
            }
        }
        for (seq, _) in reached {
            out.push(Outgoing {
                link: Link::Gcs,
                message: MavMessage::MISSION_ITEM_REACHED(MISSION_ITEM_REACHED_DATA { seq }),
            });
        }
        if let Some(text) = text {
            self.say(out, MavSeverity::MAV_SEVERITY_INFO, &text);
        }
        if changed {
            out.push(Outgoing {
                link: Link::Gcs,
                message: self.mission_current(),
            });
        }
        if announce_complete {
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
        let (seq, state) = match (&self.mission_run, self.mode) {
            (Some(run), Mode::Auto) if run.complete => {
                (total, MissionState::MISSION_STATE_COMPLETE)
            }
            (Some(run), Mode::Auto) => (run.current_seq, MissionState::MISSION_STATE_ACTIVE),
            _ if total == 0 => (0, MissionState::MISSION_STATE_NO_MISSION),
            _ => match self.mission_paused {
                Some(seq) => (seq, MissionState::MISSION_STATE_PAUSED),
                None => (
                    self.mission_start_seq(),
                    MissionState::MISSION_STATE_NOT_STARTED,
                ),
            },
        };
        gcs::mission_current(seq, items, state, mission.id())
    }
}
