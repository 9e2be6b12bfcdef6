//! The observer of one run, from outside: an iceoryx2 node in the run's prefix that dates the
//! first tick and the current step, and samples of `/proc/<pid>` (CPU, context switches,
//! memory) and `/dev/shm` (the run's objects) of every process of the run.
//!
//! Invariants: the observer listens on the swarm's wake-up service only until the first tick
//! (then it drops its listener, so it never wakes with the swarm while it steps); CPU and
//! switches are differences between the first and last samples taken while stepping. It reads
//! and never writes anything of the run (its one file is the run directory's `procs.json`).

use std::collections::BTreeMap;
use std::path::Path;
use std::process::ExitStatus;
use std::sync::mpsc;
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use standoff_protocol::msg::{self, Tick, tick_kind};
use standoff_protocol::service::{self, Inbox, Ipc, Qos, RunId, names};
use standoff_protocol::topic;

use super::RunResult;

/// One process's `/proc` counters.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
struct ProcCounters {
    /// Time on the CPU, ns (`schedstat`).
    cpu_ns: u64,
    /// Voluntary plus involuntary context switches.
    ctxsw: u64,
    /// Peak resident set, kB (`VmHWM`).
    hwm_kb: u64,
    /// Private resident memory, kB (`RssAnon`).
    anon_kb: u64,
}

fn read_counters(pid: u32) -> Option<ProcCounters> {
    let sched = std::fs::read_to_string(format!("/proc/{pid}/schedstat")).ok()?;
    let cpu_ns = sched.split_whitespace().next()?.parse().ok()?;
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let find = |name: &str| -> Option<u64> {
        status
            .lines()
            .find(|l| l.starts_with(name))
            .and_then(|l| l.split_whitespace().nth(1))
            .and_then(|v| v.parse().ok())
    };
    // A zombie (exited, not yet reaped) has no memory lines: it is gone for the sampler.
    find("VmHWM:")?;
    let field = |name: &str| find(name).unwrap_or(0);
    Some(ProcCounters {
        cpu_ns,
        ctxsw: field("voluntary_ctxt_switches:") + field("nonvoluntary_ctxt_switches:"),
        hwm_kb: field("VmHWM:"),
        anon_kb: field("RssAnon:"),
    })
}

/// The children of `pid` (every thread's list).
pub(super) fn children_of(pid: u32) -> Vec<u32> {
    let mut out = Vec::new();
    if let Ok(tasks) = std::fs::read_dir(format!("/proc/{pid}/task")) {
        for t in tasks.flatten() {
            if let Ok(text) = std::fs::read_to_string(t.path().join("children")) {
                out.extend(text.split_whitespace().filter_map(|v| v.parse::<u32>().ok()));
            }
        }
    }
    out.sort_unstable();
    out.dedup();
    out
}

/// The role of a `standoff` process: its subcommand (`agent`, `world`, `floor-agent`, ...).
pub(super) fn role_of(pid: u32) -> String {
    std::fs::read(format!("/proc/{pid}/cmdline"))
        .ok()
        .and_then(|b| {
            b.split(|c| *c == 0)
                .nth(1)
                .map(|s| String::from_utf8_lossy(s).into_owned())
        })
        .unwrap_or_default()
}

fn is_agent(role: &str) -> bool {
    role == "agent" || role == "barrier-agent"
}

fn is_world(role: &str) -> bool {
    role == "world" || role == "barrier-world" || role == "floor-compute"
}

/// Sum of the apparent and allocated sizes of the `/dev/shm` objects whose name starts with
/// `prefix`, and their count.
fn shm_usage(prefix: &str) -> (u64, u64, u64) {
    use std::os::unix::fs::MetadataExt;
    let mut apparent = 0;
    let mut allocated = 0;
    let mut count = 0;
    if let Ok(dir) = std::fs::read_dir("/dev/shm") {
        for e in dir.flatten() {
            if e.file_name().to_string_lossy().starts_with(prefix)
                && let Ok(m) = e.metadata()
            {
                apparent += m.len();
                allocated += m.blocks() * 512;
                count += 1;
            }
        }
    }
    (apparent, allocated, count)
}

/// What the sampler keeps of one process.
#[derive(Debug, Clone, Default)]
struct ProcTrack {
    role: String,
    /// First sample while stepping: (step, counters).
    first: Option<(u64, ProcCounters)>,
    /// Last sample while stepping.
    last: Option<(u64, ProcCounters)>,
    /// Last sample of any kind (for the memory high-water mark).
    latest: Option<ProcCounters>,
}

/// Watches one run from outside: an iceoryx2 observer in the run's prefix (first tick, current
/// step) and `/proc` samples of its processes.
pub(super) struct Watch {
    _node: Node<Ipc>,
    tick: Subscriber<Ipc, Tick, ()>,
    inbox: Option<Inbox>,
    step: Option<u64>,
    stopped: bool,
    shm_prefix: String,
    procs: BTreeMap<u32, ProcTrack>,
    /// (wall time since spawn, step) of the first and last sample while stepping.
    first_at: Option<(Duration, u64)>,
    last_at: Option<(Duration, u64)>,
    shm: (u64, u64, u64),
    samples: u64,
}

impl Watch {
    pub(super) fn new(run: &RunId, n: usize) -> Result<Self> {
        let node = service::create_node(run, "scale-observer")?;
        let boot = Qos::for_swarm(msg::MAX_AGENTS);
        let qos = Qos::for_swarm(n);
        let inbox = Inbox::new(&node, run, names::EV_SWARM, boot.slots, &boot)?;
        let tick = topic::TICK.subscriber(&node, run, &qos)?;
        Ok(Self {
            _node: node,
            tick,
            inbox: Some(inbox),
            step: None,
            stopped: false,
            shm_prefix: run.prefix(),
            procs: BTreeMap::new(),
            first_at: None,
            last_at: None,
            shm: (0, 0, 0),
            samples: 0,
        })
    }

    /// Drains the tick stream; true if a tick arrived.
    fn drain_ticks(&mut self) -> bool {
        let mut any = false;
        while let Ok(Some(t)) = self.tick.receive() {
            any = true;
            self.step = self.step.max(Some(t.step));
            if t.kind == tick_kind::STOP {
                self.stopped = true;
            }
        }
        any
    }

    /// Blocks (event-driven) until the first tick, a child's exit (`done`) or `limit`. Returns
    /// whether a tick came, and the exit report it took from `done` if a child exited first
    /// (the caller must still see it: it may be the lead's).
    pub(super) fn await_first_tick(
        &mut self,
        limit: Instant,
        done: &mpsc::Receiver<(usize, ExitStatus)>,
    ) -> (bool, Option<(usize, ExitStatus)>) {
        loop {
            if self.drain_ticks() {
                // From now on the observer must not be woken with the swarm.
                self.inbox = None;
                return (true, None);
            }
            if Instant::now() >= limit {
                return (false, None);
            }
            match done.try_recv() {
                Ok(exit) => return (false, Some(exit)),
                Err(mpsc::TryRecvError::Disconnected) => return (false, None),
                Err(mpsc::TryRecvError::Empty) => {}
            }
            match &self.inbox {
                Some(inbox) => {
                    let _ = inbox.wait(Duration::from_millis(100));
                }
                None => return (false, None),
            }
        }
    }

    /// One sample of every process in `pids` (with their roles).
    pub(super) fn sample(&mut self, since: Duration, pids: &[(u32, String)], with_shm: bool) {
        self.drain_ticks();
        self.samples += 1;
        let stepping = self.step.is_some_and(|s| s >= 1) && !self.stopped;
        let step = self.step.unwrap_or(0);
        for (pid, role) in pids {
            let Some(c) = read_counters(*pid) else { continue };
            let t = self.procs.entry(*pid).or_insert_with(|| ProcTrack {
                role: role.clone(),
                ..ProcTrack::default()
            });
            t.latest = Some(c);
            if stepping {
                if t.first.is_none() {
                    t.first = Some((step, c));
                }
                t.last = Some((step, c));
            }
        }
        if stepping {
            self.first_at.get_or_insert((since, step));
            self.last_at = Some((since, step));
        }
        if with_shm {
            let s = shm_usage(&self.shm_prefix);
            if s.0 > self.shm.0 {
                self.shm = s;
            }
        }
    }
}

/// Every how many samples `/dev/shm` is scanned: its objects are preallocated at start-up, and
/// one scan stats every object of the run (about 9000 at N=64), so a scan now and then suffices.
pub(super) const SHM_EVERY: u64 = 16;

pub(super) fn summarize_watch(w: &Watch, r: &mut RunResult) {
    if let (Some((t1, s1)), Some((t2, s2))) = (w.first_at, w.last_at)
        && s2 > s1
        && t2 > t1
    {
        r.wall_steps_per_s = Some((s2 - s1) as f64 / (t2 - t1).as_secs_f64());
    }
    let mut agent_cpu = 0u64;
    let mut agent_steps = 0u64;
    let mut agent_sw = 0u64;
    let mut all_cpu = 0.0;
    let mut world_cpu = None;
    for t in w.procs.values() {
        let hwm = t.latest.map_or(0, |c| c.hwm_kb);
        let anon = t.latest.map_or(0, |c| c.anon_kb);
        r.rss_total_kb = Some(r.rss_total_kb.unwrap_or(0) + hwm);
        if is_agent(&t.role) {
            r.rss_agent_kb = Some(r.rss_agent_kb.unwrap_or(0).max(hwm));
            r.rss_anon_agent_kb = Some(r.rss_anon_agent_kb.unwrap_or(0).max(anon));
        }
        if is_world(&t.role) {
            r.rss_world_kb = Some(hwm);
        }
        if let (Some((s1, c1)), Some((s2, c2))) = (t.first, t.last)
            && s2 > s1
        {
            let per_step = c2.cpu_ns.saturating_sub(c1.cpu_ns) as f64 / (s2 - s1) as f64;
            all_cpu += per_step;
            if is_agent(&t.role) {
                agent_cpu += c2.cpu_ns.saturating_sub(c1.cpu_ns);
                agent_sw += c2.ctxsw.saturating_sub(c1.ctxsw);
                agent_steps += s2 - s1;
            }
            if is_world(&t.role) {
                world_cpu = Some(per_step);
            }
        }
    }
    if agent_steps > 0 {
        r.cpu_ns_per_agent_step = Some(agent_cpu as f64 / agent_steps as f64);
        r.ctxsw_per_agent_step = Some(agent_sw as f64 / agent_steps as f64);
        r.cpu_ns_per_step = Some(all_cpu);
        r.world_cpu_ns_per_step = world_cpu;
    }
    if w.shm.2 > 0 {
        r.shm = Some(w.shm);
    }
}

pub(super) fn write_proc_report(path: &Path, w: &Watch) -> Result<()> {
    let procs: Vec<serde_json::Value> = w
        .procs
        .iter()
        .map(|(pid, t)| {
            let c = |x: Option<(u64, ProcCounters)>| {
                x.map(|(s, c)| serde_json::json!({"step": s, "cpu_ns": c.cpu_ns, "ctxsw": c.ctxsw}))
            };
            serde_json::json!({
                "pid": pid,
                "role": t.role,
                "first": c(t.first),
                "last": c(t.last),
                "hwm_kb": t.latest.map(|c| c.hwm_kb),
                "rss_anon_kb": t.latest.map(|c| c.anon_kb),
            })
        })
        .collect();
    let j = serde_json::json!({
        "samples": w.samples,
        "first": w.first_at.map(|(t, s)| serde_json::json!({"t_s": t.as_secs_f64(), "step": s})),
        "last": w.last_at.map(|(t, s)| serde_json::json!({"t_s": t.as_secs_f64(), "step": s})),
        "shm": {"bytes": w.shm.0, "allocated": w.shm.1, "objects": w.shm.2},
        "procs": procs,
    });
    std::fs::write(path, serde_json::to_string_pretty(&j)? + "\n")
        .with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}
