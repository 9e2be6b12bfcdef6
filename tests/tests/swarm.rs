//! The swarm as real processes: the paper's scenario over 20 seeds, determinism, process
//! separation, no leftovers, isolation of concurrent runs, Ctrl-C.

mod common;

use std::collections::BTreeMap;
use std::time::{Duration, Instant};

use common::*;

both_latencies!(
    same_seed_gives_byte_identical_telemetry,
    two_runs_at_once_are_isolated_and_match_their_solo_runs,
);

#[test]
fn paper_scenario_over_20_seeds_meets_the_bounds() {
    let tmp = tempdir();
    let mut lines = Vec::new();
    for seed in 1..=20u64 {
        let s = seed.to_string();
        let r = run_swarm(tmp.path(), "paper", &["--seed", &s, "--quiet"]);
        r.assert_ok();
        let sum = r.summary();
        let pos = sum["position_rms"].as_f64().unwrap();
        let vel = sum["velocity_rms"].as_f64().unwrap();
        let sep = sum["min_separation"].as_f64().unwrap();
        let dm = agent_values(&sum, "mean_dm");
        lines.push(format!(
            "seed {seed}: pos {pos:.1} m, vel {vel:.2} m/s, min sep {sep:.1} m, mean dm {dm:?}"
        ));
        assert!(pos < 35.0, "seed {seed}: position RMS {pos} m >= 35 m");
        assert!(vel < 4.0, "seed {seed}: velocity RMS {vel} m/s >= 4 m/s");
        assert!(sep > 250.0, "seed {seed}: min separation {sep} m <= 250 m");
        for d in dm {
            assert!(d.abs() <= 0.25, "seed {seed}: mean d_m {d} outside +-0.25");
        }
        assert_eq!(sum["outcome"], "finished");
        assert_eq!(sum["steps"].as_u64(), Some(301));
    }
    eprintln!("{}", lines.join("\n"));
}

fn same_seed_gives_byte_identical_telemetry() {
    let tmp = tempdir();
    let a = run_swarm(tmp.path(), "detA", &["--seed", "7", "--quiet"]);
    let b = run_swarm(tmp.path(), "detB", &["--seed", "7", "--quiet"]);
    a.assert_ok();
    b.assert_ok();
    assert_eq!(
        a.telemetry_bytes(),
        b.telemetry_bytes(),
        "telemetry differs between two runs of seed 7"
    );
    // The estimator's track too, and it is whole: a row for every step from 0 (its first rows
    // were once lost when a starved recorder connected late).
    let track = |r: &RunResult| std::fs::read_to_string(r.dir.join("track.csv")).expect("track.csv");
    let track_a = track(&a);
    assert_eq!(track_a, track(&b), "track.csv differs between two runs of seed 7");
    let steps: Vec<u64> = track_a
        .lines()
        .skip(1)
        .map(|l| l.split(',').nth(1).and_then(|v| v.parse().ok()).expect("a step"))
        .collect();
    assert_eq!(
        steps,
        (0..=300).collect::<Vec<u64>>(),
        "track.csv does not hold every step once"
    );
    let c = run_swarm(tmp.path(), "detC", &["--seed", "8", "--quiet"]);
    c.assert_ok();
    assert_ne!(
        a.telemetry_bytes(),
        c.telemetry_bytes(),
        "another seed must give other telemetry"
    );
}

#[test]
fn every_role_is_its_own_process_and_nothing_remains() {
    let tmp = tempdir();
    let run = run_id("procs");
    let dir = tmp.path().join(&run).display().to_string();
    // A long scenario (about 3000 steps) so the test can look at the processes while it runs.
    let child = spawn(&[
        "run",
        "--run",
        &run,
        "--out",
        &dir,
        "--duration",
        "3000",
        "--quiet",
        "--no-plots",
    ]);
    let launcher = child.id();
    let t0 = Instant::now();
    let mut seen = BTreeMap::new();
    while t0.elapsed() < Duration::from_secs(30) {
        let nodes = alive_nodes(&run);
        if ["world", "agent-0", "agent-1", "estimator", "recorder", "launcher"]
            .iter()
            .all(|n| nodes.contains_key(*n))
        {
            seen = nodes;
            break;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    let out = wait_with_watchdog(child, Duration::from_secs(120));
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert_eq!(seen.len(), 6, "did not see every role alive: {seen:?}");
    let mut pids: Vec<u32> = seen.values().copied().collect();
    pids.sort_unstable();
    pids.dedup();
    assert_eq!(pids.len(), 6, "roles share processes: {seen:?}");
    assert_eq!(seen["launcher"], launcher);
    assert!(!pids.contains(&std::process::id()));
    assert_no_leftovers(&run);
}

fn two_runs_at_once_are_isolated_and_match_their_solo_runs() {
    let tmp = tempdir();
    let (ra, rb) = (run_id("isoA"), run_id("isoB"));
    let (da, db) = (tmp.path().join(&ra), tmp.path().join(&rb));
    let (das, dbs) = (da.display().to_string(), db.display().to_string());
    let lat = latency_args();
    let a = spawn(
        &[
            &[
                "run",
                "--run",
                &ra,
                "--out",
                &das,
                "--seed",
                "3",
                "--quiet",
                "--no-plots",
            ],
            &lat[..],
        ]
        .concat(),
    );
    let b = spawn(
        &[
            &[
                "run",
                "four-robots-wind",
                "--run",
                &rb,
                "--out",
                &dbs,
                "--seed",
                "4",
                "--quiet",
                "--no-plots",
            ],
            &lat[..],
        ]
        .concat(),
    );
    let oa = wait_with_watchdog(a, Duration::from_secs(120));
    let ob = wait_with_watchdog(b, Duration::from_secs(120));
    assert!(oa.status.success(), "{}", String::from_utf8_lossy(&oa.stderr));
    assert!(ob.status.success(), "{}", String::from_utf8_lossy(&ob.stderr));
    assert_no_leftovers(&ra);
    assert_no_leftovers(&rb);
    let solo_a = run_swarm(tmp.path(), "soloA", &["--seed", "3", "--quiet"]);
    let solo_b = run_swarm(tmp.path(), "soloB", &["four-robots-wind", "--seed", "4", "--quiet"]);
    assert_eq!(
        std::fs::read(da.join("telemetry.csv")).unwrap(),
        solo_a.telemetry_bytes()
    );
    assert_eq!(
        std::fs::read(db.join("telemetry.csv")).unwrap(),
        solo_b.telemetry_bytes()
    );
}

#[test]
fn ctrl_c_stops_the_swarm_and_leaves_nothing() {
    let tmp = tempdir();
    let Started { run, dir, child } = start_swarm(tmp.path(), "sigint", &["--duration", "100000"]);
    wait_for_node(&run, "world");
    std::thread::sleep(Duration::from_millis(1000));
    interrupt(&child);
    let out = wait_with_watchdog(child, Duration::from_secs(60));
    assert_eq!(
        out.status.code(),
        Some(5),
        "exit code after Ctrl-C: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_no_leftovers(&run);
    // The recorder flushed what it had and said why it stopped.
    let s: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap();
    assert_eq!(s["outcome"], "terminated");
    let steps = s["steps"].as_u64().unwrap();
    assert!(steps > 10);
    // Nothing lost on the way out: a row of every agent for every step the summary counts.
    let rows = RunResult::from_output(run, dir, &out).telemetry();
    let agents = s["agents"].as_array().unwrap().len() as u64;
    assert_eq!(rows.len() as u64, steps * agents, "telemetry rows of {steps} steps");
    assert_eq!(rows.iter().map(|r| r["step"] as u64).max(), Some(steps - 1));
}

/// A run shorter than the settling time, whose estimator is killed, has no settled spacing and
/// no estimator error: its table says "n/a", never NaN.
#[test]
fn a_table_without_a_figure_says_n_a() {
    let tmp = tempdir();
    let r = run_swarm(tmp.path(), "na", &["--duration", "50", "--fault", "10:kill:estimator"]);
    r.assert_ok();
    let table = String::from_utf8_lossy(&r.stdout);
    assert!(!table.contains("NaN"), "{table}");
    assert!(table.contains("estimator rms pos n/a"), "{table}");
}

/// `--json` prints the summary the recorder wrote, to the last digit (it is read back from
/// `summary.json`, which must round-trip every float).
#[test]
fn json_output_is_the_summary_to_the_last_digit() {
    let tmp = tempdir();
    let r = run_swarm(tmp.path(), "json", &["--duration", "150", "--json", "--quiet"]);
    r.assert_ok();
    let printed: serde_json::Value = serde_json::from_slice(&r.stdout).expect("--json prints JSON");
    assert_eq!(printed, r.summary());
}

/// Every shared-memory file and socket of a live run is readable and writable by the run's
/// user only (iceoryx2 creates them 0600), except iceoryx2's 16-byte management segment of the
/// prefix, which iceoryx2 0.10 always creates world-accessible and which holds no run data.
fn assert_owner_only(run: &str) {
    use std::os::unix::fs::PermissionsExt;
    let prefix = format!("so_{run}_");
    let mut checked = 0;
    for e in std::fs::read_dir("/dev/shm").unwrap().flatten() {
        let name = e.file_name().to_string_lossy().into_owned();
        if !name.starts_with(&prefix) || name.ends_with(".global_mgmt") {
            continue;
        }
        let Ok(meta) = e.metadata() else { continue };
        assert_eq!(meta.permissions().mode() & 0o077, 0, "{name} is open to others");
        checked += 1;
    }
    assert!(checked > 0, "no entry of run {run} in /dev/shm");
}

/// One process per role and id of a run: a second agent with a taken id, a second world, a
/// second launcher or recorder under the same run id is refused (exit 2, with the reason)
/// and the run goes on undisturbed.
#[test]
fn a_taken_role_or_id_is_refused_and_the_run_goes_on() {
    let tmp = tempdir();
    let Started { run, dir, child } = start_swarm(tmp.path(), "owner", &["--duration", "100000"]);
    wait_for_node(&run, "world");
    wait_for_node(&run, "agent-0");
    assert_owner_only(&run);
    let other = tmp.path().join("other");
    let other_s = other.display().to_string();
    for (args, who) in [
        (vec!["agent", "--run", &run, "--id", "0"], "agent-0"),
        (vec!["world", "--run", &run, "paper"], "world"),
        (vec!["estimator", "--run", &run], "estimator"),
        (vec!["record", "--run", &run, "--out", &other_s], "recorder"),
        (vec!["run", "--run", &run, "--out", &other_s, "--quiet"], "launcher"),
    ] {
        let out = standoff(&args, Duration::from_secs(30));
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {err}");
        // The refusal names the process that has the role.
        let owner = pid_of(&run, who).expect("the owner is alive");
        assert!(
            err.contains(&format!("{who} is already running (pid {owner})")),
            "{args:?}: {err}"
        );
    }
    assert!(
        !other.join("scenario.json").exists(),
        "the refused launcher wrote nothing"
    );
    interrupt(&child);
    let out = wait_with_watchdog(child, Duration::from_secs(60));
    assert_eq!(out.status.code(), Some(5), "{}", String::from_utf8_lossy(&out.stderr));
    assert_no_leftovers(&run);
    let s: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap();
    for a in s["agents"].as_array().unwrap() {
        assert_eq!(a["fate"], "ok", "{s}");
    }
    assert_eq!(s["missing_steps"], 0, "{s}");
}

/// One run per output directory: a second run into a directory another run is writing is
/// refused (exit 2) and the first goes on; a later run into it replaces the earlier run's
/// files, its figures included, so no stale figure stays beside new telemetry.
#[test]
fn an_output_directory_holds_one_run() {
    let tmp = tempdir();
    let dir = tmp.path().join("shared-out");
    let dir_s = dir.display().to_string();
    let first = run_id("outA");
    let child = spawn(&[
        "run",
        "--run",
        &first,
        "--out",
        &dir_s,
        "--duration",
        "100000",
        "--quiet",
        "--no-plots",
    ]);
    wait_for_node(&first, "world");
    let second = run_id("outB");
    let out = standoff(
        &["run", "--run", &second, "--out", &dir_s, "--quiet"],
        Duration::from_secs(30),
    );
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(err.contains("another run is writing into this directory"), "{err}");
    assert_no_leftovers(&second);
    // Let the first run step (its recorder writes the summary of what it recorded).
    let t0 = Instant::now();
    while !dir.join("telemetry.csv").exists() && t0.elapsed() < Duration::from_secs(20) {
        std::thread::sleep(Duration::from_millis(50));
    }
    std::thread::sleep(Duration::from_millis(500));
    interrupt(&child);
    let out = wait_with_watchdog(child, Duration::from_secs(60));
    assert_eq!(out.status.code(), Some(5), "{}", String::from_utf8_lossy(&out.stderr));
    assert_no_leftovers(&first);
    let summary = |d: &std::path::Path| -> serde_json::Value {
        serde_json::from_str(&std::fs::read_to_string(d.join("summary.json")).unwrap()).unwrap()
    };
    assert_eq!(
        summary(&dir)["run"],
        first.as_str(),
        "the first run's files are its own"
    );
    // A run with figures, then one without into the same directory: only the second's files.
    let third = run_id("outC");
    let out = standoff(
        &["run", "--run", &third, "--out", &dir_s, "--duration", "20", "--quiet"],
        Duration::from_secs(60),
    );
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let figures = |d: &std::path::Path| {
        std::fs::read_dir(d)
            .unwrap()
            .filter(|e| e.as_ref().unwrap().file_name().to_string_lossy().starts_with("fig_"))
            .count()
    };
    assert!(figures(&dir) > 0);
    let fourth = run_id("outD");
    let out = standoff(
        &[
            "run",
            "--run",
            &fourth,
            "--out",
            &dir_s,
            "--duration",
            "10",
            "--no-plots",
        ],
        Duration::from_secs(60),
    );
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    assert!(err.contains("held an earlier run; its files are replaced"), "{err}");
    assert_eq!(figures(&dir), 0, "no stale figure beside the new telemetry");
    assert_eq!(summary(&dir)["run"], fourth.as_str());
    assert_no_leftovers(&fourth);
}

/// The summary every end-to-end bound reads agrees with a reading of `telemetry.csv` written
/// here from the definitions in `docs/cli.md`, not with the recorder's code: per agent the
/// closest approach to the true target over every row, the time inside r_off, the steps
/// alive, the last finite position error and the RMS position and velocity errors of the
/// alive rows from t = 100 s on; a killed agent and a restarted one included.
#[test]
fn the_summary_agrees_with_its_own_telemetry() {
    let tmp = tempdir();
    let r = run_swarm(
        tmp.path(),
        "sumcheck",
        &[
            "--agents",
            "3",
            "--duration",
            "400",
            "--fault",
            "150:kill:agent:2",
            "--quiet",
        ],
    );
    r.assert_ok();
    let s = r.summary();
    let rows = r.telemetry();
    let r_off = s["scenario"]["guidance"]["standoff"].as_f64().expect("r_off");
    let ts = s["scenario"]["ts"].as_f64().unwrap();
    for a in s["agents"].as_array().unwrap() {
        let id = a["id"].as_f64().unwrap();
        let mine: Vec<_> = rows.iter().filter(|r| r["agent"] == id).collect();
        let sep = |r: &BTreeMap<String, f64>| (r["x"] - r["target_x"]).hypot(r["y"] - r["target_y"]);
        let min_sep = mine.iter().map(|r| sep(r)).fold(f64::INFINITY, f64::min);
        let inside = mine.iter().filter(|r| sep(r) < r_off).count() as f64 * ts;
        let alive: Vec<_> = mine.iter().filter(|r| r["alive"] == 1.0).collect();
        let err = |r: &BTreeMap<String, f64>| (r["est_x"] - r["target_x"]).hypot(r["est_y"] - r["target_y"]);
        let verr = |r: &BTreeMap<String, f64>| (r["est_vx"] - r["target_vx"]).hypot(r["est_vy"] - r["target_vy"]);
        let settled: Vec<_> = alive.iter().filter(|r| r["t"] >= 100.0).collect();
        let rms = |f: &dyn Fn(&BTreeMap<String, f64>) -> f64| {
            (settled.iter().map(|r| f(r).powi(2)).sum::<f64>() / settled.len() as f64).sqrt()
        };
        let last_err = alive.iter().rev().map(|r| err(r)).find(|e| e.is_finite()).unwrap();
        let close = |what: &str, got: f64, want: f64| {
            assert!(
                (got - want).abs() <= 1e-9 * want.abs().max(1.0),
                "agent {id}: {what} {got} in the summary, {want} from the telemetry"
            );
        };
        close("min_separation", a["min_separation"].as_f64().unwrap(), min_sep);
        close(
            "time_inside_standoff",
            a["time_inside_standoff"].as_f64().unwrap(),
            inside,
        );
        close("steps_alive", a["steps_alive"].as_f64().unwrap(), alive.len() as f64);
        close(
            "final_position_error",
            a["final_position_error"].as_f64().unwrap(),
            last_err,
        );
        close(
            "rms_position_error",
            a["rms_position_error"].as_f64().unwrap(),
            rms(&err),
        );
        close(
            "rms_velocity_error",
            a["rms_velocity_error"].as_f64().unwrap(),
            rms(&verr),
        );
    }
    assert_eq!(s["agents"][2]["fate"], "lost");
    assert!(s["agents"][2]["steps_alive"].as_f64().unwrap() < 160.0);
}
