//! Identifiers. Widths match the wire format so that a value that fits the type fits the link.

use serde::{Deserialize, Serialize};
use std::fmt;

/// A mission as the ground station knows it (one search, one key).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(transparent)]
pub struct MissionId(pub u32);

/// A drone within a mission. It is part of every packet header and of the AEAD nonce.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(transparent)]
pub struct DroneId(pub u16);

/// A detection candidate, numbered by the drone that found it. Re-samples of the same place keep
/// the id and count up the sample index.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(transparent)]
pub struct DetectionId(pub u16);

/// A cell of the search grid: `row * cols + col`, row 0 at the south edge.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(transparent)]
pub struct CellId(pub u16);

impl CellId {
    /// Wire value meaning "no cell" (e.g. while in transit).
    pub const NONE: u16 = u16::MAX;
}

/// Which way a packet travels. Part of the nonce, so the two directions never share one.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Direction {
    /// Drone to ground (Iridium mobile-originated, at most 340 bytes).
    Downlink,
    /// Ground to drone (Iridium mobile-terminated, at most 270 bytes).
    Uplink,
}

impl Direction {
    pub fn opposite(self) -> Self {
        match self {
            Direction::Downlink => Direction::Uplink,
            Direction::Uplink => Direction::Downlink,
        }
    }
}

macro_rules! display_inner {
    ($($t:ty),*) => {$(
        impl fmt::Display for $t {
            fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                self.0.fmt(f)
            }
        }
    )*};
}
display_inner!(MissionId, DroneId, DetectionId, CellId);
