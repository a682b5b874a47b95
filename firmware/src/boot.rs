//! A boot counter that survives power loss, for the radio's boot epoch.
//!
//! Peers refuse a frame whose (epoch, sequence) they have seen before, so a robot that
//! reboots must come back with a higher epoch than any it used, or every peer takes it
//! for a replay until they restart too. The count lives in a small region of NOR flash
//! (two or more 4 KiB sectors, erased to `0xFF`, programmed one 256-byte page at a time)
//! that the board reads at boot; this module, sans-IO like the rest, decides what to
//! erase and program, and the board does it (see `firmware/board-pico`).
//!
//! The log: each boot writes one record at the start of the next blank page, so a sector
//! is erased once every 16 boots (the flash's 100 000 erase cycles last 1.6 million
//! boots). A record is a magic word, the epoch and its bitwise complement. Programming
//! only clears bits and erasing only sets them, so a record cut short by power loss in
//! either (some bits not yet changed) never reads as valid: any changed bit breaks the
//! epoch/complement pair. The record is written, and read back, before the epoch is
//! used; so whatever the moment power fails, the next boot finds the highest epoch any
//! run used and goes one past it. A sector is erased only when the log moves into it,
//! never the one holding the highest record.
//!
//! The epoch is 16 bits: after 65 535 boots the log refuses ([`BootError::Exhausted`]);
//! a new fleet key starts every replay window afresh, and the region can then be erased.

/// The flash's program unit, bytes: one record per page.
pub const PAGE_LEN: usize = 256;
/// The flash's erase unit, bytes.
pub const SECTOR_LEN: usize = 4096;
/// Pages per sector.
pub const PAGES_PER_SECTOR: usize = SECTOR_LEN / PAGE_LEN;
/// The bytes of a record at the start of its page.
pub const RECORD_LEN: usize = 8;

const MAGIC: [u8; 4] = *b"PFBC";

/// Why the log cannot give an epoch.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum BootError {
    /// The region is not a whole number of sectors, at least two.
    BadRegion,
    /// The highest epoch is already `u16::MAX`: a new fleet key is needed.
    Exhausted,
    /// The record did not read back after programming (worn or protected flash): the
    /// epoch must not be used.
    Unconfirmed,
}

impl core::fmt::Display for BootError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(match self {
            BootError::BadRegion => "the boot log region is not two or more whole sectors",
            BootError::Exhausted => "the boot counter is at its limit: rekey the fleet",
            BootError::Unconfirmed => "the boot counter's record did not read back",
        })
    }
}

/// What this boot must do to its log before it uses [`Self::epoch`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Plan {
    /// This boot's epoch: one past the highest in the log (1 on a blank log).
    pub epoch: u16,
    /// A sector to erase first (its index in the region), when the log moves into it.
    pub erase: Option<usize>,
    /// The page (index in the region) to program with [`Self::page_bytes`].
    pub page: usize,
}

impl Plan {
    /// The byte offset of [`Self::page`] in the region.
    pub const fn page_offset(&self) -> usize {
        self.page * PAGE_LEN
    }

    /// The whole page to program: the record, then `0xFF` (which programming leaves as
    /// it is).
    pub fn page_bytes(&self) -> [u8; PAGE_LEN] {
        let mut page = [0xFF; PAGE_LEN];
        page[..RECORD_LEN].copy_from_slice(&record(self.epoch));
        page
    }

    /// Read back after erasing and programming: does the log now hold this boot's epoch?
    /// Only then may the epoch be used.
    pub fn confirmed(&self, region: &[u8]) -> bool {
        region
            .get(self.page_offset()..self.page_offset() + RECORD_LEN)
            .and_then(parse)
            == Some(self.epoch)
    }
}

fn record(epoch: u16) -> [u8; RECORD_LEN] {
    let e = epoch.to_le_bytes();
    let c = (!epoch).to_le_bytes();
    [
        MAGIC[0], MAGIC[1], MAGIC[2], MAGIC[3], e[0], e[1], c[0], c[1],
    ]
}

/// The epoch a record holds, if it is whole.
fn parse(bytes: &[u8]) -> Option<u16> {
    let [m0, m1, m2, m3, e0, e1, c0, c1] = *bytes.get(..RECORD_LEN)? else {
        return None;
    };
    let epoch = u16::from_le_bytes([e0, e1]);
    ([m0, m1, m2, m3] == MAGIC && u16::from_le_bytes([c0, c1]) == !epoch).then_some(epoch)
}

/// Plan this boot from the region as read from flash.
///
/// # Errors
///
/// [`BootError::BadRegion`] for a region that is not two or more whole sectors;
/// [`BootError::Exhausted`] when the highest epoch is `u16::MAX`.
pub fn plan(region: &[u8]) -> Result<Plan, BootError> {
    let sectors = region.len() / SECTOR_LEN;
    if sectors < 2 || !region.len().is_multiple_of(SECTOR_LEN) {
        return Err(BootError::BadRegion);
    }
    let pages = region.chunks_exact(PAGE_LEN);
    let highest = pages
        .enumerate()
        .filter_map(|(i, p)| parse(p).map(|e| (e, i)))
        .max_by_key(|&(e, _)| e);
    let Some((epoch, at)) = highest else {
        return Ok(Plan {
            epoch: 1,
            erase: Some(0),
            page: 0,
        });
    };
    let epoch = epoch.checked_add(1).ok_or(BootError::Exhausted)?;
    let sector = at / PAGES_PER_SECTOR;
    let sector_end = (sector + 1) * PAGES_PER_SECTOR;
    let blank = |i: usize| {
        region
            .get(i * PAGE_LEN..(i + 1) * PAGE_LEN)
            .is_some_and(|p| p.iter().all(|&b| b == 0xFF))
    };
    // The next blank page in the same sector (a page cut short by power loss is skipped),
    // else the next sector, erased.
    Ok(match (at + 1..sector_end).find(|&i| blank(i)) {
        Some(page) => Plan {
            epoch,
            erase: None,
            page,
        },
        None => {
            let next = (sector + 1) % sectors;
            Plan {
                epoch,
                erase: Some(next),
                page: next * PAGES_PER_SECTOR,
            }
        }
    })
}

#[cfg(test)]
mod test {
    use super::*;
    use std::vec;
    use std::vec::Vec;

    /// NOR flash: erase sets a sector's bits, programming clears bits. A cut stops an
    /// operation part way: only some of the bits it would change have changed.
    struct Nor {
        bytes: Vec<u8>,
        erases: Vec<u32>,
    }

    impl Nor {
        fn new(sectors: usize) -> Nor {
            Nor {
                // Not erased: what a new part might hold.
                bytes: vec![0x00; sectors * SECTOR_LEN],
                erases: vec![0; sectors],
            }
        }

        /// Run a plan; `cut` is a bit mask source for an interrupted step, or None.
        fn run(&mut self, p: &Plan, mut cut: Option<&mut dyn FnMut() -> u8>) -> bool {
            if let Some(s) = p.erase {
                self.erases[s] += 1;
                for b in &mut self.bytes[s * SECTOR_LEN..(s + 1) * SECTOR_LEN] {
                    match cut.as_mut() {
                        Some(f) => *b |= f(),
                        None => *b = 0xFF,
                    }
                }
                if cut.is_some() {
                    return false;
                }
            }
            let page = p.page_bytes();
            let dst = &mut self.bytes[p.page_offset()..p.page_offset() + PAGE_LEN];
            for (d, &s) in dst.iter_mut().zip(&page) {
                match cut.as_mut() {
                    // Of the bits this byte would clear, clear only some.
                    Some(f) => *d &= s | f(),
                    None => *d &= s,
                }
            }
            cut.is_none() && p.confirmed(&self.bytes)
        }
    }

    /// A small deterministic generator (xorshift).
    struct Rng(u64);
    impl Rng {
        fn next(&mut self) -> u64 {
            self.0 ^= self.0 << 13;
            self.0 ^= self.0 >> 7;
            self.0 ^= self.0 << 17;
            self.0
        }
    }

    #[test]
    fn a_blank_log_starts_at_one_and_each_boot_goes_one_past_the_last() {
        let mut nor = Nor::new(2);
        for want in 1..=40u16 {
            let p = plan(&nor.bytes).unwrap();
            assert_eq!(p.epoch, want);
            assert!(nor.run(&p, None));
        }
        // 40 boots: sector 0 erased at boots 1 and 33, sector 1 at boot 17.
        assert_eq!(nor.erases, [2, 1]);
    }

    /// Power cut at any point of any boot's erase or program, hundreds of times: every
    /// boot that confirmed its record got an epoch above every earlier one.
    #[test]
    fn power_cuts_never_bring_an_epoch_back() {
        for sectors in [2, 3] {
            let mut rng = Rng(0x9E37_79B9_7F4A_7C15 + sectors as u64);
            let mut nor = Nor::new(sectors);
            let mut used = 0u16;
            let mut confirmed = 0;
            for _ in 0..2000 {
                let p = plan(&nor.bytes).unwrap();
                assert!(p.epoch > used, "epoch {} after {used}", p.epoch);
                let cut = rng.next().is_multiple_of(4);
                let ok = if cut {
                    let mut bits = || (rng.next() & 0xFF) as u8;
                    nor.run(&p, Some(&mut bits))
                } else {
                    nor.run(&p, None)
                };
                if ok {
                    used = p.epoch;
                    confirmed += 1;
                }
            }
            assert!(confirmed > 1400, "{confirmed}");
            // Wear is spread: no sector erased much more than its share.
            let most = *nor.erases.iter().max().unwrap();
            assert!(most < 2000 / 16 / sectors as u32 * 2, "{:?}", nor.erases);
        }
    }

    #[test]
    fn a_record_with_any_bit_changed_is_not_read() {
        let good = record(0x1234);
        assert_eq!(parse(&good), Some(0x1234));
        for byte in 0..RECORD_LEN {
            for bit in 0..8 {
                let mut r = good;
                r[byte] ^= 1 << bit;
                assert_eq!(parse(&r), None, "byte {byte} bit {bit}");
            }
        }
    }

    #[test]
    fn bad_regions_and_the_last_epoch_are_refused() {
        assert_eq!(plan(&[0xFF; SECTOR_LEN]), Err(BootError::BadRegion));
        assert_eq!(plan(&[0xFF; SECTOR_LEN * 2 + 1]), Err(BootError::BadRegion));
        let mut region = vec![0xFF; SECTOR_LEN * 2];
        region[..RECORD_LEN].copy_from_slice(&record(u16::MAX));
        assert_eq!(plan(&region), Err(BootError::Exhausted));
    }
}
