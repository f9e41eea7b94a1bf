//! The map UI, compiled to WebAssembly and served by `aos-ground`: a Leaflet map over the
//! ground server's offline tiles with the search grid in prior colours, scanned cells, the
//! drone's position, heading and path, detections by state; a card per detection; the
//! operator's brush, priors uplink and commands; the link's state always in view; live over
//! server-sent events, and the last known state kept on the phone when offline.
//!
//! The pure parts ([`style`], [`layout`], [`view`]) are plain Rust and tested on the host; the
//! browser glue (`app`) exists on wasm32 only.

pub mod layout;
pub mod style;
pub mod view;

#[cfg(target_arch = "wasm32")]
pub mod app;
