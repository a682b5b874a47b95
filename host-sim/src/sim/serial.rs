//! The serial line's faults: bytes corrupted or dropped in either direction.

use super::*;

impl Sim {
    /// Pass serial bytes through the noise model.
    pub(super) fn serial<'a>(&mut self, bytes: &'a [u8]) -> std::borrow::Cow<'a, [u8]> {
        let (pc, pd) = (
            self.scenario.noise.serial_corrupt,
            self.scenario.noise.serial_drop,
        );
        if pc == 0.0 && pd == 0.0 {
            return std::borrow::Cow::Borrowed(bytes);
        }
        let mut out = Vec::with_capacity(bytes.len());
        for &b in bytes {
            if self.rng.gen_bool(pd) {
                self.serial_faults += 1;
                continue;
            }
            if self.rng.gen_bool(pc) {
                self.serial_faults += 1;
                out.push(b ^ (1 << self.rng.gen_range(0..8)));
            } else {
                out.push(b);
            }
        }
        std::borrow::Cow::Owned(out)
    }
}
