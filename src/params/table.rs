//! The declarations. Each parameter appears here once; the order is the MAVLink index order, so
//! append new parameters rather than inserting them where a stored index would shift meaning.

use super::{Group, ParamDef, ParamKind};

/// Conversion from a validated stored value to the snapshot field's type. Values reaching this are
/// finite, in range and integral for INT32, so the casts are exact.
pub trait FromParamValue: Sized {
    /// Convert.
    fn from_param_value(v: f64) -> Self;
}

impl FromParamValue for f64 {
    fn from_param_value(v: f64) -> Self {
        v
    }
}
impl FromParamValue for bool {
    fn from_param_value(v: f64) -> Self {
        v != 0.0
    }
}
impl FromParamValue for usize {
    fn from_param_value(v: f64) -> Self {
        v as usize
    }
}
impl FromParamValue for u8 {
    fn from_param_value(v: f64) -> Self {
        v as u8
    }
}
impl FromParamValue for u16 {
    fn from_param_value(v: f64) -> Self {
        v as u16
    }
}

/// Declares integer-coded enumerations with their parameter values.
macro_rules! param_enum {
    ($(#[$m:meta])* pub enum $name:ident { $($(#[$vm:meta])* $variant:ident = $val:literal,)+ }) => {
        $(#[$m])*
        #[derive(Debug, Clone, Copy, PartialEq, Eq)]
        pub enum $name { $($(#[$vm])* $variant = $val,)+ }
        impl $name {
            /// The parameter value of this variant.
            pub fn value(self) -> i32 { self as i32 }
        }
        impl FromParamValue for $name {
            fn from_param_value(v: f64) -> Self {
                // The table's range admits exactly the listed values; the first is the fallback.
                let all = [$($name::$variant,)+];
                all.iter().copied().find(|x| f64::from(x.value()) == v).unwrap_or(all[0])
            }
        }
    };
}

param_enum! {
    /// `EST_MODE`: how depth and heave speed are estimated.
    pub enum EstimatorKind {
        /// Backward differencing of depth, as in the paper.
        Differencing = 0,
        /// Constant-acceleration Kalman filter.
        Kalman = 1,
    }
}

param_enum! {
    /// `MPC_MODEL`: what the MPC predicts with.
    pub enum PredictionKind {
        /// The paper's integrator-embedded heave model (eq. 5-9): no thruster lag, no dead time.
        Paper = 0,
        /// The heave model with the thruster's first-order lag (`MDL_LAG`), the input dead time
        /// (`MDL_DELAY`) and the estimated disturbance force held over the horizon (offset-free).
        Augmented = 1,
    }
}

param_enum! {
    /// `DEPTH_SOURCE`: which vehicle message carries the depth the loop uses.
    pub enum DepthSource {
        /// GLOBAL_POSITION_INT.relative_alt (mm, negative underwater).
        GlobalPositionInt = 0,
        /// VFR_HUD.alt (m, negative underwater); carries no time_boot_ms.
        VfrHud = 1,
        /// SCALED_PRESSURE2 (external depth sensor, hPa), converted with DEPTH_RHO / DEPTH_P0.
        ScaledPressure2 = 2,
        /// LOCAL_POSITION_NED.z (m, down).
        LocalPositionNed = 3,
    }
}

param_enum! {
    /// `FS_GCS_ENABLE`: the action when the ground station's heartbeat is lost (ArduSub numbering
    /// where it applies).
    pub enum GcsFailsafeAction {
        /// No action.
        Disabled = 0,
        /// STATUSTEXT warning only.
        WarnOnly = 1,
        /// Stop streaming MANUAL_CONTROL so the vehicle's own pilot-input failsafe fires.
        StopStreaming = 2,
        /// Hold the current depth (ALT_HOLD).
        HoldDepth = 3,
        /// Surface (SURFACE).
        Surface = 4,
    }
}

/// Generates [`ParamId`], [`TABLE`], [`PARAM_COUNT`] and [`Params`] from one list.
macro_rules! param_table {
    ($(
        $id:ident => $field:ident : $ty:ty {
            $kind:ident, default $default:expr, range $min:expr, $max:expr,
            units $units:expr, $group:ident, rebuild $rebuild:expr,
            $desc:expr $(,)?
        }
    )+) => {
        /// Compile-time checked parameter handle; `as usize` is the MAVLink `param_index`.
        #[allow(non_camel_case_types)]
        #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
        #[repr(usize)]
        pub enum ParamId { $(#[doc = $desc] $id,)+ }

        /// Number of parameters (MAVLink `param_count`).
        pub const PARAM_COUNT: usize = [$(stringify!($id),)+].len();

        impl ParamId {
            /// All parameters in index order.
            pub const ALL: [ParamId; PARAM_COUNT] = [$(ParamId::$id,)+];
            /// MAVLink `param_index`.
            pub const fn index(self) -> usize { self as usize }
            /// The handle for an index, if in range.
            pub fn from_index(i: usize) -> Option<ParamId> { Self::ALL.get(i).copied() }
            /// The declaration.
            pub fn def(self) -> &'static ParamDef { &TABLE[self as usize] }
            /// The name (`param_id`).
            pub fn name(self) -> &'static str { TABLE[self as usize].name }
        }

        /// Every parameter's declaration, in index order.
        pub static TABLE: [ParamDef; PARAM_COUNT] = [$(
            ParamDef {
                name: stringify!($id),
                kind: ParamKind::$kind,
                default: $default as f64,
                min: $min as f64,
                max: $max as f64,
                units: $units,
                group: Group::$group,
                rebuild: $rebuild,
                description: $desc,
            },
        )+];

        /// Typed snapshot of every parameter, for code that must not look names up.
        #[derive(Debug, Clone, Copy, PartialEq)]
        pub struct Params { $(#[doc = $desc] pub $field: $ty,)+ }

        impl Params {
            pub(super) fn from_values(v: &[f64; PARAM_COUNT]) -> Self {
                Params { $($field: <$ty as FromParamValue>::from_param_value(v[ParamId::$id as usize]),)+ }
            }
        }
    };
}

param_table! {
    // --- MPC (paper section 2-3) ---
    MPC_P => mpc_p: usize { Int32, default 80, range 2, 400, units "steps", Mpc, rebuild true,
        "Prediction horizon p, in control periods (paper: 80)." }
    MPC_M => mpc_m: usize { Int32, default 20, range 1, 20, units "steps", Mpc, rebuild true,
        "Control horizon m = number of QP variables (paper: 8; the default 20 was chosen by `experiment fair`); must be <= MPC_P." }
    MPC_TC => mpc_tc: f64 { Real32, default 0.02, range 0.02, 2.0, units "s", Mpc, rebuild true,
        "Control period Tc; a step runs when vehicle time has advanced by Tc (paper: 1/6 s; the default 20 ms, one step per depth sample at DEPTH_RATE 50, was chosen by `experiment fair`)." }
    MPC_ALPHA_MODE => mpc_alpha_scheduled: bool { Int32, default 0, range 0, 1, units "", Mpc, rebuild false,
        "Control-increment weight: 0 fixed (MPC_ALPHA, the default), 1 scheduled on the depth error (paper eq. 11)." }
    MPC_ALPHA => mpc_alpha: f64 { Real32, default 0.05, range 0.0, 100.0, units "", Mpc, rebuild false,
        "Weight alpha (Gu = alpha I): the fixed value in mode 0, the small-error value in mode 1 (paper: 1)." }
    MPC_E1 => mpc_e1: f64 { Real32, default 0.05, range 0.001, 10.0, units "m", Mpc, rebuild false,
        "Depth error at or below which the scheduled weight is MPC_ALPHA; must be < MPC_E2." }
    MPC_E2 => mpc_e2: f64 { Real32, default 0.5, range 0.002, 20.0, units "m", Mpc, rebuild false,
        "Depth error at or above which the scheduled weight is 0 (fastest response)." }
    MPC_U_MAX => mpc_u_max: f64 { Real32, default 32.0, range 1.0, 500.0, units "N", Mpc, rebuild false,
        "Net vertical thrust limit |u| <= U_MAX inside the optimisation (bundled sim: ~32 N at pilot gain 0.5)." }
    MPC_DU_MAX => mpc_du_max: f64 { Real32, default 2.5, range 0.1, 500.0, units "N/step", Mpc, rebuild false,
        "Thrust change limit |du| per control period inside the optimisation (default: 80 N/s at the default MPC_TC)." }
    MPC_ENVELOPE => mpc_envelope: bool { Int32, default 1, range 0, 1, units "", Mpc, rebuild false,
        "1: predicted depth constrained to 0..DP_MAX_DEPTH over the horizon (MPC_MODEL 1 keeps a margin for a push of half the thrust limit: 1.6 cm at the defaults); 0: thrust limits only." }
    MPC_QP_ITER => mpc_qp_iter: usize { Int32, default 0, range 0, 1000, units "", Mpc, rebuild false,
        "Iteration bound of the QP solver; a solve that hits it is logged and falls back safely. 0: 4 x (variables + constraint rows), at least 50." }
    // --- Heave model (paper eq. 1-4; UVIC-I values) ---
    MDL_MZ => mdl_mz: f64 { Real32, default 135.0727, range 1.0, 10000.0, units "kg", Model, rebuild true,
        "Heave mass m_z including added mass." }
    MDL_F => mdl_f: f64 { Real32, default 214.9528, range 0.1, 10000.0, units "N s/m", Model, rebuild true,
        "Linear heave damping f." }
    MDL_FQ => mdl_fq: f64 { Real32, default 41.8985, range 0.0, 10000.0, units "N s^2/m^2", Model, rebuild true,
        "Quadratic damping correction f_q (damping = f - f_q |v|); not in the linear MPC model." }
    // --- Reference (paper section 4) ---
    REF_LOOKAHEAD_N => ref_lookahead_n: usize { Int32, default 0, range 0, 200, units "steps", Reference, rebuild false,
        "Look-ahead N: the MPC is given z_d(t + N Tc). 0 = conventional setpoint; the paper's improved MPC uses 30." }
    REF_PREVIEW => ref_preview: bool { Int32, default 1, range 0, 1, units "", Reference, rebuild false,
        "1 (default): full preview, r_i = z_d(t + (i + N) Tc) over the horizon; 0: one point held over the horizon (the paper)." }
    REF_VSPEED => ref_vspeed: f64 { Real32, default 0.0, range 0.0, 2.0, units "m/s", Reference, rebuild false,
        "Default vertical speed of mission legs and depth changes; 0 = step to the new depth." }
    REF_N_ADAPT => ref_n_adapt: bool { Int32, default 0, range 0, 1, units "", Reference, rebuild true,
        "1: adapt the look-ahead online from the tracking error, starting at REF_LOOKAHEAD_N." }
    // --- Estimator ---
    EST_MODE => est_mode: EstimatorKind { Int32, default 1, range 0, 1, units "", Estimator, rebuild true,
        "Heave-speed estimator: 0 differencing (the paper), 1 Kalman filter on depth, speed and disturbance (default)." }
    EST_ACC_NOISE => est_acc_noise: f64 { Real32, default 0.05, range 0.0001, 100.0, units "m/s^2", Estimator, rebuild true,
        "Kalman process noise: standard deviation of unmodelled heave acceleration." }
    EST_DEPTH_NOISE => est_depth_noise: f64 { Real32, default 0.003, range 0.0001, 10.0, units "m", Estimator, rebuild true,
        "Kalman measurement noise: standard deviation of the depth reading." }
    // --- Thrust map: u [N] -> MANUAL_CONTROL.z ---
    THR_GAIN => thr_gain: f64 { Real32, default 0.5, range 0.1, 1.0, units "", Thrust, rebuild false,
        "Pilot gain of the vehicle, used until it publishes NAMED_VALUE_FLOAT PilotGain (ArduSub default 0.5)." }
    THR_FMAX => thr_fmax: f64 { Real32, default 80.0, range 1.0, 2000.0, units "N", Thrust, rebuild false,
        "Net vertical force at normalised thrust 1: force = THR_FMAX * gain * (z - 500) / 500, up for z > 500." }
    THR_DEADBAND => thr_deadband: f64 { Real32, default 0.06, range 0.0, 0.5, units "", Thrust, rebuild false,
        "Thruster deadband as normalised thrust (SITL: 438 < z < 562 at gain 0.5); compensated by the map." }
    // --- Depth telemetry ---
    DEPTH_SOURCE => depth_source: DepthSource { Int32, default 0, range 0, 3, units "", Depth, rebuild false,
        "Depth message: 0 GLOBAL_POSITION_INT, 1 VFR_HUD, 2 SCALED_PRESSURE2, 3 LOCAL_POSITION_NED." }
    DEPTH_RATE => depth_rate: f64 { Real32, default 50.0, range 1.0, 200.0, units "Hz", Depth, rebuild false,
        "Rate requested from the vehicle for the depth message (SET_MESSAGE_INTERVAL)." }
    DEPTH_RHO => depth_rho: f64 { Real32, default 997.0, range 900.0, 1100.0, units "kg/m^3", Depth, rebuild false,
        "Water density for SCALED_PRESSURE2 depth (997 fresh, 1025 sea water)." }
    DEPTH_P0 => depth_p0: f64 { Real32, default 0.0, range 0.0, 2000.0, units "hPa", Depth, rebuild false,
        "Surface pressure for SCALED_PRESSURE2 depth; 0 = the first reading (start at the surface)." }
    // --- Safety envelope and failsafes ---
    DP_MAX_DEPTH => dp_max_depth: f64 { Real32, default 10.0, range 0.5, 1000.0, units "m", Failsafe, rebuild false,
        "Deepest allowed depth: setpoints and missions beyond it are refused, the MPC envelope, and a failsafe that surfaces." }
    FS_GCS_ENABLE => fs_gcs_enable: GcsFailsafeAction { Int32, default 3, range 0, 4, units "", Failsafe, rebuild false,
        "GCS heartbeat lost: 0 off, 1 warn, 2 stop MANUAL_CONTROL (vehicle's pilot failsafe), 3 hold depth, 4 surface." }
    FS_GCS_TIMEOUT => fs_gcs_timeout: f64 { Real32, default 5.0, range 1.0, 120.0, units "s", Failsafe, rebuild false,
        "Time without a GCS HEARTBEAT before the GCS failsafe acts." }
    FS_DEPTH_TIMEOUT => fs_depth_timeout: f64 { Real32, default 1.0, range 0.2, 30.0, units "s", Failsafe, rebuild true,
        "Depth telemetry stale or frozen this long: leave the depth mode, neutral thrust." }
    FS_VEH_TIMEOUT => fs_veh_timeout: f64 { Real32, default 3.0, range 0.5, 60.0, units "s", Failsafe, rebuild false,
        "Time without a vehicle HEARTBEAT before the vehicle link counts as lost (neutral, reconnect)." }
    FS_FORCE_DEV => fs_force_dev: f64 { Real32, default 6.0, range 0.0, 200.0, units "N", Failsafe, rebuild false,
        "Warn when the estimated vertical disturbance force leaves its trim by this much (buoyancy, tether, thruster); 0 off. Needs EST_MODE 1." }
    FS_PILOT_TIMEOUT => fs_pilot_timeout: f64 { Real32, default 1.0, range 0.1, 10.0, units "s", Failsafe, rebuild false,
        "Pilot MANUAL_CONTROL from the GCS older than this: x, y, r and buttons go neutral." }
    // --- Pilot ---
    PILOT_SPEED => pilot_speed: f64 { Real32, default 0.2, range 0.01, 2.0, units "m/s", Pilot, rebuild false,
        "Target-depth rate at full z stick in the depth modes (ArduSub Depth Hold style)." }
    PILOT_Z_DZ => pilot_z_dz: u16 { Int32, default 100, range 0, 400, units "", Pilot, rebuild false,
        "z-stick deadband around 500 (MANUAL_CONTROL units) inside which the target depth does not move." }
    // --- MAVLink identities ---
    SYSID_THISMAV => sysid_thismav: u8 { Int32, default 1, range 1, 255, units "", System, rebuild false,
        "System id depthpilot uses towards the ground station (applies at restart)." }
    SYSID_MYGCS => sysid_mygcs: u8 { Int32, default 255, range 1, 255, units "", System, rebuild false,
        "System id of MANUAL_CONTROL sent to the vehicle (its MAV_GCS_SYSID) and of the GCS we watch." }
    // --- Telemetry ---
    TEL_NVF => tel_nvf: bool { Int32, default 1, range 0, 1, units "", Telemetry, rebuild false,
        "1: NAMED_VALUE_FLOAT DP_ZD, DP_ZREF, DP_Z, DP_VZ, DP_U, DP_ALPHA, DP_N, DP_SOLVE every control step." }
    // --- Prediction model of a real vehicle (appended: indices above stay as they were) ---
    MPC_MODEL => mpc_model: PredictionKind { Int32, default 1, range 0, 1, units "", Mpc, rebuild true,
        "Prediction model: 0 the paper's (no lag), 1 with thruster lag MDL_LAG, dead time MDL_DELAY and the estimated disturbance force (offset-free; needs EST_MODE 1 for the force)." }
    MPC_HORIZON => mpc_horizon: f64 { Real32, default 4.0, range 0.0, 60.0, units "s", Mpc, rebuild true,
        "Prediction horizon in seconds, so a faster MPC_TC keeps it: p = MPC_HORIZON / MPC_TC (at least MPC_M, at most 400); 0 = MPC_P steps." }
    MDL_LAG => mdl_lag: f64 { Real32, default 0.2, range 0.0, 2.0, units "s", Model, rebuild true,
        "Thruster/ESC first-order lag time constant (MPC_MODEL 1; identify measures it); 0 = thrust acts at once." }
    MDL_DELAY => mdl_delay: f64 { Real32, default 0.1, range 0.0, 1.0, units "s", Model, rebuild true,
        "Dead time from command to thrust, incl. sensor delay (MPC_MODEL 1), rounded to control periods." }
    EST_DIST_NOISE => est_dist_noise: f64 { Real32, default 20.0, range 0.0, 1000.0, units "N/s^0.5", Estimator, rebuild true,
        "Kalman disturbance random walk: how fast the estimated disturbance force (buoyancy, tether) may change." }
    // --- Thrust authority ---
    THR_FULL => thr_full: bool { Int32, default 1, range 0, 1, units "", Thrust, rebuild false,
        "1: set the vehicle's JS_THR_GAIN to 1/pilot gain at connect (and when the pilot gain changes) so z spans the full vertical thrust; the old value is restored at exit. 0: leave it." }
    THR_EXPO => thr_expo: f64 { Real32, default 0.0, range 0.0, 1.0, units "", Thrust, rebuild false,
        "Thrust curve above the deadband: 0 linear, 1 quadratic F = THR_FMAX t|t| (ArduSub SITL: THR_EXPO 1, THR_FMAX 103, THR_DEADBAND 0.0625)." }
    REF_STREAM => ref_stream: bool { Int32, default 1, range 0, 1, units "", Reference, rebuild false,
        "1: setpoints streamed along a line (GUIDED/ALT_HOLD, a few Hz) are continued along it for 1 s, so preview sees where the stream goes; 0: each setpoint is a step." }
    MDL_DRAGQ => mdl_dragq: f64 { Real32, default 0.0, range 0.0, 10000.0, units "N s^2/m^2", Model, rebuild true,
        "Quadratic drag c of MPC_MODEL 1: drag force (MDL_F + c|v|) v, integrated in the free response and linearised at the estimated speed (BlueROV2 on ArduSub SITL: ~66); 0 = linear drag only." }
    MDL_SENS_DELAY => mdl_sens_delay: f64 { Real32, default 0.1, range 0.0, 1.0, units "s", Model, rebuild false,
        "Of MDL_DELAY, how late the depth reading itself is (sensor, filter, telemetry; at most MDL_DELAY is used; MPC_MODEL 1): the MPC puts the true depth, not the late reading, on z_d. The bundled simulator's sensor delay is 0.1 s." }
}
