//! The ARIA packet inspector behind `host-sim aria decode` and `host-sim aria encode`.
//!
//! `decode` runs the firmware's own stream receiver over the bytes, so what it prints is
//! exactly what the robot would see: every packet with its name and decoded fields, and
//! every resynchronisation (bytes skipped, bad checksums) between them.

use std::fmt::Write as _;

use firmware::wire::{Command, Receiver, ServerPacket};

/// Which side sent the bytes: it decides how an id is read (0x20 is CONFIG from a server
/// but VEL2 from a client).
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Direction {
    /// Client → server commands.
    Client,
    /// Server → client packets.
    Server,
}

/// Take the lines of a `--log-bytes` recording (`S: hex` from the server, `C: hex` from
/// the client) sent by `from`; text without those prefixes is returned as it is.
pub fn select_log(text: &str, from: Direction) -> String {
    let tag = match from {
        Direction::Server => "S:",
        Direction::Client => "C:",
    };
    if !text
        .lines()
        .any(|l| l.starts_with("S:") || l.starts_with("C:"))
    {
        return text.to_string();
    }
    text.lines()
        .filter_map(|l| l.strip_prefix(tag))
        .collect::<Vec<_>>()
        .join("\n")
}

/// Parse hex text: any whitespace, optional `0x` prefixes, commas and colons allowed.
pub fn parse_hex(text: &str) -> Result<Vec<u8>, String> {
    let mut digits = String::new();
    for token in text.split(|c: char| c.is_whitespace() || c == ',' || c == ':') {
        let t = token
            .strip_prefix("0x")
            .or_else(|| token.strip_prefix("0X"))
            .unwrap_or(token);
        digits.push_str(t);
    }
    if !digits.len().is_multiple_of(2) {
        return Err(format!("odd number of hex digits ({})", digits.len()));
    }
    (0..digits.len())
        .step_by(2)
        .map(|i| {
            u8::from_str_radix(&digits[i..i + 2], 16)
                .map_err(|_| format!("not hex: {:?}", &digits[i..i + 2]))
        })
        .collect()
}

/// Format bytes as space-separated upper-case hex.
pub fn hex(bytes: &[u8]) -> String {
    let mut s = String::with_capacity(bytes.len() * 3);
    for (i, b) in bytes.iter().enumerate() {
        if i > 0 {
            s.push(' ');
        }
        let _ = write!(s, "{b:02X}");
    }
    s
}

/// Decode a byte stream; return the report, one block per packet or resync.
pub fn decode(bytes: &[u8], from: Direction) -> String {
    let mut out = String::new();
    let mut rx = Receiver::new();
    let mut rest = bytes;
    let mut seen = rx.stats();
    let mut offset = 0usize;
    let mut report_skips = |out: &mut String, rx: &Receiver, offset: usize| {
        let now = rx.stats();
        if now.skipped_bytes != seen.skipped_bytes {
            let _ = writeln!(
                out,
                "-- resync before offset {offset}: skipped {} byte(s), {} bad frame(s) ({} bad checksum)",
                now.skipped_bytes - seen.skipped_bytes,
                now.bad_frames - seen.bad_frames,
                now.bad_checksums - seen.bad_checksums,
            );
        }
        seen = now;
    };
    while !rest.is_empty() {
        let n = rx.feed(rest);
        rest = &rest[n..];
        loop {
            let before = rx.stats().skipped_bytes as usize;
            let Some(frame) = rx.poll() else { break };
            let pkt = frame.as_bytes().to_vec();
            let skipped = rx.stats().skipped_bytes as usize - before;
            offset += skipped;
            report_skips(&mut out, &rx, offset);
            let _ = writeln!(out, "@{offset:<5} {}", hex(&pkt));
            let _ = writeln!(out, "       {}", describe(&pkt, from));
            offset += pkt.len();
        }
    }
    let leftover = rx.buffered();
    rx.poll();
    report_skips(&mut out, &rx, offset);
    if leftover > 0 {
        let _ = writeln!(
            out,
            "-- {leftover} trailing byte(s) do not complete a packet"
        );
    }
    let s = rx.stats();
    let _ = writeln!(
        out,
        "== {} packet(s), {} bad frame(s), {} bad checksum(s), {} byte(s) skipped",
        s.frames, s.bad_frames, s.bad_checksums, s.skipped_bytes
    );
    out
}

/// Describe one checksum-valid packet.
pub fn describe(pkt: &[u8], from: Direction) -> String {
    let (id, data) = (pkt[3], &pkt[4..pkt.len() - 2]);
    match from {
        Direction::Client => match Command::parse_parts(id, data) {
            Ok(cmd) => format!("{cmd:?}"),
            Err(e) => format!("command {id}: {e}"),
        },
        Direction::Server => match ServerPacket::parse_parts(id, data) {
            Ok(ServerPacket::Sip(sip)) => {
                let mut s = format!(
                    "SIP 0x{id:02X}: x {} y {} th {}/4096 L {} R {} mm/s battery {} dV stall/bump 0x{:04X} flags 0x{:04X}",
                    sip.xpos & 0x7FFF,
                    sip.ypos & 0x7FFF,
                    sip.thpos_4096,
                    sip.left_vel_mm_s,
                    sip.right_vel_mm_s,
                    sip.battery_dv,
                    sip.stall_bumpers.0,
                    sip.flags.0
                );
                let _ = write!(s, "; sonar [");
                for (i, r) in sip.sonar.iter().enumerate() {
                    let sep = if i > 0 { ", " } else { "" };
                    let _ = write!(s, "{sep}#{}={}mm", r.number, r.range_mm);
                }
                let _ = write!(s, "]; tail {:?}", sip.tail);
                s
            }
            Ok(p) => format!("{p:?}"),
            Err(e) => format!("packet 0x{id:02X}: {e}"),
        },
    }
}

/// Encode a command written as `NAME [ARG]` (for example `VEL 300`, `RVEL -20`,
/// `SAY ab`, `ENABLE 1`, `PULSE`) into its packet bytes.
pub fn encode(text: &str) -> Result<Vec<u8>, String> {
    let mut parts = text.split_whitespace();
    let name = parts.next().ok_or("empty command")?.to_ascii_uppercase();
    let arg = parts.next();
    let int = || -> Result<i16, String> {
        arg.ok_or(format!("{name} needs an integer argument"))?
            .parse::<i16>()
            .map_err(|e| format!("{name}: {e}"))
    };
    let opt = || arg.map(|_| int()).transpose();
    let cmd = match name.as_str() {
        "SYNC0" | "PULSE" => Command::Pulse,
        "SYNC1" => Command::SYNC1,
        "SYNC2" => Command::SYNC2,
        "OPEN" => Command::Open(opt()?),
        "CLOSE" => Command::Close(opt()?),
        "CONFIG" => Command::Config(opt()?),
        "ENABLE" => Command::Enable(int()? != 0),
        "SETA" => Command::SetAccel {
            accel_mm_s2: int()?,
        },
        "SETV" => Command::SetMaxVel { vel_mm_s: int()? },
        "SETO" => Command::SetOdometry,
        "MOVE" => Command::Move { dist_mm: int()? },
        "ROTATE" => Command::Rotate {
            rot_vel_deg_s: int()?,
        },
        "SETRV" => Command::SetMaxRotVel {
            rot_vel_deg_s: int()?,
        },
        "VEL" => Command::Vel { vel_mm_s: int()? },
        "HEAD" => Command::Head {
            heading_deg: int()?,
        },
        "DHEAD" => Command::DeltaHead { delta_deg: int()? },
        "ENCODER" => Command::Encoder(int()?),
        "RVEL" => Command::RotVel {
            rot_vel_deg_s: int()?,
        },
        "DCHEAD" => Command::DeltaCHead { delta_deg: int()? },
        "SETRA" => Command::SetRotAccel {
            accel_deg_s2: int()?,
        },
        "SONAR" => {
            let v = int()?;
            Command::Sonar {
                enable: v & 1 != 0,
                array: ((v >> 1) & 7) as u8,
            }
        }
        "STOP" => Command::Stop,
        "E_STOP" | "ESTOP" => Command::EStop,
        "BATTERYINFO" => Command::BatteryInfo(int()?),
        "SAY" | "POLLING" => {
            let s = arg.unwrap_or("").as_bytes();
            if name == "SAY" {
                Command::Say(s)
            } else {
                Command::Polling(s)
            }
        }
        "VEL2" => {
            let l: i8 = arg
                .ok_or("VEL2 needs LEFT RIGHT")?
                .parse()
                .map_err(|e| format!("{e}"))?;
            let r: i8 = parts
                .next()
                .ok_or("VEL2 needs LEFT RIGHT")?
                .parse()
                .map_err(|e| format!("{e}"))?;
            Command::Vel2 { left: l, right: r }
        }
        other => return Err(format!("unknown command {other}")),
    };
    let mut buf = [0u8; 256];
    let n = cmd.emit(&mut buf).map_err(|e| e.to_string())?;
    Ok(buf[..n].to_vec())
}

#[cfg(test)]
mod test {
    use super::*;

    #[test]
    fn encode_matches_spec() {
        assert_eq!(
            hex(&encode("VEL 300").unwrap()),
            "FA FB 06 0B 3B 2C 01 37 3C"
        );
        assert_eq!(
            hex(&encode("rvel -20").unwrap()),
            "FA FB 06 15 1B 14 00 29 1B"
        );
        assert_eq!(
            hex(&encode("SAY ab").unwrap()),
            "FA FB 08 0F 2B 02 61 62 00 73 8C"
        );
        assert_eq!(
            hex(&encode("VEL2 -10 10").unwrap()),
            "FA FB 06 20 3B 0A F6 2B 31"
        );
        assert!(encode("VEL").is_err());
        assert!(encode("FLY 3").is_err());
    }

    #[test]
    fn decode_spec_sip_example() {
        let bytes = parse_hex(
            "FA FB 2C 32 E8 03 F4 01 00 04 5F 00 69 00 82 00 00 00 00 1F 00 00
             02 00 DC 05 01 88 13 00 00 00 FF FF 82 00 00 10 00 00 00 00 00 81 00 7B 99",
        )
        .unwrap();
        let out = decode(&bytes, Direction::Server);
        assert!(
            out.contains("x 1000 y 500 th 1024/4096 L 95 R 105 mm/s battery 130 dV"),
            "{out}"
        );
        assert!(out.contains("#0=1500mm, #1=5000mm"), "{out}");
        assert!(out.contains("rot_vel_ddeg_s: Some(16)"), "{out}");
        assert!(out.contains("== 1 packet(s), 0 bad frame(s)"), "{out}");
    }

    #[test]
    fn decode_marks_resync() {
        // Garbage, a VEL 300 with a flipped byte, then a good VEL 300.
        let bytes =
            parse_hex("00 11 FA FB 06 0B 3B 2C 02 37 3C FA FB 06 0B 3B 2C 01 37 3C").unwrap();
        let out = decode(&bytes, Direction::Client);
        assert!(
            out.contains(
                "-- resync before offset 11: skipped 11 byte(s), 1 bad frame(s) (1 bad checksum)"
            ),
            "{out}"
        );
        assert!(out.contains("@11"), "{out}");
        assert!(out.contains("Vel { vel_mm_s: 300 }"), "{out}");
    }

    #[test]
    fn log_lines_by_direction() {
        let log = "S: FA FB 03 00 00 00\nC: FA FB 03 01 00 01\nS: FA FB 03 02 00 02\n";
        assert_eq!(
            parse_hex(&select_log(log, Direction::Server)).unwrap(),
            [0xFA, 0xFB, 3, 0, 0, 0, 0xFA, 0xFB, 3, 2, 0, 2]
        );
        assert_eq!(
            parse_hex(&select_log(log, Direction::Client)).unwrap(),
            [0xFA, 0xFB, 3, 1, 0, 1]
        );
        assert_eq!(select_log("FA FB", Direction::Client), "FA FB");
    }

    #[test]
    fn decode_every_spec_row() {
        // Spec §2.1: every client row decodes with its checksum accepted.
        let rows = [
            "FA FB 03 00 00 00",
            "FA FB 03 01 00 01",
            "FA FB 03 02 00 02",
            "FA FB 06 04 3B 01 00 05 3B",
            "FA FB 06 0B 3B 2C 01 37 3C",
            "FA FB 06 15 1B 14 00 29 1B",
            "FA FB 06 0B 1B 2C 01 37 1C",
            "FA FB 06 05 1B 2C 01 31 1C",
            "FA FB 06 01 3B 01 00 02 3B",
            "FA FB 06 02 3B 01 00 03 3B",
            "FA FB 06 12 3B 01 00 13 3B",
            "FA FB 06 1C 3B 01 00 1D 3B",
            "FA FB 06 1C 3B 00 00 1C 3B",
            "FA FB 03 1D 00 1D",
            "FA FB 03 37 00 37",
            "FA FB 06 06 3B F4 01 FA 3C",
            "FA FB 06 0C 3B 5A 00 66 3B",
            "FA FB 06 13 3B 02 00 15 3B",
            "FA FB 07 0F 2B 02 61 62 11 EE",
            "FA FB 08 0F 2B 02 61 62 00 73 8C",
        ];
        let out = decode(&parse_hex(&rows.join(" ")).unwrap(), Direction::Client);
        assert!(
            out.contains(&format!("== {} packet(s), 0 bad frame(s)", rows.len())),
            "{out}"
        );
        for want in [
            "Vel { vel_mm_s: 300 }",
            "RotVel { rot_vel_deg_s: -20 }",
            "SetAccel { accel_mm_s2: -300 }",
            "Say([97, 98])",
            "EStop",
        ] {
            assert!(out.contains(want), "{want} in {out}");
        }
        let sync2 = "FA FB 1D 02 4D 6F 62 69 6C 65 53 69 6D 00 50 69 6F 6E 65 65 72 00 70 33 64 78 2D 73 68 00 06 DA";
        let out = decode(&parse_hex(sync2).unwrap(), Direction::Server);
        assert!(
            out.contains(r#"name: "MobileSim", class: "Pioneer", subclass: "p3dx-sh""#),
            "{out}"
        );
    }

    #[test]
    fn hex_input_forms() {
        assert_eq!(
            parse_hex("0xFA,0xfb fa:FB").unwrap(),
            [0xFA, 0xFB, 0xFA, 0xFB]
        );
        assert!(parse_hex("F").is_err());
        assert!(parse_hex("GG").is_err());
    }
}
