//! Bad scenario files, one mistake each, through the real command line: `host-sim run`
//! exits with code 2 (never a panic, never a run on a silent fallback) and says what is
//! wrong and where (file, line and column).
#![allow(missing_docs)]

use std::path::PathBuf;
use std::process::Command;

const BIN: &str = env!("CARGO_BIN_EXE_host-sim");

/// A valid scenario (three robots, a box, a consensus formation); each case edits it.
const GOOD: &str = r#"name = "good"
time_limit_s = 60

[[robots]]
id = 1
model = "p3dx-sh"
start = [0.0, 0.0, 0.0]

[[robots]]
id = 2
model = "p3at-sh"
start = [0.0, 2.0, 0.0]

[[robots]]
id = 3
model = "p3dx-sh"
start = [0.0, 4.0, 0.0]

[[obstacles]]
type = "box"
center = [3.0, 2.0]
size = [0.5, 0.5]

[formation]
offsets = [[0.0, 0.0], [0.0, 1.0], [0.0, 2.0]]
graph = "complete"
mode = "goal"
"#;

/// One bad file: how it differs from [`GOOD`] (a replacement of `from` by `to`, or text
/// appended), and what the error must say, location included (`LINE:COL`, or "" where
/// the file has no place for it).
struct Case {
    name: &'static str,
    from: &'static str,
    to: &'static str,
    at: &'static str,
    says: &'static str,
}

const CASES: &[Case] = &[
    Case {
        name: "toml-syntax",
        from: "time_limit_s = 60",
        to: "time_limit_s = ",
        at: "2:16",
        says: "invalid string",
    },
    Case {
        name: "unknown-field",
        from: "time_limit_s = 60",
        to: "time_limit_s = 60\nspeed = 3",
        at: "3:1",
        says: "unknown field `speed`, expected one of",
    },
    Case {
        name: "model-typo",
        from: "model = \"p3at-sh\"",
        to: "model = \"p3at-xh\"",
        at: "11:9",
        says: "unknown variant `p3at-xh`, expected one of `p3dx-sh`, `p3at-sh`, `p3dx`, `p3at`",
    },
    Case {
        name: "graph-typo",
        from: "graph = \"complete\"",
        to: "graph = \"ful\"",
        at: "26:9",
        says: "unknown variant `ful`, expected one of `complete`, `cycle`, `edges`",
    },
    Case {
        name: "mode-typo",
        from: "mode = \"goal\"",
        to: "mode = \"hands\"",
        at: "27:8",
        says: "unknown variant `hands`, expected `goal` or `hand`",
    },
    Case {
        name: "start-not-a-pose",
        from: "start = [0.0, 2.0, 0.0]",
        to: "start = [0.0, 2.0]",
        at: "12:9",
        says: "invalid length 2, expected an array of length 3",
    },
    Case {
        name: "zero-time-limit",
        from: "time_limit_s = 60",
        to: "time_limit_s = 0",
        at: "2:1",
        says: "time_limit_s: must be greater than 0 (is 0)",
    },
    Case {
        name: "no-robots",
        from: "[[robots]]\nid = 1\nmodel = \"p3dx-sh\"\nstart = [0.0, 0.0, 0.0]\n\n[[robots]]\nid = 2\nmodel = \"p3at-sh\"\nstart = [0.0, 2.0, 0.0]\n\n[[robots]]\nid = 3\nmodel = \"p3dx-sh\"\nstart = [0.0, 4.0, 0.0]\n",
        to: "robots = []\n",
        at: "",
        says: "no robots: give at least one [[robots]]",
    },
    Case {
        name: "duplicate-id",
        from: "id = 3",
        to: "id = 1",
        at: "15:1",
        says: "robots[2].id: id 1 is also robots[0]'s",
    },
    Case {
        name: "operator-id",
        from: "id = 2",
        to: "id = 0",
        at: "10:1",
        says: "robots[1].id: 0 is the operator's id",
    },
    Case {
        name: "robot-inside-box",
        from: "start = [0.0, 4.0, 0.0]",
        to: "start = [3.1, 2.1, 0.0]",
        at: "17:1",
        says: "robots[2].start: robot 3 starts overlapping obstacles[0] (a box)",
    },
    Case {
        name: "robots-overlap",
        from: "start = [0.0, 2.0, 0.0]",
        to: "start = [0.3, 0.2, 0.0]",
        at: "12:1",
        says: "robots[1].start: robot 2 starts overlapping robots[0] (robot 1)",
    },
    Case {
        name: "nan-size",
        from: "size = [0.5, 0.5]",
        to: "size = [nan, 0.5]",
        at: "22:1",
        says: "obstacles[0].size: width and height must be greater than 0",
    },
    Case {
        name: "negative-radius",
        from: "type = \"box\"\ncenter = [3.0, 2.0]\nsize = [0.5, 0.5]",
        to: "type = \"circle\"\ncenter = [3.0, 2.0]\nradius = -1.0",
        at: "22:1",
        says: "obstacles[0].radius: must be greater than 0 and at most 10000 m (is -1)",
    },
    Case {
        // (Found by the fuzzer: the world's grids are sized from its extent.)
        name: "start-beyond-the-world",
        from: "start = [0.0, 0.0, 0.0]",
        to: "start = [1.1e27, 0.0, 0.0]",
        at: "7:1",
        says: "robots[0].start: must be a place within 10000 m of the origin",
    },
    Case {
        name: "wall-of-one-point",
        from: "type = \"box\"\ncenter = [3.0, 2.0]\nsize = [0.5, 0.5]",
        to: "type = \"wall\"\nfrom = [3.0, 2.0]\nto = [3.0, 2.0]",
        at: "22:1",
        says: "obstacles[0].to: a wall needs two different ends",
    },
    Case {
        name: "no-goal-no-formation",
        from: "[formation]\noffsets = [[0.0, 0.0], [0.0, 1.0], [0.0, 2.0]]\ngraph = \"complete\"\nmode = \"goal\"\n",
        to: "",
        at: "4:1",
        says: "robots[0]: robot 1 has no goal: give it a goal, or give a [formation]",
    },
    Case {
        name: "goal-in-obstacle",
        from: "start = [0.0, 0.0, 0.0]",
        to: "start = [0.0, 0.0, 0.0]\ngoal = [3.0, 2.2]",
        at: "8:1",
        says: "robots[0].goal: robot 1's goal is within its half-width (0.25 m) of obstacles[0] (a box): it cannot get there",
    },
    Case {
        name: "probability-above-1",
        from: "[formation]",
        to: "[noise]\nsonar_dropout = 1.5\n\n[formation]",
        at: "25:1",
        says: "noise.sonar_dropout: is a probability: 0 to 1 (is 1.5)",
    },
    Case {
        name: "short-offsets",
        from: "offsets = [[0.0, 0.0], [0.0, 1.0], [0.0, 2.0]]",
        to: "offsets = [[0.0, 0.0], [0.0, 1.0]]",
        at: "25:1",
        says: "formation.offsets: one offset per robot: 2 given for 3 robots",
    },
    Case {
        name: "edge-to-nobody",
        from: "graph = \"complete\"",
        to: "graph = \"edges\"\nedges = [[1, 2], [2, 7]]",
        at: "27:18",
        says: "formation.edges[1]: no robot has id 7",
    },
    Case {
        name: "edges-without-graph",
        from: "graph = \"complete\"",
        to: "edges = [[1, 2]]",
        at: "26:1",
        says: "formation.edges: edges are used only with graph = \"edges\"",
    },
    Case {
        name: "negative-speed",
        from: "time_limit_s = 60",
        to: "time_limit_s = 60\n\n[controller]\nvel_max_m_s = -0.4",
        at: "5:1",
        says: "controller.vel_max_m_s: must be greater than 0 (is -0.4)",
    },
];

fn dir() -> PathBuf {
    let d = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("scenario-errors");
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn run(args: &[&str]) -> (Option<i32>, String) {
    let out = Command::new(BIN).args(args).output().unwrap();
    (
        out.status.code(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn the_good_file_runs() {
    let path = dir().join("good.toml");
    std::fs::write(&path, GOOD).unwrap();
    let out = dir().join("good-out");
    let (code, err) = run(&[
        "run",
        path.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(matches!(code, Some(0 | 1)), "exit {code:?}: {err}");
}

#[test]
fn each_bad_file_exits_2_saying_what_and_where() {
    let mut failures = Vec::new();
    for c in CASES {
        assert!(GOOD.contains(c.from), "{}: the edit does not apply", c.name);
        let text = GOOD.replacen(c.from, c.to, 1);
        let path = dir().join(format!("{}.toml", c.name));
        std::fs::write(&path, &text).unwrap();
        let file = path.to_str().unwrap();
        let out = dir().join(format!("{}-out", c.name));
        let (code, err) = run(&["run", file, "--out", out.to_str().unwrap()]);
        let place = if c.at.is_empty() {
            format!("{file}: ")
        } else {
            format!("{file}:{}: ", c.at)
        };
        if code != Some(2) || !err.contains(&place) || !err.contains(c.says) {
            failures.push(format!(
                "{}: exit {code:?}, wanted 2 with {place:?} and {:?}; said: {err}",
                c.name, c.says
            ));
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

#[test]
fn a_formation_beyond_the_mission_size_is_refused() {
    let mut text = String::from("name = \"nine\"\ntime_limit_s = 60\n");
    for i in 1..=9 {
        text += &format!(
            "\n[[robots]]\nid = {i}\nmodel = \"p3dx-sh\"\nstart = [0.0, {}.0, 0.0]\n",
            i * 2
        );
    }
    text += "\n[formation]\noffsets = [";
    text += &["[0.0, 0.0]"; 9].join(", ");
    text += "]\n";
    let path = dir().join("nine.toml");
    std::fs::write(&path, &text).unwrap();
    let (code, err) = run(&["run", path.to_str().unwrap()]);
    assert_eq!(code, Some(2), "{err}");
    assert!(
        err.contains("formation: a formation holds at most 8 robots; this scenario has 9"),
        "{err}"
    );
}

#[test]
fn gen_room_places_every_robot_or_says_it_cannot() {
    // 24 robots in the bench's 10 m room: every one placed, with a goal.
    let out = Command::new(BIN)
        .args(["gen", "room", "24", "--seed", "3"])
        .output()
        .unwrap();
    assert!(out.status.success());
    let text = String::from_utf8(out.stdout).unwrap();
    assert_eq!(text.matches("[[robots]]").count(), 24);
    assert_eq!(text.matches("goal = ").count(), 24);
    // 60 robots in a 4 m room do not fit.
    let (code, err) = run(&["gen", "room", "60", "--size", "4"]);
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains("fits 60 robots"), "{err}");
}

/// The good scenario with `map = "MAP"` (relative to it) as NAME.toml, and an output
/// folder for its run.
fn with_map(name: &str, map: &str) -> (PathBuf, PathBuf) {
    let scenario = dir().join(format!("{name}.toml"));
    let text = GOOD.replacen(
        "time_limit_s = 60",
        &format!("time_limit_s = 60\nmap = \"{map}\""),
        1,
    );
    std::fs::write(&scenario, text).unwrap();
    (scenario, dir().join(format!("{name}-out")))
}

/// A bad `.map` world, whether a scenario names it or `serve -m` is given it: exit 2,
/// naming the map file and its line and saying what was expected.
#[test]
fn a_bad_map_exits_2_naming_its_line() {
    let map = dir().join("bad.map");
    std::fs::write(&map, "2D-Map\nLineMinPos: 0 0\nLINES\n0 0 1000\nDATA\n").unwrap();
    let (scenario, out) = with_map("with-bad-map", "bad.map");
    let place = format!("{}:4", map.display());
    let says = "a LINES entry has 3 numbers, expected 4";
    for args in [
        vec![
            "run",
            scenario.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ],
        vec!["serve", "-m", map.to_str().unwrap(), "--duration", "1"],
    ] {
        let (code, err) = run(&args);
        assert!(
            code == Some(2) && err.contains(&place) && err.contains(says),
            "{args:?}: exit {code:?}, wanted 2 with {place:?} and {says:?}; said: {err}"
        );
    }
}

/// A map that cannot be read: exit 2, said at the scenario's `map` line.
#[test]
fn a_missing_map_is_reported_where_the_scenario_names_it() {
    let (scenario, out) = with_map("with-missing-map", "none.map");
    let (code, err) = run(&[
        "run",
        scenario.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    let place = format!("{}:3:1: map: ", scenario.display());
    assert!(
        code == Some(2) && err.contains(&place) && err.contains("cannot read the map"),
        "exit {code:?}, wanted 2 with {place:?}; said: {err}"
    );
}
