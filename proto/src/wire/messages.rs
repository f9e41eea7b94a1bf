//! Downlink messages other than evidence. Fields hold the exact wire integers (so a round trip is
//! lossless and golden vectors are stable); constructors and accessors convert to SI units.

use super::fix;
use super::{EncodeError, quant};
use crate::geo::Enu;
use crate::ids::{CellId, DetectionId};
use crate::mission::{DetectionState, StopReason};
use serde::{Deserialize, Serialize};

/// The agent's verdict on a detection at the time of the alert.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Verdict {
    Candidate,
    Confirmed,
    Rejected,
}

impl From<Verdict> for DetectionState {
    fn from(v: Verdict) -> Self {
        match v {
            Verdict::Candidate => DetectionState::Candidate,
            Verdict::Confirmed => DetectionState::Confirmed,
            Verdict::Rejected => DetectionState::Rejected,
        }
    }
}

/// One detection, in 25 body bytes: 49 bytes sealed whatever the values, one Iridium credit.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Alert {
    #[serde(with = "fix")]
    pub detection: u16,
    /// 0 for the first sighting, n for the n-th re-sample of the same detection.
    pub sample: u8,
    pub verdict: Verdict,
    /// Mission time, deciseconds.
    #[serde(with = "fix")]
    pub time_ds: u32,
    /// Position of the detection in the mission frame, decimetres.
    #[serde(with = "super::i24")]
    pub east_dm: i32,
    #[serde(with = "super::i24")]
    pub north_dm: i32,
    #[serde(with = "fix")]
    pub up_dm: i16,
    /// 0..65535 for confidence 0..1.
    #[serde(with = "fix")]
    pub confidence: u16,
    /// Box size in integral-image pixels.
    #[serde(with = "fix")]
    pub box_w: u16,
    #[serde(with = "fix")]
    pub box_h: u16,
    /// Frames integrated into the image the detection was made in.
    pub frames: u8,
    #[serde(with = "fix")]
    pub cell: u16,
}

/// An alert in SI units, for building one.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AlertInfo {
    pub detection: DetectionId,
    pub sample: u8,
    pub verdict: Verdict,
    pub time_s: f64,
    pub position: Enu,
    pub confidence: f32,
    pub box_w: f32,
    pub box_h: f32,
    pub frames: u8,
    pub cell: Option<CellId>,
}

impl Alert {
    /// Quantises an alert; fails only for positions beyond ±838 km / heights beyond ±3.2 km.
    pub fn new(a: &AlertInfo) -> Result<Alert, EncodeError> {
        let out = |what: &str| EncodeError::Invalid(format!("alert {what} out of the wire range"));
        Ok(Alert {
            detection: a.detection.0,
            sample: a.sample,
            verdict: a.verdict,
            time_ds: quant::deciseconds(a.time_s),
            east_dm: quant::dm24(a.position.e).ok_or_else(|| out("east"))?,
            north_dm: quant::dm24(a.position.n).ok_or_else(|| out("north"))?,
            up_dm: quant::dm16(a.position.u).ok_or_else(|| out("height"))?,
            confidence: quant::confidence(a.confidence),
            box_w: a.box_w.max(0.0).round().min(65535.0) as u16,
            box_h: a.box_h.max(0.0).round().min(65535.0) as u16,
            frames: a.frames,
            cell: a.cell.map_or(CellId::NONE, |c| c.0),
        })
    }

    pub fn info(&self) -> AlertInfo {
        AlertInfo {
            detection: DetectionId(self.detection),
            sample: self.sample,
            verdict: self.verdict,
            time_s: quant::from_deciseconds(self.time_ds),
            position: self.position(),
            confidence: quant::from_confidence(self.confidence),
            box_w: f32::from(self.box_w),
            box_h: f32::from(self.box_h),
            frames: self.frames,
            cell: (self.cell != CellId::NONE).then_some(CellId(self.cell)),
        }
    }

    pub fn position(&self) -> Enu {
        Enu::new(
            quant::from_dm(self.east_dm.into()),
            quant::from_dm(self.north_dm.into()),
            quant::from_dm(self.up_dm.into()),
        )
    }
}

/// Bits per thumbnail pixel.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ThumbDepth {
    Four,
    Eight,
}

/// Largest thumbnail pixel payload that keeps an `AlertThumb` within one SBD message.
pub const THUMB_MAX_BYTES: usize = 296;

/// A small quantised crop of the integral image around a detection, in one SBD message:
/// up to 17x17 pixels at 8 bits or 24x24 at 4 bits.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AlertThumb {
    #[serde(with = "fix")]
    pub detection: u16,
    pub sample: u8,
    pub width: u8,
    pub height: u8,
    pub depth: ThumbDepth,
    /// Integral-image values mapped to the lowest and highest code.
    pub lo: f32,
    pub hi: f32,
    /// Row-major codes; at 4 bits two pixels a byte, the first in the high nibble.
    #[serde(with = "serde_bytes")]
    pub pixels: Vec<u8>,
}

impl AlertThumb {
    /// Quantises a row-major crop. Uses 8 bits when the crop fits, else 4 bits; fails when even
    /// 4 bits do not fit (the caller should downsample first).
    pub fn quantise(
        detection: DetectionId,
        sample: u8,
        width: u8,
        height: u8,
        values: &[f32],
    ) -> Result<Self, EncodeError> {
        let n = usize::from(width) * usize::from(height);
        if values.len() != n || n == 0 {
            return Err(EncodeError::Invalid(format!("thumbnail has {} values for {width}x{height}", values.len())));
        }
        let depth = if n <= THUMB_MAX_BYTES {
            ThumbDepth::Eight
        } else if n.div_ceil(2) <= THUMB_MAX_BYTES {
            ThumbDepth::Four
        } else {
            return Err(EncodeError::Invalid(format!("thumbnail {width}x{height} does not fit one message")));
        };
        let finite = values.iter().copied().filter(|v| v.is_finite());
        let lo = finite.clone().fold(f32::INFINITY, f32::min);
        let hi = finite.fold(f32::NEG_INFINITY, f32::max);
        let (lo, hi) = if lo.is_finite() { (lo, hi) } else { (0.0, 0.0) };
        let levels = if depth == ThumbDepth::Eight { 255.0 } else { 15.0 };
        let code = |v: f32| -> u8 {
            if !v.is_finite() || hi <= lo { 0 } else { (((v - lo) / (hi - lo)).clamp(0.0, 1.0) * levels).round() as u8 }
        };
        let pixels = match depth {
            ThumbDepth::Eight => values.iter().map(|v| code(*v)).collect(),
            ThumbDepth::Four => values.chunks(2).map(|p| code(p[0]) << 4 | p.get(1).map_or(0, |v| code(*v))).collect(),
        };
        Ok(AlertThumb { detection: detection.0, sample, width, height, depth, lo, hi, pixels })
    }

    /// The crop back in integral-image units, row-major; `None` if the pixel payload is short.
    pub fn values(&self) -> Option<Vec<f32>> {
        let n = usize::from(self.width) * usize::from(self.height);
        let (levels, codes): (f32, Vec<u8>) = match self.depth {
            ThumbDepth::Eight => (255.0, self.pixels.clone()),
            ThumbDepth::Four => (15.0, self.pixels.iter().flat_map(|b| [b >> 4, b & 0x0f]).collect()),
        };
        if codes.len() < n {
            return None;
        }
        Some(codes[..n].iter().map(|c| self.lo + f32::from(*c) / levels * (self.hi - self.lo)).collect())
    }
}

/// What the vehicle is doing.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FlightMode {
    /// No search under way: not begun, or over (the vehicle then holds where the agent left
    /// it: home, after a flight home).
    Idle,
    Transit,
    Scanning,
    Resampling,
    Paused,
    /// The search is over and the drone flies home.
    ReturnHome,
    Landed,
    /// The pilot took over (vehicle left guided mode); the agent only watches.
    Manual,
    /// Climbing from the ground to the search height (last, so that the wire's numbers of
    /// the modes before it stay what they were).
    TakingOff,
}

/// A slice of the scanned-cells bitmap: bit i (LSB first) of `bits` is cell `first_cell + i`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct CoverageChunk {
    pub first_cell: u16,
    pub total_cells: u16,
    #[serde(with = "serde_bytes")]
    pub bits: Vec<u8>,
}

/// Cells of coverage one `Status` carries (the rest goes into further `Status` messages).
pub const COVERAGE_CELLS_PER_STATUS: usize = 2048;

/// Drone telemetry and progress.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Status {
    #[serde(with = "fix")]
    pub time_ds: u32,
    #[serde(with = "super::i24")]
    pub east_dm: i32,
    #[serde(with = "super::i24")]
    pub north_dm: i32,
    #[serde(with = "fix")]
    pub up_dm: i16,
    /// Height above ground, decimetres.
    #[serde(with = "fix")]
    pub agl_dm: u16,
    /// Heading, 0..65535 for 0..2π clockwise from north.
    #[serde(with = "fix")]
    pub heading: u16,
    /// Battery percentage, 255 when unknown.
    pub battery_pct: u8,
    pub mode: FlightMode,
    /// Cell being scanned; in transit, the cell flown to (the plan); `CellId::NONE` for none.
    #[serde(with = "fix")]
    pub cell: u16,
    /// Distance flown, decimetres.
    pub distance_dm: u32,
    pub frames: u32,
    pub detections: u16,
    pub confirmed: u16,
    pub coverage: CoverageChunk,
}

/// The search is over, and why: sent once when the agent stops searching, before it flies
/// home, so that the command post learns why the drone comes back (a message of its own, not
/// a field of [`Status`], so that status bytes stay what they were).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Ended {
    /// Mission time, as [`Status::time_ds`].
    #[serde(with = "fix")]
    pub time_ds: u32,
    pub reason: StopReason,
}

impl Status {
    /// Splits a coverage bitmap (one bool per cell) over as many `Status` messages as needed,
    /// each a copy of `telemetry` with its slice of the bitmap.
    pub fn with_coverage(telemetry: &Status, scanned: &[bool]) -> Vec<Status> {
        let total = scanned.len().min(usize::from(u16::MAX)) as u16;
        let scanned = &scanned[..usize::from(total)];
        let mut out: Vec<Status> = scanned
            .chunks(COVERAGE_CELLS_PER_STATUS)
            .enumerate()
            .map(|(i, cells)| {
                let mut s = telemetry.clone();
                s.coverage = CoverageChunk {
                    first_cell: (i * COVERAGE_CELLS_PER_STATUS) as u16,
                    total_cells: total,
                    bits: pack_bits(cells),
                };
                s
            })
            .collect();
        if out.is_empty() {
            let mut s = telemetry.clone();
            s.coverage = CoverageChunk { first_cell: 0, total_cells: 0, bits: Vec::new() };
            out.push(s);
        }
        out
    }

    pub fn position(&self) -> Enu {
        Enu::new(
            quant::from_dm(self.east_dm.into()),
            quant::from_dm(self.north_dm.into()),
            quant::from_dm(self.up_dm.into()),
        )
    }
}

impl CoverageChunk {
    /// Applies this chunk to a full per-cell bitmap; cells beyond either length are ignored.
    pub fn apply(&self, scanned: &mut [bool]) {
        let first = usize::from(self.first_cell);
        for (i, cell) in scanned.iter_mut().enumerate().skip(first).take(self.bits.len() * 8) {
            let j = i - first;
            *cell = self.bits[j / 8] >> (j % 8) & 1 == 1;
        }
    }
}

fn pack_bits(cells: &[bool]) -> Vec<u8> {
    let mut bits = vec![0u8; cells.len().div_ceil(8)];
    for (i, _) in cells.iter().enumerate().filter(|(_, c)| **c) {
        bits[i / 8] |= 1 << (i % 8);
    }
    bits
}
