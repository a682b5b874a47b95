//! The simulated sonar: each disc's 30° cone cast at the world (walls, boxes and the
//! other robots), with the angle sectors that let a cast skip what it cannot reach.

use super::*;

/// (sin, cos) of each sonar disc's heading on a model, shared by the model's robots.
pub(super) type SonarDiscs = std::rc::Rc<[SonarDisc]>;

/// A sonar disc of a model, as the simulated sonar uses it.
#[derive(Debug, Clone, Copy)]
pub(super) struct SonarDisc {
    /// Its heading on the robot, rad, and that angle's (sin, cos).
    pub(super) heading_rad: f64,
    pub(super) turn: (f64, f64),
    /// Its position on the robot, m.
    pub(super) x_m: f64,
    pub(super) y_m: f64,
}

/// The sonar's cone: 30° wide (its half-angle, and that angle's tan and 1 / cos: the
/// cone filter's constants), echoes up to 5 m.
#[cfg(test)]
pub(super) const SONAR_HALF_CONE_RAD: f64 = 15.0 * std::f64::consts::PI / 180.0;
pub(super) const SONAR_REACH_M: f64 = 5.0;
pub(super) const SONAR_HALF_CONE_TAN: f64 = 0.267_949_192_431_122_7;
pub(super) const SONAR_HALF_CONE_SEC: f64 = 1.035_276_180_410_083;

/// Can a ray from `o` within the sonar's half-cone of the unit `axis`, no longer than
/// its reach, touch the disc `(c, r)`? A test that may say yes too often, never no too
/// often (the rays cast after it decide the echo): a disc meeting the cone has its centre
/// within `r` of the cone, so on the inner side of both cone edges pushed out by `r`,
/// `|lateral| <= along · tan h + r / cos h`, and within reach + r of the apex. Yes comes
/// with the centre's squared distance from `o`.
pub(super) fn in_cone(o: V2, axis: V2, c: V2, r: f64) -> Option<f64> {
    let (vx, vy) = (c.x - o.x, c.y - o.y);
    let along = vx * axis.x + vy * axis.y;
    // Half of the neighbours are behind the sensor: tell them first, from `along` alone
    // (a disc that reaches the cone has a point with `along >= 0`).
    if along < -r - 1e-9 {
        return None;
    }
    // Then the sides (what turns most neighbours in front away), then the reach.
    let lateral = vx * axis.y - vy * axis.x;
    // (1 nm for rounding, at these metre scales; a NaN is outside.)
    let inside = lateral.abs() <= along * SONAR_HALF_CONE_TAN + r * SONAR_HALF_CONE_SEC + 1e-9;
    if !inside {
        return None;
    }
    let d2 = vx * vx + vy * vy;
    let reach = SONAR_REACH_M + r + 1e-6;
    (d2 <= reach * reach).then_some(d2)
}

/// A shape in a sonar cone: a robot's footprint or an obstacle, by index.
#[derive(Debug, Clone, Copy)]
pub(super) enum InCone {
    Robot(u32),
    Obstacle(u32),
}

/// (cos, sin) of −15°, −12.5°, …, +15°: the sonar's rays (every 5°) and the points along
/// its arc turn the disc's axis by these.
pub(super) const ROT: [(f64, f64); 13] = [
    (0.965_925_826_289_068_3, -0.258_819_045_102_520_76),
    (0.976_296_007_119_933_4, -0.216_439_613_938_102_9),
    (0.984_807_753_012_208_1, -0.173_648_177_666_930_35),
    (0.991_444_861_373_810_4, -0.130_526_192_220_051_6),
    (0.996_194_698_091_745_5, -0.087_155_742_747_658_17),
    (0.999_048_221_581_858, -0.043_619_387_365_336),
    (1.0, 0.0),
    (0.999_048_221_581_858, 0.043_619_387_365_336),
    (0.996_194_698_091_745_5, 0.087_155_742_747_658_17),
    (0.991_444_861_373_810_4, 0.130_526_192_220_051_6),
    (0.984_807_753_012_208_1, 0.173_648_177_666_930_35),
    (0.976_296_007_119_933_4, 0.216_439_613_938_102_9),
    (0.965_925_826_289_068_3, 0.258_819_045_102_520_76),
];

/// The sector (0..16, 22.5° each, counter-clockwise from +x) of the direction `(x, y)`.
/// Sectors follow each other counter-clockwise, each direction in exactly one: an arc of
/// directions under 180° meets exactly the sectors from its start's to its end's.
pub(super) fn sector(x: f64, y: f64) -> u32 {
    // The octant, then which half of it, by the side of its middle direction.
    let octant = if y >= 0.0 {
        if x > 0.0 {
            if y < x { 0 } else { 1 }
        } else if y > -x {
            2
        } else {
            3
        }
    } else if x < 0.0 {
        if y > x { 4 } else { 5 }
    } else if -y > x {
        6
    } else {
        7
    };
    let (c, s) = SECTOR_MIDS[octant];
    2 * octant as u32 + u32::from(c * y - s * x >= 0.0)
}

/// The middle direction of each octant (22.5° + k 45°): (cos, sin).
pub(super) const SECTOR_MIDS: [(f64, f64); 8] = {
    let (c, s) = (0.923_879_532_511_286_7, 0.382_683_432_365_089_8);
    [
        (c, s),
        (s, c),
        (-s, c),
        (-c, s),
        (-c, -s),
        (-s, -c),
        (s, -c),
        (c, -s),
    ]
};

/// The sectors met by the arc of directions counter-clockwise from `lo` to `hi` (less
/// than 180° apart), as a bit mask.
pub(super) fn arc_sectors(lo: V2, hi: V2) -> u16 {
    let (a, b) = (sector(lo.x, lo.y), sector(hi.x, hi.y));
    sector_run(a, (b + 16 - a) % 16)
}

/// The mask of sector `first` (0..16) and the `steps` (< 16) after it, counter-clockwise.
pub(super) fn sector_run(first: u32, steps: u32) -> u16 {
    (((1u32 << (steps + 1)) - 1) as u16).rotate_left(first)
}

/// The sectors of the directions from a sensor within `arm_m` of `a`'s centre to any point
/// of a disc of radius at most `r_m` centred within `skin_m` of `b` (both centres as the
/// lists were made, each since moved less than half the skin): for each robot of the
/// pair, looking at the other. All 16 when the discs are too near to tell.
pub(super) fn sonar_sectors(a: V2, b: V2, r_m: f64, arm_m: f64, skin_m: f64) -> (u16, u16) {
    let d = V2::new(b.x - a.x, b.y - a.y);
    // (1 µm over the sum keeps rounding on the safe side.)
    let reach = r_m + arm_m + skin_m + 1e-6;
    let d2 = d.x * d.x + d.y * d.y;
    if d2 <= reach * reach * (1.0 + 1e-9) {
        return (u16::MAX, u16::MAX);
    }
    // The directions within δ of d, sin δ = reach / |d|.
    let dist = d2.sqrt();
    let (s, c) = (reach / dist, (1.0 - (reach / dist).powi(2)).max(0.0).sqrt());
    let lo = V2::new(d.x * c + d.y * s, d.y * c - d.x * s);
    let hi = V2::new(d.x * c - d.y * s, d.y * c + d.x * s);
    (
        arc_sectors(lo, hi),
        arc_sectors(V2::new(-lo.x, -lo.y), V2::new(-hi.x, -hi.y)),
    )
}

/// A robot's discs' [`cone_sectors`], kept while its heading stays the same (a robot
/// driving straight fires each disc at the same heading, firing after firing).
#[derive(Debug, Clone, Copy, Default)]
pub(super) struct ConeSectors {
    /// The heading's bits.
    pub(super) th_bits: u64,
    /// The discs whose entry holds for that heading.
    pub(super) known: u16,
    /// Each disc's sectors, where `known` has its bit.
    pub(super) sectors: [u16; 16],
}

impl ConeSectors {
    /// [`cone_sectors`] of `th + heading_rad`, disc `disc`'s axis at heading `th`.
    #[inline]
    pub(super) fn of(&mut self, disc: usize, th: f64, heading_rad: f64) -> u16 {
        if th.to_bits() != self.th_bits {
            (self.th_bits, self.known) = (th.to_bits(), 0);
        }
        let bit = 1u16 << (disc & 15);
        match self.sectors.get_mut(disc) {
            Some(s) if self.known & bit != 0 => *s,
            Some(s) => {
                *s = cone_sectors(th + heading_rad);
                self.known |= bit;
                *s
            }
            None => cone_sectors(th + heading_rad),
        }
    }
}

/// The sectors (see [`sector`]) of the directions within 15° of the angle `axis_rad`:
/// those from 16° before it to 16° after, by the angle itself (the degree to spare covers
/// any rounding between the angle and the direction vectors the rays are cast along).
pub(super) fn cone_sectors(axis_rad: f64) -> u16 {
    const PER_SECTOR: f64 = 16.0 / std::f64::consts::TAU;
    const HALF: f64 = 16.0 / 22.5;
    let a = axis_rad * PER_SECTOR;
    // (An angle beyond ±2^31 sectors, or NaN, gives all of them.)
    if a.is_nan() || a.abs() >= 1e9 {
        return u16::MAX;
    }
    // (Floors by truncation: `floor` is a call on the x86-64 baseline.)
    let floor = |v: f64| {
        let t = v as i64;
        t - i64::from((t as f64) > v)
    };
    let first = floor(a - HALF);
    let steps = (floor(a + HALF) - first) as u32;
    sector_run(first.rem_euclid(16) as u32, steps)
}

impl Sim {
    /// One sonar reading for robot `i`'s disc, mm (None = the reading was lost); `facing`
    /// is the unit vector of the robot's heading.
    #[inline(never)]
    pub(super) fn sonar(&mut self, i: usize, disc: usize, facing: V2) -> Option<u16> {
        let noise = &self.scenario.noise;
        let (dropout, specular_deg, sigma_m) = (
            noise.sonar_dropout,
            noise.sonar_specular_deg,
            noise.sonar_sigma_m,
        );
        if dropout > 0.0 && self.rng.gen_bool(dropout.min(1.0)) {
            return None;
        }
        // (The buffers are borrowed as fields, not taken out and put back per firing.)
        let Sim {
            robots,
            neighbours,
            bounds,
            shapes,
            obstacles,
            obstacle_bounds,
            obstacle_grid,
            scratch: near,
            cone_shapes: cands,
            all_discs,
            ..
        } = self;
        let r = &mut robots[i];
        let (x, y, th) = r.pose;
        let SonarDisc {
            heading_rad,
            turn: (s_d, c_d),
            x_m: sx,
            y_m: sy,
        } = r.sonar_discs[disc];
        let (c_th, s_th) = (facing.x, facing.y);
        let o = V2::new(x + sx * c_th - sy * s_th, y + sx * s_th + sy * c_th);
        // The disc's axis: the heading turned by the disc's angle.
        let axis = V2::new(c_th * c_d - s_th * s_d, s_th * c_d + c_th * s_d);
        let turned = |c: f64, s: f64| V2::new(axis.x * c - axis.y * s, axis.x * s + axis.y * c);
        // Only what a ray of the cone can reach: within range and inside the 30° cone
        // (a conservative test on bounding circles, so the echoes are exactly those of
        // casting every ray at everything near).
        cands.clear();
        // The sectors the cone's rays point into: a robot outside them is not tested.
        let cone = r.cones.of(disc, th, heading_rad);
        // (A slice: its length and address stay in registers through the loop.)
        let bounds: &[(V2, f64)] = bounds;
        for &(j, sectors) in &neighbours.sonar[i] {
            if sectors & cone == 0 {
                continue;
            }
            let (c, r) = bounds[j as usize];
            if let Some(d2) = in_cone(o, axis, c, r) {
                cands.push((d2.sqrt() - r, InCone::Robot(j)));
            }
        }
        if !obstacles.is_empty() {
            // The sector's bounding box: the apex and points along the 5 m arc, widened by
            // more than the arc's sagitta between them.
            let (mut lo, mut hi) = (o, o);
            for (c, s) in [ROT[0], ROT[3], ROT[6], ROT[9], ROT[12]] {
                let u = turned(c, s);
                let p = V2::new(o.x + SONAR_REACH_M * u.x, o.y + SONAR_REACH_M * u.y);
                (lo, hi) = (
                    V2::new(lo.x.min(p.x), lo.y.min(p.y)),
                    V2::new(hi.x.max(p.x), hi.y.max(p.y)),
                );
            }
            let pad = 0.05;
            let (lo, hi) = (
                V2::new(lo.x - pad, lo.y - pad),
                V2::new(hi.x + pad, hi.y + pad),
            );
            near.clear();
            obstacle_grid.query_box(lo, hi, near);
            for &k in near.iter() {
                let (c, r) = obstacle_bounds[k];
                if let Some(d2) = in_cone(o, axis, c, r) {
                    cands.push((d2.sqrt() - r, InCone::Obstacle(k as u32)));
                }
            }
        }
        let mut best = f64::INFINITY;
        if !cands.is_empty() {
            // Seven rays across the 30° cone, 5° apart; the nearest echo wins.
            let rays: [V2; 7] = std::array::from_fn(|k| {
                let (c, s) = ROT[2 * k];
                turned(c, s)
            });
            // Nearest bound first: a shape whose bounding circle stays farther from the
            // sensor than the nearest echo so far has no nearer echo, and is passed over
            // (the nearest echo is the same as from casting at every shape, in any order).
            if cands.len() > 1 {
                cands.sort_unstable_by(|a, b| a.0.total_cmp(&b.0));
            }
            for &(near_m, which) in cands.iter() {
                // (1 nm for rounding; an infinite `best` passes everything.)
                if near_m > best + 1e-9 {
                    continue;
                }
                let sh = match which {
                    // A disc robot is its bound (without specular misses, which ask the
                    // shape for its incidence).
                    InCone::Robot(j) if *all_discs && specular_deg <= 0.0 => {
                        circle_rays(bounds[j as usize], o, &rays, |_, t| {
                            if t < best {
                                best = t;
                            }
                        });
                        continue;
                    }
                    InCone::Robot(j) => &shapes[j as usize],
                    InCone::Obstacle(k) => &obstacles[k as usize],
                };
                sh.rays(o, &rays, |k, t| {
                    if specular_deg > 0.0 {
                        let d = rays[k];
                        let p = V2::new(o.x + d.x * t, o.y + d.y * t);
                        if sh.incidence(p, d) > deg(specular_deg) {
                            return;
                        }
                    }
                    // (`best` is never NaN, and a NaN `t` is no echo, as with `min`.)
                    if t < best {
                        best = t;
                    }
                });
            }
        }
        if !best.is_finite() || best > SONAR_REACH_M {
            return Some(5000);
        }
        if sigma_m > 0.0 {
            // Box–Muller.
            let (u1, u2): (f64, f64) = (self.rng.gen_range(1e-12..1.0), self.rng.r#gen());
            best += sigma_m * (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos();
        }
        Some(crate::arcos::round_as(
            best.clamp(0.1, SONAR_REACH_M) * 1000.0,
            0,
            u16::MAX,
        ))
    }
}
