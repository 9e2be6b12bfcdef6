//! `standoff scale`: how the lockstep swarm scales with the number of agents N, against two
//! floors (see `docs/performance.md`):
//!
//! | mode            | what runs                                                                   |
//! |-----------------|-----------------------------------------------------------------------------|
//! | `swarm`         | `standoff run --agents N --timing`: world, N agents, estimator, recorder     |
//! | `ipc_floor`     | `standoff run --agents N --timing --null-step`: the same roles and protocol  |
//! |                 | (services, messages, sizes, wake-ups) with the math taken out                |
//! | `compute_floor` | `floor-compute`: the real step functions in one process, no IPC              |
//! |                 | ([`crate::harness`])                                                        |
//! | `ipc_barrier`   | the bare world → agents → world barrier ([`crate::barrier`]): one tick      |
//! |                 | waking the swarm, one answer per agent (the host's yardstick, on request)    |
//!
//! For every N, mode and repeat it spawns the run as a child of this executable, watches it
//! from outside and reads what it wrote:
//! - **step times**: `timing.csv` (`step,wall_ns,measure_ns,fuse_ns`, measured by the world
//!   around each step and its two halves, `standoff_protocol::timing`);
//!   step 0 carries connection set-up and is left out, so K steady steps remain. steps/s is
//!   K / (sum of steady step times), the median over repeats; latency median and p99 pool the
//!   steady steps of all repeats.
//! - **start-up**: an observer node in the run's iceoryx2 prefix listens on the swarm's wake-up
//!   service and tick stream until the first tick (then drops its listener, so it does not wake
//!   during the steps); start-up is spawn → first tick.
//! - **throughput on the wall clock**: the observer's tick subscriber (drained only when the
//!   sampler runs) dates the steps: `wall_steps_per_s` is a cross-check of steps/s by another
//!   clock (the world's steps run from one start to the next, so only the loop's own
//!   bookkeeping lies between them).
//! - **CPU, context switches, memory**: `/proc/<pid>/schedstat` (ns on the CPU), `status`
//!   (`VmHWM`, `RssAnon`, context switches) of every process of the run, sampled every 2N ms
//!   (10..100 ms) while it steps; CPU and switches per agent-step are differences between the
//!   first and the last sample taken while stepping, so start-up and teardown are excluded.
//!   (Sampling is a clock of the instrument, not a wait of the system under test.)
//! - **shared memory**: the apparent and allocated sizes of the `/dev/shm` objects under the
//!   run's prefix `so_<run id>_`, the maximum over the scans.
//! - **messages and bytes per step** follow from the design ([`traffic()`]), not from counting.
//!
//! Outputs: `scale.csv`, `scale.md`, `scale_steps.{png,svg}`, `scale_latency.{png,svg}` (log-log;
//! `--replot` draws them again from `scale.csv`) and every run's own directory `MODE-N-R/`.
//!
//! Invariants: the tables are a pure function of the measured runs (sorted by N, mode, repeat);
//! a failed run is reported with its reason and left out of the statistics, and makes the
//! command exit non-zero. What it does not do: pin processes to cores, or assert a time.
//!
//! Here: the command (arguments, modes, starting and measuring one run, the driver);
//! `traffic` the per-step message model, `watch` the `/proc` and `/dev/shm` observer, `table`
//! the statistics per (N, mode), `scale.csv` and `scale.md`, `plot` the figures.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, anyhow, bail};
use nix::sys::signal::{Signal, kill};
use nix::unistd::Pid;
use standoff_launch::cli::Exit;
use standoff_launch::interrupt::Interrupt;
use standoff_protocol::msg;
use standoff_protocol::service::{self, RunId};
use standoff_protocol::timing::{self, StepTiming};

use crate::stats::median;

mod plot;
mod table;
mod traffic;
mod watch;

pub use table::{CSV_HEADER, Row};
pub use traffic::{Traffic, traffic};

use table::{markdown, read_csv, rows, write_csv};
use watch::{SHM_EVERY, Watch, children_of, role_of, summarize_watch, write_proc_report};

/// What one run of the experiment measures.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, clap::ValueEnum)]
pub enum Mode {
    /// The real multi-process swarm (`standoff run`).
    #[value(name = "swarm")]
    Swarm,
    /// The same roles running their null step (`standoff run --null-step`): every message and
    /// wake-up of the swarm, no math.
    #[value(name = "ipc_floor")]
    IpcFloor,
    /// The real step functions in one process, no IPC.
    #[value(name = "compute_floor")]
    ComputeFloor,
    /// The bare barrier: one tick that wakes the swarm, one answer per agent that wakes the
    /// world; no observations, relays, estimator or recorder. It measures the host: how fast
    /// this machine wakes N processes and hears from them. Not run unless asked for.
    #[value(name = "ipc_barrier")]
    IpcBarrier,
}

impl Mode {
    /// Whether the run goes through the launcher (`standoff run`, with its run directory).
    pub fn is_launched(self) -> bool {
        matches!(self, Mode::Swarm | Mode::IpcFloor)
    }

    /// The name used on the command line and in the tables.
    pub fn name(self) -> &'static str {
        match self {
            Mode::Swarm => "swarm",
            Mode::IpcFloor => "ipc_floor",
            Mode::ComputeFloor => "compute_floor",
            Mode::IpcBarrier => "ipc_barrier",
        }
    }

    fn tag(self) -> &'static str {
        match self {
            Mode::Swarm => "sw",
            Mode::IpcFloor => "ip",
            Mode::ComputeFloor => "cp",
            Mode::IpcBarrier => "bb",
        }
    }
}

/// `standoff scale`.
#[derive(Debug, Clone, clap::Args)]
pub struct ScaleArgs {
    /// Scenario file or embedded name (default: paper); its first robot is replicated N times.
    pub scenario: Option<String>,
    /// Swarm sizes N, comma-separated (1..=64 each).
    #[arg(long, value_delimiter = ',', default_value = "1,2,4,8,16,32,64")]
    pub agents: Vec<usize>,
    /// Steady lockstep steps per run (step 0, with its connection set-up, comes on top).
    #[arg(long, default_value_t = 1000)]
    pub steps: u64,
    /// Runs per N and mode; the tables give medians over them.
    #[arg(long, default_value_t = 3)]
    pub repeats: usize,
    /// Modes to run, comma-separated.
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "swarm,ipc_floor,compute_floor,ipc_barrier"
    )]
    pub modes: Vec<Mode>,
    /// Output directory (default: runs/scale).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Override the scenario's seed.
    #[arg(long)]
    pub seed: Option<u64>,
    /// The swarm's `[comms] latency` in every mode that runs it: 1, one wake-up per agent
    /// and step; 0, instant fusion (two wake-ups).
    #[arg(long, default_value_t = 1)]
    pub latency: u32,
    /// Kill a run that has not finished after this many seconds.
    #[arg(long, default_value_t = 300)]
    pub timeout_s: u64,
    /// Do not print progress.
    #[arg(long)]
    pub quiet: bool,
    /// Run nothing: draw the figures again from `OUT/scale.csv`.
    #[arg(long)]
    pub replot: bool,
    /// Keep every swarm run's `telemetry.csv`, `track.csv` and `run.mcap` (by default they are
    /// removed once the run is measured: 55 MB per 64-agent run of 1000 steps, 0.3 GB for the
    /// default N = 1..64 with 3 repeats; the recorder still writes them, so their cost is
    /// measured).
    #[arg(long)]
    pub keep_telemetry: bool,
}

/// What one run measured.
#[derive(Debug, Clone, Default)]
struct RunResult {
    mode: Option<Mode>,
    n: usize,
    repeat: usize,
    error: Option<String>,
    /// The steady steps (step 0 left out) and their halves (`timing.csv`).
    halves: Vec<StepTiming>,
    startup_s: Option<f64>,
    startup_launcher_s: Option<f64>,
    wall_steps_per_s: Option<f64>,
    cpu_ns_per_agent_step: Option<f64>,
    cpu_ns_per_step: Option<f64>,
    world_cpu_ns_per_step: Option<f64>,
    ctxsw_per_agent_step: Option<f64>,
    rss_agent_kb: Option<u64>,
    rss_anon_agent_kb: Option<u64>,
    rss_world_kb: Option<u64>,
    rss_total_kb: Option<u64>,
    shm: Option<(u64, u64, u64)>,
    counters: Option<serde_json::Value>,
}

impl RunResult {
    fn steps_per_s(&self) -> Option<f64> {
        let total: u64 = self.halves.iter().map(|h| h.wall_ns).sum();
        (total > 0).then(|| self.halves.len() as f64 * 1e9 / total as f64)
    }

    /// The steady step times, µs.
    fn step_us(&self) -> impl Iterator<Item = f64> + '_ {
        self.halves.iter().map(|h| h.wall_ns as f64 / 1e3)
    }
}

/// Reads a `timing.csv`; returns the steady steps (step 0 dropped).
fn read_timing(path: &Path) -> Result<Vec<StepTiming>> {
    let text = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let mut out = timing::from_csv(&text).with_context(|| format!("reading {}", path.display()))?;
    if out.len() < 2 {
        bail!("{}: {} steps recorded", path.display(), out.len());
    }
    out.remove(0);
    Ok(out)
}

/// Puts a finished run's files on disk before the next run starts. A 64-agent swarm run
/// writes about 56 MB (`telemetry.csv`, `run.mcap`), and the kernel writes dirty pages back
/// 30 s later, in the middle of whichever run is then being measured; flushing here keeps
/// each run's file writing in its own run (its recorder pays for the copies) and the
/// write-back between runs. Best effort: a file that cannot be flushed is left alone.
fn settle(dir: &Path) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for e in entries.flatten() {
        if e.file_type().is_ok_and(|t| t.is_file())
            && let Ok(f) = std::fs::File::open(e.path())
        {
            let _ = f.sync_all();
        }
    }
}

/// The files of a swarm run that only a reader of its telemetry needs; `standoff scale` removes
/// them once the run is measured unless `--keep-telemetry`.
const TELEMETRY_FILES: [&str; 3] = ["telemetry.csv", "track.csv", "run.mcap"];

/// Removes a measured swarm run's telemetry files (before [`settle`], so that their dirty
/// pages are dropped instead of written back). Best effort, as `settle`.
fn drop_telemetry(dir: &Path) {
    for f in TELEMETRY_FILES {
        let _ = std::fs::remove_file(dir.join(f));
    }
}

/// Starts one child of a run and tracks it, so that an interrupt of the driver reaches it.
fn spawn(p: &Plan, args: &[String], log: &std::fs::File, env: &[(&str, &str)]) -> Result<Child> {
    let mut cmd = Command::new(p.exe);
    standoff_launch::interrupt::die_with_me(&mut cmd);
    let child = cmd
        .args(args)
        .envs(env.iter().copied())
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(log.try_clone().context("duplicating the log file")?)
        .spawn()
        .with_context(|| format!("spawning {} {}", p.exe.display(), args.join(" ")))?;
    p.interrupt.track(child.id());
    Ok(child)
}

/// The last `n` lines of a run's `stderr.log`, joined, for a failure message.
fn log_tail(path: &Path, n: usize) -> String {
    let text = std::fs::read_to_string(path).unwrap_or_default();
    let lines: Vec<&str> = text.lines().filter(|l| !l.trim().is_empty()).collect();
    lines[lines.len().saturating_sub(n)..].join(" | ")
}

/// Everything one run needs to be started and watched.
struct Plan<'a> {
    exe: &'a Path,
    a: &'a ScaleArgs,
    mode: Mode,
    n: usize,
    repeat: usize,
    dir: PathBuf,
    run: RunId,
    ts: f64,
    interrupt: &'a Interrupt,
}

/// Starts the children of a plan into `children`; the first child is the one whose exit ends
/// the run. On an error the children started so far are in `children`, for the caller to stop.
fn start(p: &Plan, children: &mut Vec<(String, Child)>) -> Result<()> {
    let log_path = p.dir.join("stderr.log");
    let log = std::fs::File::create(&log_path).with_context(|| format!("creating {}", log_path.display()))?;
    let rid = p.run.as_str().to_owned();
    let steps = p.a.steps.to_string();
    let n = p.n.to_string();
    let timing = p.dir.join("timing.csv").display().to_string();
    match p.mode {
        Mode::Swarm | Mode::IpcFloor => {
            let mut args: Vec<String> = vec!["run".into()];
            args.extend(p.a.scenario.iter().cloned());
            if let Some(seed) = p.a.seed {
                args.extend(["--seed".into(), seed.to_string()]);
            }
            args.extend([
                "--latency".into(),
                p.a.latency.to_string(),
                "--agents".into(),
                n,
                "--duration".into(),
                format!("{}", p.a.steps as f64 * p.ts),
                "--timing".into(),
                "--quiet".into(),
                "--no-plots".into(),
                "--out".into(),
                p.dir.display().to_string(),
                "--run".into(),
                rid,
            ]);
            if p.mode == Mode::IpcFloor {
                args.push("--null-step".into());
            }
            children.push(("launcher".to_owned(), spawn(p, &args, &log, &[])?));
        }
        Mode::IpcBarrier => {
            // Agents first, the world last, as the launcher does; the world leads the list.
            for i in 0..p.n {
                let args: Vec<String> = vec![
                    "barrier-agent".into(),
                    "--run".into(),
                    rid.clone(),
                    "--id".into(),
                    i.to_string(),
                    "--agents".into(),
                    n.clone(),
                ];
                children.push(("barrier-agent".to_owned(), spawn(p, &args, &log, &[])?));
            }
            let args: Vec<String> = vec![
                "barrier-world".into(),
                "--run".into(),
                rid,
                "--agents".into(),
                n,
                "--steps".into(),
                steps,
                "--timing-out".into(),
                timing,
            ];
            let world = spawn(p, &args, &log, &[])?;
            children.insert(0, ("barrier-world".to_owned(), world));
        }
        Mode::ComputeFloor => {
            let mut args: Vec<String> = vec!["floor-compute".into()];
            args.extend(p.a.scenario.iter().cloned());
            if let Some(seed) = p.a.seed {
                args.extend(["--seed".into(), seed.to_string()]);
            }
            args.extend([
                "--latency".into(),
                p.a.latency.to_string(),
                "--agents".into(),
                n,
                "--steps".into(),
                steps,
                "--timing-out".into(),
                timing,
            ]);
            children.push(("floor-compute".to_owned(), spawn(p, &args, &log, &[])?));
        }
    }
    Ok(())
}

/// The pids (and roles) a run consists of right now.
/// The roles of the pids seen so far (a pid's command line is read once).
type Roles = BTreeMap<u32, String>;

fn run_pids(mode: Mode, lead: u32, own: &[(u32, String)], roles: &mut Roles) -> Vec<(u32, String)> {
    match mode {
        Mode::Swarm | Mode::IpcFloor => {
            let mut v: Vec<(u32, String)> = children_of(lead)
                .into_iter()
                .map(|p| (p, roles.entry(p).or_insert_with(|| role_of(p)).clone()))
                .collect();
            v.push((lead, "launcher".into()));
            v
        }
        _ => own.to_vec(),
    }
}

fn kill_all(pids: &[(u32, String)], sig: Signal) {
    for (pid, _) in pids {
        let _ = kill(Pid::from_raw(*pid as i32), sig);
    }
}

/// Runs one plan and measures it.
fn measure(p: &Plan) -> RunResult {
    let mut r = RunResult {
        mode: Some(p.mode),
        n: p.n,
        repeat: p.repeat,
        ..RunResult::default()
    };
    if let Err(e) = measure_into(p, &mut r) {
        r.error = Some(format!("{e:#}"));
    }
    // The run's processes and our observer are gone: leave nothing of it in shared memory (the
    // launcher could not, while the observer's node was there; the barrier has no launcher).
    if let Err(e) = service::remove_run_leftovers(&p.run) {
        standoff_protocol::elog!("scale: run {}: shared memory not cleaned: {e}", p.run);
    }
    r
}

fn measure_into(p: &Plan, r: &mut RunResult) -> Result<()> {
    std::fs::create_dir_all(&p.dir).with_context(|| format!("creating {}", p.dir.display()))?;
    let mut watch = match p.mode {
        Mode::ComputeFloor => None,
        _ => Some(Watch::new(&p.run, p.n)?),
    };
    let t0 = Instant::now();
    let mut children = Vec::new();
    if let Err(e) = start(p, &mut children) {
        for (_, c) in &mut children {
            let _ = c.kill();
            let _ = c.wait();
            p.interrupt.untrack(c.id());
        }
        return Err(e);
    }
    let own: Vec<(u32, String)> = children.iter().map(|(role, c)| (c.id(), role.clone())).collect();
    let lead = own[0].0;
    // One thread reaps the children in order and reports each exit, so the sampler below never
    // polls for them.
    let (tx, rx) = mpsc::channel::<(usize, ExitStatus)>();
    let interrupt = p.interrupt.clone();
    let reaper = std::thread::spawn(move || {
        for (i, (_, mut c)) in children.into_iter().enumerate() {
            if let Ok(st) = c.wait() {
                interrupt.untrack(c.id());
                let _ = tx.send((i, st));
            }
        }
    });
    let limit = t0 + Duration::from_secs(p.a.timeout_s);
    // Sampling costs about 40 µs of the driver's CPU per process: keep it near 2 % of a core.
    let interval = Duration::from_millis((2 * p.n as u64).clamp(10, 100));
    let mut lead_status: Option<ExitStatus> = None;
    let mut pids = own.clone();
    let mut n_samples = 0u64;
    let mut roles = Roles::new();
    // A child that exited before the first tick was seen: the rest of the run still gets its
    // exit (it may be the lead's, which ends the run).
    let mut exited_early = None;
    if let Some(w) = watch.as_mut() {
        let (ticked, exit) = w.await_first_tick(limit, &rx);
        exited_early = exit;
        if ticked {
            r.startup_s = Some(t0.elapsed().as_secs_f64());
            // At once, so that even a run shorter than one sampling interval has its memory
            // figures.
            pids = run_pids(p.mode, lead, &own, &mut roles);
            w.sample(t0.elapsed(), &pids, true);
            n_samples += 1;
        }
    }
    let mut exited = 0;
    match exited_early {
        Some((0, st)) => lead_status = Some(st),
        Some(_) => exited += 1,
        None => {}
    }
    while lead_status.is_none() {
        match rx.recv_timeout(interval) {
            Ok((0, st)) => lead_status = Some(st),
            Ok(_) => {}
            Err(mpsc::RecvTimeoutError::Disconnected) => break,
            Err(mpsc::RecvTimeoutError::Timeout) => {
                if Instant::now() > limit {
                    kill_all(&pids, Signal::SIGTERM);
                    std::thread::sleep(Duration::from_secs(3));
                    kill_all(&run_pids(p.mode, lead, &own, &mut roles), Signal::SIGKILL);
                    kill_all(&pids, Signal::SIGKILL);
                    let _ = reaper.join();
                    bail!(
                        "{} N={} did not finish within {} s; killed",
                        p.mode.name(),
                        p.n,
                        p.a.timeout_s
                    );
                }
                if let Some(w) = watch.as_mut() {
                    pids = run_pids(p.mode, lead, &own, &mut roles);
                    w.sample(t0.elapsed(), &pids, n_samples.is_multiple_of(SHM_EVERY));
                    n_samples += 1;
                }
            }
        }
    }
    // The lead is gone: give the rest a moment to follow, then make sure they did.
    let rest = own.len().saturating_sub(1);
    let grace = Instant::now() + Duration::from_secs(10);
    while exited < rest {
        match rx.recv_timeout(grace.saturating_duration_since(Instant::now())) {
            Ok(_) => exited += 1,
            Err(_) => {
                kill_all(&own[1..], Signal::SIGKILL);
                break;
            }
        }
    }
    let _ = reaper.join();
    let status = lead_status.ok_or_else(|| anyhow!("the {} process vanished", own[0].1))?;
    if !status.success() {
        bail!(
            "{} exited with {status}: {}",
            own[0].1,
            log_tail(&p.dir.join("stderr.log"), 4)
        );
    }
    r.halves = read_timing(&p.dir.join("timing.csv"))?;
    if p.mode.is_launched() {
        let j: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(p.dir.join("launcher.json")).context("reading launcher.json")?,
        )?;
        r.startup_launcher_s = j.get("startup_s").and_then(serde_json::Value::as_f64);
    } else if let Ok(text) = std::fs::read_to_string(p.dir.join("timing.json")) {
        r.counters = serde_json::from_str(&text).ok();
    }
    if let Some(w) = watch {
        summarize_watch(&w, r);
        write_proc_report(&p.dir.join("procs.json"), &w)?;
    } else if let Some(c) = &r.counters {
        let steps = c.get("steps").and_then(serde_json::Value::as_u64).unwrap_or(0);
        if let Some(cpu) = c.get("cpu_ns").and_then(serde_json::Value::as_u64)
            && steps > 0
        {
            r.cpu_ns_per_step = Some(cpu as f64 / steps as f64);
            r.world_cpu_ns_per_step = r.cpu_ns_per_step;
            r.cpu_ns_per_agent_step = Some(cpu as f64 / (steps as f64 * p.n as f64));
        }
        r.rss_agent_kb = c.get("rss_peak_kb").and_then(serde_json::Value::as_u64);
        r.rss_world_kb = r.rss_agent_kb;
        r.rss_total_kb = r.rss_agent_kb;
    }
    Ok(())
}

fn machine() -> String {
    let cores = std::thread::available_parallelism().map_or(0, |n| n.get());
    let load = std::fs::read_to_string("/proc/loadavg")
        .ok()
        .and_then(|l| l.split_whitespace().next().map(str::to_owned))
        .unwrap_or_else(|| "?".into());
    let kernel =
        std::fs::read_to_string("/proc/sys/kernel/osrelease").map_or_else(|_| "?".into(), |s| s.trim().to_owned());
    format!("{cores} cores, Linux {kernel}, load average {load} at the start")
}

/// Runs the scaling experiment; returns the exit code of `standoff scale`.
///
/// # Errors
/// An unusable scenario is reported and returns [`Exit::Invalid.code()`]; file, plotting and spawning
/// errors of the driver itself are errors.
pub fn scale(a: &ScaleArgs) -> Result<i32> {
    if a.replot {
        let out = a.out.clone().unwrap_or_else(|| PathBuf::from("runs").join("scale"));
        let rows = read_csv(&out.join("scale.csv"), a.latency)?;
        for f in plot::plot(&out, &rows)? {
            println!("{}", f.display());
        }
        return Ok(Exit::Ok.code());
    }
    let mut ns = a.agents.clone();
    ns.sort_unstable();
    ns.dedup();
    if ns.is_empty() || ns.iter().any(|&n| n == 0 || n > msg::MAX_AGENTS) {
        standoff_protocol::elog!(
            "standoff: --agents {:?}: every N must be 1..={}",
            a.agents,
            msg::MAX_AGENTS
        );
        return Ok(Exit::Invalid.code());
    }
    if a.steps == 0 || a.repeats == 0 || a.modes.is_empty() {
        standoff_protocol::elog!("standoff: --steps, --repeats and --modes must be positive");
        return Ok(Exit::Invalid.code());
    }
    let mut modes = a.modes.clone();
    modes.sort_unstable();
    modes.dedup();
    let s = match crate::compute::floor_scenario(a.scenario.as_deref(), a.seed, Some(a.latency), 1, a.steps) {
        Ok(s) => s,
        Err(e) => {
            standoff_protocol::elog!("standoff: {e:#}");
            return Ok(Exit::Invalid.code());
        }
    };
    let ts = s.ts;
    // Before any thread starts, so that every thread leaves SIGINT and SIGTERM to it.
    let interrupt = Interrupt::install()?;
    let out = a.out.clone().unwrap_or_else(|| PathBuf::from("runs").join("scale"));
    std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
    let exe = std::env::current_exe().context("locating the standoff executable")?;
    let machine = machine();
    let tag = standoff_launch::run::fresh_run_id();
    let mut results = Vec::new();
    let total = a.repeats * ns.len() * modes.len();
    // Repeats outermost, so that slow drifts of a shared machine spread over every N and mode.
    'runs: for repeat in 0..a.repeats {
        for &n in &ns {
            for &mode in &modes {
                let run = RunId::new(&format!("{tag}{}{n}r{repeat}", mode.tag()))?;
                let dir = out.join(format!("{}-{n}-{repeat}", mode.name()));
                let plan = Plan {
                    exe: &exe,
                    a,
                    mode,
                    n,
                    repeat,
                    dir,
                    run,
                    ts,
                    interrupt: &interrupt,
                };
                let r = measure(&plan);
                if interrupt.requested() {
                    // The run in progress was cut short: not a measurement.
                    standoff_protocol::elog!(
                        "standoff scale: interrupted during {} N={n} repeat {repeat}; {} of {total} runs complete",
                        mode.name(),
                        results.len()
                    );
                    break 'runs;
                }
                if mode.is_launched() && !a.keep_telemetry {
                    drop_telemetry(&plan.dir);
                }
                settle(&plan.dir);
                if !a.quiet {
                    let what = match (&r.error, r.steps_per_s()) {
                        (Some(e), _) => format!("FAILED: {e}"),
                        (None, Some(v)) => format!(
                            "{v:.0} steps/s, median {:.1} µs",
                            median(&r.step_us().collect::<Vec<_>>())
                        ),
                        (None, None) => "no steps".into(),
                    };
                    standoff_protocol::elog!(
                        "standoff scale [{}/{total}] {} N={n} repeat {repeat}: {what}",
                        results.len() + 1,
                        mode.name()
                    );
                }
                results.push(r);
            }
        }
    }
    let failures: Vec<String> = results
        .iter()
        .filter_map(|r| {
            r.error
                .as_ref()
                .map(|e| format!("{} N={} repeat {}: {e}", r.mode.map_or("?", Mode::name), r.n, r.repeat))
        })
        .collect();
    let interrupted = interrupt.requested().then_some((results.len(), total));
    let rows = rows(&results, a.latency);
    write_csv(&out.join("scale.csv"), &rows)?;
    std::fs::write(
        out.join("scale.md"),
        markdown(&rows, a, &failures, interrupted, &machine),
    )
    .with_context(|| format!("writing {}", out.join("scale.md").display()))?;
    // No complete run (interrupted early, or every run failed): the table says so, no figure.
    let files = if rows.is_empty() {
        Vec::new()
    } else {
        plot::plot(&out, &rows)?
    };
    if !a.quiet {
        standoff_protocol::elog!(
            "standoff scale: wrote {}, {} and {} figures",
            out.join("scale.csv").display(),
            out.join("scale.md").display(),
            files.len()
        );
    }
    Ok(if interrupted.is_some() {
        Exit::Interrupted.code()
    } else if failures.is_empty() {
        Exit::Ok.code()
    } else {
        Exit::RoleFailed.code()
    })
}
