//! The robot agent and the estimator: pure step functions ([`agent`], [`filter`], [`inbox`],
//! [`link`], [`peers`]), the step traits the shells run them through, with the null step of the
//! IPC floor ([`step`]), and the thin process shells that move their messages over iceoryx2
//! ([`shell`]).
#![forbid(unsafe_code)]

pub mod agent;
pub mod config;
pub mod filter;
pub mod inbox;
pub mod link;
pub mod peers;
pub mod profile;
pub mod shell;
pub mod step;
