//! `host-sim load`: `serve` under hostile load, bounded and self-stopping. Many loopback
//! clients connect to the robots' ARIA ports, run the handshake (the firmware's own link),
//! send garbage and half packets between real commands, and vanish at random, sometimes
//! in the middle of a packet; on each session's radio socket some write forged frames
//! (sealed with a wrong key) and replays of frames they heard. It measures what a user of
//! `serve` cares about: each connected robot's SIP cadence as its client sees it, the
//! server's memory over the run, and that every forged or replayed frame the air carried
//! was refused by the robots' firmware and counted by cause.
//!
//! The world: eight robots of one consensus mission (so every robot checks the others'
//! frames through its replay window). Clients take only robots 1 to [`TARGETS`]; the
//! others keep their internal firmware for the whole run and are the radio's judges.

use std::io::{ErrorKind, Read, Write};
use std::net::TcpStream;
use std::sync::mpsc;
use std::time::{Duration as WallDuration, Instant as WallInstant};

use firmware::link::{Link, LinkConfig, Motion};
use firmware::time::Instant;
use firmware::wire::{Command, Receiver, ServerPacket};
use protocol::stream::{MAX_STREAM_FRAME_LEN, StreamDecoder, encode_stream};
use protocol::{Endpoint, Key, MAX_FRAME_LEN, Message, NeighbourState, Phase, PointMm};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use crate::scenario::Scenario;
use crate::serve::{self, ServeOptions, ServeStats};
use crate::sim::Sim;

/// Robots the clients take (1 to this); the rest keep their firmware.
pub const TARGETS: usize = 6;

/// The world: eight robots 2 m apart in two rows, one consensus mission.
const WORLD: &str = r#"
name = "serve-load"
time_limit_s = 100000
[[robots]]
id = 1
model = "p3dx-sh"
start = [0.0, 0.0, 0.0]
[[robots]]
id = 2
model = "p3dx-sh"
start = [2.0, 0.0, 0.0]
[[robots]]
id = 3
model = "p3at-sh"
start = [4.0, 0.0, 0.0]
[[robots]]
id = 4
model = "p3dx-sh"
start = [6.0, 0.0, 0.0]
[[robots]]
id = 5
model = "p3dx-sh"
start = [0.0, 4.0, 0.0]
[[robots]]
id = 6
model = "p3at-sh"
start = [2.0, 4.0, 0.0]
[[robots]]
id = 7
model = "p3dx-sh"
start = [4.0, 4.0, 0.0]
[[robots]]
id = 8
model = "p3dx-sh"
start = [6.0, 4.0, 0.0]
[formation]
offsets = [[0.0, 0.0], [1.0, 0.0], [2.0, 0.0], [3.0, 0.0],
           [0.0, 1.0], [1.0, 1.0], [2.0, 1.0], [3.0, 1.0]]
graph = "complete"
mode = "goal"
"#;

/// Options of `load`.
#[derive(Debug, Clone)]
pub struct LoadOptions {
    /// Concurrent clients.
    pub clients: usize,
    /// How long the clients run, wall seconds.
    pub duration_s: f64,
    /// Seed of the clients' choices.
    pub seed: u64,
}

impl Default for LoadOptions {
    /// 64 clients for 60 s, seed 1.
    fn default() -> Self {
        LoadOptions {
            clients: 64,
            duration_s: 60.0,
            seed: 1,
        }
    }
}

/// What one client did and saw.
#[derive(Debug, Clone, Default)]
struct ClientLog {
    connects: u32,
    refused: u32,
    sessions: u32,
    sips: u64,
    gaps_ms: Vec<u32>,
    garbage_bytes: u64,
    half_packets: u32,
    mid_packet_exits: u32,
    forged: u32,
    replayed: u32,
    radio_garbage: u32,
}

/// The outcome of a load run.
#[derive(Debug, Clone, Serialize)]
pub struct LoadReport {
    /// Concurrent clients.
    pub clients: usize,
    /// Wall seconds the clients ran.
    pub duration_s: f64,
    /// TCP connections made to ARIA ports.
    pub connects: u32,
    /// Of those, refused (the robot had a client) or closed before a SIP.
    pub refused: u32,
    /// Sessions that received SIPs.
    pub sessions: u32,
    /// SIPs received in all.
    pub sips: u64,
    /// Gaps between consecutive SIPs within a session, as the client read them: median,
    /// 99th percentile and largest, ms.
    pub sip_gap_ms: [u32; 3],
    /// Gaps over 150 ms.
    pub sip_gaps_over_150_ms: usize,
    /// Garbage bytes the clients sent between real packets.
    pub garbage_bytes: u64,
    /// Half packets sent.
    pub half_packets: u32,
    /// Sessions ended in the middle of a packet.
    pub mid_packet_exits: u32,
    /// Forged frames (sealed with a wrong key) written to radio ports.
    pub forged_frames: u32,
    /// Replays of frames heard on the air, written back.
    pub replayed_frames: u32,
    /// Frames of random bytes written (COBS-framed, so the server decodes them).
    pub garbage_frames: u32,
    /// Frames the robots' firmware refused, by cause (only causes seen).
    pub refused_by_cause: std::collections::BTreeMap<&'static str, u64>,
    /// Client bytes and radio frames the server dropped with a queue full.
    pub server_bytes_dropped: u64,
    /// Radio frames dropped.
    pub server_frames_dropped: u64,
    /// The most bytes queued for one robot's controller.
    pub server_max_queued_bytes: usize,
    /// Resident memory of the process (server and clients) once warmed up (5 s in, or half
    /// way through a shorter run), at its largest after that, and at the end, kB (Linux
    /// `/proc/self/status`; 0 elsewhere).
    pub rss_kb: [u64; 3],
}

/// Run the load: the server in one thread, the clients in their own, until the duration
/// is up; then the server stops and the figures are gathered.
///
/// # Errors
///
/// A socket that cannot be bound.
pub fn run(opts: &LoadOptions) -> Result<LoadReport, String> {
    let (ports_tx, ports_rx) = mpsc::channel();
    let serve_s = opts.duration_s + 2.0;
    let server = std::thread::spawn(move || -> Result<ServeStats, String> {
        let scenario = Scenario::from_toml(WORLD).map_err(String::from)?;
        let mut sim = Sim::new(scenario, 1)?;
        let sopts = ServeOptions {
            port: 0,
            radio_port: Some(0),
            duration_s: Some(serve_s),
            ..ServeOptions::default()
        };
        let listeners = serve::bind(&sim, &sopts).map_err(|e| e.to_string())?;
        let _ = ports_tx.send(listeners.ports());
        Ok(serve::run(&mut sim, listeners, &sopts, |_| false))
    });
    let (aria, radio) = ports_rx
        .recv()
        .map_err(|_| "the server did not start".to_string())?;
    let until = WallInstant::now() + WallDuration::from_secs_f64(opts.duration_s);
    let clients: Vec<_> = (0..opts.clients)
        .map(|c| {
            let (aria, radio) = (aria.clone(), radio.clone());
            let seed = opts.seed.wrapping_mul(1_000_003).wrapping_add(c as u64);
            std::thread::spawn(move || client(&aria, &radio, until, seed))
        })
        .collect();
    let t0 = WallInstant::now();
    let warm = WallDuration::from_secs_f64((opts.duration_s / 2.0).min(5.0));
    let mut rss = [0u64; 3];
    while WallInstant::now() < until {
        std::thread::sleep(WallDuration::from_millis(500));
        let now = rss_kb();
        if t0.elapsed() >= warm {
            if rss[0] == 0 {
                rss[0] = now;
            }
            rss[1] = rss[1].max(now);
        }
    }
    let logs: Vec<ClientLog> = clients
        .into_iter()
        .map(|c| c.join().unwrap_or_default())
        .collect();
    rss[2] = rss_kb();
    let stats = server
        .join()
        .map_err(|_| "the server thread panicked".to_string())??;
    let mut gaps: Vec<u32> = logs
        .iter()
        .flat_map(|l| l.gaps_ms.iter().copied())
        .collect();
    gaps.sort_unstable();
    let pick = |q: f64| {
        gaps.get(((gaps.len() as f64 - 1.0) * q).round() as usize)
            .copied()
            .unwrap_or(0)
    };
    let sum = |f: fn(&ClientLog) -> u64| logs.iter().map(f).sum::<u64>();
    Ok(LoadReport {
        clients: opts.clients,
        duration_s: opts.duration_s,
        connects: sum(|l| l.connects.into()) as u32,
        refused: sum(|l| l.refused.into()) as u32,
        sessions: sum(|l| l.sessions.into()) as u32,
        sips: sum(|l| l.sips),
        sip_gap_ms: [pick(0.5), pick(0.99), gaps.last().copied().unwrap_or(0)],
        sip_gaps_over_150_ms: gaps.iter().filter(|&&g| g > 150).count(),
        garbage_bytes: sum(|l| l.garbage_bytes),
        half_packets: sum(|l| l.half_packets.into()) as u32,
        mid_packet_exits: sum(|l| l.mid_packet_exits.into()) as u32,
        forged_frames: sum(|l| l.forged.into()) as u32,
        replayed_frames: sum(|l| l.replayed.into()) as u32,
        garbage_frames: sum(|l| l.radio_garbage.into()) as u32,
        refused_by_cause: crate::report::named_counts(
            &protocol::Error::NAMES,
            &stats.radio_refused,
        ),
        server_bytes_dropped: stats.bytes_dropped.iter().sum(),
        server_frames_dropped: stats.radio_dropped.iter().sum(),
        server_max_queued_bytes: stats.max_queued_bytes,
        rss_kb: rss,
    })
}

/// The report as a short table.
pub fn markdown(r: &LoadReport) -> String {
    format!(
        "| figure | value |\n| --- | --- |\n\
         | clients, wall time | {} for {:.0} s |\n\
         | connections / refused or closed before a SIP / sessions with SIPs | {} / {} / {} |\n\
         | SIPs received; gap between SIPs median / p99 / max | {}; {} / {} / {} ms |\n\
         | SIP gaps over 150 ms | {} |\n\
         | garbage bytes / half packets / exits mid-packet | {} / {} / {} |\n\
         | radio: forged / replayed / garbage frames written | {} / {} / {} |\n\
         | radio frames the firmware refused, by cause | {} |\n\
         | server: bytes dropped / frames dropped / most bytes queued | {} / {} / {} |\n\
         | resident memory warmed up / largest / end | {} / {} / {} kB |\n",
        r.clients,
        r.duration_s,
        r.connects,
        r.refused,
        r.sessions,
        r.sips,
        r.sip_gap_ms[0],
        r.sip_gap_ms[1],
        r.sip_gap_ms[2],
        r.sip_gaps_over_150_ms,
        r.garbage_bytes,
        r.half_packets,
        r.mid_packet_exits,
        r.forged_frames,
        r.replayed_frames,
        r.garbage_frames,
        crate::report::counts_text(&r.refused_by_cause, "none"),
        r.server_bytes_dropped,
        r.server_frames_dropped,
        r.server_max_queued_bytes,
        r.rss_kb[0],
        r.rss_kb[1],
        r.rss_kb[2],
    )
}

fn rss_kb() -> u64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find_map(|l| l.strip_prefix("VmRSS:"))
                .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
        })
        .unwrap_or(0)
}

/// One client: sessions until `until`.
fn client(aria: &[u16], radio: &[u16], until: WallInstant, seed: u64) -> ClientLog {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut log = ClientLog::default();
    // Start at different moments.
    std::thread::sleep(WallDuration::from_millis(rng.gen_range(0..1000)));
    while WallInstant::now() < until {
        let k = rng.gen_range(0..TARGETS.min(aria.len()));
        session(aria[k], radio.get(k).copied(), until, &mut rng, &mut log);
        std::thread::sleep(WallDuration::from_millis(rng.gen_range(20..400)));
    }
    log
}

/// One ARIA packet for a command.
fn packet(cmd: &Command<'static>) -> Vec<u8> {
    let mut buf = [0u8; 64];
    let n = cmd.emit(&mut buf).unwrap_or(0);
    buf[..n].to_vec()
}

/// One session on robot port `port` (and its radio port): connect, handshake, drive
/// slowly, misbehave, vanish.
fn session(
    port: u16,
    radio_port: Option<u16>,
    until: WallInstant,
    rng: &mut ChaCha8Rng,
    log: &mut ClientLog,
) {
    let Ok(mut sock) = TcpStream::connect(("127.0.0.1", port)) else {
        return;
    };
    log.connects += 1;
    let _ = sock.set_nodelay(true);
    let _ = sock.set_read_timeout(Some(WallDuration::from_millis(10)));
    let t0 = WallInstant::now();
    let ends = (t0 + WallDuration::from_millis(rng.gen_range(300..6000))).min(until);
    let mut link = Link::new(LinkConfig::default());
    let ms = |t: WallInstant| Instant::from_millis(t.duration_since(t0).as_millis() as u64);
    link.connect(ms(t0));
    let mut rx = Receiver::new();
    let mut last_sip: Option<WallInstant> = None;
    let mut sips = 0u64;
    let mut buf = [0u8; 4096];
    let mut out = [0u8; 512];
    let mut radio = RadioSide::open(radio_port, rng);
    let mut next_mischief = t0 + WallDuration::from_millis(rng.gen_range(50..400));
    let mut closed = false;
    while WallInstant::now() < ends {
        match sock.read(&mut buf) {
            Ok(0) => {
                closed = true;
                break;
            }
            Ok(n) => {
                let at = WallInstant::now();
                link.receive(ms(at), &buf[..n]);
                let mut rest = &buf[..n];
                while !rest.is_empty() {
                    let used = rx.feed(rest);
                    rest = &rest[used..];
                    while let Some(f) = rx.poll() {
                        if let Ok(ServerPacket::Sip(_)) = ServerPacket::parse(&f) {
                            if let Some(prev) = last_sip {
                                log.gaps_ms.push(at.duration_since(prev).as_millis() as u32);
                            }
                            last_sip = Some(at);
                            sips += 1;
                        }
                    }
                }
            }
            Err(e) if matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::TimedOut) => {}
            Err(_) => {
                closed = true;
                break;
            }
        }
        let now = WallInstant::now();
        if link.is_ready() {
            link.set_motion(
                ms(now),
                Motion {
                    vel_mm_s: 100,
                    rot_vel_deg_s: 10,
                },
            );
        }
        let n = link.poll_transmit(ms(now), &mut out);
        if n > 0 && sock.write_all(&out[..n]).is_err() {
            closed = true;
            break;
        }
        if now >= next_mischief {
            next_mischief = now + WallDuration::from_millis(rng.gen_range(50..400));
            if rng.gen_bool(0.5) {
                let len = rng.gen_range(1..48);
                let junk: Vec<u8> = (0..len).map(|_| rng.r#gen()).collect();
                log.garbage_bytes += len as u64;
                let _ = sock.write_all(&junk);
            } else {
                let p = packet(&Command::Vel {
                    vel_mm_s: rng.gen_range(-200..200),
                });
                let _ = sock.write_all(&p[..p.len() / 2]);
                log.half_packets += 1;
            }
            if let Some(r) = radio.as_mut() {
                r.mischief(rng, log);
            }
        }
        if let Some(r) = radio.as_mut() {
            r.listen();
        }
    }
    if sips > 0 {
        log.sessions += 1;
        log.sips += sips;
    } else if closed {
        log.refused += 1;
    }
    // Vanish; now and then in the middle of a packet.
    if !closed && rng.gen_bool(0.3) {
        let p = packet(&Command::Vel { vel_mm_s: 150 });
        let _ = sock.write_all(&p[..3]);
        log.mid_packet_exits += 1;
    }
}

/// A session's radio socket: what it heard, to replay.
struct RadioSide {
    sock: TcpStream,
    decoder: Box<StreamDecoder>,
    heard: Vec<Vec<u8>>,
    forger: Endpoint,
}

impl RadioSide {
    /// Half the sessions open their robot's radio port too.
    fn open(port: Option<u16>, rng: &mut ChaCha8Rng) -> Option<RadioSide> {
        let port = port?;
        if !rng.gen_bool(0.5) {
            return None;
        }
        let sock = TcpStream::connect(("127.0.0.1", port)).ok()?;
        sock.set_nonblocking(true).ok()?;
        let _ = sock.set_nodelay(true);
        // A wrong key, a sender that is in the mission, a fresh epoch.
        let forger = Endpoint::new(Key(rng.r#gen()), rng.gen_range(1..=8), rng.r#gen());
        Some(RadioSide {
            sock,
            decoder: Box::new(StreamDecoder::new()),
            heard: Vec::new(),
            forger,
        })
    }

    /// Keep the last frames the air delivered.
    fn listen(&mut self) {
        let mut buf = [0u8; 2048];
        while let Ok(n) = self.sock.read(&mut buf) {
            if n == 0 {
                break;
            }
            let heard = &mut self.heard;
            self.decoder.feed_each(&buf[..n], |f| {
                if let Ok(frame) = f {
                    if heard.len() >= 8 {
                        heard.remove(0);
                    }
                    heard.push(frame.to_vec());
                }
            });
        }
    }

    /// Write one forged frame, one replay or one garbage frame.
    fn mischief(&mut self, rng: &mut ChaCha8Rng, log: &mut ClientLog) {
        let mut frame = [0u8; MAX_FRAME_LEN];
        let mut enc = [0u8; MAX_STREAM_FRAME_LEN];
        let pick = rng.gen_range(0..3);
        let n = match pick {
            0 => {
                let pose_mm = PointMm {
                    x_mm: rng.gen_range(-1000..7000),
                    y_mm: rng.gen_range(-1000..5000),
                };
                let state = NeighbourState {
                    time_ms: rng.r#gen(),
                    pose_mm,
                    heading_mrad: 0,
                    hand_mm: pose_mm,
                    vel_mm_s: 0,
                    rot_vel_mrad_s: 0,
                    phase: Phase::Driving,
                    goal_mm: None,
                };
                self.forger
                    .seal(&Message::NeighbourState(state), &mut frame)
                    .ok()
            }
            1 => self.heard.last().map(|h| {
                frame[..h.len()].copy_from_slice(h);
                h.len()
            }),
            _ => {
                let len = rng.gen_range(4..40);
                frame[..len].iter_mut().for_each(|b| *b = rng.r#gen());
                Some(len)
            }
        };
        let Some(n) = n else { return };
        if let Ok(m) = encode_stream(&frame[..n], &mut enc)
            && self.sock.write_all(&enc[..m]).is_ok()
        {
            match pick {
                0 => log.forged += 1,
                1 => log.replayed += 1,
                _ => log.radio_garbage += 1,
            }
        }
    }
}
