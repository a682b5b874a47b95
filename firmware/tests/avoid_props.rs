//! Properties of the fuzzy avoidance: limits, the crisp table, monotonicity, mirror
//! symmetry, the stop region, stopping margins, and fixed point agreeing with float.
#![allow(missing_docs)]

use firmware::avoid::{AvoidConfig, AvoidInput, Avoider, LEFT_DISCS, RIGHT_DISCS, Side};
use firmware::control::{Gains, Limits, Point, Pose, go_to_goal};
use firmware::math::{Fx, Real};
use firmware::model::{P3AT_SH, P3DX_SH, RobotModel};
use proptest::prelude::*;
use proptest::test_runner::{Config, RngSeed};

fn cfg() -> Config {
    Config {
        cases: 400,
        rng_seed: RngSeed::Fixed(0xA701D),
        failure_persistence: None,
        ..Config::default()
    }
}

fn lim<R: Real>() -> Limits<R> {
    Limits::paper()
}

fn gains<R: Real>() -> Gains<R> {
    Gains::paper()
}

fn avoider<R: Real>(model: &RobotModel, n: u8) -> Avoider<R> {
    Avoider::new(model, AvoidConfig::paper(n), gains(), lim())
}

/// Inputs as plain numbers, converted to either type.
#[derive(Debug, Clone)]
struct Scene {
    x: f64,
    y: f64,
    th: f64,
    gx: f64,
    gy: f64,
    vel: f64,
    driven: f64,
    ranges: [Option<f64>; 16],
}

impl Scene {
    fn input<R: Real>(&self, q: impl Fn(f64) -> R) -> AvoidInput<R> {
        AvoidInput {
            pose: Pose {
                x_m: q(self.x),
                y_m: q(self.y),
                th_rad: q(self.th),
            },
            goal: Point {
                x_m: q(self.gx),
                y_m: q(self.gy),
            },
            vel_m_s: q(self.vel),
            range_m: self.ranges.map(|r| r.map(&q)),
            driven_m: q(self.driven),
        }
    }
    fn f32(&self) -> AvoidInput<f32> {
        self.input(|v| v as f32)
    }
    fn fx(&self) -> AvoidInput<Fx> {
        self.input(Fx::from_f64)
    }
    /// The mirror image about the robot's x axis (with the robot at the origin).
    fn mirrored(&self) -> Scene {
        const M: [usize; 16] = [7, 6, 5, 4, 3, 2, 1, 0, 15, 14, 13, 12, 11, 10, 9, 8];
        let mut s = self.clone();
        s.y = -self.y;
        s.th = -self.th;
        s.gy = -self.gy;
        s.ranges = core::array::from_fn(|i| self.ranges[M[i]]);
        s
    }
}

fn arb_range() -> impl Strategy<Value = Option<f64>> {
    prop_oneof![
        1 => Just(None),
        1 => Just(Some(5.0)),
        6 => (0.05f64..4.0).prop_map(Some),
    ]
}

fn arb_scene() -> impl Strategy<Value = Scene> {
    (
        (-1.0f64..1.0, -1.0f64..1.0, -3.1f64..3.1),
        (-4.0f64..4.0, -4.0f64..4.0),
        (0.0f64..0.4, 0.0f64..2.0),
        prop::array::uniform16(arb_range()),
    )
        .prop_map(|((x, y, th), (gx, gy), (vel, driven), ranges)| Scene {
            x,
            y,
            th,
            gx,
            gy,
            vel,
            driven,
            ranges,
        })
}

/// A scene at the origin facing +x with the goal straight ahead at 3 m and one echo.
fn ahead(disc: usize, range: f64) -> Scene {
    let mut ranges = [Some(5.0); 16];
    ranges[disc] = Some(range);
    Scene {
        x: 0.0,
        y: 0.0,
        th: 0.0,
        gx: 3.0,
        gy: 0.0,
        vel: 0.3,
        driven: 1.0,
        ranges,
    }
}

/// GV ("the path to the goal is free") as first written: for every reading, the beam
/// centre's echo and both cone edges' echoes, each tested against the corridor. The
/// controller skips edges that cannot block; its GV must be this, exactly.
fn goal_visible_every_ray<R: Real>(model: &RobotModel, s: &AvoidInput<R>) -> R {
    let c = AvoidConfig::<R>::paper(1);
    let p = go_to_goal(&s.pose, &s.goal, &gains(), &lim());
    if p.dist_m < R::from_milli(300) {
        return R::ONE;
    }
    let mm = |v: i32| R::from_int(v) / R::from_int(1000);
    let half_width = if model.footprint_radius_mm == 0 {
        mm(i32::from(model.footprint_half_width_mm))
    } else {
        mm(i32::from(model.footprint_radius_mm))
    };
    let lat_full = half_width + c.lateral_margin_m;
    let inv_lat = R::ONE / c.lateral_ramp_m;
    let half_beam = R::from_milli(262);
    let (hc, hs) = (half_beam.cos(), half_beam.sin());
    let err = p.heading_err_rad;
    let (ux, uy) = (err.cos(), err.sin());
    let mut blocked = R::ZERO;
    for (sd, range) in model.sonar.iter().zip(&s.range_m) {
        let Some(r) = range.filter(|&r| r < R::from_milli(4900)) else {
            continue;
        };
        let heading = R::from_int(i32::from(sd.heading_deg)) * R::PI / R::from_int(180);
        let (dc, ds) = (heading.cos(), heading.sin());
        let (dx, dy) = (mm(i32::from(sd.x_mm)), mm(i32::from(sd.y_mm)));
        for (cc, ss) in [
            (dc, ds),
            (dc * hc - ds * hs, ds * hc + dc * hs),
            (dc * hc + ds * hs, ds * hc - dc * hs),
        ] {
            let (px, py) = (dx + r * cc, dy + r * ss);
            let along = px * ux + py * uy;
            if along <= R::ZERO || along >= p.dist_m {
                continue;
            }
            let lateral = (px * uy - py * ux).abs();
            let mu = if lateral <= lat_full {
                R::ONE
            } else {
                (R::ONE - (lateral - lat_full) * inv_lat).max(R::ZERO)
            };
            blocked = blocked.max(mu);
        }
    }
    R::ONE - blocked
}

/// The side memberships (left, right) as first written: every reading's distance and the
/// body's outline on its bearing, with no reading skipped. The controller skips readings
/// too far off to count; its memberships must be these, exactly.
fn sides_every_reading<R: Real>(model: &RobotModel, s: &AvoidInput<R>) -> (R, R) {
    let c = AvoidConfig::<R>::paper(1);
    let mm = |v: i32| R::from_int(v) / R::from_int(1000);
    let rect = model.footprint_radius_mm == 0;
    let (half_width, front) = if rect {
        (
            mm(i32::from(model.footprint_half_width_mm)),
            mm(i32::from(model.footprint_half_length_mm)),
        )
    } else {
        let r = mm(i32::from(model.footprint_radius_mm));
        (r, r)
    };
    let inv_side = R::ONE / c.side_ramp_m;
    let side = |discs: &[usize]| {
        let mut m = R::ZERO;
        for &i in discs {
            let Some(r) = s.range_m[i].filter(|&r| r < R::from_milli(4900)) else {
                continue;
            };
            let sd = model.sonar[i];
            let heading = R::from_int(i32::from(sd.heading_deg)) * R::PI / R::from_int(180);
            let px = mm(i32::from(sd.x_mm)) + r * heading.cos();
            let py = mm(i32::from(sd.y_mm)) + r * heading.sin();
            let dist = px.hypot(py);
            let body = if rect {
                let (ux, uy) = if dist > R::ZERO {
                    (px / dist, py / dist)
                } else {
                    (R::ONE, R::ZERO)
                };
                let (cs, sn) = (ux.abs(), uy.abs());
                let by_len = if cs > R::ZERO {
                    front / cs
                } else {
                    front * R::from_int(1000)
                };
                let by_wid = if sn > R::ZERO {
                    half_width / sn
                } else {
                    half_width * R::from_int(1000)
                };
                by_len.min(by_wid)
            } else {
                half_width
            };
            let gap = dist - body;
            let mu = if gap <= c.side_inner_m {
                R::ONE
            } else {
                (R::ONE - (gap - c.side_inner_m) * inv_side).max(R::ZERO)
            };
            m = m.max(mu);
        }
        m
    };
    (side(&LEFT_DISCS), side(&RIGHT_DISCS))
}

proptest! {
    #![proptest_config(Config { cases: 3000, ..cfg() })]

    #[test]
    fn side_memberships_are_those_of_every_reading(s in arb_scene(), at in any::<bool>()) {
        let model = if at { &P3AT_SH } else { &P3DX_SH };
        let (x, y) = sides_every_reading(model, &s.fx());
        let all = avoider::<Fx>(model, 1).step_exhaustive(&s.fx());
        prop_assert_eq!((all.mu.left, all.mu.right), (Some(x), Some(y)));
        // The tick's own step works them out only where a rule needs them, the same.
        let out = avoider::<Fx>(model, 1).step(&s.fx());
        prop_assert!(out.mu.left.is_none_or(|l| l == x) && out.mu.right.is_none_or(|r| r == y));
        let (x, y) = sides_every_reading(model, &s.f32());
        let all = avoider::<f32>(model, 1).step_exhaustive(&s.f32());
        prop_assert_eq!((all.mu.left, all.mu.right), (Some(x), Some(y)));
        let out = avoider::<f32>(model, 1).step(&s.f32());
        prop_assert!(out.mu.left.is_none_or(|l| l == x) && out.mu.right.is_none_or(|r| r == y));
    }

    #[test]
    fn goal_visible_is_that_of_every_ray(s in arb_scene(), at in any::<bool>()) {
        let model = if at { &P3AT_SH } else { &P3DX_SH };
        let gv = goal_visible_every_ray(model, &s.fx());
        let all = avoider::<Fx>(model, 1).step_exhaustive(&s.fx());
        prop_assert_eq!(all.mu.goal_visible, Some(gv));
        let out = avoider::<Fx>(model, 1).step(&s.fx());
        prop_assert!(out.mu.goal_visible.is_none_or(|g| g == gv));
        let gv = goal_visible_every_ray(model, &s.f32());
        let all = avoider::<f32>(model, 1).step_exhaustive(&s.f32());
        prop_assert_eq!(all.mu.goal_visible, Some(gv));
        let out = avoider::<f32>(model, 1).step(&s.f32());
        prop_assert!(out.mu.goal_visible.is_none_or(|g| g == gv));
    }
}

/// A scene on the open road: the goal within 15° of the heading, and the front discs
/// (with a sixth of the scenes anything) no echo, unknown, or far.
fn arb_open_scene() -> impl Strategy<Value = Scene> {
    (arb_scene(), -0.26f64..0.26, 0.3f64..4.0, 0usize..6).prop_map(|(s, bearing, dist, k)| {
        let mut s = s;
        s.gx = s.x + dist * (s.th + bearing).cos();
        s.gy = s.y + dist * (s.th + bearing).sin();
        if k > 0 {
            for i in 1..=6 {
                s.ranges[i] = s.ranges[i].map(|r| if r < 2.5 { 5.0 } else { r });
            }
        }
        s
    })
}

/// Both kinds of scene, and both kinds of step through a sequence of them, for the
/// state the avoider carries from tick to tick (side, hysteresis, long way).
fn compare_lazy<R: Real + core::fmt::Debug>(
    model: &RobotModel,
    scenes: &[Scene],
    q: impl Fn(&Scene) -> AvoidInput<R>,
) -> Result<(), TestCaseError> {
    let (mut lazy, mut all) = (avoider::<R>(model, 2), avoider::<R>(model, 2));
    for s in scenes {
        let (a, b) = (lazy.step(&q(s)), all.step_exhaustive(&q(s)));
        let same_where_worked_out = |x: Option<R>, y: Option<R>| x.is_none() || x == y;
        prop_assert!(
            same_where_worked_out(a.mu.left, b.mu.left),
            "{:?} {:?}",
            a,
            b
        );
        prop_assert!(
            same_where_worked_out(a.mu.right, b.mu.right),
            "{:?} {:?}",
            a,
            b
        );
        prop_assert!(same_where_worked_out(a.mu.goal_visible, b.mu.goal_visible));
        let mut a = a;
        (a.mu.left, a.mu.right, a.mu.goal_visible) = (b.mu.left, b.mu.right, b.mu.goal_visible);
        prop_assert_eq!(a, b);
    }
    Ok(())
}

proptest! {
    #![proptest_config(cfg())]

    /// What `step` leaves unworked changes nothing: command, rules, memberships and
    /// state are those of `step_exhaustive`, bit for bit, in float and fixed point.
    #[test]
    fn unworked_memberships_change_nothing(
        scenes in prop::collection::vec(prop_oneof![arb_scene(), arb_open_scene()], 12),
        at in any::<bool>(),
    ) {
        let model = if at { &P3AT_SH } else { &P3DX_SH };
        compare_lazy::<Fx>(model, &scenes, Scene::fx)?;
        compare_lazy::<f32>(model, &scenes, Scene::f32)?;
    }
}

/// And `step` does leave memberships unworked on the open road (the test above is not
/// comparing two exhaustive steps).
#[test]
fn open_road_skips_memberships() {
    let mut free = ahead(3, 5.0);
    free.ranges = [Some(5.0); 16];
    let out = avoider::<Fx>(&P3DX_SH, 1).step(&free.fx());
    assert_eq!(
        (out.mu.left, out.mu.right, out.mu.goal_visible),
        (None, None, None)
    );
    let all = avoider::<Fx>(&P3DX_SH, 1).step_exhaustive(&free.fx());
    assert_eq!(all.mu.goal_visible, Some(Fx::ONE));
    assert_eq!(out.cmd, all.cmd);
}

/// Turning toward a side with a disc of no reading (a lost SIP's, on a bad line) is a
/// crawl, as with a central disc unknown: the side discs are what would see a box corner
/// the turn sweeps toward. Turning the other way, or with every reading in, is not.
#[test]
fn turning_toward_an_unknown_side_is_a_crawl() {
    // The goal 45° to the right or left, nothing in sight.
    let toward = |gy: f64, unknown: usize| {
        let mut s = ahead(3, 5.0);
        (s.gx, s.gy) = (2.0, gy);
        s.ranges[unknown] = None;
        s
    };
    for (gy, disc, crawl) in [
        (-2.0, 7, true),
        (-2.0, 6, true),
        (2.0, 0, true),
        (2.0, 1, true),
        (-2.0, 0, false),
        (2.0, 7, false),
        (-2.0, 15, false),
    ] {
        let s = toward(gy, disc);
        let f = avoider::<f32>(&P3DX_SH, 1).step(&s.f32()).cmd;
        let x = avoider::<Fx>(&P3DX_SH, 1).step(&s.fx()).cmd;
        assert!(
            f.rot_vel_rad_s * gy as f32 > 0.0,
            "turns toward the goal: {f:?}"
        );
        if crawl {
            assert!(
                f.vel_m_s <= 0.1 + 1e-6 && x.vel_m_s <= Fx::from_milli(100),
                "{gy} {disc}: {f:?} {x:?}"
            );
        } else {
            assert!(
                f.vel_m_s > 0.2 && x.vel_m_s > Fx::from_milli(200),
                "{gy} {disc}: {f:?} {x:?}"
            );
        }
    }
}

proptest! {
    #![proptest_config(cfg())]

    #[test]
    fn commands_within_limits(s in arb_scene(), n in 1u8..4, at in any::<bool>()) {
        let model = if at { &P3AT_SH } else { &P3DX_SH };
        let out = avoider::<f32>(model, n).step(&s.f32());
        prop_assert!(out.cmd.vel_m_s >= 0.0 && out.cmd.vel_m_s <= 0.4 + 1e-6, "{:?}", out.cmd);
        prop_assert!(out.cmd.rot_vel_rad_s.abs() <= 1.0 + 1e-6);
        prop_assert!((out.rules.iter().sum::<f32>() - 1.0).abs() < 1e-4, "rules {:?}", out.rules);
        let x = avoider::<Fx>(model, n).step(&s.fx());
        prop_assert!(x.cmd.vel_m_s >= Fx(0) && x.cmd.vel_m_s <= Fx::from_milli(400));
        prop_assert!(x.cmd.rot_vel_rad_s.abs() <= Fx::from_milli(1000));
    }

    /// Goal straight ahead, one obstacle in the front corridor: the nearer it is, the
    /// lower the speed and the harder the turn.
    #[test]
    fn nearer_obstacles_never_give_more_speed_or_less_turn(
        disc in prop::sample::select(vec![2usize, 3, 4, 5]),
        far in 0.2f64..3.0,
        closer in 0.01f64..1.0,
    ) {
        let near = (far - closer).max(0.05);
        let a = avoider::<f32>(&P3DX_SH, 1).step(&ahead(disc, far).f32());
        let b = avoider::<f32>(&P3DX_SH, 1).step(&ahead(disc, near).f32());
        prop_assert!(b.cmd.vel_m_s <= a.cmd.vel_m_s + 1e-6, "far {far} {:?} near {near} {:?}", a.cmd, b.cmd);
        prop_assert!(b.cmd.rot_vel_rad_s.abs() + 1e-6 >= a.cmd.rot_vel_rad_s.abs(), "far {:?} near {:?}", a, b);
    }

    /// Mirror the scene: the same speed and the opposite turn, unless the scene is a tie
    /// that the keep-right rule broke (both choose Right).
    #[test]
    fn mirror_symmetry(s in arb_scene()) {
        let s = Scene { x: 0.0, y: 0.0, th: 0.0, ..s };
        let a = avoider::<f32>(&P3DX_SH, 2).step(&s.f32());
        let b = avoider::<f32>(&P3DX_SH, 2).step(&s.mirrored().f32());
        let tie_break = a.side == Some(Side::Right) && b.side == Some(Side::Right);
        // P control at exactly ±π has no mirror (wrap_angle picks +π).
        let at_pi = (a.p.heading_err_rad.abs() - core::f32::consts::PI).abs() < 1e-3;
        if !tie_break && !at_pi {
            prop_assert!((a.cmd.vel_m_s - b.cmd.vel_m_s).abs() < 1e-4, "{:?} {:?}", a, b);
            prop_assert!((a.cmd.rot_vel_rad_s + b.cmd.rot_vel_rad_s).abs() < 1e-4, "{:?} {:?}", a, b);
        }
    }

    /// An echo inside the stop region (within the standstill margin ahead of the body, in
    /// the corridor) gives zero forward speed, whatever else the scene holds.
    #[test]
    fn stop_region_gives_zero_speed(s in arb_scene(), disc in prop::sample::select(vec![3usize, 4]), r in 0.0f64..0.2) {
        let mut s = s;
        // Disc 3/4 sit 166 mm ahead of the centre; the body front is 250 mm: an echo at
        // range r is r − 0.084 m ahead of the body, inside the 0.15 m margin.
        s.ranges[disc] = Some(r);
        let out = avoider::<f32>(&P3DX_SH, 1).step(&s.f32());
        prop_assert_eq!(out.cmd.vel_m_s, 0.0);
        let x = avoider::<Fx>(&P3DX_SH, 1).step(&s.fx());
        prop_assert_eq!(x.cmd.vel_m_s, Fx(0));
    }

    /// An obstacle first seen at the region's edge leaves room to stop: the stopping
    /// distance (latency, braking, closing robots) fits inside the region's full-depth
    /// boundary, and the governor's speed can always stop within the clearance.
    #[test]
    fn stopping_margin(v in 0.0f64..0.4, clear in 0.0f64..3.0) {
        let a = avoider::<f32>(&P3DX_SH, 1);
        let c = a.config();
        let (t, b, k) = (f64::from(c.latency_s), f64::from(c.brake_m_s2), f64::from(c.closing_factor));
        let stop = k * (v * t + v * v / (2.0 * b));
        let inner = f64::from(a.front_inner_m(v as f32));
        prop_assert!(inner >= stop + f64::from(c.front_margin_m) - 1e-5);
        let g = f64::from(a.governor_m_s(clear as f32));
        prop_assert!(k * (g * t + g * g / (2.0 * b)) <= (clear - f64::from(c.front_margin_m)).max(0.0) + 1e-4);
    }

    #[test]
    fn fixed_point_agrees_with_float(s in arb_scene(), n in 1u8..4, at in any::<bool>()) {
        let model = if at { &P3AT_SH } else { &P3DX_SH };
        let f = avoider::<f32>(model, n).step(&s.f32());
        let x = avoider::<Fx>(model, n).step(&s.fx());
        // Discrete decisions (side, tie) must agree for the outputs to; report otherwise.
        prop_assert_eq!(f.side, x.side);
        let dv = (f64::from(f.cmd.vel_m_s) - x.cmd.vel_m_s.to_f64()).abs();
        let dw = (f64::from(f.cmd.rot_vel_rad_s) - x.cmd.rot_vel_rad_s.to_f64()).abs();
        prop_assert!(dv <= 0.002, "v: {} vs {:?}", f.cmd.vel_m_s, x.cmd.vel_m_s);
        prop_assert!(dw <= 0.2f64.to_radians(), "w: {} vs {:?}", f.cmd.rot_vel_rad_s, x.cmd.rot_vel_rad_s);
    }
}

#[test]
fn crisp_table_where_memberships_are_full() {
    let mut a = avoider::<f32>(&P3DX_SH, 2);
    // Nothing around, goal ahead: rule 1 (FOx & TPo), pure P control.
    let free = ahead(3, 5.0);
    let out = a.step(&free.f32());
    assert_eq!(out.rules[0], 1.0);
    assert_eq!(out.cmd, out.p.cmd);
    // A wall dead ahead at 0.5 m, sides free, goal behind it: rule 7, the robot's speed
    // offset (0.015 m/s × 2) capped by the governor, and a NewWay turn.
    let mut wall = ahead(3, 0.5);
    wall.ranges[4] = Some(0.5);
    let out = avoider::<f32>(&P3DX_SH, 2).step(&wall.f32());
    assert_eq!(out.mu.front, 1.0);
    assert_eq!(out.mu.goal_visible, Some(0.0));
    assert_eq!(out.rules[6], 1.0, "{:?}", out);
    assert!(out.cmd.vel_m_s <= 0.030 + 1e-6);
    assert!(out.cmd.rot_vel_rad_s.abs() > 0.3, "{:?}", out);
    // Exactly symmetric: keep right (a negative turn).
    assert_eq!(out.side, Some(Side::Right));
    assert!(out.cmd.rot_vel_rad_s < 0.0);
    // A U-shape: front, left and right all blocked: rule 5, turn in place.
    let mut u = wall.clone();
    for i in [0, 1, 6, 7, 14, 15, 8, 9] {
        u.ranges[i] = Some(0.15);
    }
    let out = avoider::<f32>(&P3DX_SH, 2).step(&u.f32());
    assert_eq!(out.rules[4], 1.0, "{:?}", out);
    assert_eq!(out.cmd.vel_m_s, 0.0);
    assert_eq!(out.cmd.rot_vel_rad_s.abs(), 1.0);
    // Start, goal to the left, left side blocked, front free: rule 6, the long way round.
    let mut s = ahead(3, 5.0);
    s.gx = 0.0;
    s.gy = 3.0;
    s.driven = 0.0;
    s.ranges[0] = Some(0.1);
    s.ranges[15] = Some(0.1);
    let out = avoider::<f32>(&P3DX_SH, 2).step(&s.f32());
    assert_eq!(out.rules[5], 1.0, "{:?}", out);
    assert!(
        out.cmd.rot_vel_rad_s < 0.0,
        "turns right to reach a goal on the left"
    );
    // Not the start any more: rule 3 (go straight) or 4.
    s.driven = 1.0;
    let out = avoider::<f32>(&P3DX_SH, 2).step(&s.f32());
    assert!(out.rules[2] + out.rules[3] > 0.999, "{:?}", out);
}

#[test]
fn held_side_stops_dithering() {
    // An obstacle slightly right, then slightly left of the axis: the side chosen first
    // is kept while the avoidance lasts.
    let mut a = avoider::<f32>(&P3DX_SH, 1);
    let first = a.step(&ahead(4, 0.8).f32());
    let second = a.step(&ahead(3, 0.8).f32());
    assert_eq!(first.side, second.side);
    let fresh = avoider::<f32>(&P3DX_SH, 1).step(&ahead(3, 0.8).f32());
    assert_ne!(fresh.side, first.side);
}
