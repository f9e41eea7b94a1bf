//! The map UI, compiled to WebAssembly and served by `aos-ground`.
//!
//! For now: a Leaflet map over the ground server's offline tiles with the search grid drawn in
//! prior colours. The pure parts ([`style`], [`layout`]) are plain Rust and tested on the host;
//! the browser glue ([`app`]) exists on wasm32 only.

pub mod layout;
pub mod style;

#[cfg(target_arch = "wasm32")]
pub mod app;
