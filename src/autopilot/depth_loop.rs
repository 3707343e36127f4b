//! The one owner that turns a depth sample into a thrust command: the controller takes the
//! sample, and when a control step is due the mode says what it wants (its target, the pilot's
//! stick, neutral), the MPC computes the force, the thrust map turns it into MANUAL_CONTROL.z,
//! and the force watch takes the step. Pure: vehicle time comes in with the sample.

use super::force::Step as ForceStep;
use super::modes::{ActiveMode, Demand, Tick};
use super::ForceMonitor;
use crate::control::controller::{ControllerError, DepthController, Estimate, StepOutcome};
use crate::control::reference::DepthProfile;
use crate::control::thrust::{ThrustMap, NEUTRAL_Z};
use crate::params::Params;

/// Above this depth the vehicle is in the surface layer (waves, partly out of the water), where
/// the vertical force changes by nature: no force watch there [m].
const FORCE_WATCH_MIN_DEPTH: f64 = 0.3;

/// What a control step needs besides the sample and the mode.
#[derive(Clone, Copy)]
pub struct Inputs<'a> {
    /// Armed with the vehicle link up: the depth modes may fly.
    pub can_fly: bool,
    /// The pilot's throttle stick (centred when the pilot is silent).
    pub stick_z: i16,
    pub params: &'a Params,
    pub thrust: ThrustMap,
}

/// The force watch after a control step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ForceReading {
    /// Deviation of the disturbance force from its trim [N], when watched.
    pub deviation: Option<f64>,
    /// Paused for a manoeuvre: nothing to report.
    pub paused: bool,
    /// The trim [N], once seen.
    pub trim: Option<f64>,
}

/// One control step's result.
#[derive(Debug, Clone)]
pub struct Command {
    /// MANUAL_CONTROL.z to send.
    pub z: i16,
    /// The MPC's step, when it flew this one.
    pub outcome: Option<StepOutcome>,
    pub force: ForceReading,
    /// The controller refused the step (the previous thrust is kept).
    pub refused: Option<ControllerError>,
}

/// What became of a depth sample.
#[derive(Debug, Clone)]
pub enum Sampled {
    /// No controller to take it (its parameters are refused).
    NoController,
    /// The estimator refused it (time not advancing, a spike).
    Refused,
    /// Taken; no control step due.
    Observed,
    /// Taken, and a control step ran.
    Stepped(Command),
}

/// The depth controller, its last step and the force watch.
pub struct DepthLoop {
    controller: Option<DepthController>,
    error: Option<String>,
    /// `rebuild_generation` the controller was built at, and `revision` it was last tuned at.
    built_generation: u64,
    tuned_revision: u64,
    last_step: Option<StepOutcome>,
    /// Trim of the estimated disturbance force while holding depth.
    force: ForceMonitor,
}

impl Default for DepthLoop {
    fn default() -> Self {
        Self {
            controller: None,
            error: None,
            built_generation: u64::MAX,
            tuned_revision: u64::MAX,
            last_step: None,
            force: ForceMonitor::default(),
        }
    }
}

impl DepthLoop {
    /// Rebuilds the controller when `generation` (parameters that shape it) changed, and
    /// retunes it in place (keeping the estimator's state) when only `revision` did. A refused
    /// rebuild or retune keeps the old controller and says why.
    pub fn configure(
        &mut self,
        params: &Params,
        generation: u64,
        revision: u64,
        u_limit: f64,
    ) -> Result<(), String> {
        if generation == self.built_generation {
            if revision != self.tuned_revision {
                self.tuned_revision = revision;
                if let Some(c) = &mut self.controller {
                    c.retune(params, u_limit)
                        .map_err(|e| format!("controller not retuned: {e}"))?;
                }
            }
            return Ok(());
        }
        self.built_generation = generation;
        self.tuned_revision = revision;
        match DepthController::new(params, u_limit) {
            Ok(mut fresh) => {
                if let Some(old) = &self.controller {
                    if let Some(e) = old.estimate() {
                        // Carry the estimate over so a rebuild mid-flight is bumpless.
                        let _ = fresh.observe(e.t, e.depth);
                        fresh.track_external(e.t, old.last_u());
                    }
                    fresh.reset(old.last_u());
                }
                self.controller = Some(fresh);
                self.error = None;
                Ok(())
            }
            Err(e) => {
                self.error = Some(e.to_string());
                Err(format!("controller not rebuilt: {e}"))
            }
        }
    }

    /// The vehicle rebooted: its old clock is void, so is everything timed in it. Call
    /// [`Self::configure`] next for a fresh controller.
    pub fn forget(&mut self) {
        self.controller = None;
        self.built_generation = u64::MAX;
        self.last_step = None;
    }

    /// A new thrust limit (the vehicle's pilot gain changed); a refusal keeps the old tuning.
    pub fn retune(&mut self, params: &Params, u_limit: f64) {
        if let Some(c) = &mut self.controller {
            let _ = c.retune(params, u_limit);
        }
    }

    /// The MPC starts afresh from the current estimate and thrust `u_now`.
    pub fn reset(&mut self, u_now: f64) {
        if let Some(c) = &mut self.controller {
            c.reset(u_now);
        }
    }

    /// Whether a controller is built, or why not.
    pub fn ready(&self) -> Result<(), &str> {
        match self.controller {
            Some(_) => Ok(()),
            None => Err(self.error.as_deref().unwrap_or("bad params")),
        }
    }

    /// The latest estimate.
    pub fn estimate(&self) -> Option<Estimate> {
        self.controller.as_ref().and_then(|c| c.estimate())
    }

    /// The estimated depth [m].
    pub fn depth(&self) -> Option<f64> {
        self.estimate().map(|e| e.depth)
    }

    /// The thrust last commanded [N].
    pub fn last_u(&self) -> f64 {
        self.controller.as_ref().map_or(0.0, |c| c.last_u())
    }

    /// The last step the MPC flew.
    pub fn last_step(&self) -> Option<&StepOutcome> {
        self.last_step.as_ref()
    }

    /// One depth sample at vehicle time `t` (finite depth); runs the control step when due.
    pub fn on_sample(
        &mut self,
        t: f64,
        depth: f64,
        mode: &mut ActiveMode,
        inputs: &Inputs,
    ) -> Sampled {
        let Some(controller) = &mut self.controller else {
            return Sampled::NoController;
        };
        if controller.observe(t, depth).is_err() {
            return Sampled::Refused;
        }
        if !controller.is_due(t) {
            return Sampled::Observed;
        }
        Sampled::Stepped(self.step(t, mode, inputs))
    }

    fn step(&mut self, t: f64, mode: &mut ActiveMode, inputs: &Inputs) -> Command {
        let flying = inputs.can_fly && mode.mode().is_depth_mode();
        let tick = Tick {
            t,
            depth: self.depth(),
            stick_z: inputs.stick_z,
            params: inputs.params,
        };
        let mut refused = None;
        let demand = mode.run(&tick, inputs.can_fly);
        let pilot = matches!(demand, Demand::Pilot);
        let outcome = match demand {
            Demand::Track(profile) => self.mpc_step(t, profile, &mut refused),
            Demand::Pilot | Demand::Neutral => None,
        };
        let map = inputs.thrust;
        let z = match &outcome {
            Some(step) => map.z_for_force(step.u),
            None if pilot => inputs.stick_z,
            None => NEUTRAL_Z,
        };
        if outcome.is_none() {
            let u = map.force_for_z(z);
            if let Some(c) = &mut self.controller {
                c.track_external(t, u);
                if !flying {
                    // Disarmed or manual: the next entry starts from here.
                    c.reset(u);
                }
            }
        }
        let force = self.watch_force(t, outcome.map(|s| (s.estimate.depth, s.z_d)), inputs);
        Command {
            z,
            outcome,
            force,
            refused,
        }
    }

    fn mpc_step(
        &mut self,
        t: f64,
        profile: &dyn DepthProfile,
        refused: &mut Option<ControllerError>,
    ) -> Option<StepOutcome> {
        let controller = self.controller.as_mut()?;
        match controller.step(t, profile) {
            Ok(step) => {
                self.last_step = Some(step);
                Some(step)
            }
            Err(ControllerError::NoEstimate) => None,
            Err(e) => {
                *refused = Some(e);
                let u = controller.last_u();
                self.last_step.map(|s| StepOutcome { u, ..s })
            }
        }
    }

    /// Vertical-force watch: while the MPC holds depth below the surface layer the disturbance
    /// estimate is compared with its trim (see [`ForceMonitor`]). Only the Kalman estimator has
    /// the estimate. `holding`: the estimated and the desired depth, if the MPC flew the step.
    fn watch_force(
        &mut self,
        t: f64,
        holding: Option<(f64, f64)>,
        inputs: &Inputs,
    ) -> ForceReading {
        let tc = inputs.params.mpc_tc;
        let step = self.controller.as_ref().and_then(|c| {
            let (depth, z_d) = holding?;
            Some(ForceStep {
                t,
                disturbance: c.estimate()?.disturbance?,
                depth,
                z_d,
                reference: c.reference(),
                tc,
            })
        });
        let deviation = match step {
            Some(step) if step.depth > FORCE_WATCH_MIN_DEPTH => self.force.update(step),
            Some(step) => {
                self.force.unwatched(step);
                None
            }
            None => {
                self.force.reset();
                None
            }
        };
        ForceReading {
            deviation,
            paused: self.force.paused(),
            trim: self.force.trim(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::autopilot::modes::{tests::entry, Entry};
    use crate::autopilot::Mode;
    use crate::mission::Mission;
    use crate::params::ParamStore;

    fn configured(store: &ParamStore, thrust: &ThrustMap) -> DepthLoop {
        let mut l = DepthLoop::default();
        let p = store.snapshot();
        l.configure(
            &p,
            store.rebuild_generation(),
            store.revision(),
            thrust.max_force(),
        )
        .unwrap();
        l
    }

    fn thrust(p: &Params) -> ThrustMap {
        ThrustMap {
            full_force: p.thr_fmax,
            pilot_gain: p.thr_gain,
            deadband: p.thr_deadband,
            throttle_gain: 1.0,
            expo: p.thr_expo,
        }
    }

    #[test]
    fn a_due_sample_becomes_one_command_from_the_mode() {
        let store = ParamStore::new();
        let p = store.snapshot();
        let map = thrust(&p);
        let mut l = configured(&store, &map);
        let mission = Mission::default();
        let inputs = Inputs {
            can_fly: true,
            stick_z: 800,
            params: &p,
            thrust: map,
        };
        let mut manual = ActiveMode::init(Mode::Manual, &entry(&p, &mission)).unwrap();
        let Sampled::Stepped(cmd) = l.on_sample(0.0, 2.0, &mut manual, &inputs) else {
            panic!("the first sample is due");
        };
        assert_eq!(
            (cmd.z, cmd.outcome.is_none()),
            (800, true),
            "MANUAL: the stick"
        );
        assert!(matches!(
            l.on_sample(0.0, 2.0, &mut manual, &inputs),
            Sampled::Refused
        ));
        assert!(matches!(
            l.on_sample(0.01, 2.0, &mut manual, &inputs),
            Sampled::Observed
        ));
        // ALT_HOLD 1 m above: the MPC pushes up, the stick centred.
        let hold_entry = Entry {
            depth: 1.0,
            ..entry(&p, &mission)
        };
        let mut hold = ActiveMode::init(Mode::AltHold, &hold_entry).unwrap();
        let centred = Inputs {
            stick_z: 500,
            ..inputs
        };
        let Sampled::Stepped(cmd) = l.on_sample(p.mpc_tc, 2.0, &mut hold, &centred) else {
            panic!("due after MPC_TC");
        };
        let step = cmd.outcome.expect("the MPC flew it");
        assert!(step.u < 0.0 && cmd.z > NEUTRAL_Z, "{step:?} {}", cmd.z);
        assert_eq!(l.last_step(), Some(&step));
        // Disarmed: neutral, and the MPC follows.
        let disarmed = Inputs {
            can_fly: false,
            ..centred
        };
        let Sampled::Stepped(cmd) = l.on_sample(2.0 * p.mpc_tc, 2.0, &mut hold, &disarmed) else {
            panic!("due");
        };
        assert_eq!((cmd.z, cmd.outcome), (NEUTRAL_Z, None));
        assert_eq!(l.last_u(), map.force_for_z(NEUTRAL_Z));
        l.forget();
        assert_eq!(l.ready(), Err("bad params"));
        assert!(matches!(
            l.on_sample(3.0, 2.0, &mut hold, &disarmed),
            Sampled::NoController
        ));
    }
}
