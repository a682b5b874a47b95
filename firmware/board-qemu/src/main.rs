//! The firmware on a Cortex-M4F in QEMU (mps2-an386): the Node drives robot 1 of the
//! paper's case 1 through UART0, which QEMU connects to a simulated Pioneer over TCP.
//! Phase transitions are printed through semihosting; the program exits 0 once the robot
//! has arrived and held its goal for a second, 1 if it has not arrived within 90 s.
#![no_std]
#![no_main]

use core::sync::atomic::{AtomicU32, Ordering};

use cortex_m::peripheral::syst::SystClkSource;
use cortex_m_rt::{entry, exception};
use cortex_m_semihosting::{debug, hprintln};
use firmware::node::{Node, NodeConfig, WorldPose};
use firmware::time::Instant;
use protocol::{Key, Phase, PointMm};

/// Milliseconds since boot, counted by SysTick.
static MILLIS: AtomicU32 = AtomicU32::new(0);

#[exception]
fn SysTick() {
    MILLIS.fetch_add(1, Ordering::Relaxed);
}

/// The CMSDK APB UART0 of the MPS2 boards (toolchain.md §5.1).
struct Uart;

impl Uart {
    const BASE: usize = 0x4000_4000;
    const DATA: *mut u32 = Self::BASE as *mut u32;
    const STATE: *mut u32 = (Self::BASE + 0x04) as *mut u32;
    const CTRL: *mut u32 = (Self::BASE + 0x08) as *mut u32;
    const BAUDDIV: *mut u32 = (Self::BASE + 0x10) as *mut u32;

    fn init() -> Self {
        // SAFETY: fixed MMIO registers of this board; nothing else touches UART0.
        unsafe {
            Self::BAUDDIV.write_volatile(16);
            Self::CTRL.write_volatile(0b11);
        }
        Uart
    }

    fn read(&mut self) -> Option<u8> {
        // SAFETY: as above.
        unsafe {
            if Self::STATE.read_volatile() & 0b10 != 0 {
                Some(Self::DATA.read_volatile() as u8)
            } else {
                None
            }
        }
    }

    fn write(&mut self, b: u8) {
        // SAFETY: as above.
        unsafe {
            while Self::STATE.read_volatile() & 0b01 != 0 {}
            Self::DATA.write_volatile(u32::from(b));
        }
    }
}

#[entry]
fn main() -> ! {
    let mut cp = cortex_m::Peripherals::take().unwrap();
    // 25 MHz system clock: a tick every millisecond.
    cp.SYST.set_clock_source(SystClkSource::Core);
    cp.SYST.set_reload(25_000 - 1);
    cp.SYST.clear_current();
    cp.SYST.enable_counter();
    cp.SYST.enable_interrupt();
    let mut uart = Uart::init();

    let mut cfg = NodeConfig::new(1, WorldPose::default(), Key([0x5A; 32]));
    cfg.goal = Some(PointMm {
        x_mm: 5000,
        y_mm: 0,
    });
    let mut node: Node<f32> = Node::new(cfg);
    hprintln!("board-qemu: robot 1, goal (5.000, 0.000)");

    let mut buf = [0u8; 256];
    let mut phase = None;
    let mut arrived_at: Option<u32> = None;
    loop {
        let ms = MILLIS.load(Ordering::Relaxed);
        let now = Instant::from_millis(u64::from(ms));
        let mut n = 0;
        while n < buf.len() {
            match uart.read() {
                Some(b) => {
                    buf[n] = b;
                    n += 1;
                }
                None => break,
            }
        }
        if n > 0 {
            node.handle_aria(now, &buf[..n]);
        }
        let m = node.poll_aria(now, &mut buf);
        for &b in &buf[..m] {
            uart.write(b);
        }
        if phase != Some(node.phase()) {
            phase = Some(node.phase());
            let p = node.pose().unwrap_or_default();
            hprintln!(
                "{} ms: phase {:?}, link {}, pose ({} mm, {} mm)",
                ms,
                node.phase(),
                node.link().state(),
                p.x_mm,
                p.y_mm
            );
        }
        if node.phase() == Phase::Arrived {
            let t = *arrived_at.get_or_insert(ms);
            if ms - t > 1000 {
                let p = node.pose().unwrap_or_default();
                hprintln!("{} ms: arrived at ({} mm, {} mm)", ms, p.x_mm, p.y_mm);
                debug::exit(debug::EXIT_SUCCESS);
            }
        } else {
            arrived_at = None;
        }
        if ms > 90_000 {
            hprintln!("{} ms: did not arrive", ms);
            debug::exit(debug::EXIT_FAILURE);
        }
    }
}

#[panic_handler]
fn panic(_: &core::panic::PanicInfo) -> ! {
    debug::exit(debug::EXIT_FAILURE);
    loop {
        cortex_m::asm::wfi();
    }
}
