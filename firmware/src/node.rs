//! The Node: one robot's whole brain, and the only thing a board binary or host-sim
//! calls. ARIA bytes, protocol frames and the time go in; ARIA bytes and protocol frames
//! come out. Nothing else is shared with the outside.
//!
//! Phases: **connecting** (the ARIA link is not ready) → **agreeing** (the distributed
//! consensus on goals runs, over the radio) → **driving** / **avoiding** (P control plus
//! fuzzy avoidance, once per SIP) → **arrived** (holding, with hysteresis) — or
//! **stopped** (a fleet-wide stop) and **fault**: no SIP for [`NodeConfig::sip_max_age`],
//! no sonar reading for [`NodeConfig::sonar_max_age`], a stall, or a mission whose graph
//! cannot agree; the Node commands a stop at once (the same call that notices it) and
//! resumes when the inputs are sane again. (A SIP whose pose jumps farther than the robot
//! can move never reaches the Node: the link, which owns the odometry, drops it.)
//!
//! In hand mode ([`Mode::Hand`]) the robots run the paper's online hand-position
//! consensus (eq. 1 on hand points, eq. 5 to wheel commands) from neighbour-state
//! messages instead of driving to agreed goals.

use heapless::Vec;
use protocol::{
    Endpoint, FleetCommand, Key, MAX_ROBOTS, Message, Mission, NeighbourState, OPERATOR_ID, Phase,
    PointMm, PointUm,
};

use crate::avoid::{AvoidConfig, AvoidInput, AvoidOutput, Avoider};
use crate::consensus::{Agreement, ConsensusError, Graph};
use crate::control::{
    Arrival, Gains, Limits, Point, Pose, RateLimiter, Twist, hand_input_transform, hand_point,
    saturate_hand,
};
use crate::link::{Link, LinkConfig, Motion};
use crate::math::Real;
use crate::model::RobotModel;
use crate::nav::{NEIGHBOURS, NavConfig, NavInput, NavOutput, Navigator, Neighbour};
use crate::time::{Duration, Instant};
use crate::traffic::Traffic;

/// How the robot picks where to go.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mode {
    /// Agree on goals (eq. 2), then drive there with P control and avoidance.
    Goal,
    /// Online hand-position consensus (eq. 1 on hand points, eq. 5).
    Hand,
}

/// Which navigation controller drives the robot in goal mode.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Controller {
    /// [`crate::nav`]: obstacle memory, free-corridor search, keep-right, boundary
    /// following (not yet the default: it still touches walls under sonar noise).
    Nav,
    /// [`crate::avoid`]: the paper's fuzzy rule table with NewWay, as the paper ran it.
    #[default]
    Paper,
}

/// A pose in the world frame, integer units.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct WorldPose {
    /// mm.
    pub x_mm: i32,
    /// mm.
    pub y_mm: i32,
    /// mrad, counter-clockwise from +x.
    pub th_mrad: i32,
}

/// Everything a Node needs to know at boot. The mission can also arrive by radio.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct NodeConfig {
    /// This robot's id (1..=255), its sender id on the radio.
    pub id: u8,
    /// The robot's pose in the world frame when it connects (its odometry origin).
    pub start: WorldPose,
    /// The formation and graph; `None` until an operator sends one (or with `goal`).
    pub mission: Option<Mission>,
    /// A goal given directly, skipping the agreement.
    pub goal: Option<PointMm>,
    /// Goal or hand mode.
    pub mode: Mode,
    /// The navigation controller (goal mode).
    pub controller: Controller,
    /// Fleet key for the radio.
    pub key: Key,
    /// Boot epoch for the radio's sequence numbers (a boot counter).
    pub epoch: u16,
    /// The ARIA link's timing.
    pub link: LinkConfig,
    /// Rounds of the distributed agreement; `None`: as many as the mission's graph needs
    /// ([`crate::consensus::Graph::rounds_needed`]).
    pub rounds: Option<u32>,
    /// Operating speed limit, mm/s (also capped by the robot's own).
    pub vel_max_mm_s: u16,
    /// Operating turn-rate limit, mrad/s.
    pub rot_vel_max_mrad_s: u16,
    /// k_v × 1000 (when the mission gives none).
    pub k_v_milli: u16,
    /// k_ω × 1000 (when the mission gives none).
    pub k_w_milli: u16,
    /// Hand-mode consensus gain × 1000 (u = −k Σ a_ij (h_i − h_j − Δ_ij)).
    pub k_hand_milli: u16,
    /// Within this of its goal, mm, the robot has arrived ...
    pub arrive_within_mm: u16,
    /// ... and it stays arrived until pushed farther than this, mm (hysteresis: the stop
    /// itself must not undo the arrival).
    pub arrived_until_mm: u16,
    /// A SIP older than this is stale: fault and stop.
    pub sip_max_age: Duration,
    /// A sonar reading older than this is ignored; no reading at all this long is a fault.
    pub sonar_max_age: Duration,
    /// A stale sonar reading is held this long (brought nearer by the distance driven).
    pub sonar_hold: Duration,
    /// A neighbour state older than this is ignored (hand mode stops without it).
    pub neighbour_max_age: Duration,
    /// Hand mode: broadcast our neighbour state this often (the neighbours' consensus
    /// reads it; see [`Self::neighbour_max_age`]). In goal mode, the least time between two
    /// states.
    pub state_period: Duration,
    /// Goal mode: broadcast our state this often, and also as soon as the phase has changed
    /// (no sooner than [`Self::state_period`] after the last). With the `paper` controller
    /// no robot reads another's state (it avoids by sonar): the state is telemetry for an
    /// operator, who learns of an arrival or a fault at once and sees the pose once a
    /// second, and the radio carries a fifth of the frames a 200 ms rate would send. The
    /// `nav` controller goes back to [`Self::state_period`] while another robot is heard
    /// within [`Self::near_mm`]: its neighbours avoid it by that state.
    pub telemetry_period: Duration,
    /// `nav`: robots heard within this, mm, are near (our state goes out every
    /// [`Self::state_period`]); states from farther than this plus a metre are not kept.
    pub near_mm: u16,
    /// `nav`: a robot's state counts as near this long after it arrived (it may be at the
    /// telemetry rate until it hears us); as an obstacle, for [`Self::neighbour_max_age`].
    pub traffic_max_age: Duration,
}

impl NodeConfig {
    /// Defaults for robot `id` starting at `start`.
    pub fn new(id: u8, start: WorldPose, key: Key) -> Self {
        NodeConfig {
            id,
            start,
            mission: None,
            goal: None,
            mode: Mode::Goal,
            controller: Controller::default(),
            key,
            epoch: 0,
            link: LinkConfig::default(),
            rounds: None,
            vel_max_mm_s: 400,
            rot_vel_max_mrad_s: 1000,
            k_v_milli: 500,
            k_w_milli: 1500,
            k_hand_milli: 150,
            arrive_within_mm: 40,
            arrived_until_mm: 90,
            sip_max_age: Duration::from_millis(350),
            sonar_max_age: Duration::from_millis(1000),
            sonar_hold: Duration::from_millis(3000),
            neighbour_max_age: Duration::from_millis(500),
            state_period: Duration::from_millis(200),
            telemetry_period: Duration::from_millis(1000),
            near_mm: 3000,
            traffic_max_age: Duration::from_millis(1500),
        }
    }
}

/// Why the node is in [`Phase::Fault`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum Fault {
    /// No SIP for longer than the SIP age limit.
    StaleSip,
    /// No sonar reading for longer than the sonar age limit.
    StaleSonar,
    /// The controller reports a wheel stall (blocked by something).
    Stall,
    /// Hand mode without a fresh state from every in-neighbour.
    StaleNeighbour,
    /// The mission's graph cannot reach consensus.
    BadMission(ConsensusError),
}

impl Fault {
    /// How many kinds of fault there are (see [`Self::kind`]).
    pub const KINDS: usize = 5;

    /// A short name of each kind, by [`Self::kind`] (`stale_sip`, ...).
    pub const KIND_NAMES: [&'static str; Self::KINDS] = [
        "stale_sip",
        "stale_sonar",
        "stall",
        "stale_neighbour",
        "bad_mission",
    ];

    /// Its kind: 0 to [`Self::KINDS`] − 1, in declaration order (for counting).
    pub const fn kind(&self) -> usize {
        match self {
            Fault::StaleSip => 0,
            Fault::StaleSonar => 1,
            Fault::Stall => 2,
            Fault::StaleNeighbour => 3,
            Fault::BadMission(_) => 4,
        }
    }
}

impl core::fmt::Display for Fault {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            Fault::StaleSip => f.write_str("no SIP within the SIP age limit"),
            Fault::StaleSonar => f.write_str("no sonar reading within the sonar age limit"),
            Fault::Stall => f.write_str("the wheels stalled"),
            Fault::StaleNeighbour => f.write_str("hand mode without a fresh neighbour state"),
            Fault::BadMission(e) => write!(f, "bad mission: {e}"),
        }
    }
}

/// Counters.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct NodeStats {
    /// Control ticks run (one per SIP).
    pub ticks: u32,
    /// Radio frames accepted.
    pub frames_in: u32,
    /// Radio frames refused (integrity, tag, replay, ...).
    pub frames_refused: u32,
    /// Radio frames refused, by cause ([`protocol::Error::index`]; the `unwanted` slot
    /// stays 0: those are [`Self::frames_ignored`]).
    pub refused_by_cause: [u32; protocol::Error::KINDS],
    /// Radio frames dropped unauthenticated: from robots outside this robot's mission
    /// (with `nav`, those too far away to matter, or whose state is not newer).
    pub frames_ignored: u32,
    /// Radio frames sent.
    pub frames_out: u32,
    /// Frames [`Node::poll_radio`] could not seal (each one also returned as an error).
    pub seal_errors: u32,
    /// Faults entered.
    pub faults: u32,
    /// Faults entered, by kind ([`Fault::kind`]).
    pub faults_by_kind: [u32; Fault::KINDS],
}

/// One robot's brain. See the module documentation.
#[derive(Debug, Clone)]
pub struct Node<R: Real> {
    cfg: NodeConfig,
    link: Link,
    radio: Endpoint,
    model: &'static RobotModel,
    mission: Option<Mission>,
    agreement: Option<Agreement>,
    goal: Option<PointMm>,
    avoider: Avoider<R>,
    nav: Navigator<R>,
    limiter: RateLimiter<R>,
    arrival: Arrival<R>,
    phase: Phase,
    fault: Option<Fault>,
    stopped: bool,
    /// The world pose of the link's odometry origin: the start pose (the link itself
    /// carries its pose across reconnections).
    origin: Pose<R>,
    origin_cos: R,
    origin_sin: R,
    pose: Option<Pose<R>>,
    driven_m: R,
    last_sip: Option<Instant>,
    last_tick: Option<Instant>,
    neighbours: [Option<(NeighbourState, Instant)>; MAX_ROBOTS],
    /// `nav`: the robots heard nearby, mission peers or not.
    traffic: Traffic,
    /// When our last state went out, and the phase it told.
    state_sent: Option<(Instant, Phase)>,
    last_output: Option<AvoidOutput<R>>,
    last_input: Option<AvoidInput<R>>,
    last_nav: Option<NavOutput<R>>,
    last_cmd: Twist<R>,
    /// Hand mode: the hand reference the consensus moves (and neighbours receive).
    hand_ref: Option<Point<R>>,
    /// Per disc: its latest reading as last seen here.
    sonar_seen: [SonarSeen<R>; 16],
    stats: NodeStats,
    started: bool,
}

/// A disc's latest reading as the control tick first saw it: the distance driven and
/// the heading then, and its range (converted once per reading, not at every tick: on
/// the M0 the conversion is a software division).
#[derive(Debug, Clone, Copy)]
struct SonarSeen<R> {
    driven_m: R,
    th_rad: R,
    range_mm: u16,
    range_m: R,
}

impl<R: Real> SonarSeen<R> {
    const NONE: Self = SonarSeen {
        driven_m: R::ZERO,
        th_rad: R::ZERO,
        range_mm: 0,
        range_m: R::ZERO,
    };
}

fn mm_to_m<R: Real>(mm: i32) -> R {
    R::from_milli(mm)
}

impl<R: Real> Node<R> {
    /// Make a node. It starts connecting on the first call that gives it the time.
    pub fn new(cfg: NodeConfig) -> Self {
        let model = cfg.link.fallback_model;
        let th0: R = R::from_milli(cfg.start.th_mrad);
        let radio = Endpoint::new(cfg.key.clone(), cfg.id, cfg.epoch);
        let avoider = Self::avoider_for(&cfg, model, cfg.mission.as_ref());
        let nav = Self::nav_for(cfg.id, model, &avoider);
        Node {
            link: Link::new(cfg.link),
            radio,
            model,
            mission: cfg.mission,
            agreement: None,
            goal: cfg.goal,
            avoider,
            nav,
            limiter: RateLimiter::new(),
            arrival: Arrival::new(
                mm_to_m(i32::from(cfg.arrive_within_mm)),
                mm_to_m(i32::from(cfg.arrived_until_mm)),
            ),
            phase: Phase::Connecting,
            fault: None,
            stopped: false,
            origin: Pose {
                x_m: mm_to_m(cfg.start.x_mm),
                y_m: mm_to_m(cfg.start.y_mm),
                th_rad: th0,
            },
            origin_cos: th0.cos(),
            origin_sin: th0.sin(),
            pose: None,
            driven_m: R::ZERO,
            last_sip: None,
            last_tick: None,
            neighbours: [None; MAX_ROBOTS],
            traffic: Traffic::new(cfg.traffic_max_age),
            state_sent: None,
            last_output: None,
            last_input: None,
            last_nav: None,
            last_cmd: Twist::zero(),
            hand_ref: None,
            sonar_seen: [SonarSeen::NONE; 16],
            stats: NodeStats::default(),
            started: false,
            cfg,
        }
    }

    /// The avoider for this robot: gains and operating limits from the mission where it
    /// gives them (non-zero), else from the configuration; never above the model's.
    fn avoider_for(
        cfg: &NodeConfig,
        model: &'static RobotModel,
        mission: Option<&Mission>,
    ) -> Avoider<R> {
        let slot = mission.and_then(|m| m.slot_of(cfg.id).map(|s| (m, s)));
        let pick =
            |mission_v: Option<u16>, cfg_v: u16| mission_v.filter(|&v| v > 0).unwrap_or(cfg_v);
        let (kv, kw) = match slot {
            Some((m, s)) => (
                pick(m.gains.get(s).map(|g| g.k_v_milli), cfg.k_v_milli),
                pick(m.gains.get(s).map(|g| g.k_w_milli), cfg.k_w_milli),
            ),
            None => (cfg.k_v_milli, cfg.k_w_milli),
        };
        let v =
            pick(mission.map(|m| m.max_vel_mm_s), cfg.vel_max_mm_s).min(cfg.vel_max_mm_s.max(1));
        let w = pick(
            mission.map(|m| m.max_rot_vel_mrad_s),
            cfg.rot_vel_max_mrad_s,
        )
        .min(cfg.rot_vel_max_mrad_s.max(1));
        let gains = Gains {
            k_v: R::from_milli(i32::from(kv)),
            k_w: R::from_milli(i32::from(kw)),
        };
        Avoider::new(
            model,
            AvoidConfig::paper(cfg.id),
            gains,
            Self::limits_for(v, w, model),
        )
    }

    /// The navigator, with the avoider's gains and limits.
    fn nav_for(id: u8, model: &'static RobotModel, avoider: &Avoider<R>) -> Navigator<R> {
        Navigator::new(
            model,
            NavConfig {
                id,
                ..NavConfig::standard()
            },
            *avoider.gains(),
            *avoider.limits(),
        )
    }

    fn limits_for(vel_max_mm_s: u16, rot_vel_max_mrad_s: u16, model: &RobotModel) -> Limits<R> {
        let l = model.limits;
        let v = vel_max_mm_s.min(l.trans_vel_max_mm_s);
        // deg/s → mrad/s: × 17.453.
        let w_model = (u32::from(l.rot_vel_max_deg_s) * 17_453 / 1000) as i32;
        let w = i32::from(rot_vel_max_mrad_s).min(w_model);
        let rot_acc = (u32::from(l.rot_accel_deg_s2) * 17_453 / 1000) as i32;
        Limits {
            vel_max_m_s: R::from_milli(i32::from(v)),
            rot_vel_max_rad_s: R::from_milli(w),
            accel_m_s2: R::from_milli(i32::from(l.trans_accel_mm_s2)),
            decel_m_s2: R::from_milli(i32::from(l.trans_decel_mm_s2)),
            rot_accel_rad_s2: R::from_milli(rot_acc),
        }
    }

    /// Return the phase.
    pub const fn phase(&self) -> Phase {
        self.phase
    }

    /// Return the fault, if in [`Phase::Fault`].
    pub const fn fault(&self) -> Option<Fault> {
        self.fault
    }

    /// Return the goal, once known.
    pub const fn goal(&self) -> Option<PointMm> {
        self.goal
    }

    /// Return the ARIA link (robot state, link counters).
    pub const fn link(&self) -> &Link {
        &self.link
    }

    /// Return the world pose, once a SIP has arrived.
    pub fn pose(&self) -> Option<WorldPose> {
        self.pose.map(|p| WorldPose {
            x_mm: p.x_m.to_milli(),
            y_mm: p.y_m.to_milli(),
            th_mrad: p.th_rad.to_milli(),
        })
    }

    /// Return the consensus agreement, while one runs.
    pub const fn agreement(&self) -> Option<&Agreement> {
        self.agreement.as_ref()
    }

    /// Return the last avoidance step's breakdown.
    pub const fn last_output(&self) -> Option<&AvoidOutput<R>> {
        self.last_output.as_ref()
    }

    /// Return the last avoidance step's input (for recording and replay).
    pub const fn last_input(&self) -> Option<&AvoidInput<R>> {
        self.last_input.as_ref()
    }

    /// Return the last navigation step's result (the `nav` controller).
    pub const fn last_nav(&self) -> Option<&NavOutput<R>> {
        self.last_nav.as_ref()
    }

    /// Return the last command sent to the link.
    pub const fn last_command(&self) -> Twist<R> {
        self.last_cmd
    }

    /// Return the counters.
    pub const fn stats(&self) -> NodeStats {
        self.stats
    }

    /// Feed bytes received from the Pioneer.
    pub fn handle_aria(&mut self, now: Instant, bytes: &[u8]) {
        self.ensure_started(now);
        self.link.receive(now, bytes);
        self.poll(now);
    }

    /// Feed one radio frame (a datagram, or a frame decoded from the byte stream).
    pub fn handle_radio(&mut self, now: Instant, frame: &[u8]) {
        self.ensure_started(now);
        // The operator and this robot's mission peers are heard through the replay window.
        // With `nav`, other robots' states are heard too, if near and newer than the last
        // from each (checked before the MAC); anyone else's frames are dropped unchecked
        // (they would be ignored anyway).
        let mission = self.mission;
        let wanted = |sender: u8| {
            sender == OPERATOR_ID || mission.is_some_and(|m| m.slot_of(sender).is_some())
        };
        let peer = frame.get(2).is_some_and(|&s| wanted(s));
        let opened = if peer {
            self.radio.open_from(frame, wanted)
        } else if self.cfg.controller == Controller::Nav && self.cfg.mode == Mode::Goal {
            let own = self.own_mm();
            let hear_mm = i32::from(self.cfg.near_mm) + 1000;
            let traffic = &self.traffic;
            self.radio.open_latest(frame, |h, m| match m {
                Message::NeighbourState(s) => {
                    let (dx, dy) = (s.pose_mm.x_mm - own.0, s.pose_mm.y_mm - own.1);
                    dx.unsigned_abs() <= hear_mm as u32
                        && dy.unsigned_abs() <= hear_mm as u32
                        && traffic.wants(now, h.sender, h.counter(), s, own)
                }
                _ => false,
            })
        } else {
            Err(protocol::Error::Unwanted)
        };
        let (header, msg) = match opened {
            Ok(opened) => opened,
            Err(protocol::Error::Unwanted) => {
                self.stats.frames_ignored = self.stats.frames_ignored.wrapping_add(1);
                return;
            }
            Err(e) => {
                self.stats.frames_refused = self.stats.frames_refused.wrapping_add(1);
                if let Some(by) = self.stats.refused_by_cause.get_mut(e.index()) {
                    *by = by.wrapping_add(1);
                }
                return;
            }
        };
        self.stats.frames_in = self.stats.frames_in.wrapping_add(1);
        let slot = self.mission.as_ref().and_then(|m| m.slot_of(header.sender));
        match msg {
            Message::NeighbourState(s) => {
                if let Some(n) = slot.and_then(|j| self.neighbours.get_mut(j)) {
                    *n = Some((s, now));
                }
                if self.cfg.controller == Controller::Nav {
                    let own = self.own_mm();
                    self.traffic
                        .hear(now, header.sender, header.counter(), &s, own);
                }
            }
            Message::ConsensusGoal(g) => {
                if let (Some(j), Some(a)) = (slot, self.agreement.as_mut()) {
                    a.on_message(j, &g);
                }
            }
            Message::Mission(m) if header.sender == OPERATOR_ID => {
                let newer = self.mission.is_none_or(|old| m.revision > old.revision);
                if newer && m.slot_of(self.cfg.id).is_some() {
                    self.mission = Some(m);
                    self.agreement = None;
                    self.goal = None;
                    self.arrival = Arrival::new(self.arrival.tol_in_m, self.arrival.tol_out_m);
                    self.avoider = Self::avoider_for(&self.cfg, self.model, Some(&m));
                    self.nav = Self::nav_for(self.cfg.id, self.model, &self.avoider);
                    self.start_agreement(now);
                }
            }
            Message::FleetCommand(FleetCommand::StopAll) if header.sender == OPERATOR_ID => {
                self.stopped = true;
                self.link.emergency_stop(now);
                self.last_cmd = Twist::zero();
                self.limiter.reset(Twist::zero());
                self.phase = Phase::Stopped;
            }
            Message::FleetCommand(FleetCommand::Start { .. }) if header.sender == OPERATOR_ID => {
                self.stopped = false;
            }
            _ => {}
        }
        self.poll(now);
    }

    /// Return the ARIA link's next event (a board must act on [`crate::link::Event::SetBaud`]).
    pub fn take_link_event(&mut self) -> Option<crate::link::Event> {
        self.link.take_event()
    }

    /// Stop and leave the robot as ARIA does (VEL 0, RVEL 0, ENABLE 0, then CLOSE); keep
    /// calling [`Self::poll_aria`] for a few hundred ms so the bytes go out.
    pub fn shutdown(&mut self, now: Instant) {
        self.stopped = true;
        self.phase = Phase::Stopped;
        self.link.disconnect(now);
    }

    /// Write the ARIA bytes to send now; return how many.
    pub fn poll_aria(&mut self, now: Instant, out: &mut [u8]) -> usize {
        self.ensure_started(now);
        self.poll(now);
        self.link.poll_transmit(now, out)
    }

    /// Write the next radio frame to send now, if any; return its length.
    ///
    /// # Errors
    ///
    /// [`protocol::Error::BufferTooSmall`] when `out` is shorter than
    /// [`protocol::MAX_FRAME_LEN`]: nothing is taken from the queue, so the frame is still
    /// due on the next call with a large enough buffer. Any other sealing error is returned
    /// too and counted in [`NodeStats::seal_errors`] (with a full-size buffer there is none).
    pub fn poll_radio(
        &mut self,
        now: Instant,
        out: &mut [u8],
    ) -> Result<Option<usize>, protocol::Error> {
        if out.len() < protocol::MAX_FRAME_LEN {
            self.stats.seal_errors = self.stats.seal_errors.wrapping_add(1);
            return Err(protocol::Error::BufferTooSmall);
        }
        self.ensure_started(now);
        self.poll(now);
        // One frame per call: a consensus round first, then our state when it is due.
        let msg = if let Some(g) = self.agreement.as_mut().and_then(|a| a.poll_message(now)) {
            Message::ConsensusGoal(g)
        } else if now >= self.state_due() {
            Message::NeighbourState(self.state_message(now))
        } else {
            return Ok(None);
        };
        match self.radio.seal(&msg, out) {
            Ok(n) => {
                if let Message::NeighbourState(_) = msg {
                    self.state_sent = Some((now, self.phase));
                }
                self.stats.frames_out = self.stats.frames_out.wrapping_add(1);
                Ok(Some(n))
            }
            Err(e) => {
                self.stats.seal_errors = self.stats.seal_errors.wrapping_add(1);
                Err(e)
            }
        }
    }

    /// When our next state is due: at once before the first; in hand mode a state period
    /// after the last; in goal mode a telemetry period after it, or a state period after it
    /// once the phase differs from the one it told (or, with `nav`, while a robot is near).
    fn state_due(&self) -> Instant {
        match self.state_sent {
            None => Instant::ZERO,
            Some((at, _)) if self.cfg.mode == Mode::Hand => at + self.cfg.state_period,
            Some((at, told)) if told != self.phase => at + self.cfg.state_period,
            Some((at, _))
                if self.cfg.controller == Controller::Nav
                    && self
                        .traffic
                        .any_within(at, self.own_mm(), i32::from(self.cfg.near_mm)) =>
            {
                at + self.cfg.state_period
            }
            Some((at, _)) => at + self.cfg.telemetry_period,
        }
    }

    /// Our position in the world frame, mm (the start pose before the first SIP).
    fn own_mm(&self) -> (i32, i32) {
        match self.pose {
            Some(p) => (p.x_m.to_milli(), p.y_m.to_milli()),
            None => (self.cfg.start.x_mm, self.cfg.start.y_mm),
        }
    }

    /// The `nav` controller's step, with the robots heard. Out of line: the `paper`
    /// controller's tick does not carry the neighbour table's frame on its stack.
    #[inline(never)]
    fn nav_step(&mut self, now: Instant, input: &NavInput<R>) -> NavOutput<R> {
        let neighbours = self.nav_neighbours(now);
        self.nav.step(input, &neighbours)
    }

    /// The robots heard whose states are fresh enough to avoid, extrapolated to `now`.
    fn nav_neighbours(&self, now: Instant) -> Vec<Neighbour<R>, NEIGHBOURS> {
        let mut out = Vec::new();
        for h in self.traffic.fresh_at(now) {
            let age = now.saturating_since(h.at);
            if age > self.cfg.neighbour_max_age {
                continue;
            }
            let th: R = R::from_milli(i32::from(h.heading_mrad));
            let v: R = R::from_milli(i32::from(h.vel_mm_s));
            let (cos_th, sin_th) = (th.cos(), th.sin());
            let (vx, vy) = (v * cos_th, v * sin_th);
            let t: R = R::from_milli(age.as_millis().min(500) as i32);
            let _ = out.push(Neighbour {
                id: h.id,
                arrived: h.phase == Phase::Arrived,
                cos_th,
                sin_th,
                x_m: mm_to_m::<R>(h.x_mm) + vx * t,
                y_m: mm_to_m::<R>(h.y_mm) + vy * t,
                vx_m_s: vx,
                vy_m_s: vy,
            });
        }
        out
    }

    /// Return when the node next needs a call, at the latest.
    pub fn poll_at(&self) -> Instant {
        let mut t = self.state_due();
        if let Some(l) = self.link.poll_at() {
            t = t.min(l);
        }
        if let Some(a) = &self.agreement {
            t = t.min(a.poll_at());
        }
        if let Some(s) = self.last_sip {
            t = t.min(s + self.cfg.sip_max_age + Duration::from_millis(1));
        }
        t
    }

    fn ensure_started(&mut self, now: Instant) {
        if !self.started {
            self.start(now);
        }
    }

    /// The first call's work: connect, and start agreeing on goals. Out of line, so that
    /// the agreement's construction does not enlarge the frames of the calls that only
    /// check `started` (inlined into them, it would enlarge the M0's stack frame of every
    /// control tick by kilobytes).
    #[cold]
    #[inline(never)]
    fn start(&mut self, now: Instant) {
        self.started = true;
        self.link.connect(now);
        self.start_agreement(now);
    }

    fn start_agreement(&mut self, now: Instant) {
        if self.goal.is_some() || self.cfg.mode == Mode::Hand {
            return;
        }
        let Some(m) = self.mission else { return };
        // x(0): the position at the start of the agreement, world frame.
        let start = match self.pose {
            Some(p) => PointUm {
                x_um: p.x_m.to_milli().saturating_mul(1000),
                y_um: p.y_m.to_milli().saturating_mul(1000),
            },
            None => PointUm {
                x_um: self.cfg.start.x_mm.saturating_mul(1000),
                y_um: self.cfg.start.y_mm.saturating_mul(1000),
            },
        };
        match Agreement::from_mission(&m, self.cfg.id, start, self.cfg.rounds, now) {
            Ok(a) => self.agreement = Some(a),
            Err(e) => self.enter_fault(now, Fault::BadMission(e)),
        }
    }

    fn state_message(&self, now: Instant) -> NeighbourState {
        let pose = self.pose.unwrap_or(Pose {
            x_m: mm_to_m(self.cfg.start.x_mm),
            y_m: mm_to_m(self.cfg.start.y_mm),
            th_rad: R::from_milli(self.cfg.start.th_mrad),
        });
        let l = self.hand_m();
        let h = self.hand_ref.unwrap_or_else(|| hand_point(&pose, l));
        let pm = |x: R, y: R| PointMm {
            x_mm: x.to_milli(),
            y_mm: y.to_milli(),
        };
        let r = self.link.robot();
        NeighbourState {
            time_ms: now.as_millis() as u32,
            pose_mm: pm(pose.x_m, pose.y_m),
            heading_mrad: pose.th_rad.to_milli().clamp(-32_000, 32_000) as i16,
            hand_mm: pm(h.x_m, h.y_m),
            vel_mm_s: r.vel_mm_s,
            rot_vel_mrad_s: (r.rot_vel_ddeg_s.saturating_mul(17_453) / 10_000)
                .clamp(-32_000, 32_000) as i16,
            phase: self.phase,
            goal_mm: self.goal,
        }
    }

    fn hand_m(&self) -> R {
        let mm = self
            .mission
            .map_or(100, |m| i32::from(m.hand_distance_mm).max(1));
        mm_to_m(mm)
    }

    fn enter_fault(&mut self, now: Instant, f: Fault) {
        if self.fault != Some(f) {
            self.stats.faults = self.stats.faults.wrapping_add(1);
            if let Some(n) = self.stats.faults_by_kind.get_mut(f.kind()) {
                *n = n.wrapping_add(1);
            }
            warn!("node: fault: {}", f);
        }
        self.fault = Some(f);
        self.phase = Phase::Fault;
        self.command(now, Twist::zero());
        self.limiter.reset(Twist::zero());
    }

    fn command(&mut self, now: Instant, t: Twist<R>) {
        self.last_cmd = t;
        // (ARIA's units are the link's.)
        let m = Motion::from_milli(t.vel_m_s.to_milli(), t.rot_vel_rad_s.to_milli());
        self.link.set_motion(now, m);
    }

    /// Run whatever is due: the control tick on a new SIP, the staleness checks.
    fn poll(&mut self, now: Instant) {
        if let Some(a) = &self.agreement
            && self.goal.is_none()
            && let Some(g) = a.goal()
        {
            let mm = |um: i32| (i64::from(um) + if um >= 0 { 500 } else { -500 }) / 1000;
            self.goal = Some(PointMm {
                x_mm: mm(g.x_um) as i32,
                y_mm: mm(g.y_um) as i32,
            });
        }
        if !self.link.is_ready() {
            self.phase = if self.stopped {
                Phase::Stopped
            } else {
                Phase::Connecting
            };
            return;
        }
        let sip = self.link.robot().last_sip;
        if sip != self.last_sip
            && let Some(t) = sip
        {
            self.last_sip = sip;
            self.tick(t);
            return;
        }
        // No new SIP: is the last one stale?
        if let Some(t) = self.last_sip
            && now.saturating_since(t) > self.cfg.sip_max_age
        {
            self.enter_fault(now, Fault::StaleSip);
        }
    }

    /// Take the model the link learned from SYNC2 (the fallback is only for before it):
    /// the avoider's and navigator's geometry and the speed limits come from the robot
    /// actually connected (as the link's plausibility check does).
    fn adopt_model(&mut self) {
        let model = self.link.robot().model;
        if model.subtype != self.model.subtype {
            self.rebuild_for(model);
        }
    }

    /// (Out of line: the new avoider and navigator are built in this frame, which the
    /// control tick then does not carry.)
    #[cold]
    #[inline(never)]
    fn rebuild_for(&mut self, model: &'static RobotModel) {
        info!("node: model {}", model.subtype);
        self.model = model;
        self.avoider = Self::avoider_for(&self.cfg, model, self.mission.as_ref());
        self.nav = Self::nav_for(self.cfg.id, model, &self.avoider);
        self.limiter.reset(Twist::zero());
    }

    /// Return the model the node drives with: the connected robot's, or the
    /// configuration's fallback before the first SIP.
    pub const fn model(&self) -> &'static RobotModel {
        self.model
    }

    /// One control tick, on the SIP that arrived at `now`.
    fn tick(&mut self, now: Instant) {
        self.stats.ticks = self.stats.ticks.wrapping_add(1);
        let dt = match self.last_tick {
            Some(t) => R::from_milli(now.saturating_since(t).as_millis().min(1000) as i32),
            None => R::from_milli(100),
        };
        self.last_tick = Some(now);
        self.adopt_model();
        let r = self.link.robot();
        // World pose: the origin composed with the odometry pose.
        let (ox, oy): (R, R) = (mm_to_m(r.pose.x_mm), mm_to_m(r.pose.y_mm));
        let th_odo = R::from_int(i32::from(r.pose.th_4096)) * R::PI / R::from_int(2048);
        let pose = Pose {
            x_m: self.origin.x_m + self.origin_cos * ox - self.origin_sin * oy,
            y_m: self.origin.y_m + self.origin_sin * ox + self.origin_cos * oy,
            th_rad: (self.origin.th_rad + th_odo).wrap_angle(),
        };
        let vel: R = R::from_milli(i32::from(r.vel_mm_s));
        let stalled = r.stall_bumpers.stalled();
        // (The pose is plausible: the link believes no move beyond the robot's limits.)
        if let Some(prev) = self.pose {
            self.driven_m = self.driven_m + (pose.x_m - prev.x_m).hypot(pose.y_m - prev.y_m);
        }
        self.pose = Some(pose);
        // Sonar: fresh readings as they are. A reading that has gone stale (a lost SIP)
        // is held for a while, brought nearer by the distance driven since, and dropped
        // once the robot has turned away from where it looked: unknown is never free
        // just because a packet was lost.
        let mut ranges: [Option<R>; 16] = [None; 16];
        let mut any_fresh = false;
        let fresh = self.link.take_sonar_updated();
        let mut updated = fresh;
        let r = self.link.robot();
        let turned = R::from_milli(260);
        // Fresh: arrived at most `sonar_max_age` ago; held: at most `sonar_hold` ago (a
        // slot that never had a reading is neither: `None` is below every `Some`).
        let fresh_from = Some(now.saturating_sub(self.cfg.sonar_max_age));
        let held_from = Some(now.saturating_sub(self.cfg.sonar_hold));
        let slots = r.sonar.iter().zip(ranges.iter_mut());
        for ((slot, out), seen) in slots.zip(self.sonar_seen.iter_mut()) {
            // A reading since the last tick (the latest, if more than one came).
            if updated & 1 != 0 {
                (seen.driven_m, seen.th_rad) = (self.driven_m, pose.th_rad);
                if slot.range_mm != seen.range_mm {
                    seen.range_mm = slot.range_mm;
                    seen.range_m = R::from_milli(i32::from(slot.range_mm.min(5000)));
                }
            }
            updated >>= 1;
            let range = seen.range_m;
            if slot.at >= fresh_from {
                *out = Some(range);
                any_fresh = true;
            } else if slot.at >= held_from
                && (pose.th_rad - seen.th_rad).wrap_angle().abs() <= turned
            {
                *out = Some((range - (self.driven_m - seen.driven_m)).max(R::ZERO));
            }
        }
        if self.stopped {
            self.phase = Phase::Stopped;
            return self.command(now, Twist::zero());
        }
        if stalled {
            return self.enter_fault(now, Fault::Stall);
        }
        if let Some(Fault::BadMission(_)) = self.fault {
            return self.enter_fault(now, self.fault.unwrap_or(Fault::StaleSip));
        }
        match self.cfg.mode {
            Mode::Hand => self.tick_hand(now, pose, dt),
            Mode::Goal => {
                if !any_fresh && self.goal.is_some() && !self.arrival.arrived() {
                    return self.enter_fault(now, Fault::StaleSonar);
                }
                self.tick_goal(now, pose, vel, ranges, fresh, dt);
            }
        }
    }

    fn tick_goal(
        &mut self,
        now: Instant,
        pose: Pose<R>,
        vel: R,
        ranges: [Option<R>; 16],
        fresh: u16,
        dt: R,
    ) {
        self.fault = None;
        let Some(g) = self.goal else {
            self.phase = Phase::Agreeing;
            return self.command(now, Twist::zero());
        };
        let goal: Point<R> = Point {
            x_m: mm_to_m(g.x_mm),
            y_m: mm_to_m(g.y_mm),
        };
        let dist = (goal.x_m - pose.x_m).hypot(goal.y_m - pose.y_m);
        if self.arrival.update(dist) {
            self.phase = Phase::Arrived;
            self.avoider.reset();
            self.nav.reset();
            self.limiter.reset(Twist::zero());
            return self.command(now, Twist::zero());
        }
        let input = AvoidInput {
            pose,
            goal,
            vel_m_s: vel,
            range_m: ranges,
            driven_m: self.driven_m,
        };
        let (target, avoiding, lim) = if self.cfg.controller == Controller::Nav {
            let out = self.nav_step(
                now,
                &NavInput {
                    pose,
                    goal,
                    range_m: ranges,
                    fresh,
                    vel_m_s: vel,
                    now_ms: now.as_millis() as u32,
                },
            );
            self.last_nav = Some(out);
            (out.cmd, out.avoiding, *self.nav.limits())
        } else {
            let out = self.avoider.step(&input);
            self.last_output = Some(out);
            (out.cmd, out.avoiding(), *self.avoider.limits())
        };
        self.last_input = Some(input);
        self.phase = if avoiding {
            Phase::Avoiding
        } else {
            Phase::Driving
        };
        let cmd = self.limiter.step(target, dt, &lim);
        // The governor (or speed cap) and a stop are never delayed by the ramp.
        let cmd = Twist {
            vel_m_s: cmd.vel_m_s.min(target.vel_m_s.max(R::ZERO)),
            ..cmd
        };
        self.command(now, cmd);
    }

    fn tick_hand(&mut self, now: Instant, pose: Pose<R>, dt: R) {
        let Some(m) = self.mission else {
            self.phase = Phase::Agreeing;
            return self.command(now, Twist::zero());
        };
        let Some(me) = m.slot_of(self.cfg.id) else {
            return;
        };
        let Ok(graph) = Graph::of_mission(&m) else {
            return;
        };
        let l = self.hand_m();
        let h = hand_point(&pose, l);
        // The consensus runs on a hand *reference* ĥ, a true single integrator (ḣ = u
        // exactly, so the fleet's weighted mean is kept and the hands end where eq. 1
        // says); the real hand tracks it through eq. 5 within the robot's limits.
        // Neighbours broadcast their references.
        let href = *self.hand_ref.get_or_insert(h);
        let k = R::from_milli(i32::from(self.cfg.k_hand_milli));
        let (mut ux, mut uy) = (R::ZERO, R::ZERO);
        let off = |j: usize| -> (R, R) {
            let o = m.offsets_mm.get(j).copied().unwrap_or_default();
            (mm_to_m(o.x_mm), mm_to_m(o.y_mm))
        };
        let (dix, diy) = off(me);
        for j in 0..graph.len() {
            let a = graph.weight_milli(me, j);
            if a == 0 {
                continue;
            }
            let fresh = self
                .neighbours
                .get(j)
                .copied()
                .flatten()
                .filter(|(_, t)| now.saturating_since(*t) <= self.cfg.neighbour_max_age);
            let Some((s, _)) = fresh else {
                return self.enter_fault(now, Fault::StaleNeighbour);
            };
            let (djx, djy) = off(j);
            let a: R = R::from_milli(i32::from(a));
            ux = ux - a * (href.x_m - mm_to_m(s.hand_mm.x_mm) - (dix - djx));
            uy = uy - a * (href.y_m - mm_to_m(s.hand_mm.y_mm) - (diy - djy));
        }
        self.fault = None;
        let u = Point {
            x_m: k * ux,
            y_m: k * uy,
        };
        let href = Point {
            x_m: href.x_m + u.x_m * dt,
            y_m: href.y_m + u.y_m * dt,
        };
        self.hand_ref = Some(href);
        // Track: feed-forward u plus a P term on the tracking error.
        let (ex, ey) = (href.x_m - h.x_m, href.y_m - h.y_m);
        let err = ex.hypot(ey);
        let settled = u.x_m.hypot(u.y_m) < R::from_milli(5);
        if self.arrival.update(err) && settled {
            self.phase = Phase::Arrived;
            return self.command(now, Twist::zero());
        }
        self.phase = Phase::Driving;
        let track = Point {
            x_m: u.x_m + ex,
            y_m: u.y_m + ey,
        };
        let t = saturate_hand(
            hand_input_transform(pose.th_rad, track, l),
            self.avoider.limits(),
        );
        self.command(now, t);
    }
}

#[cfg(test)]
mod test {
    use super::*;
    use crate::math::Fx;
    use protocol::{HEADER_LEN, MAX_FRAME_LEN};

    fn node(id: u8, x_mm: i32, controller: Controller) -> Node<Fx> {
        let start = WorldPose {
            x_mm,
            y_mm: 0,
            th_mrad: 0,
        };
        let mut cfg = NodeConfig::new(id, start, Key([9; 32]));
        cfg.goal = Some(PointMm { x_mm: 0, y_mm: 0 });
        cfg.controller = controller;
        Node::new(cfg)
    }

    /// How many frames a node sends in the `ms` from `from_ms`, polled every 10 ms.
    fn sends(n: &mut Node<Fx>, from_ms: u64, ms: u64) -> usize {
        let mut buf = [0u8; MAX_FRAME_LEN];
        (from_ms..from_ms + ms)
            .step_by(10)
            .filter(|&t| {
                n.poll_radio(Instant::from_millis(t), &mut buf)
                    .is_ok_and(|f| f.is_some())
            })
            .count()
    }

    /// Every fault says what happened, in words, and a bad mission says why.
    #[test]
    fn faults_display_what_happened() {
        let all = [
            Fault::StaleSip,
            Fault::StaleSonar,
            Fault::Stall,
            Fault::StaleNeighbour,
            Fault::BadMission(ConsensusError::NoSpanningTree),
            Fault::BadMission(ConsensusError::StepTooLarge),
            Fault::BadMission(ConsensusError::BadGraph),
        ];
        let texts: std::vec::Vec<std::string::String> =
            all.iter().map(std::string::ToString::to_string).collect();
        for (i, t) in texts.iter().enumerate() {
            assert!(!t.is_empty() && !texts[..i].contains(t), "{t:?}");
        }
        assert_eq!(
            texts[4],
            "bad mission: no robot reaches all the others in the graph"
        );
    }

    /// A radio buffer too small for a frame is an error, counted, and takes nothing from
    /// the queue: the state it would have carried goes out with the next good buffer.
    #[test]
    fn a_small_radio_buffer_is_an_error_and_loses_nothing() {
        let mut n = node(1, 1000, Controller::Paper);
        let t0 = Instant::from_millis(0);
        let mut small = [0u8; MAX_FRAME_LEN - 1];
        assert_eq!(
            n.poll_radio(t0, &mut small),
            Err(protocol::Error::BufferTooSmall)
        );
        assert_eq!((n.stats().seal_errors, n.stats().frames_out), (1, 0));
        let mut buf = [0u8; MAX_FRAME_LEN];
        let len = n.poll_radio(t0, &mut buf).ok().flatten();
        assert!(len.is_some(), "the state is still due");
        assert_eq!(n.stats().frames_out, 1);
    }

    /// Refused frames are counted by cause: damaged bytes, a forged tag (replays: in
    /// `tests/tests/reboot.rs`, between mission peers).
    #[test]
    fn refused_frames_are_counted_by_cause() {
        let t0 = Instant::from_millis(0);
        let mut buf = [0u8; MAX_FRAME_LEN];
        let mut other = node(2, 1500, Controller::Nav);
        let len = other.poll_radio(t0, &mut buf).ok().flatten().unwrap_or(0);
        let good = buf;
        let mut me = node(1, 0, Controller::Nav);
        let mut damaged = good;
        damaged[HEADER_LEN] ^= 0x40;
        me.handle_radio(t0, &damaged[..len]);
        let mut forger = node(2, 1500, Controller::Nav);
        forger.cfg.key = Key([7; 32]);
        let mut forger = Node::<Fx>::new(forger.cfg);
        let flen = forger.poll_radio(t0, &mut buf).ok().flatten().unwrap_or(0);
        me.handle_radio(t0, &buf[..flen]);
        me.handle_radio(t0, &good[..len]);
        // A second copy is not newer than the first: `nav` drops it unchecked.
        me.handle_radio(t0, &good[..len]);
        let by = me.stats().refused_by_cause;
        assert_eq!(by[protocol::Error::BadIntegrity.index()], 1, "{by:?}");
        assert_eq!(by[protocol::Error::BadTag.index()], 1, "{by:?}");
        assert_eq!(me.stats().frames_refused, 2);
        assert_eq!((me.stats().frames_in, me.stats().frames_ignored), (1, 1));
    }

    /// `nav` hears robots outside any mission when they are near, only their newer
    /// states, and then sends its own state at the state rate; `paper` ignores them.
    #[test]
    fn nav_hears_near_robots_and_speaks_up() {
        let mut buf = [0u8; MAX_FRAME_LEN];
        let t0 = Instant::from_millis(0);
        let mut other = node(2, 1500, Controller::Nav);
        let len = other.poll_radio(t0, &mut buf).ok().flatten().unwrap_or(0);
        let frame = &buf[..len];

        let mut me = node(1, 0, Controller::Nav);
        assert_eq!(sends(&mut me, 0, 1000), 1, "telemetry rate alone");
        me.handle_radio(Instant::from_millis(1000), frame);
        assert_eq!((me.stats().frames_in, me.stats().frames_ignored), (1, 0));
        // The same frame again is not newer.
        me.handle_radio(Instant::from_millis(1010), frame);
        assert_eq!(me.stats().frames_ignored, 1);
        // Near: a state every 200 ms from then on.
        assert_eq!(sends(&mut me, 1000, 1000), 5);

        let mut far = node(1, -4000, Controller::Nav);
        far.handle_radio(t0, frame);
        assert_eq!((far.stats().frames_in, far.stats().frames_ignored), (0, 1));
        let mut paper = node(1, 0, Controller::Paper);
        paper.handle_radio(t0, frame);
        assert_eq!(
            (paper.stats().frames_in, paper.stats().frames_ignored),
            (0, 1)
        );
        // A forged frame from a near robot is refused, not heard.
        let mut forged = [0u8; MAX_FRAME_LEN];
        forged[..len].copy_from_slice(frame);
        forged[len - 3] ^= 1;
        let crc = protocol::frame::crc16(&forged[..len - 2]).to_le_bytes();
        forged[len - 2..len].copy_from_slice(&crc);
        let mut fresh = node(1, 0, Controller::Nav);
        fresh.handle_radio(t0, &forged[..len]);
        assert_eq!(fresh.stats().frames_refused, 1);
        assert_eq!(
            sends(&mut fresh, 0, 2000),
            2,
            "a forgery does not speed it up"
        );
    }
}
