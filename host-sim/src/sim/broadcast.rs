//! The radio fan-out: a robot's frame sent to every receiver in range, with latency,
//! jitter, loss and duplicates drawn from the simulation's one random stream.

use super::*;

/// `q.ceil().max(0.0) as u64` without a call to `ceil` (one per copy of every frame): the
/// truncation, plus one if that was below `q` (0 for NaN, saturating above `u64::MAX`).
#[inline]
pub(super) fn ceil_u64(q: f64) -> u64 {
    let t = q as u64;
    if (t as f64) < q {
        t.saturating_add(1)
    } else {
        t
    }
}

/// A copy of a frame arrives `ceil((latency + jitter) / step)` steps after it was sent (at
/// least one), its jitter drawn uniformly from [0, `jitter_ms`). When every jitter in
/// there above 0 gives the same step count, as the default 10 ms latency and 10 ms jitter
/// do (always two steps), return it: then no jitter need be drawn. Only a jitter small
/// enough to vanish when added to the latency (odds below 1e-12) could have told otherwise.
pub(super) fn fixed_jitter_steps(latency_ms: f64, jitter_ms: f64) -> Option<u64> {
    if !(jitter_ms > 0.0 && latency_ms >= 0.0 && (latency_ms + jitter_ms).is_finite()) {
        return None;
    }
    let step = STEP_MS as f64;
    // The counts just above no jitter and just below the most: floor(q) + 1 and ceil(q).
    let first = ((latency_ms / step) as u64).saturating_add(1);
    let last = ceil_u64((latency_ms + jitter_ms) / step);
    (first == last).then_some(last)
}

impl Sim {
    #[inline(never)]
    pub(super) fn broadcast(&mut self, from: usize, frame: &[u8]) {
        self.radio_sent += 1;
        let id = self.radio_sent;
        let cfg = &self.scenario.radio;
        let (range_m, loss, duplicate, jitter_ms, latency_ms) = (
            cfg.range_m,
            cfg.loss,
            cfg.duplicate,
            cfg.jitter_ms,
            cfg.latency_ms,
        );
        let now_ms = self.now_ms;
        let after_steps = |k: u64| now_ms.saturating_add(k.saturating_mul(STEP_MS));
        let arrival =
            |jitter: f64| after_steps(ceil_u64((latency_ms + jitter) / STEP_MS as f64).max(1));
        // Every copy's arrival when none needs a jitter drawn (None: each draws its own).
        let fixed_at_ms = if jitter_ms > 0.0 {
            fixed_jitter_steps(latency_ms, jitter_ms).map(after_steps)
        } else {
            Some(arrival(0.0))
        };
        let fixed_due = fixed_at_ms.map(|at_ms| self.air.due(at_ms));
        let p = self.robots[from].pose;
        // With a range, only robots on the neighbour list can be near enough (the list is
        // taken out for the loop, and put back).
        let listed = (range_m > 0.0).then(|| std::mem::take(&mut self.neighbours.radio[from]));
        let count = listed.as_ref().map_or(self.robots.len(), Vec::len);
        // Copies that all arrive at once are gathered and sent in one go.
        let mut batch = std::mem::take(&mut self.radio_batch);
        batch.clear();
        // The common case, a lossless radio with a range and no duplicates whose copies
        // all arrive at once: the receivers in range, in one pass.
        if let (Some(list), Some(due), false, false) =
            (&listed, fixed_due, loss > 0.0, duplicate > 0.0)
        {
            let robots: &[SimRobot] = &self.robots;
            batch.extend(list.iter().copied().filter(|&to| {
                let q = robots[to as usize].pose;
                to as usize != from && within((p.0 - q.0, p.1 - q.1), range_m)
            }));
            self.air.send_many(due, id, &batch, frame);
            self.radio_batch = batch;
            if let Some(list) = listed {
                self.neighbours.radio[from] = list;
            }
            return;
        }
        for k in 0..count {
            let to = match &listed {
                Some(list) => list[k] as usize,
                None => k,
            };
            if to == from {
                continue;
            }
            let q = self.robots[to].pose;
            if range_m > 0.0 && !within((p.0 - q.0, p.1 - q.1), range_m) {
                continue;
            }
            if loss > 0.0 && self.rng.gen_bool(loss.min(1.0)) {
                continue;
            }
            let copies = if duplicate > 0.0 && self.rng.gen_bool(duplicate.min(1.0)) {
                2
            } else {
                1
            };
            for _ in 0..copies {
                match fixed_due {
                    Some(_) => batch.push(to as u32),
                    None => {
                        let due = self.air.due(arrival(self.rng.gen_range(0.0..jitter_ms)));
                        self.air.send_to(due, id, to as u32, frame);
                    }
                }
            }
        }
        if let Some(due) = fixed_due {
            self.air.send_many(due, id, &batch, frame);
        }
        self.radio_batch = batch;
        if let Some(list) = listed {
            self.neighbours.radio[from] = list;
        }
    }
}
