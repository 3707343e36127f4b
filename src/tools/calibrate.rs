//! `depthpilot calibrate` (being written; see issue 5).

use clap::Args;

use crate::cli::Exit;

/// `depthpilot calibrate` arguments.
#[derive(Debug, Clone, Args)]
pub struct CalibrateArgs {}

/// Runs `depthpilot calibrate`.
pub fn run(_args: CalibrateArgs) -> Result<(), Exit> {
    Err(Exit {
        code: 1,
        message: "calibrate: not implemented yet".to_string(),
    })
}
