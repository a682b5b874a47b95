//! `host-sim serve`: a real-time simulation for ARIA clients, MobileSim's way.
use std::net::TcpListener;
use std::path::PathBuf;

use host_sim::mobilesim::Identity;
use host_sim::scenario::Scenario;
use host_sim::serve::{self, RobotArg, ServeOptions};
use host_sim::sim::Sim;

use super::Outcome;

#[derive(clap::Args)]
pub struct Args {
    /// Scenario name or path (default: case3; not with -m or -r).
    #[arg(conflicts_with_all = ["map", "robot"])]
    scenario: Option<String>,
    /// MobileSim's -m: an ARIA .map world (lines are walls, points obstacles, the
    /// first RobotHome the start).
    #[arg(short = 'm', long)]
    map: Option<PathBuf>,
    /// MobileSim's -r MODEL[:NAME]: a robot (repeat; in command-line order, robot k
    /// 1 m × k toward −y from the home). Default: one p3dx-sh.
    #[arg(short = 'r', long)]
    robot: Vec<RobotArg>,
    /// Introduce the robots as real robots (SYNC2 name robot<id>, serial HOSTSIM), not
    /// as MobileSim: no simulated laser or simulator commands.
    #[arg(long)]
    robot_identity: bool,
    /// Serve the browser view at http://HOST:PORT/: the world, the robots with their
    /// phase, sonar cones and laser rays, live.
    #[arg(long, value_name = "HOST:PORT")]
    view: Option<String>,
    /// MobileSim's --nogui / --noninteractive: accepted (there is no window).
    #[arg(
        long,
        alias = "no-gui",
        alias = "noninteractive",
        alias = "non-interactive"
    )]
    nogui: bool,
    /// Address to listen on.
    #[arg(long, default_value = "127.0.0.1")]
    host: String,
    /// Port of robot 1.
    #[arg(short = 'p', long, default_value_t = 8101)]
    port: u16,
    /// Simulated seconds per wall second.
    #[arg(long, default_value_t = 1.0)]
    speed: f64,
    /// Stop after this many simulated seconds (default: run until killed).
    #[arg(long)]
    duration: Option<f64>,
    /// Record each client's bytes both ways in FILE.<robot id>.
    #[arg(long)]
    log_bytes: Option<PathBuf>,
    /// Also give each robot a radio socket (robot k on RADIO_PORT + k − 1): protocol
    /// frames as a COBS byte stream, bridged to the simulated air.
    #[arg(long)]
    radio_port: Option<u16>,
    /// A robot (by id) that only runs from outside: no internal firmware before its
    /// first client (repeat for several).
    #[arg(long)]
    external: Vec<u8>,
}

pub fn main(a: Args) -> Result<Outcome, String> {
    let mobilesim = a.map.is_some() || !a.robot.is_empty();
    let sc = if mobilesim {
        serve::mobilesim_scenario(a.map.as_deref(), &a.robot)?
    } else {
        Scenario::load(a.scenario.as_deref().unwrap_or("case3"))?
    };
    let seed = sc.seed;
    let mut sim = Sim::new(sc, seed)?;
    let mut external = a.external;
    if mobilesim {
        for (r, arg) in sim.robots.iter_mut().zip(&a.robot) {
            r.pioneer.set_name(&arg.name);
        }
        external = sim.robots.iter().map(|r| r.id).collect();
    }
    let opts = ServeOptions {
        host: a.host,
        port: a.port,
        duration_s: a.duration,
        speed: a.speed,
        log_bytes: a.log_bytes,
        radio_port: a.radio_port,
        external,
        identity: if a.robot_identity {
            Identity::Robot
        } else {
            Identity::Simulator
        },
        view: a.view,
    };
    let listeners =
        serve::bind(&sim, &opts).map_err(|e| format!("{}:{}: {e}", opts.host, opts.port))?;
    if let Some(v) = &listeners.view {
        println!("view on http://{}/", v.local_addr());
    }
    for (k, (r, l)) in sim.robots.iter().zip(&listeners.aria).enumerate() {
        let addr = l.local_addr().map_err(|e| e.to_string())?;
        match listeners.radio.get(k).map(TcpListener::local_addr) {
            Some(Ok(radio)) => println!(
                "robot {} ({}) on {addr}, radio on {radio}",
                r.id, r.model.subtype
            ),
            _ => println!("robot {} ({}) on {addr}", r.id, r.model.subtype),
        }
    }
    let stats = serve::run(&mut sim, listeners, &opts, |_| false);
    let bad: Vec<u32> = sim.robots.iter().map(|r| r.pioneer.bad_frames).collect();
    println!(
        "served {:.1} s; clients per robot {:?}; bad packets from clients per robot {bad:?}; {} extra connection(s) refused",
        sim.now_ms as f64 / 1000.0,
        stats.clients,
        stats.refused
    );
    if stats.bytes_dropped.iter().any(|&b| b > 0) {
        println!(
            "client bytes dropped with a robot's queue full, per robot {:?}",
            stats.bytes_dropped
        );
    }
    if opts.radio_port.is_some() {
        println!(
            "radio frames from clients per robot {:?}, to clients {:?}, bad {:?}, dropped {:?}",
            stats.radio_in, stats.radio_out, stats.radio_bad, stats.radio_dropped
        );
    }
    println!(
        "radio frames the robots refused: {}",
        serve::refusals_text(&stats.radio_refused)
    );
    if let Some(code) = stats.exit_code {
        // SIM_EXIT: the code the client asked for, as MobileSim exits.
        std::process::exit(code);
    }
    Ok(Outcome::Done)
}
