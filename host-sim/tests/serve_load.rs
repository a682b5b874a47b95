//! `serve` under hostile load (`host_sim::load`, shortened): the server stays up, the
//! connected robots keep sending SIPs, forged and replayed radio frames are refused by the
//! robots' firmware and counted by cause; and a client that floods its socket cannot grow
//! the server's queue past its bound. (The full 64-client, 60 s figures are a benchmark:
//! `host-sim load`, in docs/PERFORMANCE.md.)
#![allow(missing_docs)]

use std::io::{Read, Write};
use std::net::TcpStream;
use std::sync::mpsc;
use std::time::{Duration, Instant as Wall};

use host_sim::load::{LoadOptions, run};
use host_sim::scenario::Scenario;
use host_sim::serve::{self, ServeOptions};
use host_sim::sim::Sim;

#[test]
fn serve_survives_hostile_clients_and_refuses_forged_and_replayed_frames() {
    let rep = run(&LoadOptions {
        clients: 12,
        duration_s: 8.0,
        seed: 7,
    })
    .unwrap();
    assert!(rep.sessions >= 3, "{rep:#?}");
    assert!(rep.sips >= 50, "{rep:#?}");
    // Liveness, not a timing figure: no session lost its SIPs for a second.
    assert!(rep.sip_gap_ms[2] < 1000, "{rep:#?}");
    assert!(rep.garbage_bytes > 0 && rep.half_packets > 0, "{rep:#?}");
    assert!(rep.forged_frames > 0 && rep.replayed_frames > 0, "{rep:#?}");
    let by = |c: &str| rep.refused_by_cause.get(c).copied().unwrap_or(0);
    assert!(by("bad_tag") > 0, "forged frames refused: {rep:#?}");
    assert!(by("replayed") > 0, "replays refused: {rep:#?}");
}

#[test]
fn a_flooding_client_is_bounded_and_still_gets_sips() {
    let text = "name = \"flood\"\ntime_limit_s = 600\n[[robots]]\nid = 1\nmodel = \"p3dx-sh\"\nstart = [0.0, 0.0, 0.0]\ngoal = [0.0, 0.0]\n";
    let (ports_tx, ports_rx) = mpsc::channel();
    let server = std::thread::spawn(move || {
        let mut sim = Sim::new(Scenario::from_toml(text).unwrap(), 1).unwrap();
        let opts = ServeOptions {
            port: 0,
            duration_s: Some(6.0),
            ..ServeOptions::default()
        };
        let listeners = serve::bind(&sim, &opts).unwrap();
        ports_tx.send(listeners.ports().0).unwrap();
        serve::run(&mut sim, listeners, &opts, |_| false)
    });
    let port = ports_rx.recv().unwrap()[0];
    let mut sock = TcpStream::connect(("127.0.0.1", port)).unwrap();
    sock.set_read_timeout(Some(Duration::from_millis(5)))
        .unwrap();
    // SYNC0, SYNC1, SYNC2, OPEN: the robot sends SIPs from then on.
    for p in [
        &[0xFA, 0xFB, 0x03, 0x00, 0x00, 0x00][..],
        &[0xFA, 0xFB, 0x03, 0x01, 0x00, 0x01],
        &[0xFA, 0xFB, 0x03, 0x02, 0x00, 0x02],
        &[0xFA, 0xFB, 0x03, 0x01, 0x00, 0x01],
    ] {
        sock.write_all(p).unwrap();
        std::thread::sleep(Duration::from_millis(50));
    }
    // Then 4 MB of bytes that are no packets, as fast as the socket takes them, reading
    // what the robot sends in between.
    let junk = vec![0x55u8; 64 * 1024];
    let mut received = 0usize;
    let mut buf = [0u8; 8192];
    let t0 = Wall::now();
    let mut written = 0usize;
    while written < 4 << 20 && t0.elapsed() < Duration::from_secs(4) {
        sock.set_nonblocking(true).unwrap();
        if let Ok(n) = sock.write(&junk) {
            written += n;
        }
        sock.set_nonblocking(false).unwrap();
        if let Ok(n) = sock.read(&mut buf) {
            received += n;
        }
    }
    let before = received;
    let t1 = Wall::now();
    while t1.elapsed() < Duration::from_millis(800) {
        if let Ok(n) = sock.read(&mut buf) {
            received += n;
        }
    }
    drop(sock);
    let stats = server.join().unwrap();
    assert!(written >= 1 << 20, "wrote {written} bytes");
    assert!(stats.bytes_dropped[0] > 0, "{stats:?}");
    assert!(stats.max_queued_bytes <= 64 * 1024, "{stats:?}");
    // SIPs (about 60 bytes each, 10 a second) kept coming after the flood.
    assert!(
        received - before >= 300,
        "{} bytes after the flood",
        received - before
    );
}
