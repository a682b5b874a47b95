//! Property tests: identity, tamper detection, never-panic, stream chunking, replay.
#![allow(missing_docs, clippy::needless_range_loop)]

mod common;
use common::*;
use proptest::prelude::*;
use proptest::test_runner::{Config, RngSeed};
use protocol::frame::{open_with, seal_with};
use protocol::*;

fn cfg() -> Config {
    Config {
        cases: 256,
        rng_seed: RngSeed::Fixed(0xF1EE7),
        failure_persistence: None,
        ..Config::default()
    }
}

fn arb_point() -> impl Strategy<Value = PointMm> {
    (any::<i32>(), any::<i32>()).prop_map(|(x_mm, y_mm)| PointMm { x_mm, y_mm })
}

fn arb_phase() -> impl Strategy<Value = Phase> {
    prop::sample::select(vec![
        Phase::Connecting,
        Phase::Agreeing,
        Phase::Driving,
        Phase::Avoiding,
        Phase::Arrived,
        Phase::Stopped,
        Phase::Fault,
    ])
}

fn arb_mission() -> impl Strategy<Value = Mission> {
    (
        1usize..=MAX_ROBOTS,
        any::<u32>(),
        any::<[[u16; MAX_ROBOTS]; MAX_ROBOTS]>(),
        prop::collection::vec(arb_point(), MAX_ROBOTS),
        any::<(u16, u16, u16, u32)>(),
        any::<[(u16, u16); MAX_ROBOTS]>(),
    )
        .prop_map(|(n, revision, adj, offs, (l, v, w, eps), gains)| {
            let mut m = mission();
            m.robot_count = n as u8;
            m.revision = revision;
            for i in 0..MAX_ROBOTS {
                m.robot_ids[i] = if i < n { 10 + i as u8 } else { 0 };
                m.offsets_mm[i] = offs[i];
                m.gains[i] = Gains {
                    k_v_milli: gains[i].0,
                    k_w_milli: gains[i].1,
                };
                for j in 0..MAX_ROBOTS {
                    m.adjacency_milli[i][j] = if i != j && i < n && j < n {
                        adj[i][j]
                    } else {
                        0
                    };
                }
            }
            m.hand_distance_mm = l;
            m.max_vel_mm_s = v;
            m.max_rot_vel_mrad_s = w;
            m.epsilon_micro = eps;
            m
        })
}

fn arb_message() -> impl Strategy<Value = Message> {
    prop_oneof![
        (
            any::<u32>(),
            arb_point(),
            any::<i16>(),
            arb_point(),
            any::<(i16, i16)>(),
            arb_phase(),
            prop::option::of(arb_point())
        )
            .prop_map(
                |(time_ms, pose_mm, heading_mrad, hand_mm, (v, w), phase, goal_mm)| {
                    Message::NeighbourState(NeighbourState {
                        time_ms,
                        pose_mm,
                        heading_mrad,
                        hand_mm,
                        vel_mm_s: v,
                        rot_vel_mrad_s: w,
                        phase,
                        goal_mm,
                    })
                }
            ),
        (
            any::<u32>(),
            any::<u32>(),
            any::<(i32, i32)>(),
            any::<bool>()
        )
            .prop_map(|(revision, round, (x_um, y_um), converged)| {
                Message::ConsensusGoal(ConsensusGoal {
                    revision,
                    round,
                    estimate_um: PointUm { x_um, y_um },
                    converged,
                })
            }),
        arb_mission().prop_map(Message::Mission),
        any::<u32>().prop_map(|revision| Message::FleetCommand(FleetCommand::Start { revision })),
        Just(Message::FleetCommand(FleetCommand::StopAll)),
    ]
}

fn seal(ep: &mut Endpoint, msg: &Message) -> Vec<u8> {
    let mut buf = [0u8; MAX_FRAME_LEN];
    let n = ep.seal(msg, &mut buf).unwrap();
    buf[..n].to_vec()
}

fn stream_decode(stream: &[u8], chunks: &[usize]) -> Vec<Result<Vec<u8>>> {
    let mut dec = StreamDecoder::new();
    let mut out = Vec::new();
    let mut rest = stream;
    let mut sizes = chunks.iter().cycle();
    while !rest.is_empty() {
        let take = (*sizes.next().unwrap()).clamp(1, rest.len());
        let chunk = &rest[..take];
        rest = &rest[take..];
        dec.feed_each(chunk, |r| out.push(r.map(<[u8]>::to_vec)));
    }
    out
}

proptest! {
    #![proptest_config(cfg())]

    #[test]
    fn encode_decode_identity(msg in arb_message(), sender in 1u8.., epoch in any::<u16>()) {
        let mut tx = Endpoint::new(key(), sender, epoch);
        let mut rx = Endpoint::new(key(), sender.wrapping_add(1).max(1), 0);
        let frame = seal(&mut tx, &msg);
        prop_assert!(frame.len() <= MAX_FRAME_LEN);
        let (h, m) = rx.open(&frame).unwrap();
        prop_assert_eq!(m, msg);
        prop_assert_eq!((h.sender, h.epoch, h.seq, h.kind), (sender, epoch, 0, msg.kind()));
    }

    /// Every single-byte change of a valid frame is rejected.
    #[test]
    fn every_byte_change_is_rejected(msg in arb_message(), delta in 1u8..=255) {
        let mut tx = Endpoint::new(key(), 1, 0);
        let frame = seal(&mut tx, &msg);
        for i in 0..frame.len() {
            let mut bad = frame.clone();
            bad[i] = bad[i].wrapping_add(delta);
            prop_assert!(open_with(&key(), &bad).is_err(), "byte {} accepted", i);
        }
    }

    /// A frame whose CRC was recomputed after tampering (a forger without the key) is
    /// refused by the tag; a wrong key is refused by the tag.
    #[test]
    fn forgery_is_bad_tag(msg in arb_message(), pos in any::<prop::sample::Index>(), delta in 1u8..=255) {
        let mut tx = Endpoint::new(key(), 1, 0);
        let frame = seal(&mut tx, &msg);
        let mut forged = frame.clone();
        let body_len = frame.len() - 2;
        let i = 2 + pos.index(body_len - 2); // past version, within header..tag
        forged[i] = forged[i].wrapping_add(delta);
        let crc = protocol::frame::crc16(&forged[..body_len]).to_le_bytes();
        forged[body_len..].copy_from_slice(&crc);
        prop_assert_eq!(open_with(&key(), &forged).err(), Some(Error::BadTag));
        let other = Key([0x55; 32]);
        prop_assert_eq!(open_with(&other, &frame).err(), Some(Error::BadTag));
    }

    #[test]
    fn random_bytes_never_panic(bytes in prop::collection::vec(any::<u8>(), 0..600)) {
        let mut rx = Endpoint::new(key(), 1, 0);
        let _ = rx.open(&bytes);
        for f in stream_decode(&bytes, &[7, 13, 1]).into_iter().flatten() {
            let _ = rx.open(&f);
        }
    }

    /// Random chunking of a stream of frames yields the same frames; garbage between
    /// frames costs nothing but itself.
    #[test]
    fn stream_any_chunking(
        msgs in prop::collection::vec(arb_message(), 1..8),
        chunks in prop::collection::vec(1usize..120, 1..10),
        junk in prop::collection::vec(any::<u8>(), 0..30),
    ) {
        let mut tx = Endpoint::new(key(), 1, 0);
        let frames: Vec<Vec<u8>> = msgs.iter().map(|m| seal(&mut tx, m)).collect();
        let mut stream = Vec::new();
        for f in &frames {
            let mut buf = [0u8; MAX_STREAM_FRAME_LEN];
            let n = encode_stream(f, &mut buf).unwrap();
            prop_assert!(!buf[..n - 1].contains(&0));
            stream.extend_from_slice(&buf[..n]);
        }
        let got: Vec<Vec<u8>> = stream_decode(&stream, &chunks).into_iter().map(|r| r.unwrap()).collect();
        prop_assert_eq!(&got, &frames);

        // Junk (ending in a delimiter) before every frame: every frame still decodes.
        let mut noisy = Vec::new();
        for f in &frames {
            noisy.extend_from_slice(&junk);
            noisy.push(0);
            let mut buf = [0u8; MAX_STREAM_FRAME_LEN];
            let n = encode_stream(f, &mut buf).unwrap();
            noisy.extend_from_slice(&buf[..n]);
        }
        let mut rx = Endpoint::new(key(), 2, 0);
        let opened: Vec<Message> = stream_decode(&noisy, &chunks)
            .into_iter()
            .filter_map(|r| r.ok())
            .filter_map(|f| rx.open(&f).ok().map(|(_, m)| m))
            .collect();
        prop_assert_eq!(opened, msgs);
    }

    /// Reordering inside the window is accepted once; replays and frames older than the
    /// window are refused.
    #[test]
    fn replay_and_reorder(order in Just((0u32..80).collect::<Vec<_>>()).prop_shuffle()) {
        let mut tx = Endpoint::new(key(), 1, 0);
        let frames: Vec<Vec<u8>> =
            (0..80).map(|_| seal(&mut tx, &Message::FleetCommand(FleetCommand::StopAll))).collect();
        let mut rx = Endpoint::new(key(), 2, 0);
        let mut highest: Option<u32> = None;
        for &s in &order {
            let r = rx.open(&frames[s as usize]);
            let too_old = highest.is_some_and(|h| h >= s + REPLAY_WINDOW as u32);
            if too_old {
                prop_assert_eq!(r.err(), Some(Error::Replayed));
            } else {
                prop_assert!(r.is_ok(), "seq {} refused", s);
                highest = Some(highest.map_or(s, |h| h.max(s)));
            }
            // A second delivery is always refused.
            prop_assert_eq!(rx.open(&frames[s as usize]).err(), Some(Error::Replayed));
        }
    }
}

#[test]
fn oversized_and_truncated() {
    let mut tx = Endpoint::new(key(), 1, 0);
    let f = seal(&mut tx, &Message::FleetCommand(FleetCommand::StopAll));
    assert_eq!(
        protocol::frame::open_with(&key(), &f[..10]).err(),
        Some(Error::Truncated)
    );
    let big = vec![1u8; MAX_FRAME_LEN + 1];
    assert_eq!(
        protocol::frame::open_with(&key(), &big).err(),
        Some(Error::Oversized)
    );
    // A stream frame longer than the decoder's buffer.
    let mut stream = vec![1u8; MAX_STREAM_FRAME_LEN + 10];
    stream.push(0);
    let mut buf = [0u8; MAX_STREAM_FRAME_LEN];
    let n = encode_stream(&f, &mut buf).unwrap();
    stream.extend_from_slice(&buf[..n]);
    let got = stream_decode(&stream, &[50]);
    assert_eq!(got[0], Err(Error::Oversized));
    assert_eq!(got[1].as_deref(), Ok(&f[..]));
}

#[test]
fn unknown_version_kind_and_invalid_mission() {
    let k = key();
    let h = Header {
        version: PROTOCOL_VERSION,
        kind: Kind::Mission,
        sender: 0,
        epoch: 0,
        seq: 0,
    };
    let mut m = mission();
    m.adjacency_milli[1][1] = 5; // a self-loop
    let mut buf = [0u8; MAX_FRAME_LEN];
    let n = seal_with(&k, &h, &Message::Mission(m), &mut buf).unwrap();
    assert_eq!(open_with(&k, &buf[..n]).err(), Some(Error::Malformed));

    // Rewrite version / kind and re-sign, so only that field is wrong.
    let resign = |f: &mut Vec<u8>| {
        let body = f.len() - 18;
        let tag = blake2_tag(&f[..body]);
        f[body..body + 16].copy_from_slice(&tag);
        let crc = protocol::frame::crc16(&f[..f.len() - 2]).to_le_bytes();
        let l = f.len();
        f[l - 2..].copy_from_slice(&crc);
    };
    let mut tx = Endpoint::new(k.clone(), 1, 0);
    let good = seal(&mut tx, &Message::FleetCommand(FleetCommand::StopAll));
    let mut v2 = good.clone();
    v2[0] = 2;
    resign(&mut v2);
    assert_eq!(open_with(&k, &v2).err(), Some(Error::UnknownVersion));
    let mut k9 = good.clone();
    k9[1] = 9;
    resign(&mut k9);
    assert_eq!(open_with(&k, &k9).err(), Some(Error::UnknownKind));
    // Trailing bytes after a valid payload are malformed, not ignored.
    let mut long = good.clone();
    long.insert(10, 0);
    resign(&mut long);
    assert_eq!(open_with(&k, &long).err(), Some(Error::Malformed));
}

#[test]
fn own_frames_and_new_epochs() {
    let mut a = Endpoint::new(key(), 1, 0);
    let f = seal(&mut a, &Message::FleetCommand(FleetCommand::StopAll));
    assert_eq!(
        a.open(&f).err(),
        Some(Error::Replayed),
        "a radio hears itself"
    );
    let mut b = Endpoint::new(key(), 2, 0);
    b.open(&f).unwrap();
    // Robot 1 reboots with a higher epoch: its sequence restarts and is accepted.
    let mut a2 = Endpoint::new(key(), 1, 1);
    let f2 = seal(&mut a2, &Message::FleetCommand(FleetCommand::StopAll));
    b.open(&f2).unwrap();
    // A reboot that forgot to raise the epoch is refused.
    let mut a3 = Endpoint::new(key(), 1, 1);
    let f3 = seal(&mut a3, &Message::FleetCommand(FleetCommand::StopAll));
    assert_eq!(b.open(&f3).err(), Some(Error::Replayed));
}

/// The tag computed the documented way, for the re-signing tests.
fn blake2_tag(bytes: &[u8]) -> [u8; 16] {
    use blake2::digest::consts::U16;
    use blake2::digest::{FixedOutput, Mac};
    let mut mac =
        blake2::Blake2sMac::<U16>::new_with_salt_and_personal(&key().0, &[], b"PioneerF").unwrap();
    mac.update(bytes);
    mac.finalize_fixed().into()
}
