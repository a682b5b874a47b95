//! The flashed firmware, in QEMU: `firmware/board-qemu` built for thumbv7em (mps2-an386,
//! Cortex-M4F) runs robot 1 of the paper's case 1 with its Pioneer link on UART0, which
//! QEMU connects over loopback TCP to `host-sim serve`; robot 2 runs in host-sim. Together
//! they complete case 1 with no contact.
//!
//! `cargo test -p tests --features qemu --test qemu` (needs qemu-system-arm). Every QEMU
//! run sits under a timeout: a faulted firmware spins forever.
#![cfg(feature = "qemu")]
#![allow(missing_docs)]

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
        let mut sim = Sim::new(Scenario::load("case1").unwrap(), 1).unwrap();
        let opts = ServeOptions {
            host: "127.0.0.1".into(),
            port: 0,
            duration_s: Some(120.0),
            speed: 1.0,
            log_bytes: None,
            radio_port: None,
        };
        let listeners = serve::bind(&sim, &opts).unwrap();
        port_tx
            .send(listeners.aria[0].local_addr().unwrap().port())
            .unwrap();
        serve::run(&mut sim, listeners, &opts, |_| stop_rx.try_recv().is_ok());
        report_tx.send(Report::of(&sim, 1.0)).unwrap();
    });
    let port = port_rx.recv().unwrap();

    let t0 = Wall::now();
    let mut qemu = Command::new("qemu-system-arm")
        .args(["-machine", "mps2-an386", "-nographic", "-monitor", "none"])
        .args(["-semihosting-config", "enable=on,target=native"])
        .args(["-serial", &format!("tcp:127.0.0.1:{port},nodelay=on")])
        .arg("-kernel")
        .arg(&elf)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("qemu-system-arm is required for the QEMU suite (apt-get install qemu-system-arm)");
    let status = loop {
        if let Some(s) = qemu.try_wait().unwrap() {
            break s;
        }
        if t0.elapsed() > Duration::from_secs(110) {
            let _ = qemu.kill();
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
    let report = report_rx.recv_timeout(Duration::from_secs(10)).unwrap();
    println!("{}", report.summary());
    assert!(
        status.success(),
        "the firmware in QEMU did not report arrival:\n{out}"
    );
    assert!(
        out.contains("phase Driving") && out.contains("phase Avoiding"),
        "{out}"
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
