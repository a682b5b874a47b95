//! `host-sim load`: `serve` under hostile clients, bounded in time.
use std::path::PathBuf;

use host_sim::load::{self, LoadOptions};

use super::{Outcome, make_dir, write};

#[derive(clap::Args)]
pub struct Args {
    /// Concurrent clients.
    #[arg(long, default_value_t = 64)]
    clients: usize,
    /// Wall seconds to run.
    #[arg(long, default_value_t = 60.0)]
    duration: f64,
    /// Seed of the clients' choices.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Output folder for the report (load.json, load.md).
    #[arg(long, default_value = "out")]
    out: PathBuf,
}

pub fn main(a: Args) -> Result<Outcome, String> {
    if a.clients == 0 || !(a.duration > 0.0 && a.duration <= 3600.0) {
        return Err(format!(
            "--clients must be at least 1 and --duration in (0, 3600] s (got {} and {})",
            a.clients, a.duration
        ));
    }
    let rep = load::run(&LoadOptions {
        clients: a.clients,
        duration_s: a.duration,
        seed: a.seed,
    })?;
    make_dir(&a.out)?;
    let md = load::markdown(&rep);
    let json = serde_json::to_string_pretty(&rep).map_err(|e| e.to_string())?;
    write(&a.out.join("load.json"), &json)?;
    write(&a.out.join("load.md"), &md)?;
    print!("{md}");
    Ok(Outcome::Done)
}
