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

/// [`median_and_best_ms`] of `f(true)` and of `f(false)`, run in turns so that both meet the
/// same machine, and the median over the turns of the first's time over the second's: on a
/// shared host whose speed drifts from second to second, the steadier comparison of the two.
#[allow(dead_code)] // by the benches that compare two ways in one run
pub fn alternating_ms(mut f: impl FnMut(bool), runs: usize) -> ((f64, f64), (f64, f64), f64) {
    let mut time = |first: bool| {
        let s = Instant::now();
        f(first);
        s.elapsed().as_secs_f64() * 1e3
    };
    let pairs: Vec<(f64, f64)> = (0..runs).map(|_| (time(true), time(false))).collect();
    let stats = |mut t: Vec<f64>| {
        t.sort_by(f64::total_cmp);
        (t[runs / 2], t[0])
    };
    let ratios = pairs.iter().map(|(x, y)| x / y).collect();
    (stats(pairs.iter().map(|p| p.0).collect()), stats(pairs.iter().map(|p| p.1).collect()), stats(ratios).0)
}
