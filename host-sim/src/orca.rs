//! The `orca` baseline: an oracle brain that drives each simulated robot with ORCA
//! (optimal reciprocal collision avoidance, van den Berg et al. 2011) on the *true*
//! states of its neighbours and the true obstacle outlines, as a reference for the
//! firmware's own controllers in `host-sim bench`.
//!
//! It is not firmware and could not run on a robot: it sees what no sensor gives. It
//! still speaks ARIA to its simulated Pioneer through the firmware's [`Link`] (so the
//! robot's acceleration limits, watchdog and SIP timing apply), and its holonomic ORCA
//! velocity becomes a differential-drive (v, ω) under the model's limits.
//!
//! The ORCA solve is `dodgy_2d`'s per-agent `Agent::compute_avoiding_velocity` (a port of
//! RVO2's); its `Simulator` is not used (its neighbour filter skips near agents).

use std::borrow::Cow;

use dodgy_2d::{Agent, AvoidanceOptions, Obstacle as DObstacle, Vec2};
use firmware::link::{Link, LinkConfig, Motion};
use firmware::model::RobotModel;
use firmware::time::Instant;
use protocol::{Phase, PointMm};

use crate::world::Shape;

/// ORCA's time horizon for other agents, s.
pub const TIME_HORIZON_S: f32 = 2.0;
/// ORCA's time horizon for obstacles, s.
pub const OBSTACLE_HORIZON_S: f32 = 1.0;
/// Neighbours considered: at most this many, within [`NEIGHBOUR_RANGE_M`].
pub const MAX_NEIGHBOURS: usize = 10;
/// Neighbours considered: within this distance, m.
pub const NEIGHBOUR_RANGE_M: f64 = 3.0;
/// Clearance added to each footprint's bounding radius, m.
pub const RADIUS_MARGIN_M: f64 = 0.01;

/// Arrival tolerance (in) and the distance that cancels arrival (out), m.
const ARRIVE_IN_M: f64 = 0.04;
const ARRIVE_OUT_M: f64 = 0.09;

/// One robot's oracle brain.
#[derive(Debug, Clone)]
pub struct OrcaBrain {
    link: Link,
    /// The goal (the report's), m.
    pub goal: [f64; 2],
    /// Hand mode: the hand distance L (the hand point, not the centre, goes to the goal).
    pub hand_m: Option<f64>,
    /// Speed and turn-rate limits, m/s and rad/s.
    pub vel_max_m_s: f64,
    /// Turn-rate limit, rad/s.
    pub rot_vel_max_rad_s: f64,
    /// The ORCA disc's radius, m.
    pub radius_m: f64,
    arrived: bool,
    started: bool,
    last_sip: Option<Instant>,
}

impl OrcaBrain {
    /// A brain for a robot of `model` going to `goal` under the operating limits.
    pub fn new(
        model: &'static RobotModel,
        goal: [f64; 2],
        vel_max_m_s: f64,
        rot_vel_max_rad_s: f64,
    ) -> Self {
        let link = Link::new(LinkConfig {
            fallback_model: model,
            ..LinkConfig::default()
        });
        let l = model.limits;
        let reach_mm = if model.footprint_radius_mm > 0 {
            f64::from(model.footprint_radius_mm)
        } else {
            f64::from(model.footprint_half_length_mm)
                .hypot(f64::from(model.footprint_half_width_mm))
        };
        OrcaBrain {
            link,
            goal,
            hand_m: None,
            vel_max_m_s: vel_max_m_s.min(f64::from(l.trans_vel_max_mm_s) / 1000.0),
            rot_vel_max_rad_s: rot_vel_max_rad_s.min(f64::from(l.rot_vel_max_deg_s).to_radians()),
            radius_m: reach_mm / 1000.0 + RADIUS_MARGIN_M,
            arrived: false,
            started: false,
            last_sip: None,
        }
    }

    /// A SIP has arrived since the last [`Self::take_tick`]: the robot wants a command.
    pub fn take_tick(&mut self) -> bool {
        let sip = self.link.robot().last_sip;
        if self.link.is_ready() && sip != self.last_sip {
            self.last_sip = sip;
            true
        } else {
            false
        }
    }

    /// Command the robot from its true pose, given ORCA's velocity `u` (m/s, world).
    pub fn command(&mut self, now: Instant, pose: (f64, f64, f64), u: [f64; 2]) {
        let p = self.judged(pose);
        let d = (self.goal[0] - p[0]).hypot(self.goal[1] - p[1]);
        if d <= ARRIVE_IN_M || (self.arrived && d <= ARRIVE_OUT_M) {
            self.arrived = true;
            return self.set(now, 0.0, 0.0);
        }
        self.arrived = false;
        let speed = u[0].hypot(u[1]);
        if speed < 1e-4 {
            return self.set(now, 0.0, 0.0);
        }
        let err = wrap(u[1].atan2(u[0]) - pose.2);
        // Turn toward ORCA's velocity; drive along it only as far as the heading allows.
        let w = (2.0 * err).clamp(-self.rot_vel_max_rad_s, self.rot_vel_max_rad_s);
        let v = (speed * err.cos()).clamp(0.0, self.vel_max_m_s);
        self.set(now, v, w)
    }

    /// The preferred velocity: toward the goal at full speed, slowing within a metre.
    pub fn preferred(&self, pose: (f64, f64, f64)) -> [f64; 2] {
        let p = self.judged(pose);
        let (dx, dy) = (self.goal[0] - p[0], self.goal[1] - p[1]);
        let d = dx.hypot(dy);
        if d < 1e-6 {
            return [0.0, 0.0];
        }
        let s = self.vel_max_m_s.min(0.6 * d);
        [dx / d * s, dy / d * s]
    }

    fn judged(&self, pose: (f64, f64, f64)) -> [f64; 2] {
        match self.hand_m {
            Some(l) => [pose.0 + l * pose.2.cos(), pose.1 + l * pose.2.sin()],
            None => [pose.0, pose.1],
        }
    }

    fn set(&mut self, now: Instant, v: f64, w: f64) {
        self.link.set_motion(
            now,
            Motion {
                vel_mm_s: (v * 1000.0).round() as i16,
                rot_vel_deg_s: w.to_degrees().round() as i16,
            },
        );
    }
}

fn wrap(a: f64) -> f64 {
    let t = std::f64::consts::TAU;
    let a = a.rem_euclid(t);
    if a > std::f64::consts::PI { a - t } else { a }
}

impl crate::sim::Brain for OrcaBrain {
    fn handle_aria(&mut self, now: Instant, bytes: &[u8]) {
        if !self.started {
            self.started = true;
            self.link.connect(now);
        }
        self.link.receive(now, bytes);
    }
    fn poll_aria(&mut self, now: Instant, out: &mut [u8]) -> usize {
        if !self.started {
            self.started = true;
            self.link.connect(now);
        }
        self.link.poll_transmit(now, out)
    }
    fn phase(&self) -> Phase {
        if !self.link.is_ready() {
            Phase::Connecting
        } else if self.arrived {
            Phase::Arrived
        } else {
            Phase::Driving
        }
    }
    fn poll_at(&self) -> Instant {
        if !self.started {
            return Instant::ZERO;
        }
        self.link
            .poll_at()
            .unwrap_or(Instant::from_millis(u64::MAX / 4))
    }
    fn goal(&self) -> Option<PointMm> {
        Some(PointMm {
            x_mm: (self.goal[0] * 1000.0).round() as i32,
            y_mm: (self.goal[1] * 1000.0).round() as i32,
        })
    }
}

/// The world as ORCA sees it: every obstacle as a polygon.
#[derive(Debug, Clone, Default)]
pub struct OrcaWorld {
    obstacles: Vec<DObstacle>,
}

impl OrcaWorld {
    /// The obstacles' outlines as ORCA polygons (counter-clockwise; a wall is a
    /// two-vertex polygon, solid on both sides; a circle a 16-gon around it).
    pub fn new(shapes: &[Shape]) -> Self {
        let v = |x: f64, y: f64| Vec2::new(x as f32, y as f32);
        let obstacles = shapes
            .iter()
            .map(|s| match s {
                Shape::Circle { c, r } => {
                    // Circumscribed, so the polygon holds the whole circle.
                    let rr = r / (std::f64::consts::PI / 16.0).cos();
                    DObstacle::Closed {
                        vertices: (0..16)
                            .map(|k| {
                                let a = std::f64::consts::TAU * f64::from(k) / 16.0;
                                v(c.x + rr * a.cos(), c.y + rr * a.sin())
                            })
                            .collect(),
                    }
                }
                Shape::Poly(pts) => {
                    let mut vertices: Vec<Vec2> = pts.iter().map(|p| v(p.x, p.y)).collect();
                    // Counter-clockwise (positive area) for a closed polygon.
                    let area: f32 = (0..vertices.len())
                        .map(|i| {
                            let (a, b) = (vertices[i], vertices[(i + 1) % vertices.len()]);
                            a.x * b.y - b.x * a.y
                        })
                        .sum();
                    if area < 0.0 {
                        vertices.reverse();
                    }
                    DObstacle::Closed { vertices }
                }
            })
            .collect();
        OrcaWorld { obstacles }
    }

    /// ORCA's velocity for robot `me` among `agents` (true position, velocity, radius).
    pub fn velocity(
        &self,
        me: usize,
        agents: &[([f64; 2], [f64; 2], f64)],
        preferred: [f64; 2],
        max_speed: f64,
        step_s: f64,
    ) -> [f64; 2] {
        let agent = |a: &([f64; 2], [f64; 2], f64)| Agent {
            position: Vec2::new(a.0[0] as f32, a.0[1] as f32),
            velocity: Vec2::new(a.1[0] as f32, a.1[1] as f32),
            radius: a.2 as f32,
            avoidance_responsibility: 1.0,
        };
        let p = agents[me].0;
        let mut near: Vec<(f64, usize)> = agents
            .iter()
            .enumerate()
            .filter(|&(j, _)| j != me)
            .map(|(j, a)| ((a.0[0] - p[0]).hypot(a.0[1] - p[1]), j))
            .filter(|&(d, _)| d <= NEIGHBOUR_RANGE_M)
            .collect();
        near.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        near.truncate(MAX_NEIGHBOURS);
        let neighbours: Vec<Cow<'_, Agent>> = near
            .iter()
            .map(|&(_, j)| Cow::Owned(agent(&agents[j])))
            .collect();
        let obstacles: Vec<Cow<'_, DObstacle>> = self.obstacles.iter().map(Cow::Borrowed).collect();
        let radius = agents[me].2 as f32;
        let u = agent(&agents[me]).compute_avoiding_velocity(
            &neighbours,
            &obstacles,
            Vec2::new(preferred[0] as f32, preferred[1] as f32),
            max_speed as f32,
            step_s as f32,
            &AvoidanceOptions {
                obstacle_margin: radius,
                time_horizon: TIME_HORIZON_S,
                obstacle_time_horizon: OBSTACLE_HORIZON_S,
            },
        );
        [f64::from(u.x), f64::from(u.y)]
    }
}
