//! The world simulator: the truth ([`world`]), what it relays between the agents ([`relay`]) and
//! the process that owns the lockstep clock ([`shell`]).
#![forbid(unsafe_code)]

pub mod relay;
pub mod shell;
pub mod world;
