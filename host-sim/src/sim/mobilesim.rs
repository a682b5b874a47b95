//! What the simulation does for a client that takes it for MobileSim: the laser scan cast
//! after every SIP, and the simulator requests (SIM_SET_POSE, SIM_RESET, SIM_STAT,
//! SIM_MESSAGE, SIM_EXIT) carried out on the true pose.

use super::*;
use crate::mobilesim::{NO_ECHO_MM, SimRequest, Timing};

/// The laser sees this far (an LMS-200's absolute maximum, 32 m).
pub(super) const LASER_REACH_M: f64 = 32.0;

impl Sim {
    /// Carry out robot `i`'s simulator requests.
    pub(super) fn simulator_requests(&mut self, i: usize) {
        for request in self.robots[i].pioneer.take_requests() {
            match request {
                SimRequest::SetPose { x_mm, y_mm, th_deg } => {
                    let pose = (
                        f64::from(x_mm) / 1000.0,
                        f64::from(y_mm) / 1000.0,
                        crate::arcos::wrap(f64::from(th_deg).to_radians()),
                    );
                    self.teleport(i, pose);
                    self.robots[i].pioneer.mark_moved();
                }
                SimRequest::Reset => {
                    let start = self.robots[i].start;
                    self.teleport(i, start);
                    self.robots[i].pioneer.reset_odometry();
                }
                SimRequest::StatOnce => {
                    let (pose, timing) = (self.robots[i].pose, self.timing());
                    self.robots[i].pioneer.emit_simstat(pose, timing);
                }
                SimRequest::Message(text) => self.messages.push((self.robots[i].id, text)),
                SimRequest::Exit(code) => {
                    self.exit_code.get_or_insert(code);
                }
            }
        }
    }

    /// SIMSTAT's timing: 10 ms of simulated time per step, at the wall speed asked for.
    pub(super) fn timing(&self) -> Timing {
        let real = (STEP_MS as f64 / self.wall_speed.max(1e-3)).round();
        Timing {
            sim_interval_ms: STEP_MS as u16,
            real_interval_ms: real.clamp(0.0, f64::from(u16::MAX)) as u16,
        }
    }

    /// Put robot `i` at `pose` (a simulator's command: it may overlap something, as in
    /// MobileSim; the next move that would still touch is blocked).
    fn teleport(&mut self, i: usize, pose: (f64, f64, f64)) {
        let (x0, y0, _) = self.robots[i].pose;
        self.robots[i].pose = pose;
        self.robots[i].reached_at = None;
        self.robots[i].far_until_path_m = f64::NEG_INFINITY;
        self.shapes[i] = self.shape_of(i, pose);
        self.bounds[i] = self.shapes[i].bound();
        self.next_shapes[i] = self.shapes[i].clone();
        self.next_bounds[i] = self.bounds[i];
        // The neighbour lists are remade once anyone has moved their margin: this jump
        // counts as a move.
        self.neighbours.moved_m += (pose.0 - x0).hypot(pose.1 - y0) + 1.0;
    }

    /// Cast robot `i`'s laser scan (its settings, from its mount) at the obstacles and the
    /// other robots, and append it to the controller's output.
    pub(super) fn laser_scan(&mut self, i: usize) {
        let Some(&(mount, settings)) = self.robots[i].pioneer.laser_on() else {
            return;
        };
        let (x, y, th) = self.robots[i].pose;
        let (s, c) = th.sin_cos();
        let o = V2::new(
            x + (mount.x_mm * c - mount.y_mm * s) / 1000.0,
            y + (mount.x_mm * s + mount.y_mm * c) / 1000.0,
        );
        let axis = th + mount.th_deg.to_radians();
        let n = settings.readings;
        let dirs: Vec<V2> = (0..n)
            .map(|k| {
                let (s, c) = (axis + settings.bearing_deg(k).to_radians()).sin_cos();
                V2::new(c, s)
            })
            .collect();
        // Reading k looks at start + dir · inc · k from the axis.
        let start = f64::from(settings.start_deg).to_radians();
        let dir = if settings.end_deg < settings.start_deg {
            -1.0
        } else {
            1.0
        };
        let inc = (f64::from(settings.inc_cdeg) / 100.0).to_radians();
        let mut best = vec![f64::INFINITY; n];
        let others = self
            .shapes
            .iter()
            .enumerate()
            .filter(|&(j, _)| j != i)
            .map(|(_, s)| s);
        for shape in self.obstacles.iter().chain(others) {
            let (centre, r) = shape.bound();
            let oc = centre.sub(o);
            let d = oc.dot(oc).sqrt();
            if d - r > LASER_REACH_M {
                continue;
            }
            // Only the readings whose bearing is within the bounding circle's angular
            // half-width of its centre can hit (all of them from inside it): a map of
            // thousands of points costs each point a few readings, not the whole scan.
            let mut cast = |k: usize| {
                if let Some(t) = shape.ray(o, dirs[k])
                    && t < best[k]
                {
                    best[k] = t;
                }
            };
            if d <= r || inc <= 0.0 {
                (0..n).for_each(&mut cast);
                continue;
            }
            let half = (r / d).asin() + 1e-9;
            let along = (dir * (oc.y.atan2(oc.x) - axis - start)).rem_euclid(std::f64::consts::TAU);
            for centre_k in [along, along - std::f64::consts::TAU] {
                let lo = ((centre_k - half) / inc).ceil().max(0.0);
                let hi = ((centre_k + half) / inc).floor().min(n as f64 - 1.0);
                if lo <= hi {
                    (lo as usize..=hi as usize).for_each(&mut cast);
                }
            }
        }
        let sigma = self.scenario.noise.laser_sigma_m;
        let ranges: Vec<u16> = best
            .iter()
            .map(|&t| {
                if t > LASER_REACH_M {
                    return NO_ECHO_MM;
                }
                let t = if sigma > 0.0 {
                    t + sigma * gaussian(&mut self.laser_rng)
                } else {
                    t
                };
                (t.max(0.0) * 1000.0).round().min(f64::from(NO_ECHO_MM - 1)) as u16
            })
            .collect();
        let reflect = vec![0u8; ranges.len()];
        self.robots[i].pioneer.emit_scan(&ranges, &reflect);
    }
}

/// A standard normal sample (Box–Muller).
fn gaussian(rng: &mut ChaCha8Rng) -> f64 {
    let u1: f64 = rng.gen_range(f64::EPSILON..1.0);
    let u2: f64 = rng.r#gen();
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}
