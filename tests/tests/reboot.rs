//! A robot that reboots (a brown-out) while its peers keep running: with the boot epoch
//! from its flash log (`firmware::boot`) the peers accept its frames at once; with a
//! fixed epoch (what the Pico used to do) they refuse them as replays, counted by cause.
#![allow(missing_docs)]

use firmware::boot;
use firmware::math::Fx;
use firmware::node::{Node, NodeConfig, WorldPose};
use firmware::time::Instant;
use host_sim::sim::SIM_KEY;
use protocol::{Error, MAX_FRAME_LEN, Mission, PointMm};

/// Two robots that hear each other, a formation 1 m apart.
fn mission() -> Mission {
    let mut m = Mission::of_robots(1, &[1, 2]);
    m.adjacency_milli[0][1] = 1000;
    m.adjacency_milli[1][0] = 1000;
    m.offsets_mm[1] = PointMm {
        x_mm: 1000,
        y_mm: 0,
    };
    m
}

fn node(id: u8, epoch: u16) -> Node<Fx> {
    let start = WorldPose {
        x_mm: i32::from(id) * 2000,
        y_mm: 0,
        th_mrad: 0,
    };
    let mut cfg = NodeConfig::new(id, start, SIM_KEY);
    cfg.mission = Some(mission());
    cfg.epoch = epoch;
    Node::new(cfg)
}

/// One boot of a robot whose flash holds `region`: the epoch it may use.
fn boot_epoch(region: &mut [u8]) -> u16 {
    let plan = boot::plan(region).expect("a good region");
    if let Some(s) = plan.erase {
        region[s * boot::SECTOR_LEN..(s + 1) * boot::SECTOR_LEN].fill(0xFF);
    }
    let at = plan.page_offset();
    for (d, s) in region[at..at + boot::PAGE_LEN]
        .iter_mut()
        .zip(plan.page_bytes())
    {
        *d &= s;
    }
    assert!(plan.confirmed(region));
    plan.epoch
}

/// Run both robots' radios for `ms`, every 10 ms, each hearing the other. `b_t0` is
/// when robot b booted (its clock starts there).
fn exchange(a: &mut Node<Fx>, b: &mut Node<Fx>, from_ms: u64, ms: u64, b_t0: u64) {
    let mut buf = [0u8; MAX_FRAME_LEN];
    for t in (from_ms..from_ms + ms).step_by(10) {
        let (ta, tb) = (Instant::from_millis(t), Instant::from_millis(t - b_t0));
        while let Some(n) = a.poll_radio(ta, &mut buf).unwrap() {
            b.handle_radio(tb, &buf[..n]);
        }
        while let Some(n) = b.poll_radio(tb, &mut buf).unwrap() {
            a.handle_radio(ta, &buf[..n]);
        }
    }
}

/// What robot a made of robot b's frames after b rebooted: (accepted, refused as replays).
fn after_reboot(fixed_epoch: bool) -> (u32, u32) {
    let mut flash_a = vec![0xFF; 2 * boot::SECTOR_LEN];
    let mut flash_b = vec![0xFF; 2 * boot::SECTOR_LEN];
    let mut a = node(1, boot_epoch(&mut flash_a));
    let mut b = node(2, boot_epoch(&mut flash_b));
    exchange(&mut a, &mut b, 0, 6000, 0);
    assert_eq!(a.stats().frames_refused, 0);
    let before = a.stats();
    // Brown-out at 6 s: robot b starts again from nothing but its flash.
    let epoch = if fixed_epoch {
        1
    } else {
        boot_epoch(&mut flash_b)
    };
    let mut b = node(2, epoch);
    exchange(&mut a, &mut b, 6000, 3000, 6000);
    let after = a.stats();
    let replays = Error::Replayed.index();
    (
        after.frames_in - before.frames_in,
        after.refused_by_cause[replays] - before.refused_by_cause[replays],
    )
}

#[test]
fn a_rebooted_robot_is_heard_by_peers_that_kept_running() {
    let (accepted, replays) = after_reboot(false);
    assert_eq!(replays, 0);
    // b sends its state and consensus rounds several times a second.
    assert!(
        accepted >= 10,
        "{accepted} frames accepted after the reboot"
    );
}

#[test]
fn a_fixed_boot_epoch_is_refused_as_a_replay_and_counted() {
    let (accepted, replays) = after_reboot(true);
    assert_eq!(
        accepted, 0,
        "frames under a reused epoch must not be accepted"
    );
    assert!(replays >= 10, "{replays} replays counted");
}

#[test]
fn the_flash_log_counts_boots() {
    let mut flash = vec![0x00; 2 * boot::SECTOR_LEN];
    let epochs: Vec<u16> = (0..20).map(|_| boot_epoch(&mut flash)).collect();
    assert_eq!(epochs, (1..=20).collect::<Vec<u16>>());
}
