//! Priors from GeoJSON: search segments drawn in another SAR tool (CalTopo/SARTopo exports, QGIS)
//! as polygons with a probability property, rasterised onto the mission's grid. Each cell takes
//! the mean, over a 4 x 4 lattice of points in it, of the highest probability of the polygons
//! containing the point (0 outside every polygon), so a segment edge through a cell counts in
//! proportion to the area it covers.
//!
//! Point-in-polygon is the even-odd ray test on longitude/latitude, written here: search
//! segments span kilometres, where the plane approximation is exact to centimetres, and the
//! test is ten lines where a geometry crate would bring a dozen dependencies.

use proto::{Enu, GridSpec, MissionFrame, Wgs84};
use serde_json::Value;

/// Samples per cell edge.
const LATTICE: usize = 4;

/// A polygon with holes, rings of (lon, lat).
struct Polygon {
    rings: Vec<Vec<(f64, f64)>>,
    p: f64,
}

fn ring(v: &Value, what: &str) -> Result<Vec<(f64, f64)>, String> {
    let pts = v.as_array().ok_or_else(|| format!("{what}: a ring must be an array of positions"))?;
    if pts.len() < 4 {
        return Err(format!("{what}: a ring needs at least 4 positions (closed)"));
    }
    pts.iter()
        .map(|p| {
            let lon = p.get(0).and_then(Value::as_f64);
            let lat = p.get(1).and_then(Value::as_f64);
            match (lon, lat) {
                (Some(lon), Some(lat)) if (-180.0..=180.0).contains(&lon) && (-90.0..=90.0).contains(&lat) => {
                    Ok((lon, lat))
                }
                _ => Err(format!("{what}: a position must be [longitude, latitude] in degrees")),
            }
        })
        .collect()
}

fn polygons(geojson: &Value, property: &str) -> Result<Vec<Polygon>, String> {
    let features: Vec<&Value> = match geojson.get("type").and_then(Value::as_str) {
        Some("FeatureCollection") => geojson
            .get("features")
            .and_then(Value::as_array)
            .ok_or("a FeatureCollection needs a features array")?
            .iter()
            .collect(),
        Some("Feature") => vec![geojson],
        _ => return Err("expected a GeoJSON FeatureCollection or Feature".into()),
    };
    let mut out = Vec::new();
    for (i, f) in features.iter().enumerate() {
        let what = format!("feature {i}");
        let p = f
            .get("properties")
            .and_then(|p| p.get(property))
            .and_then(Value::as_f64)
            .ok_or_else(|| format!("{what} has no numeric property {property:?}"))?;
        if !(p.is_finite() && p >= 0.0) {
            return Err(format!("{what}: {property} must be a finite number >= 0"));
        }
        let g = f.get("geometry").ok_or_else(|| format!("{what} has no geometry"))?;
        let coords = g.get("coordinates").ok_or_else(|| format!("{what}: geometry without coordinates"))?;
        let polys: Vec<&Value> = match g.get("type").and_then(Value::as_str) {
            Some("Polygon") => vec![coords],
            Some("MultiPolygon") => {
                coords.as_array().ok_or_else(|| format!("{what}: bad MultiPolygon"))?.iter().collect()
            }
            Some(t) => return Err(format!("{what}: a {t} has no area; use Polygon or MultiPolygon")),
            None => return Err(format!("{what}: geometry without a type")),
        };
        for poly in polys {
            let rings = poly
                .as_array()
                .ok_or_else(|| format!("{what}: a polygon is an array of rings"))?
                .iter()
                .map(|r| ring(r, &what))
                .collect::<Result<Vec<_>, _>>()?;
            if rings.is_empty() {
                return Err(format!("{what}: a polygon needs an outer ring"));
            }
            out.push(Polygon { rings, p });
        }
    }
    if out.is_empty() {
        return Err("no polygons".into());
    }
    Ok(out)
}

/// Even-odd rule over every ring (holes included).
fn contains(poly: &Polygon, lon: f64, lat: f64) -> bool {
    let mut inside = false;
    for r in &poly.rings {
        for w in r.windows(2) {
            let ((x1, y1), (x2, y2)) = (w[0], w[1]);
            if (y1 > lat) != (y2 > lat) && lon < x1 + (lat - y1) / (y2 - y1) * (x2 - x1) {
                inside = !inside;
            }
        }
    }
    inside
}

/// The grid's cell values from GeoJSON polygons carrying `property`.
pub fn rasterise(geojson: &Value, property: &str, grid: &GridSpec, origin: Wgs84) -> Result<Vec<f32>, String> {
    let polys = polygons(geojson, property)?;
    let frame = MissionFrame::new(origin);
    let mut values = Vec::with_capacity(grid.cell_count());
    for id in grid.cells() {
        let (r, c) = grid.row_col(id).expect("cell of the grid");
        let mut acc = 0.0;
        for j in 0..LATTICE {
            for i in 0..LATTICE {
                let e = grid.origin_e + (f64::from(c) + (i as f64 + 0.5) / LATTICE as f64) * grid.cell_size;
                let n = grid.origin_n + (f64::from(r) + (j as f64 + 0.5) / LATTICE as f64) * grid.cell_size;
                let w = frame.to_wgs84(&Enu::new(e, n, 0.0));
                acc += polys.iter().filter(|p| contains(p, w.lon_deg, w.lat_deg)).map(|p| p.p).fold(0.0, f64::max);
            }
        }
        values.push((acc / (LATTICE * LATTICE) as f64) as f32);
    }
    Ok(values)
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    #[test]
    fn a_segment_over_the_west_half_lands_on_the_west_cells() {
        let origin = Wgs84::new(48.3, 14.3, 300.0);
        let grid = GridSpec::new(-30.0, -30.0, 30.0, 2, 2).unwrap();
        let f = MissionFrame::new(origin);
        let corner = |e: f64, n: f64| {
            let w = f.to_wgs84(&Enu::new(e, n, 0.0));
            json!([w.lon_deg, w.lat_deg])
        };
        let west = json!({"type": "Feature", "properties": {"probability": 0.8},
            "geometry": {"type": "Polygon", "coordinates": [[corner(-40.0, -40.0), corner(0.0, -40.0), corner(0.0, 40.0), corner(-40.0, 40.0), corner(-40.0, -40.0)]]}});
        let gj = json!({"type": "FeatureCollection", "features": [west]});
        let v = rasterise(&gj, "probability", &grid, origin).unwrap();
        assert_eq!(v.len(), 4);
        assert!((v[0] - 0.8).abs() < 1e-6 && (v[2] - 0.8).abs() < 1e-6, "{v:?}");
        assert!(v[1] == 0.0 && v[3] == 0.0, "{v:?}");
        // Half a cell covered counts half.
        let half = json!({"type": "Feature", "properties": {"p": 1.0},
            "geometry": {"type": "Polygon", "coordinates": [[corner(0.0, -30.0), corner(15.0, -30.0), corner(15.0, 0.0), corner(0.0, 0.0), corner(0.0, -30.0)]]}});
        let v = rasterise(&half, "p", &grid, origin).unwrap();
        assert!((v[1] - 0.5).abs() < 1e-6, "{v:?}");
        for bad in [
            json!({"type": "Point"}),
            json!({"type": "Feature", "properties": {}, "geometry": {"type": "Polygon", "coordinates": []}}),
            json!({"type": "Feature", "properties": {"probability": -1}, "geometry": {"type": "Polygon", "coordinates": []}}),
            json!({"type": "Feature", "properties": {"probability": 1}, "geometry": {"type": "LineString", "coordinates": []}}),
            json!({"type": "Feature", "properties": {"probability": 1}, "geometry": {"type": "Polygon", "coordinates": [[[0, 0], [1, 1]]]}}),
        ] {
            assert!(rasterise(&bad, "probability", &grid, origin).is_err(), "{bad}");
        }
    }
}
