//! `depthpilot tune` (being written; see issue 5).

use clap::Args;

use crate::cli::Exit;

/// `depthpilot tune` arguments.
#[derive(Debug, Clone, Args)]
pub struct TuneArgs {}

/// Runs `depthpilot tune`.
pub fn run(_args: TuneArgs) -> Result<(), Exit> {
    Err(Exit {
        code: 1,
        message: "tune: not implemented yet".to_string(),
    })
}
