//! Parameter files and arguments: the persisted state file (atomic writes), the `--config` TOML
//! file and `--param NAME=VALUE`.
//!
//! State file: flat TOML written by depthpilot, one `NAME = value` line per persisted parameter
//! (values set from a ground station), followed by a checksum line. Loading never fails: a
//! missing file is a fresh start; an unreadable, torn or tampered file, an unknown name or a
//! refused value gives a warning and is skipped (defaults/config stay).
//!
//! Config file: TOML; parameters either at the top level or in a `[params]` table, names exact
//! (`MPC_P`). Any other key is an error naming it, unless the caller lists it as its own.

use std::fs;
use std::io;
use std::path::Path;

use thiserror::Error;

use super::{find, suggest, ParamError, ParamId, ParamKind, ParamStore, Source};

const STATE_HEADER: &str = "# depthpilot parameter state: values set from a ground station.\n\
# Written atomically by depthpilot; edit the --config file instead. Delete this file to reset.\n";
const CHECKSUM_PREFIX: &str = "# checksum fnv1a64 ";

pub use crate::durable::write_atomic;

fn fnv1a64(bytes: &[u8]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for &b in bytes {
        h ^= u64::from(b);
        h = h.wrapping_mul(0x0100_0000_01b3);
    }
    h
}

fn toml_number(id: ParamId, value: f64) -> String {
    match id.def().kind {
        ParamKind::Int32 => format!("{}", value as i64),
        // Debug of f32 always has a '.' or an exponent, so TOML reads a float back.
        ParamKind::Real32 => format!("{:?}", value as f32),
    }
}

/// The state file's text for the store's persisted entries.
pub fn state_text(store: &ParamStore) -> String {
    let mut body = String::from(STATE_HEADER);
    for (id, v) in store.stored_entries() {
        body.push_str(&format!("{} = {}\n", id.name(), toml_number(id, v)));
    }
    let sum = fnv1a64(body.as_bytes());
    body.push_str(&format!("{CHECKSUM_PREFIX}{sum:016x}\n"));
    body
}

/// Save the persisted entries atomically.
pub fn save_state(store: &ParamStore, path: &Path) -> io::Result<()> {
    write_atomic(path, state_text(store).as_bytes())
}

/// Parameter assignments, in the order given.
pub type Assignments = Vec<(ParamId, f64)>;

/// Parse state-file text into entries and per-entry warnings; `Err` when the whole file must be
/// ignored (torn, tampered, not TOML).
pub fn parse_state(text: &str) -> Result<(Assignments, Vec<String>), String> {
    let Some(pos) = text.rfind(CHECKSUM_PREFIX) else {
        return Err("no checksum line (torn or not written by depthpilot)".into());
    };
    let (body, tail) = text.split_at(pos);
    let written = tail[CHECKSUM_PREFIX.len()..].trim();
    let actual = format!("{:016x}", fnv1a64(body.as_bytes()));
    if written != actual {
        return Err(format!(
            "checksum mismatch (file says {written}, content is {actual})"
        ));
    }
    let table: toml::Table = toml::from_str(body).map_err(|e| format!("not TOML: {e}"))?;
    let mut entries = Vec::new();
    let mut warnings = Vec::new();
    for (key, value) in &table {
        let Some(id) = find(key) else {
            warnings.push(format!("unknown parameter {key} skipped"));
            continue;
        };
        match toml_value_number(id, value) {
            Ok(v) => entries.push((id, v)),
            Err(e) => warnings.push(format!("{key}: {e}; skipped")),
        }
    }
    Ok((entries, warnings))
}

/// Load the state file into `store` (source [`Source::State`]). Returns the warnings; never fails.
pub fn load_state(store: &mut ParamStore, path: &Path) -> Vec<String> {
    let shown = path.display();
    let text = match fs::read(path) {
        Ok(bytes) => match String::from_utf8(bytes) {
            Ok(t) => t,
            Err(_) => return vec![format!("state file {shown} is not UTF-8; ignored")],
        },
        Err(e) if e.kind() == io::ErrorKind::NotFound => return Vec::new(),
        Err(e) => return vec![format!("state file {shown} unreadable ({e}); ignored")],
    };
    let (entries, mut warnings) = match parse_state(&text) {
        Ok(x) => x,
        Err(why) => return vec![format!("state file {shown} ignored: {why}")],
    };
    warnings
        .iter_mut()
        .for_each(|w| *w = format!("state file {shown}: {w}"));
    // One by one so a single bad value does not drop the others; cross-parameter rules are
    // checked against what is already applied, then retried once for order dependence.
    let mut deferred = Vec::new();
    for (id, v) in entries {
        match store.set_id(id, v, Source::State) {
            Ok(_) => {}
            Err(ParamError::Inconsistent { .. }) => deferred.push((id, v)),
            Err(e) => warnings.push(format!("state file {shown}: {e}; skipped")),
        }
    }
    if !deferred.is_empty() {
        if let Err(e) = store.apply_batch(&deferred, Source::State) {
            warnings.push(format!("state file {shown}: {e}; skipped"));
        }
    }
    warnings
}

fn toml_value_number(id: ParamId, value: &toml::Value) -> Result<f64, String> {
    match value {
        toml::Value::Integer(i) => Ok(*i as f64),
        toml::Value::Float(f) => Ok(*f),
        toml::Value::Boolean(b) if id.def().min == 0.0 && id.def().max == 1.0 => {
            Ok(f64::from(u8::from(*b)))
        }
        other => Err(format!("expected a number, found a {}", other.type_str())),
    }
}

/// Why a config file or `--param` argument was refused; each displays as one line.
#[derive(Debug, Error)]
pub enum ConfigError {
    /// The file could not be read.
    #[error("config {path}: {source}")]
    Io {
        /// File.
        path: String,
        /// Cause.
        source: io::Error,
    },
    /// Not valid TOML.
    #[error("config {path}: {message}")]
    Syntax {
        /// File.
        path: String,
        /// Parser message, first line.
        message: String,
    },
    /// A key that is neither a parameter nor one of the caller's keys.
    #[error("config: unknown key {key}{}", super::suggestion_suffix(*.suggestion))]
    UnknownKey {
        /// The key (`params.X` for keys inside `[params]`).
        key: String,
        /// A parameter with a similar name.
        suggestion: Option<&'static str>,
    },
    /// A parameter given a non-number.
    #[error("config: {key}: expected a number, found {found}")]
    NotANumber {
        /// The key.
        key: String,
        /// What was there.
        found: String,
    },
    /// A parameter given twice (top level and `[params]`).
    #[error("config: {0} given twice")]
    Duplicate(&'static str),
    /// `--param` without `=`.
    #[error("--param {0:?}: expected NAME=VALUE")]
    MissingEquals(String),
    /// `--param` with an unknown name.
    #[error("--param {arg:?}: unknown parameter {name}{}", super::suggestion_suffix(*.suggestion))]
    UnknownParam {
        /// The whole argument.
        arg: String,
        /// The name part.
        name: String,
        /// A similar name.
        suggestion: Option<&'static str>,
    },
    /// `--param` with a value that is not a number.
    #[error("--param {arg:?}: {value:?} is not a number")]
    BadNumber {
        /// The whole argument.
        arg: String,
        /// The value part.
        value: String,
    },
    /// A value refused by the table (range, integer, NaN, cross-parameter rule).
    #[error("{origin}: {source}")]
    Refused {
        /// "config" or "--param".
        origin: &'static str,
        /// Why.
        source: ParamError,
    },
}

/// A parsed config file: the parameter entries and the caller's own top-level keys.
#[derive(Debug, Clone, Default)]
pub struct ConfigFile {
    /// Parameter assignments in file order.
    pub params: Assignments,
    /// Top-level keys listed in `own_keys`, untouched.
    pub rest: toml::Table,
}

/// Parse config text. `own_keys` are top-level keys the caller handles (e.g. `vehicle`, `gcs`);
/// every other key must be a parameter.
pub fn parse_config(text: &str, path: &str, own_keys: &[&str]) -> Result<ConfigFile, ConfigError> {
    let table: toml::Table = toml::from_str(text).map_err(|e| ConfigError::Syntax {
        path: path.to_string(),
        message: e
            .to_string()
            .lines()
            .next()
            .unwrap_or("")
            .trim()
            .to_string(),
    })?;
    let mut out = ConfigFile::default();
    let push = |out: &mut ConfigFile, key: &str, shown: String, value: &toml::Value| {
        let Some(id) = find(key) else {
            return Err(ConfigError::UnknownKey {
                key: shown,
                suggestion: suggest(key),
            });
        };
        if out.params.iter().any(|e| e.0 == id) {
            return Err(ConfigError::Duplicate(id.name()));
        }
        let v = toml_value_number(id, value).map_err(|_| ConfigError::NotANumber {
            key: shown,
            found: value.type_str().to_string(),
        })?;
        out.params.push((id, v));
        Ok(())
    };
    for (key, value) in &table {
        if key == "params" {
            if let toml::Value::Table(inner) = value {
                for (k, v) in inner {
                    push(&mut out, k, format!("params.{k}"), v)?;
                }
                continue;
            }
        }
        if own_keys.contains(&key.as_str()) {
            out.rest.insert(key.clone(), value.clone());
            continue;
        }
        push(&mut out, key, key.clone(), value)?;
    }
    Ok(out)
}

/// Read and parse a config file.
pub fn load_config(path: &Path, own_keys: &[&str]) -> Result<ConfigFile, ConfigError> {
    let shown = path.display().to_string();
    let text = fs::read_to_string(path).map_err(|source| ConfigError::Io {
        path: shown.clone(),
        source,
    })?;
    parse_config(&text, &shown, own_keys)
}

/// Parse one `--param NAME=VALUE` (usable as a clap `value_parser`; range is checked when the
/// assignments are applied, so a cross-parameter rule sees all of them).
pub fn parse_param_arg(arg: &str) -> Result<(ParamId, f64), ConfigError> {
    let Some((name, value)) = arg.split_once('=') else {
        return Err(ConfigError::MissingEquals(arg.to_string()));
    };
    let name = name.trim();
    let value = value.trim();
    let Some(id) = find(name) else {
        return Err(ConfigError::UnknownParam {
            arg: arg.to_string(),
            name: name.to_string(),
            suggestion: suggest(name),
        });
    };
    let v: f64 = value.parse().map_err(|_| ConfigError::BadNumber {
        arg: arg.to_string(),
        value: value.to_string(),
    })?;
    Ok((id, v))
}

/// Build the start-up store: defaults < config < state file < `--param`. Config and `--param`
/// errors are fatal (exit 2); state-file problems are returned as warnings.
pub fn startup_store(
    config: &[(ParamId, f64)],
    state_path: Option<&Path>,
    cli: &[(ParamId, f64)],
) -> Result<(ParamStore, Vec<String>), ConfigError> {
    let mut store = ParamStore::new();
    store
        .apply_batch(config, Source::Config)
        .map_err(|source| ConfigError::Refused {
            origin: "config",
            source,
        })?;
    let warnings = match state_path {
        Some(p) => load_state(&mut store, p),
        None => Vec::new(),
    };
    store
        .apply_batch(cli, Source::CommandLine)
        .map_err(|source| ConfigError::Refused {
            origin: "--param",
            source,
        })?;
    Ok((store, warnings))
}
