//! Scene descriptions (TOML) and the world they generate: terrain, forest as many small
//! occluders, persons, distractors and a ground temperature field. Everything is seeded, so a
//! scene file always gives the same world.

use crate::dem::{Dem, DemError};
use noise::{Fbm, MultiFractal, NoiseFn, Perlin};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use serde::{Deserialize, Serialize};
use std::path::PathBuf;

pub const KELVIN: f64 = 273.15;

/// A scene file. Unknown keys are errors, so a typo never silently falls back to a default.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SceneConfig {
    /// Seed of everything random in the scene and the flight.
    pub seed: u64,
    #[serde(default)]
    pub terrain: TerrainConfig,
    #[serde(default)]
    pub forest: ForestConfig,
    #[serde(default)]
    pub persons: PersonsConfig,
    #[serde(default)]
    pub distractors: DistractorConfig,
    #[serde(default)]
    pub temperatures: TemperatureConfig,
    #[serde(default)]
    pub camera: CameraConfig,
    #[serde(default)]
    pub flight: FlightConfig,
    #[serde(default)]
    pub pose_errors: PoseErrorConfig,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields, tag = "kind", rename_all = "snake_case")]
pub enum TerrainConfig {
    /// fBm terrain: `relief_m` amplitude, slopes limited to `max_slope_deg`.
    Fractal {
        size_m: f64,
        resolution_m: f64,
        relief_m: f64,
        max_slope_deg: f64,
    },
    Flat {
        size_m: f64,
    },
    /// A GeoTIFF in a projected CRS; `centre` (file CRS) becomes the mission origin.
    Geotiff {
        path: PathBuf,
        centre: [f64; 2],
    },
    /// An AOS-style OBJ mesh (x east, y south, z = -elevation).
    Obj {
        path: PathBuf,
        resolution_m: f64,
    },
}

impl Default for TerrainConfig {
    fn default() -> Self {
        TerrainConfig::Fractal { size_m: 90.0, resolution_m: 0.5, relief_m: 6.0, max_slope_deg: 30.0 }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ForestType {
    Conifer,
    Broadleaf,
    Mixed,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Season {
    LeafOn,
    LeafOff,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ForestConfig {
    pub kind: ForestType,
    pub season: Season,
    /// Trees per hectare, 300..1000 in the paper's forests.
    pub density_per_ha: f64,
    /// Scales the number of occluders per crown (1 = calibrated to 50-90 % single-frame occlusion).
    pub foliage: f64,
    pub height_m: [f64; 2],
}

impl Default for ForestConfig {
    fn default() -> Self {
        ForestConfig {
            kind: ForestType::Mixed,
            season: Season::LeafOn,
            density_per_ha: 600.0,
            foliage: 1.0,
            height_m: [14.0, 24.0],
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PersonPose {
    Lying,
    Sitting,
    Standing,
    Curled,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlacedPerson {
    /// Mission-frame east, north in metres.
    pub at: [f64; 2],
    pub pose: PersonPose,
    /// Heading of the body axis, degrees.
    #[serde(default)]
    pub heading_deg: f64,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PersonsConfig {
    /// Persons placed at random within `spread_m` of the flight line.
    pub random: usize,
    pub spread_m: f64,
    pub placed: Vec<PlacedPerson>,
    /// Surface temperature range, Celsius (clothing to skin).
    pub surface_c: [f64; 2],
    /// Chance that a random person lies 0.5-1.5 m from the one placed before (a party that
    /// stayed together); 0 places every one independently.
    pub grouped: f64,
}

impl Default for PersonsConfig {
    fn default() -> Self {
        PersonsConfig { random: 3, spread_m: 12.0, placed: Vec::new(), surface_c: [25.0, 37.0], grouped: 0.0 }
    }
}

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DistractorConfig {
    pub warm_rocks: usize,
    pub sunlit_patches: usize,
    pub stumps: usize,
    pub animals: usize,
}

impl Default for DistractorConfig {
    fn default() -> Self {
        DistractorConfig { warm_rocks: 4, sunlit_patches: 5, stumps: 6, animals: 1 }
    }
}

/// Temperatures in Celsius at the edge (kelvin inside).
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TemperatureConfig {
    pub ground_c: f64,
    /// Peak-to-peak spatial variation of the ground.
    pub ground_variation_c: f64,
    pub canopy_c: f64,
    pub canopy_variation_c: f64,
    pub trunk_c: f64,
    pub sky_c: f64,
}

impl Default for TemperatureConfig {
    fn default() -> Self {
        TemperatureConfig {
            ground_c: 6.0,
            ground_variation_c: 3.0,
            canopy_c: 4.0,
            canopy_variation_c: 2.0,
            trunk_c: 5.0,
            sky_c: -30.0,
        }
    }
}

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CameraConfig {
    pub size: u32,
    pub f_factor: f64,
    /// Noise-equivalent temperature difference, kelvin (FLIR Vue Pro: < 0.05 K).
    pub netd_k: f64,
    /// Per-frame offset drift (random walk step), kelvin.
    pub drift_k: f64,
    /// Relative darkening at the image corners (0 = none).
    pub vignetting: f64,
    /// 16: raw counts as 16-bit TIFF like F6; 8: PNG over `range_c`.
    pub bit_depth: u8,
    /// Counts per kelvin and counts at 0 C for 16-bit output.
    pub counts_per_k: f64,
    pub counts_at_0c: f64,
    /// Temperatures mapped to 0 and 255 in 8-bit output.
    pub range_c: [f64; 2],
}

impl Default for CameraConfig {
    fn default() -> Self {
        CameraConfig {
            size: 512,
            f_factor: 0.95,
            netd_k: 0.05,
            drift_k: 0.05,
            vignetting: 0.05,
            bit_depth: 16,
            counts_per_k: 8.0,
            counts_at_0c: 5800.0,
            range_c: [-5.0, 35.0],
        }
    }
}

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FlightConfig {
    /// Start of the line, mission frame metres.
    pub start: [f64; 2],
    /// Direction of flight, degrees clockwise from north.
    pub heading_deg: f64,
    pub length_m: f64,
    pub altitude_agl_m: f64,
    pub speed_mps: f64,
    pub frame_interval_s: f64,
}

impl Default for FlightConfig {
    fn default() -> Self {
        FlightConfig {
            start: [0.0, -14.5],
            heading_deg: 0.0,
            length_m: 29.0,
            altitude_agl_m: 35.0,
            speed_mps: 1.0,
            frame_interval_s: 1.0,
        }
    }
}

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PoseErrorConfig {
    /// Per-flight GPS bias, standard deviation per horizontal axis, metres.
    pub gps_bias_m: f64,
    /// GPS random-walk step per frame, metres.
    pub gps_walk_m: f64,
    /// Barometric/GPS height error, standard deviation, metres.
    pub height_m: f64,
    /// IMU roll/pitch noise per frame, degrees.
    pub imu_noise_deg: f64,
    /// Compass resolution, degrees.
    pub compass_step_deg: f64,
    /// Per-flight compass bias, standard deviation, degrees.
    pub compass_bias_deg: f64,
    /// Gimbal jitter of the true attitude, degrees.
    pub gimbal_jitter_deg: f64,
}

impl Default for PoseErrorConfig {
    fn default() -> Self {
        PoseErrorConfig {
            gps_bias_m: 1.0,
            gps_walk_m: 0.1,
            height_m: 0.3,
            imu_noise_deg: 0.3,
            compass_step_deg: 2.0,
            compass_bias_deg: 3.0,
            gimbal_jitter_deg: 0.3,
        }
    }
}

impl SceneConfig {
    pub fn from_toml(text: &str) -> Result<SceneConfig, String> {
        let c: SceneConfig = toml::from_str(text).map_err(|e| e.to_string())?;
        c.validate()?;
        Ok(c)
    }

    /// Range checks serde cannot express; each message names the key.
    pub fn validate(&self) -> Result<(), String> {
        let f = &self.forest;
        let check = |ok: bool, msg: String| if ok { Ok(()) } else { Err(msg) };
        check(
            (0.0..=3000.0).contains(&f.density_per_ha),
            format!("forest.density_per_ha = {} must be 0..3000", f.density_per_ha),
        )?;
        check(f.foliage >= 0.0 && f.foliage <= 10.0, format!("forest.foliage = {} must be 0..10", f.foliage))?;
        check(
            f.height_m[0] > 1.0 && f.height_m[1] >= f.height_m[0],
            format!("forest.height_m = {:?} must be [min, max] with min > 1", f.height_m),
        )?;
        if let TerrainConfig::Fractal { size_m, .. } | TerrainConfig::Flat { size_m } = self.terrain {
            check(
                size_m.is_finite() && (1.0..=5000.0).contains(&size_m),
                format!("terrain.size_m = {size_m} must be 1..5000"),
            )?;
        }
        let p = &self.persons;
        check(p.surface_c[0] <= p.surface_c[1], format!("persons.surface_c = {:?} must be [low, high]", p.surface_c))?;
        check((0.0..=1.0).contains(&p.grouped), format!("persons.grouped = {} must be 0..1", p.grouped))?;
        let c = &self.camera;
        check((16..=4096).contains(&c.size), format!("camera.size = {} must be 16..4096", c.size))?;
        check(c.f_factor > 0.05 && c.f_factor < 5.0, format!("camera.f_factor = {} must be 0.05..5", c.f_factor))?;
        check(c.bit_depth == 8 || c.bit_depth == 16, format!("camera.bit_depth = {} must be 8 or 16", c.bit_depth))?;
        check(c.range_c[1] > c.range_c[0], format!("camera.range_c = {:?} must increase", c.range_c))?;
        let fl = &self.flight;
        check(fl.altitude_agl_m > 2.0, format!("flight.altitude_agl_m = {} must be > 2", fl.altitude_agl_m))?;
        check(
            fl.speed_mps > 0.0 && fl.frame_interval_s > 0.0,
            "flight.speed_mps and flight.frame_interval_s must be > 0".into(),
        )?;
        check(
            fl.length_m >= 0.0 && fl.length_m <= 5000.0,
            format!("flight.length_m = {} must be 0..5000", fl.length_m),
        )?;
        let e = &self.pose_errors;
        check(e.compass_step_deg >= 0.0, "pose_errors.compass_step_deg must be >= 0".into())?;
        for (k, v) in [
            ("gps_bias_m", e.gps_bias_m),
            ("gps_walk_m", e.gps_walk_m),
            ("imu_noise_deg", e.imu_noise_deg),
            ("compass_bias_deg", e.compass_bias_deg),
            ("height_m", e.height_m),
            ("gimbal_jitter_deg", e.gimbal_jitter_deg),
        ] {
            check(v >= 0.0 && v.is_finite(), format!("pose_errors.{k} = {v} must be >= 0"))?;
        }
        Ok(())
    }
}

/// What kind of thing a splat belongs to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ObjectKind {
    Person,
    WarmRock,
    Stump,
    Animal,
    SunlitPatch,
}

/// A warm object with known truth.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Object {
    pub id: u32,
    pub kind: ObjectKind,
    pub pose: Option<PersonPose>,
    /// Centre on the ground, mission frame metres (z = terrain height).
    pub position: [f64; 3],
    /// Semi-axes (along, across, up), metres.
    pub size: [f64; 3],
    pub heading_deg: f64,
    /// Mean surface temperature, Celsius.
    pub temperature_c: f64,
}

/// A small sphere-like occluder or surface element, seen as a disc from any direction.
#[derive(Debug, Clone, Copy)]
pub struct Splat {
    pub pos: [f32; 3],
    pub radius: f32,
    pub temp_k: f32,
    /// 1 = foliage or trunk, 2 + object index for objects.
    pub owner: u32,
}

pub const OWNER_FOLIAGE: u32 = 1;

/// Splats binned on a horizontal grid, so a frame touches only the bins under its footprint.
#[derive(Debug, Clone)]
pub struct SplatGrid {
    pub x0: f64,
    pub y0: f64,
    pub cell: f64,
    pub cols: usize,
    pub rows: usize,
    /// Splats sorted by bin; bin b holds `splats[starts[b]..starts[b + 1]]`.
    pub splats: Vec<Splat>,
    pub starts: Vec<usize>,
}

impl SplatGrid {
    fn build(mut splats: Vec<Splat>, bounds: (f64, f64, f64, f64), cell: f64) -> SplatGrid {
        let (x0, y0) = (bounds.0, bounds.1);
        let cols = ((bounds.2 - x0) / cell).ceil().max(1.0) as usize;
        let rows = ((bounds.3 - y0) / cell).ceil().max(1.0) as usize;
        let bin = |s: &Splat| {
            let c = ((f64::from(s.pos[0]) - x0) / cell).floor().clamp(0.0, (cols - 1) as f64) as usize;
            let r = ((f64::from(s.pos[1]) - y0) / cell).floor().clamp(0.0, (rows - 1) as f64) as usize;
            r * cols + c
        };
        splats.sort_by_key(bin);
        let mut starts = vec![0; cols * rows + 1];
        for s in &splats {
            starts[bin(s) + 1] += 1;
        }
        for i in 1..starts.len() {
            starts[i] += starts[i - 1];
        }
        SplatGrid { x0, y0, cell, cols, rows, splats, starts }
    }

    /// Calls `f` with the splats of every bin overlapping the rectangle.
    pub fn for_each_in(&self, x_min: f64, y_min: f64, x_max: f64, y_max: f64, mut f: impl FnMut(&[Splat])) {
        let c0 = ((x_min - self.x0) / self.cell).floor().max(0.0) as usize;
        let r0 = ((y_min - self.y0) / self.cell).floor().max(0.0) as usize;
        let c1 = (((x_max - self.x0) / self.cell).floor().max(0.0) as usize).min(self.cols - 1);
        let r1 = (((y_max - self.y0) / self.cell).floor().max(0.0) as usize).min(self.rows - 1);
        for r in r0..=r1 {
            let (a, b) = (self.starts[r * self.cols + c0], self.starts[r * self.cols + c1 + 1]);
            if c0 <= c1 {
                f(&self.splats[a..b]);
            }
        }
    }
}

/// A ground temperature raster (kelvin), finer than the DEM.
#[derive(Debug, Clone)]
pub struct GroundField {
    pub x0: f64,
    pub y0: f64,
    pub res: f64,
    pub cols: usize,
    pub rows: usize,
    pub temp_k: Vec<f32>,
}

impl GroundField {
    #[inline]
    pub fn sample(&self, x: f64, y: f64) -> Option<f32> {
        let cf = (x - self.x0) / self.res;
        let rf = (y - self.y0) / self.res;
        if !(cf >= 0.0 && rf >= 0.0) {
            return None;
        }
        let (c, r) = (cf as usize, rf as usize);
        if c + 1 >= self.cols || r + 1 >= self.rows {
            return None;
        }
        let (fx, fy) = ((cf - c as f64) as f32, (rf - r as f64) as f32);
        let i = r * self.cols + c;
        let t = &self.temp_k;
        Some(
            (t[i] * (1.0 - fx) + t[i + 1] * fx) * (1.0 - fy)
                + (t[i + self.cols] * (1.0 - fx) + t[i + self.cols + 1] * fx) * fy,
        )
    }
}

/// Everything a camera can see.
#[derive(Debug, Clone)]
pub struct World {
    pub dem: Dem,
    pub ground: GroundField,
    pub splats: SplatGrid,
    pub objects: Vec<Object>,
    pub sky_k: f32,
    /// Lowest terrain height (metres), the bottom of every view's footprint.
    pub z_min: f64,
    /// Splats of each object (indices into `object_splats`), for visibility ground truth.
    pub object_points: Vec<Vec<[f32; 3]>>,
}

#[derive(Debug, thiserror::Error)]
pub enum SceneError {
    // Not `#[from]`: that makes the DEM error the source too, and the chain printed it twice.
    #[error("terrain: {0}")]
    Dem(DemError),
    #[error("scene: {0}")]
    Invalid(String),
}

impl From<DemError> for SceneError {
    fn from(e: DemError) -> Self {
        SceneError::Dem(e)
    }
}

/// The most trees a scene may hold: past this a forest is not slow but an out-of-memory abort
/// (a 100 km scene at 600 trees/ha would be 600 million).
const MAX_TREES: f64 = 5e6;

impl World {
    pub fn generate(cfg: &SceneConfig) -> Result<World, SceneError> {
        cfg.validate().map_err(SceneError::Invalid)?;
        let mut rng = StdRng::seed_from_u64(cfg.seed);
        let dem = match &cfg.terrain {
            TerrainConfig::Fractal { size_m, resolution_m, relief_m, max_slope_deg } => {
                Dem::fractal(*size_m, *resolution_m, *relief_m, *max_slope_deg, rng.random())?
            }
            TerrainConfig::Flat { size_m } => {
                Dem::flat(-size_m / 2.0, -size_m / 2.0, size_m / 2.0, size_m / 2.0, 1.0, 0.0)
            }
            TerrainConfig::Geotiff { path, centre } => Dem::from_geotiff(path, (centre[0], centre[1]))?,
            TerrainConfig::Obj { path, resolution_m } => Dem::from_obj(path, *resolution_m)?,
        };
        let bounds = dem.bounds();
        let trees = cfg.forest.density_per_ha * (bounds.2 - bounds.0) * (bounds.3 - bounds.1) / 1e4;
        if trees > MAX_TREES {
            return Err(SceneError::Invalid(format!(
                "the terrain ({:.0} x {:.0} m) at forest.density_per_ha = {} would hold {trees:.0} trees, more than {MAX_TREES:.0}; \
                 simulate a smaller area",
                bounds.2 - bounds.0,
                bounds.3 - bounds.1,
                cfg.forest.density_per_ha
            )));
        }
        let t = &cfg.temperatures;
        let ground_k = t.ground_c + KELVIN;
        let h = |x: f64, y: f64| dem.height(x, y).unwrap_or(0.0);
        let inside =
            |x: f64, y: f64, m: f64| x > bounds.0 + m && x < bounds.2 - m && y > bounds.1 + m && y < bounds.3 - m;
        let rand_in = |rng: &mut StdRng, m: f64| {
            [rng.random_range(bounds.0 + m..bounds.2 - m), rng.random_range(bounds.1 + m..bounds.3 - m)]
        };

        let mut objects: Vec<Object> = Vec::new();
        let mut add = |kind, pose, at: [f64; 2], size: [f64; 3], heading_deg: f64, temperature_c: f64, z_off: f64| {
            let id = objects.len() as u32;
            objects.push(Object {
                id,
                kind,
                pose,
                position: [at[0], at[1], h(at[0], at[1]) + z_off],
                size,
                heading_deg,
                temperature_c,
            });
        };
        // Persons: placed ones, then random ones near the flight line.
        let fl = &cfg.flight;
        let dir = (fl.heading_deg.to_radians().sin(), fl.heading_deg.to_radians().cos());
        let mut persons: Vec<PlacedPerson> = cfg.persons.placed.clone();
        for _ in 0..cfg.persons.random {
            // No draw when nobody is grouped: scenes of sets built before stay as they were.
            let beside = match persons.last() {
                Some(last) if cfg.persons.grouped > 0.0 && rng.random_bool(cfg.persons.grouped) => {
                    let (r, a) = (rng.random_range(0.5..1.5), rng.random_range(0.0..std::f64::consts::TAU));
                    Some([last.at[0] + r * a.cos(), last.at[1] + r * a.sin()])
                }
                _ => None,
            };
            let at = beside.unwrap_or_else(|| {
                let along = rng.random_range(0.0..=fl.length_m.max(0.0));
                let across = rng.random_range(-cfg.persons.spread_m..=cfg.persons.spread_m);
                [fl.start[0] + dir.0 * along + dir.1 * across, fl.start[1] + dir.1 * along - dir.0 * across]
            });
            let pose =
                [PersonPose::Lying, PersonPose::Lying, PersonPose::Sitting, PersonPose::Standing, PersonPose::Curled]
                    [rng.random_range(0..5)];
            persons.push(PlacedPerson { at, pose, heading_deg: rng.random_range(0.0..360.0) });
        }
        let [lo, hi] = cfg.persons.surface_c;
        for p in &persons {
            if !inside(p.at[0], p.at[1], 1.0) {
                return Err(SceneError::Invalid(format!("person at {:?} is outside the terrain", p.at)));
            }
            let size = match p.pose {
                PersonPose::Lying => [0.85, 0.25, 0.15],
                PersonPose::Curled => [0.5, 0.4, 0.25],
                PersonPose::Sitting => [0.35, 0.3, 0.45],
                PersonPose::Standing => [0.22, 0.18, 0.85],
            };
            add(ObjectKind::Person, Some(p.pose), p.at, size, p.heading_deg, rng.random_range(lo..=hi), size[2]);
        }
        let d = &cfg.distractors;
        for _ in 0..d.warm_rocks {
            let s = rng.random_range(0.3..0.8);
            let at = rand_in(&mut rng, 2.0);
            add(
                ObjectKind::WarmRock,
                None,
                at,
                [s, s * 0.8, s * 0.5],
                rng.random_range(0.0..360.0),
                t.ground_c + rng.random_range(6.0..14.0),
                0.0,
            );
        }
        for _ in 0..d.stumps {
            let r = rng.random_range(0.2..0.4);
            let at = rand_in(&mut rng, 2.0);
            add(
                ObjectKind::Stump,
                None,
                at,
                [r, r, rng.random_range(0.3..0.6)],
                0.0,
                t.ground_c + rng.random_range(4.0..10.0),
                0.0,
            );
        }
        for _ in 0..d.animals {
            let at = rand_in(&mut rng, 2.0);
            add(
                ObjectKind::Animal,
                None,
                at,
                [0.7, 0.25, 0.35],
                rng.random_range(0.0..360.0),
                rng.random_range(28.0..34.0),
                0.9,
            );
        }
        for _ in 0..d.sunlit_patches {
            let r = rng.random_range(1.0..3.0);
            let at = rand_in(&mut rng, 2.0);
            add(
                ObjectKind::SunlitPatch,
                None,
                at,
                [r, r * rng.random_range(0.5..1.0), 0.0],
                rng.random_range(0.0..360.0),
                t.ground_c + rng.random_range(5.0..10.0),
                0.0,
            );
        }

        // Ground temperature: fBm variation plus sunlit patches with soft edges.
        let res = 0.1;
        let (gcols, grows) = (((bounds.2 - bounds.0) / res) as usize + 1, ((bounds.3 - bounds.1) / res) as usize + 1);
        let fbm = Fbm::<Perlin>::new(rng.random()).set_octaves(4).set_frequency(1.0 / 4.0);
        let mut temp = vec![0f32; gcols * grows];
        for r in 0..grows {
            for c in 0..gcols {
                let (x, y) = (bounds.0 + c as f64 * res, bounds.1 + r as f64 * res);
                temp[r * gcols + c] = (ground_k + fbm.get([x, y]) * t.ground_variation_c) as f32;
            }
        }
        for o in objects.iter().filter(|o| o.kind == ObjectKind::SunlitPatch) {
            let (cx, cy, a, b) = (o.position[0], o.position[1], o.size[0], o.size[1]);
            let (s, co) = o.heading_deg.to_radians().sin_cos();
            let c0 = ((cx - a - bounds.0) / res).max(0.0) as usize;
            let c1 = (((cx + a - bounds.0) / res) as usize).min(gcols - 1);
            let r0 = ((cy - a - bounds.1) / res).max(0.0) as usize;
            let r1 = (((cy + a - bounds.1) / res) as usize).min(grows - 1);
            for r in r0..=r1 {
                for c in c0..=c1 {
                    let (dx, dy) = (bounds.0 + c as f64 * res - cx, bounds.1 + r as f64 * res - cy);
                    let (u, v) = (dx * s + dy * co, dx * co - dy * s);
                    let q = (u / a).powi(2) + (v / b).powi(2);
                    if q < 1.0 {
                        temp[r * gcols + c] += ((o.temperature_c - t.ground_c) * (1.0 - q).sqrt()) as f32;
                    }
                }
            }
        }
        let ground = GroundField { x0: bounds.0, y0: bounds.1, res, cols: gcols, rows: grows, temp_k: temp };

        // Objects as splats over their upper surface; remember their points for visibility.
        let mut splats: Vec<Splat> = Vec::new();
        let mut object_points = Vec::new();
        for (i, o) in objects.iter().enumerate() {
            let mut pts = Vec::new();
            if o.kind != ObjectKind::SunlitPatch {
                let (s, co) = o.heading_deg.to_radians().sin_cos();
                let [a, b, cz] = o.size;
                let n = ((a * b) / 0.01).clamp(12.0, 200.0) as usize;
                let base_k = o.temperature_c + KELVIN;
                for _ in 0..n {
                    // Uniform over the upper half of the ellipsoid (stumps: a flat top disc).
                    let (u, v): (f64, f64) = loop {
                        let (u, v) = (rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0));
                        if u * u + v * v <= 1.0 {
                            break (u, v);
                        }
                    };
                    let w = if o.kind == ObjectKind::Stump { 1.0 } else { (1.0 - u * u - v * v).max(0.0).sqrt() };
                    let (dx, dy) = (u * a * s + v * b * co, u * a * co - v * b * s);
                    let top = if o.kind == ObjectKind::Stump { cz } else { w * cz };
                    let p = [o.position[0] + dx, o.position[1] + dy, o.position[2] + top];
                    // Warmest at the top (exposed skin, head), cooler at the edge (clothing, ground contact).
                    let tk = base_k - 2.0 + 4.0 * w + rng.random_range(-0.7..0.7);
                    let pos = [p[0] as f32, p[1] as f32, p[2] as f32];
                    splats.push(Splat {
                        pos,
                        radius: (0.06 + 0.02 * a.min(1.0)) as f32,
                        temp_k: tk as f32,
                        owner: 2 + i as u32,
                    });
                    pts.push(pos);
                }
            }
            object_points.push(pts);
        }

        // Forest: trees with a minimum spacing, crowns as many small occluders.
        let area_ha = (bounds.2 - bounds.0) * (bounds.3 - bounds.1) / 1e4;
        let n_trees = (cfg.forest.density_per_ha * area_ha).round() as usize;
        let spacing = (1e4 / cfg.forest.density_per_ha.max(1.0)).sqrt() * 0.45;
        let mut trees: Vec<[f64; 2]> = Vec::with_capacity(n_trees);
        let mut tries = 0;
        while trees.len() < n_trees && tries < n_trees * 30 {
            tries += 1;
            let p = rand_in(&mut rng, 0.5);
            if trees.iter().all(|q| (q[0] - p[0]).hypot(q[1] - p[1]) >= spacing) {
                trees.push(p);
            }
        }
        let canopy_k = t.canopy_c + KELVIN;
        let trunk_k = (t.trunk_c + KELVIN) as f32;
        let leafy = cfg.forest.season == Season::LeafOn;
        for p in &trees {
            let conifer = match cfg.forest.kind {
                ForestType::Conifer => true,
                ForestType::Broadleaf => false,
                ForestType::Mixed => rng.random_bool(0.5),
            };
            let height = rng.random_range(cfg.forest.height_m[0]..=cfg.forest.height_m[1]);
            let z0 = h(p[0], p[1]);
            let base = height * if conifer { rng.random_range(0.35..0.55) } else { rng.random_range(0.45..0.6) };
            // Trunk: a column of discs up to the crown.
            let trunk_r = (0.012 * height).max(0.12) as f32;
            let mut z = 0.0;
            while z < base {
                splats.push(Splat {
                    pos: [p[0] as f32, p[1] as f32, (z0 + z) as f32],
                    radius: trunk_r,
                    temp_k: trunk_k,
                    owner: OWNER_FOLIAGE,
                });
                z += f64::from(trunk_r) * 1.5;
            }
            let crown_r = if conifer { rng.random_range(1.4..2.4) } else { rng.random_range(2.2..3.6) };
            let crown_h = height - base;
            // Occluders per crown: enough for 50-90 % single-frame occlusion at 600 trees/ha.
            let (count, r_lo, r_hi) = match (conifer, leafy) {
                (true, _) => (crown_r * crown_r * 110.0, 0.10, 0.24),
                (false, true) => (crown_r * crown_r * 28.0, 0.12, 0.28),
                (false, false) => (crown_r * crown_r * 22.0, 0.04, 0.09),
            };
            let count = (count * cfg.forest.foliage) as usize;
            let tree_var = rng.random_range(-0.5..0.5) * t.canopy_variation_c;
            for _ in 0..count {
                // Sample inside the crown volume, biased to its surface.
                let zf: f64 = rng.random::<f64>();
                let (rmax, zc) = if conifer {
                    (crown_r * (1.0 - zf), base + zf * crown_h)
                } else {
                    let zz = zf * 2.0 - 1.0;
                    (crown_r * (1.0 - zz * zz).sqrt(), base + crown_h * 0.5 + zz * crown_h * 0.5)
                };
                let rr = rmax * rng.random::<f64>().powf(0.35);
                let ang = rng.random_range(0.0..std::f64::consts::TAU);
                let pos = [(p[0] + rr * ang.cos()) as f32, (p[1] + rr * ang.sin()) as f32, (z0 + zc) as f32];
                let tk = canopy_k + tree_var + rng.random_range(-0.5..0.5) * t.canopy_variation_c + 0.6 * (zf - 0.5);
                splats.push(Splat {
                    pos,
                    radius: rng.random_range(r_lo..r_hi) as f32,
                    temp_k: tk as f32,
                    owner: OWNER_FOLIAGE,
                });
            }
        }
        let splats = SplatGrid::build(splats, bounds, 4.0);
        let z_min = dem.height_range().map_or(0.0, |(lo, _)| lo);
        Ok(World { dem, ground, splats, objects, sky_k: (t.sky_c + KELVIN) as f32, z_min, object_points })
    }
}
