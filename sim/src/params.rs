//! The simulator's one parameter table: every parameter is declared once here with name, type,
//! unit, default, range and description. The MAVLink parameter service, `--param NAME=VALUE`, the
//! binary's `--help` and the README table all come from [`param_table`].
//!
//! ArduSub-named parameters (`JS_GAIN`, `MAV_GCS_SYSID`, `FS_*`, `PILOT_SPEED_*`, `THR_DZ`) behave as
//! on ArduSub; `SIM_*` parameters describe the simulated world and its faults.
//!
//! Time parameters of faults (`*_T`) are simulation seconds since boot; a window is off when its
//! length is 0, a single event is off when its time is negative.

use thiserror::Error;

/// How a parameter travels in PARAM_VALUE (C-cast encoding, as ArduPilot).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ParamKind {
    /// `MAV_PARAM_TYPE_REAL32`.
    Real32,
    /// `MAV_PARAM_TYPE_INT32`; values are rounded to the nearest integer when set.
    Int32,
}

/// One row of the parameter table.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ParamSpec {
    /// MAVLink name (at most 16 characters).
    pub name: &'static str,
    /// Wire type.
    pub kind: ParamKind,
    /// Unit, empty when dimensionless.
    pub unit: &'static str,
    /// Value at boot.
    pub default: f64,
    /// Smallest accepted value.
    pub min: f64,
    /// Largest accepted value.
    pub max: f64,
    /// One-line description (for `--help` and README).
    pub description: &'static str,
}

/// Why a parameter write was refused. The stored value is unchanged in every case.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum ParamError {
    /// No parameter of that name.
    #[error("unknown parameter {0:?}")]
    Unknown(String),
    /// NaN or infinite value.
    #[error("parameter {name}: value is not finite")]
    NotFinite {
        /// Parameter name.
        name: &'static str,
    },
    /// Outside `[min, max]`.
    #[error("parameter {name}: {value} outside [{min}, {max}]")]
    OutOfRange {
        /// Parameter name.
        name: &'static str,
        /// Refused value.
        value: f64,
        /// Smallest accepted value.
        min: f64,
        /// Largest accepted value.
        max: f64,
    },
}

macro_rules! param_table {
    ($( $id:ident => ($name:literal, $kind:ident, $unit:literal, $default:expr, $min:expr, $max:expr, $desc:literal) ),* $(,)?) => {
        /// Index of a parameter in [`param_table`] (same order).
        #[derive(Debug, Clone, Copy, PartialEq, Eq)]
        #[allow(non_camel_case_types, missing_docs)]
        pub enum ParamId { $($id),* }

        static PARAM_TABLE: &[ParamSpec] = &[
            $( ParamSpec {
                name: $name,
                kind: ParamKind::$kind,
                unit: $unit,
                default: $default,
                min: $min,
                max: $max,
                description: $desc,
            } ),*
        ];
    };
}

param_table! {
    // --- ArduSub parameters -------------------------------------------------------------------
    JS_GAIN => ("JS_GAIN", Real32, "", 0.5, 0.1, 1.0,
        "Pilot gain: MANUAL thrust = JS_GAIN*JS_THR_GAIN*(z-500)/500 of full thrust (ArduSub JS_GAIN_DEFAULT); published as NAMED_VALUE_FLOAT PilotGain"),
    JS_THR_GAIN => ("JS_THR_GAIN", Real32, "", 1.0, 0.5, 4.0,
        "Throttle-only gain on top of JS_GAIN in MANUAL/STABILIZE: PWM = 1500 + 0.8*JS_GAIN*JS_THR_GAIN*(z-500), clamped 1100..1900 (live)"),
    MAV_SYSID => ("MAV_SYSID", Int32, "", 1.0, 1.0, 255.0,
        "MAVLink system id of the simulated vehicle"),
    MAV_GCS_SYSID => ("MAV_GCS_SYSID", Int32, "", 255.0, 1.0, 255.0,
        "Only this sysid is the GCS: its HEARTBEAT and MANUAL_CONTROL feed the failsafes, MANUAL_CONTROL from others is ignored"),
    FS_PILOT_INPUT => ("FS_PILOT_INPUT", Int32, "", 2.0, 0.0, 2.0,
        "Pilot-input failsafe action: 0 disabled, 1 neutral thrust + warning, 2 neutral + disarm"),
    FS_PILOT_TIMEOUT => ("FS_PILOT_TIMEOUT", Real32, "s", 3.0, 0.1, 3.0,
        "Sim time without MANUAL_CONTROL (while armed) before the pilot-input failsafe acts"),
    FS_GCS_ENABLE => ("FS_GCS_ENABLE", Int32, "", 2.0, 0.0, 4.0,
        "GCS failsafe action: 0 disabled, 1 warn only, 2 disarm, 3 depth hold (ALT_HOLD), 4 surface (SURFACE)"),
    FS_GCS_TIMEOUT => ("FS_GCS_TIMEOUT", Real32, "s", 5.0, 2.0, 120.0,
        "Sim time without GCS heartbeat (or MANUAL_CONTROL) before the GCS failsafe acts; armed only after a GCS was seen"),
    PILOT_SPEED_UP => ("PILOT_SPEED_UP", Real32, "cm/s", 50.0, 20.0, 500.0,
        "ALT_HOLD: climb rate at full up stick, and the depth controller's ascent speed limit"),
    PILOT_SPEED_DN => ("PILOT_SPEED_DN", Real32, "cm/s", 0.0, 0.0, 500.0,
        "ALT_HOLD: descent rate at full down stick and descent speed limit (0 = same as PILOT_SPEED_UP)"),
    THR_DZ => ("THR_DZ", Real32, "us", 100.0, 0.0, 300.0,
        "ALT_HOLD: throttle deadzone around 1500 us in which the stick holds depth"),
    // --- plant ------------------------------------------------------------------------------------
    SIM_MZ => ("SIM_MZ", Real32, "kg", 135.0727, 1.0, 10000.0,
        "Heave mass including added mass (UVIC-I, Yao et al. 2018)"),
    SIM_F => ("SIM_F", Real32, "N s/m", 214.9528, 0.0, 10000.0,
        "Linear heave damping f"),
    SIM_FQ => ("SIM_FQ", Real32, "N s2/m2", 41.8985, -10000.0, 10000.0,
        "Quadratic damping correction f_q; damping is f - f_q|v| (negative = quadratic drag, e.g. BlueROV2)"),
    SIM_BOTTOM => ("SIM_BOTTOM", Real32, "m", 10.0, 0.5, 1000.0,
        "Depth of the pool bottom (the vehicle cannot go deeper)"),
    // --- thrusters --------------------------------------------------------------------------------
    SIM_THR_MAX => ("SIM_THR_MAX", Real32, "N", 80.0, 1.0, 1000.0,
        "Total vertical force of the four thrusters at full output (each gives a quarter)"),
    SIM_THR_TAU => ("SIM_THR_TAU", Real32, "s", 0.2, 0.0, 2.0,
        "Thruster first-order lag time constant (0 = instant)"),
    SIM_THR_DB => ("SIM_THR_DB", Real32, "", 0.06, 0.0, 0.5,
        "Thruster deadband as a fraction of full output, i.e. of 400 us around 1500 us (0.06 = 438<z<562 at JS_GAIN 0.5)"),
    SIM_THR_FAIL => ("SIM_THR_FAIL", Int32, "", 0.0, 0.0, 4.0,
        "Failed thruster 1..4 (0 = none); it gives no force from SIM_THR_FAIL_T on"),
    SIM_THR_FAIL_T => ("SIM_THR_FAIL_T", Real32, "s", 0.0, 0.0, 1.0e6,
        "Sim time at which SIM_THR_FAIL takes effect"),
    SIM_THR_CURVE => ("SIM_THR_CURVE", Int32, "", 0.0, 0.0, 1.0,
        "Thrust curve outside the deadband: 0 linear from zero to full (UVIC-I), 1 quadratic o|o| of the output o = (pwm-1500)/400 (ArduSub SIM_Submarine)"),
    // --- environment ------------------------------------------------------------------------------
    SIM_BUOY => ("SIM_BUOY", Real32, "N", -2.0, -200.0, 200.0,
        "Net weight minus buoyancy, + down; negative = positively buoyant (rises at neutral thrust)"),
    SIM_BUOY_STEP => ("SIM_BUOY_STEP", Real32, "N", 0.0, -200.0, 200.0,
        "Buoyancy step added to SIM_BUOY from SIM_BUOY_STEP_T on (+ down, e.g. a payload picked up)"),
    SIM_BUOY_STEP_T => ("SIM_BUOY_STEP_T", Real32, "s", 0.0, 0.0, 1.0e6,
        "Sim time of the buoyancy step"),
    SIM_DIST_SIGMA => ("SIM_DIST_SIGMA", Real32, "N", 0.5, 0.0, 100.0,
        "Stationary standard deviation of the slow random disturbance force (Ornstein-Uhlenbeck, seeded)"),
    SIM_DIST_TAU => ("SIM_DIST_TAU", Real32, "s", 10.0, 0.1, 1000.0,
        "Correlation time of the disturbance force"),
    // --- depth sensor -----------------------------------------------------------------------------
    SIM_DEPTH_NOISE => ("SIM_DEPTH_NOISE", Real32, "m", 0.003, 0.0, 1.0,
        "Depth sensor white noise sigma (the paper's sensor accuracy)"),
    SIM_DEPTH_QUANT => ("SIM_DEPTH_QUANT", Real32, "m", 0.001, 0.0, 0.1,
        "Depth sensor quantisation step (0 = none)"),
    SIM_DEPTH_DELAY => ("SIM_DEPTH_DELAY", Real32, "s", 0.1, 0.0, 1.0,
        "Depth sensor measurement delay (sampled at 100 Hz, so rounded to 10 ms)"),
    SIM_OFS_GPI => ("SIM_OFS_GPI", Real32, "m", -0.02, -1.0, 1.0,
        "Constant depth offset (+ deeper) of the EKF sources GLOBAL_POSITION_INT and LOCAL_POSITION_NED (before SIM_OFS_RND)"),
    SIM_OFS_VFR => ("SIM_OFS_VFR", Real32, "m", 0.03, -1.0, 1.0,
        "Constant depth offset (+ deeper) of VFR_HUD.alt; SCALED_PRESSURE2 has none"),
    SIM_OFS_RND => ("SIM_OFS_RND", Real32, "m", 0.0, 0.0, 1.0,
        "Random datum offsets, uniform in +-SIM_OFS_RND and seeded: LOCAL_POSITION_NED (the ALT_HOLD frame) moves at each boot, GLOBAL_POSITION_INT.relative_alt also at each arming (home), as on ArduSub"),
    SIM_RHO => ("SIM_RHO", Real32, "kg/m3", 997.0, 900.0, 1100.0,
        "Water density for SCALED_PRESSURE2 (997 fresh water, as ArduSub's default)"),
    SIM_P_SURF => ("SIM_P_SURF", Real32, "Pa", 101325.0, 80000.0, 110000.0,
        "Air pressure at the surface for SCALED_PRESSURE2"),
    // --- ALT_HOLD baseline controller -------------------------------------------------------------
    SIM_AH_POS_P => ("SIM_AH_POS_P", Real32, "1/s", 1.0, 0.0, 20.0,
        "ALT_HOLD: depth error to velocity target gain (ArduSub PSC_POSZ_P)"),
    SIM_AH_VEL_P => ("SIM_AH_VEL_P", Real32, "s/m", 5.0, 0.0, 100.0,
        "ALT_HOLD: velocity error to normalised thrust gain"),
    SIM_AH_VEL_I => ("SIM_AH_VEL_I", Real32, "1/m", 2.0, 0.0, 100.0,
        "ALT_HOLD: integral gain on velocity error (normalised thrust per metre)"),
    SIM_AH_VEL_IMAX => ("SIM_AH_VEL_IMAX", Real32, "", 0.5, 0.0, 1.0,
        "ALT_HOLD: integrator limit (normalised thrust)"),
    SIM_AH_SPD_BW => ("SIM_AH_SPD_BW", Real32, "rad/s", 0.0, 0.0, 300.0,
        "ALT_HOLD: 0 = the velocity loop reads the EKF's speed (IMU-aided: the sensor's delay, none of its noise); > 0 = the speed a second-order observer of this bandwidth estimates from the noisy depth samples alone, as a controller without an IMU has it"),
    SIM_ARM_WAIT => ("SIM_ARM_WAIT", Real32, "s", 0.0, 0.0, 600.0,
        "Arming is refused (COMMAND_ACK FAILED, STATUSTEXT \"Arm: ...\") until this sim time, as ArduSub does for seconds after boot"),
    // --- faults -----------------------------------------------------------------------------------
    SIM_DROP_T => ("SIM_DROP_T", Real32, "s", 0.0, 0.0, 1.0e6,
        "Telemetry dropout start: no frames leave the vehicle in [T, T+LEN)"),
    SIM_DROP_LEN => ("SIM_DROP_LEN", Real32, "s", 0.0, 0.0, 1.0e6,
        "Telemetry dropout length (0 = off)"),
    SIM_FRZ_T => ("SIM_FRZ_T", Real32, "s", 0.0, 0.0, 1.0e6,
        "Frozen depth reading start: the sensor repeats its last value in [T, T+LEN)"),
    SIM_FRZ_LEN => ("SIM_FRZ_LEN", Real32, "s", 0.0, 0.0, 1.0e6,
        "Frozen depth reading length (0 = off)"),
    SIM_SPIKE_RATE => ("SIM_SPIKE_RATE", Real32, "1/s", 0.0, 0.0, 100.0,
        "Mean rate of single-sample depth spikes (Poisson, seeded; 0 = off)"),
    SIM_SPIKE_M => ("SIM_SPIKE_M", Real32, "m", 0.5, 0.0, 100.0,
        "Depth spike magnitude (random sign)"),
    SIM_NAN_T => ("SIM_NAN_T", Real32, "s", -1.0, -1.0, 1.0e6,
        "Sim time of one NaN depth sample (float fields NaN, GLOBAL_POSITION_INT skipped; <0 = off)"),
    SIM_LINK_T => ("SIM_LINK_T", Real32, "s", 0.0, 0.0, 1.0e6,
        "Link closed in [T, T+LEN): nothing in or out, the binary closes its socket; reopened after"),
    SIM_LINK_LEN => ("SIM_LINK_LEN", Real32, "s", 0.0, 0.0, 1.0e6,
        "Link-closed window length (0 = off)"),
}

/// Every parameter of the simulator, in MAVLink index order.
pub fn param_table() -> &'static [ParamSpec] {
    PARAM_TABLE
}

/// Number of parameters.
pub const PARAM_COUNT: usize = ParamId::SIM_LINK_LEN as usize + 1;

/// Current parameter values, indexed like [`param_table`].
#[derive(Debug, Clone, PartialEq)]
pub struct Params {
    values: [f64; PARAM_COUNT],
}

impl Default for Params {
    fn default() -> Self {
        let mut values = [0.0; PARAM_COUNT];
        for (v, spec) in values.iter_mut().zip(PARAM_TABLE) {
            *v = spec.default;
        }
        Self { values }
    }
}

impl Params {
    /// Value of a parameter.
    #[inline]
    pub fn get(&self, id: ParamId) -> f64 {
        self.values[id as usize]
    }

    /// Value by table index.
    pub fn get_index(&self, index: usize) -> Option<f64> {
        self.values.get(index).copied()
    }

    /// Table index of a parameter name.
    pub fn index_of(name: &str) -> Option<usize> {
        PARAM_TABLE.iter().position(|p| p.name == name)
    }

    /// Value by name.
    pub fn get_by_name(&self, name: &str) -> Option<f64> {
        Self::index_of(name).map(|i| self.values[i])
    }

    /// Sets a parameter by name after validation; on error nothing changes. Integer parameters are
    /// rounded to the nearest integer. Returns the table index.
    pub fn set_by_name(&mut self, name: &str, value: f64) -> Result<usize, ParamError> {
        let index = Self::index_of(name).ok_or_else(|| ParamError::Unknown(name.to_string()))?;
        self.set_index(index, value)?;
        Ok(index)
    }

    /// Sets a parameter by index after validation; on error nothing changes.
    pub fn set_index(&mut self, index: usize, value: f64) -> Result<(), ParamError> {
        let spec = PARAM_TABLE
            .get(index)
            .ok_or_else(|| ParamError::Unknown(format!("#{index}")))?;
        if !value.is_finite() {
            return Err(ParamError::NotFinite { name: spec.name });
        }
        let value = match spec.kind {
            ParamKind::Int32 => value.round(),
            ParamKind::Real32 => value,
        };
        if value < spec.min || value > spec.max {
            return Err(ParamError::OutOfRange {
                name: spec.name,
                value,
                min: spec.min,
                max: spec.max,
            });
        }
        self.values[index] = value;
        Ok(())
    }

    /// Sets a parameter by id (validated like [`Params::set_by_name`]).
    pub fn set(&mut self, id: ParamId, value: f64) -> Result<(), ParamError> {
        self.set_index(id as usize, value)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn table_is_consistent() {
        assert_eq!(PARAM_TABLE.len(), PARAM_COUNT);
        for spec in PARAM_TABLE {
            assert!(spec.name.len() <= 16, "{} too long", spec.name);
            assert!(
                spec.min <= spec.default && spec.default <= spec.max,
                "{}",
                spec.name
            );
            assert!(!spec.description.is_empty());
        }
        for (i, a) in PARAM_TABLE.iter().enumerate() {
            for b in &PARAM_TABLE[i + 1..] {
                assert_ne!(a.name, b.name);
            }
        }
        assert_eq!(
            PARAM_TABLE[ParamId::SIM_THR_TAU as usize].name,
            "SIM_THR_TAU"
        );
    }

    #[test]
    fn refuses_bad_values_and_keeps_old() {
        let mut p = Params::default();
        assert!(p.set_by_name("JS_GAIN", f64::NAN).is_err());
        assert!(p.set_by_name("JS_GAIN", 7.0).is_err());
        assert!(p.set_by_name("NOPE", 1.0).is_err());
        assert_eq!(p.get(ParamId::JS_GAIN), 0.5);
        p.set_by_name("MAV_GCS_SYSID", 200.4).unwrap();
        assert_eq!(p.get(ParamId::MAV_GCS_SYSID), 200.0);
    }
}
