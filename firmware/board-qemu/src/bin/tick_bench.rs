//! Instructions per control tick, counted in QEMU: the Node is walked through the ARIA
//! handshake with canned server packets, then fed the same SIP 100 times, each tick (SIP
//! bytes in → command bytes out) between the marker functions `bench_start` and
//! `bench_stop`. `scripts/budgets.sh` runs it with `-d exec,nochain,in_asm` and counts the
//! instructions QEMU executed between the markers. Also paints the stack and reports the
//! deepest use. Runs on thumbv7em (f32 Node) and thumbv6m (Q16.16 Node).
#![no_std]
#![no_main]

#[path = "../logger.rs"]
mod logger;

use core::hint::black_box;
use core::ptr::{addr_of, addr_of_mut};

use cortex_m_rt::entry;
use cortex_m_semihosting::debug;
use firmware::node::{Node, NodeConfig, WorldPose};
use firmware::time::Instant;
use firmware::wire::{Config, Flags, ServerPacket, Sip, SonarReading, Sync2Reply};
use protocol::{PointMm, TEST_KEY};

#[cfg(target_abi = "eabihf")]
type Num = f32;
#[cfg(not(target_abi = "eabihf"))]
type Num = firmware::math::Fx;

static mut MARK: u32 = 0;

#[unsafe(no_mangle)]
#[inline(never)]
pub extern "C" fn bench_start() {
    // SAFETY: single-threaded; a volatile write so the two markers differ.
    unsafe { addr_of_mut!(MARK).write_volatile(1) }
}

#[unsafe(no_mangle)]
#[inline(never)]
pub extern "C" fn bench_stop() {
    // SAFETY: as above.
    unsafe { addr_of_mut!(MARK).write_volatile(2) }
}

unsafe extern "C" {
    static mut __ebss: u32;
}

const PAINT: u32 = 0xDEAD_BEEF;

/// Paint the 64 KiB below the current stack pointer (or down to the end of .bss).
fn paint() -> (usize, usize) {
    let sp = cortex_m::register::msp::read() as usize - 64;
    let lo = (addr_of!(__ebss) as usize).max(sp - 64 * 1024);
    let mut p = lo;
    while p < sp {
        // SAFETY: between the end of .bss and the live stack: unused RAM.
        unsafe { (p as *mut u32).write_volatile(PAINT) };
        p += 4;
    }
    (lo, sp)
}

fn deepest(lo: usize, top: usize) -> usize {
    let mut p = lo;
    // SAFETY: reading the painted region back.
    while p < top && unsafe { (p as *const u32).read_volatile() } == PAINT {
        p += 4;
    }
    p
}

fn packet(p: ServerPacket<'_>, out: &mut [u8]) -> usize {
    p.emit(out).unwrap_or(0)
}

#[entry]
fn main() -> ! {
    let (lo, _) = paint();
    let stack_top = 0x2040_0000usize;
    let mut cfg = NodeConfig::new(1, WorldPose::default(), TEST_KEY);
    cfg.goal = Some(PointMm {
        x_mm: 20_000,
        y_mm: 300,
    });
    #[cfg(feature = "nav")]
    {
        cfg.controller = firmware::node::Controller::Nav;
    }
    let mut node: Node<Num> = Node::new(cfg);
    let mut out = [0u8; 256];
    let mut pkt = [0u8; 200];
    let t = Instant::from_millis;
    // The handshake, answered with canned packets.
    node.poll_aria(t(0), &mut out);
    node.poll_aria(t(200), &mut out);
    let n = packet(ServerPacket::SyncEcho(0), &mut pkt);
    node.handle_aria(t(200), pkt.get(..n).unwrap_or_default());
    node.poll_aria(t(210), &mut out);
    let n = packet(ServerPacket::SyncEcho(1), &mut pkt);
    node.handle_aria(t(210), pkt.get(..n).unwrap_or_default());
    node.poll_aria(t(220), &mut out);
    let reply = Sync2Reply {
        name: "bench",
        class: "Pioneer",
        subclass: "p3dx-sh",
    };
    let n = packet(ServerPacket::Sync2(reply), &mut pkt);
    node.handle_aria(t(220), pkt.get(..n).unwrap_or_default());
    node.poll_aria(t(330), &mut out);
    let cfgp = Config {
        trans_vel_top_mm_s: 2200,
        rot_vel_top_deg_s: 500,
        trans_vel_max_mm_s: 1000,
        ..Config::default()
    };
    let n = packet(ServerPacket::Config(cfgp), &mut pkt);
    node.handle_aria(t(330), pkt.get(..n).unwrap_or_default());
    node.poll_aria(t(330), &mut out);
    // A SIP with a full sonar ring, an echo ahead-left.
    let mut sip = Sip {
        flags: Flags(0x1F),
        left_vel_mm_s: 300,
        right_vel_mm_s: 310,
        battery_dv: 130,
        ..Sip::default()
    };
    for d in 0..16u8 {
        let _ = sip.sonar.push(SonarReading {
            number: d,
            range_mm: if d == 2 { 1200 } else { 5000 },
        });
    }
    let mut ms = 400;
    let mut ticks = 0;
    // Deepest so far (boot, Node construction, handshake); then paint again below the
    // live stack for the deepest the control ticks alone reach.
    let used_boot = stack_top - deepest(lo, stack_top);
    let (lo_tick, _) = paint();
    for _ in 0..100 {
        ms += 100;
        sip.xpos = sip.xpos.wrapping_add(30);
        let n = packet(ServerPacket::Sip(sip.clone()), &mut pkt);
        bench_start();
        node.handle_aria(t(ms), black_box(pkt.get(..n).unwrap_or_default()));
        let m = node.poll_aria(t(ms), &mut out);
        black_box(m);
        bench_stop();
        ticks += 1;
    }
    let used = used_boot.max(stack_top - deepest(lo, stack_top));
    let used_tick = stack_top - deepest(lo_tick, stack_top);
    defmt::println!(
        "ticks {=u32} ticks-run {=u32} phase {} stack-used {=u32} stack-tick {=u32}",
        ticks,
        node.stats().ticks,
        node.phase(),
        used as u32,
        used_tick as u32
    );
    debug::exit(debug::EXIT_SUCCESS);
    loop {
        cortex_m::asm::wfi();
    }
}

#[panic_handler]
fn panic(_: &core::panic::PanicInfo) -> ! {
    defmt::error!("panic");
    debug::exit(debug::EXIT_FAILURE);
    loop {
        cortex_m::asm::wfi();
    }
}
