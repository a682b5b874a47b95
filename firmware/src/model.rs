//! Pioneer 3-DX and 3-AT parameters (aria-protocol.md §6.3, §7, §8), keyed by the subtype a robot
//! announces in its SYNC2 reply.
//!
//! The conversion factors differ per subtype: `p3dx-sh`/`p3at-sh` (ARCOS) report
//! millimetres, the older `p3dx`/`p3at` report 0.485 / 0.465 mm per unit. Factors are kept
//! as integers (µm per unit, parts per million) so that no floating point is needed on a
//! Cortex-M0.

/// The robot family.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum Kind {
    /// Pioneer 3-DX: differential drive, round-ish body.
    P3dx,
    /// Pioneer 3-AT: four-wheel skid steer, rectangular body.
    P3at,
}

/// One sonar disc: position from the centre of rotation (x forward, y left) and the
/// direction it faces, counter-clockwise positive.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct SonarPose {
    /// mm forward of the centre of rotation.
    pub x_mm: i16,
    /// mm left of the centre of rotation.
    pub y_mm: i16,
    /// Heading of the disc, degrees.
    pub heading_deg: i16,
}

const fn s(x_mm: i16, y_mm: i16, heading_deg: i16) -> SonarPose {
    SonarPose {
        x_mm,
        y_mm,
        heading_deg,
    }
}

/// The P3-DX sonar table (aria-protocol.md §7.1), discs 0–15.
pub const P3DX_SONAR: [SonarPose; 16] = [
    s(69, 136, 90),
    s(114, 119, 50),
    s(148, 78, 30),
    s(166, 27, 10),
    s(166, -27, -10),
    s(148, -78, -30),
    s(114, -119, -50),
    s(69, -136, -90),
    s(-157, -136, -90),
    s(-203, -119, -130),
    s(-237, -78, -150),
    s(-255, -27, -170),
    s(-255, 27, 170),
    s(-237, 78, 150),
    s(-203, 119, 130),
    s(-157, 136, 90),
];

/// The P3-AT sonar table (aria-protocol.md §7.1), discs 0–15.
pub const P3AT_SONAR: [SonarPose; 16] = [
    s(147, 136, 90),
    s(193, 119, 50),
    s(227, 79, 30),
    s(245, 27, 10),
    s(245, -27, -10),
    s(227, -79, -30),
    s(193, -119, -50),
    s(147, -136, -90),
    s(-144, -136, -90),
    s(-189, -119, -130),
    s(-223, -79, -150),
    s(-241, -27, -170),
    s(-241, 27, 170),
    s(-223, 79, 150),
    s(-189, 119, 130),
    s(-144, 136, 90),
];

/// Velocity and acceleration limits: absolute maxima ("Top") and working values.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Limits {
    /// Absolute maximum translational velocity, mm/s.
    pub trans_vel_top_mm_s: u16,
    /// Absolute maximum rotational velocity, °/s.
    pub rot_vel_top_deg_s: u16,
    /// Absolute maximum translational acceleration, mm/s².
    pub trans_acc_top_mm_s2: u16,
    /// Absolute maximum rotational acceleration, °/s².
    pub rot_acc_top_deg_s2: u16,
    /// Working maximum translational velocity, mm/s.
    pub trans_vel_max_mm_s: u16,
    /// Working maximum rotational velocity, °/s.
    pub rot_vel_max_deg_s: u16,
    /// Working translational acceleration, mm/s².
    pub trans_accel_mm_s2: u16,
    /// Working translational deceleration, mm/s².
    pub trans_decel_mm_s2: u16,
    /// Working rotational acceleration, °/s².
    pub rot_accel_deg_s2: u16,
    /// Working rotational deceleration, °/s².
    pub rot_decel_deg_s2: u16,
}

/// Everything the firmware and the simulator need to know about one robot subtype.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct RobotModel {
    /// The family.
    pub kind: Kind,
    /// The subtype string as ARCOS announces it (lower case).
    pub subtype: &'static str,
    /// DistConvFactor in µm per SIP unit: 1000 for `-sh` (mm), 485 `p3dx`, 465 `p3at`.
    pub dist_conv_um: u32,
    /// DiffConvFactor in millionths: rot (rad/s) = (R − L) / 2 × DiffConv (mm/s).
    pub diff_conv_ppm: u32,
    /// VEL2 unit, mm/s per unit (Vel2Divisor).
    pub vel2_divisor_mm_s: u16,
    /// RobotRadius for ARIA's obstacle checks, mm (generous on the AT).
    pub radius_mm: u16,
    /// Body width, mm.
    pub width_mm: u16,
    /// Body length, mm.
    pub length_mm: u16,
    /// Centre of rotation to the front, mm.
    pub length_front_mm: u16,
    /// Centre of rotation to the rear, mm.
    pub length_rear_mm: u16,
    /// The footprint used for contact: a circle of this radius (P3-DX), mm, or 0 when
    /// the footprint is the rectangle below.
    pub footprint_radius_mm: u16,
    /// Footprint rectangle half-length about the centre of rotation, mm (P3-AT).
    pub footprint_half_length_mm: u16,
    /// Footprint rectangle half-width, mm (P3-AT).
    pub footprint_half_width_mm: u16,
    /// The 16 sonar discs.
    pub sonar: &'static [SonarPose; 16],
    /// Limits used until the robot's CONFIG packet gives its own.
    pub limits: Limits,
}

const P3DX_LIMITS: Limits = Limits {
    trans_vel_top_mm_s: 2200,
    rot_vel_top_deg_s: 500,
    trans_acc_top_mm_s2: 1000,
    rot_acc_top_deg_s2: 100,
    trans_vel_max_mm_s: 1000,
    rot_vel_max_deg_s: 100,
    trans_accel_mm_s2: 300,
    trans_decel_mm_s2: 600,
    rot_accel_deg_s2: 100,
    rot_decel_deg_s2: 100,
};

const P3AT_LIMITS: Limits = Limits {
    trans_vel_top_mm_s: 1200,
    rot_vel_top_deg_s: 300,
    trans_vel_max_mm_s: 600,
    rot_vel_max_deg_s: 43,
    ..P3DX_LIMITS
};

/// Pioneer 3-DX with an ARCOS ("SH") controller: mm units.
pub const P3DX_SH: RobotModel = RobotModel {
    kind: Kind::P3dx,
    subtype: "p3dx-sh",
    dist_conv_um: 1000,
    diff_conv_ppm: 5600,
    vel2_divisor_mm_s: 20,
    radius_mm: 250,
    width_mm: 425,
    length_mm: 511,
    length_front_mm: 210,
    length_rear_mm: 301,
    footprint_radius_mm: 250,
    footprint_half_length_mm: 0,
    footprint_half_width_mm: 0,
    sonar: &P3DX_SONAR,
    limits: P3DX_LIMITS,
};

/// Pioneer 3-DX with an older controller: 0.485 mm per unit.
pub const P3DX: RobotModel = RobotModel {
    subtype: "p3dx",
    dist_conv_um: 485,
    ..P3DX_SH
};

/// Pioneer 3-AT with an ARCOS ("SH") controller: mm units.
pub const P3AT_SH: RobotModel = RobotModel {
    kind: Kind::P3at,
    subtype: "p3at-sh",
    dist_conv_um: 1000,
    diff_conv_ppm: 3400,
    vel2_divisor_mm_s: 20,
    radius_mm: 500,
    width_mm: 505,
    length_mm: 626,
    length_front_mm: 313,
    length_rear_mm: 313,
    footprint_radius_mm: 0,
    footprint_half_length_mm: 313,
    footprint_half_width_mm: 253,
    sonar: &P3AT_SONAR,
    limits: P3AT_LIMITS,
};

/// Pioneer 3-AT with an older controller: 0.465 mm per unit.
pub const P3AT: RobotModel = RobotModel {
    subtype: "p3at",
    dist_conv_um: 465,
    ..P3AT_SH
};

/// All models this crate knows.
pub const MODELS: [&RobotModel; 4] = [&P3DX_SH, &P3DX, &P3AT_SH, &P3AT];

impl RobotModel {
    /// Look a model up by the subtype of a SYNC2 reply, ignoring ASCII case (ARIA
    /// lower-cases it).
    pub fn from_subtype(subtype: &str) -> Option<&'static RobotModel> {
        MODELS
            .iter()
            .copied()
            .find(|m| m.subtype.eq_ignore_ascii_case(subtype))
    }

    /// Convert a SIP distance (in DistConvFactor units) to mm, rounding to nearest.
    pub const fn units_to_mm(&self, units: i32) -> i32 {
        // One unit per mm (every ARCOS model's factor): the count itself, which is what
        // the rounded division below gives, without a 64-bit division (a library call of
        // some 200 instructions on a Cortex-M0, twice per SIP).
        if self.dist_conv_um == 1000 {
            return units;
        }
        let um = units as i64 * self.dist_conv_um as i64;
        div_round(um, 1000) as i32
    }

    /// Convert mm to SIP distance units, rounding to nearest (what a server sends).
    pub const fn mm_to_units(&self, mm: i32) -> i32 {
        div_round(mm as i64 * 1000, self.dist_conv_um as i64) as i32
    }

    /// Rotational velocity in 0.1 °/s implied by the wheel velocities (ARIA's fallback
    /// when a SIP has no ROTVEL field).
    pub const fn wheel_rot_vel_ddeg_s(&self, left_mm_s: i16, right_mm_s: i16) -> i32 {
        // (R − L)/2 × DiffConv rad/s × 180/π × 10; 180/π × 10 = 572.9578.
        let diff = right_mm_s as i64 - left_mm_s as i64;
        div_round(
            diff * self.diff_conv_ppm as i64 * 5_729_578,
            2 * 1_000_000 * 10_000,
        ) as i32
    }

    /// Return the disc table entry for a 0-based sonar number, if the model has it.
    pub fn sonar_pose(&self, number: u8) -> Option<SonarPose> {
        self.sonar.get(usize::from(number)).copied()
    }
}

/// Integer division rounding half away from zero; a zero divisor gives 0.
const fn div_round(n: i64, d: i64) -> i64 {
    if d == 0 {
        return 0;
    }
    let half = d.abs() / 2;
    if (n >= 0) == (d > 0) {
        n.saturating_add(half) / d
    } else {
        n.saturating_sub(half) / d
    }
}

#[cfg(test)]
mod test {
    use super::*;

    #[test]
    fn units_to_mm_at_one_mm_per_unit_is_the_rounded_division() {
        let mut units: Vec<i32> = (-5000..=5000).collect();
        units.extend([i32::MIN, i32::MIN + 1, i32::MAX, i32::MAX - 1]);
        let mut x = 0x9e37_79b9_7f4a_7c15u64;
        for _ in 0..100_000 {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            units.push(x as i32);
        }
        for m in MODELS.iter().filter(|m| m.dist_conv_um == 1000) {
            for &u in &units {
                let want = div_round(i64::from(u) * 1000, 1000) as i32;
                assert_eq!(m.units_to_mm(u), want, "{} {u}", m.subtype);
            }
        }
        assert!(MODELS.iter().any(|m| m.dist_conv_um == 1000));
    }

    #[test]
    fn lookup_by_subtype() {
        assert_eq!(RobotModel::from_subtype("p3dx-sh"), Some(&P3DX_SH));
        assert_eq!(
            RobotModel::from_subtype("P3AT-SH").map(|m| m.kind),
            Some(Kind::P3at)
        );
        assert_eq!(
            RobotModel::from_subtype("p3at").map(|m| m.dist_conv_um),
            Some(465)
        );
        assert_eq!(RobotModel::from_subtype("amigo"), None);
    }

    #[test]
    fn conversions() {
        assert_eq!(P3DX_SH.units_to_mm(1000), 1000);
        assert_eq!(P3DX.units_to_mm(1000), 485);
        assert_eq!(P3AT.units_to_mm(-1000), -465);
        assert_eq!(P3DX.mm_to_units(485), 1000);
        // Spec §5.3: (105 − 95)/2 × 0.0056 rad/s = 1.604 °/s → 16 in 0.1 °/s.
        assert_eq!(P3DX_SH.wheel_rot_vel_ddeg_s(95, 105), 16);
        assert_eq!(P3DX_SH.wheel_rot_vel_ddeg_s(105, 95), -16);
    }

    #[test]
    fn sonar_tables_are_mirror_symmetric() {
        for table in [&P3DX_SONAR, &P3AT_SONAR] {
            for i in 0..8 {
                let (a, b) = (table[i], table[7 - i]);
                assert_eq!(
                    (a.x_mm, a.y_mm, a.heading_deg),
                    (b.x_mm, -b.y_mm, -b.heading_deg)
                );
            }
            // Front bearings are the Pioneer's uneven spacing.
            let front: [i16; 8] = core::array::from_fn(|i| table[i].heading_deg);
            assert_eq!(front, [90, 50, 30, 10, -10, -30, -50, -90]);
        }
        assert_eq!(P3DX_SH.sonar_pose(16), None);
    }

    #[test]
    fn footprints_match_design() {
        assert_eq!(P3DX_SH.footprint_radius_mm, 250);
        assert_eq!(
            (
                P3AT_SH.footprint_half_length_mm,
                P3AT_SH.footprint_half_width_mm
            ),
            (313, 253)
        );
    }
}
