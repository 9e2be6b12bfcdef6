//! The standoff wire: message structs, service names and QoS, run ids, and the scenario schema
//! with its two-stage validation. Every process links this one crate, so every process agrees
//! on names, types and limits.
#![deny(unsafe_code)] // one call, in `service::remove_run_leftovers`

pub mod exit;
pub mod log;
pub mod msg;
pub mod scenario;
pub mod service;
pub mod startup;
pub mod timing;
pub mod topic;
