//! What every fuzz test shares (`protocol/tests/fuzz.rs`, `agents/tests/fuzz.rs`,
//! `sim-world/tests/fuzz.rs`, `launch/tests/fuzz.rs` include this file with `#[path]`): the
//! case count and the values that break numeric code. `docs/reliability.md`, "Fuzzing".
//!
//! Each target runs its own default number of cases, chosen so that the whole fuzz suite takes
//! well under a minute on two cores in release. `STANDOFF_FUZZ_SCALE=K` runs K times every
//! target's default (the long run: K = 6 is about 1.2 million cases in all), and proptest's own
//! `PROPTEST_CASES=N` runs N cases of every target (slow targets, the ones that parse a megabyte
//! per case, then take as many as the fast ones). Failures are not persisted to files: proptest
//! prints the shrunk input, which goes into a regression test beside the fix.

#![allow(dead_code)] // each including test binary uses what it needs

use proptest::prelude::*;
use proptest::test_runner::Config;

/// The configuration of a target that runs `default_cases` (times `STANDOFF_FUZZ_SCALE`), or
/// `PROPTEST_CASES` when that is set.
pub fn config(default_cases: u32) -> Config {
    let mut c = Config {
        failure_persistence: None,
        ..Config::default()
    };
    if std::env::var_os("PROPTEST_CASES").is_none() {
        let scale = std::env::var("STANDOFF_FUZZ_SCALE").map_or(1, |v| {
            v.trim()
                .parse::<u32>()
                .unwrap_or_else(|_| panic!("STANDOFF_FUZZ_SCALE={v:?}: not a whole number"))
        });
        c.cases = default_cases.saturating_mul(scale);
    }
    c
}

/// Any `f64`, the troublesome ones often: NaN, both infinities, both zeros, the extremes, the
/// subnormals, and ordinary magnitudes.
pub fn wild_f64() -> impl Strategy<Value = f64> {
    prop_oneof![
        3 => any::<f64>(),
        2 => -1.0e4..1.0e4f64,
        1 => Just(f64::NAN),
        1 => Just(f64::INFINITY),
        1 => Just(f64::NEG_INFINITY),
        1 => Just(0.0),
        1 => Just(-0.0),
        1 => Just(f64::MAX),
        1 => Just(f64::MIN),
        1 => Just(f64::MIN_POSITIVE),
        1 => Just(5.0e-324),
        1 => Just(1.0e300),
    ]
}

/// Any `u64`, with the edges often: 0, 1, small, near `u32::MAX` and `u64::MAX`.
pub fn wild_u64() -> impl Strategy<Value = u64> {
    prop_oneof![
        2 => any::<u64>(),
        2 => 0..16u64,
        1 => Just(u64::MAX),
        1 => Just(u64::MAX - 1),
        1 => Just(u64::from(u32::MAX)),
        1 => 0..400u64,
    ]
}

/// Any `u32`, with the edges often: ids around 64 (the wire's mask width), the role ids,
/// `u32::MAX`.
pub fn wild_u32() -> impl Strategy<Value = u32> {
    prop_oneof![
        2 => any::<u32>(),
        3 => 0..8u32,
        1 => 60..70u32,
        1 => Just(1000u32),
        1 => Just(2000u32),
        1 => Just(3000u32),
        1 => Just(u32::MAX),
    ]
}
