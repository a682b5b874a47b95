//! The fixed-point controller agrees with the float one on inputs recorded from real
//! simulated runs (the paper's cases 1–3): within 2 mm/s and 0.2 °/s.
#![allow(missing_docs)]

use firmware::avoid::{AvoidConfig, AvoidInput, Avoider};
use firmware::control::{Gains, Limits, Point, Pose};
use firmware::math::{Fx, Real};
use host_sim::scenario::Scenario;
use host_sim::sim::{RecordedInput, Sim};

fn avoider<R: Real>(model: &'static firmware::model::RobotModel, n: u8) -> Avoider<R> {
    let lim = Limits::paper();
    Avoider::new(model, AvoidConfig::paper(n), Gains::paper(), lim)
}

fn input<R: Real>(r: &RecordedInput, q: impl Fn(f64) -> R) -> AvoidInput<R> {
    let s = r.scalars;
    AvoidInput {
        pose: Pose {
            x_m: q(s[0]),
            y_m: q(s[1]),
            th_rad: q(s[2]),
        },
        goal: Point {
            x_m: q(s[3]),
            y_m: q(s[4]),
        },
        vel_m_s: q(s[5]),
        range_m: r.ranges.map(|v| v.map(&q)),
        driven_m: q(s[6]),
    }
}

#[test]
fn fixed_point_agrees_with_float_on_recorded_inputs() {
    let mut samples = 0;
    let mut avoiding = 0;
    let (mut worst_v, mut worst_w) = (0.0f64, 0.0f64);
    for name in ["case1", "case2", "case3"] {
        let mut sim = Sim::new(Scenario::load(name).unwrap(), 1).unwrap();
        // One replay per control tick (every 100 ms), through the whole run.
        let mut last: Vec<Option<RecordedInput>> = vec![None; sim.robots.len()];
        while sim.now_ms < 40_000 {
            sim.step();
            for (k, r) in sim.robots.iter().enumerate() {
                let rec = sim.brains[k].recorded_input();
                if rec.is_none() || rec == last[k] {
                    continue;
                }
                last[k] = rec;
                let rec = rec.unwrap();
                // Fresh controllers each time: the same (empty) held state on both sides.
                let f = avoider::<f32>(r.model, r.id).step(&input(&rec, |v| v as f32));
                let x = avoider::<Fx>(r.model, r.id).step(&input(&rec, Fx::from_f64));
                samples += 1;
                if f.mu.front > 0.0 {
                    avoiding += 1;
                }
                assert_eq!(
                    f.side, x.side,
                    "{name}: discrete decisions differ at {rec:?}"
                );
                let dv = (f64::from(f.cmd.vel_m_s) - x.cmd.vel_m_s.to_f64()).abs();
                let dw = (f64::from(f.cmd.rot_vel_rad_s) - x.cmd.rot_vel_rad_s.to_f64()).abs();
                worst_v = worst_v.max(dv);
                worst_w = worst_w.max(dw);
                assert!(dv <= 0.002, "{name}: v differs by {dv} m/s at {rec:?}");
                assert!(
                    dw <= 0.2f64.to_radians(),
                    "{name}: ω differs by {dw} rad/s at {rec:?}"
                );
            }
        }
    }
    println!(
        "{samples} samples ({avoiding} with a front obstacle): worst |Δv| {:.3} mm/s, |Δω| {:.4} °/s",
        worst_v * 1000.0,
        worst_w.to_degrees()
    );
    assert!(
        samples > 1000 && avoiding > 50,
        "{samples} samples, {avoiding} avoiding"
    );
}
