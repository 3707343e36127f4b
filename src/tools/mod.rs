//! The tools around the daemon (issue 5): experiments, calibration, identification, tuning and
//! log analysis. Each module owns its subcommand's arguments and its `run`.

pub mod analyze;
pub mod ardusub;
pub mod autotune;
pub mod calibrate;
pub mod client;
pub mod experiment;
pub mod fair;
pub mod identify;
pub mod stability;
pub mod tune;

use std::path::Path;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Mutex;

use indicatif::ProgressBar;

use crate::shell::cli::{bad, Exit};

/// A log's time window, for the tools that read logs.
#[derive(Debug, Clone, Copy, clap::Args)]
pub struct WindowArgs {
    /// Only samples at or after this time [s] (vehicle time for tlogs).
    #[arg(long, value_name = "S")]
    pub from: Option<f64>,
    /// Only samples at or before this time [s].
    #[arg(long, value_name = "S")]
    pub to: Option<f64>,
}

/// `f` of every item on `workers` threads, each taking the next item when done, `bar` ticked
/// per item; the results in item order. None where an item did not run (a worker panicked).
pub fn parallel_map<T: Sync, R: Send>(
    items: &[T],
    workers: usize,
    bar: &ProgressBar,
    f: impl Fn(&T) -> R + Sync,
) -> Vec<Option<R>> {
    let next = AtomicUsize::new(0);
    let results: Mutex<Vec<Option<R>>> = Mutex::new((0..items.len()).map(|_| None).collect());
    std::thread::scope(|s| {
        for _ in 0..workers.max(1) {
            s.spawn(|| loop {
                let i = next.fetch_add(1, Ordering::Relaxed);
                let Some(item) = items.get(i) else { break };
                let result = f(item);
                if let Ok(mut r) = results.lock() {
                    r[i] = Some(result);
                }
                bar.inc(1);
            });
        }
    });
    results
        .into_inner()
        .unwrap_or_else(|poisoned| poisoned.into_inner())
}

/// Numeric columns of a CSV log, read by header name: one `Vec` per `required` name (in order),
/// then one per `optional` name (NaN where the column is missing or a cell is not a number).
/// A missing required column or a required cell that is not a number is a bad-input error that
/// names the file and the row.
pub fn read_csv_columns(
    path: &Path,
    required: &[&str],
    optional: &[&str],
) -> Result<Vec<Vec<f64>>, Exit> {
    let name = path.display();
    let mut reader =
        csv::Reader::from_path(path).map_err(|e| bad(format!("cannot read {name}: {e}")))?;
    let headers = reader
        .headers()
        .map_err(|e| bad(format!("{name}: {e}")))?
        .clone();
    let position = |column: &str| headers.iter().position(|h| h.trim() == column);
    let wanted = match required.split_last() {
        Some((last, rest)) if !rest.is_empty() => format!("{} and {last}", rest.join(", ")),
        _ => required.join(""),
    };
    let Some(required_at) = required
        .iter()
        .map(|c| position(c))
        .collect::<Option<Vec<_>>>()
    else {
        return Err(bad(format!(
            "{name}: needs columns {wanted} (has {})",
            headers.iter().collect::<Vec<_>>().join(",")
        )));
    };
    let optional_at: Vec<_> = optional.iter().map(|c| position(c)).collect();
    let mut columns = vec![Vec::new(); required.len() + optional.len()];
    for (line, row) in reader.records().enumerate() {
        let row = row.map_err(|e| bad(format!("{name}: {e}")))?;
        let number = |i: usize| row.get(i).and_then(|s| s.trim().parse::<f64>().ok());
        for (column, &i) in columns.iter_mut().zip(&required_at) {
            let value = number(i).ok_or_else(|| {
                bad(format!(
                    "{name}: row {}: {} is not a number",
                    line + 2,
                    headers.get(i).unwrap_or("").trim()
                ))
            })?;
            column.push(value);
        }
        for (column, at) in columns[required.len()..].iter_mut().zip(&optional_at) {
            column.push(at.and_then(number).unwrap_or(f64::NAN));
        }
    }
    Ok(columns)
}
