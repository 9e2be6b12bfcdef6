//! The short soak CI runs: `standoff soak --faults 50` (about a minute on 2 cores) as real
//! processes. Every run must pass every invariant (`docs/reliability.md`, *Soak*), the
//! tables must count the 50 faults, and no run may leave anything behind. The 1,000-fault
//! soak is the documented command, not a test.

use std::collections::BTreeMap;
use std::time::Duration;

mod common;

/// The seed of the CI soak: its 50 faults (15 runs) include every kind, both latencies, two
/// realtime runs, a lone agent's kill that ends its run with no agents, and a kill of the
/// recorder (at step 60 of 16 agents, with a stopped agent and a continue planned after it)
/// that ends its run with `recorder_lost` (checked below, so a change of the planner cannot
/// quietly shrink what CI covers).
const SEED: &str = "36";

#[test]
fn fifty_faults_break_no_invariant_and_leave_nothing() {
    let tmp = common::tempdir();
    let out = tmp.path().join("soak");
    let out_s = out.display().to_string();
    let child = common::spawn(&["soak", "--faults", "50", "--seed", SEED, "--out", &out_s, "--quiet"]);
    let pid = child.id();
    let res = common::wait_with_watchdog(child, Duration::from_secs(600));
    let stdout = String::from_utf8_lossy(&res.stdout).into_owned();
    let stderr = String::from_utf8_lossy(&res.stderr);
    assert!(
        res.status.success(),
        "standoff soak failed ({}):\n{stdout}\n{stderr}",
        res.status
    );

    let mut rd = csv::Reader::from_path(out.join("soak.csv")).expect("soak.csv");
    let header: Vec<String> = rd.headers().expect("header").iter().map(str::to_owned).collect();
    let rows: Vec<BTreeMap<String, String>> = rd
        .records()
        .map(|rec| {
            header
                .iter()
                .cloned()
                .zip(rec.expect("a record").iter().map(str::to_owned))
                .collect()
        })
        .collect();
    let faults: usize = rows.iter().map(|r| r["faults"].parse::<usize>().expect("faults")).sum();
    assert_eq!(faults, 50);
    for inv in [
        "ends",
        "exit",
        "samples",
        "report",
        "files",
        "fates",
        "leftovers",
        "panics",
        "estimates",
    ] {
        assert!(rows.iter().all(|r| r[inv] == "ok"), "{inv}: {rows:?}");
    }
    let specs: String = rows.iter().map(|r| r["specs"].clone()).collect::<Vec<_>>().join(" ");
    for kind in [
        ":kill:agent",
        ":stop:",
        ":continue:",
        ":restart:",
        ":drop:",
        ":estimator",
        ":kill:recorder",
    ] {
        assert!(specs.contains(kind), "the CI soak plans no {kind}: {specs}");
    }
    assert!(rows.iter().any(|r| r["mode"] == "realtime"), "no realtime run");
    assert!(rows.iter().any(|r| r["latency"] == "0") && rows.iter().any(|r| r["latency"] == "1"));
    assert!(
        rows.iter()
            .any(|r| r["outcome"] == "no_agents" && r["exit_code"] == "6"),
        "no run ends without agents: {rows:?}"
    );
    // Every run with a recorder's kill ends for it, with its exit code.
    let killed: Vec<_> = rows.iter().filter(|r| r["specs"].contains(":kill:recorder")).collect();
    assert_eq!(killed.len(), 1, "one recorder kill: {rows:?}");
    for r in &killed {
        assert_eq!(
            (r["outcome"].as_str(), r["exit_code"].as_str()),
            ("recorder_lost", "9"),
            "{r:?}"
        );
    }
    assert_eq!(
        rows.iter().filter(|r| r["outcome"] == "recorder_lost").count(),
        killed.len()
    );

    let md = std::fs::read_to_string(out.join("summary.md")).expect("summary.md");
    for line in [
        // Those planned after the lone agent's kill (two) and after the recorder's kill (one)
        // never run: their runs have ended. (How many of the rest are in the files depends
        // on how far the killed recorder had written out.)
        "| faults the plans run up to their ends | 47 |",
        "| runs that lost their recorder (steps it took along) | 1 (",
        "| stuck runs | 0 |",
        "| lost samples | 0 |",
        "| leftover processes | 0 |",
        "| leftover /dev/shm entries | 0 |",
        "| panics | 0 |",
        "| invariant failures (runs) | 0 (0) |",
    ] {
        assert!(md.contains(line), "{line} not in summary.md:\n{md}");
    }
    assert!(
        stdout.contains("| stuck runs | 0 |"),
        "the summary is printed: {stdout}"
    );
    // The soak's own check, checked again from here: each run's id is `sk<soak pid>r<index>`.
    for r in &rows {
        common::assert_no_leftovers(&format!("sk{pid}r{}", r["run"]));
    }
}

/// Bad input is refused before anything runs.
#[test]
fn zero_faults_is_invalid_input() {
    let tmp = common::tempdir();
    let out_s = tmp.path().join("soak").display().to_string();
    let res = common::standoff(&["soak", "--faults", "0", "--out", &out_s], Duration::from_secs(60));
    assert_eq!(res.status.code(), Some(2), "{}", String::from_utf8_lossy(&res.stderr));
    assert!(String::from_utf8_lossy(&res.stderr).contains("--faults must be at least 1"));
}
