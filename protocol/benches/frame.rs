//! Encode + authenticate and verify + decode of a neighbour-state frame.
#![allow(missing_docs)]

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use protocol::*;

fn state() -> Message {
    Message::NeighbourState(NeighbourState {
        time_ms: 12_345,
        pose_mm: PointMm {
            x_mm: 1000,
            y_mm: -500,
        },
        heading_mrad: 1571,
        hand_mm: PointMm {
            x_mm: 1000,
            y_mm: -400,
        },
        vel_mm_s: 300,
        rot_vel_mrad_s: -100,
        phase: Phase::Driving,
        goal_mm: Some(PointMm {
            x_mm: 2083,
            y_mm: 1900,
        }),
    })
}

fn bench(c: &mut Criterion) {
    let key = Key([7; 32]);
    let msg = state();
    c.bench_function("seal neighbour state (encode + MAC + CRC)", |b| {
        let mut tx = Endpoint::new(key.clone(), 1, 0);
        let mut buf = [0u8; MAX_FRAME_LEN];
        b.iter(|| black_box(tx.seal(black_box(&msg), &mut buf).unwrap()))
    });
    c.bench_function("open neighbour state (CRC + MAC + replay + decode)", |b| {
        let mut tx = Endpoint::new(key.clone(), 1, 0);
        let mut rx = Endpoint::new(key.clone(), 2, 0);
        let mut buf = [0u8; MAX_FRAME_LEN];
        b.iter_batched(
            || {
                let n = tx.seal(&msg, &mut buf).unwrap();
                buf[..n].to_vec()
            },
            |frame| black_box(rx.open(black_box(&frame)).unwrap()),
            criterion::BatchSize::SmallInput,
        )
    });
    c.bench_function("COBS stream encode + decode of the frame", |b| {
        let mut tx = Endpoint::new(key.clone(), 1, 0);
        let mut frame = [0u8; MAX_FRAME_LEN];
        let n = tx.seal(&msg, &mut frame).unwrap();
        let mut out = [0u8; MAX_STREAM_FRAME_LEN];
        let mut dec = StreamDecoder::new();
        b.iter(|| {
            let m = encode_stream(black_box(&frame[..n]), &mut out).unwrap();
            match dec.feed(&out[..m]) {
                Feed::Frame { frame, .. } => black_box(frame.len()),
                _ => unreachable!(),
            }
        })
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
