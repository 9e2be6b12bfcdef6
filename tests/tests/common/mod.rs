//! Helpers shared by the end-to-end tests: locate the binary, give every test its own run id
//! and temp dir, run `standoff` with a watchdog, read results, check for leftovers.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Output, Stdio};
use std::sync::atomic::{AtomicU32, Ordering};
use std::time::{Duration, Instant};

use std::collections::BTreeMap;

use iceoryx2::node::NodeView;
use iceoryx2::prelude::*;
pub use standoff_launch::procs::{descendants, processes_of};
use standoff_protocol::service::{self, Ipc, RunId};

/// The `standoff` binary: `$STANDOFF_BIN`, or the one cargo built beside this test.
pub fn standoff_bin() -> PathBuf {
    if let Some(p) = std::env::var_os("STANDOFF_BIN") {
        return PathBuf::from(p);
    }
    let exe = std::env::current_exe().expect("test executable path");
    let dir = exe.parent().and_then(Path::parent).expect("target dir");
    let bin = dir.join("standoff");
    assert!(
        bin.exists(),
        "{} not found: build it first (`cargo build --release`) or set STANDOFF_BIN",
        bin.display()
    );
    bin
}

static COUNTER: AtomicU32 = AtomicU32::new(0);

/// A run id unique to this test process and call.
pub fn run_id(tag: &str) -> String {
    format!(
        "t{}{}{}",
        std::process::id(),
        tag,
        COUNTER.fetch_add(1, Ordering::SeqCst)
    )
}

/// Waits for a child with a watchdog: after `limit` kills it and every process below it (a
/// launcher's roles sit in a process group of their own, a driver's runs below the driver),
/// then fails the test.
pub fn wait_with_watchdog(mut child: Child, limit: Duration) -> Output {
    let t0 = Instant::now();
    loop {
        match child.try_wait() {
            Ok(Some(_)) => return child.wait_with_output().expect("collect output"),
            Ok(None) if t0.elapsed() > limit => {
                let pid = child.id();
                for p in descendants(pid).into_iter().chain([pid]) {
                    let _ =
                        nix::sys::signal::kill(nix::unistd::Pid::from_raw(p as i32), nix::sys::signal::Signal::SIGKILL);
                }
                let out = child.wait_with_output().expect("collect output");
                panic!(
                    "watchdog: standoff did not finish within {limit:?}; stderr:\n{}",
                    String::from_utf8_lossy(&out.stderr)
                );
            }
            Ok(None) => std::thread::sleep(Duration::from_millis(20)),
            Err(e) => panic!("waiting for standoff: {e}"),
        }
    }
}

/// Starts `standoff ARGS` (stdout and stderr piped).
pub fn spawn(args: &[&str]) -> Child {
    spawn_with_env(args, &[])
}

/// Starts `standoff ARGS` with the variables `env` added to its environment.
pub fn spawn_with_env(args: &[&str], env: &[(&str, &str)]) -> Child {
    Command::new(standoff_bin())
        .args(args)
        .envs(env.iter().copied())
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn standoff")
}

/// Runs `standoff ARGS` to the end under a watchdog.
pub fn standoff(args: &[&str], limit: Duration) -> Output {
    wait_with_watchdog(spawn(args), limit)
}

/// The outcome of one `standoff run`.
pub struct RunResult {
    /// Run id.
    pub run: String,
    /// Output directory.
    pub dir: PathBuf,
    /// Exit status.
    pub status: ExitStatus,
    /// Standard error.
    pub stderr: String,
    /// Standard output (`--json`).
    pub stdout: Vec<u8>,
}

impl RunResult {
    /// summary.json.
    pub fn summary(&self) -> serde_json::Value {
        let p = self.dir.join("summary.json");
        let text =
            std::fs::read_to_string(&p).unwrap_or_else(|e| panic!("{}: {e}\nstderr:\n{}", p.display(), self.stderr));
        serde_json::from_str(&text).expect("summary.json parses")
    }

    /// telemetry.csv bytes.
    pub fn telemetry_bytes(&self) -> Vec<u8> {
        std::fs::read(self.dir.join("telemetry.csv")).expect("telemetry.csv")
    }

    /// telemetry.csv rows as maps from column to value.
    pub fn telemetry(&self) -> Vec<std::collections::BTreeMap<String, f64>> {
        let mut r = csv::Reader::from_path(self.dir.join("telemetry.csv")).expect("telemetry.csv");
        let headers: Vec<String> = r.headers().expect("header").iter().map(str::to_owned).collect();
        r.records()
            .map(|rec| {
                let rec = rec.expect("row");
                headers
                    .iter()
                    .cloned()
                    .zip(rec.iter().map(|v| v.parse::<f64>().unwrap_or(f64::NAN)))
                    .collect()
            })
            .collect()
    }

    /// Asserts a zero exit code, printing stderr otherwise.
    pub fn assert_ok(&self) -> &Self {
        assert!(
            self.status.success(),
            "standoff run {} failed ({}):\n{}",
            self.run,
            self.status,
            self.stderr
        );
        self
    }
}

/// Every stderr line of a run is whole and names its writer (`standoff:`, `world:`,
/// `agent:<i>:`, `estimator:`, `recorder:`): the roles share the launcher's stderr, and a line
/// written in pieces (`eprintln!` on Rust's unbuffered stderr) would interleave with another
/// role's.
pub fn assert_whole_lines(stderr: &str) {
    for line in stderr.lines() {
        let who = line.split(':').next().unwrap_or("");
        let role = matches!(who, "standoff" | "world" | "estimator" | "recorder")
            || line
                .strip_prefix("agent:")
                .and_then(|r| r.split(':').next())
                .is_some_and(|id| !id.is_empty() && id.bytes().all(|b| b.is_ascii_digit()));
        assert!(
            role,
            "a stderr line that does not name its role (or was cut): {line:?}\n{stderr}"
        );
    }
}

impl RunResult {
    /// The result of a finished `standoff run` of `run` into `dir`; its stderr is held to
    /// [`assert_whole_lines`].
    pub fn from_output(run: String, dir: PathBuf, out: &Output) -> Self {
        assert_whole_lines(&String::from_utf8_lossy(&out.stderr));
        RunResult {
            run,
            dir,
            status: out.status,
            stderr: String::from_utf8_lossy(&out.stderr).into_owned(),
            stdout: out.stdout.clone(),
        }
    }
}

thread_local! {
    /// The `[comms] latency` the swarm runs of this test thread get (`--latency`), set by
    /// [`both_latencies!`]; `None`: the scenario's own.
    static LATENCY: std::cell::Cell<Option<&'static str>> = const { std::cell::Cell::new(None) };
}

/// Runs `f` with every swarm it starts on this thread at latency `lat` (`"0"` or `"1"`).
pub fn at_latency(lat: &'static str, f: impl FnOnce()) {
    LATENCY.with(|l| l.set(Some(lat)));
    f();
    LATENCY.with(|l| l.set(None));
}

/// Generates, for each named test body `fn name()`, a module `name` with the tests `latency_0`
/// and `latency_1` that run it at that `[comms] latency`.
#[macro_export]
macro_rules! both_latencies {
    ($($name:ident),* $(,)?) => {
        $(
            mod $name {
                #[test]
                fn latency_0() {
                    super::at_latency("0", super::$name);
                }
                #[test]
                fn latency_1() {
                    super::at_latency("1", super::$name);
                }
            }
        )*
    };
}

/// `--latency L` when this thread runs at a latency ([`at_latency`]).
pub fn latency_args() -> Vec<&'static str> {
    LATENCY
        .with(|l| l.get())
        .map_or_else(Vec::new, |lat| vec!["--latency", lat])
}

/// Runs the swarm with `extra` arguments in a fresh temp dir under a fresh run id.
pub fn run_swarm(tmp: &Path, tag: &str, extra: &[&str]) -> RunResult {
    run_swarm_with_env(tmp, tag, extra, &[])
}

/// [`run_swarm`] with the variables `env` added to the launcher's environment (its children
/// inherit them).
pub fn run_swarm_with_env(tmp: &Path, tag: &str, extra: &[&str], env: &[(&str, &str)]) -> RunResult {
    let run = run_id(tag);
    let dir = tmp.join(&run);
    let dir_s = dir.display().to_string();
    let mut args = vec!["run", "--run", &run, "--out", &dir_s, "--no-plots"];
    args.extend(latency_args());
    args.extend_from_slice(extra);
    let out = wait_with_watchdog(spawn_with_env(&args, env), Duration::from_secs(180));
    let res = RunResult::from_output(run.clone(), dir, &out);
    assert_no_leftovers(&run);
    res
}

/// A `standoff run` going on in the background, for the tests that act on it while it runs.
pub struct Started {
    /// Run id.
    pub run: String,
    /// Output directory.
    pub dir: PathBuf,
    /// The launcher.
    pub child: Child,
}

/// Starts `standoff run --quiet --no-plots EXTRA...` in a fresh directory of `tmp` under a fresh
/// run id (`tag` names it), without waiting.
pub fn start_swarm(tmp: &Path, tag: &str, extra: &[&str]) -> Started {
    let run = run_id(tag);
    let dir = tmp.join(&run);
    let dir_s = dir.display().to_string();
    let mut args = vec!["run", "--run", &run, "--out", &dir_s, "--quiet", "--no-plots"];
    args.extend(latency_args());
    args.extend_from_slice(extra);
    let child = spawn(&args);
    Started { run, dir, child }
}

/// Sends SIGINT to `child` (Ctrl-C at a terminal reaches the launcher so).
pub fn interrupt(child: &Child) {
    nix::sys::signal::kill(
        nix::unistd::Pid::from_raw(child.id() as i32),
        nix::sys::signal::Signal::SIGINT,
    )
    .expect("SIGINT delivered");
}

/// No iceoryx2 node of the run (alive or dead) and no process naming the run remains.
pub fn assert_no_leftovers(run: &str) {
    let id = RunId::new(run).expect("run id");
    let (alive, dead) = service::count_nodes(&id).expect("node list");
    assert_eq!(
        (alive, dead),
        (0, 0),
        "run {run} left iceoryx2 nodes behind (alive, dead)"
    );
    let procs = processes_of(run);
    assert!(procs.is_empty(), "run {run} left processes behind: {procs:?}");
    let shm = service::shm_entries(&id);
    assert!(shm.is_empty(), "run {run} left /dev/shm entries behind: {shm:?}");
}

/// A temp dir for one test.
pub fn tempdir() -> tempfile::TempDir {
    tempfile::Builder::new()
        .prefix("standoff-test-")
        .tempdir()
        .expect("tempdir")
}

/// Per-agent summary values as (id, value).
pub fn agent_values(summary: &serde_json::Value, key: &str) -> Vec<f64> {
    summary["agents"]
        .as_array()
        .expect("agents")
        .iter()
        .map(|a| a[key].as_f64().unwrap_or(f64::NAN))
        .collect()
}

/// Alive iceoryx2 nodes of a run as (name, pid).
pub fn alive_nodes(run: &str) -> BTreeMap<String, u32> {
    let cfg = RunId::new(run).expect("run id").config().expect("config");
    let mut out = BTreeMap::new();
    let _ = Node::<Ipc>::list(&cfg, |s| {
        if let NodeState::Alive(v) = &s
            && let Some(d) = v.details().as_ref()
        {
            out.insert(d.name().to_string(), d.process_id().value() as u32);
        }
        CallbackProgression::Continue
    });
    out
}

/// The pid of the run's alive node `name`, if any.
pub fn pid_of(run: &str, name: &str) -> Option<u32> {
    alive_nodes(run).get(name).copied()
}

/// Waits (up to 30 s, polling the node list: test-side only) until the run's node `name` is alive.
pub fn wait_for_node(run: &str, name: &str) -> u32 {
    let t0 = Instant::now();
    loop {
        if let Some(pid) = pid_of(run, name) {
            return pid;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(30),
            "node {name} of run {run} did not appear"
        );
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// The counters a run's world (the swarm's or a floor's) wrote beside its `timing.csv` (same
/// stem, `.json`).
pub fn world_counters(timing_csv: &Path) -> serde_json::Value {
    let p = timing_csv.with_extension("json");
    let text = std::fs::read_to_string(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
    serde_json::from_str(&text).expect("the world's counters are JSON")
}

/// How many processes of each role (`standoff ROLE ...`, the word after the executable) the
/// scale driver saw in a run, from the run directory's `procs.json`.
pub fn proc_roles(run_dir: &Path) -> BTreeMap<String, usize> {
    let p = run_dir.join("procs.json");
    let text = std::fs::read_to_string(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
    let j: serde_json::Value = serde_json::from_str(&text).expect("procs.json is JSON");
    let mut roles = BTreeMap::new();
    for proc in j["procs"].as_array().expect("procs is an array") {
        *roles.entry(proc["role"].as_str().unwrap_or("").to_owned()).or_default() += 1;
    }
    roles
}
