//! Replay of recorded flights in the AOS folder layouts of `../shared/data` (open_field, F0,
//! the cvlab F6 line): pose files, frames, windows, integral images.

use crate::dem::Dem;
use crate::integrate::{FocalSurface, Integral, PackedFrame, SlidingWindow, VirtualView, integrate};
use crate::pose::{CameraPose, Pinhole};
use crate::preprocess::{Frame, Preprocessor};
use anyhow::{Context, Result, bail, ensure};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// A number that some pose files write as a string.
#[derive(Debug, Clone, Copy, Deserialize)]
#[serde(untagged)]
enum Num {
    F(f64),
    S(#[serde(deserialize_with = "de_str")] f64),
}

fn de_str<'de, D: serde::Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
    let s = String::deserialize(d)?;
    s.trim().parse().map_err(serde::de::Error::custom)
}

#[derive(Debug, Deserialize)]
struct RawEntry {
    imagefile: String,
    #[serde(rename = "M3x4")]
    m3x4: Vec<Vec<Num>>,
}

#[derive(Debug, Deserialize)]
struct RawPoses {
    images: Vec<RawEntry>,
}

/// One frame of a pose file.
#[derive(Debug, Clone)]
pub struct PoseEntry {
    pub imagefile: String,
    pub pose: CameraPose,
}

/// Reads an AOS pose file (numbers or numeric strings).
pub fn read_poses(path: &Path) -> Result<Vec<PoseEntry>> {
    let text = std::fs::read_to_string(path).with_context(|| format!("cannot read poses {}", path.display()))?;
    let raw: RawPoses =
        serde_json::from_str(&text).with_context(|| format!("{} is not an AOS pose file", path.display()))?;
    raw.images
        .into_iter()
        .enumerate()
        .map(|(i, e)| {
            let v = |r: usize, c: usize| match e.m3x4.get(r).and_then(|row| row.get(c)) {
                Some(Num::F(x) | Num::S(x)) => Ok(*x),
                None => bail!("{}: entry {i} ({}) has no M3x4[{r}][{c}]", path.display(), e.imagefile),
            };
            let mut m = [[0.0; 4]; 3];
            for (r, row) in m.iter_mut().enumerate() {
                for (c, x) in row.iter_mut().enumerate() {
                    *x = v(r, c)?;
                }
            }
            if let Some(why) = CameraPose::aos_m3x4_problem(&m) {
                bail!("{}: entry {i} ({}): M3x4 is not a camera pose: {why}", path.display(), e.imagefile);
            }
            Ok(PoseEntry { imagefile: e.imagefile, pose: CameraPose::from_aos_m3x4(&m) })
        })
        .collect()
}

/// Finds the image a pose entry names: as written, or with `.png` for `.tiff` (F0, open_field).
pub fn resolve_image(dir: &Path, name: &str) -> Result<PathBuf> {
    let p = dir.join(name);
    if p.exists() {
        return Ok(p);
    }
    let stem = Path::new(name).file_stem().map(|s| s.to_string_lossy().to_string()).unwrap_or_default();
    for ext in ["png", "tiff", "tif"] {
        let q = dir.join(format!("{stem}.{ext}"));
        if q.exists() {
            return Ok(q);
        }
    }
    bail!("image {name} named in the pose file is not in {}", dir.display())
}

/// Frames in time order: by the number in the file name where every name has one (open_field's
/// ring-buffer files), else by name (timestamps), else as listed.
pub fn time_order(entries: &[PoseEntry]) -> Vec<usize> {
    let num = |s: &str| -> Option<u64> { Path::new(s).file_stem()?.to_str()?.parse().ok() };
    let mut idx: Vec<usize> = (0..entries.len()).collect();
    if entries.iter().all(|e| num(&e.imagefile).is_some()) {
        idx.sort_by_key(|i| num(&entries[*i].imagefile));
    } else {
        idx.sort_by(|a, b| entries[*a].imagefile.cmp(&entries[*b].imagefile));
    }
    idx
}

/// Which frame of a window is the virtual camera.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum VirtualChoice {
    /// The frame in the middle in time, index (N - 1) / 2, as the AOS onboard code picks it.
    Centre,
    /// This index (0-based, time order) within the window.
    Index(usize),
}

/// Where integrals are computed.
#[derive(Debug)]
pub enum Engine {
    Cpu,
    #[cfg(feature = "gpu")]
    Gpu(crate::gpu::GpuIntegrator),
}

impl Engine {
    /// The GPU engine if an adapter is found, else the CPU one, saying why on stderr.
    pub fn gpu_or_cpu() -> Engine {
        #[cfg(feature = "gpu")]
        match crate::gpu::GpuIntegrator::new() {
            Ok(g) => {
                eprintln!("integrating on the GPU: {}", g.adapter);
                return Engine::Gpu(g);
            }
            Err(e) => eprintln!("{e}; using the CPU path"),
        }
        #[cfg(not(feature = "gpu"))]
        eprintln!("built without the `gpu` feature; using the CPU path");
        Engine::Cpu
    }
}

/// Metadata written next to each integral.
#[derive(Debug, Serialize)]
pub struct WindowReport {
    pub window: usize,
    pub frames: usize,
    pub images: Vec<String>,
    pub virtual_image: String,
    #[serde(rename = "virtual_M3x4")]
    pub virtual_m3x4: [[f64; 4]; 3],
    /// The virtual camera itself (what `virtual_M3x4` writes), for geolocating detections.
    #[serde(skip)]
    pub virtual_pose: CameraPose,
    pub focal_surface: String,
    pub valid_fraction: f64,
}

/// A loaded recording: frames in time order with poses.
#[derive(Debug)]
pub struct Recording {
    pub names: Vec<String>,
    pub frames: Vec<Frame>,
    pub poses: Vec<CameraPose>,
    pub pin: Pinhole,
    /// The frames packed to 16-bit steps once, for the CPU integrals of every window they are
    /// in (about a fifth faster than from f32, within half a step of it); `None` where one of
    /// them does not pack (a non-finite pixel, or a CPU without AVX-512): then all stay f32.
    packed: Option<Vec<PackedFrame>>,
}

impl Recording {
    /// Loads every frame of a pose file (in parallel), in time order.
    pub fn load(images: &Path, poses: &Path, pre: &Preprocessor) -> Result<Recording> {
        let entries = read_poses(poses)?;
        if entries.is_empty() {
            bail!("{} lists no frames", poses.display());
        }
        let order = time_order(&entries);
        let frames: Vec<Frame> = order
            .par_iter()
            .map(|i| pre.load(&resolve_image(images, &entries[*i].imagefile)?))
            .collect::<Result<_>>()?;
        Ok(Recording {
            names: order.iter().map(|i| entries[*i].imagefile.clone()).collect(),
            poses: order.iter().map(|i| entries[*i].pose).collect(),
            packed: frames.par_iter().map(PackedFrame::new).collect(),
            frames,
            pin: pre.out,
        })
    }

    /// Integrates frames `range` with the chosen virtual camera on `surface` (CPU path).
    pub fn integrate(
        &self,
        range: std::ops::Range<usize>,
        choice: VirtualChoice,
        surface: &FocalSurface,
    ) -> Result<(Integral, WindowReport)> {
        self.integrate_with(range, choice, surface, &Engine::Cpu)
    }

    /// As [`Recording::integrate`], on the given engine.
    pub fn integrate_with(
        &self,
        range: std::ops::Range<usize>,
        choice: VirtualChoice,
        surface: &FocalSurface,
        engine: &Engine,
    ) -> Result<(Integral, WindowReport)> {
        let v = range.start + virtual_index(choice, range.len())?;
        let view = VirtualView::new(self.poses[v], self.pin, surface);
        let integral = match engine {
            Engine::Cpu => match &self.packed {
                Some(packed) => integrate(&view, &self.window(packed, range.clone()), &self.pin),
                None => integrate(&view, &self.window(&self.frames, range.clone()), &self.pin),
            },
            #[cfg(feature = "gpu")]
            Engine::Gpu(g) => g.integrate(&view, &self.window(&self.frames, range.clone()), &self.pin)?,
        };
        let report = self.report(range, v, surface, &integral);
        Ok((integral, report))
    }

    /// The peak image ([`crate::integrate::peak_into`]) of frames `range` seen from the chosen
    /// virtual camera on `surface`, in the frames' units (CPU path).
    pub fn peak(
        &self,
        range: std::ops::Range<usize>,
        choice: VirtualChoice,
        surface: &FocalSurface,
    ) -> Result<Integral> {
        let v = range.start + virtual_index(choice, range.len())?;
        let view = VirtualView::new(self.poses[v], self.pin, surface);
        let mut peak = Integral::default();
        crate::integrate::peak_into(&view, &self.window(&self.frames, range), &self.pin, &mut peak);
        Ok(peak)
    }

    /// Frames `range` of `frames` (the recording's, or its packed ones) with their poses.
    fn window<'a, F>(&'a self, frames: &'a [F], range: std::ops::Range<usize>) -> Vec<(&'a F, &'a CameraPose)> {
        range.map(|i| (&frames[i], &self.poses[i])).collect()
    }

    /// What is written beside the integral of frames `range` seen from frame `v`.
    fn report(
        &self,
        range: std::ops::Range<usize>,
        v: usize,
        surface: &FocalSurface,
        integral: &Integral,
    ) -> WindowReport {
        WindowReport {
            window: range.end,
            frames: range.len(),
            images: self.names[range].to_vec(),
            virtual_image: self.names[v].clone(),
            virtual_m3x4: self.poses[v].to_aos_m3x4(),
            virtual_pose: self.poses[v],
            focal_surface: surface.describe(),
            valid_fraction: integral.valid_fraction(),
        }
    }

    /// Every window of `w` frames, sliding by one, integrated incrementally: each window adds
    /// its newest frame to a [`SlidingWindow`] on a raster of `surface` over the recording's
    /// footprint (at the frames' ground sampling distance) and drops the oldest, then renders
    /// the view of its virtual camera. One frame's work per window instead of `w` frames', at
    /// the cost of a resampling through the raster. `each` gets the windows in order.
    pub fn integrate_sliding(
        &self,
        w: usize,
        choice: VirtualChoice,
        surface: &FocalSurface,
        mut each: impl FnMut(&Integral, WindowReport) -> Result<()>,
    ) -> Result<()> {
        let n = self.frames.len();
        ensure!((1..=n).contains(&w), "a window of {w} frames in a recording of {n}");
        let v = virtual_index(choice, w)?;
        let (bounds, gsd) = self.footprint(surface).context("no frame's view meets the focal surface")?;
        let mut win = SlidingWindow::new(w, self.pin, surface, bounds, gsd)
            .map_err(anyhow::Error::msg)
            .context("the recording's footprint is too big for --sliding: integrate it without")?;
        let mut view = VirtualView::new(self.poses[v], self.pin, surface);
        let mut integral = Integral::default();
        for (k, (frame, pose)) in self.frames.iter().zip(&self.poses).enumerate() {
            win.push(frame.clone(), *pose);
            if let Some(start) = (k + 1).checked_sub(w) {
                view.rebuild(self.poses[start + v], self.pin, surface);
                win.render_into(&view, &mut integral);
                each(&integral, self.report(start..k + 1, start + v, surface, &integral))?;
            }
        }
        Ok(())
    }

    /// The ground rectangle (x0, y0, x1, y1) holding what the frames see of `surface` (each
    /// frame's [`Pinhole::footprint`] over the surface's height range), and the finest ground
    /// sampling distance of a frame's centre pixel there.
    fn footprint(&self, surface: &FocalSurface) -> Option<((f64, f64, f64, f64), f64)> {
        let (z_lo, z_hi) = surface.height_range()?;
        let centre = f64::from(self.pin.size) / 2.0;
        let mut bounds = (f64::INFINITY, f64::INFINITY, f64::NEG_INFINITY, f64::NEG_INFINITY);
        let mut gsd = f64::INFINITY;
        for pose in &self.poses {
            if let Some((x0, y0, x1, y1)) = self.pin.footprint(pose, z_lo, z_hi) {
                bounds = (bounds.0.min(x0), bounds.1.min(y0), bounds.2.max(x1), bounds.3.max(y1));
            }
            let c = surface.intersect(&pose.position(), &(pose.0.rotation * self.pin.ray(centre, centre)));
            if let Some(c) = c {
                gsd = gsd.min((c - pose.position()).norm() / self.pin.focal());
            }
        }
        (bounds.0 < bounds.2 && bounds.1 < bounds.3 && gsd.is_finite() && gsd > 0.0).then_some((bounds, gsd))
    }
}

/// The frame of a window of `n` that is its virtual camera.
fn virtual_index(choice: VirtualChoice, n: usize) -> Result<usize> {
    match choice {
        VirtualChoice::Centre => Ok((n.max(1) - 1) / 2),
        VirtualChoice::Index(i) if i < n => Ok(i),
        VirtualChoice::Index(i) => bail!("--virtual {i} is outside a window of {n} frames"),
    }
}

/// A focal surface from the command line: a plane at AOS `z` (down, so height = -z), or a DEM.
/// The farthest a focal plane may be from the poses' origin: 10 km, beyond any terrain a
/// drone flies over in one mission frame.
pub const MAX_PLANE_M: f64 = 10_000.0;

/// A focal plane's height must be finite and within [`MAX_PLANE_M`].
pub fn check_plane(z: f64) -> Result<()> {
    ensure!(z.is_finite() && z.abs() <= MAX_PLANE_M, "{z}: give a height within ±{MAX_PLANE_M} m");
    Ok(())
}

pub fn surface_from_args(
    plane_z_aos: Option<f64>,
    dem: Option<&Path>,
    dem_centre: Option<(f64, f64)>,
) -> Result<FocalSurface> {
    match (plane_z_aos, dem) {
        (Some(_), Some(_)) => bail!("give either --plane or --dem, not both"),
        (Some(z), None) => {
            check_plane(z).context("--plane")?;
            Ok(FocalSurface::Plane(-z))
        }
        (None, Some(path)) => {
            let d = if path.extension().is_some_and(|e| e.eq_ignore_ascii_case("obj")) {
                Dem::from_obj(path, 0.5)?
            } else {
                let centre = match dem_centre {
                    Some(c) => c,
                    None => dem_centre_from_info(path)?,
                };
                Dem::from_geotiff(path, centre)?
            };
            Ok(FocalSurface::Dem(std::sync::Arc::new(d)))
        }
        (None, None) => Ok(FocalSurface::Plane(0.0)),
    }
}

/// The AOS `dem_info.json` beside a DEM gives the centre the poses are relative to.
fn dem_centre_from_info(dem: &Path) -> Result<(f64, f64)> {
    let info = dem.with_file_name("dem_info.json");
    let text = std::fs::read_to_string(&info)
        .with_context(|| format!("no --dem-centre given and cannot read {}", info.display()))?;
    let v: serde_json::Value =
        serde_json::from_str(&text).with_context(|| format!("{} is not JSON", info.display()))?;
    let c = v["centerGKM31"].as_array().filter(|a| a.len() >= 2).context("dem_info.json has no centerGKM31")?;
    Ok((c[0].as_f64().context("centerGKM31")?, c[1].as_f64().context("centerGKM31")?))
}

/// Person labels of a cvlab F6 line (`Labels/LabelK.json`), as boxes in the 512x512 view of
/// f_factor 0.95: the labels are drawn in an undistorted 640x512 frame that keeps the raw
/// principal point, mapped as the data README says. `Labels` may be a list or one object.
pub fn read_f6_labels(path: &Path) -> Result<Vec<crate::detect::Detection>> {
    let text = std::fs::read_to_string(path).with_context(|| format!("cannot read labels {}", path.display()))?;
    let v: serde_json::Value =
        serde_json::from_str(&text).with_context(|| format!("{} is not JSON", path.display()))?;
    let labels = match &v["Labels"] {
        serde_json::Value::Array(a) => a.clone(),
        serde_json::Value::Object(_) => vec![v["Labels"].clone()],
        _ => bail!("{} has no `Labels`", path.display()),
    };
    let f = 512.0 / 0.95;
    labels
        .iter()
        .enumerate()
        .map(|(i, l)| {
            let pts =
                l["poly"].as_array().filter(|p| !p.is_empty()).with_context(|| format!("label {i} has no poly"))?;
            let (mut x0, mut y0, mut x1, mut y1) = (f64::MAX, f64::MAX, f64::MIN, f64::MIN);
            for p in pts {
                let (Some(x), Some(y)) = (p[0].as_f64(), p[1].as_f64()) else { bail!("label {i}: bad point {p}") };
                let (x, y) = ((x - 316.598) * (f / 533.637) + 256.0, (y - 259.632) * (f / 534.383) + 256.0);
                (x0, y0, x1, y1) = (x0.min(x), y0.min(y), x1.max(x), y1.max(y));
            }
            Ok(crate::detect::Detection {
                x: x0 as f32,
                y: y0 as f32,
                w: (x1 - x0) as f32,
                h: (y1 - y0) as f32,
                confidence: 1.0,
            })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_pose_file_with_no_rotation_or_a_wild_plane_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("poses.json");
        let good = CameraPose::nadir(nalgebra::Vector3::new(1.0, 2.0, 35.0), 0.3, 0.0, 0.0).to_aos_m3x4();
        let file = |m: [[f64; 4]; 3]| serde_json::json!({"images": [{"imagefile": "a.png", "M3x4": m}, {"imagefile": "b.png", "M3x4": good}]});
        std::fs::write(&path, file(good).to_string()).unwrap();
        assert_eq!(read_poses(&path).unwrap().len(), 2);
        std::fs::write(&path, file([[0.0; 4]; 3]).to_string()).unwrap();
        let e = read_poses(&path).unwrap_err().to_string();
        assert!(e.contains("entry 0 (a.png)") && e.contains("not a camera pose"), "{e}");
        // Numeric strings parse to NaN too, and are refused.
        let mut v = file(good);
        v["images"][1]["M3x4"][0][3] = "NaN".into();
        let text = v.to_string();
        std::fs::write(&path, &text).unwrap();
        assert!(read_poses(&path).unwrap_err().to_string().contains("finite"), "{text}");

        assert!(matches!(surface_from_args(Some(280.0), None, None).unwrap(), FocalSurface::Plane(z) if z == -280.0));
        for z in [f64::NAN, f64::INFINITY, 1e30] {
            assert!(surface_from_args(Some(z), None, None).unwrap_err().to_string().contains("--plane"), "{z}");
        }
    }
}
