//! The robots heard nearby: a fixed table of the nearest [`TRAFFIC_LEN`] robots whose
//! broadcast states arrived in authenticated frames, mission peers or not, so the
//! navigator can treat them as moving obstacles and give way by id.
//!
//! A state is kept only if it is newer than the last one from its sender (the frame's
//! [`protocol::Header::counter`]): only the latest state matters, so a late or replayed
//! frame is refused. With the table full, a new robot takes the slot of one whose state
//! has gone stale, or else of the farthest, if the new one is nearer. A robot evicted and
//! heard again starts afresh (its old frames could then be replayed once each: at worst a
//! phantom obstacle for [`Traffic::max_age`], never a missed one).

use protocol::{NeighbourState, Phase};

use crate::time::{Duration, Instant};

/// The most robots the table holds.
pub const TRAFFIC_LEN: usize = 8;

/// One robot heard: the parts of its state the navigator uses, in its sender's world
/// frame (which is ours, up to each robot's odometry drift).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Heard {
    /// Its id.
    pub id: u8,
    /// The frame's (epoch, sequence) counter.
    pub counter: u64,
    /// When its state arrived here.
    pub at: Instant,
    /// Centre of rotation, mm.
    pub x_mm: i32,
    /// (See [`Self::x_mm`].)
    pub y_mm: i32,
    /// Heading, mrad.
    pub heading_mrad: i16,
    /// Forward speed, mm/s.
    pub vel_mm_s: i16,
    /// What it is doing.
    pub phase: Phase,
}

/// The table. See the module documentation.
#[derive(Debug, Clone)]
pub struct Traffic {
    slots: [Option<Heard>; TRAFFIC_LEN],
    max_age: Duration,
}

fn dist2_mm(x: i32, y: i32, to: (i32, i32)) -> i64 {
    let dx = i64::from(x) - i64::from(to.0);
    let dy = i64::from(y) - i64::from(to.1);
    dx * dx + dy * dy
}

impl Traffic {
    /// An empty table whose states go stale after `max_age`.
    pub const fn new(max_age: Duration) -> Self {
        Traffic {
            slots: [None; TRAFFIC_LEN],
            max_age,
        }
    }

    /// How long a state counts.
    pub const fn max_age(&self) -> Duration {
        self.max_age
    }

    fn fresh(&self, h: &Heard, now: Instant) -> bool {
        now.saturating_since(h.at) <= self.max_age
    }

    /// Whether a state from `id` with this counter would be kept: newer than the last one
    /// kept from it, and (for a robot not in the table) a free or stale slot or one
    /// farther from `own_mm` than the state's position. For the check before a frame's
    /// MAC is computed.
    pub fn wants(
        &self,
        now: Instant,
        id: u8,
        counter: u64,
        s: &NeighbourState,
        own_mm: (i32, i32),
    ) -> bool {
        if let Some(h) = self.slots.iter().flatten().find(|h| h.id == id) {
            return counter > h.counter;
        }
        self.victim(
            now,
            dist2_mm(s.pose_mm.x_mm, s.pose_mm.y_mm, own_mm),
            own_mm,
        )
        .is_some()
    }

    /// The slot a new robot at squared distance `d2` would take.
    fn victim(&self, now: Instant, d2: i64, own_mm: (i32, i32)) -> Option<usize> {
        let mut farthest: Option<(usize, i64)> = None;
        for (k, slot) in self.slots.iter().enumerate() {
            match slot {
                None => return Some(k),
                Some(h) if !self.fresh(h, now) => return Some(k),
                Some(h) => {
                    let hd = dist2_mm(h.x_mm, h.y_mm, own_mm);
                    if farthest.is_none_or(|(_, f)| hd > f) {
                        farthest = Some((k, hd));
                    }
                }
            }
        }
        farthest.filter(|&(_, f)| f > d2).map(|(k, _)| k)
    }

    /// Keep a state that arrived at `now` in an authenticated frame; return whether it
    /// was kept (see [`Self::wants`]).
    pub fn hear(
        &mut self,
        now: Instant,
        id: u8,
        counter: u64,
        s: &NeighbourState,
        own_mm: (i32, i32),
    ) -> bool {
        let heard = Heard {
            id,
            counter,
            at: now,
            x_mm: s.pose_mm.x_mm,
            y_mm: s.pose_mm.y_mm,
            heading_mrad: s.heading_mrad,
            vel_mm_s: s.vel_mm_s,
            phase: s.phase,
        };
        if let Some(h) = self.slots.iter_mut().flatten().find(|h| h.id == id) {
            if counter <= h.counter {
                return false;
            }
            *h = heard;
            return true;
        }
        let d2 = dist2_mm(heard.x_mm, heard.y_mm, own_mm);
        match self
            .victim(now, d2, own_mm)
            .and_then(|k| self.slots.get_mut(k))
        {
            Some(slot) => {
                *slot = Some(heard);
                true
            }
            None => false,
        }
    }

    /// The robots whose states are fresh at `now`.
    pub fn fresh_at(&self, now: Instant) -> impl Iterator<Item = &Heard> + '_ {
        self.slots
            .iter()
            .flatten()
            .filter(move |h| self.fresh(h, now))
    }

    /// Whether a robot with a fresh state is within `within_mm` of `own_mm`.
    pub fn any_within(&self, now: Instant, own_mm: (i32, i32), within_mm: i32) -> bool {
        let r2 = i64::from(within_mm) * i64::from(within_mm);
        self.fresh_at(now)
            .any(|h| dist2_mm(h.x_mm, h.y_mm, own_mm) <= r2)
    }
}

#[cfg(test)]
mod test {
    use super::*;
    use protocol::PointMm;

    fn state(x_mm: i32, y_mm: i32) -> NeighbourState {
        NeighbourState {
            time_ms: 0,
            pose_mm: PointMm { x_mm, y_mm },
            heading_mrad: 0,
            hand_mm: PointMm { x_mm, y_mm },
            vel_mm_s: 0,
            rot_vel_mrad_s: 0,
            phase: Phase::Driving,
            goal_mm: None,
        }
    }

    const AGE: Duration = Duration::from_millis(500);

    #[test]
    fn only_newer_states_are_kept() {
        let mut t = Traffic::new(AGE);
        let now = Instant::from_millis(1000);
        assert!(t.hear(now, 7, 5, &state(1000, 0), (0, 0)));
        assert!(!t.wants(now, 7, 5, &state(900, 0), (0, 0)));
        assert!(!t.hear(now, 7, 4, &state(900, 0), (0, 0)));
        assert!(t.hear(now, 7, 6, &state(800, 0), (0, 0)));
        let got: heapless::Vec<_, 8> = t.fresh_at(now).map(|h| (h.id, h.x_mm)).collect();
        assert_eq!(&got[..], &[(7, 800)]);
    }

    #[test]
    fn a_full_table_keeps_the_nearest_and_forgets_the_stale() {
        let mut t = Traffic::new(AGE);
        let now = Instant::from_millis(1000);
        for id in 1..=TRAFFIC_LEN as u8 {
            assert!(t.hear(now, id, 0, &state(i32::from(id) * 1000, 0), (0, 0)));
        }
        // Farther than everyone: refused. Nearer than the farthest (id 8): takes its slot.
        assert!(!t.wants(now, 20, 0, &state(9000, 0), (0, 0)));
        assert!(!t.hear(now, 20, 0, &state(9000, 0), (0, 0)));
        assert!(t.hear(now, 21, 0, &state(500, 0), (0, 0)));
        assert!(t.fresh_at(now).all(|h| h.id != 8));
        assert!(t.any_within(now, (0, 0), 500));
        assert!(!t.any_within(now, (0, 0), 499));
        // Stale after the age limit: gone from the fresh ones, and its slot is free.
        let later = now + Duration::from_millis(501);
        assert_eq!(t.fresh_at(later).count(), 0);
        assert!(t.hear(later, 30, 0, &state(9000, 0), (0, 0)));
        assert_eq!(t.fresh_at(later).count(), 1);
    }
}
