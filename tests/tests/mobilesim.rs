//! `host-sim serve` taken for MobileSim by an ARIA-protocol client written here from the
//! protocol's description (docs/aria-protocol.md, docs/mobilesim.md) — its own framing,
//! checksum and parsing, not the firmware's: it is told "simulator", turns the laser on
//! as ARIA does and gets a complete scan after every SIP, equal to a ray-cast of the walls
//! worked out here; a shipped `.map`'s walls stop a robot; SIM_SET_POSE, SIM_RESET,
//! SIM_STAT and SIM_EXIT do what ARIA expects; a heading command ends at rest; a stalled
//! robot reports no wheel speed and its stall bits; a new client finds the robot at rest.
#![allow(missing_docs)]

use std::io::{ErrorKind, Read, Write};
use std::net::TcpStream;
use std::sync::mpsc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use host_sim::mobilesim::Identity;
use host_sim::scenario::Scenario;
use host_sim::serve::{self, ServeOptions, ServeStats};
use host_sim::sim::Sim;

// ---------------------------------------------------------------------------------------
// The client.

/// ARIA's checksum: the bytes from ID to the end of the data, added in pairs high byte
/// first into 16 bits; an odd last byte XORed into the low byte.
fn checksum(b: &[u8]) -> u16 {
    let mut c: u16 = 0;
    let mut pairs = b.chunks_exact(2);
    for p in pairs.by_ref() {
        c = c.wrapping_add(u16::from(p[0]) << 8 | u16::from(p[1]));
    }
    if let [last] = pairs.remainder() {
        c ^= u16::from(*last);
    }
    c
}

/// A client packet: FA FB, COUNT, ID, data, checksum high byte first.
fn packet(id: u8, data: &[u8]) -> Vec<u8> {
    let mut body = vec![id];
    body.extend_from_slice(data);
    let c = checksum(&body);
    let mut p = vec![0xFA, 0xFB, (body.len() + 2) as u8];
    p.extend_from_slice(&body);
    p.extend_from_slice(&c.to_be_bytes());
    p
}

/// An integer command: 0x3B and the value, or 0x1B and the magnitude, little-endian.
fn int_cmd(id: u8, v: i32) -> Vec<u8> {
    let (ty, mag) = if v < 0 { (0x1B, -v) } else { (0x3B, v) };
    let mag = mag as u16;
    packet(id, &[ty, mag as u8, (mag >> 8) as u8])
}

fn u16_at(d: &[u8], o: usize) -> u16 {
    u16::from_le_bytes([d[o], d[o + 1]])
}

fn i16_at(d: &[u8], o: usize) -> i16 {
    i16::from_le_bytes([d[o], d[o + 1]])
}

fn i32_at(d: &[u8], o: usize) -> i32 {
    i32::from_le_bytes([d[o], d[o + 1], d[o + 2], d[o + 3]])
}

/// The NUL-terminated strings at the start of `d`.
fn strings(d: &[u8], n: usize) -> Vec<String> {
    d.split(|&b| b == 0)
        .take(n)
        .map(|s| String::from_utf8_lossy(s).into_owned())
        .collect()
}

/// A SIP as this client reads it.
#[derive(Debug, Clone)]
struct Sip {
    id: u8,
    x: u16,
    y: u16,
    th_4096: i16,
    left_mm_s: i16,
    right_mm_s: i16,
    stall: u16,
    /// New sonar readings: (disc, range mm).
    sonar: Vec<(u8, u16)>,
}

/// A scan packet (0x60 or 0x61): total readings, first index, ranges.
#[derive(Debug, Clone)]
struct ScanPacket {
    total: usize,
    first: usize,
    ranges_mm: Vec<u16>,
    /// 0x61's flag: moved by SIM_SET_POSE since the last scan.
    moved: bool,
}

struct Client {
    sock: TcpStream,
    buf: Vec<u8>,
    /// Packets dropped for a bad checksum.
    bad: usize,
}

impl Client {
    fn connect(port: u16) -> Client {
        let sock = TcpStream::connect(("127.0.0.1", port)).expect("connect");
        sock.set_read_timeout(Some(Duration::from_millis(20)))
            .unwrap();
        sock.set_nodelay(true).unwrap();
        Client {
            sock,
            buf: Vec::new(),
            bad: 0,
        }
    }

    fn send(&mut self, bytes: &[u8]) {
        self.sock.write_all(bytes).expect("send");
    }

    /// The next valid packet (id, data) within `wait`.
    fn recv(&mut self, wait: Duration) -> Option<(u8, Vec<u8>)> {
        let end = Instant::now() + wait;
        loop {
            // A packet at the front? (Resynchronise on FA FB; a bad checksum drops the
            // header and scans on.)
            while self.buf.len() >= 2 && self.buf[..2] != [0xFA, 0xFB] {
                self.buf.remove(0);
            }
            if self.buf.len() >= 3 {
                let total = usize::from(self.buf[2]) + 3;
                if self.buf.len() >= total {
                    let p: Vec<u8> = self.buf.drain(..total).collect();
                    let body = &p[3..total - 2];
                    if checksum(body).to_be_bytes() == p[total - 2..] {
                        return Some((body[0], body[1..].to_vec()));
                    }
                    self.bad += 1;
                    continue;
                }
            }
            if Instant::now() >= end {
                return None;
            }
            let mut chunk = [0u8; 4096];
            match self.sock.read(&mut chunk) {
                Ok(0) => return None,
                Ok(n) => self.buf.extend_from_slice(&chunk[..n]),
                Err(e) if matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::TimedOut) => {}
                Err(e) => panic!("read: {e}"),
            }
        }
    }

    /// The next packet with this id.
    fn recv_id(&mut self, id: u8, wait: Duration) -> Option<Vec<u8>> {
        let end = Instant::now() + wait;
        while Instant::now() < end {
            if let Some((got, d)) = self.recv(end - Instant::now())
                && got == id
            {
                return Some(d);
            }
        }
        None
    }

    /// SYNC0, SYNC1, SYNC2 (each echoed; SYNC2 answered with name, class, subtype), OPEN,
    /// CONFIG; return (SYNC2 strings, CONFIG's class, subtype and serial).
    fn handshake(&mut self) -> (Vec<String>, Vec<String>) {
        for id in [0u8, 1] {
            self.send(&packet(id, &[]));
            assert!(
                self.recv_id(id, Duration::from_secs(2)).is_some(),
                "SYNC{id}"
            );
        }
        self.send(&packet(2, &[]));
        let sync2 = self
            .recv_id(2, Duration::from_secs(2))
            .expect("SYNC2 reply");
        self.send(&int_cmd(1, 1)); // OPEN
        self.send(&int_cmd(18, 1)); // CONFIG
        let config = self.recv_id(0x20, Duration::from_secs(2)).expect("CONFIG");
        (strings(&sync2, 3), strings(&config, 3))
    }

    /// Turn the laser on as ARIA's `ArSimulatedLaser` does (after ARIA's legacy laser
    /// power-on, command 31 with 0x0B01): FOV start, end, increment ×100, enable 2.
    fn laser_on(&mut self, start_deg: i32, end_deg: i32, inc_cdeg: i32) {
        self.send(&packet(31, &[0x3B, 0x01, 0x0B]));
        self.send(&int_cmd(36, start_deg));
        self.send(&int_cmd(37, end_deg));
        self.send(&int_cmd(38, inc_cdeg));
        self.send(&int_cmd(35, 2));
    }

    /// Read until `wait` is up; return the SIPs, each with the scan packets after it (up
    /// to the next SIP) and the SIMSTATs before it.
    fn cycles(&mut self, wait: Duration) -> Vec<(Sip, Vec<ScanPacket>, Vec<Vec<u8>>)> {
        let end = Instant::now() + wait;
        let mut out: Vec<(Sip, Vec<ScanPacket>, Vec<Vec<u8>>)> = Vec::new();
        let mut stats = Vec::new();
        while Instant::now() < end {
            let Some((id, d)) = self.recv(end - Instant::now()) else {
                continue;
            };
            match id {
                0x32 | 0x33 => {
                    let sip = Sip {
                        id,
                        x: u16_at(&d, 0),
                        y: u16_at(&d, 2),
                        th_4096: i16_at(&d, 4),
                        left_mm_s: i16_at(&d, 6),
                        right_mm_s: i16_at(&d, 8),
                        stall: u16_at(&d, 11),
                        sonar: (0..usize::from(d[18]))
                            .map(|j| (d[19 + 3 * j], u16_at(&d, 20 + 3 * j)))
                            .collect(),
                    };
                    out.push((sip, Vec::new(), std::mem::take(&mut stats)));
                }
                0x60 | 0x61 => {
                    // 0x60 starts with three i16 pose fields.
                    let d = if id == 0x60 { &d[6..] } else { &d[..] };
                    let k = usize::from(d[4]);
                    let stride = if id == 0x60 { 2 } else { 5 };
                    let ranges_mm = (0..k).map(|j| u16_at(d, 5 + stride * j)).collect();
                    let scan = ScanPacket {
                        total: usize::from(u16_at(d, 0)),
                        first: usize::from(u16_at(d, 2)),
                        ranges_mm,
                        moved: id == 0x61 && d.get(6 + 5 * k).is_some_and(|f| f & 1 != 0),
                    };
                    if let Some(last) = out.last_mut() {
                        last.1.push(scan);
                    }
                }
                0x62 => stats.push(d),
                _ => {}
            }
        }
        out
    }
}

/// Put a cycle's scan packets together: the full scan, if they make one (first 0 first,
/// every slot filled, first + k reaching the total), as ARIA assembles it.
fn assemble(packets: &[ScanPacket]) -> Option<Vec<u16>> {
    let first = packets.first()?;
    if first.first != 0 {
        return None;
    }
    let mut scan = vec![None; first.total];
    for p in packets {
        for (j, r) in p.ranges_mm.iter().enumerate() {
            *scan.get_mut(p.first + j)? = Some(*r);
        }
    }
    scan.into_iter().collect()
}

// ---------------------------------------------------------------------------------------
// The server.

/// A server in a thread: the robots' ports; dropping it stops the server.
struct Server {
    ports: Vec<u16>,
    stop: Option<mpsc::Sender<()>>,
    handle: Option<JoinHandle<ServeStats>>,
}

impl Server {
    /// Wait for the server to end by itself (its duration, SIM_EXIT).
    fn join(mut self) -> ServeStats {
        self.handle.take().unwrap().join().unwrap()
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        if let Some(h) = self.handle.take() {
            let _ = self.stop.take().map(|s| s.send(()));
            let _ = h.join();
        }
    }
}

/// Serve `scenario` on free ports in a thread for at most `secs` simulated seconds.
fn serve_in_thread(scenario: Scenario, identity: Identity, external: Vec<u8>, secs: f64) -> Server {
    let (tx, rx) = mpsc::channel();
    let (stop_tx, stop_rx) = mpsc::channel::<()>();
    let handle = std::thread::spawn(move || {
        let seed = scenario.seed;
        let mut sim = Sim::new(scenario, seed).expect("sim");
        let opts = ServeOptions {
            port: 0,
            duration_s: Some(secs),
            identity,
            external,
            ..ServeOptions::default()
        };
        let listeners = serve::bind(&sim, &opts).unwrap();
        tx.send(listeners.ports().0).unwrap();
        serve::run(&mut sim, listeners, &opts, |_| stop_rx.try_recv().is_ok())
    });
    Server {
        ports: rx.recv().unwrap(),
        stop: Some(stop_tx),
        handle: Some(handle),
    }
}

/// A 4 m × 3 m room of walls and one slanted wall, the robot standing at (1, 1, 30°).
const ROOM: &str = r#"
name = "laser-room"
time_limit_s = 600
[[robots]]
id = 1
model = "p3dx-sh"
start = [1.0, 1.0, 30.0]
goal = [1.0, 1.0]
[[obstacles]]
type = "wall"
from = [-1.0, -1.0]
to = [3.0, -1.0]
[[obstacles]]
type = "wall"
from = [3.0, -1.0]
to = [3.0, 2.0]
[[obstacles]]
type = "wall"
from = [3.0, 2.0]
to = [-1.0, 2.0]
[[obstacles]]
type = "wall"
from = [-1.0, 2.0]
to = [-1.0, -1.0]
[[obstacles]]
type = "wall"
from = [1.5, 0.0]
to = [2.5, 1.2]
"#;

/// The walls of [`ROOM`], m.
const ROOM_WALLS: [([f64; 2], [f64; 2]); 5] = [
    ([-1.0, -1.0], [3.0, -1.0]),
    ([3.0, -1.0], [3.0, 2.0]),
    ([3.0, 2.0], [-1.0, 2.0]),
    ([-1.0, 2.0], [-1.0, -1.0]),
    ([1.5, 0.0], [2.5, 1.2]),
];

/// The range (mm) from `o` along bearing `a` (rad) to the nearest of `walls`, worked out
/// here: solve o + t d = p + u (q − p) for t ≥ 0, 0 ≤ u ≤ 1.
fn ray_cast(o: [f64; 2], a: f64, walls: &[([f64; 2], [f64; 2])]) -> Option<f64> {
    let d = [a.cos(), a.sin()];
    walls
        .iter()
        .filter_map(|(p, q)| {
            let e = [q[0] - p[0], q[1] - p[1]];
            let den = d[0] * e[1] - d[1] * e[0];
            if den.abs() < 1e-12 {
                return None;
            }
            let w = [p[0] - o[0], p[1] - o[1]];
            let t = (w[0] * e[1] - w[1] * e[0]) / den;
            let u = (w[0] * d[1] - w[1] * d[0]) / den;
            (t >= 0.0 && (0.0..=1.0).contains(&u)).then_some(t * 1000.0)
        })
        .min_by(f64::total_cmp)
}

/// The scan expected of a p3dx-sh laser (21 mm ahead of the centre) on a robot at `pose`
/// (m, m, degrees): reading i at start + i · inc degrees.
fn expected_scan(
    pose: [f64; 3],
    walls: &[([f64; 2], [f64; 2])],
    start_deg: f64,
    inc_deg: f64,
    n: usize,
) -> Vec<f64> {
    let th = pose[2].to_radians();
    let o = [pose[0] + 0.021 * th.cos(), pose[1] + 0.021 * th.sin()];
    (0..n)
        .map(|i| {
            let a = th + (start_deg + inc_deg * i as f64).to_radians();
            ray_cast(o, a, walls).unwrap_or(32_767.0)
        })
        .collect()
}

fn sim_of(toml: &str) -> Scenario {
    Scenario::from_toml(toml).expect("scenario")
}

// ---------------------------------------------------------------------------------------
// The tests.

/// Told "simulator" (name MobileSim, serial SIM: ARIA's test), the client turns the laser
/// on as ARIA does; every SIP is followed by a complete scan whose every reading equals
/// the ray-cast worked out here to 1 mm, at 1° and at 0.5°.
#[test]
fn a_client_told_simulator_gets_a_complete_scan_every_sip_equal_to_a_ray_cast() {
    let server = serve_in_thread(sim_of(ROOM), Identity::Simulator, vec![1], 8.0);
    let mut c = Client::connect(server.ports[0]);
    let (sync2, config) = c.handshake();
    assert!(sync2[0].eq_ignore_ascii_case("MobileSim"), "{sync2:?}");
    assert_eq!(sync2[1..], ["Pioneer", "p3dx-sh"]);
    assert!(config[2].eq_ignore_ascii_case("SIM"), "{config:?}");
    for (inc_cdeg, n) in [(100, 181), (50, 361)] {
        c.laser_on(-90, 90, inc_cdeg);
        // The settings take effect at once; skip the cycles they may have arrived in, and
        // the last, whose scan the window may have cut off.
        let cycles = c.cycles(Duration::from_millis(1600));
        let cycles = &cycles[2..cycles.len() - 1];
        assert!(cycles.len() >= 10, "{} SIPs in 1.4 s", cycles.len());
        let want = expected_scan(
            [1.0, 1.0, 30.0],
            &ROOM_WALLS,
            -90.0,
            f64::from(inc_cdeg) / 100.0,
            n,
        );
        for (sip, packets, _) in cycles {
            let scan = assemble(packets).unwrap_or_else(|| {
                let heads: Vec<_> = packets
                    .iter()
                    .map(|p| (p.total, p.first, p.ranges_mm.len()))
                    .collect();
                panic!("incomplete scan after {sip:?}: {heads:?}")
            });
            assert_eq!(scan.len(), n);
            assert_eq!(packets.len(), n.div_ceil(32), "packets of 32");
            for (i, (&got, &want)) in scan.iter().zip(&want).enumerate() {
                assert!(
                    (f64::from(got) - want).abs() <= 1.0,
                    "reading {i} at {inc_cdeg}: {got} mm, ray-cast {want:.1} mm"
                );
            }
        }
    }
    assert_eq!(c.bad, 0, "packets with a bad checksum");
    drop(c);
}

/// With laser noise configured (σ 10 mm), the readings scatter about the ray-cast by
/// about that much, and no further than 5 σ.
#[test]
fn laser_noise_is_the_configured_noise() {
    let noisy = format!("{ROOM}\n[noise]\nlaser_sigma_m = 0.01\n");
    let server = serve_in_thread(sim_of(&noisy), Identity::Simulator, vec![1], 5.0);
    let mut c = Client::connect(server.ports[0]);
    c.handshake();
    c.laser_on(-90, 90, 100);
    let want = expected_scan([1.0, 1.0, 30.0], &ROOM_WALLS, -90.0, 1.0, 181);
    let mut errors = Vec::new();
    let cycles = c.cycles(Duration::from_millis(1500));
    for (_, packets, _) in &cycles[2..cycles.len() - 1] {
        let scan = assemble(packets).expect("complete");
        for (&got, &want) in scan.iter().zip(&want) {
            errors.push(f64::from(got) - want);
        }
    }
    let n = errors.len() as f64;
    assert!(n >= 181.0 * 8.0, "{n} readings");
    let mean = errors.iter().sum::<f64>() / n;
    let sd = (errors.iter().map(|e| (e - mean).powi(2)).sum::<f64>() / n).sqrt();
    assert!(mean.abs() < 1.0, "mean error {mean:.2} mm");
    assert!((8.5..11.5).contains(&sd), "σ {sd:.2} mm");
    assert!(errors.iter().all(|e| e.abs() < 50.0));
    drop(c);
}

/// As a real robot (`--robot-identity`), the server is not a simulator by ARIA's test,
/// and the laser commands do nothing.
#[test]
fn the_robot_identity_is_not_a_simulator() {
    let server = serve_in_thread(sim_of(ROOM), Identity::Robot, vec![1], 4.0);
    let mut c = Client::connect(server.ports[0]);
    let (sync2, config) = c.handshake();
    assert_eq!(sync2[0], "robot1");
    assert_eq!(config[2], "HOSTSIM");
    c.laser_on(-90, 90, 100);
    let cycles = c.cycles(Duration::from_millis(800));
    assert!(cycles.len() >= 5);
    assert!(cycles.iter().all(|(_, scans, _)| scans.is_empty()));
    drop(c);
}

/// A robot whose scenario entry says `laser = false` has none: the laser commands bring
/// no scan.
#[test]
fn a_robot_without_a_laser_sends_no_scans() {
    let bare = ROOM.replace("goal = [1.0, 1.0]", "goal = [1.0, 1.0]\nlaser = false");
    let server = serve_in_thread(sim_of(&bare), Identity::Simulator, vec![1], 4.0);
    let mut c = Client::connect(server.ports[0]);
    c.handshake();
    c.laser_on(-90, 90, 100);
    let cycles = c.cycles(Duration::from_millis(800));
    assert!(cycles.len() >= 5);
    assert!(cycles.iter().all(|(_, scans, _)| scans.is_empty()));
}

/// SIM_SET_POSE puts the robot at (1000, −500, 90°): SIMSTAT (asked once, then before every
/// SIP) gives that true pose, the scan after the next SIP is cast from there and carries the
/// "moved" flag (once), and the odometry in the SIPs does not jump (as MobileSim: ARIA's
/// pose is odometry); SIM_RESET puts it back at its start with odometry 0.
#[test]
fn sim_set_pose_moves_the_robot_and_simstat_tells_where() {
    let server = serve_in_thread(sim_of(ROOM), Identity::Simulator, vec![1], 6.0);
    let mut c = Client::connect(server.ports[0]);
    c.handshake();
    c.send(&int_cmd(237, 1));
    let st = c.recv_id(0x62, Duration::from_secs(1)).expect("SIMSTAT");
    assert_eq!(st.len(), 56);
    assert_eq!(
        (i32_at(&st, 12), i32_at(&st, 16), i32_at(&st, 24)),
        (1000, 1000, 30)
    );
    // Drive back a little, so the odometry is not zero.
    c.send(&int_cmd(4, 1));
    c.send(&int_cmd(11, -200));
    c.cycles(Duration::from_millis(800));
    c.send(&int_cmd(11, 0));
    let before = c.cycles(Duration::from_millis(800));
    let odo = before.last().unwrap().0.clone();
    assert!(odo.x != 0 && odo.left_mm_s == 0, "{odo:?}");
    let mut pose = vec![0u8];
    for v in [1000i32, -500, 90] {
        pose.extend_from_slice(&v.to_le_bytes());
    }
    let set_pose = packet(224, &pose);
    assert_eq!(
        set_pose,
        [
            0xFA, 0xFB, 0x10, 0xE0, 0x00, 0xE8, 0x03, 0x00, 0x00, 0x0C, 0xFE, 0xFF, 0xFF, 0x5A,
            0x00, 0x00, 0x00, 0x2F, 0x00
        ],
        "the worked example"
    );
    c.laser_on(-90, 90, 100);
    c.cycles(Duration::from_millis(300));
    c.send(&set_pose);
    c.send(&int_cmd(237, 2));
    let after = c.cycles(Duration::from_millis(600));
    // The laser sees the world from the new pose at once, and says it was moved, once.
    let moved: Vec<bool> = after
        .iter()
        .filter_map(|(_, p, _)| p.first().map(|q| q.moved))
        .collect();
    assert_eq!(moved.iter().filter(|&&m| m).count(), 1, "{moved:?}");
    let want = expected_scan([1.0, -0.5, 90.0], &ROOM_WALLS, -90.0, 1.0, 181);
    let first_full = after
        .iter()
        .position(|(_, p, _)| p.first().is_some_and(|q| q.moved))
        .unwrap();
    let scan = assemble(&after[first_full].1).expect("a complete scan");
    for (i, (&got, &want)) in scan.iter().zip(&want).enumerate() {
        assert!(
            (f64::from(got) - want).abs() <= 1.0,
            "reading {i}: {got} vs {want:.1}"
        );
    }
    let with_stat: Vec<_> = after.iter().filter(|(_, _, st)| !st.is_empty()).collect();
    assert!(with_stat.len() + 1 >= after.len() && with_stat.len() >= 3);
    for (sip, _, stats) in &with_stat {
        let st = &stats[0];
        assert_eq!(
            (i32_at(st, 12), i32_at(st, 16), i32_at(st, 24)),
            (1000, -500, 90)
        );
        assert_eq!(
            (sip.x, sip.y, sip.th_4096),
            (odo.x, odo.y, odo.th_4096),
            "odometry kept"
        );
    }
    c.send(&int_cmd(237, 0));
    c.send(&packet(225, &[]));
    let reset = c.cycles(Duration::from_millis(400));
    let (sip, _, stats) = reset.last().unwrap();
    assert!(stats.is_empty(), "SIM_STAT 0 stops them");
    assert_eq!((sip.x, sip.y, sip.th_4096), (0, 0, 0), "odometry reset");
    c.send(&int_cmd(237, 1));
    let st = c.recv_id(0x62, Duration::from_secs(1)).expect("SIMSTAT");
    assert_eq!(
        (i32_at(&st, 12), i32_at(&st, 16), i32_at(&st, 24)),
        (1000, 1000, 30)
    );
    drop(c);
}

/// HEAD 90 turns the robot to 90° of odometry and ends there: within a second of reaching
/// the heading every SIP is of type stopped (0x32) with both wheels at 0.
#[test]
fn head_ends_with_the_robot_stopped() {
    let server = serve_in_thread(sim_of(ROOM), Identity::Simulator, vec![1], 8.0);
    let mut c = Client::connect(server.ports[0]);
    c.handshake();
    c.send(&int_cmd(4, 1)); // ENABLE
    c.send(&int_cmd(12, 90)); // HEAD
    let cycles = c.cycles(Duration::from_secs(5));
    let heading = |s: &Sip| f64::from(s.th_4096) * 360.0 / 4096.0;
    let reached = cycles
        .iter()
        .position(|(s, _, _)| (heading(s) - 90.0).abs() < 1.0)
        .expect("reached 90°");
    assert!(cycles[reached].0.id == 0x33, "moving on the way");
    let settled = &cycles[reached + 10..];
    assert!(settled.len() >= 10);
    for (s, _, _) in settled {
        assert_eq!((s.id, s.left_mm_s, s.right_mm_s), (0x32, 0, 0), "{s:?}");
        assert!((heading(s) - 90.0).abs() < 0.2, "{s:?}");
    }
    drop(c);
}

/// A robot driven into a wall of the shipped `.map` is stopped by it: the laser straight
/// ahead and the front sonar see the wall where the map puts it, and pressed against it
/// the SIPs report zero wheel speed and both stall bits while VEL still asks for 300 mm/s.
#[test]
fn a_shipped_map_stops_a_robot_that_sonar_and_laser_see_it_and_stall_reports() {
    let map = concat!(env!("CARGO_MANIFEST_DIR"), "/../host-sim/maps/lab.map");
    let robot = "p3dx-sh".parse().unwrap();
    let sc = serve::mobilesim_scenario(Some(map.as_ref()), &[robot]).expect("the map");
    assert_eq!(sc.robots[0].start, [1.5, 3.0, 90.0], "RobotHome");
    assert_eq!(sc.map_obstacles.len(), 14);
    let server = serve_in_thread(sc, Identity::Simulator, vec![1], 20.0);
    let mut c = Client::connect(server.ports[0]);
    c.handshake();
    c.laser_on(-90, 90, 100);
    let still = c.cycles(Duration::from_millis(600));
    // (The last cycle's scan may be cut off by the window.)
    let scan = assemble(&still[still.len() - 2].1).expect("a scan");
    // Facing +y from (1.5, 3.0): the wall y = 6 m is 3 m − 21 mm ahead; the wall x = 0
    // is 1.5 m to the left (+90°).
    assert!((f64::from(scan[90]) - 2979.0).abs() <= 1.0, "{}", scan[90]);
    assert!(
        (f64::from(scan[180]) - 1500.0).abs() <= 1.0,
        "{}",
        scan[180]
    );
    // The front sonar discs (3 and 4, ±10°) see the same wall: 3 m less their distance
    // ahead of the centre.
    let model = &firmware::model::P3DX_SH;
    for disc in [3u8, 4] {
        let range = still
            .iter()
            .flat_map(|(s, _, _)| s.sonar.iter())
            .rev()
            .find(|(d, _)| *d == disc)
            .map(|&(_, r)| f64::from(r))
            .expect("a reading");
        let ahead = f64::from(model.sonar[usize::from(disc)].x_mm);
        assert!(
            (range - (3000.0 - ahead)).abs() <= 30.0,
            "disc {disc}: {range} mm"
        );
    }
    c.send(&int_cmd(4, 1));
    c.send(&int_cmd(11, 300)); // VEL 300
    let mut pressed = Vec::new();
    let end = Instant::now() + Duration::from_secs(16);
    while Instant::now() < end && pressed.len() < 10 {
        for (s, _, _) in c.cycles(Duration::from_millis(500)) {
            if s.stall != 0 {
                pressed.push(s);
            }
        }
        c.send(&int_cmd(11, 300)); // still pushing (and feeding the watchdog)
    }
    assert!(pressed.len() >= 10, "never stalled");
    for s in &pressed {
        assert_eq!(s.stall & 0x0101, 0x0101, "both stall bits: {s:?}");
        assert_eq!((s.left_mm_s, s.right_mm_s, s.id), (0, 0, 0x32), "{s:?}");
        // Stopped at the wall: 3 m of odometry less the body's radius, within a step.
        let at = 3000 - i32::from(model.footprint_radius_mm);
        // (Odometry starts at 0 facing +x, whatever the true start.)
        assert!((i32::from(s.x) - at).abs() <= 10, "{s:?}, wall at {at}");
    }
    drop(c);
}

/// A client that connects while the internal firmware drives its robot finds the robot at
/// rest: the first SIP has both wheels at 0.
#[test]
fn a_new_client_finds_the_robot_at_rest() {
    let driving = r#"
name = "drive-then-connect"
time_limit_s = 600
[[robots]]
id = 1
model = "p3dx-sh"
start = [0.0, 0.0, 0.0]
goal = [20.0, 0.0]
"#;
    let server = serve_in_thread(sim_of(driving), Identity::Simulator, vec![], 8.0);
    std::thread::sleep(Duration::from_secs(4));
    let mut c = Client::connect(server.ports[0]);
    c.handshake();
    let cycles = c.cycles(Duration::from_millis(300));
    let (first, _, _) = cycles.first().expect("a SIP");
    assert_eq!((first.id, first.left_mm_s, first.right_mm_s), (0x32, 0, 0));
    drop(c);
}

/// SIM_MESSAGE "hi" is logged; SIM_EXIT 3 ends the server about 1.5 s later with exit
/// code 3.
#[test]
fn sim_message_is_logged_and_sim_exit_ends_the_server_with_its_code() {
    let server = serve_in_thread(sim_of(ROOM), Identity::Simulator, vec![1], 30.0);
    let mut c = Client::connect(server.ports[0]);
    c.handshake();
    let hi = packet(238, &[0x2B, 2, b'h', b'i', 0]);
    assert_eq!(
        hi,
        [
            0xFA, 0xFB, 0x08, 0xEE, 0x2B, 0x02, 0x68, 0x69, 0x00, 0x59, 0x93
        ]
    );
    c.send(&hi);
    let t0 = Instant::now();
    c.send(&int_cmd(239, 3));
    let stats = server.join();
    let took = t0.elapsed();
    assert_eq!(stats.messages, [(1, "hi".to_string())]);
    assert_eq!(stats.exit_code, Some(3));
    assert!(
        took > Duration::from_millis(1400) && took < Duration::from_secs(4),
        "{took:?}"
    );
}

/// `run` takes the same map: a scenario naming `maps/lab.map` has its 10 walls and 4
/// points, and a robot driven by `nav` from the home goes through the 1.2 m door to the far
/// room without touching them.
#[test]
fn run_takes_the_shipped_map_as_its_world() {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../host-sim/scenarios/lab.toml"
    );
    let sc = Scenario::load(path).expect("the shipped lab scenario");
    assert_eq!(sc.map_obstacles.len(), 14);
    let seed = sc.seed;
    let mut sim = Sim::new(sc, seed).unwrap();
    assert_eq!(sim.obstacles().len(), 14);
    sim.run(|_| {});
    assert!(sim.all_arrived(), "arrived");
    assert_eq!(sim.collisions, 0);
    assert!(sim.min_obstacle_clearance_m > 0.05);
    // Through the door (x = 5 m, open from y = 2.4 to 3.6 m): the one way to the far room.
    let r = &sim.robots[0];
    assert!(r.pose.0 > 5.5, "{:?}", r.pose);
}
