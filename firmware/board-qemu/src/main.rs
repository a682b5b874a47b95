//! The firmware on a Cortex-M4F in QEMU (mps2-an386): robot 1 of `case1-consensus` (the
//! paper's case 1, goals agreed over the radio). UART0 is the Pioneer link (ARIA bytes),
//! UART1 the radio (protocol frames as a COBS byte stream); QEMU connects both to
//! `host-sim serve` over loopback TCP. The robot knows its mission (graph and offsets) but
//! not its goal: it agrees on it with robot 2 over the radio, then drives there.
//!
//! Logs go out through defmt over semihosting (`defmt-print` decodes them; the cargo
//! runner pipes QEMU into it): the link's and the phase's transitions, the agreed goal, and
//! arrival. The program exits 0 once the robot has arrived and held its goal for a second,
//! 1 if it has not arrived within 90 s or on a panic.
#![no_std]
#![no_main]

mod config;
mod logger;

use core::sync::atomic::{AtomicU32, Ordering};

use cortex_m::peripheral::syst::SystClkSource;
use cortex_m_rt::{entry, exception};
use cortex_m_semihosting::debug;
use firmware::link::Event;
use firmware::{Instant, Node};
use protocol::Phase;
use protocol::stream::{MAX_STREAM_FRAME_LEN, StreamDecoder, encode_stream};

/// Milliseconds since boot, counted by SysTick.
static MILLIS: AtomicU32 = AtomicU32::new(0);

#[exception]
fn SysTick() {
    MILLIS.fetch_add(1, Ordering::Relaxed);
}

defmt::timestamp!("{=u32:ms}", MILLIS.load(Ordering::Relaxed));

/// A CMSDK APB UART of the MPS2 boards (docs/boards.md, "The MPS2 UART"), polled. QEMU
/// gives it a one-byte receive buffer and holds further bytes back until it is read, so a
/// byte is never lost while the main loop keeps reading.
struct Uart {
    base: usize,
}

impl Uart {
    /// UART0: the Pioneer link (the first `-serial` of QEMU).
    const UART0: usize = 0x4000_4000;
    /// UART1: the radio (the second `-serial`).
    const UART1: usize = 0x4000_5000;
    const DATA: usize = 0x00;
    const STATE: usize = 0x04;
    const CTRL: usize = 0x08;
    const BAUDDIV: usize = 0x10;

    fn reg(&self, off: usize) -> *mut u32 {
        (self.base + off) as *mut u32
    }

    fn init(base: usize) -> Self {
        let u = Uart { base };
        // SAFETY: fixed MMIO registers of this board; each UART has one owner.
        unsafe {
            u.reg(Self::BAUDDIV).write_volatile(16);
            u.reg(Self::CTRL).write_volatile(0b11);
        }
        u
    }

    fn read(&mut self) -> Option<u8> {
        // SAFETY: as above.
        unsafe {
            if self.reg(Self::STATE).read_volatile() & 0b10 != 0 {
                Some(self.reg(Self::DATA).read_volatile() as u8)
            } else {
                None
            }
        }
    }

    /// Read what is waiting, up to `buf.len()` bytes.
    fn read_into(&mut self, buf: &mut [u8]) -> usize {
        let mut n = 0;
        while n < buf.len() {
            match self.read() {
                Some(b) => {
                    buf[n] = b;
                    n += 1;
                }
                None => break,
            }
        }
        n
    }

    fn write_all(&mut self, bytes: &[u8]) {
        for &b in bytes {
            // SAFETY: as above.
            unsafe {
                while self.reg(Self::STATE).read_volatile() & 0b01 != 0 {}
                self.reg(Self::DATA).write_volatile(u32::from(b));
            }
        }
    }
}

#[entry]
fn main() -> ! {
    let Some(mut cp) = cortex_m::Peripherals::take() else {
        exit(false)
    };
    // 25 MHz system clock: a tick every millisecond.
    cp.SYST.set_clock_source(SystClkSource::Core);
    cp.SYST.set_reload(25_000 - 1);
    cp.SYST.clear_current();
    cp.SYST.enable_counter();
    cp.SYST.enable_interrupt();
    let mut pioneer = Uart::init(Uart::UART0);
    let mut radio = Uart::init(Uart::UART1);

    let mut node: Node<f32> = Node::new(config::node_config());
    defmt::info!("board-qemu: robot 1 of case1-consensus, start (0, 0), goal by consensus");
    defmt::warn!("radio: the public test key (simulation only: it authenticates nothing)");

    let mut buf = [0u8; 256];
    let mut frame = [0u8; protocol::MAX_FRAME_LEN];
    let mut enc = [0u8; MAX_STREAM_FRAME_LEN];
    let mut decoder = StreamDecoder::new();
    let mut phase = None;
    let mut link = None;
    let mut goal = None;
    let mut arrived_at: Option<u32> = None;
    loop {
        let ms = MILLIS.load(Ordering::Relaxed);
        let now = Instant::from_millis(u64::from(ms));
        // Pioneer bytes in.
        let n = pioneer.read_into(&mut buf);
        if n > 0 {
            node.handle_aria(now, buf.get(..n).unwrap_or_default());
        }
        // Radio bytes in: decode frames; garbage costs only the frame it lands in.
        let n = radio.read_into(&mut buf);
        decoder.feed_each(buf.get(..n).unwrap_or_default(), |f| match f {
            Ok(frame) => node.handle_radio(now, frame),
            Err(error) => defmt::warn!("radio: bad frame ({})", error),
        });
        // Out: ARIA commands, then radio frames (one per call).
        let m = node.poll_aria(now, &mut buf);
        pioneer.write_all(buf.get(..m).unwrap_or_default());
        loop {
            match node.poll_radio(now, &mut frame) {
                Ok(Some(n)) => {
                    if let Ok(k) = encode_stream(frame.get(..n).unwrap_or_default(), &mut enc) {
                        radio.write_all(enc.get(..k).unwrap_or_default());
                    }
                }
                Ok(None) => break,
                Err(error) => {
                    defmt::error!("radio: cannot seal a frame ({})", error);
                    break;
                }
            }
        }
        while let Some(e) = node.take_link_event() {
            if let Event::SetBaud(b) = e {
                // QEMU's TCP serial has no baud rate; a real board would switch here.
                defmt::info!("link: baud {} asked (nothing to switch on QEMU)", b);
            }
        }

        let state = node.link().state();
        if link != Some(state) {
            link = Some(state);
            defmt::info!("link: {}", state);
        }
        if goal != node.goal() {
            goal = node.goal();
            if let Some(g) = goal {
                defmt::info!(
                    "consensus: goal ({=i32} mm, {=i32} mm), {} frames heard",
                    g.x_mm,
                    g.y_mm,
                    node.stats().frames_in
                );
            }
        }
        if phase != Some(node.phase()) {
            phase = Some(node.phase());
            let p = node.pose().unwrap_or_default();
            defmt::info!(
                "phase {}, pose ({=i32} mm, {=i32} mm)",
                node.phase(),
                p.x_mm,
                p.y_mm
            );
        }
        if node.phase() == Phase::Arrived {
            let t = *arrived_at.get_or_insert(ms);
            if ms.wrapping_sub(t) > 1000 {
                let p = node.pose().unwrap_or_default();
                let s = node.stats();
                defmt::info!(
                    "arrived at ({=i32} mm, {=i32} mm); radio frames in {}, out {}, refused {}",
                    p.x_mm,
                    p.y_mm,
                    s.frames_in,
                    s.frames_out,
                    s.frames_refused
                );
                exit(true);
            }
        } else {
            arrived_at = None;
        }
        if ms > 90_000 {
            defmt::error!("did not arrive within 90 s");
            exit(false);
        }
    }
}

/// End the QEMU run with a status.
fn exit(ok: bool) -> ! {
    debug::exit(if ok {
        debug::EXIT_SUCCESS
    } else {
        debug::EXIT_FAILURE
    });
    loop {
        cortex_m::asm::wfi();
    }
}

#[panic_handler]
fn panic(_: &core::panic::PanicInfo) -> ! {
    defmt::error!("panic");
    exit(false)
}
