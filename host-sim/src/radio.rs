//! Radio frames in flight: a calendar queue of one slot per step for the next
//! [`HORIZON`] steps, and a map by delivery time for anything later (or off the step
//! grid). Frames are delivered in (time, send order), each copy to its receiver, as a map
//! from delivery time to the frames due then would deliver them; but the slots and their
//! buffers are reused, so a broadcast costs no allocation once the queue has warmed up.

use std::collections::BTreeMap;
use std::ops::Range;

/// Steps ahead held in slots (1.28 s at 10 ms steps: every latency and jitter a radio
/// scenario is likely to use).
pub const HORIZON: usize = 128;

/// One broadcast's copies due at one time: the frame and its receivers, in the order the
/// copies were sent.
#[derive(Debug, Clone)]
struct Flight {
    /// Which broadcast (copies of one broadcast due at the same time share a flight).
    id: u64,
    bytes: Range<usize>,
    to: Range<usize>,
}

/// Where copies due at one time go: a ring slot, or the far map (with the time either
/// way).
#[derive(Debug, Clone, Copy)]
pub struct Due(Option<usize>, u64);

/// The flights due at one time, in send order, with their bytes and receivers.
#[derive(Debug, Clone, Default)]
struct Slot {
    flights: Vec<Flight>,
    bytes: Vec<u8>,
    to: Vec<u32>,
}

impl Slot {
    #[inline]
    fn add(&mut self, id: u64, frame: &[u8], to: u32) {
        self.add_many(id, frame, std::slice::from_ref(&to));
    }

    /// One copy of broadcast `id` to each of `to`, in turn.
    #[inline]
    fn add_many(&mut self, id: u64, frame: &[u8], to: &[u32]) {
        match self.flights.last_mut() {
            // The latest flight here is this broadcast's (its receivers are the last ones
            // listed): more receivers.
            Some(f) if f.id == id => f.to.end += to.len(),
            _ => {
                let bytes = self.bytes.len()..self.bytes.len() + frame.len();
                self.bytes.extend_from_slice(frame);
                self.flights.push(Flight {
                    id,
                    bytes,
                    to: self.to.len()..self.to.len() + to.len(),
                });
            }
        }
        self.to.extend_from_slice(to);
    }

    fn deliver(&self, f: &mut impl FnMut(u32, &[u8])) {
        for flight in &self.flights {
            let frame = &self.bytes[flight.bytes.clone()];
            for &to in &self.to[flight.to.clone()] {
                f(to, frame);
            }
        }
    }

    fn clear(&mut self) {
        self.flights.clear();
        self.bytes.clear();
        self.to.clear();
    }
}

/// The frames in flight. See the module documentation.
#[derive(Debug, Clone)]
pub struct Air {
    step_ms: u64,
    /// A ring of [`HORIZON`] slots (empty until the first send): `ring[(head + k) %
    /// HORIZON]` is due at `first_ms + k · step_ms`.
    ring: Vec<Slot>,
    head: usize,
    first_ms: u64,
    /// Copies in the ring.
    in_ring: usize,
    /// Frames due later than the ring reaches, or off the step grid, by delivery time.
    far: BTreeMap<u64, Slot>,
}

impl Air {
    /// An empty air for a simulation that advances `step_ms` (> 0) at a time from 0.
    pub fn new(step_ms: u64) -> Air {
        Air {
            step_ms: step_ms.max(1),
            ring: Vec::new(),
            head: 0,
            first_ms: 0,
            in_ring: 0,
            far: BTreeMap::new(),
        }
    }

    /// Where copies due at `at_ms` go (work it out once for the copies of a broadcast
    /// that all arrive then).
    pub fn due(&mut self, at_ms: u64) -> Due {
        let k = at_ms
            .checked_sub(self.first_ms)
            .filter(|d| d % self.step_ms == 0)
            .map(|d| d / self.step_ms)
            .filter(|&k| k < HORIZON as u64);
        match k {
            Some(k) => {
                if self.ring.is_empty() {
                    self.ring.resize_with(HORIZON, Slot::default);
                }
                Due(Some((self.head + k as usize) % HORIZON), at_ms)
            }
            None => Due(None, at_ms),
        }
    }

    /// Send one copy of broadcast `id`'s `frame` to `to`, due as `due` says (from
    /// [`Air::due`], since the last [`Air::deliver`]). Copies are sent in the order they
    /// are to be delivered in, for each delivery time.
    #[inline]
    pub fn send_to(&mut self, due: Due, id: u64, to: u32, frame: &[u8]) {
        match due.0.and_then(|k| self.ring.get_mut(k)) {
            Some(slot) => {
                slot.add(id, frame, to);
                self.in_ring += 1;
            }
            None => self.send_far(due.1, id, to, frame),
        }
    }

    #[inline(never)]
    fn send_far(&mut self, at_ms: u64, id: u64, to: u32, frame: &[u8]) {
        self.far.entry(at_ms).or_default().add(id, frame, to);
    }

    /// [`Air::send_to`] for each receiver of `to` in turn (all due as `due` says), in one
    /// go: a broadcast whose copies all arrive at once.
    pub fn send_many(&mut self, due: Due, id: u64, to: &[u32], frame: &[u8]) {
        if to.is_empty() {
            return;
        }
        match due.0.and_then(|k| self.ring.get_mut(k)) {
            Some(slot) => {
                slot.add_many(id, frame, to);
                self.in_ring += to.len();
            }
            None => self.far.entry(due.1).or_default().add_many(id, frame, to),
        }
    }

    /// Send one copy of broadcast `id`'s `frame` to `to`, due at `at_ms`.
    pub fn send(&mut self, id: u64, at_ms: u64, to: u32, frame: &[u8]) {
        let due = self.due(at_ms);
        self.send_to(due, id, to, frame);
    }

    /// Hand `f` every copy due at `now_ms` or earlier, in (time, send order), and forget
    /// them. Called once per step with the step's time (a later call works too: it goes
    /// through the steps in between).
    pub fn deliver(&mut self, now_ms: u64, mut f: impl FnMut(u32, &[u8])) {
        while self.first_ms <= now_ms {
            if self.in_ring == 0 {
                // Nothing in the ring: the far frames due by now, and on to the step after
                // `now_ms` (the ring's slots are all empty, so any can be the first).
                self.deliver_far(now_ms, &mut f);
                let steps = (now_ms - self.first_ms) / self.step_ms + 1;
                self.first_ms = self
                    .first_ms
                    .saturating_add(steps.saturating_mul(self.step_ms));
                return;
            }
            // Far frames due by then were sent before any ring frame due then: a far frame
            // was sent at least HORIZON steps before its time, a ring frame fewer (or it
            // is off the step grid, and due earlier).
            self.deliver_far(self.first_ms, &mut f);
            if let Some(slot) = self.ring.get_mut(self.head) {
                slot.deliver(&mut f);
                self.in_ring -= slot.to.len();
                slot.clear();
            }
            // That slot comes round again at the far end.
            self.head = (self.head + 1) % HORIZON;
            match self.first_ms.checked_add(self.step_ms) {
                Some(t) => self.first_ms = t,
                None => return,
            }
        }
    }

    fn deliver_far(&mut self, by_ms: u64, f: &mut impl FnMut(u32, &[u8])) {
        while let Some(entry) = self.far.first_entry() {
            if *entry.key() > by_ms {
                break;
            }
            entry.remove().deliver(f);
        }
    }

    /// Copies in flight.
    pub fn len(&self) -> usize {
        self.in_ring + self.far.values().map(|s| s.to.len()).sum::<usize>()
    }

    /// Nothing in flight?
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

#[cfg(test)]
mod test {
    use super::*;
    use rand::{Rng, SeedableRng};

    /// The reference: a map from delivery time to flights, each broadcast's copies due at
    /// the same time in one flight (in copy order), flights in send order.
    /// A broadcast's copies due at one time: its id, the frame, the receivers.
    type RefFlight = (u64, Vec<u8>, Vec<u32>);

    #[derive(Default)]
    struct Reference(BTreeMap<u64, Vec<RefFlight>>);

    impl Reference {
        fn send(&mut self, id: u64, at_ms: u64, to: u32, frame: &[u8]) {
            let due = self.0.entry(at_ms).or_default();
            match due.last_mut() {
                Some(f) if f.0 == id => f.2.push(to),
                _ => due.push((id, frame.to_vec(), vec![to])),
            }
        }
        fn deliver(&mut self, now_ms: u64) -> Vec<(u32, Vec<u8>)> {
            let mut out = Vec::new();
            while let Some(e) = self.0.first_entry() {
                if *e.key() > now_ms {
                    break;
                }
                for (_, frame, to) in e.remove() {
                    out.extend(to.into_iter().map(|t| (t, frame.clone())));
                }
            }
            out
        }
    }

    #[test]
    fn delivers_as_a_map_by_time_does() {
        for seed in 0..40u64 {
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
            let step = 10;
            let (mut air, mut reference) = (Air::new(step), Reference::default());
            let mut id = 0;
            let mut delivered = 0;
            for s in 0..3_000u64 {
                let now = s * step;
                // Some broadcasts, each to a few receivers with its own arrivals: mostly a
                // step or a few ahead, sometimes beyond the horizon, now and then absurd.
                for _ in 0..rng.gen_range(0..4) {
                    id += 1;
                    let frame: Vec<u8> = (0..rng.gen_range(1..40)).map(|_| rng.r#gen()).collect();
                    let fixed = rng.gen_bool(0.5).then(|| rng.gen_range(1..4));
                    if let Some(k) = fixed.filter(|_: &u64| rng.gen_bool(0.5)) {
                        // All copies at once, some receivers twice.
                        let at = now.saturating_add(k.saturating_mul(step));
                        let to: Vec<u32> = (0..rng.gen_range(0..12u32))
                            .flat_map(|t| std::iter::repeat_n(t, rng.gen_range(1..3)))
                            .collect();
                        // (In two calls now and then: the second joins the first's flight.)
                        let half = if rng.gen_bool(0.5) { to.len() / 2 } else { 0 };
                        let due = air.due(at);
                        air.send_many(due, id, &to[..half], &frame);
                        air.send_many(due, id, &to[half..], &frame);
                        for &t in &to {
                            reference.send(id, at, t, &frame);
                        }
                        continue;
                    }
                    for to in 0..rng.gen_range(0..12u32) {
                        let k = fixed.unwrap_or_else(|| match rng.gen_range(0..20) {
                            0 => rng.gen_range(100..400),
                            1 => u64::MAX / step,
                            _ => rng.gen_range(1..6),
                        });
                        let at = now.saturating_add(k.saturating_mul(step));
                        if rng.gen_bool(0.1) {
                            // A duplicate copy.
                            air.send(id, at, to, &frame);
                            reference.send(id, at, to, &frame);
                        }
                        air.send(id, at, to, &frame);
                        reference.send(id, at, to, &frame);
                    }
                }
                // Now and then a step without a call: the next call delivers both steps'.
                if rng.gen_bool(0.05) {
                    continue;
                }
                let mut got = Vec::new();
                air.deliver(now, |to, frame| got.push((to, frame.to_vec())));
                let want = reference.deliver(now);
                assert_eq!(got, want, "seed {seed}, step {s}");
                delivered += got.len();
                // Now and then, the copies in flight are counted alike.
                if rng.gen_bool(0.01) {
                    assert_eq!(
                        air.len(),
                        reference
                            .0
                            .values()
                            .flatten()
                            .map(|f| f.2.len())
                            .sum::<usize>()
                    );
                }
            }
            assert!(delivered > 10_000, "seed {seed}: {delivered}");
        }
    }

    #[test]
    fn a_late_call_delivers_everything_due_by_then_in_order() {
        let mut air = Air::new(10);
        air.send(1, 30, 1, b"a");
        air.send(2, 20, 2, b"b");
        air.send(3, 5_000, 3, b"c");
        air.send(4, 25, 4, b"off the grid");
        let mut got = Vec::new();
        air.deliver(10_000, |to, _| got.push(to));
        assert_eq!(got, vec![2, 4, 1, 3]);
        assert!(air.is_empty());
        // And the queue goes on from there.
        air.send(5, 10_010, 5, b"d");
        let mut got = Vec::new();
        air.deliver(10_010, |to, _| got.push(to));
        assert_eq!(got, vec![5]);
    }
}
