//! `host-sim serve`: a real-time simulation in which every robot listens on TCP the way
//! MobileSim does (127.0.0.1:8101, 8102, … for robots 1, 2, …) and behaves like a real
//! ARCOS robot to any client: handshake, CONFIG, SIPs every 100 ms, the watchdog, CLOSE.
//! Robots with no client run the firmware Node internally, so ARIA programs and our
//! controller share one world. When a client connects, its robot's session starts afresh
//! (the internal Node is set aside); when the client's socket drops, the controller ends
//! the session (motors off, the robot stops) and the robot waits for the next client.
//!
//! An ARIA program connects with `-rh 127.0.0.1 -rrtp 8101`.
//!
//! With a radio port, robot k's radio also listens on `radio_port + k − 1`: protocol frames
//! as a COBS byte stream (each frame COBS-encoded and ended by `0x00`, the framing of
//! `protocol::stream`), as a radio modem on a UART would carry them. Frames a client writes
//! go on the simulated air from its robot's position (range, loss and latency apply);
//! frames the air delivers to that robot are written to the client. The radio socket
//! bridges for a robot that an ARIA client drives; an internal Node keeps its own radio.

use std::cell::RefCell;
use std::io::{ErrorKind, Read, Write};
use std::net::{TcpListener, TcpStream};
use std::rc::Rc;
use std::time::{Duration as WallDuration, Instant as WallInstant};

use firmware::time::Instant;
use protocol::Phase;
use protocol::stream::{MAX_STREAM_FRAME_LEN, StreamDecoder, encode_stream};

use crate::mobilesim::Identity;
use crate::sim::{Brain, Sim};

/// Refusals by cause as text (`bad_tag 3, replayed 12`; `none`).
pub fn refusals_text(by_cause: &[u64; protocol::Error::KINDS]) -> String {
    let by_name = crate::report::named_counts(&protocol::Error::NAMES, by_cause);
    crate::report::counts_text(by_name, "none")
}

/// Reads of one socket per simulation step.
const READS_PER_STEP: usize = 16;
/// Client bytes queued for a robot's controller at most: a client that writes faster than
/// the controller reads (512 bytes a 10 ms step) loses the excess, as a serial line's
/// receive buffer overflows, instead of growing the server's memory.
const MAX_QUEUED_BYTES: usize = 64 * 1024;
/// Client radio frames queued for the air at most (the excess is dropped).
const MAX_QUEUED_FRAMES: usize = 64;

/// Bytes between a TCP client and its robot's simulated controller.
#[derive(Debug, Default)]
struct Pipe {
    /// From the client, for the controller.
    to_robot: Vec<u8>,
    /// From the controller, for the client.
    to_client: Vec<u8>,
}

/// Frames between a radio client and the simulated air.
#[derive(Debug, Default)]
struct RadioPipe {
    /// Decoded frames from the client, to broadcast.
    to_air: std::collections::VecDeque<Vec<u8>>,
    /// COBS stream bytes for the client.
    to_client: Vec<u8>,
    /// Frames from the client onto the air.
    frames_in: u64,
    /// Frames from the air for the client.
    frames_out: u64,
    /// Frames from the client dropped with the queue full.
    frames_dropped: u64,
}

/// A robot driven from outside: the Brain slot passes bytes to and from sockets.
struct External {
    pipe: Rc<RefCell<Pipe>>,
    radio: Rc<RefCell<RadioPipe>>,
}

impl Brain for External {
    fn handle_radio(&mut self, _now: Instant, frame: &[u8]) {
        let mut r = self.radio.borrow_mut();
        let mut enc = [0u8; MAX_STREAM_FRAME_LEN];
        if let Ok(n) = encode_stream(frame, &mut enc) {
            r.to_client.extend_from_slice(&enc[..n]);
            r.frames_out += 1;
        }
    }
    fn poll_radio(
        &mut self,
        _now: Instant,
        out: &mut [u8],
    ) -> Result<Option<usize>, protocol::Error> {
        let mut r = self.radio.borrow_mut();
        let Some(f) = r.to_air.front() else {
            return Ok(None);
        };
        let dst = out
            .get_mut(..f.len())
            .ok_or(protocol::Error::BufferTooSmall)?;
        dst.copy_from_slice(f);
        let n = f.len();
        r.to_air.pop_front();
        Ok(Some(n))
    }
    fn handle_aria(&mut self, _now: Instant, bytes: &[u8]) {
        self.pipe.borrow_mut().to_client.extend_from_slice(bytes);
    }
    fn poll_aria(&mut self, _now: Instant, out: &mut [u8]) -> usize {
        let mut p = self.pipe.borrow_mut();
        let n = p.to_robot.len().min(out.len());
        out[..n].copy_from_slice(&p.to_robot[..n]);
        p.to_robot.drain(..n);
        n
    }
    fn phase(&self) -> Phase {
        Phase::Driving
    }
    fn poll_at(&self) -> Instant {
        Instant::ZERO
    }
}

/// A robot whose client left: it says nothing until the next client.
struct Idle;

impl Brain for Idle {
    fn handle_aria(&mut self, _now: Instant, _bytes: &[u8]) {}
    fn poll_aria(&mut self, _now: Instant, _out: &mut [u8]) -> usize {
        0
    }
    fn phase(&self) -> Phase {
        Phase::Stopped
    }
    fn poll_at(&self) -> Instant {
        Instant::from_millis(u64::MAX)
    }
}

/// Options of `serve`.
#[derive(Debug, Clone)]
pub struct ServeOptions {
    /// Address to listen on.
    pub host: String,
    /// Port of robot 1; robot k listens on `port + k − 1`.
    pub port: u16,
    /// Stop after this much simulated time (None: run until killed).
    pub duration_s: Option<f64>,
    /// Simulated seconds per wall second (1 = real time).
    pub speed: f64,
    /// Record every client's bytes both ways in `FILE.<robot id>` (`aria decode` reads it).
    pub log_bytes: Option<std::path::PathBuf>,
    /// Port of robot 1's radio (robot k on `radio_port + k − 1`; 0 = any free ports);
    /// None: no radio sockets.
    pub radio_port: Option<u16>,
    /// Robots (by id) that only ever run from outside: no internal firmware before their
    /// first client, so a late-booting external robot (a board in QEMU) does not find its
    /// own internal stand-in already agreed with the others under its id.
    pub external: Vec<u8>,
    /// How the robots introduce themselves: as MobileSim (ARIA then uses the simulated
    /// laser and the simulator commands), or as real robots.
    pub identity: Identity,
    /// Serve the browser view on this address (`HOST:PORT`; port 0: any free port).
    pub view: Option<String>,
}

impl Default for ServeOptions {
    /// MobileSim's ports on loopback, real time, until stopped, no radio, no byte log.
    fn default() -> Self {
        ServeOptions {
            host: "127.0.0.1".into(),
            port: 8101,
            duration_s: None,
            speed: 1.0,
            log_bytes: None,
            radio_port: None,
            external: Vec::new(),
            identity: Identity::Simulator,
            view: None,
        }
    }
}

/// The bound sockets: one ARIA listener per robot, and one radio listener per robot when
/// the options ask for a radio.
#[derive(Debug)]
pub struct Listeners {
    /// ARIA (robot k at index k − 1, in scenario order).
    pub aria: Vec<TcpListener>,
    /// Radio, same order; empty without a radio port.
    pub radio: Vec<TcpListener>,
    /// The browser view, when the options ask for one.
    pub view: Option<crate::view::View>,
}

impl Listeners {
    /// The ports actually bound: ARIA, then radio (useful after binding port 0).
    pub fn ports(&self) -> (Vec<u16>, Vec<u16>) {
        let of = |v: &[TcpListener]| {
            v.iter()
                .filter_map(|l| l.local_addr().ok().map(|a| a.port()))
                .collect()
        };
        (of(&self.aria), of(&self.radio))
    }
}

struct Slot {
    listener: TcpListener,
    client: Option<TcpStream>,
    pipe: Rc<RefCell<Pipe>>,
    log: Option<std::fs::File>,
    radio_listener: Option<TcpListener>,
    radio_client: Option<TcpStream>,
    radio: Rc<RefCell<RadioPipe>>,
    radio_decoder: Box<StreamDecoder>,
}

/// What happened during a serve run (for tests and the final summary).
#[derive(Debug, Clone, Default)]
pub struct ServeStats {
    /// Clients accepted, per robot.
    pub clients: Vec<u32>,
    /// Bytes from clients, per robot.
    pub bytes_in: Vec<u64>,
    /// Extra clients refused while one was connected.
    pub refused: u32,
    /// Radio frames from radio clients onto the air, per robot.
    pub radio_in: Vec<u64>,
    /// Radio frames from the air to radio clients, per robot.
    pub radio_out: Vec<u64>,
    /// Radio stream errors (bad COBS, oversized) from clients, per robot.
    pub radio_bad: Vec<u64>,
    /// Client bytes dropped with the robot's queue full, per robot.
    pub bytes_dropped: Vec<u64>,
    /// Client radio frames dropped with the air's queue full, per robot.
    pub radio_dropped: Vec<u64>,
    /// Radio frames the robots' firmware refused, by cause ([`protocol::Error::index`]),
    /// summed over every robot and every Node a client set aside.
    pub radio_refused: [u64; protocol::Error::KINDS],
    /// The most bytes queued for any robot's controller at the end of a step.
    pub max_queued_bytes: usize,
    /// The exit code a client asked for with SIM_EXIT, if one did.
    pub exit_code: Option<i32>,
    /// SIM_MESSAGE texts from clients, by robot id, in order (also logged).
    pub messages: Vec<(u8, String)>,
}

impl ServeStats {
    /// Add a brain's refusals (before it is set aside, or at the end).
    fn count_refusals(&mut self, brain: &dyn Brain) {
        for (sum, n) in self.radio_refused.iter_mut().zip(brain.radio_refused()) {
            *sum += u64::from(n);
        }
    }
}

fn bind_ports(sim: &Sim, host: &str, base: u16) -> std::io::Result<Vec<TcpListener>> {
    (0..sim.robots.len())
        .map(|k| {
            let port = if base == 0 { 0 } else { base + k as u16 };
            let l = TcpListener::bind((host, port))?;
            l.set_nonblocking(true)?;
            Ok(l)
        })
        .collect()
}

/// Bind every robot's ports; the listeners tell their actual ports (useful with port 0).
pub fn bind(sim: &Sim, opts: &ServeOptions) -> std::io::Result<Listeners> {
    Ok(Listeners {
        aria: bind_ports(sim, &opts.host, opts.port)?,
        radio: match opts.radio_port {
            Some(p) => bind_ports(sim, &opts.host, p)?,
            None => Vec::new(),
        },
        view: match &opts.view {
            Some(addr) => Some(crate::view::View::bind(addr).map_err(std::io::Error::other)?),
            None => None,
        },
    })
}

/// Run the served simulation on already-bound listeners until the duration is up (or
/// `stop` returns true).
pub fn run(
    sim: &mut Sim,
    listeners: Listeners,
    opts: &ServeOptions,
    mut stop: impl FnMut(&Sim) -> bool,
) -> ServeStats {
    let n = sim.robots.len();
    let mut radio_listeners = listeners.radio.into_iter();
    let view = listeners.view;
    if let Some(v) = &view {
        v.set_world(&crate::view::world_json(sim));
    }
    let mut slots: Vec<Slot> = listeners
        .aria
        .into_iter()
        .enumerate()
        .map(|(k, listener)| Slot {
            listener,
            client: None,
            pipe: Rc::new(RefCell::new(Pipe::default())),
            log: opts.log_bytes.as_ref().and_then(|p| {
                let mut name = p.as_os_str().to_owned();
                name.push(format!(".{}", sim.robots[k].id));
                std::fs::File::create(name).ok()
            }),
            radio_listener: radio_listeners.next(),
            radio_client: None,
            radio: Rc::new(RefCell::new(RadioPipe::default())),
            radio_decoder: Box::new(StreamDecoder::new()),
        })
        .collect();
    let mut stats = ServeStats {
        clients: vec![0; n],
        bytes_in: vec![0; n],
        refused: 0,
        radio_in: vec![0; n],
        radio_out: vec![0; n],
        radio_bad: vec![0; n],
        bytes_dropped: vec![0; n],
        radio_dropped: vec![0; n],
        radio_refused: [0; protocol::Error::KINDS],
        max_queued_bytes: 0,
        exit_code: None,
        messages: Vec::new(),
    };
    for r in &mut sim.robots {
        r.pioneer.set_identity(opts.identity);
    }
    sim.wall_speed = opts.speed;
    // When a client asked to exit: MobileSim goes 1.5 s later (its last words sent).
    let mut exit_at: Option<WallInstant> = None;
    let idle: Vec<usize> = (0..n)
        .filter(|&k| opts.external.contains(&sim.robots[k].id))
        .collect();
    for k in idle {
        sim.replace_brain(k, Box::new(Idle));
    }
    let start = WallInstant::now();
    let mut buf = [0u8; 4096];
    loop {
        if opts
            .duration_s
            .is_some_and(|d| sim.now_ms as f64 >= d * 1000.0)
            || stop(sim)
            || exit_at.is_some_and(|t| WallInstant::now() >= t)
        {
            stats.exit_code = sim.exit_code;
            for k in 0..n {
                stats.count_refusals(&sim.brains[k]);
            }
            return stats;
        }
        for (k, slot) in slots.iter_mut().enumerate() {
            // New clients: one per robot, as MobileSim.
            while let Ok((stream, _)) = slot.listener.accept() {
                if slot.client.is_some() {
                    stats.refused += 1;
                    drop(stream);
                    continue;
                }
                let _ = stream.set_nonblocking(true);
                let _ = stream.set_nodelay(true);
                slot.client = Some(stream);
                *slot.pipe.borrow_mut() = Pipe::default();
                stats.clients[k] += 1;
                // A fresh session, with the robot at rest (the internal firmware may
                // have left it driving).
                sim.robots[k].pioneer.disconnect();
                sim.robots[k].pioneer.halt();
                stats.count_refusals(&sim.brains[k]);
                sim.replace_brain(
                    k,
                    Box::new(External {
                        pipe: slot.pipe.clone(),
                        radio: slot.radio.clone(),
                    }),
                );
            }
            serve_radio(slot, &mut buf, &mut stats.radio_bad[k], &mut stats.refused);
            // Client bytes in; a closed or broken socket ends the session.
            let gone = slot.client.as_mut().is_some_and(|c| {
                drain(c, &mut buf, |bytes| {
                    stats.bytes_in[k] += bytes.len() as u64;
                    if let Some(f) = slot.log.as_mut() {
                        let _ = writeln!(f, "C: {}", crate::aria::hex(bytes));
                    }
                    let mut p = slot.pipe.borrow_mut();
                    let room = MAX_QUEUED_BYTES.saturating_sub(p.to_robot.len());
                    let kept = bytes.len().min(room);
                    p.to_robot.extend_from_slice(&bytes[..kept]);
                    stats.bytes_dropped[k] += (bytes.len() - kept) as u64;
                })
            });
            if gone {
                slot.client = None;
                sim.robots[k].pioneer.disconnect();
                sim.replace_brain(k, Box::new(Idle));
            }
        }
        sim.step();
        if let Some(v) = &view
            && sim.now_ms.is_multiple_of(crate::sim::SAMPLE_MS)
            && v.watched()
        {
            v.publish(&crate::view::frame_json(sim));
        }
        for (id, text) in sim.messages.drain(..) {
            eprintln!("host-sim: robot {id}: {text}");
            stats.messages.push((id, text));
        }
        if let Some(code) = sim.exit_code
            && exit_at.is_none()
        {
            eprintln!("host-sim: a client asked to exit with code {code}; exiting in 1.5 s");
            exit_at = Some(WallInstant::now() + WallDuration::from_millis(1500));
        }
        for (k, slot) in slots.iter_mut().enumerate() {
            let mut r = slot.radio.borrow_mut();
            stats.radio_in[k] = r.frames_in;
            stats.radio_out[k] = r.frames_out;
            stats.radio_dropped[k] = r.frames_dropped;
            stats.max_queued_bytes = stats
                .max_queued_bytes
                .max(slot.pipe.borrow().to_robot.len());
            // Frames for a robot with no radio client are lost, as off the air.
            let out = std::mem::take(&mut r.to_client);
            if let Some(c) = slot.radio_client.as_mut()
                && !out.is_empty()
            {
                let _ = c.write(&out);
            }
        }
        for slot in &mut slots {
            let out = std::mem::take(&mut slot.pipe.borrow_mut().to_client);
            if let Some(c) = slot.client.as_mut()
                && !out.is_empty()
            {
                if let Some(f) = slot.log.as_mut() {
                    let _ = writeln!(f, "S: {}", crate::aria::hex(&out));
                }
                // A client too slow to read loses bytes, as a serial line would.
                let _ = c.write(&out);
            }
        }
        // Keep pace with the wall clock.
        let due = WallDuration::from_secs_f64(sim.now_ms as f64 / 1000.0 / opts.speed.max(1e-3));
        let elapsed = start.elapsed();
        if due > elapsed {
            std::thread::sleep(due - elapsed);
        }
    }
}

/// Accept a radio client, read its bytes and decode its frames for the air.
fn serve_radio(slot: &mut Slot, buf: &mut [u8], bad: &mut u64, refused: &mut u32) {
    if let Some(l) = &slot.radio_listener {
        while let Ok((stream, _)) = l.accept() {
            if slot.radio_client.is_some() {
                *refused += 1;
                continue;
            }
            let _ = stream.set_nonblocking(true);
            let _ = stream.set_nodelay(true);
            slot.radio_client = Some(stream);
            *slot.radio_decoder = StreamDecoder::new();
        }
    }
    let Some(c) = slot.radio_client.as_mut() else {
        return;
    };
    let (radio, decoder) = (&slot.radio, &mut slot.radio_decoder);
    let gone = drain(c, buf, |input| {
        let mut r = radio.borrow_mut();
        decoder.feed_each(input, |f| match f {
            // A frame longer than any the protocol seals is garbage, not for the air.
            Ok(frame) if frame.len() > protocol::MAX_FRAME_LEN => *bad += 1,
            Ok(_) if r.to_air.len() >= MAX_QUEUED_FRAMES => r.frames_dropped += 1,
            Ok(frame) => {
                r.to_air.push_back(frame.to_vec());
                r.frames_in += 1;
            }
            Err(_) => *bad += 1,
        });
    });
    if gone {
        slot.radio_client = None;
    }
    // Only an externally driven robot puts client frames on the air (its internal Node
    // has a radio of its own).
    if gone || slot.client.is_none() {
        slot.radio.borrow_mut().to_air.clear();
    }
}

/// Read what a non-blocking socket has now (at most [`READS_PER_STEP`] reads, so a client
/// that never stops writing cannot hold the loop), passing each chunk to `take`; return
/// true when the peer closed it or it broke.
fn drain(c: &mut TcpStream, buf: &mut [u8], mut take: impl FnMut(&[u8])) -> bool {
    for _ in 0..READS_PER_STEP {
        match c.read(buf) {
            Ok(0) => return true,
            Ok(m) => take(&buf[..m]),
            Err(e) if e.kind() == ErrorKind::WouldBlock => return false,
            Err(e) if e.kind() == ErrorKind::Interrupted => continue,
            Err(_) => return true,
        }
    }
    false
}

/// A robot asked for on MobileSim's command line: `-r MODEL[:NAME]`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RobotArg {
    /// The model.
    pub model: crate::scenario::ModelName,
    /// Its name (CONFIG's name field); the model's when not given.
    pub name: String,
}

impl std::str::FromStr for RobotArg {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        use crate::scenario::ModelName;
        let (model, name) = s.split_once(':').unwrap_or((s, ""));
        let all = [
            ModelName::P3dxSh,
            ModelName::P3atSh,
            ModelName::P3dx,
            ModelName::P3at,
        ];
        let model = all.into_iter().find(|m| m.name() == model).ok_or_else(|| {
            let names: Vec<&str> = all.iter().map(|m| m.name()).collect();
            format!(
                "unknown robot model {model:?} (expected MODEL[:NAME], MODEL one of: {})",
                names.join(", ")
            )
        })?;
        Ok(RobotArg {
            model,
            name: if name.is_empty() {
                model.name().to_string()
            } else {
                name.to_string()
            },
        })
    }
}

/// MobileSim's world: the map's walls and points (none without a map), and one robot per
/// `-r` (one `p3dx-sh` without any), in command-line order, robot k (from 0) at the map's
/// `RobotHome` (else `Dock`, else the origin) moved 1 m × k toward −y. No robot has a
/// mission: each stands until a client drives it (serve them all as external).
pub fn mobilesim_scenario(
    map: Option<&std::path::Path>,
    robots: &[RobotArg],
) -> Result<crate::scenario::Scenario, String> {
    use crate::scenario::ModelName;
    let default = [RobotArg {
        model: ModelName::P3dxSh,
        name: ModelName::P3dxSh.name().into(),
    }];
    let robots = if robots.is_empty() { &default } else { robots };
    if robots.len() > 255 {
        return Err(format!("{} robots: at most 255", robots.len()));
    }
    let (map_text, home) = match map {
        Some(p) => {
            let m = crate::map::Map::load(p).map_err(|e| e.to_string())?;
            (Some(p.display().to_string()), m.home)
        }
        None => (None, None),
    };
    let home = home.unwrap_or([0.0, 0.0, 0.0]);
    // As a scenario file, so every check a file gets applies (robots on the map, apart).
    let mut toml = String::from("name = \"mobilesim\"\ntime_limit_s = 1e9\n");
    if let Some(m) = &map_text {
        toml.push_str(&format!("map = {}\n", toml_string(m)));
    }
    for (k, r) in robots.iter().enumerate() {
        let (x, y) = (home[0], home[1] - k as f64);
        toml.push_str(&format!(
            "[[robots]]\nid = {}\nmodel = \"{}\"\nstart = [{x:?}, {y:?}, {:?}]\ngoal = [{x:?}, {y:?}]\n",
            k + 1,
            r.model.name(),
            home[2]
        ));
    }
    crate::scenario::Scenario::from_toml_named(&toml, "(command line)")
        .map_err(|e| format!("the robots on the map: {}", e.message))
}

/// A TOML basic string of `s`.
fn toml_string(s: &str) -> String {
    toml::Value::String(s.to_string()).to_string()
}
