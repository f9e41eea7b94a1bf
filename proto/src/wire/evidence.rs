//! Evidence for registration enhancement on the ground: per-frame crops of the raw frames around
//! a detection with the poses the drone used, fragmented into SBD-sized pieces that reassemble
//! in any order.
//!
//! A bundle goes as its postcard bytes in a zlib stream (`miniz_oxide`): thermal crops of 8-bit
//! codes deflate to 2.1-2.8x fewer bytes (`scripts/bench.sh link`, simulated findings), and
//! evidence is most of what a drone sends. A bundle that is not a zlib stream is read as bare
//! postcard bytes, what drones sent and grounds stored before the compression.

use super::EncodeError;
use super::fix;
use serde::{Deserialize, Serialize};

/// Data bytes per fragment; with its header a fragment stays within one 340-byte SBD message.
pub const FRAGMENT_DATA_MAX: usize = 296;
/// Largest bundle accepted, compressed and inflated alike (30 frames of 96x96 8-bit crops fit
/// with room to spare).
pub const BUNDLE_MAX_BYTES: usize = 512 * 1024;
/// The zlib level: the best, as a bundle is compressed once per finding (the flight's 96-pixel
/// crops of 30 frames in 40-57 ms, `scripts/bench.sh link`) and every byte saved is link time.
const ZLIB_LEVEL: u8 = 9;
/// Most frames a bundle may hold.
pub const BUNDLE_MAX_FRAMES: usize = 255;

/// One frame's view of the region around a detection.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EvidenceFrame {
    /// Mission time of the frame, deciseconds.
    pub time_ds: u32,
    /// Camera centre in the mission frame, centimetres (the pose the drone used).
    pub position_cm: [i32; 3],
    /// Camera-to-world rotation (ENU) as a unit quaternion (w, x, y, z), each * 32767.
    pub rotation: [i16; 4],
    /// Top-left of the crop in the frame's (undistorted) pixel grid.
    pub crop_x: i16,
    pub crop_y: i16,
    /// Frame values mapped to code 0 and 255.
    pub lo: f32,
    pub hi: f32,
    /// `roi_w * roi_h` codes, row-major.
    #[serde(with = "serde_bytes")]
    pub pixels: Vec<u8>,
}

/// Everything the ground needs to re-integrate a detection's region with refined poses.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EvidenceBundle {
    pub detection: u16,
    pub sample: u8,
    /// The detection's point on the focal surface, mission frame, centimetres.
    pub target_cm: [i32; 3],
    /// Square pinhole camera of the undistorted frames: size in pixels and f_factor * 1000
    /// (focal length = size / f_factor).
    pub image_size: u16,
    pub f_factor_milli: u16,
    pub roi_w: u8,
    pub roi_h: u8,
    pub frames: Vec<EvidenceFrame>,
}

/// A piece of an encoded bundle.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct EvidenceFragment {
    #[serde(with = "fix")]
    pub detection: u16,
    pub sample: u8,
    pub index: u16,
    pub count: u16,
    /// Length of the whole encoded bundle, so every fragment can be checked on its own.
    pub total_len: u32,
    #[serde(with = "serde_bytes")]
    pub data: Vec<u8>,
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum EvidenceError {
    #[error("evidence bundle is invalid: {0}")]
    Invalid(String),
    #[error("fragment {index}/{count} is inconsistent with its bundle ({why})")]
    BadFragment { index: u16, count: u16, why: &'static str },
    #[error("fragment belongs to detection {got:?}, not {want:?}")]
    OtherBundle { got: (u16, u8), want: (u16, u8) },
    #[error("fragment {0} arrived twice with different data")]
    Conflict(u16),
    #[error("bundle is not complete: {missing} fragments missing")]
    Incomplete { missing: usize },
    #[error("reassembled bundle does not decode: {0}")]
    Decode(postcard::Error),
}

impl EvidenceBundle {
    /// Checks a bundle from outside (pixel counts, frame count).
    pub fn check(&self) -> Result<(), EvidenceError> {
        let n = usize::from(self.roi_w) * usize::from(self.roi_h);
        if self.frames.len() > BUNDLE_MAX_FRAMES {
            return Err(EvidenceError::Invalid(format!("{} frames, at most {BUNDLE_MAX_FRAMES}", self.frames.len())));
        }
        if let Some(i) = self.frames.iter().position(|f| f.pixels.len() != n) {
            return Err(EvidenceError::Invalid(format!("frame {i} has the wrong number of pixels")));
        }
        Ok(())
    }

    /// The bundle's bytes on the wire: its postcard bytes, deflated (zlib).
    pub fn encode(&self) -> Result<Vec<u8>, EncodeError> {
        self.check().map_err(|e| EncodeError::Invalid(e.to_string()))?;
        let raw = postcard::to_allocvec(self).map_err(EncodeError::Body)?;
        if raw.len() > BUNDLE_MAX_BYTES {
            return Err(EncodeError::TooLarge { kind: "EvidenceBundle", len: raw.len(), max: BUNDLE_MAX_BYTES });
        }
        let bytes = miniz_oxide::deflate::compress_to_vec_zlib(&raw, ZLIB_LEVEL);
        if bytes.len() > BUNDLE_MAX_BYTES {
            return Err(EncodeError::TooLarge { kind: "EvidenceBundle", len: bytes.len(), max: BUNDLE_MAX_BYTES });
        }
        Ok(bytes)
    }

    /// Reads a bundle's bytes: a zlib stream (inflating to at most [`BUNDLE_MAX_BYTES`]), or
    /// bare postcard bytes as sent before the compression.
    pub fn decode(bytes: &[u8]) -> Result<EvidenceBundle, EvidenceError> {
        if bytes.len() > BUNDLE_MAX_BYTES {
            return Err(EvidenceError::Invalid("bundle too large".into()));
        }
        // zlib's header check and Adler-32 trailer make bare postcard bytes that inflate as
        // well too rare to matter; a damaged stream fails both ways.
        let inflated = miniz_oxide::inflate::decompress_to_vec_zlib_with_limit(bytes, BUNDLE_MAX_BYTES).ok();
        let raw = inflated.as_deref().unwrap_or(bytes);
        let (b, rest): (EvidenceBundle, _) = postcard::take_from_bytes(raw).map_err(EvidenceError::Decode)?;
        if !rest.is_empty() {
            return Err(EvidenceError::Decode(postcard::Error::DeserializeBadEncoding));
        }
        b.check()?;
        Ok(b)
    }

    /// Encodes and cuts the bundle into fragments.
    pub fn fragments(&self) -> Result<Vec<EvidenceFragment>, EncodeError> {
        let bytes = self.encode()?;
        let count = bytes.len().div_ceil(FRAGMENT_DATA_MAX);
        Ok(bytes
            .chunks(FRAGMENT_DATA_MAX)
            .enumerate()
            .map(|(i, d)| EvidenceFragment {
                detection: self.detection,
                sample: self.sample,
                index: i as u16,
                count: count as u16,
                total_len: bytes.len() as u32,
                data: d.to_vec(),
            })
            .collect())
    }
}

impl EvidenceFragment {
    /// Checks a fragment against the fragmentation rule on its own.
    pub fn validate(&self) -> Result<(), EvidenceError> {
        let bad = |why| EvidenceError::BadFragment { index: self.index, count: self.count, why };
        let total = self.total_len as usize;
        if total == 0 || total > BUNDLE_MAX_BYTES {
            return Err(bad("bundle length out of range"));
        }
        if usize::from(self.count) != total.div_ceil(FRAGMENT_DATA_MAX) || self.index >= self.count {
            return Err(bad("wrong fragment count or index"));
        }
        let expected = if self.index + 1 == self.count {
            total - usize::from(self.index) * FRAGMENT_DATA_MAX
        } else {
            FRAGMENT_DATA_MAX
        };
        if self.data.len() != expected {
            return Err(bad("wrong data length"));
        }
        Ok(())
    }
}

/// Collects one bundle's fragments in any order. Memory is bounded by the bundle's declared
/// length, itself bounded by [`BUNDLE_MAX_BYTES`].
#[derive(Debug, Clone)]
pub struct Reassembler {
    pub detection: u16,
    pub sample: u8,
    total_len: u32,
    parts: Vec<Option<Vec<u8>>>,
}

impl Reassembler {
    /// Starts from any fragment of the bundle.
    pub fn new(first: &EvidenceFragment) -> Result<Reassembler, EvidenceError> {
        first.validate()?;
        let mut r = Reassembler {
            detection: first.detection,
            sample: first.sample,
            total_len: first.total_len,
            parts: vec![None; usize::from(first.count)],
        };
        r.add(first)?;
        Ok(r)
    }

    /// Adds a fragment; returns true when it was new. Duplicates with the same data are fine.
    pub fn add(&mut self, f: &EvidenceFragment) -> Result<bool, EvidenceError> {
        if (f.detection, f.sample) != (self.detection, self.sample) {
            return Err(EvidenceError::OtherBundle {
                got: (f.detection, f.sample),
                want: (self.detection, self.sample),
            });
        }
        f.validate()?;
        if f.total_len != self.total_len || usize::from(f.count) != self.parts.len() {
            return Err(EvidenceError::BadFragment { index: f.index, count: f.count, why: "bundle length changed" });
        }
        match &self.parts[usize::from(f.index)] {
            Some(d) if *d == f.data => Ok(false),
            Some(_) => Err(EvidenceError::Conflict(f.index)),
            None => {
                self.parts[usize::from(f.index)] = Some(f.data.clone());
                Ok(true)
            }
        }
    }

    /// Indices still missing, to re-request.
    pub fn missing(&self) -> Vec<u16> {
        self.parts.iter().enumerate().filter(|(_, p)| p.is_none()).map(|(i, _)| i as u16).collect()
    }

    pub fn count(&self) -> u16 {
        self.parts.len() as u16
    }

    pub fn is_complete(&self) -> bool {
        self.parts.iter().all(Option::is_some)
    }

    /// Joins and decodes the bundle.
    pub fn finish(&self) -> Result<EvidenceBundle, EvidenceError> {
        let missing = self.parts.iter().filter(|p| p.is_none()).count();
        if missing > 0 {
            return Err(EvidenceError::Incomplete { missing });
        }
        let bytes: Vec<u8> = self.parts.iter().flatten().flatten().copied().collect();
        EvidenceBundle::decode(&bytes)
    }
}
