//! The simulated world: obstacles (rotated boxes, circles, wall segments), robot
//! footprints (P3-DX circle, P3-AT rectangle), sonar cones, clearances and contact.
//! All in metres and radians, `f64`.

/// A 2-D point or vector.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct V2 {
    /// x, m.
    pub x: f64,
    /// y, m.
    pub y: f64,
}

impl V2 {
    /// Make a vector.
    pub const fn new(x: f64, y: f64) -> Self {
        V2 { x, y }
    }
    /// `self − o`.
    pub(crate) fn sub(self, o: V2) -> V2 {
        V2::new(self.x - o.x, self.y - o.y)
    }
    fn add(self, o: V2) -> V2 {
        V2::new(self.x + o.x, self.y + o.y)
    }
    fn scale(self, k: f64) -> V2 {
        V2::new(self.x * k, self.y * k)
    }
    /// The dot product.
    pub(crate) fn dot(self, o: V2) -> f64 {
        self.x * o.x + self.y * o.y
    }
    /// The cross product's z (positive: `o` is counter-clockwise of `self`).
    pub(crate) fn cross(self, o: V2) -> f64 {
        self.x * o.y - self.y * o.x
    }
    /// Length.
    pub fn norm(self) -> f64 {
        self.x.hypot(self.y)
    }
    /// Turned by the angle whose (sin, cos) is `(s, c)`.
    fn turned(self, (s, c): (f64, f64)) -> V2 {
        V2::new(c * self.x - s * self.y, s * self.x + c * self.y)
    }
}

/// The most rays [`Shape::rays`] casts at a polygon edge by edge (the sonar casts 7).
const MAX_RAYS: usize = 8;

/// A convex shape.
#[derive(Debug, Clone, PartialEq)]
pub enum Shape {
    /// A disc.
    Circle {
        /// Centre.
        c: V2,
        /// Radius, m.
        r: f64,
    },
    /// A convex polygon, counter-clockwise (boxes), or a segment (two points).
    Poly(Vec<V2>),
}

impl Shape {
    /// A box of size `w × h` centred at `c`, rotated by `angle_rad`.
    pub fn rect(c: V2, w: f64, h: f64, angle_rad: f64) -> Shape {
        let (hw, hh) = (w / 2.0, h / 2.0);
        let pts = [
            V2::new(-hw, -hh),
            V2::new(hw, -hh),
            V2::new(hw, hh),
            V2::new(-hw, hh),
        ];
        // (One sine and cosine for the four corners.)
        let turn = angle_rad.sin_cos();
        Shape::Poly(pts.iter().map(|p| p.turned(turn).add(c)).collect())
    }

    /// A wall segment.
    pub fn segment(a: V2, b: V2) -> Shape {
        Shape::Poly(vec![a, b])
    }

    /// The edges, in order (a segment has one; a circle none), without an allocation:
    /// clearances and rays ask for them at every step.
    fn edges(&self) -> impl Iterator<Item = (V2, V2)> + '_ {
        let p: &[V2] = match self {
            Shape::Circle { .. } => &[],
            Shape::Poly(p) => p,
        };
        let n = if p.len() == 2 { 1 } else { p.len() };
        (0..n).map(move |i| (p[i], p[(i + 1) % p.len()]))
    }

    /// Return a bounding circle (centre, radius), for the spatial index.
    pub fn bound(&self) -> (V2, f64) {
        match self {
            Shape::Circle { c, r } => (*c, *r),
            Shape::Poly(p) => {
                let n = p.len() as f64;
                let c = p
                    .iter()
                    .fold(V2::default(), |a, q| a.add(*q))
                    .scale(1.0 / n);
                let r = p.iter().map(|q| q.sub(c).norm()).fold(0.0, f64::max);
                (c, r)
            }
        }
    }

    /// The axis-aligned box around the shape: its lowest and highest corners.
    pub fn aabb(&self) -> (V2, V2) {
        match self {
            Shape::Circle { c, r } => (V2::new(c.x - r, c.y - r), V2::new(c.x + r, c.y + r)),
            Shape::Poly(p) => p.iter().fold(
                (
                    V2::new(f64::INFINITY, f64::INFINITY),
                    V2::new(f64::NEG_INFINITY, f64::NEG_INFINITY),
                ),
                |(lo, hi), q| {
                    (
                        V2::new(lo.x.min(q.x), lo.y.min(q.y)),
                        V2::new(hi.x.max(q.x), hi.y.max(q.y)),
                    )
                },
            ),
        }
    }

    /// Return true if `p` is inside (polygons with three or more points, circles).
    fn contains(&self, p: V2) -> bool {
        match self {
            Shape::Circle { c, r } => p.sub(*c).norm() <= *r,
            Shape::Poly(pts) if pts.len() >= 3 => (0..pts.len()).all(|i| {
                let (a, b) = (pts[i], pts[(i + 1) % pts.len()]);
                b.sub(a).cross(p.sub(a)) >= 0.0
            }),
            Shape::Poly(_) => false,
        }
    }

    /// Distance along the ray `o + t d` (|d| = 1) to the first hit, if any.
    pub fn ray(&self, o: V2, d: V2) -> Option<f64> {
        match self {
            Shape::Circle { c, r } => {
                let oc = o.sub(*c);
                let b = oc.dot(d);
                let cc = oc.dot(oc) - r * r;
                let disc = b * b - cc;
                if disc < 0.0 {
                    return None;
                }
                let s = disc.sqrt();
                let t1 = -b - s;
                let t2 = -b + s;
                if t1 >= 0.0 {
                    Some(t1)
                } else if t2 >= 0.0 {
                    Some(0.0)
                } else {
                    None
                }
            }
            Shape::Poly(_) => {
                let mut best: Option<f64> = None;
                for (a, b) in self.edges() {
                    let e = b.sub(a);
                    let den = d.cross(e);
                    if den.abs() < 1e-12 {
                        continue;
                    }
                    let t = a.sub(o).cross(e) / den;
                    let u = a.sub(o).cross(d) / den;
                    if t >= 0.0 && (0.0..=1.0).contains(&u) {
                        best = Some(best.map_or(t, |x: f64| x.min(t)));
                    }
                }
                best
            }
        }
    }

    /// [`Shape::ray`] for each of the rays `o + t ds[k]`, calling `hit(k, t)` for each one
    /// that hits: the same numbers, with what does not depend on the ray worked out once.
    pub fn rays(&self, o: V2, ds: &[V2], mut hit: impl FnMut(usize, f64)) {
        match self {
            Shape::Circle { c, r } => circle_rays((*c, *r), o, ds, hit),
            // (Out of line: the sonar's loop over robots, all discs, stays small.)
            Shape::Poly(_) => self.poly_rays(o, ds, &mut hit),
        }
    }

    /// [`Shape::rays`] for a polygon. Up to [`MAX_RAYS`] rays go edge by edge, each ray
    /// keeping its nearest hit so far: an edge's offset from `o` and its `t` numerator
    /// are the same for every ray. The same products and the same minima, in the same
    /// order, as [`Shape::ray`] for each ray.
    #[inline(never)]
    fn poly_rays(&self, o: V2, ds: &[V2], hit: &mut impl FnMut(usize, f64)) {
        if ds.len() > MAX_RAYS {
            for (k, d) in ds.iter().enumerate() {
                if let Some(t) = self.ray(o, *d) {
                    hit(k, t);
                }
            }
            return;
        }
        let mut best = [None::<f64>; MAX_RAYS];
        for (a, b) in self.edges() {
            let e = b.sub(a);
            let ao = a.sub(o);
            let num_t = ao.cross(e);
            for (d, best) in ds.iter().zip(best.iter_mut()) {
                let den = d.cross(e);
                if den.abs() < 1e-12 {
                    continue;
                }
                let t = num_t / den;
                let u = ao.cross(*d) / den;
                if t >= 0.0 && (0.0..=1.0).contains(&u) {
                    *best = Some(best.map_or(t, |x: f64| x.min(t)));
                }
            }
        }
        for (k, t) in best.iter().take(ds.len()).enumerate() {
            if let Some(t) = *t {
                hit(k, t);
            }
        }
    }

    /// The incidence angle of a ray hitting this shape at `p` (0 = head on), rad.
    pub fn incidence(&self, p: V2, d: V2) -> f64 {
        let n = match self {
            Shape::Circle { c, .. } => p.sub(*c),
            Shape::Poly(_) => {
                let mut best = (f64::INFINITY, V2::new(1.0, 0.0));
                for (a, b) in self.edges() {
                    let dist = point_segment(p, a, b);
                    if dist < best.0 {
                        let e = b.sub(a);
                        best = (dist, V2::new(-e.y, e.x));
                    }
                }
                best.1
            }
        };
        let n = n.scale(1.0 / n.norm().max(1e-12));
        n.dot(d).abs().clamp(0.0, 1.0).acos()
    }
}

fn point_segment(p: V2, a: V2, b: V2) -> f64 {
    let e = b.sub(a);
    let l2 = e.dot(e);
    let t = if l2 > 0.0 {
        (p.sub(a).dot(e) / l2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    // √(dx² + dy²), not `hypot` (as for two discs): no overflow at metres, and one
    // instruction where `hypot` is a libm call, for every edge of every clearance.
    let d = p.sub(a.add(e.scale(t)));
    d.dot(d).sqrt()
}

fn segment_segment(a: V2, b: V2, c: V2, d: V2) -> f64 {
    let (e, f) = (b.sub(a), d.sub(c));
    let den = e.cross(f);
    if den.abs() > 1e-12 {
        let t = c.sub(a).cross(f) / den;
        let u = c.sub(a).cross(e) / den;
        if (0.0..=1.0).contains(&t) && (0.0..=1.0).contains(&u) {
            return 0.0;
        }
    }
    point_segment(a, c, d)
        .min(point_segment(b, c, d))
        .min(point_segment(c, a, b))
        .min(point_segment(d, a, b))
}

/// Signed distance between two shapes: the gap, or minus an estimate of the
/// penetration when they overlap. Inline for two discs (P3-DX footprints, the commonest
/// pair a step measures); shapes with a polygon go to a separate, outlined function.
#[inline]
pub fn clearance(s: &Shape, t: &Shape) -> f64 {
    match (s, t) {
        (Shape::Circle { c: a, r: ra }, Shape::Circle { c: b, r: rb }) => {
            circle_clearance((*a, *ra), (*b, *rb))
        }
        _ => clearance_with_polygon(s, t),
    }
}

/// [`Shape::rays`] for the disc `(centre, radius)` `(c, r)`.
#[inline]
pub fn circle_rays((c, r): (V2, f64), o: V2, ds: &[V2], mut hit: impl FnMut(usize, f64)) {
    let oc = o.sub(c);
    let cc = oc.dot(oc) - r * r;
    for (k, d) in ds.iter().enumerate() {
        let b = oc.dot(*d);
        let disc = b * b - cc;
        if disc < 0.0 {
            continue;
        }
        let s = disc.sqrt();
        let (t1, t2) = (-b - s, -b + s);
        if t1 >= 0.0 {
            hit(k, t1);
        } else if t2 >= 0.0 {
            hit(k, 0.0);
        }
    }
}

/// [`clearance`] of the discs `(centre, radius)` `a` and `b`.
#[inline]
pub fn circle_clearance((a, ra): (V2, f64), (b, rb): (V2, f64)) -> f64 {
    // √(dx² + dy²), not `hypot`: no overflow can happen at metres, and the square root is
    // one instruction where `hypot` is a libm call.
    let d = a.sub(b);
    d.dot(d).sqrt() - ra - rb
}

/// [`clearance`] where at least one shape is a polygon.
fn clearance_with_polygon(s: &Shape, t: &Shape) -> f64 {
    match (s, t) {
        (Shape::Circle { .. }, Shape::Circle { .. }) => clearance(s, t),
        (Shape::Circle { c, r }, p @ Shape::Poly(_))
        | (p @ Shape::Poly(_), Shape::Circle { c, r }) => {
            let d = p
                .edges()
                .map(|(a, b)| point_segment(*c, a, b))
                .fold(f64::INFINITY, f64::min);
            if p.contains(*c) { -(d + r) } else { d - r }
        }
        (Shape::Poly(pa), Shape::Poly(pb)) => {
            let mut d = f64::INFINITY;
            for (a, b) in s.edges() {
                for (c, e) in t.edges() {
                    d = d.min(segment_segment(a, b, c, e));
                }
            }
            let inside = pa.iter().any(|p| t.contains(*p)) || pb.iter().any(|p| s.contains(*p));
            if inside {
                -d.max(1e-3)
            } else if d == 0.0 {
                -1e-3
            } else {
                d
            }
        }
    }
}

/// A robot's footprint at a pose.
pub fn footprint(model: &firmware::model::RobotModel, x: f64, y: f64, th: f64) -> Shape {
    if model.footprint_radius_mm > 0 {
        Shape::Circle {
            c: V2::new(x, y),
            r: f64::from(model.footprint_radius_mm) / 1000.0,
        }
    } else {
        Shape::rect(
            V2::new(x, y),
            2.0 * f64::from(model.footprint_half_length_mm) / 1000.0,
            2.0 * f64::from(model.footprint_half_width_mm) / 1000.0,
            th,
        )
    }
}

/// A uniform grid over bounding circles: neighbour queries cost about the number of
/// nearby things, not all pairs. Each item sits in the cell of its centre; queries widen
/// by the largest radius placed, so nothing is listed twice. Items are moved with
/// [`Grid::place`], which touches the cells only when an item crosses into another one
/// (robots move about a centimetre per step, cells are metres).
#[derive(Debug, Clone, Default)]
pub struct Grid {
    inv_cell: f64,
    origin: (i32, i32),
    size: (i32, i32),
    cells: Vec<Vec<usize>>,
    /// Per item id: its centre, and its cell if the grid covers it.
    items: Vec<Option<(V2, Option<usize>)>>,
    max_r: f64,
}

/// `floor(q)` as `i32` for the grid's range, without a call to `floor`.
#[inline]
fn floor_i32(q: f64) -> i32 {
    let t = q as i32;
    if f64::from(t) > q { t - 1 } else { t }
}

impl Grid {
    /// A grid of `cell_m` cells.
    pub fn new(cell_m: f64) -> Self {
        Grid {
            inv_cell: 1.0 / cell_m,
            ..Grid::default()
        }
    }

    fn key(&self, x: f64, y: f64) -> (i32, i32) {
        (floor_i32(x * self.inv_cell), floor_i32(y * self.inv_cell))
    }

    /// Forget everything.
    pub fn clear(&mut self) {
        // Only the cells that hold something: a grid over a large, sparse world has far
        // more cells than items.
        for (_, cell) in self.items.drain(..).flatten() {
            if let Some(idx) = cell {
                self.cells[idx].clear();
            }
        }
        self.max_r = 0.0;
    }

    /// The cell of a point, if the grid covers it.
    fn index(&self, c: V2) -> Option<usize> {
        let (gx, gy) = self.key(c.x, c.y);
        let (ox, oy) = self.origin;
        let (w, h) = self.size;
        (gx >= ox && gy >= oy && gx < ox + w && gy < oy + h && !self.cells.is_empty())
            .then(|| ((gy - oy) * w + (gx - ox)) as usize)
    }

    /// Put item `i` (new or placed before) at bounding circle `(c, r)`.
    pub fn place(&mut self, i: usize, c: V2, r: f64) {
        self.max_r = self.max_r.max(r);
        if self.items.len() <= i {
            self.items.resize(i + 1, None);
        }
        let idx = self.index(c);
        let old = self.items[i].and_then(|(_, cell)| cell);
        self.items[i] = Some((c, idx));
        if idx.is_some() && idx == old {
            return;
        }
        if let Some(o) = old {
            let cell = &mut self.cells[o];
            if let Some(k) = cell.iter().position(|&x| x == i) {
                cell.swap_remove(k);
            }
        }
        match idx {
            Some(n) => self.cells[n].push(i),
            None => self.rebuild(),
        }
    }

    /// Re-lay the cells over the bounding box of all items.
    fn rebuild(&mut self) {
        let keys: Vec<(usize, (i32, i32))> = self
            .items
            .iter()
            .enumerate()
            .filter_map(|(i, it)| it.map(|(c, _)| (i, self.key(c.x, c.y))))
            .collect();
        let (x0, x1) = keys.iter().fold((i32::MAX, i32::MIN), |(a, b), (_, k)| {
            (a.min(k.0), b.max(k.0))
        });
        let (y0, y1) = keys.iter().fold((i32::MAX, i32::MIN), |(a, b), (_, k)| {
            (a.min(k.1), b.max(k.1))
        });
        // Some slack so a moving fleet does not re-lay every step.
        self.origin = (x0 - 4, y0 - 4);
        self.size = (x1 - x0 + 9, y1 - y0 + 9);
        let n = (self.size.0 * self.size.1) as usize;
        self.cells.iter_mut().for_each(Vec::clear);
        self.cells.resize_with(n, Vec::new);
        for (i, k) in keys {
            let idx = ((k.1 - self.origin.1) * self.size.0 + (k.0 - self.origin.0)) as usize;
            self.cells[idx].push(i);
            if let Some((_, cell)) = &mut self.items[i] {
                *cell = Some(idx);
            }
        }
    }

    /// Items whose bounding circles may meet the disc `(c, r)` (ascending, no repeats).
    pub fn query(&self, c: V2, r: f64, out: &mut Vec<usize>) {
        self.query_box(V2::new(c.x - r, c.y - r), V2::new(c.x + r, c.y + r), out);
    }

    /// List (sorted) every item whose bounding circle may touch the box `lo`..`hi`.
    pub fn query_box(&self, lo: V2, hi: V2, out: &mut Vec<usize>) {
        self.query_box_unsorted(lo, hi, out);
        out.sort_unstable();
    }

    /// As [`Self::query_box`], in the grid's own (deterministic) order, for callers whose
    /// result does not depend on the order (minima, any-hit tests).
    pub fn query_box_unsorted(&self, lo: V2, hi: V2, out: &mut Vec<usize>) {
        out.clear();
        if self.cells.is_empty() {
            return;
        }
        let r = self.max_r;
        let (ox, oy) = self.origin;
        let (w, h) = self.size;
        let (x0, y0) = self.key(lo.x - r, lo.y - r);
        let (x1, y1) = self.key(hi.x + r, hi.y + r);
        for gy in y0.max(oy)..=y1.min(oy + h - 1) {
            let row = ((gy - oy) * w - ox) as isize;
            for gx in x0.max(ox)..=x1.min(ox + w - 1) {
                // Cells hold a few items: a loop beats a memcpy call per cell.
                if let Some(cell) = self.cells.get((row + gx as isize) as usize) {
                    for &i in cell {
                        out.push(i);
                    }
                }
            }
        }
    }
}

/// A grid over things that never move (the obstacles): each is listed in every cell its
/// axis-aligned box covers, so a query looks at the cells its own box covers, however
/// long a wall is ([`Grid`] widens every query by the largest item's radius, which for a
/// room's walls is half the room).
#[derive(Debug, Clone, Default)]
pub struct StaticGrid {
    inv_cell: f64,
    origin: (i32, i32),
    size: (i32, i32),
    cells: Vec<Vec<usize>>,
    /// Per item, the last query that listed it (a wall is in many of a query's cells).
    seen: Vec<u32>,
    query: u32,
}

impl StaticGrid {
    /// The most cells a grid is given (a million: 24 MB of empty cells at most).
    pub const MAX_CELLS: usize = 1 << 20;

    /// A grid of `cell_m` cells over items with these boxes (lowest, highest corner); an
    /// item's id is its index. Items with a box that is not finite are left out. Over a
    /// world so wide that it would take more than [`StaticGrid::MAX_CELLS`] cells, the
    /// cells are made wider.
    pub fn new(boxes: &[(V2, V2)], cell_m: f64) -> Self {
        let finite = |b: &(V2, V2)| [b.0.x, b.0.y, b.1.x, b.1.y].iter().all(|v| v.is_finite());
        let (mut lo, mut hi) = (V2::new(f64::MAX, f64::MAX), V2::new(f64::MIN, f64::MIN));
        for b in boxes.iter().filter(|b| finite(b)) {
            (lo, hi) = (
                V2::new(lo.x.min(b.0.x), lo.y.min(b.0.y)),
                V2::new(hi.x.max(b.1.x), hi.y.max(b.1.y)),
            );
        }
        let mut cell_m = cell_m;
        let cells_of = |m: f64| ((hi.x - lo.x) / m + 2.0) * ((hi.y - lo.y) / m + 2.0);
        // (No finite box: no extent, and an empty grid below.)
        while lo.x <= hi.x && cells_of(cell_m) > Self::MAX_CELLS as f64 {
            cell_m *= 2.0;
        }
        let inv_cell = 1.0 / cell_m;
        let key = |p: V2| (floor_i32(p.x * inv_cell), floor_i32(p.y * inv_cell));
        // (Item, lowest cell, highest cell.)
        type Cell = (i32, i32);
        let keys: Vec<(usize, Cell, Cell)> = boxes
            .iter()
            .enumerate()
            .filter(|(_, b)| finite(b))
            .map(|(i, b)| (i, key(b.0), key(b.1)))
            .collect();
        let Some(x0) = keys.iter().map(|k| k.1.0).min() else {
            return StaticGrid {
                inv_cell,
                ..StaticGrid::default()
            };
        };
        let y0 = keys.iter().map(|k| k.1.1).min().unwrap_or(x0);
        let x1 = keys.iter().map(|k| k.2.0).max().unwrap_or(x0);
        let y1 = keys.iter().map(|k| k.2.1).max().unwrap_or(y0);
        let size = (x1 - x0 + 1, y1 - y0 + 1);
        let mut cells = vec![Vec::new(); (size.0 as usize) * (size.1 as usize)];
        for (i, lo, hi) in keys {
            for gy in lo.1..=hi.1 {
                for gx in lo.0..=hi.0 {
                    cells[((gy - y0) * size.0 + (gx - x0)) as usize].push(i);
                }
            }
        }
        StaticGrid {
            inv_cell,
            origin: (x0, y0),
            size,
            cells,
            seen: vec![0; boxes.len()],
            query: 0,
        }
    }

    /// Every item whose box meets the square around `c` of half-side `r` (so every item
    /// with a point within `r` of `c`), as [`StaticGrid::query_box`].
    pub fn query(&mut self, c: V2, r: f64, out: &mut Vec<usize>) {
        self.query_box(V2::new(c.x - r, c.y - r), V2::new(c.x + r, c.y + r), out);
    }

    /// Every item whose box meets the box `lo`..`hi` (and maybe some more in the same
    /// cells), ascending, without repeats.
    pub fn query_box(&mut self, lo: V2, hi: V2, out: &mut Vec<usize>) {
        out.clear();
        if self.cells.is_empty() {
            return;
        }
        let (ox, oy) = self.origin;
        let (w, h) = self.size;
        // (An infinite box is clamped to the whole grid first; a NaN one finds nothing.)
        let key = |v: f64| floor_i32(v.clamp(-1e9, 1e9) * self.inv_cell);
        let span = |a: f64, b: f64, o: i32, n: i32| {
            if a.is_nan() || b.is_nan() {
                (1, 0)
            } else {
                (key(a).max(o) - o, key(b).min(o + n - 1) - o)
            }
        };
        let ((x0, x1), (y0, y1)) = (span(lo.x, hi.x, ox, w), span(lo.y, hi.y, oy, h));
        if x0 == x1 && y0 == y1 {
            // One cell: its list is ascending, without repeats.
            if let Some(cell) = self.cells.get((y0 * w + x0) as usize) {
                out.extend_from_slice(cell);
            }
            return;
        }
        self.query = self.query.wrapping_add(1);
        if self.query == 0 {
            // (Once in 4 billion queries: no stale mark may match.)
            self.seen.iter_mut().for_each(|s| *s = 0);
            self.query = 1;
        }
        for gy in y0..=y1 {
            for gx in x0..=x1 {
                let Some(cell) = self.cells.get((gy * w + gx) as usize) else {
                    continue;
                };
                for &i in cell {
                    if let Some(s) = self.seen.get_mut(i)
                        && *s != self.query
                    {
                        *s = self.query;
                        out.push(i);
                    }
                }
            }
        }
        out.sort_unstable();
    }
}

/// The smallest distance between any two of `points` (`hypot` of their differences), or
/// infinity for fewer than two, without looking at every pair: the points are hashed into
/// square cells, and only pairs in neighbouring cells are measured. A closest pair no
/// farther apart than a cell is always in neighbouring cells, so a minimum found within
/// a cell's width (less a margin for the cell keys' rounding) is the answer; otherwise
/// the cells double and the search repeats. The result is exactly that of the all-pairs
/// minimum.
pub fn closest_pair_m(points: &[(f64, f64)], first_cell_m: f64) -> f64 {
    let finite = points.iter().all(|p| p.0.is_finite() && p.1.is_finite());
    if points.len() < 2 || !finite || first_cell_m.is_nan() || first_cell_m <= 0.0 {
        return all_pairs_min(points);
    }
    let (mut lo, mut hi) = (
        (f64::INFINITY, f64::INFINITY),
        (f64::NEG_INFINITY, f64::NEG_INFINITY),
    );
    for p in points {
        lo = (lo.0.min(p.0), lo.1.min(p.1));
        hi = (hi.0.max(p.0), hi.1.max(p.1));
    }
    let span = (hi.0 - lo.0).max(hi.1 - lo.1);
    let mut cell = first_cell_m;
    let mut cells: std::collections::HashMap<(i64, i64), Vec<usize>> = Default::default();
    loop {
        // One cell over everything: every pair is a neighbour pair anyway.
        if cell >= span || !cell.is_finite() {
            return all_pairs_min(points);
        }
        cells.values_mut().for_each(Vec::clear);
        let key = |p: (f64, f64)| {
            (
                ((p.0 - lo.0) / cell).floor() as i64,
                ((p.1 - lo.1) / cell).floor() as i64,
            )
        };
        for (i, &p) in points.iter().enumerate() {
            cells.entry(key(p)).or_default().push(i);
        }
        let mut d = f64::INFINITY;
        for (i, &p) in points.iter().enumerate() {
            let (kx, ky) = key(p);
            for gx in kx - 1..=kx + 1 {
                for gy in ky - 1..=ky + 1 {
                    let Some(members) = cells.get(&(gx, gy)) else {
                        continue;
                    };
                    for &j in members.iter().filter(|&&j| j > i) {
                        let q = points[j];
                        d = d.min((p.0 - q.0).hypot(p.1 - q.1));
                    }
                }
            }
        }
        if d <= cell * (1.0 - 1e-6) {
            return d;
        }
        cell *= 2.0;
    }
}

fn all_pairs_min(points: &[(f64, f64)]) -> f64 {
    let mut d = f64::INFINITY;
    for (a, p) in points.iter().enumerate() {
        for q in &points[a + 1..] {
            d = d.min((p.0 - q.0).hypot(p.1 - q.1));
        }
    }
    d
}

#[cfg(test)]
mod test {
    use super::*;

    #[test]
    fn closest_pair_is_the_all_pairs_minimum() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let mut sets: Vec<Vec<(f64, f64)>> = vec![
            vec![],
            vec![(1.0, 2.0)],
            vec![(0.0, 0.0), (3.0, 4.0)],
            vec![(1.0, 1.0), (1.0, 1.0), (50.0, 50.0)],
            // On cell boundaries, and far apart (cells must double many times).
            vec![(0.0, 0.0), (6.0, 0.0), (12.0, 0.0), (1000.0, -1000.0)],
            (0..40)
                .map(|i| (i as f64 * 97.0, -(i as f64) * 31.0))
                .collect(),
            // With 1 m cells the closest pair (1.02 m) sits two cells apart, and a
            // farther one (2.81 m) in neighbouring cells: 2.81 is not the answer.
            vec![(0.0, 0.0), (1.99, 1.99), (10.99, 0.0), (12.01, 0.0)],
        ];
        for n in [3, 10, 100, 400] {
            for spread in [0.5, 5.0, 50.0, 5000.0] {
                sets.push(
                    (0..n)
                        .map(|_| {
                            (
                                rng.gen_range(-spread..spread),
                                rng.gen_range(-spread..spread),
                            )
                        })
                        .collect(),
                );
            }
        }
        // A ring, as in a circle swap.
        sets.push(
            (0..300)
                .map(|k| {
                    let a = k as f64 * std::f64::consts::TAU / 300.0;
                    (60.0 * a.cos(), 60.0 * a.sin())
                })
                .collect(),
        );
        for pts in &sets {
            for first in [0.01, 1.0, 6.0, 1e9] {
                assert_eq!(
                    closest_pair_m(pts, first).to_bits(),
                    all_pairs_min(pts).to_bits(),
                    "{} points, first cell {first}",
                    pts.len()
                );
            }
        }
    }

    #[test]
    fn grid_clear_forgets_every_item_and_queries_find_the_new_ones() {
        let mut g = Grid::new(2.0);
        for i in 0..50 {
            g.place(i, V2::new(i as f64 * 3.0, 1.0), 0.3);
        }
        let mut out = Vec::new();
        g.query(V2::new(30.0, 1.0), 1.0, &mut out);
        assert_eq!(out, [10]);
        g.clear();
        g.query(V2::new(30.0, 1.0), 1.0, &mut out);
        assert!(out.is_empty());
        g.place(7, V2::new(60.0, 1.0), 0.3);
        g.place(8, V2::new(-20.0, 4.0), 0.3);
        g.query(V2::new(30.0, 1.0), 100.0, &mut out);
        assert_eq!(out, [7, 8]);
        g.query_box_unsorted(V2::new(59.0, 0.0), V2::new(61.0, 2.0), &mut out);
        assert_eq!(out, [7]);
    }

    #[test]
    fn grid_place_moves_an_item_across_cells() {
        let mut g = Grid::new(2.0);
        for i in 0..10 {
            g.place(i, V2::new(i as f64, 0.0), 0.2);
        }
        let mut out = Vec::new();
        // Item 3 walks far away, in steps and then in one jump off the laid-out cells.
        for k in 1..=20 {
            g.place(3, V2::new(3.0, 0.5 * k as f64), 0.2);
        }
        g.place(3, V2::new(500.0, -300.0), 0.2);
        g.query(V2::new(3.0, 0.0), 0.5, &mut out);
        assert!(!out.contains(&3), "{out:?}");
        g.query(V2::new(500.0, -300.0), 0.5, &mut out);
        assert_eq!(out, [3]);
        g.query(V2::new(4.5, 0.0), 10.0, &mut out);
        assert_eq!(out, [0, 1, 2, 4, 5, 6, 7, 8, 9]);
    }

    #[test]
    fn rays_are_ray_one_by_one() {
        let shapes = [
            Shape::rect(V2::new(2.0, 0.3), 0.4, 0.6, 0.4),
            Shape::Circle {
                c: V2::new(1.5, -0.2),
                r: 0.25,
            },
            Shape::Circle {
                c: V2::new(0.05, 0.0),
                r: 0.25,
            },
        ];
        let o = V2::new(0.0, 0.0);
        let ds: Vec<V2> = (-6..=6)
            .map(|k| V2::new((0.1 * f64::from(k)).cos(), (0.1 * f64::from(k)).sin()))
            .collect();
        let bits = |v: &[Option<f64>]| v.iter().map(|t| t.map(f64::to_bits)).collect::<Vec<_>>();
        // Seven rays (the sonar's: polygons edge by edge) and thirteen (ray by ray).
        for ds in [&ds[3..10], &ds[..]] {
            for sh in &shapes {
                let mut got = vec![None; ds.len()];
                sh.rays(o, ds, |k, t| got[k] = Some(t));
                let want: Vec<Option<f64>> = ds.iter().map(|d| sh.ray(o, *d)).collect();
                assert_eq!(bits(&got), bits(&want));
                assert!(got.iter().any(Option::is_some));
            }
        }
        // Walls and boxes at random, from random origins, bit for bit.
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        let mut hits = 0;
        for _ in 0..2_000 {
            let c = V2::new(rng.gen_range(-3.0..3.0), rng.gen_range(-3.0..3.0));
            let sh = if rng.gen_bool(0.5) {
                Shape::segment(
                    c,
                    c.add(V2::new(rng.gen_range(-4.0..4.0), rng.gen_range(-4.0..4.0))),
                )
            } else {
                Shape::rect(
                    c,
                    rng.gen_range(0.1..2.0),
                    rng.gen_range(0.1..2.0),
                    rng.gen_range(-3.2..3.2),
                )
            };
            let o = V2::new(rng.gen_range(-3.0..3.0), rng.gen_range(-3.0..3.0));
            let a0: f64 = rng.gen_range(-3.2..3.2);
            let ds: Vec<V2> = (0..7)
                .map(|k| {
                    let a = a0 + 0.087 * f64::from(k);
                    V2::new(a.cos(), a.sin())
                })
                .collect();
            let mut got = vec![None; ds.len()];
            sh.rays(o, &ds, |k, t| got[k] = Some(t));
            let want: Vec<Option<f64>> = ds.iter().map(|d| sh.ray(o, *d)).collect();
            assert_eq!(bits(&got), bits(&want), "{sh:?} from {o:?}");
            hits += got.iter().flatten().count();
        }
        assert!(hits > 1_000, "{hits}");
    }

    #[test]
    fn rays_and_clearances() {
        let b = Shape::rect(V2::new(2.0, 0.0), 0.4, 0.4, 0.0);
        let t = b.ray(V2::new(0.0, 0.0), V2::new(1.0, 0.0)).unwrap();
        assert!((t - 1.8).abs() < 1e-9);
        assert!(b.ray(V2::new(0.0, 0.0), V2::new(-1.0, 0.0)).is_none());
        let c = Shape::Circle {
            c: V2::new(0.0, 3.0),
            r: 0.5,
        };
        assert!((c.ray(V2::new(0.0, 0.0), V2::new(0.0, 1.0)).unwrap() - 2.5).abs() < 1e-9);
        let r = Shape::Circle {
            c: V2::new(1.0, 0.0),
            r: 0.25,
        };
        assert!((clearance(&r, &b) - 0.55).abs() < 1e-9);
        let touching = Shape::Circle {
            c: V2::new(1.6, 0.0),
            r: 0.25,
        };
        assert!(clearance(&touching, &b) < 0.0);
        let r2 = Shape::rect(V2::new(2.0, 1.0), 0.4, 0.4, 0.3);
        assert!(clearance(&b, &r2) > 0.0);
        let r3 = Shape::rect(V2::new(2.1, 0.1), 0.4, 0.4, 0.3);
        assert!(clearance(&b, &r3) < 0.0);
        // Head-on incidence is 0, grazing is near π/2.
        assert!(b.incidence(V2::new(1.8, 0.0), V2::new(1.0, 0.0)) < 1e-6);
    }

    #[test]
    fn static_grid_lists_every_shape_near_a_box_once_in_order() {
        // Walls, boxes and discs at random; queries at random, some outside, some
        // infinite. Every shape with a point inside the query box (here: the point of the
        // shape nearest the box's centre) must be listed; the list ascends, without
        // repeats. The shapes are tested by their own edges and discs, not their boxes.
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        for _ in 0..40 {
            let shapes: Vec<Shape> = (0..rng.gen_range(0..30))
                .map(|_| {
                    let c = V2::new(rng.gen_range(-20.0..20.0), rng.gen_range(-20.0..20.0));
                    match rng.gen_range(0..3) {
                        0 => Shape::segment(
                            c,
                            c.add(V2::new(
                                rng.gen_range(-15.0..15.0),
                                rng.gen_range(-15.0..15.0),
                            )),
                        ),
                        1 => Shape::rect(
                            c,
                            rng.gen_range(0.1..3.0),
                            rng.gen_range(0.1..3.0),
                            rng.gen_range(-3.2..3.2),
                        ),
                        _ => Shape::Circle {
                            c,
                            r: rng.gen_range(0.05..2.0),
                        },
                    }
                })
                .collect();
            let boxes: Vec<(V2, V2)> = shapes.iter().map(Shape::aabb).collect();
            let mut g = StaticGrid::new(&boxes, rng.gen_range(0.5..3.0));
            let mut out = Vec::new();
            for q in 0..300 {
                let c = V2::new(rng.gen_range(-40.0..40.0), rng.gen_range(-40.0..40.0));
                let h = if q % 50 == 0 {
                    f64::INFINITY
                } else {
                    rng.gen_range(0.0..6.0)
                };
                g.query_box(
                    V2::new(c.x - h, c.y - h),
                    V2::new(c.x + h, c.y + h),
                    &mut out,
                );
                assert!(out.windows(2).all(|w| w[0] < w[1]), "{out:?}");
                for (i, sh) in shapes.iter().enumerate() {
                    // The point of the shape nearest the box's centre, within the box?
                    let d = match sh {
                        Shape::Circle { c: o, r } => {
                            let v = c.sub(*o);
                            let n = v.norm();
                            let p = if n <= *r { c } else { o.add(v.scale(r / n)) };
                            p.sub(c).x.abs().max(p.sub(c).y.abs())
                        }
                        Shape::Poly(_) => sh
                            .edges()
                            .map(|(a, b)| {
                                // Nearest point on the edge (Euclidean): inside the
                                // box if its offsets are.
                                let (ab, ac) = (b.sub(a), c.sub(a));
                                let t = (ac.dot(ab) / ab.dot(ab)).clamp(0.0, 1.0);
                                let p = a.add(ab.scale(t));
                                p.sub(c).x.abs().max(p.sub(c).y.abs())
                            })
                            .fold(f64::INFINITY, f64::min),
                    };
                    if d <= h {
                        assert!(
                            out.contains(&i),
                            "shape {i} {sh:?} at {d} of box {c:?} ± {h}"
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn a_static_grid_over_a_huge_world_stays_small() {
        // Two boxes 10 000 km apart: 2 m cells would be 10^13 of them.
        let boxes = [
            (V2::new(0.0, 0.0), V2::new(1.0, 1.0)),
            (V2::new(1e7, 1e7), V2::new(1e7 + 1.0, 1e7 + 1.0)),
        ];
        let mut g = StaticGrid::new(&boxes, 2.0);
        assert!(g.cells.len() <= StaticGrid::MAX_CELLS, "{}", g.cells.len());
        let mut out = Vec::new();
        g.query_box(V2::new(0.5, 0.5), V2::new(0.6, 0.6), &mut out);
        assert_eq!(out, [0]);
        g.query_box(V2::new(1e7, 1e7), V2::new(1e7 + 0.5, 1e7 + 0.5), &mut out);
        assert_eq!(out, [1]);
        // And over nothing (or nothing finite): an empty grid that finds nothing.
        for boxes in [vec![], vec![(V2::new(0.0, f64::NAN), V2::new(1.0, 1.0))]] {
            let mut g = StaticGrid::new(&boxes, 2.0);
            g.query(V2::new(0.0, 0.0), f64::INFINITY, &mut out);
            assert!(out.is_empty());
        }
    }

    #[test]
    fn grid_finds_neighbours() {
        let mut g = Grid::new(1.0);
        g.place(0, V2::new(0.0, 0.0), 0.3);
        g.place(1, V2::new(5.0, 5.0), 0.3);
        g.place(2, V2::new(0.9, 0.2), 0.3);
        let mut out = Vec::new();
        g.query(V2::new(0.0, 0.0), 1.0, &mut out);
        assert_eq!(out, [0, 2]);
    }
}
