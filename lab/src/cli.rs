//! The lab's subcommands, which the `standoff` binary lists beside the product's.

use clap::Subcommand;

/// The experiments.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// Monte Carlo over seeds: statistics vs the PCRLB and NEES consistency.
    ///
    /// Ctrl-C or SIGTERM stops the runs in progress and writes no statistics (exit code 5); the
    /// finished runs stay in the output directory's `runs/`.
    Mc(crate::mc::McArgs),
    /// Scaling experiment over N: the swarm against its IPC and compute floors.
    ///
    /// Ctrl-C or SIGTERM stops the run in progress and writes the tables and figures of the
    /// complete runs (exit code 5).
    Scale(crate::scale::ScaleArgs),
    /// Fault soak: random kills, stops, continues, restarts and drops across runs of random
    /// size, latency and mode, with invariants checked after each run.
    ///
    /// Writes `soak.csv` and `summary.md`; exits 7 when an invariant failed. Ctrl-C or
    /// SIGTERM stops the run in progress and writes the tables of the runs judged (exit
    /// code 5).
    Soak(crate::soak::SoakArgs),
    /// The compute floor (spawned by `standoff scale`).
    #[command(hide = true, name = "floor-compute")]
    FloorCompute(crate::compute::FloorComputeArgs),
    /// The bare barrier's world (spawned by `standoff scale`).
    #[command(hide = true, name = "barrier-world")]
    BarrierWorld(crate::barrier::BarrierWorldArgs),
    /// One bare barrier agent (spawned by `standoff scale`).
    #[command(hide = true, name = "barrier-agent")]
    BarrierAgent(crate::barrier::BarrierAgentArgs),
}

impl Command {
    /// Whether this command shuts down on SIGINT/SIGTERM by itself (the barrier's processes);
    /// the drivers `scale`, `mc` and `soak` have their own `Interrupt`.
    pub fn handles_termination(&self) -> bool {
        matches!(self, Self::BarrierWorld(_) | Self::BarrierAgent(_))
    }
}

/// Runs a lab command; returns the process exit code.
///
/// # Errors
/// Failures that are not a documented exit code.
pub fn dispatch(command: Command) -> anyhow::Result<i32> {
    match command {
        Command::Mc(a) => crate::mc::mc(&a),
        Command::Scale(a) => crate::scale::scale(&a),
        Command::Soak(a) => crate::soak::soak(&a),
        Command::FloorCompute(a) => crate::compute::floor_compute(&a),
        Command::BarrierWorld(a) => crate::barrier::barrier_world(&a),
        Command::BarrierAgent(a) => {
            standoff_launch::sched::apply(
                standoff_launch::sched::Policy::Batch,
                &format!("barrier agent {}", a.id),
            );
            crate::barrier::barrier_agent(&a)
        }
    }
}
