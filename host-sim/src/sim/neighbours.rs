//! The neighbour lists: which robots are near enough each other to matter for contact,
//! sonar and radio range, remade only when someone has moved more than half the skin.

use super::*;

/// Are the bounding circles `a` and `b` more than `m` (>= 0) apart, for sure? Then so are
/// the shapes inside them, whose clearance need not be computed. A margin of 1e-9 m keeps
/// rounding on the safe side, so the answers are those of computing every clearance.
pub(super) fn apart(a: (V2, f64), b: (V2, f64), m: f64) -> bool {
    // (`m > 0` rather than `m.max(0.0)`: the same for NaN, and cheaper than max.)
    let s = if m > 0.0 { m } else { 0.0 } + a.1 + b.1 + 1e-9;
    let (dx, dy) = (a.0.x - b.0.x, a.0.y - b.0.y);
    // An infinite (or NaN) `s` gives false here as it is: no pair is that far apart.
    dx * dx + dy * dy > s * s
}

/// The neighbour lists' skin: they hold every pair that could come within reach before a
/// robot moves half of this from where the lists were made.
pub(super) const NEIGHBOUR_SKIN_M: f64 = 0.5;

/// For each robot, the robots that may be near enough to touch it or to be measured
/// (`contact`), to be seen by its sonar (`sonar`), and to hear its radio (`radio`, with a
/// range), in ascending order; remade when someone has moved far enough.
#[derive(Debug, Default)]
pub(super) struct Neighbours {
    pub(super) made_at: Vec<V2>,
    /// At least the farthest any bounding circle's centre has moved since `made_at`: the
    /// sum over steps of the largest move (while it is under half the skin, the lists are
    /// fresh without looking at every robot).
    pub(super) moved_m: f64,
    pub(super) contact: Vec<Vec<u32>>,
    /// The same pairs once each, lower index first (the contact pass visits pairs).
    pub(super) contact_pairs: Vec<(u32, u32)>,
    /// With the sectors (see [`sector`]) in which the robot's sensors can see the other
    /// until the lists are remade.
    pub(super) sonar: Vec<Vec<(u32, u16)>>,
    pub(super) radio: Vec<Vec<u32>>,
    pub(super) grid: Grid,
    pub(super) grid_cell_m: f64,
    pub(super) sonar_arm_m: Option<f64>,
}

/// Is the vector `(dx, dy)` at most `range` long? The same answer as
/// `dx.hypot(dy) <= range`, with `hypot` only where rounding could tell.
pub(super) fn within((dx, dy): (f64, f64), range: f64) -> bool {
    let d2 = dx * dx + dy * dy;
    let (lo, hi) = (range * (1.0 - 1e-9), range * (1.0 + 1e-9));
    if d2 < lo * lo {
        true
    } else if d2 > hi * hi {
        false
    } else {
        dx.hypot(dy) <= range
    }
}

impl Sim {
    pub(super) fn shape_of(&self, i: usize, pose: (f64, f64, f64)) -> Shape {
        footprint(self.robots[i].model, pose.0, pose.1, pose.2)
    }

    /// Remake the neighbour lists if someone has moved more than half the skin since they
    /// were made (then no pair can have closed by more than the skin).
    #[inline(never)]
    pub(super) fn update_neighbours(&mut self) {
        let half = NEIGHBOUR_SKIN_M / 2.0;
        let nb = &self.neighbours;
        let made = nb.made_at.len() == self.bounds.len();
        // No one can have moved half the skin yet (the bound's margin keeps the exact test
        // below from answering otherwise): fresh, without the test.
        if made && nb.moved_m < half - 1e-9 {
            return;
        }
        let fresh = made
            && nb.made_at.iter().zip(&self.bounds).all(|(a, (b, _))| {
                let (dx, dy) = (a.x - b.x, a.y - b.y);
                dx * dx + dy * dy <= half * half
            });
        if fresh {
            return;
        }
        let n = self.bounds.len();
        let max_r = self.bounds.iter().map(|b| b.1).fold(0.0, f64::max);
        // The farthest a sensor sits from its robot's centre (the fleet does not change).
        let sonar_arm = *self.neighbours.sonar_arm_m.get_or_insert_with(|| {
            self.robots
                .iter()
                .flat_map(|r| r.model.sonar.iter())
                .map(|s| f64::from(s.x_mm).hypot(f64::from(s.y_mm)) / 1000.0)
                .fold(0.0, f64::max)
        });
        let radio = self.scenario.radio.range_m.max(0.0);
        let skin = NEIGHBOUR_SKIN_M + 0.1;
        // Centre-to-centre reaches, each with the skin and a step's motion added.
        let contact = 2.0 * max_r + CLEARANCE_REACH_M + skin;
        let sonar = sonar_arm + SONAR_REACH_M + max_r + skin;
        let radio_reach = radio + skin;
        let widest = contact.max(sonar).max(radio_reach);
        // A grid with cells as wide as the widest reach: a query looks at a few cells.
        let nb = &mut self.neighbours;
        if nb.grid_cell_m != widest {
            nb.grid = Grid::new(widest);
            nb.grid_cell_m = widest;
        }
        for (i, &(c, r)) in self.bounds.iter().enumerate() {
            nb.grid.place(i, c, r);
        }
        nb.made_at = self.bounds.iter().map(|b| b.0).collect();
        nb.moved_m = 0.0;
        fn reset<T>(lists: &mut Vec<Vec<T>>, n: usize) {
            lists.resize_with(n, Vec::new);
            lists.iter_mut().for_each(Vec::clear);
        }
        reset(&mut nb.contact, n);
        reset(&mut nb.sonar, n);
        reset(&mut nb.radio, n);
        nb.contact_pairs.clear();
        // Each pair is tested once, by its lower index, and goes on both lists: robot i's
        // lists then hold the lower indices already (pushed in ascending order) and get
        // the higher ones from its own query, sorted.
        let mut near = std::mem::take(&mut self.scratch);
        for i in 0..n {
            let c = self.bounds[i].0;
            nb.grid.query_box_unsorted(
                V2::new(c.x - widest, c.y - widest),
                V2::new(c.x + widest, c.y + widest),
                &mut near,
            );
            let lower = [&nb.contact, &nb.radio].map(|lists| lists[i].len());
            let lower_sonar = nb.sonar[i].len();
            for &j in &near {
                if j <= i {
                    continue;
                }
                let d = self.bounds[j].0;
                let d2 = (c.x - d.x).powi(2) + (c.y - d.y).powi(2);
                let (ii, jj) = (i as u32, j as u32);
                if d2 <= contact * contact {
                    nb.contact[i].push(jj);
                    nb.contact[j].push(ii);
                    nb.contact_pairs.push((ii, jj));
                }
                if d2 <= sonar * sonar {
                    let (ij, ji) = sonar_sectors(c, d, max_r, sonar_arm, skin);
                    nb.sonar[i].push((jj, ij));
                    nb.sonar[j].push((ii, ji));
                }
                if radio > 0.0 && d2 <= radio_reach * radio_reach {
                    nb.radio[i].push(jj);
                    nb.radio[j].push(ii);
                }
            }
            for (lists, k) in [&mut nb.contact, &mut nb.radio].into_iter().zip(lower) {
                lists[i][k..].sort_unstable();
            }
            nb.sonar[i][lower_sonar..].sort_unstable();
        }
        self.scratch = near;
    }
}
