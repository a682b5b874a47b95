//! What a simulator adds to the ARCOS protocol for ARIA to take it for MobileSim
//! (docs/mobilesim.md): the identity ARIA recognises, the simulated laser's settings and
//! scan packets, the simulator-only commands (SIM_SET_POSE, SIM_RESET, SIM_STAT,
//! SIM_MESSAGE, SIM_EXIT) and the SIMSTAT packet.
//!
//! [`crate::arcos::SimPioneer`] parses the commands and keeps the settings; the
//! simulation, which owns the true pose and the world, carries out the requests and
//! casts the scans ([`crate::sim`]).

use firmware::model::{Kind, RobotModel};
use firmware::wire::PacketWriter;

/// How the simulated controller introduces itself.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Identity {
    /// As MobileSim: SYNC2 name `MobileSim`, CONFIG serial `SIM`, firmware `S.0`. ARIA then
    /// connects its laser through the robot connection and skips extra hardware; the
    /// laser and simulator commands are answered.
    #[default]
    Simulator,
    /// As a real robot: name `robot<id>`, serial `HOSTSIM`. Commands 35–38 keep their
    /// ARCOS meaning (ignored here) and no simulator command is answered: for testing a
    /// client against "real robot" behaviour.
    Robot,
}

/// SYNC2 name of a simulator (ARIA compares it case-insensitively; its GPS connector
/// compares it exactly).
pub const SIM_NAME: &str = "MobileSim";
/// CONFIG serial number of a simulator.
pub const SIM_SERIAL: &str = "SIM";
/// CONFIG firmware version of a simulator.
pub const SIM_FIRMWARE: &str = "S.0";

/// Command numbers (ARIA's `ArCommands.h`).
pub mod cmd {
    /// Old SRISim laser enable (0 off, 1 basic, 2 extended); ARCOS's ADSEL.
    pub const LRF_ENABLE_OLD: u8 = 35;
    /// Old SRISim laser FOV start, degrees.
    pub const LRF_FOV_START_OLD: u8 = 36;
    /// Old SRISim laser FOV end, degrees.
    pub const LRF_FOV_END_OLD: u8 = 37;
    /// Old SRISim laser increment, 1/100 degree.
    pub const LRF_RES_OLD: u8 = 38;
    /// Set the true pose: a type byte, then i32 x mm, y mm, θ degrees.
    pub const SIM_SET_POSE: u8 = 224;
    /// True pose back to the start, odometry to zero.
    pub const SIM_RESET: u8 = 225;
    /// New laser enable (same as 35).
    pub const SIM_LRF_ENABLE: u8 = 230;
    /// New laser FOV start (same as 36).
    pub const SIM_LRF_SET_FOV_START: u8 = 231;
    /// New laser FOV end (same as 37).
    pub const SIM_LRF_SET_FOV_END: u8 = 232;
    /// New laser increment, 1/100 degree (same as 38).
    pub const SIM_LRF_SET_RES: u8 = 233;
    /// SIMSTAT: 1 one now, 2 one before every SIP, 0 stop.
    pub const SIM_STAT: u8 = 237;
    /// A message for the simulator's log.
    pub const SIM_MESSAGE: u8 = 238;
    /// Exit the simulator with a code.
    pub const SIM_EXIT: u8 = 239;
}

/// Packet ids only a simulator sends.
pub mod packet {
    /// Basic laser scan packet (with the odometric pose).
    pub const LASER_BASIC: u8 = 0x60;
    /// Extended laser scan packet (with reflectance).
    pub const LASER_EXTENDED: u8 = 0x61;
    /// SIMSTAT: the true pose and the simulator's timing.
    pub const SIMSTAT: u8 = 0x62;
}

/// A range reported for "no echo": above ARIA's 32 000 mm, so it is ignored.
pub const NO_ECHO_MM: u16 = 32_767;
/// Readings per scan packet (keeps a 0x61 packet within the 200-byte limit).
pub const READINGS_PER_PACKET: usize = 32;
/// The most readings a scan has (a 360° field at 0.25°), so a bad increment cannot ask
/// for an unbounded scan.
pub const MAX_READINGS: usize = 1441;

/// Where a model's laser sits on the robot, as its ARIA parameter file says (LaserX,
/// LaserY, LaserTh): ARIA places every reading from there, so the cast starts there.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LaserMount {
    /// Forward of the centre of rotation, mm.
    pub x_mm: f64,
    /// Left of it, mm.
    pub y_mm: f64,
    /// Turned from the robot's heading, degrees.
    pub th_deg: f64,
}

impl LaserMount {
    /// The mount of `model`'s default LMS-200 (p3dx.p 18, p3dx-sh.p 21, p3at.p 160,
    /// p3at-sh.p 125 mm forward; on the axis, facing forward).
    pub fn of(model: &RobotModel) -> LaserMount {
        let sh = model.subtype.ends_with("-sh");
        let x_mm = match (model.kind, sh) {
            (Kind::P3dx, true) => 21.0,
            (Kind::P3dx, false) => 18.0,
            (Kind::P3at, true) => 125.0,
            (Kind::P3at, false) => 160.0,
        };
        LaserMount {
            x_mm,
            y_mm: 0.0,
            th_deg: 0.0,
        }
    }
}

/// The laser's settings as the client set them (MobileSim's defaults until then: off,
/// −90° to +90° in 1° steps, 181 readings).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct LaserSettings {
    /// 0 off, 1 basic packets (0x60), 2 extended packets (0x61).
    pub mode: u8,
    /// Field of view start and end, degrees.
    pub start_deg: i32,
    /// End of the field of view, degrees.
    pub end_deg: i32,
    /// Angle between readings, 1/100 degree.
    pub inc_cdeg: u32,
    /// Readings per scan: worked out when the increment is set, as MobileSim does.
    pub readings: usize,
}

impl Default for LaserSettings {
    fn default() -> Self {
        LaserSettings {
            mode: 0,
            start_deg: -90,
            end_deg: 90,
            inc_cdeg: 100,
            readings: 181,
        }
    }
}

impl LaserSettings {
    /// Take one of the laser commands (35–38, 230–233) with its integer argument; false
    /// for any other command.
    pub fn command(&mut self, id: u8, arg: i32) -> bool {
        match id {
            cmd::LRF_ENABLE_OLD | cmd::SIM_LRF_ENABLE => {
                self.mode = if (0..=2).contains(&arg) { arg as u8 } else { 2 };
            }
            cmd::LRF_FOV_START_OLD | cmd::SIM_LRF_SET_FOV_START => self.start_deg = arg,
            cmd::LRF_FOV_END_OLD | cmd::SIM_LRF_SET_FOV_END => self.end_deg = arg,
            cmd::LRF_RES_OLD | cmd::SIM_LRF_SET_RES => {
                self.inc_cdeg = arg.unsigned_abs();
                // n = ceil(ceil(FOV) / inc) + 1 (0 for no increment), recomputed only
                // here: ARIA sends the increment after the field.
                let fov_cdeg = u64::from((self.end_deg - self.start_deg).unsigned_abs()) * 100;
                self.readings = if self.inc_cdeg == 0 {
                    0
                } else {
                    (fov_cdeg.div_ceil(u64::from(self.inc_cdeg)) + 1).min(MAX_READINGS as u64)
                        as usize
                };
            }
            _ => return false,
        }
        true
    }

    /// The bearing of reading `i` from the laser's axis, degrees: start + i · inc, toward
    /// the end (what ARIA assumes for each slot).
    pub fn bearing_deg(&self, i: usize) -> f64 {
        let inc = f64::from(self.inc_cdeg) / 100.0;
        let dir = if self.end_deg < self.start_deg {
            -1.0
        } else {
            1.0
        };
        f64::from(self.start_deg) + dir * inc * i as f64
    }
}

/// Append one complete scan to `out`: packets of up to 32 readings, first index 0 first.
/// `ranges_mm` holds the scan; `reflect` its reflectance bytes (0 for ordinary surfaces);
/// `odo` the odometric pose (mm, mm, whole degrees) that basic packets carry; `moved`
/// sets the extended packets' "moved by SIM_SET_POSE" flag.
pub fn emit_scan(
    mode: u8,
    ranges_mm: &[u16],
    reflect: &[u8],
    odo: (i16, i16, i16),
    moved: bool,
    out: &mut Vec<u8>,
) {
    let n = ranges_mm.len().min(MAX_READINGS) as u16;
    let mut buf = [0u8; 256];
    for (chunk, first) in ranges_mm
        .chunks(READINGS_PER_PACKET)
        .zip((0..).step_by(READINGS_PER_PACKET))
    {
        let k = chunk.len();
        let mut w = if mode == 1 {
            let mut w = PacketWriter::new(&mut buf, packet::LASER_BASIC);
            w.put_i16(odo.0);
            w.put_i16(odo.1);
            w.put_i16(odo.2);
            w
        } else {
            PacketWriter::new(&mut buf, packet::LASER_EXTENDED)
        };
        w.put_u16(n);
        w.put_u16(first as u16);
        w.put_u8(k as u8);
        for (j, &r) in chunk.iter().enumerate() {
            w.put_u16(r);
            if mode != 1 {
                w.put_u8(reflect.get(first + j).copied().unwrap_or(0));
                w.put_u8(0);
                w.put_u8(0);
            }
        }
        if mode != 1 {
            // Laser index 0; flags bit 0: moved by SIM_SET_POSE since the last packet.
            w.put_u8(0);
            w.put_u8(u8::from(moved));
        }
        if let Ok(len) = w.finish() {
            out.extend_from_slice(&buf[..len]);
        }
    }
}

/// A request the simulated controller passes to the simulation, which owns the true pose
/// and the process.
#[derive(Debug, Clone, PartialEq)]
pub enum SimRequest {
    /// Put the robot at this true pose (odometry unchanged).
    SetPose {
        /// x, mm.
        x_mm: i32,
        /// y, mm.
        y_mm: i32,
        /// Heading, degrees.
        th_deg: i32,
    },
    /// True pose back to the start, odometry to zero.
    Reset,
    /// One SIMSTAT packet now.
    StatOnce,
    /// A message for the log.
    Message(String),
    /// End the simulator with this exit code.
    Exit(i32),
}

/// Parse SIM_SET_POSE's data: a type byte, then three little-endian i32 (x mm, y mm,
/// θ degrees) — not the usual argument format.
pub fn parse_set_pose(data: &[u8]) -> Option<SimRequest> {
    let word = |i: usize| -> Option<i32> {
        let b = data.get(1 + 4 * i..1 + 4 * i + 4)?;
        Some(i32::from_le_bytes([b[0], b[1], b[2], b[3]]))
    };
    Some(SimRequest::SetPose {
        x_mm: word(0)?,
        y_mm: word(1)?,
        th_deg: word(2)?,
    })
}

/// The simulator's timing, for SIMSTAT.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Timing {
    /// Simulated time per update, ms.
    pub sim_interval_ms: u16,
    /// Real time per update, ms.
    pub real_interval_ms: u16,
}

/// Append a SIMSTAT packet (0x62) with the true pose (m, m, rad) to `out`. Not
/// georeferenced (GPS quality −1), no odometry-error figures.
pub fn emit_simstat(pose: (f64, f64, f64), timing: Timing, out: &mut Vec<u8>) {
    let mut buf = [0u8; 96];
    let mut w = PacketWriter::new(&mut buf, packet::SIMSTAT);
    let i32_of = |v: f64| v.round().clamp(f64::from(i32::MIN), f64::from(i32::MAX)) as i32;
    let put_i32 = |w: &mut PacketWriter<'_>, v: i32| w.put_u32(v as u32);
    w.put_u8(0);
    w.put_u8(0);
    w.put_u32(0);
    w.put_u16(timing.sim_interval_ms);
    w.put_u16(timing.real_interval_ms);
    w.put_u16(timing.real_interval_ms);
    put_i32(&mut w, i32_of(pose.0 * 1000.0));
    put_i32(&mut w, i32_of(pose.1 * 1000.0));
    put_i32(&mut w, 0);
    put_i32(&mut w, i32_of(pose.2.to_degrees()));
    // Latitude, longitude, altitude: none.
    for _ in 0..3 {
        put_i32(&mut w, 0);
    }
    put_i32(&mut w, -1);
    for _ in 0..3 {
        put_i32(&mut w, 0);
    }
    if let Ok(len) = w.finish() {
        out.extend_from_slice(&buf[..len]);
    }
}

#[cfg(test)]
mod test {
    use super::*;

    /// The valid packets in `bytes`: (id, data).
    fn packets(mut bytes: &[u8]) -> Vec<(u8, Vec<u8>)> {
        let mut rx = firmware::wire::Receiver::new();
        let mut out = Vec::new();
        while !bytes.is_empty() {
            let n = rx.feed(bytes);
            bytes = &bytes[n..];
            while let Some(f) = rx.poll() {
                out.push((f.id(), f.data().to_vec()));
            }
        }
        assert_eq!(rx.stats().bad_frames, 0);
        out
    }

    /// The readings per scan MobileSim works out: 181 for 180°/1°, 361 for 180°/0.5°,
    /// 101 for 100°/1°, 201 for 100°/0.5°.
    #[test]
    fn readings_per_scan_are_mobilesims() {
        for (start, end, inc, n) in [
            (-90, 90, 100, 181),
            (-90, 90, 50, 361),
            (-50, 50, 100, 101),
            (-50, 50, 50, 201),
            (-90, 90, 0, 0),
        ] {
            let mut s = LaserSettings::default();
            s.command(cmd::LRF_FOV_START_OLD, start);
            s.command(cmd::LRF_FOV_END_OLD, end);
            s.command(cmd::LRF_RES_OLD, inc);
            assert_eq!(s.readings, n, "{start}..{end} by {inc}");
        }
    }

    /// The spec's worked 0x60 and 0x61 examples, byte for byte.
    #[test]
    fn scan_packets_are_the_worked_examples() {
        let mut out = Vec::new();
        let mut ranges = vec![0u16; 181];
        ranges[..3].copy_from_slice(&[1500, 1501, 32767]);
        // A basic packet of the first three readings only (n = 181 announced).
        let mut buf = [0u8; 64];
        let mut w = PacketWriter::new(&mut buf, packet::LASER_BASIC);
        for v in [1000i16, 500, 90] {
            w.put_i16(v);
        }
        w.put_u16(181);
        w.put_u16(0);
        w.put_u8(3);
        for r in &ranges[..3] {
            w.put_u16(*r);
        }
        let len = w.finish().unwrap();
        assert_eq!(
            &buf[..len],
            [
                0xFA, 0xFB, 0x14, 0x60, 0xE8, 0x03, 0xF4, 0x01, 0x5A, 0x00, 0xB5, 0x00, 0x00, 0x00,
                0x03, 0xDC, 0x05, 0xDD, 0x05, 0xFF, 0x7F, 0x1F, 0x77
            ]
        );
        // The whole scan in extended packets: 5 × 32 + 21, the last one from 160.
        let mut reflect = vec![0u8; 181];
        ranges[160] = 2000;
        ranges[161] = 2500;
        reflect[161] = 32;
        emit_scan(2, &ranges, &reflect, (0, 0, 0), false, &mut out);
        let mut firsts = Vec::new();
        for (id, d) in packets(&out) {
            let d = &d[..];
            assert_eq!(id, packet::LASER_EXTENDED);
            assert_eq!(u16::from_le_bytes([d[0], d[1]]), 181);
            let first = u16::from_le_bytes([d[2], d[3]]);
            firsts.push((first, d[4]));
            if first == 160 {
                assert_eq!(
                    &d[5..15],
                    [0xD0, 0x07, 0x00, 0x00, 0x00, 0xC4, 0x09, 0x20, 0x00, 0x00]
                );
            }
        }
        assert_eq!(
            firsts,
            [(0, 32), (32, 32), (64, 32), (96, 32), (128, 32), (160, 21)]
        );
    }

    /// SIM_SET_POSE's worked example: (1000, −500, 90).
    #[test]
    fn set_pose_parses_the_worked_example() {
        let data = [
            0x00, 0xE8, 0x03, 0x00, 0x00, 0x0C, 0xFE, 0xFF, 0xFF, 0x5A, 0x00, 0x00, 0x00,
        ];
        assert_eq!(
            parse_set_pose(&data),
            Some(SimRequest::SetPose {
                x_mm: 1000,
                y_mm: -500,
                th_deg: 90
            })
        );
        assert_eq!(parse_set_pose(&data[..12]), None);
    }

    #[test]
    fn simstat_is_56_data_bytes_with_the_true_pose() {
        let mut out = Vec::new();
        let timing = Timing {
            sim_interval_ms: 10,
            real_interval_ms: 10,
        };
        emit_simstat((1.5, -2.25, std::f64::consts::FRAC_PI_2), timing, &mut out);
        let all = packets(&out);
        assert_eq!(all.len(), 1);
        let (id, d) = &all[0];
        assert_eq!(*id, packet::SIMSTAT);
        assert_eq!(d.len(), 56);
        let i32_at = |o: usize| i32::from_le_bytes([d[o], d[o + 1], d[o + 2], d[o + 3]]);
        assert_eq!((i32_at(12), i32_at(16), i32_at(24)), (1500, -2250, 90));
        assert_eq!(d[40] as i8, -1, "no georeference: NoFix");
    }
}
