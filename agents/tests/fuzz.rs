//! Fuzzing of what the agents and the estimator read from other processes: every peer `Info`
//! and `State` through the inbox's checks, and the steps themselves driven by arbitrary
//! observations, ticks (step, alive mask) and whatever peer content the checks let through.
//!
//! Properties: no panic; a message is accepted only when every check holds (known sender,
//! the step being fused, no duplicate, every number the receiver reads finite, the information
//! matrix symmetric PSD), and a refusal names its reason and, for a non-finite value, the field;
//! a refusal marks nothing as seen. Case counts: `tests/support/fuzz.rs`;
//! `docs/reliability.md`, "Fuzzing".

use proptest::prelude::*;
use proptest::strategy::ValueTree;
use standoff_agents::agent::Agent;
use standoff_agents::inbox::{Field, Reject, accept_info, accept_state};
use standoff_agents::step::{AgentStep, Estimator, EstimatorStep, FuseInput, Step};
use standoff_core::estimation::{Contribution, PSD_TOL};
use standoff_core::nalgebra::Vector2;
use standoff_core::sensor::Measurement;
use standoff_protocol::msg::{Info, MAX_AGENTS, Obs, State, state_flags};
use standoff_protocol::scenario::{FusionForm, SensorKind, embedded, load};

#[path = "../../tests/support/fuzz.rs"]
mod fuzz;
use fuzz::{config, wild_f64, wild_u32, wild_u64};

fn f2() -> impl Strategy<Value = [f64; 2]> {
    [wild_f64(), wild_f64()]
}

/// An information matrix: any numbers, or a plausible one (symmetric, maybe PSD).
fn info_matrix() -> impl Strategy<Value = [[f64; 2]; 2]> {
    prop_oneof![
        [f2(), f2()],
        (0.0..1e-2f64, 0.0..1e-2f64, -1e-3..1e-3f64).prop_map(|(a, d, b)| [[a, b], [b, d]]),
    ]
}

fn any_info() -> impl Strategy<Value = Info> {
    (
        wild_u64(),
        wild_u32(),
        prop_oneof![Just(0u32), Just(1u32), any::<u32>()],
        prop_oneof![f2(), (-1.0..1.0f64, -1.0..1.0f64).prop_map(|(a, b)| [a, b])],
        info_matrix(),
        f2(),
        f2(),
        prop_oneof![0..4u32, any::<u32>()],
    )
        .prop_map(|(step, sender, valid, i, info, origin, z, zflags)| Info {
            step,
            sender,
            valid,
            i,
            info,
            origin,
            z,
            zflags,
            _pad: 0,
        })
}

fn f4() -> impl Strategy<Value = [f64; 4]> {
    [wild_f64(), wild_f64(), wild_f64(), wild_f64()]
}

/// A covariance: any numbers, or a diagonal one (positive or not).
fn cov4() -> impl Strategy<Value = [[f64; 4]; 4]> {
    prop_oneof![
        [f4(), f4(), f4(), f4()],
        [-10.0..1e6f64, -10.0..1e6f64, -10.0..1e4f64, -10.0..1e4f64].prop_map(|d| {
            let mut c = [[0.0; 4]; 4];
            for i in 0..4 {
                c[i][i] = d[i];
            }
            c
        }),
    ]
}

fn any_state() -> impl Strategy<Value = State> {
    (
        (
            wild_u64(),
            wild_u32(),
            prop_oneof![0..32u32, any::<u32>()],
            wild_f64(),
            f2(),
        ),
        (wild_f64(), wild_f64(), wild_u64(), any_info()),
        (
            [f2(), f2()],
            prop_oneof![
                f4(),
                (-1e4..1e4f64, -1e4..1e4f64, -30.0..30.0f64, -30.0..30.0f64).prop_map(|(a, b, c, d)| [a, b, c, d])
            ],
            cov4(),
            prop_oneof![
                f4(),
                (-1e4..1e4f64, -1e4..1e4f64, -30.0..30.0f64, -30.0..30.0f64).prop_map(|(a, b, c, d)| [a, b, c, d])
            ],
            cov4(),
            any::<u32>(),
            any::<u32>(),
        ),
    )
        .prop_map(
            |(
                (step, sender, flags, phase, next),
                (u1, u2, team_step, info),
                (m, mean, cov, team_mean, team_cov, rejected, fused),
            )| State {
                step,
                sender,
                flags,
                phase,
                next,
                u1,
                u2,
                team_step,
                info,
                m,
                mean,
                cov,
                team_mean,
                team_cov,
                rejected,
                fused,
            },
        )
}

fn finite(v: &[f64]) -> bool {
    v.iter().all(|x| x.is_finite())
}

proptest! {
    #![proptest_config(config(32768))]

    /// Any `Info` against any step, swarm size and set of senders already seen.
    #[test]
    fn info_any_fields(m in any_info(), step in wild_u64(), n in wild_u32(), seen in any::<u64>()) {
        let mut after = seen;
        match accept_info(&m, step, n, &mut after) {
            Ok(content) => {
                prop_assert!(m.sender < n && (m.sender as usize) < MAX_AGENTS);
                prop_assert_eq!(m.step, step);
                prop_assert_eq!(seen & (1 << m.sender), 0, "a duplicate accepted");
                prop_assert_eq!(after, seen | (1 << m.sender));
                prop_assert_eq!(content.is_some(), m.valid != 0);
                if let Some(a) = content {
                    let iv = a.contribution.i();
                    let im = a.contribution.I();
                    prop_assert!(finite(iv.as_slice()) && finite(im.as_slice()) && finite(a.origin.as_slice()));
                    // Symmetric, and positive semidefinite within the relative tolerance the
                    // check allows (a rounding-sized negative diagonal beside a large one; the
                    // largest eigenvalue is at most twice the largest entry).
                    let scale = im.amax();
                    prop_assert!(im[(0, 1)] == im[(1, 0)], "{:?}", im);
                    prop_assert!(im[(0, 0)].min(im[(1, 1)]) >= -2.0 * PSD_TOL * scale, "{:?}", im);
                    prop_assert!(a.z.range.is_none_or(f64::is_finite) && a.z.bearing.is_none_or(f64::is_finite));
                }
            }
            Err(r) => {
                prop_assert_eq!(after, seen, "a refused message marked as seen");
                match r {
                    Reject::NonFinite(Field::I) => prop_assert!(!finite(&m.i)),
                    Reject::NonFinite(Field::Info) => prop_assert!(!finite(m.info.as_flattened())),
                    Reject::NonFinite(Field::Origin) => prop_assert!(!finite(&m.origin)),
                    Reject::NonFinite(Field::Z) => prop_assert!(!finite(&m.z)),
                    Reject::NonFinite(f) => prop_assert!(false, "an Info has no field {:?}", f),
                    Reject::UnknownSender => prop_assert!(m.sender >= n || m.sender as usize >= MAX_AGENTS),
                    Reject::Stale => prop_assert!(m.step < step),
                    Reject::Future => prop_assert!(m.step > step),
                    Reject::Duplicate => prop_assert!(seen & (1 << m.sender) != 0),
                    Reject::NotPsd => {}
                }
                prop_assert!(!r.name().is_empty());
            }
        }
    }

    /// Any `State` against any newest step and swarm size, with and without its track.
    #[test]
    fn state_any_fields(m in any_state(), latest in wild_u64(), n in wild_u32(), with_track in any::<bool>()) {
        match accept_state(&m, latest, n, with_track) {
            Ok(s) => {
                prop_assert!(m.sender < n && (m.sender as usize) < MAX_AGENTS);
                prop_assert!(s.step <= latest && s.step == m.step && s.sender == m.sender);
                prop_assert!((0.0..std::f64::consts::TAU).contains(&s.phase), "phase {}", s.phase);
                prop_assert_eq!(s.next.is_some(), m.flags & state_flags::HAS_NEXT != 0);
                prop_assert!(s.next.is_none_or(|p| finite(&p)));
                prop_assert_eq!(s.track.is_some(), with_track && m.flags & state_flags::HAS_TEAM != 0);
                if let Some(t) = s.track {
                    prop_assert!(t.step <= s.step && finite(&t.mean) && finite(t.cov.as_flattened()));
                    // The check made when the track is used: a Gaussian, or a refusal.
                    if let Ok(g) = t.gaussian() {
                        prop_assert!(finite(g.mean().as_slice()) && finite(g.cov().as_slice()));
                    }
                }
            }
            Err(r) => match r {
                Reject::NonFinite(Field::Phase) => prop_assert!(!m.phase.is_finite()),
                Reject::NonFinite(Field::Next) => prop_assert!(!finite(&m.next)),
                Reject::NonFinite(Field::TeamMean) => prop_assert!(!finite(&m.team_mean)),
                Reject::NonFinite(Field::TeamCov) => prop_assert!(!finite(m.team_cov.as_flattened())),
                Reject::NonFinite(f) => prop_assert!(false, "a State is not checked for {:?}", f),
                Reject::UnknownSender => prop_assert!(m.sender >= n || m.sender as usize >= MAX_AGENTS),
                Reject::Future => prop_assert!(m.step > latest || m.team_step > m.step),
                other => prop_assert!(false, "a State refused for {:?}", other),
            },
        }
    }
}

/// One thing that happens to a role's step between two answers.
#[derive(Debug, Clone)]
enum Event {
    /// A peer's `State`, through the inbox.
    Peer(Box<State>),
    /// The MEASURE half on an observation (latency 0).
    Measure(Obs),
    /// The FUSE half (latency 0) of a tick, with the `Info`s that passed the inbox.
    Fuse {
        step: u64,
        alive: u64,
        infos: Vec<Info>,
        missed: bool,
    },
    /// The whole step on an observation (latency 1), with the previous step's `Info`s.
    OneWake {
        obs: Obs,
        alive: u64,
        infos: Vec<Info>,
        missed: bool,
    },
}

fn any_obs(id: u32) -> impl Strategy<Value = Obs> {
    (
        prop_oneof![wild_u64(), 0..40u64],
        prop_oneof![Just(id), wild_u32()],
        prop_oneof![0..4u32, any::<u32>()],
        prop_oneof![
            [wild_f64(), wild_f64(), wild_f64()],
            (-2e3..2e3f64, -2e3..2e3f64, -7.0..7.0f64).prop_map(|(x, y, p)| [x, y, p]),
        ],
        prop_oneof![wild_f64(), -100.0..2000.0f64],
        prop_oneof![wild_f64(), -7.0..7.0f64],
    )
        .prop_map(|(step, agent, flags, pose, range, bearing)| Obs {
            step,
            agent,
            flags,
            pose,
            range,
            bearing,
        })
}

fn infos() -> impl Strategy<Value = Vec<Info>> {
    prop::collection::vec(any_info(), 0..4)
}

fn event(id: u32) -> impl Strategy<Value = Event> {
    prop_oneof![
        2 => any_state().prop_map(|m| Event::Peer(Box::new(m))),
        2 => any_obs(id).prop_map(Event::Measure),
        2 => (prop_oneof![wild_u64(), 0..40u64], any::<u64>(), infos(), any::<bool>())
            .prop_map(|(step, alive, infos, missed)| Event::Fuse { step, alive, infos, missed }),
        3 => (any_obs(id), any::<u64>(), infos(), any::<bool>())
            .prop_map(|(obs, alive, infos, missed)| Event::OneWake { obs, alive, infos, missed }),
    ]
}

/// The contributions the inbox lets through for step `k`, with their raw measurements.
fn accepted(infos: &[Info], k: u64, n: u32) -> (Vec<Contribution>, Vec<(Vector2<f64>, Measurement)>) {
    let mut seen = 0;
    let mut parts = Vec::new();
    let mut raw = Vec::new();
    let mut sorted: Vec<Info> = infos.iter().map(|m| Info { step: k, ..*m }).collect();
    sorted.sort_by_key(|m| m.sender);
    for m in &sorted {
        if let Ok(Some(a)) = accept_info(m, k, n, &mut seen) {
            parts.push(a.contribution);
            raw.push((a.origin, a.z));
        }
    }
    (parts, raw)
}

fn fuse_input<'a>(
    step: u64,
    alive: u64,
    parts: &'a [Contribution],
    raw: &'a [(Vector2<f64>, Measurement)],
    missed: bool,
) -> FuseInput<'a> {
    FuseInput {
        step,
        alive_mask: alive,
        parts,
        raw,
        missed,
        rejected: 0,
    }
}

/// The scenarios the steps are built from: the paper's, with each sensor and fusion form.
fn scenario(which: usize) -> standoff_protocol::scenario::Scenario {
    let mut s = load(embedded("paper").unwrap()).unwrap().with_agent_count(3);
    match which % 3 {
        0 => {}
        1 => {
            s.sensor.model = SensorKind::Bearing;
            s.estimator.fusion = FusionForm::Ekf;
        }
        _ => {
            s.sensor.model = SensorKind::Range;
            s.estimator.fusion = FusionForm::Ekf;
        }
    }
    s
}

proptest! {
    #![proptest_config(config(2048))]

    /// An agent's step through any sequence of observations, ticks and peer content the inbox
    /// accepts: it answers every time, for the step it was given, under its own id.
    #[test]
    fn agent_step_any_inputs(which in 0..3usize, id in 0..3u32, events in prop::collection::vec(event(1), 1..24)) {
        let s = scenario(which);
        let n = s.agents.len() as u32;
        let mut a = <Agent as AgentStep>::build(&s, id).unwrap();
        for e in events {
            match e {
                Event::Peer(m) => {
                    if let Ok(p) = accept_state(&m, u64::MAX, n, a.wants_peer_tracks(m.step)) {
                        Step::observe_peer(&mut a, p);
                    }
                }
                Event::Measure(o) => {
                    let _ = a.measure_obs(&o);
                }
                Event::Fuse { step, alive, infos, missed } => {
                    let (parts, raw) = accepted(&infos, step, n);
                    let st = a.answer(&fuse_input(step, alive, &parts, &raw, missed));
                    prop_assert_eq!((st.step, st.sender), (step, id));
                }
                Event::OneWake { obs, alive, infos, missed } => {
                    let (parts, raw) = accepted(&infos, obs.step.saturating_sub(1), n);
                    let (_, st) = a.one_wake(&obs, &fuse_input(obs.step, alive, &parts, &raw, missed));
                    prop_assert_eq!((st.step, st.sender), (obs.step, id));
                }
            }
        }
    }

    /// The estimator's step through any sequence of ticks and peer content: it predicts to
    /// any step and publishes a track or a typed error, never a panic; a track is finite.
    #[test]
    fn estimator_step_any_inputs(which in 0..3usize, events in prop::collection::vec(event(0), 1..24)) {
        let s = scenario(which);
        let n = s.agents.len() as u32;
        let mut e = <Estimator as EstimatorStep>::build(&s).unwrap();
        for ev in events {
            match ev {
                Event::Peer(m) => {
                    if let Ok(p) = accept_state(&m, u64::MAX, n, e.wants_peer_tracks(m.step)) {
                        Step::observe_peer(&mut e, p);
                    }
                }
                Event::Measure(o) => {
                    let _ = e.predict(o.step, |_| {});
                }
                Event::Fuse { step, alive, infos, missed } | Event::OneWake { obs: Obs { step, .. }, alive, infos, missed } => {
                    let (parts, raw) = accepted(&infos, step, n);
                    if let Ok(t) = e.track(&fuse_input(step, alive, &parts, &raw, missed)) {
                        prop_assert_eq!(t.step, step);
                        prop_assert!(finite(&t.mean) && finite(t.cov.as_flattened()), "{:?}", t);
                    }
                }
            }
        }
    }
}

/// The generators reach messages the inbox accepts often enough for the step targets above to
/// see real content, not only refusals.
#[test]
fn the_generators_reach_accepted_messages() {
    let mut runner = proptest::test_runner::TestRunner::new(config(1));
    let mut accepted_states = 0;
    let mut accepted_infos = 0;
    for _ in 0..2000 {
        let m = any_state().new_tree(&mut runner).unwrap().current();
        if accept_state(&m, u64::MAX, 64, true).is_ok() {
            accepted_states += 1;
        }
        let i = any_info().new_tree(&mut runner).unwrap().current();
        let mut seen = 0;
        if matches!(accept_info(&i, i.step, 64, &mut seen), Ok(Some(_))) {
            accepted_infos += 1;
        }
    }
    assert!(
        accepted_states > 20 && accepted_infos > 20,
        "{accepted_states} states, {accepted_infos} infos"
    );
}
