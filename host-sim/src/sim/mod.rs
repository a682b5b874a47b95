//! The lockstep simulation: each robot's firmware [`Node`] talks ARIA bytes to its own
//! [`SimPioneer`] and protocol frames over a simulated radio, in a world with sonar.
//!
//! Virtual time advances in fixed 10 ms steps; every random draw comes from one ChaCha
//! stream seeded by the scenario seed, and everything is visited in robot order, so the
//! same scenario and seed give the same trace, bit for bit.
//!
//! This file holds [`Sim`] itself (building it from a scenario, [`Sim::step`], the robots);
//! each concern of a step has a file of its own: `brains` (the firmware Nodes, or the
//! `orca` oracle), `physics`, `sonar`, `neighbours` (who is near whom), `radio` (the
//! fan-out of frames), `serial` (the line's faults), `traces`, and `mission` (scenario
//! to mission and goals).

mod brains;
mod broadcast;
mod mission;
mod mobilesim;
mod neighbours;
mod physics;
mod serial;
mod sonar;
mod traces;

use self::{brains::*, neighbours::*, physics::*, sonar::*};
pub use brains::{Brain, Brains, NavSummary, RecordedInput};
pub use mission::{central_goals, mission, node_configs};
pub use traces::{Sample, Traces};

use firmware::math::{Fx, Real};
use firmware::model::RobotModel;
use firmware::node::{Controller, Fault, Mode, Node, NodeConfig, WorldPose};
use firmware::time::Instant;
use protocol::{Key, Mission, Phase, PointMm};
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
    air: crate::radio::Air,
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
    /// The laser's noise (apart from the sonar's, so a client's laser leaves the rest of a
    /// run as it was).
    laser_rng: ChaCha8Rng,
    /// SIM_MESSAGE texts from clients, by robot id, for the server to log.
    pub messages: Vec<(u8, String)>,
    /// A client asked the simulator to exit with this code (SIM_EXIT).
    pub exit_code: Option<i32>,
    /// Simulated seconds per wall second the server keeps to (SIMSTAT reports it).
    pub wall_speed: f64,
    /// Every robot's footprint is a disc (P3-DX), which is its own bounding circle: a
    /// move is the disc moved, and the clearance of two is worked out from their bounds.
    all_discs: bool,
}

/// A contact ends when the robot is this far clear of everything it touched (more than two
/// steps' travel at top speed): until then, stalling again is the same contact.
pub const CONTACT_RELEASE_M: f64 = 0.01;

/// Success tolerance: within 0.10 m of the goal (paper.md §2).
pub const GOAL_TOL_M: f64 = 0.10;

fn deg(v: f64) -> f64 {
    v.to_radians()
}

impl Sim {
    /// Build a simulation of `scenario` with `seed`.
    pub fn new(scenario: Scenario, seed: u64) -> Result<Sim, String> {
        let goals = central_goals(&scenario)?;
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
        for ((i, r), cfg) in scenario
            .robots
            .iter()
            .enumerate()
            .zip(node_configs(&scenario))
        {
            let model = r.model.model();
            let start = (r.start[0], r.start[1], deg(r.start[2]));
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
            pioneer.fit_laser(r.laser);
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
            air: crate::radio::Air::new(STEP_MS),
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
            laser_rng: rand::SeedableRng::seed_from_u64(seed ^ 0x006c_6173_6572),
            messages: Vec::new(),
            exit_code: None,
            wall_speed: 1.0,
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
                if self.robots[i].pioneer.has_requests() {
                    self.simulator_requests(i);
                }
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
            let pioneer = &mut self.robots[i].pioneer;
            if pioneer.simstat_each_sip() && pioneer.sip_due(now) {
                let (pose, timing) = (self.robots[i].pose, self.timing());
                self.robots[i].pioneer.emit_simstat(pose, timing);
            }
            // A scan follows every SIP while a client has the laser on.
            if self.robots[i].pioneer.poll_sip(now) && self.robots[i].pioneer.laser_on().is_some() {
                self.laser_scan(i);
            }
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
}

#[cfg(test)]
mod test {
    use super::broadcast::{ceil_u64, fixed_jitter_steps};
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
