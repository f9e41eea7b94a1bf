//! Shared helpers for the end-to-end tests.
//!
//! - [`lossy`]: a seeded channel that drops, duplicates and reorders packets, in rounds.

pub mod lossy;
