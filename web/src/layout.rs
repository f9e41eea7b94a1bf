//! Grid cells as WGS84 polygons for the map, computed with the mission frame from `proto`.

use proto::{CellId, Enu, GridSpec, MissionFrame};

/// Corners (lat, lon in degrees) of a cell, counter-clockwise from the south-west corner.
pub fn cell_corners(frame: &MissionFrame, grid: &GridSpec, id: CellId) -> Option<[(f64, f64); 4]> {
    let (row, col) = grid.row_col(id)?;
    let w = grid.origin_e + f64::from(col) * grid.cell_size;
    let s = grid.origin_n + f64::from(row) * grid.cell_size;
    let (e, n) = (w + grid.cell_size, s + grid.cell_size);
    let ll = |e: f64, n: f64| {
        let p = frame.to_wgs84(&Enu::new(e, n, 0.0));
        (p.lat_deg, p.lon_deg)
    };
    Some([ll(w, s), ll(e, s), ll(e, n), ll(w, n)])
}

#[cfg(test)]
mod tests {
    use super::*;
    use proto::Wgs84;

    #[test]
    fn corners_surround_the_centre() {
        let frame = MissionFrame::new(Wgs84::new(48.3338445, 14.3301653, 300.0));
        let grid = GridSpec::new(-60.0, -60.0, 30.0, 4, 4).unwrap();
        let c = cell_corners(&frame, &grid, CellId(5)).unwrap();
        let centre = frame.to_wgs84(&grid.center(CellId(5)).unwrap());
        assert!(c[0].0 < centre.lat_deg && c[2].0 > centre.lat_deg);
        assert!(c[0].1 < centre.lon_deg && c[2].1 > centre.lon_deg);
        // 30 m of latitude is about 0.00027 degrees.
        assert!((c[3].0 - c[0].0 - 0.00027).abs() < 1e-5);
        assert!(cell_corners(&frame, &grid, CellId(16)).is_none());
    }
}
