//! `host-sim run`: one scenario, its report, trace and figures.
use std::io::{IsTerminal, Write};
use std::path::PathBuf;
use std::time::Instant as WallClock;

use host_sim::report::{self, Report};
use host_sim::scenario::{Algorithm, Scenario};
use host_sim::sim::Sim;

use super::{Outcome, make_dir, write};

/// (A parser of its own too: with no command, `host-sim` runs `run` as its defaults say.)
#[derive(clap::Parser)]
pub struct Args {
    /// Scenario name or path (default: case3).
    #[arg(default_value = "case3")]
    scenario: String,
    /// Seed (default: the scenario's).
    #[arg(long)]
    seed: Option<u64>,
    /// Output folder for the report, trace and figures.
    #[arg(long, default_value = "out")]
    out: PathBuf,
    /// Also write the JSON report here.
    #[arg(long)]
    report: Option<PathBuf>,
    /// The navigation controller (default: the scenario's).
    #[arg(long)]
    controller: Option<Algorithm>,
    /// Also write OUT/NAME.html: a self-contained replay (play, pause, scrub, speed,
    /// trails, the speed plots) to open in a browser.
    #[arg(long)]
    html: bool,
}

pub fn main(a: Args) -> Result<Outcome, String> {
    let mut sc = Scenario::load(&a.scenario)?;
    if let Some(c) = a.controller {
        sc.controller.algorithm = c;
    }
    let seed = a.seed.unwrap_or(sc.seed);
    let mut sim = Sim::new(sc, seed)?;
    let tty = std::io::stderr().is_terminal();
    let wall = WallClock::now();
    sim.run(|frac| {
        if tty {
            let n = (frac * 40.0) as usize;
            eprint!(
                "\r[{}{}] {:3.0}%",
                "#".repeat(n),
                " ".repeat(40 - n.min(40)),
                frac * 100.0
            );
            let _ = std::io::stderr().flush();
        }
    });
    if tty {
        eprint!("\r{}\r", " ".repeat(50));
    }
    let rep = Report::of(&sim, wall.elapsed().as_secs_f64());
    let out = &a.out;
    make_dir(out)?;
    let base = out.join(&rep.scenario);
    let json = serde_json::to_string_pretty(&rep).map_err(|e| e.to_string())?;
    write(&base.with_extension("json"), &json)?;
    if let Some(p) = &a.report {
        write(p, &json)?;
    }
    write(
        &out.join(format!("{}-trace.csv", rep.scenario)),
        &report::trace_csv(&sim),
    )?;
    write(
        &out.join(format!("{}-trajectories.svg", rep.scenario)),
        &report::trajectory_svg(&sim, 5.0),
    )?;
    write(
        &out.join(format!("{}-speeds.svg", rep.scenario)),
        &report::speeds_svg(&sim),
    )?;
    if a.html {
        write(
            &base.with_extension("html"),
            &host_sim::view::replay_html(&sim),
        )?;
    }
    // A closed pipe (`| head`) is not an error worth a panic.
    let mut stdout = std::io::stdout();
    let _ = write!(stdout, "{}", rep.summary());
    let _ = writeln!(
        stdout,
        "  wrote {}/{}.json, -trace.csv, -trajectories.svg, -speeds.svg{}",
        out.display(),
        rep.scenario,
        if a.html { ", .html" } else { "" }
    );
    Ok(if rep.success {
        Outcome::Done
    } else {
        Outcome::Failed("the run did not succeed")
    })
}
