//! The binary wire format of the drone <-> ground link.
//!
//! Designed for Iridium SBD: a mobile-originated (downlink) message carries at most 340 bytes, a
//! mobile-terminated (uplink) one at most 270, and both are billed per 50-byte credit. Every packet:
//!
//! ```text
//! 0        1        2..4      4..8      8..len-16     len-16..len
//! version  kind     drone     seq       body          Poly1305 tag
//! (=1)     b7 = dir u16 LE    u32 LE    (ChaCha20)    (16 bytes)
//! ```
//!
//! The 8-byte header is authenticated as associated data; the body is a postcard encoding of the
//! message, encrypted. The nonce is derived from (drone, direction, seq) and never sent (see
//! [`seal`]). An [`Alert`] is 49 bytes on the wire whatever its values, so it
//! fits one 50-byte credit.

pub mod ack;
pub mod evidence;
mod fix;
pub(crate) mod i24;
pub mod messages;
pub mod priors;
pub mod quant;
pub mod samples;
pub mod seal;

use crate::ids::{Direction, DroneId};
use crate::mission::MissionCommand;
pub use ack::{Ack, AckRange, MAX_ACK_RANGES};
pub use evidence::{EvidenceBundle, EvidenceFragment, EvidenceFrame, Reassembler};
pub use messages::{Alert, AlertThumb, CoverageChunk, Ended, FlightMode, Status, ThumbDepth, Verdict};
pub use priors::{PriorsAssembler, PriorsChunk, WireGrid};
pub use seal::{MissionKey, OpenError, Opened, Opener, RejectCounts, ReplayWindow, Sealed, Sealer};

/// Format version in the first byte of every packet.
pub const VERSION: u8 = 1;
pub const HEADER_LEN: usize = 8;
pub const TAG_LEN: usize = 16;
/// Bytes every packet spends on header and authentication.
pub const OVERHEAD: usize = HEADER_LEN + TAG_LEN;
/// Iridium SBD mobile-originated limit (drone -> ground).
pub const DOWNLINK_MAX: usize = 340;
/// Iridium SBD mobile-terminated limit (ground -> drone).
pub const UPLINK_MAX: usize = 270;
/// Iridium bills per started 50-byte credit; an alert must fit one.
pub const CREDIT: usize = 50;
pub const ALERT_MAX: usize = CREDIT;

/// Largest sealed packet in a direction.
pub fn max_packet(direction: Direction) -> usize {
    match direction {
        Direction::Downlink => DOWNLINK_MAX,
        Direction::Uplink => UPLINK_MAX,
    }
}

/// Iridium credits a packet of `len` bytes costs.
pub fn credits(len: usize) -> usize {
    len.div_ceil(CREDIT)
}

/// Message kinds; the code is the low 7 bits of the header's second byte.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
#[repr(u8)]
pub enum Kind {
    Alert = 1,
    AlertThumb = 2,
    Evidence = 3,
    Status = 4,
    Priors = 5,
    Command = 6,
    Ack = 7,
    /// Added after the first release: peers that predate it refuse it as an unknown kind.
    Ended = 8,
}

impl Kind {
    pub const ALL: [Kind; 8] = [
        Kind::Alert,
        Kind::AlertThumb,
        Kind::Evidence,
        Kind::Status,
        Kind::Priors,
        Kind::Command,
        Kind::Ack,
        Kind::Ended,
    ];

    pub fn from_code(code: u8) -> Option<Kind> {
        Kind::ALL.into_iter().find(|k| *k as u8 == code)
    }

    /// Whether this kind may travel in `direction` (acks go both ways).
    pub fn allowed(self, direction: Direction) -> bool {
        match self {
            Kind::Alert | Kind::AlertThumb | Kind::Evidence | Kind::Status | Kind::Ended => {
                direction == Direction::Downlink
            }
            Kind::Priors | Kind::Command => direction == Direction::Uplink,
            Kind::Ack => true,
        }
    }

    /// Largest sealed packet of this kind.
    pub fn max_packet(self, direction: Direction) -> usize {
        match self {
            Kind::Alert => ALERT_MAX,
            _ => max_packet(direction),
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Kind::Alert => "Alert",
            Kind::AlertThumb => "AlertThumb",
            Kind::Evidence => "Evidence",
            Kind::Status => "Status",
            Kind::Priors => "Priors",
            Kind::Command => "Command",
            Kind::Ack => "Ack",
            Kind::Ended => "Ended",
        }
    }
}

/// The plaintext header, authenticated as associated data.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct Header {
    pub version: u8,
    pub kind: Kind,
    pub direction: Direction,
    pub drone: DroneId,
    pub seq: u32,
}

impl Header {
    pub fn to_bytes(&self) -> [u8; HEADER_LEN] {
        let mut b = [0u8; HEADER_LEN];
        b[0] = self.version;
        b[1] = self.kind as u8 | if self.direction == Direction::Uplink { 0x80 } else { 0 };
        b[2..4].copy_from_slice(&self.drone.0.to_le_bytes());
        b[4..8].copy_from_slice(&self.seq.to_le_bytes());
        b
    }

    /// Parses the header of a packet, checking version and kind but nothing that needs the key.
    pub fn parse(bytes: &[u8]) -> Result<Header, OpenError> {
        if bytes.len() < OVERHEAD {
            return Err(OpenError::Truncated { len: bytes.len() });
        }
        if bytes[0] != VERSION {
            return Err(OpenError::UnknownVersion(bytes[0]));
        }
        let kind = Kind::from_code(bytes[1] & 0x7f).ok_or(OpenError::UnknownKind(bytes[1] & 0x7f))?;
        let direction = if bytes[1] & 0x80 != 0 { Direction::Uplink } else { Direction::Downlink };
        Ok(Header {
            version: bytes[0],
            kind,
            direction,
            drone: DroneId(u16::from_le_bytes([bytes[2], bytes[3]])),
            seq: u32::from_le_bytes([bytes[4], bytes[5], bytes[6], bytes[7]]),
        })
    }
}

/// Every message of the link. `Serialize` is for JSON views (logs, inspection); the wire
/// encoding is [`Message::encode_body`].
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
#[serde(tag = "kind", content = "body", rename_all = "snake_case")]
pub enum Message {
    Alert(Alert),
    AlertThumb(AlertThumb),
    Evidence(EvidenceFragment),
    Status(Status),
    Priors(PriorsChunk),
    Command(MissionCommand),
    Ack(Ack),
    Ended(Ended),
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum EncodeError {
    #[error("{kind} message would be {len} bytes sealed, over its limit of {max}")]
    TooLarge { kind: &'static str, len: usize, max: usize },
    #[error("{kind} messages cannot be sent {direction:?}")]
    WrongDirection { kind: &'static str, direction: Direction },
    #[error("value out of range for the wire format: {0}")]
    Body(postcard::Error),
    #[error("sequence numbers exhausted for this key: start a new mission key")]
    SequenceExhausted,
    #[error("{0}")]
    Invalid(String),
}

impl Message {
    pub fn kind(&self) -> Kind {
        match self {
            Message::Alert(_) => Kind::Alert,
            Message::AlertThumb(_) => Kind::AlertThumb,
            Message::Evidence(_) => Kind::Evidence,
            Message::Status(_) => Kind::Status,
            Message::Priors(_) => Kind::Priors,
            Message::Command(_) => Kind::Command,
            Message::Ack(_) => Kind::Ack,
            Message::Ended(_) => Kind::Ended,
        }
    }

    /// The postcard body, before encryption.
    pub fn encode_body(&self) -> Result<Vec<u8>, EncodeError> {
        let r = match self {
            Message::Alert(m) => postcard::to_allocvec(m),
            Message::AlertThumb(m) => postcard::to_allocvec(m),
            Message::Evidence(m) => postcard::to_allocvec(m),
            Message::Status(m) => postcard::to_allocvec(m),
            Message::Priors(m) => postcard::to_allocvec(m),
            Message::Command(m) => postcard::to_allocvec(m),
            Message::Ack(m) => postcard::to_allocvec(m),
            Message::Ended(m) => postcard::to_allocvec(m),
        };
        r.map_err(EncodeError::Body)
    }

    /// Decodes a body; the whole input must be used (trailing bytes are an error).
    pub fn decode_body(kind: Kind, body: &[u8]) -> Result<Message, postcard::Error> {
        fn whole<'a, T: serde::Deserialize<'a>>(b: &'a [u8]) -> Result<T, postcard::Error> {
            let (v, rest) = postcard::take_from_bytes(b)?;
            if rest.is_empty() { Ok(v) } else { Err(postcard::Error::DeserializeBadEncoding) }
        }
        Ok(match kind {
            Kind::Alert => Message::Alert(whole(body)?),
            Kind::AlertThumb => Message::AlertThumb(whole(body)?),
            Kind::Evidence => Message::Evidence(whole(body)?),
            Kind::Status => Message::Status(whole(body)?),
            Kind::Priors => Message::Priors(whole(body)?),
            Kind::Command => Message::Command(whole(body)?),
            Kind::Ack => Message::Ack(whole(body)?),
            Kind::Ended => Message::Ended(whole(body)?),
        })
    }

    /// Bytes this message takes on the wire once sealed.
    pub fn sealed_len(&self) -> Result<usize, EncodeError> {
        Ok(self.encode_body()?.len() + OVERHEAD)
    }
}
