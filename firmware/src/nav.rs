//! The `nav` controller: an obstacle memory, a polar search over free corridors, a
//! deterministic keep-right rule and boundary following for traps. It is meant to become
//! the default; the paper's fuzzy table ([`crate::avoid`]) stays selectable as `paper`.
//!
//! **Memory.** Each new sonar echo (within [`NavConfig::look_m`]) becomes a point in the
//! world frame of the robot's own odometry: on the robot's own axis for the two central
//! discs, whose cones span it (a 30° cone cannot say where in it the echo came from;
//! on the ±10° beam axes, a robot straight ahead at 3 m would read as half a metre to
//! the side), on the beam's axis for the others, in a fixed table of [`MEMORY_LEN`] points;
//! an echo within 8 cm of a kept point refreshes it instead. A point is forgotten after
//! [`NavConfig::memory_ms`], or as soon as a new reading of a disc looks through it (the
//! beam came back from farther away: whatever was there has moved; within a metre only
//! the middle half of the cone counts, and within a quarter metre of the disc, where its
//! few rays pass either side of a door jamb's end, none does, unless the point is a
//! robot's), unless the beam meets the point's surface (the line to its nearest point
//! within 0.4 m) within 30°:
//! sonar glances off such a surface, so a miss there says nothing, and a wall beside the
//! robot would be erased just before it reaches the wall's end. So what is beside or
//! behind the robot stays known after it leaves every cone, and a robot that has driven
//! away stops being an obstacle once a beam sees past where it was.
//!
//! **Robots heard.** The robots heard on the radio ([`Neighbour`], from
//! [`crate::traffic`]) are discs of 0.3 m where each is and where it will be in 0.5 and
//! 1 s, for the search below: a robot beside or behind, or one sonar misses, is still
//! there. A memory point within 0.5 m of one may be that robot, and any beam that looks
//! through it clears it. An echo of a central disc that a robot heard in its cone
//! explains (the robot's near side within 0.2 m of the range) is not remembered at all:
//! put on our own axis it would stand where that robot is not (one passing on the left
//! would block the way ahead). With the radio silent the navigator runs on sonar alone.
//!
//! **Right of way.** Two robots that meet head on (the only robot heard within
//! [`NavConfig::give_way_m`], ahead within 60° and facing us within 60°) where the way
//! past is a detour (the heading chosen more than 60° off the goal): the lower id gives
//! way, backing off along its heading until the other has gone by; the higher holds,
//! facing its goal, until its way opens. So a doorway that holds one robot at a time empties
//! instead of turning both robots along its wall. In a crowd keep-right does the work.
//!
//! **Search.** For each of [`DIRECTIONS`] headings from −90° to +90° around the robot's
//! own, the free length is how far the body (its half-width and front reach plus
//! [`NavConfig::margin_m`]) could drive straight before a memory point enters it. Each
//! heading costs its turn away from the goal's bearing, plus [`NavConfig::shortfall_rad`]
//! in proportion to how far its free length falls short of the goal or of
//! [`NavConfig::open_m`] (graded, as a corridor's walls put echoes ahead that a yes/no
//! test flickers on); headings with less than [`NavConfig::admit_m`] are not considered.
//! The robot steers for the cheapest; the held heading costs a little less, so it does
//! not dither. With none it turns in place toward the freer side (held until one opens).
//! The speed is capped so the robot can always stop within the free length straight
//! ahead (latency, braking and a closing factor), and falls to zero for headings more
//! than 60° off: it then turns in place.
//! With two neighbouring discs looking ahead (within 60° of straight ahead or of the
//! heading) and no reading from either (their SIPs lost on a bad line; one missing
//! reading is ordinary sonar), the speed is capped at a creep, 0.1 m/s: what they would
//! see the memory may never have seen.
//!
//! **Keep right.** Headings left of the goal cost [`NavConfig::keep_right_rad`] more,
//! so two robots meeting head on pass each other on the left, with no randomness and
//! no radio. In a crowd the goal's bearing itself leans right, by up to
//! [`NavConfig::crowd_bias_rad`], as near as an obstacle closing in comes: an echo
//! whose range fell faster than the robot's own motion along the beam explains (by
//! [`NavConfig::closing_m_s`]), or a point beside the robot within a metre (a ring of
//! robots that tightens closes too slowly for the first test). An exactly symmetric
//! crowd then turns into a roundabout instead of a knot; a wall ahead, which does not
//! close in, does not lean the robot off a doorway's line.
//!
//! **Boxed in.** With nothing open ahead for [`NavConfig::back_after_ms`] the robot
//! backs away at [`NavConfig::back_vel_m_s`] for [`NavConfig::back_ms`] while the
//! straight line behind it is free, then looks again. A rectangular body (the P3-AT)
//! does not turn in place with anything inside the circle its corners sweep; it drives,
//! or backs away.

//! **Traps.** Without [`NavConfig::progress_m`] of progress toward the goal for
//! [`NavConfig::stuck_ms`], the robot follows the boundary with the obstacle on its left
//! (the same hand the keep-right rule uses): it steers for the leftmost open heading.
//! It leaves once it is [`NavConfig::progress_m`] nearer the goal than where it began
//! following and the goal's heading is open or behind it (Bug2's leave rule,
//! tangent-bug's test; going round a small obstacle with it on the left, the point
//! nearest the goal is passed with the goal behind on the right), once it is
//! [`NavConfig::astray_m`] farther from the goal than where it began (a cul-de-sac's
//! way out climbs its depth; a boundary that leads farther is a room's or a crowd's,
//! which leads round the room), or after [`NavConfig::follow_ms`]; then it starts
//! afresh, and the progress clock with it.
//!
//! Everything is [`Real`] arithmetic: the same code runs in f32 and Q16.16 fixed point,
//! with one `atan2` and one `sin`/`cos` pair per tick and no division in the loops.

use heapless::Vec;

use crate::control::{Gains, Limits, Point, Pose, Twist};
use crate::math::Real;
use crate::model::RobotModel;

/// Points the obstacle memory holds.
pub const MEMORY_LEN: usize = 48;
/// Headings searched, −90° to +90° in 15° steps.
pub const DIRECTIONS: usize = 13;
/// The headings, mrad.
const DIRECTION_MRAD: [i32; DIRECTIONS] = [
    -1571, -1309, -1047, -785, -524, -262, 0, 262, 524, 785, 1047, 1309, 1571,
];
/// The index of straight ahead.
const AHEAD: usize = 6;
/// Memory points nearer each other than this, mm, are taken to lie on one surface.
const SURFACE_MM: i32 = 400;
/// A robot heard on the radio is taken as a disc this big, mm: the largest Pioneer's
/// half-length, and the disagreement of two robots' odometry frames.
const NEIGHBOUR_R_MM: i32 = 300;
/// A memory point this near a robot heard on the radio, mm, may be that robot: a beam
/// that looks through it clears it even at a grazing angle (robots move).
const ROBOT_POINT_MM: i32 = 500;
/// Within this range, mm, a beam clears a memory point only through the middle of its
/// cone ([`CORE_CONE_MILLI`]), unless the point is near a robot heard on the radio. Up
/// close an echo put on a beam's axis can be off to the side by more than the margin the
/// robot keeps (15° of a 30° cone at 0.6 m is 16 cm), and a miss at the cone's edge (a
/// jamb's end glancing the beam away) says little: clearing such a point lets the robot
/// cut the corner it came from.
const CLEAR_NEAR_MM: i32 = 1000;
/// A memory point nearer a disc than this along its beam, mm, is not cleared by the
/// beam looking through (unless it may be a robot's).
const KEEP_NEAR_MM: i32 = 250;
/// tan 7.5°, × 1000: the middle half of a 30° beam, for [`CLEAR_NEAR_MM`].
const CORE_CONE_MILLI: i32 = 132;
/// The most speed, mm/s, while two neighbouring discs looking ahead have no reading.
const BLIND_MM_S: i32 = 100;
/// An echo this near, mm, the range of a robot heard in its cone is that robot's.
const EXPLAIN_MM: i32 = 200;
/// The most robots heard the navigator considers (the nearest).
pub const NEIGHBOURS: usize = crate::traffic::TRAFFIC_LEN;

/// Tuning. Distances m, times ms or s, speeds m/s.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NavConfig<R> {
    /// Clearance kept around the body from any obstacle point.
    pub margin_m: R,
    /// Echoes and memory points farther than this are not used.
    pub look_m: R,
    /// A heading is open when its free length reaches the goal or this; a shorter free
    /// length costs [`Self::shortfall_rad`] in proportion.
    pub open_m: R,
    /// The cost of a heading with no free length at all, rad.
    pub shortfall_rad: R,
    /// A heading is considered only with at least this free length (or the goal's).
    pub admit_m: R,
    /// A memory point is forgotten this long after it was last seen, ms.
    pub memory_ms: u32,
    /// Extra cost of headings left of the goal (the keep-right rule), rad.
    pub keep_right_rad: R,
    /// Sensing plus command latency, for the speed cap.
    pub latency_s: R,
    /// Braking deceleration assumed for the speed cap.
    pub brake_m_s2: R,
    /// The speed cap's stopping distance is multiplied by this (obstacles may close in).
    pub closing_factor: R,
    /// Progress toward the goal that counts, and that ends boundary following.
    pub progress_m: R,
    /// No progress for this long: follow the boundary, ms.
    pub stuck_ms: u32,
    /// Follow the boundary at most this long, ms.
    pub follow_ms: u32,
    /// The most the goal's bearing leans right with an obstacle closing in ahead, rad
    /// (a symmetric crowd then turns into a roundabout instead of a knot).
    pub crowd_bias_rad: R,
    /// An obstacle closing in counts within this range ...
    pub crowd_ahead_m: R,
    /// ... when its echo comes nearer faster than the robot's own motion explains, by at
    /// least this, m/s.
    pub closing_m_s: R,
    /// Nothing open this long: back away, ms.
    pub back_after_ms: u32,
    /// Backing speed, m/s, and for how long at a time, ms.
    pub back_vel_m_s: R,
    /// (See [`Self::back_vel_m_s`].)
    pub back_ms: u32,
    /// This robot's id: of two robots heard on the radio that meet head on, the lower id
    /// gives way (see the module documentation).
    pub id: u8,
    /// Meeting head on: the only robot heard within this, m, ahead within 60° and facing
    /// us within 60°.
    pub give_way_m: R,
    /// Following a boundary that leads this much farther from the goal than where it
    /// began, m: give up (the progress clock starts afresh).
    pub astray_m: R,
}

impl<R: Real> NavConfig<R> {
    /// The defaults.
    pub fn standard() -> Self {
        NavConfig {
            margin_m: R::from_milli(100),
            look_m: R::from_milli(3000),
            open_m: R::from_milli(2500),
            shortfall_rad: R::from_milli(1200),
            admit_m: R::from_milli(400),
            memory_ms: 6000,
            keep_right_rad: R::from_milli(300),
            latency_s: R::from_milli(350),
            brake_m_s2: R::from_milli(500),
            closing_factor: R::from_int(2),
            progress_m: R::from_milli(200),
            stuck_ms: 12_000,
            follow_ms: 60_000,
            crowd_bias_rad: R::from_milli(500),
            crowd_ahead_m: R::from_milli(2000),
            closing_m_s: R::from_milli(150),
            back_after_ms: 3000,
            back_vel_m_s: R::from_milli(100),
            back_ms: 1500,
            id: 0,
            give_way_m: R::from_milli(2500),
            astray_m: R::from_milli(1500),
        }
    }
}

/// What the navigator sees in one tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NavInput<R> {
    /// Pose in the world frame (odometry composed with the start pose).
    pub pose: Pose<R>,
    /// Goal.
    pub goal: Point<R>,
    /// Sonar ranges from the transducer face, m (`None`: no reading).
    pub range_m: [Option<R>; 16],
    /// The discs whose reading is new this tick (bit `n`: disc `n`).
    pub fresh: u16,
    /// The robot's forward speed, m/s (measured).
    pub vel_m_s: R,
    /// The time, ms (wrapping).
    pub now_ms: u32,
}

/// A robot heard on the radio, as the navigator uses it: world frame, now.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Neighbour<R> {
    /// Its id.
    pub id: u8,
    /// It has arrived (it holds where it is, and has no way to claim).
    pub arrived: bool,
    /// Its centre, m (extrapolated to now).
    pub x_m: R,
    /// (See [`Self::x_m`].)
    pub y_m: R,
    /// Its velocity, m/s.
    pub vx_m_s: R,
    /// (See [`Self::vx_m_s`].)
    pub vy_m_s: R,
    /// Its heading's cosine and sine.
    pub cos_th: R,
    /// (See [`Self::cos_th`].)
    pub sin_th: R,
}

/// What the navigator decided.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NavOutput<R> {
    /// The command, within the limits.
    pub cmd: Twist<R>,
    /// The heading steered for, relative to the robot's, rad.
    pub heading_rad: R,
    /// The goal's bearing relative to the robot's heading, rad.
    pub goal_bearing_rad: R,
    /// Free length straight ahead, m.
    pub free_ahead_m: R,
    /// Steering away from the goal's bearing, turning in place, or following a boundary.
    pub avoiding: bool,
    /// Following a boundary.
    pub following: bool,
    /// Points in the memory.
    pub memory_points: u8,
}

#[derive(Debug, Clone, Copy)]
struct MemPoint<R> {
    x_m: R,
    y_m: R,
    seen_ms: u32,
    live: bool,
}

#[derive(Debug, Clone, Copy)]
struct Disc<R> {
    x: R,
    y: R,
    /// The beam's axis.
    cos: R,
    sin: R,
    /// Where an echo is put: on the robot's axis for a cone that spans it, else on the
    /// beam's axis.
    put_cos: R,
    put_sin: R,
}

/// A disc's last new reading.
#[derive(Debug, Clone, Copy)]
struct Echo<R> {
    range_m: R,
    at_ms: u32,
    /// From an obstacle closing in.
    closing: bool,
}

/// Boundary following, while on.
#[derive(Debug, Clone, Copy)]
struct Follow<R> {
    since_ms: u32,
    start_dist_m: R,
}

/// The controller for one robot. See the module documentation.
#[derive(Debug, Clone)]
pub struct Navigator<R> {
    cfg: NavConfig<R>,
    gains: Gains<R>,
    lim: Limits<R>,
    discs: [Disc<R>; 16],
    dirs: [(R, R); DIRECTIONS],
    /// The body's half-width, front and rear reach, margin included.
    half_width_m: R,
    front_m: R,
    rear_m: R,
    /// A rectangular body's corners sweep this circle when it turns in place (its
    /// half-diagonal and a margin); 0 for a disc, which sweeps nothing new.
    turn_reach_m: R,
    memory: [MemPoint<R>; MEMORY_LEN],
    /// The heading held (index).
    held: Option<usize>,
    /// Turning in place with nothing open: to the left if true.
    spin_left: Option<bool>,
    best_dist_m: Option<R>,
    best_at_ms: u32,
    follow: Option<Follow<R>>,
    /// Each disc's last new reading.
    last_echo: [Option<Echo<R>>; 16],
    /// Since when nothing has been open ahead.
    blocked_since_ms: Option<u32>,
    /// Backing away until then.
    back_until_ms: Option<u32>,
    /// Giving way to this robot.
    yielding_to: Option<u8>,
}

/// Milliseconds from `a` to `b` (wrapping).
fn since(b: u32, a: u32) -> u32 {
    b.wrapping_sub(a)
}

/// Whether a point (robot frame) is within [`ROBOT_POINT_MM`] of a robot heard: it may be
/// an echo from that robot.
fn near_robot<R: Real>(n: &Neighbour<R>, px: R, py: R) -> bool {
    let r = R::from_milli(ROBOT_POINT_MM);
    let (ux, uy) = ((n.x_m - px).abs(), (n.y_m - py).abs());
    ux < r && uy < r && R::dot(ux, ux, uy, uy) < r * r
}

/// Whether an echo at `r` m on disc `d` is explained by a robot heard (robot frame): the
/// robot is in the beam's cone and its near side at about that range.
fn explains<R: Real>(n: &Neighbour<R>, d: &Disc<R>, r: R, cone: R) -> bool {
    let (qx, qy) = (n.x_m - d.x, n.y_m - d.y);
    let along = R::dot(qx, d.cos, qy, d.sin);
    let radius = R::from_milli(NEIGHBOUR_R_MM);
    if along <= R::ZERO {
        return false;
    }
    let lat = R::cross(qy, d.cos, qx, d.sin).abs();
    let tol = R::from_milli(EXPLAIN_MM);
    lat < along * cone + radius && r > along - radius - tol && r < along + tol
}

/// The body's reach, margin included, for [`Room::obstruct`].
struct Body<R> {
    half_width_m: R,
    front_m: R,
    rear_m: R,
    turn_reach_m: R,
}

/// What the obstacles leave: the free length along each heading and straight back, and
/// whether anything is within the corners' circle.
struct Room<'a, R> {
    free: &'a mut [R; DIRECTIONS],
    free_back: &'a mut R,
    turn_blocked: &'a mut bool,
}

impl<R: Real> Room<'_, R> {
    /// Shorten the free lengths by an obstacle at `(px, py)` in the robot frame: a point,
    /// or a disc of radius `r`.
    fn obstruct(&mut self, body: &Body<R>, dirs: &[(R, R); DIRECTIONS], px: R, py: R, r: R) {
        let reach = body.turn_reach_m + r;
        if body.turn_reach_m > R::ZERO
            && px.abs() < reach
            && py.abs() < reach
            && px * px + py * py < reach * reach
        {
            *self.turn_blocked = true;
        }
        let (hw, front) = (body.half_width_m + r, body.front_m + r);
        if px < R::ZERO && py.abs() < hw {
            *self.free_back = self.free_back.min((-px - body.rear_m - r).max(R::ZERO));
        }
        // A point more than a half-width behind the robot is farther than that from
        // every heading within ±90°: their rays have x ≥ 0, but for ±1571 mrad, whose
        // cosine is −0.0002, over the few metres looked at (hence the millimetre).
        if px < -(hw + R::from_milli(1)) {
            return;
        }
        // (Every product here is of a point within the look box and a unit vector:
        // in range, so `dot` and `cross` give what `*`, `+` and `-` would.)
        for (f, &(dc, ds)) in self.free.iter_mut().zip(dirs) {
            let hit = R::dot(px, dc, py, ds) - front;
            // Only a point nearer than the free length so far can shorten it.
            if hit >= *f || hit + front <= R::ZERO {
                continue;
            }
            if R::cross(py, dc, px, ds).abs() < hw {
                *f = hit.max(R::ZERO);
            }
        }
    }
}

/// Whether a beam along `(qx, qy)` (from its disc to memory point `a`) meets the surface
/// the point lies on at a grazing angle, within 30° of it: sonar misses such a surface
/// (its echo glances off), so looking through there says nothing. The surface is the
/// line to the nearest other point within [`SURFACE_MM`]; a point alone (a robot, or a
/// post) has none and is never grazed.
fn grazing<R: Real>(pts: &[(R, R, usize)], a: usize, qx: R, qy: R) -> bool {
    let Some(&(px, py, _)) = pts.get(a) else {
        return false;
    };
    let reach = R::from_milli(SURFACE_MM);
    let mut nearest: Option<(R, R, R)> = None;
    for (b, &(x, y, slot)) in pts.iter().enumerate() {
        if b == a || slot >= MEMORY_LEN {
            continue;
        }
        let (ux, uy) = (x - px, y - py);
        if ux.abs() >= reach || uy.abs() >= reach {
            continue;
        }
        let d2 = R::dot(ux, ux, uy, uy);
        if d2 < reach * reach && nearest.is_none_or(|(_, _, n)| d2 < n) {
            nearest = Some((ux, uy, d2));
        }
    }
    let Some((ux, uy, u2)) = nearest else {
        return false;
    };
    // sin² of the angle between beam and surface below sin² 30° = 1/4. (The beam is at
    // most the look range long and the surface step under `SURFACE_MM`: in range.)
    let c = R::cross(qx, uy, qy, ux);
    let q2 = R::dot(qx, qx, qy, qy);
    c * c * R::from_int(4) < q2 * u2
}

impl<R: Real> Navigator<R> {
    /// Make the controller for a model.
    pub fn new(model: &RobotModel, cfg: NavConfig<R>, gains: Gains<R>, lim: Limits<R>) -> Self {
        let discs = core::array::from_fn(|i| {
            let s = model.sonar[i];
            let deg = i32::from(s.heading_deg);
            // The two central discs (±10°) cover the robot's axis: their echoes go on it.
            // The others' go on their own axes (at their inner edges, a corridor's walls
            // would stand in the robot's way a metre ahead).
            let put_deg = if deg.abs() <= 15 { 0 } else { deg };
            let rad = |d: i32| R::from_int(d) * R::PI / R::from_int(180);
            Disc {
                x: R::from_milli(i32::from(s.x_mm)),
                y: R::from_milli(i32::from(s.y_mm)),
                cos: rad(deg).cos(),
                sin: rad(deg).sin(),
                put_cos: rad(put_deg).cos(),
                put_sin: rad(put_deg).sin(),
            }
        });
        let dirs = DIRECTION_MRAD.map(|a| {
            let a = R::from_milli(a);
            (a.cos(), a.sin())
        });
        let turn_reach_m = if model.footprint_radius_mm == 0 {
            R::from_milli(i32::from(model.footprint_half_width_mm))
                .hypot(R::from_milli(i32::from(model.footprint_half_length_mm)))
                + R::from_milli(30)
        } else {
            R::ZERO
        };
        let (hw, front) = if model.footprint_radius_mm == 0 {
            (
                model.footprint_half_width_mm,
                model.footprint_half_length_mm,
            )
        } else {
            (model.footprint_radius_mm, model.footprint_radius_mm)
        };
        Navigator {
            cfg,
            gains,
            lim,
            discs,
            dirs,
            half_width_m: R::from_milli(i32::from(hw)) + cfg.margin_m,
            front_m: R::from_milli(i32::from(front)) + cfg.margin_m,
            rear_m: R::from_milli(i32::from(front)) + cfg.margin_m,
            turn_reach_m,
            memory: [MemPoint {
                x_m: R::ZERO,
                y_m: R::ZERO,
                seen_ms: 0,
                live: false,
            }; MEMORY_LEN],
            held: None,
            spin_left: None,
            best_dist_m: None,
            best_at_ms: 0,
            follow: None,
            last_echo: [None; 16],
            blocked_since_ms: None,
            back_until_ms: None,
            yielding_to: None,
        }
    }

    /// Return the limits.
    pub fn limits(&self) -> &Limits<R> {
        &self.lim
    }

    /// Return the configuration.
    pub fn config(&self) -> &NavConfig<R> {
        &self.cfg
    }

    /// Forget the drive's state (a new goal, or arrival); the memory stays.
    pub fn reset(&mut self) {
        self.held = None;
        self.spin_left = None;
        self.best_dist_m = None;
        self.follow = None;
        self.blocked_since_ms = None;
        self.back_until_ms = None;
        self.yielding_to = None;
    }

    /// The highest speed from which the robot stops within `free_m` (latency, braking
    /// and the closing factor included).
    pub fn speed_cap_m_s(&self, free_m: R) -> R {
        let d = free_m / self.cfg.closing_factor;
        if d <= R::ZERO {
            return R::ZERO;
        }
        let (b, t) = (self.cfg.brake_m_s2, self.cfg.latency_s);
        (b * ((t * t + (d + d) / b).sqrt() - t)).max(R::ZERO)
    }

    /// Run one tick, with the robots heard on the radio (none: sonar alone).
    pub fn step(&mut self, input: &NavInput<R>, neighbours: &[Neighbour<R>]) -> NavOutput<R> {
        let pose = input.pose;
        let now = input.now_ms;
        let (c, s) = (pose.th_rad.cos(), pose.th_rad.sin());
        let look = self.cfg.look_m;
        // The robots heard, in the robot frame, within the look box.
        let mut near: Vec<Neighbour<R>, NEIGHBOURS> = Vec::new();
        for n in neighbours {
            let (dx, dy) = (n.x_m - pose.x_m, n.y_m - pose.y_m);
            if dx.abs() > look || dy.abs() > look {
                continue;
            }
            let _ = near.push(Neighbour {
                id: n.id,
                arrived: n.arrived,
                x_m: R::dot(c, dx, s, dy),
                y_m: R::cross(c, dy, s, dx),
                vx_m_s: R::dot(c, n.vx_m_s, s, n.vy_m_s),
                vy_m_s: R::cross(c, n.vy_m_s, s, n.vx_m_s),
                cos_th: R::dot(c, n.cos_th, s, n.sin_th),
                sin_th: R::cross(c, n.sin_th, s, n.cos_th),
            });
        }
        // The memory in the robot frame: (x, y, slot); slot = MEMORY_LEN once forgotten.
        let mut pts: Vec<(R, R, usize), MEMORY_LEN> = Vec::new();
        for (k, m) in self.memory.iter_mut().enumerate() {
            if !m.live {
                continue;
            }
            if since(now, m.seen_ms) > self.cfg.memory_ms {
                m.live = false;
                continue;
            }
            let (dx, dy) = (m.x_m - pose.x_m, m.y_m - pose.y_m);
            if dx.abs() > look || dy.abs() > look {
                continue;
            }
            // (The memory has no more points than this holds.)
            let _ = pts.push((R::dot(c, dx, s, dy), R::cross(c, dy, s, dx), k));
        }
        // New readings: forget what a beam sees through, remember what it echoes from.
        // A beam echoes from the nearest surface in its cone: nothing is nearer anywhere
        // in it (less a margin for noise).
        let clear_short = R::from_milli(100);
        let cone = R::from_milli(268); // tan 15°: the 30° beam
        let core_cone = R::from_milli(CORE_CONE_MILLI);
        let clear_near = R::from_milli(CLEAR_NEAR_MM);
        let keep_near = R::from_milli(KEEP_NEAR_MM);
        let same = R::from_milli(80);
        for i in 0..16 {
            if input.fresh & (1 << i) == 0 {
                continue;
            }
            let (Some(r), Some(d)) = (input.range_m[i], self.discs.get(i).copied()) else {
                continue;
            };
            // Closing in: the range fell by more than the robot's own motion along the
            // beam explains (a standing obstacle's falls by at most v cos θ dt). A fall
            // faster than 1.5 m/s is another object entering the cone, not motion.
            let closing = match self.last_echo.get(i).copied().flatten() {
                Some(e) if since(now, e.at_ms) <= 1000 && r < look && e.range_m < look => {
                    let dt = R::from_milli(since(now, e.at_ms) as i32);
                    let excess = (r - e.range_m) + input.vel_m_s * d.cos * dt;
                    excess < -(self.cfg.closing_m_s * dt) && excess > -(R::from_milli(1500) * dt)
                }
                _ => false,
            };
            if let Some(e) = self.last_echo.get_mut(i) {
                *e = Some(Echo {
                    range_m: r,
                    at_ms: now,
                    closing,
                });
            }
            let through = r.min(look) - clear_short;
            for a in 0..pts.len() {
                let Some(&(px, py, slot)) = pts.get(a) else {
                    continue;
                };
                if slot >= MEMORY_LEN {
                    continue;
                }
                let (qx, qy) = (px - d.x, py - d.y);
                let along = R::dot(qx, d.cos, qy, d.sin);
                if along <= R::ZERO || along >= through {
                    continue;
                }
                let lat = R::cross(qy, d.cos, qx, d.sin).abs();
                if lat >= along * cone {
                    continue;
                }
                let robot = near.iter().any(|n| near_robot(n, px, py));
                // Up close only the cone's middle clears, and against the transducer
                // nothing does: its few rays pass either side of a door jamb's end a
                // decimetre away.
                let near_miss =
                    along <= keep_near || (along <= clear_near && lat >= along * core_cone);
                if !robot && near_miss {
                    continue;
                }
                if !robot && grazing(&pts, a, qx, qy) {
                    continue;
                }
                if let Some(m) = self.memory.get_mut(slot) {
                    m.live = false;
                }
                if let Some(p) = pts.get_mut(a) {
                    p.2 = MEMORY_LEN;
                }
            }
            // A central disc's echo explained by a robot heard is that robot's: its disc
            // already stands for it, where it is, while put on our axis the echo of a
            // robot passing on the left would stand in our way (a corridor that holds two
            // robots side by side would hold one). The side discs' echoes stay: they see
            // a rectangular body's corners, which a neighbour's disc does not hold.
            let central = d.put_sin == R::ZERO;
            if r >= look || (central && near.iter().any(|n| explains(n, &d, r, cone))) {
                continue;
            }
            let (ex, ey) = (d.x + r * d.put_cos, d.y + r * d.put_sin);
            let (wx, wy) = (pose.x_m + c * ex - s * ey, pose.y_m + s * ex + c * ey);
            let slot = self.remember(wx, wy, now, same);
            if let Some(slot) = slot
                && !pts.iter().any(|p| p.2 == slot)
            {
                let _ = pts.push((ex, ey, slot));
            }
        }
        // The goal.
        let (gx, gy) = (input.goal.x_m - pose.x_m, input.goal.y_m - pose.y_m);
        let dist = gx.hypot(gy);
        let bearing = (gy.atan2(gx) - pose.th_rad).wrap_angle();
        // Free length along each heading, and straight back.
        let mut free = [look; DIRECTIONS];
        let mut free_back = look;
        let mut turn_blocked = false;
        let reach = self.turn_reach_m;
        // How near an obstacle closing in comes, on a disc facing forward, nearer than
        // the goal: 1 at the body, 0 at the crowd range.
        let crowd_reach = self.cfg.crowd_ahead_m.min(dist);
        let inv_crowd = R::ONE / self.cfg.crowd_ahead_m;
        let mut crowd = R::ZERO;
        for (echo, d) in self.last_echo.iter().zip(&self.discs) {
            if let Some(e) = echo
                && e.closing
                && since(now, e.at_ms) <= 1000
                && d.cos > R::ZERO
                && e.range_m < crowd_reach
            {
                crowd = crowd.max(R::ONE - e.range_m * inv_crowd);
            }
        }
        let body = Body {
            half_width_m: self.half_width_m,
            front_m: self.front_m,
            rear_m: self.rear_m,
            turn_reach_m: reach,
        };
        let mut room = Room {
            free: &mut free,
            free_back: &mut free_back,
            turn_blocked: &mut turn_blocked,
        };
        for p in &pts {
            if p.2 >= MEMORY_LEN {
                continue;
            }
            let (px, py) = (p.0, p.1);
            // Beside the robot and near (a neighbour closing in from the side, as in a
            // ring that tightens: too slow for the closing test).
            if px > -R::from_milli(200)
                && px < R::ONE
                && py.abs() > body.half_width_m
                && py.abs() < R::ONE
            {
                crowd = crowd.max(R::ONE - py.abs());
            }
            room.obstruct(&body, &self.dirs, px, py, R::ZERO);
        }
        // Robots heard on the radio: a disc where each is now and where it will be in
        // half a second and a second (it may be where no echo comes from).
        for n in &near {
            let mut t = R::ZERO;
            for _ in 0..3 {
                let (px, py) = (n.x_m + n.vx_m_s * t, n.y_m + n.vy_m_s * t);
                room.obstruct(&body, &self.dirs, px, py, R::from_milli(NEIGHBOUR_R_MM));
                t = t + R::from_milli(500);
            }
        }
        let memory_points = pts.iter().filter(|p| p.2 < MEMORY_LEN).count() as u8;

        let need = dist.min(self.cfg.open_m);
        // Progress, and boundary following.
        match self.best_dist_m {
            Some(b) if dist > b - self.cfg.progress_m => {}
            _ => {
                self.best_dist_m = Some(dist);
                self.best_at_ms = now;
            }
        }
        // With an obstacle closing in, steer for a bearing leaned right (keep right).
        let steer = bearing - self.cfg.crowd_bias_rad * crowd;
        let nearest_goal = self.nearest(steer);
        // The goal is behind (beyond 100°): turn toward it first.
        let goal_behind = steer.abs() > R::from_milli(1745);
        // (A goal behind is not searched: leaving, the robot turns toward it and looks.
        // Held to a goal ahead, a robot going round a small obstacle, which passes the
        // point nearest the goal with the goal behind on its right, circles for ever.)
        let goal_open = bearing.abs() > R::PI / R::from_int(2)
            || free.get(self.nearest(bearing)).is_some_and(|&f| f >= need);
        if let Some(f) = self.follow {
            let done = dist < f.start_dist_m - self.cfg.progress_m && goal_open;
            // Led this much farther from the goal than where following began, the
            // boundary is not a cul-de-sac's (whose depth the way out climbs) but a
            // room's or a crowd's, which leads round the room: give up.
            let astray = dist > f.start_dist_m + self.cfg.astray_m;
            if done || astray || since(now, f.since_ms) > self.cfg.follow_ms {
                self.follow = None;
                self.best_dist_m = Some(dist);
                self.best_at_ms = now;
            }
        } else if since(now, self.best_at_ms) > self.cfg.stuck_ms {
            self.follow = Some(Follow {
                since_ms: now,
                start_dist_m: dist,
            });
        }

        // The heading: the cheapest of those with room to make progress. Cost: the turn
        // away from the goal's bearing, the keep-right rule, and how far short of open the
        // free length falls (graded: a sonar cone in a corridor puts an echo on its axis
        // about a metre ahead that is really on a wall, and a yes/no test flickers on it).
        let admit = dist.min(self.cfg.admit_m);
        let shortfall = self.cfg.shortfall_rad / self.cfg.open_m;
        // The open heading nearest the goal's bearing, at the least cost.
        let toward_goal = |held: Option<usize>| -> Option<usize> {
            if goal_behind {
                return None;
            }
            let mut best: Option<(usize, R)> = None;
            for (k, (&f, &mrad)) in free.iter().zip(&DIRECTION_MRAD).enumerate() {
                if f < admit {
                    continue;
                }
                let a = R::from_milli(mrad);
                let mut cost = (a - steer).abs() + (need - f).max(R::ZERO) * shortfall;
                if a > steer + R::from_milli(20) {
                    cost = cost + self.cfg.keep_right_rad;
                }
                if held == Some(k) {
                    cost = cost - R::from_milli(100);
                }
                if best.is_none_or(|(_, b)| cost < b) {
                    best = Some((k, cost));
                }
            }
            best.map(|(k, _)| k)
        };
        let wall_open = self.cfg.open_m.min(R::from_milli(600));
        let choice: Option<usize> = if self.follow.is_some() {
            // The leftmost open heading: the boundary stays on the left. With nothing
            // blocked on the left at all there is no boundary to follow here: the goal.
            match free.iter().rposition(|&f| f >= wall_open) {
                Some(k) if k + 1 < DIRECTIONS => Some(k),
                _ => toward_goal(self.held),
            }
        } else {
            toward_goal(self.held)
        };
        self.held = choice;
        let heading = match choice {
            // Toward the goal itself when its own heading is the one chosen.
            Some(k) if k == nearest_goal && self.follow.is_none() => {
                self.spin_left = None;
                steer
            }
            Some(k) => {
                self.spin_left = None;
                R::from_milli(DIRECTION_MRAD.get(k).copied().unwrap_or(0))
            }
            None if goal_behind && self.follow.is_none() => {
                self.spin_left = None;
                bearing
            }
            None => {
                // Nothing open: turn in place toward the freer side, held until one opens.
                let left: R = free[AHEAD + 1..].iter().fold(R::ZERO, |a, &f| a.max(f));
                let right: R = free[..AHEAD].iter().fold(R::ZERO, |a, &f| a.max(f));
                let l = *self.spin_left.get_or_insert(left > right);
                let q = R::PI / R::from_int(2);
                if l { q } else { -q }
            }
        };
        // The command: turn toward the heading; drive only as far as the heading allows
        // and no faster than the robot can stop within the free length ahead.
        let wmax = self.lim.rot_vel_max_rad_s;
        let w = (self.gains.k_w * heading).clamp(-wmax, wmax);
        let sixty = R::from_milli(1047);
        let align = (R::ONE - heading.abs() / sixty).max(R::ZERO);
        let free_ahead = free[AHEAD];
        let mut v = (self.gains.k_v * dist)
            .min(self.lim.vel_max_m_s)
            .min(self.speed_cap_m_s(free_ahead))
            * align;
        // Unknown is not free: a disc looking within 60° of straight ahead or of the
        // heading with no reading at all (its SIPs lost on a bad line) may face what the
        // memory never saw; drive no faster than a creep until it reads again.
        let (hc, hs) = self
            .dirs
            .get(self.nearest(heading))
            .copied()
            .unwrap_or((R::ONE, R::ZERO));
        let half = R::from_milli(500);
        let unseen = |i: usize| {
            let d = self.discs.get(i);
            input.range_m.get(i).is_some_and(Option::is_none)
                && d.is_some_and(|d| d.cos > half || R::dot(d.cos, hc, d.sin, hs) > half)
        };
        // (Two neighbouring discs: one reading lost now and then is what any sonar does.)
        let blind = (1..self.discs.len()).any(|i| unseen(i) && unseen(i - 1));
        if blind {
            v = v.min(R::from_milli(BLIND_MM_S));
        }
        // A rectangle with something within its corners' circle drives (forward along a
        // free heading, or back) but does not turn in place.
        let mut w = if turn_blocked && v <= R::ZERO {
            R::ZERO
        } else {
            w
        };
        // Boxed in (nothing open ahead for a while, as in a ring of robots that all came
        // to the centre at once, or a rectangle that may not turn): back away slowly
        // while there is room behind, then look again.
        let boxed = (choice.is_none() && !goal_behind) || (turn_blocked && v <= R::ZERO);
        self.blocked_since_ms = match (boxed, self.blocked_since_ms) {
            (false, _) => None,
            (true, None) => Some(now),
            (true, since_ms) => since_ms,
        };
        if let Some(t) = self.blocked_since_ms
            && since(now, t) > self.cfg.back_after_ms
            && self.back_until_ms.is_none()
        {
            self.back_until_ms = Some(now.wrapping_add(self.cfg.back_ms));
        }
        if let Some(until) = self.back_until_ms {
            if since(until, now) <= self.cfg.back_ms && free_back > R::ZERO {
                v = -self.cfg.back_vel_m_s.min(self.speed_cap_m_s(free_back));
                w = R::ZERO;
            } else {
                self.back_until_ms = None;
                self.blocked_since_ms = None;
            }
        }
        // The right of way: meeting a robot head on where our way past it is a detour
        // (the heading chosen is more than 60° off the goal, or there is none), the
        // lower id gives way, backing off along its own heading until the other has gone
        // by; the higher holds, facing its goal, until its way opens. Of two robots
        // exactly one gives way, so a doorway that holds one robot at a time empties.
        let detour = choice.is_none() || (heading - bearing).abs() > sixty;
        // The robot head on: the only one near, ahead within 60° and facing us within
        // 60° (in a crowd, keep-right turns the crowd into a roundabout instead).
        let mut head_on: Option<usize> = None;
        let mut others = 0;
        for (k, n) in near.iter().enumerate() {
            let d = n.x_m.hypot(n.y_m);
            if d >= self.cfg.give_way_m {
                continue;
            }
            others += 1;
            let facing = -(R::dot(n.cos_th, n.x_m, n.sin_th, n.y_m));
            if !n.arrived && n.id != self.cfg.id && n.x_m + n.x_m > d && facing + facing > d {
                head_on = Some(k);
            }
        }
        let mut giving_way = false;
        let mut yielding = None;
        if let Some(n) = head_on.filter(|_| others == 1).and_then(|k| near.get(k)) {
            // Giving way goes on until the robot we give way to has gone by.
            let ours = self.yielding_to == Some(n.id);
            if n.id > self.cfg.id && (ours || detour) {
                giving_way = true;
                yielding = Some(n.id);
                v = -self.cfg.back_vel_m_s.min(self.speed_cap_m_s(free_back));
                w = R::ZERO;
            } else if n.id < self.cfg.id && detour {
                // It gives way: hold, facing the goal, until our way opens.
                giving_way = true;
                v = R::ZERO;
                w = if turn_blocked {
                    R::ZERO
                } else {
                    (self.gains.k_w * bearing).clamp(-wmax, wmax)
                };
            }
        }
        self.yielding_to = yielding;
        let avoiding = self.follow.is_some()
            || giving_way
            || choice.is_none()
            || (heading - bearing).abs() > R::from_milli(175);
        NavOutput {
            cmd: Twist {
                vel_m_s: v,
                rot_vel_rad_s: w,
            },
            heading_rad: heading,
            goal_bearing_rad: bearing,
            free_ahead_m: free_ahead,
            avoiding,
            following: self.follow.is_some(),
            memory_points,
        }
    }

    /// The heading index nearest a bearing (clamped to ±90°).
    fn nearest(&self, bearing: R) -> usize {
        let step = R::from_milli(262);
        let mut k = AHEAD;
        let mut a = R::ZERO;
        while bearing > a + step / R::from_int(2) && k + 1 < DIRECTIONS {
            k += 1;
            a = a + step;
        }
        while bearing < a - step / R::from_int(2) && k > 0 {
            k -= 1;
            a = a - step;
        }
        k
    }

    /// Keep an echo at world (x, y): refresh a point within `same` of it, or take a free
    /// slot, or the oldest. Return its slot.
    fn remember(&mut self, x: R, y: R, now: u32, same: R) -> Option<usize> {
        let mut free_slot = None;
        let mut oldest: Option<(usize, u32)> = None;
        for (k, m) in self.memory.iter_mut().enumerate() {
            if !m.live {
                if free_slot.is_none() {
                    free_slot = Some(k);
                }
                continue;
            }
            if (m.x_m - x).abs() < same && (m.y_m - y).abs() < same {
                *m = MemPoint {
                    x_m: x,
                    y_m: y,
                    seen_ms: now,
                    live: true,
                };
                return Some(k);
            }
            let age = since(now, m.seen_ms);
            if oldest.is_none_or(|(_, a)| age > a) {
                oldest = Some((k, age));
            }
        }
        let k = free_slot.or(oldest.map(|(k, _)| k))?;
        *self.memory.get_mut(k)? = MemPoint {
            x_m: x,
            y_m: y,
            seen_ms: now,
            live: true,
        };
        Some(k)
    }
}

#[cfg(test)]
mod test {
    use super::*;
    use crate::model::P3DX_SH;

    fn navigator() -> Navigator<f32> {
        let lim = Limits {
            vel_max_m_s: 0.4,
            rot_vel_max_rad_s: 1.0,
            accel_m_s2: 0.3,
            decel_m_s2: 0.6,
            rot_accel_rad_s2: 1.7,
        };
        Navigator::new(&P3DX_SH, NavConfig::standard(), Gains::paper(), lim)
    }

    /// A tick at 100 ms of a robot at the origin facing +x, its goal 5 m ahead.
    fn at_origin(range_m: [Option<f32>; 16], fresh: u16, vel_m_s: f32) -> NavInput<f32> {
        NavInput {
            pose: Pose {
                x_m: 0.0,
                y_m: 0.0,
                th_rad: 0.0,
            },
            goal: Point { x_m: 5.0, y_m: 0.0 },
            range_m,
            fresh,
            vel_m_s,
            now_ms: 100,
        }
    }

    /// A point `along` m down disc `i`'s beam and `lat` m to its left (robot at the
    /// origin facing +x, so robot frame = world frame).
    fn on_beam(n: &Navigator<f32>, i: usize, along: f32, lat: f32) -> (f32, f32) {
        let d = n.discs[i];
        (
            d.x + along * d.cos - lat * d.sin,
            d.y + along * d.sin + lat * d.cos,
        )
    }

    /// Put these points (world frame) in the first slots of the memory, seen at 0 ms.
    fn hold(n: &mut Navigator<f32>, points: &[(f32, f32)]) {
        for (m, &(x, y)) in n.memory.iter_mut().zip(points) {
            *m = MemPoint {
                x_m: x,
                y_m: y,
                seen_ms: 0,
                live: true,
            };
        }
    }

    /// A tick (as [`at_origin`], standing) in which only these discs read, 4 m each.
    fn far_on(discs: &[usize]) -> NavInput<f32> {
        let mut range_m = [None; 16];
        let mut fresh = 0u16;
        for &i in discs {
            range_m[i] = Some(4.0);
            fresh |= 1 << i;
        }
        at_origin(range_m, fresh, 0.0)
    }

    /// Up close only the middle of a beam clears what the memory holds; farther out the
    /// whole cone does. (A jamb's end at the edge of a cone, which the beam glanced off,
    /// stays; a point on the axis of a beam that came back from farther away goes.)
    #[test]
    fn a_near_point_at_the_cone_edge_survives_a_look_through() {
        let mut n = navigator();
        // Each point on its own beam, more than a surface's reach from the others.
        // 11° off the axis: inside the 30° cone, outside its middle half.
        let edge = 0.2_f32.tan();
        let points = [
            (2, on_beam(&n, 2, 0.6, 0.6 * edge)), // near, cone edge: kept
            (5, on_beam(&n, 5, 0.6, 0.0)),        // near, on the axis: cleared
            (6, on_beam(&n, 6, 1.6, 1.6 * edge)), // far, cone edge: cleared
        ];
        hold(&mut n, &points.map(|(_, p)| p));
        let _ = n.step(&far_on(&points.map(|(i, _)| i)), &[]);
        let live: [bool; 3] = core::array::from_fn(|k| n.memory[k].live);
        assert_eq!(live, [true, false, false]);
    }

    /// A point against a disc (a door jamb's end a decimetre from the transducer, which
    /// its rays pass either side of) survives that disc reading far; one farther out
    /// on the same axis does not.
    #[test]
    fn a_point_against_the_transducer_survives_a_look_through() {
        let mut n = navigator();
        let points = [on_beam(&n, 2, 0.15, 0.0), on_beam(&n, 2, 0.6, 0.0)];
        hold(&mut n, &points);
        let _ = n.step(&far_on(&[2]), &[]);
        assert!(n.memory[0].live && !n.memory[1].live);
    }

    /// Following a boundary ends once it has led `astray_m` farther from the goal than
    /// where it began, not before.
    #[test]
    fn following_gives_up_once_led_astray() {
        let following_at = |x_m: f32| {
            let mut n = navigator();
            // Following since 0 ms, begun 5 m from the goal (which is at x = 5 m).
            n.follow = Some(Follow {
                since_ms: 0,
                start_dist_m: 5.0,
            });
            let mut input = at_origin([None; 16], 0, 0.0);
            input.pose.x_m = x_m;
            n.step(&input, &[]).following
        };
        let astray = NavConfig::<f32>::standard().astray_m;
        assert!(following_at(-astray + 0.1));
        assert!(!following_at(-astray - 0.1));
    }

    /// Two neighbouring discs ahead with no reading (their SIPs lost): the robot creeps
    /// until they read again. One missing reading alone does not slow it.
    #[test]
    fn two_blind_discs_ahead_cap_the_speed_at_a_creep() {
        let speed = |blind: &[usize]| {
            let mut n = navigator();
            let mut range_m = [Some(5.0_f32); 16];
            for &i in blind {
                range_m[i] = None;
            }
            n.step(&at_origin(range_m, 0xFFFF, 0.4), &[]).cmd.vel_m_s
        };
        let creep = BLIND_MM_S as f32 / 1000.0;
        assert!(speed(&[]) > 0.3, "{}", speed(&[]));
        assert!(speed(&[5]) > 0.3, "{}", speed(&[5]));
        // Discs 5 and 6 look 30° and 50° right of straight ahead.
        assert!(speed(&[5, 6]) <= creep + 1e-6, "{}", speed(&[5, 6]));
        // Behind (discs 11 and 12): no matter.
        assert!(speed(&[11, 12]) > 0.3, "{}", speed(&[11, 12]));
    }
}
