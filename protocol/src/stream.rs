//! Frames over a byte-stream radio: COBS-encoded, each followed by a `0x00` delimiter.
//!
//! [`StreamDecoder`] is fed bytes in any chunking. It keeps at most
//! [`MAX_STREAM_FRAME_LEN`] bytes; a frame that outgrows them is dropped up to its
//! delimiter and reported as [`Error::Oversized`], and decoding picks up cleanly at the
//! next frame. Garbage between frames costs only the frame it lands in.

use crate::frame::MAX_FRAME_LEN;
use crate::{Error, Result};

/// The longest encoded frame, with its delimiter.
pub const MAX_STREAM_FRAME_LEN: usize = cobs::max_encoding_length(MAX_FRAME_LEN) + 1;

/// COBS-encode `frame` and append the delimiter; return the bytes written.
pub fn encode_stream(frame: &[u8], out: &mut [u8]) -> Result<usize> {
    let n = cobs::try_encode(frame, out).map_err(|_| Error::BufferTooSmall)?;
    let slot = out.get_mut(n).ok_or(Error::BufferTooSmall)?;
    *slot = 0;
    Ok(n + 1)
}

/// What one call to [`StreamDecoder::feed`] found.
#[derive(Debug, PartialEq, Eq)]
pub enum Feed<'buf, 'input> {
    /// All input was taken; no frame ended in it.
    Consumed,
    /// A frame ended: its decoded bytes (to pass to `Endpoint::open`), and the input
    /// after its delimiter.
    Frame {
        /// The decoded frame.
        frame: &'buf [u8],
        /// Input not yet fed.
        rest: &'input [u8],
    },
    /// A frame ended but was unusable (oversized, or bad COBS), and the input after it.
    Error {
        /// Why.
        error: Error,
        /// Input not yet fed.
        rest: &'input [u8],
    },
}

/// The stream accumulator.
#[derive(Debug, Clone)]
pub struct StreamDecoder {
    buf: [u8; MAX_STREAM_FRAME_LEN],
    len: usize,
    overflow: bool,
}

impl Default for StreamDecoder {
    fn default() -> Self {
        Self::new()
    }
}

impl StreamDecoder {
    /// An empty decoder.
    pub const fn new() -> Self {
        StreamDecoder {
            buf: [0; MAX_STREAM_FRAME_LEN],
            len: 0,
            overflow: false,
        }
    }

    /// Feed bytes; call again with `rest` until [`Feed::Consumed`].
    pub fn feed<'buf, 'input>(&'buf mut self, mut input: &'input [u8]) -> Feed<'buf, 'input> {
        let rest = loop {
            let Some(end) = input.iter().position(|&b| b == 0) else {
                self.push(input);
                return Feed::Consumed;
            };
            self.push(&input[..end]);
            let rest = &input[end + 1..];
            if self.len > 0 || self.overflow {
                break rest;
            }
            // Back-to-back delimiters: an empty frame is no frame; keep going.
            input = rest;
        };
        let (len, overflow) = (self.len, self.overflow);
        self.len = 0;
        self.overflow = false;
        if overflow {
            return Feed::Error {
                error: Error::Oversized,
                rest,
            };
        }
        match cobs::decode_in_place(&mut self.buf[..len]) {
            Ok(n) => Feed::Frame {
                frame: &self.buf[..n],
                rest,
            },
            Err(_) => Feed::Error {
                error: Error::BadIntegrity,
                rest,
            },
        }
    }

    /// Feed all of `input`, handing `each` every frame that ends in it, in order: the
    /// decoded frame, or why it was unusable. (The loop over [`Self::feed`] every reader
    /// of a stream needs.)
    pub fn feed_each(&mut self, mut input: &[u8], mut each: impl FnMut(Result<&[u8]>)) {
        loop {
            match self.feed(input) {
                Feed::Consumed => return,
                Feed::Frame { frame, rest } => {
                    each(Ok(frame));
                    input = rest;
                }
                Feed::Error { error, rest } => {
                    each(Err(error));
                    input = rest;
                }
            }
        }
    }

    fn push(&mut self, bytes: &[u8]) {
        if self.overflow {
            return;
        }
        match self.buf.get_mut(self.len..self.len + bytes.len()) {
            Some(dst) => {
                dst.copy_from_slice(bytes);
                self.len += bytes.len();
            }
            None => self.overflow = true,
        }
    }
}
