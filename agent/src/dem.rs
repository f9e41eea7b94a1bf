//! Digital elevation models: one raster type with height and normal queries, shared by the
//! simulator and the integrator. Loads GeoTIFF (geotransform and nodata honoured), AOS-style
//! `.obj` meshes (rasterised), or generates fractal terrain.
//!
//! Coordinates are mission-local metres (x east, y north); heights are metres up. A projected
//! GeoTIFF is placed in the mission frame by subtracting a centre given in the file's CRS (as the
//! AOS tools do with `centerGKM31`); the small grid convergence of the projection is ignored.

use nalgebra::Vector3;
use noise::{Fbm, MultiFractal, NoiseFn, Perlin};
use std::path::Path;

/// GeoTIFF GeoKeys (GeoTIFF 1.0 spec, section 6.2).
const GT_MODEL_TYPE: u16 = 1024;
const GT_RASTER_TYPE: u16 = 1025;
const GEOGRAPHIC_CRS: u16 = 2048;
const PROJECTED_CRS: u16 = 3072;

#[derive(Debug, thiserror::Error)]
pub enum DemError {
    // `err`, not `source`: that name makes it the error's source too, printed twice in chains.
    #[error("cannot read {path}: {err}")]
    Io { path: String, err: std::io::Error },
    #[error("{path} is not a usable GeoTIFF: {why}")]
    GeoTiff { path: String, why: String },
    #[error("{path} is not a usable OBJ mesh: {why}")]
    Obj { path: String, why: String },
    #[error("bad terrain parameters: {0}")]
    Params(String),
}

/// The most samples a raster built here may have: beyond this it is not memory but an abort.
pub const MAX_SAMPLES: f64 = 50e6;

/// A height raster. Sample (col, row) sits at `(x0 + col * res, y0 - row * res)`: rows run
/// southwards from the north edge, as in GeoTIFF. `NaN` marks no data.
#[derive(Debug, Clone)]
pub struct Dem {
    /// Position of sample (0, 0), the north-west one.
    pub x0: f64,
    pub y0: f64,
    pub res: f64,
    pub cols: usize,
    pub rows: usize,
    pub heights: Vec<f32>,
}

impl Dem {
    /// A flat plane at height `z` over `[x_min, x_max] x [y_min, y_max]`.
    pub fn flat(x_min: f64, y_min: f64, x_max: f64, y_max: f64, res: f64, z: f32) -> Dem {
        let cols = ((x_max - x_min) / res).ceil() as usize + 1;
        let rows = ((y_max - y_min) / res).ceil() as usize + 1;
        Dem { x0: x_min, y0: y_max, res, cols, rows, heights: vec![z; cols * rows] }
    }

    /// Fractal (fBm Perlin) terrain of `relief` metres amplitude, centred on the origin, with
    /// slopes limited to `max_slope_deg` by scaling the relief down where needed.
    pub fn fractal(size: f64, res: f64, relief: f64, max_slope_deg: f64, seed: u32) -> Result<Dem, DemError> {
        if !(size > 0.0 && res > 0.0 && relief >= 0.0 && (0.0..89.0).contains(&max_slope_deg)) {
            return Err(DemError::Params(format!(
                "size {size}, resolution {res}, relief {relief}, max slope {max_slope_deg}"
            )));
        }
        let samples = (size / res + 1.0).powi(2);
        if samples > MAX_SAMPLES {
            return Err(DemError::Params(format!(
                "size {size} m at resolution {res} m gives {samples:.0} samples; choose a coarser one"
            )));
        }
        let half = size / 2.0;
        let mut dem = Dem::flat(-half, -half, half, half, res, 0.0);
        // Features of about 60 m: hills, not bumps, like the paper's sites.
        let fbm = Fbm::<Perlin>::new(seed).set_octaves(5).set_frequency(1.0 / 60.0).set_persistence(0.45);
        for r in 0..dem.rows {
            for c in 0..dem.cols {
                let (x, y) = dem.position(c, r);
                dem.heights[r * dem.cols + c] = (fbm.get([x, y]) * relief) as f32;
            }
        }
        let limit = max_slope_deg.to_radians().tan();
        let steepest = dem.max_gradient();
        if steepest > limit {
            let k = (limit / steepest) as f32;
            dem.heights.iter_mut().for_each(|h| *h *= k);
        }
        Ok(dem)
    }

    /// Reads a single-band GeoTIFF. `centre` (in the file's CRS) becomes the mission origin.
    pub fn from_geotiff(path: &Path, centre: (f64, f64)) -> Result<Dem, DemError> {
        let p = path.display().to_string();
        let file = std::fs::File::open(path).map_err(|err| DemError::Io { path: p.clone(), err })?;
        let bad = |why: String| DemError::GeoTiff { path: p.clone(), why };
        let mut dec = tiff::decoder::Decoder::new(std::io::BufReader::new(file)).map_err(|e| bad(e.to_string()))?;
        let (w, h) = dec.dimensions().map_err(|e| bad(e.to_string()))?;
        use tiff::tags::Tag;
        let scale = dec.get_tag_f64_vec(Tag::ModelPixelScaleTag).map_err(|_| bad("no ModelPixelScale tag".into()))?;
        let tie = dec.get_tag_f64_vec(Tag::ModelTiepointTag).map_err(|_| bad("no ModelTiepoint tag".into()))?;
        if scale.len() < 2 || tie.len() < 6 || scale[0] <= 0.0 || (scale[0] - scale[1]).abs() > 1e-9 * scale[0] {
            return Err(bad(format!("unsupported geotransform: scale {scale:?}")));
        }
        let nodata: Option<f64> = dec
            .get_tag_ascii_string(Tag::GdalNodata)
            .ok()
            .and_then(|s| s.trim_matches(char::from(0)).trim().parse().ok());
        let values: Vec<f64> = match dec.read_image().map_err(|e| bad(e.to_string()))? {
            tiff::decoder::DecodingResult::F32(v) => v.into_iter().map(f64::from).collect(),
            tiff::decoder::DecodingResult::F64(v) => v,
            tiff::decoder::DecodingResult::U16(v) => v.into_iter().map(f64::from).collect(),
            tiff::decoder::DecodingResult::I16(v) => v.into_iter().map(f64::from).collect(),
            tiff::decoder::DecodingResult::I32(v) => v.into_iter().map(f64::from).collect(),
            tiff::decoder::DecodingResult::U8(v) => v.into_iter().map(f64::from).collect(),
            _ => return Err(bad("unsupported sample format".into())),
        };
        if values.len() != w as usize * h as usize {
            return Err(bad("more than one band".into()));
        }
        let res = scale[0];
        // Tiepoint maps raster (i, j) to model (x, y); GeoTIFF's default PixelIsArea puts the
        // tie on the pixel corner, so sample centres are half a pixel in.
        let (x_corner, y_corner) = (tie[3] - tie[0] * res, tie[4] + tie[1] * res);
        let heights = values
            .into_iter()
            .map(|v| if nodata.is_some_and(|n| (v - n).abs() < 1e-6) || !v.is_finite() { f32::NAN } else { v as f32 })
            .collect();
        Ok(Dem {
            x0: x_corner + res / 2.0 - centre.0,
            y0: y_corner - res / 2.0 - centre.1,
            res,
            cols: w as usize,
            rows: h as usize,
            heights,
        })
    }

    /// The EPSG code of a GeoTIFF's projected CRS from its GeoKey directory; `None` when it
    /// names none (a mission-frame DEM as `aos-agent` writes them, or a user-defined CRS).
    /// A geographic CRS (degrees) is refused: heights over degrees give no slopes in metres.
    pub fn geotiff_epsg(path: &Path) -> Result<Option<u16>, DemError> {
        let p = path.display().to_string();
        let file = std::fs::File::open(path).map_err(|err| DemError::Io { path: p.clone(), err })?;
        let bad = |why: String| DemError::GeoTiff { path: p.clone(), why };
        let mut dec = tiff::decoder::Decoder::new(std::io::BufReader::new(file)).map_err(|e| bad(e.to_string()))?;
        let Ok(keys) = dec.get_tag_u16_vec(tiff::tags::Tag::GeoKeyDirectoryTag) else { return Ok(None) };
        // Header of 4, then entries of 4: (key, tag location, count, value); location 0 = inline.
        let entry = |key: u16| keys.get(4..)?.chunks_exact(4).find(|e| e[0] == key && e[1] == 0).map(|e| e[3]);
        match (entry(PROJECTED_CRS), entry(GEOGRAPHIC_CRS)) {
            // 32767 is "user-defined": the file carries its own parameters, not a code.
            (Some(code), _) if code != 32767 => Ok(Some(code)),
            (None, Some(code)) => Err(bad(format!(
                "its CRS is geographic (EPSG:{code}, degrees); reproject it to a projected CRS such as UTM"
            ))),
            _ => Ok(None),
        }
    }

    /// Rasterises an AOS-style OBJ mesh (x east, y south, z = -elevation) at `res` metres.
    pub fn from_obj(path: &Path, res: f64) -> Result<Dem, DemError> {
        let p = path.display().to_string();
        let bad = |why: String| DemError::Obj { path: p.clone(), why };
        let (models, _) = tobj::load_obj(path, &tobj::LoadOptions { triangulate: true, ..Default::default() })
            .map_err(|e| bad(e.to_string()))?;
        let mut tris: Vec<[Vector3<f64>; 3]> = Vec::new();
        for m in &models {
            let v = &m.mesh.positions;
            let at = |i: u32| {
                let i = i as usize * 3;
                Vector3::new(f64::from(v[i]), -f64::from(v[i + 1]), -f64::from(v[i + 2]))
            };
            for t in m.mesh.indices.chunks_exact(3) {
                tris.push([at(t[0]), at(t[1]), at(t[2])]);
            }
        }
        if tris.is_empty() {
            return Err(bad("no triangles".into()));
        }
        let (mut lo, mut hi) = (Vector3::repeat(f64::INFINITY), Vector3::repeat(f64::NEG_INFINITY));
        for v in tris.iter().flatten() {
            lo = lo.inf(v);
            hi = hi.sup(v);
        }
        let cells = ((hi.x - lo.x) / res + 1.0) * ((hi.y - lo.y) / res + 1.0);
        if res.is_nan() || res <= 0.0 || cells > MAX_SAMPLES {
            return Err(bad(format!("resolution {res} m gives {cells:.0} samples; choose a coarser one")));
        }
        let mut dem = Dem::flat(lo.x, lo.y, hi.x, hi.y, res, f32::NAN);
        for [a, b, c] in &tris {
            let (c0, r1) = dem.index_f(a.x.min(b.x).min(c.x), a.y.min(b.y).min(c.y));
            let (c1, r0) = dem.index_f(a.x.max(b.x).max(c.x), a.y.max(b.y).max(c.y));
            let d = (b.y - c.y) * (a.x - c.x) + (c.x - b.x) * (a.y - c.y);
            if d.abs() < 1e-12 {
                continue;
            }
            for r in (r0.floor().max(0.0) as usize)..=(r1.ceil() as usize).min(dem.rows - 1) {
                for col in (c0.floor().max(0.0) as usize)..=(c1.ceil() as usize).min(dem.cols - 1) {
                    let (x, y) = dem.position(col, r);
                    let l1 = ((b.y - c.y) * (x - c.x) + (c.x - b.x) * (y - c.y)) / d;
                    let l2 = ((c.y - a.y) * (x - c.x) + (a.x - c.x) * (y - c.y)) / d;
                    let l3 = 1.0 - l1 - l2;
                    if l1 >= -1e-9 && l2 >= -1e-9 && l3 >= -1e-9 {
                        dem.heights[r * dem.cols + col] = (l1 * a.z + l2 * b.z + l3 * c.z) as f32;
                    }
                }
            }
        }
        Ok(dem)
    }

    /// Writes the raster as a single-band float GeoTIFF (ModelPixelScale + ModelTiepoint,
    /// PixelIsArea, nodata NaN) in mission coordinates, and an AOS-style `dem_info.json` beside
    /// it whose centre (0, 0) makes [`Dem::from_geotiff`] place it back exactly.
    pub fn write_geotiff(&self, path: &Path) -> Result<(), DemError> {
        self.write_tiff(path, None)?;
        let info = serde_json::json!({ "centerGKM31": [0.0, 0.0], "note": "mission-frame DEM written by aos-agent" });
        std::fs::write(path.with_file_name("dem_info.json"), info.to_string())
            .map_err(|err| DemError::Io { path: path.display().to_string(), err })
    }

    /// Writes the raster as a GeoTIFF whose coordinates are in the projected CRS `EPSG:epsg`,
    /// said so in its GeoKey directory (as GIS tools write terrain).
    pub fn write_geotiff_projected(&self, path: &Path, epsg: u16) -> Result<(), DemError> {
        self.write_tiff(path, Some(epsg))
    }

    fn write_tiff(&self, path: &Path, epsg: Option<u16>) -> Result<(), DemError> {
        let p = path.display().to_string();
        let io = |e: std::io::Error| DemError::Io { path: p.clone(), err: e };
        let bad = |e: tiff::TiffError| DemError::GeoTiff { path: p.clone(), why: e.to_string() };
        let file = std::fs::File::create(path).map_err(io)?;
        let mut enc = tiff::encoder::TiffEncoder::new(std::io::BufWriter::new(file)).map_err(bad)?;
        let mut img =
            enc.new_image::<tiff::encoder::colortype::Gray32Float>(self.cols as u32, self.rows as u32).map_err(bad)?;
        use tiff::tags::Tag;
        img.encoder().write_tag(Tag::ModelPixelScaleTag, &[self.res, self.res, 0.0][..]).map_err(bad)?;
        // Tie raster corner (0, 0) to the north-west corner of sample (0, 0)'s pixel.
        let tie = [0.0, 0.0, 0.0, self.x0 - self.res / 2.0, self.y0 + self.res / 2.0, 0.0];
        img.encoder().write_tag(Tag::ModelTiepointTag, &tie[..]).map_err(bad)?;
        if let Some(epsg) = epsg {
            // GeoKey directory (GeoTIFF 1.0, section 2.4): header, then (key, location 0 =
            // value inline, count 1, value): model type projected, raster PixelIsArea, the CRS.
            let keys = [1, 1, 0, 3, GT_MODEL_TYPE, 0, 1, 1, GT_RASTER_TYPE, 0, 1, 1, PROJECTED_CRS, 0, 1, epsg];
            img.encoder().write_tag(Tag::GeoKeyDirectoryTag, &keys[..]).map_err(bad)?;
        }
        img.encoder().write_tag(Tag::GdalNodata, "nan").map_err(bad)?;
        img.write_data(&self.heights).map_err(bad)
    }

    /// Mission-frame position of sample (col, row).
    pub fn position(&self, col: usize, row: usize) -> (f64, f64) {
        (self.x0 + col as f64 * self.res, self.y0 - row as f64 * self.res)
    }

    /// Fractional (col, row) of a position.
    fn index_f(&self, x: f64, y: f64) -> (f64, f64) {
        ((x - self.x0) / self.res, (self.y0 - y) / self.res)
    }

    /// Bilinear height at (x, y); `None` outside the raster or next to no-data.
    #[inline]
    pub fn height(&self, x: f64, y: f64) -> Option<f64> {
        let (cf, rf) = self.index_f(x, y);
        if !(cf >= 0.0 && rf >= 0.0) {
            return None;
        }
        let (c, r) = (cf as usize, rf as usize);
        if c + 1 >= self.cols || r + 1 >= self.rows {
            // On the last row/column exactly: no neighbour to blend with.
            if c < self.cols && r < self.rows && cf.fract() == 0.0 && rf.fract() == 0.0 {
                let h = self.heights[r * self.cols + c];
                return h.is_finite().then_some(f64::from(h));
            }
            return None;
        }
        let (fx, fy) = ((cf - c as f64) as f32, (rf - r as f64) as f32);
        let i = r * self.cols + c;
        let (h00, h10, h01, h11) =
            (self.heights[i], self.heights[i + 1], self.heights[i + self.cols], self.heights[i + self.cols + 1]);
        let h = (h00 * (1.0 - fx) + h10 * fx) * (1.0 - fy) + (h01 * (1.0 - fx) + h11 * fx) * fy;
        h.is_finite().then_some(f64::from(h))
    }

    /// Upward unit normal at (x, y) from central differences.
    pub fn normal(&self, x: f64, y: f64) -> Option<Vector3<f64>> {
        let d = self.res;
        let gx = (self.height(x + d, y)? - self.height(x - d, y)?) / (2.0 * d);
        let gy = (self.height(x, y + d)? - self.height(x, y - d)?) / (2.0 * d);
        Some(Vector3::new(-gx, -gy, 1.0).normalize())
    }

    /// The lowest and highest finite sample; `None` when none is finite.
    pub fn height_range(&self) -> Option<(f64, f64)> {
        let finite = self.heights.iter().copied().filter(|h| h.is_finite());
        let (lo, hi) = finite.fold((f32::INFINITY, f32::NEG_INFINITY), |(a, b), h| (a.min(h), b.max(h)));
        (lo <= hi).then(|| (f64::from(lo), f64::from(hi)))
    }

    /// Extent as (x_min, y_min, x_max, y_max).
    pub fn bounds(&self) -> (f64, f64, f64, f64) {
        let (x1, y1) = self.position(self.cols - 1, self.rows - 1);
        (self.x0, y1, x1, self.y0)
    }

    /// Steepest gradient between neighbouring samples (rise over run).
    pub fn max_gradient(&self) -> f64 {
        let mut g = 0f64;
        for r in 0..self.rows {
            for c in 0..self.cols {
                let h = self.heights[r * self.cols + c];
                if c + 1 < self.cols {
                    g = g.max(f64::from((self.heights[r * self.cols + c + 1] - h).abs()) / self.res);
                }
                if r + 1 < self.rows {
                    g = g.max(f64::from((self.heights[(r + 1) * self.cols + c] - h).abs()) / self.res);
                }
            }
        }
        g
    }

    /// Where the ray `origin + t * dir` (dir pointing down) meets the terrain, by fixed-point
    /// iteration on the height (converges for slopes well under the ray's steepness, which holds
    /// for a downward camera over terrain of <= 30 degrees). `None` if it leaves the raster.
    #[inline]
    pub fn intersect(&self, origin: &Vector3<f64>, dir: &Vector3<f64>, z_guess: f64) -> Option<Vector3<f64>> {
        if dir.z > -1e-6 {
            return None;
        }
        let mut z = z_guess;
        let mut p = Vector3::zeros();
        for _ in 0..8 {
            let t = (z - origin.z) / dir.z;
            p = origin + dir * t;
            let h = self.height(p.x, p.y)?;
            if (h - z).abs() < 1e-3 {
                // The ray's own point: on the ray exactly, within 1 mm of the terrain.
                return Some(p);
            }
            z = h;
        }
        Some(p)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn geotiff_round_trip() {
        let d = Dem::fractal(40.0, 0.5, 5.0, 30.0, 3).unwrap();
        let dir = std::env::temp_dir().join(format!("aos-dem-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("dem.tif");
        d.write_geotiff(&path).unwrap();
        let back = Dem::from_geotiff(&path, (0.0, 0.0)).unwrap();
        assert_eq!((back.cols, back.rows), (d.cols, d.rows));
        assert!((back.x0 - d.x0).abs() < 1e-9 && (back.y0 - d.y0).abs() < 1e-9);
        assert_eq!(back.heights, d.heights);
        assert!(dir.join("dem_info.json").exists());
        assert_eq!(Dem::geotiff_epsg(&path).unwrap(), None, "a mission-frame DEM names no CRS");
        // In UTM 33N, said so in the GeoKeys.
        let utm = Dem { x0: d.x0 + 500_000.0, y0: d.y0 + 5_350_000.0, ..d.clone() };
        let upath = dir.join("utm.tif");
        utm.write_geotiff_projected(&upath, 32633).unwrap();
        assert_eq!(Dem::geotiff_epsg(&upath).unwrap(), Some(32633));
        let back = Dem::from_geotiff(&upath, (0.0, 0.0)).unwrap();
        assert!((back.x0 - utm.x0).abs() < 1e-6 && (back.y0 - utm.y0).abs() < 1e-6);
        // A geographic CRS is refused with the reason.
        {
            let file = std::fs::File::create(&upath).unwrap();
            let mut enc = tiff::encoder::TiffEncoder::new(file).unwrap();
            let mut img = enc.new_image::<tiff::encoder::colortype::Gray32Float>(2, 2).unwrap();
            let keys: [u16; 8] = [1, 1, 0, 1, GEOGRAPHIC_CRS, 0, 1, 4326];
            img.encoder().write_tag(tiff::tags::Tag::GeoKeyDirectoryTag, &keys[..]).unwrap();
            img.write_data(&[0.0f32; 4]).unwrap();
        }
        let why = Dem::geotiff_epsg(&upath).unwrap_err().to_string();
        assert!(why.contains("EPSG:4326") && why.contains("projected"), "{why}");
        std::fs::remove_dir_all(dir).unwrap();
    }

    #[test]
    fn bilinear_heights_and_bounds() {
        let mut d = Dem::flat(0.0, 0.0, 2.0, 2.0, 1.0, 0.0);
        assert_eq!((d.cols, d.rows), (3, 3));
        // Height = x + 2y on the samples.
        for r in 0..3 {
            for c in 0..3 {
                let (x, y) = d.position(c, r);
                d.heights[r * 3 + c] = (x + 2.0 * y) as f32;
            }
        }
        assert!((d.height(0.5, 1.25).unwrap() - 3.0).abs() < 1e-6);
        assert!((d.height(2.0, 0.0).unwrap() - 2.0).abs() < 1e-6, "corner sample");
        assert_eq!(d.height(2.1, 0.0), None);
        assert_eq!(d.height(f64::NAN, 0.0), None);
        let n = d.normal(1.0, 1.0).unwrap();
        assert!((n - Vector3::new(-1.0, -2.0, 1.0).normalize()).norm() < 1e-9);
        d.heights[4] = f32::NAN;
        assert_eq!(d.height(0.9, 0.9), None, "no-data poisons its neighbourhood");
        assert_eq!(d.bounds(), (0.0, 0.0, 2.0, 2.0));
    }

    #[test]
    fn fractal_respects_the_slope_limit_and_seed() {
        let a = Dem::fractal(100.0, 1.0, 40.0, 30.0, 7).unwrap();
        let b = Dem::fractal(100.0, 1.0, 40.0, 30.0, 7).unwrap();
        let c = Dem::fractal(100.0, 1.0, 40.0, 30.0, 8).unwrap();
        assert_eq!(a.heights, b.heights);
        assert_ne!(a.heights, c.heights);
        assert!(a.max_gradient() <= 30f64.to_radians().tan() + 1e-6);
        let spread =
            a.heights.iter().fold(f32::MIN, |m, h| m.max(*h)) - a.heights.iter().fold(f32::MAX, |m, h| m.min(*h));
        assert!(spread > 1.0, "terrain is not flat: {spread}");
        assert!(Dem::fractal(100.0, 0.0, 1.0, 30.0, 1).is_err());
        assert!(Dem::fractal(f64::NAN, 1.0, 1.0, 30.0, 1).is_err());
        // A raster too fine to allocate is refused, not an abort.
        let e = Dem::fractal(90.0, 1e-4, 1.0, 30.0, 1).unwrap_err().to_string();
        assert!(e.contains("coarser"), "{e}");
        // The cause is said once, also where the error's chain is printed (anyhow's `{:#}`).
        let e = Dem::from_geotiff(Path::new("/nonexistent/dem.tif"), (0.0, 0.0)).unwrap_err();
        let chain = format!("{:#}", anyhow::Error::from(e));
        assert_eq!(chain.matches("No such file").count(), 1, "{chain}");
    }

    #[test]
    fn ray_meets_sloped_terrain() {
        let mut d = Dem::flat(-50.0, -50.0, 50.0, 50.0, 0.5, 0.0);
        for r in 0..d.rows {
            for c in 0..d.cols {
                let (x, _) = d.position(c, r);
                d.heights[r * d.cols + c] = (0.4 * x) as f32; // about 22 degrees
            }
        }
        let o = Vector3::new(0.0, 0.0, 35.0);
        let dir = Vector3::new(0.3, 0.1, -1.0).normalize();
        let p = d.intersect(&o, &dir, 0.0).unwrap();
        assert!((p.z - 0.4 * p.x).abs() < 1e-2, "{p:?}");
        let along = (p - o).normalize();
        assert!((along - dir).norm() < 1e-6);
    }

    #[test]
    fn aos_obj_plane_and_open_field_geotiff() {
        let data = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shared/data");
        if !data.exists() {
            eprintln!("SKIPPED: ../shared/data is absent (real DEM files for this test)");
            return;
        }
        let plane = Dem::from_obj(&data.join("aos-misc/zero_plane.obj"), 10.0).unwrap();
        assert_eq!(plane.height(3.0, -7.0), Some(0.0));
        // open_field: 0.5 m DEM in GK-M31 around the flight's centre; start height 285.48 m.
        let dem = Dem::from_geotiff(&data.join("aos-open-field/DEM/dem.tif"), (73674.80240903652, 355747.59297018684))
            .unwrap();
        assert!((dem.res - 0.5).abs() < 1e-9, "{}", dem.res);
        let (x0, y0, x1, y1) = dem.bounds();
        assert!(x0 < -50.0 && x1 > 50.0 && y0 < -50.0 && y1 > 50.0, "{:?}", dem.bounds());
        let start = dem.height(73731.66832550615 - 73674.80240903652, 355748.8056906797 - 355747.59297018684).unwrap();
        assert!((start - 285.48).abs() < 3.0, "terrain at the take-off point {start}");
    }
}
