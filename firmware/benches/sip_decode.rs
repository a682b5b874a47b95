//! Decoding one full SIP (16 sonar readings) from a byte stream: receiver framing and
//! checksum, SIP parse, and the whole `Link::receive` path (odometry, sonar slots).
#![allow(missing_docs)]

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use firmware::link::{Link, LinkConfig};
use firmware::time::Instant;
use firmware::wire::{
    Config, Flags, Receiver, ServerPacket, Sip, SipTail, SonarReading, Sync2Reply,
};

/// Walk a link through the handshake with canned server replies, so it decodes SIPs.
fn ready_link() -> Link {
    let mut link = Link::new(LinkConfig::default());
    let mut out = [0u8; 256];
    let mut buf = [0u8; 200];
    let t = Instant::from_millis;
    link.connect(t(0));
    link.poll_transmit(t(200), &mut out);
    link.receive(t(200), &[0xFA, 0xFB, 3, 0, 0, 0]);
    link.poll_transmit(t(210), &mut out);
    link.receive(t(210), &[0xFA, 0xFB, 3, 1, 0, 1]);
    link.poll_transmit(t(220), &mut out);
    let reply = Sync2Reply {
        name: "bench",
        class: "Pioneer",
        subclass: "p3dx-sh",
    };
    let n = reply.emit(&mut buf).unwrap();
    link.receive(t(220), &buf[..n]);
    link.poll_transmit(t(330), &mut out);
    let n = Config {
        trans_vel_top_mm_s: 2200,
        ..Config::default()
    }
    .emit(&mut buf)
    .unwrap();
    link.receive(t(330), &buf[..n]);
    link.poll_transmit(t(330), &mut out);
    assert!(link.is_ready(), "{}", link.state());
    link
}

fn full_sip() -> Vec<u8> {
    let mut sip = Sip {
        xpos: 1234,
        ypos: 4321,
        thpos_4096: 512,
        left_vel_mm_s: 295,
        right_vel_mm_s: 305,
        battery_dv: 130,
        flags: Flags(0x1F),
        tail: SipTail {
            battery_x10_dv: Some(130),
            rot_vel_ddeg_s: Some(16),
            ..SipTail::default()
        },
        ..Sip::default()
    };
    for n in 0..16u8 {
        sip.sonar
            .push(SonarReading {
                number: n,
                range_mm: 500 + 100 * u16::from(n),
            })
            .unwrap();
    }
    let mut buf = [0u8; 200];
    let n = sip.emit(&mut buf).unwrap();
    buf[..n].to_vec()
}

fn bench(c: &mut Criterion) {
    let bytes = full_sip();
    c.bench_function("receiver+parse full SIP (16 sonar, 71 B)", |b| {
        let mut rx = Receiver::new();
        b.iter(|| {
            rx.feed(black_box(&bytes));
            let frame = rx.poll().unwrap();
            let pkt = ServerPacket::parse(&frame).unwrap();
            black_box(matches!(pkt, ServerPacket::Sip(_)));
        })
    });
    c.bench_function("Link::receive full SIP", |b| {
        let mut link = ready_link();
        let mut t = 1000;
        b.iter(|| {
            t += 1;
            link.receive(Instant::from_millis(t), black_box(&bytes));
        });
        assert!(link.stats().sips > 0);
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
