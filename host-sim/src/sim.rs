//! The lockstep simulation: each robot's firmware [`Node`] talks ARIA bytes to its own
//! [`SimPioneer`] and protocol frames over a simulated radio, in a world with sonar.
//!
//! Virtual time advances in fixed 10 ms steps; every random draw comes from one ChaCha
//! stream seeded by the scenario seed, and everything is visited in robot order, so the
//! same scenario and seed give the same trace, bit for bit.

use firmware::math::{Fx, Real};
use firmware::model::RobotModel;
use firmware::node::{Controller, Fault, Mode, Node, NodeConfig, WorldPose};
use firmware::time::Instant;
use protocol::{Gains as PGains, Key, MAX_ROBOTS, Mission, Phase, PointMm};
use rand::Rng;
use rand_chacha::ChaCha8Rng;

use crate::arcos::{OdometryNoise, SimPioneer};
use crate::orca::{OrcaBrain, OrcaWorld};
use crate::scenario::{Algorithm, FormationMode, GraphKind, Scenario};
use crate::world::{
    Grid, Shape, StaticGrid, V2, circle_clearance, circle_rays, clearance, footprint,
};

/// The simulation step.
pub const STEP_MS: u64 = 10;
/// Trace sample period.
pub const SAMPLE_MS: u64 = 100;
/// The fleet key used in simulation: the public test key ([`protocol::TEST_KEY`]),
/// which authenticates nothing; `drive` refuses it for a real robot.
pub const SIM_KEY: Key = protocol::TEST_KEY;

/// What host-sim needs from a Node, whichever number type it runs on.
pub trait Brain {
    /// Bytes from the Pioneer.
    fn handle_aria(&mut self, now: Instant, bytes: &[u8]);
    /// Bytes for the Pioneer.
    fn poll_aria(&mut self, now: Instant, out: &mut [u8]) -> usize;
    /// The phase.
    fn phase(&self) -> Phase;
    /// When the node next needs polling (the sans-IO deadline).
    fn poll_at(&self) -> Instant;
    /// One radio frame (a brain without a radio ignores it).
    fn handle_radio(&mut self, _now: Instant, _frame: &[u8]) {}
    /// A radio frame to send (as `firmware::node::Node::poll_radio`).
    fn poll_radio(
        &mut self,
        _now: Instant,
        _out: &mut [u8],
    ) -> Result<Option<usize>, protocol::Error> {
        Ok(None)
    }
    /// The agreed or given goal.
    fn goal(&self) -> Option<PointMm> {
        None
    }
    /// Faults entered so far, by kind (`firmware::node::Fault::kind`).
    fn faults_by_kind(&self) -> [u32; Fault::KINDS] {
        [0; Fault::KINDS]
    }
    /// Radio frames refused so far, by cause (`protocol::Error::index`; `unwanted`: those
    /// dropped unchecked, from a sender outside the mission).
    fn radio_refused(&self) -> [u32; protocol::Error::KINDS] {
        [0; protocol::Error::KINDS]
    }
    /// Where the firmware believes the robot is (world frame), once it knows.
    fn believed_pose(&self) -> Option<WorldPose> {
        None
    }
    /// FO of the last avoidance step.
    fn front(&self) -> f64 {
        0.0
    }
    /// The last avoidance input as plain numbers: x, y, θ, goal x, goal y, speed,
    /// driven (m, rad, m/s), and the 16 ranges (m).
    fn recorded_input(&self) -> Option<RecordedInput> {
        None
    }
}

/// An avoidance input recorded from a run, in plain numbers.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RecordedInput {
    /// x, y, θ, goal x, goal y, speed, driven.
    pub scalars: [f64; 7],
    /// Sonar ranges, m (`None` = stale).
    pub ranges: [Option<f64>; 16],
}

impl<R: Real> Brain for Node<R> {
    fn handle_aria(&mut self, now: Instant, bytes: &[u8]) {
        Node::handle_aria(self, now, bytes)
    }
    fn handle_radio(&mut self, now: Instant, frame: &[u8]) {
        Node::handle_radio(self, now, frame)
    }
    fn poll_aria(&mut self, now: Instant, out: &mut [u8]) -> usize {
        Node::poll_aria(self, now, out)
    }
    fn poll_radio(
        &mut self,
        now: Instant,
        out: &mut [u8],
    ) -> Result<Option<usize>, protocol::Error> {
        Node::poll_radio(self, now, out)
    }
    fn phase(&self) -> Phase {
        Node::phase(self)
    }
    fn goal(&self) -> Option<PointMm> {
        Node::goal(self)
    }
    fn faults_by_kind(&self) -> [u32; Fault::KINDS] {
        self.stats().faults_by_kind
    }
    fn radio_refused(&self) -> [u32; protocol::Error::KINDS] {
        // Frames dropped unchecked (a sender outside the mission) go in the `unwanted` slot.
        let mut by = self.stats().refused_by_cause;
        by[protocol::Error::Unwanted.index()] = self.stats().frames_ignored;
        by
    }
    fn believed_pose(&self) -> Option<WorldPose> {
        Node::pose(self)
    }
    fn front(&self) -> f64 {
        match self.last_nav() {
            Some(n) => f64::from(u8::from(n.avoiding)),
            None => self.last_output().map_or(0.0, |o| o.mu.front.to_f64()),
        }
    }
    fn poll_at(&self) -> Instant {
        Node::poll_at(self)
    }
    fn recorded_input(&self) -> Option<RecordedInput> {
        self.last_input().map(|i| RecordedInput {
            scalars: [
                i.pose.x_m.to_f64(),
                i.pose.y_m.to_f64(),
                i.pose.th_rad.to_f64(),
                i.goal.x_m.to_f64(),
                i.goal.y_m.to_f64(),
                i.vel_m_s.to_f64(),
                i.driven_m.to_f64(),
            ],
            ranges: i.range_m.map(|r| r.map(Real::to_f64)),
        })
    }
}

/// The robots' firmware, by robot index: [`Index`](std::ops::Index) gives robot `i`'s
/// brain.
///
/// The fleet's nodes, all of one number type, sit side by side in one vector. Allocated one
/// by one they would come at the allocator's size-class stride (jemalloc's 6 KiB class:
/// 96 cache lines), where the same field of every node falls in one cache set out of 32
/// (a simulated 2 MB cache missed 7.2 times per robot-tick, against 6.3 now); side by
/// side at their own size (6000 B) they spread over all of them. A robot can be handed
/// another brain ([`Sim::replace_brain`]: an external client, a test's), which then
/// answers for it.
pub struct Brains {
    fleet: Fleet,
    replaced: Vec<Option<Box<dyn Brain>>>,
}

/// The fleet's own nodes.
enum Fleet {
    Fx(Vec<Node<Fx>>),
    F32(Vec<Node<f32>>),
    /// The `orca` baseline's oracle brains (with the obstacles as ORCA sees them).
    Orca(Vec<OrcaBrain>, Box<OrcaWorld>),
}

impl Brains {
    /// How many robots.
    pub fn len(&self) -> usize {
        self.replaced.len()
    }

    /// No robots.
    pub fn is_empty(&self) -> bool {
        self.replaced.is_empty()
    }

    /// Robot `i`'s last `nav` step, in plain numbers.
    pub fn nav_output(&self, i: usize) -> Option<NavSummary> {
        fn of<R: Real>(n: &firmware::nav::NavOutput<R>) -> NavSummary {
            NavSummary {
                heading_rad: n.heading_rad.to_f64(),
                goal_bearing_rad: n.goal_bearing_rad.to_f64(),
                free_ahead_m: n.free_ahead_m.to_f64(),
                avoiding: n.avoiding,
                following: n.following,
                memory_points: n.memory_points,
            }
        }
        match &self.fleet {
            Fleet::Fx(v) => v.get(i)?.last_nav().map(of),
            Fleet::F32(v) => v.get(i)?.last_nav().map(of),
            Fleet::Orca(..) => None,
        }
    }
}

/// A `nav` step's result in plain numbers (see `firmware::nav::NavOutput`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NavSummary {
    /// The heading steered for, relative to the robot's, rad.
    pub heading_rad: f64,
    /// The goal's bearing, relative, rad.
    pub goal_bearing_rad: f64,
    /// Free length straight ahead, m.
    pub free_ahead_m: f64,
    /// Avoiding.
    pub avoiding: bool,
    /// Following a boundary.
    pub following: bool,
    /// Points in the memory.
    pub memory_points: u8,
}

impl std::ops::Index<usize> for Brains {
    type Output = dyn Brain;

    #[inline]
    fn index(&self, i: usize) -> &(dyn Brain + 'static) {
        if let Some(b) = &self.replaced[i] {
            return b.as_ref();
        }
        match &self.fleet {
            Fleet::Fx(v) => &v[i],
            Fleet::F32(v) => &v[i],
            Fleet::Orca(v, _) => &v[i],
        }
    }
}

impl std::ops::IndexMut<usize> for Brains {
    #[inline]
    fn index_mut(&mut self, i: usize) -> &mut (dyn Brain + 'static) {
        if let Some(b) = &mut self.replaced[i] {
            return b.as_mut();
        }
        match &mut self.fleet {
            Fleet::Fx(v) => &mut v[i],
            Fleet::F32(v) => &mut v[i],
            Fleet::Orca(v, _) => &mut v[i],
        }
    }
}

/// Every robot's samples, time-major: row `k` holds each robot's `k`-th sample, in
/// robot order ([`Traces::of`] gives one robot's).
///
/// The rows go into chunks of about 1 MiB that are never moved: a thousand traces grown
/// one vector each would all double in the same step (at 12.8 s, 25.6 s, ...: megabytes
/// copied and as many fresh pages faulted in at once, 10 to 100 ms each time),
/// and each sample time would write a cache line in each of them. Here a sample time
/// writes one run of memory, and a new chunk comes every few seconds.
#[derive(Debug, Clone)]
pub struct Traces {
    /// Robots per row.
    robots: usize,
    /// Rows per chunk.
    rows_per_chunk: usize,
    chunks: Vec<Vec<Sample>>,
}

impl Traces {
    /// The chunks' size, in samples (of 64 bytes).
    const CHUNK_SAMPLES: usize = 16 * 1024;

    /// Empty, for `robots` robots; `rows` is how many sample times there will be at most
    /// (a chunk holds no more).
    fn new(robots: usize, rows: usize) -> Self {
        let rows_per_chunk = (Self::CHUNK_SAMPLES / robots.max(1)).clamp(1, rows.max(1));
        Self::with_rows_per_chunk(robots, rows_per_chunk)
    }

    fn with_rows_per_chunk(robots: usize, rows_per_chunk: usize) -> Self {
        Traces {
            robots,
            rows_per_chunk,
            chunks: Vec::new(),
        }
    }

    /// Append the next sample: each row's, robot by robot in robot order.
    fn push(&mut self, s: Sample) {
        let per_chunk = self.rows_per_chunk * self.robots;
        match self.chunks.last_mut() {
            Some(c) if c.len() < per_chunk => c.push(s),
            _ => {
                let mut c = Vec::with_capacity(per_chunk);
                c.push(s);
                self.chunks.push(c);
            }
        }
    }

    /// How many sample times.
    pub fn len(&self) -> usize {
        let samples: usize = self.chunks.iter().map(Vec::len).sum();
        samples / self.robots.max(1)
    }

    /// No samples yet.
    pub fn is_empty(&self) -> bool {
        self.chunks.is_empty()
    }

    /// Robot `i`'s samples, in time order (none for a robot that is not there: a row's
    /// stride would otherwise run into the next row's robots).
    pub fn of(&self, i: usize) -> impl Iterator<Item = &Sample> + Clone + '_ {
        let n = self.robots;
        let chunks = if i < n { &self.chunks[..] } else { &[] };
        chunks.iter().flat_map(move |c| c.iter().skip(i).step_by(n))
    }
}

/// One sample of one robot.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Sample {
    /// Time, s.
    pub t_s: f64,
    /// True pose: x m, y m, heading rad.
    pub x_m: f64,
    /// m.
    pub y_m: f64,
    /// rad.
    pub th_rad: f64,
    /// Actual forward speed, m/s.
    pub v_m_s: f64,
    /// Actual turn rate, rad/s.
    pub w_rad_s: f64,
    /// The Node's phase.
    pub phase: Phase,
    /// FO membership of the last avoidance step.
    pub front: f64,
}

/// (sin, cos) of each sonar disc's heading on a model, shared by the model's robots.
type SonarDiscs = std::rc::Rc<[SonarDisc]>;

/// A sonar disc of a model, as the simulated sonar uses it.
#[derive(Debug, Clone, Copy)]
struct SonarDisc {
    /// Its heading on the robot, rad, and that angle's (sin, cos).
    heading_rad: f64,
    turn: (f64, f64),
    /// Its position on the robot, m.
    x_m: f64,
    y_m: f64,
}

/// A robot in the simulation.
///
/// `repr(C)` keeps the fields in this order: what each step reads first, then the
/// controller (whose own step state comes first), then what is read now and then.
#[repr(C)]
pub struct SimRobot {
    /// Its model.
    pub model: &'static RobotModel,
    /// True pose: x, y m, heading rad.
    pub pose: (f64, f64, f64),
    /// sin and cos of the last heading used (the mid-step one, or the sonar's).
    trig: crate::arcos::SinCos,
    /// The goal the report judges against (given, or the central consensus).
    pub goal: [f64; 2],
    /// Hand mode: the hand distance L; the goal is then the hand point's.
    pub hand_m: Option<f64>,
    /// First time within the goal tolerance for good, s.
    pub reached_at: Option<f64>,
    /// Distance driven, m.
    pub path_m: f64,
    /// Contacts this robot began.
    pub contacts: u32,
    /// In a contact: stalled against something, and not yet clear of it again.
    in_contact: bool,
    /// While `path_m` is below this, the robot is surely still farther than the tolerance
    /// from its goal: it was that much farther when last measured, and its centre has not
    /// moved more than it drove since (centre mode only; −∞ when not known).
    far_until_path_m: f64,
    /// Its id.
    pub id: u8,
    /// The simulated controller.
    pub pioneer: SimPioneer,
    /// Its sonar discs' headings (sin, cos) and positions: one table per model, shared by
    /// its robots (so a thousand robots' sonar reads one table, not a thousand).
    sonar_discs: SonarDiscs,
    /// Each disc's cone sectors at the heading they were worked out for.
    cones: ConeSectors,
    /// Start pose.
    pub start: (f64, f64, f64),
}

impl SimRobot {
    /// The point judged against the goal: the centre, or the hand point in hand mode.
    pub fn judged_point(&self) -> [f64; 2] {
        let (x, y, th) = self.pose;
        match self.hand_m {
            Some(l) => [x + l * th.cos(), y + l * th.sin()],
            None => [x, y],
        }
    }

    /// Surely farther than the tolerance from the goal (a test without the square root
    /// that gives the same answer as `goal_error_m() > GOAL_TOL_M` wherever it says yes).
    /// When it is, in centre mode, it also says until when it will surely stay so:
    /// `far_until_path_m`.
    fn far_from_goal(&mut self) -> bool {
        let p = self.judged_point();
        let (dx, dy) = (p[0] - self.goal[0], p[1] - self.goal[1]);
        let margin = GOAL_TOL_M * (1.0 + 1e-9);
        let d2 = dx * dx + dy * dy;
        let far = d2 > margin * margin;
        if far && self.hand_m.is_none() {
            // The centre moves by its chord each step, |v| dt: what `path_m` adds. Until
            // it has driven the distance beyond the margin (less 1 nm for rounding), the
            // test above still says far.
            self.far_until_path_m = self.path_m + (d2.sqrt() - margin) - 1e-9;
        }
        far
    }

    /// Distance from the goal.
    pub fn goal_error_m(&self) -> f64 {
        let p = self.judged_point();
        (p[0] - self.goal[0]).hypot(p[1] - self.goal[1])
    }
}

/// Where a robot's wheels would take it this step (its footprint there and that
/// footprint's bounding circle are in `Sim::next_shapes` and `Sim::next_bounds`).
#[derive(Debug, Default)]
struct Proposal {
    pose: (f64, f64, f64),
    /// The wheels' motion, m/s and rad/s.
    v: f64,
    w_wheels: f64,
    /// It would touch something: it stays where it is.
    blocked: bool,
}

/// The simulation.
pub struct Sim {
    /// The scenario.
    pub scenario: Scenario,
    /// The seed.
    pub seed: u64,
    /// Robots, in scenario order.
    pub robots: Vec<SimRobot>,
    /// Their firmware, in the same order.
    pub brains: Brains,
    /// Their samples, every 100 ms.
    pub traces: Traces,
    obstacles: Vec<Shape>,
    obstacle_grid: StaticGrid,
    rng: ChaCha8Rng,
    /// Frames in flight, delivered in (time, send order).
    air: crate::air::Air,
    /// Simulated time, ms.
    pub now_ms: u64,
    /// Contacts begun, robot–robot and robot–obstacle, summed over the robots (each lasts
    /// until its robot is [`CONTACT_RELEASE_M`] clear of everything).
    pub collisions: u32,
    /// Smallest footprint-to-footprint distance between robots, m.
    pub min_robot_clearance_m: f64,
    /// Smallest robot-to-obstacle distance, m.
    pub min_obstacle_clearance_m: f64,
    /// The first avoidance action: (time s, smallest distance between robot centres m).
    pub first_avoidance: Option<(f64, f64)>,
    /// Radio frames sent / delivered.
    pub radio_sent: u64,
    /// Radio frames delivered.
    pub radio_delivered: u64,
    /// Serial bytes corrupted or dropped.
    pub serial_faults: u64,
    /// Who is near whom, remade only when someone has moved far enough.
    neighbours: Neighbours,
    /// Per robot: do not poll its node before this.
    due: Vec<Instant>,
    /// Bounding circles of the obstacles.
    obstacle_bounds: Vec<(V2, f64)>,
    /// Each robot's footprint at its current pose, and its bounding circle.
    shapes: Vec<Shape>,
    bounds: Vec<(V2, f64)>,
    /// Reused buffers: obstacle (or, in the neighbour lists, robot) indices; the robots
    /// blocked this step; those leaving a contact.
    scratch: Vec<usize>,
    scratch_robots: Vec<usize>,
    /// Reused: the shapes in a sonar cone, each with the nearest its bounding circle comes
    /// to the sensor, m, and which it is.
    cone_shapes: Vec<(f64, InCone)>,
    releasing: Vec<usize>,
    serial_out: Vec<u8>,
    proposals: Vec<Proposal>,
    /// Each proposal's reach beyond the current bounding circle: its centre's move plus
    /// its radius's growth (with a margin for rounding).
    swept: Vec<f64>,
    /// A broadcast's receivers, when all its copies arrive at once.
    radio_batch: Vec<u32>,
    /// The robots whose controllers have sonar to fire, a SIP to send or bytes for the
    /// firmware this step, ascending.
    busy: Vec<usize>,
    /// Each robot's footprint and bounding circle where its proposal would take it: the
    /// next `shapes` and `bounds`, which the two sets swap with once the step is decided
    /// (and back, for the robots that stay).
    next_shapes: Vec<Shape>,
    next_bounds: Vec<(V2, f64)>,
    ticked: Vec<usize>,
    /// Every robot's footprint is a disc (P3-DX), which is its own bounding circle: a
    /// move is the disc moved, and the clearance of two is worked out from their bounds.
    all_discs: bool,
}

/// The sonar's cone: 30° wide (its half-angle, and that angle's tan and 1 / cos: the
/// cone filter's constants), echoes up to 5 m.
#[cfg(test)]
const SONAR_HALF_CONE_RAD: f64 = 15.0 * std::f64::consts::PI / 180.0;
const SONAR_REACH_M: f64 = 5.0;
const SONAR_HALF_CONE_TAN: f64 = 0.267_949_192_431_122_7;
const SONAR_HALF_CONE_SEC: f64 = 1.035_276_180_410_083;

/// Can a ray from `o` within the sonar's half-cone of the unit `axis`, no longer than
/// its reach, touch the disc `(c, r)`? A test that may say yes too often, never no too
/// often (the rays cast after it decide the echo): a disc meeting the cone has its centre
/// within `r` of the cone, so on the inner side of both cone edges pushed out by `r`,
/// `|lateral| <= along · tan h + r / cos h`, and within reach + r of the apex. Yes comes
/// with the centre's squared distance from `o`.
fn in_cone(o: V2, axis: V2, c: V2, r: f64) -> Option<f64> {
    let (vx, vy) = (c.x - o.x, c.y - o.y);
    let along = vx * axis.x + vy * axis.y;
    // Half of the neighbours are behind the sensor: tell them first, from `along` alone
    // (a disc that reaches the cone has a point with `along >= 0`).
    if along < -r - 1e-9 {
        return None;
    }
    // Then the sides (what turns most neighbours in front away), then the reach.
    let lateral = vx * axis.y - vy * axis.x;
    // (1 nm for rounding, at these metre scales; a NaN is outside.)
    let inside = lateral.abs() <= along * SONAR_HALF_CONE_TAN + r * SONAR_HALF_CONE_SEC + 1e-9;
    if !inside {
        return None;
    }
    let d2 = vx * vx + vy * vy;
    let reach = SONAR_REACH_M + r + 1e-6;
    (d2 <= reach * reach).then_some(d2)
}

/// A shape in a sonar cone: a robot's footprint or an obstacle, by index.
#[derive(Debug, Clone, Copy)]
enum InCone {
    Robot(u32),
    Obstacle(u32),
}

/// Are the bounding circles `a` and `b` more than `m` (>= 0) apart, for sure? Then so are
/// the shapes inside them, whose clearance need not be computed. A margin of 1e-9 m keeps
/// rounding on the safe side, so the answers are those of computing every clearance.
fn apart(a: (V2, f64), b: (V2, f64), m: f64) -> bool {
    // (`m > 0` rather than `m.max(0.0)`: the same for NaN, and cheaper than max.)
    let s = if m > 0.0 { m } else { 0.0 } + a.1 + b.1 + 1e-9;
    let (dx, dy) = (a.0.x - b.0.x, a.0.y - b.0.y);
    // An infinite (or NaN) `s` gives false here as it is: no pair is that far apart.
    dx * dx + dy * dy > s * s
}

/// A contact ends when the robot is this far clear of everything it touched (more than two
/// steps' travel at top speed): until then, stalling again is the same contact.
pub const CONTACT_RELEASE_M: f64 = 0.01;

/// Robot pairs whose bounding circles are less than this apart are always measured for the
/// report's smallest clearance (farther pairs cannot be in contact before they are).
const CLEARANCE_REACH_M: f64 = 1.2;

/// The neighbour lists' skin: they hold every pair that could come within reach before a
/// robot moves half of this from where the lists were made.
const NEIGHBOUR_SKIN_M: f64 = 0.5;

/// For each robot, the robots that may be near enough to touch it or to be measured
/// (`contact`), to be seen by its sonar (`sonar`), and to hear its radio (`radio`, with a
/// range), in ascending order; remade when someone has moved far enough.
#[derive(Debug, Default)]
struct Neighbours {
    made_at: Vec<V2>,
    /// At least the farthest any bounding circle's centre has moved since `made_at`: the
    /// sum over steps of the largest move (while it is under half the skin, the lists are
    /// fresh without looking at every robot).
    moved_m: f64,
    contact: Vec<Vec<u32>>,
    /// The same pairs once each, lower index first (the contact pass visits pairs).
    contact_pairs: Vec<(u32, u32)>,
    /// With the sectors (see [`sector`]) in which the robot's sensors can see the other
    /// until the lists are remade.
    sonar: Vec<Vec<(u32, u16)>>,
    radio: Vec<Vec<u32>>,
    grid: Grid,
    grid_cell_m: f64,
    sonar_arm_m: Option<f64>,
}

/// Is the vector `(dx, dy)` at most `range` long? The same answer as
/// `dx.hypot(dy) <= range`, with `hypot` only where rounding could tell.
fn within((dx, dy): (f64, f64), range: f64) -> bool {
    let d2 = dx * dx + dy * dy;
    let (lo, hi) = (range * (1.0 - 1e-9), range * (1.0 + 1e-9));
    if d2 < lo * lo {
        true
    } else if d2 > hi * hi {
        false
    } else {
        dx.hypot(dy) <= range
    }
}

/// `q.ceil().max(0.0) as u64` without a call to `ceil` (one per copy of every frame): the
/// truncation, plus one if that was below `q` (0 for NaN, saturating above `u64::MAX`).
#[inline]
fn ceil_u64(q: f64) -> u64 {
    let t = q as u64;
    if (t as f64) < q {
        t.saturating_add(1)
    } else {
        t
    }
}

/// A copy of a frame arrives `ceil((latency + jitter) / step)` steps after it was sent (at
/// least one), its jitter drawn uniformly from [0, `jitter_ms`). When every jitter in
/// there above 0 gives the same step count, as the default 10 ms latency and 10 ms jitter
/// do (always two steps), return it: then no jitter need be drawn. Only a jitter small
/// enough to vanish when added to the latency (odds below 1e-12) could have told otherwise.
fn fixed_jitter_steps(latency_ms: f64, jitter_ms: f64) -> Option<u64> {
    if !(jitter_ms > 0.0 && latency_ms >= 0.0 && (latency_ms + jitter_ms).is_finite()) {
        return None;
    }
    let step = STEP_MS as f64;
    // The counts just above no jitter and just below the most: floor(q) + 1 and ceil(q).
    let first = ((latency_ms / step) as u64).saturating_add(1);
    let last = ceil_u64((latency_ms + jitter_ms) / step);
    (first == last).then_some(last)
}

/// (cos, sin) of −15°, −12.5°, …, +15°: the sonar's rays (every 5°) and the points along
/// its arc turn the disc's axis by these.
const ROT: [(f64, f64); 13] = [
    (0.965_925_826_289_068_3, -0.258_819_045_102_520_76),
    (0.976_296_007_119_933_4, -0.216_439_613_938_102_9),
    (0.984_807_753_012_208_1, -0.173_648_177_666_930_35),
    (0.991_444_861_373_810_4, -0.130_526_192_220_051_6),
    (0.996_194_698_091_745_5, -0.087_155_742_747_658_17),
    (0.999_048_221_581_858, -0.043_619_387_365_336),
    (1.0, 0.0),
    (0.999_048_221_581_858, 0.043_619_387_365_336),
    (0.996_194_698_091_745_5, 0.087_155_742_747_658_17),
    (0.991_444_861_373_810_4, 0.130_526_192_220_051_6),
    (0.984_807_753_012_208_1, 0.173_648_177_666_930_35),
    (0.976_296_007_119_933_4, 0.216_439_613_938_102_9),
    (0.965_925_826_289_068_3, 0.258_819_045_102_520_76),
];

/// The sector (0..16, 22.5° each, counter-clockwise from +x) of the direction `(x, y)`.
/// Sectors follow each other counter-clockwise, each direction in exactly one: an arc of
/// directions under 180° meets exactly the sectors from its start's to its end's.
fn sector(x: f64, y: f64) -> u32 {
    // The octant, then which half of it, by the side of its middle direction.
    let octant = if y >= 0.0 {
        if x > 0.0 {
            if y < x { 0 } else { 1 }
        } else if y > -x {
            2
        } else {
            3
        }
    } else if x < 0.0 {
        if y > x { 4 } else { 5 }
    } else if -y > x {
        6
    } else {
        7
    };
    let (c, s) = SECTOR_MIDS[octant];
    2 * octant as u32 + u32::from(c * y - s * x >= 0.0)
}

/// The middle direction of each octant (22.5° + k 45°): (cos, sin).
const SECTOR_MIDS: [(f64, f64); 8] = {
    let (c, s) = (0.923_879_532_511_286_7, 0.382_683_432_365_089_8);
    [
        (c, s),
        (s, c),
        (-s, c),
        (-c, s),
        (-c, -s),
        (-s, -c),
        (s, -c),
        (c, -s),
    ]
};

/// The sectors met by the arc of directions counter-clockwise from `lo` to `hi` (less
/// than 180° apart), as a bit mask.
fn arc_sectors(lo: V2, hi: V2) -> u16 {
    let (a, b) = (sector(lo.x, lo.y), sector(hi.x, hi.y));
    sector_run(a, (b + 16 - a) % 16)
}

/// The mask of sector `first` (0..16) and the `steps` (< 16) after it, counter-clockwise.
fn sector_run(first: u32, steps: u32) -> u16 {
    (((1u32 << (steps + 1)) - 1) as u16).rotate_left(first)
}

/// The sectors of the directions from a sensor within `arm_m` of `a`'s centre to any point
/// of a disc of radius at most `r_m` centred within `skin_m` of `b` (both centres as the
/// lists were made, each since moved less than half the skin): for each robot of the
/// pair, looking at the other. All 16 when the discs are too near to tell.
fn sonar_sectors(a: V2, b: V2, r_m: f64, arm_m: f64, skin_m: f64) -> (u16, u16) {
    let d = V2::new(b.x - a.x, b.y - a.y);
    // (1 µm over the sum keeps rounding on the safe side.)
    let reach = r_m + arm_m + skin_m + 1e-6;
    let d2 = d.x * d.x + d.y * d.y;
    if d2 <= reach * reach * (1.0 + 1e-9) {
        return (u16::MAX, u16::MAX);
    }
    // The directions within δ of d, sin δ = reach / |d|.
    let dist = d2.sqrt();
    let (s, c) = (reach / dist, (1.0 - (reach / dist).powi(2)).max(0.0).sqrt());
    let lo = V2::new(d.x * c + d.y * s, d.y * c - d.x * s);
    let hi = V2::new(d.x * c - d.y * s, d.y * c + d.x * s);
    (
        arc_sectors(lo, hi),
        arc_sectors(V2::new(-lo.x, -lo.y), V2::new(-hi.x, -hi.y)),
    )
}

/// A robot's discs' [`cone_sectors`], kept while its heading stays the same (a robot
/// driving straight fires each disc at the same heading, firing after firing).
#[derive(Debug, Clone, Copy, Default)]
struct ConeSectors {
    /// The heading's bits.
    th_bits: u64,
    /// The discs whose entry holds for that heading.
    known: u16,
    /// Each disc's sectors, where `known` has its bit.
    sectors: [u16; 16],
}

impl ConeSectors {
    /// [`cone_sectors`] of `th + heading_rad`, disc `disc`'s axis at heading `th`.
    #[inline]
    fn of(&mut self, disc: usize, th: f64, heading_rad: f64) -> u16 {
        if th.to_bits() != self.th_bits {
            (self.th_bits, self.known) = (th.to_bits(), 0);
        }
        let bit = 1u16 << (disc & 15);
        match self.sectors.get_mut(disc) {
            Some(s) if self.known & bit != 0 => *s,
            Some(s) => {
                *s = cone_sectors(th + heading_rad);
                self.known |= bit;
                *s
            }
            None => cone_sectors(th + heading_rad),
        }
    }
}

/// The sectors (see [`sector`]) of the directions within 15° of the angle `axis_rad`:
/// those from 16° before it to 16° after, by the angle itself (the degree to spare covers
/// any rounding between the angle and the direction vectors the rays are cast along).
fn cone_sectors(axis_rad: f64) -> u16 {
    const PER_SECTOR: f64 = 16.0 / std::f64::consts::TAU;
    const HALF: f64 = 16.0 / 22.5;
    let a = axis_rad * PER_SECTOR;
    // (An angle beyond ±2^31 sectors, or NaN, gives all of them.)
    if a.is_nan() || a.abs() >= 1e9 {
        return u16::MAX;
    }
    // (Floors by truncation: `floor` is a call on the x86-64 baseline.)
    let floor = |v: f64| {
        let t = v as i64;
        t - i64::from((t as f64) > v)
    };
    let first = floor(a - HALF);
    let steps = (floor(a + HALF) - first) as u32;
    sector_run(first.rem_euclid(16) as u32, steps)
}

/// Success tolerance: within 0.10 m of the goal (paper.md §2).
pub const GOAL_TOL_M: f64 = 0.10;

fn deg(v: f64) -> f64 {
    v.to_radians()
}

/// The central consensus goals of a scenario's formation (the paper's high-level step).
pub fn central_goals(s: &Scenario) -> Result<Vec<[f64; 2]>, String> {
    let Some(f) = &s.formation else {
        return Ok(s
            .robots
            .iter()
            .map(|r| r.goal.unwrap_or([r.start[0], r.start[1]]))
            .collect());
    };
    let m = mission(s).ok_or("formation without a mission")?;
    let g = firmware::consensus::Graph::of_mission(&m).map_err(|e| format!("{e:?}"))?;
    let starts: Vec<[f64; 2]> = s.robots.iter().map(|r| [r.start[0], r.start[1]]).collect();
    if f.mode == FormationMode::Hand {
        // Hands start L ahead of the centres; the goals are for the hands.
        let l = f.hand_distance_m;
        let hands: Vec<[f64; 2]> = s
            .robots
            .iter()
            .map(|r| {
                [
                    r.start[0] + l * deg(r.start[2]).cos(),
                    r.start[1] + l * deg(r.start[2]).sin(),
                ]
            })
            .collect();
        let goals = g
            .final_goals(&hands, &f.offsets)
            .map_err(|e| format!("{e:?}"))?;
        return Ok(goals[..s.robots.len()].to_vec());
    }
    let goals = g
        .final_goals(&starts, &f.offsets)
        .map_err(|e| format!("{e:?}"))?;
    Ok(s.robots
        .iter()
        .enumerate()
        .map(|(i, r)| r.goal.unwrap_or(goals[i]))
        .collect())
}

/// The mission message a scenario's formation describes.
pub fn mission(s: &Scenario) -> Option<Mission> {
    let f = s.formation.as_ref()?;
    let n = s.robots.len().min(MAX_ROBOTS);
    let mut m = Mission {
        revision: 1,
        robot_count: n as u8,
        robot_ids: [0; MAX_ROBOTS],
        adjacency_milli: [[0; MAX_ROBOTS]; MAX_ROBOTS],
        offsets_mm: [PointMm::default(); MAX_ROBOTS],
        hand_distance_mm: (f.hand_distance_m * 1000.0).round() as u16,
        gains: [PGains::default(); MAX_ROBOTS],
        max_vel_mm_s: (s.controller.vel_max_m_s * 1000.0) as u16,
        max_rot_vel_mrad_s: (s.controller.rot_vel_max_rad_s * 1000.0) as u16,
        epsilon_micro: 0,
    };
    for (i, r) in s.robots.iter().take(n).enumerate() {
        m.robot_ids[i] = r.id;
        m.offsets_mm[i] = PointMm {
            x_mm: (f.offsets[i][0] * 1000.0).round() as i32,
            y_mm: (f.offsets[i][1] * 1000.0).round() as i32,
        };
    }
    let slot = |id: u8| s.robots.iter().position(|r| r.id == id);
    match f.graph {
        GraphKind::Cycle => {
            for i in 0..n {
                m.adjacency_milli[(i + 1) % n][i] = 1000;
            }
        }
        GraphKind::Edges => {
            for e in &f.edges {
                if let (Some(from), Some(to)) = (slot(e[0]), slot(e[1])) {
                    m.adjacency_milli[to][from] = 1000;
                }
            }
        }
        GraphKind::Complete => {
            for i in 0..n {
                for j in 0..n {
                    if i != j {
                        m.adjacency_milli[i][j] = 1000;
                    }
                }
            }
        }
    }
    Some(m)
}

impl Sim {
    /// Build a simulation of `scenario` with `seed`.
    pub fn new(scenario: Scenario, seed: u64) -> Result<Sim, String> {
        let goals = central_goals(&scenario)?;
        let mission = mission(&scenario);
        let hand_mode = scenario
            .formation
            .as_ref()
            .is_some_and(|f| f.mode == FormationMode::Hand);
        let mut rng: ChaCha8Rng = rand::SeedableRng::seed_from_u64(seed);
        let c = &scenario.controller;
        let mut robots = Vec::new();
        let n = scenario.robots.len();
        let mut fleet = if c.algorithm == Algorithm::Orca {
            Fleet::Orca(Vec::with_capacity(n), Box::default())
        } else if c.fixed_point {
            Fleet::Fx(Vec::with_capacity(n))
        } else {
            Fleet::F32(Vec::with_capacity(n))
        };
        // (A chunk of the traces holds no more sample times than the run can have.)
        let limit_samples = scenario.time_limit_s * 1000.0 / SAMPLE_MS as f64 + 1.0;
        let traces = Traces::new(n, limit_samples.clamp(1.0, 1e9) as usize);
        // One sonar disc table per model, shared by its robots.
        let mut sonar_discs: Vec<(&'static RobotModel, SonarDiscs)> = Vec::new();
        let mut discs_of = |model: &'static RobotModel| {
            let known = sonar_discs.iter().find(|(m, _)| std::ptr::eq(*m, model));
            if let Some((_, t)) = known {
                return t.clone();
            }
            let t: SonarDiscs = model
                .sonar
                .iter()
                .map(|s| SonarDisc {
                    heading_rad: deg(f64::from(s.heading_deg)),
                    turn: deg(f64::from(s.heading_deg)).sin_cos(),
                    x_m: f64::from(s.x_mm) / 1000.0,
                    y_m: f64::from(s.y_mm) / 1000.0,
                })
                .collect();
            sonar_discs.push((model, t.clone()));
            t
        };
        for (i, r) in scenario.robots.iter().enumerate() {
            let model = r.model.model();
            let start = (r.start[0], r.start[1], deg(r.start[2]));
            let mut cfg = NodeConfig::new(
                r.id,
                WorldPose {
                    x_mm: (start.0 * 1000.0).round() as i32,
                    y_mm: (start.1 * 1000.0).round() as i32,
                    th_mrad: (start.2 * 1000.0).round() as i32,
                },
                SIM_KEY,
            );
            // (The fallback model stays the configuration's default: the node learns the
            // simulated model from SYNC2, as on a real robot.)
            cfg.mission = mission;
            cfg.goal = r.goal.map(|g| PointMm {
                x_mm: (g[0] * 1000.0).round() as i32,
                y_mm: (g[1] * 1000.0).round() as i32,
            });
            cfg.mode = if hand_mode { Mode::Hand } else { Mode::Goal };
            cfg.controller = match c.algorithm {
                Algorithm::Paper => Controller::Paper,
                Algorithm::Nav | Algorithm::Orca => Controller::Nav,
            };
            cfg.vel_max_mm_s = (c.vel_max_m_s * 1000.0) as u16;
            cfg.rot_vel_max_mrad_s = (c.rot_vel_max_rad_s * 1000.0) as u16;
            cfg.k_v_milli = (c.k_v * 1000.0) as u16;
            cfg.k_w_milli = (c.k_w * 1000.0) as u16;
            cfg.k_hand_milli = (c.k_hand * 1000.0) as u16;
            let hand_m = scenario
                .formation
                .as_ref()
                .filter(|f| f.mode == FormationMode::Hand)
                .map(|f| f.hand_distance_m);
            match &mut fleet {
                Fleet::Fx(v) => v.push(Node::new(cfg)),
                Fleet::F32(v) => v.push(Node::new(cfg)),
                Fleet::Orca(v, _) => {
                    let mut b = OrcaBrain::new(model, goals[i], c.vel_max_m_s, c.rot_vel_max_rad_s);
                    b.hand_m = hand_m;
                    v.push(b);
                }
            }
            let noise = OdometryNoise {
                random_frac: scenario.noise.odometry_frac,
                drift_rad_per_m: scenario.noise.odometry_drift_rad_per_m,
            };
            let mut pioneer = SimPioneer::new(model, &format!("robot{}", r.id), noise, rng.r#gen());
            if r.front_sonar_only {
                pioneer.sonar_count = 8;
            }
            robots.push(SimRobot {
                id: r.id,
                model,
                pioneer,
                pose: start,
                start,
                goal: goals[i],
                path_m: 0.0,
                reached_at: None,
                contacts: 0,
                in_contact: false,
                far_until_path_m: f64::NEG_INFINITY,
                sonar_discs: discs_of(model),
                cones: ConeSectors::default(),
                trig: crate::arcos::SinCos::default(),
                hand_m,
            });
        }
        let obstacles: Vec<Shape> = scenario
            .obstacle_shapes()
            .map_err(|(i, b)| format!("obstacles[{i}]: {}", b.message))?;
        if let Fleet::Orca(_, world) = &mut fleet {
            **world = OrcaWorld::new(&obstacles);
        }
        let boxes: Vec<(V2, V2)> = obstacles.iter().map(Shape::aabb).collect();
        let obstacle_grid = StaticGrid::new(&boxes, 2.0);
        Ok(Sim {
            scenario,
            seed,
            robots,
            traces,
            brains: Brains {
                fleet,
                replaced: std::iter::repeat_with(|| None).take(n).collect(),
            },
            obstacles,
            obstacle_grid,
            rng,
            air: crate::air::Air::new(STEP_MS),
            now_ms: 0,
            collisions: 0,
            min_robot_clearance_m: f64::INFINITY,
            min_obstacle_clearance_m: f64::INFINITY,
            first_avoidance: None,
            radio_sent: 0,
            radio_delivered: 0,
            serial_faults: 0,
            neighbours: Neighbours::default(),
            due: Vec::new(),
            obstacle_bounds: Vec::new(),
            shapes: Vec::new(),
            bounds: Vec::new(),
            scratch: Vec::new(),
            scratch_robots: Vec::new(),
            cone_shapes: Vec::new(),
            releasing: Vec::new(),
            serial_out: Vec::new(),
            proposals: Vec::new(),
            swept: Vec::new(),
            radio_batch: Vec::new(),
            busy: Vec::new(),
            next_shapes: Vec::new(),
            next_bounds: Vec::new(),
            ticked: Vec::new(),
            all_discs: false,
        })
        .map(|mut sim: Sim| {
            sim.due = vec![Instant::ZERO; sim.robots.len()];
            sim.obstacle_bounds = sim.obstacles.iter().map(Shape::bound).collect();
            sim.shapes = (0..sim.robots.len())
                .map(|i| sim.shape_of(i, sim.robots[i].pose))
                .collect();
            sim.bounds = sim.shapes.iter().map(Shape::bound).collect();
            // (A model's footprint is a disc at every pose, or never.)
            sim.all_discs = sim.shapes.iter().all(|s| matches!(s, Shape::Circle { .. }));
            sim.next_shapes = sim.shapes.clone();
            sim.next_bounds = sim.bounds.clone();
            sim
        })
    }

    /// Put another brain in robot `i`'s place (an external client, or none).
    pub fn replace_brain(&mut self, i: usize, brain: Box<dyn Brain>) {
        if let Some(r) = self.brains.replaced.get_mut(i) {
            *r = Some(brain);
            self.due[i] = Instant::ZERO;
        }
    }

    /// Return the obstacles' shapes.
    pub fn obstacles(&self) -> &[Shape] {
        &self.obstacles
    }

    /// Pass serial bytes through the noise model.
    fn serial<'a>(&mut self, bytes: &'a [u8]) -> std::borrow::Cow<'a, [u8]> {
        let (pc, pd) = (
            self.scenario.noise.serial_corrupt,
            self.scenario.noise.serial_drop,
        );
        if pc == 0.0 && pd == 0.0 {
            return std::borrow::Cow::Borrowed(bytes);
        }
        let mut out = Vec::with_capacity(bytes.len());
        for &b in bytes {
            if self.rng.gen_bool(pd) {
                self.serial_faults += 1;
                continue;
            }
            if self.rng.gen_bool(pc) {
                self.serial_faults += 1;
                out.push(b ^ (1 << self.rng.gen_range(0..8)));
            } else {
                out.push(b);
            }
        }
        std::borrow::Cow::Owned(out)
    }

    /// Is every robot done (arrived, within tolerance)?
    pub fn all_arrived(&self) -> bool {
        self.robots.iter().enumerate().all(|(i, r)| {
            self.brains[i].phase() == Phase::Arrived && r.goal_error_m() <= GOAL_TOL_M
        })
    }

    /// Run to the end: all robots arrived or the time limit.
    pub fn run(&mut self, mut progress: impl FnMut(f64)) {
        let limit_ms = (self.scenario.time_limit_s * 1000.0) as u64;
        // Keep going one second past arrival, so "arrived" is shown to hold.
        let mut done_since: Option<u64> = None;
        while self.now_ms < limit_ms {
            self.step();
            if self.now_ms.is_multiple_of(1000) {
                progress(self.now_ms as f64 / limit_ms as f64);
            }
            if self.all_arrived() {
                let since = *done_since.get_or_insert(self.now_ms);
                if self.now_ms - since >= 1000 {
                    break;
                }
            } else {
                done_since = None;
            }
        }
    }

    /// Advance one step.
    pub fn step(&mut self) {
        let now = Instant::from_millis(self.now_ms);
        let dt = STEP_MS as f64 / 1000.0;
        const _: () = assert!(protocol::MAX_FRAME_LEN <= 512);
        let mut buf = [0u8; 512];
        // The neighbour lists hold for this whole step (it moves no one more than their margin).
        self.update_neighbours();
        // The robots handed SIP bytes this step: a Node's control tick runs on a SIP, and
        // only a control tick starts avoiding.
        let mut ticked = std::mem::take(&mut self.ticked);
        ticked.clear();
        // 1. Firmware → Pioneer, firmware → radio. A node is polled only when its own
        // deadline says so (or it was just fed): the next such one is looked for in a
        // tight loop over the deadlines alone.
        let mut next = 0;
        while let Some(k) = self
            .due
            .get(next..)
            .and_then(|d| d.iter().position(|&t| now >= t))
        {
            let i = next + k;
            next = i + 1;
            let n = self.brains[i].poll_aria(now, &mut buf);
            if n > 0 {
                let bytes = self.serial(&buf[..n]);
                self.robots[i].pioneer.receive(now, &bytes);
            }
            // The buffer holds any frame (asserted below), so no error stops this loop
            // early; a Node counts any in its `seal_errors`.
            while let Ok(Some(n)) = self.brains[i].poll_radio(now, &mut buf) {
                self.broadcast(i, &buf[..n]);
            }
            self.due[i] = self.brains[i].poll_at();
        }
        // 2. Pioneer physics (and arrival), then sonar and SIPs → firmware for the robots
        // whose controllers have something to do.
        // (Arrival is judged on the pose after this step's motion, at the step's end.)
        let t_s = (self.now_ms + STEP_MS) as f64 / 1000.0;
        self.physics(now, dt, t_s);
        let busy = std::mem::take(&mut self.busy);
        for &i in &busy {
            if self.robots[i].pioneer.sonar_pending(now) {
                let due = self.robots[i].pioneer.sonar_due(now);
                if !due.is_empty() {
                    let th = self.robots[i].pose.2;
                    let (sin_th, cos_th) = self.robots[i].trig.of(th);
                    for &disc in due.iter() {
                        if let Some(mm) = self.sonar(i, usize::from(disc), V2::new(cos_th, sin_th))
                        {
                            self.robots[i].pioneer.record_sonar(disc, mm);
                        }
                    }
                }
            }
            self.robots[i].pioneer.poll_sip(now);
            if self.robots[i].pioneer.has_output() {
                let mut out = std::mem::take(&mut self.serial_out);
                self.robots[i].pioneer.swap_output(&mut out);
                let bytes = self.serial(&out);
                self.brains[i].handle_aria(now, &bytes);
                ticked.push(i);
                drop(bytes);
                self.serial_out = out;
                self.due[i] = Instant::ZERO;
            }
        }
        self.busy = busy;
        if let Fleet::Orca(..) = self.brains.fleet {
            self.orca_commands(now);
        }
        // 3. Radio deliveries due now, in (time, send order).
        let (brains, due, delivered) = (&mut self.brains, &mut self.due, &mut self.radio_delivered);
        self.air.deliver(self.now_ms, |to, frame| {
            let to = to as usize;
            *delivered += 1;
            brains[to].handle_radio(now, frame);
            due[to] = Instant::ZERO;
        });
        // 4. Book-keeping. A robot without a control tick this step is in the phase it was
        // in at the last step, when no one was avoiding yet.
        if self.first_avoidance.is_none()
            && ticked
                .iter()
                .any(|&i| self.brains[i].phase() == Phase::Avoiding)
        {
            let centres: Vec<(f64, f64)> =
                self.robots.iter().map(|r| (r.pose.0, r.pose.1)).collect();
            // Robots stand at least a body apart: start with 1 m cells (a few robots each).
            let d = crate::world::closest_pair_m(&centres, 1.0);
            self.first_avoidance = Some((self.now_ms as f64 / 1000.0, d));
        }
        self.ticked = ticked;
        self.now_ms += STEP_MS;
        if !self.now_ms.is_multiple_of(SAMPLE_MS) {
            return;
        }
        // Samples every 100 ms, with the phases after this step's radio deliveries.
        for (i, r) in self.robots.iter().enumerate() {
            let (v, w) = r.pioneer.velocity();
            let brain = &self.brains[i];
            self.traces.push(Sample {
                t_s,
                x_m: r.pose.0,
                y_m: r.pose.1,
                th_rad: r.pose.2,
                v_m_s: v,
                w_rad_s: w,
                phase: brain.phase(),
                front: brain.front(),
            });
        }
    }

    /// The `orca` baseline: every oracle brain with a new SIP gets ORCA's velocity from
    /// the true poses and velocities of all robots (the neighbour choice is ORCA's own).
    #[cold]
    fn orca_commands(&mut self, now: Instant) {
        let Fleet::Orca(brains, world) = &mut self.brains.fleet else {
            return;
        };
        // Most steps bring no SIP: the agents are gathered only when one did.
        let ticked: Vec<usize> = (0..brains.len())
            .filter(|&i| brains[i].take_tick())
            .collect();
        if ticked.is_empty() {
            return;
        }
        let robots = &self.robots;
        let agents: Vec<([f64; 2], [f64; 2], f64)> = robots
            .iter()
            .zip(brains.iter())
            .map(|(r, b)| {
                let (v, _) = r.pioneer.velocity();
                let (x, y, th) = r.pose;
                ([x, y], [v * th.cos(), v * th.sin()], b.radius_m)
            })
            .collect();
        let step_s = SAMPLE_MS as f64 / 1000.0;
        for i in ticked {
            let b = &mut brains[i];
            let pose = robots[i].pose;
            let u = world.velocity(i, &agents, b.preferred(pose), b.vel_max_m_s, step_s);
            b.command(now, pose, u);
            self.due[i] = Instant::ZERO;
        }
    }

    #[inline(never)]
    fn broadcast(&mut self, from: usize, frame: &[u8]) {
        self.radio_sent += 1;
        let id = self.radio_sent;
        let cfg = &self.scenario.radio;
        let (range_m, loss, duplicate, jitter_ms, latency_ms) = (
            cfg.range_m,
            cfg.loss,
            cfg.duplicate,
            cfg.jitter_ms,
            cfg.latency_ms,
        );
        let now_ms = self.now_ms;
        let after_steps = |k: u64| now_ms.saturating_add(k.saturating_mul(STEP_MS));
        let arrival =
            |jitter: f64| after_steps(ceil_u64((latency_ms + jitter) / STEP_MS as f64).max(1));
        // Every copy's arrival when none needs a jitter drawn (None: each draws its own).
        let fixed_at_ms = if jitter_ms > 0.0 {
            fixed_jitter_steps(latency_ms, jitter_ms).map(after_steps)
        } else {
            Some(arrival(0.0))
        };
        let fixed_due = fixed_at_ms.map(|at_ms| self.air.due(at_ms));
        let p = self.robots[from].pose;
        // With a range, only robots on the neighbour list can be near enough (the list is
        // taken out for the loop, and put back).
        let listed = (range_m > 0.0).then(|| std::mem::take(&mut self.neighbours.radio[from]));
        let count = listed.as_ref().map_or(self.robots.len(), Vec::len);
        // Copies that all arrive at once are gathered and sent in one go.
        let mut batch = std::mem::take(&mut self.radio_batch);
        batch.clear();
        // The common case, a lossless radio with a range and no duplicates whose copies
        // all arrive at once: the receivers in range, in one pass.
        if let (Some(list), Some(due), false, false) =
            (&listed, fixed_due, loss > 0.0, duplicate > 0.0)
        {
            let robots: &[SimRobot] = &self.robots;
            batch.extend(list.iter().copied().filter(|&to| {
                let q = robots[to as usize].pose;
                to as usize != from && within((p.0 - q.0, p.1 - q.1), range_m)
            }));
            self.air.send_many(due, id, &batch, frame);
            self.radio_batch = batch;
            if let Some(list) = listed {
                self.neighbours.radio[from] = list;
            }
            return;
        }
        for k in 0..count {
            let to = match &listed {
                Some(list) => list[k] as usize,
                None => k,
            };
            if to == from {
                continue;
            }
            let q = self.robots[to].pose;
            if range_m > 0.0 && !within((p.0 - q.0, p.1 - q.1), range_m) {
                continue;
            }
            if loss > 0.0 && self.rng.gen_bool(loss.min(1.0)) {
                continue;
            }
            let copies = if duplicate > 0.0 && self.rng.gen_bool(duplicate.min(1.0)) {
                2
            } else {
                1
            };
            for _ in 0..copies {
                match fixed_due {
                    Some(_) => batch.push(to as u32),
                    None => {
                        let due = self.air.due(arrival(self.rng.gen_range(0.0..jitter_ms)));
                        self.air.send_to(due, id, to as u32, frame);
                    }
                }
            }
        }
        if let Some(due) = fixed_due {
            self.air.send_many(due, id, &batch, frame);
        }
        self.radio_batch = batch;
        if let Some(list) = listed {
            self.neighbours.radio[from] = list;
        }
    }

    fn shape_of(&self, i: usize, pose: (f64, f64, f64)) -> Shape {
        footprint(self.robots[i].model, pose.0, pose.1, pose.2)
    }

    /// Remake the neighbour lists if someone has moved more than half the skin since they
    /// were made (then no pair can have closed by more than the skin).
    #[inline(never)]
    fn update_neighbours(&mut self) {
        let half = NEIGHBOUR_SKIN_M / 2.0;
        let nb = &self.neighbours;
        let made = nb.made_at.len() == self.bounds.len();
        // No one can have moved half the skin yet (the bound's margin keeps the exact test
        // below from answering otherwise): fresh, without the test.
        if made && nb.moved_m < half - 1e-9 {
            return;
        }
        let fresh = made
            && nb.made_at.iter().zip(&self.bounds).all(|(a, (b, _))| {
                let (dx, dy) = (a.x - b.x, a.y - b.y);
                dx * dx + dy * dy <= half * half
            });
        if fresh {
            return;
        }
        let n = self.bounds.len();
        let max_r = self.bounds.iter().map(|b| b.1).fold(0.0, f64::max);
        // The farthest a sensor sits from its robot's centre (the fleet does not change).
        let sonar_arm = *self.neighbours.sonar_arm_m.get_or_insert_with(|| {
            self.robots
                .iter()
                .flat_map(|r| r.model.sonar.iter())
                .map(|s| f64::from(s.x_mm).hypot(f64::from(s.y_mm)) / 1000.0)
                .fold(0.0, f64::max)
        });
        let radio = self.scenario.radio.range_m.max(0.0);
        let skin = NEIGHBOUR_SKIN_M + 0.1;
        // Centre-to-centre reaches, each with the skin and a step's motion added.
        let contact = 2.0 * max_r + CLEARANCE_REACH_M + skin;
        let sonar = sonar_arm + SONAR_REACH_M + max_r + skin;
        let radio_reach = radio + skin;
        let widest = contact.max(sonar).max(radio_reach);
        // A grid with cells as wide as the widest reach: a query looks at a few cells.
        let nb = &mut self.neighbours;
        if nb.grid_cell_m != widest {
            nb.grid = Grid::new(widest);
            nb.grid_cell_m = widest;
        }
        for (i, &(c, r)) in self.bounds.iter().enumerate() {
            nb.grid.place(i, c, r);
        }
        nb.made_at = self.bounds.iter().map(|b| b.0).collect();
        nb.moved_m = 0.0;
        fn reset<T>(lists: &mut Vec<Vec<T>>, n: usize) {
            lists.resize_with(n, Vec::new);
            lists.iter_mut().for_each(Vec::clear);
        }
        reset(&mut nb.contact, n);
        reset(&mut nb.sonar, n);
        reset(&mut nb.radio, n);
        nb.contact_pairs.clear();
        // Each pair is tested once, by its lower index, and goes on both lists: robot i's
        // lists then hold the lower indices already (pushed in ascending order) and get
        // the higher ones from its own query, sorted.
        let mut near = std::mem::take(&mut self.scratch);
        for i in 0..n {
            let c = self.bounds[i].0;
            nb.grid.query_box_unsorted(
                V2::new(c.x - widest, c.y - widest),
                V2::new(c.x + widest, c.y + widest),
                &mut near,
            );
            let lower = [&nb.contact, &nb.radio].map(|lists| lists[i].len());
            let lower_sonar = nb.sonar[i].len();
            for &j in &near {
                if j <= i {
                    continue;
                }
                let d = self.bounds[j].0;
                let d2 = (c.x - d.x).powi(2) + (c.y - d.y).powi(2);
                let (ii, jj) = (i as u32, j as u32);
                if d2 <= contact * contact {
                    nb.contact[i].push(jj);
                    nb.contact[j].push(ii);
                    nb.contact_pairs.push((ii, jj));
                }
                if d2 <= sonar * sonar {
                    let (ij, ji) = sonar_sectors(c, d, max_r, sonar_arm, skin);
                    nb.sonar[i].push((jj, ij));
                    nb.sonar[j].push((ii, ji));
                }
                if radio > 0.0 && d2 <= radio_reach * radio_reach {
                    nb.radio[i].push(jj);
                    nb.radio[j].push(ii);
                }
            }
            for (lists, k) in [&mut nb.contact, &mut nb.radio].into_iter().zip(lower) {
                lists[i][k..].sort_unstable();
            }
            nb.sonar[i][lower_sonar..].sort_unstable();
        }
        self.scratch = near;
    }

    // (Physics, sonar, broadcasts and the neighbour lists are each a function of their
    // own, not inlined into `step`: a change in one then leaves the others' code as it
    // was, and profiles name them.)
    #[inline(never)]
    fn physics(&mut self, now: Instant, dt: f64, t_s: f64) {
        let n = self.robots.len();
        // (Every entry is written below: kept at the fleet's length from step to step,
        // written in place, not pushed.)
        let mut proposals = std::mem::take(&mut self.proposals);
        proposals.resize_with(n, Proposal::default);
        let mut swept_m = std::mem::take(&mut self.swept);
        swept_m.resize(n, 0.0);
        let slip = self.scenario.noise.skid_slip;
        let all_discs = self.all_discs;
        let nexts = self.next_shapes.iter_mut().zip(self.next_bounds.iter_mut());
        let nows = self.shapes.iter().zip(&self.bounds);
        let outs = proposals.iter_mut().zip(swept_m.iter_mut());
        for (((r, (shape_now, &now_bound)), (next_shape, next_bound)), (proposal, swept_out)) in
            self.robots.iter_mut().zip(nows).zip(nexts).zip(outs)
        {
            let (v, w_wheels) = r.pioneer.step(now, dt);
            // A skid-steered P3-AT turns less than its wheels say.
            let w = if r.model.kind == firmware::model::Kind::P3at {
                w_wheels * (1.0 - slip)
            } else {
                w_wheels
            };
            let (x, y, th) = r.pose;
            // Standing still (the common case once arrived): the same pose, the same shape.
            let next = if v == 0.0 && w == 0.0 {
                (x, y, crate::arcos::wrap(th))
            } else {
                let (sin_mid, cos_mid) = r.trig.of(th + w * dt / 2.0);
                (
                    x + v * dt * cos_mid,
                    y + v * dt * sin_mid,
                    crate::arcos::wrap(th + w * dt),
                )
            };
            let (shape, bound) = if all_discs {
                // The same disc, moved (what `footprint` makes of a disc model).
                let bound = (V2::new(next.0, next.1), now_bound.1);
                let shape = Shape::Circle {
                    c: bound.0,
                    r: bound.1,
                };
                debug_assert_eq!(shape, footprint(r.model, next.0, next.1, next.2));
                (shape, bound)
            } else {
                let shape = if next == (x, y, th) {
                    shape_now.clone()
                } else {
                    footprint(r.model, next.0, next.1, next.2)
                };
                let bound = shape.bound();
                (shape, bound)
            };
            let (dx, dy) = (bound.0.x - now_bound.0.x, bound.0.y - now_bound.0.y);
            let swept = (dx * dx + dy * dy).sqrt() + (bound.1 - now_bound.1).abs() + 1e-7;
            *next_shape = shape;
            *next_bound = bound;
            *swept_out = swept;
            *proposal = Proposal {
                pose: next,
                v,
                w_wheels,
                blocked: false,
            };
        }
        let mut near = std::mem::take(&mut self.scratch);
        let mut hits = std::mem::take(&mut self.scratch_robots);
        hits.clear();
        // (All as slices of the fleet's length, taken once: one bounds check covers a
        // robot's entries in each.)
        let (swept, shapes, bounds) = (&swept_m[..n], &self.shapes[..n], &self.bounds[..n]);
        let (next_shapes, next_bounds) = (&self.next_shapes[..n], &self.next_bounds[..n]);
        let props = &mut proposals[..n];
        let (obstacles, obstacle_bounds) = (&self.obstacles, &self.obstacle_bounds);
        if !obstacles.is_empty() {
            for (i, (shape, &(c, r))) in next_shapes.iter().zip(next_bounds).enumerate() {
                // Every obstacle that could touch the footprint or be nearer than the
                // smallest clearance so far lies within the bounding circle widened by
                // that (infinite before the first: then everything is looked at).
                near.clear();
                let reach = r + self.min_obstacle_clearance_m.max(0.1);
                self.obstacle_grid.query(c, reach, &mut near);
                for &o in &near {
                    // Bounding circles farther apart than the smallest clearance so far: no
                    // contact and no new minimum can come of this pair.
                    if apart((c, r), obstacle_bounds[o], self.min_obstacle_clearance_m) {
                        continue;
                    }
                    let d = clearance(shape, &obstacles[o]);
                    self.min_obstacle_clearance_m = self.min_obstacle_clearance_m.min(d.max(0.0));
                    if d <= 0.0 && !props[i].blocked {
                        props[i].blocked = true;
                        hits.push(i);
                    }
                }
            }
        }
        // Each pair near enough to touch or to be measured, once: its current clearance,
        // then each one's proposal against the other's current footprint and proposal
        // (neither may overlap). The smallest clearance and the blocked robots do not
        // depend on the order the pairs come in.
        let mut min_robot_m = self.min_robot_clearance_m;
        for &(i, j) in &self.neighbours.contact_pairs {
            let (i, j) = (i as usize, j as usize);
            let (now_i, now_j) = (bounds[i], bounds[j]);
            if !apart(now_i, now_j, min_robot_m) {
                // (A comparison, as `min` but cheaper: a NaN is no new minimum.)
                let d = if all_discs {
                    circle_clearance(now_i, now_j)
                } else {
                    clearance(&shapes[i], &shapes[j])
                };
                if d < min_robot_m {
                    min_robot_m = d;
                }
            }
            // Farther apart than both moves together: each proposal stays clear of the
            // other's current and next footprint. (A NaN move: no shortcut.)
            let moves_m = swept[i] + swept[j];
            if apart(now_i, now_j, moves_m) && !moves_m.is_nan() {
                continue;
            }
            for (a, b) in [(i, j), (j, i)] {
                let (next_a, now_b, next_b) = (next_bounds[a], bounds[b], next_bounds[b]);
                // Farther from the other's current bound than its move this step: apart
                // from both of its bounds, in one test.
                if apart(next_a, now_b, swept[b])
                    || apart(next_a, now_b, 0.0) && apart(next_a, next_b, 0.0)
                {
                    continue;
                }
                let d = if all_discs {
                    circle_clearance(next_a, now_b).min(circle_clearance(next_a, next_b))
                } else {
                    let shape = &next_shapes[a];
                    clearance(shape, &shapes[b]).min(clearance(shape, &next_shapes[b]))
                };
                if d <= 0.0 && !props[a].blocked {
                    props[a].blocked = true;
                    hits.push(a);
                }
            }
        }
        self.min_robot_clearance_m = min_robot_m;
        self.scratch = near;
        let mut releasing = std::mem::take(&mut self.releasing);
        releasing.clear();
        // The largest move of a bounding circle this step (`swept` is at least that).
        let mut moved_m: f64 = 0.0;
        // Everyone takes their next footprint; the blocked robots below take their own
        // back.
        std::mem::swap(&mut self.shapes, &mut self.next_shapes);
        std::mem::swap(&mut self.bounds, &mut self.next_bounds);
        let mut busy = std::mem::take(&mut self.busy);
        busy.clear();
        for &i in &hits {
            std::mem::swap(&mut self.shapes[i], &mut self.next_shapes[i]);
            self.bounds[i] = self.next_bounds[i];
        }
        self.scratch_robots = hits;
        for (i, ((r, p), &swept)) in self
            .robots
            .iter_mut()
            .zip(&proposals)
            .zip(&swept_m)
            .enumerate()
        {
            let (next, v, w) = (p.pose, p.v, p.w_wheels);
            if p.blocked {
                if !r.in_contact {
                    r.contacts += 1;
                    self.collisions += 1;
                }
                r.in_contact = true;
                r.pioneer.stalled = true;
                r.pioneer.integrate_odometry(0.0, 0.0, dt);
            } else {
                if r.in_contact {
                    releasing.push(i);
                }
                r.pioneer.stalled = false;
                // The step's chord: (v dt cos, v dt sin) of the mid heading, |v| dt long.
                r.path_m += (v * dt).abs();
                r.pose = next;
                r.pioneer.integrate_odometry(v, w, dt);
                // (A NaN is kept: then the lists get the exact test.)
                if swept > moved_m || swept.is_nan() {
                    moved_m = swept;
                }
            }
            // While the robot's state is at hand: its arrival, and whether its controller
            // has sonar to fire, a SIP to send or bytes to hand over this step (the rest
            // of the step visits only those robots).
            if r.path_m < r.far_until_path_m || r.far_from_goal() {
                r.reached_at = None;
            } else if r.goal_error_m() <= GOAL_TOL_M {
                r.reached_at.get_or_insert(t_s);
            } else {
                r.reached_at = None;
            }
            let c = &r.pioneer;
            if c.sonar_pending(now) || c.sip_due(now) || c.has_output() {
                busy.push(i);
            }
        }
        self.busy = busy;
        self.neighbours.moved_m += moved_m;
        // A contact lasts until the robot is clear of everything by the release distance:
        // pushing again against what it touches is the same contact.
        for &i in &releasing {
            if self.clearance_within(i, CONTACT_RELEASE_M) > CONTACT_RELEASE_M {
                self.robots[i].in_contact = false;
            }
        }
        self.releasing = releasing;
        self.proposals = proposals;
        self.swept = swept_m;
    }

    /// Robot `i`'s smallest clearance to the other robots and the obstacles, where that is
    /// at most `reach` (farther: some value above `reach`).
    fn clearance_within(&mut self, i: usize, reach: f64) -> f64 {
        let (shape, bound) = (&self.shapes[i], self.bounds[i]);
        let mut d = f64::INFINITY;
        for &j in &self.neighbours.contact[i] {
            let j = j as usize;
            if !apart(bound, self.bounds[j], reach) {
                d = d.min(clearance(shape, &self.shapes[j]));
            }
        }
        if !self.obstacles.is_empty() {
            let mut near = std::mem::take(&mut self.scratch);
            near.clear();
            self.obstacle_grid
                .query(bound.0, bound.1 + reach + 0.1, &mut near);
            for &o in &near {
                if !apart(bound, self.obstacle_bounds[o], reach) {
                    d = d.min(clearance(shape, &self.obstacles[o]));
                }
            }
            self.scratch = near;
        }
        d
    }

    /// One sonar reading for robot `i`'s disc, mm (None = the reading was lost); `facing`
    /// is the unit vector of the robot's heading.
    #[inline(never)]
    fn sonar(&mut self, i: usize, disc: usize, facing: V2) -> Option<u16> {
        let noise = &self.scenario.noise;
        let (dropout, specular_deg, sigma_m) = (
            noise.sonar_dropout,
            noise.sonar_specular_deg,
            noise.sonar_sigma_m,
        );
        if dropout > 0.0 && self.rng.gen_bool(dropout.min(1.0)) {
            return None;
        }
        // (The buffers are borrowed as fields, not taken out and put back per firing.)
        let Sim {
            robots,
            neighbours,
            bounds,
            shapes,
            obstacles,
            obstacle_bounds,
            obstacle_grid,
            scratch: near,
            cone_shapes: cands,
            all_discs,
            ..
        } = self;
        let r = &mut robots[i];
        let (x, y, th) = r.pose;
        let SonarDisc {
            heading_rad,
            turn: (s_d, c_d),
            x_m: sx,
            y_m: sy,
        } = r.sonar_discs[disc];
        let (c_th, s_th) = (facing.x, facing.y);
        let o = V2::new(x + sx * c_th - sy * s_th, y + sx * s_th + sy * c_th);
        // The disc's axis: the heading turned by the disc's angle.
        let axis = V2::new(c_th * c_d - s_th * s_d, s_th * c_d + c_th * s_d);
        let turned = |c: f64, s: f64| V2::new(axis.x * c - axis.y * s, axis.x * s + axis.y * c);
        // Only what a ray of the cone can reach: within range and inside the 30° cone
        // (a conservative test on bounding circles, so the echoes are exactly those of
        // casting every ray at everything near).
        cands.clear();
        // The sectors the cone's rays point into: a robot outside them is not tested.
        let cone = r.cones.of(disc, th, heading_rad);
        // (A slice: its length and address stay in registers through the loop.)
        let bounds: &[(V2, f64)] = bounds;
        for &(j, sectors) in &neighbours.sonar[i] {
            if sectors & cone == 0 {
                continue;
            }
            let (c, r) = bounds[j as usize];
            if let Some(d2) = in_cone(o, axis, c, r) {
                cands.push((d2.sqrt() - r, InCone::Robot(j)));
            }
        }
        if !obstacles.is_empty() {
            // The sector's bounding box: the apex and points along the 5 m arc, widened by
            // more than the arc's sagitta between them.
            let (mut lo, mut hi) = (o, o);
            for (c, s) in [ROT[0], ROT[3], ROT[6], ROT[9], ROT[12]] {
                let u = turned(c, s);
                let p = V2::new(o.x + SONAR_REACH_M * u.x, o.y + SONAR_REACH_M * u.y);
                (lo, hi) = (
                    V2::new(lo.x.min(p.x), lo.y.min(p.y)),
                    V2::new(hi.x.max(p.x), hi.y.max(p.y)),
                );
            }
            let pad = 0.05;
            let (lo, hi) = (
                V2::new(lo.x - pad, lo.y - pad),
                V2::new(hi.x + pad, hi.y + pad),
            );
            near.clear();
            obstacle_grid.query_box(lo, hi, near);
            for &k in near.iter() {
                let (c, r) = obstacle_bounds[k];
                if let Some(d2) = in_cone(o, axis, c, r) {
                    cands.push((d2.sqrt() - r, InCone::Obstacle(k as u32)));
                }
            }
        }
        let mut best = f64::INFINITY;
        if !cands.is_empty() {
            // Seven rays across the 30° cone, 5° apart; the nearest echo wins.
            let rays: [V2; 7] = std::array::from_fn(|k| {
                let (c, s) = ROT[2 * k];
                turned(c, s)
            });
            // Nearest bound first: a shape whose bounding circle stays farther from the
            // sensor than the nearest echo so far has no nearer echo, and is passed over
            // (the nearest echo is the same as from casting at every shape, in any order).
            if cands.len() > 1 {
                cands.sort_unstable_by(|a, b| a.0.total_cmp(&b.0));
            }
            for &(near_m, which) in cands.iter() {
                // (1 nm for rounding; an infinite `best` passes everything.)
                if near_m > best + 1e-9 {
                    continue;
                }
                let sh = match which {
                    // A disc robot is its bound (without specular misses, which ask the
                    // shape for its incidence).
                    InCone::Robot(j) if *all_discs && specular_deg <= 0.0 => {
                        circle_rays(bounds[j as usize], o, &rays, |_, t| {
                            if t < best {
                                best = t;
                            }
                        });
                        continue;
                    }
                    InCone::Robot(j) => &shapes[j as usize],
                    InCone::Obstacle(k) => &obstacles[k as usize],
                };
                sh.rays(o, &rays, |k, t| {
                    if specular_deg > 0.0 {
                        let d = rays[k];
                        let p = V2::new(o.x + d.x * t, o.y + d.y * t);
                        if sh.incidence(p, d) > deg(specular_deg) {
                            return;
                        }
                    }
                    // (`best` is never NaN, and a NaN `t` is no echo, as with `min`.)
                    if t < best {
                        best = t;
                    }
                });
            }
        }
        if !best.is_finite() || best > SONAR_REACH_M {
            return Some(5000);
        }
        if sigma_m > 0.0 {
            // Box–Muller.
            let (u1, u2): (f64, f64) = (self.rng.gen_range(1e-12..1.0), self.rng.r#gen());
            best += sigma_m * (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos();
        }
        Some(crate::arcos::round_as(
            best.clamp(0.1, SONAR_REACH_M) * 1000.0,
            0,
            u16::MAX,
        ))
    }
}

#[cfg(test)]
mod test {
    use super::*;

    /// The kept sectors are always those worked out afresh, whatever the order of discs
    /// and headings (a heading kept, changed, back again, −0.0 after 0.0).
    #[test]
    fn kept_cone_sectors_are_fresh_ones() {
        let mut kept = ConeSectors::default();
        let mut x = 0x2545_f491_4f6c_dd1du64;
        let headings = [0.0, -0.0, 0.3, 0.3 + 1e-16, -3.1, 3.2, 1e10, f64::NAN];
        for _ in 0..5000 {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            let disc = (x % 16) as usize;
            let th = headings[((x >> 8) % 8) as usize];
            let h = [1.57, 0.87, 0.52, 0.17, -0.17, -0.52, -0.87, -1.57][disc % 8];
            let got = kept.of(disc, th, h);
            assert_eq!(got, cone_sectors(th + h), "disc {disc} at {th}");
        }
    }

    /// Each robot gets back its own samples, all of them, in order, across the chunks
    /// (full or not) and whatever the chunk size.
    #[test]
    fn each_robot_reads_back_its_own_samples_across_chunks() {
        for (robots, per_chunk) in [(3, 1), (3, 2), (1, 4), (5, 3), (4, 1000)] {
            let mut t = Traces::with_rows_per_chunk(robots, per_chunk);
            assert!(t.is_empty());
            let rows = 7;
            for row in 0..rows {
                for i in 0..robots {
                    t.push(Sample {
                        t_s: row as f64,
                        x_m: i as f64,
                        y_m: 0.0,
                        th_rad: 0.0,
                        v_m_s: 0.0,
                        w_rad_s: 0.0,
                        phase: Phase::Driving,
                        front: 0.0,
                    });
                }
            }
            assert_eq!(t.len(), rows);
            for i in 0..robots {
                let got: Vec<(f64, f64)> = t.of(i).map(|s| (s.t_s, s.x_m)).collect();
                let want: Vec<(f64, f64)> = (0..rows).map(|r| (r as f64, i as f64)).collect();
                assert_eq!(
                    got, want,
                    "{robots} robots, {per_chunk} rows a chunk, robot {i}"
                );
            }
            assert_eq!(t.chunks.len(), rows.div_ceil(per_chunk));
            assert_eq!(t.of(robots).count(), 0, "no robot {robots}");
        }
    }

    /// Every disc's echo is the nearest of its seven rays cast at everything there is
    /// (every other robot, every obstacle), however much of that the sectors, the cone
    /// filter and the nearest-first pass over: in random rooms (`gen room`'s defaults)
    /// and in a small circle swap whose robots crowd in the middle, second by second.
    #[test]
    fn a_sonar_echo_is_the_nearest_of_casting_at_everything() {
        let (mut fired, mut echoes) = (0, 0);
        let scenarios = (1..=3)
            .map(|seed| {
                (
                    crate::scenario::random_room(12, 4, 10.0, seed).unwrap(),
                    seed,
                )
            })
            .chain([(crate::scenario::circle_swap(16, 3.0, 30.0), 1)]);
        for (scenario, seed) in scenarios {
            let mut sim = Sim::new(scenario, seed).unwrap();
            for step in 1..=2000 {
                sim.step();
                if step % 100 != 0 {
                    continue;
                }
                for i in 0..sim.robots.len() {
                    let (x, y, th) = sim.robots[i].pose;
                    let (s_th, c_th) = sim.robots[i].trig.of(th);
                    let discs = sim.robots[i].sonar_discs.clone();
                    for (disc, d) in discs.iter().enumerate() {
                        let o = V2::new(
                            x + d.x_m * c_th - d.y_m * s_th,
                            y + d.x_m * s_th + d.y_m * c_th,
                        );
                        let (s_d, c_d) = d.turn;
                        let axis = V2::new(c_th * c_d - s_th * s_d, s_th * c_d + c_th * s_d);
                        let others = sim.shapes.iter().enumerate().filter(|&(j, _)| j != i);
                        let mut best = f64::INFINITY;
                        for sh in sim.obstacles.iter().chain(others.map(|(_, s)| s)) {
                            for &(c, s) in ROT.iter().step_by(2) {
                                let ray = V2::new(axis.x * c - axis.y * s, axis.x * s + axis.y * c);
                                if let Some(t) = sh.ray(o, ray) {
                                    best = best.min(t);
                                }
                            }
                        }
                        let want = if best > SONAR_REACH_M {
                            5000
                        } else {
                            crate::arcos::round_as(best.max(0.1) * 1000.0, 0, u16::MAX)
                        };
                        let got = sim.sonar(i, disc, V2::new(c_th, s_th));
                        assert_eq!(
                            got,
                            Some(want),
                            "seed {seed} step {step} robot {i} disc {disc}"
                        );
                        fired += 1;
                        echoes += usize::from(want < 5000);
                    }
                }
            }
        }
        // Most discs have something within reach, in these rooms and in the crowd.
        assert!(echoes > fired / 2, "{echoes} echoes of {fired}");
    }

    #[test]
    fn ceil_u64_is_ceil() {
        let mut x = 0x9e37_79b9_7f4a_7c15u64;
        let mut qs = vec![
            0.0,
            -0.0,
            1.0,
            1.0 - 1e-16,
            1.0 + 1e-15,
            2.0,
            1e15 + 0.5,
            -3.5,
            1e30,
        ];
        for _ in 0..10_000 {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            qs.push((x >> 11) as f64 / (1u64 << 53) as f64 * 40.0);
        }
        for q in qs {
            assert_eq!(ceil_u64(q), q.ceil().max(0.0) as u64, "{q}");
        }
        assert_eq!(ceil_u64(f64::NAN), 0);
    }

    #[test]
    fn within_agrees_with_hypot() {
        let mut rng: ChaCha8Rng = rand::SeedableRng::seed_from_u64(7);
        for _ in 0..200_000 {
            let range = rng.gen_range(0.01..20.0);
            // Lengths near the range, where rounding decides.
            let len = range * (1.0 + rng.gen_range(-1e-8..1e-8));
            let a: f64 = rng.gen_range(0.0..std::f64::consts::TAU);
            let (dx, dy) = (len * a.cos(), len * a.sin());
            assert_eq!(within((dx, dy), range), dx.hypot(dy) <= range);
            let (fx, fy) = (rng.gen_range(-30.0..30.0), rng.gen_range(-30.0..30.0));
            assert_eq!(within((fx, fy), range), fx.hypot(fy) <= range);
        }
    }

    #[test]
    fn apart_only_for_bounds_surely_farther_than_the_margin() {
        let a = (V2::new(0.0, 0.0), 0.25);
        let b = (V2::new(1.0, 0.0), 0.25);
        assert!(apart(a, b, 0.0) && apart(a, b, 0.49) && !apart(a, b, 0.5));
        // A negative (or NaN) margin counts as none; an infinite one is never met.
        assert!(apart(a, b, -3.0) && !apart(a, (V2::new(0.4, 0.0), 0.25), -3.0));
        assert!(apart(a, b, f64::NAN) && !apart(a, b, f64::INFINITY));
        assert!(!apart(a, (V2::new(1e300, 0.0), f64::INFINITY), 0.0));
    }

    #[test]
    fn a_fixed_jitter_step_count_is_the_one_every_draw_gives() {
        let mut rng: ChaCha8Rng = rand::SeedableRng::seed_from_u64(3);
        assert_eq!(fixed_jitter_steps(10.0, 10.0), Some(2));
        assert_eq!(fixed_jitter_steps(0.0, 10.0), Some(1));
        assert_eq!(fixed_jitter_steps(3.0, 4.0), Some(1));
        assert_eq!(fixed_jitter_steps(10.0, 30.0), None);
        assert_eq!(fixed_jitter_steps(5.0, 10.0), None);
        assert_eq!(fixed_jitter_steps(10.0, 0.0), None);
        assert_eq!(fixed_jitter_steps(1e300, 10.0), Some(u64::MAX));
        let mut fixed = 0;
        for _ in 0..20_000 {
            let latency = if rng.gen_bool(0.5) {
                f64::from(rng.gen_range(0..20u32)) * 5.0
            } else {
                rng.gen_range(0.0..100.0)
            };
            let jitter = if rng.gen_bool(0.5) {
                f64::from(rng.gen_range(1..10u32)) * 2.5
            } else {
                rng.gen_range(1e-3..30.0)
            };
            let draws: Vec<u64> = (0..200)
                .map(|_| {
                    let j = rng.gen_range(1e-9..jitter);
                    ceil_u64((latency + j) / STEP_MS as f64).max(1)
                })
                .collect();
            if let Some(k) = fixed_jitter_steps(latency, jitter) {
                fixed += 1;
                assert!(draws.iter().all(|&d| d == k), "{latency} + {jitter}: {k}");
            }
        }
        assert!(fixed > 2_000, "only {fixed} fixed");
    }

    #[test]
    fn in_cone_keeps_every_disc_a_ray_of_the_cone_can_reach() {
        assert!((SONAR_HALF_CONE_TAN - SONAR_HALF_CONE_RAD.tan()).abs() < 1e-15);
        assert!((SONAR_HALF_CONE_SEC - 1.0 / SONAR_HALF_CONE_RAD.cos()).abs() < 1e-15);
        // The cone filter may keep too much, never too little: any disc that one of 241
        // rays across the 30° cone meets within the 5 m reach is kept. Discs are placed
        // all around the apex, near the cone's edges, behind it, and over the apex.
        let mut rng: ChaCha8Rng = rand::SeedableRng::seed_from_u64(11);
        let (mut kept, mut hit) = (0, 0);
        for k in 0..100_000 {
            let o = V2::new(rng.gen_range(-3.0..3.0), rng.gen_range(-3.0..3.0));
            let a: f64 = rng.gen_range(0.0..std::f64::consts::TAU);
            let axis = V2::new(a.cos(), a.sin());
            let r = if k % 2 == 0 {
                0.26
            } else {
                rng.gen_range(0.01..3.0)
            };
            let (dist, bearing) = if k % 3 == 0 {
                // Near a cone edge, at about the reach.
                let side = if k % 6 == 0 { 1.0 } else { -1.0 };
                (
                    rng.gen_range(0.0..SONAR_REACH_M + r + 0.1),
                    side * (SONAR_HALF_CONE_RAD + rng.gen_range(-0.05..0.3)),
                )
            } else {
                (
                    rng.gen_range(0.0..8.0),
                    rng.gen_range(-std::f64::consts::PI..std::f64::consts::PI),
                )
            };
            let c = V2::new(
                o.x + dist * (a + bearing).cos(),
                o.y + dist * (a + bearing).sin(),
            );
            let disc = Shape::Circle { c, r };
            let reached = (0..=240).any(|i| {
                let t = a + SONAR_HALF_CONE_RAD * (f64::from(i) / 120.0 - 1.0);
                disc.ray(o, V2::new(t.cos(), t.sin()))
                    .is_some_and(|d| d <= SONAR_REACH_M)
            });
            let keep = in_cone(o, axis, c, r).is_some();
            assert!(
                keep || !reached,
                "dropped a disc in reach: {o:?} {axis:?} {c:?} {r}"
            );
            kept += usize::from(keep);
            hit += usize::from(reached);
        }
        // And it does filter: far fewer kept than placed.
        assert!(kept < 60_000 && hit > 10_000, "kept {kept}, reached {hit}");
    }

    #[test]
    fn sectors_are_the_angle_in_sixteenths() {
        let mut rng: ChaCha8Rng = rand::SeedableRng::seed_from_u64(13);
        for _ in 0..100_000 {
            let a: f64 = rng.gen_range(0.0..std::f64::consts::TAU);
            let len = rng.gen_range(1e-3..10.0);
            let want = (a / (std::f64::consts::TAU / 16.0)).floor() as u32 % 16;
            let got = sector(len * a.cos(), len * a.sin());
            // (Within rounding of a boundary either neighbour will do.)
            let edge = (a / (std::f64::consts::TAU / 16.0)).fract();
            if edge > 1e-9 && edge < 1.0 - 1e-9 {
                assert_eq!(got, want, "angle {a}");
            } else {
                assert!(got == want || got == (want + 15) % 16, "angle {a}: {got}");
            }
            assert_eq!(cone_sectors(a) & (1 << want), 1 << want, "angle {a}");
            // Every direction of the cone lies in the cone's sectors, whatever the turns.
            let axis = a + f64::from(rng.gen_range(-3i32..3)) * std::f64::consts::TAU;
            let t = axis + rng.gen_range(-1.0..=1.0) * SONAR_HALF_CONE_RAD;
            let ray = sector(t.cos(), t.sin());
            assert_ne!(cone_sectors(axis) & (1 << ray), 0, "axis {axis}, ray {t}");
        }
    }

    /// A robot pair as the lists were made, each since moved by up to half the skin (and
    /// a step), a sensor within the arm of one, and a cone on any axis: whenever one of
    /// 241 rays across the 30° cone meets the other's disc within reach, the pair's
    /// sectors share one with the cone's. And they do leave most pairs out.
    #[test]
    fn sonar_sectors_keep_every_robot_a_ray_can_reach() {
        let mut rng: ChaCha8Rng = rand::SeedableRng::seed_from_u64(12);
        let (arm, skin, max_r) = (0.25, NEIGHBOUR_SKIN_M + 0.1, 0.3);
        let in_disc = |rng: &mut ChaCha8Rng, r: f64| {
            let (a, d): (f64, f64) = (rng.gen_range(0.0..std::f64::consts::TAU), rng.r#gen());
            V2::new(r * d.sqrt() * a.cos(), r * d.sqrt() * a.sin())
        };
        let (mut reached_n, mut left_out) = (0, 0);
        for k in 0..100_000 {
            let a = V2::new(rng.gen_range(-2.0..2.0), rng.gen_range(-2.0..2.0));
            let (bearing, dist) = (
                rng.gen_range(-4.0..4.0f64),
                rng.gen_range(0.0..SONAR_REACH_M + arm + max_r + skin),
            );
            let b = V2::new(a.x + dist * bearing.cos(), a.y + dist * bearing.sin());
            let r = if k % 2 == 0 {
                max_r
            } else {
                rng.gen_range(0.01..max_r)
            };
            let (ab, ba) = sonar_sectors(a, b, max_r, arm, skin);
            // Half of the trials are the worst case: both robots moved as far as allowed
            // across the line between them, and the sensor as far out, all one way; the
            // cone's edge ray then just meets the disc on that side.
            let worst = k % 2 == 0;
            let side = if rng.gen_bool(0.5) { 1.0 } else { -1.0 };
            let perp = V2::new(-side * bearing.sin(), side * bearing.cos());
            let (da, db) = if worst {
                let m = skin / 2.0 * (1.0 - 1e-9);
                (
                    V2::new(-m * perp.x, -m * perp.y),
                    V2::new(m * perp.x, m * perp.y),
                )
            } else {
                (in_disc(&mut rng, skin / 2.0), in_disc(&mut rng, skin / 2.0))
            };
            let (a1, b1) = (
                V2::new(a.x + da.x, a.y + da.y),
                V2::new(b.x + db.x, b.y + db.y),
            );
            // (Looking back from b, "across" is the other way round.)
            for (from, to, sectors, sign) in [(a1, b1, ab, 1.0), (b1, a1, ba, -1.0)] {
                let off = if worst {
                    let m = arm * (1.0 - 1e-9);
                    V2::new(-sign * m * perp.x, -sign * m * perp.y)
                } else {
                    in_disc(&mut rng, arm)
                };
                let o = V2::new(from.x + off.x, from.y + off.y);
                let (vx, vy) = (to.x - o.x, to.y - o.y);
                let towards = vy.atan2(vx);
                let seen = (r / vx.hypot(vy)).min(1.0).asin();
                let axis: f64 = if worst {
                    // (Both ways the far edge is on the same turn from the line.) The cone
                    // lies beyond that edge, its own near edge ray just inside it.
                    let s = side;
                    towards + s * (seen + SONAR_HALF_CONE_RAD) - s * rng.gen_range(0.0..0.01)
                } else {
                    rng.gen_range(-7.0..7.0)
                };
                let disc = Shape::Circle { c: to, r };
                let reached = (0..=240).any(|i| {
                    let t = axis + SONAR_HALF_CONE_RAD * (f64::from(i) / 120.0 - 1.0);
                    disc.ray(o, V2::new(t.cos(), t.sin()))
                        .is_some_and(|d| d <= SONAR_REACH_M)
                });
                let cone = cone_sectors(axis);
                assert!(
                    !reached || sectors & cone != 0,
                    "left out a robot in reach: {from:?} {to:?} {r} {axis} {sectors:016b} {cone:016b}"
                );
                reached_n += usize::from(reached);
                left_out += usize::from(sectors & cone == 0);
            }
        }
        assert!(
            reached_n > 50_000 && left_out > 40_000,
            "reached {reached_n}, left out {left_out}"
        );
    }

    /// A brain that opens the Pioneer, enables the motors and then says `VEL 300` for half
    /// a second and `VEL 0` for the next, every 100 ms: it drives into whatever is in front
    /// of it, stops, and pushes again.
    struct Pusher {
        script: Vec<Vec<u8>>,
        next_ms: u64,
    }

    impl Pusher {
        fn new() -> Pusher {
            let script = ["SYNC0", "SYNC1", "SYNC2", "OPEN", "ENABLE 1"]
                .iter()
                .rev()
                .map(|c| crate::aria::encode(c).unwrap())
                .collect();
            Pusher { script, next_ms: 0 }
        }
    }

    impl Brain for Pusher {
        fn handle_aria(&mut self, _now: Instant, _bytes: &[u8]) {}
        fn poll_aria(&mut self, now: Instant, out: &mut [u8]) -> usize {
            if now.as_millis() < self.next_ms {
                return 0;
            }
            self.next_ms = now.as_millis() + 100;
            let push = (now.as_millis() / 500).is_multiple_of(2);
            let cmd = self.script.pop().unwrap_or_else(|| {
                crate::aria::encode(if push { "VEL 300" } else { "VEL 0" }).unwrap()
            });
            out[..cmd.len()].copy_from_slice(&cmd);
            cmd.len()
        }
        fn phase(&self) -> Phase {
            Phase::Driving
        }
        fn poll_at(&self) -> Instant {
            Instant::from_millis(self.next_ms)
        }
    }

    /// Two robots that drive into each other, stop and push again are in one contact each
    /// for as long as they stay touching: each push against the other is not a new contact.
    #[test]
    fn robots_pressed_together_are_in_one_contact() {
        let s = crate::scenario::circle_swap(2, 1.5, 30.0);
        let mut sim = Sim::new(s, 1).unwrap();
        for i in 0..2 {
            sim.replace_brain(i, Box::new(Pusher::new()));
        }
        while sim.now_ms < 40_000 {
            sim.step();
        }
        // They met: pressed together for most of the run, and stalled, but never one
        // into the other (a missed contact lets the footprints overlap).
        assert!(
            (0.0..0.005).contains(&sim.min_robot_clearance_m),
            "{}",
            sim.min_robot_clearance_m
        );
        assert!(sim.robots.iter().all(|r| r.in_contact));
        assert_eq!(sim.collisions, 2, "one contact each");
        assert!(sim.robots.iter().all(|r| r.contacts == 1));
    }

    /// The arrival test skips robots surely still far from their goals: every skipped one
    /// is farther than the tolerance, step after step, in a run where robots arrive, and
    /// the skip did happen.
    #[test]
    fn robots_skipped_by_the_arrival_test_are_far_from_their_goals() {
        let mut sim = Sim::new(Scenario::load("case1").unwrap(), 1).unwrap();
        let mut skipped = 0;
        while !sim.robots.iter().all(|r| r.reached_at.is_some()) {
            assert!(sim.now_ms < 60_000, "case 1 did not finish");
            sim.step();
            for r in &sim.robots {
                if r.path_m < r.far_until_path_m {
                    skipped += 1;
                    assert!(r.goal_error_m() > GOAL_TOL_M, "{} m", r.goal_error_m());
                }
            }
        }
        assert!(skipped > 100, "{skipped}");
    }

    /// Every pair the contact, sonar and radio code must consider is on the lists, step
    /// after step, in a crowd that packs and moves (the lists are remade only now and then).
    #[test]
    fn neighbour_lists_always_hold_every_pair_within_reach() {
        let mut s = crate::scenario::circle_swap(24, 6.0, 60.0);
        s.radio.range_m = 3.0;
        let mut sim = Sim::new(s, 1).unwrap();
        let max_r = sim.bounds.iter().map(|b| b.1).fold(0.0, f64::max);
        let arm = sim.robots[0]
            .model
            .sonar
            .iter()
            .map(|s| f64::from(s.x_mm).hypot(f64::from(s.y_mm)) / 1000.0)
            .fold(0.0, f64::max);
        let (contact, sonar) = (2.0 * max_r + CLEARANCE_REACH_M, arm + SONAR_REACH_M + max_r);
        let mut moved = 0.0;
        let start: Vec<V2> = sim.bounds.iter().map(|b| b.0).collect();
        for _ in 0..3000 {
            sim.step();
            let nb = &sim.neighbours;
            for i in 0..sim.robots.len() {
                for j in 0..sim.robots.len() {
                    if i == j {
                        continue;
                    }
                    let (a, b) = (sim.bounds[i].0, sim.bounds[j].0);
                    let d = (a.x - b.x).hypot(a.y - b.y);
                    let on = |l: &[u32]| l.contains(&(j as u32));
                    assert!(
                        d > contact || on(&nb.contact[i]),
                        "contact {i}-{j} at {d} m"
                    );
                    let on_sonar = nb.sonar[i].iter().any(|&(k, _)| k == j as u32);
                    assert!(d > sonar || on_sonar, "sonar {i}-{j} at {d} m");
                    assert!(d > 3.0 || on(&nb.radio[i]), "radio {i}-{j} at {d} m");
                }
            }
            // The bound that skips the freshness test is one: no robot has moved farther
            // since the lists were made.
            for (a, b) in nb.made_at.iter().zip(&sim.bounds) {
                let d = (a.x - b.0.x).hypot(a.y - b.0.y);
                assert!(d <= nb.moved_m, "moved {d} m, bound {} m", nb.moved_m);
            }
            // Each list ascending, each neighbour once.
            for lists in [&nb.contact, &nb.radio] {
                assert!(lists.iter().all(|l| l.windows(2).all(|w| w[0] < w[1])));
            }
            assert!(
                nb.sonar
                    .iter()
                    .all(|l| l.windows(2).all(|w| w[0].0 < w[1].0))
            );
        }
        for (a, b) in start.iter().zip(&sim.bounds) {
            moved = f64::max(moved, (a.x - b.0.x).hypot(a.y - b.0.y));
        }
        // The robots did move well past the skin, so the lists were remade on the way.
        assert!(moved > 3.0 * NEIGHBOUR_SKIN_M, "moved {moved} m");
    }
}
