//! The packet frame: `FA FB | COUNT | ID | DATA (COUNT-3) | CHK_HI | CHK_LO` (aria-protocol.md §2),
//! plus a writer and a reader for the little-endian data.

use super::{Error, Result, checksum};

/// The two header bytes.
pub const SYNC: [u8; 2] = [0xFA, 0xFB];
/// Header plus COUNT.
pub const HEADER_LEN: usize = 3;
/// The smallest valid COUNT: ID plus the two checksum bytes.
pub const MIN_COUNT: u8 = 3;
/// The largest COUNT the one-byte field can carry. The receiver accepts it, as ARIA does.
pub const MAX_COUNT: u8 = 255;
/// The longest packet on the wire: `MAX_COUNT + 3` bytes.
pub const MAX_PACKET_LEN: usize = MAX_COUNT as usize + HEADER_LEN;
/// The longest packet this crate emits, in either direction (aria-protocol.md §2 recommendation).
pub const MAX_EMIT_LEN: usize = 200;

mod field {
    use core::ops::Range;
    pub const SYNC: Range<usize> = 0..2;
    pub const COUNT: usize = 2;
    pub const ID: usize = 3;
    pub const DATA: usize = 4;
}

/// A read/write view of one ARIA packet.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Frame<T: AsRef<[u8]>> {
    buffer: T,
}

impl<T: AsRef<[u8]>> Frame<T> {
    /// Wrap a buffer without checking it. Accessors may panic until [`Self::check_len`]
    /// has succeeded.
    pub const fn new_unchecked(buffer: T) -> Self {
        Frame { buffer }
    }

    /// Wrap a buffer and check its header and lengths; afterwards no accessor panics.
    pub fn new_checked(buffer: T) -> Result<Self> {
        let frame = Self::new_unchecked(buffer);
        frame.check_len()?;
        Ok(frame)
    }

    /// Check that the buffer starts with `FA FB`, that COUNT is at least 3 and that the
    /// buffer holds the whole packet. Bytes after the packet are allowed and ignored.
    pub fn check_len(&self) -> Result<()> {
        let b = self.buffer.as_ref();
        if b.len() < HEADER_LEN {
            return Err(Error::Truncated);
        }
        if b[field::SYNC] != SYNC {
            return Err(Error::BadSync);
        }
        if b[field::COUNT] < MIN_COUNT {
            return Err(Error::BadCount);
        }
        if b.len() < self.total_len() {
            return Err(Error::Truncated);
        }
        Ok(())
    }

    /// Return the COUNT byte: the number of bytes after it.
    pub fn count(&self) -> u8 {
        self.buffer.as_ref()[field::COUNT]
    }

    /// Return the total packet length, `COUNT + 3`.
    pub fn total_len(&self) -> usize {
        usize::from(self.count()) + HEADER_LEN
    }

    /// Return the ID byte (command number or packet type).
    pub fn id(&self) -> u8 {
        self.buffer.as_ref()[field::ID]
    }

    /// Return the data between ID and checksum.
    pub fn data(&self) -> &[u8] {
        let end = self.total_len() - 2;
        &self.buffer.as_ref()[field::DATA..end]
    }

    /// Return the checksum carried by the packet.
    pub fn checksum(&self) -> u16 {
        let end = self.total_len();
        let b = self.buffer.as_ref();
        u16::from_be_bytes([b[end - 2], b[end - 1]])
    }

    /// Return true if the carried checksum matches ID and data.
    pub fn verify_checksum(&self) -> bool {
        if cfg!(fuzzing) {
            return true;
        }
        let end = self.total_len() - 2;
        checksum(&self.buffer.as_ref()[field::ID..end]) == self.checksum()
    }

    /// Return the packet's bytes (without anything that follows it in the buffer).
    pub fn as_bytes(&self) -> &[u8] {
        let b = self.buffer.as_ref();
        // A checked frame holds its whole length; an unchecked one gets what it has.
        b.get(..self.total_len()).unwrap_or(b)
    }

    /// Return the wrapped buffer.
    pub fn into_inner(self) -> T {
        self.buffer
    }
}

/// Builds one packet in a caller's buffer: header, ID, little-endian data, then
/// [`Self::finish`] writes COUNT and the checksum.
#[derive(Debug)]
pub struct PacketWriter<'a> {
    buf: &'a mut [u8],
    len: usize,
    overflow: bool,
}

impl<'a> PacketWriter<'a> {
    /// Start a packet with the given ID.
    pub fn new(buf: &'a mut [u8], id: u8) -> Self {
        let mut w = PacketWriter {
            buf,
            len: 0,
            overflow: false,
        };
        w.put_array(SYNC);
        w.put_u8(0); // COUNT, filled by finish()
        w.put_u8(id);
        w
    }

    /// Append one byte.
    pub fn put_u8(&mut self, v: u8) {
        self.put_array([v]);
    }

    /// Append a signed byte.
    pub fn put_i8(&mut self, v: i8) {
        self.put_array(v.to_le_bytes());
    }

    /// Append a little-endian u16.
    pub fn put_u16(&mut self, v: u16) {
        self.put_array(v.to_le_bytes());
    }

    /// Append a little-endian i16.
    pub fn put_i16(&mut self, v: i16) {
        self.put_array(v.to_le_bytes());
    }

    /// Append a little-endian u32.
    pub fn put_u32(&mut self, v: u32) {
        self.put_array(v.to_le_bytes());
    }

    /// Append a fixed number of bytes: [`Self::put_slice`] as a store or two, without a
    /// copy loop. Out of line on the Cortex-M parts, where a call is smaller than the
    /// stores inlined at every field.
    #[cfg_attr(target_os = "none", inline(never))]
    pub fn put_array<const N: usize>(&mut self, s: [u8; N]) {
        match self
            .buf
            .get_mut(self.len..)
            .and_then(<[u8]>::first_chunk_mut::<N>)
        {
            Some(dst) if !self.overflow => *dst = s,
            _ => self.overflow = true,
        }
        self.len = self.len.saturating_add(N);
    }

    /// Append raw bytes. Once the buffer is full, nothing more is written and
    /// [`Self::finish`] reports [`Error::Exhausted`].
    pub fn put_slice(&mut self, s: &[u8]) {
        let end = self.len.saturating_add(s.len());
        match self.buf.get_mut(self.len..end) {
            Some(dst) if !self.overflow => {
                for (d, b) in dst.iter_mut().zip(s) {
                    *d = *b;
                }
            }
            _ => self.overflow = true,
        }
        self.len = end;
    }

    /// Append a NUL-terminated string.
    pub fn put_cstr(&mut self, s: &str) {
        self.put_slice(s.as_bytes());
        self.put_u8(0);
    }

    /// Write COUNT and the checksum; return the packet length.
    pub fn finish(mut self) -> Result<usize> {
        let total = self.len.saturating_add(2);
        if total > MAX_EMIT_LEN {
            return Err(Error::TooLong);
        }
        if self.overflow || total > self.buf.len() {
            return Err(Error::Exhausted);
        }
        let chk = checksum(self.buf.get(field::ID..self.len).ok_or(Error::Exhausted)?);
        self.put_array(chk.to_be_bytes());
        // total <= MAX_EMIT_LEN < 256, so COUNT fits one byte.
        *self.buf.get_mut(field::COUNT).ok_or(Error::Exhausted)? = (total - HEADER_LEN) as u8;
        Ok(total)
    }
}

/// A cursor over packet data with checked little-endian reads.
#[derive(Debug, Clone)]
pub struct Reader<'a> {
    data: &'a [u8],
}

impl<'a> Reader<'a> {
    /// Read from `data`.
    pub const fn new(data: &'a [u8]) -> Self {
        Reader { data }
    }

    /// Return the bytes not read yet.
    pub const fn remaining(&self) -> usize {
        self.data.len()
    }

    /// Return the unread bytes.
    pub const fn rest(&self) -> &'a [u8] {
        self.data
    }

    /// Read `n` bytes.
    pub fn take(&mut self, n: usize) -> Result<&'a [u8]> {
        if n > self.data.len() {
            return Err(Error::Truncated);
        }
        let (head, tail) = self.data.split_at(n);
        self.data = tail;
        Ok(head)
    }

    /// Read one byte.
    pub fn u8(&mut self) -> Result<u8> {
        Ok(self.take(1)?[0])
    }

    /// Read a signed byte.
    pub fn i8(&mut self) -> Result<i8> {
        Ok(self.u8()? as i8)
    }

    /// Read a little-endian u16.
    pub fn u16(&mut self) -> Result<u16> {
        let b = self.take(2)?;
        Ok(u16::from_le_bytes([b[0], b[1]]))
    }

    /// Read a little-endian i16.
    pub fn i16(&mut self) -> Result<i16> {
        Ok(self.u16()? as i16)
    }

    /// Read a little-endian u32.
    pub fn u32(&mut self) -> Result<u32> {
        let b = self.take(4)?;
        Ok(u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
    }

    /// Read a NUL-terminated UTF-8 string (the NUL is consumed, not returned).
    pub fn cstr(&mut self) -> Result<&'a str> {
        let nul = self
            .data
            .iter()
            .position(|&b| b == 0)
            .ok_or(Error::Malformed)?;
        let s = self.take(nul)?;
        self.data = &self.data[1..];
        core::str::from_utf8(s).map_err(|_| Error::Malformed)
    }
}

#[cfg(test)]
mod test {
    use super::*;

    const VEL_300: [u8; 9] = [0xFA, 0xFB, 0x06, 0x0B, 0x3B, 0x2C, 0x01, 0x37, 0x3C];

    #[test]
    fn test_deconstruct() {
        let f = Frame::new_checked(&VEL_300[..]).unwrap();
        assert_eq!(f.count(), 6);
        assert_eq!(f.id(), 0x0B);
        assert_eq!(f.data(), &[0x3B, 0x2C, 0x01]);
        assert_eq!(f.checksum(), 0x373C);
        assert!(f.verify_checksum());
    }

    #[test]
    fn test_construct() {
        let mut buf = [0xA5u8; 16];
        let mut w = PacketWriter::new(&mut buf, 0x0B);
        w.put_u8(0x3B);
        w.put_u16(300);
        let n = w.finish().unwrap();
        assert_eq!(&buf[..n], &VEL_300);
        assert_eq!(buf[n], 0xA5);
    }

    #[test]
    fn test_parse_bad() {
        assert_eq!(Frame::new_checked(&[0xFA][..]), Err(Error::Truncated));
        assert_eq!(
            Frame::new_checked(&[0xFA, 0xFC, 3][..]),
            Err(Error::BadSync)
        );
        assert_eq!(
            Frame::new_checked(&[0xFA, 0xFB, 2, 0, 0][..]),
            Err(Error::BadCount)
        );
        assert_eq!(Frame::new_checked(&VEL_300[..8]), Err(Error::Truncated));
        let mut bad = VEL_300;
        bad[5] ^= 1;
        assert!(!Frame::new_checked(&bad[..]).unwrap().verify_checksum());
    }

    #[test]
    fn writer_limits() {
        let mut small = [0u8; 6];
        let mut w = PacketWriter::new(&mut small, 0x0B);
        w.put_u8(0x3B);
        w.put_u16(300);
        assert_eq!(w.finish(), Err(Error::Exhausted));
        let mut big = [0u8; 300];
        let mut w = PacketWriter::new(&mut big, 0x0F);
        w.put_slice(&[1; 195]);
        assert_eq!(w.finish(), Err(Error::TooLong));
        let mut w = PacketWriter::new(&mut big, 0x0F);
        w.put_slice(&[1; 194]);
        assert_eq!(w.finish(), Ok(200));
    }

    #[test]
    fn reader() {
        let mut r = Reader::new(b"ab\0\x01\x02\xFF");
        assert_eq!(r.cstr(), Ok("ab"));
        assert_eq!(r.u16(), Ok(0x0201));
        assert_eq!(r.u16(), Err(Error::Truncated));
        assert_eq!(r.i8(), Ok(-1));
        assert_eq!(Reader::new(b"abc").cstr(), Err(Error::Malformed));
    }
}
