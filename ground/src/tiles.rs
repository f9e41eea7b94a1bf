//! Offline map tiles: `/tiles/{z}/{x}/{y}.png` in the web-mercator scheme every web map uses,
//! hillshaded from the mission's terrain (the DEM of `serve --dem`), so the map works at a
//! command post with no internet. The DEM is either in the frame of the newest open mission (as
//! `aos-agent` writes them) or in a projected CRS (UTM, national grids: from the GeoTIFF's
//! GeoKeys or `--dem-crs`), reprojected with `proj4rs`. Without terrain, or outside it, tiles
//! are a plain light ground colour. Rendered tiles are cached.

use crate::server::{AppState, access, internal};
use agent::dem::Dem;
use axum::extract::{Path, State};
use axum::http::{HeaderMap, StatusCode, header};
use axum::response::{IntoResponse, Response};
use proto::{MissionFrame, Wgs84};
use std::collections::HashMap;
use std::sync::{Arc, Mutex};

const SIZE: u32 = 256;
/// Tiles kept in memory (about 30 KB each at most).
const CACHE_MAX: usize = 4096;
/// Zoom levels served: a whole country down to 0.3 m per pixel.
const ZOOM: std::ops::RangeInclusive<u32> = 6..=19;

/// A rendered tile by (mission origin hash, z, x, y).
type Cache = HashMap<(u64, u32, u32, u32), Arc<Vec<u8>>>;

/// Where the terrain's coordinates are.
enum Placement {
    /// Metres east and north in the frame of the newest open mission.
    Mission,
    /// Metres in a projected CRS.
    Projected { wgs84: Box<proj4rs::Proj>, crs: Box<proj4rs::Proj> },
}

/// Tiles are sampled on a lattice of this many cells a side (32 px each): positions are
/// projected at its nodes and interpolated in between, within millimetres at the zooms served.
const LATTICE: usize = 8;

/// Terrain and cache.
pub struct Tiles {
    dem: Arc<Dem>,
    placement: Placement,
    cache: Mutex<Cache>,
}

impl std::fmt::Debug for Tiles {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let place = match self.placement {
            Placement::Mission => "mission frame",
            Placement::Projected { .. } => "projected CRS",
        };
        write!(f, "Tiles({}x{} samples, {place})", self.dem.cols, self.dem.rows)
    }
}

impl Tiles {
    /// Terrain in the frame of the newest open mission.
    pub fn new(dem: Arc<Dem>) -> Tiles {
        Tiles { dem, placement: Placement::Mission, cache: Mutex::new(HashMap::new()) }
    }

    /// Terrain in a projected CRS: `EPSG:CODE` or a PROJ string (`+proj=utm +zone=33 ...`).
    pub fn projected(dem: Arc<Dem>, crs: &str) -> Result<Tiles, String> {
        let proj = proj4rs::Proj::from_user_string(crs).map_err(|e| format!("CRS {crs:?}: {e}"))?;
        if proj.is_latlong() {
            return Err(format!("CRS {crs:?} is geographic (degrees); the terrain must be in a projected CRS"));
        }
        let wgs84 = proj4rs::Proj::from_proj_string("+proj=longlat +ellps=WGS84 +datum=WGS84 +no_defs")
            .map_err(|e| e.to_string())?;
        let placement = Placement::Projected { wgs84: Box::new(wgs84), crs: Box::new(proj) };
        Ok(Tiles { dem, placement, cache: Mutex::new(HashMap::new()) })
    }

    /// Terrain coordinates of a position, or `None` where the projection fails.
    fn place(&self, frame: &MissionFrame, lat: f64, lon: f64) -> Option<(f64, f64)> {
        match &self.placement {
            Placement::Mission => {
                let e = frame.to_enu(&Wgs84::new(lat, lon, frame.origin.alt_m));
                Some((e.e, e.n))
            }
            Placement::Projected { wgs84, crs } => {
                let mut p = (lon.to_radians(), lat.to_radians(), 0.0);
                proj4rs::transform::transform(wgs84, crs, &mut p).ok()?;
                (p.0.is_finite() && p.1.is_finite()).then_some((p.0, p.1))
            }
        }
    }

    /// A tile as PNG, hillshaded where the terrain covers it.
    pub fn render(&self, origin: Wgs84, z: u32, x: u32, y: u32) -> Result<Arc<Vec<u8>>, image::ImageError> {
        let key = (origin.lat_deg.to_bits() ^ origin.lon_deg.to_bits().rotate_left(17), z, x, y);
        if let Some(t) = self.cache.lock().expect("tiles").get(&key) {
            return Ok(t.clone());
        }
        let frame = MissionFrame::new(origin);
        // Terrain coordinates at the lattice nodes.
        let step = 1.0 / LATTICE as f64;
        let mut nodes = Vec::with_capacity((LATTICE + 1) * (LATTICE + 1));
        for j in 0..=LATTICE {
            for i in 0..=LATTICE {
                let (lat, lon) = tile_to_lat_lon(z, f64::from(x) + i as f64 * step, f64::from(y) + j as f64 * step);
                nodes.push(self.place(&frame, lat, lon));
            }
        }
        let (x0, y0, x1, y1) = self.dem.bounds();
        let mut img = image::RgbaImage::from_pixel(SIZE, SIZE, image::Rgba([236, 234, 226, 255]));
        let known: Vec<(f64, f64)> = nodes.iter().flatten().copied().collect();
        let overlaps = known.iter().map(|c| c.0).fold(f64::INFINITY, f64::min) <= x1
            && known.iter().map(|c| c.0).fold(f64::NEG_INFINITY, f64::max) >= x0
            && known.iter().map(|c| c.1).fold(f64::INFINITY, f64::min) <= y1
            && known.iter().map(|c| c.1).fold(f64::NEG_INFINITY, f64::max) >= y0;
        if overlaps {
            // Sun from the north-west, 45° up: the cartographic convention.
            let sun = nalgebra::Vector3::new(-1.0, 1.0, 2f64.sqrt()).normalize();
            let cell = SIZE as usize / LATTICE;
            for py in 0..SIZE as usize {
                let (j, v) = (py / cell, ((py % cell) as f64 + 0.5) / cell as f64);
                for px in 0..SIZE as usize {
                    let (i, u) = (px / cell, ((px % cell) as f64 + 0.5) / cell as f64);
                    let at = |a: usize, b: usize| nodes[(j + b) * (LATTICE + 1) + i + a];
                    let (Some(nw), Some(ne), Some(sw), Some(se)) = (at(0, 0), at(1, 0), at(0, 1), at(1, 1)) else {
                        continue;
                    };
                    let lerp = |a: f64, b: f64, c: f64, d: f64| {
                        (a * (1.0 - u) + b * u) * (1.0 - v) + (c * (1.0 - u) + d * u) * v
                    };
                    let e = lerp(nw.0, ne.0, sw.0, se.0);
                    let n = lerp(nw.1, ne.1, sw.1, se.1);
                    if let Some(normal) = self.dem.normal(e, n) {
                        let shade = normal.dot(&sun).clamp(0.0, 1.0);
                        let g = (70.0 + 185.0 * shade) as u8;
                        img.put_pixel(
                            px as u32,
                            py as u32,
                            image::Rgba([g, g.saturating_add(4), g.saturating_sub(6), 255]),
                        );
                    }
                }
            }
        }
        let mut png = std::io::Cursor::new(Vec::new());
        img.write_to(&mut png, image::ImageFormat::Png)?;
        let png = Arc::new(png.into_inner());
        let mut cache = self.cache.lock().expect("tiles");
        if cache.len() >= CACHE_MAX {
            cache.clear();
        }
        cache.insert(key, png.clone());
        Ok(png)
    }
}

/// North-west corner (fractional tile coordinates) to latitude and longitude, web mercator.
pub fn tile_to_lat_lon(z: u32, x: f64, y: f64) -> (f64, f64) {
    let n = f64::from(1u32 << z);
    let lon = x / n * 360.0 - 180.0;
    let lat = (std::f64::consts::PI * (1.0 - 2.0 * y / n)).sinh().atan().to_degrees();
    (lat, lon)
}

/// The tile containing a position, web mercator.
pub fn lat_lon_to_tile(z: u32, lat: f64, lon: f64) -> (u32, u32) {
    let n = f64::from(1u32 << z);
    let x = ((lon + 180.0) / 360.0 * n).floor();
    let lr = lat.to_radians();
    let y = ((1.0 - (lr.tan() + 1.0 / lr.cos()).ln() / std::f64::consts::PI) / 2.0 * n).floor();
    (x.clamp(0.0, n - 1.0) as u32, y.clamp(0.0, n - 1.0) as u32)
}

/// `GET /tiles/{z}/{x}/{y}.png`: needs a session or a share link like the rest of the map.
pub(crate) async fn tile(
    State(st): State<Arc<AppState>>,
    headers: HeaderMap,
    Path((z, x, y)): Path<(u32, u32, String)>,
) -> Response {
    if let Err(r) = access(&st, &headers) {
        return r;
    }
    let Some(y) = y.strip_suffix(".png").and_then(|y| y.parse::<u32>().ok()) else {
        return (StatusCode::NOT_FOUND, "tiles are /tiles/{z}/{x}/{y}.png").into_response();
    };
    if !ZOOM.contains(&z) || x >= 1 << z || y >= 1 << z {
        return (StatusCode::NOT_FOUND, format!("no tile {z}/{x}/{y} (zoom {}..={})", ZOOM.start(), ZOOM.end()))
            .into_response();
    }
    let origin = {
        let link = st.link.lock().expect("link");
        match link.store.missions() {
            Ok(ms) => ms.iter().rev().find(|m| m.closed_at.is_none()).map(|m| m.origin),
            Err(e) => return internal(e),
        }
    };
    let st2 = st.clone();
    let png = tokio::task::spawn_blocking(move || -> Result<Arc<Vec<u8>>, String> {
        match (&st2.tiles, origin) {
            (Some(t), Some(o)) => t.render(o, z, x, y).map_err(|e| e.to_string()),
            _ => Ok(blank()),
        }
    })
    .await;
    match png {
        Ok(Ok(p)) => {
            ([(header::CONTENT_TYPE, "image/png"), (header::CACHE_CONTROL, "private, max-age=3600")], (*p).clone())
                .into_response()
        }
        Ok(Err(e)) => internal(e),
        Err(e) => internal(e),
    }
}

/// The tile where there is no terrain.
fn blank() -> Arc<Vec<u8>> {
    static BLANK: std::sync::OnceLock<Arc<Vec<u8>>> = std::sync::OnceLock::new();
    BLANK
        .get_or_init(|| {
            let img = image::RgbaImage::from_pixel(SIZE, SIZE, image::Rgba([236, 234, 226, 255]));
            let mut png = std::io::Cursor::new(Vec::new());
            img.write_to(&mut png, image::ImageFormat::Png).expect("encoding a blank PNG in memory");
            Arc::new(png.into_inner())
        })
        .clone()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tile_maths_round_trips_and_hillshade_varies() {
        let (x, y) = lat_lon_to_tile(16, 48.3, 14.3);
        let (lat, lon) = tile_to_lat_lon(16, f64::from(x) + 0.5, f64::from(y) + 0.5);
        assert!((lat - 48.3).abs() < 0.01 && (lon - 14.3).abs() < 0.01);
        let dem = Dem::fractal(300.0, 1.0, 8.0, 30.0, 3).unwrap();
        let tiles = Tiles::new(Arc::new(dem));
        let origin = Wgs84::new(48.3, 14.3, 300.0);
        let (x17, y17) = lat_lon_to_tile(17, 48.3, 14.3);
        let png = tiles.render(origin, 17, x17, y17).unwrap();
        let img = image::load_from_memory(&png).unwrap().to_luma8();
        let (lo, hi) = img.pixels().fold((255u8, 0u8), |(lo, hi), p| (lo.min(p[0]), hi.max(p[0])));
        assert!(hi - lo > 40, "terrain shading spans {lo}..{hi}");
        // Far away: plain.
        let far = tiles.render(Wgs84::new(10.0, 10.0, 0.0), 17, x17, y17).unwrap();
        let img = image::load_from_memory(&far).unwrap().to_luma8();
        assert!(img.pixels().all(|p| p[0] == img.get_pixel(0, 0)[0]));
    }

    /// A DEM in UTM 33N (EPSG:32633) near the equator on the zone's central meridian (15° E),
    /// where the projection's scale is k0 = 0.9996 in every direction: a cone built there
    /// must be drawn where the earth's radii of curvature, not any projection formula, put it.
    #[test]
    fn a_utm_dem_is_drawn_where_it_is() {
        let (k0, a, e2) = (0.9996, 6_378_137.0, 0.006_694_379_990_14);
        let (x17, y17) = lat_lon_to_tile(17, 0.003, 15.004);
        let (lat, lon) = tile_to_lat_lon(17, f64::from(x17) + 0.5, f64::from(y17) + 0.5);
        let east = 500_000.0 + k0 * a * (lon - 15.0).to_radians();
        let north = k0 * a * (1.0 - e2) * lat.to_radians();
        let mut dem = Dem::flat(east - 500.0, north - 500.0, east + 500.0, north + 500.0, 1.0, 0.0);
        for r in 0..dem.rows {
            for c in 0..dem.cols {
                let (x, y) = dem.position(c, r);
                dem.heights[r * dem.cols + c] = (15.0 - 0.75 * (x - east).hypot(y - north)).max(0.0) as f32;
            }
        }
        let tiles = Tiles::projected(Arc::new(dem), "EPSG:32633").unwrap();
        let png = tiles.render(Wgs84::new(48.3, 14.3, 300.0), 17, x17, y17).unwrap();
        let img = image::load_from_memory(&png).unwrap().to_luma8();
        let flat = img.get_pixel(0, 0)[0];
        assert_ne!(flat, 234, "the terrain covers the tile");
        let (mut n, mut sx, mut sy) = (0.0, 0.0, 0.0);
        for (px, py, p) in img.enumerate_pixels() {
            if p[0].abs_diff(flat) > 3 {
                n += 1.0;
                sx += f64::from(px) + 0.5;
                sy += f64::from(py) + 0.5;
            }
        }
        // The cone is 40 m across: about 34 px at 1.19 m per pixel.
        assert!((700.0..1200.0).contains(&n), "{n} pixels shaded as slopes");
        let (cx, cy) = (sx / n, sy / n);
        assert!(
            (cx - 128.0).abs() < 1.5 && (cy - 128.0).abs() < 1.5,
            "cone drawn at pixel ({cx:.1}, {cy:.1}), not (128, 128)"
        );
        assert!(Tiles::projected(Arc::new(Dem::flat(0.0, 0.0, 1.0, 1.0, 1.0, 0.0)), "EPSG:4326").is_err());
        assert!(Tiles::projected(Arc::new(Dem::flat(0.0, 0.0, 1.0, 1.0, 1.0, 0.0)), "EPSG:99999").is_err());
    }
}
