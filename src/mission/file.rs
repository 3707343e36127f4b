//! Mission files: QGroundControl `.plan` (JSON, mission version 2) and `QGC WPL 110` text
//! (MAVProxy / Mission Planner waypoints). Parsing and printing are pure; `load_mission_file` and
//! `save_mission_file` are the thin I/O wrappers (the save is atomic: temp file, fsync, rename).
//!
//! In both formats seq 0 is home: `.plan` keeps it in `plannedHomePosition` ([lat, lon, alt]),
//! WPL as its first line. x/y are written as degrees (global frames) or metres (local frames) and
//! converted back to the int32 MISSION_ITEM_INT fields, exactly as QGC does (no scaling for
//! MAV_FRAME_MISSION). NaN parameters are `null` in JSON and `nan` in WPL.

use std::path::Path;

use serde_json::{json, Value};

use super::item::{cmd, frame, Mission, MissionItem, MissionLimits, MissionRefusal};

/// Why a mission file could not be read or written. Every variant prints as one line.
#[derive(Debug, thiserror::Error)]
pub enum MissionFileError {
    #[error("{path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error("not valid JSON: {0}")]
    Json(String),
    #[error("not a QGC plan: {0}")]
    Plan(String),
    #[error("WPL line {line}: {msg}")]
    Wpl { line: usize, msg: String },
    #[error("unknown mission file format: expected a QGC .plan (JSON) or a 'QGC WPL 110' file")]
    UnknownFormat,
    #[error("mission refused: {0}")]
    Refused(#[from] MissionRefusal),
}

/// Which format to write.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MissionFormat {
    Plan,
    Wpl,
}

impl MissionFormat {
    /// `.plan` for Plan, anything else (`.waypoints`, `.txt`, ...) for WPL.
    pub fn from_path(path: &Path) -> Self {
        match path.extension().and_then(|e| e.to_str()) {
            Some(e) if e.eq_ignore_ascii_case("plan") => Self::Plan,
            _ => Self::Wpl,
        }
    }
}

fn plan_err(msg: impl Into<String>) -> MissionFileError {
    MissionFileError::Plan(msg.into())
}

fn num(v: &Value) -> Option<f64> {
    match v {
        Value::Null => Some(f64::NAN),
        Value::Number(n) => n.as_f64(),
        _ => None,
    }
}

fn json_num(v: f64) -> Value {
    // serde_json turns non-finite numbers into null, which is also QGC's convention for NaN.
    json!(v)
}

fn is_positional(command: u16) -> bool {
    matches!(
        command,
        cmd::NAV_WAYPOINT | cmd::NAV_LOITER_TIME | cmd::NAV_LAND
    )
}

/// Parses a QGC `.plan` into unvalidated items (home first).
pub fn parse_plan(text: &str) -> Result<Vec<MissionItem>, MissionFileError> {
    let root: Value =
        serde_json::from_str(text).map_err(|e| MissionFileError::Json(e.to_string()))?;
    if root.get("fileType").and_then(Value::as_str) != Some("Plan") {
        return Err(plan_err("fileType is not \"Plan\""));
    }
    let mission = root
        .get("mission")
        .ok_or_else(|| plan_err("no \"mission\" object"))?;
    match mission.get("version").and_then(Value::as_u64) {
        Some(2) => {}
        Some(other) => {
            return Err(plan_err(format!(
                "mission version {other} not supported (need 2)"
            )))
        }
        None => return Err(plan_err("no mission version (need 2)")),
    }
    let home = mission
        .get("plannedHomePosition")
        .and_then(Value::as_array)
        .ok_or_else(|| plan_err("no plannedHomePosition [lat, lon, alt]"))?;
    if home.len() != 3 {
        return Err(plan_err("plannedHomePosition must have 3 numbers"));
    }
    let h: Vec<f64> = home.iter().map(|v| num(v).unwrap_or(f64::NAN)).collect();
    if h.iter().any(|v| !v.is_finite()) {
        return Err(plan_err("plannedHomePosition has a non-number"));
    }
    let mut home_item = MissionItem::home();
    home_item.x = MissionItem::xy_to_int(h[0], frame::GLOBAL)
        .ok_or_else(|| plan_err("home latitude out of range"))?;
    home_item.y = MissionItem::xy_to_int(h[1], frame::GLOBAL)
        .ok_or_else(|| plan_err("home longitude out of range"))?;
    home_item.z = h[2];
    let list = mission
        .get("items")
        .and_then(Value::as_array)
        .ok_or_else(|| plan_err("no mission.items array"))?;
    if list.len() >= usize::from(u16::MAX) {
        return Err(plan_err("too many items"));
    }
    let mut items = Vec::with_capacity(list.len() + 1);
    items.push(home_item);
    for (i, it) in list.iter().enumerate() {
        let seq = (i + 1) as u16;
        let at = |m: &str| plan_err(format!("item {}: {m}", i + 1));
        match it.get("type").and_then(Value::as_str) {
            Some("SimpleItem") => {}
            Some(other) => {
                return Err(at(&format!(
                    "item type {other:?} not supported (only SimpleItem)"
                )))
            }
            None => return Err(at("no \"type\"")),
        }
        let command = it
            .get("command")
            .and_then(Value::as_u64)
            .and_then(|c| u16::try_from(c).ok())
            .ok_or_else(|| at("no valid \"command\""))?;
        let frame_no = it
            .get("frame")
            .and_then(Value::as_u64)
            .and_then(|f| u8::try_from(f).ok())
            .ok_or_else(|| at("no valid \"frame\""))?;
        let autocontinue = it
            .get("autoContinue")
            .and_then(Value::as_bool)
            .unwrap_or(true);
        let params = it
            .get("params")
            .and_then(Value::as_array)
            .ok_or_else(|| at("no \"params\" array"))?;
        if params.len() != 7 {
            return Err(at("\"params\" must have 7 entries"));
        }
        let mut p = [0.0; 7];
        for (k, v) in params.iter().enumerate() {
            p[k] = num(v).ok_or_else(|| at(&format!("param{} is not a number", k + 1)))?;
        }
        let xy = |v: f64, which: &str| -> Result<i32, MissionFileError> {
            if v.is_nan() {
                return Ok(0);
            }
            MissionItem::xy_to_int(v, frame_no).ok_or_else(|| at(&format!("{which} out of range")))
        };
        items.push(MissionItem {
            seq,
            frame: frame_no,
            command,
            current: false,
            autocontinue,
            param1: p[0],
            param2: p[1],
            param3: p[2],
            param4: p[3],
            x: xy(p[4], "param5 (x)")?,
            y: xy(p[5], "param6 (y)")?,
            z: p[6],
        });
    }
    Ok(items)
}

/// Prints items (home first) as a QGC `.plan` (vehicle type submarine, ArduPilot firmware).
pub fn plan_to_string(all: &[MissionItem]) -> String {
    let home = all.first().copied().unwrap_or_else(MissionItem::home);
    let items: Vec<Value> = all
        .iter()
        .skip(1)
        .enumerate()
        .map(|(i, it)| {
            let mut o = json!({
                "type": "SimpleItem",
                "autoContinue": it.autocontinue,
                "command": it.command,
                "doJumpId": i + 1,
                "frame": it.frame,
                "params": [
                    json_num(it.param1), json_num(it.param2), json_num(it.param3), json_num(it.param4),
                    json_num(it.x_float()), json_num(it.y_float()), json_num(it.z)
                ],
            });
            if is_positional(it.command) {
                o["Altitude"] = json_num(it.z);
                o["AltitudeMode"] = json!(1);
                o["AMSLAltAboveTerrain"] = Value::Null;
            }
            o
        })
        .collect();
    let root = json!({
        "fileType": "Plan",
        "groundStation": "depthpilot",
        "version": 1,
        "geoFence": { "circles": [], "polygons": [], "version": 2 },
        "rallyPoints": { "points": [], "version": 2 },
        "mission": {
            "version": 2,
            "firmwareType": 3,
            "vehicleType": 12,
            "globalPlanAltitudeMode": 1,
            "cruiseSpeed": 1,
            "hoverSpeed": 1,
            "plannedHomePosition": [json_num(f64::from(home.x) / 1e7), json_num(f64::from(home.y) / 1e7), json_num(home.z)],
            "items": items,
        }
    });
    let mut s = serde_json::to_string_pretty(&root).unwrap_or_default();
    s.push('\n');
    s
}

fn wpl_err(line: usize, msg: impl Into<String>) -> MissionFileError {
    MissionFileError::Wpl {
        line,
        msg: msg.into(),
    }
}

/// Parses `QGC WPL 110` text into unvalidated items. Columns (tab or space separated): seq,
/// current, frame, command, p1, p2, p3, p4, x, y, z, autocontinue.
pub fn parse_wpl(text: &str) -> Result<Vec<MissionItem>, MissionFileError> {
    let mut lines = text.lines().enumerate();
    match lines.next() {
        Some((_, l)) if l.trim() == "QGC WPL 110" => {}
        _ => return Err(wpl_err(1, "first line must be 'QGC WPL 110'")),
    }
    let mut items: Vec<MissionItem> = Vec::new();
    for (idx, line) in lines {
        let n = idx + 1;
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let f: Vec<&str> = line.split_whitespace().collect();
        if f.len() != 12 {
            return Err(wpl_err(n, format!("{} columns, need 12", f.len())));
        }
        let int = |k: usize, name: &str, max: u64| -> Result<u64, MissionFileError> {
            // MAVProxy writes integers; accept "3.0" too.
            let v: f64 = f[k]
                .parse()
                .map_err(|_| wpl_err(n, format!("{name} {:?} is not a number", f[k])))?;
            if v.fract() != 0.0 || v < 0.0 || v > max as f64 {
                return Err(wpl_err(n, format!("{name} {:?} out of range", f[k])));
            }
            Ok(v as u64)
        };
        let real = |k: usize, name: &str| -> Result<f64, MissionFileError> {
            f[k].parse::<f64>()
                .map_err(|_| wpl_err(n, format!("{name} {:?} is not a number", f[k])))
        };
        let seq = int(0, "seq", u64::from(u16::MAX))? as u16;
        if usize::from(seq) != items.len() {
            return Err(wpl_err(
                n,
                format!("seq {seq} out of order (expected {})", items.len()),
            ));
        }
        let frame_no = int(2, "frame", 255)? as u8;
        let x = real(8, "x")?;
        let y = real(9, "y")?;
        let to_int = |v: f64, name: &str| -> Result<i32, MissionFileError> {
            if v.is_nan() {
                return Ok(0);
            }
            MissionItem::xy_to_int(v, frame_no)
                .ok_or_else(|| wpl_err(n, format!("{name} out of range")))
        };
        items.push(MissionItem {
            seq,
            current: int(1, "current", 255)? != 0,
            frame: frame_no,
            command: int(3, "command", u64::from(u16::MAX))? as u16,
            param1: real(4, "param1")?,
            param2: real(5, "param2")?,
            param3: real(6, "param3")?,
            param4: real(7, "param4")?,
            x: to_int(x, "x")?,
            y: to_int(y, "y")?,
            z: real(10, "z")?,
            autocontinue: int(11, "autocontinue", 255)? != 0,
        });
    }
    Ok(items)
}

/// Prints items (home first) as `QGC WPL 110` (tab separated, shortest exact decimals).
pub fn wpl_to_string(items: &[MissionItem]) -> String {
    let mut s = String::from("QGC WPL 110\n");
    for it in items {
        s.push_str(&format!(
            "{}\t{}\t{}\t{}\t{}\t{}\t{}\t{}\t{}\t{}\t{}\t{}\n",
            it.seq,
            u8::from(it.current),
            it.frame,
            it.command,
            it.param1,
            it.param2,
            it.param3,
            it.param4,
            it.x_float(),
            it.y_float(),
            it.z,
            u8::from(it.autocontinue)
        ));
    }
    s
}

/// Parses either format (detected from the content) and validates the mission.
pub fn parse_mission(text: &str, limits: &MissionLimits) -> Result<Mission, MissionFileError> {
    let t = text.trim_start_matches('\u{feff}').trim_start();
    let items = if t.starts_with("QGC WPL") {
        parse_wpl(t)?
    } else if t.starts_with('{') {
        parse_plan(t)?
    } else {
        return Err(MissionFileError::UnknownFormat);
    };
    Ok(Mission::new(items, limits)?)
}

/// Prints a mission in `format`.
pub fn mission_to_string(mission: &Mission, format: MissionFormat) -> String {
    match format {
        MissionFormat::Plan => plan_to_string(mission.items()),
        MissionFormat::Wpl => wpl_to_string(mission.items()),
    }
}

/// Reads and validates a mission file (`--mission FILE`).
pub fn load_mission_file(path: &Path, limits: &MissionLimits) -> Result<Mission, MissionFileError> {
    let text = std::fs::read_to_string(path).map_err(|source| MissionFileError::Io {
        path: path.display().to_string(),
        source,
    })?;
    parse_mission(&text, limits)
}

/// Writes a mission atomically ([`crate::durable::write_atomic`]: temp file, fsync, rename); the format
/// follows the extension (`.plan` = QGC plan, anything else = WPL).
pub fn save_mission_file(path: &Path, mission: &Mission) -> Result<(), MissionFileError> {
    let text = mission_to_string(mission, MissionFormat::from_path(path));
    crate::durable::write_atomic(path, text.as_bytes()).map_err(|source| MissionFileError::Io {
        path: path.display().to_string(),
        source,
    })
}
