//! The compute floor (`standoff scale --modes compute_floor`): the swarm's work whatever the
//! transport, serialised on one core. It steps the in-process [`Harness`] (the real step
//! functions of world, agents and estimator, no IPC) with the scenario's `[comms] latency` and
//! times each step as the world splits it (`protocol::timing`). Latency 0: MEASURE
//! (observations, peer states, prediction, own information), FUSE (validation, fusion,
//! decisions). Latency 1: the one wake-up (observations, the estimator's fusion of k - 1, each
//! agent's `step_one`) as MEASURE and FUSE 0, as the world reports its single phase. The rest
//! is the world's integration.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result, anyhow};
use standoff_launch::cli::ScenarioArgs;
use standoff_protocol::exit::Exit;
use standoff_protocol::msg;
use standoff_protocol::scenario::Scenario;
use standoff_protocol::timing::{self, StepTiming};

use crate::harness::Harness;

/// `standoff floor-compute` (hidden): the compute floor.
#[derive(Debug, Clone, clap::Args)]
pub struct FloorComputeArgs {
    /// Scenario file or embedded name (default: paper), as for `standoff run`.
    pub scenario: Option<String>,
    /// Number of agents (the scenario's robots are replaced as `run --agents` does).
    #[arg(long)]
    pub agents: usize,
    /// Steps after step 0.
    #[arg(long)]
    pub steps: u64,
    /// Override the scenario's seed.
    #[arg(long)]
    pub seed: Option<u64>,
    /// Override the scenario's `[comms] latency`.
    #[arg(long)]
    pub latency: Option<u32>,
    /// Write each step's wall-clock duration and its halves here (`timing.csv`, the world's
    /// format) and the counters beside it (same stem, `.json`).
    #[arg(long)]
    pub timing_out: Option<PathBuf>,
}

/// The scenario the compute floor runs: as `standoff run --agents N --duration K*ts` would.
///
/// # Errors
/// One line per scenario problem.
pub fn floor_scenario(
    scenario: Option<&str>,
    seed: Option<u64>,
    latency: Option<u32>,
    agents: usize,
    steps: u64,
) -> Result<Scenario> {
    let base = ScenarioArgs {
        scenario: scenario.map(str::to_owned),
        seed,
        latency,
        ..Default::default()
    };
    let s = standoff_launch::run::load_scenario(&base).map_err(|lines| anyhow!("{}", lines.join("; ")))?;
    let args = ScenarioArgs {
        scenario: scenario.map(str::to_owned),
        seed,
        agents: Some(agents),
        duration: Some(steps as f64 * s.ts),
        latency,
        ..Default::default()
    };
    standoff_launch::run::load_scenario(&args).map_err(|lines| anyhow!("{}", lines.join("; ")))
}

/// Steps the harness through `0..=steps` and returns the wall time of every step and its
/// halves.
///
/// # Errors
/// A scenario the harness cannot build.
pub fn compute_steps(s: &Scenario, steps: u64) -> Result<Vec<StepTiming>> {
    let mut h = Harness::new(s)?;
    let mut out = Vec::with_capacity(steps as usize + 1);
    for k in 0..=steps {
        let t0 = Instant::now();
        let (measure_ns, fuse_ns) = if h.latency() == 0 {
            h.measure(k);
            let measure_ns = t0.elapsed().as_nanos() as u64;
            let fuse_t0 = Instant::now();
            h.fuse(k);
            (measure_ns, fuse_t0.elapsed().as_nanos() as u64)
        } else {
            h.one_wake(k);
            (t0.elapsed().as_nanos() as u64, 0)
        };
        if k < steps {
            h.advance();
        }
        out.push(StepTiming {
            wall_ns: t0.elapsed().as_nanos() as u64,
            measure_ns,
            fuse_ns,
        });
    }
    Ok(out)
}

/// CPU time and peak memory of the compute floor, beside its `timing.csv`.
#[derive(Debug, serde::Serialize)]
struct Counters {
    mode: &'static str,
    agents: usize,
    steps: usize,
    cpu_ns: Option<u64>,
    rss_peak_kb: Option<u64>,
}

/// Reads this process's CPU time (ns, `/proc/self/schedstat`) and peak RSS (kB, `VmHWM`).
fn own_cpu_and_hwm() -> (Option<u64>, Option<u64>) {
    let cpu = std::fs::read_to_string("/proc/self/schedstat")
        .ok()
        .and_then(|t| t.split_whitespace().next().and_then(|v| v.parse().ok()));
    let hwm = std::fs::read_to_string("/proc/self/status").ok().and_then(|t| {
        t.lines()
            .find(|l| l.starts_with("VmHWM:"))
            .and_then(|l| l.split_whitespace().nth(1).and_then(|v| v.parse().ok()))
    });
    (cpu, hwm)
}

/// Runs the compute floor (`standoff floor-compute`). Returns the process exit code.
///
/// # Errors
/// Scenario problems and an unwritable timing file.
pub fn floor_compute(a: &FloorComputeArgs) -> Result<i32> {
    if a.agents == 0 || a.agents > msg::MAX_AGENTS {
        standoff_protocol::elog!("standoff: --agents {}: must be 1..={}", a.agents, msg::MAX_AGENTS);
        return Ok(Exit::Invalid.code());
    }
    let s = floor_scenario(a.scenario.as_deref(), a.seed, a.latency, a.agents, a.steps)?;
    let (cpu0, _) = own_cpu_and_hwm();
    let step_ns = compute_steps(&s, a.steps)?;
    let (cpu1, hwm) = own_cpu_and_hwm();
    if let Some(p) = &a.timing_out {
        std::fs::write(p, timing::to_csv(&step_ns)).with_context(|| format!("writing {}", p.display()))?;
        let counters = Counters {
            mode: "compute_floor",
            agents: a.agents,
            steps: step_ns.len(),
            cpu_ns: cpu0.zip(cpu1).map(|(a, b)| b.saturating_sub(a)),
            rss_peak_kb: hwm,
        };
        let json = p.with_extension("json");
        std::fs::write(&json, serde_json::to_string(&counters)? + "\n")
            .with_context(|| format!("writing {}", json.display()))?;
    }
    Ok(Exit::Ok.code())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The paper scenario has latency 1: one phase per step, as the world times it.
    #[test]
    fn compute_floor_runs_the_paper_scenario_for_four_agents() {
        let s = floor_scenario(None, None, None, 4, 20).unwrap();
        assert_eq!((s.agents.len(), s.comms.latency), (4, 1));
        let t = compute_steps(&s, 20).unwrap();
        assert_eq!(t.len(), 21);
        assert!(
            t.iter()
                .all(|s| s.measure_ns > 0 && s.fuse_ns == 0 && s.wall_ns >= s.measure_ns)
        );
    }

    /// `paper-original` pins latency 0: both halves are timed.
    #[test]
    fn compute_floor_times_both_halves_with_latency_0() {
        let s = floor_scenario(Some("paper-original"), None, None, 4, 20).unwrap();
        assert_eq!((s.agents.len(), s.comms.latency), (4, 0));
        let t = compute_steps(&s, 20).unwrap();
        assert_eq!(t.len(), 21);
        assert!(
            t.iter()
                .all(|s| s.measure_ns > 0 && s.fuse_ns > 0 && s.wall_ns >= s.measure_ns + s.fuse_ns)
        );
    }
}
