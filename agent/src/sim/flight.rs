//! The flight line and the pose errors of a real drone: GPS bias and random walk, IMU attitude
//! noise, and a compass quantised to a few degrees with a bias (the paper's main error source).

use super::scene::{FlightConfig, PoseErrorConfig};
use crate::dem::Dem;
use crate::pose::CameraPose;
use nalgebra::Vector3;
use rand::Rng;
use rand_distr::{Distribution, Normal};

/// One camera trigger along the line.
#[derive(Debug, Clone, Copy)]
pub struct FlightFrame {
    pub index: usize,
    pub time_s: f64,
    /// Where the camera really was (used to render).
    pub true_pose: CameraPose,
    /// What GPS, IMU and compass said (written to the pose file, used to integrate).
    pub known_pose: CameraPose,
    pub true_heading_deg: f64,
    pub known_heading_deg: f64,
}

fn normal(sigma: f64) -> Normal<f64> {
    Normal::new(0.0, sigma.max(0.0)).expect("sigma >= 0 checked by validate")
}

/// Quantises to the compass resolution (0 = no quantisation).
pub fn quantise_heading(deg: f64, step: f64) -> f64 {
    if step > 0.0 { (deg / step).round() * step } else { deg }
}

/// Plans the frames of a straight line at constant altitude above the ground under its middle.
pub fn fly(cfg: &FlightConfig, err: &PoseErrorConfig, dem: &Dem, rng: &mut impl Rng) -> Vec<FlightFrame> {
    let step = cfg.speed_mps * cfg.frame_interval_s;
    let count = (cfg.length_m / step + 1e-9).floor() as usize + 1;
    let (s, c) = cfg.heading_deg.to_radians().sin_cos();
    let mid = [cfg.start[0] + s * cfg.length_m / 2.0, cfg.start[1] + c * cfg.length_m / 2.0];
    let altitude = dem.height(mid[0], mid[1]).unwrap_or(0.0) + cfg.altitude_agl_m;
    let gps_bias = Vector3::new(
        normal(err.gps_bias_m).sample(rng),
        normal(err.gps_bias_m).sample(rng),
        normal(err.height_m).sample(rng),
    );
    let compass_bias = normal(err.compass_bias_deg).sample(rng);
    let mut walk = Vector3::zeros();
    let jitter = normal(err.gimbal_jitter_deg.to_radians());
    let imu = normal(err.imu_noise_deg.to_radians());
    (0..count)
        .map(|i| {
            let d = i as f64 * step;
            let pos = Vector3::new(cfg.start[0] + s * d, cfg.start[1] + c * d, altitude);
            let true_heading = cfg.heading_deg + jitter.sample(rng).to_degrees();
            let (roll, pitch) = (jitter.sample(rng), jitter.sample(rng));
            if i > 0 {
                walk += Vector3::new(normal(err.gps_walk_m).sample(rng), normal(err.gps_walk_m).sample(rng), 0.0);
            }
            let known_heading = quantise_heading(true_heading + compass_bias, err.compass_step_deg);
            FlightFrame {
                index: i,
                time_s: i as f64 * cfg.frame_interval_s,
                true_pose: CameraPose::nadir(pos, true_heading.to_radians(), roll, pitch),
                known_pose: CameraPose::nadir(
                    pos + gps_bias + walk,
                    known_heading.to_radians(),
                    roll + imu.sample(rng),
                    pitch + imu.sample(rng),
                ),
                true_heading_deg: true_heading,
                known_heading_deg: known_heading,
            }
        })
        .collect()
}
