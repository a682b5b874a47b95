//! A stream receiver: bytes in any chunking → checked, checksum-verified frames.
//!
//! The buffer is a fixed array of [`RX_BUF_LEN`] bytes, enough for the longest packet the
//! one-byte COUNT allows. The receiver never drops a byte it has not looked at:
//! [`Receiver::feed`] takes only what fits and says how much it took.
//!
//! Resynchronisation (aria-protocol.md §2, improving on ARIA's receiver): the receiver looks for
//! `FA FB` anywhere, so a lone `FA` or an `FA` before the real header costs nothing. When
//! a candidate frame fails (COUNT below 3, or a bad checksum), only its first byte is
//! dropped and the scan restarts at the byte after the false header, so a valid packet
//! hidden inside the false frame's claimed length is still found. While a candidate is
//! incomplete, a complete, checksum-valid frame that starts later in the buffer wins: a
//! false header with a large COUNT cannot hold back the packets behind it until COUNT
//! bytes have arrived. (The one thing that can be lost to this is a genuine packet that
//! embeds a whole checksum-valid packet in its data while its own tail is still in
//! flight; on an ARCOS link that needs `FA FB` plus a matching checksum inside a SIP.)

use super::{Frame, HEADER_LEN, MAX_PACKET_LEN, MIN_COUNT, SYNC, checksum};

/// The receive buffer size: the longest possible packet.
pub const RX_BUF_LEN: usize = MAX_PACKET_LEN;

/// Counters of what the receiver saw.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct ReceiverStats {
    /// Frames delivered with a valid checksum.
    pub frames: u32,
    /// Candidate frames rejected: bad checksum, COUNT below 3, or abandoned for a later
    /// valid frame.
    pub bad_frames: u32,
    /// Of those, the ones rejected for a bad checksum.
    pub bad_checksums: u32,
    /// Bytes skipped while looking for a header (noise, and the first byte of every
    /// rejected candidate).
    pub skipped_bytes: u32,
}

/// The stream receiver. See the module documentation.
#[derive(Debug, Clone)]
pub struct Receiver {
    buf: [u8; RX_BUF_LEN],
    len: usize,
    /// Length of the frame handed out by the last `poll`, dropped at the next call.
    delivered: usize,
    stats: ReceiverStats,
}

impl Default for Receiver {
    fn default() -> Self {
        Self::new()
    }
}

enum Candidate {
    /// Not enough bytes yet to judge the candidate at this offset.
    Incomplete,
    /// A complete frame with a valid checksum, of this length.
    Valid(usize),
    /// Not a frame: bad COUNT.
    BadCount,
    /// Not a frame: bad checksum.
    BadChecksum,
}

impl Receiver {
    /// Make an empty receiver.
    pub const fn new() -> Self {
        Receiver {
            buf: [0; RX_BUF_LEN],
            len: 0,
            delivered: 0,
            stats: ReceiverStats {
                frames: 0,
                bad_frames: 0,
                bad_checksums: 0,
                skipped_bytes: 0,
            },
        }
    }

    /// Return the counters.
    pub const fn stats(&self) -> ReceiverStats {
        self.stats
    }

    /// Return the number of buffered bytes not yet delivered.
    pub const fn buffered(&self) -> usize {
        self.len - self.delivered
    }

    /// Forget everything buffered (for a new connection). The counters stay.
    pub fn clear(&mut self) {
        self.len = 0;
        self.delivered = 0;
    }

    /// Take as many bytes of `input` as fit; return how many were taken. Call
    /// [`Self::poll`] until it returns `None` before feeding again, or the buffer fills
    /// and `feed` takes nothing.
    pub fn feed(&mut self, input: &[u8]) -> usize {
        self.release();
        let free = self.buf.get_mut(self.len..).unwrap_or_default();
        let n = input.len().min(free.len());
        for (d, s) in free.iter_mut().zip(input) {
            *d = *s;
        }
        self.len += n;
        n
    }

    /// Return the next complete, checksum-verified frame, if the buffer holds one.
    // Inline on 64-bit hosts (the simulator runs a thousand robots), a call on the
    // Cortex-M parts (flash).
    #[cfg_attr(target_pointer_width = "64", inline)]
    pub fn poll(&mut self) -> Option<Frame<&[u8]>> {
        self.release();
        loop {
            let Some(start) = find_sync(self.filled()) else {
                // Keep a trailing 0xFA: it may be the first half of a header.
                let keep = usize::from(self.filled().last() == Some(&SYNC[0]));
                self.skip(self.len.saturating_sub(keep));
                return None;
            };
            self.skip(start);
            match judge(self.filled()) {
                Candidate::Valid(n) => {
                    self.stats.frames = self.stats.frames.wrapping_add(1);
                    self.delivered = n;
                    return self.buf.get(..n).map(Frame::new_unchecked);
                }
                Candidate::BadCount => self.reject(false),
                Candidate::BadChecksum => self.reject(true),
                Candidate::Incomplete => {
                    // Does a complete valid frame start after the false header?
                    let filled = self.filled();
                    let later = (1..filled.len()).find(|&i| {
                        filled.get(i..).is_some_and(|rest| {
                            rest.starts_with(&SYNC) && matches!(judge(rest), Candidate::Valid(_))
                        })
                    });
                    match later {
                        Some(i) => {
                            self.stats.bad_frames = self.stats.bad_frames.wrapping_add(1);
                            self.skip(i);
                        }
                        None => return None,
                    }
                }
            }
        }
    }

    /// The bytes held.
    fn filled(&self) -> &[u8] {
        self.buf.get(..self.len).unwrap_or_default()
    }

    /// Drop the frame delivered by the last `poll`.
    fn release(&mut self) {
        if self.delivered > 0 {
            let n = self.delivered;
            self.delivered = 0;
            self.drop_front(n);
        }
    }

    /// Move the bytes after the first `n` to the front.
    fn drop_front(&mut self, n: usize) {
        let n = n.min(self.len);
        if self.len <= self.buf.len() {
            self.buf.copy_within(n..self.len, 0);
        }
        self.len -= n;
    }

    /// Drop a rejected candidate's first byte and rescan from the next one.
    fn reject(&mut self, checksum: bool) {
        self.stats.bad_frames = self.stats.bad_frames.wrapping_add(1);
        if checksum {
            self.stats.bad_checksums = self.stats.bad_checksums.wrapping_add(1);
        }
        self.skip(1);
    }

    /// Drop `n` bytes from the front.
    fn skip(&mut self, n: usize) {
        if n > 0 {
            self.drop_front(n);
            self.stats.skipped_bytes = self.stats.skipped_bytes.wrapping_add(n as u32);
        }
    }
}

fn find_sync(b: &[u8]) -> Option<usize> {
    b.windows(2).position(|w| w == SYNC)
}

/// Judge the candidate frame at the start of `b` (which starts with `FA FB`).
fn judge(b: &[u8]) -> Candidate {
    let Some(&count) = b.get(2) else {
        return Candidate::Incomplete;
    };
    if count < MIN_COUNT {
        return Candidate::BadCount;
    }
    let total = usize::from(count) + HEADER_LEN;
    let Some(frame) = b.get(..total) else {
        return Candidate::Incomplete;
    };
    let carried = u16::from_be_bytes([frame[total - 2], frame[total - 1]]);
    if cfg!(fuzzing) || checksum(&frame[HEADER_LEN..total - 2]) == carried {
        Candidate::Valid(total)
    } else {
        Candidate::BadChecksum
    }
}

#[cfg(test)]
mod test {
    use super::*;
    use std::vec::Vec;

    const VEL_300: [u8; 9] = [0xFA, 0xFB, 0x06, 0x0B, 0x3B, 0x2C, 0x01, 0x37, 0x3C];
    const PULSE: [u8; 6] = [0xFA, 0xFB, 0x03, 0x00, 0x00, 0x00];

    fn collect(rx: &mut Receiver, mut input: &[u8]) -> Vec<Vec<u8>> {
        let mut out = Vec::new();
        loop {
            let n = rx.feed(input);
            input = &input[n..];
            while let Some(f) = rx.poll() {
                out.push(f.as_bytes().to_vec());
            }
            if input.is_empty() {
                return out;
            }
        }
    }

    #[test]
    fn whole_and_bytewise() {
        let mut stream = Vec::new();
        stream.extend_from_slice(&VEL_300);
        stream.extend_from_slice(&PULSE);
        let mut rx = Receiver::new();
        assert_eq!(
            collect(&mut rx, &stream),
            [VEL_300.to_vec(), PULSE.to_vec()]
        );
        let mut rx = Receiver::new();
        let mut got = Vec::new();
        for b in &stream {
            got.extend(collect(&mut rx, core::slice::from_ref(b)));
        }
        assert_eq!(got, [VEL_300.to_vec(), PULSE.to_vec()]);
        assert_eq!(rx.stats().frames, 2);
        assert_eq!(rx.stats().bad_frames, 0);
    }

    #[test]
    fn noise_and_lone_fa() {
        let mut stream = vec![0x00, 0xFA, 0xFA, 0x13, 0xFA];
        stream.extend_from_slice(&VEL_300);
        stream.push(0xFA);
        let mut rx = Receiver::new();
        assert_eq!(collect(&mut rx, &stream), [VEL_300.to_vec()]);
        assert_eq!(rx.buffered(), 1); // the trailing FA is kept
        assert_eq!(collect(&mut rx, &PULSE[1..]), [PULSE.to_vec()]);
    }

    #[test]
    fn false_header_with_long_count_does_not_hold_back() {
        // FA FB C8 claims 200 more bytes; the real packets follow right away.
        let mut stream = vec![0xFA, 0xFB, 0xC8];
        stream.extend_from_slice(&VEL_300);
        stream.extend_from_slice(&PULSE);
        let mut rx = Receiver::new();
        assert_eq!(
            collect(&mut rx, &stream),
            [VEL_300.to_vec(), PULSE.to_vec()]
        );
        assert_eq!(rx.stats().bad_frames, 1);
    }

    #[test]
    fn bad_checksum_rescans_inside() {
        // A corrupted frame whose claimed length swallows a real frame.
        let mut stream = vec![0xFA, 0xFB, 0x0C, 0x0B, 0x3B];
        stream.extend_from_slice(&VEL_300);
        stream.extend_from_slice(&[0x00; 2]);
        stream.extend_from_slice(&PULSE);
        let mut rx = Receiver::new();
        assert_eq!(
            collect(&mut rx, &stream),
            [VEL_300.to_vec(), PULSE.to_vec()]
        );
        assert!(rx.stats().bad_frames >= 1);
    }

    #[test]
    fn bad_count() {
        let mut stream = vec![0xFA, 0xFB, 0x02];
        stream.extend_from_slice(&PULSE);
        let mut rx = Receiver::new();
        assert_eq!(collect(&mut rx, &stream), [PULSE.to_vec()]);
        assert_eq!(rx.stats().bad_frames, 1);
    }

    #[test]
    fn max_count_frame_fits() {
        let mut buf = vec![0xFA, 0xFB, 0xFF, 0x90];
        buf.extend(core::iter::repeat_n(0x11u8, 252));
        let chk = checksum(&buf[3..]);
        buf.extend_from_slice(&chk.to_be_bytes());
        assert_eq!(buf.len(), MAX_PACKET_LEN);
        let mut rx = Receiver::new();
        assert_eq!(collect(&mut rx, &buf), [buf.clone()]);
    }

    #[test]
    fn feed_never_overfills() {
        let mut rx = Receiver::new();
        let junk = [0x55u8; 1000];
        assert_eq!(rx.feed(&junk), RX_BUF_LEN);
        assert_eq!(rx.feed(&junk), 0);
        assert!(rx.poll().is_none());
        assert_eq!(rx.buffered(), 0);
        assert_eq!(rx.feed(&junk), RX_BUF_LEN);
    }
}
