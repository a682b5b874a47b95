//! Radio bytes: the COBS stream decoder fed any bytes in any chunking, and every frame
//! it yields opened three ways (`open`, with its replay window; `open_with`, the bare
//! check; `open_latest`, the crowd's path without a window). No panic; whatever opens
//! re-seals to the very same bytes (only an authentic frame opens, and its message is
//! what was sent); `open` and `open_latest` take exactly what the bare check takes
//! (less replays, and frames claiming the receiver's own id); a frame `open` took once
//! it refuses the second time; a frame sealed after the garbage still arrives.
#![no_main]

use libfuzzer_sys::fuzz_target;
use protocol::frame::{open_with, seal_with};
use protocol::{
    Endpoint, Feed, Key, MAX_FRAME_LEN, MAX_STREAM_FRAME_LEN, Message, StreamDecoder, encode_stream,
};

/// The golden vectors' key (00 01 .. 1F), so their frames in the seed corpus open.
fn key() -> Key {
    Key(core::array::from_fn(|i| i as u8))
}

fn open_all(frame: &[u8], rx: &mut Endpoint, latest: &mut Endpoint, opened: &mut Vec<Message>) {
    let bare = open_with(&key(), frame);
    if let Ok((h, m)) = &bare {
        let mut buf = [0u8; MAX_FRAME_LEN];
        let n = seal_with(&key(), h, m, &mut buf).expect("an opened message re-seals");
        assert_eq!(
            &buf[..n],
            frame,
            "an opened frame is exactly what was sealed"
        );
        opened.push(*m);
    }
    if rx.open(frame).is_ok() {
        assert!(bare.is_ok(), "open took what the bare check refuses");
        assert!(rx.open(frame).is_err(), "a frame opened twice");
    }
    // (`open_latest` keeps no window: its caller refuses counters not newer.)
    let latest_ok = latest.open_latest(frame, |_, _| true).is_ok();
    match &bare {
        Ok((h, _)) if h.sender != LOCAL => assert!(latest_ok, "open_latest refused a sound frame"),
        _ => assert!(!latest_ok, "open_latest took what the bare check refuses"),
    }
}

/// The receiving endpoints' own id.
const LOCAL: u8 = 1;

fuzz_target!(|data: &[u8]| {
    let Some((&chunk, bytes)) = data.split_first() else {
        return;
    };
    let chunk = usize::from(chunk % 64) + 1;
    // A sound frame from robot 9 after the garbage (a zero first ends any partial one).
    let mut sender = Endpoint::new(key(), 9, 3);
    let mut frame = [0u8; MAX_FRAME_LEN];
    let n = sender
        .seal(
            &Message::FleetCommand(protocol::FleetCommand::StopAll),
            &mut frame,
        )
        .expect("seal");
    let mut tail = [0u8; MAX_STREAM_FRAME_LEN + 2];
    let m = encode_stream(&frame[..n], &mut tail).expect("encode");
    let mut input = bytes.to_vec();
    input.push(0);
    input.extend_from_slice(&tail[..m]);

    let mut dec = StreamDecoder::new();
    let mut rx = Endpoint::new(key(), LOCAL, 0);
    let mut latest = Endpoint::new(key(), LOCAL, 0);
    let mut opened = Vec::new();
    for piece in input.chunks(chunk) {
        let mut rest = piece;
        loop {
            match dec.feed(rest) {
                Feed::Consumed => break,
                Feed::Frame { frame, rest: r } => {
                    assert!(frame.len() <= MAX_STREAM_FRAME_LEN);
                    open_all(frame, &mut rx, &mut latest, &mut opened);
                    rest = r;
                }
                Feed::Error { rest: r, .. } => rest = r,
            }
        }
    }
    // The whole input also opened as one frame (a frame handed over without COBS).
    open_all(bytes, &mut rx, &mut latest, &mut opened);
    assert!(
        opened.contains(&Message::FleetCommand(protocol::FleetCommand::StopAll)),
        "the sound frame after the garbage was lost"
    );
});
