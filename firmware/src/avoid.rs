//! Sonar perception and the fuzzy avoidance controller (paper §IV, paper.md §1 and §4).
//!
//! **Perception.** Each sonar reading becomes a point in the robot frame through the
//! model's disc table. A reading the link marks stale (older than the caller's limit) or
//! that never arrived is `None` and counts as *unknown*, which is treated as free for
//! avoidance but never as "goal visible"; a reading at or beyond 4.9 m is "no echo".
//! Two kinds of safety region, in the spirit of bubble rebound but without its flaws:
//!
//! * the **front region** is a corridor the width of the body plus a lateral margin,
//!   ahead of the body. Because a 30° beam cannot say where in the cone the echo came
//!   from, each reading is taken at the cone edge nearest the robot's axis. Its depth is
//!   sized from speed, latency and braking: full membership (FO = 1) starts at
//!   `k (V t_latency + V² / 2 a_brake) + margin` ahead of the body (`k` = 2 when obstacles
//!   may be robots closing at our speed) and the membership ramps down to 0 over the
//!   front sensitivity beyond that. The bearings are the Pioneer's true, uneven ones.
//! * the **side regions** (left: discs 0, 1; right: 6, 7, the front half) measure the gap
//!   between the echo and the body outline, with their own, shorter sensitivity.
//!
//! **Inference.** The rule table of paper.md §1 is evaluated as zero-order Sugeno
//! inference with product AND and `NOT μ = 1 − μ`. The seven rules partition unity, so
//! where every membership is 0 or 1 exactly one rule fires and the output is the crisp
//! table's; in between the output is the rule-weighted mean (one division per output)
//! and moves continuously with the readings. A braking governor then caps the forward
//! speed so the robot can always stop before the nearest corridor echo; it is what makes
//! "an obstacle inside the stop region gives zero forward speed" hold whatever the rules
//! say; it also caps the speed at a crawl while any of the four central front discs has
//! no reading, or while the robot turns toward a side one of whose discs has none (unknown
//! is not free: on a bad serial line, a corner the turn sweeps toward may be unseen). One
//! deliberate exception to the plain weighted mean: turn commands of opposite
//! sign do not cancel (two rules pulling left and right would leave the robot standing
//! between them); the heavier direction wins, with hysteresis, and an exact tie keeps
//! right.
//!
//! **NewWay** (Fig. 7): β is the smallest turn, either way, that puts the echo of every
//! detecting front disc (cone edge included) outside the corridor; with one detecting
//! disc that is the paper's "make that sonar free again". The robot passes on the free side if only one is
//! free; with both sides blocked, on the side whose obstacle is furthest; with both free,
//! the smaller turn, then the goal's side. An exact tie (a mirror-symmetric scene, two
//! robots head on) is broken by keeping right, with no randomness; the chosen side is
//! held while the avoidance lasts, so the robot does not dither.

use crate::control::{Gains, Limits, PTerms, Point, Pose, Twist, go_to_goal};
use crate::math::Real;
use crate::model::RobotModel;

/// Discs of the front corridor.
pub const FRONT_DISCS: [usize; 6] = [1, 2, 3, 4, 5, 6];
/// Discs of the left side region.
pub const LEFT_DISCS: [usize; 2] = [0, 1];
/// Discs of the right side region.
pub const RIGHT_DISCS: [usize; 2] = [7, 6];

/// Tuning of the avoidance. Distances m, times s, speeds m/s.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AvoidConfig<R> {
    /// The robot's number, for the speed offset of rule 7 (0.015 m/s × number).
    pub robot_number: u8,
    /// Sensing plus command latency: sonar refresh, SIP period, command delay.
    pub latency_s: R,
    /// Braking deceleration assumed for sizing the regions.
    pub brake_m_s2: R,
    /// Stopping-distance factor: 2 when obstacles may be robots closing at our speed.
    pub closing_factor: R,
    /// Margin kept ahead of the body at standstill.
    pub front_margin_m: R,
    /// Front sensitivity: the depth of the membership ramp beyond full membership.
    pub front_ramp_m: R,
    /// Lateral margin of the corridor beyond the body's half-width.
    pub lateral_margin_m: R,
    /// Width of the lateral membership ramp beyond the margin.
    pub lateral_ramp_m: R,
    /// Gap to the body outline at which a side counts fully blocked.
    pub side_inner_m: R,
    /// Side sensitivity: the ramp beyond `side_inner_m`.
    pub side_ramp_m: R,
    /// Gain turning β into a turn rate, 1/s.
    pub k_avoid: R,
    /// Distance driven below which it is fully "the start" (S).
    pub start_full_m: R,
    /// Distance driven from which it is no longer the start.
    pub start_end_m: R,
    /// The speed cap while a front disc (±10°, ±30°) has no reading, or while turning toward
    /// a side one of whose discs (±50°, ±90°) has none: unknown is not free.
    pub blind_vel_m_s: R,
}

impl<R: Real> AvoidConfig<R> {
    /// The defaults used for the paper's experiments.
    pub fn paper(robot_number: u8) -> Self {
        AvoidConfig {
            robot_number,
            latency_s: R::from_milli(450),
            brake_m_s2: R::from_milli(500),
            closing_factor: R::from_int(2),
            front_margin_m: R::from_milli(150),
            front_ramp_m: R::from_milli(450),
            lateral_margin_m: R::from_milli(120),
            lateral_ramp_m: R::from_milli(150),
            side_inner_m: R::from_milli(120),
            side_ramp_m: R::from_milli(300),
            k_avoid: R::from_milli(2000),
            start_full_m: R::from_milli(200),
            start_end_m: R::from_milli(400),
            blind_vel_m_s: R::from_milli(100),
        }
    }
}

/// Which way to pass an obstacle.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum Side {
    /// Turn left (counter-clockwise), passing the obstacle on the robot's right.
    Left,
    /// Turn right, passing the obstacle on the robot's left (the tie-break: keep right).
    Right,
}

impl Side {
    fn sign<R: Real>(self) -> R {
        match self {
            Side::Left => R::ONE,
            Side::Right => -R::ONE,
        }
    }
}

/// What the controller sees in one tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AvoidInput<R> {
    /// World pose.
    pub pose: Pose<R>,
    /// Goal.
    pub goal: Point<R>,
    /// Current forward speed (measured), m/s.
    pub vel_m_s: R,
    /// Sonar ranges from the transducer face, m; `None` = stale, absent or never read.
    pub range_m: [Option<R>; 16],
    /// Distance driven since the drive began, m (for S).
    pub driven_m: R,
}

/// The memberships, for inspection.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Memberships<R> {
    /// FO: front obstacle.
    pub front: R,
    /// Left side blocked (`None`: not worked out, as no rule depended on it this tick:
    /// nothing in front and no turn toward that side needed; see
    /// [`Avoider::step_exhaustive`]).
    pub left: Option<R>,
    /// Right side blocked (`None` as for `left`).
    pub right: Option<R>,
    /// TP: turn toward the goal possible.
    pub turn_possible: R,
    /// S: it is the start.
    pub start: R,
    /// GV: goal visible (`None`: not worked out, as no rule depended on it this tick:
    /// nothing in front, and the turn toward the goal possible or the start phase on).
    pub goal_visible: Option<R>,
    /// U-shape.
    pub u_shape: R,
}

/// One tick's result with its breakdown.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AvoidOutput<R> {
    /// The command, saturated and governed.
    pub cmd: Twist<R>,
    /// The P law's terms.
    pub p: PTerms<R>,
    /// Memberships.
    pub mu: Memberships<R>,
    /// Firing strengths of rules 1–7 (they sum to 1).
    pub rules: [R; 7],
    /// The braking governor's speed cap, m/s.
    pub governor_m_s: R,
    /// The NewWay steering angle β, rad (0 when no front obstacle).
    pub beta_rad: R,
    /// The side NewWay chose.
    pub side: Option<Side>,
}

impl<R: Real> AvoidOutput<R> {
    /// Return true when the avoidance rules (5–7) carry most of the weight.
    pub fn avoiding(&self) -> bool {
        let w = self.rules[4] + self.rules[5] + self.rules[6];
        w > R::from_milli(500) || self.mu.front > R::from_milli(500)
    }
}

#[derive(Debug, Clone, Copy)]
struct Disc<R> {
    x: R,
    y: R,
    cos: R,
    sin: R,
    /// cos/sin of the cone edge nearest the robot's axis.
    cos_in: R,
    sin_in: R,
}

/// The avoidance controller for one robot. See the module documentation.
#[derive(Debug, Clone)]
pub struct Avoider<R> {
    cfg: AvoidConfig<R>,
    gains: Gains<R>,
    lim: Limits<R>,
    discs: [Disc<R>; 16],
    half_width_m: R,
    front_m: R,
    rect: bool,
    /// The square of a side echo's distance from the centre beyond which its μ is 0 on
    /// any bearing: the body's reach (the radius, or a rectangle's half-diagonal), the
    /// inner distance, the ramp, and 20 mm for rounding.
    side_far_sq: R,
    side: Option<Side>,
    clear_ticks: u8,
    half_beam_cos: R,
    half_beam_sin: R,
    turn_left: Option<bool>,
    /// P control is turning the long way round, to the left if true.
    long_way: Option<bool>,
    /// 1 / lateral ramp, 1 / front ramp, 1 / side ramp.
    inv_lat: R,
    inv_front: R,
    inv_side: R,
    /// The governor's cap with no echo in the corridor (`governor_m_s` of
    /// [`NO_CORRIDOR_ECHO_M`]), worked out once.
    governor_open_m_s: R,
}

/// The clearance ahead taken when no echo lies in the front corridor, m.
const NO_CORRIDOR_ECHO_M: i32 = 100;

/// Half the beam width, milliradians (30° beam).
const HALF_BEAM_MRAD: i32 = 262;
/// Readings at or beyond this are "no echo", mm.
pub const NO_ECHO_MM: i32 = 4900;

fn ramp<R: Real>(x: R, full: R, zero: R) -> R {
    // 1 at or below `full`, 0 at or above `zero`, linear between.
    if x <= full {
        R::ONE
    } else if x >= zero {
        R::ZERO
    } else {
        (zero - x) / (zero - full)
    }
}

/// [`ramp`] with the width's reciprocal precomputed: no division (64-bit on a Cortex-M0).
fn ramp_inv<R: Real>(x: R, full: R, inv_width: R) -> R {
    if x <= full {
        R::ONE
    } else {
        (R::ONE - (x - full) * inv_width).max(R::ZERO)
    }
}

impl<R: Real> Avoider<R> {
    /// Make the controller for a model.
    pub fn new(model: &RobotModel, cfg: AvoidConfig<R>, gains: Gains<R>, lim: Limits<R>) -> Self {
        let half_beam = R::from_milli(HALF_BEAM_MRAD);
        let discs = core::array::from_fn(|i| {
            let s = model.sonar[i];
            let heading = R::from_int(i32::from(s.heading_deg)) * R::PI / R::from_int(180);
            let inner = if heading.abs() > half_beam {
                heading
                    - if heading > R::ZERO {
                        half_beam
                    } else {
                        -half_beam
                    }
            } else {
                R::ZERO
            };
            Disc {
                x: R::from_int(i32::from(s.x_mm)) / R::from_int(1000),
                y: R::from_int(i32::from(s.y_mm)) / R::from_int(1000),
                cos: heading.cos(),
                sin: heading.sin(),
                cos_in: inner.cos(),
                sin_in: inner.sin(),
            }
        });
        let rect = model.footprint_radius_mm == 0;
        let (half_width_m, front_m) = if rect {
            (
                R::from_int(i32::from(model.footprint_half_width_mm)) / R::from_int(1000),
                R::from_int(i32::from(model.footprint_half_length_mm)) / R::from_int(1000),
            )
        } else {
            let r = R::from_int(i32::from(model.footprint_radius_mm)) / R::from_int(1000);
            (r, r)
        };
        let mut a = Avoider {
            cfg,
            gains,
            lim,
            discs,
            half_width_m,
            front_m,
            rect,
            side_far_sq: {
                let reach = half_width_m.hypot(if rect { front_m } else { R::ZERO });
                let far = reach + cfg.side_inner_m + cfg.side_ramp_m + R::from_milli(20);
                far * far
            },
            side: None,
            clear_ticks: 0,
            half_beam_cos: half_beam.cos(),
            half_beam_sin: half_beam.sin(),
            turn_left: None,
            long_way: None,
            inv_lat: R::ONE / cfg.lateral_ramp_m,
            inv_front: R::ONE / cfg.front_ramp_m,
            inv_side: R::ONE / cfg.side_ramp_m,
            governor_open_m_s: R::ZERO,
        };
        a.governor_open_m_s = a.governor_m_s(R::from_int(NO_CORRIDOR_ECHO_M));
        a
    }

    /// Return the configuration.
    pub fn config(&self) -> &AvoidConfig<R> {
        &self.cfg
    }

    /// Return the limits.
    pub fn limits(&self) -> &Limits<R> {
        &self.lim
    }

    /// Return the gains.
    pub fn gains(&self) -> &Gains<R> {
        &self.gains
    }

    /// Forget the held side (a new drive).
    pub fn reset(&mut self) {
        self.side = None;
        self.turn_left = None;
        self.long_way = None;
        self.clear_ticks = 0;
    }

    /// Distance ahead of the body at which FO is full, at speed `v`.
    pub fn front_inner_m(&self, v: R) -> R {
        let v = v.abs();
        self.cfg.closing_factor
            * (v * self.cfg.latency_s + v * v / (self.cfg.brake_m_s2 + self.cfg.brake_m_s2))
            + self.cfg.front_margin_m
    }

    /// The highest speed from which the robot stops within `clear_m` ahead of its body
    /// (latency, braking and the closing factor included); 0 inside the stop margin.
    pub fn governor_m_s(&self, clear_m: R) -> R {
        let d = (clear_m - self.cfg.front_margin_m) / self.cfg.closing_factor;
        if d <= R::ZERO {
            return R::ZERO;
        }
        // v t + v² / 2b = d  ⇒  v = b (−t + sqrt(t² + 2 d / b)).
        let (b, t) = (self.cfg.brake_m_s2, self.cfg.latency_s);
        (b * ((t * t + (d + d) / b).sqrt() - t)).max(R::ZERO)
    }

    /// Distance from the centre of rotation to the body outline along a bearing.
    fn footprint_m(&self, cos: R, sin: R) -> R {
        if !self.rect {
            return self.half_width_m;
        }
        let (c, s) = (cos.abs(), sin.abs());
        let by_len = if c > R::ZERO {
            self.front_m / c
        } else {
            self.front_m * R::from_int(1000)
        };
        let by_wid = if s > R::ZERO {
            self.half_width_m / s
        } else {
            self.half_width_m * R::from_int(1000)
        };
        by_len.min(by_wid)
    }

    fn reading(&self, r: Option<R>) -> Option<R> {
        r.filter(|&r| r < R::from_milli(NO_ECHO_MM))
    }

    /// Run one tick. The memberships no rule depends on this tick are not worked out (the
    /// side regions while nothing is in front and no turn toward that side is needed, GV
    /// while nothing is in front and the turn toward the goal is possible or the start
    /// phase is on): their rules' strengths are zero whatever they would be.
    pub fn step(&mut self, input: &AvoidInput<R>) -> AvoidOutput<R> {
        self.step_with(input, false)
    }

    /// [`Self::step`] with every membership worked out, for inspection: the same command,
    /// rules and state.
    pub fn step_exhaustive(&mut self, input: &AvoidInput<R>) -> AvoidOutput<R> {
        self.step_with(input, true)
    }

    #[inline]
    fn step_with(&mut self, input: &AvoidInput<R>, all: bool) -> AvoidOutput<R> {
        let c = self.cfg;
        let p = go_to_goal(&input.pose, &input.goal, &self.gains, &self.lim);
        let v_now = input.vel_m_s.max(p.cmd.vel_m_s.min(self.lim.vel_max_m_s));
        let inner = self.front_inner_m(v_now);
        let lat_full = self.half_width_m + c.lateral_margin_m;

        // Front corridor.
        let mut front = R::ZERO;
        let mut nearest_clear = R::from_int(NO_CORRIDOR_ECHO_M);
        let mut detect = [false; 16];
        for &i in &FRONT_DISCS {
            let (Some(&range), Some(d), Some(det)) =
                (input.range_m.get(i), self.discs.get(i), detect.get_mut(i))
            else {
                continue;
            };
            let Some(r) = self.reading(range) else {
                continue;
            };
            let px = d.x + r * d.cos_in;
            let py = d.y + r * d.sin_in;
            if px <= R::ZERO {
                continue;
            }
            let mu_lat = ramp_inv(py.abs(), lat_full, self.inv_lat);
            if mu_lat <= R::ZERO {
                continue;
            }
            let clear = px - self.front_m;
            let mu = mu_lat.min(ramp_inv(clear, inner, self.inv_front));
            if py.abs() <= lat_full {
                nearest_clear = nearest_clear.min(clear);
            }
            if mu > front {
                front = mu;
            }
            if mu > R::ZERO {
                *det = true;
            }
        }

        // Side regions. An echo farther than `side_far_sq` says is past the ramp's end on
        // any bearing: its μ is 0, and neither its distance's square root nor its bearing
        // is worked out.
        let side_mu = |discs: &[usize]| {
            let mut m = R::ZERO;
            for &i in discs {
                let (Some(&range), Some(d)) = (input.range_m.get(i), self.discs.get(i)) else {
                    continue;
                };
                let Some(r) = self.reading(range) else {
                    continue;
                };
                let px = d.x + r * d.cos;
                let py = d.y + r * d.sin;
                let dist_sq = px * px + py * py;
                if dist_sq > self.side_far_sq {
                    continue;
                }
                // (What `hypot` works out.)
                let dist = dist_sq.sqrt();
                // A disc body is as far out on every bearing: no bearing (and no two
                // divisions) needed.
                let body = if self.rect {
                    let (ux, uy) = if dist > R::ZERO {
                        (px / dist, py / dist)
                    } else {
                        (R::ONE, R::ZERO)
                    };
                    self.footprint_m(ux, uy)
                } else {
                    self.half_width_m
                };
                let gap = dist - body;
                m = m.max(ramp_inv(gap, c.side_inner_m, self.inv_side));
            }
            m
        };
        // TP: turning toward the goal is possible unless a turn is needed and that side is
        // blocked.
        // Degrees as milliradians (no division per tick).
        let deg = |d: i32| R::from_milli(d * 17_453 / 1000);
        let err = p.heading_err_rad;
        let turn_needed = R::ONE - ramp(err.abs(), deg(10), deg(25));
        let goal_left = err > R::ZERO;
        // A side counts for the U-shape and NewWay (only with something in front), and for
        // TP on the goal's side (only when a turn is needed): otherwise it is not worked
        // out, and stands as 0 in the products below, which it cannot change.
        let turning = turn_needed > R::ZERO;
        let left = (all || front > R::ZERO || turning && goal_left).then(|| side_mu(&LEFT_DISCS));
        let right =
            (all || front > R::ZERO || turning && !goal_left).then(|| side_mu(&RIGHT_DISCS));
        let (left_mu, right_mu) = (left.unwrap_or(R::ZERO), right.unwrap_or(R::ZERO));
        let goal_side = if goal_left { left_mu } else { right_mu };
        let turn_possible = R::ONE - turn_needed * goal_side;

        // S.
        let start = ramp(input.driven_m, c.start_full_m, c.start_end_m);

        // GV: the body-wide path to the goal is free in the sonar picture: no echo (beam
        // centre or either cone edge) lies in the corridor from the robot to the goal.
        // GV's rules (2, 5, 7 and 3, 4) are zero without anything in front unless TP and S
        // are both short of 1.
        let gv_counts = front > R::ZERO || turn_possible < R::ONE && start < R::ONE;
        let goal_visible = if !(all || gv_counts) {
            None
        } else if p.dist_m < R::from_milli(300) {
            Some(R::ONE)
        } else {
            let (ux, uy) = (err.cos(), err.sin());
            // A cone edge's echo lies at most r · 2 sin 7.5° = 0.261 r (270 mm per metre
            // here, for rounding) from the beam centre's. A centre echo that far beyond the
            // corridor and its ramp (plus 20 mm) leaves both edges' echoes outside it too:
            // they would block nothing, and are not worked out.
            let clear_m = lat_full + c.lateral_ramp_m + R::from_milli(20);
            let edge_reach = R::from_milli(270);
            let mut blocked = R::ZERO;
            for (d, &range) in self.discs.iter().zip(&input.range_m) {
                let Some(r) = self.reading(range) else {
                    continue;
                };
                // The beam centre, then the cone's two edges (the beam direction rotated
                // by ±half a beam) only when they might block.
                let (px, py) = (d.x + r * d.cos, d.y + r * d.sin);
                let lateral = (px * uy - py * ux).abs();
                let along = px * ux + py * uy;
                if along > R::ZERO && along < p.dist_m {
                    blocked = blocked.max(ramp_inv(lateral, lat_full, self.inv_lat));
                }
                if lateral < clear_m + r * edge_reach {
                    let (hc, hs) = (self.half_beam_cos, self.half_beam_sin);
                    for (c, s) in [
                        (d.cos * hc - d.sin * hs, d.sin * hc + d.cos * hs),
                        (d.cos * hc + d.sin * hs, d.sin * hc - d.cos * hs),
                    ] {
                        let (px, py) = (d.x + r * c, d.y + r * s);
                        let along = px * ux + py * uy;
                        if along <= R::ZERO || along >= p.dist_m {
                            continue;
                        }
                        let lateral = (px * uy - py * ux).abs();
                        blocked = blocked.max(ramp_inv(lateral, lat_full, self.inv_lat));
                    }
                }
                // Nothing blocks more than fully.
                if blocked >= R::ONE {
                    break;
                }
            }
            Some(R::ONE - blocked)
        };
        let u_shape = front.min(left_mu.min(right_mu));

        // NewWay (a detecting disc is something in front: both sides are worked out).
        let (beta, side) = if detect.iter().any(|&d| d) {
            self.new_way(&detect, input, left_mu, right_mu, err)
        } else {
            (R::ZERO, None)
        };
        // Hold the side while avoiding; forget it after a second of clear front.
        if front > R::ZERO {
            self.clear_ticks = 0;
        } else if self.side.is_some() {
            self.clear_ticks = self.clear_ticks.saturating_add(1);
            if self.clear_ticks > 10 {
                self.side = None;
                self.turn_left = None;
            }
        }

        // The rules (paper.md §1), product AND, NOT = 1 − μ.
        let n = R::ONE;
        let (fo, fx) = (front, n - front);
        let (tpo, tpx) = (turn_possible, n - turn_possible);
        let (so, sx) = (start, n - start);
        // (GV not worked out: its rules are zero whatever it is.)
        let gv = goal_visible.unwrap_or(R::ONE);
        let (gvo, gvx) = (gv, n - gv);
        let (uo, ux) = (u_shape, n - u_shape);
        let rules = [
            fx * tpo,
            fo * gvo,
            fx * tpx * sx * gvx,
            fx * tpx * sx * gvo,
            fo * gvx * uo,
            fx * tpx * so,
            fo * gvx * ux,
        ];
        let vp = p.cmd.vel_m_s;
        let wp = p.cmd.rot_vel_rad_s;
        let wmax = self.lim.rot_vel_max_rad_s;
        let two_pi = R::PI + R::PI;
        let w_inverse = || {
            if err > R::ZERO {
                self.gains.k_w * (err - two_pi)
            } else {
                self.gains.k_w * (err + two_pi)
            }
            .clamp(-wmax, wmax)
        };
        // When the turn toward the goal is blocked (TP below 0.4), P control turns the
        // long way round, as rule 6 does at the start. The direction is latched until the
        // goal is nearly ahead or the short way has cleared (TP above 0.8), so the robot
        // does not swing between the two ways.
        let err_left = err > R::ZERO;
        self.long_way = match self.long_way {
            Some(d) if err.abs() > deg(30) && turn_possible < R::from_milli(800) => Some(d),
            Some(_) => None,
            None if turn_possible < R::from_milli(400) && err.abs() > deg(30) => Some(!err_left),
            None => None,
        };
        let wp = match self.long_way {
            // Turning left (or right) all the way to the goal bearing.
            Some(true) => {
                (self.gains.k_w * if err_left { err } else { err + two_pi }).clamp(-wmax, wmax)
            }
            Some(false) => {
                (self.gains.k_w * if err_left { err - two_pi } else { err }).clamp(-wmax, wmax)
            }
            None => wp,
        };
        let turn_side = side.or(self.side).unwrap_or(Side::Right);
        let offset = R::from_milli(15 * i32::from(c.robot_number));
        let mut total = R::ZERO;
        let mut v = R::ZERO;
        let (mut left_turn, mut right_turn) = (R::ZERO, R::ZERO);
        for (k, wr) in rules.iter().enumerate() {
            // A rule that does not fire adds nothing (0 exactly: the sums start at +0 and
            // never become −0), and its output is not worked out.
            if *wr == R::ZERO {
                continue;
            }
            let (vr, wr_out) = match k {
                0 | 1 | 3 => (vp, wp),
                2 => (vp, R::ZERO),
                4 => (R::ZERO, turn_side.sign::<R>() * wmax),
                5 => (vp, w_inverse()),
                _ => (vp.min(offset), (c.k_avoid * beta).clamp(-wmax, wmax)),
            };
            total = total + *wr;
            v = v + *wr * vr;
            if wr_out > R::ZERO {
                left_turn = left_turn + *wr * wr_out;
            } else {
                right_turn = right_turn - *wr * wr_out;
            }
        }
        // Opposite turns do not cancel: a robot told "left" by one rule and "right" by
        // another would stand still between them. The heavier direction wins, the held
        // one unless the other is a quarter heavier, and an exact tie keeps right.
        let margin = R::from_milli(1250);
        let turn_left = match self.turn_left {
            _ if left_turn == R::ZERO || right_turn == R::ZERO => left_turn > right_turn,
            Some(true) => right_turn <= left_turn * margin,
            Some(false) => left_turn > right_turn * margin,
            None => left_turn > right_turn,
        };
        if left_turn > R::ZERO && right_turn > R::ZERO {
            self.turn_left = Some(turn_left);
        }
        let mut w = if turn_left { left_turn } else { -right_turn };
        if total > R::ZERO {
            v = v / total;
            w = w / total;
        }
        let mut governor = if nearest_clear == R::from_int(NO_CORRIDOR_ECHO_M) {
            self.governor_open_m_s
        } else {
            self.governor_m_s(nearest_clear)
        };
        // Turning toward a side with a disc of no reading (0, 1 left; 6, 7 right): a crawl
        // too, as for the central discs.
        let side_blind = if w < R::ZERO {
            input.range_m[6..=7].iter().any(Option::is_none)
        } else if w > R::ZERO {
            input.range_m[0..=1].iter().any(Option::is_none)
        } else {
            false
        };
        if side_blind || input.range_m[2..=5].iter().any(Option::is_none) {
            governor = governor.min(c.blind_vel_m_s);
        }
        let cmd = Twist {
            vel_m_s: v.min(governor).clamp(R::ZERO, self.lim.vel_max_m_s),
            rot_vel_rad_s: w.clamp(-wmax, wmax),
        };
        AvoidOutput {
            cmd,
            p,
            mu: Memberships {
                front,
                left,
                right,
                turn_possible,
                start,
                goal_visible,
                u_shape,
            },
            rules,
            governor_m_s: governor,
            beta_rad: beta,
            side,
        }
    }

    /// The NewWay steering angles for the detecting front discs, and the side chosen.
    /// β either way is the smallest turn that puts every detecting disc's echo, cone
    /// included, outside the corridor (for one detecting disc: the paper's "make that
    /// sonar free again").
    fn new_way(
        &mut self,
        detect: &[bool; 16],
        input: &AvoidInput<R>,
        left: R,
        right: R,
        err: R,
    ) -> (R, Option<Side>) {
        let half_beam = R::from_milli(HALF_BEAM_MRAD);
        let pass = self.half_width_m + self.cfg.lateral_margin_m;
        let mut beta_left = R::ZERO;
        let mut beta_right = R::ZERO;
        let readings = detect.iter().zip(&input.range_m).zip(&self.discs);
        for ((_, &range), &d) in readings.filter(|((det, _), _)| **det) {
            let Some(r) = self.reading(range) else {
                continue;
            };
            let (px, py) = (d.x + r * d.cos, d.y + r * d.sin);
            let dist = px.hypot(py);
            let bearing = py.atan2(px);
            let phi = if dist > pass {
                pass.atan2((dist * dist - pass * pass).sqrt())
            } else {
                R::PI / R::from_int(2)
            };
            // Turning left by β moves the echo to bearing − β; the whole cone must end
            // right of −φ (left turn) or left of +φ (right turn).
            beta_left = beta_left.max(bearing + half_beam + phi);
            beta_right = beta_right.min(bearing - half_beam - phi);
        }
        let half = R::from_milli(500);
        let (free_l, free_r) = (left < half, right < half);
        let tie = R::from_milli(35); // 2°
        // The side with the smaller of two measures, if they differ by more than `by`.
        let smaller = |l: R, r: R, by: R| {
            ((l - r).abs() > by).then_some(if l < r { Side::Left } else { Side::Right })
        };
        // Then the goal's side, then keep right.
        let goal_side = if err.abs() > tie {
            if err > R::ZERO {
                Side::Left
            } else {
                Side::Right
            }
        } else {
            Side::Right
        };
        let choice = if free_l != free_r {
            if free_l { Side::Left } else { Side::Right }
        } else if !free_l {
            // Both blocked: the side whose obstacle is furthest (the lower membership).
            smaller(left, right, R::from_milli(50)).unwrap_or(goal_side)
        } else {
            // Both free: the smaller turn.
            smaller(beta_left.abs(), beta_right.abs(), tie).unwrap_or(goal_side)
        };
        // Hysteresis: keep the held side unless it became blocked while the other is free.
        let side = match self.side {
            Some(Side::Left) if !(left >= half && free_r) => Side::Left,
            Some(Side::Right) if !(right >= half && free_l) => Side::Right,
            _ => choice,
        };
        self.side = Some(side);
        let beta = match side {
            Side::Left => beta_left,
            Side::Right => beta_right,
        };
        (beta, Some(side))
    }
}
