//! The firmware on a Raspberry Pi Pico. Wiring (see docs/boards.md):
//!
//! * UART0, GP0 (TX) and GP1 (RX), 9600 8N1: the Pioneer's HOST serial port, through an
//!   RS-232 level shifter (a MAX3232 board: the Pioneer's port is RS-232, the Pico 3.3 V).
//! * UART1, GP4 (TX) and GP5 (RX), 57600 8N1: a transparent serial radio (3.3 V TTL);
//!   protocol frames travel COBS-encoded with a 0x00 delimiter.
//! * The on-board LED (GP25) shows the phase: on while driving, blinking on a fault.
//!
//! The robot's id and start pose are constants below; its mission (formation, graph,
//! gains) comes by radio from the operator station, or set `GOAL` for a fixed goal. The
//! fleet key comes from the file `PIONEER_FLEET_KEY_FILE` names at build time (build.rs);
//! the radio's boot epoch from a boot counter in flash (bootlog.rs), so peers that kept
//! running accept the robot after a reboot. If the counter cannot be written the LED
//! flashes fast and the robot does not start.
#![no_std]
#![no_main]

mod bootlog;

use embedded_hal::digital::OutputPin;
use firmware::{Fx, Instant, Node, NodeConfig, WorldPose};
use fugit::RateExtU32;
use protocol::{
    Key, MAX_FRAME_LEN, MAX_STREAM_FRAME_LEN, Phase, PointMm, StreamDecoder, encode_stream,
};
use rp_pico::entry;
use rp_pico::hal::{
    Clock, Sio, Timer, Watchdog,
    clocks::init_clocks_and_plls,
    gpio::{FunctionUart, Pins},
    pac,
    uart::{DataBits, StopBits, UartConfig, UartPeripheral},
};

/// This robot's id (1..=255) on the radio.
const ROBOT_ID: u8 = 1;
/// Where the robot stands, world frame, when it powers up.
const START: WorldPose = WorldPose {
    x_mm: 0,
    y_mm: 0,
    th_mrad: 0,
};
/// A fixed goal, or `None` to wait for the operator's mission.
const GOAL: Option<PointMm> = None;
include!(concat!(env!("OUT_DIR"), "/fleet_key.rs"));

#[entry]
fn main() -> ! {
    let mut pac = pac::Peripherals::take().unwrap();
    let mut watchdog = Watchdog::new(pac.WATCHDOG);
    let clocks = init_clocks_and_plls(
        rp_pico::XOSC_CRYSTAL_FREQ,
        pac.XOSC,
        pac.CLOCKS,
        pac.PLL_SYS,
        pac.PLL_USB,
        &mut pac.RESETS,
        &mut watchdog,
    )
    .ok()
    .unwrap();
    let sio = Sio::new(pac.SIO);
    let pins = Pins::new(
        pac.IO_BANK0,
        pac.PADS_BANK0,
        sio.gpio_bank0,
        &mut pac.RESETS,
    );
    let timer = Timer::new(pac.TIMER, &mut pac.RESETS, &clocks);
    let mut led = pins.gpio25.into_push_pull_output();
    // Before anything else runs: the flash routines need the chip to themselves.
    let Ok(epoch) = bootlog::next_epoch() else {
        // Without a fresh epoch the peers would refuse (or worse, accept replays of) our
        // frames: do not start; flash the LED at 5 Hz.
        loop {
            let on = (timer.get_counter().ticks() / 100_000) % 2 == 0;
            let _ = if on { led.set_high() } else { led.set_low() };
        }
    };

    let pioneer_pins = (
        pins.gpio0.into_function::<FunctionUart>(),
        pins.gpio1.into_function::<FunctionUart>(),
    );
    let pioneer = UartPeripheral::new(pac.UART0, pioneer_pins, &mut pac.RESETS)
        .enable(
            UartConfig::new(9600.Hz(), DataBits::Eight, None, StopBits::One),
            clocks.peripheral_clock.freq(),
        )
        .unwrap();
    let radio_pins = (
        pins.gpio4.into_function::<FunctionUart>(),
        pins.gpio5.into_function::<FunctionUart>(),
    );
    let radio = UartPeripheral::new(pac.UART1, radio_pins, &mut pac.RESETS)
        .enable(
            UartConfig::new(57_600.Hz(), DataBits::Eight, None, StopBits::One),
            clocks.peripheral_clock.freq(),
        )
        .unwrap();

    let mut cfg = NodeConfig::new(ROBOT_ID, START, Key(FLEET_KEY));
    cfg.goal = GOAL;
    cfg.epoch = epoch;
    // Stay at 9600 baud: this build does not switch the UART after CONFIG.
    cfg.link.baud = None;
    let mut node: Node<Fx> = Node::new(cfg);
    let mut decoder = StreamDecoder::new();
    let mut buf = [0u8; 256];
    let mut frame = [0u8; MAX_FRAME_LEN];
    let mut stream = [0u8; MAX_STREAM_FRAME_LEN];
    loop {
        let now = Instant::from_millis(timer.get_counter().ticks() / 1000);
        // Pioneer → firmware.
        if let Ok(n) = pioneer.read_raw(&mut buf)
            && n > 0
        {
            node.handle_aria(now, &buf[..n]);
        }
        // Radio → firmware: COBS frames, any chunking.
        if let Ok(n) = radio.read_raw(&mut buf) {
            // (A bad frame costs only itself; the Node counts what it refuses.)
            decoder.feed_each(&buf[..n], |f| {
                if let Ok(frame) = f {
                    node.handle_radio(now, frame);
                }
            });
        }
        // Firmware → Pioneer, firmware → radio.
        let n = node.poll_aria(now, &mut buf);
        pioneer.write_full_blocking(&buf[..n]);
        // `frame` is full-size, so sealing cannot fail (the Node counts it if it did).
        while let Ok(Some(n)) = node.poll_radio(now, &mut frame) {
            if let Ok(m) = encode_stream(&frame[..n], &mut stream) {
                radio.write_full_blocking(&stream[..m]);
            }
        }
        // The LED: steady while driving or arrived, blinking on a fault, off otherwise.
        let on = match node.phase() {
            Phase::Driving | Phase::Avoiding | Phase::Arrived => true,
            Phase::Fault => now.as_millis() % 500 < 250,
            _ => false,
        };
        let _ = if on { led.set_high() } else { led.set_low() };
    }
}

#[panic_handler]
fn panic(_: &core::panic::PanicInfo) -> ! {
    loop {
        cortex_m::asm::wfi();
    }
}
