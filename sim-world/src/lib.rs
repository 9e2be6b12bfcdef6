//! The world simulator: the truth ([`world`]) and the process that owns the lockstep clock
//! ([`shell`]).
#![forbid(unsafe_code)]

pub mod shell;
pub mod world;
