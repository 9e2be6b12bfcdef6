//! The `standoff` binary's library: command line, launcher and supervisor, recorder, reports.
#![deny(unsafe_code)] // one FFI call, in `sched`

pub mod cli;
pub mod decimal;
pub mod floor;
pub mod floor_side;
pub mod interrupt;
pub mod mc;
pub mod mcap_log;
pub mod plot;
pub mod recorder;
pub mod report;
pub mod roles;
pub mod run;
pub mod scale;
pub mod sched;
