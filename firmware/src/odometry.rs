//! Odometry as ARIA integrates it (aria-protocol.md §5.1, "How ARIA integrates odometry").
//!
//! The SIP carries x and y as 15-bit wrapping counters and θ in 4096ths of a turn. The
//! first SIP after connecting only sets the reference, so the pose starts at (0, 0, 0)
//! whatever the controller's counters say. Each later SIP adds the deltas: x/y deltas are
//! taken on the 15-bit values and unwrapped (above 0x1000 subtract 0x8000, below −0x1000
//! add 0x8000), so the robot may move up to 4.096 m (in units) between two SIPs.
//! Distances accumulate in SIP units and are converted once, so the conversion never
//! accumulates rounding error.

use crate::model::RobotModel;

/// Units per turn of the SIP heading.
pub const HEADING_UNITS_PER_TURN: i32 = 4096;

/// A pose in the odometry frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Pose {
    /// mm along the odometry frame's x axis.
    pub x_mm: i32,
    /// mm along the odometry frame's y axis.
    pub y_mm: i32,
    /// Heading in 4096ths of a turn, normalised to −2047..=2048 (ARIA's (−180°, 180°]).
    pub th_4096: i16,
}

impl Pose {
    /// Return the heading in tenths of a degree, −1799..=1800 (rounded).
    pub const fn th_ddeg(&self) -> i32 {
        let t = self.th_4096 as i32 * 3600;
        (if t >= 0 { t + 2048 } else { t - 2048 }) / HEADING_UNITS_PER_TURN
    }
}

/// ARIA's odometry integrator.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Odometry {
    prev: Option<(u16, u16, i16)>,
    x_units: i32,
    y_units: i32,
    th_4096: i16,
}

/// Unwrap the difference of two 15-bit counters.
pub const fn delta15(now: u16, prev: u16) -> i32 {
    let d = (now & 0x7FFF) as i32 - (prev & 0x7FFF) as i32;
    if d > 0x1000 {
        d - 0x8000
    } else if d < -0x1000 {
        d + 0x8000
    } else {
        d
    }
}

/// Normalise a heading in 4096ths to −2047..=2048.
pub const fn normalize_4096(th: i32) -> i16 {
    let mut t = th.rem_euclid(HEADING_UNITS_PER_TURN);
    if t > HEADING_UNITS_PER_TURN / 2 {
        t -= HEADING_UNITS_PER_TURN;
    }
    t as i16
}

impl Odometry {
    /// A fresh integrator: the next SIP sets the reference.
    pub const fn new() -> Self {
        Odometry {
            prev: None,
            x_units: 0,
            y_units: 0,
            th_4096: 0,
        }
    }

    /// Forget the reference and return to (0, 0, 0) (a new connection, or SETO).
    pub fn reset(&mut self) {
        *self = Self::new();
    }

    /// Feed the raw XPOS, YPOS and THPOS of a SIP.
    pub fn update(&mut self, xpos: u16, ypos: u16, thpos_4096: i16) {
        let delta = self.delta(xpos, ypos, thpos_4096);
        self.apply(delta, xpos, ypos, thpos_4096);
    }

    /// [`Self::update`] with the change already worked out by [`Self::delta`] for the
    /// same raw values (a caller that looked at it first need not work it out again).
    pub fn apply(&mut self, delta: Option<(i32, i32, i32)>, xpos: u16, ypos: u16, thpos_4096: i16) {
        if let Some((dx, dy, dth)) = delta {
            self.x_units = self.x_units.wrapping_add(dx);
            self.y_units = self.y_units.wrapping_add(dy);
            self.th_4096 = normalize_4096(i32::from(self.th_4096) + dth);
        }
        self.prev = Some((xpos, ypos, thpos_4096));
    }

    /// The change the SIP's raw XPOS, YPOS and THPOS would make, as [`Self::update`] would
    /// add it: (x units, y units, heading 4096ths in −2047..=2048); `None` before the
    /// reference.
    pub const fn delta(&self, xpos: u16, ypos: u16, thpos_4096: i16) -> Option<(i32, i32, i32)> {
        match self.prev {
            Some((px, py, pth)) => Some((
                delta15(xpos, px),
                delta15(ypos, py),
                normalize_4096(thpos_4096 as i32 - pth as i32) as i32,
            )),
            None => None,
        }
    }

    /// Return true once a reference SIP has been seen.
    pub const fn has_reference(&self) -> bool {
        self.prev.is_some()
    }

    /// Return the pose, converting distances with the model's DistConvFactor.
    pub const fn pose(&self, model: &RobotModel) -> Pose {
        Pose {
            x_mm: model.units_to_mm(self.x_units),
            y_mm: model.units_to_mm(self.y_units),
            th_4096: self.th_4096,
        }
    }
}

#[cfg(test)]
mod test {
    use super::*;
    use crate::model::{P3DX, P3DX_SH};

    #[test]
    fn first_sip_is_the_reference() {
        let mut o = Odometry::new();
        o.update(1000, 500, 1024);
        assert_eq!(o.pose(&P3DX_SH), Pose::default());
        o.update(1100, 450, 1024 + 512);
        assert_eq!(
            o.pose(&P3DX_SH),
            Pose {
                x_mm: 100,
                y_mm: -50,
                th_4096: 512
            }
        );
    }

    #[test]
    fn wrap_going_negative() {
        // The spec's live test: y crossing 0 downwards reported −92 mm.
        let mut o = Odometry::new();
        o.update(0, 0, 0);
        o.update(0, 0x7FFF - 91, 0);
        assert_eq!(o.pose(&P3DX_SH).y_mm, -92);
        // The high bit is ignored, as ARIA masks with 0x7FFF.
        o.update(0x8000, 0xFFFF - 91, 0);
        assert_eq!(o.pose(&P3DX_SH).y_mm, -92);
    }

    #[test]
    fn long_drive_across_many_wraps() {
        let mut o = Odometry::new();
        let mut x: u32 = 30000;
        o.update(x as u16, 0, 0);
        for _ in 0..100 {
            x += 4000; // 4 m per SIP, under the 4.096 m limit
            o.update((x & 0xFFFF) as u16, 0, 0);
        }
        assert_eq!(o.pose(&P3DX_SH).x_mm, 400_000);
        // Old controllers: 0.485 mm per unit, converted once at the end.
        assert_eq!(o.pose(&P3DX).x_mm, 194_000);
    }

    #[test]
    fn delta_is_what_update_adds() {
        let mut o = Odometry::new();
        assert_eq!(o.delta(10, 20, 30), None);
        o.update(0x7FF0, 5, 2000);
        assert_eq!(o.delta(0x0010, 0, -2000), Some((0x20, -5, 96)));
        o.update(0x0010, 0, -2000);
        assert_eq!(
            o.pose(&P3DX_SH),
            Pose {
                x_mm: 0x20,
                y_mm: -5,
                th_4096: 96
            }
        );
    }

    #[test]
    fn heading_wraps_and_normalises() {
        let mut o = Odometry::new();
        o.update(0, 0, 2000);
        o.update(0, 0, -2000); // +96 units across the ±2048 seam
        assert_eq!(o.pose(&P3DX_SH).th_4096, 96);
        o.update(0, 0, 4096 - 2000); // a 0..4095 representation of the same angle
        assert_eq!(o.pose(&P3DX_SH).th_4096, 96);
        assert_eq!(normalize_4096(2048), 2048);
        assert_eq!(normalize_4096(2049), -2047);
        assert_eq!(normalize_4096(-2048), 2048);
        assert_eq!(
            Pose {
                th_4096: 1024,
                ..Pose::default()
            }
            .th_ddeg(),
            900
        );
        assert_eq!(
            Pose {
                th_4096: -1,
                ..Pose::default()
            }
            .th_ddeg(),
            -1
        );
    }
}
