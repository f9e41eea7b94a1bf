//! Training and test sets for the person detector: simulated scenes integrated into labelled
//! 512x512 integral images, with the paper's augmentations (rotations, DEM altitude offsets of
//! -3..+3 m, window sizes from a pinhole N = 1 to 30, the drone's pose errors) and mixed forest
//! types, seasons, densities and distractors.
//!
//! ```text
//! DIR/images/s00012-3.png     8-bit integral, min-max normalised over valid pixels
//! DIR/labels/s00012-3.txt     YOLO labels: `0 cx cy w h`, normalised to the image size
//! DIR/counts/s00012-3.png     8-bit: how many of the window's frames saw each pixel (the
//!                             support rule of `eval`)
//! DIR/scenes/s00012.json      the scene's samples (written last: a scene with it is done)
//! DIR/manifest.json           every sample, in scene order (rewritten at the end of each run)
//! DIR/set.json                the options that draw the scenes (seed, windows, augmentation,
//!                             distractors): a resumed run must ask for the same
//! ```
//! Scene `i` draws everything from `seed` and `i` alone, so a run is deterministic and an
//! interrupted run resumes where it stopped, giving the same files.

use crate::dem::Dem;
use crate::integrate::{FocalSurface, Integral, VirtualView, integrate, peak_into};
use crate::pose::{CameraPose, Pinhole};
use crate::preprocess::{Frame, Normalise, normalise};
use crate::sim::output::{celsius_of_count, render_flight, to_counts16};
use crate::sim::scene::{ForestType, ObjectKind, Season, TerrainConfig};
use crate::sim::{EXAMPLE_SCENE, SceneConfig, World};
use anyhow::{Context, Result, bail};
use nalgebra::{Point3, Rotation3, UnitQuaternion, Vector3};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use serde::{Deserialize, Serialize};
use std::borrow::Cow;
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// How samples are drawn from each scene.
#[derive(Debug, Clone)]
pub struct DatasetConfig {
    pub seed: u64,
    pub scenes: usize,
    /// Window sizes: one sample per entry per scene. Empty: `samples_per_scene` random sizes.
    pub windows: Vec<usize>,
    pub samples_per_scene: usize,
    /// Apply the rotation and DEM-offset augmentations (off for test sets that should measure
    /// the plain pipeline).
    pub augment: bool,
    /// Rewrite labels, scene records and the manifest of an existing set without integrating
    /// or writing images again (same seed, same samples).
    pub relabel: bool,
    /// The most warm distractors of each kind a scene may have, as a multiple of the usual (6
    /// warm rocks, 8 sunlit patches, 8 stumps, 2 animals): more negatives that look like persons
    /// for a training round aimed at them. 1 draws the scenes the shipped model was trained on.
    pub distractors: f64,
    /// Chance that a person lies beside the one before ([`crate::sim::scene::PersonsConfig::grouped`]): persons
    /// that overlap in the integral, for a round aimed at them. 0 as the shipped model's.
    pub groups: f64,
}

/// One labelled person in a sample.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct LabelBox {
    /// COCO box in integral-image pixels: top-left corner and size.
    pub x: f64,
    pub y: f64,
    pub w: f64,
    pub h: f64,
    /// Mean fraction of the person the window's frames saw (0 = hidden in every frame).
    pub visibility: f64,
    pub pose: String,
}

/// A warm thing in a sample that is not a person (a warm rock, a stump, an animal, a sunlit
/// patch of ground), placed as the persons are: so that `eval` can say what its false
/// positives lie on.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct DistractorBox {
    /// `warm_rock`, `stump`, `animal` or `sunlit_patch`.
    pub kind: ObjectKind,
    /// COCO box in integral-image pixels.
    pub x: f64,
    pub y: f64,
    pub w: f64,
    pub h: f64,
}

/// One integral image of the set.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Sample {
    pub image: String,
    pub label: String,
    pub scene: usize,
    pub scene_seed: u64,
    pub frames: usize,
    pub rotation_deg: f64,
    pub dem_offset_m: f64,
    pub forest: String,
    pub density_per_ha: f64,
    pub occlusion: f64,
    pub valid_fraction: f64,
    pub persons: Vec<LabelBox>,
    /// The distractors in view; empty in sets built before they were recorded (`--relabel`
    /// adds them).
    #[serde(default)]
    pub distractors: Vec<DistractorBox>,
    /// 8-bit PNG of how many frames saw each pixel (the integral's counts), for the support
    /// rule in `eval`; absent in sets built before it was written.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub counts: Option<String>,
    /// 16-bit PNG of the window's peak image ([`crate::integrate::peak_into`]) in kelvin
    /// above the frames' means: `PEAK_ZERO + 100 * K`, 0 where no frame saw the pixel. For
    /// the thermal signature check in `eval`; absent in sets built before it was written.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub peaks: Option<String>,
    /// The window's level in °C: the mean over its frames of what per-frame normalisation
    /// took out of each (its mean), so that `level_c` + a peak pixel's kelvin is the surface's
    /// absolute temperature, as a radiometric camera measures it. Absent in sets built before
    /// it was kept.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub level_c: Option<f64>,
}

/// The value of 0 K in a set's peak PNGs (centikelvin in 16 bits, so -327..+327 K).
pub const PEAK_ZERO: f32 = 32768.0;

/// Writes a peak image in the set's encoding (see [`Sample::peaks`]).
fn write_peaks(path: &Path, peak: &Integral, counts_per_k: f32) -> Result<()> {
    let v: Vec<u16> = (peak.values.iter().zip(&peak.count))
        .map(
            |(v, c)| if *c > 0 { (PEAK_ZERO + 100.0 * v / counts_per_k).round().clamp(1.0, 65535.0) as u16 } else { 0 },
        )
        .collect();
    image::ImageBuffer::<image::Luma<u16>, _>::from_raw(peak.size, peak.size, v)
        .context("peak image size")?
        .save(path)
        .with_context(|| format!("cannot write {}", path.display()))
}

/// Reads a peak PNG of a set into kelvin above the frames' means (NaN where no frame saw).
pub fn read_peaks(path: &Path) -> Result<(u32, Vec<f32>)> {
    let img = image::open(path).with_context(|| format!("cannot read {}", path.display()))?.into_luma16();
    let v = img.as_raw().iter().map(|p| if *p == 0 { f32::NAN } else { (f32::from(*p) - PEAK_ZERO) / 100.0 }).collect();
    Ok((img.width(), v))
}

#[derive(Debug, Serialize, Deserialize)]
pub struct Manifest {
    pub seed: u64,
    pub scenes: usize,
    pub samples: Vec<Sample>,
}

/// A random scene: forest type, season, density, temperatures, terrain, flight heading and
/// altitude, pose-error scale all drawn from `rng`.
pub fn random_scene(seed: u64, distractors: f64, groups: f64, rng: &mut impl Rng) -> SceneConfig {
    let mut c = SceneConfig::from_toml(EXAMPLE_SCENE).expect("the example scene parses");
    c.seed = seed;
    c.terrain = TerrainConfig::Fractal {
        size_m: 90.0,
        resolution_m: 0.5,
        relief_m: rng.random_range(0.0..8.0),
        max_slope_deg: 30.0,
    };
    c.forest.kind = [ForestType::Conifer, ForestType::Broadleaf, ForestType::Mixed][rng.random_range(0..3)];
    c.forest.season = if rng.random_bool(0.3) { Season::LeafOff } else { Season::LeafOn };
    c.forest.density_per_ha = rng.random_range(250.0..1000.0);
    c.forest.foliage = rng.random_range(0.6..1.4);
    let h = rng.random_range(12.0..20.0);
    c.forest.height_m = [h, h + rng.random_range(3.0..10.0)];
    c.persons.random = rng.random_range(0..=6);
    c.persons.spread_m = 13.0;
    c.persons.grouped = groups;
    let skin = rng.random_range(30.0..37.0);
    c.persons.surface_c = [rng.random_range(18.0..skin - 4.0), skin];
    let most = |n: f64| (n * distractors).round().max(0.0) as usize;
    c.distractors.warm_rocks = rng.random_range(0..=most(6.0));
    c.distractors.sunlit_patches = rng.random_range(0..=most(8.0));
    c.distractors.stumps = rng.random_range(0..=most(8.0));
    c.distractors.animals = rng.random_range(0..=most(2.0));
    let t = &mut c.temperatures;
    t.ground_c = rng.random_range(-3.0..18.0);
    t.ground_variation_c = rng.random_range(0.5..4.5);
    t.canopy_c = t.ground_c + rng.random_range(-5.0..2.0);
    t.canopy_variation_c = rng.random_range(0.5..3.0);
    t.trunk_c = t.ground_c + rng.random_range(-2.0..2.0);
    c.camera.netd_k = rng.random_range(0.03..0.08);
    c.camera.drift_k = rng.random_range(0.0..0.1);
    c.camera.vignetting = rng.random_range(0.0..0.1);
    let heading: f64 = rng.random_range(0.0..360.0);
    let (s, co) = heading.to_radians().sin_cos();
    c.flight.heading_deg = heading;
    c.flight.start = [-s * 14.5, -co * 14.5];
    c.flight.altitude_agl_m = rng.random_range(30.0..40.0);
    let e = rng.random_range(0.5..1.5);
    let p = &mut c.pose_errors;
    for v in [&mut p.gps_bias_m, &mut p.gps_walk_m, &mut p.height_m, &mut p.imu_noise_deg, &mut p.compass_bias_deg] {
        *v *= e;
    }
    c
}

fn forest_name(c: &SceneConfig) -> String {
    let kind = match c.forest.kind {
        ForestType::Conifer => "conifer",
        ForestType::Broadleaf => "broadleaf",
        ForestType::Mixed => "mixed",
    };
    let season = match c.forest.season {
        Season::LeafOn => "leaf_on",
        Season::LeafOff => "leaf_off",
    };
    format!("{kind}/{season}")
}

/// The camera rotated by `angle` about its optical axis: the image turns about its centre.
fn roll_about_axis(p: &CameraPose, angle: f64) -> CameraPose {
    let r = UnitQuaternion::from_rotation_matrix(&Rotation3::from_axis_angle(&Vector3::z_axis(), angle));
    CameraPose(p.0 * nalgebra::Isometry3::from_parts(Vector3::zeros().into(), r))
}

/// Where a person appears in the integral: every frame of the window saw its surface points
/// at their true pixels, and the integral put each such pixel where the frame's *known* pose
/// meets the focal surface, seen from the virtual camera. The label spans those placements
/// (the 20th..80th percentile of the per-frame box edges, so one badly placed frame does not
/// stretch it), so it includes the defocus of pose errors and DEM offsets, as the paper's
/// labels do. Clipped to the image; `None` when less than half of it is inside.
fn label_box(
    points: &[[f32; 3]],
    window: &[&crate::sim::flight::FlightFrame],
    vpose: &CameraPose,
    surface: &FocalSurface,
    pin: &Pinhole,
) -> Option<(f64, f64, f64, f64)> {
    let s = f64::from(pin.size);
    let step = (points.len() / 48).max(1);
    let mut edges: [Vec<f64>; 4] = Default::default();
    for f in window {
        let (mut x0, mut y0, mut x1, mut y1) = (f64::MAX, f64::MAX, f64::MIN, f64::MIN);
        for p in points.iter().step_by(step) {
            let q = Point3::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2]));
            let Some((u, v)) = pin.project(&f.true_pose.to_camera(&q)) else { continue };
            if !(0.0..s).contains(&u) || !(0.0..s).contains(&v) {
                continue;
            }
            let dir = f.known_pose.0.rotation * pin.ray(u, v);
            let Some(g) = surface.intersect(&f.known_pose.position(), &dir) else { continue };
            let Some((a, b)) = pin.project(&vpose.to_camera(&Point3::from(g))) else { continue };
            (x0, y0, x1, y1) = (x0.min(a), y0.min(b), x1.max(a), y1.max(b));
        }
        if x1 >= x0 {
            for (e, v) in edges.iter_mut().zip([x0, y0, x1, y1]) {
                e.push(v);
            }
        }
    }
    if edges[0].is_empty() {
        return None;
    }
    let q = |v: &mut Vec<f64>, at: f64| {
        v.sort_by(f64::total_cmp);
        v[((v.len() - 1) as f64 * at).round() as usize]
    };
    let [e0, e1, e2, e3] = &mut edges;
    // A pixel of margin for the splat radius.
    let (x0, y0, x1, y1) = (q(e0, 0.2) - 1.5, q(e1, 0.2) - 1.5, q(e2, 0.8) + 1.5, q(e3, 0.8) + 1.5);
    let (cx0, cy0, cx1, cy1) = (x0.max(0.0), y0.max(0.0), x1.min(s), y1.min(s));
    if cx1 <= cx0 || cy1 <= cy0 || (cx1 - cx0) * (cy1 - cy0) < 0.5 * (x1 - x0) * (y1 - y0) {
        return None;
    }
    Some((cx0, cy0, cx1 - cx0, cy1 - cy0))
}

/// Points of a sunlit patch, which warms the ground itself and so has no surface points of its
/// own: its elliptic outline (the extent of the warming, as the scene draws it) and centre, on
/// the terrain.
fn patch_outline(o: &crate::sim::scene::Object, dem: &Dem) -> Vec<[f32; 3]> {
    let (s, co) = o.heading_deg.to_radians().sin_cos();
    let [a, b, _] = o.size;
    let at = |u: f64, v: f64| {
        let (x, y) = (o.position[0] + u * a * s + v * b * co, o.position[1] + u * a * co - v * b * s);
        [x as f32, y as f32, dem.height(x, y).unwrap_or(o.position[2]) as f32]
    };
    let outline = (0..32).map(|k| f64::from(k) * std::f64::consts::TAU / 32.0).map(|t| at(t.cos(), t.sin()));
    std::iter::once(at(0.0, 0.0)).chain(outline).collect()
}

/// Renders scene `index` and writes its samples; returns them.
pub fn build_scene(cfg: &DatasetConfig, index: usize, out: &Path) -> Result<Vec<Sample>> {
    let mut rng = StdRng::seed_from_u64(cfg.seed.wrapping_mul(0x9e37_79b9_7f4a_7c15) ^ index as u64);
    let scene_seed: u64 = rng.random();
    let scene = random_scene(scene_seed, cfg.distractors, cfg.groups, &mut rng);
    let world = World::generate(&scene).with_context(|| format!("scene {index}"))?;
    let flight = render_flight(&scene, &world, &|| {});
    let pin = Pinhole { size: scene.camera.size, f_factor: scene.camera.f_factor };
    // The replay pipeline: 16-bit counts, per-frame mean subtracted; each frame's mean kept
    // in °C as the camera's absolute level.
    let (frames, levels): (Vec<Frame>, Vec<f64>) = flight
        .images
        .iter()
        .map(|im| {
            let mut d: Vec<f32> = to_counts16(im, &scene).into_iter().map(f32::from).collect();
            let level = celsius_of_count(normalise(&mut d, Normalise::Mean), &scene);
            (Frame { size: pin.size, data: d }, f64::from(level))
        })
        .unzip();
    let total = frames.len();
    let sizes: Vec<usize> = if cfg.windows.is_empty() {
        (0..cfg.samples_per_scene).map(|_| rng.random_range(1..=30usize)).collect()
    } else {
        cfg.windows.clone()
    };
    let persons: Vec<(usize, &crate::sim::scene::Object)> =
        world.objects.iter().enumerate().filter(|(_, o)| o.kind == ObjectKind::Person).collect();
    let distractors: Vec<(ObjectKind, Cow<[[f32; 3]]>)> = world
        .objects
        .iter()
        .zip(&world.object_points)
        .filter(|(o, _)| o.kind != ObjectKind::Person)
        .map(|(o, pts)| {
            let pts = if o.kind == ObjectKind::SunlitPatch {
                Cow::Owned(patch_outline(o, &world.dem))
            } else {
                Cow::Borrowed(&pts[..])
            };
            (o.kind, pts)
        })
        .collect();
    let mut samples = Vec::new();
    for (k, &n) in sizes.iter().enumerate() {
        let n = n.clamp(1, total);
        let start = rng.random_range(0..=total - n);
        let centre = start + (n - 1) / 2;
        let (rotation, offset) = if cfg.augment {
            let rot = if rng.random_bool(0.3) { 0.0 } else { rng.random_range(0.0..360.0f64) };
            let off = if rng.random_bool(0.4) { 0.0 } else { rng.random_range(-3.0..3.0f64) };
            (rot, off)
        } else {
            (0.0, 0.0)
        };
        let mut dem: Dem = world.dem.clone();
        dem.heights.iter_mut().for_each(|h| *h += offset as f32);
        let surface = FocalSurface::Dem(Arc::new(dem));
        let vpose = roll_about_axis(&flight.frames[centre].known_pose, rotation.to_radians());
        let view = VirtualView::new(vpose, pin, &surface);
        let pairs: Vec<(&Frame, &CameraPose)> =
            (start..start + n).map(|i| (&frames[i], &flight.frames[i].known_pose)).collect();
        let integral = if cfg.relabel { None } else { Some(integrate(&view, &pairs, &pin)) };
        let peak = integral.as_ref().map(|_| {
            let mut p = Integral::default();
            peak_into(&view, &pairs, &pin, &mut p);
            p
        });
        let window: Vec<_> = flight.frames[start..start + n].iter().collect();
        let mut boxes = Vec::new();
        for (oi, o) in &persons {
            let Some((x, y, w, h)) = label_box(&world.object_points[*oi], &window, &vpose, &surface, &pin) else {
                continue;
            };
            let vis: f64 = flight.truth.frames[start..start + n]
                .iter()
                .map(|f| f.objects.iter().find(|s| s.id == o.id).map_or(0.0, |s| s.visibility))
                .sum::<f64>()
                / n as f64;
            let pose = o.pose.map_or_else(|| "unknown".into(), |p| format!("{p:?}").to_lowercase());
            boxes.push(LabelBox { x, y, w, h, visibility: vis, pose });
        }
        let distractors = distractors
            .iter()
            .filter_map(|(kind, pts)| {
                let (x, y, w, h) = label_box(pts, &window, &vpose, &surface, &pin)?;
                Some(DistractorBox { kind: *kind, x, y, w, h })
            })
            .collect();
        let name = format!("s{index:05}-{k}");
        let image = format!("images/{name}.png");
        let label = format!("labels/{name}.txt");
        let counts = format!("counts/{name}.png");
        let peaks = format!("peaks/{name}.png");
        if let Some(p) = &peak {
            write_peaks(&out.join(&peaks), p, scene.camera.counts_per_k as f32)?;
        }
        let png = out.join(&image);
        let valid_fraction = match &integral {
            Some(integral) => {
                image::GrayImage::from_raw(pin.size, pin.size, integral.to_u8())
                    .context("integral size")?
                    .save(&png)
                    .with_context(|| format!("cannot write {}", png.display()))?;
                let c: Vec<u8> = integral.count.iter().map(|c| (*c).min(255) as u8).collect();
                let cpath = out.join(&counts);
                image::GrayImage::from_raw(pin.size, pin.size, c)
                    .context("integral size")?
                    .save(&cpath)
                    .with_context(|| format!("cannot write {}", cpath.display()))?;
                integral.valid_fraction()
            }
            None if png.is_file() => f64::NAN,
            None => bail!("--relabel: {} is missing; build the set first", png.display()),
        };
        let s = f64::from(pin.size);
        let yolo: String = boxes
            .iter()
            .map(|b| {
                format!("0 {:.6} {:.6} {:.6} {:.6}\n", (b.x + b.w / 2.0) / s, (b.y + b.h / 2.0) / s, b.w / s, b.h / s)
            })
            .collect();
        std::fs::write(out.join(&label), yolo).with_context(|| format!("cannot write {label}"))?;
        let occlusion = flight.truth.frames[start..start + n].iter().map(|f| f.occlusion).sum::<f64>() / n as f64;
        samples.push(Sample {
            image,
            label,
            scene: index,
            scene_seed,
            frames: n,
            rotation_deg: rotation,
            dem_offset_m: offset,
            forest: forest_name(&scene),
            density_per_ha: scene.forest.density_per_ha,
            occlusion,
            valid_fraction,
            persons: boxes,
            distractors,
            counts: out.join(&counts).is_file().then_some(counts),
            peaks: out.join(&peaks).is_file().then_some(peaks),
            level_c: Some(levels[start..start + n].iter().sum::<f64>() / n as f64),
        });
    }
    Ok(samples)
}

fn scene_file(out: &Path, index: usize) -> PathBuf {
    out.join("scenes").join(format!("s{index:05}.json"))
}

/// Writes a scene record to a temporary name and renames it, so a killed run never leaves a
/// scene that looks done but is not.
fn write_record(done: &Path, samples: &[Sample]) -> Result<()> {
    let tmp = done.with_extension("json.tmp");
    std::fs::write(&tmp, serde_json::to_string(samples)?).with_context(|| format!("cannot write {}", tmp.display()))?;
    std::fs::rename(&tmp, done).with_context(|| format!("cannot write {}", done.display()))
}

/// What draws a set's scenes and samples besides their number, recorded in `DIR/set.json` when
/// a set is begun: a resumed run with other values would mix two kinds of scene in one set.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct Drawn {
    seed: u64,
    windows: Vec<usize>,
    samples_per_scene: usize,
    augment: bool,
    distractors: f64,
    /// Absent in sets begun before it was recorded: 0.
    #[serde(default)]
    groups: f64,
}

/// Records `cfg`'s [`Drawn`] in a new set, or checks a resumed set's against it. A set begun
/// before they were recorded is checked by its manifest's seed alone, then gets the record.
fn check_drawn(cfg: &DatasetConfig, out: &Path) -> Result<()> {
    let drawn = Drawn {
        seed: cfg.seed,
        windows: cfg.windows.clone(),
        samples_per_scene: if cfg.windows.is_empty() { cfg.samples_per_scene } else { 0 },
        augment: cfg.augment,
        distractors: cfg.distractors,
        groups: cfg.groups,
    };
    let path = out.join("set.json");
    match std::fs::read_to_string(&path) {
        Ok(text) => {
            let was: Drawn =
                serde_json::from_str(&text).with_context(|| format!("{} is not a set record", path.display()))?;
            if was != drawn {
                let mut differ = Vec::new();
                let mut note = |flag: &str, set: String, run: String| {
                    if set != run {
                        differ.push(format!("{flag} {set} (this run: {run})"));
                    }
                };
                note("--seed", was.seed.to_string(), drawn.seed.to_string());
                note("--windows", format!("{:?}", was.windows), format!("{:?}", drawn.windows));
                note("--samples-per-scene", was.samples_per_scene.to_string(), drawn.samples_per_scene.to_string());
                note("augmentation", was.augment.to_string(), drawn.augment.to_string());
                note("--distractors", was.distractors.to_string(), drawn.distractors.to_string());
                note("--groups", was.groups.to_string(), drawn.groups.to_string());
                bail!(
                    "{} was begun with {}: resuming would mix two kinds of scene in one set; use another --out, or the set's own options",
                    out.display(),
                    differ.join(", ")
                );
            }
            return Ok(());
        }
        Err(e) if e.kind() != std::io::ErrorKind::NotFound => {
            return Err(e).with_context(|| format!("cannot read {}", path.display()));
        }
        Err(_) => {}
    }
    if out.join("manifest.json").is_file() {
        let m = read_manifest(out)?;
        if m.seed != cfg.seed {
            bail!("{} was built with --seed {}, this run asks for {}", out.display(), m.seed, cfg.seed);
        }
    }
    std::fs::write(&path, serde_json::to_string_pretty(&drawn)?)
        .with_context(|| format!("cannot write {}", path.display()))
}

/// Builds the whole set, skipping scenes already done; `tick` is called after each scene.
pub fn build(cfg: &DatasetConfig, out: &Path, tick: &(dyn Fn(bool) + Sync)) -> Result<Manifest> {
    use rayon::prelude::*;
    for d in ["images", "labels", "counts", "peaks", "scenes"] {
        let p = out.join(d);
        std::fs::create_dir_all(&p).with_context(|| format!("cannot create {}", p.display()))?;
    }
    check_drawn(cfg, out)?;
    let per_scene: Vec<Vec<Sample>> = (0..cfg.scenes)
        .into_par_iter()
        .map(|i| -> Result<Vec<Sample>> {
            let done = scene_file(out, i);
            if let Ok(text) = std::fs::read_to_string(&done)
                && let Ok(s) = serde_json::from_str::<Vec<Sample>>(&text)
            {
                if cfg.relabel {
                    // Keep the recorded valid fraction; everything else is recomputed.
                    let mut new = build_scene(cfg, i, out)?;
                    for (n, o) in new.iter_mut().zip(&s) {
                        n.valid_fraction = o.valid_fraction;
                    }
                    write_record(&done, &new)?;
                    tick(true);
                    return Ok(new);
                }
                tick(true);
                return Ok(s);
            }
            let s = build_scene(cfg, i, out)?;
            write_record(&done, &s)?;
            tick(false);
            Ok(s)
        })
        .collect::<Result<_>>()?;
    let manifest = Manifest { seed: cfg.seed, scenes: cfg.scenes, samples: per_scene.into_iter().flatten().collect() };
    let path = out.join("manifest.json");
    std::fs::write(&path, serde_json::to_string_pretty(&manifest)?)
        .with_context(|| format!("cannot write {}", path.display()))?;
    Ok(manifest)
}

/// Reads a set's manifest.
pub fn read_manifest(dir: &Path) -> Result<Manifest> {
    let path = dir.join("manifest.json");
    let text = std::fs::read_to_string(&path).with_context(|| format!("cannot read {}", path.display()))?;
    serde_json::from_str(&text).with_context(|| format!("{} is not a dataset manifest", path.display()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_distractor_scale_bounds_each_kind_of_distractor() {
        let draw = |seed: u64, f: f64| random_scene(seed, f, 0.0, &mut StdRng::seed_from_u64(seed));
        let count = |c: &SceneConfig| {
            let d = &c.distractors;
            [d.warm_rocks, d.sunlit_patches, d.stumps, d.animals]
        };
        let (mut most, mut beyond) = ([0usize; 4], false);
        for seed in 0..200 {
            assert_eq!(count(&draw(seed, 0.0)), [0; 4]);
            let two = count(&draw(seed, 2.0));
            for ((m, n), usual) in most.iter_mut().zip(two).zip([6, 8, 8, 2]) {
                assert!(n <= 2 * usual, "{two:?}");
                *m = (*m).max(n);
                beyond |= n > usual;
            }
            let one = count(&draw(seed, 1.0));
            assert!(one.iter().zip([6, 8, 8, 2]).all(|(n, usual)| *n <= usual), "{one:?}");
        }
        assert!(beyond, "twice the usual never drew more than the usual: {most:?}");
    }
}
