//! `host-sim drive`: one robot's firmware Node on the desktop, against a real Pioneer on a
//! serial port or any ARCOS TCP endpoint (MobileSim, or our `serve`), with neighbour
//! messages over UDP (protocol datagram frames) so several laptops, each driving its own
//! robot, form the fleet. Prints the robot's phase, pose and goal as it goes, and writes
//! a JSON report and a CSV trace.

use std::collections::BTreeMap;
use std::io::{ErrorKind, Read, Write};
use std::net::{TcpStream, ToSocketAddrs, UdpSocket};
use std::path::{Path, PathBuf};
use std::time::{Duration as WallDuration, Instant as WallInstant};

use firmware::math::{Fx, Real};
use firmware::node::{Node, NodeConfig};
use firmware::time::Instant;
use protocol::{Key, Phase};
use serde::Serialize;

use crate::aria::hex;
use crate::report::RobotReport;
use crate::scenario::{Algorithm, Scenario};
use crate::sim::{SIM_KEY, node_configs};

/// Where the Pioneer is.
#[derive(Debug, Clone)]
pub enum Endpoint {
    /// An ARCOS TCP endpoint, `host:port`.
    Tcp(String),
    /// A serial port and its baud rate.
    Serial(String, u32),
}

impl Endpoint {
    /// True for a robot that may be real: a serial port, or a TCP endpoint that is not
    /// (or does not resolve to) loopback only.
    pub fn may_be_real(&self) -> bool {
        match self {
            Endpoint::Serial(..) => true,
            Endpoint::Tcp(addr) => match addr.to_socket_addrs() {
                Ok(mut all) => !all.all(|a| a.ip().is_loopback()),
                Err(_) => true,
            },
        }
    }
}

impl std::fmt::Display for Endpoint {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Endpoint::Tcp(a) => write!(f, "TCP {a}"),
            Endpoint::Serial(p, b) => write!(f, "serial port {p} at {b} baud"),
        }
    }
}

/// The radio key for driving `endpoint`: the key file's, or the public simulation key
/// ([`SIM_KEY`]) when there is no key file and the robot is on loopback (a simulator).
///
/// # Errors
///
/// A key file that cannot be read or holds no key (or the public test key); no key file
/// for a robot that may be real ([`Endpoint::may_be_real`]): the public key would let
/// anyone on the radio steer it.
pub fn fleet_key(endpoint: &Endpoint, key_file: Option<&Path>) -> Result<Key, String> {
    match key_file {
        Some(path) => {
            let bytes = std::fs::read(path).map_err(|e| format!("{}: {e}", path.display()))?;
            Key::from_file(&bytes).map_err(|e| format!("{}: {e}", path.display()))
        }
        None if endpoint.may_be_real() => Err(format!(
            "refusing to drive {endpoint} with the public simulation key, which \
             authenticates nothing: pass --key-file FILE with the fleet's key (the file the \
             robots were built with, PIONEER_FLEET_KEY_FILE)"
        )),
        None => Ok(SIM_KEY),
    }
}

/// Options of `drive`.
#[derive(Debug, Clone)]
pub struct DriveOptions {
    /// The scenario the robot belongs to (its start pose, goal or formation).
    pub scenario: Scenario,
    /// Which robot of the scenario this is.
    pub id: u8,
    /// The Pioneer.
    pub endpoint: Endpoint,
    /// The fleet's radio key ([`fleet_key`] chooses it).
    pub key: Key,
    /// UDP address to receive neighbour frames on.
    pub udp_listen: Option<String>,
    /// UDP addresses to send our frames to.
    pub peers: Vec<String>,
    /// Give up after this many seconds.
    pub duration_s: f64,
    /// Record every byte both ways here (`aria decode` reads it back).
    pub log_bytes: Option<PathBuf>,
    /// Print progress lines.
    pub verbose: bool,
}

/// The outcome of a drive: the same shape as `run`'s report, one robot, with what a real
/// robot cannot tell (contacts, clearances, the true pose) left null.
#[derive(Debug, Clone, Serialize)]
pub struct DriveReport {
    /// Scenario name.
    pub scenario: String,
    /// No seed: this was the real world (or a server's).
    pub seed: Option<u64>,
    /// Arrived (by its own odometry) before the time ran out.
    pub success: bool,
    /// Wall time driven, s.
    pub duration_s: f64,
    /// Time to the goal, s.
    pub makespan_s: Option<f64>,
    /// Unknown on a real robot.
    pub collisions: Option<u32>,
    /// Unknown on a real robot.
    pub min_robot_clearance_m: Option<f64>,
    /// Unknown on a real robot.
    pub min_obstacle_clearance_m: Option<f64>,
    /// Wall time, s.
    pub sim_wall_s: f64,
    /// Real time.
    pub real_time_factor: f64,
    /// Radio frames in / refused / out.
    pub radio_frames: [u32; 3],
    /// Radio frames refused, by cause (`bad_tag`, `replayed`, `bad_integrity`, ...; only
    /// the causes seen), and frames from senders outside the mission (`unknown_sender`).
    pub radio_refused: BTreeMap<&'static str, u32>,
    /// Serial or TCP packets that failed their checksum or framing.
    pub bad_packets: u32,
    /// The robot (final pose and errors by its own odometry).
    pub robots: Vec<RobotReport>,
    /// Trace: t s, x m, y m, θ rad, phase.
    #[serde(skip)]
    pub trace: Vec<(f64, f64, f64, f64, Phase)>,
}

enum Port {
    Tcp(TcpStream),
    Serial(Box<dyn serialport::SerialPort>),
}

impl Port {
    fn open(e: &Endpoint) -> Result<Port, String> {
        match e {
            Endpoint::Tcp(addr) => {
                let s = TcpStream::connect(addr).map_err(|e| format!("{addr}: {e}"))?;
                s.set_nonblocking(true).map_err(|e| e.to_string())?;
                s.set_nodelay(true).map_err(|e| e.to_string())?;
                Ok(Port::Tcp(s))
            }
            Endpoint::Serial(path, baud) => serialport::new(path, *baud)
                .data_bits(serialport::DataBits::Eight)
                .parity(serialport::Parity::None)
                .stop_bits(serialport::StopBits::One)
                .flow_control(serialport::FlowControl::None)
                .timeout(WallDuration::from_millis(1))
                .open()
                .map(Port::Serial)
                .map_err(|e| format!("{path}: {e}")),
        }
    }

    /// Read what is there; Ok(None) when the other end closed.
    fn read_some(&mut self, buf: &mut [u8]) -> Result<Option<usize>, String> {
        let r = match self {
            Port::Tcp(s) => s.read(buf),
            Port::Serial(s) => s.read(buf),
        };
        match r {
            Ok(0) if matches!(self, Port::Tcp(_)) => Ok(None),
            Ok(n) => Ok(Some(n)),
            Err(e)
                if matches!(
                    e.kind(),
                    ErrorKind::WouldBlock | ErrorKind::TimedOut | ErrorKind::Interrupted
                ) =>
            {
                Ok(Some(0))
            }
            Err(e) => Err(e.to_string()),
        }
    }

    /// Set the serial port's rate to a HOSTBAUD code (TCP ignores it).
    fn set_baud_code(&mut self, code: u8) -> Result<(), String> {
        if let Port::Serial(s) = self {
            s.set_baud_rate(baud_of(code)).map_err(|e| e.to_string())?;
        }
        Ok(())
    }

    fn write_all(&mut self, bytes: &[u8]) -> Result<(), String> {
        let r = match self {
            Port::Tcp(s) => write_nb(s, bytes),
            Port::Serial(s) => s.write_all(bytes),
        };
        r.map_err(|e| e.to_string())
    }
}

/// HOSTBAUD codes (aria-protocol.md §1).
const BAUDS: [u32; 5] = [9600, 19200, 38400, 57600, 115200];

fn baud_of(code: u8) -> u32 {
    BAUDS.get(usize::from(code)).copied().unwrap_or(9600)
}

/// Write everything to a non-blocking socket, waiting briefly when it is full.
fn write_nb(s: &mut TcpStream, mut bytes: &[u8]) -> std::io::Result<()> {
    while !bytes.is_empty() {
        match s.write(bytes) {
            Ok(n) => bytes = &bytes[n..],
            Err(e) if e.kind() == ErrorKind::WouldBlock => {
                std::thread::sleep(WallDuration::from_millis(1))
            }
            Err(e) => return Err(e),
        }
    }
    Ok(())
}

/// The refusals by cause that happened, and the frames from unknown senders.
fn refused_by_cause(s: &firmware::node::NodeStats) -> BTreeMap<&'static str, u32> {
    let mut by = crate::report::named_counts(&protocol::Error::NAMES, &s.refused_by_cause);
    if s.frames_ignored > 0 {
        by.insert("unknown_sender", s.frames_ignored);
    }
    by
}

/// The configuration of robot `id` of a scenario: the simulation's ([`node_configs`]),
/// with the scenario's model as the fallback until SYNC2 names the real one, and a boot
/// epoch that grows across runs (the simulation key; `drive` sets the key it was given).
pub fn node_config(s: &Scenario, id: u8) -> Result<NodeConfig, String> {
    if s.controller.algorithm == Algorithm::Orca {
        return Err(format!(
            "{}: the orca controller is a host-sim baseline on true states, not firmware: \
             drive takes paper or nav",
            s.name
        ));
    }
    let (r, cfg) = s
        .robots
        .iter()
        .zip(node_configs(s))
        .find(|(r, _)| r.id == id)
        .ok_or(format!("no robot {id} in {}", s.name))?;
    let mut cfg = cfg;
    cfg.link.fallback_model = r.model.model();
    // The epoch must grow across runs so peers do not take us for a replay.
    cfg.epoch = (std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs())
        % 65_536) as u16;
    Ok(cfg)
}

/// Drive until arrived (and held for a second), the time is up, or `stop` says so.
pub fn drive(opts: &DriveOptions, stop: impl FnMut() -> bool) -> Result<DriveReport, String> {
    let mut cfg = node_config(&opts.scenario, opts.id)?;
    cfg.key = opts.key.clone();
    if let Endpoint::Serial(_, baud) = &opts.endpoint {
        // Switch to 38400 after CONFIG, as ARIA does with a P3 (SwitchToBaudRate).
        cfg.link.baud = BAUDS.iter().position(|b| b == baud).map(|c| (c as u8, 2));
    }
    // The arithmetic the scenario asks for: the M0's Q16.16, or f32.
    if opts.scenario.controller.fixed_point {
        drive_node(Node::<Fx>::new(cfg), opts, stop)
    } else {
        drive_node(Node::<f32>::new(cfg), opts, stop)
    }
}

/// [`drive`] with its Node built.
fn drive_node<R: Real>(
    mut node: Node<R>,
    opts: &DriveOptions,
    mut stop: impl FnMut() -> bool,
) -> Result<DriveReport, String> {
    let mut port = Port::open(&opts.endpoint)?;
    let udp = match &opts.udp_listen {
        Some(a) => {
            let u = UdpSocket::bind(a).map_err(|e| format!("{a}: {e}"))?;
            u.set_nonblocking(true).map_err(|e| e.to_string())?;
            Some(u)
        }
        None if !opts.peers.is_empty() => {
            let u = UdpSocket::bind("0.0.0.0:0").map_err(|e| e.to_string())?;
            u.set_nonblocking(true).map_err(|e| e.to_string())?;
            Some(u)
        }
        None => None,
    };
    let mut log = match &opts.log_bytes {
        Some(p) => Some(std::fs::File::create(p).map_err(|e| format!("{}: {e}", p.display()))?),
        None => None,
    };
    let t0 = WallInstant::now();
    let mut buf = [0u8; 4096];
    let mut phase = None;
    let mut arrived_since: Option<f64> = None;
    let mut trace = Vec::new();
    let mut next_sample = 0.0;
    let mut closed = false;
    loop {
        let t = t0.elapsed().as_secs_f64();
        let now = Instant::from_millis((t * 1000.0) as u64);
        // Pioneer → firmware.
        loop {
            match port.read_some(&mut buf)? {
                None => {
                    closed = true;
                    break;
                }
                Some(0) => break,
                Some(n) => {
                    if let Some(f) = log.as_mut() {
                        let _ = writeln!(f, "S: {}", hex(&buf[..n]));
                    }
                    node.handle_aria(now, &buf[..n]);
                }
            }
        }
        // Radio in.
        if let Some(u) = &udp {
            while let Ok(n) = u.recv(&mut buf) {
                node.handle_radio(now, &buf[..n]);
            }
        }
        // Firmware → Pioneer, firmware → radio.
        let n = node.poll_aria(now, &mut buf);
        if n > 0 {
            if let Some(f) = log.as_mut() {
                let _ = writeln!(f, "C: {}", hex(&buf[..n]));
            }
            port.write_all(&buf[..n])?;
        }
        while let Some(e) = node.take_link_event() {
            if let firmware::link::Event::SetBaud(code) = e {
                if opts.verbose {
                    println!(
                        "{t:7.2} s  robot {}  serial port to {} baud",
                        opts.id,
                        baud_of(code)
                    );
                }
                port.set_baud_code(code)?;
            }
        }
        while let Some(n) = node
            .poll_radio(now, &mut buf)
            .map_err(|e| format!("radio: {e}"))?
        {
            if let Some(u) = &udp {
                for p in &opts.peers {
                    let _ = u.send_to(&buf[..n], p);
                }
            }
        }
        if phase != Some(node.phase()) {
            phase = Some(node.phase());
            if opts.verbose {
                let pose = node.pose().map_or("-".into(), |p| {
                    format!(
                        "({:.3}, {:.3}, {:.1}°)",
                        f64::from(p.x_mm) / 1000.0,
                        f64::from(p.y_mm) / 1000.0,
                        f64::from(p.th_mrad) / 1000.0 * 57.2958
                    )
                });
                let goal = node.goal().map_or("-".into(), |g| {
                    format!(
                        "({:.3}, {:.3})",
                        f64::from(g.x_mm) / 1000.0,
                        f64::from(g.y_mm) / 1000.0
                    )
                });
                println!(
                    "{t:7.2} s  robot {}  {:?}  pose {pose}  goal {goal}",
                    opts.id,
                    node.phase()
                );
            }
        }
        if t >= next_sample {
            next_sample += 0.1;
            if let Some(p) = node.pose() {
                trace.push((
                    t,
                    f64::from(p.x_mm) / 1000.0,
                    f64::from(p.y_mm) / 1000.0,
                    f64::from(p.th_mrad) / 1000.0,
                    node.phase(),
                ));
            }
        }
        if node.phase() == Phase::Arrived {
            let since = *arrived_since.get_or_insert(t);
            if t - since >= 1.0 {
                break;
            }
        } else {
            arrived_since = None;
        }
        if closed || t >= opts.duration_s || stop() {
            break;
        }
        std::thread::sleep(WallDuration::from_millis(2));
    }
    let reached = arrived_since.is_some();
    // Leave like ARIA: stop, motors off, CLOSE.
    if !closed {
        let t = t0.elapsed().as_secs_f64();
        node.shutdown(Instant::from_millis((t * 1000.0) as u64));
        let end = WallInstant::now() + WallDuration::from_millis(300);
        while WallInstant::now() < end {
            let now = Instant::from_millis((t0.elapsed().as_secs_f64() * 1000.0) as u64);
            let n = node.poll_aria(now, &mut buf);
            if n > 0 {
                if let Some(f) = log.as_mut() {
                    let _ = writeln!(f, "C: {}", hex(&buf[..n]));
                }
                let _ = port.write_all(&buf[..n]);
            }
            std::thread::sleep(WallDuration::from_millis(5));
        }
    }
    let goal = node
        .goal()
        .map(|g| [f64::from(g.x_mm) / 1000.0, f64::from(g.y_mm) / 1000.0]);
    let final_pos = node
        .pose()
        .map(|p| [f64::from(p.x_mm) / 1000.0, f64::from(p.y_mm) / 1000.0]);
    let err = match (goal, final_pos) {
        (Some(g), Some(p)) => (p[0] - g[0]).hypot(p[1] - g[1]),
        _ => f64::NAN,
    };
    let path: f64 = trace
        .windows(2)
        .map(|w| (w[1].1 - w[0].1).hypot(w[1].2 - w[0].2))
        .sum();
    let s = node.stats();
    let rx = node.link().stats();
    let duration_s = t0.elapsed().as_secs_f64();
    Ok(DriveReport {
        scenario: opts.scenario.name.clone(),
        seed: None,
        success: reached,
        duration_s,
        makespan_s: arrived_since,
        collisions: None,
        min_robot_clearance_m: None,
        min_obstacle_clearance_m: None,
        sim_wall_s: duration_s,
        real_time_factor: 1.0,
        radio_frames: [s.frames_in, s.frames_refused, s.frames_out],
        radio_refused: refused_by_cause(&s),
        bad_packets: rx.rx.bad_frames.wrapping_add(rx.malformed),
        robots: vec![RobotReport {
            id: opts.id,
            model: node.link().robot().model.subtype.to_string(),
            reached,
            goal: goal.unwrap_or([f64::NAN; 2]),
            agreed_goal: goal,
            final_pos: final_pos.unwrap_or([f64::NAN; 2]),
            final_error_m: err,
            path_length_m: path,
            time_to_goal_s: arrived_since,
            contacts: 0,
            phase: format!("{:?}", node.phase()),
            // (A real robot's true pose is not known here.)
            false_arrival: false,
            believed_final: final_pos,
            faults: crate::report::fault_counts(&s.faults_by_kind),
        }],
        trace,
    })
}

/// The trace as CSV.
pub fn trace_csv(r: &DriveReport) -> String {
    let mut s = String::from("t_s,x_m,y_m,th_rad,phase\n");
    for (t, x, y, th, p) in &r.trace {
        s.push_str(&format!("{t:.2},{x:.4},{y:.4},{th:.4},{p:?}\n"));
    }
    s
}

#[cfg(test)]
mod test {
    use super::*;

    /// `drive` configures a robot as the simulation does (the controller, every gain), with
    /// the scenario's model until SYNC2; it refuses the `orca` baseline, which is no
    /// firmware.
    #[test]
    fn drive_configures_a_robot_as_the_simulation_does() {
        let mut s = Scenario::load("case3").unwrap();
        s.controller.algorithm = Algorithm::Nav;
        s.controller.k_hand = 0.3;
        let cfg = node_config(&s, 3).unwrap();
        let sim = node_configs(&s).remove(2);
        assert_eq!(cfg.controller, firmware::node::Controller::Nav);
        assert_eq!(cfg.k_hand_milli, 300);
        assert_eq!(
            (cfg.id, cfg.start, cfg.goal, cfg.mission, cfg.k_v_milli),
            (sim.id, sim.start, sim.goal, sim.mission, sim.k_v_milli)
        );
        assert_eq!(cfg.link.fallback_model.subtype, s.robots[2].model.name());
        s.controller.algorithm = Algorithm::Orca;
        assert!(node_config(&s, 3).unwrap_err().contains("not firmware"));
        s.controller.algorithm = Algorithm::Paper;
        assert!(node_config(&s, 9).unwrap_err().contains("no robot 9"));
    }
}
