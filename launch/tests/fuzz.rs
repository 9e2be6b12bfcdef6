//! Fuzzing of the command line's scenario options (`--agents`, `--fault`, `--duration`,
//! `--latency`, `--seed`, a scenario file at and over the size limit) through the one function
//! every command uses (`run::load_scenario`), and of the recorder's statistics over any
//! telemetry rows and events it may receive (`report::Accumulator`).
//!
//! Properties: no panic; every error is one line, names the option or the TOML path, and
//! nothing invalid is accepted; a file over the limit is refused unparsed; the statistics of
//! any rows, however forged, come out without a panic. Case counts: `tests/support/fuzz.rs`;
//! `docs/reliability.md`, "Fuzzing".

use proptest::prelude::*;
use proptest::strategy::ValueTree;
use standoff_launch::cli::ScenarioArgs;
use standoff_launch::report::Accumulator;
use standoff_launch::run::{MAX_SCENARIO_BYTES, load_scenario};
use standoff_protocol::msg::{MAX_AGENTS, TelemetryRow, WorldEvent};
use standoff_protocol::scenario::{EMBEDDED, embedded, load};

#[path = "../../tests/support/counting_alloc.rs"]
mod counting_alloc;
#[path = "../../tests/support/fuzz.rs"]
mod fuzz;
use counting_alloc::memory;
use fuzz::{config, wild_f64, wild_u32, wild_u64};

fn fault_word() -> impl Strategy<Value = String> {
    prop_oneof![
        any::<String>(),
        (
            0.0..400.0f64,
            prop::sample::select(vec!["kill", "restart", "stop", "continue", "drop", "x"]),
            0..70u32
        )
            .prop_map(|(at, a, i)| format!("{at}:{a}:agent:{i}")),
        (wild_f64(), 0..3u32, wild_f64(), wild_f64()).prop_map(|(at, i, s, d)| format!("{at}:drop:agent:{i}:{s}:{d}")),
        Just("10:kill:estimator".to_owned()),
    ]
}

fn args() -> impl Strategy<Value = ScenarioArgs> {
    (
        prop_oneof![
            Just(None),
            prop::sample::select(EMBEDDED.iter().map(|(n, _)| Some((*n).to_owned())).collect::<Vec<_>>()),
        ],
        prop::option::of(wild_u64()),
        prop::option::of(prop_oneof![any::<usize>(), 0..=70usize, Just(usize::MAX)]),
        prop::collection::vec(fault_word(), 0..4),
        prop::option::of(prop_oneof![wild_f64(), 1.0..1e4f64]),
        any::<bool>(),
        prop::option::of(prop_oneof![0..3u32, wild_u32()]),
    )
        .prop_map(
            |(scenario, seed, agents, faults, duration, realtime, latency)| ScenarioArgs {
                scenario,
                seed,
                agents,
                faults,
                duration,
                realtime,
                latency,
            },
        )
}

proptest! {
    #![proptest_config(config(4096))]

    /// Any combination of the options on an embedded scenario.
    #[test]
    fn scenario_options_any_values(a in args()) {
        let (r, m) = memory(|| load_scenario(&a));
        // `--agents` is checked before the robots are made: nothing proportional to its value.
        prop_assert!(m.largest < 4 << 20 && m.peak < 16 << 20, "{:?} for {:?}", m, a.agents);
        match r {
            Ok(s) => {
                prop_assert_eq!(s.validate(), Ok(()));
                if let Some(n) = a.agents {
                    prop_assert_eq!(s.agents.len(), n);
                }
            }
            Err(lines) => {
                prop_assert!(!lines.is_empty());
                for l in &lines {
                    prop_assert!(!l.is_empty() && !l.contains(['\n', '\r']), "{:?}", l);
                }
                if let Some(n) = a.agents.filter(|n| *n == 0 || *n > MAX_AGENTS) {
                    prop_assert!(lines.iter().any(|l| l.starts_with(&format!("--agents {n}"))), "{:?}", lines);
                }
            }
        }
    }
}

proptest! {
    #![proptest_config(config(32))]

    /// A scenario file of any size around the limit: up to it, parsed; beyond it, refused with
    /// its name before it is parsed (a parser holds many times a file's size).
    #[test]
    fn scenario_file_around_the_size_limit(extra in -64i64..64, comment in any::<bool>()) {
        let base = embedded("paper").unwrap();
        let len = (MAX_SCENARIO_BYTES as i64 + extra) as usize;
        let fill = len.saturating_sub(base.len() + 2);
        let text = if comment {
            format!("{base}\n#{}", "x".repeat(fill))
        } else {
            format!("{base}\n{}", " ".repeat(fill + 1))
        };
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("big.toml");
        std::fs::write(&path, &text).unwrap();
        let a = ScenarioArgs { scenario: Some(path.display().to_string()), ..ScenarioArgs::default() };
        let r = load_scenario(&a);
        if text.len() as u64 > MAX_SCENARIO_BYTES {
            let lines = r.unwrap_err();
            prop_assert!(lines.len() == 1 && lines[0].contains("larger than"), "{:?}", lines);
        } else {
            prop_assert_eq!(r.unwrap(), load(base).unwrap());
        }
    }
}

fn f4() -> impl Strategy<Value = [f64; 4]> {
    [wild_f64(), wild_f64(), wild_f64(), wild_f64()]
}

fn any_row() -> impl Strategy<Value = TelemetryRow> {
    (
        (
            prop_oneof![wild_u64(), 0..400u64],
            wild_f64(),
            wild_u32(),
            prop_oneof![0..2u32, any::<u32>()],
        ),
        (
            [wild_f64(), wild_f64(), wild_f64()],
            [wild_f64(), wild_f64()],
            f4(),
            f4(),
        ),
        (
            [f4(), f4(), f4(), f4()],
            [[wild_f64(), wild_f64()], [wild_f64(), wild_f64()]],
            wild_f64(),
        ),
        (any::<u32>(), any::<u32>(), any::<u32>(), wild_u64(), f4()),
    )
        .prop_map(
            |(
                (step, t, agent, alive),
                (pose, u, target, est),
                (cov, m, phase),
                (flags, rejected, fused, team_step, team),
            )| {
                TelemetryRow {
                    step,
                    t,
                    agent,
                    alive,
                    pose,
                    u,
                    target,
                    est,
                    cov,
                    m,
                    phase,
                    flags,
                    rejected,
                    fused,
                    _pad: 0,
                    team_step,
                    team,
                    team_cov: cov,
                }
            },
        )
}

fn any_event() -> impl Strategy<Value = WorldEvent> {
    (
        wild_u64(),
        wild_f64(),
        prop_oneof![0..8u32, any::<u32>()],
        wild_u32(),
        prop_oneof![0..4u32, any::<u32>()],
        any::<u32>(),
    )
        .prop_map(|(step, t, kind, node, fault, detail)| WorldEvent {
            step,
            t,
            kind,
            node,
            fault,
            detail,
        })
}

proptest! {
    #![proptest_config(config(4096))]

    /// Any telemetry slices, tracks and events, in any order, into the recorder's statistics,
    /// and the summary of them.
    #[test]
    fn recorder_statistics_any_rows(
        which in 0..EMBEDDED.len(),
        slices in prop::collection::vec(prop::collection::vec(any_row(), 0..5), 0..12),
        events in prop::collection::vec(any_event(), 0..6),
        tracks in prop::collection::vec((f4(), wild_f64()), 0..6),
    ) {
        let s = load(EMBEDDED[which].1).unwrap();
        let mut acc = Accumulator::new(&s);
        for rows in &slices {
            acc.add_step(rows);
        }
        for e in events {
            acc.add_event(e);
        }
        for (t, at) in tracks {
            acc.add_track([t[0], t[1]], [t[2], t[3]], at);
        }
        let summary = acc.finish("fuzz", "finished", &s);
        prop_assert_eq!(summary.agents.len(), s.agents.len());
    }
}

/// Regression (found by reading `Accumulator::add_step` for `recorder_statistics_any_rows`): a
/// row of step 2^64 - 1 followed by another overflowed the count of missing steps
/// (`last + 1`): a panic with overflow checks (`cargo test` without `--release`), a wrapped
/// count without (checked: the old code counts 0 here).
#[test]
fn a_row_of_the_last_possible_step_does_not_overflow_the_missing_count() {
    let s = load(embedded("paper").unwrap()).unwrap();
    let mut acc = Accumulator::new(&s);
    let mut runner = proptest::test_runner::TestRunner::new(config(1));
    let row = any_row().new_tree(&mut runner).unwrap().current();
    acc.add_step(&[TelemetryRow { step: 3, ..row }]);
    acc.add_step(&[TelemetryRow { step: u64::MAX, ..row }]);
    acc.add_step(&[TelemetryRow { step: 5, ..row }]);
    let summary = acc.finish("fuzz", "finished", &s);
    assert_eq!(summary.missing_steps, u64::MAX - 4);
}
