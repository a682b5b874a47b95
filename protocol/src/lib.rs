#![doc = include_str!("../README.md")]
#![cfg_attr(not(test), no_std)]
#![deny(unsafe_code)]
#![warn(missing_docs)]

pub mod frame;
pub mod msg;
pub mod stream;

pub use frame::{
    Endpoint, HEADER_LEN, Header, Key, KeyFileError, MAX_FRAME_LEN, MAX_PAYLOAD_LEN, MIN_FRAME_LEN,
    REPLAY_WINDOW, ReplayWindow, TAG_LEN, TEST_KEY,
};
pub use msg::{
    ConsensusGoal, FleetCommand, Gains, Kind, MAX_ROBOTS, Message, Mission, NeighbourState,
    OPERATOR_ID, Phase, PointMm, PointUm,
};
pub use stream::{Feed, MAX_STREAM_FRAME_LEN, StreamDecoder, encode_stream};

/// The protocol version carried in every header.
pub const PROTOCOL_VERSION: u8 = 1;

/// Why a frame was refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
#[non_exhaustive]
pub enum Error {
    /// Shorter than a header, tag and CRC.
    Truncated,
    /// Longer than [`MAX_FRAME_LEN`] (or a stream frame longer than its buffer).
    Oversized,
    /// The CRC does not match: the bytes were damaged in transit (or COBS was invalid).
    BadIntegrity,
    /// The MAC tag does not match: wrong fleet key or a forged frame.
    BadTag,
    /// A sequence number already seen, or older than the replay window.
    Replayed,
    /// A protocol version this build does not speak.
    UnknownVersion,
    /// A message kind this build does not know.
    UnknownKind,
    /// The payload does not decode as its kind, or breaks a message invariant.
    Malformed,
    /// The output buffer is too small.
    BufferTooSmall,
    /// The replay window tracks as many senders as it can; a new one is refused.
    TooManyPeers,
    /// The receiver does not want frames from this sender (checked before the MAC, on
    /// the sender id the frame claims; see `Endpoint::open_from`).
    Unwanted,
}

impl Error {
    /// How many kinds there are (for counting refusals by cause).
    pub const KINDS: usize = 11;

    /// A short name of each kind, by [`Self::index`] (`bad_tag`, `replayed`, ...).
    pub const NAMES: [&'static str; Self::KINDS] = [
        "truncated",
        "oversized",
        "bad_integrity",
        "bad_tag",
        "replayed",
        "unknown_version",
        "unknown_kind",
        "malformed",
        "buffer_too_small",
        "too_many_peers",
        "unwanted",
    ];

    /// Its index: 0 to [`Self::KINDS`] − 1, in declaration order.
    pub const fn index(&self) -> usize {
        match self {
            Error::Truncated => 0,
            Error::Oversized => 1,
            Error::BadIntegrity => 2,
            Error::BadTag => 3,
            Error::Replayed => 4,
            Error::UnknownVersion => 5,
            Error::UnknownKind => 6,
            Error::Malformed => 7,
            Error::BufferTooSmall => 8,
            Error::TooManyPeers => 9,
            Error::Unwanted => 10,
        }
    }
}

impl core::fmt::Display for Error {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(match self {
            Error::Truncated => "frame truncated",
            Error::Oversized => "frame too long",
            Error::BadIntegrity => "integrity check failed",
            Error::BadTag => "authentication tag mismatch",
            Error::Replayed => "replayed or too old",
            Error::UnknownVersion => "unknown protocol version",
            Error::UnknownKind => "unknown message kind",
            Error::Malformed => "malformed payload",
            Error::BufferTooSmall => "output buffer too small",
            Error::TooManyPeers => "too many senders to track",
            Error::Unwanted => "sender not wanted",
        })
    }
}

impl core::error::Error for Error {}

/// The protocol's result type.
pub type Result<T> = core::result::Result<T, Error>;
