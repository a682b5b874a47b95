//! Golden byte tables: the wire format, frozen. A changed byte here is a protocol
//! version bump. The tags and CRCs were checked independently with Python's
//! `hashlib.blake2s(body, key=bytes(range(32)), digest_size=16, person=b"PioneerF")` and a
//! CRC-16/CCITT-FALSE written from its definition.
#![allow(missing_docs, clippy::needless_range_loop)]

mod common;
use common::*;
use protocol::frame::{open_with, seal_with};
use protocol::*;

/// Sender 2, epoch 1, sequence 7, key 00 01 .. 1F; one row per message of `all_messages`.
const GOLDEN: [&str; 5] = [
    // NeighbourState
    "01 01 02 01 00 07 00 00 00 B9 60 D0 0F E7 07 C6 18 D0 0F 9F 06 D8 04 C7 01 02 01 C6 20 D8 \
     1D B3 3A 40 6C A7 4C 41 43 F3 BA 03 57 5C 6C AA 59 27 AF",
    // ConsensusGoal
    "01 02 02 01 00 07 00 00 00 03 11 CA 9A 47 98 FC E7 01 00 B1 0F 74 81 71 3F E1 02 05 83 D6 \
     31 1E 7A 91 AC DB 94",
    // Mission (the paper's case 2)
    "01 03 02 01 00 07 00 00 00 03 03 01 02 03 00 00 00 00 00 00 E8 07 E8 07 00 00 00 00 00 E8 \
     07 00 E8 07 00 00 00 00 00 E8 07 E8 07 00 00 00 00 00 00 00 00 00 00 00 00 00 00 00 00 00 \
     00 00 00 00 00 00 00 00 00 00 00 00 00 00 00 00 00 00 00 00 00 00 00 00 00 00 00 00 00 B8 \
     17 00 DC 0B A6 14 00 00 00 00 00 00 00 00 00 00 00 00 64 F4 03 DC 0B F4 03 DC 0B F4 03 DC \
     0B 00 00 00 00 00 00 00 00 00 00 90 03 E8 07 00 8A A4 13 2B 6B 18 34 9D 9F 77 4F 09 1C D1 \
     1C 7A 30 F8",
    // FleetCommand::Start { revision: 3 }
    "01 04 02 01 00 07 00 00 00 00 03 C6 5F 0C 9A 79 9E 6D 18 48 C8 2B 96 5D 81 60 2D EA 2F",
    // FleetCommand::StopAll
    "01 04 02 01 00 07 00 00 00 01 7B D2 73 7A EC 73 CD FC AE 06 E1 B8 6B 0C 0C 45 7C BF",
];

fn unhex(s: &str) -> Vec<u8> {
    s.split_whitespace()
        .map(|b| u8::from_str_radix(b, 16).unwrap())
        .collect()
}

fn header(kind: Kind) -> Header {
    Header {
        version: PROTOCOL_VERSION,
        kind,
        sender: 2,
        epoch: 1,
        seq: 7,
    }
}

#[test]
fn emit_golden() {
    for (msg, golden) in all_messages().iter().zip(GOLDEN) {
        let mut buf = [0xA5u8; MAX_FRAME_LEN + 1];
        let n = seal_with(&key(), &header(msg.kind()), msg, &mut buf).unwrap();
        assert_eq!(hex(&buf[..n]), hex(&unhex(golden)), "{msg:?}");
        assert_eq!(buf[n], 0xA5);
    }
}

#[test]
fn parse_golden() {
    for (msg, golden) in all_messages().iter().zip(GOLDEN) {
        let (h, m) = open_with(&key(), &unhex(golden)).unwrap();
        assert_eq!(h, header(msg.kind()));
        assert_eq!(&m, msg);
    }
}

#[test]
fn payload_layout_of_neighbour_state() {
    // The payload bytes of row 0, field by field (postcard: zigzag varints for signed
    // integers, plain varints for unsigned, 0/1 tag for Option, variant index for enums).
    let f = unhex(GOLDEN[0]);
    let payload = &f[HEADER_LEN..f.len() - TAG_LEN - 2];
    let expect: [&[u8]; 10] = [
        &[0xB9, 0x60],                   // time_ms 12345
        &[0xD0, 0x0F],                   // pose x 1000 (zigzag 2000)
        &[0xE7, 0x07],                   // pose y -500 (zigzag 999)
        &[0xC6, 0x18],                   // heading 1571 mrad
        &[0xD0, 0x0F],                   // hand x 1000
        &[0x9F, 0x06],                   // hand y -400
        &[0xD8, 0x04],                   // vel 300 mm/s
        &[0xC7, 0x01],                   // rot vel -100 mrad/s
        &[0x02],                         // phase Driving
        &[0x01, 0xC6, 0x20, 0xD8, 0x1D], // Some(goal 2083, 1900)
    ];
    assert_eq!(payload, expect.concat());
}

#[test]
fn max_sizes() {
    // Every buffer is sized from postcard's MaxSize; the largest real message fits.
    assert_eq!(MIN_FRAME_LEN, 27);
    assert!(MAX_FRAME_LEN >= unhex(GOLDEN[2]).len());
    let mut m = mission();
    m.robot_count = MAX_ROBOTS as u8;
    m.revision = u32::MAX;
    m.epsilon_micro = u32::MAX;
    for i in 0..MAX_ROBOTS {
        m.robot_ids[i] = 200 + i as u8;
        m.offsets_mm[i] = PointMm {
            x_mm: i32::MIN,
            y_mm: i32::MIN,
        };
        m.gains[i] = Gains {
            k_v_milli: u16::MAX,
            k_w_milli: u16::MAX,
        };
        for j in 0..MAX_ROBOTS {
            m.adjacency_milli[i][j] = if i == j { 0 } else { u16::MAX };
        }
    }
    let mut ep = Endpoint::new(key(), 9, 0);
    let mut buf = [0u8; MAX_FRAME_LEN];
    let n = ep.seal(&Message::Mission(m), &mut buf).unwrap();
    assert!(n <= MAX_FRAME_LEN);
    assert_eq!(
        MAX_STREAM_FRAME_LEN,
        MAX_FRAME_LEN + MAX_FRAME_LEN.div_ceil(254) + 1
    );
}

#[test]
fn frozen_sizes() {
    // Buffer sizes derive from postcard's MaxSize; they change only with the schema.
    assert_eq!(MAX_PAYLOAD_LEN, 348);
    assert_eq!(MAX_FRAME_LEN, 375);
    assert_eq!(MAX_STREAM_FRAME_LEN, 378);
}

#[test]
fn stream_golden() {
    // WIRE.md's byte-stream example: COBS of the StopAll frame plus the delimiter.
    let frame = unhex(GOLDEN[4]);
    let mut buf = [0u8; MAX_STREAM_FRAME_LEN];
    let n = encode_stream(&frame, &mut buf).unwrap();
    assert_eq!(
        hex(&buf[..n]),
        "05 01 04 02 01 02 07 01 01 14 01 7B D2 73 7A EC 73 CD FC AE 06 E1 B8 6B 0C 0C 45 7C BF 00"
    );
}
