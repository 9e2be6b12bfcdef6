//! The tables of `standoff scale`: the statistics of every (N, mode) over its repeats
//! ([`Row`], a pure function of the measured runs, sorted by N then mode), `scale.csv` (written,
//! and read back for `--replot`) and `scale.md` (time per step against the floors, the
//! targets, the host's yardstick, where a step goes).
//!
//! Statistics come from [`crate::stats`] only; a failed run is counted in `runs` and left out
//! of every figure.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::Path;

use anyhow::{Context, Result, anyhow};
use standoff_protocol::timing::StepTiming;

use super::traffic::{Traffic, traffic};
use super::{Mode, RunResult, ScaleArgs};
use crate::stats::{median, percentile};

/// One row of `scale.csv`: the statistics of one (N, mode) over its repeats.
#[derive(Debug, Clone, PartialEq)]
pub struct Row {
    /// N.
    pub agents: usize,
    /// The mode.
    pub mode: Mode,
    /// Runs that succeeded / runs made.
    pub runs_ok: usize,
    /// Runs made.
    pub runs: usize,
    /// Median over repeats of K / (sum of steady step times).
    pub steps_per_s: f64,
    /// Slowest repeat's steps/s.
    pub steps_per_s_min: f64,
    /// Fastest repeat's steps/s.
    pub steps_per_s_max: f64,
    /// Median over repeats of the steps dated by the observer per wall second.
    pub wall_steps_per_s: f64,
    /// Median steady step time over every repeat, µs.
    pub latency_median_us: f64,
    /// 99th percentile of the steady step times over every repeat, µs.
    pub latency_p99_us: f64,
    /// Median MEASURE half (tick to the last `Info`) over every steady step of every repeat, µs.
    pub measure_median_us: f64,
    /// Median FUSE half (tick to the last `State`), µs.
    pub fuse_median_us: f64,
    /// Median of the rest of a step, the world's own share (its work while the participants
    /// wait, and its flow control), µs.
    pub world_median_us: f64,
    /// Largest agent process's peak RSS (`VmHWM`), kB (compute floor: the one process).
    pub rss_peak_kb: f64,
    /// Largest agent process's private resident memory (`RssAnon`), kB.
    pub rss_anon_kb: f64,
    /// World process's peak RSS, kB.
    pub rss_world_kb: f64,
    /// Sum of every process's peak RSS, kB (shared pages counted once per process).
    pub rss_total_kb: f64,
    /// CPU time per agent per step, µs (compute floor: process CPU / (N K)).
    pub cpu_us_per_agent_step: f64,
    /// CPU time of every process of the run per step, µs.
    pub cpu_us_per_step: f64,
    /// CPU time of the world per step, µs.
    pub world_cpu_us_per_step: f64,
    /// Context switches per agent per step.
    pub ctxsw_per_agent_step: f64,
    /// Shared memory under the run's prefix, apparent bytes.
    pub shm_bytes: f64,
    /// Shared memory under the run's prefix, allocated bytes.
    pub shm_alloc_bytes: f64,
    /// Shared-memory objects under the run's prefix.
    pub shm_objects: f64,
    /// Messages per step ([`traffic`]).
    pub traffic: Traffic,
    /// Spawn to first tick, s (median).
    pub startup_s: f64,
    /// The launcher's own start-up figure (`launcher.json`), s (median).
    pub startup_launcher_s: f64,
}

fn med_of(rs: &[&RunResult], f: impl Fn(&RunResult) -> Option<f64>) -> f64 {
    let v: Vec<f64> = rs.iter().filter_map(|r| f(r)).collect();
    median(&v)
}

fn max_of(rs: &[&RunResult], f: impl Fn(&RunResult) -> Option<f64>) -> f64 {
    rs.iter().filter_map(|r| f(r)).fold(f64::NAN, f64::max)
}

/// The statistics of every (N, mode), sorted by N then mode.
pub(super) fn rows(results: &[RunResult], latency: u32) -> Vec<Row> {
    let mut groups: BTreeMap<(usize, Mode), Vec<&RunResult>> = BTreeMap::new();
    for r in results {
        if let Some(m) = r.mode {
            groups.entry((r.n, m)).or_default().push(r);
        }
    }
    groups
        .into_iter()
        .map(|((n, mode), all)| {
            let ok: Vec<&RunResult> = all.iter().copied().filter(|r| r.error.is_none()).collect();
            let mut pooled: Vec<f64> = ok.iter().flat_map(|r| r.step_us()).collect();
            pooled.sort_by(f64::total_cmp);
            let pooled_half = |f: fn(&StepTiming) -> u64| {
                let v: Vec<f64> = ok
                    .iter()
                    .flat_map(|r| r.halves.iter().map(|h| f(h) as f64 / 1e3))
                    .collect();
                median(&v)
            };
            Row {
                agents: n,
                mode,
                runs_ok: ok.len(),
                runs: all.len(),
                steps_per_s: med_of(&ok, RunResult::steps_per_s),
                steps_per_s_min: ok.iter().filter_map(|r| r.steps_per_s()).fold(f64::NAN, f64::min),
                steps_per_s_max: max_of(&ok, RunResult::steps_per_s),
                wall_steps_per_s: med_of(&ok, |r| r.wall_steps_per_s),
                latency_median_us: percentile(&pooled, 0.5),
                latency_p99_us: percentile(&pooled, 0.99),
                measure_median_us: pooled_half(|h| h.measure_ns),
                fuse_median_us: pooled_half(|h| h.fuse_ns),
                world_median_us: pooled_half(StepTiming::world_ns),
                rss_peak_kb: max_of(&ok, |r| r.rss_agent_kb.map(|v| v as f64)),
                rss_anon_kb: max_of(&ok, |r| r.rss_anon_agent_kb.map(|v| v as f64)),
                rss_world_kb: max_of(&ok, |r| r.rss_world_kb.map(|v| v as f64)),
                rss_total_kb: max_of(&ok, |r| r.rss_total_kb.map(|v| v as f64)),
                cpu_us_per_agent_step: med_of(&ok, |r| r.cpu_ns_per_agent_step.map(|v| v / 1e3)),
                cpu_us_per_step: med_of(&ok, |r| r.cpu_ns_per_step.map(|v| v / 1e3)),
                world_cpu_us_per_step: med_of(&ok, |r| r.world_cpu_ns_per_step.map(|v| v / 1e3)),
                ctxsw_per_agent_step: med_of(&ok, |r| r.ctxsw_per_agent_step),
                shm_bytes: max_of(&ok, |r| r.shm.map(|s| s.0 as f64)),
                shm_alloc_bytes: max_of(&ok, |r| r.shm.map(|s| s.1 as f64)),
                shm_objects: max_of(&ok, |r| r.shm.map(|s| s.2 as f64)),
                traffic: traffic(mode, n as u64, latency),
                startup_s: med_of(&ok, |r| r.startup_s),
                startup_launcher_s: med_of(&ok, |r| r.startup_launcher_s),
            }
        })
        .collect()
}

/// Columns of `scale.csv`.
pub const CSV_HEADER: &[&str] = &[
    "agents",
    "mode",
    "runs_ok",
    "runs",
    "steps_per_s",
    "steps_per_s_min",
    "steps_per_s_max",
    "wall_steps_per_s",
    "us_per_step",
    "latency_median_us",
    "latency_p99_us",
    "rss_peak_kb",
    "rss_anon_kb",
    "rss_world_kb",
    "rss_total_kb",
    "cpu_us_per_agent_step",
    "cpu_us_per_step",
    "world_cpu_us_per_step",
    "ctxsw_per_agent_step",
    "shm_bytes",
    "shm_alloc_bytes",
    "shm_objects",
    "model_msgs_per_step",
    "model_bytes_per_step",
    "model_deliveries_per_step",
    "model_delivered_bytes_per_step",
    "model_notifications_per_step",
    "model_wakeups_per_step",
    "startup_s",
    "startup_launcher_s",
    "measure_median_us",
    "fuse_median_us",
    "world_median_us",
];

/// A number for the CSV: empty when not measured (NaN), else up to 3 decimals.
fn num(v: f64) -> String {
    if !v.is_finite() {
        String::new()
    } else if v == v.trunc() && v.abs() < 1e15 {
        format!("{v:.0}")
    } else {
        format!("{v:.3}")
    }
}

/// Writes `scale.csv`.
///
/// # Errors
/// File errors.
pub(super) fn write_csv(path: &Path, rows: &[Row]) -> Result<()> {
    let mut w = csv::Writer::from_path(path).with_context(|| format!("creating {}", path.display()))?;
    w.write_record(CSV_HEADER)?;
    for r in rows {
        let t = &r.traffic;
        let rec = [
            r.agents.to_string(),
            r.mode.name().to_owned(),
            r.runs_ok.to_string(),
            r.runs.to_string(),
            num(r.steps_per_s),
            num(r.steps_per_s_min),
            num(r.steps_per_s_max),
            num(r.wall_steps_per_s),
            num(1e6 / r.steps_per_s),
            num(r.latency_median_us),
            num(r.latency_p99_us),
            num(r.rss_peak_kb),
            num(r.rss_anon_kb),
            num(r.rss_world_kb),
            num(r.rss_total_kb),
            num(r.cpu_us_per_agent_step),
            num(r.cpu_us_per_step),
            num(r.world_cpu_us_per_step),
            num(r.ctxsw_per_agent_step),
            num(r.shm_bytes),
            num(r.shm_alloc_bytes),
            num(r.shm_objects),
            t.msgs.to_string(),
            t.bytes.to_string(),
            t.deliveries.to_string(),
            t.delivered_bytes.to_string(),
            t.notifications.to_string(),
            t.wakeups.to_string(),
            num(r.startup_s),
            num(r.startup_launcher_s),
            num(r.measure_median_us),
            num(r.fuse_median_us),
            num(r.world_median_us),
        ];
        w.write_record(&rec)?;
    }
    w.flush()?;
    Ok(())
}

/// Reads the plotted columns of a `scale.csv` back (for `--replot`); other fields are NaN.
pub(super) fn read_csv(path: &Path, latency: u32) -> Result<Vec<Row>> {
    let mut rd = csv::Reader::from_path(path).with_context(|| format!("reading {}", path.display()))?;
    let header = rd.headers()?.clone();
    let col = |name: &str| {
        header
            .iter()
            .position(|h| h == name)
            .ok_or_else(|| anyhow!("{}: no column {name}", path.display()))
    };
    let (ia, im, is, imed, ip99) = (
        col("agents")?,
        col("mode")?,
        col("steps_per_s")?,
        col("latency_median_us")?,
        col("latency_p99_us")?,
    );
    let mut rows = Vec::new();
    for rec in rd.records() {
        let rec = rec?;
        let f = |i: usize| rec.get(i).and_then(|v| v.parse::<f64>().ok()).unwrap_or(f64::NAN);
        let mode = <Mode as clap::ValueEnum>::from_str(rec.get(im).unwrap_or(""), false)
            .map_err(|e| anyhow!("{}: {e}", path.display()))?;
        let agents: usize = rec
            .get(ia)
            .unwrap_or("")
            .parse()
            .with_context(|| format!("{}: agents", path.display()))?;
        rows.push(Row {
            agents,
            mode,
            runs_ok: 0,
            runs: 0,
            steps_per_s: f(is),
            steps_per_s_min: f64::NAN,
            steps_per_s_max: f64::NAN,
            wall_steps_per_s: f64::NAN,
            latency_median_us: f(imed),
            latency_p99_us: f(ip99),
            measure_median_us: f64::NAN,
            fuse_median_us: f64::NAN,
            world_median_us: f64::NAN,
            rss_peak_kb: f64::NAN,
            rss_anon_kb: f64::NAN,
            rss_world_kb: f64::NAN,
            rss_total_kb: f64::NAN,
            cpu_us_per_agent_step: f64::NAN,
            cpu_us_per_step: f64::NAN,
            world_cpu_us_per_step: f64::NAN,
            ctxsw_per_agent_step: f64::NAN,
            shm_bytes: f64::NAN,
            shm_alloc_bytes: f64::NAN,
            shm_objects: f64::NAN,
            traffic: traffic(mode, agents as u64, latency),
            startup_s: f64::NAN,
            startup_launcher_s: f64::NAN,
        });
    }
    Ok(rows)
}

fn find(rows: &[Row], n: usize, mode: Mode) -> Option<&Row> {
    rows.iter().find(|r| r.agents == n && r.mode == mode)
}

/// A cell: the value with `digits` decimals, or an em dash.
fn cell(v: f64, digits: usize) -> String {
    if v.is_finite() {
        format!("{v:.digits$}")
    } else {
        "—".to_owned()
    }
}

/// The throughput targets (`docs/performance.md`), checked against the rows that exist.
fn targets(rows: &[Row]) -> Vec<(String, String, String)> {
    let mut out = Vec::new();
    let sw = |n| find(rows, n, Mode::Swarm);
    let verdict = |ok: bool| if ok { "met" } else { "missed" }.to_owned();
    for (n, want) in BARRIER_SHARE {
        if let (Some(r), Some(b)) = (sw(n), find(rows, n, Mode::IpcBarrier)) {
            let share = r.steps_per_s / b.steps_per_s;
            out.push((
                format!("N={n}: swarm >= {want:.2} of the bare barrier's steps/s"),
                format!("{share:.2} ({:.0} of {:.0} steps/s)", r.steps_per_s, b.steps_per_s),
                verdict(share >= want),
            ));
        }
    }
    for r in rows.iter().filter(|r| r.mode == Mode::Swarm && r.agents >= 8) {
        if let Some(f) = find(rows, r.agents, Mode::IpcFloor) {
            let ratio = f.steps_per_s / r.steps_per_s;
            out.push((
                format!(
                    "N={}: swarm within {FLOOR_RATIO}x of the IPC floor's time per step",
                    r.agents
                ),
                format!("{ratio:.2}x"),
                verdict(ratio <= FLOOR_RATIO),
            ));
        }
    }
    if let Some(r) = sw(64) {
        out.push((
            "N=64: peak RSS per agent <= 16 MB".to_owned(),
            format!("{:.1} MB", r.rss_peak_kb / 1024.0),
            verdict(r.rss_peak_kb <= 16.0 * 1024.0),
        ));
        out.push((
            "N=64: stepping within 3 s of launch".to_owned(),
            format!("{:.2} s", r.startup_s),
            verdict(r.startup_s <= 3.0),
        ));
    }
    out
}

/// The swarm's throughput targets as shares of the bare barrier's steps/s at the same N, on
/// the same host in the same invocation (`docs/performance.md`, "Targets").
pub(super) const BARRIER_SHARE: [(usize, f64); 2] = [(32, 0.8), (64, 0.6)];

/// The largest ratio of the swarm's time per step to its IPC floor's, for N >= 8.
const FLOOR_RATIO: f64 = 1.25;

/// The bare barrier's steps/s on the project's 2-core reference host (its range over runs).
const BARRIER_REFERENCE: [(usize, f64, f64); 2] = [(32, 2500.0, 3300.0), (64, 1000.0, 1900.0)];

/// `scale.md`'s comparison of this host with the reference host: the
/// bare barrier (`ipc_barrier`) measured here against the reference range, and the swarm's
/// throughput as a share of the barrier's beside the share the target asks for on the
/// reference machine (target / reference: from its fastest to its slowest end).
fn host_table(s: &mut String, rows: &[Row]) {
    let lines: Vec<String> = BARRIER_REFERENCE
        .iter()
        .filter_map(|&(n, lo, hi)| {
            let b = find(rows, n, Mode::IpcBarrier)?;
            let target = BARRIER_SHARE.iter().find(|t| t.0 == n).map_or(f64::NAN, |t| t.1);
            let sw = find(rows, n, Mode::Swarm).map_or(f64::NAN, |r| r.steps_per_s);
            let fl = find(rows, n, Mode::IpcFloor).map_or(f64::NAN, |r| r.steps_per_s);
            Some(format!(
                "| {n} | {} | {lo:.0}–{hi:.0} | {} | {} | {} | {} |",
                cell(b.steps_per_s, 0),
                cell(fl / b.steps_per_s, 2),
                cell(sw / b.steps_per_s, 2),
                cell(sw, 0),
                cell(target, 2),
            ))
        })
        .collect();
    if lines.is_empty() {
        return;
    }
    let _ = writeln!(s, "\n## The host's yardstick\n");
    let _ = writeln!(
        s,
        "The bare barrier (`ipc_barrier`: one tick that wakes the swarm, one answer per agent) is the host's yardstick: the floor of any lockstep protocol; the reference steps/s are what it made on the project's 2-core reference host. Its steps/s here say how fast this host is at the moment; the shares are steps/s divided by the barrier's, measured side by side in this invocation. The last column is the share the throughput target asks for.\n"
    );
    let _ = writeln!(
        s,
        "| N | ipc_barrier steps/s | reference steps/s | ipc_floor share | swarm share | swarm steps/s | target share |\n|---:|---:|---:|---:|---:|---:|---:|"
    );
    for l in lines {
        let _ = writeln!(s, "{l}");
    }
}

/// `scale.md`'s account of where a step goes: each half and the world's own share, per mode,
/// and what the swarm spends beyond the IPC floor in each.
fn halves_table(s: &mut String, rows: &[Row], ns: &[usize]) {
    let _ = writeln!(s, "\n## Where a step goes\n");
    let _ = writeln!(
        s,
        "Medians over every steady step (`timing.csv`): the MEASURE half runs from the MEASURE tick to the last `Info`, the FUSE half from the FUSE tick to the last `State`; the rest is the world's own share: its work while everybody waits (observations not sent ahead, relays, telemetry, integration) and its flow control (waiting for the estimator and the recorder). With one barrier per step most `Info`s are in before the MEASURE tick, so the MEASURE half is short, and the FUSE half also holds the agents' measurements and the world's sends ahead (a robot's integration and observation as its `State` comes). The three medians need not add up to the median step.\n"
    );
    let _ = writeln!(
        s,
        "| N | part | swarm µs | ipc_floor µs | compute_floor µs | swarm − ipc_floor µs |\n|---:|---|---:|---:|---:|---:|"
    );
    type Part = (&'static str, fn(&Row) -> f64);
    let parts: [Part; 3] = [
        ("MEASURE half", |r| r.measure_median_us),
        ("FUSE half", |r| r.fuse_median_us),
        ("world alone", |r| r.world_median_us),
    ];
    for &n in ns {
        let get = |m: Mode, f: fn(&Row) -> f64| find(rows, n, m).map_or(f64::NAN, f);
        for (name, f) in parts {
            let (sw, ip) = (get(Mode::Swarm, f), get(Mode::IpcFloor, f));
            let _ = writeln!(
                s,
                "| {n} | {name} | {} | {} | {} | {} |",
                cell(sw, 1),
                cell(ip, 1),
                cell(get(Mode::ComputeFloor, f), 1),
                cell(sw - ip, 1)
            );
        }
    }
}

/// `scale.md`: time per step and the ratios to the floors, the targets, the full table;
/// `interrupted` is (runs complete, runs planned) when the driver was interrupted.
pub(super) fn markdown(
    rows: &[Row],
    a: &ScaleArgs,
    failures: &[String],
    interrupted: Option<(usize, usize)>,
    machine: &str,
) -> String {
    let mut s = String::new();
    let ns: Vec<usize> = {
        let mut v: Vec<usize> = rows.iter().map(|r| r.agents).collect();
        v.dedup();
        v
    };
    let _ = writeln!(s, "# standoff scale\n");
    let _ = writeln!(
        s,
        "{} steady steps per run (step 0 excluded), {} repeat(s), medians over repeats; `[comms] latency = {}` ({}); {machine}.\n",
        a.steps,
        a.repeats,
        a.latency,
        if a.latency == 0 {
            "two wake-ups per agent and step"
        } else {
            "one wake-up per agent and step"
        }
    );
    if rows.iter().any(|r| r.mode.is_launched()) {
        let _ = writeln!(
            s,
            "{}\n",
            if a.keep_telemetry {
                "The swarm runs' `telemetry.csv`, `track.csv` and `run.mcap` are kept in their run directories (`--keep-telemetry`)."
            } else {
                "The swarm runs' `telemetry.csv`, `track.csv` and `run.mcap` were written and then removed once each run was measured; `--keep-telemetry` keeps them."
            }
        );
    }
    let _ = writeln!(s, "## Time per step and the floors\n");
    // The on-request floors get a column each when they were run.
    let extra_modes: Vec<Mode> = [Mode::IpcBarrier]
        .into_iter()
        .filter(|&m| rows.iter().any(|r| r.mode == m))
        .collect();
    let _ = writeln!(
        s,
        "| N | swarm µs/step | ipc_floor µs/step | compute_floor µs/step | swarm / ipc_floor | swarm / compute_floor | swarm steps/s | swarm p99 µs |{}",
        extra_modes
            .iter()
            .map(|m| format!(" {} µs/step |", m.name()))
            .collect::<String>()
    );
    let _ = writeln!(
        s,
        "|---:|---:|---:|---:|---:|---:|---:|---:|{}",
        "---:|".repeat(extra_modes.len())
    );
    let tps = |r: Option<&Row>| r.map_or(f64::NAN, |r| 1e6 / r.steps_per_s);
    for &n in &ns {
        let (sw, ip, cp) = (
            find(rows, n, Mode::Swarm),
            find(rows, n, Mode::IpcFloor),
            find(rows, n, Mode::ComputeFloor),
        );
        let (t_sw, t_ip, t_cp) = (tps(sw), tps(ip), tps(cp));
        let extra: String = extra_modes
            .iter()
            .map(|&m| format!(" {} |", cell(tps(find(rows, n, m)), 1)))
            .collect();
        let _ = writeln!(
            s,
            "| {n} | {} | {} | {} | {} | {} | {} | {} |{extra}",
            cell(t_sw, 1),
            cell(t_ip, 1),
            cell(t_cp, 1),
            cell(t_sw / t_ip, 2),
            cell(t_sw / t_cp, 2),
            cell(sw.map_or(f64::NAN, |r| r.steps_per_s), 0),
            cell(sw.map_or(f64::NAN, |r| r.latency_p99_us), 0),
        );
    }
    halves_table(&mut s, rows, &ns);
    let t = targets(rows);
    if !t.is_empty() {
        let _ = writeln!(s, "\n## Targets\n\n| target | measured | |\n|---|---:|---|");
        for (what, got, verdict) in t {
            let _ = writeln!(s, "| {what} | {got} | {verdict} |");
        }
    }
    host_table(&mut s, rows);
    let _ = writeln!(s, "\n## Every mode\n");
    let _ = writeln!(
        s,
        "| N | mode | runs | steps/s | repeats' range | wall steps/s | median µs | p99 µs | CPU µs/agent-step | CPU µs/step (all) | world CPU µs/step | ctx sw/agent-step | agent RSS MB | agent anon MB | shm KB | msgs/step | bytes/step | deliveries/step | wake-ups/step | start-up s |"
    );
    let _ = writeln!(
        s,
        "|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"
    );
    for r in rows {
        let _ = writeln!(
            s,
            "| {} | {} | {}/{} | {} | {}–{} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} |",
            r.agents,
            r.mode.name(),
            r.runs_ok,
            r.runs,
            cell(r.steps_per_s, 0),
            cell(r.steps_per_s_min, 0),
            cell(r.steps_per_s_max, 0),
            cell(r.wall_steps_per_s, 0),
            cell(r.latency_median_us, 1),
            cell(r.latency_p99_us, 1),
            cell(r.cpu_us_per_agent_step, 1),
            cell(r.cpu_us_per_step, 1),
            cell(r.world_cpu_us_per_step, 1),
            cell(r.ctxsw_per_agent_step, 2),
            cell(r.rss_peak_kb / 1024.0, 1),
            cell(r.rss_anon_kb / 1024.0, 2),
            cell(r.shm_bytes / 1024.0, 0),
            r.traffic.msgs,
            r.traffic.bytes,
            r.traffic.deliveries,
            r.traffic.wakeups,
            cell(r.startup_s, 2),
        );
    }
    if let Some((done, total)) = interrupted {
        let _ = writeln!(
            s,
            "\n## Interrupted\n\nThe driver was interrupted after {done} of {total} runs; the tables hold those."
        );
    }
    if !failures.is_empty() {
        let _ = writeln!(s, "\n## Failed runs\n");
        for f in failures {
            let _ = writeln!(s, "- {f}");
        }
    }
    let _ = writeln!(
        s,
        "\nColumns and method: `docs/performance.md`. Plots: `scale_steps.png`, `scale_latency.png` (and `.svg`)."
    );
    s
}
#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_host_table_compares_the_barrier_with_the_reference() {
        let run = |n, mode, ns: u64| RunResult {
            mode: Some(mode),
            n,
            halves: vec![
                StepTiming {
                    wall_ns: ns,
                    measure_ns: 0,
                    fuse_ns: ns,
                };
                10
            ],
            ..RunResult::default()
        };
        // N = 32: barrier 2 000 steps/s, floor 1 000, swarm 800; N = 64 has no barrier run.
        let rs = rows(
            &[
                run(32, Mode::Swarm, 1_250_000),
                run(32, Mode::IpcFloor, 1_000_000),
                run(32, Mode::IpcBarrier, 500_000),
                run(64, Mode::Swarm, 2_500_000),
            ],
            1,
        );
        let md = markdown(&rs, &test_args(), &[], None, "test");
        assert!(md.contains("## The host's yardstick"), "{md}");
        assert!(
            md.contains("| 32 | 2000 | 2500–3300 | 0.50 | 0.40 | 800 | 0.80 |"),
            "{md}"
        );
        // The targets: a share of the barrier's steps/s, and a ratio to the IPC floor.
        let t = targets(&rs);
        let find = |what: &str| t.iter().find(|(name, ..)| name.contains(what)).cloned();
        let share = find("N=32: swarm >= 0.80").expect("the share target");
        assert_eq!(
            (share.1.as_str(), share.2.as_str()),
            ("0.40 (800 of 2000 steps/s)", "missed")
        );
        let ratio = find("N=32: swarm within 1.25x").expect("the floor ratio");
        assert_eq!((ratio.1.as_str(), ratio.2.as_str()), ("1.25x", "met"));
        assert!(find("N=64: swarm >=").is_none(), "no barrier at N = 64: no share");
        assert!(
            !md.lines().any(|l| l.starts_with("| 64 | ") && l.contains("1000–1900")),
            "{md}"
        );
        // Without a barrier run there is no such section.
        let md = markdown(&rs[..1], &test_args(), &[], None, "test");
        assert!(!md.contains("yardstick"), "{md}");
    }

    #[test]
    fn rows_group_and_skip_failures() {
        let ok = |n, mode, ns: u64| RunResult {
            mode: Some(mode),
            n,
            halves: vec![
                StepTiming {
                    wall_ns: ns,
                    measure_ns: ns / 2,
                    fuse_ns: ns / 4,
                };
                10
            ],
            ..RunResult::default()
        };
        let mut bad = ok(4, Mode::Swarm, 1);
        bad.error = Some("boom".into());
        let rs = rows(
            &[
                ok(4, Mode::Swarm, 1000),
                bad,
                ok(4, Mode::IpcFloor, 500),
                ok(1, Mode::Swarm, 100),
            ],
            1,
        );
        assert_eq!(rs.len(), 3);
        assert_eq!((rs[0].agents, rs[0].mode), (1, Mode::Swarm));
        let sw4 = find(&rs, 4, Mode::Swarm).unwrap();
        assert_eq!((sw4.runs_ok, sw4.runs), (1, 2));
        assert!((sw4.steps_per_s - 1e6).abs() < 1e-6);
        assert!((sw4.latency_median_us - 1.0).abs() < 1e-9);
        let md = markdown(&rs, &test_args(), &[], None, "test");
        assert!(md.contains("| 4 | 1.0 | 0.5 |"), "{md}");
    }

    fn test_args() -> ScaleArgs {
        ScaleArgs {
            scenario: None,
            agents: vec![1, 4],
            steps: 10,
            repeats: 1,
            modes: vec![Mode::Swarm],
            out: None,
            seed: None,
            latency: 1,
            timeout_s: 10,
            quiet: true,
            replot: false,
            keep_telemetry: false,
        }
    }
}
