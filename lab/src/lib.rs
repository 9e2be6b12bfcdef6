//! The lab: the experiments run on the product, never inside it. `standoff scale` measures the
//! swarm against its floors (the real roles running their null step, the in-process harness of
//! the real step functions, the bare iceoryx2 barrier that measures the host), `standoff mc`
//! runs seeds and compares the estimates with their bound, `standoff soak` drives random
//! faults against whole swarms and checks invariants after each run; [`stats`] is their one home for
//! percentiles and RMS.
//!
//! The product crates (launcher, roles, recorder) do not depend on this one; it reaches them
//! only through their public functions and the `standoff` command line.
#![deny(unsafe_code)]

pub mod barrier;
pub mod cli;
pub mod compute;
pub mod harness;
pub mod mc;
pub mod scale;
pub mod soak;
pub mod stats;
