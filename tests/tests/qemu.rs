//! The flashed firmware, in QEMU: `firmware/board-qemu` built for thumbv7em (mps2-an386,
//! Cortex-M4F) runs robot 1 of the paper's case 1 (`case1-consensus`: the goals are not
//! given, the robots agree on them over the radio). Its Pioneer link is UART0 and its radio
//! UART1; QEMU connects both over loopback TCP to `host-sim serve`, which is robot 1's
//! Pioneer and the radio; robot 2 runs in host-sim. Together they agree on the goals and
//! complete case 1 with no contact. The board's cargo runner (`qemu-run.sh`) starts QEMU
//! and decodes the defmt log with `defmt-print`; the test reads that log.
//!
//! `cargo test -p tests --features qemu --test qemu` (needs qemu-system-arm and
//! defmt-print; it fails, never skips, without them). Every QEMU run sits under a timeout:
//! a faulted firmware spins forever.
#![cfg(feature = "qemu")]
#![allow(missing_docs)]

use std::os::unix::process::CommandExt;
use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant as Wall};

use host_sim::report::Report;
use host_sim::scenario::Scenario;
use host_sim::serve::{self, ServeOptions};
use host_sim::sim::Sim;

fn board_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../firmware/board-qemu")
}

#[test]
fn qemu_firmware_completes_case1_with_host_sim() {
    // Build the board binary (its own package, its own target).
    let status = Command::new(env!("CARGO"))
        .args(["build", "--release", "--quiet", "--target-dir", "target"])
        .current_dir(board_dir())
        .env_remove("RUSTFLAGS")
        .env_remove("CARGO_TARGET_DIR")
        .status()
        .expect("cargo");
    assert!(status.success(), "board-qemu did not build");
    let elf = board_dir().join("target/thumbv7em-none-eabihf/release/board-qemu");

    // host-sim serves case 1: robot 1's controller waits for QEMU, robot 2 is internal.
    let (port_tx, port_rx) = mpsc::channel();
    let (stop_tx, stop_rx) = mpsc::channel::<()>();
    let (report_tx, report_rx) = mpsc::channel();
    std::thread::spawn(move || {
        let mut sim = Sim::new(Scenario::load("case1-consensus").unwrap(), 1).unwrap();
        let opts = ServeOptions {
            port: 0,
            duration_s: Some(120.0),
            radio_port: Some(0),
            external: vec![1],
            ..ServeOptions::default()
        };
        let l = serve::bind(&sim, &opts).unwrap();
        let (aria, radio) = l.ports();
        port_tx.send((aria[0], radio[0])).unwrap();
        let stats = serve::run(&mut sim, l, &opts, |_| stop_rx.try_recv().is_ok());
        report_tx.send((Report::of(&sim, 1.0), stats)).unwrap();
    });
    let (port, radio_port) = port_rx.recv().unwrap();

    let t0 = Wall::now();
    // The board's cargo runner: QEMU with both UARTs on our ports, piped into defmt-print.
    let mut qemu = Command::new(board_dir().join("qemu-run.sh"))
        .arg(&elf)
        .env("PIONEER", format!("127.0.0.1:{port}"))
        .env("RADIO", format!("127.0.0.1:{radio_port}"))
        .process_group(0)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("qemu-run.sh");
    let status = loop {
        if let Some(s) = qemu.try_wait().unwrap() {
            break s;
        }
        if t0.elapsed() > Duration::from_secs(110) {
            // The runner's whole process group: the script, QEMU and defmt-print.
            let _ = Command::new("kill")
                .args(["-KILL", &format!("-{}", qemu.id())])
                .status();
            panic!("QEMU did not finish within 110 s");
        }
        std::thread::sleep(Duration::from_millis(100));
    };
    let out = {
        use std::io::Read;
        let mut s = String::new();
        qemu.stdout.take().unwrap().read_to_string(&mut s).unwrap();
        qemu.stderr.take().unwrap().read_to_string(&mut s).unwrap();
        s
    };
    println!("{out}");
    // Let robot 2 finish too, then stop the server.
    std::thread::sleep(Duration::from_secs(3));
    stop_tx.send(()).unwrap();
    let (report, stats) = report_rx.recv_timeout(Duration::from_secs(10)).unwrap();
    println!("{}", report.summary());
    assert!(
        !out.contains("is required"),
        "the QEMU suite needs its tools:\n{out}"
    );
    assert!(
        status.success(),
        "the firmware in QEMU did not report arrival:\n{out}"
    );
    // The defmt log, decoded: the link came up, the goal was agreed over the radio (the
    // board is not given one), and the robot drove, avoided robot 2 and arrived.
    for line in [
        "INFO  link: connected",
        "INFO  consensus: goal (5000 mm, 0 mm)",
        "INFO  phase Driving",
        "INFO  phase Avoiding",
        "INFO  phase Arrived",
    ] {
        assert!(out.contains(line), "no {line:?} in the log:\n{out}");
    }
    assert!(
        stats.radio_in[0] > 0 && stats.radio_out[0] > 0 && stats.radio_bad[0] == 0,
        "radio frames from/to QEMU: {} / {}, bad {}",
        stats.radio_in[0],
        stats.radio_out[0],
        stats.radio_bad[0]
    );
    assert_eq!(report.collisions, 0, "{}", report.summary());
    for r in &report.robots {
        assert!(
            r.final_error_m <= 0.10,
            "robot {} ended {:.3} m off",
            r.id,
            r.final_error_m
        );
    }
}
