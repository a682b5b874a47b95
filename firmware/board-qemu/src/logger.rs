//! The defmt global logger of the QEMU board: defmt frames to the host's stdout over
//! semihosting (`defmt-print` decodes them). Written here rather than taken from
//! `defmt-semihosting` because that crate panics on a re-entrant log and its writer keeps
//! a panic path; this one has none: a log that starts while another is being written (an
//! interrupt logging over main) is dropped, and a failed host write is ignored.

use core::cell::UnsafeCell;
use core::sync::atomic::{AtomicU8, Ordering};

use cortex_m_semihosting::hio::{self, HostStream};

#[defmt::global_logger]
struct Logger;

/// Owned by whoever holds the critical section that `acquire` entered.
struct State {
    encoder: UnsafeCell<defmt::Encoder>,
    restore: UnsafeCell<critical_section::RestoreState>,
    out: UnsafeCell<Option<HostStream>>,
}

// SAFETY: every access happens inside the critical section taken in `acquire` and left in
// `release`, on a single core.
unsafe impl Sync for State {}

static STATE: State = State {
    encoder: UnsafeCell::new(defmt::Encoder::new()),
    restore: UnsafeCell::new(critical_section::RestoreState::invalid()),
    out: UnsafeCell::new(None),
};

/// Logs in progress: 1 while a frame is written, more while a nested one is dropped.
static DEPTH: AtomicU8 = AtomicU8::new(0);

fn write_out(bytes: &[u8]) {
    // SAFETY: called only from the encoder, inside the critical section.
    let out = unsafe { &mut *STATE.out.get() };
    if out.is_none() {
        *out = hio::hstdout().ok();
    }
    if let Some(s) = out.as_mut() {
        let _ = s.write_all(bytes);
    }
}

// SAFETY: `acquire`/`release` bracket every frame with a critical section, so the encoder
// and the host stream have one user at a time.
unsafe impl defmt::Logger for Logger {
    fn acquire() {
        // SAFETY: paired with the `release` that defmt calls after the frame.
        let restore = unsafe { critical_section::acquire() };
        // Plain load and store: no atomic read-modify-write on a Cortex-M0, and none is
        // needed inside the critical section.
        let depth = DEPTH.load(Ordering::Relaxed);
        DEPTH.store(depth.saturating_add(1), Ordering::Relaxed);
        if depth > 0 {
            // Nested: a frame is open; this one is dropped. Restored in `release`.
            return;
        }
        // SAFETY: inside the critical section, first in.
        unsafe {
            STATE.restore.get().write(restore);
            (*STATE.encoder.get()).start_frame(write_out);
        }
    }

    unsafe fn flush() {}

    unsafe fn release() {
        let depth = DEPTH.load(Ordering::Relaxed);
        DEPTH.store(depth.saturating_sub(1), Ordering::Relaxed);
        if depth > 1 {
            return;
        }
        // SAFETY: still inside the critical section of the outermost `acquire`.
        unsafe {
            (*STATE.encoder.get()).end_frame(write_out);
            critical_section::release(STATE.restore.get().read());
        }
    }

    unsafe fn write(bytes: &[u8]) {
        if DEPTH.load(Ordering::Relaxed) != 1 {
            return;
        }
        // SAFETY: inside the critical section, outermost frame.
        unsafe { (*STATE.encoder.get()).write(bytes, write_out) }
    }
}
