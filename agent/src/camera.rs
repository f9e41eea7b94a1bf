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
use crate::sim::output::to_counts16;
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
}

type Slots = Arc<(Mutex<HashMap<i32, Result<Frame, String>>>, Condvar)>;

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
                    normalise(&mut data, Normalise::Mean);
                    Ok(Frame { size: pin.size, data })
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
        guard.remove(&c.image_index).expect("present").map_err(anyhow::Error::msg)
    }

    fn pinhole(&self) -> Pinhole {
        self.pin
    }

    fn counts_per_k(&self) -> Option<f32> {
        Some(self.scene.camera.counts_per_k as f32)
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
                        return self.pre.load(&p).with_context(|| format!("capture {}", c.image_index));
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
}
