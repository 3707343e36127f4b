//! `depthpilot identify` (being written; see issue 5).

use clap::Args;

use crate::cli::Exit;

/// `depthpilot identify` arguments.
#[derive(Debug, Clone, Args)]
pub struct IdentifyArgs {}

/// Runs `depthpilot identify`.
pub fn run(_args: IdentifyArgs) -> Result<(), Exit> {
    Err(Exit {
        code: 1,
        message: "identify: not implemented yet".to_string(),
    })
}
