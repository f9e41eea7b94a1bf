//! The simulator: procedural forest scenes with known persons, a thermal camera, and a drone's
//! pose errors; output in the AOS folder format of `../shared/data`, plus ground truth.
//! Used by training-data generation, the planner's tests and the demo; never in flight paths.
//!
//! - [`scene`]: the TOML scene description and the world it generates.
//! - [`render`]: the thermal camera (z-buffered splats over ray-cast terrain) and its sensor.
//! - [`flight`]: the flight line and GPS/IMU/compass errors.
//! - [`output`]: AOS-format frames and poses, ground truth.
//! - [`vehicle`]: a multicopter speaking MAVLink over UDP, for the mission loop.

pub mod finding;
pub mod flight;
pub mod output;
pub mod render;
pub mod scene;
pub mod vehicle;

pub use scene::{SceneConfig, World};

/// A documented example scene, as `aos-agent sim example-scene` prints it.
pub const EXAMPLE_SCENE: &str = include_str!("example-scene.toml");
