//! What every benchmark binary shares.

use std::time::Instant;

/// Median wall time of `runs` calls of `f`, in milliseconds.
pub fn median_ms(f: impl FnMut(), runs: usize) -> f64 {
    median_and_best_ms(f, runs).0
}

/// Median and shortest wall time of `runs` calls of `f`, in milliseconds. On a shared host
/// the other tenants only ever add time, so the shortest is the steadier figure of what the
/// code itself costs; the median is what a run meets.
pub fn median_and_best_ms(mut f: impl FnMut(), runs: usize) -> (f64, f64) {
    let mut t: Vec<f64> = (0..runs)
        .map(|_| {
            let s = Instant::now();
            f();
            s.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    t.sort_by(f64::total_cmp);
    (t[runs / 2], t[0])
}
