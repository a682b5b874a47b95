//! The command line: the argument tree, and one module per subcommand holding its
//! arguments and what it does. The library (`host_sim`) does the work; these modules
//! parse, call it, write files and print.
use std::process::ExitCode;

use clap::{Parser, Subcommand};

mod aria;
mod bench;
mod drive;
mod generate;
mod load;
mod run;
mod serve;

#[derive(Parser)]
#[command(
    name = "host-sim",
    version,
    about = "Pioneer multi-robot simulation and ARIA tools"
)]
struct Cli {
    #[command(subcommand)]
    cmd: Option<Cmd>,
}

#[derive(Subcommand)]
enum Cmd {
    /// Run a scenario: a shipped one by name (`case1`) or a TOML file.
    Run(run::Args),
    /// Run the navigation suite: scenario families over seeds, clean and noisy, with each
    /// controller; write DIR/bench.md, DIR/bench.json and DIR/failed/*.svg.
    Bench(bench::Args),
    /// Serve a real-time simulation to ARIA clients over TCP, MobileSim's way: robot k
    /// on PORT + k − 1. Robots of a scenario with no client run the firmware internally;
    /// with -m or -r (MobileSim's options) the robots stand until a client drives them.
    Serve(serve::Args),
    /// Run one robot's firmware on this machine against a real Pioneer (serial) or an
    /// ARCOS TCP endpoint (MobileSim, `serve`), neighbours over UDP.
    Drive(drive::Args),
    /// `serve` under hostile load: clients that connect, send garbage and half packets,
    /// forge and replay radio frames, and vanish at random; reports SIP cadence, memory
    /// and refused frames (bounded: stops after the duration).
    Load(load::Args),
    /// List the shipped scenarios.
    List,
    /// Generate a scenario TOML.
    Gen {
        #[command(subcommand)]
        kind: generate::Kind,
    },
    /// ARIA packet tools.
    Aria {
        #[command(subcommand)]
        cmd: aria::Cmd,
    },
}

/// How a command that ran ended.
enum Outcome {
    /// It did what was asked.
    Done,
    /// It ran, and says why it did not succeed (exit 1).
    Failed(&'static str),
}

/// Parse the command line and run it: exit 0 when it succeeded, 1 when it ran but did
/// not succeed (a run that failed), 2 with the message for bad input or I/O errors.
pub fn main() -> ExitCode {
    let cli = Cli::parse();
    // No command: the main job, `run` with its defaults (the paper's case 3 into out/).
    let cmd = cli
        .cmd
        .unwrap_or_else(|| Cmd::Run(<run::Args as Parser>::parse_from(["run"])));
    let result = match cmd {
        Cmd::Run(a) => run::main(a),
        Cmd::Bench(a) => bench::main(a),
        Cmd::Serve(a) => serve::main(a),
        Cmd::Drive(a) => drive::main(a),
        Cmd::Load(a) => load::main(a),
        Cmd::List => generate::list(),
        Cmd::Gen { kind } => generate::main(kind),
        Cmd::Aria { cmd } => aria::main(cmd),
    };
    match result {
        Ok(Outcome::Done) => ExitCode::SUCCESS,
        Ok(Outcome::Failed(why)) => {
            eprintln!("host-sim: {why}");
            ExitCode::from(1)
        }
        Err(e) => {
            eprintln!("host-sim: {e}");
            ExitCode::from(2)
        }
    }
}

/// Write a file, the error naming it.
fn write(path: &std::path::Path, text: &str) -> Result<(), String> {
    std::fs::write(path, text).map_err(|e| format!("{}: {e}", path.display()))
}

/// Make a folder (and its parents), the error naming it.
fn make_dir(path: &std::path::Path) -> Result<(), String> {
    std::fs::create_dir_all(path).map_err(|e| format!("{}: {e}", path.display()))
}
