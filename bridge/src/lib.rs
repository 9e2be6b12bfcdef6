//! Where the protocol's types meet the core's: every conversion between a wire message and
//! core values ([`wire`]) and the mapping of a validated scenario to the core's parameters
//! ([`scenario`]), each written once and used by every role.
//!
//! Deliberately not here: validation of a peer's message (finite, PSD, stale, duplicate), which
//! is the receivers' trust boundary (`agents/src/inbox.rs`), and the roles' own parameter types
//! (the agents assemble theirs from [`scenario`]). The protocol and the core cannot hold these
//! conversions themselves: neither depends on the other, and the orphan rule keeps `From`
//! impls out of every third crate, so they are plain functions.
#![forbid(unsafe_code)]

pub mod scenario;
pub mod wire;
