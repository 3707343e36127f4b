//! The process around the daemon core: the command line, the async shell that moves bytes between
//! sockets and the core, durable state, and the run logs.

pub mod cli;
pub mod log;
pub mod persist;
pub mod run;
