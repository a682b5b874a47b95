//! The ARIA stream receiver fed any bytes, in any chunking, and every frame it yields
//! parsed both as a server packet and as a client command: no panic; every frame whole
//! and at most a packet long; the receiver always takes bytes or gives a frame.
//!
//! Under `cfg(fuzzing)` the receiver takes any checksum as good, so that the fuzzer's
//! inputs reach the packet parsers; that garbage never swallows a valid packet after it
//! is the property tests' to show (`firmware/tests/wire_props.rs`), with checksums on.
#![no_main]

use firmware::wire::{Command, Frame, Receiver, ServerPacket};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    // The first byte picks the chunk size, so a packet split anywhere is exercised.
    let Some((&chunk, bytes)) = data.split_first() else {
        return;
    };
    let chunk = usize::from(chunk % 64) + 1;
    let mut rx = Receiver::new();
    for piece in bytes.chunks(chunk) {
        let mut rest = piece;
        while !rest.is_empty() {
            let n = rx.feed(rest);
            assert!(n <= rest.len());
            rest = &rest[n..];
            let mut polled = false;
            while let Some(f) = rx.poll() {
                polled = true;
                let raw = f.as_bytes();
                assert!(raw.len() <= 255 + 3, "a frame longer than a packet can be");
                let frame = Frame::new_checked(raw).expect("the receiver yields whole frames");
                let _ = ServerPacket::parse(&frame);
                let _ = Command::parse(&frame);
            }
            assert!(
                n > 0 || polled,
                "the receiver took nothing and gave nothing"
            );
        }
    }
});
