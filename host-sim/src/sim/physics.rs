//! The Pioneers' physics: wheels ramped by the simulated controller, bodies moved and
//! stopped at contact (a contact lasts until 1 cm clear), odometry with its noise, arrival.

use super::*;

/// Robot pairs whose bounding circles are less than this apart are always measured for the
/// report's smallest clearance (farther pairs cannot be in contact before they are).
pub(super) const CLEARANCE_REACH_M: f64 = 1.2;

impl Sim {
    // (Physics, sonar, broadcasts and the neighbour lists are each a function of their
    // own, not inlined into `step`: a change in one then leaves the others' code as it
    // was, and profiles name them.)
    #[inline(never)]
    pub(super) fn physics(&mut self, now: Instant, dt: f64, t_s: f64) {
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
    pub(super) fn clearance_within(&mut self, i: usize, reach: f64) -> f64 {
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
}
