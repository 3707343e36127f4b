//! The one parameter table, and the store that validates, versions and persists its values.
//!
//! Every parameter is declared exactly once, in [`table`]: name (<= 16 chars), MAVLink type (REAL32
//! or INT32), default, range, units, group and description. Everything else is generated from that
//! declaration:
//! - [`ParamId`], a compile-time checked handle (`ParamId::MPC_P`), and [`TABLE`], the definitions
//!   in MAVLink index order (index = position, fixed for the life of the process);
//! - [`Params`], the typed snapshot the control loop reads (`params.mpc_p: usize`), so hot code
//!   never looks names up;
//! - the MAVLink parameter service ([`service`]), the TOML config schema and `--param NAME=VALUE`
//!   ([`file`]), the state file ([`file`]) and docs/parameters.md ([`markdown_table`]).
//!
//! Values live in a [`ParamStore`]. Every write is validated (finite, in range, integral for INT32,
//! cross-parameter rules such as `MPC_M <= MPC_P`); a refused write leaves the old value. REAL32
//! values are stored rounded to `f32`, so what the control loop uses is exactly what a ground
//! station reads back.
//!
//! Precedence at start-up (lowest first): defaults < `--config` file < state file < `--param`.
//! As on ArduPilot, values set from a ground station persist across restarts (state file) and win
//! over the config file; `--param` wins over everything for this run only and is not persisted.

pub mod file;
pub mod service;
mod table;

use std::fmt;

use thiserror::Error;

pub use table::{
    DepthSource, EstimatorKind, FromParamValue, GcsFailsafeAction, ParamId, Params, PredictionKind,
    PARAM_COUNT, TABLE,
};

/// Longest prediction horizon in control periods (the range of MPC_P).
pub const MAX_PREDICTION_STEPS: usize = 400;

impl Params {
    /// The prediction horizon p in control periods: MPC_HORIZON seconds at MPC_TC when set (so a
    /// faster rate does not shrink the horizon in time), else MPC_P; never below MPC_M.
    pub fn prediction_steps(&self) -> usize {
        let p = if self.mpc_horizon > 0.0 {
            (self.mpc_horizon / self.mpc_tc).round() as usize
        } else {
            self.mpc_p
        };
        p.clamp(self.mpc_m.max(1), MAX_PREDICTION_STEPS)
    }

    /// The control horizon m, never beyond the prediction horizon.
    pub fn control_steps(&self) -> usize {
        self.mpc_m.min(self.prediction_steps())
    }
}

/// How a parameter travels in MAVLink (`MAV_PARAM_TYPE`); integers use C-cast encoding.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ParamKind {
    /// `MAV_PARAM_TYPE_REAL32`.
    Real32,
    /// `MAV_PARAM_TYPE_INT32`, carried as a float value holding the integer (C-cast).
    Int32,
}

impl ParamKind {
    /// Short name for tables and messages.
    pub fn label(self) -> &'static str {
        match self {
            ParamKind::Real32 => "REAL32",
            ParamKind::Int32 => "INT32",
        }
    }
}

/// Functional group of a parameter, shown in the parameter reference.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Group {
    /// MPC horizons, period, weights, limits.
    Mpc,
    /// Heave model used by the MPC (and the Kalman estimator).
    Model,
    /// Reference generation: look-ahead, preview, vertical speed.
    Reference,
    /// Depth/heave-speed estimator.
    Estimator,
    /// Thrust map from u [N] to MANUAL_CONTROL.z.
    Thrust,
    /// Depth telemetry source and its conversion.
    Depth,
    /// Safety envelope and failsafes.
    Failsafe,
    /// Pilot joystick handling.
    Pilot,
    /// MAVLink identities.
    System,
    /// Telemetry to the ground station.
    Telemetry,
}

impl Group {
    /// Lower-case label, for the parameter reference.
    pub fn label(self) -> &'static str {
        match self {
            Group::Mpc => "mpc",
            Group::Model => "model",
            Group::Reference => "reference",
            Group::Estimator => "estimator",
            Group::Thrust => "thrust",
            Group::Depth => "depth",
            Group::Failsafe => "failsafe",
            Group::Pilot => "pilot",
            Group::System => "system",
            Group::Telemetry => "telemetry",
        }
    }
}

/// The declaration of one parameter.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ParamDef {
    /// MAVLink `param_id`, at most 16 ASCII characters.
    pub name: &'static str,
    /// Wire type.
    pub kind: ParamKind,
    /// Default value.
    pub default: f64,
    /// Smallest accepted value (inclusive).
    pub min: f64,
    /// Largest accepted value (inclusive).
    pub max: f64,
    /// Units ("" for dimensionless, enumerations and flags).
    pub units: &'static str,
    /// Change-counter group.
    pub group: Group,
    /// A change requires the depth controller to be rebuilt (model, horizons, estimator); the
    /// controller takes every other change in place (`DepthController::retune`).
    pub rebuild: bool,
    /// One-line description (docs/parameters.md, `--help`, error messages).
    pub description: &'static str,
}

impl ParamDef {
    /// Format a value of this parameter the way it is shown to users (integers without a point,
    /// REAL32 as the shortest text that reads back to the same `f32`).
    pub fn format_value(&self, value: f64) -> String {
        match self.kind {
            ParamKind::Int32 => format!("{}", value as i64),
            ParamKind::Real32 => format!("{}", value as f32),
        }
    }
}

/// Why a parameter write was refused. The store is unchanged after any of these.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum ParamError {
    /// No parameter of that name.
    #[error("unknown parameter {name}{}", suggestion_suffix(*.suggestion))]
    Unknown {
        /// The name given.
        name: String,
        /// A parameter with a similar name, if any.
        suggestion: Option<&'static str>,
    },
    /// NaN or infinite.
    #[error("{name} = {value}: not a finite number")]
    NotFinite {
        /// Parameter.
        name: &'static str,
        /// Value given.
        value: f64,
    },
    /// An INT32 parameter given a fractional value.
    #[error("{name} = {}: must be an integer", shortest(*.value))]
    NotInteger {
        /// Parameter.
        name: &'static str,
        /// Value given.
        value: f64,
    },
    /// Outside `min..=max`.
    #[error("{name} = {}: out of range {min}..{max}{}", shortest(*.value), units_suffix(.units))]
    OutOfRange {
        /// Parameter.
        name: &'static str,
        /// Value given.
        value: f64,
        /// Smallest accepted value.
        min: f64,
        /// Largest accepted value.
        max: f64,
        /// Units of the range.
        units: &'static str,
    },
    /// Valid alone, but breaks a rule between parameters (e.g. `MPC_M <= MPC_P`).
    #[error("{name} = {}: {rule}", shortest(*.value))]
    Inconsistent {
        /// Parameter being written.
        name: &'static str,
        /// Value given.
        value: f64,
        /// The rule, in words.
        rule: &'static str,
    },
}

/// A value as its sender wrote it: a MAVLink REAL32 (0.6 arrives as 0.6000000238418579) is
/// shown as the shortest decimal that gives the same f32.
fn shortest(value: f64) -> String {
    let single = value as f32;
    if f64::from(single) == value {
        single.to_string()
    } else {
        value.to_string()
    }
}

fn suggestion_suffix(s: Option<&'static str>) -> String {
    s.map(|s| format!(" (did you mean {s}?)"))
        .unwrap_or_default()
}

fn units_suffix(units: &str) -> String {
    if units.is_empty() {
        String::new()
    } else {
        format!(" {units}")
    }
}

impl ParamError {
    /// A short form (<= 50 bytes where the name allows) for a STATUSTEXT.
    pub fn short(&self) -> String {
        let s = match self {
            ParamError::Unknown { name, .. } => format!("Unknown param {name}"),
            ParamError::NotFinite { name, .. } => format!("{name}: not a finite number"),
            ParamError::NotInteger { name, value } => format!("{name}: {value} not an integer"),
            ParamError::OutOfRange {
                name,
                value,
                min,
                max,
                ..
            } => format!("{name}: {} out of {min}..{max}", *value as f32),
            ParamError::Inconsistent { name, rule, .. } => format!("{name}: {rule}"),
        };
        truncate_utf8(s, 50)
    }
}

fn truncate_utf8(mut s: String, max: usize) -> String {
    if s.len() > max {
        let mut cut = max;
        while !s.is_char_boundary(cut) {
            cut -= 1;
        }
        s.truncate(cut);
    }
    s
}

/// Where the current value of a parameter came from (for start-up logs).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Source {
    /// The table default.
    Default,
    /// The `--config` TOML file.
    Config,
    /// The persisted state file (an earlier ground-station write).
    State,
    /// `--param NAME=VALUE`.
    CommandLine,
    /// A ground station (PARAM_SET) in this run.
    Gcs,
    /// Code (tests, tools).
    Api,
}

impl fmt::Display for Source {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Source::Default => "default",
            Source::Config => "config file",
            Source::State => "state file",
            Source::CommandLine => "--param",
            Source::Gcs => "ground station",
            Source::Api => "api",
        })
    }
}

/// A rule between two parameters: `lower <= upper` (or `<` when `strict`).
struct PairRule {
    lower: ParamId,
    upper: ParamId,
    strict: bool,
    text: &'static str,
}

const RULES: &[PairRule] = &[
    PairRule {
        lower: ParamId::MPC_M,
        upper: ParamId::MPC_P,
        strict: false,
        text: "needs MPC_M <= MPC_P",
    },
    PairRule {
        lower: ParamId::MPC_E1,
        upper: ParamId::MPC_E2,
        strict: true,
        text: "needs MPC_E1 < MPC_E2",
    },
    // The augmented model holds the Kalman filter's disturbance estimate over the horizon.
    PairRule {
        lower: ParamId::MPC_MODEL,
        upper: ParamId::EST_MODE,
        strict: false,
        text: "MPC_MODEL 1 needs EST_MODE 1 (Kalman)",
    },
];

/// The first rule `values` breaks, as (lower, upper, text).
fn broken_rule(values: &[f64; PARAM_COUNT]) -> Option<(ParamId, ParamId, &'static str)> {
    RULES.iter().find_map(|r| {
        let (a, b) = (values[r.lower.index()], values[r.upper.index()]);
        let ok = if r.strict { a < b } else { a <= b };
        (!ok).then_some((r.lower, r.upper, r.text))
    })
}

/// Validate one value for one parameter, returning the value as it will be stored (REAL32 rounded
/// to `f32`). Does not check cross-parameter rules.
pub fn validate(id: ParamId, value: f64) -> Result<f64, ParamError> {
    let def = id.def();
    if !value.is_finite() {
        return Err(ParamError::NotFinite {
            name: def.name,
            value,
        });
    }
    let stored = match def.kind {
        ParamKind::Int32 => {
            if value.fract() != 0.0 {
                return Err(ParamError::NotInteger {
                    name: def.name,
                    value,
                });
            }
            value
        }
        // What the wire carries and what a GCS reads back.
        ParamKind::Real32 => f64::from(value as f32),
    };
    // Compare in the stored precision so the declared limits themselves are always accepted.
    let (min, max) = match def.kind {
        ParamKind::Int32 => (def.min, def.max),
        ParamKind::Real32 => (f64::from(def.min as f32), f64::from(def.max as f32)),
    };
    // An f64 beyond f32's range rounds to infinity and fails here too.
    if !(min..=max).contains(&stored) {
        return Err(ParamError::OutOfRange {
            name: def.name,
            value,
            min: def.min,
            max: def.max,
            units: def.units,
        });
    }
    Ok(stored)
}

/// Find a parameter by its exact (case-sensitive) name.
pub fn find(name: &str) -> Option<ParamId> {
    TABLE
        .iter()
        .position(|d| d.name == name)
        .and_then(ParamId::from_index)
}

/// A parameter whose name matches `name` ignoring case, `-`/`_` and `.`, for "did you mean".
pub fn suggest(name: &str) -> Option<&'static str> {
    let norm = |s: &str| {
        s.chars()
            .filter(|c| c.is_ascii_alphanumeric())
            .map(|c| c.to_ascii_uppercase())
            .collect::<String>()
    };
    let wanted = norm(name);
    if wanted.is_empty() {
        return None;
    }
    TABLE.iter().map(|d| d.name).find(|n| norm(n) == wanted)
}

fn unknown(name: &str) -> ParamError {
    ParamError::Unknown {
        name: name.to_string(),
        suggestion: suggest(name),
    }
}

/// Typed parameter values with validation, change counters and the persisted subset.
#[derive(Debug, Clone)]
pub struct ParamStore {
    values: [f64; PARAM_COUNT],
    sources: [Source; PARAM_COUNT],
    /// Values that go to the state file: loaded from it, or written by a ground station.
    stored: [Option<f64>; PARAM_COUNT],
    rebuild_generation: u64,
    revision: u64,
    stored_revision: u64,
}

impl Default for ParamStore {
    fn default() -> Self {
        Self::new()
    }
}

impl ParamStore {
    /// All parameters at their defaults.
    pub fn new() -> Self {
        let mut values = [0.0; PARAM_COUNT];
        for (v, d) in values.iter_mut().zip(TABLE.iter()) {
            // Stored in wire precision, like every later write.
            *v = match d.kind {
                ParamKind::Int32 => d.default,
                ParamKind::Real32 => f64::from(d.default as f32),
            };
        }
        Self {
            values,
            sources: [Source::Default; PARAM_COUNT],
            stored: [None; PARAM_COUNT],
            rebuild_generation: 0,
            revision: 0,
            stored_revision: 0,
        }
    }

    /// Current value by name.
    pub fn get(&self, name: &str) -> Option<f64> {
        find(name).map(|id| self.value(id))
    }

    /// Current value.
    pub fn value(&self, id: ParamId) -> f64 {
        self.values[id.index()]
    }

    /// Where the current value came from.
    pub fn source(&self, id: ParamId) -> Source {
        self.sources[id.index()]
    }

    /// Set by name (source [`Source::Api`]); returns the value as stored.
    pub fn set(&mut self, name: &str, value: f64) -> Result<f64, ParamError> {
        let id = find(name).ok_or_else(|| unknown(name))?;
        self.set_id(id, value, Source::Api)
    }

    /// Set one parameter. On error nothing changes. A [`Source::Gcs`] or [`Source::State`] write is
    /// also recorded for the state file.
    pub fn set_id(&mut self, id: ParamId, value: f64, source: Source) -> Result<f64, ParamError> {
        let stored = validate(id, value)?;
        let mut candidate = self.values;
        candidate[id.index()] = stored;
        if let Some((_, _, rule)) = broken_rule(&candidate) {
            return Err(ParamError::Inconsistent {
                name: id.name(),
                value,
                rule,
            });
        }
        self.commit(id, stored, source);
        Ok(stored)
    }

    /// Apply several values atomically: either all are valid together (each alone and the
    /// cross-parameter rules on the result) and all are applied, or none is.
    pub fn apply_batch(
        &mut self,
        entries: &[(ParamId, f64)],
        source: Source,
    ) -> Result<(), ParamError> {
        let mut candidate = self.values;
        for &(id, v) in entries {
            candidate[id.index()] = validate(id, v)?;
        }
        if let Some((lower, upper, rule)) = broken_rule(&candidate) {
            // Name the parameter the batch touched, so the message points at the user's line.
            let id = entries
                .iter()
                .rev()
                .map(|e| e.0)
                .find(|&i| i == upper || i == lower)
                .unwrap_or(lower);
            return Err(ParamError::Inconsistent {
                name: id.name(),
                value: candidate[id.index()],
                rule,
            });
        }
        for &(id, _) in entries {
            self.commit(id, candidate[id.index()], source);
        }
        Ok(())
    }

    fn commit(&mut self, id: ParamId, stored: f64, source: Source) {
        let i = id.index();
        if matches!(source, Source::Gcs | Source::State) {
            if self.stored[i].map(f64::to_bits) != Some(stored.to_bits()) {
                self.stored_revision += 1;
            }
            self.stored[i] = Some(stored);
        }
        self.sources[i] = source;
        // Bit-identical rewrites do not count as changes (no needless MPC rebuild).
        if self.values[i].to_bits() != stored.to_bits() {
            self.values[i] = stored;
            let def = id.def();
            if def.rebuild {
                self.rebuild_generation += 1;
            }
            self.revision += 1;
        }
    }

    /// The typed snapshot for the control loop (a plain copy; no allocation).
    pub fn snapshot(&self) -> Params {
        Params::from_values(&self.values)
    }

    /// Number of changes to parameters flagged `rebuild` (model, horizons, period, estimator).
    pub fn rebuild_generation(&self) -> u64 {
        self.rebuild_generation
    }

    /// Number of value changes of any parameter.
    pub fn revision(&self) -> u64 {
        self.revision
    }

    /// Number of changes to the persisted entries (a ground-station write of a value equal to the
    /// current one still counts when it was not persisted yet); save the state file when it moves.
    pub fn stored_revision(&self) -> u64 {
        self.stored_revision
    }

    /// The entries the state file holds, in table order.
    pub fn stored_entries(&self) -> impl Iterator<Item = (ParamId, f64)> + '_ {
        self.stored
            .iter()
            .enumerate()
            .filter_map(|(i, v)| Some((ParamId::from_index(i)?, (*v)?)))
    }

    /// Forget all persisted values (the next save writes an empty state). Current values stay.
    pub fn clear_stored(&mut self) {
        self.stored = [None; PARAM_COUNT];
        self.stored_revision += 1;
    }
}

impl Default for Params {
    /// Every parameter at its default (as stored, REAL32 in `f32` precision).
    fn default() -> Self {
        ParamStore::new().snapshot()
    }
}

/// The parameter table of docs/parameters.md, generated from [`TABLE`].
pub fn markdown_table() -> String {
    let mut s = String::from(
        "| Name | Group | Type | Default | Range | Units | Description |\n|---|---|---|---|---|---|---|\n",
    );
    for d in TABLE {
        s.push_str(&format!(
            "| `{}` | {} | {} | {} | {} .. {} | {} | {} |\n",
            d.name,
            d.group.label(),
            d.kind.label(),
            d.format_value(d.default),
            d.format_value(d.min),
            d.format_value(d.max),
            d.units,
            d.description.replace('|', "\\|"),
        ));
    }
    s
}
