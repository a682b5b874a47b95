//! The boot counter's log ([`firmware::boot`]) in the Pico's flash: the last 8 KiB of the
//! 2 MiB part, which `memory.x` keeps out of the program. Read through the XIP window,
//! erased and programmed with the boot ROM's routines (`rp2040-flash` runs them from RAM).
//! This module holds the board's only `unsafe`: the HAL has no safe
//! flash API.

use firmware::boot::{self, BootError, Plan, SECTOR_LEN};

const FLASH_LEN: usize = 2 * 1024 * 1024;
const LOG_LEN: usize = 2 * SECTOR_LEN;
/// Offset of the log from the start of flash (sector-aligned).
const LOG_OFFSET: usize = FLASH_LEN - LOG_LEN;
/// Where the XIP window maps flash offset 0.
const XIP_BASE: usize = 0x1000_0000;

/// This boot's epoch: plan from the log, write the record, read it back (three tries,
/// each on a fresh page).
///
/// # Errors
///
/// What [`boot::plan`] refuses, or [`BootError::Unconfirmed`] when no write read back.
pub fn next_epoch() -> Result<u16, BootError> {
    let mut log = [0u8; LOG_LEN];
    for _ in 0..3 {
        read(&mut log);
        let plan = boot::plan(&log)?;
        write(&plan);
        read(&mut log);
        if plan.confirmed(&log) {
            return Ok(plan.epoch);
        }
    }
    Err(BootError::Unconfirmed)
}

/// Copy the log out of flash.
fn read(out: &mut [u8; LOG_LEN]) {
    let base = (XIP_BASE + LOG_OFFSET) as *const u8;
    for (i, b) in out.iter_mut().enumerate() {
        // SAFETY: the XIP window maps all 2 MiB of flash, readable at any time outside a
        // flash operation (none runs here); `i < LOG_LEN` keeps the read inside the log.
        // Volatile: the bytes change under the program when `write` runs.
        *b = unsafe { core::ptr::read_volatile(base.add(i)) };
    }
}

/// Erase and program what the plan says, never outside the log.
fn write(plan: &Plan) {
    let page = plan.page_bytes();
    let page_at = plan.page_offset();
    let erase_at = plan.erase.map(|s| s * SECTOR_LEN);
    if page_at >= LOG_LEN || erase_at.is_some_and(|at| at >= LOG_LEN) {
        // (A plan for a region of this size never says so; the read-back then fails.)
        return;
    }
    cortex_m::interrupt::free(|_| {
        // SAFETY: nothing reads flash while the ROM routines run: interrupts are off, core
        // 1 was never started and no DMA channel is set up at boot. The ranges are inside
        // the log (sector-aligned erase, page-aligned program of one page), which holds no
        // code, and `page` is in RAM. `true`: restore XIP with the second-stage bootloader.
        unsafe {
            if let Some(at) = erase_at {
                rp2040_flash::flash::flash_range_erase(
                    (LOG_OFFSET + at) as u32,
                    SECTOR_LEN as u32,
                    true,
                );
            }
            rp2040_flash::flash::flash_range_program((LOG_OFFSET + page_at) as u32, &page, true);
        }
    });
}
