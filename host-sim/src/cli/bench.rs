//! `host-sim bench`: the navigation suite, its table and the failed runs' figures.
use std::io::{IsTerminal, Write};
use std::path::PathBuf;
use std::time::Instant as WallClock;

use host_sim::bench;
use host_sim::scenario::Algorithm;

use super::{Outcome, make_dir, write};

#[derive(clap::Args)]
pub struct Args {
    /// Which suite.
    #[arg(long, value_enum, default_value = "standard")]
    suite: bench::Suite,
    /// A controller to run (repeat; default: all).
    #[arg(long)]
    controller: Vec<Algorithm>,
    /// Seeds of each noisy family (and noisy room layouts).
    #[arg(long, default_value_t = 10)]
    seeds: u64,
    /// Parallel runs (default: every core).
    #[arg(long)]
    jobs: Option<usize>,
    /// Only the families whose name starts with this (repeat).
    #[arg(long)]
    family: Vec<String>,
    /// Instead of the suite: this scenario (a name or a TOML file; repeat), a family
    /// of its own with the noise its file sets, over seeds 1 to --seeds.
    #[arg(long)]
    scenario: Vec<String>,
    /// Output folder.
    #[arg(long)]
    out: PathBuf,
}

pub fn main(a: Args) -> Result<Outcome, String> {
    let controllers = if a.controller.is_empty() {
        Algorithm::ALL.to_vec()
    } else {
        a.controller
    };
    let mut cases = if a.scenario.is_empty() {
        bench::cases(a.suite, a.seeds)?
    } else {
        bench::scenario_cases(&a.scenario, a.seeds)?
    };
    if !a.family.is_empty() {
        cases.retain(|c| a.family.iter().any(|f| c.family.starts_with(f.as_str())));
        if cases.is_empty() {
            return Err(format!("no family starts with any of {:?}", a.family));
        }
    }
    let jobs = a
        .jobs
        .or_else(|| std::thread::available_parallelism().ok().map(usize::from))
        .unwrap_or(1);
    if jobs == 0 {
        return Err("--jobs must be at least 1".into());
    }
    let tty = std::io::stderr().is_terminal();
    let wall = WallClock::now();
    let (runs, figures) = bench::run_all(&cases, &controllers, jobs, |done, total| {
        if tty {
            eprint!("\r{done}/{total} runs");
            let _ = std::io::stderr().flush();
        }
    })?;
    if tty {
        eprintln!();
    }
    let rows = bench::aggregate(&runs);
    let table = bench::markdown(&rows);
    let out = &a.out;
    let failed = out.join("failed");
    make_dir(&failed)?;
    write(&out.join("bench.md"), &table)?;
    let json = serde_json::json!({ "rows": rows, "runs": runs });
    write(
        &out.join("bench.json"),
        &serde_json::to_string_pretty(&json).map_err(|e| e.to_string())?,
    )?;
    for (name, svg) in &figures {
        write(&failed.join(name), svg)?;
    }
    let mut stdout = std::io::stdout();
    let _ = write!(stdout, "{table}");
    let _ = writeln!(
        stdout,
        "{} runs on {jobs} threads in {:.1} s; wrote {}/bench.md, bench.json and {} failed-run figure(s) in failed/",
        runs.len(),
        wall.elapsed().as_secs_f64(),
        out.display(),
        figures.len()
    );
    Ok(Outcome::Done)
}
