//! The tools around the daemon (issue 5): experiments, calibration, identification, tuning and
//! log analysis. Each module owns its subcommand's arguments and its `run`.

pub mod analyze;
pub mod calibrate;
pub mod experiment;
pub mod identify;
pub mod stability;
pub mod tune;
