//! The slide's loops over one block of nodes. Branch-free, so that the compiler vectorises
//! them; compiled for the baseline CPU and again with AVX2 (picked at run time like the
//! kernels), where they run 8 lanes wide instead of 4.
#![allow(unsafe_code)] // Calls of the AVX2 builds, after CPU detection.

#[cfg(target_arch = "x86_64")]
use super::kernel::{Simd, simd};

/// Takes a frame's recorded samples `rec` (NaN: none) out of the sums and counts.
#[inline(always)]
fn take_out_any(sum: &mut [f32], count: &mut [u16], rec: &[f32]) {
    for ((sum, count), v) in sum.iter_mut().zip(count.iter_mut()).zip(rec) {
        let got = !v.is_nan();
        *sum -= if got { *v } else { 0.0 };
        *count = count.wrapping_sub(u16::from(got));
    }
}

/// Adds one frame's samples (`new`: sums and counts added into zeros, so counts 0 or 1)
/// to the sums and counts, and records them in `rec` (NaN where it gave none).
#[inline(always)]
fn put_in_any(sum: &mut [f32], count: &mut [u16], rec: &mut [f32], (s, c): (&[f32], &[i32])) {
    let out = rec.iter_mut().zip(sum.iter_mut()).zip(count.iter_mut());
    for (((v, sum), count), (s, c)) in out.zip(s.iter().zip(c)) {
        *v = if *c > 0 { *s } else { f32::NAN };
        *sum += *s;
        *count = count.wrapping_add(*c as u16);
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn take_out_avx2(sum: &mut [f32], count: &mut [u16], rec: &[f32]) {
    take_out_any(sum, count, rec);
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn put_in_avx2(sum: &mut [f32], count: &mut [u16], rec: &mut [f32], new: (&[f32], &[i32])) {
    put_in_any(sum, count, rec, new);
}

pub(super) fn take_out(sum: &mut [f32], count: &mut [u16], rec: &[f32]) {
    #[cfg(target_arch = "x86_64")]
    if simd() != Simd::None {
        // SAFETY: every level above None has AVX2 (CPU detection).
        return unsafe { take_out_avx2(sum, count, rec) };
    }
    take_out_any(sum, count, rec);
}

pub(super) fn put_in(sum: &mut [f32], count: &mut [u16], rec: &mut [f32], new: (&[f32], &[i32])) {
    #[cfg(target_arch = "x86_64")]
    if simd() != Simd::None {
        // SAFETY: as in `take_out`.
        return unsafe { put_in_avx2(sum, count, rec, new) };
    }
    put_in_any(sum, count, rec, new);
}
