//! Operator priors on the uplink: the grid and log-quantised probabilities, split into chunks
//! that fit a 270-byte Iridium mobile-terminated message. The drone keeps the newest revision.

use super::{EncodeError, quant};
use crate::grid::{CellPriors, GridError, GridSpec};
use serde::{Deserialize, Serialize};

/// Cells per chunk; with the grid and header this stays under the 270-byte uplink limit.
pub const PRIORS_CELLS_PER_CHUNK: usize = 200;

/// The grid in decimetres, as sent with every chunk so each chunk describes itself.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct WireGrid {
    pub origin_e_dm: i32,
    pub origin_n_dm: i32,
    pub cell_dm: u16,
    pub rows: u16,
    pub cols: u16,
}

impl WireGrid {
    pub fn from_spec(g: &GridSpec) -> Result<WireGrid, EncodeError> {
        let bad = || EncodeError::Invalid("grid origin or cell size out of the wire range".into());
        Ok(WireGrid {
            origin_e_dm: quant::dm32(g.origin_e).ok_or_else(bad)?,
            origin_n_dm: quant::dm32(g.origin_n).ok_or_else(bad)?,
            cell_dm: quant::udm16(g.cell_size).filter(|c| *c > 0).ok_or_else(bad)?,
            rows: g.rows,
            cols: g.cols,
        })
    }

    pub fn to_spec(&self) -> Result<GridSpec, GridError> {
        GridSpec::new(
            quant::from_dm(self.origin_e_dm.into()),
            quant::from_dm(self.origin_n_dm.into()),
            quant::from_dm(self.cell_dm.into()),
            self.rows,
            self.cols,
        )
    }
}

#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct PriorsChunk {
    pub revision: u32,
    pub chunk: u16,
    pub chunks: u16,
    pub grid: WireGrid,
    pub first_cell: u16,
    /// One [`quant::prior`] code per cell, relative to the largest prior of the revision.
    #[serde(with = "serde_bytes")]
    pub values: Vec<u8>,
}

/// Splits validated priors into uplink chunks.
pub fn split(priors: &CellPriors) -> Result<Vec<PriorsChunk>, EncodeError> {
    priors.validate().map_err(|e| EncodeError::Invalid(e.to_string()))?;
    let grid = WireGrid::from_spec(&priors.grid)?;
    let max = priors.values.iter().copied().fold(0.0f32, f32::max);
    let codes: Vec<u8> = priors.values.iter().map(|v| if max > 0.0 { quant::prior(v / max) } else { 0 }).collect();
    let chunks = codes.len().div_ceil(PRIORS_CELLS_PER_CHUNK);
    Ok(codes
        .chunks(PRIORS_CELLS_PER_CHUNK)
        .enumerate()
        .map(|(i, v)| PriorsChunk {
            revision: priors.revision,
            chunk: i as u16,
            chunks: chunks as u16,
            grid,
            first_cell: (i * PRIORS_CELLS_PER_CHUNK) as u16,
            values: v.to_vec(),
        })
        .collect())
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PriorsError {
    // In the message, not a `#[from]` source too: a chain printed it twice.
    #[error("priors chunk has a bad grid: {0}")]
    Grid(GridError),
    #[error("priors chunk {chunk}/{chunks} does not fit its grid")]
    Inconsistent { chunk: u16, chunks: u16 },
    #[error("priors revision {revision} arrived with two different grids or chunk counts")]
    Conflict { revision: u32 },
}

impl From<GridError> for PriorsError {
    fn from(e: GridError) -> Self {
        PriorsError::Grid(e)
    }
}

/// Collects chunks (in any order, duplicates allowed) and yields each newer complete revision.
#[derive(Debug, Default)]
pub struct PriorsAssembler {
    current: Option<u32>,
    pending: Option<Pending>,
}

#[derive(Debug)]
struct Pending {
    revision: u32,
    grid: WireGrid,
    chunks: u16,
    parts: Vec<Option<Vec<u8>>>,
}

impl PriorsAssembler {
    pub fn new() -> Self {
        Self::default()
    }

    /// Revision of the newest complete priors handed out.
    pub fn current_revision(&self) -> Option<u32> {
        self.current
    }

    /// Adds a chunk; returns the priors once a revision newer than the current one is complete.
    /// Chunks of older revisions are ignored.
    pub fn add(&mut self, c: &PriorsChunk) -> Result<Option<CellPriors>, PriorsError> {
        let spec = c.grid.to_spec()?;
        let cells = spec.cell_count();
        let expected_chunks = cells.div_ceil(PRIORS_CELLS_PER_CHUNK);
        let first = usize::from(c.first_cell);
        let expected_len = PRIORS_CELLS_PER_CHUNK.min(cells.saturating_sub(first));
        if usize::from(c.chunks) != expected_chunks
            || c.chunk >= c.chunks
            || first != usize::from(c.chunk) * PRIORS_CELLS_PER_CHUNK
            || c.values.len() != expected_len
        {
            return Err(PriorsError::Inconsistent { chunk: c.chunk, chunks: c.chunks });
        }
        if self.current.is_some_and(|cur| c.revision <= cur) {
            return Ok(None);
        }
        match &self.pending {
            Some(p) if p.revision > c.revision => return Ok(None),
            Some(p) if p.revision == c.revision && (p.grid != c.grid || p.chunks != c.chunks) => {
                return Err(PriorsError::Conflict { revision: c.revision });
            }
            Some(p) if p.revision == c.revision => {}
            _ => {
                self.pending = Some(Pending {
                    revision: c.revision,
                    grid: c.grid,
                    chunks: c.chunks,
                    parts: vec![None; usize::from(c.chunks)],
                })
            }
        }
        let p = self.pending.as_mut().expect("pending set above");
        p.parts[usize::from(c.chunk)] = Some(c.values.clone());
        if p.parts.iter().any(Option::is_none) {
            return Ok(None);
        }
        let p = self.pending.take().expect("pending set above");
        let values = p.parts.into_iter().flatten().flatten().map(quant::from_prior).collect();
        self.current = Some(p.revision);
        Ok(Some(CellPriors { grid: spec, revision: p.revision, values }))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn priors(rows: u16, cols: u16, revision: u32) -> CellPriors {
        let g = GridSpec::new(-300.0, -150.5, 30.0, rows, cols).unwrap();
        let values = (0..g.cell_count()).map(|i| ((i * 7919) % 100) as f32 / 100.0).collect();
        CellPriors::new(g, revision, values).unwrap()
    }

    #[test]
    fn split_and_reassemble_out_of_order() {
        let p = priors(30, 25, 3);
        let mut chunks = split(&p).unwrap();
        assert_eq!(chunks.len(), 4);
        chunks.reverse();
        let mut a = PriorsAssembler::new();
        let mut done = None;
        for c in chunks.iter().chain(chunks.iter()) {
            if let Some(r) = a.add(c).unwrap() {
                assert!(done.is_none(), "a revision is delivered once");
                done = Some(r);
            }
        }
        let r = done.unwrap();
        assert_eq!(r.revision, 3);
        assert_eq!(r.grid, p.grid);
        let max = p.values.iter().copied().fold(0.0, f32::max);
        for (got, want) in r.values.iter().zip(&p.values) {
            let want = want / max;
            assert!((got - want).abs() <= want * 0.019 + 1e-6, "{got} vs {want}");
        }
    }

    #[test]
    fn newest_revision_wins() {
        let old = split(&priors(20, 20, 1)).unwrap();
        let new = split(&priors(20, 20, 2)).unwrap();
        let mut a = PriorsAssembler::new();
        assert!(a.add(&old[0]).unwrap().is_none());
        assert!(a.add(&new[0]).unwrap().is_none(), "newer revision replaces the pending one");
        assert!(a.add(&old[1]).unwrap().is_none(), "older chunks are ignored");
        assert_eq!(a.add(&new[1]).unwrap().unwrap().revision, 2);
        for c in &old {
            assert!(a.add(c).unwrap().is_none());
        }
        assert_eq!(a.current_revision(), Some(2));
    }

    #[test]
    fn inconsistent_chunks_are_errors() {
        let mut c = split(&priors(20, 20, 1)).unwrap().remove(0);
        c.values.pop();
        assert!(matches!(PriorsAssembler::new().add(&c), Err(PriorsError::Inconsistent { .. })));
        let mut c = split(&priors(20, 20, 1)).unwrap().remove(0);
        c.grid.rows = 0;
        assert!(matches!(PriorsAssembler::new().add(&c), Err(PriorsError::Grid(_))));
    }
}
