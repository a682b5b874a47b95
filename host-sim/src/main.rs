//! `host-sim`: run the paper's experiments against simulated Pioneers, and ARIA tools.
use std::io::{IsTerminal, Read, Write};
use std::net::TcpListener;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant as WallClock;

use clap::{Parser, Subcommand};
use host_sim::aria::{self, Direction};
use host_sim::report::{self, Report};
use host_sim::scenario::{self, Algorithm, Scenario};
use host_sim::sim::Sim;

/// jemalloc on Linux (see host-sim/Cargo.toml for why).
#[cfg(target_os = "linux")]
#[global_allocator]
static ALLOC: tikv_jemallocator::Jemalloc = tikv_jemallocator::Jemalloc;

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
    Run {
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
    },
    /// Run the navigation suite: scenario families over seeds, clean and noisy, with each
    /// controller; write DIR/bench.md, DIR/bench.json and DIR/failed/*.svg.
    Bench {
        /// Which suite.
        #[arg(long, value_enum, default_value = "standard")]
        suite: host_sim::bench::Suite,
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
    },
    /// Serve a real-time simulation to ARIA clients over TCP, MobileSim's way: robot k
    /// on PORT + k − 1. Robots of a scenario with no client run the firmware internally;
    /// with -m or -r (MobileSim's options) the robots stand until a client drives them.
    Serve {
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
        robot: Vec<host_sim::serve::RobotArg>,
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
    },
    /// Run one robot's firmware on this machine against a real Pioneer (serial) or an
    /// ARCOS TCP endpoint (MobileSim, `serve`), neighbours over UDP.
    Drive {
        /// The scenario the robot belongs to (start pose, goal or formation).
        scenario: String,
        /// Which robot of the scenario this is.
        #[arg(long, default_value_t = 1)]
        id: u8,
        /// ARCOS TCP endpoint, HOST:PORT.
        #[arg(long, conflicts_with = "serial")]
        tcp: Option<String>,
        /// Serial port of the Pioneer (e.g. /dev/ttyUSB0).
        #[arg(long)]
        serial: Option<String>,
        /// Serial baud rate.
        #[arg(long, default_value_t = 9600)]
        baud: u32,
        /// UDP address for neighbour frames (e.g. 0.0.0.0:9101).
        #[arg(long)]
        udp: Option<String>,
        /// A neighbour's UDP address (repeat; a broadcast address works too).
        #[arg(long)]
        peer: Vec<String>,
        /// Give up after this many seconds.
        #[arg(long, default_value_t = 300.0)]
        duration: f64,
        /// Output folder for the report and trace.
        #[arg(long, default_value = "out")]
        out: PathBuf,
        /// Record every byte both ways (readable by `aria decode`).
        #[arg(long)]
        log_bytes: Option<PathBuf>,
        /// The fleet's radio key: 32 raw bytes or 64 hex digits (the file the robots were
        /// built with). Required for a serial port or a TCP endpoint off loopback; without
        /// it a loopback simulator is driven with the public simulation key.
        #[arg(long)]
        key_file: Option<PathBuf>,
    },
    /// `serve` under hostile load: clients that connect, send garbage and half packets,
    /// forge and replay radio frames, and vanish at random; reports SIP cadence, memory
    /// and refused frames (bounded: stops after the duration).
    Load {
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
    },
    /// List the shipped scenarios.
    List,
    /// Generate a scenario TOML.
    Gen {
        #[command(subcommand)]
        kind: GenKind,
    },
    /// ARIA packet tools.
    Aria {
        #[command(subcommand)]
        cmd: AriaCmd,
    },
}

#[derive(Subcommand)]
enum GenKind {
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

#[derive(Subcommand)]
enum AriaCmd {
    /// Decode a byte stream given as hex (arguments, or stdin when there are none).
    Decode {
        /// Who sent the bytes: ids mean different things in each direction.
        #[arg(long, value_enum, default_value = "server")]
        from: Direction,
        /// Hex bytes, e.g. `FA FB 03 00 00 00`.
        hex: Vec<String>,
    },
    /// Encode a command, e.g. `"VEL 300"`, and print its bytes as hex.
    Encode {
        /// The command and its argument.
        command: Vec<String>,
    },
}

fn run(
    name: &str,
    seed: Option<u64>,
    out: &PathBuf,
    report_path: Option<&PathBuf>,
    controller: Option<Algorithm>,
    html: bool,
) -> Result<bool, String> {
    let mut sc = Scenario::load(name)?;
    if let Some(c) = controller {
        sc.controller.algorithm = c;
    }
    let seed = seed.unwrap_or(sc.seed);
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
    std::fs::create_dir_all(out).map_err(|e| format!("{}: {e}", out.display()))?;
    let base = out.join(&rep.scenario);
    let json = serde_json::to_string_pretty(&rep).map_err(|e| e.to_string())?;
    let write =
        |p: PathBuf, s: &str| std::fs::write(&p, s).map_err(|e| format!("{}: {e}", p.display()));
    write(base.with_extension("json"), &json)?;
    if let Some(p) = report_path {
        write(p.clone(), &json)?;
    }
    write(
        out.join(format!("{}-trace.csv", rep.scenario)),
        &report::trace_csv(&sim),
    )?;
    write(
        out.join(format!("{}-trajectories.svg", rep.scenario)),
        &report::trajectory_svg(&sim, 5.0),
    )?;
    write(
        out.join(format!("{}-speeds.svg", rep.scenario)),
        &report::speeds_svg(&sim),
    )?;
    if html {
        write(
            base.with_extension("html"),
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
        if html { ", .html" } else { "" }
    );
    Ok(rep.success)
}

fn bench(
    suite: host_sim::bench::Suite,
    controllers: Vec<Algorithm>,
    seeds: u64,
    jobs: Option<usize>,
    families: &[String],
    scenarios: &[String],
    out: &std::path::Path,
) -> Result<(), String> {
    use host_sim::bench;
    let controllers = if controllers.is_empty() {
        Algorithm::ALL.to_vec()
    } else {
        controllers
    };
    let mut cases = if scenarios.is_empty() {
        bench::cases(suite, seeds)?
    } else {
        bench::scenario_cases(scenarios, seeds)?
    };
    if !families.is_empty() {
        cases.retain(|c| families.iter().any(|f| c.family.starts_with(f.as_str())));
        if cases.is_empty() {
            return Err(format!("no family starts with any of {families:?}"));
        }
    }
    let jobs = jobs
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
    let failed = out.join("failed");
    std::fs::create_dir_all(&failed).map_err(|e| format!("{}: {e}", failed.display()))?;
    let write =
        |p: PathBuf, s: &str| std::fs::write(&p, s).map_err(|e| format!("{}: {e}", p.display()));
    write(out.join("bench.md"), &table)?;
    let json = serde_json::json!({ "rows": rows, "runs": runs });
    write(
        out.join("bench.json"),
        &serde_json::to_string_pretty(&json).map_err(|e| e.to_string())?,
    )?;
    for (name, svg) in &figures {
        write(failed.join(name), svg)?;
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
    Ok(())
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let cmd = cli.cmd.unwrap_or(Cmd::Run {
        scenario: "case3".into(),
        seed: None,
        out: "out".into(),
        report: None,
        controller: None,
        html: false,
    });
    let result = match cmd {
        Cmd::Run {
            scenario,
            seed,
            out,
            report,
            controller,
            html,
        } => match run(&scenario, seed, &out, report.as_ref(), controller, html) {
            Ok(true) => Ok(()),
            Ok(false) => {
                eprintln!("host-sim: the run did not succeed");
                return ExitCode::from(1);
            }
            Err(e) => Err(e),
        },
        Cmd::Serve {
            scenario,
            map,
            robot,
            robot_identity,
            view,
            nogui: _,
            host,
            port,
            speed,
            duration,
            log_bytes,
            radio_port,
            external,
        } => (|| {
            let mobilesim = map.is_some() || !robot.is_empty();
            let sc = if mobilesim {
                host_sim::serve::mobilesim_scenario(map.as_deref(), &robot)?
            } else {
                Scenario::load(scenario.as_deref().unwrap_or("case3"))?
            };
            let seed = sc.seed;
            let mut sim = Sim::new(sc, seed)?;
            let mut external = external;
            if mobilesim {
                for (r, arg) in sim.robots.iter_mut().zip(&robot) {
                    r.pioneer.set_name(&arg.name);
                }
                external = sim.robots.iter().map(|r| r.id).collect();
            }
            let opts = host_sim::serve::ServeOptions {
                host,
                port,
                duration_s: duration,
                speed,
                log_bytes,
                radio_port,
                external,
                identity: if robot_identity {
                    host_sim::mobilesim::Identity::Robot
                } else {
                    host_sim::mobilesim::Identity::Simulator
                },
                view,
            };
            let listeners = host_sim::serve::bind(&sim, &opts)
                .map_err(|e| format!("{}:{port}: {e}", opts.host))?;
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
            let stats = host_sim::serve::run(&mut sim, listeners, &opts, |_| false);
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
                host_sim::serve::refusals_text(&stats.radio_refused)
            );
            if let Some(code) = stats.exit_code {
                // SIM_EXIT: the code the client asked for, as MobileSim exits.
                std::process::exit(code);
            }
            Ok(())
        })(),
        Cmd::Drive {
            scenario,
            id,
            tcp,
            serial,
            baud,
            udp,
            peer,
            duration,
            out,
            log_bytes,
            key_file,
        } => (|| {
            let sc = Scenario::load(&scenario)?;
            let endpoint = match (tcp, serial) {
                (Some(t), _) => host_sim::drive::Endpoint::Tcp(t),
                (None, Some(s)) => host_sim::drive::Endpoint::Serial(s, baud),
                (None, None) => host_sim::drive::Endpoint::Tcp("127.0.0.1:8101".into()),
            };
            let key = host_sim::drive::fleet_key(&endpoint, key_file.as_deref())?;
            if key_file.is_none() {
                println!("radio: the public simulation key ({endpoint} is loopback)");
            }
            let opts = host_sim::drive::DriveOptions {
                scenario: sc.clone(),
                id,
                endpoint,
                key,
                udp_listen: udp,
                peers: peer,
                duration_s: duration,
                log_bytes,
                verbose: true,
            };
            let rep = host_sim::drive::drive(&opts, || false)?;
            std::fs::create_dir_all(&out).map_err(|e| e.to_string())?;
            let base = out.join(format!("{}-robot{id}", sc.name));
            let json = serde_json::to_string_pretty(&rep).map_err(|e| e.to_string())?;
            std::fs::write(base.with_extension("json"), json).map_err(|e| e.to_string())?;
            std::fs::write(
                out.join(format!("{}-robot{id}-trace.csv", sc.name)),
                host_sim::drive::trace_csv(&rep),
            )
            .map_err(|e| e.to_string())?;
            let r = &rep.robots[0];
            let refused: Vec<String> = rep
                .radio_refused
                .iter()
                .map(|(cause, n)| format!("{cause} {n}"))
                .collect();
            println!(
                "robot {id}: {} in {:.1} s, goal {:?}, final {:?} (by odometry); {} bad packet(s) on the line; radio in/refused/out {:?}{}",
                if rep.success {
                    "arrived"
                } else {
                    "did not arrive"
                },
                rep.duration_s,
                r.agreed_goal,
                r.final_pos,
                rep.bad_packets,
                rep.radio_frames,
                if refused.is_empty() {
                    String::new()
                } else {
                    format!(" (refused or dropped: {})", refused.join(", "))
                }
            );
            if rep.success {
                Ok(())
            } else {
                Err("the robot did not arrive".into())
            }
        })(),
        Cmd::Bench {
            suite,
            controller,
            seeds,
            jobs,
            family,
            scenario,
            out,
        } => bench(suite, controller, seeds, jobs, &family, &scenario, &out),
        Cmd::Load {
            clients,
            duration,
            seed,
            out,
        } => (|| {
            if clients == 0 || !(duration > 0.0 && duration <= 3600.0) {
                return Err(format!(
                    "--clients must be at least 1 and --duration in (0, 3600] s (got {clients} and {duration})"
                ));
            }
            let rep = host_sim::load::run(&host_sim::load::LoadOptions {
                clients,
                duration_s: duration,
                seed,
            })?;
            std::fs::create_dir_all(&out).map_err(|e| format!("{}: {e}", out.display()))?;
            let md = host_sim::load::markdown(&rep);
            let json = serde_json::to_string_pretty(&rep).map_err(|e| e.to_string())?;
            std::fs::write(out.join("load.json"), json).map_err(|e| e.to_string())?;
            std::fs::write(out.join("load.md"), &md).map_err(|e| e.to_string())?;
            print!("{md}");
            Ok(())
        })(),
        Cmd::List => {
            for (name, text) in scenario::BUILTIN {
                let desc = Scenario::from_toml(text)
                    .map(|s| s.description)
                    .unwrap_or_default();
                println!("{name:<14} {desc}");
            }
            Ok(())
        }
        Cmd::Gen {
            kind: GenKind::Circle { n, radius },
        } => {
            // Room for everyone: circumference ≥ 1.2 m per robot.
            let r = radius.unwrap_or((n as f64 * 1.2 / std::f64::consts::TAU).max(3.0));
            let sc = scenario::circle_swap(n, r, 60.0 + 2.0 * r / 0.4 * 1.5);
            toml::to_string(&sc)
                .map(|t| print!("{t}"))
                .map_err(|e| e.to_string())
        }
        Cmd::Gen {
            kind:
                GenKind::Room {
                    n,
                    boxes,
                    size,
                    seed,
                },
        } => scenario::random_room(n, boxes, size, seed).and_then(|sc| {
            toml::to_string(&sc)
                .map(|t| print!("{t}"))
                .map_err(|e| e.to_string())
        }),
        Cmd::Aria {
            cmd: AriaCmd::Decode { from, hex },
        } => {
            let text = if hex.is_empty() {
                let mut s = String::new();
                std::io::stdin()
                    .read_to_string(&mut s)
                    .map(|_| s)
                    .map_err(|e| e.to_string())
            } else {
                Ok(hex.join(" "))
            };
            text.and_then(|t| aria::parse_hex(&aria::select_log(&t, from)))
                .map(|b| print!("{}", aria::decode(&b, from)))
        }
        Cmd::Aria {
            cmd: AriaCmd::Encode { command },
        } => aria::encode(&command.join(" ")).map(|b| println!("{}", aria::hex(&b))),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("host-sim: {e}");
            ExitCode::from(2)
        }
    }
}
