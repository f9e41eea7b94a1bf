//! Reading a [`super::SurfaceAccumulator`] through a virtual view: at each view point, the
//! bilinear mean of the four raster nodes around it that have samples.
//!
//! Hand-written AVX2 (std::arch) for the same reason as [`super::kernel`]: the loop is four
//! lookups of sums and four of counts per point, which the compiler does not vectorise, and it
//! is the sliding path's other per-frame cost beside the slide. Both paths do the same f32
//! operations in the same order, so they give the same bits (a test checks it).
#![allow(unsafe_code)] // std::arch intrinsics; the kernel's Safety section says what keeps it in bounds.

#[cfg(target_arch = "x86_64")]
use super::kernel::{Simd, simd};
use super::{TILE, TILE_PX};

/// What a lookup needs of the raster: its geometry and its per-node sums and counts, stored
/// in blocks of [`TILE`] x [`TILE`] nodes.
pub(super) struct Raster<'a> {
    pub x0: f32,
    pub y0: f32,
    pub inv_res: f32,
    pub cols: usize,
    pub rows: usize,
    /// Blocks per row of blocks.
    pub bx: usize,
    pub sum: &'a [f32],
    pub count: &'a [u16],
}

impl Raster<'_> {
    /// Where node (c, r) is stored.
    #[inline(always)]
    pub(super) fn index(&self, c: usize, r: usize) -> usize {
        ((r / TILE) * self.bx + c / TILE) * TILE_PX + (r % TILE) * TILE + c % TILE
    }

    /// Writes the value and count at each point `(xs[i], ys[i])` into `vals[i]`, `cnt[i]`;
    /// points off the raster or without samples around them are left as they were.
    pub(super) fn read(&self, xs: &[f32], ys: &[f32], vals: &mut [f32], cnt: &mut [u16]) {
        let len = xs.len().min(ys.len()).min(vals.len()).min(cnt.len());
        // Every node lies in sum and count: the kernel relies on it (and on an even length).
        let nodes = self.bx * self.rows.div_ceil(TILE) * TILE_PX;
        if self.cols < 2 || self.rows < 2 || self.sum.len() < nodes || self.count.len() < nodes {
            return;
        }
        let (xs, ys, vals, cnt) = (&xs[..len], &ys[..len], &mut vals[..len], &mut cnt[..len]);
        #[cfg(not(target_arch = "x86_64"))]
        let done = 0;
        // SAFETY: AVX2 and FMA are present (CPU detection: every level above None has them);
        // the node counts were checked above.
        #[cfg(target_arch = "x86_64")]
        let done = if simd() == Simd::None { 0 } else { unsafe { self.read_avx2(xs, ys, vals, cnt) } };
        for i in done..len {
            if let Some((v, k)) = self.at(xs[i], ys[i]) {
                (vals[i], cnt[i]) = (v, k);
            }
        }
    }

    /// One point: the weighted mean of the node means around it, and the largest of their
    /// counts.
    #[inline(always)]
    fn at(&self, x: f32, y: f32) -> Option<(f32, u16)> {
        let (cf, rf) = ((x - self.x0) * self.inv_res, (y - self.y0) * self.inv_res);
        // Nodes c and c + 1, r and r + 1 on the raster; false for NaN.
        let (cmax, rmax) = ((self.cols - 1) as f32, (self.rows - 1) as f32);
        if !(cf >= 0.0 && cf < cmax && rf >= 0.0 && rf < rmax) {
            return None;
        }
        let (c, r) = (cf as usize, rf as usize);
        let (fx, fy) = (cf - c as f32, rf - r as f32);
        let (gx, gy) = (1.0 - fx, 1.0 - fy);
        let (mut acc, mut wsum, mut best) = (0.0f32, 0.0f32, 0u16);
        for (dc, dr, w) in [(0, 0, gx * gy), (1, 0, fx * gy), (0, 1, gx * fy), (1, 1, fx * fy)] {
            let i = self.index(c + dc, r + dr);
            let k = self.count[i];
            if k > 0 {
                acc += w * self.sum[i] / f32::from(k);
                wsum += w;
                best = best.max(k);
            }
        }
        (wsum > 1e-6).then_some((acc / wsum, best))
    }

    /// Eight points at a time; returns how many it did (a multiple of eight).
    ///
    /// # Safety
    /// Needs AVX2 and FMA, and `sum` and `count` to hold every node of the raster's blocks
    /// (checked by [`Self::read`]; their number is a multiple of [`TILE_PX`], so even). Lanes
    /// off the raster look up node (0, 0) and its neighbours; the others read nodes c..=c+1 <
    /// cols, r..=r+1 < rows. Nodes c and c + 1 are read as one pair only when no lane's c ends
    /// a block, so the pair lies in the block; otherwise a count is read as the aligned pair of
    /// u16 holding it, which an even length keeps inside `count`.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn read_avx2(&self, xs: &[f32], ys: &[f32], vals: &mut [f32], cnt: &mut [u16]) -> usize {
        // SAFETY: see the function's doc.
        unsafe {
            use std::arch::x86_64::*;
            let len = xs.len();
            let (x0, y0, inv) = (_mm256_set1_ps(self.x0), _mm256_set1_ps(self.y0), _mm256_set1_ps(self.inv_res));
            let cmax = _mm256_set1_ps((self.cols - 1) as f32);
            let rmax = _mm256_set1_ps((self.rows - 1) as f32);
            let zero = _mm256_setzero_ps();
            let (one, tiny) = (_mm256_set1_ps(1.0), _mm256_set1_ps(1e-6));
            let (bx, low5, low16) =
                (_mm256_set1_epi32(self.bx as i32), _mm256_set1_epi32(31), _mm256_set1_epi32(0xffff));
            let onei = _mm256_set1_epi32(1);
            // The layout of `index`, in lanes (block and node numbers fit in i32: MAX_SAMPLES).
            let index = |c: __m256i, r: __m256i| {
                let block =
                    _mm256_add_epi32(_mm256_mullo_epi32(_mm256_srli_epi32::<5>(r), bx), _mm256_srli_epi32::<5>(c));
                let within =
                    _mm256_add_epi32(_mm256_slli_epi32::<5>(_mm256_and_si256(r, low5)), _mm256_and_si256(c, low5));
                _mm256_add_epi32(_mm256_slli_epi32::<10>(block), within)
            };
            let (sum, count) = (self.sum.as_ptr(), self.count.as_ptr().cast::<i32>());
            let mut i = 0;
            while i + 8 <= len {
                let cf = _mm256_mul_ps(_mm256_sub_ps(_mm256_loadu_ps(xs.as_ptr().add(i)), x0), inv);
                let rf = _mm256_mul_ps(_mm256_sub_ps(_mm256_loadu_ps(ys.as_ptr().add(i)), y0), inv);
                let on = _mm256_and_ps(
                    _mm256_and_ps(_mm256_cmp_ps::<_CMP_GE_OQ>(cf, zero), _mm256_cmp_ps::<_CMP_LT_OQ>(cf, cmax)),
                    _mm256_and_ps(_mm256_cmp_ps::<_CMP_GE_OQ>(rf, zero), _mm256_cmp_ps::<_CMP_LT_OQ>(rf, rmax)),
                );
                if _mm256_movemask_ps(on) == 0 {
                    i += 8;
                    continue;
                }
                // Lanes off the raster at node (0, 0), so that every lookup stays inside.
                let (cf, rf) = (_mm256_and_ps(cf, on), _mm256_and_ps(rf, on));
                let (c, r) = (_mm256_cvttps_epi32(cf), _mm256_cvttps_epi32(rf));
                let fx = _mm256_sub_ps(cf, _mm256_cvtepi32_ps(c));
                let fy = _mm256_sub_ps(rf, _mm256_cvtepi32_ps(r));
                let (gx, gy) = (_mm256_sub_ps(one, fx), _mm256_sub_ps(one, fy));
                let (c1, r1) = (_mm256_add_epi32(c, onei), _mm256_add_epi32(r, onei));
                let w = [_mm256_mul_ps(gx, gy), _mm256_mul_ps(fx, gy), _mm256_mul_ps(gx, fy), _mm256_mul_ps(fx, fy)];
                let (top, bottom) = (index(c, r), index(c, r1));
                // Nodes c and c + 1 of a row are neighbours in memory unless c ends a block:
                // then one load per lane fetches both (half the loads, which bound this loop).
                let ends = _mm256_cmpeq_epi32(_mm256_and_si256(c, low5), low5);
                let nodes: [(__m256, __m256i); 4] = if _mm256_movemask_ps(_mm256_castsi256_ps(ends)) == 0 {
                    // Scalar loads, not gathers, as in the kernel: faster on AMD Zen 3.
                    let lanes = |v: __m256i| {
                        let mut ix = [0u32; 8];
                        _mm256_storeu_si256(ix.as_mut_ptr().cast(), v);
                        ix
                    };
                    let sums = |ix: &[u32; 8]| {
                        // Pairs placed [0 1 4 5] and [2 3 6 7]: the in-lane shuffles that split
                        // them leave the lanes in order.
                        let at = |k: usize| sum.add(ix[k] as usize).cast::<f64>();
                        let pairs = |a: usize, b: usize, c: usize, d: usize| {
                            let lo = _mm_loadh_pd(_mm_load_sd(at(a)), at(b));
                            let hi = _mm_loadh_pd(_mm_load_sd(at(c)), at(d));
                            _mm256_castpd_ps(_mm256_set_m128d(hi, lo))
                        };
                        let (t0, t1) = (pairs(0, 1, 4, 5), pairs(2, 3, 6, 7));
                        (_mm256_shuffle_ps::<0x88>(t0, t1), _mm256_shuffle_ps::<0xDD>(t0, t1))
                    };
                    let counts = |ix: &[u32; 8]| {
                        let at = |k: usize| count.cast::<u16>().add(ix[k] as usize).cast::<i32>().read_unaligned();
                        let pair = _mm256_setr_epi32(at(0), at(1), at(2), at(3), at(4), at(5), at(6), at(7));
                        (_mm256_and_si256(pair, low16), _mm256_srli_epi32::<16>(pair))
                    };
                    let (top, bottom) = (lanes(top), lanes(bottom));
                    let ((s00, s10), (s01, s11)) = (sums(&top), sums(&bottom));
                    let ((k00, k10), (k01, k11)) = (counts(&top), counts(&bottom));
                    [(s00, k00), (s10, k10), (s01, k01), (s11, k11)]
                } else {
                    [top, index(c1, r), bottom, index(c1, r1)].map(|at| {
                        // The aligned pair of counts holding node `at`, shifted to it (little-endian).
                        let pair = _mm256_i32gather_epi32::<2>(count, _mm256_andnot_si256(onei, at));
                        let shift = _mm256_slli_epi32::<4>(_mm256_and_si256(at, onei));
                        (_mm256_i32gather_ps::<4>(sum, at), _mm256_and_si256(_mm256_srlv_epi32(pair, shift), low16))
                    })
                };
                let (mut acc, mut wsum, mut best) = (zero, zero, _mm256_setzero_si256());
                for ((s, k), w) in nodes.into_iter().zip(w) {
                    let has = _mm256_castsi256_ps(_mm256_cmpgt_epi32(k, _mm256_setzero_si256()));
                    // Masked lanes divide by zero; the mask drops them, as the scalar test does.
                    let term = _mm256_div_ps(_mm256_mul_ps(w, s), _mm256_cvtepi32_ps(k));
                    acc = _mm256_add_ps(acc, _mm256_and_ps(term, has));
                    wsum = _mm256_add_ps(wsum, _mm256_and_ps(w, has));
                    best = _mm256_max_epi32(best, k);
                }
                let ok = _mm256_and_ps(on, _mm256_cmp_ps::<_CMP_GT_OQ>(wsum, tiny));
                let v = _mm256_blendv_ps(_mm256_loadu_ps(vals.as_ptr().add(i)), _mm256_div_ps(acc, wsum), ok);
                _mm256_storeu_ps(vals.as_mut_ptr().add(i), v);
                let old = _mm256_cvtepu16_epi32(_mm_loadu_si128(cnt.as_ptr().add(i).cast()));
                let k = _mm256_blendv_epi8(old, best, _mm256_castps_si256(ok));
                // 16 bits per lane, the two halves' four lanes brought together.
                let packed = _mm256_permute4x64_epi64::<0b1000>(_mm256_packus_epi32(k, k));
                _mm_storeu_si128(cnt.as_mut_ptr().add(i).cast(), _mm256_castsi256_si128(packed));
                i += 8;
            }
            i
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn simd_and_scalar_lookups_give_the_same_bits() {
        // A raster of 3 x 2 blocks, 70 x 50 nodes used, with holes (count 0) and a border.
        let (bx, by) = (3, 2);
        let nodes = bx * by * TILE_PX;
        let count: Vec<u16> = (0..nodes).map(|i| if i % 13 == 4 { 0 } else { (i % 7 + 1) as u16 }).collect();
        let sum: Vec<f32> = (0..nodes).map(|i| (i as f32 * 0.37).sin() * 50.0 * f32::from(count[i])).collect();
        let raster =
            Raster { x0: -1.5, y0: 2.0, inv_res: 1.0 / 0.07, cols: 70, rows: 50, bx, sum: &sum, count: &count };
        // Points inside, on block edges, beyond every edge, and NaN.
        let m = 4003;
        let xs: Vec<f32> = (0..m)
            .map(|i| if i % 101 == 7 { f32::NAN } else { -1.6 + (i % 91) as f32 * 0.055 + i as f32 * 1e-4 })
            .collect();
        let ys: Vec<f32> = (0..m).map(|i| 1.9 + (i / 91) as f32 * 0.08 + (i as f32 * 0.3).cos() * 0.01).collect();
        let (mut v1, mut c1) = (vec![f32::NAN; m], vec![0u16; m]);
        for i in 0..m {
            if let Some((v, k)) = raster.at(xs[i], ys[i]) {
                (v1[i], c1[i]) = (v, k);
            }
        }
        let on = c1.iter().filter(|k| **k > 0).count();
        assert!(on > m / 2 && on < m - 100, "{on} of {m}: points on and off the raster");
        let (mut v2, mut c2) = (vec![f32::NAN; m], vec![0u16; m]);
        raster.read(&xs, &ys, &mut v2, &mut c2);
        assert_eq!(c1, c2);
        for i in 0..m {
            assert_eq!(v1[i].to_bits(), v2[i].to_bits(), "point {i}: {} vs {}", v1[i], v2[i]);
        }
        // A node's own position reads its mean; midway between two, the mean of theirs.
        let (c, r) = (40, 20);
        let (x, y) = (-1.5 + c as f32 * 0.07, 2.0 + r as f32 * 0.07);
        let mean = |c: usize, r: usize| {
            let i = raster.index(c, r);
            sum[i] / f32::from(count[i])
        };
        let (v, _) = raster.at(x + 1e-5, y + 1e-5).unwrap();
        assert!((v - mean(c, r)).abs() < 0.05, "{v} vs {}", mean(c, r));
        assert!(count[raster.index(c, r)] > 0 && count[raster.index(c + 1, r)] > 0);
    }
}
