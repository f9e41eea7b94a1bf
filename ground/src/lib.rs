//! The aos-sar ground station.
//!
//! - [`demo`]: the whole system on one machine (`aos-ground demo`).
//! - [`inspect`]: opens packets from the link with the mission key and reports what they hold
//!   or why they were rejected.
//! - [`store`]: the SQLite database (missions, priors, packets, detections, evidence, status,
//!   uplink outbox, users, sessions, share links).
//! - [`link`]: the ground's end of the link (inbox, commit-then-ack, uplink sender, RockBLOCK).
//! - [`server`]: the axum server: link transports, logins, access; [`api`]: the REST routes
//!   of missions, priors, detections, commands, share links and live events; [`users`]: user
//!   management by operators.
//! - [`enhance`]: registration enhancement of findings (pose refinement as focusing).
//! - [`priors`]: priors from GeoJSON search segments, rasterised onto the grid.
//! - [`ui`]: serves the web UI's files (offline: nothing from other hosts).
//! - [`export`]: GeoJSON, KML and GPX of a mission; [`tiles`]: offline hillshade map tiles.

pub mod api;
pub mod demo;
pub mod enhance;
pub mod export;
pub mod inspect;
pub mod link;
pub mod priors;
pub mod server;
pub mod store;
pub mod tiles;
pub mod ui;
pub mod users;
