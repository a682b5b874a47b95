//! No input makes a Node panic: random ARIA bytes, random radio frames, random times, in
//! both number types.
#![allow(missing_docs)]

use firmware::math::{Fx, Real};
use firmware::node::{Node, NodeConfig, WorldPose};
use firmware::time::Instant;
use host_sim::sim::{SIM_KEY, mission};
use proptest::prelude::*;
use proptest::test_runner::{Config, RngSeed};

fn cfg() -> Config {
    Config {
        cases: 200,
        rng_seed: RngSeed::Fixed(0x0DE),
        failure_persistence: None,
        ..Config::default()
    }
}

fn drive<R: Real>(chunks: &[(u16, bool, Vec<u8>)]) {
    let s = host_sim::scenario::Scenario::load("case3").unwrap();
    let mut c = NodeConfig::new(
        2,
        WorldPose {
            x_mm: 1000,
            y_mm: 5000,
            th_mrad: 0,
        },
        SIM_KEY,
    );
    c.mission = mission(&s);
    let mut node = Node::<R>::new(c);
    let mut t = 0u64;
    let mut out = [0u8; 512];
    for (dt, radio, bytes) in chunks {
        t += u64::from(*dt);
        let now = Instant::from_millis(t);
        if *radio {
            node.handle_radio(now, bytes);
        } else {
            node.handle_aria(now, bytes);
        }
        node.poll_aria(now, &mut out);
        while node.poll_radio(now, &mut out).unwrap().is_some() {}
        let _ = node.poll_at();
    }
}

proptest! {
    #![proptest_config(cfg())]

    #[test]
    fn random_inputs_never_panic(
        chunks in prop::collection::vec((0u16..3000, any::<bool>(), prop::collection::vec(any::<u8>(), 0..300)), 1..40)
    ) {
        drive::<Fx>(&chunks);
        drive::<f32>(&chunks);
    }
}

/// Connect to a simulated Pioneer, then feed checksum-valid SIPs with random fields
/// (positions, speeds, flags, sonar numbers and ranges): the control path sees them all.
/// dt, x/y, θ, left/right wheel, stall bits, flags, sonar (number, range).
type RandomSip = (u16, [u16; 2], i16, [i16; 2], u16, u16, Vec<(u8, u16)>);

fn drive_sips<R: Real>(sips: &[RandomSip]) {
    use firmware::wire::{Flags, Sip, SonarReading, StallBumpers};
    use host_sim::arcos::{OdometryNoise, SimPioneer};
    let mut c = NodeConfig::new(1, WorldPose::default(), SIM_KEY);
    c.goal = Some(protocol::PointMm {
        x_mm: 3000,
        y_mm: 1000,
    });
    let mut node = Node::<R>::new(c);
    let mut p = SimPioneer::new(
        &firmware::model::P3DX_SH,
        "fuzz",
        OdometryNoise::default(),
        1,
    );
    let mut out = [0u8; 512];
    let mut t = 0u64;
    while t < 1500 {
        let now = Instant::from_millis(t);
        let n = node.poll_aria(now, &mut out);
        p.receive(now, &out[..n]);
        p.step(now, 0.01);
        p.poll_sip(now);
        node.handle_aria(now, &p.take_output());
        t += 10;
    }
    assert!(node.link().is_ready());
    for (dt, xy, th, lr, stall, flags, sonar) in sips {
        t += u64::from(*dt % 400);
        let now = Instant::from_millis(t);
        let mut sip = Sip {
            xpos: xy[0],
            ypos: xy[1],
            thpos_4096: *th,
            left_vel_mm_s: lr[0],
            right_vel_mm_s: lr[1],
            stall_bumpers: StallBumpers(*stall),
            flags: Flags(*flags),
            ..Sip::default()
        };
        for &(number, range_mm) in sonar.iter().take(32) {
            let _ = sip.sonar.push(SonarReading { number, range_mm });
        }
        let mut buf = [0u8; 256];
        let n = sip.emit(&mut buf).unwrap();
        node.handle_aria(now, &buf[..n]);
        node.poll_aria(now, &mut out);
        while node.poll_radio(now, &mut out).unwrap().is_some() {}
    }
}

proptest! {
    #![proptest_config(cfg())]

    #[test]
    fn random_sips_never_panic(
        sips in prop::collection::vec(
            (any::<u16>(), any::<[u16; 2]>(), any::<i16>(), any::<[i16; 2]>(), any::<u16>(), any::<u16>(),
             prop::collection::vec((any::<u8>(), any::<u16>()), 0..20)),
            1..30,
        )
    ) {
        drive_sips::<Fx>(&sips);
        drive_sips::<f32>(&sips);
    }
}
