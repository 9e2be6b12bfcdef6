//! Faults with real processes: planned kills, restarts, an estimator kill, an unplanned
//! `kill -9` from outside, lossy links, and a rogue process sending bad messages; each at both
//! `[comms] latency` values (`both_latencies!`).

mod common;

use std::collections::BTreeMap;
use std::time::{Duration, Instant};

use common::*;
use iceoryx2::prelude::PayloadHeader;
use standoff_bridge::wire;
use standoff_protocol::msg::{Info, State, Tick};
use standoff_protocol::service::{self, Qos, RunId};
use standoff_protocol::topic;

type Rows = Vec<BTreeMap<String, f64>>;

both_latencies!(
    killing_one_of_four_agents_leaves_a_working_three_agent_swarm,
    a_restarted_agent_rejoins_and_the_formation_recovers,
    killing_the_estimator_changes_nothing_for_the_agents,
    an_unplanned_kill_minus_9_is_noticed_and_the_run_goes_on,
    lossy_links_keep_every_agent_consistent,
    a_rogue_process_cannot_break_the_fusion,
    an_impostor_first_does_not_steer_the_robot,
    duplicated_messages_are_counted_once,
    a_stopped_agent_that_is_never_continued_ends_stopped,
    a_stopped_agent_is_excluded_and_rejoins_when_continued,
    a_continued_agent_takes_the_current_track_and_flies_back_to_its_pattern,
    an_agent_stopped_from_outside_asks_and_gets_back_in,
    killing_the_world_ends_the_run_cleanly,
);

/// Phase-gap RMS error (deg) of the alive agents at each step, over `[t0, t1]`, averaged.
fn mean_gap_error(rows: &Rows, t0: f64, t1: f64) -> f64 {
    let mut by: BTreeMap<i64, Vec<f64>> = BTreeMap::new();
    for r in rows
        .iter()
        .filter(|r| r["alive"] == 1.0 && r["phase"].is_finite() && r["t"] >= t0 && r["t"] <= t1)
    {
        by.entry(r["step"] as i64).or_default().push(r["phase"]);
    }
    let errs: Vec<f64> = by
        .values()
        .map(|ph| {
            let mut ph = ph.clone();
            ph.sort_by(f64::total_cmp);
            let n = ph.len();
            let want = if n >= 3 {
                std::f64::consts::TAU / n as f64
            } else {
                std::f64::consts::FRAC_PI_2
            };
            let gaps = (0..n).map(|i| (ph[(i + 1) % n] - ph[i]).rem_euclid(std::f64::consts::TAU));
            (gaps.map(|g| (g - want).powi(2)).sum::<f64>() / n as f64)
                .sqrt()
                .to_degrees()
        })
        .collect();
    errs.iter().sum::<f64>() / errs.len().max(1) as f64
}

/// RMS position error of the alive agents over `[t0, t1]`.
fn rms_error(rows: &Rows, t0: f64, t1: f64) -> f64 {
    let e: Vec<f64> = rows
        .iter()
        .filter(|r| r["alive"] == 1.0 && r["t"] >= t0 && r["t"] <= t1)
        .map(|r| (r["est_x"] - r["target_x"]).powi(2) + (r["est_y"] - r["target_y"]).powi(2))
        .collect();
    (e.iter().sum::<f64>() / e.len().max(1) as f64).sqrt()
}

fn min_alive_separation(rows: &Rows) -> f64 {
    rows.iter()
        .filter(|r| r["alive"] == 1.0)
        .map(|r| r["separation"])
        .fold(f64::INFINITY, f64::min)
}

fn fate(summary: &serde_json::Value, id: usize) -> String {
    summary["agents"][id]["fate"].as_str().unwrap_or("").to_owned()
}

fn killing_one_of_four_agents_leaves_a_working_three_agent_swarm() {
    let tmp = tempdir();
    let base3 = run_swarm(tmp.path(), "base3", &["--agents", "3", "--quiet"]);
    let kill = run_swarm(
        tmp.path(),
        "kill4",
        &["--agents", "4", "--fault", "120:kill:agent:2", "--quiet"],
    );
    base3.assert_ok();
    kill.assert_ok();
    let s = kill.summary();
    assert_eq!(s["outcome"], "finished");
    assert_eq!(fate(&s, 2), "lost");
    assert!(
        s["events"]
            .as_array()
            .unwrap()
            .iter()
            .any(|e| e["kind"] == "agent_lost" && e["t"] == 120.0)
    );
    let rows = kill.telemetry();
    // Agent 2 answers no more after the kill.
    assert!(
        rows.iter()
            .filter(|r| r["agent"] == 2.0 && r["t"] > 120.0)
            .all(|r| r["alive"] == 0.0)
    );
    let after = mean_gap_error(&rows, 270.0, 300.0);
    let three = mean_gap_error(&base3.telemetry(), 270.0, 300.0);
    eprintln!("gap error 150 s after the kill {after:.1} deg; 3-agent run {three:.1} deg");
    assert!(
        after <= (1.5 * three).max(three + 10.0),
        "survivors did not re-space: {after:.1} vs {three:.1} deg"
    );
    // The survivors estimate as a three-agent swarm does (same seed): the dead agent's
    // information is gone, nothing else.
    let post = rms_error(&rows, 150.0, 300.0);
    let base = rms_error(&base3.telemetry(), 150.0, 300.0);
    eprintln!("rms position error after the kill {post:.1} m; 3-agent run {base:.1} m");
    assert!(
        post <= 1.2 * base,
        "estimate degraded too much: {post:.1} vs {base:.1} m"
    );
    let sep = min_alive_separation(&rows);
    assert!(sep > 250.0, "a robot came within {sep:.1} m of the target");
}

fn a_restarted_agent_rejoins_and_the_formation_recovers() {
    let tmp = tempdir();
    let base4 = run_swarm(tmp.path(), "base4", &["--agents", "4", "--duration", "400", "--quiet"]);
    let rs = run_swarm(
        tmp.path(),
        "restart",
        &[
            "--agents",
            "4",
            "--duration",
            "400",
            "--fault",
            "120:kill:agent:2",
            "--fault",
            "150:restart:agent:2",
            "--quiet",
        ],
    );
    base4.assert_ok();
    rs.assert_ok();
    let s = rs.summary();
    assert_eq!(fate(&s, 2), "restarted", "{s}");
    let rows = rs.telemetry();
    assert!(
        rows.iter()
            .any(|r| r["agent"] == 2.0 && r["t"] > 150.0 && r["alive"] == 1.0)
    );
    // Within 200 s of the restart the four are back at the 4-agent gap-error level.
    let after = mean_gap_error(&rows, 330.0, 350.0);
    let four = mean_gap_error(&base4.telemetry(), 330.0, 350.0);
    eprintln!("gap error 180-200 s after the restart {after:.1} deg; undisturbed 4-agent run {four:.1} deg");
    assert!(
        after <= (1.5 * four).max(four + 10.0),
        "formation did not recover: {after:.1} vs {four:.1} deg"
    );
    // The rejoined agent took the track from its peers: its error is like theirs.
    let of = |a: f64| -> Rows { rows.iter().filter(|r| r["agent"] == a).cloned().collect() };
    let e2 = rms_error(&of(2.0), 160.0, 400.0);
    let peers = rms_error(&of(0.0), 160.0, 400.0);
    eprintln!("rms position error after the restart: agent 2 {e2:.1} m, agent 0 {peers:.1} m");
    assert!(
        e2 <= 1.1 * peers,
        "rejoined agent's estimate: {e2:.1} m, its peer's {peers:.1} m"
    );
    // Its robot held its last command while it was stopped (and may have drifted close to
    // the target); once back it flies out to its pattern, and the others never came close.
    let settled: Rows = rows
        .iter()
        .filter(|x| x["agent"] != 1.0 || x["t"] >= 150.0)
        .cloned()
        .collect();
    assert!(min_alive_separation(&settled) > 250.0);
}

fn killing_the_estimator_changes_nothing_for_the_agents() {
    let tmp = tempdir();
    let a = run_swarm(tmp.path(), "estA", &["--seed", "5", "--quiet"]);
    let b = run_swarm(
        tmp.path(),
        "estB",
        &["--seed", "5", "--fault", "50:kill:estimator", "--quiet"],
    );
    a.assert_ok();
    b.assert_ok();
    assert_eq!(
        a.telemetry_bytes(),
        b.telemetry_bytes(),
        "the agents' telemetry changed when the estimator was killed"
    );
    let s = b.summary();
    assert!(
        s["events"]
            .as_array()
            .unwrap()
            .iter()
            .any(|e| e["kind"] == "estimator_lost")
    );
}

fn an_unplanned_kill_minus_9_is_noticed_and_the_run_goes_on() {
    let tmp = tempdir();
    let Started { run, dir, child } = start_swarm(tmp.path(), "kill9", &["--agents", "4", "--duration", "12000"]);
    let t0 = Instant::now();
    let mut victim = None;
    while victim.is_none() && t0.elapsed() < Duration::from_secs(30) {
        if pid_of(&run, "world").is_some() {
            victim = pid_of(&run, "agent-1");
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    let victim = victim.expect("agent-1 appeared");
    // Kill it only once the run is stepping (rows in the telemetry): before the world has
    // taken agent 1 in, the kill is a failed start-up (exit 4), not a loss in flight.
    let tele = dir.join("telemetry.csv");
    while std::fs::read(&tele).map_or(0, |b| b.iter().filter(|&&c| c == b'\n').count()) < 20 {
        assert!(t0.elapsed() < Duration::from_secs(60), "the run never started stepping");
        std::thread::sleep(Duration::from_millis(10));
    }
    nix::sys::signal::kill(
        nix::unistd::Pid::from_raw(victim as i32),
        nix::sys::signal::Signal::SIGKILL,
    )
    .unwrap();
    let out = wait_with_watchdog(child, Duration::from_secs(120));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    assert_no_leftovers(&run);
    let r = RunResult::from_output(run, dir, &out);
    let s = r.summary();
    assert_eq!(s["outcome"], "finished");
    assert_eq!(fate(&s, 1), "lost", "{s}");
    let lost = s["events"]
        .as_array()
        .unwrap()
        .iter()
        .find(|e| e["kind"] == "agent_lost")
        .expect("a loss event");
    assert!(lost["fault"].is_null(), "an unplanned loss has no fault index");
    for i in [0, 2, 3] {
        assert_eq!(fate(&s, i), "ok");
        assert!(s["agents"][i]["final_position_error"].as_f64().unwrap() < 100.0);
    }
}

/// Average 2-dof position NEES per agent over settled steps, pooled over runs.
fn position_nees(runs: &[RunResult]) -> BTreeMap<i64, f64> {
    let mut acc: BTreeMap<i64, (f64, f64)> = BTreeMap::new();
    for r in runs {
        for row in r.telemetry().iter().filter(|r| r["alive"] == 1.0 && r["t"] >= 100.0) {
            let (ex, ey) = (row["est_x"] - row["target_x"], row["est_y"] - row["target_y"]);
            let (a, b, c) = (row["p_xx"], row["p_xy"], row["p_yy"]);
            let n = (c * ex * ex - 2.0 * b * ex * ey + a * ey * ey) / (a * c - b * b);
            let e = acc.entry(row["agent"] as i64).or_default();
            e.0 += n;
            e.1 += 1.0;
        }
    }
    acc.into_iter().map(|(k, (s, n))| (k, s / n)).collect()
}

fn lossy_links_keep_every_agent_consistent() {
    let tmp = tempdir();
    // Truth with process noise (q = 1, the filter's own), so that NEES measures consistency.
    let paper = String::from_utf8(standoff(&["scenario", "paper"], Duration::from_secs(10)).stdout).unwrap();
    let text = paper.replacen("q = 0.0 ", "q = 1.0 ", 1);
    assert_ne!(text, paper, "the target's process noise was set");
    let path = tmp.path().join("q1.toml");
    std::fs::write(&path, text).unwrap();
    let p = path.display().to_string();
    // The same seeds with and without 20 % loss of agent 1's messages from t = 100 s.
    let runs_of = |tag: &str, faults: &[&str]| -> Vec<RunResult> {
        (1..=5)
            .map(|seed: u32| {
                let s = seed.to_string();
                let args = [&[p.as_str(), "--agents", "4", "--seed", &s, "--quiet"][..], faults].concat();
                let r = run_swarm(tmp.path(), tag, &args);
                r.assert_ok();
                r
            })
            .collect()
    };
    let clean = position_nees(&runs_of("nodrop", &[]));
    let runs = runs_of("drop", &["--fault", "100:drop:agent:1:0.2:100"]);
    let lossy = position_nees(&runs);
    eprintln!("average position NEES per agent without loss {clean:?}, with 20 % loss {lossy:?}");
    for (a, n) in &lossy {
        // Losing information may only cost accuracy the filter knows of. A receiver that
        // counted one of the four agents' information twice would claim about 5/4 of the
        // information it has, and its NEES would rise by about a quarter; the same seeds
        // without loss differ from these by 1-3 %.
        let c = clean[a];
        assert!(n.is_finite() && *n > 0.0, "agent {a}: NEES {n}");
        assert!(*n <= 1.15 * c, "agent {a}: NEES {n:.2} with losses, {c:.2} without");
    }
    // The losses really happened: somebody was degraded.
    assert!(runs.iter().any(|r| {
        r.telemetry()
            .iter()
            .any(|row| row["degraded"] == 1.0 && row["t"] > 101.0)
    }));
}

/// An information message as a rogue would forge it (plausible raw-measurement fields).
fn rogue_info(step: u64, sender: u32, i: [f64; 2], info: [[f64; 2]; 2]) -> Info {
    Info {
        step,
        sender,
        valid: 1,
        i,
        info,
        origin: [0.0, 0.0],
        z: [300.0, 1.0],
        zflags: 3,
        _pad: 0,
    }
}

/// A rogue's radio packet of latency 1: a `State` whose header is `(step, sender)` (phase
/// `phase`) carrying `info`.
fn rogue_state(step: u64, sender: u32, phase: f64, info: Info) -> State {
    let mut s = wire::state_message(
        step,
        sender,
        &wire::Answer {
            u1: 20.0,
            u2: 0.0,
            phase,
            M: standoff_core::nalgebra::Matrix2::identity(),
            posterior: None,
            degraded: false,
            reads_peer_tracks: false,
            fused: 0,
            next: None,
            team: None,
        },
        0,
    );
    s.info = info;
    s
}

/// Runs a rogue publisher (node `rogue` of this test process) on the run's info and state
/// services while `standoff run` runs, and with `forge_world` on the world's own: a STOP tick
/// and a forged state relay at every step. It listens on the swarm's wake-up as the agents do, so
/// what it sends for a step is on the uplink as soon as the agents are woken, before any of
/// them has computed its answer.
fn with_rogue<F: Fn(&Tick) -> (Vec<Info>, Vec<State>)>(
    run: &str,
    n_agents: usize,
    child: std::process::Child,
    forge_world: bool,
    make: F,
) -> std::process::Output {
    let id = RunId::new(run).unwrap();
    wait_for_node(run, "world");
    let node = service::create_node(&id, "rogue").unwrap();
    let qos = Qos::for_swarm(n_agents);
    let boot = Qos::for_swarm(standoff_protocol::msg::MAX_AGENTS);
    let inbox = service::Inbox::new(&node, &id, service::names::EV_SWARM, boot.slots, &boot).unwrap();
    let info = topic::INFO.publisher(&node, &id, &qos).unwrap();
    let state = topic::STATE.publisher(&node, &id, &qos).unwrap();
    let ticks = topic::TICK.subscriber(&node, &id, &qos).unwrap();
    // The world's own services, which only the world may write: a forged STOP tick and forged
    // relays of every step (the agents, the estimator and the recorder must ignore them).
    let fake_ticks = topic::TICK.publisher(&node, &id, &qos).unwrap();
    let fake_relay = topic::STATE_RELAY.publisher(&node, &id, &qos, 8).unwrap();
    let mut child = child;
    let limit = Instant::now() + Duration::from_secs(120);
    loop {
        while let Ok(Some(t)) = ticks.receive() {
            if t.header().node_id().value() == node.id().value() {
                continue;
            }
            let (infos, states) = make(&t);
            for m in &infos {
                let _ = info.send_copy(*m);
            }
            for m in &states {
                let _ = state.send_copy(*m);
            }
            if forge_world && t.step > 3 {
                let mut stop = *t;
                stop.kind = standoff_protocol::msg::tick_kind::STOP;
                let _ = fake_ticks.send_copy(stop);
                if let Ok(s) = fake_relay.loan_slice_uninit(states.len().min(8)) {
                    let _ = s.write_from_slice(&states[..states.len().min(8)]).send();
                }
            }
        }
        if let Ok(Some(_)) = child.try_wait() {
            break;
        }
        assert!(Instant::now() < limit, "watchdog: run with rogue did not finish");
        let _ = inbox.wait(Duration::from_millis(20));
    }
    drop((ticks, info, state, fake_ticks, fake_relay, inbox, node));
    let out = child.wait_with_output().unwrap();
    // Our node outlived the launcher's cleanup: the last one out cleans the run's prefix.
    service::remove_run_leftovers(&id).unwrap();
    out
}

/// What a run with a rogue must show: the rogue was rejected at the world and named (its pid
/// is this test process's, its node `rogue`), and nothing it sent changed anything: every
/// estimate and every robot's command equal those of the same seed without it.
fn assert_rogue_changed_nothing(reference: &RunResult, r: &RunResult, claimed: &[u32]) {
    let (a, b) = (reference.telemetry(), r.telemetry());
    assert_eq!(a.len(), b.len());
    for (x, y) in a.iter().zip(&b) {
        for col in [
            "est_x", "est_y", "est_vx", "est_vy", "p_xx", "u1", "u2", "phase", "alive",
        ] {
            assert_eq!(x[col].to_bits(), y[col].to_bits(), "{col} differs at t = {}", x["t"]);
        }
    }
    let me = std::process::id();
    for a in claimed {
        let named = format!("rejected a state claiming to be agent:{a}'s from pid {me} (node \"rogue\")");
        assert!(r.stderr.contains(&named), "{named:?} not in\n{}", r.stderr);
    }
    let impostors: Vec<_> = r.summary()["events"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|e| e["kind"] == "impostor")
        .map(|e| e["node"].as_str().unwrap().to_owned())
        .collect();
    for a in claimed {
        assert!(
            impostors.contains(&format!("agent:{a}")),
            "impostor events: {impostors:?}"
        );
    }
}

/// The must-show of ownership: a rogue publishes agent 1's answer of every step the instant
/// the step begins, before agent 1 can: the robot still follows agent 1's own command.
fn an_impostor_first_does_not_steer_the_robot() {
    let tmp = tempdir();
    let args = ["--seed", "4", "--duration", "400"];
    let reference = run_swarm(tmp.path(), "honest", &[&args[..], &["--quiet"]].concat());
    reference.assert_ok();
    let Started { run, dir, child } = start_swarm(tmp.path(), "impostor", &args);
    let forged = std::sync::atomic::AtomicU64::new(0);
    let out = with_rogue(&run, 2, child, false, |t| {
        use standoff_protocol::msg::tick_kind::{FUSE, STEP};
        // The tick after which agent 1 answers for step t.step: STEP (latency 1), FUSE (0).
        if !matches!(t.kind, FUSE | STEP) {
            return (Vec::new(), Vec::new());
        }
        forged.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        let mut s = rogue_state(
            t.step,
            1,
            0.5,
            rogue_info(t.step, 1, [0.0, 0.0], [[1e-4, 0.0], [0.0, 1e-4]]),
        );
        s.u1 = 15.0;
        s.u2 = 0.4;
        (Vec::new(), vec![s])
    });
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert_no_leftovers(&run);
    assert!(forged.into_inner() > 300, "the rogue forged a state of every step");
    let r = RunResult::from_output(run, dir, &out);
    assert_rogue_changed_nothing(&reference, &r, &[1]);
}

fn a_rogue_process_cannot_break_the_fusion() {
    let tmp = tempdir();
    let reference = run_swarm(tmp.path(), "clean", &["--seed", "2", "--duration", "1000", "--quiet"]);
    reference.assert_ok();
    let Started { run, dir, child } = start_swarm(tmp.path(), "rogue", &["--seed", "2", "--duration", "1000"]);
    let good = [[1e-4, 0.0], [0.0, 1e-4]];
    let out = with_rogue(&run, 2, child, true, |t| {
        // The tick that starts a step: MEASURE (latency 0) or STEP (latency 1).
        use standoff_protocol::msg::tick_kind::{MEASURE, STEP};
        if !matches!(t.kind, MEASURE | STEP) || t.step < 2 {
            return (Vec::new(), Vec::new());
        }
        let k = t.step;
        // Under the names of both real senders and of senders that do not exist: NaN,
        // non-symmetric and negative information, past, present and future steps, information
        // under another sender's name, a non-finite phase.
        let infos = vec![
            rogue_info(k - 1, 0, [f64::NAN, 0.0], good),
            rogue_info(k - 1, 1, [0.0, 0.0], [[1.0, 0.5], [0.0, 1.0]]),
            rogue_info(k - 2, 0, [0.0, 0.0], [[-1.0, 0.0], [0.0, 1.0]]),
            rogue_info(k, 0, [1.0, 1.0], good),
            rogue_info(k, 7, [1.0, 1.0], good),
            rogue_info(k + 3, 40, [1.0, 1.0], good),
        ];
        let mut states: Vec<State> = infos.iter().map(|m| rogue_state(m.step, m.sender, 1.0, *m)).collect();
        states.push(rogue_state(k - 2, 1, 1.0, rogue_info(k - 2, 0, [1.0, 1.0], good)));
        states.push(rogue_state(k - 2, 1, f64::NAN, rogue_info(k - 2, 1, [1.0, 1.0], good)));
        (infos, states)
    });
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert_no_leftovers(&run);
    let r = RunResult::from_output(run, dir, &out);
    assert_rogue_changed_nothing(&reference, &r, &[0, 1]);
    // The forged STOP ticks and relays were ignored as not the world's, by every role.
    for who in ["agent:0", "agent:1", "estimator", "recorder"] {
        assert!(
            r.stderr.contains(&format!("{who}: ignored")),
            "{who} did not notice the forged ticks:\n{}",
            r.stderr
        );
    }
    // The world, not the agents, rejected it all: nothing forged reached an agent's validation.
    let rejected = agent_values(&r.summary(), "rejected");
    assert!(rejected.iter().all(|&n| n == 0.0), "{rejected:?}");
    // Each role names itself as faults and reports do (not "node 1000").
    assert!(!r.stderr.contains("node 1000"), "{}", r.stderr);
}

fn duplicated_messages_are_counted_once() {
    let tmp = tempdir();
    let reference = run_swarm(
        tmp.path(),
        "nodup",
        &["--seed", "3", "--agents", "3", "--duration", "600", "--quiet"],
    );
    reference.assert_ok();
    let Started { run, dir, child } = start_swarm(
        tmp.path(),
        "dup",
        &["--seed", "3", "--agents", "3", "--duration", "600"],
    );
    // Replay every genuine message once more, as a faulty radio relay would: the `Info`s and
    // the `State`s (with latency 1 the `State` is the radio packet, the information inside).
    // The copies come from another process than the agents', so the world must reject them.
    let id = RunId::new(&run).unwrap();
    wait_for_node(&run, "world");
    let node = service::create_node(&id, "relay").unwrap();
    let qos = Qos::for_swarm(3);
    let sub = topic::INFO.subscriber(&node, &id, &qos).unwrap();
    let publ = topic::INFO.publisher(&node, &id, &qos).unwrap();
    let state_sub = topic::STATE.subscriber(&node, &id, &qos).unwrap();
    let state_publ = topic::STATE.publisher(&node, &id, &qos).unwrap();
    let mut child = child;
    let mut relayed = 0u64;
    // Our own subscriber sees our copies too: relay each (kind, step, sender) once.
    let mut done = std::collections::BTreeSet::new();
    let limit = Instant::now() + Duration::from_secs(120);
    loop {
        while let Ok(Some(m)) = sub.receive() {
            let m = *m;
            if m.sender < 3 && done.insert((0, m.step, m.sender)) {
                let _ = publ.send_copy(m);
                relayed += 1;
            }
        }
        while let Ok(Some(m)) = state_sub.receive() {
            let m = *m;
            if m.sender < 3 && done.insert((1, m.step, m.sender)) {
                let _ = state_publ.send_copy(m);
                relayed += 1;
            }
        }
        if let Ok(Some(_)) = child.try_wait() {
            break;
        }
        assert!(Instant::now() < limit, "watchdog");
        std::thread::sleep(Duration::from_micros(200));
    }
    drop((sub, publ, state_sub, state_publ, node));
    let out = child.wait_with_output().unwrap();
    // Our node outlived the launcher's cleanup: the last one out cleans the run's prefix.
    service::remove_run_leftovers(&id).unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(relayed > 100, "the relay saw only {relayed} messages");
    let r = RunResult::from_output(run, dir, &out);
    // Known answer: the estimates are exactly those of the run without duplicates.
    let (a, b) = (reference.telemetry(), r.telemetry());
    assert_eq!(a.len(), b.len());
    for (x, y) in a.iter().zip(&b) {
        for col in ["est_x", "est_y", "est_vx", "est_vy", "p_xx", "p_xy", "p_yy"] {
            assert_eq!(
                x[col].to_bits(),
                y[col].to_bits(),
                "{col} differs at t = {} (information counted twice?)",
                x["t"]
            );
        }
    }
    // The copies came from another process than the agents': the world rejected them all.
    assert!(r.stderr.contains("(node \"relay\"): not agent:"), "{}", r.stderr);
}

/// A planned stop that nothing undoes is the agent's fate: `stopped`, not `ok`.
fn a_stopped_agent_that_is_never_continued_ends_stopped() {
    let tmp = tempdir();
    let r = run_swarm(
        tmp.path(),
        "stopped",
        &["--agents", "3", "--fault", "10:stop:agent:1", "--quiet"],
    );
    r.assert_ok();
    let s = r.summary();
    assert_eq!(fate(&s, 1), "stopped", "{}", r.stderr);
    assert_eq!(s["agents"][1]["lost_at"], 10.0, "{s}");
    assert_eq!(fate(&s, 0), "ok");
}

fn a_stopped_agent_is_excluded_and_rejoins_when_continued() {
    let tmp = tempdir();
    let r = run_swarm(
        tmp.path(),
        "stopcont",
        &[
            "--agents",
            "3",
            "--fault",
            "100:stop:agent:1",
            "--fault",
            "130:continue:agent:1",
            "--quiet",
        ],
    );
    r.assert_ok();
    let s = r.summary();
    assert_eq!(fate(&s, 1), "rejoined", "{}", r.stderr);
    let rows = r.telemetry();
    let alive = |t: f64| {
        rows.iter()
            .find(|x| x["agent"] == 1.0 && x["t"] == t)
            .map(|x| x["alive"])
    };
    assert_eq!(alive(99.0), Some(1.0));
    assert_eq!(alive(115.0), Some(0.0), "a stopped agent takes no part");
    assert_eq!(alive(131.0), Some(1.0), "the continued agent is back");
    // It re-synchronised with its peers' track: its error is like theirs at the end.
    let err = |a: f64| {
        let x = rows.iter().rfind(|x| x["agent"] == a).unwrap();
        (x["est_x"] - x["target_x"]).hypot(x["est_y"] - x["target_y"])
    };
    assert!(
        (err(1.0) - err(0.0)).abs() < 5.0,
        "agent 1 {:.1} m vs agent 0 {:.1} m",
        err(1.0),
        err(0.0)
    );
    // Its robot held its last command while it was stopped (and may have drifted close to
    // the target); once back it flies out to its pattern, and the others never came close.
    let settled: Rows = rows
        .iter()
        .filter(|x| x["agent"] != 1.0 || x["t"] >= 150.0)
        .cloned()
        .collect();
    assert!(min_alive_separation(&settled) > 250.0);
}

/// The first event of `kind` for `node` in the summary, as (step, event).
fn event_of(summary: &serde_json::Value, kind: &str, node: &str) -> Option<(u64, serde_json::Value)> {
    summary["events"]
        .as_array()?
        .iter()
        .find(|e| e["kind"] == kind && e["node"] == node)
        .map(|e| (e["step"].as_u64().unwrap_or(u64::MAX), e.clone()))
}

/// Mean |d_m| (the distance to the own loiter pattern, 0 on it) of agent `a`'s live rows over
/// `[t0, t1]`, and how many rows it averaged.
fn mean_abs_dm(rows: &Rows, a: f64, t0: f64, t1: f64) -> (f64, usize) {
    let v: Vec<f64> = rows
        .iter()
        .filter(|r| r["agent"] == a && r["alive"] == 1.0 && r["t"] >= t0 && r["t"] <= t1)
        .map(|r| r["d_m"].abs())
        .collect();
    (v.iter().sum::<f64>() / v.len().max(1) as f64, v.len())
}

/// A planned stop of 100 s, then continue: the agent is back at the continue's step, takes
/// the world's current step and its peer's current team track (its team track at the first
/// step back is agent 0's, bit for bit: before the fix it dead-reckoned its own track of
/// step 99 across the gap and ignored the peers', whose step was not its own), and its robot,
/// which held its last command meanwhile, is back on its pattern as closely as its peers.
fn a_continued_agent_takes_the_current_track_and_flies_back_to_its_pattern() {
    let tmp = tempdir();
    let r = run_swarm(
        tmp.path(),
        "contrack",
        &[
            "--agents",
            "4",
            "--duration",
            "600",
            "--fault",
            "100:stop:agent:1",
            "--fault",
            "200:continue:agent:1",
            "--quiet",
        ],
    );
    r.assert_ok();
    let s = r.summary();
    assert_eq!(fate(&s, 1), "rejoined", "{}", r.stderr);
    let (joined, _) = event_of(&s, "agent_joined", "agent:1").expect("a join event");
    assert_eq!(joined, 200, "back at the continue's step");
    let rows = r.telemetry();
    let row = |a: f64, t: f64| rows.iter().find(|x| x["agent"] == a && x["t"] == t).expect("row");
    let (back, peer) = (row(1.0, 200.0), row(0.0, 200.0));
    assert_eq!(back["alive"], 1.0);
    for col in [
        "team_step",
        "team_x",
        "team_y",
        "team_vx",
        "team_vy",
        "team_p_xx",
        "team_p_xy",
        "team_p_yy",
        "team_p_vxvx",
        "team_p_vyvy",
    ] {
        assert_eq!(back[col], peer[col], "{col}: the rejoiner's team track is its peer's");
    }
    // On its pattern again (its peers' mean |d_m| is about 0.07 here; a robot still flying
    // back from the 2 km its held command took it has |d_m| of several).
    let (dm, n) = mean_abs_dm(&rows, 1.0, 450.0, 600.0);
    let peers = [0.0, 2.0, 3.0].map(|a| mean_abs_dm(&rows, a, 450.0, 600.0).0);
    let worst_peer = peers.iter().copied().fold(0.0, f64::max);
    eprintln!("mean |d_m| over 450-600 s: agent 1 {dm:.3}, peers {peers:.3?}");
    assert!(n > 140, "agent 1 took part to the end ({n} rows)");
    assert!(
        dm < 0.15 && dm < worst_peer + 0.05,
        "agent 1 is not back on its pattern: mean |d_m| {dm:.3} vs its peers' {peers:.3?}"
    );
}

/// An agent stopped from outside (SIGSTOP) for longer than its deadline in a long lockstep run
/// is excluded while the world's clock goes on, and once continued it asks to rejoin at once
/// and is back within a few steps of asking, early in the run: it says hello at once and
/// again every 100 ms whether or not ticks wake it, and the world takes a hello in at its next
/// step's start. (Before the fix it said hello only after a silent wait, which a lockstep
/// world ticking on never gives: it stayed `excluded` to the end, or got in thousands of steps
/// later when a slice happened to be silent.)
fn an_agent_stopped_from_outside_asks_and_gets_back_in() {
    let tmp = tempdir();
    // Long enough that no machine finishes it while the agent is stopped (a quiet one ran the
    // 20,000 steps of an earlier version in the 3 s); the test ends it with Ctrl-C instead.
    let Started { run, dir, child } = start_swarm(tmp.path(), "extstop", &["--agents", "4", "--duration", "5000000"]);
    let pid = wait_for_node(&run, "agent-1");
    // Stop it once the run is stepping (its telemetry grows), not while the world waits for
    // the roles' hellos.
    let t0 = Instant::now();
    while std::fs::metadata(dir.join("telemetry.csv")).map_or(0, |m| m.len()) < 64 * 1024 {
        assert!(t0.elapsed() < Duration::from_secs(60), "run {run} does not step");
        std::thread::sleep(Duration::from_millis(10));
    }
    let agent = nix::unistd::Pid::from_raw(pid as i32);
    nix::sys::signal::kill(agent, nix::sys::signal::Signal::SIGSTOP).unwrap();
    // Past the deadline (2 s), so the world excludes it and goes on.
    std::thread::sleep(Duration::from_millis(3000));
    nix::sys::signal::kill(agent, nix::sys::signal::Signal::SIGCONT).unwrap();
    // Time to ask and be taken back in (a few steps, however fast the world), then Ctrl-C.
    std::thread::sleep(Duration::from_millis(3000));
    interrupt(&child);
    let out = wait_with_watchdog(child, Duration::from_secs(120));
    assert_no_leftovers(&run);
    let r = RunResult::from_output(run, dir, &out);
    assert_eq!(r.status.code(), Some(5), "interrupted as planned:\n{}", r.stderr);
    let s = r.summary();
    let (excluded, _) = event_of(&s, "agent_unresponsive", "agent:1")
        .unwrap_or_else(|| panic!("agent 1 was not excluded: {}\n{}", s["events"], r.stderr));
    let (joined, _) =
        event_of(&s, "agent_joined", "agent:1").unwrap_or_else(|| panic!("agent 1 never got back in\n{}", r.stderr));
    // The step at which the agent saw that it was out and asked.
    let asked: u64 = r
        .stderr
        .lines()
        .find_map(|l| {
            l.strip_prefix("agent:1: excluded at step ")?
                .split(';')
                .next()?
                .parse()
                .ok()
        })
        .unwrap_or_else(|| panic!("agent 1 did not ask to rejoin\n{}", r.stderr));
    eprintln!("excluded at step {excluded}, asked at {asked}, back at {joined}");
    assert!(excluded <= asked && asked < joined, "{excluded} {asked} {joined}");
    // The hello goes out at once and the world reads hellos at every step's start; the slack
    // is only how far the agent's reading of the ticks lags the world's clock.
    assert!(joined - asked <= 200, "back {} steps after asking", joined - asked);
    assert_eq!(fate(&s, 1), "rejoined", "{s}");
    let rows = r.telemetry();
    let last = rows.iter().rfind(|x| x["agent"] == 1.0).expect("agent 1's rows");
    assert_eq!(last["alive"], 1.0, "agent 1 takes part to the end");
}

fn killing_the_world_ends_the_run_cleanly() {
    let tmp = tempdir();
    let Started { run, dir, child } = start_swarm(tmp.path(), "noworld", &["--duration", "100000"]);
    let world = wait_for_node(&run, "world");
    std::thread::sleep(Duration::from_millis(500));
    nix::sys::signal::kill(
        nix::unistd::Pid::from_raw(world as i32),
        nix::sys::signal::Signal::SIGKILL,
    )
    .unwrap();
    let out = wait_with_watchdog(child, Duration::from_secs(120));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(7), "launcher exit code: {stderr}");
    assert!(stderr.contains("the world ended with signal 9"), "{stderr}");
    assert_no_leftovers(&run);
    let s: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap();
    assert_eq!(s["outcome"], "world_lost");
    assert!(s["steps"].as_u64().unwrap() > 10, "the recorder kept what it had");
}

/// A recorder terminated right after the world died, before it noticed the loss itself (as the
/// launcher does when the recorder is starved on busy cores), still records the run as ended
/// by the world's loss, not as terminated by the user. (Without the recorder's check this
/// test fails: the outcome is `terminated`.)
#[test]
fn a_recorder_terminated_after_the_world_died_says_the_world_was_lost() {
    let tmp = tempdir();
    let Started { run, dir, child } = start_swarm(tmp.path(), "recterm", &["--duration", "100000"]);
    let world = wait_for_node(&run, "world");
    let recorder = wait_for_node(&run, "recorder");
    std::thread::sleep(Duration::from_millis(300));
    let signal = |pid: u32, sig| nix::sys::signal::kill(nix::unistd::Pid::from_raw(pid as i32), sig).unwrap();
    signal(world, nix::sys::signal::Signal::SIGKILL);
    // Once iceoryx2 reports the world's node dead (its lock released), and well before the
    // recorder's own 500 ms check would notice.
    let t0 = Instant::now();
    while pid_of(&run, "world").is_some() {
        assert!(t0.elapsed() < Duration::from_secs(10), "the killed world stays alive");
        std::thread::sleep(Duration::from_millis(2));
    }
    signal(recorder, nix::sys::signal::Signal::SIGTERM);
    let out = wait_with_watchdog(child, Duration::from_secs(120));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_no_leftovers(&run);
    let text =
        std::fs::read_to_string(dir.join("summary.json")).unwrap_or_else(|e| panic!("summary.json: {e}\n{stderr}"));
    let s: serde_json::Value = serde_json::from_str(&text).unwrap();
    assert_eq!(s["outcome"], "world_lost", "{stderr}");
}

/// Six agents through the faults of the two tests below at `latency`, with the world's
/// timing files; every agent rejoins as planned.
fn run_fault_mix(tmp: &std::path::Path, latency: &str, tag: &str) -> RunResult {
    let mut args = vec![
        "--latency",
        latency,
        "--agents",
        "6",
        "--seed",
        "11",
        "--duration",
        "150",
    ];
    args.extend(FAULT_MIX);
    args.extend(["--timing", "--quiet"]);
    let one = run_swarm(tmp, tag, &args);
    one.assert_ok();
    assert_eq!(fate(&one.summary(), 2), "restarted", "{}", one.stderr);
    assert_eq!(fate(&one.summary(), 4), "rejoined", "{}", one.stderr);
    one
}

/// The faults of the two tests below.
const FAULT_MIX: [&str; 10] = [
    "--fault",
    "30:drop:agent:1:0.3:40",
    "--fault",
    "50:kill:agent:2",
    "--fault",
    "70:restart:agent:2",
    "--fault",
    "90:stop:agent:4",
    "--fault",
    "110:continue:agent:4",
];

/// Latency 1 through every fault path: agents rejoin as planned, and every step woke the swarm
/// exactly once (one STEP tick, nothing sent ahead, no single wake-ups).
#[test]
fn one_wake_per_step_through_faults() {
    let tmp = tempdir();
    let one = run_fault_mix(tmp.path(), "1", "wake1");
    assert_eq!(one.summary()["latency"], 1);
    let c = world_counters(&one.dir.join("timing.csv"));
    assert_eq!(c["measure_fanouts"], c["steps"], "{c}");
    assert_eq!(
        (c["obs_ahead"].as_u64(), c["measure_singles"].as_u64()),
        (Some(0), Some(0)),
        "{c}"
    );
}

/// Latency 0, one barrier per step through every fault path: agents rejoin as planned, and the
/// world's counters show that it really sent observations ahead, keeping the barrier only
/// where it must.
#[test]
fn one_barrier_per_step_through_faults() {
    let tmp = tempdir();
    let one = run_fault_mix(tmp.path(), "0", "bar1");
    let c1 = world_counters(&one.dir.join("timing.csv"));
    // The barrier stays in the first 10 steps (fresh agents are degraded), at the
    // five faults, while agent 1 loses messages (30-70 s) and while the rejoiners are
    // degraded: 71 steps in this run, deterministic like the rest. Only in the first 10 and
    // at the faults was no agent ahead, so only those 15 MEASURE ticks woke the swarm; in the
    // others the tick woke the waiting agents alone (188 wake-ups). The bounds leave room
    // for a change of the degraded period; the rest sent observations ahead (6 agents, fewer
    // while one is dead or stopped).
    let ahead = c1["obs_ahead"].as_u64().expect("obs_ahead");
    let fanouts = c1["measure_fanouts"].as_u64().expect("measure_fanouts");
    let singles = c1["measure_singles"].as_u64().expect("measure_singles");
    assert!(ahead > 400 && fanouts <= 20 && singles > 0, "{c1}");
}

/// Realtime: an agent stopped from outside (SIGSTOP) for three times its deadline is excluded
/// with an event once the deadline passes (the world does not wait in realtime, so it counts
/// the silent steps), and rejoins when continued.
#[test]
fn a_stopped_agent_in_realtime_is_excluded_and_rejoins() {
    let tmp = tempdir();
    let Started { run, dir, child } = start_swarm(tmp.path(), "rtstop", &["--realtime", "--duration", "20"]);
    let pid = wait_for_node(&run, "agent-1");
    std::thread::sleep(Duration::from_secs(3));
    let agent = nix::unistd::Pid::from_raw(pid as i32);
    nix::sys::signal::kill(agent, nix::sys::signal::Signal::SIGSTOP).unwrap();
    std::thread::sleep(Duration::from_secs(6));
    nix::sys::signal::kill(agent, nix::sys::signal::Signal::SIGCONT).unwrap();
    let out = wait_with_watchdog(child, Duration::from_secs(120));
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert_no_leftovers(&run);
    let events = std::fs::read_to_string(dir.join("events.csv")).unwrap();
    assert!(events.contains("agent_unresponsive,agent:1"), "{events}");
    assert!(events.contains("agent_joined,agent:1"), "{events}");
    let s: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap();
    assert_eq!(fate(&s, 1), "rejoined", "{s}");
    assert_eq!(fate(&s, 0), "ok", "{s}");
}
