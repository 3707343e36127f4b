//! The paper's reference trajectories (Yao et al. 2018, section 5) as formulas and as missions, the
//! generator of the files shipped in `mission/` (a test regenerates them and compares).
//!
//! Every mission first sets both vertical speeds to 0 and steps to the start depth, so the
//! profile matches the formula from t = 0 whatever the vehicle's depth and REF_VSPEED are.
//! The sinusoid is a piecewise-linear chain of waypoints `SINUSOID_SPACING_S` apart, each leg's
//! speed set by DO_CHANGE_SPEED to |dz| / dt so it lasts exactly dt. Linear interpolation of
//! A sin(w t) errs by at most A w^2 dt^2 / 8 = 0.5 (pi/100)^2 2^2 / 8 = 0.25 mm for dt = 2 s
//! (under the 1 mm target; dt = 4 s would give 0.99 mm); depths are rounded to 1 um.

use super::item::{
    Mission, MissionItem, MissionLimits, MissionRefusal, SPEED_TYPE_CLIMB, SPEED_TYPE_DESCENT,
};

/// Sample spacing of the sinusoid mission, s.
pub const SINUSOID_SPACING_S: f64 = 2.0;
/// Length of the shipped sinusoid (two periods, as long as the triangle), s.
pub const SINUSOID_DURATION_S: f64 = 400.0;

/// Step: 1 m for t < 100, 2 m for 100 <= t < 200, 1 m for 200 <= t < 300 (then held).
pub fn step_depth(t: f64) -> f64 {
    if (100.0..200.0).contains(&t) {
        2.0
    } else {
        1.0
    }
}

/// Sinusoid: 0.5 sin(pi t / 100) + 1.5.
pub fn sinusoid_depth(t: f64) -> f64 {
    0.5 * (std::f64::consts::PI * t / 100.0).sin() + 1.5
}

/// Triangle: 1.5 + 0.01 t, then +-0.01 m/s between 2.0 and 1.0, back to 1.5 at t = 400.
pub fn triangle_depth(t: f64) -> f64 {
    let t = t.clamp(0.0, 400.0);
    if t < 50.0 {
        1.5 + 0.01 * t
    } else if t < 150.0 {
        2.0 - 0.01 * (t - 50.0)
    } else if t < 250.0 {
        1.0 + 0.01 * (t - 150.0)
    } else if t < 350.0 {
        2.0 - 0.01 * (t - 250.0)
    } else {
        1.0 + 0.01 * (t - 350.0)
    }
}

/// Collects items with consecutive seq numbers behind a home item.
struct Builder(Vec<MissionItem>);

impl Builder {
    /// Home, both speeds 0 (steps), and a step to `start_depth` at t = 0.
    fn new(start_depth: f64) -> Self {
        let mut b = Self(vec![MissionItem::home()]);
        b.speed(SPEED_TYPE_CLIMB, 0.0);
        b.speed(SPEED_TYPE_DESCENT, 0.0);
        b.waypoint(start_depth, 0.0);
        b
    }
    fn next_seq(&self) -> u16 {
        self.0.len() as u16
    }
    fn speed(&mut self, kind: f64, v: f64) {
        let s = self.next_seq();
        self.0.push(MissionItem::change_speed(s, kind, v));
    }
    fn waypoint(&mut self, depth: f64, hold: f64) {
        let s = self.next_seq();
        self.0.push(MissionItem::waypoint(s, depth, hold));
    }
    fn finish(self) -> Result<Mission, MissionRefusal> {
        Mission::new(self.0, &MissionLimits::default())
    }
}

/// Rounds to 1 um; dividing the integer count makes the f64 the one "x.xxxxxx" parses to.
fn round_um(v: f64) -> f64 {
    (v * 1e6).round() / 1e6
}

/// Rounds to 10 significant digits so files stay readable; leg times then err by < 1e-9 dt.
fn round_significant(v: f64) -> f64 {
    format!("{v:.9e}").parse().unwrap_or(v)
}

/// The paper's step (1 -> 2 -> 1 m, 100 s each).
pub fn step_mission() -> Result<Mission, MissionRefusal> {
    let mut b = Builder::new(1.0);
    b.0.pop(); // the start waypoint is the first step itself
    b.waypoint(1.0, 100.0);
    b.waypoint(2.0, 100.0);
    b.waypoint(1.0, 100.0);
    b.finish()
}

/// The paper's triangle: 0.01 m/s ramps between 1.5, 2.0, 1.0, 2.0, 1.0 and 1.5 m (400 s).
pub fn triangle_mission() -> Result<Mission, MissionRefusal> {
    let mut b = Builder::new(1.5);
    b.speed(SPEED_TYPE_CLIMB, 0.01);
    b.speed(SPEED_TYPE_DESCENT, 0.01);
    for d in [2.0, 1.0, 2.0, 1.0, 1.5] {
        b.waypoint(d, 0.0);
    }
    b.finish()
}

/// The paper's sinusoid over `duration_s`, as waypoints every `spacing_s` seconds.
pub fn sinusoid_mission(duration_s: f64, spacing_s: f64) -> Result<Mission, MissionRefusal> {
    let legs = (duration_s / spacing_s).round().max(0.0) as usize;
    let mut prev = round_um(sinusoid_depth(0.0));
    let mut b = Builder::new(prev);
    for k in 1..=legs {
        let z = round_um(sinusoid_depth(k as f64 * spacing_s));
        let dz = z - prev;
        if dz == 0.0 {
            b.waypoint(z, spacing_s);
        } else {
            let kind = if dz > 0.0 {
                SPEED_TYPE_DESCENT
            } else {
                SPEED_TYPE_CLIMB
            };
            b.speed(kind, round_significant(dz.abs() / spacing_s));
            b.waypoint(z, 0.0);
        }
        prev = z;
    }
    b.finish()
}

/// The shipped files: (file stem, mission, formula, duration s).
pub type PaperCase = (&'static str, Mission, fn(f64) -> f64, f64);

/// Every shipped profile.
pub fn shipped_missions() -> Result<Vec<PaperCase>, MissionRefusal> {
    Ok(vec![
        ("step", step_mission()?, step_depth as fn(f64) -> f64, 300.0),
        (
            "sinusoid",
            sinusoid_mission(SINUSOID_DURATION_S, SINUSOID_SPACING_S)?,
            sinusoid_depth,
            SINUSOID_DURATION_S,
        ),
        ("triangle", triangle_mission()?, triangle_depth, 400.0),
    ])
}
