//! The command line: one binary, `standoff`, with a subcommand per role and per experiment.

use std::path::PathBuf;

use clap::{Args, Subcommand};

/// Exit codes of `standoff`: the one table every process shares (`docs/cli.md` lists it).
pub use standoff_protocol::exit::Exit;

/// The product's subcommands: the swarm, its roles, and the tools on a recorded run. The
/// `standoff` binary adds the lab's (`standoff-lab`) beside them.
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
        /// Run the role's null step: the same services, messages, sizes and wake-ups with
        /// the math taken out (the IPC floor `standoff scale` measures).
        #[arg(long)]
        null_step: bool,
    },
    /// The estimator role (the agents' filter without a body).
    Estimator {
        /// Run id.
        #[arg(long)]
        run: String,
        /// How long to wait for the world's scenario, ms.
        #[arg(long, default_value_t = 60_000)]
        wait_ms: u64,
        /// Run the role's null step: the same services, messages, sizes and wake-ups with
        /// the math taken out (the IPC floor `standoff scale` measures).
        #[arg(long)]
        null_step: bool,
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
        /// Run the role's null step: the same services, messages, sizes and wake-ups with
        /// the math taken out (the IPC floor `standoff scale` measures).
        #[arg(long)]
        null_step: bool,
    },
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
            Self::Run(_) | Self::World(_) | Self::Agent { .. } | Self::Estimator { .. } | Self::Record { .. }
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
    /// Replace the robots by N copies of the first, turned about the target (position and heading).
    #[arg(long)]
    pub agents: Option<usize>,
    /// Add a fault: AT:ACTION:NODE[:SHARE:DURATION], e.g. 120:kill:agent:2 or
    /// 200:kill:recorder (repeatable; NODE: agent:I, estimator, recorder).
    #[arg(long = "fault")]
    pub faults: Vec<String>,
    /// Override the simulated duration, s.
    #[arg(long)]
    pub duration: Option<f64>,
    /// Use the realtime clock instead of lockstep.
    #[arg(long)]
    pub realtime: bool,
    /// Override `[comms] latency`: 1, peer messages a period late, one wake-up per step; 0,
    /// instant fusion (the paper's assumption, two wake-ups per step).
    #[arg(long)]
    pub latency: Option<u32>,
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
    /// Print the summary as JSON on standard output, instead of the table (which goes to
    /// standard output too; progress and logs go to standard error).
    #[arg(long)]
    pub json: bool,
    /// Do not draw the figures.
    #[arg(long)]
    pub no_plots: bool,
    /// Record each step's wall-clock duration in RUN_DIR/timing.csv and start-up and wall
    /// times in RUN_DIR/launcher.json (used by `standoff scale`).
    #[arg(long, hide = true)]
    pub timing: bool,
    /// Run every role's null step: the swarm's protocol with the math taken out, and no
    /// telemetry files, report or figures (the IPC floor of `standoff scale`).
    #[arg(long)]
    pub null_step: bool,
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
    /// Run the world's null step: the same protocol with no truth, sensors or integration
    /// (the IPC floor `standoff scale` measures); it admits only roles that run theirs.
    #[arg(long)]
    pub null_step: bool,
}
