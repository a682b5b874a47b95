//! `host-sim gen` and `host-sim list`: scenario files to start from.
use host_sim::scenario::{self, Scenario};

use super::Outcome;

#[derive(clap::Subcommand)]
pub enum Kind {
    /// N P3-DX robots swapping across a circle.
    Circle {
        /// Number of robots.
        n: usize,
        /// Circle radius, m (default: enough room for the robots).
        #[arg(long)]
        radius: Option<f64>,
    },
    /// N robots with random starts and goals in a walled room with random boxes.
    Room {
        /// Number of robots.
        n: usize,
        /// Number of boxes.
        #[arg(long, default_value_t = 4)]
        boxes: usize,
        /// Room side, m.
        #[arg(long, default_value_t = 10.0)]
        size: f64,
        /// Seed of the layout.
        #[arg(long, default_value_t = 1)]
        seed: u64,
    },
}

pub fn main(kind: Kind) -> Result<Outcome, String> {
    let sc = match kind {
        Kind::Circle { n, radius } => {
            // Room for everyone: circumference ≥ 1.2 m per robot.
            let r = radius.unwrap_or((n as f64 * 1.2 / std::f64::consts::TAU).max(3.0));
            scenario::circle_swap(n, r, 60.0 + 2.0 * r / 0.4 * 1.5)
        }
        Kind::Room {
            n,
            boxes,
            size,
            seed,
        } => scenario::random_room(n, boxes, size, seed)?,
    };
    let text = toml::to_string(&sc).map_err(|e| e.to_string())?;
    print!("{text}");
    Ok(Outcome::Done)
}

/// Print the shipped scenarios, one line each: name and description.
pub fn list() -> Result<Outcome, String> {
    for (name, text) in scenario::BUILTIN {
        let desc = Scenario::from_toml(text)
            .map(|s| s.description)
            .unwrap_or_default();
        println!("{name:<14} {desc}");
    }
    Ok(Outcome::Done)
}
