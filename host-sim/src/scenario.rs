//! Scenarios as TOML files. The paper's ship under `host-sim/scenarios/` and are built
//! into the binary, so `host-sim run case1` works from anywhere.

use serde::{Deserialize, Serialize};

/// A scenario.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scenario {
    /// Name (used for output file names).
    pub name: String,
    /// What it shows.
    #[serde(default)]
    pub description: String,
    /// Give up after this much simulated time, s.
    pub time_limit_s: f64,
    /// Default seed (the command line may override it).
    #[serde(default = "one")]
    pub seed: u64,
    /// Controller settings shared by all robots.
    #[serde(default)]
    pub controller: ControllerCfg,
    /// The robots.
    pub robots: Vec<RobotCfg>,
    /// Goals from a formation and a graph, for robots without a `goal`.
    #[serde(default)]
    pub formation: Option<Formation>,
    /// Obstacles.
    #[serde(default)]
    pub obstacles: Vec<Obstacle>,
    /// Sensor, odometry and serial-link imperfections.
    #[serde(default)]
    pub noise: Noise,
    /// The radio between robots.
    #[serde(default)]
    pub radio: RadioCfg,
}

fn one() -> u64 {
    1
}

/// Controller settings.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ControllerCfg {
    /// Operating speed limit, m/s.
    pub vel_max_m_s: f64,
    /// Operating turn-rate limit, rad/s.
    pub rot_vel_max_rad_s: f64,
    /// k_v, 1/s.
    pub k_v: f64,
    /// k_ω, 1/s.
    pub k_w: f64,
    /// Hand-mode consensus gain, 1/s.
    pub k_hand: f64,
    /// Run the fixed-point controller (what a Cortex-M0 runs) rather than f32.
    pub fixed_point: bool,
    /// Which navigation controller drives the robots.
    pub algorithm: Algorithm,
}

/// The navigation controller of a run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Algorithm {
    /// The firmware's default: obstacle memory, free-corridor search, keep-right,
    /// boundary following (`firmware::nav`).
    Nav,
    /// The paper's fuzzy rule table with NewWay (the reproduction of its figures).
    #[default]
    Paper,
    /// ORCA on true neighbour states (an oracle baseline inside host-sim; no firmware).
    Orca,
}

impl Algorithm {
    /// Every controller, in table order.
    pub const ALL: [Algorithm; 3] = [Algorithm::Nav, Algorithm::Paper, Algorithm::Orca];

    /// Its name on the command line and in tables.
    pub fn name(self) -> &'static str {
        match self {
            Algorithm::Nav => "nav",
            Algorithm::Paper => "paper",
            Algorithm::Orca => "orca",
        }
    }
}

impl std::str::FromStr for Algorithm {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        Algorithm::ALL
            .into_iter()
            .find(|a| a.name() == s)
            .ok_or_else(|| {
                let names: Vec<&str> = Algorithm::ALL.iter().map(|a| a.name()).collect();
                format!(
                    "unknown controller {s:?} (expected one of: {})",
                    names.join(", ")
                )
            })
    }
}

impl Default for ControllerCfg {
    fn default() -> Self {
        ControllerCfg {
            vel_max_m_s: 0.4,
            rot_vel_max_rad_s: 1.0,
            k_v: 0.5,
            k_w: 1.5,
            k_hand: 0.15,
            fixed_point: true,
            algorithm: Algorithm::default(),
        }
    }
}

/// One robot.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobotCfg {
    /// Id, 1..=255; also its number for the speed offset.
    pub id: u8,
    /// `p3dx-sh`, `p3at-sh`, `p3dx` or `p3at`.
    pub model: String,
    /// Start pose: x m, y m, heading degrees.
    pub start: [f64; 3],
    /// A goal given directly, m.
    #[serde(default)]
    pub goal: Option<[f64; 2]>,
    /// Fit only the front sonar ring (8 discs), as on the paper's P3-AT.
    #[serde(default)]
    pub front_sonar_only: bool,
}

/// Goals from consensus.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Formation {
    /// Offsets δ_i, m, in robot order.
    pub offsets: Vec<[f64; 2]>,
    /// `complete`, `cycle` (1→2→…→n→1), or `edges`.
    #[serde(default = "complete")]
    pub graph: String,
    /// Edges `[from, to]` by robot id: `to` hears `from` (for `graph = "edges"`).
    #[serde(default)]
    pub edges: Vec<[u8; 2]>,
    /// `goal` (agree on goals, then drive) or `hand` (online hand-position consensus).
    #[serde(default = "goal_mode")]
    pub mode: String,
    /// Hand distance L, m.
    #[serde(default = "hand")]
    pub hand_distance_m: f64,
}

fn complete() -> String {
    "complete".into()
}
fn goal_mode() -> String {
    "goal".into()
}
fn hand() -> f64 {
    0.1
}

/// An obstacle.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "lowercase", deny_unknown_fields)]
pub enum Obstacle {
    /// A rotated box.
    Box {
        /// Centre, m.
        center: [f64; 2],
        /// Width and height, m.
        size: [f64; 2],
        /// Rotation, degrees.
        #[serde(default)]
        angle_deg: f64,
    },
    /// A cylinder.
    Circle {
        /// Centre, m.
        center: [f64; 2],
        /// Radius, m.
        radius: f64,
    },
    /// A wall segment.
    Wall {
        /// One end, m.
        from: [f64; 2],
        /// The other end, m.
        to: [f64; 2],
    },
}

/// Imperfections.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Noise {
    /// Odometry random scale error per update, fraction (MobileSim: 0.0075).
    pub odometry_frac: f64,
    /// Odometry heading drift, rad per metre.
    pub odometry_drift_rad_per_m: f64,
    /// Sonar range noise, standard deviation, m.
    pub sonar_sigma_m: f64,
    /// Rays hitting a surface beyond this incidence angle miss it (specular), degrees;
    /// 0 = off.
    pub sonar_specular_deg: f64,
    /// Probability a sonar reading is lost.
    pub sonar_dropout: f64,
    /// Probability a serial byte is corrupted (either direction).
    pub serial_corrupt: f64,
    /// Probability a serial byte is dropped (either direction).
    pub serial_drop: f64,
    /// Skid-steer slip of the P3-AT: its body turns this fraction less than its wheels
    /// (and its odometry) say.
    pub skid_slip: f64,
}

/// The radio.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RadioCfg {
    /// Base latency, ms.
    pub latency_ms: f64,
    /// Extra random latency up to this, ms (reorders frames).
    pub jitter_ms: f64,
    /// Probability a frame is lost, per receiver.
    pub loss: f64,
    /// Probability a frame is delivered twice.
    pub duplicate: f64,
    /// Range, m; 0 = unlimited.
    pub range_m: f64,
}

impl Default for RadioCfg {
    fn default() -> Self {
        RadioCfg {
            latency_ms: 10.0,
            jitter_ms: 10.0,
            loss: 0.0,
            duplicate: 0.0,
            range_m: 0.0,
        }
    }
}

/// The scenarios that ship with host-sim: (name, TOML).
pub const BUILTIN: &[(&str, &str)] = &[
    ("rendezvous", include_str!("../scenarios/rendezvous.toml")),
    (
        "hand-position",
        include_str!("../scenarios/hand-position.toml"),
    ),
    ("case1", include_str!("../scenarios/case1.toml")),
    (
        "case1-consensus",
        include_str!("../scenarios/case1-consensus.toml"),
    ),
    ("case2", include_str!("../scenarios/case2.toml")),
    ("case3", include_str!("../scenarios/case3.toml")),
];

impl Scenario {
    /// Parse TOML.
    pub fn from_toml(text: &str) -> Result<Scenario, String> {
        let s: Scenario = toml::from_str(text).map_err(|e| e.to_string())?;
        s.validate()?;
        Ok(s)
    }

    /// Load a shipped scenario by name, or a TOML file by path.
    pub fn load(name_or_path: &str) -> Result<Scenario, String> {
        if let Some((_, text)) = BUILTIN.iter().find(|(n, _)| *n == name_or_path) {
            return Self::from_toml(text);
        }
        let text = std::fs::read_to_string(name_or_path).map_err(|e| {
            format!(
                "{name_or_path}: not a shipped scenario ({}) and not readable: {e}",
                names()
            )
        })?;
        Self::from_toml(&text)
    }

    fn validate(&self) -> Result<(), String> {
        if self.robots.is_empty() {
            return Err("no robots".into());
        }
        for r in &self.robots {
            if firmware::model::RobotModel::from_subtype(&r.model).is_none() {
                return Err(format!("robot {}: unknown model {:?}", r.id, r.model));
            }
            if r.id == 0 {
                return Err("robot id 0 is the operator's".into());
            }
        }
        let mut ids: Vec<u8> = self.robots.iter().map(|r| r.id).collect();
        ids.sort_unstable();
        ids.dedup();
        // Ids are one byte on the radio: a crowd of more than 255 reuses them, which is
        // fine as long as robots sharing an id never hear each other (a radio range).
        let crowd = self.formation.is_none() && self.radio.range_m > 0.0;
        if ids.len() != self.robots.len() && !crowd {
            return Err(
                "robot ids must be distinct (or, beyond 255 robots, set a radio range_m)".into(),
            );
        }
        match &self.formation {
            None if self.robots.iter().any(|r| r.goal.is_none()) => {
                Err("robots without a goal need a [formation]".into())
            }
            Some(f) if f.offsets.len() != self.robots.len() => Err("one offset per robot".into()),
            Some(_) if self.robots.len() > protocol::MAX_ROBOTS => Err(format!(
                "a formation holds at most {} robots",
                protocol::MAX_ROBOTS
            )),
            _ => Ok(()),
        }
    }
}

/// The shipped scenario names.
pub fn names() -> String {
    BUILTIN
        .iter()
        .map(|(n, _)| *n)
        .collect::<Vec<_>>()
        .join(", ")
}

/// A circle swap of `n` P3-DX robots on a circle of radius `radius_m`: each drives to the
/// antipodal point.
pub fn circle_swap(n: usize, radius_m: f64, time_limit_s: f64) -> Scenario {
    let robots = (0..n)
        .map(|i| {
            let a = std::f64::consts::TAU * i as f64 / n as f64;
            let (x, y) = (radius_m * a.cos(), radius_m * a.sin());
            RobotCfg {
                id: ((i % 255) + 1) as u8,
                model: "p3dx-sh".into(),
                start: [x, y, (a + std::f64::consts::PI).to_degrees()],
                goal: Some([-x, -y]),
                front_sonar_only: false,
            }
        })
        .collect();
    Scenario {
        name: format!("circle{n}"),
        description: format!("{n} P3-DX robots swap across a circle of radius {radius_m} m"),
        time_limit_s,
        seed: 1,
        controller: ControllerCfg::default(),
        robots,
        formation: None,
        obstacles: Vec::new(),
        noise: Noise::default(),
        // Neighbours within 10 m hear each other: the fleet's radio traffic grows with N,
        // not N².
        radio: RadioCfg {
            range_m: 10.0,
            ..RadioCfg::default()
        },
    }
}

/// A random room: walls around a `size_m` square, `boxes` random boxes, and `n` P3-DX /
/// P3-AT robots with random starts and goals at least 1 m from everything else. The
/// same seed gives the same room.
pub fn random_room(n: usize, boxes: usize, size_m: f64, seed: u64) -> Scenario {
    use rand::{Rng, SeedableRng};
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let h = size_m / 2.0;
    let mut obstacles = vec![
        Obstacle::Wall {
            from: [-h, -h],
            to: [h, -h],
        },
        Obstacle::Wall {
            from: [h, -h],
            to: [h, h],
        },
        Obstacle::Wall {
            from: [h, h],
            to: [-h, h],
        },
        Obstacle::Wall {
            from: [-h, h],
            to: [-h, -h],
        },
    ];
    let mut taken: Vec<([f64; 2], f64)> = Vec::new();
    let free = |p: [f64; 2], r: f64, taken: &[([f64; 2], f64)]| {
        p[0].abs() < h - r - 0.5
            && p[1].abs() < h - r - 0.5
            && taken
                .iter()
                .all(|(q, rq)| (p[0] - q[0]).hypot(p[1] - q[1]) > r + rq + 0.6)
    };
    let place = |r: f64, taken: &mut Vec<([f64; 2], f64)>, rng: &mut rand_chacha::ChaCha8Rng| {
        for _ in 0..10_000 {
            let p = [rng.gen_range(-h..h), rng.gen_range(-h..h)];
            if free(p, r, taken) {
                taken.push((p, r));
                return Some(p);
            }
        }
        None
    };
    for _ in 0..boxes {
        let (w, d): (f64, f64) = (rng.gen_range(0.3..1.0), rng.gen_range(0.3..1.0));
        if let Some(c) = place(0.5 * w.hypot(d), &mut taken, &mut rng) {
            obstacles.push(Obstacle::Box {
                center: c,
                size: [w, d],
                angle_deg: rng.gen_range(0.0..90.0),
            });
        }
    }
    let mut robots = Vec::new();
    for i in 0..n {
        let Some(s) = place(0.4, &mut taken, &mut rng) else {
            break;
        };
        robots.push(RobotCfg {
            id: ((i % 255) + 1) as u8,
            model: if i % 3 == 2 { "p3at-sh" } else { "p3dx-sh" }.into(),
            start: [s[0], s[1], rng.gen_range(-180.0..180.0)],
            goal: None,
            front_sonar_only: false,
        });
    }
    // Goals: free of obstacles and of each other (not of the starts: robots leave them).
    let mut goal_taken: Vec<([f64; 2], f64)> = taken[..taken.len() - robots.len()].to_vec();
    for r in &mut robots {
        if let Some(g) = place(0.4, &mut goal_taken, &mut rng) {
            r.goal = Some(g);
        }
    }
    robots.retain(|r| r.goal.is_some());
    Scenario {
        name: format!("room{n}-{seed}"),
        description: format!(
            "{n} robots in a random {size_m} m room with {boxes} boxes (seed {seed})"
        ),
        time_limit_s: 60.0 + 2.5 * size_m / 0.4,
        seed,
        controller: ControllerCfg::default(),
        robots,
        formation: None,
        obstacles,
        noise: Noise::default(),
        radio: RadioCfg {
            range_m: 15.0,
            ..RadioCfg::default()
        },
    }
}
