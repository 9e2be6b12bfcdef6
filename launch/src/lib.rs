//! The product: the command line of the swarm and its roles, the launcher and supervisor, the
//! recorder, the run's report and figures. The `standoff` binary adds the lab's experiments
//! (`standoff-lab`), which this crate does not depend on.
#![deny(unsafe_code)] // one FFI call, in `sched`

pub mod cli;
pub mod decimal;
pub mod interrupt;
pub mod mcap_log;
pub mod plot;
pub mod procs;
pub mod recorder;
pub mod report;
pub mod roles;
pub mod run;
pub mod salvage;
pub mod sched;
pub mod telemetry;
