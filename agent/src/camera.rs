//! Where frames come from during a flight. The autopilot triggers the camera and reports each
//! capture (CAMERA_IMAGE_CAPTURED); a [`Camera`] turns a capture into the preprocessed frame
//! (undistorted, single channel, normalised) the integrator uses.
//!
//! - [`SimCamera`]: renders the simulated world from the simulated vehicle's *true* pose of the
//!   capture (the agent integrates with the *reported* pose, so pose errors act as in flight).
//! - [`FolderCamera`]: a camera that writes one file per capture (`<index>.tiff` / `.png`), as
//!   thermal cores with an SD card or a capture daemon do.

use crate::autopilot::Capture;
use crate::pose::Pinhole;
use crate::preprocess::{Frame, Normalise, Preprocessor, normalise};
use crate::sim::output::{celsius_of_count, to_counts16};
use crate::sim::render::{Sensor, render};
use crate::sim::scene::{SceneConfig, World};
use crate::sim::vehicle::TrueCapture;
use anyhow::{Context, Result, bail};
use rand::rngs::{SmallRng, StdRng};
use rand::{Rng, SeedableRng};
use rand_distr::{Distribution, Normal};
use std::collections::{HashMap, HashSet};
use std::path::PathBuf;
use std::sync::{Arc, Condvar, Mutex};
use std::time::Duration;

/// A source of frames for captures.
pub trait Camera {
    /// The autopilot reported `capture`: start acquiring its frame (may return at once).
    fn captured(&mut self, _capture: &Capture) {}
    /// The preprocessed frame of `capture`.
    fn frame(&mut self, capture: &Capture) -> Result<Frame>;
    /// The pinhole view frames are delivered in.
    fn pinhole(&self) -> Pinhole;
    /// How many of the frames' units make one kelvin, where the camera is radiometric and
    /// the scale is known (for the thermal signature check, [`crate::signature`]).
    fn counts_per_k(&self) -> Option<f32> {
        None
    }
    /// The level of the frame last delivered for `capture`, where the camera is radiometric in
    /// absolute terms: what per-frame normalisation took out of it, in °C (for the thermal
    /// signature check's absolute term).
    fn level_c(&self, _capture: &Capture) -> Option<f32> {
        None
    }
}

/// Rendered frames by image index, with their levels in °C.
type Slots = Arc<(Mutex<HashMap<i32, Result<(Frame, f32), String>>>, Condvar)>;

/// How many delivered frames' levels a camera remembers: more than a window's frames.
const LEVELS_KEPT: usize = 1024;

/// Renders frames of a simulated world in the background as captures are reported.
pub struct SimCamera {
    world: Arc<World>,
    scene: Arc<SceneConfig>,
    truth: Arc<Mutex<HashMap<i32, TrueCapture>>>,
    slots: Slots,
    requested: HashSet<i32>,
    rng: StdRng,
    offset_k: f64,
    pin: Pinhole,
    levels: Levels,
    /// A vehicle in another process writes true poses here; read as it grows.
    truth_file: Option<(PathBuf, u64)>,
}

impl std::fmt::Debug for SimCamera {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SimCamera").field("pin", &self.pin).finish_non_exhaustive()
    }
}

impl SimCamera {
    pub fn new(world: Arc<World>, scene: Arc<SceneConfig>, truth: Arc<Mutex<HashMap<i32, TrueCapture>>>) -> SimCamera {
        let pin = Pinhole { size: scene.camera.size, f_factor: scene.camera.f_factor };
        SimCamera {
            rng: StdRng::seed_from_u64(scene.seed ^ 0xca3e_7a00),
            world,
            scene,
            truth,
            slots: Arc::new((Mutex::new(HashMap::new()), Condvar::new())),
            requested: HashSet::new(),
            offset_k: 0.0,
            pin,
            levels: Default::default(),
            truth_file: None,
        }
    }

    /// A camera for a simulated vehicle in another process, which appends true poses to `path`
    /// (`aos-agent sim vehicle --truth FILE`).
    pub fn with_truth_file(world: Arc<World>, scene: Arc<SceneConfig>, path: PathBuf) -> SimCamera {
        let mut c = SimCamera::new(world, scene, Arc::new(Mutex::new(HashMap::new())));
        c.truth_file = Some((path, 0));
        c
    }

    /// Reads what the truth file gained since the last call.
    fn refresh_truth(&mut self) {
        let Some((path, offset)) = self.truth_file.as_mut() else { return };
        let Ok(text) = std::fs::read(&*path) else { return };
        let start = (*offset as usize).min(text.len());
        // Only whole lines: the writer may be mid-line.
        let Some(end) = text[start..].iter().rposition(|b| *b == b'\n').map(|i| start + i + 1) else { return };
        let mut map = self.truth.lock().expect("truth");
        for line in String::from_utf8_lossy(&text[start..end]).lines() {
            match serde_json::from_str::<crate::sim::vehicle::TruthLine>(line) {
                Ok(t) => {
                    map.insert(t.image_index, t.capture());
                }
                Err(e) => tracing::warn!("truth file {}: {e}", path.display()),
            }
        }
        *offset = end as u64;
    }
}

impl Camera for SimCamera {
    fn captured(&mut self, c: &Capture) {
        let index = c.image_index;
        if !self.requested.insert(index) {
            return;
        }
        // The sensor's offset drifts from frame to frame (a random walk), as a microbolometer's does.
        self.offset_k +=
            Normal::new(0.0, self.scene.camera.drift_k.max(0.0)).expect("sigma >= 0").sample(&mut self.rng);
        let (offset, seed): (f64, u64) = (self.offset_k, self.rng.random());
        if !self.truth.lock().expect("truth").contains_key(&index) {
            self.refresh_truth();
        }
        let truth = self.truth.lock().expect("truth").get(&index).copied();
        let (world, scene, slots, pin) = (self.world.clone(), self.scene.clone(), self.slots.clone(), self.pin);
        rayon::spawn(move || {
            let result = match truth {
                None => Err(format!("the simulated vehicle has no true pose for image {index}")),
                Some(t) => {
                    let rad = render(&world, &t.true_pose, &pin);
                    let sensor = Sensor { netd_k: scene.camera.netd_k, vignetting: scene.camera.vignetting };
                    let img = sensor.expose(&rad, offset, &mut SmallRng::seed_from_u64(seed));
                    // The replay pipeline's input: 16-bit counts, per-frame mean subtracted.
                    let mut data: Vec<f32> = to_counts16(&img, &scene).into_iter().map(f32::from).collect();
                    let level_c = celsius_of_count(normalise(&mut data, Normalise::Mean), &scene);
                    Ok((Frame { size: pin.size, data }, level_c))
                }
            };
            let (lock, cv) = &*slots;
            lock.lock().expect("slots").insert(index, result);
            cv.notify_all();
        });
    }

    fn frame(&mut self, c: &Capture) -> Result<Frame> {
        if !self.requested.contains(&c.image_index) {
            self.captured(c);
        }
        self.requested.remove(&c.image_index);
        let (lock, cv) = &*self.slots;
        let guard = lock.lock().expect("slots");
        let (mut guard, timeout) =
            cv.wait_timeout_while(guard, Duration::from_secs(60), |m| !m.contains_key(&c.image_index)).expect("slots");
        if timeout.timed_out() {
            bail!("simulated camera: image {} not rendered within 60 s", c.image_index);
        }
        let (frame, level_c) = guard.remove(&c.image_index).expect("present").map_err(anyhow::Error::msg)?;
        self.levels.remember(c.image_index, level_c);
        Ok(frame)
    }

    fn pinhole(&self) -> Pinhole {
        self.pin
    }

    fn counts_per_k(&self) -> Option<f32> {
        Some(self.scene.camera.counts_per_k as f32)
    }

    fn level_c(&self, c: &Capture) -> Option<f32> {
        self.levels.get(c)
    }
}

/// Frames written by the camera as `<dir>/<image_index>.{tiff,png}` (zero-padded to 4 digits
/// or not), preprocessed for the camera model.
#[derive(Debug)]
pub struct FolderCamera {
    pub dir: PathBuf,
    pub pre: Preprocessor,
    /// How long to wait for the file to appear.
    pub timeout: Duration,
    /// The frames' counts per kelvin, where known (`[camera] counts_per_k`).
    pub counts_per_k: Option<f32>,
    /// The count of 0 °C, where the camera is radiometric in absolute terms (`[camera]
    /// counts_at_0c`); with `counts_per_k` it gives each frame's level.
    pub counts_at_0c: Option<f32>,
    pub levels: Levels,
}

impl Camera for FolderCamera {
    fn frame(&mut self, c: &Capture) -> Result<Frame> {
        let names = [format!("{:04}", c.image_index), c.image_index.to_string()];
        let t0 = std::time::Instant::now();
        loop {
            for n in &names {
                for ext in ["tiff", "tif", "png"] {
                    let p = self.dir.join(format!("{n}.{ext}"));
                    if p.exists() {
                        let (frame, level) =
                            self.pre.load_with_level(&p).with_context(|| format!("capture {}", c.image_index))?;
                        if let (Some(k), Some(zero)) = (self.counts_per_k, self.counts_at_0c) {
                            let level_c = crate::preprocess::celsius_of_count(level, f64::from(zero), f64::from(k));
                            self.levels.remember(c.image_index, level_c);
                        }
                        return Ok(frame);
                    }
                }
            }
            if t0.elapsed() > self.timeout {
                bail!("no frame file for capture {} in {} after {:?}", c.image_index, self.dir.display(), self.timeout);
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    fn pinhole(&self) -> Pinhole {
        self.pre.out
    }

    fn counts_per_k(&self) -> Option<f32> {
        self.counts_per_k
    }

    fn level_c(&self, c: &Capture) -> Option<f32> {
        self.levels.get(c)
    }
}

/// The levels in °C of the frames a camera delivered last, by image index, for
/// [`Camera::level_c`]; the oldest are forgotten beyond `LEVELS_KEPT`.
#[derive(Debug, Default)]
pub struct Levels(std::collections::BTreeMap<i32, f32>);

impl Levels {
    fn remember(&mut self, index: i32, level_c: f32) {
        self.0.insert(index, level_c);
        while self.0.len() > LEVELS_KEPT {
            self.0.pop_first();
        }
    }

    fn get(&self, c: &Capture) -> Option<f32> {
        self.0.get(&c.image_index).copied()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_folder_camera_gives_each_frames_level_where_it_knows_its_count_of_0c() {
        let dir = tempfile::tempdir().unwrap();
        // 16-bit counts: 1,250 and 1,350 about a mean of 1,300, at 10 counts/K from 1,000 at 0 °C.
        let counts: Vec<u16> = (0..16).map(|i| if i % 2 == 0 { 1250 } else { 1350 }).collect();
        image::ImageBuffer::<image::Luma<u16>, _>::from_raw(4, 4, counts)
            .unwrap()
            .save(dir.path().join("7.png"))
            .unwrap();
        let capture = |image_index| Capture {
            image_index,
            time_boot_ms: 0,
            wgs84: proto::geo::Wgs84 { lat_deg: 0.0, lon_deg: 0.0, alt_m: 0.0 },
            q: [1.0, 0.0, 0.0, 0.0],
            fix_ok: true,
            ok: true,
        };
        let camera = |counts_at_0c| FolderCamera {
            dir: dir.path().to_path_buf(),
            pre: Preprocessor::new(
                crate::preprocess::CameraModel::Undistorted,
                Pinhole { size: 4, f_factor: 1.0 },
                Normalise::Mean,
            ),
            timeout: Duration::from_millis(100),
            counts_per_k: Some(10.0),
            counts_at_0c,
            levels: Default::default(),
        };
        let mut c = camera(Some(1000.0));
        assert_eq!(c.level_c(&capture(7)), None, "before the frame");
        let f = c.frame(&capture(7)).unwrap();
        assert_eq!(f.data[..2], [-50.0, 50.0]);
        assert_eq!(c.level_c(&capture(7)), Some(30.0));
        // Without the count of 0 °C there is no level, and the frame is the same.
        let mut c = camera(None);
        assert_eq!(c.frame(&capture(7)).unwrap().data, f.data);
        assert_eq!(c.level_c(&capture(7)), None);
        assert!(c.frame(&capture(8)).is_err(), "no file for capture 8");
        // A long flight keeps only the last levels.
        let mut levels = Levels::default();
        for i in 0..LEVELS_KEPT as i32 + 10 {
            levels.remember(i, i as f32);
        }
        assert_eq!(levels.0.len(), LEVELS_KEPT);
        assert_eq!(levels.0.first_key_value(), Some((&10, &10.0)));
    }
}
