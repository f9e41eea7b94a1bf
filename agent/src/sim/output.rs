//! Writes a rendered flight in the AOS folder format (frames + `M3x4` pose JSON) with the true
//! poses and a ground-truth file beside it.
//!
//! ```text
//! OUT/images/0000.tiff ...     16-bit counts (or 8-bit PNG)
//! OUT/poses/poses.json         the poses the drone knew (GPS/IMU/compass errors included)
//! OUT/poses/true_poses.json    the poses the frames were rendered from
//! OUT/ground_truth.json        objects, per-frame visibility, per-frame occlusion
//! OUT/scene.toml               the scene, to regenerate terrain and world
//! OUT/dem.tif, dem_info.json   the terrain as a GeoTIFF in mission coordinates
//! ```

use super::flight::{FlightFrame, fly};
use super::render::{Radiance, Sensor, render, visibility};
use super::scene::{KELVIN, Object, SceneConfig, World};
use crate::pose::{CameraPose, Pinhole};
use anyhow::{Context, Result};
use rand::rngs::{SmallRng, StdRng};
use rand::{Rng, SeedableRng};
use rand_distr::{Distribution, Normal};
use rayon::prelude::*;
use serde::Serialize;
use std::path::Path;

#[derive(Debug, Serialize)]
pub struct PoseEntry {
    pub imagefile: String,
    #[serde(rename = "M3x4")]
    pub m3x4: [[f64; 4]; 3],
}

#[derive(Debug, Serialize)]
pub struct PoseFile {
    pub images: Vec<PoseEntry>,
}

#[derive(Debug, Clone, Serialize)]
pub struct Sighting {
    pub id: u32,
    pub in_view: bool,
    /// Fraction of the body's upper surface the camera sees, 0..1.
    pub visibility: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct FrameTruth {
    pub imagefile: String,
    pub time_s: f64,
    /// Fraction of pixels whose line of sight ends in foliage or trunks.
    pub occlusion: f64,
    pub true_heading_deg: f64,
    pub known_heading_deg: f64,
    pub objects: Vec<Sighting>,
}

#[derive(Debug, Serialize)]
pub struct GroundTruth {
    pub seed: u64,
    pub objects: Vec<Object>,
    pub frames: Vec<FrameTruth>,
}

/// A rendered flight in memory.
#[derive(Debug)]
pub struct Flight {
    pub frames: Vec<FlightFrame>,
    /// Sensor output in kelvin-equivalent, one image per frame.
    pub images: Vec<Vec<f32>>,
    pub truth: GroundTruth,
    /// The terrain, written as `dem.tif` for integration.
    pub dem: crate::dem::Dem,
}

/// Renders every frame of the scene's flight (in parallel over frames), calling `tick` after each.
pub fn render_flight(cfg: &SceneConfig, world: &World, tick: &(dyn Fn() + Sync)) -> Flight {
    let mut rng = StdRng::seed_from_u64(cfg.seed ^ 0x5eed_f11e);
    let frames = fly(&cfg.flight, &cfg.pose_errors, &world.dem, &mut rng);
    let drift = Normal::new(0.0, cfg.camera.drift_k.max(0.0)).expect("drift >= 0");
    let mut offset = 0.0;
    let plan: Vec<(f64, u64)> = frames
        .iter()
        .map(|_| {
            offset += drift.sample(&mut rng);
            (offset, rng.random())
        })
        .collect();
    let pin = Pinhole { size: cfg.camera.size, f_factor: cfg.camera.f_factor };
    let sensor = Sensor { netd_k: cfg.camera.netd_k, vignetting: cfg.camera.vignetting };
    let rendered: Vec<(Vec<f32>, FrameTruth)> = frames
        .par_iter()
        .zip(plan.par_iter())
        .map(|(fr, (off, seed))| {
            let rad = render(world, &fr.true_pose, &pin);
            let truth = frame_truth(world, fr, &pin, &rad);
            let img = sensor.expose(&rad, *off, &mut SmallRng::seed_from_u64(*seed));
            tick();
            (img, truth)
        })
        .collect();
    let (images, truths) = rendered.into_iter().unzip();
    Flight {
        frames,
        images,
        truth: GroundTruth { seed: cfg.seed, objects: world.objects.clone(), frames: truths },
        dem: world.dem.clone(),
    }
}

fn frame_truth(world: &World, fr: &FlightFrame, pin: &Pinhole, rad: &Radiance) -> FrameTruth {
    let objects = visibility(world, &fr.true_pose, pin, rad)
        .into_iter()
        .filter(|(_, in_view, _)| *in_view)
        .map(|(id, in_view, visibility)| Sighting { id, in_view, visibility })
        .collect();
    let occlusion = rad.occlusion();
    FrameTruth {
        imagefile: String::new(),
        time_s: fr.time_s,
        occlusion,
        true_heading_deg: fr.true_heading_deg,
        known_heading_deg: fr.known_heading_deg,
        objects,
    }
}

/// The temperature in °C of a 16-bit count (the inverse of [`to_counts16`] before rounding):
/// a frame's level from the mean normalisation took out.
pub fn celsius_of_count(count: f32, cfg: &SceneConfig) -> f32 {
    crate::preprocess::celsius_of_count(count, cfg.camera.counts_at_0c, cfg.camera.counts_per_k)
}

/// Converts a sensor image to the file's pixel values.
pub fn to_counts16(img: &[f32], cfg: &SceneConfig) -> Vec<u16> {
    let c = &cfg.camera;
    img.iter()
        .map(|t| ((f64::from(*t) - KELVIN) * c.counts_per_k + c.counts_at_0c).round().clamp(0.0, 65535.0) as u16)
        .collect()
}

pub fn to_u8(img: &[f32], cfg: &SceneConfig) -> Vec<u8> {
    let [lo, hi] = cfg.camera.range_c;
    img.iter().map(|t| ((f64::from(*t) - KELVIN - lo) / (hi - lo) * 255.0).round().clamp(0.0, 255.0) as u8).collect()
}

fn pose_file(names: &[String], poses: impl Iterator<Item = CameraPose>) -> PoseFile {
    PoseFile {
        images: names
            .iter()
            .zip(poses)
            .map(|(n, p)| PoseEntry { imagefile: n.clone(), m3x4: p.to_aos_m3x4() })
            .collect(),
    }
}

/// Writes a rendered flight to `out` (created if needed).
pub fn write_flight(cfg: &SceneConfig, flight: &mut Flight, out: &Path) -> Result<()> {
    let images_dir = out.join("images");
    let poses_dir = out.join("poses");
    for d in [&images_dir, &poses_dir] {
        std::fs::create_dir_all(d).with_context(|| format!("cannot create {}", d.display()))?;
    }
    let ext = if cfg.camera.bit_depth == 16 { "tiff" } else { "png" };
    let names: Vec<String> = (0..flight.images.len()).map(|i| format!("{i:04}.{ext}")).collect();
    let size = cfg.camera.size;
    flight.images.par_iter().zip(names.par_iter()).try_for_each(|(img, name)| -> Result<()> {
        let path = images_dir.join(name);
        if cfg.camera.bit_depth == 16 {
            image::ImageBuffer::<image::Luma<u16>, _>::from_raw(size, size, to_counts16(img, cfg))
                .context("image size")?
                .save(&path)
        } else {
            image::GrayImage::from_raw(size, size, to_u8(img, cfg)).context("image size")?.save(&path)
        }
        .with_context(|| format!("cannot write {}", path.display()))
    })?;
    for (t, n) in flight.truth.frames.iter_mut().zip(&names) {
        t.imagefile = n.clone();
    }
    write_json(&poses_dir.join("poses.json"), &pose_file(&names, flight.frames.iter().map(|f| f.known_pose)))?;
    write_json(&poses_dir.join("true_poses.json"), &pose_file(&names, flight.frames.iter().map(|f| f.true_pose)))?;
    write_json(&out.join("ground_truth.json"), &flight.truth)?;
    flight.dem.write_geotiff(&out.join("dem.tif"))?;
    let scene = toml::to_string_pretty(cfg).context("serialising the scene")?;
    std::fs::write(out.join("scene.toml"), scene)
        .with_context(|| format!("cannot write {}", out.join("scene.toml").display()))?;
    Ok(())
}

fn write_json(path: &Path, v: &impl Serialize) -> Result<()> {
    std::fs::write(path, serde_json::to_string_pretty(v)?).with_context(|| format!("cannot write {}", path.display()))
}
