//! One robot's whole control tick (SIP bytes in → ARIA command bytes out) through the
//! firmware Node, in f32 and in Q16.16 fixed point, and the avoidance step alone.
#![allow(missing_docs)]

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use firmware::avoid::{AvoidConfig, AvoidInput, Avoider};
use firmware::control::{Gains, Limits, Point, Pose};
use firmware::math::{Fx, Real};
use firmware::model::P3DX_SH;
use firmware::node::{Node, NodeConfig, WorldPose};
use firmware::time::Instant;
use host_sim::arcos::{OdometryNoise, SimPioneer};
use host_sim::sim::SIM_KEY;
use protocol::PointMm;

/// Connect a Node to a simulated Pioneer and drive for 3 s with an echo ahead-left;
/// return the node and one SIP (with fresh sonar) to replay.
fn driving_node<R: Real>() -> (Node<R>, Vec<u8>, u64) {
    let mut cfg = NodeConfig::new(1, WorldPose::default(), SIM_KEY);
    cfg.goal = Some(PointMm {
        x_mm: 20_000,
        y_mm: 0,
    });
    let mut node = Node::<R>::new(cfg);
    let mut p = SimPioneer::new(&P3DX_SH, "bench", OdometryNoise::default(), 1);
    let mut buf = [0u8; 512];
    let mut last_sip = Vec::new();
    let mut t = 0;
    while t < 3000 {
        let now = Instant::from_millis(t);
        let n = node.poll_aria(now, &mut buf);
        p.receive(now, &buf[..n]);
        let (v, w) = p.step(now, 0.01);
        p.integrate_odometry(v, w, 0.01);
        for d in p.sonar_due(now) {
            p.record_sonar(d, if d == 2 { 1800 } else { 5000 });
        }
        p.poll_sip(now);
        let out = p.take_output();
        if out.len() > 40 {
            last_sip = out.clone();
        }
        node.handle_aria(now, &out);
        t += 10;
    }
    (node, last_sip, t)
}

fn bench_node<R: Real>(c: &mut Criterion, name: &str) {
    let (mut node, sip, mut t) = driving_node::<R>();
    let mut out = [0u8; 256];
    c.bench_function(name, |b| {
        b.iter(|| {
            // Each SIP arrives 100 ms after the last: a new control tick every time.
            t += 100;
            let now = Instant::from_millis(t);
            node.handle_aria(now, black_box(&sip));
            black_box(node.poll_aria(now, &mut out))
        })
    });
    assert!(
        node.stats().ticks > 100,
        "the benchmark really ran control ticks"
    );
}

fn avoid_input<R: Real>() -> AvoidInput<R> {
    let mut range_m = [Some(R::from_milli(5000)); 16];
    range_m[2] = Some(R::from_milli(900));
    range_m[3] = Some(R::from_milli(1100));
    range_m[0] = Some(R::from_milli(600));
    AvoidInput {
        pose: Pose {
            x_m: R::from_milli(1200),
            y_m: R::from_milli(300),
            th_rad: R::from_milli(400),
        },
        goal: Point {
            x_m: R::from_milli(2083),
            y_m: R::from_milli(1900),
        },
        vel_m_s: R::from_milli(300),
        range_m,
        driven_m: R::from_milli(1500),
    }
}

fn bench_avoid<R: Real>(c: &mut Criterion, name: &str) {
    let lim = Limits::paper();
    let gains = Gains::paper();
    let mut a = Avoider::new(&P3DX_SH, AvoidConfig::paper(1), gains, lim);
    let input = avoid_input::<R>();
    c.bench_function(name, |b| b.iter(|| black_box(a.step(black_box(&input)))));
}

fn benches(c: &mut Criterion) {
    bench_node::<Fx>(c, "node tick, fixed point (SIP in -> commands out)");
    bench_node::<f32>(c, "node tick, f32 (SIP in -> commands out)");
    bench_avoid::<Fx>(c, "avoidance step, fixed point");
    bench_avoid::<f32>(c, "avoidance step, f32");
}

criterion_group!(b, benches);
criterion_main!(b);
