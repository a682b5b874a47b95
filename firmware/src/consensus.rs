//! Consensus on goal positions (paper §III-A/B, eq. 1 and 2).
//!
//! * [`Graph`]: a weighted directed communication graph, `a[i][j] > 0` meaning robot i
//!   hears robot j (an edge j → i). [`Graph::final_goals`] is the paper's high-level step:
//!   the limit of eq. 2, `x_i = wᵀ(x(0) − δ) + δ_i` with `w` the normalised left eigenvector
//!   of the Laplacian for eigenvalue 0; a graph without a directed spanning tree has no
//!   such limit and is an error.
//! * [`Agreement`]: the same limit reached without a master, one robot per instance:
//!   round-based discrete consensus `x[k+1] = x[k] − ε Σ a_ij (x_i − x_j − Δ_ij)` in
//!   integer micrometres, driven by consensus-goal messages. A robot computes round k+1
//!   only once it holds every in-neighbour's round-k value, so lost, duplicated or
//!   reordered messages change how long it takes, never the numbers: every robot runs
//!   exactly the synchronous iteration a central computer would.
//!
//! The radio is a broadcast medium: every robot hears every robot in range, and the
//! graph only says whose values a robot *uses*. That lets a robot that is ahead answer a
//! laggard with the old round value it needs, and lets every robot stay within
//! [`HISTORY`] rounds of the slowest robot it has heard of, so those answers always exist.

use protocol::{ConsensusGoal, MAX_ROBOTS, Mission, PointMm, PointUm};

use crate::time::{Duration, Instant};

/// Why a consensus set-up is refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum ConsensusError {
    /// No robot reaches all the others: eq. 2 has no common limit.
    NoSpanningTree,
    /// ε ≥ 1/Δmax (or ε ≤ 0): the discrete iteration does not converge.
    StepTooLarge,
    /// The graph or mission is not usable (no robots, a robot not in the mission).
    BadGraph,
}

impl core::fmt::Display for ConsensusError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(match self {
            ConsensusError::NoSpanningTree => "no robot reaches all the others in the graph",
            ConsensusError::StepTooLarge => "consensus step not within (0, 1/max degree)",
            ConsensusError::BadGraph => "graph or mission not usable",
        })
    }
}

/// A weighted directed graph over at most [`MAX_ROBOTS`] robots, weights × 1000.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Graph {
    n: usize,
    a_milli: [[u16; MAX_ROBOTS]; MAX_ROBOTS],
}

impl Graph {
    /// Make a graph of `n` robots from `a_milli[i][j]` (robot i hears robot j).
    pub fn new(n: usize, a_milli: [[u16; MAX_ROBOTS]; MAX_ROBOTS]) -> Result<Self, ConsensusError> {
        if n == 0 || n > MAX_ROBOTS {
            return Err(ConsensusError::BadGraph);
        }
        let mut a = a_milli;
        for (i, row) in a.iter_mut().enumerate() {
            for (j, w) in row.iter_mut().enumerate() {
                if i == j || i >= n || j >= n {
                    *w = 0;
                }
            }
        }
        Ok(Graph { n, a_milli: a })
    }

    /// Make a graph from unit-weight edges `(from, to)`: `to` hears `from`.
    pub fn from_edges(n: usize, edges: &[(usize, usize)]) -> Result<Self, ConsensusError> {
        let mut a = [[0u16; MAX_ROBOTS]; MAX_ROBOTS];
        for &(from, to) in edges {
            if from >= n || to >= n {
                return Err(ConsensusError::BadGraph);
            }
            a[to][from] = 1000;
        }
        Self::new(n, a)
    }

    /// The complete graph on `n` robots.
    pub fn complete(n: usize) -> Result<Self, ConsensusError> {
        let mut a = [[0u16; MAX_ROBOTS]; MAX_ROBOTS];
        for (i, row) in a.iter_mut().enumerate().take(n) {
            for (j, w) in row.iter_mut().enumerate().take(n) {
                if i != j {
                    *w = 1000;
                }
            }
        }
        Self::new(n, a)
    }

    /// The graph of a mission.
    pub fn of_mission(m: &Mission) -> Result<Self, ConsensusError> {
        Self::new(usize::from(m.robot_count), m.adjacency_milli)
    }

    /// Return the number of robots (never above [`MAX_ROBOTS`]: `new` refuses more, and
    /// saying so here lets the compiler drop the bounds checks of every loop over it).
    pub const fn len(&self) -> usize {
        if self.n < MAX_ROBOTS {
            self.n
        } else {
            MAX_ROBOTS
        }
    }

    /// Return true for a graph with no robots (never: `new` refuses it).
    pub const fn is_empty(&self) -> bool {
        self.n == 0
    }

    /// Return `a_ij × 1000`.
    pub const fn weight_milli(&self, i: usize, j: usize) -> u16 {
        if i < MAX_ROBOTS && j < MAX_ROBOTS {
            self.a_milli[i][j]
        } else {
            0
        }
    }

    /// Return true if robot i hears robot j.
    pub const fn hears(&self, i: usize, j: usize) -> bool {
        self.weight_milli(i, j) > 0
    }

    /// Return the largest weighted in-degree Δmax × 1000.
    pub fn max_in_degree_milli(&self) -> u32 {
        let n = self.len();
        self.a_milli
            .iter()
            .take(n)
            .map(|row| row.iter().take(n).map(|&w| u32::from(w)).sum())
            .max()
            .unwrap_or(0)
    }

    /// Return true if some robot's information reaches every robot along the edges.
    pub fn has_spanning_tree(&self) -> bool {
        (0..self.len()).any(|root| {
            let mut reached = [false; MAX_ROBOTS];
            reached[root] = true;
            // n rounds of relaxation are enough for n nodes.
            for _ in 0..self.len() {
                for i in 0..self.len() {
                    for j in 0..self.len() {
                        if reached[j] && self.hears(i, j) {
                            reached[i] = true;
                        }
                    }
                }
            }
            reached[..self.len()].iter().all(|&r| r)
        })
    }

    /// Check a discrete step ε (× 10⁶): it must satisfy 0 < ε < 1/Δmax.
    pub fn check_step(&self, eps_micro: u32) -> Result<(), ConsensusError> {
        let dmax = u64::from(self.max_in_degree_milli());
        // ε Δmax < 1  ⇔  eps_micro × dmax_milli < 10⁹
        if eps_micro == 0 || u64::from(eps_micro) * dmax >= 1_000_000_000 {
            return Err(ConsensusError::StepTooLarge);
        }
        Ok(())
    }

    /// The default step: ε = 1 / (2 Δmax), well inside the stable range.
    pub fn default_step_micro(&self) -> u32 {
        let dmax = u64::from(self.max_in_degree_milli().max(1));
        (500_000_000 / dmax).max(1) as u32
    }

    /// The number of rounds of `x[k+1] = (I − εL) x[k]` after which every robot is within
    /// `tol` (relative to the initial spread) of the limit, from any start: the iteration
    /// is run on each unit vector and compared with the left eigenvector. Every robot
    /// computes the same number from the same mission (plain `f64` arithmetic, no
    /// library calls), so they all stop at the same round. Capped at `max`.
    pub fn rounds_needed(&self, eps_micro: u32, tol: f64, max: u32) -> u32 {
        let Ok(w) = self.left_eigenvector() else {
            return max;
        };
        let n = self.len();
        let eps = f64::from(eps_micro) / 1e6;
        let mut worst = 0;
        for j in 0..n {
            let mut x = [0f64; MAX_ROBOTS];
            x[j] = 1.0;
            let mut k = 0;
            while k < max && (0..n).any(|i| (x[i] - w[j]).abs() > tol) {
                let mut next = x;
                for (i, nx) in next.iter_mut().enumerate().take(n) {
                    let mut s = 0.0;
                    for (jj, xj) in x.iter().enumerate().take(n) {
                        s += f64::from(self.a_milli[i][jj]) / 1000.0 * (x[i] - xj);
                    }
                    *nx = x[i] - eps * s;
                }
                x = next;
                k += 1;
            }
            worst = worst.max(k);
        }
        worst
    }

    /// The normalised left eigenvector `w` of the Laplacian for eigenvalue 0
    /// (`wᵀ L = 0`, `Σ w = 1`).
    pub fn left_eigenvector(&self) -> Result<[f64; MAX_ROBOTS], ConsensusError> {
        if !self.has_spanning_tree() {
            return Err(ConsensusError::NoSpanningTree);
        }
        let n = self.len();
        if n == 0 {
            return Err(ConsensusError::BadGraph);
        }
        // Solve Lᵀ w = 0 with the last equation replaced by Σ w = 1.
        let mut m = [[0f64; MAX_ROBOTS + 1]; MAX_ROBOTS];
        for (r, row) in m.iter_mut().enumerate().take(n) {
            // Row r of Lᵀ is column r of L: L[i][r] = −a_ir (i ≠ r), L[r][r] = Σ_j a_rj.
            for (i, cell) in row.iter_mut().enumerate().take(n) {
                *cell = if i == r {
                    (0..n).map(|j| f64::from(self.a_milli[r][j])).sum::<f64>()
                } else {
                    -f64::from(self.a_milli[i][r])
                };
            }
        }
        for cell in m[n - 1].iter_mut().take(n) {
            *cell = 1.0;
        }
        m[n - 1][n] = 1.0;
        // Gaussian elimination with partial pivoting.
        for col in 0..n {
            let (mut pivot, mut best) = (col, 0.0);
            for (r, row) in m.iter().enumerate().take(n).skip(col) {
                if row[col].abs() > best {
                    (pivot, best) = (r, row[col].abs());
                }
            }
            if best < 1e-12 {
                return Err(ConsensusError::NoSpanningTree);
            }
            if col < m.len() && pivot < m.len() {
                m.swap(col, pivot);
            }
            let pivot_row = m[col];
            for (r, row) in m.iter_mut().enumerate().take(n) {
                if r != col {
                    let f = row[col] / pivot_row[col];
                    for (cell, p) in row[col..=n].iter_mut().zip(&pivot_row[col..=n]) {
                        *cell -= f * p;
                    }
                }
            }
        }
        let mut w = [0f64; MAX_ROBOTS];
        for i in 0..n {
            w[i] = m[i][n] / m[i][i];
        }
        Ok(w)
    }

    /// The paper's high-level step: the final goals of eq. 2, in metres.
    pub fn final_goals(
        &self,
        start_m: &[[f64; 2]],
        offsets_m: &[[f64; 2]],
    ) -> Result<[[f64; 2]; MAX_ROBOTS], ConsensusError> {
        if start_m.len() < self.len() || offsets_m.len() < self.len() {
            return Err(ConsensusError::BadGraph);
        }
        let w = self.left_eigenvector()?;
        let mut centre = [0f64; 2];
        for i in 0..self.len() {
            for (k, c) in centre.iter_mut().enumerate() {
                *c += w[i] * (start_m[i][k] - offsets_m[i][k]);
            }
        }
        let mut goals = [[0f64; 2]; MAX_ROBOTS];
        for i in 0..self.len() {
            goals[i] = [centre[0] + offsets_m[i][0], centre[1] + offsets_m[i][1]];
        }
        Ok(goals)
    }
}

/// How many of its own past round values a robot keeps (and how far it may run ahead of
/// the slowest robot it has heard of). The agreement holds 8 peers × HISTORY values, the
/// largest part of its RAM: with fewer a robot ahead only waits for laggards sooner, and
/// the loss, duplication and reordering tests give the same goals.
pub const HISTORY: usize = 8;

/// The most rounds the automatic choice picks.
pub const MAX_AUTO_ROUNDS: u32 = 2000;

#[derive(Debug, Clone, Copy)]
struct Slot {
    round: u32,
    value: PointUm,
}

#[derive(Debug, Clone, Copy)]
struct Peer {
    /// The latest round this robot announced (it holds x[round] and waits for that
    /// round's values).
    heard: Option<u32>,
    /// Its values, indexed by round % HISTORY.
    values: [Option<Slot>; HISTORY],
    /// When we last answered it with an old round value.
    answered_at: Option<Instant>,
}

const NO_PEER: Peer = Peer {
    heard: None,
    values: [None; HISTORY],
    answered_at: None,
};

/// One robot's side of the distributed agreement. See the module documentation.
#[derive(Debug, Clone)]
pub struct Agreement {
    graph: Graph,
    me: usize,
    revision: u32,
    eps_micro: u32,
    rounds: u32,
    offsets_um: [PointUm; MAX_ROBOTS],
    round: u32,
    own: [Slot; HISTORY],
    peers: [Peer; MAX_ROBOTS],
    /// Broadcast the latest round again at this time.
    broadcast_at: Instant,
    /// The latest round has not been broadcast yet.
    fresh: bool,
}

/// How often the latest value is re-broadcast when nothing changes.
pub const REBROADCAST: Duration = Duration::from_millis(100);
/// How often one laggard is answered.
pub const ANSWER_INTERVAL: Duration = Duration::from_millis(50);

fn um(p: PointMm) -> PointUm {
    PointUm {
        x_um: p.x_mm.saturating_mul(1000),
        y_um: p.y_mm.saturating_mul(1000),
    }
}

impl Agreement {
    /// Start robot `me` (a slot of the graph) at `start` with the formation `offsets`.
    /// `eps_micro` 0 picks `1 / (2 Δmax)`.
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        graph: Graph,
        me: usize,
        revision: u32,
        offsets: &[PointMm; MAX_ROBOTS],
        start: PointUm,
        eps_micro: u32,
        rounds: Option<u32>,
        now: Instant,
    ) -> Result<Self, ConsensusError> {
        if me >= graph.len() {
            return Err(ConsensusError::BadGraph);
        }
        if !graph.has_spanning_tree() {
            return Err(ConsensusError::NoSpanningTree);
        }
        let eps_micro = if eps_micro == 0 {
            graph.default_step_micro()
        } else {
            eps_micro
        };
        graph.check_step(eps_micro)?;
        // By default as many rounds as this graph needs to settle to 10⁻⁸ of the spread
        // (below 1 µm for robots spread over 20 m), plus two.
        let rounds = rounds.unwrap_or_else(|| {
            graph
                .rounds_needed(eps_micro, 1e-8, MAX_AUTO_ROUNDS)
                .saturating_add(2)
        });
        let mut offsets_um = [PointUm::default(); MAX_ROBOTS];
        for (o, p) in offsets_um.iter_mut().zip(offsets) {
            *o = um(*p);
        }
        let first = Slot {
            round: 0,
            value: start,
        };
        Ok(Agreement {
            graph,
            me,
            revision,
            eps_micro,
            rounds,
            offsets_um,
            round: 0,
            own: [first; HISTORY],
            peers: [NO_PEER; MAX_ROBOTS],
            broadcast_at: now,
            fresh: true,
        })
    }

    /// Start from a mission message.
    pub fn from_mission(
        m: &Mission,
        my_id: u8,
        start: PointUm,
        rounds: Option<u32>,
        now: Instant,
    ) -> Result<Self, ConsensusError> {
        let me = m.slot_of(my_id).ok_or(ConsensusError::BadGraph)?;
        let graph = Graph::of_mission(m)?;
        Self::new(
            graph,
            me,
            m.revision,
            &m.offsets_mm,
            start,
            m.epsilon_micro,
            rounds,
            now,
        )
    }

    /// Return the round this robot has computed.
    pub const fn round(&self) -> u32 {
        self.round
    }

    /// Return the mission revision.
    pub const fn revision(&self) -> u32 {
        self.revision
    }

    /// Return the step ε × 10⁶ in use.
    pub const fn eps_micro(&self) -> u32 {
        self.eps_micro
    }

    /// Return the current estimate of this robot's goal.
    pub fn estimate(&self) -> PointUm {
        self.own_value(self.round).unwrap_or_default()
    }

    /// Return the agreed goal once all rounds are done.
    pub fn goal(&self) -> Option<PointUm> {
        (self.round >= self.rounds).then(|| self.estimate())
    }

    fn own_value(&self, round: u32) -> Option<PointUm> {
        let s = self.own[round as usize % HISTORY];
        (s.round == round && round <= self.round).then_some(s.value)
    }

    fn peer_value(&self, j: usize, round: u32) -> Option<PointUm> {
        let s = self.peers[j].values[round as usize % HISTORY]?;
        (s.round == round).then_some(s.value)
    }

    /// Take a consensus-goal message from the robot in slot `from`.
    pub fn on_message(&mut self, from: usize, msg: &ConsensusGoal) {
        if from >= self.graph.len() || from == self.me || msg.revision != self.revision {
            return;
        }
        let p = &mut self.peers[from];
        p.heard = Some(p.heard.map_or(msg.round, |h| h.max(msg.round)));
        p.values[msg.round as usize % HISTORY] = Some(Slot {
            round: msg.round,
            value: msg.estimate_um,
        });
        self.advance();
    }

    /// Compute as many rounds as the values held allow.
    fn advance(&mut self) {
        while self.round < self.rounds {
            let k = self.round;
            // Stay within HISTORY of every robot heard of, so laggards can be answered.
            let behind = (0..self.graph.len())
                .filter(|&j| j != self.me)
                .map(|j| self.peers[j].heard.unwrap_or(0))
                .min()
                .unwrap_or(k);
            if k + 1 >= behind + HISTORY as u32 {
                return;
            }
            let Some(mine) = self.own_value(k) else {
                return;
            };
            let mut sum = [0i128; 2];
            for j in 0..self.graph.len() {
                let a = i128::from(self.graph.weight_milli(self.me, j));
                if a == 0 {
                    continue;
                }
                let Some(theirs) = self.peer_value(j, k) else {
                    return;
                };
                let (di, dj) = (self.offsets_um[self.me], self.offsets_um[j]);
                let ex = i128::from(mine.x_um)
                    - i128::from(theirs.x_um)
                    - (i128::from(di.x_um) - i128::from(dj.x_um));
                let ey = i128::from(mine.y_um)
                    - i128::from(theirs.y_um)
                    - (i128::from(di.y_um) - i128::from(dj.y_um));
                sum[0] += a * ex;
                sum[1] += a * ey;
            }
            let eps = i128::from(self.eps_micro);
            let step = |s: i128| div_round(eps * s, 1_000_000_000);
            let next = PointUm {
                x_um: clamp_i32(i128::from(mine.x_um) - step(sum[0])),
                y_um: clamp_i32(i128::from(mine.y_um) - step(sum[1])),
            };
            self.round = k + 1;
            self.own[self.round as usize % HISTORY] = Slot {
                round: self.round,
                value: next,
            };
            self.fresh = true;
        }
    }

    /// Return the next message to broadcast now, if any: the latest round when it is new
    /// or due again, else an old round value a lagging out-neighbour is waiting for.
    pub fn poll_message(&mut self, now: Instant) -> Option<ConsensusGoal> {
        // A robot with no in-neighbours (a root) advances without any message.
        self.advance();
        if self.fresh || now >= self.broadcast_at {
            self.fresh = false;
            self.broadcast_at = now + REBROADCAST;
            return Some(self.message(self.round));
        }
        for i in 0..self.graph.len() {
            if i == self.me || !self.graph.hears(i, self.me) {
                continue;
            }
            let p = self.peers[i];
            let Some(r) = p.heard else { continue };
            let due = p.answered_at.is_none_or(|t| now >= t + ANSWER_INTERVAL);
            if r < self.round && due && self.own_value(r).is_some() {
                self.peers[i].answered_at = Some(now);
                return Some(self.message(r));
            }
        }
        None
    }

    /// Return when [`Self::poll_message`] has something to say next (at the latest).
    pub fn poll_at(&self) -> Instant {
        self.broadcast_at
    }

    fn message(&self, round: u32) -> ConsensusGoal {
        ConsensusGoal {
            revision: self.revision,
            round,
            estimate_um: self.own_value(round).unwrap_or_default(),
            converged: round >= self.rounds,
        }
    }
}

fn div_round(n: i128, d: i128) -> i128 {
    if n >= 0 {
        (n + d / 2) / d
    } else {
        (n - d / 2) / d
    }
}

fn clamp_i32(v: i128) -> i32 {
    v.clamp(i128::from(i32::MIN), i128::from(i32::MAX)) as i32
}

#[cfg(test)]
#[allow(clippy::needless_range_loop)]
mod test {
    use super::*;

    const START: [[f64; 2]; 3] = [[0.0, 0.0], [1.0, 5.0], [3.0, 2.0]];
    const OFFSETS: [[f64; 2]; 3] = [[0.0, 0.0], [0.75, 1.299], [1.5, 0.0]];

    fn close(a: [f64; 2], b: [f64; 2], tol: f64) -> bool {
        (a[0] - b[0]).abs() <= tol && (a[1] - b[1]).abs() <= tol
    }

    /// Euler integration of eq. 2, for checking the closed form.
    fn integrate(
        g: &Graph,
        start: &[[f64; 2]],
        off: &[[f64; 2]],
        t: f64,
    ) -> [[f64; 2]; MAX_ROBOTS] {
        let n = g.len();
        let mut x = [[0f64; 2]; MAX_ROBOTS];
        x[..n].copy_from_slice(&start[..n]);
        let dt = 1e-3;
        for _ in 0..(t / dt) as usize {
            let mut dx = [[0f64; 2]; MAX_ROBOTS];
            for i in 0..n {
                for j in 0..n {
                    let a = f64::from(g.weight_milli(i, j)) / 1000.0;
                    for k in 0..2 {
                        dx[i][k] -= a * (x[i][k] - x[j][k] - (off[i][k] - off[j][k]));
                    }
                }
            }
            for i in 0..n {
                for k in 0..2 {
                    x[i][k] += dt * dx[i][k];
                }
            }
        }
        x
    }

    #[test]
    fn complete_and_cycle_end_at_the_average() {
        let want = [[0.5833, 1.9003], [1.3333, 3.1993], [2.0833, 1.9003]];
        let k3 = Graph::complete(3).unwrap();
        // The cycle 1→2→3→1: 2 hears 1, 3 hears 2, 1 hears 3.
        let cycle = Graph::from_edges(3, &[(0, 1), (1, 2), (2, 0)]).unwrap();
        for g in [k3, cycle] {
            let goals = g.final_goals(&START, &OFFSETS).unwrap();
            let sim = integrate(&g, &START, &OFFSETS, 30.0);
            for i in 0..3 {
                assert!(close(goals[i], want[i], 1e-4), "{:?}", goals[i]);
                assert!(close(sim[i], goals[i], 1e-4), "integration {:?}", sim[i]);
            }
        }
    }

    #[test]
    fn unbalanced_graph_moves_the_centre() {
        // The cycle plus 1→3 (3 also hears 1).
        let g = Graph::from_edges(3, &[(0, 1), (1, 2), (2, 0), (0, 2)]).unwrap();
        let w = g.left_eigenvector().unwrap();
        assert!(
            (w[0] - 0.5).abs() < 1e-12
                && (w[1] - 0.25).abs() < 1e-12
                && (w[2] - 0.25).abs() < 1e-12
        );
        let goals = g.final_goals(&START, &OFFSETS).unwrap();
        let want = [[0.4375, 1.4253], [1.1875, 2.7243], [1.9375, 1.4253]];
        let sim = integrate(&g, &START, &OFFSETS, 40.0);
        for i in 0..3 {
            assert!(close(goals[i], want[i], 1e-4), "{:?}", goals[i]);
            assert!(close(sim[i], goals[i], 1e-4));
        }
    }

    #[test]
    fn chain_keeps_the_root_still() {
        let g = Graph::from_edges(3, &[(0, 1), (1, 2)]).unwrap();
        let goals = g.final_goals(&START, &OFFSETS).unwrap();
        assert!(close(goals[0], START[0], 1e-12));
        assert!(close(goals[1], [0.75, 1.299], 1e-12));
    }

    #[test]
    fn no_spanning_tree_is_an_error() {
        // 1 and 2 both feed 3, nobody feeds 1 or 2: two roots.
        let g = Graph::from_edges(3, &[(0, 2), (1, 2)]).unwrap();
        assert!(!g.has_spanning_tree());
        assert_eq!(
            g.final_goals(&START, &OFFSETS),
            Err(ConsensusError::NoSpanningTree)
        );
        let none = Graph::from_edges(3, &[]).unwrap();
        assert_eq!(none.left_eigenvector(), Err(ConsensusError::NoSpanningTree));
    }

    #[test]
    fn rounds_needed_follows_the_spectrum() {
        let k3 = Graph::complete(3).unwrap();
        let cycle = Graph::from_edges(3, &[(0, 1), (1, 2), (2, 0)]).unwrap();
        // K3 at ε = 1/4 contracts by 1/4 a round, the cycle at ε = 1/2 by 1/2.
        let a = k3.rounds_needed(k3.default_step_micro(), 1e-8, 2000);
        let b = cycle.rounds_needed(cycle.default_step_micro(), 1e-8, 2000);
        assert!((13..=15).contains(&a), "{a}");
        assert!((26..=30).contains(&b), "{b}");
        assert!(b > a, "the cycle converges more slowly");
    }

    #[test]
    fn step_limits() {
        let k3 = Graph::complete(3).unwrap();
        assert_eq!(k3.check_step(700_000), Err(ConsensusError::StepTooLarge));
        assert_eq!(k3.check_step(499_999), Ok(()));
        let cycle = Graph::from_edges(3, &[(0, 1), (1, 2), (2, 0)]).unwrap();
        assert_eq!(
            cycle.check_step(1_000_000),
            Err(ConsensusError::StepTooLarge)
        );
        assert_eq!(cycle.check_step(999_999), Ok(()));
        // And the iteration really diverges for K3 at ε = 0.7 (x[k+1] = (I − εL) x[k]).
        let mut x = [0.0f64, 1.0, 5.0];
        for _ in 0..200 {
            let mean: f64 = x.iter().sum();
            x = x.map(|xi| xi - 0.7 * (3.0 * xi - mean));
        }
        assert!(x.iter().any(|v| v.abs() > 1e6));
    }

    /// Run one agreement per robot over a lossy, duplicating, reordering "radio".
    fn run_agreement(g: Graph, loss_pct: u64, seed: u64) -> ([PointUm; 3], u64) {
        let mut offsets = [PointMm::default(); MAX_ROBOTS];
        for i in 0..3 {
            offsets[i] = PointMm {
                x_mm: (OFFSETS[i][0] * 1000.0) as i32,
                y_mm: (OFFSETS[i][1] * 1000.0) as i32,
            };
        }
        let now0 = Instant::ZERO;
        let mut robots: Vec<Agreement> = (0..3)
            .map(|i| {
                let s = PointUm {
                    x_um: (START[i][0] * 1e6) as i32,
                    y_um: (START[i][1] * 1e6) as i32,
                };
                Agreement::new(g, i, 1, &offsets, s, 0, None, now0).unwrap()
            })
            .collect();
        let mut rng = seed;
        let mut rand = move || {
            rng ^= rng << 13;
            rng ^= rng >> 7;
            rng ^= rng << 17;
            rng
        };
        // In flight: (deliver_at_ms, to, from, msg).
        let mut air: Vec<(u64, usize, usize, ConsensusGoal)> = Vec::new();
        let mut t = 0u64;
        while t < 600_000 && robots.iter().any(|r| r.goal().is_none()) {
            let now = Instant::from_millis(t);
            for from in 0..3 {
                while let Some(msg) = robots[from].poll_message(now) {
                    for to in 0..3 {
                        if to == from || rand() % 100 < loss_pct {
                            continue;
                        }
                        let copies = if rand() % 10 == 0 { 2 } else { 1 };
                        for _ in 0..copies {
                            air.push((t + 1 + rand() % 30, to, from, msg));
                        }
                    }
                }
            }
            air.sort_by_key(|m| m.0);
            let (due, later): (Vec<_>, Vec<_>) = air.into_iter().partition(|m| m.0 <= t);
            air = later;
            for (_, to, from, msg) in due {
                robots[to].on_message(from, &msg);
            }
            t += 1;
        }
        (
            core::array::from_fn(|i| robots[i].goal().expect("agreement finished")),
            t,
        )
    }

    #[test]
    fn distributed_equals_central_under_loss() {
        let graphs = [
            Graph::complete(3).unwrap(),
            Graph::from_edges(3, &[(0, 1), (1, 2), (2, 0)]).unwrap(),
            Graph::from_edges(3, &[(0, 1), (1, 2), (2, 0), (0, 2)]).unwrap(),
            Graph::from_edges(3, &[(0, 1), (1, 2)]).unwrap(),
        ];
        for g in graphs {
            let central = g.final_goals(&START, &OFFSETS).unwrap();
            let (clean, t_clean) = run_agreement(g, 0, 1);
            for seed in 1..4 {
                let (lossy, t_lossy) = run_agreement(g, 30, seed);
                // Loss changes the time taken, never the result: bit-identical.
                assert_eq!(lossy, clean);
                assert!(t_lossy >= t_clean);
            }
            for i in 0..3 {
                let got = [
                    f64::from(clean[i].x_um) / 1e6,
                    f64::from(clean[i].y_um) / 1e6,
                ];
                assert!(close(got, central[i], 1e-4), "{got:?} vs {:?}", central[i]);
            }
        }
    }
}
