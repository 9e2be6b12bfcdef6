//! A process that runs others as children (`standoff scale`, `standoff mc`, the launcher of
//! `standoff run`) takes them along when it is terminated, whenever the signal comes: a SIGTERM
//! to the driver alone (a `timeout`, a job scheduler) used to leave the current run stepping on
//! both cores after the driver had gone.

use std::collections::BTreeSet;
use std::path::Path;
use std::process::Child;
use std::time::{Duration, Instant};

use nix::sys::signal::{Signal, kill};
use nix::unistd::Pid;
use standoff_protocol::service::{self, RunId};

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

/// A `standoff` process under test, and the processes and runs it had started when it was
/// ready.
struct Family {
    pid: u32,
    members: Vec<u32>,
    runs: BTreeSet<String>,
}

impl Family {
    /// Starts `standoff ARGS` and waits (test-side polling of `/proc`) until it has at least
    /// `procs` descendants and `ready` holds.
    fn start(args: &[&str], procs: usize, ready: impl Fn() -> bool) -> (Child, Self) {
        let child = common::spawn(args);
        let pid = child.id();
        let t0 = Instant::now();
        let members = loop {
            let d = common::descendants(pid);
            if d.len() >= procs && ready() {
                break d;
            }
            assert!(
                t0.elapsed() < Duration::from_secs(60),
                "standoff {args:?} did not start {procs} processes (has {})",
                d.len()
            );
            std::thread::sleep(Duration::from_millis(20));
        };
        let runs: BTreeSet<String> = members
            .iter()
            .filter_map(|&p| cmdline(p))
            .filter_map(|c| run_of(&c))
            .collect();
        assert!(!runs.is_empty(), "no child of standoff {args:?} names its run");
        (child, Self { pid, members, runs })
    }

    /// The members still alive (neither reaped nor zombies), with their command lines.
    fn alive(&self) -> Vec<(u32, String)> {
        self.members
            .iter()
            .filter_map(|&p| cmdline(p).filter(|c| c.contains("standoff")).map(|c| (p, c)))
            .collect()
    }

    fn signal(&self, sig: Signal) {
        kill(Pid::from_raw(self.pid as i32), sig).expect("signal to the parent");
    }

    /// No iceoryx2 node of the family's runs is left once iceoryx2's dead-node cleanup has
    /// run (a parent killed outright leaves its own node dead), and no process naming them.
    fn assert_no_leftovers(&self) {
        for run in &self.runs {
            let id = RunId::new(run).expect("run id");
            let _ = service::cleanup_dead_nodes(&id);
            common::assert_no_leftovers(run);
        }
    }
}

/// `standoff scale` of one run of `mode` with two agents that would step for hours.
fn long_scale<'a>(mode: &'a str, out: &'a str) -> [&'a str; 12] {
    [
        "scale",
        "--agents",
        "2",
        "--modes",
        mode,
        "--steps",
        "5000000",
        "--repeats",
        "1",
        "--out",
        out,
        "--quiet",
    ]
}

/// Starts `standoff ARGS`, waits until it has at least `procs` descendants, terminates it
/// alone with SIGTERM, and checks that it exits with the "interrupted" code, naming the
/// interruption, leaving no process and no iceoryx2 node of its runs behind (it reaps its
/// children and cleans up before it exits). Returns its standard error.
fn terminate_driver(args: &[&str], procs: usize) -> String {
    let (child, f) = Family::start(args, procs, || true);
    f.signal(Signal::SIGTERM);
    let out = common::wait_with_watchdog(child, Duration::from_secs(60));
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    assert_eq!(out.status.code(), Some(5), "the interrupted code; stderr:\n{stderr}");
    assert!(
        stderr.contains("interrupted"),
        "stderr names the interruption:\n{stderr}"
    );
    let alive = f.alive();
    assert!(alive.is_empty(), "processes outlived the driver: {alive:?}");
    f.assert_no_leftovers();
    stderr
}

#[test]
fn a_terminated_scale_stops_its_floor_run_and_says_so() {
    let tmp = common::tempdir();
    let out = tmp.path().join("scale");
    let out_s = out.display().to_string();
    // The floor's five processes (world, estimator, recorder, two agents) are up as soon as it
    // is stepping.
    let _ = terminate_driver(&long_scale("ipc_floor", &out_s), 5);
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
    let _ = terminate_driver(&long_scale("swarm", &out_s), 6);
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
            "5000000",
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
    let _ = terminate_driver(&endless_run("8", &out_s), 2);
}

/// `standoff run` of `agents` agents into `out`, quiet, without figures, for longer than any
/// test waits (it is always stopped).
fn endless_run<'a>(agents: &'a str, out: &'a str) -> [&'a str; 9] {
    [
        "run",
        "--agents",
        agents,
        "--duration",
        "5000000",
        "--out",
        out,
        "--quiet",
        "--no-plots",
    ]
}

/// Starts `standoff ARGS`, waits until it has `procs` descendants and `ready` holds, kills it
/// with SIGKILL (which it cannot catch) and checks that its descendants follow it within a
/// minute (the kernel's parent-death signal) and leave nothing behind.
fn kill_parent_outright(args: &[&str], procs: usize, ready: impl Fn() -> bool) {
    let (mut child, f) = Family::start(args, procs, ready);
    f.signal(Signal::SIGKILL);
    let _ = child.wait();
    let t0 = Instant::now();
    loop {
        let alive = f.alive();
        if alive.is_empty() {
            break;
        }
        if t0.elapsed() > Duration::from_secs(60) {
            for (p, _) in &alive {
                let _ = kill(Pid::from_raw(*p as i32), Signal::SIGKILL);
            }
            panic!("processes outlived their parent's SIGKILL by a minute: {alive:?}");
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    f.assert_no_leftovers();
}

#[test]
fn a_launcher_killed_outright_takes_its_roles_along() {
    let tmp = common::tempdir();
    let out = tmp.path().join("run");
    let out_s = out.display().to_string();
    // Recorder, estimator, four agents and the world, stepping (the recorder has written rows).
    let telemetry = out.join("telemetry.csv");
    kill_parent_outright(&endless_run("4", &out_s), 7, || {
        std::fs::metadata(&telemetry).is_ok_and(|m| m.len() > 0)
    });
    // The roles stopped as on any SIGTERM: the recorder kept what it had received.
    let summary = std::fs::read_to_string(out.join("summary.json")).expect("the recorder wrote summary.json");
    assert!(summary.contains("\"terminated\""), "{summary}");
}

#[test]
fn a_scale_driver_killed_outright_takes_its_run_along() {
    let tmp = common::tempdir();
    let out = tmp.path().join("scale");
    let out_s = out.display().to_string();
    kill_parent_outright(&long_scale("ipc_floor", &out_s), 5, || true);
}
