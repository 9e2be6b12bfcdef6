//! The command line: one binary, `standoff`, with a subcommand per role and per experiment.

use std::path::PathBuf;

use clap::{Args, Parser, Subcommand};

/// Exit codes of `standoff` (also listed in `docs/cli.md`).
pub mod code {
    /// Success.
    pub const OK: i32 = 0;
    /// Unexpected internal failure.
    pub const FAILURE: i32 = 1;
    /// Invalid scenario or command line; nothing was spawned.
    pub const INVALID: i32 = 2;
    /// iceoryx2 failure.
    pub const IPC: i32 = 3;
    /// A role did not start or announce itself in time.
    pub const STARTUP: i32 = 4;
    /// Interrupted (Ctrl-C / SIGTERM).
    pub const INTERRUPTED: i32 = 5;
    /// Every agent was lost.
    pub const NO_AGENTS: i32 = 6;
    /// A role crashed or the world vanished before the end.
    pub const ROLE_FAILED: i32 = 7;
}

/// Cooperative standoff tracking of an uncertain moving target by a swarm of robot processes
/// over iceoryx2 shared memory.
#[derive(Debug, Parser)]
#[command(name = "standoff", version, about, long_about = None)]
pub struct Cli {
    /// What to do (default: `run` on the embedded paper scenario).
    #[command(subcommand)]
    pub command: Option<Command>,
}

/// Subcommands.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// Run the whole swarm (world, agents, estimator, recorder), then report.
    Run(RunArgs),
    /// Print an embedded scenario as commented TOML.
    Scenario {
        /// paper | single-robot | four-robots-wind | turning-target
        #[arg(default_value = "paper")]
        name: String,
    },
    /// Validate a scenario file (`-` reads standard input); spawns nothing.
    Check {
        /// The scenario file.
        file: PathBuf,
    },
    /// The world simulator role (owns the clock).
    World(WorldArgs),
    /// One robot agent role.
    Agent {
        /// Run id shared by every role of the swarm.
        #[arg(long)]
        run: String,
        /// Agent id (0-based).
        #[arg(long)]
        id: u32,
        /// How long to wait for the world's scenario, ms.
        #[arg(long, default_value_t = 60_000)]
        wait_ms: u64,
    },
    /// The estimator role (the agents' filter without a body).
    Estimator {
        /// Run id.
        #[arg(long)]
        run: String,
        /// How long to wait for the world's scenario, ms.
        #[arg(long, default_value_t = 60_000)]
        wait_ms: u64,
    },
    /// The recorder role (telemetry.csv, summary.json).
    Record {
        /// Run id.
        #[arg(long)]
        run: String,
        /// Output directory.
        #[arg(long, default_value = ".")]
        out: PathBuf,
        /// How long to wait for the world's scenario, ms.
        #[arg(long, default_value_t = 60_000)]
        wait_ms: u64,
    },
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
    /// The IPC floor's world (spawned by `standoff scale`).
    #[command(hide = true, name = "floor-world")]
    FloorWorld(crate::floor::FloorWorldArgs),
    /// One IPC floor agent (spawned by `standoff scale`).
    #[command(hide = true, name = "floor-agent")]
    FloorAgent(crate::floor::FloorAgentArgs),
    /// The IPC floor's estimator (spawned by `standoff scale`).
    #[command(hide = true, name = "floor-estimator")]
    FloorEstimator(crate::floor_side::FloorSideArgs),
    /// The IPC floor's recorder (spawned by `standoff scale`).
    #[command(hide = true, name = "floor-recorder")]
    FloorRecorder(crate::floor_side::FloorSideArgs),
    /// The compute floor (spawned by `standoff scale`).
    #[command(hide = true, name = "floor-compute")]
    FloorCompute(crate::floor::FloorComputeArgs),
    /// Draw the figures of a recorded run again.
    Plot {
        /// Run directory (with telemetry.csv).
        dir: PathBuf,
    },
    /// Print the summary table of a recorded run again.
    Report {
        /// Run directory (with summary.json).
        dir: PathBuf,
    },
}

impl Command {
    /// Whether this command is a role that shuts down on SIGINT/SIGTERM by itself (it ends its
    /// run cleanly, or tells its peers it is going), rather than a tool that simply ends.
    pub fn handles_termination(&self) -> bool {
        matches!(
            self,
            Self::Run(_)
                | Self::World(_)
                | Self::Agent { .. }
                | Self::Estimator { .. }
                | Self::Record { .. }
                | Self::FloorWorld(_)
                | Self::FloorAgent(_)
                | Self::FloorEstimator(_)
                | Self::FloorRecorder(_)
        )
    }
}

/// How a scenario is chosen and modified on the command line.
#[derive(Debug, Args, Clone, Default)]
pub struct ScenarioArgs {
    /// Scenario TOML file, or the name of an embedded one (default: paper).
    pub scenario: Option<String>,
    /// Override the scenario's seed.
    #[arg(long)]
    pub seed: Option<u64>,
    /// Replace the robots by N copies of the first, placed around the start.
    #[arg(long)]
    pub agents: Option<usize>,
    /// Add a fault: AT:ACTION:NODE[:SHARE:DURATION], e.g. 120:kill:agent:2 (repeatable).
    #[arg(long = "fault")]
    pub faults: Vec<String>,
    /// Override the simulated duration, s.
    #[arg(long)]
    pub duration: Option<f64>,
    /// Use the realtime clock instead of lockstep.
    #[arg(long)]
    pub realtime: bool,
}

/// `standoff run`.
#[derive(Debug, Args, Clone, Default)]
pub struct RunArgs {
    /// The scenario.
    #[command(flatten)]
    pub scenario: ScenarioArgs,
    /// Output directory (default: runs/<run id>).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Run id (iceoryx2 prefix); default: generated.
    #[arg(long)]
    pub run: Option<String>,
    /// Do not print progress or the table.
    #[arg(long)]
    pub quiet: bool,
    /// Print the summary as JSON on standard output.
    #[arg(long)]
    pub json: bool,
    /// Do not draw the figures.
    #[arg(long)]
    pub no_plots: bool,
    /// Record each step's wall-clock duration in RUN_DIR/timing.csv and start-up and wall
    /// times in RUN_DIR/launcher.json (used by `standoff scale`).
    #[arg(long, hide = true)]
    pub timing: bool,
}

/// `standoff world`.
#[derive(Debug, Args)]
pub struct WorldArgs {
    /// Run id.
    #[arg(long)]
    pub run: String,
    /// The scenario.
    #[command(flatten)]
    pub scenario: ScenarioArgs,
    /// A validated scenario as JSON (what the launcher passes).
    #[arg(long, conflicts_with = "scenario")]
    pub scenario_json: Option<PathBuf>,
    /// Wait for the estimator's hello before step 0.
    #[arg(long)]
    pub expect_estimator: bool,
    /// Wait for the recorder's hello before step 0 and never outrun it.
    #[arg(long)]
    pub expect_recorder: bool,
    /// Write each step's wall-clock duration to this CSV (for `standoff scale`).
    #[arg(long)]
    pub timing_out: Option<PathBuf>,
}
