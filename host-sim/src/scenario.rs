//! Scenarios as TOML files. The paper's ship under `host-sim/scenarios/` and are built
//! into the binary, so `host-sim run case1` works from anywhere.

use std::fmt;

use firmware::model::RobotModel;
use serde::{Deserialize, Serialize};

use crate::world::{Shape, V2, clearance, footprint};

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
    /// An ARIA `.map` file (relative to this file): its lines are walls, its points
    /// obstacles, besides `obstacles`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub map: Option<String>,
    /// The map's obstacles once read, each with where it came from (for messages).
    #[serde(skip)]
    pub map_obstacles: Vec<(Obstacle, String)>,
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
    pub model: ModelName,
    /// Start pose: x m, y m, heading degrees.
    pub start: [f64; 3],
    /// A goal given directly, m.
    #[serde(default)]
    pub goal: Option<[f64; 2]>,
    /// Fit only the front sonar ring (8 discs), as on the paper's P3-AT.
    #[serde(default)]
    pub front_sonar_only: bool,
    /// Fit a laser (an LMS-200 at the model's mount), for ARIA programs to turn on; the
    /// firmware does not use it.
    #[serde(default = "fitted")]
    pub laser: bool,
}

fn fitted() -> bool {
    true
}

/// A robot model by its ARCOS subtype, as scenario files name it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum ModelName {
    /// The P3-DX with millimetre odometry units.
    #[serde(rename = "p3dx-sh")]
    P3dxSh,
    /// The P3-AT with millimetre odometry units.
    #[serde(rename = "p3at-sh")]
    P3atSh,
    /// The original P3-DX (odometry in its own units).
    #[serde(rename = "p3dx")]
    P3dx,
    /// The original P3-AT.
    #[serde(rename = "p3at")]
    P3at,
}

impl ModelName {
    /// The firmware's model.
    pub fn model(self) -> &'static RobotModel {
        match self {
            ModelName::P3dxSh => &firmware::model::P3DX_SH,
            ModelName::P3atSh => &firmware::model::P3AT_SH,
            ModelName::P3dx => &firmware::model::P3DX,
            ModelName::P3at => &firmware::model::P3AT,
        }
    }

    /// The subtype string.
    pub fn name(self) -> &'static str {
        self.model().subtype
    }
}

/// How the robots of a formation hear each other.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum GraphKind {
    /// Everyone hears everyone.
    #[default]
    Complete,
    /// Robot 1 → 2 → … → n → 1 (each hears the one before it).
    Cycle,
    /// The `edges` listed.
    Edges,
}

/// What a formation's consensus agrees on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum FormationMode {
    /// Agree on goals, then drive to them.
    #[default]
    Goal,
    /// Online hand-position consensus.
    Hand,
}

/// Goals from consensus.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Formation {
    /// Offsets δ_i, m, in robot order.
    pub offsets: Vec<[f64; 2]>,
    /// `complete`, `cycle` (1→2→…→n→1), or `edges`.
    #[serde(default)]
    pub graph: GraphKind,
    /// Edges `[from, to]` by robot id: `to` hears `from` (for `graph = "edges"`).
    #[serde(default)]
    pub edges: Vec<[u8; 2]>,
    /// `goal` (agree on goals, then drive) or `hand` (online hand-position consensus).
    #[serde(default)]
    pub mode: FormationMode,
    /// Hand distance L, m.
    #[serde(default = "hand")]
    pub hand_distance_m: f64,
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
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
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
    /// Laser range noise, standard deviation, m.
    pub laser_sigma_m: f64,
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

/// How far from the origin anything in a world may be, m (a world's grids are sized
/// from its extent).
pub const WORLD_M: f64 = 10_000.0;

/// What is wrong with a scenario, and where.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ScenarioError {
    /// The file, or the shipped scenario's name.
    pub file: String,
    /// Line and column, from 1, where the text shows it.
    pub at: Option<(usize, usize)>,
    /// What is wrong, and what was expected.
    pub message: String,
}

impl fmt::Display for ScenarioError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self.at {
            Some((line, col)) => write!(f, "{}:{line}:{col}: {}", self.file, self.message),
            None => write!(f, "{}: {}", self.file, self.message),
        }
    }
}

impl std::error::Error for ScenarioError {}

impl From<ScenarioError> for String {
    fn from(e: ScenarioError) -> String {
        e.to_string()
    }
}

/// One step of the way to a value in a scenario: a key or a list index.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Seg {
    Key(&'static str),
    Index(usize),
}

/// A value that is wrong: where it is, and what is wrong with it.
pub(crate) struct Bad {
    path: Vec<Seg>,
    pub(crate) message: String,
}

fn bad(path: &[Seg], message: impl Into<String>) -> Bad {
    Bad {
        path: path.to_vec(),
        message: message.into(),
    }
}

/// The path as a reader would write it: `robots[2].start`.
fn path_name(path: &[Seg]) -> String {
    let mut out = String::new();
    for seg in path {
        match seg {
            Seg::Key(k) if out.is_empty() => out.push_str(k),
            Seg::Key(k) => {
                out.push('.');
                out.push_str(k);
            }
            Seg::Index(i) => out.push_str(&format!("[{i}]")),
        }
    }
    out
}

/// The byte offset where the value at `path` (or the nearest of its parents that has a
/// place in the text) is written.
fn offset_of(text: &str, path: &[Seg]) -> Option<usize> {
    use toml_edit::{Item, Value};
    enum At<'a> {
        Item(&'a Item),
        Table(&'a toml_edit::Table),
        Value(&'a Value),
    }
    let doc = toml_edit::ImDocument::parse(text).ok()?;
    let mut at = At::Table(doc.as_table());
    let mut found = None;
    for seg in path {
        let next = match (seg, &at) {
            (Seg::Key(k), _) => {
                let table: Option<&dyn toml_edit::TableLike> = match at {
                    At::Table(t) => Some(t),
                    At::Item(item) => item.as_table_like(),
                    At::Value(Value::InlineTable(t)) => Some(t),
                    At::Value(_) => None,
                };
                table.and_then(|t| t.get_key_value(k)).map(|(key, item)| {
                    found = key.span().map(|r| r.start).or(found);
                    At::Item(item)
                })
            }
            (Seg::Index(i), At::Item(Item::ArrayOfTables(a))) => a.get(*i).map(|t| {
                found = t.span().map(|r| r.start).or(found);
                At::Table(t)
            }),
            (Seg::Index(i), At::Item(Item::Value(Value::Array(a))))
            | (Seg::Index(i), At::Value(Value::Array(a))) => a.get(*i).map(|v| {
                found = v.span().map(|r| r.start).or(found);
                At::Value(v)
            }),
            _ => None,
        };
        match next {
            Some(n) => at = n,
            None => break,
        }
    }
    found
}

/// Line and column, from 1, of a byte offset.
fn line_col(text: &str, offset: usize) -> (usize, usize) {
    let before = text.get(..offset).unwrap_or(text);
    let line = before.matches('\n').count() + 1;
    let col = before.rsplit('\n').next().map_or(0, |l| l.chars().count()) + 1;
    (line, col)
}

impl Scenario {
    /// Parse TOML (errors name the text `(inline)`).
    pub fn from_toml(text: &str) -> Result<Scenario, ScenarioError> {
        Self::from_toml_named(text, "(inline)")
    }

    /// Parse TOML read from `file` (for the errors), and check every value.
    pub fn from_toml_named(text: &str, file: &str) -> Result<Scenario, ScenarioError> {
        let mut s: Scenario = toml::from_str(text).map_err(|e| ScenarioError {
            file: file.to_string(),
            at: e.span().map(|r| line_col(text, r.start)),
            message: e.message().trim_end().to_string(),
        })?;
        if let Some(m) = &s.map {
            // Relative to the scenario file (to the working directory for inline text).
            let dir = std::path::Path::new(file)
                .parent()
                .filter(|_| file != "(inline)")
                .unwrap_or(std::path::Path::new(""));
            let map = crate::map::Map::load(&dir.join(m)).map_err(|e| match e.line {
                Some(line) => ScenarioError {
                    file: e.file,
                    at: Some((line, 1)),
                    message: e.message,
                },
                // Not readable at all: said where the scenario names it.
                None => ScenarioError {
                    file: file.to_string(),
                    at: offset_of(text, &[Seg::Key("map")]).map(|o| line_col(text, o)),
                    message: format!("map: {}: {}", e.file, e.message),
                },
            })?;
            s.map_obstacles = map_obstacles(&map, m);
        }
        s.validate().map_err(|b| ScenarioError {
            file: file.to_string(),
            at: offset_of(text, &b.path).map(|o| line_col(text, o)),
            message: if b.path.is_empty() {
                b.message
            } else {
                format!("{}: {}", path_name(&b.path), b.message)
            },
        })?;
        Ok(s)
    }

    /// Load a shipped scenario by name, or a TOML file by path.
    pub fn load(name_or_path: &str) -> Result<Scenario, ScenarioError> {
        if let Some((name, text)) = BUILTIN.iter().find(|(n, _)| *n == name_or_path) {
            return Self::from_toml_named(text, name);
        }
        let text = std::fs::read_to_string(name_or_path).map_err(|e| ScenarioError {
            file: name_or_path.to_string(),
            at: None,
            message: format!("not a shipped scenario ({}) and not readable: {e}", names()),
        })?;
        Self::from_toml_named(&text, name_or_path)
    }

    /// Check what the types cannot: numbers in range, robots placed where they fit,
    /// a formation that matches its robots.
    fn validate(&self) -> Result<(), Bad> {
        use Seg::{Index, Key};
        let finite = |path: &[Seg], v: &[f64]| {
            if v.iter().all(|x| x.is_finite()) {
                Ok(())
            } else {
                Err(bad(path, "must be a finite number"))
            }
        };
        let place = |path: &[Seg], v: &[f64]| {
            if v.iter().all(|x| x.abs() <= WORLD_M) {
                Ok(())
            } else {
                Err(bad(
                    path,
                    format!("must be a place within {WORLD_M} m of the origin (is {v:?})"),
                ))
            }
        };
        let positive = |path: &[Seg], v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(bad(path, format!("must be greater than 0 (is {v})")))
            }
        };
        let at_least_0 = |path: &[Seg], v: f64| {
            if v.is_finite() && v >= 0.0 {
                Ok(())
            } else {
                Err(bad(path, format!("must be 0 or more (is {v})")))
            }
        };
        let probability = |path: &[Seg], v: f64| {
            if (0.0..=1.0).contains(&v) {
                Ok(())
            } else {
                Err(bad(path, format!("is a probability: 0 to 1 (is {v})")))
            }
        };
        positive(&[Key("time_limit_s")], self.time_limit_s)?;
        let c = &self.controller;
        let ctl = |k| [Key("controller"), Key(k)];
        positive(&ctl("vel_max_m_s"), c.vel_max_m_s)?;
        positive(&ctl("rot_vel_max_rad_s"), c.rot_vel_max_rad_s)?;
        positive(&ctl("k_v"), c.k_v)?;
        positive(&ctl("k_w"), c.k_w)?;
        at_least_0(&ctl("k_hand"), c.k_hand)?;
        let n = &self.noise;
        let noise = |k| [Key("noise"), Key(k)];
        at_least_0(&noise("odometry_frac"), n.odometry_frac)?;
        finite(
            &noise("odometry_drift_rad_per_m"),
            &[n.odometry_drift_rad_per_m],
        )?;
        at_least_0(&noise("sonar_sigma_m"), n.sonar_sigma_m)?;
        if !(0.0..=90.0).contains(&n.sonar_specular_deg) {
            return Err(bad(
                &noise("sonar_specular_deg"),
                format!(
                    "must be 0 (off) to 90 degrees (is {})",
                    n.sonar_specular_deg
                ),
            ));
        }
        probability(&noise("sonar_dropout"), n.sonar_dropout)?;
        probability(&noise("serial_corrupt"), n.serial_corrupt)?;
        probability(&noise("serial_drop"), n.serial_drop)?;
        probability(&noise("skid_slip"), n.skid_slip)?;
        at_least_0(&noise("laser_sigma_m"), n.laser_sigma_m)?;
        let r = &self.radio;
        let radio = |k| [Key("radio"), Key(k)];
        at_least_0(&radio("latency_ms"), r.latency_ms)?;
        at_least_0(&radio("jitter_ms"), r.jitter_ms)?;
        probability(&radio("loss"), r.loss)?;
        probability(&radio("duplicate"), r.duplicate)?;
        at_least_0(&radio("range_m"), r.range_m)?;

        let shapes = self.obstacle_shapes().map_err(|(i, b)| Bad {
            path: [vec![Key("obstacles"), Index(i)], b.path].concat(),
            message: b.message,
        })?;
        if self.robots.is_empty() {
            return Err(bad(&[], "no robots: give at least one [[robots]]"));
        }
        // Ids are one byte on the radio: a crowd of more than 255 reuses them, which is
        // fine as long as robots sharing an id never hear each other (a radio range).
        let crowd = self.formation.is_none() && self.radio.range_m > 0.0;
        let mut first_of_id: [Option<usize>; 256] = [None; 256];
        let mut footprints: Vec<Shape> = Vec::with_capacity(self.robots.len());
        for (i, rb) in self.robots.iter().enumerate() {
            let at = |k| [Key("robots"), Index(i), Key(k)];
            let who = format!("robot {}", rb.id);
            if rb.id == 0 {
                return Err(bad(&at("id"), "0 is the operator's id: use 1 to 255"));
            }
            match first_of_id[usize::from(rb.id)] {
                Some(j) if !crowd => {
                    return Err(bad(
                        &at("id"),
                        format!(
                            "id {} is also robots[{j}]'s (ids must be distinct; beyond 255 \
                             robots, set a radio range_m)",
                            rb.id
                        ),
                    ));
                }
                Some(_) => {}
                None => first_of_id[usize::from(rb.id)] = Some(i),
            }
            finite(&at("start"), &rb.start)?;
            place(&at("start"), &rb.start[..2])?;
            let model = rb.model.model();
            let (x, y, th) = (rb.start[0], rb.start[1], rb.start[2].to_radians());
            let body = footprint(model, x, y, th);
            for (j, o) in shapes.iter().enumerate() {
                if clearance(&body, o) <= 0.0 {
                    return Err(bad(
                        &at("start"),
                        format!("{who} starts overlapping {}", self.obstacle_name(j)),
                    ));
                }
            }
            if let Some(g) = rb.goal {
                finite(&at("goal"), &g)?;
                place(&at("goal"), &g)?;
                // The goal is for the centre: it must be at least the body's half-width
                // from every obstacle, or the robot can never get there.
                let half = f64::from(model.footprint_radius_mm.max(model.footprint_half_width_mm))
                    / 1000.0;
                let centre = Shape::Circle {
                    c: V2::new(g[0], g[1]),
                    r: half,
                };
                for (j, o) in shapes.iter().enumerate() {
                    if clearance(&centre, o) <= 0.0 {
                        return Err(bad(
                            &at("goal"),
                            format!(
                                "{who}'s goal is within its half-width ({half} m) of \
                                 {}: it cannot get there",
                                self.obstacle_name(j)
                            ),
                        ));
                    }
                }
            }
            footprints.push(body);
        }
        // Robots overlapping at the start (pairs near enough to touch; a grid keeps a
        // crowd of thousands quick).
        let mut grid = crate::world::Grid::new(2.0);
        for (i, f) in footprints.iter().enumerate() {
            let (c, r) = f.bound();
            grid.place(i, c, r);
        }
        let mut near = Vec::new();
        for (i, f) in footprints.iter().enumerate() {
            let (c, r) = f.bound();
            near.clear();
            grid.query(c, r, &mut near);
            for &j in near.iter().filter(|&&j| j < i) {
                if clearance(f, &footprints[j]) <= 0.0 {
                    return Err(bad(
                        &[Key("robots"), Index(i), Key("start")],
                        format!(
                            "robot {} starts overlapping robots[{j}] (robot {})",
                            self.robots[i].id, self.robots[j].id
                        ),
                    ));
                }
            }
        }
        match &self.formation {
            None => {
                if let Some(i) = self.robots.iter().position(|r| r.goal.is_none()) {
                    return Err(bad(
                        &[Key("robots"), Index(i)],
                        format!(
                            "robot {} has no goal: give it a goal, or give a [formation]",
                            self.robots[i].id
                        ),
                    ));
                }
            }
            Some(f) => self.validate_formation(f)?,
        }
        Ok(())
    }

    fn validate_formation(&self, f: &Formation) -> Result<(), Bad> {
        use Seg::{Index, Key};
        let at = |k| [Key("formation"), Key(k)];
        let n = self.robots.len();
        if n > protocol::MAX_ROBOTS {
            return Err(bad(
                &[Key("formation")],
                format!(
                    "a formation holds at most {} robots; this scenario has {n} (drop the \
                     [formation] and give each robot a goal)",
                    protocol::MAX_ROBOTS
                ),
            ));
        }
        if f.offsets.len() != n {
            return Err(bad(
                &at("offsets"),
                format!(
                    "one offset per robot: {} given for {n} robots",
                    f.offsets.len()
                ),
            ));
        }
        for (i, o) in f.offsets.iter().enumerate() {
            if !o.iter().all(|v| v.is_finite()) {
                return Err(bad(
                    &[Key("formation"), Key("offsets"), Index(i)],
                    "must be finite numbers",
                ));
            }
        }
        if f.mode == FormationMode::Hand
            && !(f.hand_distance_m.is_finite() && f.hand_distance_m > 0.0)
        {
            return Err(bad(
                &at("hand_distance_m"),
                format!("must be greater than 0 (is {})", f.hand_distance_m),
            ));
        }
        match f.graph {
            GraphKind::Edges if f.edges.is_empty() => {
                return Err(bad(&at("graph"), "graph = \"edges\" needs a list of edges"));
            }
            GraphKind::Complete | GraphKind::Cycle if !f.edges.is_empty() => {
                return Err(bad(
                    &at("edges"),
                    "edges are used only with graph = \"edges\"",
                ));
            }
            _ => {}
        }
        for (k, e) in f.edges.iter().enumerate() {
            let path = [Key("formation"), Key("edges"), Index(k)];
            for id in e {
                if !self.robots.iter().any(|r| r.id == *id) {
                    return Err(bad(&path, format!("no robot has id {id}")));
                }
            }
            if e[0] == e[1] {
                return Err(bad(&path, format!("an edge from robot {} to itself", e[0])));
            }
        }
        Ok(())
    }

    /// The obstacles as the world's shapes; or the first bad one (its index, and what
    /// is wrong, relative to it).
    pub(crate) fn obstacle_shapes(&self) -> Result<Vec<Shape>, (usize, Bad)> {
        self.obstacles
            .iter()
            .chain(self.map_obstacles.iter().map(|(o, _)| o))
            .enumerate()
            .map(|(i, o)| o.shape().map_err(|b| (i, b)))
            .collect()
    }

    /// Obstacle `j` of [`Scenario::obstacle_shapes`], for messages: `obstacles[2] (a box)`,
    /// or the map's, by file and line.
    fn obstacle_name(&self, j: usize) -> String {
        match self.obstacles.get(j) {
            Some(o) => format!("obstacles[{j}] ({})", o.kind()),
            None => self
                .map_obstacles
                .get(j - self.obstacles.len())
                .map_or_else(|| format!("obstacle {j}"), |(_, at)| at.clone()),
        }
    }
}

impl Obstacle {
    /// What kind it is, for messages.
    fn kind(&self) -> &'static str {
        match self {
            Obstacle::Box { .. } => "a box",
            Obstacle::Circle { .. } => "a circle",
            Obstacle::Wall { .. } => "a wall",
        }
    }

    /// Its shape in the world, once its numbers are checked.
    fn shape(&self) -> Result<Shape, Bad> {
        use Seg::Key;
        let finite = |k, v: &[f64]| {
            if v.iter().all(|x| x.is_finite() && x.abs() <= WORLD_M) {
                Ok(())
            } else {
                Err(bad(
                    &[Key(k)],
                    format!("must be finite numbers within {WORLD_M} m (are {v:?})"),
                ))
            }
        };
        Ok(match self {
            Obstacle::Box {
                center,
                size,
                angle_deg,
            } => {
                finite("center", center)?;
                if !angle_deg.is_finite() {
                    return Err(bad(&[Key("angle_deg")], "must be a finite number"));
                }
                if !size
                    .iter()
                    .all(|v| v.is_finite() && *v > 0.0 && *v <= WORLD_M)
                {
                    return Err(bad(
                        &[Key("size")],
                        format!(
                            "width and height must be greater than 0 and at most {WORLD_M} m \
                             (are {size:?})"
                        ),
                    ));
                }
                Shape::rect(
                    V2::new(center[0], center[1]),
                    size[0],
                    size[1],
                    angle_deg.to_radians(),
                )
            }
            Obstacle::Circle { center, radius } => {
                finite("center", center)?;
                if !(radius.is_finite() && *radius > 0.0 && *radius <= WORLD_M) {
                    return Err(bad(
                        &[Key("radius")],
                        format!("must be greater than 0 and at most {WORLD_M} m (is {radius})"),
                    ));
                }
                Shape::Circle {
                    c: V2::new(center[0], center[1]),
                    r: *radius,
                }
            }
            Obstacle::Wall { from, to } => {
                finite("from", from)?;
                finite("to", to)?;
                if from == to {
                    return Err(bad(&[Key("to")], "a wall needs two different ends"));
                }
                Shape::segment(V2::new(from[0], from[1]), V2::new(to[0], to[1]))
            }
        })
    }
}

/// A map's lines as walls and its points as boxes of its resolution (a line with both
/// ends at one place is a point), each named by the map file `name` and its line.
pub fn map_obstacles(map: &crate::map::Map, name: &str) -> Vec<(Obstacle, String)> {
    let cell = map.resolution_m;
    let point = |c: [f64; 2]| Obstacle::Box {
        center: c,
        size: [cell, cell],
        angle_deg: 0.0,
    };
    let lines = map.lines.iter().map(|&(from, to, line)| {
        let o = if from == to {
            point(from)
        } else {
            Obstacle::Wall { from, to }
        };
        (o, format!("the wall of {name} line {line}"))
    });
    let points = map
        .points
        .iter()
        .map(|&(p, line)| (point(p), format!("the point of {name} line {line}")));
    lines.chain(points).collect()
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
                model: ModelName::P3dxSh,
                start: [x, y, (a + std::f64::consts::PI).to_degrees()],
                goal: Some([-x, -y]),
                front_sonar_only: false,
                laser: true,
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
        map: None,
        map_obstacles: Vec::new(),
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
/// same seed gives the same room. A layout that leaves no room for all `n` is drawn
/// again (from the seed's next random stream); an error says when none fits.
pub fn random_room(n: usize, boxes: usize, size_m: f64, seed: u64) -> Result<Scenario, String> {
    use rand::SeedableRng;
    const ATTEMPTS: u64 = 100;
    if !(size_m.is_finite() && size_m > 2.0) {
        return Err(format!(
            "a room must be more than 2 m across (is {size_m} m)"
        ));
    }
    for attempt in 0..ATTEMPTS {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        rng.set_stream(attempt);
        if let Some(s) = room_layout(n, boxes, size_m, seed, &mut rng) {
            return Ok(s);
        }
    }
    Err(format!(
        "no layout of {ATTEMPTS} tried fits {n} robots (a start and a goal each, 1 m apart) \
         and {boxes} boxes in a {size_m} m room: make the room larger, or place fewer"
    ))
}

/// One try at [`random_room`]: `None` when not every robot found a start and a goal.
fn room_layout(
    n: usize,
    boxes: usize,
    size_m: f64,
    seed: u64,
    rng: &mut rand_chacha::ChaCha8Rng,
) -> Option<Scenario> {
    use rand::Rng;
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
        let c = place(0.5 * w.hypot(d), &mut taken, rng)?;
        obstacles.push(Obstacle::Box {
            center: c,
            size: [w, d],
            angle_deg: rng.gen_range(0.0..90.0),
        });
    }
    let mut robots = Vec::new();
    for i in 0..n {
        let s = place(0.4, &mut taken, rng)?;
        robots.push(RobotCfg {
            id: ((i % 255) + 1) as u8,
            model: if i % 3 == 2 {
                ModelName::P3atSh
            } else {
                ModelName::P3dxSh
            },
            start: [s[0], s[1], rng.gen_range(-180.0..180.0)],
            goal: None,
            front_sonar_only: false,
            laser: true,
        });
    }
    // Goals: free of obstacles and of each other (not of the starts: robots leave them).
    let mut goal_taken: Vec<([f64; 2], f64)> = taken[..taken.len() - robots.len()].to_vec();
    for r in &mut robots {
        r.goal = Some(place(0.4, &mut goal_taken, rng)?);
    }
    Some(Scenario {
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
        map: None,
        map_obstacles: Vec::new(),
    })
}
