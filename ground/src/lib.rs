//! The aos-sar ground station.
//!
//! - [`inspect`]: opens packets from the link with the mission key and reports what they hold
//!   or why they were rejected.
//! - [`store`]: the SQLite database (packets, detections, evidence, status, counters).
//! - [`link`]: the ground's end of the link (inbox, commit-then-ack, uplink sealing, RockBLOCK).
//! - [`server`]: the axum server with the link transports and the first REST routes.

pub mod inspect;
pub mod link;
pub mod server;
pub mod store;
