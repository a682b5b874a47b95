//! The paper's experiments, end to end: firmware Nodes driving simulated Pioneers over
//! ARIA bytes, talking over a simulated radio, judged with paper.md §2's numbers.
#![allow(missing_docs)]

use host_sim::report::{Report, trace_csv};
use host_sim::scenario::Scenario;
use host_sim::sim::Sim;

fn run(s: Scenario, seed: u64) -> (Report, Sim) {
    let mut sim = Sim::new(s, seed).expect("scenario builds");
    sim.run(|_| {});
    (Report::of(&sim, 1.0), sim)
}

fn run_named(name: &str) -> (Report, Sim) {
    let s = Scenario::load(name).expect("shipped scenario");
    let seed = s.seed;
    run(s, seed)
}

fn assert_goals(r: &Report, want: &[[f64; 2]]) {
    for (robot, w) in r.robots.iter().zip(want) {
        // The report's goal is the central computation; the robot's own goal came from
        // the distributed agreement (rounded to the mm it drives to).
        assert!(
            (robot.goal[0] - w[0]).abs() < 1e-4 && (robot.goal[1] - w[1]).abs() < 1e-4,
            "{robot:?}"
        );
        if let Some(a) = robot.agreed_goal {
            assert!(
                (a[0] - w[0]).abs() <= 1e-3 && (a[1] - w[1]).abs() <= 1e-3,
                "agreed {a:?} vs {w:?}"
            );
        }
        assert!(
            robot.final_error_m <= 0.10,
            "robot {} ended {:.3} m off",
            robot.id,
            robot.final_error_m
        );
    }
}

#[test]
fn rendezvous_reaches_the_consensus_goals() {
    let (r, _) = run_named("rendezvous");
    assert!(r.success, "{}", r.summary());
    assert_goals(&r, &[[0.5833, 1.9003], [1.3333, 3.1993], [2.0833, 1.9003]]);
}

#[test]
fn cycle_and_unbalanced_graphs() {
    let base = Scenario::load("rendezvous").unwrap();
    let mut cycle = base.clone();
    cycle.formation.as_mut().unwrap().graph = host_sim::scenario::GraphKind::Cycle;
    let (r, _) = run(cycle, 1);
    assert!(r.success, "{}", r.summary());
    assert_goals(&r, &[[0.5833, 1.9003], [1.3333, 3.1993], [2.0833, 1.9003]]);
    // The cycle plus 1→3 moves the centre (w = (0.5, 0.25, 0.25)).
    let mut unbalanced = base;
    let f = unbalanced.formation.as_mut().unwrap();
    f.graph = host_sim::scenario::GraphKind::Edges;
    f.edges = vec![[1, 2], [2, 3], [3, 1], [1, 3]];
    let (r, _) = run(unbalanced, 1);
    assert!(r.success, "{}", r.summary());
    assert_goals(&r, &[[0.4375, 1.4253], [1.1875, 2.7243], [1.9375, 1.4253]]);
}

#[test]
fn hand_position_rendezvous() {
    let (r, _) = run_named("hand-position");
    assert!(r.success, "{}", r.summary());
    // Hand points end in the triangle centred on the mean of h(0) − δ.
    assert_goals(&r, &[[0.6833, 1.9003], [1.4333, 3.1993], [2.1833, 1.9003]]);
}

#[test]
fn case1_head_on_swap() {
    let (r, _) = run_named("case1");
    assert!(r.success, "{}", r.summary());
    assert_eq!(r.collisions, 0);
    assert!(r.min_robot_clearance_m.unwrap() > 0.0);
    assert_goals(&r, &[[5.0, 0.0], [0.0, 0.0]]);
    // The paper saw the robots start avoiding each other about 1.5 m apart.
    let [_, d] = r.first_avoidance.expect("the robots avoided each other");
    assert!((1.0..=2.0).contains(&d), "first avoidance {d:.2} m apart");
}

#[test]
fn case2_consensus_box_and_crossing() {
    let (r, _) = run_named("case2");
    assert!(r.success, "{}", r.summary());
    assert_eq!(r.collisions, 0);
    assert_goals(&r, &[[2.0833, 1.9003], [1.3333, 3.1993], [0.5833, 1.9003]]);
}

#[test]
fn case3_two_boxes() {
    let (r, _) = run_named("case3");
    assert!(r.success, "{}", r.summary());
    assert_eq!(r.collisions, 0);
    assert!(r.min_obstacle_clearance_m.unwrap() > 0.0 && r.min_robot_clearance_m.unwrap() > 0.0);
    assert_goals(&r, &[[2.0833, 1.9003], [1.3333, 3.1993], [0.5833, 1.9003]]);
}

#[test]
fn same_seed_same_trace() {
    let a = run(Scenario::load("case3").unwrap(), 7).1;
    let b = run(Scenario::load("case3").unwrap(), 7).1;
    assert_eq!(trace_csv(&a), trace_csv(&b));
    // With noise on, the seed matters and still reproduces.
    let mut noisy = Scenario::load("case3").unwrap();
    noisy.noise.sonar_sigma_m = 0.01;
    noisy.radio.loss = 0.1;
    let a = run(noisy.clone(), 3).1;
    let b = run(noisy.clone(), 3).1;
    let c = run(noisy, 4).1;
    assert_eq!(trace_csv(&a), trace_csv(&b));
    assert_ne!(trace_csv(&a), trace_csv(&c));
}

#[test]
fn case3_survives_a_bad_serial_line_and_a_lossy_radio() {
    // 1 % corrupted and 1 % dropped serial bytes both ways, 30 % radio loss.
    for seed in 1..=5 {
        let mut s = Scenario::load("case3").unwrap();
        s.noise.serial_corrupt = 0.01;
        s.noise.serial_drop = 0.01;
        s.radio.loss = 0.3;
        s.radio.duplicate = 0.05;
        s.radio.jitter_ms = 30.0;
        let (r, sim) = run(s, seed);
        assert!(r.success, "seed {seed}: {}", r.summary());
        assert!(sim.serial_faults > 100, "the line really was bad");
        // Why the robots stopped on the way is in the report: SIPs lost for too long.
        assert!(
            r.robots
                .iter()
                .any(|r| r.faults.get("stale_sip").is_some_and(|&n| n > 0)),
            "{:?}",
            r.robots.iter().map(|r| &r.faults).collect::<Vec<_>>()
        );
        assert_eq!(r.false_arrivals, 0);
        assert_goals(&r, &[[2.0833, 1.9003], [1.3333, 3.1993], [0.5833, 1.9003]]);
    }
}

#[test]
fn a_false_arrival_is_counted_in_the_report() {
    // Odometry whose heading drifts 0.05 rad per metre: each robot believes it reached its
    // goal while it stands 0.6 m off it. The report must say so, not call it a success.
    let mut s = Scenario::load("case1").unwrap();
    s.noise.odometry_drift_rad_per_m = 0.05;
    let (r, _) = run(s, 1);
    assert!(!r.success);
    assert_eq!(r.false_arrivals, 2, "{}", r.summary());
    for robot in &r.robots {
        assert_eq!(robot.phase, "Arrived");
        assert!(
            robot.false_arrival && robot.final_error_m > 0.5,
            "{robot:?}"
        );
    }
    assert!(r.summary().contains("FALSE ARRIVALS: 2"));
    // Without the drift, none.
    let (r, _) = run(Scenario::load("case1").unwrap(), 1);
    assert!(r.success && r.false_arrivals == 0, "{}", r.summary());
}
