//! `depthpilot experiment` (being written; see issue 5).

use clap::Args;

use crate::cli::Exit;

/// `depthpilot experiment` arguments.
#[derive(Debug, Clone, Args)]
pub struct ExperimentArgs {}

/// Runs `depthpilot experiment`.
pub fn run(_args: ExperimentArgs) -> Result<(), Exit> {
    Err(Exit {
        code: 1,
        message: "experiment: not implemented yet".to_string(),
    })
}
