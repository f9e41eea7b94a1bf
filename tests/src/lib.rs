//! Shared helpers for the end-to-end tests.
//!
//! - [`lossy`]: a seeded channel that drops, duplicates and reorders packets, in rounds.
//! - [`onnxruntime_or_skip`]: whether a test needing the detector can run.

pub mod lossy;

/// True when ONNX Runtime can be loaded. Otherwise the test skips loudly, or fails where it
/// must run (CI, or `AOS_REQUIRE_GPU` as `scripts/test.sh` sets it).
pub fn onnxruntime_or_skip() -> bool {
    match agent::detect::onnxruntime_path() {
        Ok(_) => true,
        Err(e) if std::env::var_os("CI").is_some() || std::env::var_os("AOS_REQUIRE_GPU").is_some() => {
            panic!("ONNX Runtime is required here: {e:#}")
        }
        Err(e) => {
            eprintln!("SKIPPED: {e:#}");
            false
        }
    }
}
