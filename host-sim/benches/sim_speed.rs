//! Simulation speed: case 3 to the end, and circle swaps of 10, 100 and 1000 robots for a
//! fixed stretch of simulated time (the firmware in Q16.16, as scenarios default to, and
//! for 1000 robots also in f32); and ten 100-robot swaps side by side against one, for
//! what memory costs at 1000 robots. Prints the real-time factor and the wall-clock cost
//! per robot-tick (one robot, one 10 ms step: firmware, controller, sonar, physics), the
//! best of three runs.
//! `cargo bench -p host-sim --bench sim_speed`
#![allow(missing_docs)]

use std::time::Instant;

use host_sim::report::Report;
use host_sim::scenario::{Scenario, circle_swap};
use host_sim::sim::{STEP_MS, Sim};

/// jemalloc on Linux (see host-sim/Cargo.toml for why).
#[cfg(target_os = "linux")]
#[global_allocator]
static ALLOC: tikv_jemallocator::Jemalloc = tikv_jemallocator::Jemalloc;

/// Runs of each case: the best is reported (this machine's wall clock varies by tens of
/// percent from run to run; the best run is the one least disturbed). `SIM_SPEED_RUNS`
/// overrides it (1 for counting instructions under callgrind).
const RUNS: usize = 3;

fn runs() -> usize {
    std::env::var("SIM_SPEED_RUNS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(RUNS)
}

fn measure(label: &str, scenario: Scenario, sim_s: Option<f64>) {
    let n = scenario.robots.len();
    let mut best: Option<(f64, Sim)> = None;
    for _ in 0..runs() {
        let mut sim = Sim::new(scenario.clone(), 1).unwrap();
        let wall = Instant::now();
        match sim_s {
            None => sim.run(|_| {}),
            Some(s) => {
                while (sim.now_ms as f64) < s * 1000.0 {
                    sim.step();
                }
            }
        }
        let w = wall.elapsed().as_secs_f64();
        if best.as_ref().is_none_or(|b| w < b.0) {
            best = Some((w, sim));
        }
    }
    let Some((w, sim)) = best else { return };
    let sim_t = sim.now_ms as f64 / 1000.0;
    let robot_ticks = n as f64 * sim.now_ms as f64 / STEP_MS as f64;
    let r = Report::of(&sim, w);
    println!(
        "{label:<30} robots {n:>5}  simulated {sim_t:>6.1} s  wall {w:>7.3} s  {:>8.0}x real time  {:>7.2} µs per robot-tick  collisions {}  {}",
        sim_t / w,
        w * 1e6 / robot_ticks,
        r.collisions,
        if sim_s.is_none() {
            format!("success {}", r.success)
        } else {
            String::new()
        },
    );
}

fn main() {
    // `cargo bench` passes --bench; any other argument picks the cases whose label holds it
    // (`cargo bench -p host-sim --bench sim_speed -- 1000`), for profiling one of them.
    let filter: Vec<String> = std::env::args()
        .skip(1)
        .filter(|a| !a.starts_with("--"))
        .collect();
    let wanted = |label: &str| filter.is_empty() || filter.iter().any(|f| label.contains(f));
    let measure = |label: &str, scenario: fn() -> Scenario, sim_s: Option<f64>| {
        if wanted(label) {
            measure(label, scenario(), sim_s);
        }
    };
    measure(
        "case3 (to the end)",
        || Scenario::load("case3").unwrap(),
        None,
    );
    let ideal = |r: f64| 2.0 * r / 0.4;
    if wanted("circle10 full run") {
        let mut sim = Sim::new(circle_swap(10, 3.0, 120.0), 1).unwrap();
        sim.run(|_| {});
        let rep = Report::of(&sim, 1.0);
        println!(
            "circle10 full run: success {}, collisions {}, makespan {:?} s = {:.2} x the straight-line ideal {:.1} s",
            rep.success,
            rep.collisions,
            rep.makespan_s,
            rep.makespan_s.unwrap_or(f64::NAN) / ideal(3.0),
            ideal(3.0)
        );
    }
    measure(
        "circle swap, 10 robots",
        || circle_swap(10, 3.0, 120.0),
        Some(30.0),
    );
    measure(
        "circle swap, 100 robots",
        || circle_swap(100, 20.0, 300.0),
        Some(20.0),
    );
    measure(
        "circle swap, 1000 robots",
        || circle_swap(1000, 191.0, 1000.0),
        Some(10.0),
    );
    // The 100-robot swap's first 10 s alone and as ten such circles side by side (100 m
    // apart, so none sees another): the same work per robot-tick, at 100 and at 1000
    // robots' worth of memory.
    measure(
        "one 100-robot swap, 10 s",
        || circle_swap(100, 20.0, 300.0),
        Some(10.0),
    );
    measure(
        "ten 100-robot swaps, 10 s",
        || {
            let one = circle_swap(100, 20.0, 300.0);
            let mut s = one.clone();
            s.robots = (0..10)
                .flat_map(|g| {
                    one.robots.iter().map(move |r| {
                        let mut r = r.clone();
                        let dx = 100.0 * f64::from(g);
                        r.start[0] += dx;
                        if let Some(goal) = r.goal.as_mut() {
                            goal[0] += dx;
                        }
                        r
                    })
                })
                .collect();
            s
        },
        Some(10.0),
    );
    // The same with the f32 firmware (the Cortex-M4F build's number type).
    measure(
        "circle swap, 1000, f32 firmware",
        || {
            let mut s = circle_swap(1000, 191.0, 1000.0);
            s.controller.fixed_point = false;
            s
        },
        Some(10.0),
    );
}
