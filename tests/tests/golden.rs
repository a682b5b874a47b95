//! The regression net for "behaviour unchanged": every shipped scenario (and case 3 under
//! the `nav` controller, and case 3 over a bad serial line) is run with its own seed and
//! compared with the report committed in `tests/golden/`, plus a digest of its whole
//! trace. A change that moves any robot by 0.1 mm, or one phase by one tick, fails here
//! by name; a change meant to alter behaviour rewrites the files with
//! `GOLDEN_UPDATE=1 cargo test -p tests --test golden`, and the diff shows what moved.
#![allow(missing_docs)]

use std::path::PathBuf;

use host_sim::report::{Report, trace_csv};
use host_sim::scenario::{Algorithm, BUILTIN, Scenario};
use host_sim::sim::Sim;

/// FNV-1a, 64 bits: a digest with no dependency, enough to tell two traces apart.
fn fnv1a64(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325, |h, &b| {
        (h ^ u64::from(b)).wrapping_mul(0x0000_0100_0000_01b3)
    })
}

/// The run's report as committed: everything but the wall clock, plus the trace's size
/// and digest.
fn golden_of(s: Scenario) -> String {
    let seed = s.seed;
    let mut sim = Sim::new(s, seed).expect("scenario builds");
    sim.run(|_| {});
    let mut v = serde_json::to_value(Report::of(&sim, 1.0)).expect("report serialises");
    let trace = trace_csv(&sim);
    if let Some(o) = v.as_object_mut() {
        o.remove("sim_wall_s");
        o.remove("real_time_factor");
        o.insert("trace_rows".into(), (trace.lines().count() - 1).into());
        o.insert(
            "trace_fnv1a64".into(),
            format!("{:016x}", fnv1a64(trace.as_bytes())).into(),
        );
    }
    let mut text = serde_json::to_string_pretty(&v).expect("json");
    text.push('\n');
    text
}

/// The scenarios under the net, by golden file name.
fn cases() -> Vec<(String, Scenario)> {
    let mut out: Vec<(String, Scenario)> = BUILTIN
        .iter()
        .map(|(name, _)| (name.to_string(), Scenario::load(name).expect("shipped")))
        .collect();
    let mut nav = Scenario::load("case3").expect("shipped");
    nav.controller.algorithm = Algorithm::Nav;
    out.push(("case3-nav".into(), nav));
    let bad = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../host-sim/scenarios/stress/case3-bad-line-1.toml"
    );
    out.push((
        "case3-bad-line-1".into(),
        Scenario::load(bad).expect("stress scenario"),
    ));
    out
}

#[test]
fn shipped_scenarios_match_their_golden_reports() {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("golden");
    let update = std::env::var_os("GOLDEN_UPDATE").is_some();
    let mut failed = Vec::new();
    for (name, s) in cases() {
        let got = golden_of(s);
        let path = dir.join(format!("{name}.json"));
        if update {
            std::fs::write(&path, &got).expect("write golden");
            continue;
        }
        let want = std::fs::read_to_string(&path)
            .unwrap_or_else(|e| panic!("{}: {e} (GOLDEN_UPDATE=1 writes it)", path.display()));
        if got != want {
            let first = got
                .lines()
                .zip(want.lines())
                .find(|(g, w)| g != w)
                .map_or_else(
                    || "lengths differ".to_string(),
                    |(g, w)| format!("golden `{}`, now `{}`", w.trim(), g.trim()),
                );
            failed.push(format!("{name}: {first}"));
        }
    }
    assert!(
        failed.is_empty(),
        "behaviour changed (GOLDEN_UPDATE=1 rewrites tests/golden/ if meant):\n{}",
        failed.join("\n")
    );
}

/// The same run twice gives the same golden text: the net does not flicker.
#[test]
fn a_golden_run_is_deterministic() {
    let s = Scenario::load("case1").expect("shipped");
    assert_eq!(golden_of(s.clone()), golden_of(s));
}
