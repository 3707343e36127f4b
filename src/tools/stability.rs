//! `depthpilot stability`: max |lambda| of the unconstrained closed loop per alpha (paper eq. 12-13,
//! Figure 2), as a table or JSON, optionally drawn as an SVG against the unit circle.
//!
//! The math is in [`crate::control::stability`]; the figure in [`crate::analysis::plot`].

use std::path::PathBuf;

use clap::Args;

use crate::control::augmented::AugmentedModel;
use crate::control::model::HeaveModel;
use crate::control::mpc::{Mpc, MpcConfig};
use crate::control::stability::{alpha_grid, augmented_max_abs, format_table, sweep, to_json};
use crate::shell::cli::Exit;

/// `depthpilot stability` arguments.
#[derive(Debug, Clone, Args)]
pub struct StabilityArgs {
    /// Print JSON instead of a table.
    #[arg(long)]
    pub json: bool,
    /// Also draw the eigenvalues against the unit circle into this SVG file.
    #[arg(long, value_name = "FILE")]
    pub svg: Option<PathBuf>,
    /// Prediction horizon p [steps].
    #[arg(long, default_value_t = 80)]
    pub p: usize,
    /// Control horizon m [steps].
    #[arg(long, default_value_t = 8)]
    pub m: usize,
    /// Control period Tc [s].
    #[arg(long, default_value_t = 0.166667)]
    pub tc: f64,
    /// Number of alpha intervals over [0, 1] (steps + 1 points).
    #[arg(long, default_value_t = 20)]
    pub steps: usize,
    /// Heave mass m_z [kg] (default: UVIC-I).
    #[arg(long)]
    pub m_z: Option<f64>,
    /// Linear damping f [N s/m] (default: UVIC-I).
    #[arg(long)]
    pub f: Option<f64>,
    /// Thruster lag [s]: also sweep the loop of the augmented model (MPC_MODEL 1) with this lag.
    #[arg(long)]
    pub lag: Option<f64>,
    /// Dead time [s] for the augmented sweep (rounded to control periods).
    #[arg(long)]
    pub delay: Option<f64>,
}

/// Runs `depthpilot stability`.
pub fn run(args: StabilityArgs) -> Result<(), Exit> {
    let bad = |message: String| Exit { code: 2, message };
    if args.steps == 0 || args.steps > 10_000 {
        return Err(bad(format!(
            "stability: --steps must be 1..=10000, got {}",
            args.steps
        )));
    }
    let uvic = HeaveModel::uvic1();
    let model = HeaveModel {
        m_z: args.m_z.unwrap_or(uvic.m_z),
        f: args.f.unwrap_or(uvic.f),
        ..uvic
    };
    let dm = model
        .discretize(args.tc, 0.0)
        .map_err(|e| bad(format!("stability: {e}")))?;
    let cfg = MpcConfig {
        p: args.p,
        m: args.m,
        ..MpcConfig::default()
    };
    let mpc = Mpc::new(&dm, cfg).map_err(|e| bad(format!("stability: {e}")))?;
    let points = sweep(&mpc, &alpha_grid(args.steps)).map_err(|e| Exit {
        code: 1,
        message: format!("stability: {e}"),
    })?;
    let augmented = if args.lag.is_some() || args.delay.is_some() {
        let aug = AugmentedModel::new(
            &model,
            args.lag.unwrap_or(0.0),
            args.delay.unwrap_or(0.0),
            args.tc,
        )
        .map_err(|e| bad(format!("stability: {e}")))?;
        let aug_mpc = Mpc::from_step_response(&aug.step_response(cfg.p), cfg)
            .map_err(|e| bad(format!("stability: {e}")))?;
        let rows = alpha_grid(args.steps)
            .into_iter()
            .map(|a| augmented_max_abs(&aug_mpc, &aug, a).map(|r| (a, r)))
            .collect::<Result<Vec<_>, _>>()
            .map_err(|e| Exit {
                code: 1,
                message: format!("stability: {e}"),
            })?;
        Some(rows)
    } else {
        None
    };
    if args.json {
        let mut json = to_json(&points);
        if let Some(rows) = &augmented {
            json["augmented"] = serde_json::json!(rows
                .iter()
                .map(|(a, r)| serde_json::json!({"alpha": a, "max_abs": r, "stable": *r < 1.0}))
                .collect::<Vec<_>>());
        }
        crate::shell::cli::print_out(&format!("{json}\n"));
    } else {
        crate::shell::cli::print_out(&format_table(&points));
        if let Some(rows) = &augmented {
            let mut table = format!(
                "\naugmented model (lag {} s, dead time {} s): alpha    max|lambda|    stable\n",
                args.lag.unwrap_or(0.0),
                args.delay.unwrap_or(0.0)
            );
            for (a, r) in rows {
                table.push_str(&format!(
                    "{a:<8.3} {r:<14.6} {}\n",
                    if *r < 1.0 { "yes" } else { "no" }
                ));
            }
            crate::shell::cli::print_out(&table);
        }
    }
    if let Some(path) = &args.svg {
        crate::analysis::plot::stability_svg(&points, path).map_err(|e| Exit {
            code: 1,
            message: format!("stability: {e}"),
        })?;
        if !args.json {
            crate::shell::cli::print_out(&format!(
                "eigenvalue plot written to {}\n",
                path.display()
            ));
        }
    }
    Ok(())
}
