//! Go-to-goal P control and hand-position control (paper §III-B, §III-C), generic over
//! [`Real`] so the same code runs in `f32` and in Q16.16 fixed point. SI units: m, rad, s.

use crate::math::Real;

/// A pose in the world frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose<R> {
    /// m.
    pub x_m: R,
    /// m.
    pub y_m: R,
    /// rad, counter-clockwise from +x.
    pub th_rad: R,
}

/// A point in the world frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Point<R> {
    /// m.
    pub x_m: R,
    /// m.
    pub y_m: R,
}

/// Velocity and acceleration limits (the model's, or lower operating limits).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Limits<R> {
    /// Maximum forward speed, m/s.
    pub vel_max_m_s: R,
    /// Maximum turn rate, rad/s.
    pub rot_vel_max_rad_s: R,
    /// Translational acceleration, m/s².
    pub accel_m_s2: R,
    /// Translational deceleration, m/s².
    pub decel_m_s2: R,
    /// Rotational acceleration (and deceleration), rad/s².
    pub rot_accel_rad_s2: R,
}

impl<R: Real> Limits<R> {
    /// The operating limits of the paper's experiments on a P3-DX: 0.4 m/s, 1 rad/s,
    /// 0.3 / 0.6 m/s² and 1.7 rad/s² (the robot's own ramps).
    pub fn paper() -> Self {
        Limits {
            vel_max_m_s: R::from_milli(400),
            rot_vel_max_rad_s: R::from_milli(1000),
            accel_m_s2: R::from_milli(300),
            decel_m_s2: R::from_milli(600),
            rot_accel_rad_s2: R::from_milli(1700),
        }
    }
}

/// P-controller gains.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Gains<R> {
    /// k_v, 1/s.
    pub k_v: R,
    /// k_ω, 1/s.
    pub k_w: R,
}

impl<R: Real> Gains<R> {
    /// The gains used for the paper's experiments: k_v 0.5, k_ω 1.5.
    pub fn paper() -> Self {
        Gains {
            k_v: R::from_milli(500),
            k_w: R::from_milli(1500),
        }
    }
}

/// A velocity command.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Twist<R> {
    /// Forward speed, m/s.
    pub vel_m_s: R,
    /// Turn rate, rad/s, counter-clockwise.
    pub rot_vel_rad_s: R,
}

impl<R: Real> Twist<R> {
    /// Standing still.
    pub fn zero() -> Self {
        Twist {
            vel_m_s: R::ZERO,
            rot_vel_rad_s: R::ZERO,
        }
    }
}

/// The P law's terms, for inspection and logging.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PTerms<R> {
    /// Δr: distance to the goal, m.
    pub dist_m: R,
    /// Bearing of the goal in the world frame, rad.
    pub goal_bearing_rad: R,
    /// Δθ: heading error, wrapped to (−π, π], rad.
    pub heading_err_rad: R,
    /// The saturated command.
    pub cmd: Twist<R>,
}

/// The paper's go-to-goal law: `Δθ = atan2(dy, dx) − θ`, `Δr = |d|`,
/// `v = k_v Δr cos Δθ`, `ω = k_ω Δθ`, saturated to the limits. The forward speed is kept
/// at or above zero: with the goal behind, the robot turns in place rather than reversing
/// into what its front sonars cannot see.
pub fn go_to_goal<R: Real>(
    pose: &Pose<R>,
    goal: &Point<R>,
    gains: &Gains<R>,
    lim: &Limits<R>,
) -> PTerms<R> {
    let dx = goal.x_m - pose.x_m;
    let dy = goal.y_m - pose.y_m;
    let dist_m = dx.hypot(dy);
    let goal_bearing_rad = dy.atan2(dx);
    let heading_err_rad = (goal_bearing_rad - pose.th_rad).wrap_angle();
    let v = gains.k_v * dist_m * heading_err_rad.cos();
    let w = gains.k_w * heading_err_rad;
    PTerms {
        dist_m,
        goal_bearing_rad,
        heading_err_rad,
        cmd: saturate(
            Twist {
                vel_m_s: v,
                rot_vel_rad_s: w,
            },
            lim,
        ),
    }
}

/// Clamp a command to the limits (forward speed to `[0, vel_max]`).
pub fn saturate<R: Real>(t: Twist<R>, lim: &Limits<R>) -> Twist<R> {
    Twist {
        vel_m_s: t.vel_m_s.clamp(R::ZERO, lim.vel_max_m_s),
        rot_vel_rad_s: t
            .rot_vel_rad_s
            .clamp(-lim.rot_vel_max_rad_s, lim.rot_vel_max_rad_s),
    }
}

/// Limits how fast the command changes (the robot's own ramps, applied on our side so
/// the command stream is one the robot can follow).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RateLimiter<R> {
    last: Twist<R>,
}

impl<R: Real> RateLimiter<R> {
    /// Start from standstill.
    pub fn new() -> Self {
        RateLimiter {
            last: Twist::zero(),
        }
    }

    /// Return the last output.
    pub fn last(&self) -> Twist<R> {
        self.last
    }

    /// Reset to a measured velocity (after a fault or reconnection).
    pub fn reset(&mut self, to: Twist<R>) {
        self.last = to;
    }

    /// Move toward `target` by at most the accelerations over `dt_s`. Slowing down is
    /// never limited below the deceleration, and an exact zero target (a stop) is taken
    /// at once: braking is the robot's job, and it is faster at it than a ramp here.
    pub fn step(&mut self, target: Twist<R>, dt_s: R, lim: &Limits<R>) -> Twist<R> {
        let v0 = self.last.vel_m_s;
        let v = if target.vel_m_s == R::ZERO {
            R::ZERO
        } else if target.vel_m_s > v0 {
            target.vel_m_s.min(v0 + lim.accel_m_s2 * dt_s)
        } else {
            target.vel_m_s.max(v0 - lim.decel_m_s2 * dt_s)
        };
        let w0 = self.last.rot_vel_rad_s;
        let dw = lim.rot_accel_rad_s2 * dt_s;
        let w = target.rot_vel_rad_s.clamp(w0 - dw, w0 + dw);
        self.last = Twist {
            vel_m_s: v,
            rot_vel_rad_s: w,
        };
        self.last
    }
}

impl<R: Real> Default for RateLimiter<R> {
    fn default() -> Self {
        Self::new()
    }
}

/// Arrival with hysteresis: arrived once within `tol_in`, no longer arrived beyond
/// `tol_out`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Arrival<R> {
    /// Distance that counts as arrived, m.
    pub tol_in_m: R,
    /// Distance that cancels arrival, m.
    pub tol_out_m: R,
    arrived: bool,
}

impl<R: Real> Arrival<R> {
    /// Make a detector.
    pub fn new(tol_in_m: R, tol_out_m: R) -> Self {
        Arrival {
            tol_in_m,
            tol_out_m,
            arrived: false,
        }
    }

    /// Feed the distance to the goal; return whether the robot counts as arrived.
    pub fn update(&mut self, dist_m: R) -> bool {
        if self.arrived {
            self.arrived = dist_m <= self.tol_out_m;
        } else {
            self.arrived = dist_m <= self.tol_in_m;
        }
        self.arrived
    }

    /// Return the current state.
    pub fn arrived(&self) -> bool {
        self.arrived
    }
}

/// The hand point `h = r + L (cos θ, sin θ)` (eq. 3).
pub fn hand_point<R: Real>(pose: &Pose<R>, hand_m: R) -> Point<R> {
    Point {
        x_m: pose.x_m + hand_m * pose.th_rad.cos(),
        y_m: pose.y_m + hand_m * pose.th_rad.sin(),
    }
}

/// The input transform of eq. 5: the (v, ω) that moves the hand point with velocity
/// `u`, so that `ḣ = u` (eq. 6). Not saturated; see [`saturate_hand`].
pub fn hand_input_transform<R: Real>(th_rad: R, u: Point<R>, hand_m: R) -> Twist<R> {
    let (c, s) = (th_rad.cos(), th_rad.sin());
    Twist {
        vel_m_s: c * u.x_m + s * u.y_m,
        rot_vel_rad_s: (c * u.y_m - s * u.x_m) / hand_m,
    }
}

/// Saturate a hand-control command by scaling both parts together, so the hand keeps
/// its direction of motion (and reversing is allowed: a hand point is holonomic).
pub fn saturate_hand<R: Real>(t: Twist<R>, lim: &Limits<R>) -> Twist<R> {
    let mut scale = R::ONE;
    let v = t.vel_m_s.abs();
    let w = t.rot_vel_rad_s.abs();
    if v > lim.vel_max_m_s {
        scale = scale.min(lim.vel_max_m_s / v);
    }
    if w > lim.rot_vel_max_rad_s {
        scale = scale.min(lim.rot_vel_max_rad_s / w);
    }
    Twist {
        vel_m_s: t.vel_m_s * scale,
        rot_vel_rad_s: t.rot_vel_rad_s * scale,
    }
}

#[cfg(test)]
mod test {
    use super::*;
    use crate::math::Fx;

    fn lim() -> Limits<f32> {
        Limits {
            vel_max_m_s: 0.4,
            rot_vel_max_rad_s: 1.0,
            accel_m_s2: 0.3,
            decel_m_s2: 0.6,
            rot_accel_rad_s2: 1.7,
        }
    }

    #[test]
    fn p_law_matches_the_paper() {
        let pose = Pose {
            x_m: 0.0,
            y_m: 0.0,
            th_rad: 0.0,
        };
        let gains = Gains { k_v: 0.5, k_w: 1.5 };
        let big = Limits {
            vel_max_m_s: 10.0,
            rot_vel_max_rad_s: 10.0,
            ..lim()
        };
        let t = go_to_goal(&pose, &Point { x_m: 0.6, y_m: 0.3 }, &gains, &big);
        let dth = 0.3f32.atan2(0.6);
        assert!((t.dist_m - 0.6708).abs() < 1e-4);
        assert!((t.cmd.vel_m_s - 0.5 * 0.6708 * dth.cos()).abs() < 1e-4);
        assert!((t.cmd.rot_vel_rad_s - 1.5 * dth).abs() < 1e-5);
        // Angle wrapping: heading 170°, goal at −170° is a 20° left turn, not 340° right.
        let pose = Pose {
            x_m: 0.0,
            y_m: 0.0,
            th_rad: 170f32.to_radians(),
        };
        let g = Point {
            x_m: -1.0,
            y_m: -(10f32.to_radians().tan()),
        };
        let t = go_to_goal(&pose, &g, &gains, &big);
        assert!(
            (t.heading_err_rad - 20f32.to_radians()).abs() < 1e-4,
            "{}",
            t.heading_err_rad
        );
        // Saturation and no reversing.
        let t = go_to_goal(
            &Pose {
                x_m: 0.0,
                y_m: 0.0,
                th_rad: 0.0,
            },
            &Point {
                x_m: -5.0,
                y_m: 0.1,
            },
            &gains,
            &lim(),
        );
        assert_eq!(t.cmd.vel_m_s, 0.0);
        assert!(t.cmd.rot_vel_rad_s <= 1.0);
    }

    #[test]
    fn rate_limiter_follows_the_ramps() {
        let mut r = RateLimiter::new();
        let target = Twist {
            vel_m_s: 0.4,
            rot_vel_rad_s: 1.0,
        };
        let a = r.step(target, 0.1, &lim());
        assert!((a.vel_m_s - 0.03).abs() < 1e-6 && (a.rot_vel_rad_s - 0.17).abs() < 1e-6);
        for _ in 0..30 {
            r.step(target, 0.1, &lim());
        }
        assert_eq!(r.last(), target);
        let b = r.step(
            Twist {
                vel_m_s: 0.1,
                rot_vel_rad_s: 1.0,
            },
            0.1,
            &lim(),
        );
        assert!((b.vel_m_s - 0.34).abs() < 1e-6);
        assert_eq!(r.step(Twist::zero(), 0.1, &lim()).vel_m_s, 0.0);
    }

    #[test]
    fn arrival_hysteresis() {
        let mut a = Arrival::new(0.05f32, 0.09);
        assert!(!a.update(0.06));
        assert!(a.update(0.049));
        assert!(a.update(0.08));
        assert!(!a.update(0.091));
        assert!(!a.update(0.06));
    }

    /// The hand point follows ḣ = u under the eq. 5 transform (integrated unicycle).
    #[test]
    fn hand_point_is_a_single_integrator() {
        let l = 0.1f32;
        let mut pose = Pose {
            x_m: 1.0,
            y_m: 5.0,
            th_rad: 0.0,
        };
        let u = Point {
            x_m: -0.05,
            y_m: 0.08,
        };
        let h0 = hand_point(&pose, l);
        let dt = 0.001;
        for _ in 0..2000 {
            let t = hand_input_transform(pose.th_rad, u, l);
            pose.x_m += t.vel_m_s * pose.th_rad.cos() * dt;
            pose.y_m += t.vel_m_s * pose.th_rad.sin() * dt;
            pose.th_rad += t.rot_vel_rad_s * dt;
        }
        let h = hand_point(&pose, l);
        assert!((h.x_m - (h0.x_m + u.x_m * 2.0)).abs() < 1e-3, "{h:?}");
        assert!((h.y_m - (h0.y_m + u.y_m * 2.0)).abs() < 1e-3, "{h:?}");
    }

    #[test]
    fn fixed_point_p_law_agrees_with_float() {
        let gf = Gains {
            k_v: 0.5f32,
            k_w: 1.5,
        };
        let gx = Gains {
            k_v: Fx::from_milli(500),
            k_w: Fx::from_milli(1500),
        };
        let lf = lim();
        let lx = Limits::<Fx>::paper();
        for i in 0..400 {
            let a = i as f64 * 0.0157;
            let (px, py, th) = (a.cos() * 2.0, a.sin() * 1.3, a * 3.1);
            let (gx_, gy_) = (0.5 - a.sin(), 1.9 + a.cos() * 0.2);
            let f = go_to_goal(
                &Pose {
                    x_m: px as f32,
                    y_m: py as f32,
                    th_rad: th as f32,
                },
                &Point {
                    x_m: gx_ as f32,
                    y_m: gy_ as f32,
                },
                &gf,
                &lf,
            );
            let q = |v: f64| Fx::from_f64(v);
            let x = go_to_goal(
                &Pose {
                    x_m: q(px),
                    y_m: q(py),
                    th_rad: q(th),
                },
                &Point {
                    x_m: q(gx_),
                    y_m: q(gy_),
                },
                &gx,
                &lx,
            );
            let dv = (f64::from(f.cmd.vel_m_s) - x.cmd.vel_m_s.to_f64()).abs();
            let dw = (f64::from(f.cmd.rot_vel_rad_s) - x.cmd.rot_vel_rad_s.to_f64()).abs();
            assert!(dv < 0.002, "v differs by {dv} m/s");
            assert!(dw < 0.2f64.to_radians(), "ω differs by {dw} rad/s");
        }
    }
}
