//! The onboard agent of aos-sar.
//!
//! - [`preprocess`], [`pose`], [`dem`]: frames, camera poses and terrain.
//! - [`integrate`] (and [`gpu`]): airborne optical sectioning into integral images.
//! - [`replay`]: recorded flights in the AOS folder layouts.
//! - [`detect`]: the person detector (ONNX Runtime) and geolocation.
//! - [`eval`]: AP at IoU 0.25 per window size, the way the paper reports it.
//! - [`dataset`]: labelled detector training sets from the simulator.
//! - [`plan`]: where to fly next (potential field, lawnmower, re-sampling, Bayesian search).
//! - [`mission`]: the search as a state machine (candidates, re-samples, stop rules).
//! - [`autopilot`]: MAVLink 2 to ArduPilot or PX4, with failsafes; [`camera`]: frames per capture.
//! - [`fly`]: the flight loop joining them; [`config`]: its mission file; [`record`]: a
//!   recording of it for the rerun viewer (feature `rerun`).
//! - [`demo`]: a whole simulated mission; [`study`]: the planners compared over many scenarios.
//! - [`outbox`]: the persistent outbox of the link; [`transport`]: UDP to the ground;
//!   [`sbd`]: Iridium SBD through the modem's AT interface; [`uplink`]: the operator's priors and commands, obeyed;
//!   [`linksim`]: a lossy link emulator.
//! - [`report`]: turns what the agent found into sealed `proto` messages for the link.
//! - [`sim`]: the simulator (tests, training data, demo; never in flight paths).

pub mod autopilot;
pub mod camera;
pub mod config;
pub mod dataset;
pub mod dem;
pub mod demo;
pub mod detect;
pub mod eval;
pub mod fly;
#[cfg(feature = "gpu")]
pub mod gpu;
pub mod integrate;
pub mod linksim;
pub mod mission;
pub mod outbox;
pub mod plan;
pub mod pose;
pub mod preflight;
pub mod preprocess;
pub mod record;
pub mod replay;
pub mod report;
pub mod sbd;
pub mod signature;
pub mod sim;
pub mod study;
pub mod transport;
pub mod uplink;
