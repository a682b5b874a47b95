//! Property tests of the ARIA wire layer: emit→parse identity, any chunking, corrupted
//! streams, and random bytes that must never panic.
#![allow(missing_docs)]

use firmware::link::{Link, LinkConfig};
use firmware::time::Instant;
use firmware::wire::{
    Command, Config, Error, Flags, Frame, Receiver, ServerPacket, Sip, SipIo, SipTail,
    SonarReading, StallBumpers, command_id,
};
use proptest::prelude::*;
use proptest::test_runner::{Config as PtConfig, RngSeed};

fn cfg() -> PtConfig {
    // A fixed seed: the same cases on every run, so CI cannot flake.
    PtConfig {
        cases: 512,
        rng_seed: RngSeed::Fixed(0x5EED_A41A),
        failure_persistence: None,
        ..PtConfig::default()
    }
}

const KNOWN: &[u8] = &[
    0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 15, 18, 19, 21, 22, 23, 28, 29, 32, 50, 55, 62,
];

type CmdParts = (u8, i16, i8, i8, bool, Vec<u8>, u8);

fn arb_command() -> impl Strategy<Value = CmdParts> {
    (
        any::<u8>(),
        any::<i16>(),
        any::<i8>(),
        any::<i8>(),
        any::<bool>(),
        prop::collection::vec(any::<u8>(), 0..=194),
        0u8..8,
    )
}

/// Build a command from generated parts; the `Vec` is borrowed by string/raw variants.
fn make_command(parts: &CmdParts) -> Command<'_> {
    let (sel, v, l, r, b, data, array) = parts;
    let v = *v;
    let text = &data[..data.len().min(190)];
    match sel % 28 {
        0 => Command::Pulse,
        1 => Command::Open(b.then_some(v)),
        2 => Command::Close(b.then_some(v)),
        3 => Command::Polling(text),
        4 => Command::Enable(*b),
        5 => Command::SetAccel { accel_mm_s2: v },
        6 => Command::SetMaxVel { vel_mm_s: v },
        7 => Command::SetOdometry,
        8 => Command::Move { dist_mm: v },
        9 => Command::Rotate { rot_vel_deg_s: v },
        10 => Command::SetMaxRotVel { rot_vel_deg_s: v },
        11 => Command::Vel { vel_mm_s: v },
        12 => Command::Head { heading_deg: v },
        13 => Command::DeltaHead { delta_deg: v },
        14 => Command::Say(text),
        15 => Command::Config(b.then_some(v)),
        16 => Command::Encoder(v),
        17 => Command::RotVel { rot_vel_deg_s: v },
        18 => Command::DeltaCHead { delta_deg: v },
        19 => Command::SetRotAccel { accel_deg_s2: v },
        20 => Command::Sonar {
            enable: *b,
            array: *array,
        },
        21 => Command::Stop,
        22 => Command::Vel2 {
            left: *l,
            right: *r,
        },
        23 => Command::HostBaud(*l as u8),
        24 => Command::EStop,
        25 => Command::BatteryInfo(v),
        _ => Command::Raw {
            id: unknown_id(*l as u8),
            data: &data[..],
        },
    }
}

fn unknown_id(mut id: u8) -> u8 {
    while KNOWN.contains(&id) {
        id = id.wrapping_add(37);
    }
    id
}

fn arb_sip() -> impl Strategy<Value = Sip> {
    (
        (
            any::<bool>(),
            any::<u16>(),
            any::<u16>(),
            any::<i16>(),
            any::<i16>(),
            any::<i16>(),
        ),
        (
            any::<u8>(),
            any::<u16>(),
            any::<i16>(),
            any::<u16>(),
            any::<u8>(),
        ),
        prop::collection::vec((0u8..32, any::<u16>()), 0..=32),
        (
            0usize..=10,
            any::<[u8; 5]>(),
            any::<(u16, u8, i16, u16, i16, i8, u8, u32, u32)>(),
        ),
    )
        .prop_map(|(a, b, sonar, (groups, io, t))| {
            let mut sip = Sip {
                moving: a.0,
                xpos: a.1,
                ypos: a.2,
                thpos_4096: a.3,
                left_vel_mm_s: a.4,
                right_vel_mm_s: a.5,
                battery_dv: b.0,
                stall_bumpers: StallBumpers(b.1),
                control: b.2,
                flags: Flags(b.3),
                compass_2deg: b.4,
                ..Sip::default()
            };
            for (number, range_mm) in sonar {
                sip.sonar.push(SonarReading { number, range_mm }).unwrap();
            }
            let g = |n: usize| groups > n;
            sip.tail = SipTail {
                io: g(0).then_some(SipIo {
                    grip_state: io[0],
                    anport: io[1],
                    analog: io[2],
                    digin: io[3],
                    digout: io[4],
                }),
                battery_x10_dv: g(1).then_some(t.0),
                charge_stage: g(2).then_some(t.1),
                rot_vel_ddeg_s: g(3).then_some(t.2),
                fault_flags: g(4).then_some(t.3),
                lat_vel_mm_s: g(5).then_some(t.4),
                temperature_c: g(6).then_some(t.5),
                state_of_charge_pct: g(7).then_some(t.6),
                timestamp_us: g(8).then_some(t.7),
                flags3: g(9).then_some(t.8),
            };
            sip
        })
}

fn emit_vec(f: impl FnOnce(&mut [u8]) -> Result<usize, Error>) -> Vec<u8> {
    let mut buf = [0u8; 256];
    let n = f(&mut buf).unwrap();
    buf[..n].to_vec()
}

/// Feed `stream` in the given chunk sizes; return every frame delivered.
fn receive_chunked(stream: &[u8], chunks: &[usize]) -> (Vec<Vec<u8>>, Receiver) {
    let mut rx = Receiver::new();
    let mut out = Vec::new();
    let mut rest = stream;
    let mut sizes = chunks.iter().cycle();
    while !rest.is_empty() {
        let want = (*sizes.next().unwrap()).clamp(1, rest.len());
        let mut chunk = &rest[..want];
        rest = &rest[want..];
        while !chunk.is_empty() {
            let n = rx.feed(chunk);
            chunk = &chunk[n..];
            while let Some(f) = rx.poll() {
                out.push(f.as_bytes().to_vec());
            }
        }
    }
    (out, rx)
}

fn packets_strategy() -> impl Strategy<Value = Vec<Vec<u8>>> {
    prop::collection::vec(
        prop_oneof![
            arb_sip().prop_map(|s| emit_vec(|b| s.emit(b))),
            arb_command().prop_map(|p| emit_vec(|b| make_command(&p).emit(b))),
        ],
        1..12,
    )
}

/// Is `needle` a subsequence of `hay` (in order, gaps allowed)?
fn is_subsequence(needle: &[Vec<u8>], hay: &[Vec<u8>]) -> bool {
    let mut it = hay.iter();
    needle.iter().all(|n| it.any(|h| h == n))
}

proptest! {
    #![proptest_config(cfg())]

    #[test]
    fn command_emit_parse_identity(parts in arb_command()) {
        let cmd = make_command(&parts);
        let mut buf = [0xA5u8; 256];
        let n = cmd.emit(&mut buf).unwrap();
        prop_assert_eq!(n, cmd.buffer_len());
        prop_assert!(n <= 200);
        let frame = Frame::new_checked(&buf[..n]).unwrap();
        prop_assert!(frame.verify_checksum());
        prop_assert_eq!(Command::parse(&frame).unwrap(), cmd);
    }

    #[test]
    fn sip_emit_parse_identity(sip in arb_sip()) {
        let bytes = emit_vec(|b| sip.emit(b));
        let frame = Frame::new_checked(&bytes[..]).unwrap();
        prop_assert!(frame.verify_checksum());
        prop_assert_eq!(ServerPacket::parse(&frame).unwrap(), ServerPacket::Sip(sip));
    }

    #[test]
    fn config_emit_parse_identity(
        strs in prop::collection::vec("[ -~]{0,12}", 5),
        nums in prop::collection::vec(any::<u16>(), 40),
        bytes in any::<[u8; 16]>(),
    ) {
        let c = Config {
            robot_class: &strs[0], subclass: &strs[1], serial_number: &strs[2],
            name: &strs[3], firmware_version: &strs[4],
            four_mots: bytes[0], sip_cycle_ms: bytes[1], host_baud: bytes[2],
            aux1_baud: bytes[3], rear_sonar: bytes[4], normal_mpacs: bytes[5],
            front_bumps: bytes[6], rear_bumps: bytes[7], charger: bytes[8],
            sonar_cycle_ms: bytes[9], auto_baud: bytes[10], has_gyro: bytes[11],
            aux2_baud: bytes[12], aux3_baud: bytes[13], kinematics_delay_ms: bytes[14],
            rot_vel_top_deg_s: nums[0], trans_vel_top_mm_s: nums[1],
            rot_acc_top_deg_s2: nums[2], trans_acc_top_mm_s2: nums[3], pwm_max: nums[4],
            has_gripper: nums[5], front_sonar: nums[6], low_battery_dv: nums[7],
            rev_count: nums[8], watchdog_ms: nums[9], stall_val: nums[10],
            stall_count_ms: nums[11], joy_vel_mm_s: nums[12], joy_rvel_deg_s: nums[13],
            rot_vel_max_deg_s: nums[14], trans_vel_max_mm_s: nums[15],
            rot_accel_deg_s2: nums[16], rot_decel_deg_s2: nums[17], rot_kp: nums[18],
            rot_kv: nums[19], rot_ki: nums[20], trans_accel_mm_s2: nums[21],
            trans_decel_mm_s2: nums[22], trans_kp: nums[23], trans_kv: nums[24],
            trans_ki: nums[25], drift_factor: nums[26] as i16, ticks_mm: nums[27],
            shutdown_volts_dv: nums[28], gyro_cw: nums[29], gyro_ccw: nums[30],
            lat_vel_top_mm_s: nums[31], lat_acc_top_mm_s2: nums[32],
            lat_vel_max_mm_s: nums[33], lat_accel_mm_s2: nums[34],
            lat_decel_mm_s2: nums[35], powerbot_charge_threshold: nums[36],
        };
        let bytes = emit_vec(|b| c.emit(b));
        let frame = Frame::new_checked(&bytes[..]).unwrap();
        prop_assert!(frame.verify_checksum());
        prop_assert_eq!(ServerPacket::parse(&frame).unwrap(), ServerPacket::Config(c));
    }

    /// The same stream split at random points yields the same packets.
    #[test]
    fn any_chunking_same_packets(
        packets in packets_strategy(),
        chunks in prop::collection::vec(1usize..80, 1..20),
    ) {
        let stream = packets.concat();
        let (got, rx) = receive_chunked(&stream, &chunks);
        prop_assert_eq!(&got, &packets);
        prop_assert_eq!(rx.stats().bad_frames, 0);
        prop_assert_eq!(rx.stats().skipped_bytes, 0);
    }

    /// Garbage between packets, including false FA FB headers, loses no packet.
    #[test]
    fn garbage_between_packets_loses_nothing(
        packets in packets_strategy(),
        junk in prop::collection::vec(
            prop::collection::vec(prop_oneof![any::<u8>(), Just(0xFA), Just(0xFB)], 0..40),
            12,
        ),
        false_count in any::<u8>(),
        chunks in prop::collection::vec(1usize..80, 1..20),
    ) {
        let mut stream = Vec::new();
        for (i, p) in packets.iter().enumerate() {
            stream.extend_from_slice(&junk[i]);
            if i % 3 == 1 {
                // A false header right before a packet, with any count.
                stream.extend_from_slice(&[0xFA, 0xFB, false_count]);
            }
            stream.extend_from_slice(p);
        }
        let (got, _) = receive_chunked(&stream, &chunks);
        prop_assert!(is_subsequence(&packets, &got), "lost a packet");
    }

    /// Damage to one packet (flipped byte, truncation, oversized count) loses no other
    /// packet.
    #[test]
    fn damaged_packet_loses_nothing_else(
        packets in packets_strategy(),
        victim in any::<prop::sample::Index>(),
        kind in 0u8..3,
        pos in any::<prop::sample::Index>(),
        flip in 1u8..=255,
        chunks in prop::collection::vec(1usize..80, 1..20),
    ) {
        let v = victim.index(packets.len());
        let mut damaged = packets[v].clone();
        match kind {
            0 => { let i = pos.index(damaged.len()); damaged[i] ^= flip; }
            1 => { damaged.truncate(pos.index(damaged.len())); }
            _ => { damaged[2] = 0xFF; }
        }
        let mut stream = Vec::new();
        for (i, p) in packets.iter().enumerate() {
            stream.extend_from_slice(if i == v { &damaged } else { p });
        }
        let (got, rx) = receive_chunked(&stream, &chunks);
        prop_assert!(is_subsequence(&packets[..v], &got), "lost a packet before the damage");
        prop_assert!(is_subsequence(&packets[v + 1..], &got), "lost a packet after the damage");
        prop_assert!(!got.contains(&damaged) || damaged == packets[v]);
        prop_assert!(rx.stats().bad_frames > 0 || got.len() >= packets.len() - 1);
    }

    /// Random bytes never panic anywhere: receiver, parsers, the whole link.
    #[test]
    fn random_bytes_never_panic(
        bytes in prop::collection::vec(any::<u8>(), 0..600),
        chunks in prop::collection::vec(1usize..64, 1..8),
        id in any::<u8>(),
    ) {
        let _ = Command::parse_parts(id, &bytes);
        let _ = ServerPacket::parse_parts(id, &bytes);
        let _ = Frame::new_checked(&bytes[..]).map(|f| (f.verify_checksum(), f.data().len()));
        let (frames, _) = receive_chunked(&bytes, &chunks);
        for f in &frames {
            let frame = Frame::new_checked(&f[..]).unwrap();
            let _ = ServerPacket::parse(&frame);
            let _ = Command::parse(&frame);
        }
        let mut link = Link::new(LinkConfig::default());
        link.connect(Instant::ZERO);
        let mut out = [0u8; 64];
        for (k, c) in bytes.chunks(chunks[0]).enumerate() {
            let now = Instant::from_millis(k as u64 * 37);
            link.receive(now, c);
            link.poll_transmit(now, &mut out);
        }
    }

    /// Checksum-valid packets with random data: parsers return errors, never panic.
    #[test]
    fn random_packets_never_panic(
        id in prop::sample::select(vec![0u8, 1, 2, 0x20, 0x32, 0x33, 0x90, command_id::VEL2]),
        data in prop::collection::vec(any::<u8>(), 0..250),
    ) {
        let _ = ServerPacket::parse_parts(id, &data);
        let _ = Command::parse_parts(id, &data);
    }
}

#[test]
fn embedded_header_inside_payload_is_not_a_packet() {
    // A SAY whose text holds FA FB and a false PULSE (wrong checksum), whole and in
    // small chunks: the SAY survives and nothing else appears.
    let text = [0xFA, 0xFB, 0x03, 0x00, 0x00, 0x01, b'x'];
    let say = emit_vec(|b| Command::Say(&text).emit(b));
    let pulse = emit_vec(|b| Command::Pulse.emit(b));
    let stream = [say.clone(), pulse.clone()].concat();
    for chunk in [1, 2, 3, 5, stream.len()] {
        let (got, _) = receive_chunked(&stream, &[chunk]);
        assert_eq!(got, [say.clone(), pulse.clone()], "chunk {chunk}");
    }
}
