//! `host-sim drive` and `serve` as real processes over real sockets and a real
//! pseudo-terminal: drive --tcp against serve reaches its goal; two drive processes agree
//! on consensus goals over UDP; the serial path (the real serial-port code) drives a
//! simulated Pioneer on a pty, through garbage on the line.
#![allow(missing_docs)]

use std::io::{Read, Write};
use std::net::{TcpListener, UdpSocket};
use std::os::fd::AsRawFd;
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant as Wall};

use firmware::time::Instant;
use host_sim::arcos::{OdometryNoise, SimPioneer};

const BIN: &str = env!("CARGO_BIN_EXE_host-sim");

const TWO: &str = r#"
name = "two"
time_limit_s = 600
[[robots]]
id = 1
model = "p3dx-sh"
start = [0.0, 0.0, 0.0]
[[robots]]
id = 2
model = "p3dx-sh"
start = [0.0, 3.0, 0.0]
[formation]
offsets = [[0.0, 0.0], [0.0, 1.0]]
graph = "complete"
"#;

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("host-sim-test-{}-{name}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// A TCP port that was free a moment ago (two consecutive robots' ports).
fn free_tcp_pair() -> u16 {
    for _ in 0..50 {
        let a = TcpListener::bind("127.0.0.1:0").unwrap();
        let p = a.local_addr().unwrap().port();
        if p < 65000 && TcpListener::bind(("127.0.0.1", p + 1)).is_ok() {
            return p;
        }
    }
    panic!("no free port pair");
}

fn free_udp() -> u16 {
    UdpSocket::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

struct Kill(Child);
impl Drop for Kill {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn serve(scenario: &std::path::Path, port: u16) -> Kill {
    let child = Command::new(BIN)
        .args([
            "serve",
            scenario.to_str().unwrap(),
            "--port",
            &port.to_string(),
            "--duration",
            "60",
        ])
        .stdout(Stdio::null())
        .spawn()
        .unwrap();
    // Wait until it listens.
    let t = Wall::now();
    while std::net::TcpStream::connect(("127.0.0.1", port + 1)).is_err() {
        assert!(t.elapsed() < Duration::from_secs(10), "serve did not start");
        std::thread::sleep(Duration::from_millis(20));
    }
    // That probe connection was a client of robot 2; it has left again.
    std::thread::sleep(Duration::from_millis(100));
    Kill(child)
}

fn report(dir: &std::path::Path, id: u8) -> serde_json::Value {
    let text = std::fs::read_to_string(dir.join(format!("two-robot{id}.json"))).unwrap();
    serde_json::from_str(&text).unwrap()
}

/// A scratch folder holding the two-robot scenario, and `serve` running it on a free
/// port pair (stopped when the last value is dropped).
fn serve_two(name: &str) -> (PathBuf, PathBuf, u16, Kill) {
    let dir = tmp(name);
    let sc = dir.join("two.toml");
    std::fs::write(&sc, TWO).unwrap();
    let port = free_tcp_pair();
    let server = serve(&sc, port);
    (dir, sc, port, server)
}

/// A drive that runs but does not arrive in time is a failed run (exit 1), not bad
/// input (exit 2).
#[test]
fn a_drive_that_does_not_arrive_exits_1() {
    let (dir, sc, port, _server) = serve_two("short");
    let out = Command::new(BIN)
        .args(["drive", sc.to_str().unwrap(), "--id", "1", "--tcp"])
        .arg(format!("127.0.0.1:{port}"))
        .args(["--duration", "2", "--out", dir.to_str().unwrap()])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(err.contains("the robot did not arrive"), "{err}");
    assert_eq!(report(&dir, 1)["success"], false);
}

#[test]
fn two_drive_processes_agree_over_udp_and_reach_their_goals_through_serve() {
    let (dir, sc, port, _server) = serve_two("udp");
    let (u1, u2) = (free_udp(), free_udp());
    // Both laptops hold the fleet's key file (not the public simulation key).
    let key = dir.join("fleet.key");
    std::fs::write(&key, [0x11u8; 32]).unwrap();
    let spawn = |id: u8, tcp: u16, me: u16, peer: u16| {
        Command::new(BIN)
            .args([
                "drive",
                sc.to_str().unwrap(),
                "--id",
                &id.to_string(),
                "--tcp",
                &format!("127.0.0.1:{tcp}"),
                "--udp",
                &format!("127.0.0.1:{me}"),
                "--peer",
                &format!("127.0.0.1:{peer}"),
                "--duration",
                "40",
                "--out",
                dir.to_str().unwrap(),
                "--key-file",
                key.to_str().unwrap(),
            ])
            .stdout(Stdio::null())
            .spawn()
            .unwrap()
    };
    let mut a = spawn(1, port, u1, u2);
    let mut b = spawn(2, port + 1, u2, u1);
    assert!(a.wait().unwrap().success(), "robot 1 did not arrive");
    assert!(b.wait().unwrap().success(), "robot 2 did not arrive");
    // The central answer: the centre of (0,0) − δ1 and (0,3) − δ2 is (0, 1).
    for (id, want) in [(1u8, [0.0, 1.0]), (2, [0.0, 2.0])] {
        let top = report(&dir, id);
        assert_eq!(top["success"], true);
        let r = &top["robots"][0];
        assert_eq!(r["reached"], true);
        let g = &r["goal"];
        assert!(
            (g[0].as_f64().unwrap() - want[0]).abs() < 1e-3
                && (g[1].as_f64().unwrap() - want[1]).abs() < 1e-3,
            "robot {id} goal {g}"
        );
        assert!(r["final_error_m"].as_f64().unwrap() <= 0.10);
        assert!(
            top["radio_frames"][0].as_u64().unwrap() > 10,
            "robot {id} heard its neighbour"
        );
    }
}

#[test]
fn drive_over_a_serial_line_with_garbage() {
    use nix::pty::openpty;
    let dir = tmp("serial");
    let sc = dir.join("one.toml");
    std::fs::write(
        &sc,
        "name = \"two\"\ntime_limit_s = 60\n[[robots]]\nid = 1\nmodel = \"p3dx-sh\"\nstart = [0.0, 0.0, 0.0]\ngoal = [1.5, 0.5]\n",
    )
    .unwrap();
    let pty = openpty(None, None).unwrap();
    let slave = nix::unistd::ttyname(&pty.slave).unwrap();
    // Raw mode on the master's side so bytes pass untouched.
    let mut t = nix::sys::termios::tcgetattr(&pty.slave).unwrap();
    nix::sys::termios::cfmakeraw(&mut t);
    nix::sys::termios::tcsetattr(&pty.slave, nix::sys::termios::SetArg::TCSANOW, &t).unwrap();
    let flags = nix::fcntl::fcntl(pty.master.as_raw_fd(), nix::fcntl::FcntlArg::F_GETFL).unwrap();
    nix::fcntl::fcntl(
        pty.master.as_raw_fd(),
        nix::fcntl::FcntlArg::F_SETFL(
            nix::fcntl::OFlag::from_bits_truncate(flags) | nix::fcntl::OFlag::O_NONBLOCK,
        ),
    )
    .unwrap();
    let mut master = std::fs::File::from(pty.master);
    let log = dir.join("bytes.log");
    let key = dir.join("fleet.key");
    std::fs::write(
        &key,
        "00112233445566778899aabbccddeeff\n00112233445566778899aabbccddeeff\n",
    )
    .unwrap();
    let mut child = Kill(
        Command::new(BIN)
            .args([
                "drive",
                sc.to_str().unwrap(),
                "--serial",
                slave.to_str().unwrap(),
                "--baud",
                "38400",
                "--duration",
                "40",
                "--out",
                dir.to_str().unwrap(),
                "--log-bytes",
                log.to_str().unwrap(),
                "--key-file",
                key.to_str().unwrap(),
            ])
            .stdout(Stdio::null())
            .spawn()
            .unwrap(),
    );
    // The simulated Pioneer on the other end of the line, in real time.
    let mut p = SimPioneer::new(
        &firmware::model::P3DX_SH,
        "serial",
        OdometryNoise::default(),
        1,
    );
    let t0 = Wall::now();
    let mut buf = [0u8; 4096];
    let mut last_ms = 0;
    let mut garbage_sent = 0;
    let status = loop {
        if let Some(s) = child.0.try_wait().unwrap() {
            break s;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(45),
            "drive did not finish"
        );
        let ms = t0.elapsed().as_millis() as u64;
        while let Ok(n) = master.read(&mut buf) {
            if n == 0 {
                break;
            }
            p.receive(Instant::from_millis(ms), &buf[..n]);
        }
        while last_ms + 10 <= ms {
            last_ms += 10;
            let now = Instant::from_millis(last_ms);
            let (v, w) = p.step(now, 0.01);
            p.integrate_odometry(v, w, 0.01);
            for d in p.sonar_due(now) {
                p.record_sonar(d, 5000);
            }
            p.poll_sip(now);
        }
        let mut out = p.take_output();
        // Every second, garbage and a half packet on the line.
        if ms / 1000 > garbage_sent {
            garbage_sent = ms / 1000;
            out.splice(0..0, [0x13, 0xFA, 0xFB, 0x40, 0x32, 0x00, 0xFA]);
        }
        if !out.is_empty() {
            let _ = master.write_all(&out);
        }
        std::thread::sleep(Duration::from_millis(2));
    };
    assert!(
        status.success(),
        "the robot did not arrive over the serial line"
    );
    let r = report(&dir, 1);
    assert_eq!(r["robots"][0]["reached"], true);
    assert!(
        r["bad_packets"].as_u64().unwrap() > 0,
        "garbage was counted"
    );
    // The recording decodes with `aria decode`.
    let out = Command::new(BIN)
        .args(["aria", "decode", "--from", "client"])
        .stdin(std::fs::File::open(&log).unwrap())
        .output()
        .unwrap();
    let text = String::from_utf8(out.stdout).unwrap();
    assert!(
        text.contains("Pulse") && text.contains("Enable(true)") && text.contains("Vel {"),
        "{}",
        &text[..text.len().min(2000)]
    );
}

/// `drive` will not steer a robot that may be real with the public simulation key, and
/// says why (exit 2, before it opens anything).
#[test]
fn drive_refuses_the_public_key_for_a_real_robot() {
    let dir = tmp("keys");
    let sc = dir.join("one.toml");
    std::fs::write(
        &sc,
        "name = \"one\"\ntime_limit_s = 60\n[[robots]]\nid = 1\nmodel = \"p3dx-sh\"\nstart = [0.0, 0.0, 0.0]\ngoal = [1.5, 0.5]\n",
    )
    .unwrap();
    let test_key = dir.join("test.key");
    std::fs::write(&test_key, [0x5Au8; 32]).unwrap();
    let short_key = dir.join("short.key");
    std::fs::write(&short_key, "00112233\n").unwrap();
    let cases: [(&[&str], &str); 4] = [
        (
            &["--serial", "/dev/ttyUSB7"],
            "refusing to drive serial port /dev/ttyUSB7 at 9600 baud with the public simulation key",
        ),
        (
            &["--tcp", "192.0.2.1:8101"],
            "refusing to drive TCP 192.0.2.1:8101 with the public simulation key",
        ),
        (
            &[
                "--serial",
                "/dev/ttyUSB7",
                "--key-file",
                test_key.to_str().unwrap(),
            ],
            "test.key: this is the public test key, which authenticates nothing",
        ),
        (
            &[
                "--tcp",
                "192.0.2.1:8101",
                "--key-file",
                short_key.to_str().unwrap(),
            ],
            "short.key: a key file holds 32 raw bytes or 64 hex digits; this one holds 8 bytes",
        ),
    ];
    for (args, want) in cases {
        let out = Command::new(BIN)
            .arg("drive")
            .arg(&sc)
            .args(args)
            .args(["--duration", "1", "--out", dir.to_str().unwrap()])
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {err}");
        assert!(err.contains(want), "{args:?}: {err}");
    }
}
