//! AUTO: the uploaded mission's depth profile, timed from the start.
//!
//! - Entry: fresh depth, a built controller and a mission whose profile builds from the current
//!   depth. A mission the depth failsafe paused resumes at its item, as ArduSub's does.
//! - Target: the mission profile z_d(t - start); progress is reported as items are reached.
//! - Exit: the run ends; the next AUTO starts at the mission cursor.

use super::{depth_mode_check, Demand, Entry};
use crate::autopilot::Mode;
use crate::control::reference::DepthProfile;
use crate::mission::{Mission, MissionProfile};

/// How close the estimated depth must come to an item's depth to reach it [m]: twice the 5 %
/// settling band of the paper's 1 m steps.
const REACH_RADIUS: f64 = 0.1;
/// At most one "Reached waypoint" STATUSTEXT per this much mission time [s]; a dense mission
/// (waypoints every 2 s) otherwise floods the GCS's message list.
const REACH_TEXT_INTERVAL: f64 = 10.0;

/// Where the next mission start flies from, kept across modes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct MissionCursor {
    /// The first item the next start flies from (MISSION_SET_CURRENT; 1 after an upload).
    pub start_seq: u16,
    /// The item a mission interrupted by the depth failsafe resumes at, if any.
    pub paused: Option<u16>,
}

impl Default for MissionCursor {
    fn default() -> Self {
        Self {
            start_seq: 1,
            paused: None,
        }
    }
}

/// A mission being flown: its profile, the vehicle time it started and its progress.
#[derive(Debug, Clone, PartialEq)]
pub struct MissionRun {
    profile: MissionProfile,
    start: f64,
    /// Index into the profile's nav timings of the first item not yet reached.
    next_reach: usize,
    /// Items reached but not yet told by STATUSTEXT (first, last, depth of the last).
    untold: Option<(u16, u16, f64)>,
    /// Mission time before which no further "Reached" text goes out.
    next_reach_text: f64,
    current_seq: u16,
    complete: bool,
}

/// What one step of a mission run has to report.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Progress {
    /// Items reached this step, in order (MISSION_ITEM_REACHED each).
    pub reached: Vec<u16>,
    /// The "Reached" STATUSTEXT, when due.
    pub text: Option<String>,
    /// The current item changed (MISSION_CURRENT).
    pub current_changed: bool,
    /// The mission just completed.
    pub completed: bool,
}

/// Whether `depth` counts as at `target`. At the surface the MPC's depth envelope keeps the
/// vehicle about 0.1 m down, so there anything above the surfaced depth counts.
fn at_depth(depth: f64, target: f64) -> bool {
    use super::SURFACED_DEPTH;
    (depth - target).abs() <= REACH_RADIUS || (target <= SURFACED_DEPTH && depth <= SURFACED_DEPTH)
}

impl MissionRun {
    /// The run of `mission` from item `seq`, from `depth` at vehicle time `t`.
    pub fn start(
        mission: &Mission,
        seq: u16,
        t: f64,
        depth: f64,
        vspeed: f64,
    ) -> Result<Self, String> {
        let profile = MissionProfile::build_from(mission, seq, depth, vspeed)
            .map_err(|e| format!("AUTO refused: {e}"))?;
        let first = profile.current_seq(0.0).unwrap_or(1);
        Ok(Self {
            profile,
            start: t,
            next_reach: 0,
            untold: None,
            next_reach_text: f64::NEG_INFINITY,
            current_seq: first,
            complete: false,
        })
    }

    /// The item being flown.
    pub fn current_seq(&self) -> u16 {
        self.current_seq
    }

    /// Whether every item was reached and the profile has ended.
    pub fn complete(&self) -> bool {
        self.complete
    }

    /// MISSION_ITEM_REACHED for each item once, in order, when the vehicle's estimated depth
    /// gets within [`REACH_RADIUS`] of it after the profile has arrived there (as ArduPilot
    /// reports a waypoint when the vehicle is at it, not when its time comes). An item the
    /// vehicle went past without meeting (it met a later one first) is reported then. The
    /// "Reached" STATUSTEXT is held to one per [`REACH_TEXT_INTERVAL`], naming every item since.
    pub fn progress(&mut self, t: f64, depth: f64) -> Progress {
        let now = t - self.start;
        let nav = self.profile.nav_timings();
        let met = nav
            .iter()
            .enumerate()
            .skip(self.next_reach)
            .take_while(|(_, n)| n.t_reached <= now)
            .filter(|(_, n)| at_depth(depth, n.depth))
            .map(|(i, _)| i)
            .last();
        let mut reached = Vec::new();
        if let Some(last) = met {
            reached.extend(nav[self.next_reach..=last].iter().map(|n| (n.seq, n.depth)));
            self.next_reach = last + 1;
        }
        if let (Some(&(first, _)), Some(&(last, d))) = (reached.first(), reached.last()) {
            let from = self.untold.map_or(first, |u| u.0);
            self.untold = Some((from, last, d));
        }
        let all_reached = self.next_reach >= nav.len();
        let current = self.profile.current_seq(now).unwrap_or(self.current_seq);
        let current_changed = current != self.current_seq;
        self.current_seq = current;
        let completed = self.profile.is_finished(now) && all_reached && !self.complete;
        self.complete |= completed;
        let mut text = None;
        if let Some((first, last, d)) = self.untold {
            if now >= self.next_reach_text || completed {
                self.untold = None;
                self.next_reach_text = now + REACH_TEXT_INTERVAL;
                text = Some(if first == last {
                    format!("Reached waypoint #{last} at {d:.2} m")
                } else {
                    format!("Reached waypoints #{first}-#{last}")
                });
            }
        }
        Progress {
            reached: reached.into_iter().map(|(seq, _)| seq).collect(),
            text,
            current_changed,
            completed,
        }
    }
}

impl DepthProfile for MissionRun {
    fn depth_at(&self, t: f64) -> f64 {
        self.profile.depth_at(t - self.start)
    }
}

/// AUTO's state: the mission run.
#[derive(Debug, Clone, PartialEq)]
pub struct Auto {
    pub(super) run: MissionRun,
}

impl Auto {
    pub fn init(entry: &Entry) -> Result<Self, String> {
        depth_mode_check(Mode::Auto, entry)?;
        if entry.mission.total_without_home() == 0 {
            return Err("AUTO refused: no mission".to_string());
        }
        let seq = entry.cursor.paused.unwrap_or(entry.cursor.start_seq);
        let run = MissionRun::start(
            entry.mission,
            seq,
            entry.t,
            entry.depth,
            entry.params.ref_vspeed,
        )?;
        Ok(Self { run })
    }

    /// Starts the mission afresh from item `seq` (MISSION_SET_CURRENT, or arming in AUTO); a
    /// refusal keeps the run as it was.
    pub fn restart(
        &mut self,
        mission: &Mission,
        seq: u16,
        t: f64,
        depth: f64,
        vspeed: f64,
    ) -> Result<(), String> {
        self.run = MissionRun::start(mission, seq, t, depth, vspeed)?;
        Ok(())
    }

    /// The run, to report its progress.
    pub fn run_mut(&mut self) -> &mut MissionRun {
        &mut self.run
    }

    pub fn run(&self) -> Demand<'_> {
        Demand::Track(&self.run)
    }

    /// The run ends with the mode; what the cursor says is kept.
    pub fn exit(self) -> super::Exit {
        super::Exit::Nothing
    }
}

#[cfg(test)]
mod tests {
    use super::super::tests::{entry, params};
    use super::*;
    use crate::mission::paper;

    #[test]
    fn needs_a_mission_and_resumes_a_paused_one_at_its_item() {
        let p = params();
        let empty = Mission::default();
        assert_eq!(
            Auto::init(&entry(&p, &empty)).unwrap_err(),
            "AUTO refused: no mission"
        );
        assert_eq!(
            Auto::init(&Entry {
                fresh_depth: false,
                ..entry(&p, &empty)
            })
            .unwrap_err(),
            "AUTO refused: no fresh depth"
        );
        let mission = paper::step_mission().unwrap();
        let from = |seq| MissionRun::start(&mission, seq, 10.0, 2.0, p.ref_vspeed).unwrap();
        let fresh = Auto::init(&entry(&p, &mission)).unwrap();
        assert_eq!(fresh.run, from(1));
        let resumed = Auto::init(&Entry {
            cursor: MissionCursor {
                start_seq: 1,
                paused: Some(4),
            },
            ..entry(&p, &mission)
        })
        .unwrap();
        assert_eq!(resumed.run, from(4));
        assert_ne!(resumed.run, fresh.run);
        let beyond = Entry {
            cursor: MissionCursor {
                start_seq: 999,
                paused: None,
            },
            ..entry(&p, &mission)
        };
        assert!(Auto::init(&beyond)
            .unwrap_err()
            .starts_with("AUTO refused: "));
    }
}
