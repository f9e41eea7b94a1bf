//! The onboard agent of aos-sar.
//!
//! - [`report`]: turns what the agent found into sealed `proto` messages for the link.
//!
//! Integration, detection, planning, the autopilot link and the simulator arrive with their
//! issues (see the workspace README).

pub mod dem;
#[cfg(feature = "gpu")]
pub mod gpu;
pub mod integrate;
pub mod pose;
pub mod preprocess;
pub mod replay;
pub mod report;
pub mod sim;
