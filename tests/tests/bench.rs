//! The quick navigation suite (`host-sim bench --suite quick`), with its thresholds: what
//! the `nav` controller must keep doing, and what the baselines are known to do.
#![allow(missing_docs)]

use host_sim::bench::{self, FamilyRow, Suite};
use host_sim::scenario::Algorithm;

fn rows() -> Vec<FamilyRow> {
    let cases = bench::cases(Suite::Quick, 2).expect("the quick suite builds");
    let jobs = std::thread::available_parallelism().map_or(1, usize::from);
    let (runs, _) = bench::run_all(&cases, &Algorithm::ALL, jobs, |_, _| {}).expect("runs");
    bench::aggregate(&runs)
}

fn row<'a>(rows: &'a [FamilyRow], family: &str, noisy: bool, controller: &str) -> &'a FamilyRow {
    rows.iter()
        .find(|r| r.family == family && r.noisy == noisy && r.controller == controller)
        .unwrap_or_else(|| panic!("no row {family} {noisy} {controller}"))
}

#[test]
fn quick_suite_thresholds() {
    let rows = rows();
    let table = bench::markdown(&rows);
    // nav, clean: every robot arrives without a contact in the swaps of 2 to 32 (exact
    // symmetry, no noise: the keep-right rule breaks it, and a ring that tightens leans
    // everyone right into a roundabout), the crossing, both doors with two robots (the
    // 1.0 m one holds one robot at a time: the lower id gives way), the U trap, the
    // paper's case 1 and 3, and the random rooms of 6.
    for family in [
        "swap-2",
        "swap-4",
        "swap-8",
        "swap-16",
        "swap-32",
        "cross",
        "door-1.0-2",
        "door-1.5-2",
        "trap-u",
        "paper",
        "rooms-6",
    ] {
        let r = row(&rows, family, false, "nav");
        assert_eq!(r.contacts, 0, "{family}\n{table}");
        assert_eq!(r.success_pct, 100.0, "{family}\n{table}");
        assert_eq!(r.false_arrivals, 0, "{family}\n{table}");
    }
    // nav, noisy: the 4- and 8-robot swaps hold under realistic noise (in the 8-robot
    // one, robots touched until each heard the others on the radio).
    for family in ["swap-4", "swap-8"] {
        let r = row(&rows, family, true, "nav");
        assert_eq!((r.contacts, r.success_pct), (0, 100.0), "{family}\n{table}");
    }
    // nav beats the paper's controller where the paper's deadlocks: 8 robots swapping.
    assert_eq!(
        row(&rows, "swap-8", false, "paper").arrived_pct,
        0.0,
        "\n{table}"
    );
    // Makespan over ideal on the small swaps (paper.md §3: at most 1.7 on 4-16 robots is
    // the goal; these are today's bounds, which a regression must not exceed).
    let m = |f: &str| {
        row(&rows, f, false, "nav")
            .makespan_ratio_median
            .unwrap_or(f64::MAX)
    };
    assert!(m("swap-2") <= 1.5, "\n{table}");
    assert!(m("swap-4") <= 2.0, "\n{table}");
    // ORCA on true states deadlocks on an exactly symmetric head-on pair (paper.md §3):
    // the baseline is ORCA as published, not a tuned one.
    let r = row(&rows, "swap-2", false, "orca");
    assert_eq!(r.arrived_pct, 0.0, "\n{table}");
    assert_eq!(r.deadlocked, 2, "\n{table}");
}

/// With the radio silent (every frame lost) `nav` falls back to sonar alone: the swaps of
/// 2 to 8 robots still end with every robot arrived and no contact. (In the 16-robot
/// swap one robot is still on its way at the time limit: echoes from a crowd of robots
/// look like surfaces, which a grazing beam does not clear.)
#[test]
fn nav_without_radio_falls_back_to_sonar() {
    let cases: Vec<bench::Case> = bench::cases(Suite::Quick, 1)
        .expect("the quick suite builds")
        .into_iter()
        .filter(|c| !c.noisy && ["swap-2", "swap-4", "swap-8"].contains(&c.family.as_str()))
        .map(|mut c| {
            c.scenario.radio.loss = 1.0;
            c
        })
        .collect();
    assert_eq!(cases.len(), 3);
    for case in &cases {
        let (m, _) = bench::run_case(case, Algorithm::Nav).expect("runs");
        assert_eq!(
            (m.contacts, m.arrived, m.success),
            (0, m.robots, true),
            "{} without radio: {m:?}",
            case.family
        );
    }
}
