//! Types and wire formats shared by the aos-sar agent (drone) and ground station.
//!
//! No I/O, no async: everything here is plain data and pure functions so that it also builds for
//! `wasm32-unknown-unknown` (the web UI) and can be driven by tests in virtual time.
//!
//! - [`ids`]: mission, drone, detection and cell identifiers.
//! - [`geo`]: WGS84 positions and the mission-local ENU frame.
//! - [`grid`]: the search grid of square cells and the operator's cell priors.
//! - [`mission`]: detections, commands and search modes as the REST API and the UI see them.
//! - [`wire`]: the binary messages of the drone<->ground link, sized for Iridium SBD, and
//!   their authenticated sealing ([`wire::seal`]).
//! - [`link`]: reliable, prioritised delivery over lossy links (sans-IO sender and inbox).

pub mod geo;
pub mod grid;
pub mod ids;
pub mod link;
pub mod mission;
pub mod wire;

pub use geo::{Enu, MissionFrame, Wgs84};
pub use grid::{CellPriors, GridError, GridSpec};
pub use ids::{CellId, DetectionId, Direction, DroneId, MissionId};
pub use mission::{
    BBox, Detection, DetectionSample, DetectionState, MissionCommand, Outcome, Param, SearchMode, StopReason,
};
