//! The robots' brains: what host-sim needs from a firmware Node (`Brain`), the fleet of
//! them side by side in one vector (`Brains`), and the `orca` oracle's commands.

use super::*;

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
/// 96 cache lines), where the same field of every node falls in one cache set out of 32;
/// side by side at their own size (6000 B) they spread over all of them. A robot can be handed
/// another brain ([`Sim::replace_brain`]: an external client, a test's), which then
/// answers for it.
pub struct Brains {
    pub(super) fleet: Fleet,
    pub(super) replaced: Vec<Option<Box<dyn Brain>>>,
}

/// The fleet's own nodes.
pub(super) enum Fleet {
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

impl Sim {
    /// The `orca` baseline: every oracle brain with a new SIP gets ORCA's velocity from
    /// the true poses and velocities of all robots (the neighbour choice is ORCA's own).
    #[cold]
    pub(super) fn orca_commands(&mut self, now: Instant) {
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
}
