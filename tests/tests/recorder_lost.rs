//! The recorder's death (issue 21, item 4): the world stops the run at once instead of
//! simulating the rest for nobody, the launcher completes the files the recorder left, and the
//! partial run reads like any other: outcome `recorder_lost` and exit 9, `summary.json`,
//! `report` and `plot`, a finalized `run.mcap`, CSV files of whole lines. Unplanned (`kill -9`
//! from outside) in lockstep and realtime mode, at both `[comms] latency` values, and planned
//! (`--fault T:kill:recorder`).

mod common;

use std::path::Path;
use std::process::Output;
use std::time::{Duration, Instant};

use common::*;

both_latencies!(
    an_unplanned_kill_of_the_recorder_stops_the_run_and_leaves_readable_files,
    a_recorder_killed_in_realtime_stops_the_run,
);

/// The step at which the world says it stopped for the recorder's death. Searched for in the
/// whole of stderr, not at a line's start: the roles share the launcher's stderr, and another
/// role's line can begin in the middle of the world's (the world writes its prefix apart).
fn stop_step(stderr: &str) -> u64 {
    stderr
        .split("the recorder (")
        .skip(1)
        .find_map(|rest| {
            let (_, after) = rest.split_once(") died at step ")?;
            let (k, tail) = after.split_once(';')?;
            tail.starts_with(" stopping the run").then(|| k.parse().ok())?
        })
        .unwrap_or_else(|| panic!("the world says at which step it stopped for the recorder:\n{stderr}"))
}

/// Starts a swarm, kills its recorder with SIGKILL `after` the world appeared, and waits for
/// the launcher.
fn kill_recorder_of(tmp: &Path, tag: &str, extra: &[&str], after: Duration) -> (RunResult, Output) {
    let mut args = vec!["--json"];
    args.extend_from_slice(extra);
    let Started { run, dir, child } = start_swarm(tmp, tag, &args);
    wait_for_node(&run, "world");
    let recorder = wait_for_node(&run, "recorder");
    std::thread::sleep(after);
    nix::sys::signal::kill(
        nix::unistd::Pid::from_raw(recorder as i32),
        nix::sys::signal::Signal::SIGKILL,
    )
    .expect("the recorder is killed");
    let out = wait_with_watchdog(child, Duration::from_secs(120));
    assert_no_leftovers(&run);
    (RunResult::from_output(run, dir, &out), out)
}

/// What every partial run must give: its outcome and exit code, in `summary.json` and in
/// `--json`, files that end on a whole line, a finalized MCAP recording, and `report` and
/// `plot` that read it.
fn assert_readable_partial_run(r: &RunResult) {
    assert_eq!(r.status.code(), Some(9), "exit code: {}", r.stderr);
    let s = r.summary();
    assert_eq!(s["outcome"], "recorder_lost", "{}", r.stderr);
    let json: serde_json::Value = serde_json::from_slice(&r.stdout).expect("--json prints the summary");
    assert_eq!(json["outcome"], "recorder_lost");
    assert_eq!(json["steps"], s["steps"]);
    for f in ["telemetry.csv", "track.csv", "events.csv"] {
        let bytes = std::fs::read(r.dir.join(f)).unwrap_or_else(|e| panic!("{f}: {e}"));
        assert!(bytes.ends_with(b"\n"), "{f} ends on a whole line");
    }
    // Whole steps: one row per agent and step.
    let agents = s["agents"].as_array().unwrap().len() as u64;
    let rows = r.telemetry().len() as u64;
    assert_eq!(rows, agents * s["steps"].as_u64().unwrap());
    let mcap = std::fs::read(r.dir.join("run.mcap")).unwrap();
    assert!(mcap::read::footer(&mcap).is_ok(), "run.mcap has its footer");
    assert!(
        matches!(mcap::Summary::read(&mcap), Ok(Some(_))),
        "run.mcap has its summary"
    );
    assert!(
        mcap::MessageStream::new(&mcap).unwrap().all(|m| m.is_ok()),
        "every message of run.mcap reads"
    );
    let dir = r.dir.display().to_string();
    let report = standoff(&["report", &dir], Duration::from_secs(60));
    assert!(
        report.status.success(),
        "report: {}",
        String::from_utf8_lossy(&report.stderr)
    );
    assert!(String::from_utf8_lossy(&report.stdout).contains("recorder_lost"));
    let plot = standoff(&["plot", &dir], Duration::from_secs(120));
    assert!(plot.status.success(), "plot: {}", String::from_utf8_lossy(&plot.stderr));
    assert!(r.dir.join("fig_paths.png").exists());
}

/// Lockstep: killed half a second into a 20,000-step run, the run stops well before its end
/// (the old world ran all 20,000 steps unrecorded and the launcher exited 7 with no summary).
fn an_unplanned_kill_of_the_recorder_stops_the_run_and_leaves_readable_files() {
    let tmp = tempdir();
    let (r, _) = kill_recorder_of(
        tmp.path(),
        "reckill",
        &["--agents", "4", "--duration", "20000"],
        Duration::from_millis(500),
    );
    assert_readable_partial_run(&r);
    let k = stop_step(&r.stderr);
    assert!(k < 20_000, "stopped at step {k} of 20000");
    let steps = r.summary()["steps"].as_u64().unwrap();
    assert!(steps <= k + 1, "{steps} steps recorded, stopped at {k}");
}

/// Realtime (one step per second): the run stops within a few steps of the kill, not at its
/// 60 s end.
fn a_recorder_killed_in_realtime_stops_the_run() {
    let tmp = tempdir();
    let t0 = Instant::now();
    let (r, _) = kill_recorder_of(
        tmp.path(),
        "recrt",
        &["--realtime", "--duration", "60"],
        Duration::from_secs(3),
    );
    assert_readable_partial_run(&r);
    let k = stop_step(&r.stderr);
    assert!(k < 20, "stopped at step {k} of 60, {:?} after start", t0.elapsed());
}

/// A planned kill of the recorder (the soak's fault) stops the run at its step, with the
/// fault's and the loss's events on the launcher's log.
#[test]
fn a_planned_kill_of_the_recorder_stops_the_run_at_its_step() {
    let tmp = tempdir();
    let r = run_swarm(tmp.path(), "recplan", &["--json", "--fault", "200:kill:recorder"]);
    assert_readable_partial_run(&r);
    assert_eq!(stop_step(&r.stderr), 200);
    let steps = r.summary()["steps"].as_u64().unwrap();
    assert!(steps > 0 && steps <= 200, "{steps} steps recorded");
}
