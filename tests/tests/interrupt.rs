//! A process that runs others as children (`standoff scale`, `standoff mc`, the launcher of
//! `standoff run`) takes them along when it is terminated, whenever the signal comes: a SIGTERM
//! to the driver alone (a `timeout`, a job scheduler) used to leave the current run stepping on
//! both cores after the driver had gone.

use std::path::Path;
use std::time::{Duration, Instant};

use nix::sys::signal::{Signal, kill};
use nix::unistd::Pid;

mod common;

/// The command line of a live process (`None` once it is gone or a zombie).
fn cmdline(pid: u32) -> Option<String> {
    let raw = std::fs::read(format!("/proc/{pid}/cmdline")).ok()?;
    (!raw.is_empty()).then(|| String::from_utf8_lossy(&raw).replace('\0', " "))
}

/// The value after `--run` in a command line.
fn run_of(cmd: &str) -> Option<String> {
    let mut words = cmd.split(' ');
    words.find(|w| *w == "--run")?;
    words.next().map(str::to_owned)
}

/// Starts `standoff ARGS`, waits (test-side polling of `/proc`) until it has at least `procs`
/// descendants, terminates it alone with SIGTERM, and checks that it exits with the
/// "interrupted" code, naming the interruption, leaving no process and no iceoryx2 node of its
/// runs behind. Returns its standard error.
fn terminate_driver(args: &[&str], procs: usize) -> String {
    let child = common::spawn(args);
    let pid = child.id();
    let t0 = Instant::now();
    let family = loop {
        let d = common::descendants(pid);
        if d.len() >= procs {
            break d;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(60),
            "standoff {args:?} did not start {procs} processes (has {})",
            d.len()
        );
        std::thread::sleep(Duration::from_millis(20));
    };
    let runs: std::collections::BTreeSet<String> = family
        .iter()
        .filter_map(|&p| cmdline(p))
        .filter_map(|c| run_of(&c))
        .collect();
    assert!(!runs.is_empty(), "no child of the driver names its run");
    kill(Pid::from_raw(pid as i32), Signal::SIGTERM).expect("SIGTERM to the driver");
    let out = common::wait_with_watchdog(child, Duration::from_secs(60));
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    assert_eq!(out.status.code(), Some(5), "the interrupted code; stderr:\n{stderr}");
    assert!(
        stderr.contains("interrupted"),
        "stderr names the interruption:\n{stderr}"
    );
    // The driver reaps its children before it exits; a process of the family still alive
    // would be an orphan of the run.
    let alive: Vec<(u32, String)> = family
        .iter()
        .filter_map(|&p| cmdline(p).filter(|c| c.contains("standoff")).map(|c| (p, c)))
        .collect();
    assert!(alive.is_empty(), "processes outlived the driver: {alive:?}");
    for run in &runs {
        common::assert_no_leftovers(run);
    }
    stderr
}

#[test]
fn a_terminated_scale_stops_its_floor_run_and_says_so() {
    let tmp = common::tempdir();
    let out = tmp.path().join("scale");
    let out_s = out.display().to_string();
    // The floor of two agents would step for hours; the driver is terminated once its five
    // processes (world, estimator, recorder, two agents) are up.
    let _ = terminate_driver(
        &[
            "scale",
            "--agents",
            "2",
            "--modes",
            "ipc_floor",
            "--steps",
            "5000000",
            "--repeats",
            "1",
            "--out",
            &out_s,
            "--quiet",
        ],
        5,
    );
    let md = std::fs::read_to_string(out.join("scale.md")).expect("scale.md is written");
    assert!(md.contains("## Interrupted"), "scale.md says it was interrupted:\n{md}");
    assert!(out.join("scale.csv").exists(), "scale.csv is written");
}

#[test]
fn a_terminated_scale_stops_a_swarm_run() {
    let tmp = common::tempdir();
    let out = tmp.path().join("scale");
    let out_s = out.display().to_string();
    // The swarm mode's child is a launcher: SIGTERM reaches it, and it stops its own roles
    // (launcher, world, estimator, recorder and two agents: six processes).
    let _ = terminate_driver(
        &[
            "scale",
            "--agents",
            "2",
            "--modes",
            "swarm",
            "--steps",
            "5000000",
            "--repeats",
            "1",
            "--out",
            &out_s,
            "--quiet",
        ],
        6,
    );
    assert!(Path::new(&out).join("scale.md").exists(), "scale.md is written");
}

#[test]
fn a_terminated_monte_carlo_stops_its_runs_and_writes_no_statistics() {
    let tmp = common::tempdir();
    let out = tmp.path().join("mc");
    let out_s = out.display().to_string();
    let stderr = terminate_driver(
        &[
            "mc",
            "--runs",
            "3",
            "--jobs",
            "1",
            "--duration",
            "10000000",
            "--out",
            &out_s,
            "--quiet",
        ],
        6,
    );
    assert!(stderr.contains("no statistics"), "{stderr}");
    assert!(
        !out.join("mc.csv").exists(),
        "no statistics over the seeds that happened to finish"
    );
}

#[test]
fn a_launcher_terminated_during_its_start_up_stops_its_roles() {
    let tmp = common::tempdir();
    let out = tmp.path().join("run");
    let out_s = out.display().to_string();
    // Terminated as soon as its first two roles are up, while it still spawns the others: it
    // used to die of the signal then (iceoryx2's handler was not installed yet) and leave them.
    let _ = terminate_driver(
        &[
            "run",
            "--agents",
            "8",
            "--duration",
            "5000000",
            "--out",
            &out_s,
            "--quiet",
            "--no-plots",
        ],
        2,
    );
}

/// Starts `standoff ARGS`, waits until it has `procs` descendants and `ready` holds, kills it
/// with SIGKILL (which it cannot catch) and checks that its descendants follow it within a
/// minute (the kernel's parent-death signal). Returns the run ids of the descendants.
fn kill_parent_outright(args: &[&str], procs: usize, ready: impl Fn() -> bool) -> Vec<String> {
    let mut child = common::spawn(args);
    let pid = child.id();
    let t0 = Instant::now();
    let family = loop {
        let d = common::descendants(pid);
        if d.len() >= procs && ready() {
            break d;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(60),
            "standoff {args:?} did not start {procs} processes"
        );
        std::thread::sleep(Duration::from_millis(20));
    };
    let runs: std::collections::BTreeSet<String> = family
        .iter()
        .filter_map(|&p| cmdline(p))
        .filter_map(|c| run_of(&c))
        .collect();
    kill(Pid::from_raw(pid as i32), Signal::SIGKILL).expect("SIGKILL to the parent");
    let _ = child.wait();
    let t1 = Instant::now();
    loop {
        let alive: Vec<(u32, String)> = family
            .iter()
            .filter_map(|&p| cmdline(p).filter(|c| c.contains("standoff")).map(|c| (p, c)))
            .collect();
        if alive.is_empty() {
            break;
        }
        if t1.elapsed() > Duration::from_secs(60) {
            for (p, _) in &alive {
                let _ = kill(Pid::from_raw(*p as i32), Signal::SIGKILL);
            }
            panic!("processes outlived their parent's SIGKILL by a minute: {alive:?}");
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    runs.into_iter().collect()
}

#[test]
fn a_launcher_killed_outright_takes_its_roles_along() {
    let tmp = common::tempdir();
    let out = tmp.path().join("run");
    let out_s = out.display().to_string();
    // Recorder, estimator, four agents and the world, stepping (the recorder has written rows).
    let telemetry = out.join("telemetry.csv");
    let runs = kill_parent_outright(
        &[
            "run",
            "--agents",
            "4",
            "--duration",
            "5000000",
            "--out",
            &out_s,
            "--quiet",
            "--no-plots",
        ],
        7,
        || std::fs::metadata(&telemetry).is_ok_and(|m| m.len() > 0),
    );
    // The roles stopped as on any SIGTERM: the recorder kept what it had received.
    let summary = std::fs::read_to_string(out.join("summary.json")).expect("the recorder wrote summary.json");
    assert!(summary.contains("\"terminated\""), "{summary}");
    for run in &runs {
        // Only the launcher's own node, killed, can remain; iceoryx2's cleanup removes it.
        let id = standoff_protocol::service::RunId::new(run).expect("run id");
        let _ = standoff_protocol::service::cleanup_dead_nodes(&id);
        common::assert_no_leftovers(run);
    }
}

#[test]
fn a_scale_driver_killed_outright_takes_its_run_along() {
    let tmp = common::tempdir();
    let out = tmp.path().join("scale");
    let out_s = out.display().to_string();
    let runs = kill_parent_outright(
        &[
            "scale",
            "--agents",
            "2",
            "--modes",
            "ipc_floor",
            "--steps",
            "5000000",
            "--repeats",
            "1",
            "--out",
            &out_s,
            "--quiet",
        ],
        5,
        || true,
    );
    for run in &runs {
        let id = standoff_protocol::service::RunId::new(run).expect("run id");
        let _ = standoff_protocol::service::cleanup_dead_nodes(&id);
        common::assert_no_leftovers(run);
    }
}
