//! One frame: `header | postcard payload | BLAKE2s-128 tag | CRC-16` (see `WIRE.md`).
//!
//! ```text
//! offset  size  field
//! 0       1     version (1)
//! 1       1     kind (1 neighbour state, 2 consensus goal, 3 mission, 4 fleet command)
//! 2       1     sender id (0 = operator station)
//! 3       2     epoch, little-endian (the sender's boot counter)
//! 5       4     sequence, little-endian (per sender and epoch, from 0)
//! 9       n     payload: the message, postcard
//! 9+n     16    tag: keyed BLAKE2s-128 (fleet key, personal "PioneerF") of bytes 0..9+n
//! 25+n    2     CRC-16/CCITT-FALSE of bytes 0..25+n, little-endian
//! ```
//!
//! [`Endpoint::open`] checks, in order: length, CRC (a damaged frame is
//! [`Error::BadIntegrity`], not a forgery), version, tag, kind, the replay window, then
//! decodes; only a frame that passes everything moves the sender's window.

use blake2::Blake2sVarCore;
use blake2::digest::core_api::{Block, Buffer, UpdateCore, VariableOutputCore};

use crate::msg::{Kind, MAX_PAYLOAD, Message};
use crate::{Error, PROTOCOL_VERSION, Result};

/// Header bytes.
pub const HEADER_LEN: usize = 9;
/// Tag bytes.
pub const TAG_LEN: usize = 16;
/// CRC bytes.
pub const CRC_LEN: usize = 2;
/// The longest payload.
pub const MAX_PAYLOAD_LEN: usize = MAX_PAYLOAD;
/// The shortest frame: empty payload.
pub const MIN_FRAME_LEN: usize = HEADER_LEN + TAG_LEN + CRC_LEN;
/// The longest frame; every frame buffer is this big.
pub const MAX_FRAME_LEN: usize = MIN_FRAME_LEN + MAX_PAYLOAD_LEN;
/// How far back (in sequence numbers) a reordered frame is still accepted once.
pub const REPLAY_WINDOW: u64 = 64;
/// How many senders the replay window tracks.
pub const MAX_PEERS: usize = 16;

const PERSONAL: &[u8; 8] = b"PioneerF";

/// The fleet's shared 256-bit key.
#[derive(Clone, PartialEq, Eq)]
pub struct Key(pub [u8; 32]);

impl core::fmt::Debug for Key {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str("Key(..)")
    }
}

/// The public test key: simulation, QEMU and tests use it, and everyone knows it, so it
/// authenticates nothing. A real fleet's key comes from a key file ([`Key::from_file`]).
pub const TEST_KEY: Key = Key([0x5A; 32]);

/// Why a key file does not hold a key.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum KeyFileError {
    /// Neither 32 raw bytes nor 64 hex digits (the length found, whitespace aside).
    Length(usize),
    /// A character that is not a hex digit, at this byte offset.
    NotHex(usize),
    /// It is [`TEST_KEY`], which authenticates nothing.
    TestKey,
}

impl core::fmt::Display for KeyFileError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            KeyFileError::Length(n) => write!(
                f,
                "a key file holds 32 raw bytes or 64 hex digits; this one holds {n} bytes"
            ),
            KeyFileError::NotHex(at) => write!(f, "byte {at} is not a hex digit"),
            KeyFileError::TestKey => f.write_str(
                "this is the public test key, which authenticates nothing: make a fleet key \
                 with `head -c 32 /dev/urandom > fleet.key`",
            ),
        }
    }
}

impl core::error::Error for KeyFileError {}

impl Key {
    /// Read a key file's contents: exactly 32 bytes (`head -c 32 /dev/urandom`), not all
    /// of them hex digits, or 64 hex digits with any whitespace around or between them
    /// (`xxd -p`). The public [`TEST_KEY`] is refused.
    ///
    /// # Errors
    ///
    /// [`KeyFileError`] says what is wrong with the contents.
    pub fn from_file(contents: &[u8]) -> core::result::Result<Key, KeyFileError> {
        let mut key = [0u8; 32];
        // 32 bytes that are all hex digits are half a hex key, not a random one.
        if contents.len() == 32 && !contents.iter().all(u8::is_ascii_hexdigit) {
            key.copy_from_slice(contents);
        } else {
            let mut digits = 0usize;
            for (at, &c) in contents.iter().enumerate() {
                if c.is_ascii_whitespace() {
                    continue;
                }
                let v = match c {
                    b'0'..=b'9' => c - b'0',
                    b'a'..=b'f' => c - b'a' + 10,
                    b'A'..=b'F' => c - b'A' + 10,
                    _ => return Err(KeyFileError::NotHex(at)),
                };
                if let Some(b) = key.get_mut(digits / 2) {
                    *b = (*b << 4) | v;
                }
                digits += 1;
            }
            if digits != 64 {
                return Err(KeyFileError::Length(digits));
            }
        }
        let key = Key(key);
        if key == TEST_KEY {
            return Err(KeyFileError::TestKey);
        }
        Ok(key)
    }
}

/// The fixed header of every frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Header {
    /// Protocol version.
    pub version: u8,
    /// Message kind.
    pub kind: Kind,
    /// Sender id.
    pub sender: u8,
    /// Sender's boot epoch; a higher epoch restarts its sequence numbers.
    pub epoch: u16,
    /// Sequence number within the epoch.
    pub seq: u32,
}

impl Header {
    fn to_bytes(self) -> [u8; HEADER_LEN] {
        let mut b = [0u8; HEADER_LEN];
        b[0] = self.version;
        b[1] = self.kind as u8;
        b[2] = self.sender;
        b[3..5].copy_from_slice(&self.epoch.to_le_bytes());
        b[5..9].copy_from_slice(&self.seq.to_le_bytes());
        b
    }

    /// The (epoch, seq) pair as one number ordered like time.
    pub const fn counter(&self) -> u64 {
        ((self.epoch as u64) << 32) | self.seq as u64
    }
}

/// CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF, no reflection), table-driven.
pub fn crc16(bytes: &[u8]) -> u16 {
    let mut crc: u16 = 0xFFFF;
    for &b in bytes {
        crc = (crc << 8) ^ CRC_TABLE[usize::from((crc >> 8) as u8 ^ b)];
    }
    crc
}

/// The CRC of each byte value, computed at compile time (512 bytes of flash).
const CRC_TABLE: [u16; 256] = {
    let mut t = [0u16; 256];
    let mut i = 0;
    while i < 256 {
        let mut crc = (i as u16) << 8;
        let mut k = 0;
        while k < 8 {
            crc = if crc & 0x8000 != 0 {
                (crc << 1) ^ 0x1021
            } else {
                crc << 1
            };
            k += 1;
        }
        t[i] = crc;
        i += 1;
    }
    t
};

/// The keyed MAC (keyed BLAKE2s-128, RFC 7693), keyed once: the key is BLAKE2s's first
/// block, and an endpoint keeps the state after compressing it, so a tag costs the message's
/// blocks only. (RustCrypto's `Blake2sMac` keeps the key block buffered until data follows,
/// so cloning a keyed `Blake2sMac` per frame compressed the key block again every time.)
#[derive(Clone)]
struct Keyed(Blake2sVarCore);

impl Keyed {
    fn new(key: &Key) -> Self {
        // The key is 32 bytes, the tag 16 and the personalisation 8: all within BLAKE2s's
        // limits (checked at compile time below).
        const _: () = assert!(TAG_LEN <= 32 && PERSONAL.len() <= 8);
        let mut core = Blake2sVarCore::new_with_params(&[], PERSONAL, key.0.len(), TAG_LEN);
        let mut block = Block::<Blake2sVarCore>::default();
        for (d, s) in block.iter_mut().zip(key.0.iter()) {
            *d = *s;
        }
        core.update_blocks(core::slice::from_ref(&block));
        Keyed(core)
    }

    /// The tag of `bytes`, which are never empty (a frame starts with its header): with an
    /// empty message the key block itself would have been the last block.
    fn tag(&self, bytes: &[u8]) -> Option<[u8; TAG_LEN]> {
        if bytes.is_empty() {
            return None;
        }
        let mut core = self.0.clone();
        let mut buffer = Buffer::<Blake2sVarCore>::default();
        buffer.digest_blocks(bytes, |blocks| core.update_blocks(blocks));
        let mut full = Default::default();
        core.finalize_variable_core(&mut buffer, &mut full);
        let mut t = [0u8; TAG_LEN];
        for (d, s) in t.iter_mut().zip(full.iter()) {
            *d = *s;
        }
        Some(t)
    }
}

impl core::fmt::Debug for Keyed {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str("Keyed(..)")
    }
}

/// Constant-time comparison.
fn tags_equal(a: &[u8], b: &[u8]) -> bool {
    a.len() == b.len() && a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
}

/// Per-sender replay protection: the highest (epoch, seq) seen and a bitmap of the
/// [`REPLAY_WINDOW`] before it.
#[derive(Debug, Clone)]
pub struct ReplayWindow {
    peers: [Option<Peer>; MAX_PEERS],
}

#[derive(Debug, Clone, Copy)]
struct Peer {
    sender: u8,
    highest: u64,
    /// Bit i set: `highest - i` was seen (bit 0 is `highest` itself).
    seen: u64,
}

impl Default for ReplayWindow {
    fn default() -> Self {
        Self::new()
    }
}

impl ReplayWindow {
    /// An empty window.
    pub const fn new() -> Self {
        ReplayWindow {
            peers: [None; MAX_PEERS],
        }
    }

    /// Check a header without recording it.
    pub fn check(&self, h: &Header) -> Result<()> {
        let c = h.counter();
        match self.peers.iter().flatten().find(|p| p.sender == h.sender) {
            None if self.peers.iter().all(Option::is_some) => Err(Error::TooManyPeers),
            None => Ok(()),
            Some(p) if c > p.highest => Ok(()),
            Some(p) => {
                let back = p.highest - c;
                if back >= REPLAY_WINDOW || p.seen & (1 << back) != 0 {
                    Err(Error::Replayed)
                } else {
                    Ok(())
                }
            }
        }
    }

    /// Record a header that passed [`Self::check`] and everything else.
    pub fn commit(&mut self, h: &Header) {
        let c = h.counter();
        if let Some(p) = self
            .peers
            .iter_mut()
            .flatten()
            .find(|p| p.sender == h.sender)
        {
            if c > p.highest {
                let shift = c - p.highest;
                p.seen = if shift >= 64 { 0 } else { p.seen << shift };
                p.seen |= 1;
                p.highest = c;
            } else {
                let back = p.highest - c;
                if back < REPLAY_WINDOW {
                    p.seen |= 1 << back;
                }
            }
        } else if let Some(slot) = self.peers.iter_mut().find(|p| p.is_none()) {
            *slot = Some(Peer {
                sender: h.sender,
                highest: c,
                seen: 1,
            });
        }
    }

    /// Forget a sender (an operator's reset, or a robot replaced).
    pub fn forget(&mut self, sender: u8) {
        for p in &mut self.peers {
            if p.is_some_and(|p| p.sender == sender) {
                *p = None;
            }
        }
    }
}

/// One robot's (or the operator's) end of the radio: seals outgoing frames with its own
/// id and sequence numbers and opens incoming ones against the replay window.
#[derive(Debug, Clone)]
pub struct Endpoint {
    keyed: Keyed,
    sender: u8,
    epoch: u16,
    next_seq: u32,
    replay: ReplayWindow,
}

impl Endpoint {
    /// Make an endpoint. `epoch` must grow across reboots (a boot counter kept in flash),
    /// or peers will refuse the restarted sequence numbers as replays.
    pub fn new(key: Key, sender: u8, epoch: u16) -> Self {
        Endpoint {
            keyed: Keyed::new(&key),
            sender,
            epoch,
            next_seq: 0,
            replay: ReplayWindow::new(),
        }
    }

    /// Return this endpoint's sender id.
    pub const fn sender(&self) -> u8 {
        self.sender
    }

    /// Return the replay window, to forget a peer.
    pub fn replay_window(&mut self) -> &mut ReplayWindow {
        &mut self.replay
    }

    /// Seal a message into `out`; return the frame length.
    pub fn seal(&mut self, msg: &Message, out: &mut [u8]) -> Result<usize> {
        let header = Header {
            version: PROTOCOL_VERSION,
            kind: msg.kind(),
            sender: self.sender,
            epoch: self.epoch,
            seq: self.next_seq,
        };
        let n = seal_keyed(&self.keyed, &header, msg, out)?;
        // At 2^32 frames the epoch moves on (about 13 years at 10 frames/s).
        match self.next_seq.checked_add(1) {
            Some(s) => self.next_seq = s,
            None => {
                self.next_seq = 0;
                self.epoch = self.epoch.wrapping_add(1);
            }
        }
        Ok(n)
    }

    /// Check and decode a frame. Frames from this endpoint's own id are refused as
    /// replays (a radio hears itself).
    pub fn open(&mut self, frame: &[u8]) -> Result<(Header, Message)> {
        self.open_from(frame, |_| true)
    }

    /// As [`Self::open`], but a frame whose claimed sender `wanted` refuses is dropped
    /// with [`Error::Unwanted`] before its CRC and MAC are computed. The claim is
    /// unchecked, so this is only for frames the receiver would ignore anyway (robots
    /// outside its mission): it saves both on every one of them. A frame whose sender byte
    /// was damaged into an unwanted one would have failed its CRC anyway, and a forged
    /// sender id can do no more than a jammer could.
    pub fn open_from(
        &mut self,
        frame: &[u8],
        wanted: impl FnOnce(u8) -> bool,
    ) -> Result<(Header, Message)> {
        let (header, msg) = open_keyed(&self.keyed, frame, wanted)?;
        if header.sender == self.sender {
            return Err(Error::Replayed);
        }
        self.replay.check(&header)?;
        self.replay.commit(&header);
        Ok((header, msg))
    }
}

impl Endpoint {
    /// Check and decode a frame whose message only matters if it is the sender's latest
    /// (a [`crate::NeighbourState`] from a robot outside the mission): no replay window,
    /// which holds [`MAX_PEERS`] senders; the caller keeps each sender's last
    /// [`Header::counter`] and refuses any frame not newer, so a replay is refused too.
    ///
    /// `wanted` sees the claimed header and the decoded message before the CRC and the
    /// MAC are computed (a robot too far away to matter costs neither); as with
    /// [`Self::open_from`], an unchecked claim can only make the receiver drop a frame.
    /// (So a damaged frame may be refused as malformed or unwanted, not as a CRC error.)
    /// Frames from this endpoint's own id are refused as replays.
    pub fn open_latest(
        &mut self,
        frame: &[u8],
        wanted: impl FnOnce(&Header, &Message) -> bool,
    ) -> Result<(Header, Message)> {
        let (header, msg, signed, carried) = parse_unchecked(frame)?;
        if header.sender == self.sender {
            return Err(Error::Replayed);
        }
        if !wanted(&header, &msg) {
            return Err(Error::Unwanted);
        }
        let (body, crc) = frame.split_at(frame.len() - CRC_LEN);
        if crc16(body) != u16::from_le_bytes([crc[0], crc[1]]) {
            return Err(Error::BadIntegrity);
        }
        if !self
            .keyed
            .tag(signed)
            .is_some_and(|t| tags_equal(&t, carried))
        {
            return Err(Error::BadTag);
        }
        Ok((header, msg))
    }
}

/// Length, version, kind and payload of a frame, not its CRC or tag: the header, the
/// message, the signed bytes and the tag carried.
fn parse_unchecked(frame: &[u8]) -> Result<(Header, Message, &[u8], &[u8])> {
    if frame.len() < MIN_FRAME_LEN {
        return Err(Error::Truncated);
    }
    if frame.len() > MAX_FRAME_LEN {
        return Err(Error::Oversized);
    }
    let body = &frame[..frame.len() - CRC_LEN];
    if body[0] != PROTOCOL_VERSION {
        return Err(Error::UnknownVersion);
    }
    let (signed, carried) = body.split_at(body.len() - TAG_LEN);
    let kind = Kind::from_u8(signed[1]).ok_or(Error::UnknownKind)?;
    let header = header_of(signed, kind);
    let msg = decode_payload(kind, &signed[HEADER_LEN..])?;
    Ok((header, msg, signed, carried))
}

fn header_of(signed: &[u8], kind: Kind) -> Header {
    Header {
        version: signed[0],
        kind,
        sender: signed[2],
        epoch: u16::from_le_bytes([signed[3], signed[4]]),
        seq: u32::from_le_bytes([signed[5], signed[6], signed[7], signed[8]]),
    }
}

/// Seal a message with an explicit header (tests, golden vectors).
pub fn seal_with(key: &Key, header: &Header, msg: &Message, out: &mut [u8]) -> Result<usize> {
    seal_keyed(&Keyed::new(key), header, msg, out)
}

/// Check and decode a frame without replay protection.
pub fn open_with(key: &Key, frame: &[u8]) -> Result<(Header, Message)> {
    open_keyed(&Keyed::new(key), frame, |_| true)
}

fn seal_keyed(keyed: &Keyed, header: &Header, msg: &Message, out: &mut [u8]) -> Result<usize> {
    if out.len() < MIN_FRAME_LEN {
        return Err(Error::BufferTooSmall);
    }
    out[..HEADER_LEN].copy_from_slice(&header.to_bytes());
    let room = out.len() - MIN_FRAME_LEN;
    let body = &mut out[HEADER_LEN..HEADER_LEN + room];
    let n = match msg {
        Message::NeighbourState(m) => postcard::to_slice(m, body),
        Message::ConsensusGoal(m) => postcard::to_slice(m, body),
        Message::Mission(m) => postcard::to_slice(m, body),
        Message::FleetCommand(m) => postcard::to_slice(m, body),
    }
    .map_err(|_| Error::BufferTooSmall)?
    .len();
    let signed = HEADER_LEN + n;
    let t = keyed.tag(&out[..signed]).ok_or(Error::BadTag)?;
    out[signed..signed + TAG_LEN].copy_from_slice(&t);
    let crc = crc16(&out[..signed + TAG_LEN]);
    out[signed + TAG_LEN..signed + TAG_LEN + CRC_LEN].copy_from_slice(&crc.to_le_bytes());
    Ok(signed + TAG_LEN + CRC_LEN)
}

fn open_keyed(
    keyed: &Keyed,
    frame: &[u8],
    wanted: impl FnOnce(u8) -> bool,
) -> Result<(Header, Message)> {
    if frame.len() < MIN_FRAME_LEN {
        return Err(Error::Truncated);
    }
    if frame.len() > MAX_FRAME_LEN {
        return Err(Error::Oversized);
    }
    if !wanted(frame[2]) {
        return Err(Error::Unwanted);
    }
    let (body, crc) = frame.split_at(frame.len() - CRC_LEN);
    if crc16(body) != u16::from_le_bytes([crc[0], crc[1]]) {
        return Err(Error::BadIntegrity);
    }
    if body[0] != PROTOCOL_VERSION {
        return Err(Error::UnknownVersion);
    }
    let (signed, carried) = body.split_at(body.len() - TAG_LEN);
    if !keyed.tag(signed).is_some_and(|t| tags_equal(&t, carried)) {
        return Err(Error::BadTag);
    }
    let kind = Kind::from_u8(signed[1]).ok_or(Error::UnknownKind)?;
    let header = header_of(signed, kind);
    let payload = &signed[HEADER_LEN..];
    let msg = decode_payload(kind, payload)?;
    Ok((header, msg))
}

fn decode_payload(kind: Kind, payload: &[u8]) -> Result<Message> {
    fn whole<'a, T: serde::Deserialize<'a>>(p: &'a [u8]) -> Result<T> {
        match postcard::take_from_bytes::<T>(p) {
            Ok((v, [])) => Ok(v),
            _ => Err(Error::Malformed),
        }
    }
    let msg = match kind {
        Kind::NeighbourState => Message::NeighbourState(whole(payload)?),
        Kind::ConsensusGoal => Message::ConsensusGoal(whole(payload)?),
        Kind::Mission => {
            let m: crate::msg::Mission = whole(payload)?;
            if !m.validate() {
                return Err(Error::Malformed);
            }
            Message::Mission(m)
        }
        Kind::FleetCommand => Message::FleetCommand(whole(payload)?),
    };
    Ok(msg)
}

#[cfg(test)]
mod test {

    #[test]
    fn key_files_are_raw_or_hex_and_never_the_test_key() {
        let raw: [u8; 32] = core::array::from_fn(|i| i as u8);
        assert_eq!(Key::from_file(&raw), Ok(Key(raw)));
        let hex = b"000102030405060708090a0b0c0d0e0f\n101112131415161718191A1B1C1D1E1F\n";
        assert_eq!(Key::from_file(hex), Ok(Key(raw)));
        assert_eq!(Key::from_file(b"0011\n"), Err(KeyFileError::Length(4)));
        assert_eq!(Key::from_file(&[b'7'; 32]), Err(KeyFileError::Length(32)));
        let mut bad = *hex;
        bad[5] = b'g';
        assert_eq!(Key::from_file(&bad), Err(KeyFileError::NotHex(5)));
        assert_eq!(Key::from_file(&[0x5A; 32]), Err(KeyFileError::TestKey));
        assert_eq!(
            Key::from_file(&[b'5', b'a'].repeat(32)),
            Err(KeyFileError::TestKey)
        );
    }

    use super::*;

    #[test]
    fn crc_check_value() {
        assert_eq!(crc16(b"123456789"), 0x29B1);
    }

    /// The tag from the pre-keyed state is RustCrypto's keyed BLAKE2s-128, for every
    /// message length a frame can have and around each block boundary.
    #[test]
    fn tag_is_keyed_blake2s_128() {
        use blake2::Blake2sMac;
        use blake2::digest::consts::U16;
        use blake2::digest::{FixedOutput, Mac};
        let mut x = 0x1234_5678_9abc_def0u64;
        let mut byte = || {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            x as u8
        };
        for round in 0..4 {
            let key = Key(core::array::from_fn(|_| byte()));
            let keyed = Keyed::new(&key);
            let msg: [u8; MAX_FRAME_LEN] = core::array::from_fn(|_| byte());
            for len in 1..=MAX_FRAME_LEN {
                let mut mac =
                    Blake2sMac::<U16>::new_with_salt_and_personal(&key.0, &[], PERSONAL).unwrap();
                mac.update(&msg[..len]);
                let want: [u8; TAG_LEN] = mac.finalize_fixed().into();
                assert_eq!(
                    keyed.tag(&msg[..len]),
                    Some(want),
                    "round {round}, {len} bytes"
                );
            }
        }
        assert_eq!(Keyed::new(&Key([7; 32])).tag(&[]), None);
    }

    fn h(sender: u8, epoch: u16, seq: u32) -> Header {
        Header {
            version: 1,
            kind: Kind::FleetCommand,
            sender,
            epoch,
            seq,
        }
    }

    #[test]
    fn replay_window_rules() {
        let mut w = ReplayWindow::new();
        for s in [10, 12, 11] {
            w.check(&h(1, 0, s)).unwrap();
            w.commit(&h(1, 0, s));
        }
        assert_eq!(w.check(&h(1, 0, 11)), Err(Error::Replayed));
        assert_eq!(w.check(&h(1, 0, 12)), Err(Error::Replayed));
        w.check(&h(1, 0, 9)).unwrap();
        w.commit(&h(1, 0, 100));
        // 100 - 36 = 64: just outside the window.
        assert_eq!(w.check(&h(1, 0, 36)), Err(Error::Replayed));
        w.check(&h(1, 0, 37)).unwrap();
        // A new epoch restarts the sequence.
        w.check(&h(1, 1, 0)).unwrap();
        w.commit(&h(1, 1, 0));
        assert_eq!(w.check(&h(1, 0, 101)), Err(Error::Replayed));
        // Other senders are independent.
        w.check(&h(2, 0, 0)).unwrap();
    }

    #[test]
    fn open_from_drops_unwanted_senders_before_the_mac_and_checks_the_rest() {
        let key = Key([7; 32]);
        let msg = Message::FleetCommand(crate::FleetCommand::StopAll);
        let (mut a, mut b) = (Endpoint::new(key.clone(), 3, 0), Endpoint::new(key, 5, 0));
        let mut buf = [0u8; MAX_FRAME_LEN];
        let n = a.seal(&msg, &mut buf).unwrap();
        assert_eq!(b.open_from(&buf[..n], |s| s != 3), Err(Error::Unwanted));
        // Not committed to the replay window: the same frame opens once wanted.
        assert_eq!(b.open_from(&buf[..n], |s| s == 3).unwrap().1, msg);
        // A wanted sender's damaged tag (CRC fixed up) is still a bad tag.
        let n = a.seal(&msg, &mut buf).unwrap();
        buf[n - CRC_LEN - 1] ^= 1;
        let crc = crc16(&buf[..n - CRC_LEN]).to_le_bytes();
        buf[n - CRC_LEN..n].copy_from_slice(&crc);
        assert_eq!(b.open_from(&buf[..n], |_| true), Err(Error::BadTag));
    }

    #[test]
    fn open_latest_checks_the_tag_after_wanted_and_keeps_no_window() {
        let key = Key([7; 32]);
        let msg = Message::FleetCommand(crate::FleetCommand::StopAll);
        let (mut a, mut b) = (Endpoint::new(key.clone(), 3, 0), Endpoint::new(key, 5, 0));
        let mut buf = [0u8; MAX_FRAME_LEN];
        let n = a.seal(&msg, &mut buf).unwrap();
        let mut seen = None;
        let got = b.open_latest(&buf[..n], |h, m| {
            seen = Some((h.sender, h.counter(), *m));
            false
        });
        assert_eq!(got, Err(Error::Unwanted));
        assert_eq!(seen, Some((3, 0, msg)));
        // No window: the same frame opens twice (the caller refuses what is not newer).
        for _ in 0..2 {
            let (h, m) = b.open_latest(&buf[..n], |_, _| true).unwrap();
            assert_eq!((h.sender, h.counter(), m), (3, 0, msg));
        }
        // Nor is it the replay window's: open_from still takes it once.
        b.open_from(&buf[..n], |_| true).unwrap();
        // A forged tag (CRC fixed up) is refused, after `wanted`.
        buf[n - CRC_LEN - 1] ^= 1;
        let crc = crc16(&buf[..n - CRC_LEN]).to_le_bytes();
        buf[n - CRC_LEN..n].copy_from_slice(&crc);
        assert_eq!(b.open_latest(&buf[..n], |_, _| true), Err(Error::BadTag));
        // Our own frames are refused.
        let n = b.seal(&msg, &mut buf).unwrap();
        assert_eq!(b.open_latest(&buf[..n], |_, _| true), Err(Error::Replayed));
        // Damage is an integrity error, never a panic, at every length.
        for len in 0..n {
            assert!(b.open_latest(&buf[..len], |_, _| true).is_err());
        }
    }

    #[test]
    fn peer_table_is_bounded() {
        let mut w = ReplayWindow::new();
        for s in 0..MAX_PEERS as u8 {
            w.commit(&h(s + 1, 0, 0));
        }
        assert_eq!(w.check(&h(200, 0, 0)), Err(Error::TooManyPeers));
        w.forget(3);
        w.check(&h(200, 0, 0)).unwrap();
    }
}
