//! Client → server commands (aria-protocol.md §3 argument encoding, §6.1 command table).

use super::{Error, Frame, PacketWriter, Reader, Result};

/// Command numbers (the ID byte of a client packet), aria-protocol.md §6.1.
pub mod command_id {
    /// SYNC0 during the handshake, PULSE afterwards.
    pub const PULSE: u8 = 0;
    /// SYNC1 during the handshake, OPEN afterwards.
    pub const OPEN: u8 = 1;
    /// SYNC2 during the handshake, CLOSE afterwards.
    pub const CLOSE: u8 = 2;
    /// Sonar polling sequence.
    pub const POLLING: u8 = 3;
    /// Motors on/off.
    pub const ENABLE: u8 = 4;
    /// Translational acceleration (> 0) or deceleration (< 0).
    pub const SETA: u8 = 5;
    /// Maximum translational velocity.
    pub const SETV: u8 = 6;
    /// Reset odometry.
    pub const SETO: u8 = 7;
    /// Translate by a distance.
    pub const MOVE: u8 = 8;
    /// Rotate at a velocity.
    pub const ROTATE: u8 = 9;
    /// Maximum rotational velocity.
    pub const SETRV: u8 = 10;
    /// Translational velocity.
    pub const VEL: u8 = 11;
    /// Absolute heading.
    pub const HEAD: u8 = 12;
    /// Relative heading.
    pub const DHEAD: u8 = 13;
    /// Play a tune.
    pub const SAY: u8 = 15;
    /// Request the CONFIG packet.
    pub const CONFIG: u8 = 18;
    /// Encoder packets.
    pub const ENCODER: u8 = 19;
    /// Rotational velocity.
    pub const RVEL: u8 = 21;
    /// Legacy heading relative to the last setpoint.
    pub const DCHEAD: u8 = 22;
    /// Rotational acceleration (> 0) or deceleration (< 0).
    pub const SETRA: u8 = 23;
    /// Sonar on/off.
    pub const SONAR: u8 = 28;
    /// Stop, motors stay enabled.
    pub const STOP: u8 = 29;
    /// Independent wheel velocities.
    pub const VEL2: u8 = 32;
    /// Host serial baud rate.
    pub const HOSTBAUD: u8 = 50;
    /// Emergency stop.
    pub const E_STOP: u8 = 55;
    /// Battery information packets.
    pub const BATTERYINFO: u8 = 62;
}

/// Argument type bytes (aria-protocol.md §3).
mod arg_type {
    pub const POS: u8 = 0x3B;
    pub const NEG: u8 = 0x1B;
    pub const STR: u8 = 0x2B;
}

/// The longest string argument ARIA will send (aria-protocol.md §2, "Maximum size").
pub const MAX_STR_LEN: usize = 199;

/// A generic command argument as it appears on the wire.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Arg<'a> {
    /// No argument: the packet ends after the ID.
    None,
    /// An integer, −65535..=65535 (0x3B + value, or 0x1B + magnitude).
    Int(i32),
    /// A string: 0x2B, a length byte, the characters.
    Str(&'a [u8]),
}

impl<'a> Arg<'a> {
    /// Parse the data of a client packet as one argument. Bytes after the argument are
    /// ignored (ARIA's `comStr` appends a NUL; MobileSim's SETO takes extra ints).
    pub fn parse(data: &'a [u8]) -> Result<Self> {
        let mut r = Reader::new(data);
        let Ok(ty) = r.u8() else {
            return Ok(Arg::None);
        };
        match ty {
            arg_type::POS => Ok(Arg::Int(i32::from(r.u16()?))),
            arg_type::NEG => Ok(Arg::Int(-i32::from(r.u16()?))),
            arg_type::STR => {
                let n = r.u8()?;
                Ok(Arg::Str(r.take(usize::from(n))?))
            }
            _ => Err(Error::Malformed),
        }
    }

    fn emit(&self, w: &mut PacketWriter<'_>) -> Result<()> {
        match *self {
            Arg::None => {}
            Arg::Int(v) => {
                let mag = u16::try_from(v.unsigned_abs()).map_err(|_| Error::Malformed)?;
                w.put_u8(if v < 0 { arg_type::NEG } else { arg_type::POS });
                w.put_u16(mag);
            }
            Arg::Str(s) => {
                if s.len() > MAX_STR_LEN {
                    return Err(Error::TooLong);
                }
                w.put_u8(arg_type::STR);
                w.put_u8(s.len() as u8);
                w.put_slice(s);
                // ARIA's comStr appends a NUL that the length byte does not count.
                w.put_u8(0);
            }
        }
        Ok(())
    }

    /// Return the integer, if this is one that fits an i16.
    fn int16(&self) -> Result<i16> {
        match *self {
            Arg::Int(v) => i16::try_from(v).map_err(|_| Error::Malformed),
            _ => Err(Error::Malformed),
        }
    }

    /// Return the integer, treating "no argument" as `default` (commands ARIA sends both
    /// ways, aria-protocol.md §3 notes).
    fn int16_or(&self, default: i16) -> Result<i16> {
        match self {
            Arg::None => Ok(default),
            _ => self.int16(),
        }
    }

    fn str(&self) -> Result<&'a [u8]> {
        match *self {
            Arg::Str(s) => Ok(s),
            _ => Err(Error::Malformed),
        }
    }
}

/// A client command, typed. Units are in the field names and are ARCOS's on a P3.
///
/// SYNC0/1/2 share their bytes with PULSE, OPEN and CLOSE (the server tells them apart by
/// its state), so they are the constants [`Command::SYNC0`], [`Command::SYNC1`] and
/// [`Command::SYNC2`]. Commands this crate does not type are [`Command::Raw`], which
/// round-trips any data byte for byte.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Command<'a> {
    /// 0: keep-alive (SYNC0 during the handshake).
    Pulse,
    /// 1: start the servers and SIPs; ARIA sends `Some(1)`. `None` is SYNC1.
    Open(Option<i16>),
    /// 2: stop the servers and close; ARIA sends `Some(1)`. `None` is SYNC2.
    Close(Option<i16>),
    /// 3: sonar polling sequence of 1-based disc numbers; empty disables all sonar.
    Polling(&'a [u8]),
    /// 4: motors on (true) or off.
    Enable(bool),
    /// 5: translational acceleration (> 0) or deceleration (< 0).
    SetAccel {
        /// mm/s²; the sign selects acceleration or deceleration.
        accel_mm_s2: i16,
    },
    /// 6: maximum translational velocity (also the MOVE speed).
    SetMaxVel {
        /// mm/s.
        vel_mm_s: i16,
    },
    /// 7: reset odometry to (0, 0, 0).
    SetOdometry,
    /// 8: translate by a relative distance.
    Move {
        /// mm, + forward.
        dist_mm: i16,
    },
    /// 9: rotate at a velocity (same as RVEL).
    Rotate {
        /// °/s, + counter-clockwise.
        rot_vel_deg_s: i16,
    },
    /// 10: maximum rotational velocity (also the HEAD/DHEAD speed).
    SetMaxRotVel {
        /// °/s.
        rot_vel_deg_s: i16,
    },
    /// 11: translational velocity.
    Vel {
        /// mm/s, + forward.
        vel_mm_s: i16,
    },
    /// 12: turn to an absolute heading in the controller's odometry frame.
    Head {
        /// degrees, counter-clockwise positive; −180..180 as ARIA sends.
        heading_deg: i16,
    },
    /// 13: turn by a relative angle.
    DeltaHead {
        /// degrees, + counter-clockwise.
        delta_deg: i16,
    },
    /// 15: play (duration, tone) byte pairs.
    Say(&'a [u8]),
    /// 18: request a CONFIG packet; ARIA sends `Some(1)`.
    Config(Option<i16>),
    /// 19: encoder packets: 0 stop, 1 one, ≥ 2 continuous.
    Encoder(i16),
    /// 21: rotational velocity.
    RotVel {
        /// °/s, + counter-clockwise.
        rot_vel_deg_s: i16,
    },
    /// 22: legacy heading relative to the last setpoint.
    DeltaCHead {
        /// degrees.
        delta_deg: i16,
    },
    /// 23: rotational acceleration (> 0) or deceleration (< 0).
    SetRotAccel {
        /// °/s²; the sign selects acceleration or deceleration.
        accel_deg_s2: i16,
    },
    /// 28: sonar on or off, for one array (1–4) or all (0).
    Sonar {
        /// Turn the sonar on.
        enable: bool,
        /// Array number 1–4, or 0 for all arrays.
        array: u8,
    },
    /// 29: stop; the motors stay enabled.
    Stop,
    /// 32: independent wheel velocities in units of the model's Vel2Divisor (20 mm/s).
    Vel2 {
        /// Left wheel, × 20 mm/s.
        left: i8,
        /// Right wheel, × 20 mm/s.
        right: i8,
    },
    /// 50: host serial baud code: 0 = 9600, 1 = 19200, 2 = 38400, 3 = 57600, 4 = 115200.
    HostBaud(u8),
    /// 55: emergency stop.
    EStop,
    /// 62: battery information packets: 0 stop, 1 one, 2 continuous.
    BatteryInfo(i16),
    /// Any other command, with its data bytes verbatim.
    Raw {
        /// Command number.
        id: u8,
        /// Everything between ID and checksum.
        data: &'a [u8],
    },
}

impl<'a> Command<'a> {
    /// SYNC0 (the same bytes as PULSE).
    pub const SYNC0: Command<'static> = Command::Pulse;
    /// SYNC1 (OPEN without argument).
    pub const SYNC1: Command<'static> = Command::Open(None);
    /// SYNC2 (CLOSE without argument).
    pub const SYNC2: Command<'static> = Command::Close(None);

    /// Return the command number.
    pub fn id(&self) -> u8 {
        match self {
            Command::Pulse => command_id::PULSE,
            Command::Open(_) => command_id::OPEN,
            Command::Close(_) => command_id::CLOSE,
            Command::Polling(_) => command_id::POLLING,
            Command::Enable(_) => command_id::ENABLE,
            Command::SetAccel { .. } => command_id::SETA,
            Command::SetMaxVel { .. } => command_id::SETV,
            Command::SetOdometry => command_id::SETO,
            Command::Move { .. } => command_id::MOVE,
            Command::Rotate { .. } => command_id::ROTATE,
            Command::SetMaxRotVel { .. } => command_id::SETRV,
            Command::Vel { .. } => command_id::VEL,
            Command::Head { .. } => command_id::HEAD,
            Command::DeltaHead { .. } => command_id::DHEAD,
            Command::Say(_) => command_id::SAY,
            Command::Config(_) => command_id::CONFIG,
            Command::Encoder(_) => command_id::ENCODER,
            Command::RotVel { .. } => command_id::RVEL,
            Command::DeltaCHead { .. } => command_id::DCHEAD,
            Command::SetRotAccel { .. } => command_id::SETRA,
            Command::Sonar { .. } => command_id::SONAR,
            Command::Stop => command_id::STOP,
            Command::Vel2 { .. } => command_id::VEL2,
            Command::HostBaud(_) => command_id::HOSTBAUD,
            Command::EStop => command_id::E_STOP,
            Command::BatteryInfo(_) => command_id::BATTERYINFO,
            Command::Raw { id, .. } => *id,
        }
    }

    fn arg(&self) -> Arg<'a> {
        let int = |v: i16| Arg::Int(i32::from(v));
        let opt = |v: Option<i16>| v.map_or(Arg::None, int);
        match *self {
            Command::Pulse | Command::SetOdometry | Command::Stop | Command::EStop => Arg::None,
            Command::Open(v) | Command::Close(v) | Command::Config(v) => opt(v),
            Command::Polling(s) | Command::Say(s) => Arg::Str(s),
            Command::Enable(on) => int(i16::from(on)),
            Command::SetAccel { accel_mm_s2: v }
            | Command::SetMaxVel { vel_mm_s: v }
            | Command::Move { dist_mm: v }
            | Command::Rotate { rot_vel_deg_s: v }
            | Command::SetMaxRotVel { rot_vel_deg_s: v }
            | Command::Vel { vel_mm_s: v }
            | Command::Head { heading_deg: v }
            | Command::DeltaHead { delta_deg: v }
            | Command::Encoder(v)
            | Command::RotVel { rot_vel_deg_s: v }
            | Command::DeltaCHead { delta_deg: v }
            | Command::SetRotAccel { accel_deg_s2: v }
            | Command::BatteryInfo(v) => int(v),
            Command::Sonar { enable, array } => {
                int(i16::from(enable) | (i16::from(array & 0x07) << 1))
            }
            // Client rule of aria-protocol.md §3: type 0x3B and the raw bytes [low, high].
            Command::Vel2 { left, right } => {
                Arg::Int(i32::from(u16::from_be_bytes([left as u8, right as u8])))
            }
            Command::HostBaud(code) => int(i16::from(code)),
            Command::Raw { .. } => Arg::None,
        }
    }

    /// Return the length of the emitted packet.
    pub fn buffer_len(&self) -> usize {
        let data = match (self, self.arg()) {
            (Command::Raw { data, .. }, _) => data.len(),
            (_, Arg::None) => 0,
            (_, Arg::Int(_)) => 3,
            (_, Arg::Str(s)) => 3 + s.len(),
        };
        data + 6
    }

    /// Emit the packet into `buf`; return its length.
    pub fn emit(&self, buf: &mut [u8]) -> Result<usize> {
        let mut w = PacketWriter::new(buf, self.id());
        if let Command::Raw { data, .. } = self {
            w.put_slice(data);
        } else {
            self.arg().emit(&mut w)?;
        }
        w.finish()
    }

    /// Parse a checked client packet. The checksum is the caller's business (the
    /// [`super::Receiver`] only hands out verified frames).
    pub fn parse<T: AsRef<[u8]>>(frame: &'a Frame<T>) -> Result<Self> {
        Self::parse_parts(frame.id(), frame.data())
    }

    /// Parse a command from its number and data bytes.
    pub fn parse_parts(id: u8, data: &'a [u8]) -> Result<Self> {
        let typed = |f: fn(&Arg<'a>) -> Result<Command<'a>>| -> Result<Command<'a>> {
            f(&Arg::parse(data)?)
        };
        let cmd = match id {
            command_id::PULSE => Command::Pulse,
            command_id::OPEN => typed(|a| Ok(Command::Open(opt16(a)?)))?,
            command_id::CLOSE => typed(|a| Ok(Command::Close(opt16(a)?)))?,
            command_id::POLLING => typed(|a| Ok(Command::Polling(a.str()?)))?,
            command_id::ENABLE => typed(|a| Ok(Command::Enable(a.int16()? != 0)))?,
            command_id::SETA => typed(|a| {
                Ok(Command::SetAccel {
                    accel_mm_s2: a.int16()?,
                })
            })?,
            command_id::SETV => typed(|a| {
                Ok(Command::SetMaxVel {
                    vel_mm_s: a.int16()?,
                })
            })?,
            command_id::SETO => Command::SetOdometry,
            command_id::MOVE => typed(|a| {
                Ok(Command::Move {
                    dist_mm: a.int16()?,
                })
            })?,
            command_id::ROTATE => typed(|a| {
                Ok(Command::Rotate {
                    rot_vel_deg_s: a.int16()?,
                })
            })?,
            command_id::SETRV => typed(|a| {
                Ok(Command::SetMaxRotVel {
                    rot_vel_deg_s: a.int16()?,
                })
            })?,
            command_id::VEL => typed(|a| {
                Ok(Command::Vel {
                    vel_mm_s: a.int16()?,
                })
            })?,
            command_id::HEAD => typed(|a| {
                Ok(Command::Head {
                    heading_deg: a.int16()?,
                })
            })?,
            command_id::DHEAD => typed(|a| {
                Ok(Command::DeltaHead {
                    delta_deg: a.int16()?,
                })
            })?,
            command_id::SAY => typed(|a| Ok(Command::Say(a.str()?)))?,
            command_id::CONFIG => typed(|a| Ok(Command::Config(opt16(a)?)))?,
            command_id::ENCODER => typed(|a| Ok(Command::Encoder(a.int16_or(0)?)))?,
            command_id::RVEL => typed(|a| {
                Ok(Command::RotVel {
                    rot_vel_deg_s: a.int16()?,
                })
            })?,
            command_id::DCHEAD => typed(|a| {
                Ok(Command::DeltaCHead {
                    delta_deg: a.int16()?,
                })
            })?,
            command_id::SETRA => typed(|a| {
                Ok(Command::SetRotAccel {
                    accel_deg_s2: a.int16()?,
                })
            })?,
            command_id::SONAR => typed(|a| {
                let v = a.int16()?;
                Ok(Command::Sonar {
                    enable: v & 1 != 0,
                    array: ((v >> 1) & 0x07) as u8,
                })
            })?,
            command_id::STOP => Command::Stop,
            command_id::VEL2 => typed(|a| {
                // Server rule of aria-protocol.md §3: rebuild the signed 16-bit value, then split it.
                let Arg::Int(v) = *a else {
                    return Err(Error::Malformed);
                };
                let [hi, lo] = (v as u16).to_be_bytes();
                Ok(Command::Vel2 {
                    left: hi as i8,
                    right: lo as i8,
                })
            })?,
            command_id::HOSTBAUD => typed(|a| {
                u8::try_from(a.int16()?)
                    .map(Command::HostBaud)
                    .map_err(|_| Error::Malformed)
            })?,
            command_id::E_STOP => Command::EStop,
            command_id::BATTERYINFO => typed(|a| Ok(Command::BatteryInfo(a.int16_or(1)?)))?,
            _ => Command::Raw { id, data },
        };
        Ok(cmd)
    }
}

fn opt16(a: &Arg<'_>) -> Result<Option<i16>> {
    match a {
        Arg::None => Ok(None),
        _ => a.int16().map(Some),
    }
}

#[cfg(test)]
mod test {
    use super::*;

    /// Every client row of aria-protocol.md §2.1, both directions.
    #[rustfmt::skip]
    const GOLDEN: &[(Command<'static>, &[u8])] = &[
        (Command::SYNC0, &[0xFA, 0xFB, 0x03, 0x00, 0x00, 0x00]),
        (Command::Pulse, &[0xFA, 0xFB, 0x03, 0x00, 0x00, 0x00]),
        (Command::SYNC1, &[0xFA, 0xFB, 0x03, 0x01, 0x00, 0x01]),
        (Command::SYNC2, &[0xFA, 0xFB, 0x03, 0x02, 0x00, 0x02]),
        (Command::Enable(true), &[0xFA, 0xFB, 0x06, 0x04, 0x3B, 0x01, 0x00, 0x05, 0x3B]),
        (Command::Vel { vel_mm_s: 300 }, &[0xFA, 0xFB, 0x06, 0x0B, 0x3B, 0x2C, 0x01, 0x37, 0x3C]),
        (Command::RotVel { rot_vel_deg_s: -20 }, &[0xFA, 0xFB, 0x06, 0x15, 0x1B, 0x14, 0x00, 0x29, 0x1B]),
        (Command::Vel { vel_mm_s: -300 }, &[0xFA, 0xFB, 0x06, 0x0B, 0x1B, 0x2C, 0x01, 0x37, 0x1C]),
        (Command::SetAccel { accel_mm_s2: -300 }, &[0xFA, 0xFB, 0x06, 0x05, 0x1B, 0x2C, 0x01, 0x31, 0x1C]),
        (Command::Open(Some(1)), &[0xFA, 0xFB, 0x06, 0x01, 0x3B, 0x01, 0x00, 0x02, 0x3B]),
        (Command::Close(Some(1)), &[0xFA, 0xFB, 0x06, 0x02, 0x3B, 0x01, 0x00, 0x03, 0x3B]),
        (Command::Config(Some(1)), &[0xFA, 0xFB, 0x06, 0x12, 0x3B, 0x01, 0x00, 0x13, 0x3B]),
        (Command::Sonar { enable: true, array: 0 }, &[0xFA, 0xFB, 0x06, 0x1C, 0x3B, 0x01, 0x00, 0x1D, 0x3B]),
        (Command::Sonar { enable: false, array: 0 }, &[0xFA, 0xFB, 0x06, 0x1C, 0x3B, 0x00, 0x00, 0x1C, 0x3B]),
        (Command::Stop, &[0xFA, 0xFB, 0x03, 0x1D, 0x00, 0x1D]),
        (Command::EStop, &[0xFA, 0xFB, 0x03, 0x37, 0x00, 0x37]),
        (Command::SetMaxVel { vel_mm_s: 500 }, &[0xFA, 0xFB, 0x06, 0x06, 0x3B, 0xF4, 0x01, 0xFA, 0x3C]),
        (Command::Head { heading_deg: 90 }, &[0xFA, 0xFB, 0x06, 0x0C, 0x3B, 0x5A, 0x00, 0x66, 0x3B]),
        (Command::Encoder(2), &[0xFA, 0xFB, 0x06, 0x13, 0x3B, 0x02, 0x00, 0x15, 0x3B]),
        (Command::Say(b"ab"), &[0xFA, 0xFB, 0x08, 0x0F, 0x2B, 0x02, 0x61, 0x62, 0x00, 0x73, 0x8C]),
    ];

    #[test]
    fn test_emit_golden() {
        for (cmd, bytes) in GOLDEN {
            let mut buf = [0xA5u8; 32];
            let n = cmd.emit(&mut buf).unwrap();
            assert_eq!(&buf[..n], *bytes, "{cmd:?}");
            assert_eq!(cmd.buffer_len(), n, "{cmd:?}");
            assert_eq!(buf[n], 0xA5);
        }
    }

    #[test]
    fn test_parse_golden() {
        for (cmd, bytes) in GOLDEN {
            let frame = Frame::new_checked(*bytes).unwrap();
            assert!(frame.verify_checksum(), "{cmd:?}");
            assert_eq!(Command::parse(&frame).unwrap(), *cmd);
        }
    }

    #[test]
    fn say_manual_form_parses() {
        // The manual's odd-length form without the NUL.
        let bytes = [0xFA, 0xFB, 0x07, 0x0F, 0x2B, 0x02, 0x61, 0x62, 0x11, 0xEE];
        let frame = Frame::new_checked(&bytes[..]).unwrap();
        assert!(frame.verify_checksum());
        assert_eq!(Command::parse(&frame), Ok(Command::Say(b"ab")));
    }

    #[test]
    fn vel2_both_rules() {
        // What ARIA sends for left −10, right +10 (sign-aware 0x1B form).
        let aria = [0xFA, 0xFB, 0x06, 0x20, 0x1B, 0xF6, 0x09, 0x16, 0x24];
        let frame = Frame::new_checked(&aria[..]).unwrap();
        assert!(frame.verify_checksum());
        let cmd = Command::parse(&frame).unwrap();
        assert_eq!(
            cmd,
            Command::Vel2 {
                left: -10,
                right: 10
            }
        );
        // We emit the raw-bytes 0x3B form, which decodes to the same wheels.
        let mut buf = [0u8; 16];
        let n = cmd.emit(&mut buf).unwrap();
        assert_eq!(&buf[4..7], &[0x3B, 0x0A, 0xF6]);
        let back = Frame::new_checked(&buf[..n]).unwrap();
        assert_eq!(Command::parse(&back), Ok(cmd));
    }

    #[test]
    fn none_commands_accept_arguments() {
        // Spec §3: a server should accept 0x3B, 0x1B or nothing for "none" commands.
        for id in [
            command_id::STOP,
            command_id::E_STOP,
            command_id::SETO,
            command_id::PULSE,
        ] {
            assert!(Command::parse_parts(id, &[0x3B, 1, 0]).is_ok());
            assert!(Command::parse_parts(id, &[]).is_ok());
        }
    }

    #[test]
    fn unknown_round_trips_raw() {
        let data = [0x3B, 0x10, 0x27, 0x00, 0x00, 0x00, 0x00, 0x5A, 0, 0, 0];
        let cmd = Command::parse_parts(224, &data).unwrap();
        assert_eq!(
            cmd,
            Command::Raw {
                id: 224,
                data: &data
            }
        );
        let mut buf = [0u8; 32];
        let n = cmd.emit(&mut buf).unwrap();
        assert_eq!(&buf[4..n - 2], &data);
    }

    #[test]
    fn test_parse_bad_args() {
        assert_eq!(
            Command::parse_parts(command_id::VEL, &[]),
            Err(Error::Malformed)
        );
        assert_eq!(
            Command::parse_parts(command_id::VEL, &[0x3B, 1]),
            Err(Error::Truncated)
        );
        assert_eq!(
            Command::parse_parts(command_id::VEL, &[0x99, 1, 0]),
            Err(Error::Malformed)
        );
        // 40000 does not fit a velocity.
        assert_eq!(
            Command::parse_parts(command_id::VEL, &[0x3B, 0x40, 0x9C]),
            Err(Error::Malformed)
        );
        assert_eq!(
            Command::parse_parts(command_id::SAY, &[0x2B, 5, b'a']),
            Err(Error::Truncated)
        );
        assert_eq!(
            Command::parse_parts(command_id::SAY, &[0x3B, 1, 0]),
            Err(Error::Malformed)
        );
    }

    #[test]
    fn long_string_is_refused() {
        let s = [b'x'; 200];
        let mut buf = [0u8; 256];
        assert_eq!(Command::Say(&s).emit(&mut buf), Err(Error::TooLong));
    }
}
