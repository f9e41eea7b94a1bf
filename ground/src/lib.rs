//! The aos-sar ground station.
//!
//! - [`inspect`]: opens packets from the link with the mission key and reports what they hold
//!   or why they were rejected.
//!
//! The server (store, REST API, live events, tiles, web UI) arrives with its issue.

pub mod inspect;
