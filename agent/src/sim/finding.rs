//! A simulated finding with its evidence and the truth behind it: a lying person under the
//! canopy, a 29 m aperture at 35 m with the drone's pose errors, and the evidence bundle the
//! agent would send (crops cut where the drone's poses put the person). For registration
//! enhancement's tests and benchmark, which need the true poses.

use super::flight::FlightFrame;
use super::output::to_counts16;
use super::render::{Sensor, render};
use super::scene::{PersonPose, PlacedPerson, PoseErrorConfig, SceneConfig, World};
use crate::pose::{CameraPose, Pinhole};
use crate::preprocess::{Frame, Normalise, normalise};
use anyhow::{Context, Result};
use nalgebra::{Point3, Vector2};
use proto::wire::EvidenceBundle;
use rand::SeedableRng;

/// What the drone sent and what was true.
#[derive(Debug)]
pub struct Finding {
    pub bundle: EvidenceBundle,
    pub flight: Vec<FlightFrame>,
    pub pin: Pinhole,
    /// The person's ground point, mission frame.
    pub at: [f64; 3],
}

impl Finding {
    /// The registration error of frame poses `pose(i)`: where the pixel of frame `i` that
    /// truly sees the person's ground point lands on the ground under that pose, RMS over the
    /// frames after removing the landings' mean (a shift common to all frames does not blur),
    /// metres.
    pub fn registration_error(&self, pose: impl Fn(usize) -> CameraPose) -> Result<f64> {
        self.registration_split(pose).map(|s| s.total())
    }

    /// [`Self::registration_error`] split along the flight line and across it: along a 1D
    /// aperture a height error and a drift along the track look the same, across it a compass
    /// bias and a drift across, so the two parts tell which of the pose errors are left.
    pub fn registration_split(&self, pose: impl Fn(usize) -> CameraPose) -> Result<Split> {
        let w = Point3::from(self.at);
        let landings = self
            .flight
            .iter()
            .enumerate()
            .map(|(i, f)| {
                let (u, v) = self.pin.project(&f.true_pose.to_camera(&w)).context("the person is behind a camera")?;
                let p = pose(i);
                let (c, d) = (p.position(), p.0.rotation * self.pin.ray(u, v));
                let t = (w.z - c.z) / d.z;
                anyhow::ensure!(t.is_finite() && t > 0.0, "frame {i}'s ray to the person does not meet the ground");
                Ok((c + d * t).xy())
            })
            .collect::<Result<Vec<_>>>()?;
        anyhow::ensure!(!landings.is_empty(), "the finding has no frames");
        let (first, last) = (&self.flight[0].true_pose, &self.flight[self.flight.len() - 1].true_pose);
        // A hover or a single frame has no line: east stands for it (the split is then east
        // and north).
        let track = (last.position() - first.position()).xy().try_normalize(1e-9).unwrap_or_else(Vector2::x);
        let n = landings.len() as f64;
        let mean = landings.iter().sum::<Vector2<f64>>() / n;
        let rms = |dir: Vector2<f64>| (landings.iter().map(|l| (l - mean).dot(&dir).powi(2)).sum::<f64>() / n).sqrt();
        Ok(Split { along: rms(track), across: rms(Vector2::new(-track.y, track.x)) })
    }
}

/// A registration error's parts along the flight line and across it, RMS, metres.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Split {
    pub along: f64,
    pub across: f64,
}

impl Split {
    /// The whole error, [`Finding::registration_error`].
    pub fn total(&self) -> f64 {
        self.along.hypot(self.across)
    }
}

/// Each frame's own pose errors of [`finding`]'s flights: GPS random walk per frame (m) and
/// IMU roll/pitch noise (degrees).
pub const FRAME_ERRORS: FrameErrors = FrameErrors { gps_walk_m: 0.08, imu_noise_deg: 0.2 };

/// The pose errors that differ from frame to frame (the rest, GPS bias, height and compass,
/// are the simulator's defaults).
#[derive(Debug, Clone, Copy)]
pub struct FrameErrors {
    pub gps_walk_m: f64,
    pub imu_noise_deg: f64,
}

/// What else [`finding_in`] may change.
#[derive(Debug, Clone, Copy)]
pub struct Conditions {
    pub errors: FrameErrors,
    /// The crowns' temperature, °C (`None`: the simulator's 4 °C, 2 °C below its ground).
    pub canopy_c: Option<f64>,
    /// The aperture's length, metres, one frame per metre and centred on the person: 29 m is
    /// a scan's 30 frames, 19 m a re-sample's 20 (the evidence of a confirmed finding).
    pub aperture_m: f64,
}

impl Default for Conditions {
    fn default() -> Self {
        Conditions { errors: FRAME_ERRORS, canopy_c: None, aperture_m: 29.0 }
    }
}

/// A finding under a forest of `density` trees/ha with `foliage` (0, 0: open ground), crops of
/// `roi` pixels.
pub fn finding(seed: u64, roi: u8, density: f64, foliage: f64) -> Result<Finding> {
    finding_in(seed, roi, density, foliage, &Conditions::default())
}

/// As [`finding`], under other [`Conditions`].
pub fn finding_in(seed: u64, roi: u8, density: f64, foliage: f64, c: &Conditions) -> Result<Finding> {
    anyhow::ensure!(
        c.aperture_m.is_finite() && (2.0..=60.0).contains(&c.aperture_m),
        "an aperture of {} m: 2..60 m",
        c.aperture_m
    );
    let errors = c.errors;
    let mut scene = SceneConfig::from_toml(&format!("seed = {seed}")).map_err(anyhow::Error::msg)?;
    if let Some(t) = c.canopy_c {
        scene.temperatures.canopy_c = t;
    }
    scene.persons.random = 0;
    scene.persons.placed = vec![PlacedPerson { at: [0.0, 0.0], pose: PersonPose::Lying, heading_deg: 30.0 }];
    scene.forest.density_per_ha = density;
    scene.forest.foliage = foliage;
    (scene.distractors.warm_rocks, scene.distractors.sunlit_patches, scene.distractors.animals) = (0, 0, 0);
    scene.flight.start = [-c.aperture_m / 2.0, 0.0];
    scene.flight.heading_deg = 90.0;
    scene.flight.length_m = c.aperture_m;
    scene.pose_errors = PoseErrorConfig {
        gps_walk_m: errors.gps_walk_m,
        imu_noise_deg: errors.imu_noise_deg,
        ..PoseErrorConfig::default()
    };
    let world = World::generate(&scene)?;
    let pin = Pinhole { size: scene.camera.size, f_factor: scene.camera.f_factor };
    let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
    let flight = super::flight::fly(&scene.flight, &scene.pose_errors, &world.dem, &mut rng);
    let sensor = Sensor { netd_k: scene.camera.netd_k, vignetting: scene.camera.vignetting };
    let frames: Vec<(Frame, CameraPose)> = flight
        .iter()
        .map(|f| {
            let rad = render(&world, &f.true_pose, &pin);
            let img = sensor.expose(&rad, 0.0, &mut rand::rngs::SmallRng::seed_from_u64(seed + f.index as u64));
            let mut data: Vec<f32> = to_counts16(&img, &scene).into_iter().map(f32::from).collect();
            normalise(&mut data, Normalise::Mean);
            (Frame { size: pin.size, data }, f.known_pose)
        })
        .collect();
    let ground = world.dem.height(0.0, 0.0).unwrap_or(0.0);
    let at = [0.0, 0.0, ground];
    let bundle = crate::fly::evidence(&frames, &pin, at, 1, 0, 30.0, roi);
    Ok(Finding { bundle, flight, pin, at })
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, Vector3};

    /// Frame `i`'s true pose moved by `by`.
    fn moved(f: &Finding, i: usize, by: Vector3<f64>) -> CameraPose {
        let p = f.flight[i].true_pose.0;
        CameraPose(nalgebra::Isometry3::from_parts(Translation3::from(p.translation.vector + by), p.rotation))
    }

    /// The true poses register perfectly, a shift common to all frames does not blur, and a
    /// drift of 0.1 m per frame east is its RMS about the mean, 0.1 sqrt((30^2 - 1) / 12) m.
    #[test]
    fn registration_error_is_the_spread_of_the_landings() {
        let f = finding(11, 16, 0.0, 0.0).unwrap();
        assert!(f.registration_error(|i| f.flight[i].true_pose).unwrap() < 1e-9);
        assert!(f.registration_error(|i| moved(&f, i, Vector3::new(1.0, 2.0, 0.0))).unwrap() < 1e-9);
        let drift = f.registration_error(|i| moved(&f, i, Vector3::new(0.1 * i as f64, 0.0, 0.0))).unwrap();
        assert!((drift - 0.1 * (899.0f64 / 12.0).sqrt()).abs() < 1e-9, "{drift}");
        assert!(f.registration_error(|i| f.flight[i].known_pose).unwrap() > 0.1, "the drone's poses are off");
    }

    /// A drift along the flight line is all along, one square to it all across, and the
    /// parts of the drone's own errors make up its whole.
    #[test]
    fn registration_split_follows_the_flight_line() {
        let f = finding(11, 16, 0.0, 0.0).unwrap();
        let line =
            (f.flight[f.flight.len() - 1].true_pose.position() - f.flight[0].true_pose.position()).xy().normalize();
        let (track, square) = (Vector3::new(line.x, line.y, 0.0), Vector3::new(-line.y, line.x, 0.0));
        let spread = 0.1 * (899.0f64 / 12.0).sqrt();
        let along = f.registration_split(|i| moved(&f, i, track * 0.1 * i as f64)).unwrap();
        assert!((along.along - spread).abs() < 1e-6 && along.across < 1e-6, "{along:?}");
        let across = f.registration_split(|i| moved(&f, i, square * 0.1 * i as f64)).unwrap();
        assert!((across.across - spread).abs() < 1e-6 && across.along < 1e-6, "{across:?}");
        let drone = f.registration_split(|i| f.flight[i].known_pose).unwrap();
        let whole = f.registration_error(|i| f.flight[i].known_pose).unwrap();
        assert!((drone.total() - whole).abs() < 1e-12 && drone.along > 0.0 && drone.across > 0.0, "{drone:?} {whole}");
    }
}
