//! `standoff`: see `standoff --help`, README.md and docs/. The product's commands come from
//! `standoff-launch`, the experiments' from `standoff-lab`.

use clap::{Parser, Subcommand};
use standoff_launch::cli::Exit;

/// Cooperative standoff tracking of an uncertain moving target by a swarm of robot processes
/// over iceoryx2 shared memory.
#[derive(Debug, Parser)]
#[command(name = "standoff", version, about, long_about = None)]
struct Cli {
    /// What to do (default: `run` on the embedded paper scenario).
    #[command(subcommand)]
    command: Option<Command>,
}

#[derive(Debug, Subcommand)]
enum Command {
    #[command(flatten)]
    Product(standoff_launch::cli::Command),
    #[command(flatten)]
    Lab(standoff_lab::cli::Command),
}

fn main() {
    let cli = Cli::parse();
    let handles = match &cli.command {
        None => true,
        Some(Command::Product(c)) => c.handles_termination(),
        Some(Command::Lab(c)) => c.handles_termination(),
    };
    let result = standoff_launch::roles::prepare(handles).and_then(|()| match cli.command {
        None => standoff_launch::roles::dispatch(None),
        Some(Command::Product(c)) => standoff_launch::roles::dispatch(Some(c)),
        Some(Command::Lab(c)) => standoff_lab::cli::dispatch(c),
    });
    let code = result.unwrap_or_else(|e| {
        eprintln!("standoff: {e:#}");
        Exit::Failure.code()
    });
    std::process::exit(code);
}
