//! Offline map tiles: `/tiles/{z}/{x}/{y}.png` in the web-mercator scheme every web map uses,
//! hillshaded from the mission's terrain (the DEM of `serve --dem`, in the frame of the newest
//! open mission), so the map works at a command post with no internet. Without terrain, or
//! outside it, tiles are a plain light ground colour. Rendered tiles are cached.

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

/// Terrain and cache.
#[derive(Debug)]
pub struct Tiles {
    dem: Arc<Dem>,
    cache: Mutex<Cache>,
}

impl Tiles {
    pub fn new(dem: Arc<Dem>) -> Tiles {
        Tiles { dem, cache: Mutex::new(HashMap::new()) }
    }

    /// A tile as PNG, hillshaded where the terrain covers it.
    pub fn render(&self, origin: Wgs84, z: u32, x: u32, y: u32) -> Result<Arc<Vec<u8>>, image::ImageError> {
        let key = (origin.lat_deg.to_bits() ^ origin.lon_deg.to_bits().rotate_left(17), z, x, y);
        if let Some(t) = self.cache.lock().expect("tiles").get(&key) {
            return Ok(t.clone());
        }
        let frame = MissionFrame::new(origin);
        // The tile is small next to the earth's curvature: mission coordinates of the corners,
        // interpolated bilinearly, are within millimetres at the zoom levels served.
        let corner = |px: f64, py: f64| {
            let (lat, lon) = tile_to_lat_lon(z, f64::from(x) + px, f64::from(y) + py);
            let e = frame.to_enu(&Wgs84::new(lat, lon, origin.alt_m));
            (e.e, e.n)
        };
        let (nw, ne, sw, se) = (corner(0.0, 0.0), corner(1.0, 0.0), corner(0.0, 1.0), corner(1.0, 1.0));
        let (x0, y0, x1, y1) = self.dem.bounds();
        let mut img = image::RgbaImage::from_pixel(SIZE, SIZE, image::Rgba([236, 234, 226, 255]));
        let overlaps = [nw, ne, sw, se].iter().map(|c| c.0).fold(f64::INFINITY, f64::min) <= x1
            && [nw, ne, sw, se].iter().map(|c| c.0).fold(f64::NEG_INFINITY, f64::max) >= x0
            && [nw, ne, sw, se].iter().map(|c| c.1).fold(f64::INFINITY, f64::min) <= y1
            && [nw, ne, sw, se].iter().map(|c| c.1).fold(f64::NEG_INFINITY, f64::max) >= y0;
        if overlaps {
            // Sun from the north-west, 45° up: the cartographic convention.
            let sun = nalgebra::Vector3::new(-1.0, 1.0, 2f64.sqrt()).normalize();
            for py in 0..SIZE {
                let v = (f64::from(py) + 0.5) / f64::from(SIZE);
                for px in 0..SIZE {
                    let u = (f64::from(px) + 0.5) / f64::from(SIZE);
                    let lerp = |a: f64, b: f64, c: f64, d: f64| {
                        (a * (1.0 - u) + b * u) * (1.0 - v) + (c * (1.0 - u) + d * u) * v
                    };
                    let e = lerp(nw.0, ne.0, sw.0, se.0);
                    let n = lerp(nw.1, ne.1, sw.1, se.1);
                    if let Some(normal) = self.dem.normal(e, n) {
                        let shade = normal.dot(&sun).clamp(0.0, 1.0);
                        let g = (70.0 + 185.0 * shade) as u8;
                        img.put_pixel(px, py, image::Rgba([g, g.saturating_add(4), g.saturating_sub(6), 255]));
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
}
