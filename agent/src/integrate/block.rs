//! The slide's loops over one block of nodes. Branch-free, so that the compiler vectorises
//! them; compiled for the baseline CPU and again with AVX2 (picked at run time like the
//! kernels), where they run 8 lanes wide instead of 4.
#![allow(unsafe_code)] // Calls of the AVX2 builds, after CPU detection.

#[cfg(target_arch = "x86_64")]
use super::kernel::{Simd, simd};

/// Puts a frame's recorded samples `rec` (NaN: none) into the sums and counts (`ADD`), or
/// takes them out.
#[inline(always)]
fn apply_any<const ADD: bool>(sum: &mut [f32], count: &mut [u16], rec: &[f32]) {
    for ((sum, count), v) in sum.iter_mut().zip(count.iter_mut()).zip(rec) {
        let got = !v.is_nan();
        let v = if got { *v } else { 0.0 };
        if ADD {
            *sum += v;
            *count = count.wrapping_add(u16::from(got));
        } else {
            *sum -= v;
            *count = count.wrapping_sub(u16::from(got));
        }
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn apply_avx2<const ADD: bool>(sum: &mut [f32], count: &mut [u16], rec: &[f32]) {
    apply_any::<ADD>(sum, count, rec);
}

fn apply<const ADD: bool>(sum: &mut [f32], count: &mut [u16], rec: &[f32]) {
    #[cfg(target_arch = "x86_64")]
    if simd() != Simd::None {
        // SAFETY: every level above None has AVX2 (CPU detection).
        return unsafe { apply_avx2::<ADD>(sum, count, rec) };
    }
    apply_any::<ADD>(sum, count, rec);
}

/// Puts a frame's recorded samples `rec` (NaN: none) into the sums and counts.
pub(super) fn put_in(sum: &mut [f32], count: &mut [u16], rec: &[f32]) {
    apply::<true>(sum, count, rec);
}

/// Takes a frame's recorded samples `rec` (NaN: none) out of the sums and counts.
pub(super) fn take_out(sum: &mut [f32], count: &mut [u16], rec: &[f32]) {
    apply::<false>(sum, count, rec);
}
