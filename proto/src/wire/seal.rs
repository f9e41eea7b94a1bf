//! Authentication of every packet with a per-mission 256-bit key, ChaCha20-Poly1305 (RFC 8439)
//! from RustCrypto.
//!
//! The 96-bit nonce is `drone (u16 LE) | direction (0 down, 1 up) | 0 | seq (u64 LE)`: it is never
//! sent, and it never repeats under one key as long as each sender's sequence number only grows,
//! which [`Sealer`] enforces (its next number must be persisted by the caller before use).
//! Receivers keep a replay window per drone ([`ReplayWindow`]) and check, in this order:
//! length, version, kind, direction, authentication tag, replay, body. Every rejection is typed
//! and counted ([`RejectCounts`]).

use super::{EncodeError, HEADER_LEN, Header, Kind, Message, OVERHEAD, TAG_LEN, VERSION, max_packet};
use crate::ids::{Direction, DroneId};
use chacha20poly1305::aead::{AeadInPlace, KeyInit};
use chacha20poly1305::{ChaCha20Poly1305, Key, Nonce, Tag};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::fmt;

/// A mission's shared secret. Debug output never shows it.
#[derive(Clone, PartialEq, Eq)]
pub struct MissionKey([u8; 32]);

impl MissionKey {
    pub fn from_bytes(bytes: [u8; 32]) -> Self {
        MissionKey(bytes)
    }

    pub fn as_bytes(&self) -> &[u8; 32] {
        &self.0
    }

    /// Parses 64 hex digits (the form keys take in config files and on the command line).
    pub fn from_hex(s: &str) -> Result<Self, String> {
        let s = s.trim();
        if s.len() != 64 || !s.is_ascii() {
            return Err(format!("a mission key is 64 hex digits, got {} characters", s.len()));
        }
        let mut k = [0u8; 32];
        for (i, b) in k.iter_mut().enumerate() {
            *b = u8::from_str_radix(&s[2 * i..2 * i + 2], 16).map_err(|_| "mission key is not hex".to_string())?;
        }
        Ok(MissionKey(k))
    }

    pub fn to_hex(&self) -> String {
        self.0.iter().map(|b| format!("{b:02x}")).collect()
    }

    fn cipher(&self) -> ChaCha20Poly1305 {
        ChaCha20Poly1305::new(Key::from_slice(&self.0))
    }
}

impl fmt::Debug for MissionKey {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("MissionKey(..)")
    }
}

fn nonce(drone: DroneId, direction: Direction, seq: u32) -> Nonce {
    let mut n = [0u8; 12];
    n[0..2].copy_from_slice(&drone.0.to_le_bytes());
    n[2] = match direction {
        Direction::Downlink => 0,
        Direction::Uplink => 1,
    };
    n[4..12].copy_from_slice(&u64::from(seq).to_le_bytes());
    *Nonce::from_slice(&n)
}

/// A packet ready for the transport.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Sealed {
    pub seq: u32,
    pub kind: Kind,
    pub bytes: Vec<u8>,
}

/// Seals messages for one (drone, direction) under one mission key.
pub struct Sealer {
    cipher: ChaCha20Poly1305,
    drone: DroneId,
    direction: Direction,
    next_seq: u32,
}

impl fmt::Debug for Sealer {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Sealer")
            .field("drone", &self.drone)
            .field("direction", &self.direction)
            .field("next_seq", &self.next_seq)
            .finish_non_exhaustive()
    }
}

impl Sealer {
    /// `next_seq` is the first sequence number to use (1 for a fresh key). After a restart pass
    /// the persisted value: reusing a number under the same key would reuse a nonce.
    pub fn new(key: &MissionKey, drone: DroneId, direction: Direction, next_seq: u32) -> Self {
        Sealer { cipher: key.cipher(), drone, direction, next_seq: next_seq.max(1) }
    }

    /// The sequence number the next packet will get.
    pub fn next_seq(&self) -> u32 {
        self.next_seq
    }

    pub fn drone(&self) -> DroneId {
        self.drone
    }

    /// Encodes, checks the size limit of the message kind, encrypts and authenticates.
    pub fn seal(&mut self, msg: &Message) -> Result<Sealed, EncodeError> {
        let kind = msg.kind();
        if !kind.allowed(self.direction) {
            return Err(EncodeError::WrongDirection { kind: kind.name(), direction: self.direction });
        }
        if self.next_seq == u32::MAX {
            return Err(EncodeError::SequenceExhausted);
        }
        let body = msg.encode_body()?;
        let len = body.len() + OVERHEAD;
        let max = kind.max_packet(self.direction);
        if len > max {
            return Err(EncodeError::TooLarge { kind: kind.name(), len, max });
        }
        let seq = self.next_seq;
        let header = Header { version: VERSION, kind, direction: self.direction, drone: self.drone, seq };
        let hb = header.to_bytes();
        let mut bytes = Vec::with_capacity(len);
        bytes.extend_from_slice(&hb);
        bytes.extend_from_slice(&body);
        let tag = self
            .cipher
            .encrypt_in_place_detached(&nonce(self.drone, self.direction, seq), &hb, &mut bytes[HEADER_LEN..])
            .map_err(|_| EncodeError::Invalid("encryption failed".into()))?;
        bytes.extend_from_slice(&tag);
        self.next_seq += 1;
        Ok(Sealed { seq, kind, bytes })
    }
}

/// Why a received packet was dropped.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum OpenError {
    #[error("packet of {len} bytes is shorter than header and tag")]
    Truncated { len: usize },
    #[error("packet of {len} bytes exceeds the {max}-byte limit")]
    Oversize { len: usize, max: usize },
    #[error("unknown format version {0}")]
    UnknownVersion(u8),
    #[error("unknown message kind {0}")]
    UnknownKind(u8),
    #[error("{kind:?} packet travelling {direction:?} is not accepted here")]
    WrongDirection { kind: Kind, direction: Direction },
    #[error("authentication failed (forged, corrupted, or sealed under another mission key)")]
    Forged,
    #[error("replay of sequence number {seq} from drone {drone}")]
    Replay { drone: DroneId, seq: u32 },
    #[error("authentic packet with a malformed body")]
    Malformed,
}

/// Counts of dropped packets by reason, for link statistics.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct RejectCounts {
    pub truncated: u64,
    pub oversize: u64,
    pub unknown_version: u64,
    pub unknown_kind: u64,
    pub wrong_direction: u64,
    pub forged: u64,
    pub replayed: u64,
    pub malformed: u64,
}

impl RejectCounts {
    fn count(&mut self, e: &OpenError) {
        let c = match e {
            OpenError::Truncated { .. } => &mut self.truncated,
            OpenError::Oversize { .. } => &mut self.oversize,
            OpenError::UnknownVersion(_) => &mut self.unknown_version,
            OpenError::UnknownKind(_) => &mut self.unknown_kind,
            OpenError::WrongDirection { .. } => &mut self.wrong_direction,
            OpenError::Forged => &mut self.forged,
            OpenError::Replay { .. } => &mut self.replayed,
            OpenError::Malformed => &mut self.malformed,
        };
        *c += 1;
    }

    pub fn total(&self) -> u64 {
        self.truncated
            + self.oversize
            + self.unknown_version
            + self.unknown_kind
            + self.wrong_direction
            + self.forged
            + self.replayed
            + self.malformed
    }
}

/// Sliding window over sequence numbers (RFC 6479 style bitmap ring). Numbers more than
/// `size` below the highest seen are treated as replays: the window must cover the spread of
/// sequence numbers the sender may have in flight (its outbox sends by priority, not in order).
#[derive(Debug, Clone)]
pub struct ReplayWindow {
    top: u32,
    bits: Vec<u64>,
}

/// Default window: 8192 numbers (1 KiB per drone), more than an SBD outbox holds in flight.
pub const DEFAULT_WINDOW: u32 = 8192;

impl ReplayWindow {
    /// `size` is rounded up to a multiple of 64.
    pub fn new(size: u32) -> Self {
        ReplayWindow { top: 0, bits: vec![0; size.div_ceil(64).max(1) as usize] }
    }

    fn size(&self) -> u32 {
        self.bits.len() as u32 * 64
    }

    fn slot(&self, seq: u32) -> (usize, u64) {
        let i = seq % self.size();
        ((i / 64) as usize, 1u64 << (i % 64))
    }

    /// Whether `seq` has been seen or fallen out of the window (0 is never valid).
    pub fn is_replay(&self, seq: u32) -> bool {
        if seq == 0 {
            return true;
        }
        if seq > self.top {
            return false;
        }
        if self.top - seq >= self.size() {
            return true;
        }
        let (w, b) = self.slot(seq);
        self.bits[w] & b != 0
    }

    /// Marks `seq` seen (call only for authentic packets).
    pub fn mark(&mut self, seq: u32) {
        if seq == 0 {
            return;
        }
        if seq > self.top {
            let advance = seq - self.top;
            if advance >= self.size() {
                self.bits.iter_mut().for_each(|w| *w = 0);
            } else {
                for s in self.top + 1..=seq {
                    let (w, b) = self.slot(s);
                    self.bits[w] &= !b;
                }
            }
            self.top = seq;
        } else if self.top - seq >= self.size() {
            return;
        }
        let (w, b) = self.slot(seq);
        self.bits[w] |= b;
    }

    pub fn highest(&self) -> u32 {
        self.top
    }
}

/// An authentic, fresh packet.
#[derive(Debug, Clone, PartialEq)]
pub struct Opened {
    pub header: Header,
    pub message: Message,
}

/// Opens packets travelling in one direction under one mission key, from any drone of the
/// mission, with a replay window per drone.
pub struct Opener {
    cipher: ChaCha20Poly1305,
    direction: Direction,
    window: u32,
    windows: BTreeMap<DroneId, ReplayWindow>,
    counts: RejectCounts,
}

impl fmt::Debug for Opener {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Opener")
            .field("direction", &self.direction)
            .field("drones", &self.windows.len())
            .field("counts", &self.counts)
            .finish_non_exhaustive()
    }
}

impl Opener {
    /// Accepts packets travelling `direction` (the ground opens `Downlink`, the drone `Uplink`).
    pub fn new(key: &MissionKey, direction: Direction) -> Self {
        Self::with_window(key, direction, DEFAULT_WINDOW)
    }

    pub fn with_window(key: &MissionKey, direction: Direction, window: u32) -> Self {
        Opener { cipher: key.cipher(), direction, window, windows: BTreeMap::new(), counts: RejectCounts::default() }
    }

    pub fn direction(&self) -> Direction {
        self.direction
    }

    pub fn counts(&self) -> RejectCounts {
        self.counts
    }

    /// Restores replay state after a restart, from the sequence numbers a store committed.
    pub fn mark_seen(&mut self, drone: DroneId, seq: u32) {
        let window = self.window;
        self.windows.entry(drone).or_insert_with(|| ReplayWindow::new(window)).mark(seq);
    }

    /// Checks and decrypts a packet. Errors are counted; see [`OpenError`] for each reason.
    pub fn open(&mut self, packet: &[u8]) -> Result<Opened, OpenError> {
        let r = self.open_inner(packet);
        if let Err(e) = &r {
            self.counts.count(e);
        }
        r
    }

    fn open_inner(&mut self, packet: &[u8]) -> Result<Opened, OpenError> {
        let max = max_packet(self.direction);
        if packet.len() > max {
            return Err(OpenError::Oversize { len: packet.len(), max });
        }
        let header = Header::parse(packet)?;
        if header.direction != self.direction || !header.kind.allowed(header.direction) {
            return Err(OpenError::WrongDirection { kind: header.kind, direction: header.direction });
        }
        if packet.len() > header.kind.max_packet(header.direction) {
            return Err(OpenError::Oversize { len: packet.len(), max: header.kind.max_packet(header.direction) });
        }
        let (aad, rest) = packet.split_at(HEADER_LEN);
        let (ct, tag) = rest.split_at(rest.len() - TAG_LEN);
        let mut body = ct.to_vec();
        self.cipher
            .decrypt_in_place_detached(
                &nonce(header.drone, header.direction, header.seq),
                aad,
                &mut body,
                Tag::from_slice(tag),
            )
            .map_err(|_| OpenError::Forged)?;
        let window = self.window;
        let w = self.windows.entry(header.drone).or_insert_with(|| ReplayWindow::new(window));
        if w.is_replay(header.seq) {
            return Err(OpenError::Replay { drone: header.drone, seq: header.seq });
        }
        let message = Message::decode_body(header.kind, &body).map_err(|_| OpenError::Malformed)?;
        // Marked only once fully valid, so a malformed body cannot burn a sequence number.
        w.mark(header.seq);
        Ok(Opened { header, message })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn window_edges() {
        let mut w = ReplayWindow::new(128);
        assert!(w.is_replay(0));
        assert!(!w.is_replay(5));
        w.mark(5);
        assert!(w.is_replay(5));
        assert!(!w.is_replay(4));
        w.mark(200);
        assert!(w.is_replay(5), "fell out of the window");
        assert!(!w.is_replay(100));
        assert!(w.is_replay(72), "200 - 128 = 72 is just outside");
        assert!(!w.is_replay(73));
        w.mark(73);
        assert!(w.is_replay(73));
        w.mark(100_000);
        assert!(!w.is_replay(99_999) && w.is_replay(100_000));
    }

    #[test]
    fn key_hex() {
        let k = MissionKey::from_bytes([0xab; 32]);
        assert_eq!(MissionKey::from_hex(&k.to_hex()).unwrap(), k);
        assert!(MissionKey::from_hex("abc").is_err());
        assert!(MissionKey::from_hex(&"zz".repeat(32)).is_err());
        assert_eq!(format!("{k:?}"), "MissionKey(..)");
    }
}
