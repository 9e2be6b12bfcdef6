//! The world simulator: the truth ([`world`]) or the null step's nothing ([`physics`]), what
//! it relays between the agents ([`relay`]), who takes part ([`membership`]), which faults
//! are due ([`fault_plan`]) and the process that owns the lockstep clock ([`shell`]).
#![forbid(unsafe_code)]

pub mod fault_plan;
pub mod membership;
pub mod owners;
pub mod physics;
pub mod relay;
pub mod shell;
pub mod world;
