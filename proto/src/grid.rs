//! The search grid: square cells (30 m by default, the ground footprint of the thermal camera at
//! 35 m above ground) over the mission frame, and the operator's prior probability per cell.

use crate::geo::Enu;
use crate::ids::CellId;
use serde::{Deserialize, Serialize};

/// Default cell edge: the paper's 30 m synthetic aperture and camera footprint.
pub const DEFAULT_CELL_SIZE_M: f64 = 30.0;

/// Largest grid: cell ids are 16 bit on the wire and `u16::MAX` means "no cell". At 30 m this is
/// 59 km², far more than a drone can scan at 1 m/s in one flight.
pub const MAX_CELLS: usize = u16::MAX as usize;

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum GridError {
    #[error("grid must have at least one row and one column (got {rows}x{cols})")]
    Empty { rows: u32, cols: u32 },
    #[error("grid of {rows}x{cols} = {cells} cells exceeds the maximum of {max}")]
    TooLarge { rows: u32, cols: u32, cells: u64, max: usize },
    #[error("cell size must be a finite number of metres > 0 (got {0})")]
    BadCellSize(f64),
    #[error("grid origin must be finite")]
    BadOrigin,
    #[error("priors have {got} values but the grid has {expected} cells")]
    WrongLength { got: usize, expected: usize },
    #[error("prior of cell {cell} is {value}: priors must be finite and >= 0")]
    BadValue { cell: usize, value: f64 },
    #[error("every cell's prior is 0: the drone would have nowhere to search (give at least one cell a value > 0)")]
    AllZero,
    #[error("cell {0} is outside the grid")]
    NoSuchCell(u32),
}

/// An axis-aligned grid in the mission frame. `origin_e`, `origin_n` is the south-west corner.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct GridSpec {
    pub origin_e: f64,
    pub origin_n: f64,
    pub cell_size: f64,
    pub rows: u16,
    pub cols: u16,
}

impl GridSpec {
    pub fn new(origin_e: f64, origin_n: f64, cell_size: f64, rows: u16, cols: u16) -> Result<Self, GridError> {
        let g = Self { origin_e, origin_n, cell_size, rows, cols };
        g.validate()?;
        Ok(g)
    }

    /// Checks a grid that arrived from outside (a file, the API or the link).
    pub fn validate(&self) -> Result<(), GridError> {
        let (rows, cols) = (u32::from(self.rows), u32::from(self.cols));
        if rows == 0 || cols == 0 {
            return Err(GridError::Empty { rows, cols });
        }
        let cells = u64::from(rows) * u64::from(cols);
        if cells > MAX_CELLS as u64 {
            return Err(GridError::TooLarge { rows, cols, cells, max: MAX_CELLS });
        }
        if !(self.cell_size.is_finite() && self.cell_size > 0.0) {
            return Err(GridError::BadCellSize(self.cell_size));
        }
        if !(self.origin_e.is_finite() && self.origin_n.is_finite()) {
            return Err(GridError::BadOrigin);
        }
        Ok(())
    }

    pub fn cell_count(&self) -> usize {
        usize::from(self.rows) * usize::from(self.cols)
    }

    pub fn contains(&self, id: CellId) -> bool {
        usize::from(id.0) < self.cell_count()
    }

    pub fn cell(&self, row: u16, col: u16) -> Option<CellId> {
        (row < self.rows && col < self.cols).then(|| CellId(row * self.cols + col))
    }

    /// (row, col) of a cell; row 0 is the southern edge.
    pub fn row_col(&self, id: CellId) -> Option<(u16, u16)> {
        self.contains(id).then(|| (id.0 / self.cols, id.0 % self.cols))
    }

    /// Centre of a cell in the mission frame (z = 0).
    pub fn center(&self, id: CellId) -> Option<Enu> {
        let (r, c) = self.row_col(id)?;
        Some(Enu::new(
            self.origin_e + (f64::from(c) + 0.5) * self.cell_size,
            self.origin_n + (f64::from(r) + 0.5) * self.cell_size,
            0.0,
        ))
    }

    /// The cell that contains a point, if any. Cells are half-open: [west, east) x [south, north).
    pub fn cell_at(&self, e: f64, n: f64) -> Option<CellId> {
        let c = ((e - self.origin_e) / self.cell_size).floor();
        let r = ((n - self.origin_n) / self.cell_size).floor();
        if !(c >= 0.0 && r >= 0.0 && c < f64::from(self.cols) && r < f64::from(self.rows)) {
            return None;
        }
        self.cell(r as u16, c as u16)
    }

    pub fn cells(&self) -> impl Iterator<Item = CellId> + use<> {
        (0..self.cell_count() as u16).map(CellId)
    }

    /// Width and height of the whole grid in metres.
    pub fn extent(&self) -> (f64, f64) {
        (f64::from(self.cols) * self.cell_size, f64::from(self.rows) * self.cell_size)
    }
}

/// The operator's estimate of where the missing person is: one non-negative weight per cell, in
/// cell-id order. Weights are relative (the planner normalises), so 0..1 from a brush is fine.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CellPriors {
    pub grid: GridSpec,
    /// Increases with every edit; the drone keeps only the newest revision.
    pub revision: u32,
    pub values: Vec<f32>,
}

impl CellPriors {
    /// Every cell equally likely, the planner's default.
    pub fn uniform(grid: GridSpec) -> Self {
        Self { grid, revision: 0, values: vec![1.0; grid.cell_count()] }
    }

    pub fn new(grid: GridSpec, revision: u32, values: Vec<f32>) -> Result<Self, GridError> {
        let p = Self { grid, revision, values };
        p.validate()?;
        Ok(p)
    }

    pub fn validate(&self) -> Result<(), GridError> {
        self.grid.validate()?;
        if self.values.len() != self.grid.cell_count() {
            return Err(GridError::WrongLength { got: self.values.len(), expected: self.grid.cell_count() });
        }
        if let Some((cell, v)) = self.values.iter().enumerate().find(|(_, v)| !(v.is_finite() && **v >= 0.0)) {
            return Err(GridError::BadValue { cell, value: f64::from(*v) });
        }
        // Zero excludes a cell (a lake, a searched area); zero everywhere would end an adaptive
        // search at once, as if the grid were covered.
        if self.values.iter().all(|v| *v == 0.0) {
            return Err(GridError::AllZero);
        }
        Ok(())
    }

    pub fn get(&self, id: CellId) -> Option<f32> {
        self.values.get(usize::from(id.0)).copied()
    }

    /// Probabilities that sum to one (all zero stays all zero).
    pub fn normalised(&self) -> Vec<f32> {
        let sum: f64 = self.values.iter().map(|v| f64::from(*v)).sum();
        if sum <= 0.0 {
            return vec![0.0; self.values.len()];
        }
        self.values.iter().map(|v| (f64::from(*v) / sum) as f32).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cell_geometry() {
        let g = GridSpec::new(-45.0, -30.0, 30.0, 2, 3).unwrap();
        assert_eq!(g.cell_count(), 6);
        let c = g.cell(1, 2).unwrap();
        assert_eq!(c, CellId(5));
        assert_eq!(g.row_col(c), Some((1, 2)));
        let centre = g.center(c).unwrap();
        assert_eq!((centre.e, centre.n), (30.0, 15.0));
        assert_eq!(g.cell_at(30.0, 15.0), Some(c));
        assert_eq!(g.cell_at(-45.0, -30.0), Some(CellId(0)));
        assert_eq!(g.cell_at(45.0, 0.0), None, "east edge is exclusive");
        assert_eq!(g.cell_at(-45.1, 0.0), None);
        assert_eq!(g.cell_at(f64::NAN, 0.0), None);
        assert_eq!(g.center(CellId(6)), None);
    }

    #[test]
    fn bad_grids_and_priors_are_rejected() {
        assert!(matches!(GridSpec::new(0.0, 0.0, 30.0, 0, 3), Err(GridError::Empty { .. })));
        assert!(matches!(GridSpec::new(0.0, 0.0, 30.0, 256, 256), Err(GridError::TooLarge { .. })));
        assert!(matches!(GridSpec::new(0.0, 0.0, -1.0, 2, 2), Err(GridError::BadCellSize(_))));
        assert!(matches!(GridSpec::new(f64::INFINITY, 0.0, 30.0, 2, 2), Err(GridError::BadOrigin)));
        let g = GridSpec::new(0.0, 0.0, 30.0, 2, 2).unwrap();
        assert!(matches!(CellPriors::new(g, 1, vec![1.0; 3]), Err(GridError::WrongLength { .. })));
        assert!(matches!(
            CellPriors::new(g, 1, vec![1.0, f32::NAN, 0.0, 0.0]),
            Err(GridError::BadValue { cell: 1, .. })
        ));
        assert!(matches!(CellPriors::new(g, 1, vec![1.0, -0.5, 0.0, 0.0]), Err(GridError::BadValue { cell: 1, .. })));
        let p = CellPriors::new(g, 1, vec![1.0, 3.0, 0.0, 0.0]).unwrap();
        assert_eq!(p.normalised(), vec![0.25, 0.75, 0.0, 0.0]);
        assert!(matches!(CellPriors::new(g, 2, vec![0.0; 4]), Err(GridError::AllZero)));
    }
}
