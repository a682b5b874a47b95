//! The ARIA / ARCOS wire format (spec `aria-protocol.md` §2–§6), modelled on smoltcp's
//! `wire` module.
//!
//! Two levels:
//!
//! * [`Frame`] is a view over bytes: header `FA FB`, COUNT, ID, data, a big-endian
//!   checksum. It judges nothing; [`Frame::new_checked`] validates the lengths once, after
//!   which no accessor panics.
//! * `Repr` types hold only meaningful values and know how to `parse` themselves from a
//!   checked frame and `emit` themselves into a buffer: [`Command`] (client → server) and
//!   [`ServerPacket`] with [`Sync2Reply`], [`Sip`] and [`Config`] (server → client).
//!
//! [`Receiver`] turns a byte stream, in any chunking, into checked frames, resynchronising
//! after garbage without losing a valid packet that follows it.
//!
//! # Contract
//!
//! Parsing untrusted bytes never panics: every length is checked and every failure is an
//! [`Error`] value. Emitting never panics either; a buffer that is too small is
//! [`Error::Exhausted`].
//!
//! ```
//! use firmware::wire::{Command, Frame};
//! let mut buf = [0u8; 16];
//! let n = Command::Vel { vel_mm_s: 300 }.emit(&mut buf).unwrap();
//! assert_eq!(&buf[..n], &[0xFA, 0xFB, 0x06, 0x0B, 0x3B, 0x2C, 0x01, 0x37, 0x3C]);
//! let frame = Frame::new_checked(&buf[..n]).unwrap();
//! assert!(frame.verify_checksum());
//! assert_eq!(Command::parse(&frame).unwrap(), Command::Vel { vel_mm_s: 300 });
//! ```

mod checksum;
mod command;
mod frame;
mod receiver;
mod server;

pub use checksum::checksum;
pub use command::{Arg, Command, MAX_STR_LEN, command_id};
pub use frame::{
    Frame, HEADER_LEN, MAX_COUNT, MAX_EMIT_LEN, MAX_PACKET_LEN, MIN_COUNT, PacketWriter, Reader,
    SYNC,
};
pub use receiver::{RX_BUF_LEN, Receiver, ReceiverStats};
pub use server::{
    Config, Flags, MAX_SONAR_PER_SIP, ServerPacket, Sip, SipIo, SipTail, SonarReading,
    StallBumpers, Sync2Reply, packet_id,
};

use core::fmt;

/// Why a packet could not be parsed or emitted.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
#[non_exhaustive]
pub enum Error {
    /// The bytes end before the packet or one of its fields does.
    Truncated,
    /// The packet does not start with `FA FB`.
    BadSync,
    /// COUNT is below 3 (ID + checksum) and cannot describe a packet.
    BadCount,
    /// The checksum does not match the bytes.
    BadChecksum,
    /// The packet ID is not the one this parser decodes.
    WrongId,
    /// The data does not fit the packet type: an unknown argument type byte, a missing NUL,
    /// a string that is not UTF-8, an integer out of the field's range, too many readings.
    Malformed,
    /// The output buffer is too small.
    Exhausted,
    /// The packet would exceed the 200-byte limit this crate keeps to (aria-protocol.md §2).
    TooLong,
}

impl fmt::Display for Error {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Error::Truncated => "truncated packet",
            Error::BadSync => "missing FA FB header",
            Error::BadCount => "byte count below 3",
            Error::BadChecksum => "bad checksum",
            Error::WrongId => "unexpected packet id",
            Error::Malformed => "malformed packet data",
            Error::Exhausted => "output buffer too small",
            Error::TooLong => "packet longer than 200 bytes",
        })
    }
}

impl core::error::Error for Error {}

/// The wire layer's result type.
pub type Result<T> = core::result::Result<T, Error>;
