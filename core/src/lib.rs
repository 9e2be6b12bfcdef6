//! Pure mathematics of cooperative standoff tracking (the method of *Cooperative Standoff
//! Tracking of Uncertain Moving Targets using Active Robot Networks*, read with the errata in
//! `docs/paper-errata.md`).
//!
//! Invariants of this crate: no IO, no clock, no RNG construction, no `unsafe`, no iceoryx2.
//! Randomness enters only as caller-supplied standard-normal draws; time only as `dt`/`ts`
//! arguments. Every public function cites the equation it implements.
//!
//! State order of the target everywhere in this crate: `[x, y, vx, vy]` (Section IV of the
//! paper; erratum 5), so `P(0..2, 0..2)` is the position block.
#![forbid(unsafe_code)]

pub mod angle;
pub mod ellipse;
pub mod estimation;
pub mod field;
pub mod kinematics;
pub mod phase;
pub mod sensor;

pub use nalgebra;
