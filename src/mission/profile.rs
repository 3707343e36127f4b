//! The depth profile z_d(t) of a validated mission, t = seconds since mission start.
//!
//! Each positional leg ramps from the previous depth to the item's depth at the current vertical
//! speed (climb speed when the depth decreases, descent speed when it increases; a step if that
//! speed is 0), then holds `param1` seconds. The profile starts at the vehicle's depth at mission
//! start; before t = 0 it is that depth, after the end it is the last depth. Segments are built
//! once; a query is a binary search with no allocation.

use super::item::{
    cmd, Mission, MissionItem, SPEED_DEFAULT, SPEED_NO_CHANGE, SPEED_TYPE_CLIMB, SPEED_TYPE_DESCENT,
};

/// A linear piece of the profile with non-zero duration.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Segment {
    pub t0: f64,
    pub t1: f64,
    pub z0: f64,
    pub z1: f64,
    /// The mission item this piece belongs to.
    pub seq: u16,
}

/// Timing of one nav item (waypoint, loiter, delay, RTL, land).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NavTiming {
    pub seq: u16,
    /// When the leg to this item starts.
    pub t_start: f64,
    /// When its depth is reached (MISSION_ITEM_REACHED); for a delay, when the wait starts.
    pub t_reached: f64,
    /// When its hold ends and the next item becomes current.
    pub t_done: f64,
    /// The profile's depth at the item: its target, or the depth held for a delay [m].
    pub depth: f64,
}

/// Why a profile cannot be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ProfileError {
    #[error("start depth {0} m is not a finite number")]
    StartDepth(f64),
    #[error("default vertical speed {0} m/s must be finite and >= 0")]
    DefaultSpeed(f64),
    #[error("start item {start} is beyond the mission's {len} items")]
    StartSeq { start: u16, len: usize },
}

/// z_d(t) of a mission, with the item timings.
#[derive(Debug, Clone, PartialEq)]
pub struct MissionProfile {
    segments: Vec<Segment>,
    nav: Vec<NavTiming>,
    start_depth: f64,
    end_depth: f64,
    duration: f64,
}

impl MissionProfile {
    /// Profile of the whole mission (from item 1).
    pub fn build(
        mission: &Mission,
        start_depth: f64,
        default_vspeed: f64,
    ) -> Result<Self, ProfileError> {
        Self::build_from(mission, 1, start_depth, default_vspeed)
    }

    /// Profile starting at item `start_seq` (MISSION_SET_CURRENT / resume). DO_CHANGE_SPEED items
    /// before it still set the speeds, so a resumed leg ramps at the speed the plan intended.
    pub fn build_from(
        mission: &Mission,
        start_seq: u16,
        start_depth: f64,
        default_vspeed: f64,
    ) -> Result<Self, ProfileError> {
        if !start_depth.is_finite() {
            return Err(ProfileError::StartDepth(start_depth));
        }
        if !(default_vspeed.is_finite() && default_vspeed >= 0.0) {
            return Err(ProfileError::DefaultSpeed(default_vspeed));
        }
        let items = mission.items();
        let start = usize::from(start_seq.max(1));
        if start > items.len().max(1) {
            return Err(ProfileError::StartSeq {
                start: start_seq,
                len: items.len(),
            });
        }
        let mut climb = default_vspeed;
        let mut descent = default_vspeed;
        for it in items.iter().take(start).skip(1) {
            apply_speed(it, default_vspeed, &mut climb, &mut descent);
        }
        let mut segments = Vec::new();
        let mut nav = Vec::new();
        let mut t = 0.0_f64;
        let mut z = start_depth;
        for it in items.iter().skip(start) {
            if it.command == cmd::DO_CHANGE_SPEED {
                apply_speed(it, default_vspeed, &mut climb, &mut descent);
                continue;
            }
            if !it.is_nav() {
                continue;
            }
            let t_start = t;
            if let Some(target) = it.target_depth() {
                let speed = if target < z { climb } else { descent };
                let dz = (target - z).abs();
                if speed > 0.0 && dz > 0.0 {
                    let t1 = t + dz / speed;
                    segments.push(Segment {
                        t0: t,
                        t1,
                        z0: z,
                        z1: target,
                        seq: it.seq,
                    });
                    t = t1;
                }
                z = target;
            }
            let t_reached = t;
            let hold = it.hold_s();
            if hold > 0.0 {
                segments.push(Segment {
                    t0: t,
                    t1: t + hold,
                    z0: z,
                    z1: z,
                    seq: it.seq,
                });
                t += hold;
            }
            nav.push(NavTiming {
                seq: it.seq,
                t_start,
                t_reached,
                t_done: t,
                depth: z,
            });
        }
        Ok(Self {
            segments,
            nav,
            start_depth,
            end_depth: z,
            duration: t,
        })
    }

    /// Desired depth at `t` s after mission start (+ down). NaN t gives the start depth.
    pub fn depth_at(&self, t: f64) -> f64 {
        if t.is_nan() || t < 0.0 {
            return self.start_depth;
        }
        let idx = self.segments.partition_point(|s| s.t0 <= t);
        if idx == 0 {
            // Only zero-duration legs, or none: the depth has already jumped to the end.
            return if self.segments.is_empty() {
                self.end_depth
            } else {
                self.start_depth
            };
        }
        let s = &self.segments[idx - 1];
        if t >= s.t1 {
            return self.end_depth;
        }
        s.z0 + (s.z1 - s.z0) * ((t - s.t0) / (s.t1 - s.t0))
    }

    /// The nav item current at `t` (MISSION_CURRENT.seq): the first one whose hold has not
    /// ended; after the end, the last one. `None` if the mission has no nav item.
    pub fn current_seq(&self, t: f64) -> Option<u16> {
        let idx = self.nav.partition_point(|n| n.t_done <= t);
        self.nav.get(idx).or(self.nav.last()).map(|n| n.seq)
    }

    /// Items whose depth is reached in (t_prev, t_now], in order (for MISSION_ITEM_REACHED).
    /// Pass `f64::NEG_INFINITY` as t_prev on the first call so items reached at t = 0 appear.
    pub fn reached_between(&self, t_prev: f64, t_now: f64) -> impl Iterator<Item = u16> + '_ {
        let lo = self.nav.partition_point(|n| n.t_reached <= t_prev);
        let hi = self.nav.partition_point(|n| n.t_reached <= t_now);
        self.nav[lo..hi.max(lo)].iter().map(|n| n.seq)
    }

    /// True once the last item's hold has ended.
    pub fn is_finished(&self, t: f64) -> bool {
        t >= self.duration
    }

    /// Time from mission start to the end of the last hold, s.
    pub fn duration(&self) -> f64 {
        self.duration
    }

    pub fn start_depth(&self) -> f64 {
        self.start_depth
    }

    /// Depth held after the mission ends.
    pub fn end_depth(&self) -> f64 {
        self.end_depth
    }

    pub fn segments(&self) -> &[Segment] {
        &self.segments
    }

    pub fn nav_timings(&self) -> &[NavTiming] {
        &self.nav
    }

    /// Timing of item `seq`, if it is a nav item of this profile.
    pub fn timing(&self, seq: u16) -> Option<&NavTiming> {
        self.nav.iter().find(|n| n.seq == seq)
    }
}

fn apply_speed(item: &MissionItem, default_vspeed: f64, climb: &mut f64, descent: &mut f64) {
    let Some(v) = item.speed_change() else {
        return;
    };
    let new = if v == SPEED_NO_CHANGE {
        return;
    } else if v == SPEED_DEFAULT {
        default_vspeed
    } else if v.is_finite() && v >= 0.0 {
        v
    } else {
        return; // refused by validation; never reached for a validated mission
    };
    if item.param1 == SPEED_TYPE_CLIMB {
        *climb = new;
    } else if item.param1 == SPEED_TYPE_DESCENT {
        *descent = new;
    }
}

impl crate::control::reference::DepthProfile for MissionProfile {
    fn depth_at(&self, t: f64) -> f64 {
        MissionProfile::depth_at(self, t)
    }
}
