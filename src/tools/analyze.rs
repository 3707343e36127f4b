//! `depthpilot analyze LOG`: the paper's metrics for a run: settling time to 5 % and overshoot of
//! every step of the desired profile, and MAE, standard deviation and maximum of the tracking
//! error, all from [`crate::analysis::metrics`].
//!
//! Logs:
//! - the daemon's step CSV (columns `t`, `depth`, `z_d`; `u` plotted when present), or
//!   `experiment`'s per-case CSV (`depth_tracked`, the depth it scores, for `depth`);
//! - a tlog with the daemon's NAMED_VALUE_FLOATs (`DP_Z` depth, `DP_ZD` desired, `DP_U`);
//! - a plain ArduSub tlog: desired depth from the SET_POSITION_TARGET_GLOBAL_INT messages the GCS
//!   sent (held between messages, mapped onto vehicle time), depth from `--depth-source`
//!   (default LOCAL_POSITION_NED when present, the frame ArduSub's depth targets live in, else
//!   GLOBAL_POSITION_INT).
//!
//! Only samples the MPC flew count when the log says (the `alpha` column or DP_ALPHA, NaN in
//! MANUAL, disarmed and surfaced, where the daemon logs the depth itself as desired); logs
//! without any alpha (the simulator's PID baseline, ArduSub) count whole.
//!
//! A step is a jump of the desired depth larger than `--step-min` between two samples that then
//! holds (a ramp, e.g. SURFACE's, is tracking, not a sequence of steps), and the start, if the
//! depth is further than that from the first desired depth. It is judged until the next step,
//! the end of the log, or until the desired depth moves away from the step's value by more than
//! the settling band (a step into a sinusoid), less `--ahead` seconds before that: an MPC with
//! preview moves toward the next change that early, which is anticipation, not overshoot.

use std::path::{Path, PathBuf};

use clap::Args;
use serde_json::json;

use crate::analysis::figures::{tracking_svg, TrackingRun};
use crate::analysis::metrics::{error_stats, step_response, Step};
use crate::analysis::tlog::{read_tlog, Pressure, Series};
use crate::daemon::vehicle::DepthSource;
use crate::shell::cli::{bad, Exit};
use crate::tools::identify::parse_depth_source;
use crate::tools::WindowArgs;

/// `depthpilot analyze` arguments.
#[derive(Debug, Clone, Args)]
pub struct AnalyzeArgs {
    /// The daemon's step CSV (t, depth, z_d, ...) or a tlog.
    #[arg(value_name = "LOG")]
    pub log: PathBuf,
    /// The samples analysed.
    #[command(flatten)]
    pub window: WindowArgs,
    /// Depth source of a plain tlog: gpi, local, vfr, press2.
    #[arg(long, value_name = "SRC")]
    pub depth_source: Option<String>,
    /// Smallest jump of the desired depth counted as a step [m].
    #[arg(long, value_name = "M", default_value_t = 0.05)]
    pub step_min: f64,
    /// Settling band as a fraction of the step.
    #[arg(long, default_value_t = 0.05)]
    pub band: f64,
    /// How far ahead the controller sees the desired depth [s]: each step is judged until this
    /// long before the next change [default: the daemon's horizon MPC_P x MPC_TC for logs of
    /// its MPC, else 0].
    #[arg(long, value_name = "S")]
    pub ahead: Option<f64>,
    /// Write a plot (depth vs desired, error, u) to this SVG.
    #[arg(long, value_name = "FILE")]
    pub svg: Option<PathBuf>,
    /// Print one JSON object instead of text.
    #[arg(long)]
    pub json: bool,
}

/// A run to analyse: samples of depth and desired depth on one time base.
#[derive(Debug, Clone, Default)]
pub struct Run {
    /// Time [s].
    pub t: Vec<f64>,
    /// Depth [m].
    pub depth: Vec<f64>,
    /// Desired depth [m].
    pub desired: Vec<f64>,
    /// Thrust [N] if known (NaN otherwise).
    pub u: Vec<f64>,
    /// Where the columns came from.
    pub description: String,
    /// The samples are the MPC's (the log has its weight alpha).
    pub mpc: bool,
}

/// One step of the desired profile.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepMetrics {
    /// Time of the step [s].
    pub t: f64,
    /// Desired depth before [m].
    pub from: f64,
    /// Desired depth after [m].
    pub to: f64,
    /// Settling time to the band [s]; None if it never settles before the next step.
    pub settling_time: Option<f64>,
    /// Overshoot [% of the step].
    pub overshoot_percent: f64,
}

/// The metrics of a run.
#[derive(Debug, Clone, PartialEq)]
pub struct Analysis {
    /// Mean absolute error [m].
    pub mae: f64,
    /// Error standard deviation [m].
    pub std: f64,
    /// Largest absolute error [m].
    pub max: f64,
    /// Samples.
    pub samples: usize,
    /// Time span [s].
    pub span: (f64, f64),
    /// The steps.
    pub steps: Vec<StepMetrics>,
}

/// Reads the daemon's step CSV or `experiment`'s per-case CSV.
pub fn run_from_csv(path: &Path) -> Result<Run, Exit> {
    // experiment's CSV has no `depth`; it scores `depth_tracked`.
    let has_column = |name: &str| {
        csv::Reader::from_path(path)
            .ok()
            .and_then(|mut r| r.headers().ok().cloned())
            .is_some_and(|h| h.iter().any(|c| c.trim() == name))
    };
    let depth = if !has_column("depth") && has_column("depth_tracked") {
        "depth_tracked"
    } else {
        "depth"
    };
    let mut columns =
        super::read_csv_columns(path, &["t", depth, "z_d"], &["u", "alpha"])?.into_iter();
    let mut next = || columns.next().unwrap_or_default();
    let mut run = Run {
        description: format!("{} (CSV t, {depth}, z_d)", path.display()),
        t: next(),
        depth: next(),
        desired: next(),
        u: next(),
        mpc: false,
    };
    run.keep_mpc_steps(&next());
    Ok(run)
}

impl Run {
    /// Keeps only the samples with a finite `alpha` (the MPC flew them) when any has one.
    fn keep_mpc_steps(&mut self, alpha: &[f64]) {
        if !alpha.iter().any(|a| a.is_finite()) {
            return;
        }
        self.mpc = true;
        let keep: Vec<bool> = (0..self.t.len())
            .map(|i| alpha.get(i).is_some_and(|a| a.is_finite()))
            .collect();
        let dropped = keep.iter().filter(|k| !**k).count();
        for column in [&mut self.t, &mut self.depth, &mut self.desired, &mut self.u] {
            let mut k = keep.iter();
            column.retain(|_| k.next().copied().unwrap_or(false));
        }
        if dropped > 0 {
            self.description += &format!(", {dropped} samples without an MPC step left out");
        }
    }
}

/// Reads a tlog: DP_Z / DP_ZD, else depth telemetry and SET_POSITION_TARGET_GLOBAL_INT.
pub fn run_from_tlog(path: &Path, source: Option<DepthSource>) -> Result<Run, Exit> {
    let tlog = read_tlog(path).map_err(|e| bad(e.to_string()))?;
    let name = path.display();
    let dp_z = tlog.named_value("DP_Z");
    let dp_zd = tlog.named_value("DP_ZD");
    if source.is_none() && !dp_z.is_empty() && !dp_zd.is_empty() {
        let dp_u = tlog.named_value("DP_U");
        let dp_alpha = tlog.named_value("DP_ALPHA");
        let t = dp_z.t.clone();
        let alpha: Vec<f64> = t
            .iter()
            // The reader drops the NaN alpha of steps the MPC did not fly: those have none.
            .map(|&t| {
                dp_alpha
                    .t
                    .binary_search_by(|x| x.total_cmp(&t))
                    .map_or(f64::NAN, |i| dp_alpha.v[i])
            })
            .collect();
        let mut run = Run {
            desired: t
                .iter()
                .map(|&t| dp_zd.interpolate(t).unwrap_or(f64::NAN))
                .collect(),
            u: t.iter()
                .map(|&t| {
                    if dp_u.is_empty() {
                        f64::NAN
                    } else {
                        dp_u.interpolate(t).unwrap_or(f64::NAN)
                    }
                })
                .collect(),
            depth: dp_z.v,
            t,
            description: format!("{name}: depthpilot DP_Z and DP_ZD"),
            mpc: false,
        };
        run.keep_mpc_steps(&alpha);
        return Ok(run);
    }
    let targets = tlog.position_targets();
    if targets.is_empty() {
        return Err(bad(format!(
            "{name}: no desired depth (neither DP_ZD nor SET_POSITION_TARGET_GLOBAL_INT)"
        )));
    }
    let source = match source {
        Some(s) => s,
        None if !tlog
            .depth(DepthSource::LocalPositionNed, Pressure::default())
            .is_empty() =>
        {
            DepthSource::LocalPositionNed
        }
        None => DepthSource::GlobalPositionInt,
    };
    let depth: Series = tlog.depth(source, Pressure::default());
    if depth.is_empty() {
        return Err(bad(format!("{name}: no {} depth telemetry", source.name())));
    }
    // Samples from the first target to one message period after the last.
    let (first, last) = (targets.t[0], targets.t[targets.len() - 1]);
    let mut run = Run {
        description: format!(
            "{name}: depth {}, desired from SET_POSITION_TARGET_GLOBAL_INT (held)",
            source.name()
        ),
        ..Run::default()
    };
    for (&t, &z) in depth.t.iter().zip(&depth.v) {
        if t < first || t > last + 0.5 {
            continue;
        }
        if let Some(zd) = targets.hold(t) {
            run.t.push(t);
            run.depth.push(z);
            run.desired.push(zd);
            run.u.push(f64::NAN);
        }
    }
    Ok(run)
}

/// The metrics of `run` within `[from, to]`; `ahead`: how far ahead the controller sees [s].
pub fn analyze(
    run: &Run,
    from: f64,
    to: f64,
    step_min: f64,
    band: f64,
    ahead: f64,
) -> Option<Analysis> {
    let stats = error_stats(&run.t, &run.depth, &run.desired, from, to)?;
    let idx: Vec<usize> = (0..run.t.len())
        .filter(|&i| run.t[i] >= from && run.t[i] <= to)
        .collect();
    let mut step_at = Vec::new();
    // A run that starts away from its first target (e.g. a descent from the surface) counts as
    // a step from the starting depth.
    if let Some(&i0) = idx.first() {
        if (run.depth[i0] - run.desired[i0]).abs() > step_min {
            step_at.push((i0, run.depth[i0], run.desired[i0]));
        }
    }
    for (k, w) in idx.windows(2).enumerate() {
        let (a, b) = (w[0], w[1]);
        let jump = run.desired[b] - run.desired[a];
        // A step holds after the jump; a ramp keeps moving.
        let held = idx
            .get(k + 2)
            .is_none_or(|&c| (run.desired[c] - run.desired[b]).abs() <= band * jump.abs());
        if jump.abs() > step_min && held {
            step_at.push((b, run.desired[a], run.desired[b]));
        }
    }
    let end = run.t[*idx.last()?];
    let steps = step_at
        .iter()
        .enumerate()
        .map(|(k, &(i, a, b))| {
            let t_step = run.t[i];
            let next = step_at.get(k + 1).map(|s| run.t[s.0] - 1e-9).unwrap_or(end);
            // Judged while the desired depth holds the new value (within the settling band):
            // a step into a moving profile ends where the profile moves away.
            let tolerance = band * (b - a).abs();
            let change = idx
                .iter()
                .map(|&j| (run.t[j], run.desired[j]))
                .find(|&(t, zd)| t > t_step && t <= next && (zd - b).abs() > tolerance)
                .map(|(t, _)| t - 1e-9)
                .unwrap_or(next);
            // Before the next change by what the controller sees ahead (the log's end is no
            // change).
            let t_end = if change < end && change - ahead > t_step {
                change - ahead
            } else {
                change
            };
            let step = Step {
                at: t_step,
                until: t_end,
                from: a,
                to: b,
                band,
            };
            let r = step_response(&run.t, &run.depth, &step);
            StepMetrics {
                t: t_step,
                from: a,
                to: b,
                settling_time: r.settling_time,
                overshoot_percent: r.overshoot_percent,
            }
        })
        .collect();
    Some(Analysis {
        mae: stats.mae,
        std: stats.std,
        max: stats.max,
        samples: stats.samples,
        span: (run.t[idx[0]], end),
        steps,
    })
}

/// Runs `depthpilot analyze`.
pub fn run(args: AnalyzeArgs) -> Result<(), Exit> {
    if !(args.step_min.is_finite() && args.step_min > 0.0) {
        return Err(bad(format!("--step-min {}: must be > 0", args.step_min)));
    }
    if !(args.band.is_finite() && args.band > 0.0 && args.band < 1.0) {
        return Err(bad(format!("--band {}: must be in (0, 1)", args.band)));
    }
    let ahead = match args.ahead {
        Some(s) if !(s.is_finite() && s >= 0.0) => {
            return Err(bad(format!("--ahead {s}: must be >= 0 s")))
        }
        Some(s) => s,
        None => -1.0,
    };
    let source = args
        .depth_source
        .as_deref()
        .map(parse_depth_source)
        .transpose()?;
    let is_csv = args
        .log
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("csv"));
    let run = if is_csv {
        run_from_csv(&args.log)?
    } else {
        run_from_tlog(&args.log, source)?
    };
    let ahead = if ahead >= 0.0 {
        ahead
    } else if run.mpc {
        let p = crate::params::ParamStore::new().snapshot();
        p.mpc_p as f64 * p.mpc_tc
    } else {
        0.0
    };
    let from = args.window.from.unwrap_or(f64::NEG_INFINITY);
    let to = args.window.to.unwrap_or(f64::INFINITY);
    let analysis = analyze(&run, from, to, args.step_min, args.band, ahead).ok_or_else(|| {
        bad(format!(
            "{}: no usable samples of depth and desired depth in the window",
            args.log.display()
        ))
    })?;
    let settled: Vec<f64> = analysis
        .steps
        .iter()
        .filter_map(|s| s.settling_time)
        .collect();
    let average_settling = (!settled.is_empty() && settled.len() == analysis.steps.len())
        .then(|| settled.iter().sum::<f64>() / settled.len() as f64);
    if args.json {
        let out = json!({
            "source": run.description,
            "span": [analysis.span.0, analysis.span.1],
            "samples": analysis.samples,
            "mae": analysis.mae,
            "std": analysis.std,
            "max_error": analysis.max,
            "steps": analysis.steps.iter().map(|s| json!({
                "t": s.t, "from": s.from, "to": s.to,
                "settling_time": s.settling_time,
                "overshoot_percent": s.overshoot_percent,
            })).collect::<Vec<_>>(),
            "average_settling_time": average_settling,
        });
        println!("{out}");
    } else {
        println!("analyze: {}", run.description);
        println!(
            "  {:.2}..{:.2} s, {} samples",
            analysis.span.0, analysis.span.1, analysis.samples
        );
        println!(
            "  MAE {:.4} m   error std {:.4} m   max error {:.4} m",
            analysis.mae, analysis.std, analysis.max
        );
        for s in &analysis.steps {
            let ts = s
                .settling_time
                .map(|t| format!("{t:.2} s"))
                .unwrap_or_else(|| "not settled".to_string());
            println!(
                "  step at {:.2} s: {:.3} -> {:.3} m, settling ({:.0} %) {ts}, overshoot {:.1} %",
                s.t,
                s.from,
                s.to,
                args.band * 100.0,
                s.overshoot_percent
            );
        }
        if let Some(avg) = average_settling {
            println!("  average settling time {avg:.2} s");
        }
    }
    if let Some(path) = &args.svg {
        let keep: Vec<usize> = (0..run.t.len())
            .filter(|&i| run.t[i] >= from && run.t[i] <= to)
            .collect();
        let pick = |v: &[f64]| keep.iter().map(|&i| v[i]).collect::<Vec<f64>>();
        let (t, depth, desired, u) = (
            pick(&run.t),
            pick(&run.depth),
            pick(&run.desired),
            pick(&run.u),
        );
        tracking_svg(
            path,
            &format!(
                "analyze: MAE {:.4} m, std {:.4} m",
                analysis.mae, analysis.std
            ),
            &[TrackingRun {
                label: "depth",
                t: &t,
                depth: &depth,
                desired: &desired,
                u: &u,
            }],
        )
        .map_err(|e| Exit {
            code: 1,
            message: e.to_string(),
        })?;
    }
    Ok(())
}
