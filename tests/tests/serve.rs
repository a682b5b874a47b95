//! `host-sim serve` over real loopback sockets: our firmware Node, as an external client,
//! completes a connect–drive–disconnect cycle; the robot stops when its client vanishes;
//! a new client connects after the last one left; garbage on the socket does no harm; a
//! robot whose radio is a socket (COBS frames) agrees consensus goals with an internal one.
#![allow(missing_docs)]

use std::io::{ErrorKind, Read, Write};
use std::net::TcpStream;
use std::sync::mpsc;
use std::time::{Duration, Instant as Wall};

use firmware::math::Fx;
use firmware::node::{Node, NodeConfig, WorldPose};
use firmware::time::Instant;
use host_sim::scenario::Scenario;
use host_sim::serve::{self, ServeOptions};
use host_sim::sim::{SIM_KEY, Sim};
use protocol::{Phase, PointMm};

const SCENARIO: &str = r#"
name = "serve-test"
time_limit_s = 600
[[robots]]
id = 1
model = "p3dx-sh"
start = [0.0, 0.0, 0.0]
goal = [0.0, 0.0]
[[robots]]
id = 2
model = "p3dx-sh"
start = [0.0, 6.0, 0.0]
goal = [0.0, 6.0]
"#;

/// Start the server in its own thread; return robot ports, the channel of robot 1's
/// (time ms, speed m/s, motors on) and a stop sender.
/// Robot 1's state as the server steps: sim time ms, speed m/s, motors on.
type State = (u64, f64, bool);

fn start() -> (Vec<u16>, mpsc::Receiver<State>, mpsc::Sender<()>) {
    let (ports_tx, ports_rx) = mpsc::channel();
    let (state_tx, state_rx) = mpsc::channel();
    let (stop_tx, stop_rx) = mpsc::channel::<()>();
    std::thread::spawn(move || {
        let mut sim = Sim::new(Scenario::from_toml(SCENARIO).unwrap(), 1).unwrap();
        let opts = ServeOptions {
            port: 0,
            duration_s: Some(60.0),
            ..ServeOptions::default()
        };
        let listeners = serve::bind(&sim, &opts).unwrap();
        ports_tx.send(listeners.ports().0).unwrap();
        serve::run(&mut sim, listeners, &opts, |sim| {
            let p = &sim.robots[0].pioneer;
            let _ = state_tx.send((sim.now_ms, p.velocity().0, p.motors_enabled()));
            stop_rx.try_recv().is_ok()
        });
    });
    (ports_rx.recv().unwrap(), state_rx, stop_tx)
}

/// Run a Node over the socket for `secs` wall seconds (or until `until` holds).
fn drive(
    node: &mut Node<Fx>,
    sock: &mut TcpStream,
    t0: Wall,
    secs: f64,
    until: impl Fn(&Node<Fx>) -> bool,
) {
    let end = Wall::now() + Duration::from_secs_f64(secs);
    let mut buf = [0u8; 2048];
    while Wall::now() < end && !until(node) {
        let now = Instant::from_millis(t0.elapsed().as_millis() as u64);
        loop {
            match sock.read(&mut buf) {
                Ok(0) => break,
                Ok(n) => node.handle_aria(now, &buf[..n]),
                Err(e) if e.kind() == ErrorKind::WouldBlock => break,
                Err(e) => panic!("socket: {e}"),
            }
        }
        let n = node.poll_aria(now, &mut buf);
        if n > 0 {
            sock.write_all(&buf[..n]).unwrap();
        }
        while node.poll_radio(now, &mut buf).unwrap().is_some() {}
        std::thread::sleep(Duration::from_millis(5));
    }
}

fn client(port: u16) -> TcpStream {
    let s = TcpStream::connect(("127.0.0.1", port)).unwrap();
    s.set_nonblocking(true).unwrap();
    s.set_nodelay(true).unwrap();
    s
}

#[test]
fn node_as_external_client_connects_drives_disconnects() {
    let (ports, state, stop) = start();
    let t0 = Wall::now();
    let mut cfg = NodeConfig::new(1, WorldPose::default(), SIM_KEY);
    cfg.goal = Some(PointMm {
        x_mm: 3000,
        y_mm: 0,
    });
    let mut node = Node::<Fx>::new(cfg);
    let mut sock = client(ports[0]);
    // Garbage first, as a noisy line or ARIA's "WMS2\r" would send: the link stays up.
    sock.write_all(b"WMS2\r\x00\xFA\xFB\x07").unwrap();
    drive(&mut node, &mut sock, t0, 5.0, |n| n.link().is_ready());
    assert!(
        node.link().is_ready(),
        "handshake over TCP: {:?}",
        node.link().state()
    );
    assert_eq!(node.link().robot().model.subtype, "p3dx-sh");
    drive(&mut node, &mut sock, t0, 3.0, |_| false);
    assert!(
        matches!(node.phase(), Phase::Driving | Phase::Avoiding),
        "{:?}",
        node.phase()
    );
    let x = node.pose().unwrap().x_mm;
    assert!(x > 300, "drove {x} mm");
    // The robot is moving; the client vanishes.
    let moving = state.try_iter().last().unwrap();
    assert!(moving.1 > 0.2 && moving.2, "{moving:?}");
    drop(sock);
    std::thread::sleep(Duration::from_millis(1200));
    let samples: Vec<_> = state.try_iter().collect();
    let last = samples.last().unwrap();
    assert_eq!(last.1, 0.0, "stopped after the client left");
    assert!(!last.2, "motors off");
    // The controller ended the session (motors off, stop) within one SIP cycle of the
    // drop: `moving` was read just before it.
    let off_at = samples.iter().find(|s| !s.2).expect("motors went off").0;
    assert!(
        off_at <= moving.0 + 100 + 50,
        "motors off {} ms after the drop",
        off_at - moving.0
    );
    // A new client can connect after the last one left.
    let mut node2 = Node::<Fx>::new(NodeConfig::new(1, WorldPose::default(), SIM_KEY));
    let mut sock2 = client(ports[0]);
    drive(&mut node2, &mut sock2, t0, 5.0, |n| n.link().is_ready());
    assert!(node2.link().is_ready());
    // The other robot was never taken over: its internal firmware is holding position.
    stop.send(()).unwrap();
}

/// Robot 1 of `case1-consensus` runs outside (`external`, so no internal stand-in runs
/// under its id first): ARIA on one socket, its radio on another (COBS-framed protocol
/// frames, as a radio modem on a UART carries them). Neither robot is given a goal; they
/// agree on them over the bridged radio, and robot 1 drives off.
#[test]
fn radio_socket_carries_consensus_between_an_external_and_an_internal_robot() {
    use protocol::stream::{StreamDecoder, encode_stream};
    let (ports_tx, ports_rx) = mpsc::channel();
    let (goal_tx, goal_rx) = mpsc::channel();
    let (stop_tx, stop_rx) = mpsc::channel::<()>();
    let server = std::thread::spawn(move || {
        let scenario = Scenario::load("case1-consensus").unwrap();
        let mission = host_sim::sim::mission(&scenario).unwrap();
        let mut sim = Sim::new(scenario, 1).unwrap();
        let opts = ServeOptions {
            port: 0,
            duration_s: Some(60.0),
            radio_port: Some(0),
            external: vec![1],
            ..ServeOptions::default()
        };
        let l = serve::bind(&sim, &opts).unwrap();
        let (aria, radio) = l.ports();
        ports_tx.send((aria[0], radio[0], mission)).unwrap();
        let stats = serve::run(&mut sim, l, &opts, |sim| {
            let _ = goal_tx.send(sim.brains[1].goal());
            stop_rx.try_recv().is_ok()
        });
        (stats.radio_in[0], stats.radio_out[0], stats.radio_bad[0])
    });
    let (aria_port, radio_port, mission) = ports_rx.recv().unwrap();
    let mut cfg = NodeConfig::new(1, WorldPose::default(), SIM_KEY);
    cfg.mission = Some(mission);
    let mut node = Node::<Fx>::new(cfg);
    // Robot 1 boots late, as a board does: robot 2 waits for it in round 0.
    std::thread::sleep(Duration::from_millis(1500));
    let mut aria = client(aria_port);
    let mut radio = client(radio_port);
    // Line noise on the radio first: it costs at most the frame it lands in.
    radio.write_all(&[0x13, 0x37, 0x00]).unwrap();
    let t0 = Wall::now();
    let mut decoder = StreamDecoder::new();
    let mut buf = [0u8; 2048];
    let mut enc = [0u8; 512];
    while t0.elapsed() < Duration::from_secs(20) && node.phase() != Phase::Driving {
        let now = Instant::from_millis(t0.elapsed().as_millis() as u64);
        while let Ok(n) = aria.read(&mut buf) {
            if n == 0 {
                break;
            }
            node.handle_aria(now, &buf[..n]);
        }
        while let Ok(n) = radio.read(&mut buf) {
            if n == 0 {
                break;
            }
            decoder.feed_each(&buf[..n], |f| {
                if let Ok(frame) = f {
                    node.handle_radio(now, frame);
                }
            });
        }
        let n = node.poll_aria(now, &mut buf);
        aria.write_all(&buf[..n]).unwrap();
        while let Some(n) = node.poll_radio(now, &mut buf).unwrap() {
            let m = encode_stream(&buf[..n], &mut enc).unwrap();
            radio.write_all(&enc[..m]).unwrap();
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    stop_tx.send(()).unwrap();
    let internal_goal = goal_rx.try_iter().last().flatten();
    let (to_air, from_air, bad) = server.join().unwrap();
    let goal = node.goal().expect("robot 1 agreed a goal");
    assert!(
        (goal.x_mm - 5000).abs() <= 2 && goal.y_mm.abs() <= 2,
        "robot 1's goal {goal:?}"
    );
    let g2 = internal_goal.expect("robot 2 agreed a goal");
    assert!(
        g2.x_mm.abs() <= 2 && g2.y_mm.abs() <= 2,
        "robot 2's goal {g2:?}"
    );
    assert_eq!(node.phase(), Phase::Driving);
    assert!(node.stats().frames_in > 0 && to_air > 0 && from_air > 0);
    assert_eq!(bad, 1, "the noise before the first frame is one bad frame");
}
