//! `standoff run`: the supervisor. Spawns every role as a child of this same executable (so all
//! carry the same iceoryx2 build), in one process group of their own; answers the world's
//! restart requests; on Ctrl-C asks the world to stop, then SIGTERM, then SIGKILL; reaps every
//! child, cleans dead iceoryx2 nodes of the run with iceoryx2's own calls, and prints the report.

use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use nix::sys::signal::{Signal, kill, killpg};
use nix::unistd::Pid;
use standoff_protocol::msg::{self, tick_kind};
use standoff_protocol::scenario::{self, Scenario};
use standoff_protocol::service::{self, Inbox, Qos, RunId, Wake, names};
use standoff_protocol::topic;

use crate::cli::{Exit, RunArgs, ScenarioArgs};
use crate::recorder;
use crate::report;

/// The largest scenario file read: 64 agents and a thousand faults take under 100 KB; a parser
/// holds many times a file's size, so a larger one is refused before it is parsed.
pub const MAX_SCENARIO_BYTES: u64 = 1 << 20;

/// Reads a scenario's text from `r` (named `origin` in errors), at most
/// [`MAX_SCENARIO_BYTES`].
fn read_scenario_text(r: impl std::io::Read, origin: &str) -> Result<String, Vec<String>> {
    let mut text = String::new();
    std::io::Read::read_to_string(&mut r.take(MAX_SCENARIO_BYTES + 1), &mut text)
        .map_err(|e| vec![format!("{origin}: {e}")])?;
    if text.len() as u64 > MAX_SCENARIO_BYTES {
        return Err(vec![format!(
            "{origin}: larger than {} KiB (64 agents and a thousand faults take under 100 KB)",
            MAX_SCENARIO_BYTES / 1024
        )]);
    }
    Ok(text)
}

/// Loads the scenario a command line names, with its overrides, and validates it.
///
/// # Errors
/// One line per problem, ready to print.
pub fn load_scenario(a: &ScenarioArgs) -> Result<Scenario, Vec<String>> {
    let (origin, text) = match a.scenario.as_deref() {
        None => (
            "paper".to_owned(),
            scenario::embedded("paper").unwrap_or_default().to_owned(),
        ),
        Some(name) if scenario::embedded(name).is_some() && !Path::new(name).exists() => {
            (name.to_owned(), scenario::embedded(name).unwrap_or_default().to_owned())
        }
        Some("-") => ("<stdin>".to_owned(), read_scenario_text(std::io::stdin(), "<stdin>")?),
        Some(path) => match std::fs::File::open(path) {
            Ok(f) => (path.to_owned(), read_scenario_text(f, path)?),
            Err(e) => {
                let names: Vec<&str> = scenario::EMBEDDED.iter().map(|(n, _)| *n).collect();
                return Err(vec![format!("{path}: {e} (embedded scenarios: {})", names.join(", "))]);
            }
        },
    };
    let fmt = |e: scenario::ScenarioError| e.issues.iter().map(|i| format!("{origin}: {i}")).collect::<Vec<_>>();
    let (mut s, stage_one) = scenario::parse_all(&text).map_err(fmt)?;
    if let Some(seed) = a.seed {
        s.seed = seed;
    }
    if let Some(d) = a.duration {
        s.duration = d;
    }
    if let Some(n) = a.agents {
        if n == 0 || n > msg::MAX_AGENTS {
            return Err(vec![format!("--agents {n}: must be 1..={}", msg::MAX_AGENTS)]);
        }
        s = s.with_agent_count(n);
    }
    if a.realtime {
        s.timing.mode = scenario::TimeMode::Realtime;
    }
    if let Some(l) = a.latency {
        s.comms.latency = l;
    }
    let mut errs = Vec::new();
    for f in &a.faults {
        match scenario::parse_fault_spec(f) {
            Ok(f) => s.faults.push(f),
            Err(e) => errs.push(e),
        }
    }
    // Both stages' issues at once: a typo does not hide a bad value elsewhere in the file.
    match scenario::with_stage_two(s, stage_one) {
        Ok(s) if errs.is_empty() => Ok(s),
        Ok(_) => Err(errs),
        Err(e) => {
            errs.extend(fmt(e));
            Err(errs)
        }
    }
}

/// The files a run writes into its output directory (besides the figures, `fig_*`).
const RUN_FILES: [&str; 11] = [
    "scenario.json",
    "telemetry.csv",
    "track.csv",
    "events.csv",
    "summary.json",
    "summary.json.tmp",
    "run.mcap",
    "run.mcap.tmp",
    "timing.csv",
    "timing.json",
    "launcher.json",
];

/// The lock file of an output directory (`OUT/.standoff.lock`).
const OUT_LOCK: &str = ".standoff.lock";

/// Makes `out` this run's: creates it, takes an exclusive lock on its lock file (the kernel
/// releases it when the launcher exits, however it exits), and removes what an earlier run
/// left there, figures included, so the directory holds one run only (said on stderr unless
/// `quiet`). `Err` with the reason when it cannot be made or another run holds it.
fn claim_out_dir(out: &Path, quiet: bool) -> Result<nix::fcntl::Flock<std::fs::File>, String> {
    use nix::fcntl::{Flock, FlockArg};
    std::fs::create_dir_all(out).map_err(|e| e.to_string())?;
    let file = std::fs::OpenOptions::new()
        .create(true)
        .truncate(false)
        .write(true)
        .open(out.join(OUT_LOCK))
        .map_err(|e| e.to_string())?;
    let lock = Flock::lock(file, FlockArg::LockExclusiveNonblock).map_err(|(_, e)| match e {
        nix::errno::Errno::EWOULDBLOCK => "another run is writing into this directory".to_owned(),
        e => format!("cannot lock {OUT_LOCK}: {e}"),
    })?;
    let earlier: Vec<PathBuf> = std::fs::read_dir(out)
        .map_err(|e| e.to_string())?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            let name = p.file_name().and_then(|n| n.to_str()).unwrap_or("");
            RUN_FILES.contains(&name)
                || (name.starts_with("fig_") && (name.ends_with(".png") || name.ends_with(".svg")))
        })
        .collect();
    if !earlier.is_empty() && !quiet {
        standoff_protocol::elog!(
            "standoff: {} held an earlier run; its files are replaced",
            out.display()
        );
    }
    for p in earlier {
        std::fs::remove_file(&p).map_err(|e| format!("removing {}: {e}", p.display()))?;
    }
    Ok(lock)
}

/// A fresh run id: pid and a wall-clock nonce (never enters a result, only names resources).
pub fn fresh_run_id() -> String {
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.subsec_nanos());
    format!("r{}x{:x}", std::process::id(), nanos & 0x00ff_ffff)
}

struct Role {
    name: String,
    child: Child,
    status: Option<ExitStatus>,
}

struct Supervisor {
    exe: PathBuf,
    run: RunId,
    pgid: Option<i32>,
    roles: Vec<Role>,
}

impl Supervisor {
    fn spawn(&mut self, name: &str, args: &[String]) -> Result<u32> {
        let mut cmd = Command::new(&self.exe);
        cmd.args(args)
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::inherit());
        // One process group for the whole swarm: Ctrl-C at the terminal reaches only the
        // launcher, which then stops the swarm in order; and one killpg reaches every role.
        cmd.process_group(self.pgid.unwrap_or(0));
        // A launcher killed outright (SIGKILL) still takes the swarm along.
        crate::interrupt::die_with_me(&mut cmd);
        let child = cmd.spawn().with_context(|| format!("spawning {name}"))?;
        let pid = child.id();
        if self.pgid.is_none() {
            self.pgid = Some(pid as i32);
        }
        self.roles.push(Role {
            name: name.to_owned(),
            child,
            status: None,
        });
        Ok(pid)
    }

    fn reap(&mut self) {
        for r in &mut self.roles {
            if r.status.is_none()
                && let Ok(Some(st)) = r.child.try_wait()
            {
                r.status = Some(st);
            }
        }
    }

    /// Blocks until the latest role named `name` exits (it said it is about to).
    fn wait_for(&mut self, name: &str) {
        if let Some(r) = self.roles.iter_mut().rev().find(|r| r.name == name)
            && r.status.is_none()
            && let Ok(st) = r.child.wait()
        {
            r.status = Some(st);
        }
    }

    fn status_of(&self, name: &str) -> Option<ExitStatus> {
        self.roles.iter().rev().find(|r| r.name == name).and_then(|r| r.status)
    }

    fn all_done(&self) -> bool {
        self.roles.iter().all(|r| r.status.is_some())
    }

    /// Waits until every child exited or `limit` passed (children are reaped as they go).
    fn wait_all(&mut self, inbox: &Inbox, limit: Duration) {
        let t0 = Instant::now();
        while !self.all_done() && t0.elapsed() < limit {
            let _ = inbox.wait(Duration::from_millis(20));
            self.reap();
        }
    }

    fn signal_all(&self, sig: Signal) {
        for r in self.roles.iter().filter(|r| r.status.is_none()) {
            let _ = kill(Pid::from_raw(r.child.id() as i32), sig);
        }
    }

    fn shutdown(&mut self, inbox: &Inbox) {
        self.wait_all(inbox, Duration::from_secs(5));
        if !self.all_done() {
            self.signal_all(Signal::SIGCONT); // a stopped role cannot act on SIGTERM
            self.signal_all(Signal::SIGTERM);
            self.wait_all(inbox, Duration::from_secs(3));
        }
        if !self.all_done() {
            if let Some(g) = self.pgid {
                let _ = killpg(Pid::from_raw(g), Signal::SIGKILL);
            }
            self.signal_all(Signal::SIGKILL);
            self.wait_all(inbox, Duration::from_secs(3));
        }
        let _ = service::cleanup_dead_nodes(&self.run);
    }
}

fn exit_text(st: Option<ExitStatus>) -> String {
    use std::os::unix::process::ExitStatusExt;
    match st {
        None => "still running".into(),
        Some(s) => match (s.code(), s.signal()) {
            (Some(c), _) => format!("exit {c}"),
            (None, Some(sig)) => format!("signal {sig}"),
            _ => "unknown".into(),
        },
    }
}

/// Runs the swarm; returns the exit code of `standoff run`.
///
/// # Errors
/// Spawning or iceoryx2 failures of the launcher itself.
pub fn run(a: &RunArgs) -> Result<i32> {
    let t0 = Instant::now();
    let s = match load_scenario(&a.scenario) {
        Ok(s) => s,
        Err(lines) => {
            for l in lines {
                standoff_protocol::elog!("standoff: {l}");
            }
            return Ok(Exit::Invalid.code());
        }
    };
    let run_text = a.run.clone().unwrap_or_else(fresh_run_id);
    let run = match RunId::new(&run_text) {
        Ok(r) => r,
        Err(e) => {
            standoff_protocol::elog!("standoff: {e}");
            return Ok(Exit::Invalid.code());
        }
    };
    let out = a
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from("runs").join(run.as_str()));
    // An output directory that cannot be made or written, or that another run is writing, is
    // bad input: nothing is spawned. The lock is held until this process exits.
    let _out_lock = match claim_out_dir(&out, a.quiet) {
        Ok(lock) => lock,
        Err(why) => {
            standoff_protocol::elog!("standoff: --out {}: {why}", out.display());
            return Ok(Exit::Invalid.code());
        }
    };
    // The launcher's own node (restart requests, events and progress) next: a run id another
    // launcher has is refused before anything is written. Whatever refuses the run from here
    // on leaves nothing of it in shared memory either.
    let refuse = |code: Exit| {
        let _ = service::remove_run_leftovers(&run);
        Ok(code.code())
    };
    let node = match service::create_role_node(&run, "launcher") {
        Ok(n) => n,
        Err(e) => {
            standoff_protocol::elog!("standoff: {e}");
            return refuse(e.exit());
        }
    };
    let scen_path = out.join("scenario.json");
    let scen_json = serde_json::to_string_pretty(&s)? + "\n";
    if let Err(e) = std::fs::write(&scen_path, scen_json) {
        standoff_protocol::elog!("standoff: --out {}: {e}", out.display());
        drop(node);
        return refuse(Exit::Invalid);
    }
    let exe = std::env::current_exe().context("locating the standoff executable")?;

    let boot = Qos::for_swarm(msg::MAX_AGENTS);
    let qos = Qos::for_swarm(s.agents.len());
    let inbox = Inbox::new(&node, &run, names::EV_LAUNCHER, boot.slots, &boot)?;
    let sup = topic::SUPERVISOR.subscriber(&node, &run, &qos)?;
    let events = topic::EVENTS.subscriber(&node, &run, &qos)?;
    let ticks = topic::TICK.subscriber(&node, &run, &qos)?;

    let rid = run.as_str().to_owned();
    let mut sv = Supervisor {
        exe,
        run: run.clone(),
        pgid: None,
        roles: Vec::new(),
    };
    let out_s = out.display().to_string();
    // Every role runs the same step kind; the world admits no other.
    let with_step = |mut args: Vec<String>| {
        if a.null_step {
            args.push("--null-step".into());
        }
        args
    };
    sv.spawn(
        "recorder",
        &with_step(vec![
            "record".into(),
            "--run".into(),
            rid.clone(),
            "--out".into(),
            out_s,
        ]),
    )?;
    sv.spawn(
        "estimator",
        &with_step(vec!["estimator".into(), "--run".into(), rid.clone()]),
    )?;
    let agent_args = |i: usize| {
        with_step(vec![
            "agent".to_string(),
            "--run".into(),
            rid.clone(),
            "--id".into(),
            i.to_string(),
        ])
    };
    for i in 0..s.agents.len() {
        sv.spawn(&format!("agent:{i}"), &agent_args(i))?;
    }
    let mut world_args: Vec<String> = vec![
        "world".into(),
        "--run".into(),
        rid.clone(),
        "--scenario-json".into(),
        scen_path.display().to_string(),
        "--expect-estimator".into(),
        "--expect-recorder".into(),
    ];
    if a.timing {
        world_args.push("--timing-out".into());
        world_args.push(out.join("timing.csv").display().to_string());
    }
    sv.spawn("world", &with_step(world_args))?;
    let spawned = t0.elapsed();
    let mut first_tick: Option<Duration> = None;
    if !a.quiet {
        standoff_protocol::elog!(
            "standoff: run {rid}: {} ({}, {} s simulated) -> {}",
            s.name,
            count(s.agents.len(), "agent"),
            s.duration,
            out.display()
        );
    }

    let steps = s.steps();
    // A progress bar only on a terminal (indicatif hides itself otherwise) and never with --quiet.
    let bar = if a.quiet {
        indicatif::ProgressBar::hidden()
    } else {
        indicatif::ProgressBar::with_draw_target(Some(steps + 1), indicatif::ProgressDrawTarget::stderr())
    };
    if let Ok(style) = indicatif::ProgressStyle::with_template("standoff: {bar:40} step {pos}/{len} ({elapsed})") {
        bar.set_style(style);
    }
    let say = |text: String| bar.suspend(|| standoff_protocol::elog!("{text}"));
    let mut interrupted = false;
    let mut last_step = 0u64;
    loop {
        let wake = inbox.wait(Duration::from_millis(200));
        if (wake == Wake::Terminate || service::termination_requested()) && !interrupted {
            interrupted = true;
            say("standoff: interrupted; stopping the swarm".into());
            if let Some(w) = sv.roles.iter().find(|r| r.name == "world" && r.status.is_none()) {
                let _ = kill(Pid::from_raw(w.child.id() as i32), Signal::SIGTERM);
            }
        }
        while let Ok(Some(r)) = sup.receive() {
            if r.action == 1 {
                let i = r.agent as usize;
                match sv.spawn(&format!("agent:{i}"), &agent_args(i)) {
                    Ok(pid) if !a.quiet => say(format!("standoff: restarted agent:{i} as pid {pid} (step {})", r.step)),
                    Ok(_) => {}
                    Err(e) => say(format!("standoff: restart of agent:{i} failed: {e:#}")),
                }
            }
        }
        while let Ok(Some(e)) = events.receive() {
            if !a.quiet {
                let planned = if e.fault == u32::MAX {
                    "unplanned".to_owned()
                } else {
                    format!("fault #{}", e.fault)
                };
                say(format!(
                    "standoff: t = {:.1} s: {} {} ({planned})",
                    e.t,
                    report::event_name(e.kind),
                    report::node_name(e.node)
                ));
            }
        }
        let mut stopped = false;
        while let Ok(Some(t)) = ticks.receive() {
            first_tick.get_or_insert_with(|| t0.elapsed());
            match t.kind {
                tick_kind::FUSE | tick_kind::STEP => last_step = t.step,
                tick_kind::STOP => stopped = true,
                _ => {}
            }
        }
        bar.set_position(last_step + 1);
        if stopped {
            // The world has stopped the swarm and is about to exit: wait for that, not for
            // the next slice (200 ms of every run's end went there).
            sv.wait_for("world");
        }
        sv.reap();
        if sv.status_of("world").is_some() {
            break;
        }
        if interrupted && t0.elapsed() > Duration::from_secs(3600) {
            break;
        }
    }
    bar.finish_and_clear();
    sv.shutdown(&inbox);
    let world = sv.status_of("world");
    let recorder = sv.status_of("recorder");
    drop(ticks);
    drop(events);
    drop(sup);
    drop(inbox);
    drop(node);
    // Every child is reaped and our node is gone: nothing of the run stays in shared memory
    // (unless a process outside the launcher, a tool or a test, still has a node in it).
    if let Err(e) = service::remove_run_leftovers(&run) {
        standoff_protocol::elog!("standoff: run {run}: shared memory not cleaned: {e}");
    }

    if a.null_step {
        // The null step records nothing: its figures are the world's timing files.
        return finish_null(
            a,
            &out,
            world,
            spawned,
            first_tick,
            t0.elapsed().as_secs_f64(),
            interrupted,
        );
    }
    let mut summary = recorder::read_summary(&out);
    // A recorder that died (SIGKILL, a crash) could not finish its files: complete what
    // reached them and summarize it, so that the run's report and figures exist
    // (`crate::salvage`).
    let recorder_died = recorder.is_some_and(|st| std::os::unix::process::ExitStatusExt::signal(&st).is_some())
        || world_exit(world) == Some(Exit::RecorderLost);
    let salvaged = summary.is_err() && recorder_died;
    if salvaged {
        match crate::salvage::salvage(&out, run.as_str(), &s) {
            Ok(done) => {
                if !a.quiet {
                    standoff_protocol::elog!(
                        "standoff: the recorder died ({}); completed its files: {} whole steps kept, {} bytes of cut lines removed{}",
                        exit_text(recorder),
                        done.steps,
                        done.bytes_cut,
                        done.mcap_messages
                            .map_or(String::new(), |n| format!(", run.mcap finalized with {n} messages"))
                    );
                }
                summary = recorder::read_summary(&out);
            }
            Err(e) => {
                standoff_protocol::elog!("standoff: the recorder died and its files could not be completed: {e:#}")
            }
        }
    }
    if summary.is_ok()
        && !a.no_plots
        && let Err(e) = crate::plot::plot_run(&out)
    {
        standoff_protocol::elog!("standoff: figures not drawn: {e:#}");
    }
    let wall = t0.elapsed().as_secs_f64();
    if a.timing {
        write_launcher_json(&out, spawned, first_tick, wall)?;
    }
    match &summary {
        Ok(sum) => {
            // The result goes to stdout (`standoff run > result.txt`), progress and logs to
            // stderr: the JSON summary with `--json`, else the table.
            if a.json {
                println!("{}", serde_json::to_string(sum)?);
            } else if !a.quiet {
                print!("{}", report::table(sum, wall));
            }
        }
        Err(e) => standoff_protocol::elog!("standoff: no summary: {e:#} (recorder {})", exit_text(recorder)),
    }
    let code = run_code(world, interrupted);
    if salvaged && !interrupted {
        return Ok(Exit::RecorderLost.code());
    }
    if summary.is_err() && code == Exit::Ok.code() {
        return Ok(Exit::RoleFailed.code());
    }
    Ok(code)
}

/// The world's exit, if it exited with a code of the table.
fn world_exit(world: Option<ExitStatus>) -> Option<Exit> {
    world.and_then(|w| w.code()).and_then(Exit::from_code)
}

/// The launcher's timing file (`launcher.json`, for `standoff scale`): spawn and start-up
/// times, and the whole wall time.
fn write_launcher_json(out: &Path, spawned: Duration, first_tick: Option<Duration>, wall: f64) -> Result<()> {
    let j = serde_json::json!({
        "spawned_s": spawned.as_secs_f64(),
        "startup_s": first_tick.map(|d| d.as_secs_f64()),
        "wall_s": wall,
    });
    std::fs::write(out.join("launcher.json"), j.to_string() + "\n")?;
    Ok(())
}

/// The run's exit code from the world's: its code means what it means for the run, by name;
/// anything else (a signal, a code the table does not have) is a crash.
fn run_code(world: Option<ExitStatus>, interrupted: bool) -> i32 {
    match world_exit(world) {
        _ if interrupted => Exit::Interrupted.code(),
        Some(e @ (Exit::Ok | Exit::Startup | Exit::Interrupted | Exit::NoAgents | Exit::Ipc | Exit::RecorderLost)) => {
            e.code()
        }
        _ => {
            standoff_protocol::elog!("standoff: the world ended with {}", exit_text(world));
            Exit::RoleFailed.code()
        }
    }
}

/// The end of a null-step run: no summary, report or figures, only the timing files.
fn finish_null(
    a: &RunArgs,
    out: &Path,
    world: Option<ExitStatus>,
    spawned: Duration,
    first_tick: Option<Duration>,
    wall: f64,
    interrupted: bool,
) -> Result<i32> {
    if a.timing {
        write_launcher_json(out, spawned, first_tick, wall)?;
    }
    let code = run_code(world, interrupted);
    if !a.quiet {
        let files = if a.timing {
            "timing.csv, timing.json"
        } else {
            "nothing (--timing writes timing.csv)"
        };
        standoff_protocol::elog!(
            "standoff: null step ended ({wall:.2} s); {} holds {files}",
            out.display()
        );
    }
    Ok(code)
}

/// `n` and the noun, plural unless `n` is 1: "1 agent", "4 agents".
pub fn count(n: usize, noun: &str) -> String {
    if n == 1 {
        format!("1 {noun}")
    } else {
        format!("{n} {noun}s")
    }
}

#[cfg(test)]
mod count_tests {
    use super::count;

    #[test]
    fn one_is_singular() {
        assert_eq!(count(1, "agent"), "1 agent");
        assert_eq!(count(0, "fault"), "0 faults");
        assert_eq!(count(301, "step"), "301 steps");
    }
}
