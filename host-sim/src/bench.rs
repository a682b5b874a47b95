//! `host-sim bench`: the navigation suite. A fixed set of scenario families (circle
//! swaps, a crossing, doorways, a corridor, traps, random rooms and the paper's
//! scenarios), each run clean and with realistic sensor and odometry noise over seeds,
//! with every controller asked for, in parallel; one table of per-family metrics
//! (Markdown and JSON) and a trajectory SVG for each failed run.
//!
//! The families' geometry lives in `host-sim/scenarios/bench/` (written by
//! `scripts/bench-scenarios.py`); the rooms are `gen room N`'s, one layout per seed.

use std::collections::BTreeMap;
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant as WallClock;

use protocol::Phase;
use serde::Serialize;

use crate::report::{Report, trajectory_svg};
use crate::scenario::{Algorithm, Noise, Scenario, random_room};
use crate::sim::{GOAL_TOL_M, STEP_MS, Sim};

/// The families' fixed scenarios: (name, TOML).
pub const SCENARIOS: &[(&str, &str)] = &[
    ("swap-2", include_str!("../scenarios/bench/swap-2.toml")),
    ("swap-4", include_str!("../scenarios/bench/swap-4.toml")),
    ("swap-8", include_str!("../scenarios/bench/swap-8.toml")),
    ("swap-16", include_str!("../scenarios/bench/swap-16.toml")),
    ("swap-32", include_str!("../scenarios/bench/swap-32.toml")),
    ("swap-64", include_str!("../scenarios/bench/swap-64.toml")),
    ("swap-128", include_str!("../scenarios/bench/swap-128.toml")),
    ("cross", include_str!("../scenarios/bench/cross.toml")),
    (
        "door-1.0-2",
        include_str!("../scenarios/bench/door-1.0-2.toml"),
    ),
    (
        "door-1.0-4",
        include_str!("../scenarios/bench/door-1.0-4.toml"),
    ),
    (
        "door-1.5-2",
        include_str!("../scenarios/bench/door-1.5-2.toml"),
    ),
    (
        "door-1.5-4",
        include_str!("../scenarios/bench/door-1.5-4.toml"),
    ),
    ("corridor", include_str!("../scenarios/bench/corridor.toml")),
    ("trap-u", include_str!("../scenarios/bench/trap-u.toml")),
    ("trap-l", include_str!("../scenarios/bench/trap-l.toml")),
];

/// The paper family: the five shipped scenarios of the paper's figures.
pub const PAPER: [&str; 5] = ["rendezvous", "hand-position", "case1", "case2", "case3"];

/// Which set of runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Suite {
    /// A handful of families, clean, and a few noisy seeds: what `cargo test` runs.
    Quick,
    /// Every family, clean and noisy (the numbers the docs quote).
    Standard,
}

/// The noise a "noisy" run adds (paper.md §3, realistic noise).
pub fn realistic_noise() -> Noise {
    Noise {
        odometry_frac: 0.0075,
        sonar_sigma_m: 0.01,
        sonar_specular_deg: 60.0,
        sonar_dropout: 0.05,
        ..Noise::default()
    }
}

/// One run to make: a family's scenario with a seed, clean or noisy.
#[derive(Debug, Clone)]
pub struct Case {
    /// The family (a table row).
    pub family: String,
    /// The scenario.
    pub scenario: Scenario,
    /// The simulation seed.
    pub seed: u64,
    /// With [`realistic_noise`].
    pub noisy: bool,
}

fn fixed(name: &str) -> Result<Scenario, String> {
    let (_, text) = SCENARIOS
        .iter()
        .find(|(n, _)| *n == name)
        .ok_or_else(|| format!("no bench scenario {name:?}"))?;
    Scenario::from_toml(text).map_err(|e| format!("bench scenario {name}: {e}"))
}

/// The runs of scenarios given by name or path, each a family of its own (its name),
/// with the noise its file sets, over seeds 1 to `seeds`: one scenario's sweep.
pub fn scenario_cases(names: &[String], seeds: u64) -> Result<Vec<Case>, String> {
    let mut out = Vec::new();
    for name in names {
        let sc = Scenario::load(name)?;
        let noisy = sc.noise != Noise::default();
        for seed in 1..=seeds {
            out.push(Case {
                family: sc.name.clone(),
                scenario: sc.clone(),
                seed,
                noisy,
            });
        }
    }
    Ok(out)
}

/// The runs of a suite: `noisy_seeds` seeds of every noisy family (and as many room
/// layouts), 20 room layouts clean (standard suite).
pub fn cases(suite: Suite, noisy_seeds: u64) -> Result<Vec<Case>, String> {
    let mut out = Vec::new();
    let mut add = |family: &str, sc: Scenario, seeds: std::ops::RangeInclusive<u64>, noisy| {
        for seed in seeds {
            let mut scenario = sc.clone();
            if noisy {
                scenario.noise = realistic_noise();
            }
            out.push(Case {
                family: family.to_string(),
                scenario,
                seed,
                noisy,
            });
        }
    };
    let all: Vec<&str> = SCENARIOS.iter().map(|(n, _)| *n).collect();
    let quick = suite == Suite::Quick;
    let fixed_names = if quick {
        vec![
            "swap-2",
            "swap-4",
            "swap-8",
            "swap-16",
            "swap-32",
            "cross",
            "door-1.0-2",
            "door-1.5-2",
            "corridor",
            "trap-u",
        ]
    } else {
        all.clone()
    };
    let noisy_fixed = if quick {
        vec!["swap-4", "swap-8", "door-1.5-2", "trap-u"]
    } else {
        all
    };
    let paper = if quick {
        vec!["case1", "case3"]
    } else {
        PAPER.to_vec()
    };
    let (rooms, room_layouts) = if quick {
        (vec![6], 3)
    } else {
        (vec![6, 12, 24], 20)
    };
    // The quick suite has no noisy paper or room runs, and at most two noisy seeds.
    let (noisy_seeds, noisy_paper_and_rooms) = if quick {
        (noisy_seeds.min(2), 0)
    } else {
        (noisy_seeds, noisy_seeds)
    };
    for name in &fixed_names {
        add(name, fixed(name)?, 1..=1, false);
    }
    for name in &noisy_fixed {
        add(name, fixed(name)?, 1..=noisy_seeds, true);
    }
    for name in &paper {
        let sc = Scenario::load(name)?;
        add("paper", sc.clone(), sc.seed..=sc.seed, false);
        add("paper", sc, 1..=noisy_paper_and_rooms, true);
    }
    for &n in &rooms {
        let family = format!("rooms-{n}");
        let layouts = (1..=room_layouts)
            .map(|l| (l, false))
            .chain((1..=noisy_paper_and_rooms).map(|l| (l, true)));
        for (layout, noisy) in layouts {
            add(
                &family,
                random_room(n, 4, 10.0, layout)?,
                layout..=layout,
                noisy,
            );
        }
    }
    Ok(out)
}

/// One run's metrics.
#[derive(Debug, Clone, Serialize)]
pub struct RunMetrics {
    /// Family.
    pub family: String,
    /// Scenario name.
    pub scenario: String,
    /// Controller.
    pub controller: &'static str,
    /// With realistic noise.
    pub noisy: bool,
    /// Seed.
    pub seed: u64,
    /// Robots.
    pub robots: usize,
    /// Every robot within the tolerance of its goal in time, no contact.
    pub success: bool,
    /// Contacts begun.
    pub contacts: u32,
    /// Robots within the tolerance of their goals at the end.
    pub arrived: usize,
    /// Robots not arrived that moved less than 5 cm in the last 30 s of the run.
    pub deadlocked: usize,
    /// When the last robot arrived, s (all arrived).
    pub makespan_s: Option<f64>,
    /// The longest straight start-to-goal distance over the operating speed, s.
    pub ideal_s: f64,
    /// Smallest footprint-to-footprint distance between robots, m.
    pub min_robot_clearance_m: Option<f64>,
    /// Smallest robot-to-obstacle distance, m.
    pub min_obstacle_clearance_m: Option<f64>,
    /// Mean over the robots of distance driven over straight distance.
    pub path_ratio: f64,
    /// Times a robot's speed fell to 0 more than 0.3 m from its goal.
    pub stops: u32,
    /// Robots reporting Arrived at the end while truly farther than the tolerance.
    pub false_arrivals: usize,
    /// Faults the robots' firmware entered (each a stop), by kind.
    pub faults: BTreeMap<&'static str, u32>,
    /// Simulated time, s.
    pub sim_s: f64,
    /// Wall-clock time per robot per 10 ms step, µs.
    pub wall_us_per_robot_tick: f64,
}

/// Run one case with one controller: its metrics, and the trajectory SVG if it failed.
pub fn run_case(
    case: &Case,
    controller: Algorithm,
) -> Result<(RunMetrics, Option<String>), String> {
    let mut sc = case.scenario.clone();
    sc.controller.algorithm = controller;
    let vmax = sc.controller.vel_max_m_s;
    let mut sim = Sim::new(sc, case.seed)?;
    let wall = WallClock::now();
    sim.run(|_| {});
    let wall_s = wall.elapsed().as_secs_f64();
    let rep = Report::of(&sim, wall_s);
    let m = metrics(case, controller, &sim, &rep, vmax, wall_s);
    let svg = (!m.success).then(|| trajectory_svg(&sim, 5.0));
    Ok((m, svg))
}

fn metrics(
    case: &Case,
    controller: Algorithm,
    sim: &Sim,
    rep: &Report,
    vmax: f64,
    wall_s: f64,
) -> RunMetrics {
    let n = sim.robots.len();
    let end_s = sim.now_ms as f64 / 1000.0;
    let mut deadlocked = 0;
    let mut stops = 0;
    let mut false_arrivals = 0;
    let mut ratios = Vec::new();
    let mut ideal_m: f64 = 0.0;
    for (i, r) in sim.robots.iter().enumerate() {
        let straight = (r.goal[0] - r.start.0).hypot(r.goal[1] - r.start.1);
        ideal_m = ideal_m.max(straight);
        if straight > 0.1 {
            ratios.push(r.path_m / straight);
        }
        let reached = r.goal_error_m() <= GOAL_TOL_M;
        if sim.brains[i].phase() == Phase::Arrived && !reached {
            false_arrivals += 1;
        }
        let samples: Vec<_> = sim.traces.of(i).collect();
        if !reached && let Some(last) = samples.last() {
            let moved = samples
                .iter()
                .filter(|s| s.t_s >= end_s - 30.0)
                .map(|s| (s.x_m - last.x_m).hypot(s.y_m - last.y_m))
                .fold(0.0, f64::max);
            if moved < 0.05 {
                deadlocked += 1;
            }
        }
        let mut moving = false;
        for s in &samples {
            if s.v_m_s.abs() > 0.02 {
                moving = true;
            } else if moving && s.v_m_s.abs() < 0.005 {
                moving = false;
                if (s.x_m - r.goal[0]).hypot(s.y_m - r.goal[1]) > 0.3 {
                    stops += 1;
                }
            }
        }
    }
    let steps = (sim.now_ms / STEP_MS).max(1) as f64;
    RunMetrics {
        family: case.family.clone(),
        scenario: rep.scenario.clone(),
        controller: controller.name(),
        noisy: case.noisy,
        seed: case.seed,
        robots: n,
        success: rep.success,
        contacts: rep.collisions,
        arrived: rep.robots.iter().filter(|r| r.reached).count(),
        deadlocked,
        makespan_s: rep.makespan_s,
        ideal_s: ideal_m / vmax,
        min_robot_clearance_m: rep.min_robot_clearance_m,
        min_obstacle_clearance_m: rep.min_obstacle_clearance_m,
        path_ratio: if ratios.is_empty() {
            1.0
        } else {
            ratios.iter().sum::<f64>() / ratios.len() as f64
        },
        stops,
        false_arrivals,
        faults: sum_faults(rep.robots.iter().map(|r| &r.faults)),
        sim_s: end_s,
        wall_us_per_robot_tick: wall_s * 1e6 / (steps * n.max(1) as f64),
    }
}

/// A failed run's figure: (file name, SVG).
pub type Figure = (String, String);

/// Run every case with every controller on `jobs` threads (the biggest first);
/// `progress(done, total)` after each. The metrics come back in case order, then
/// controller order, whatever the threads' timing.
pub fn run_all(
    cases: &[Case],
    controllers: &[Algorithm],
    jobs: usize,
    progress: impl Fn(usize, usize) + Sync,
) -> Result<(Vec<RunMetrics>, Vec<Figure>), String> {
    let mut work: Vec<(usize, usize)> = (0..cases.len())
        .flat_map(|c| (0..controllers.len()).map(move |k| (c, k)))
        .collect();
    // Largest fleets and longest limits first, so no thread is left with the big one last.
    let cost = |c: &Case| c.scenario.robots.len() as f64 * c.scenario.time_limit_s;
    work.sort_by(|a, b| cost(&cases[b.0]).total_cmp(&cost(&cases[a.0])));
    let next = AtomicUsize::new(0);
    let done = AtomicUsize::new(0);
    type Slot = Option<Result<(RunMetrics, Option<String>), String>>;
    let results: Mutex<Vec<Slot>> = Mutex::new(vec![None; work.len()]);
    let index_of = |c: usize, k: usize| c * controllers.len() + k;
    std::thread::scope(|s| {
        for _ in 0..jobs.max(1) {
            s.spawn(|| {
                loop {
                    let w = next.fetch_add(1, Ordering::Relaxed);
                    let Some(&(c, k)) = work.get(w) else { break };
                    let r = run_case(&cases[c], controllers[k]);
                    if let Ok(mut res) = results.lock() {
                        res[index_of(c, k)] = Some(r);
                    }
                    progress(done.fetch_add(1, Ordering::Relaxed) + 1, work.len());
                }
            });
        }
    });
    let results = results
        .into_inner()
        .map_err(|_| "a bench thread panicked")?;
    let mut metrics = Vec::with_capacity(results.len());
    let mut figures = Vec::new();
    for (slot, w) in results.into_iter().zip(0..) {
        let (c, k) = (w / controllers.len(), w % controllers.len());
        let (m, svg) = slot.ok_or("a bench run did not finish")??;
        if let Some(svg) = svg {
            let case = &cases[c];
            figures.push((
                format!(
                    "{}-{}-{}-s{}.svg",
                    controllers[k].name(),
                    case.scenario.name,
                    if case.noisy { "noisy" } else { "clean" },
                    case.seed
                ),
                svg,
            ));
        }
        metrics.push(m);
    }
    Ok((metrics, figures))
}

/// One table row: a family with one controller, clean or noisy.
#[derive(Debug, Clone, Serialize)]
pub struct FamilyRow {
    /// Family.
    pub family: String,
    /// Controller.
    pub controller: &'static str,
    /// With realistic noise.
    pub noisy: bool,
    /// Runs.
    pub runs: usize,
    /// Runs that succeeded, %.
    pub success_pct: f64,
    /// Contacts, summed over the runs.
    pub contacts: u32,
    /// Robots arrived over robots, %.
    pub arrived_pct: f64,
    /// Deadlocked robots, summed.
    pub deadlocked: usize,
    /// Median makespan over ideal, over the runs where every robot arrived.
    pub makespan_ratio_median: Option<f64>,
    /// Smallest robot-robot clearance of any run, m.
    pub min_robot_clearance_m: Option<f64>,
    /// Smallest robot-obstacle clearance of any run, m.
    pub min_obstacle_clearance_m: Option<f64>,
    /// Mean path ratio.
    pub path_ratio: f64,
    /// Stops, summed.
    pub stops: u32,
    /// False arrivals, summed.
    pub false_arrivals: usize,
    /// Faults by kind, summed.
    pub faults: BTreeMap<&'static str, u32>,
    /// Mean wall time per robot-tick, µs.
    pub wall_us_per_robot_tick: f64,
}

/// Fault counts by kind, summed.
fn sum_faults<'a>(
    counts: impl Iterator<Item = &'a BTreeMap<&'static str, u32>>,
) -> BTreeMap<&'static str, u32> {
    let mut all = BTreeMap::new();
    for (k, n) in counts.flatten() {
        *all.entry(*k).or_insert(0) += n;
    }
    all
}

fn median(mut v: Vec<f64>) -> Option<f64> {
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    let m = v.len() / 2;
    Some(if v.len() % 2 == 1 {
        v[m]
    } else {
        0.5 * (v[m - 1] + v[m])
    })
}

fn min_opt(it: impl Iterator<Item = Option<f64>>) -> Option<f64> {
    it.flatten().reduce(f64::min)
}

/// The rows, in the order families first appear, then clean before noisy, then the
/// controllers' order.
pub fn aggregate(runs: &[RunMetrics]) -> Vec<FamilyRow> {
    let mut keys: Vec<(String, bool, &'static str)> = Vec::new();
    for r in runs {
        let k = (r.family.clone(), r.noisy, r.controller);
        if !keys.contains(&k) {
            keys.push(k);
        }
    }
    let family_order: Vec<String> = {
        let mut f: Vec<String> = Vec::new();
        for k in &keys {
            if !f.contains(&k.0) {
                f.push(k.0.clone());
            }
        }
        f
    };
    let controller_order = |c: &str| {
        Algorithm::ALL
            .iter()
            .position(|a| a.name() == c)
            .unwrap_or(usize::MAX)
    };
    keys.sort_by_key(|k| {
        (
            family_order.iter().position(|f| *f == k.0),
            k.1,
            controller_order(k.2),
        )
    });
    keys.into_iter()
        .map(|(family, noisy, controller)| {
            let rs: Vec<&RunMetrics> = runs
                .iter()
                .filter(|r| r.family == family && r.noisy == noisy && r.controller == controller)
                .collect();
            let n = rs.len().max(1) as f64;
            let robots: usize = rs.iter().map(|r| r.robots).sum();
            FamilyRow {
                runs: rs.len(),
                success_pct: 100.0 * rs.iter().filter(|r| r.success).count() as f64 / n,
                contacts: rs.iter().map(|r| r.contacts).sum(),
                arrived_pct: 100.0 * rs.iter().map(|r| r.arrived).sum::<usize>() as f64
                    / robots.max(1) as f64,
                deadlocked: rs.iter().map(|r| r.deadlocked).sum(),
                makespan_ratio_median: median(
                    rs.iter()
                        .filter_map(|r| r.makespan_s.map(|m| m / r.ideal_s.max(1e-9)))
                        .collect(),
                ),
                min_robot_clearance_m: min_opt(rs.iter().map(|r| r.min_robot_clearance_m)),
                min_obstacle_clearance_m: min_opt(rs.iter().map(|r| r.min_obstacle_clearance_m)),
                path_ratio: rs.iter().map(|r| r.path_ratio).sum::<f64>() / n,
                stops: rs.iter().map(|r| r.stops).sum(),
                false_arrivals: rs.iter().map(|r| r.false_arrivals).sum(),
                faults: sum_faults(rs.iter().map(|r| &r.faults)),
                wall_us_per_robot_tick: rs.iter().map(|r| r.wall_us_per_robot_tick).sum::<f64>()
                    / n,
                family,
                controller,
                noisy,
            }
        })
        .collect()
}

/// The table as Markdown.
pub fn markdown(rows: &[FamilyRow]) -> String {
    use std::fmt::Write as _;
    let mut s = String::from(
        "| family | noise | controller | runs | success | contacts | arrived | deadlocked | makespan/ideal (median) | min robot gap m | min obstacle gap m | path/straight | stops | false arrivals | faults | µs/robot-tick |\n\
         | --- | --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | --- | ---: |\n",
    );
    let opt = |v: Option<f64>, p: usize| v.map_or("-".into(), |v| format!("{v:.p$}"));
    for r in rows {
        let _ = writeln!(
            s,
            "| {} | {} | {} | {} | {:.0} % | {} | {:.1} % | {} | {} | {} | {} | {:.2} | {} | {} | {} | {:.3} |",
            r.family,
            if r.noisy { "noisy" } else { "clean" },
            r.controller,
            r.runs,
            r.success_pct,
            r.contacts,
            r.arrived_pct,
            r.deadlocked,
            opt(r.makespan_ratio_median, 2),
            opt(r.min_robot_clearance_m, 3),
            opt(r.min_obstacle_clearance_m, 3),
            r.path_ratio,
            r.stops,
            r.false_arrivals,
            crate::report::counts_text(&r.faults, "-"),
            r.wall_us_per_robot_tick,
        );
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_bench_scenario_loads_and_the_standard_suite_has_its_families() {
        for (name, _) in SCENARIOS {
            let s = fixed(name).unwrap();
            assert_eq!(s.name, *name);
        }
        let cases = cases(Suite::Standard, 10).unwrap();
        let families: Vec<&str> = cases.iter().map(|c| c.family.as_str()).collect();
        for f in [
            "swap-128",
            "cross",
            "door-1.0-4",
            "corridor",
            "trap-l",
            "rooms-24",
            "paper",
        ] {
            assert!(families.contains(&f), "{f}");
        }
        // Clean: one run per fixed scenario, 20 layouts per room size; noisy: 10 seeds each.
        let count = |f: &str, noisy: bool| {
            cases
                .iter()
                .filter(|c| c.family == f && c.noisy == noisy)
                .count()
        };
        assert_eq!((count("swap-8", false), count("swap-8", true)), (1, 10));
        assert_eq!(
            (count("rooms-12", false), count("rooms-12", true)),
            (20, 10)
        );
        assert_eq!((count("paper", false), count("paper", true)), (5, 50));
        let models: Vec<&str> = cases
            .iter()
            .flat_map(|c| c.scenario.robots.iter().map(|r| r.model.name()))
            .collect();
        assert!(models.contains(&"p3dx-sh") && models.contains(&"p3at-sh"));
    }

    #[test]
    fn medians_and_rows() {
        assert_eq!(median(vec![]), None);
        assert_eq!(median(vec![3.0, 1.0, 2.0]), Some(2.0));
        assert_eq!(median(vec![4.0, 1.0, 2.0, 3.0]), Some(2.5));
    }
}
