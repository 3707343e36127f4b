//! `depthpilot analyze` (being written; see issue 5).

use clap::Args;

use crate::cli::Exit;

/// `depthpilot analyze` arguments.
#[derive(Debug, Clone, Args)]
pub struct AnalyzeArgs {}

/// Runs `depthpilot analyze`.
pub fn run(_args: AnalyzeArgs) -> Result<(), Exit> {
    Err(Exit {
        code: 1,
        message: "analyze: not implemented yet".to_string(),
    })
}
