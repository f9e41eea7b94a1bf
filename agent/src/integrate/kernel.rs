//! The inner loop of every CPU integral: project points into one frame, sample bilinearly,
//! accumulate. Points come as separate x, y, z slices so that 16 (AVX-512) or 8 (AVX2) go
//! through one register.
//!
//! Hand-written SIMD (std::arch) because the loop is a gather: the compiler does not vectorise
//! bounds-checked indexed loads, and this loop is where the integral spends its time. The
//! widest kernel the CPU runs is picked at run time; the scalar path computes the same thing on
//! other machines and for the tails.
#![allow(unsafe_code)] // std::arch intrinsics; the kernels' Safety sections say what keeps them in bounds.

use super::Projector;
use crate::preprocess::Frame;

/// A frame's pixels as the kernels read them: f32 values, or 16-bit steps (`offset + scale *
/// step`, see [`super::PackedFrame`]); the other slice is empty.
#[derive(Debug, Clone, Copy)]
pub struct Pixels<'a> {
    pub(super) size: u32,
    pub(super) values: &'a [f32],
    pub(super) steps: &'a [u16],
    pub(super) scale: f32,
    pub(super) offset: f32,
}

/// One frame's terms for the kernels.
pub(super) struct FrameKernel<'a> {
    r: [f32; 9],
    t: [f32; 3],
    f: f32,
    /// Principal point minus half a pixel: samples at pixel centres.
    c: f32,
    /// Largest x (and y) whose x0 + 1 is still inside the frame.
    lim: f32,
    n: usize,
    /// The pixels: `data` (f32), or `steps` with `scale` and `offset` (the other is empty).
    data: &'a [f32],
    steps: &'a [u16],
    scale: f32,
    offset: f32,
}

impl<'a> FrameKernel<'a> {
    pub(super) fn new(pr: &Projector, frame: &'a Frame) -> FrameKernel<'a> {
        FrameKernel::of(pr, Pixels { size: frame.size, values: &frame.data, steps: &[], scale: 1.0, offset: 0.0 })
    }

    pub(super) fn of(pr: &Projector, px: Pixels<'a>) -> FrameKernel<'a> {
        let r = pr.r;
        let n = px.size as usize;
        FrameKernel {
            r: [r[(0, 0)], r[(0, 1)], r[(0, 2)], r[(1, 0)], r[(1, 1)], r[(1, 2)], r[(2, 0)], r[(2, 1)], r[(2, 2)]],
            t: [pr.t.x, pr.t.y, pr.t.z],
            f: pr.f,
            c: pr.c - 0.5,
            lim: n.saturating_sub(1) as f32 - 1e-3,
            n,
            data: px.values,
            steps: px.steps,
            scale: px.scale,
            offset: px.offset,
        }
    }

    /// Whether the frame's data is the square its size says (else nothing is sampled).
    pub(super) fn valid(&self) -> bool {
        self.n >= 2 && self.data.len().max(self.steps.len()) >= self.n * self.n
    }

    /// Whether the pixels are 16-bit steps.
    fn packed(&self) -> bool {
        !self.steps.is_empty()
    }

    /// Frame coordinates (x, y) of a point, `None` behind the camera.
    #[inline(always)]
    pub(super) fn project(&self, x: f32, y: f32, z: f32) -> Option<(f32, f32)> {
        let r = &self.r;
        let qz = r[6] * x + r[7] * y + r[8] * z + self.t[2];
        if qz.is_nan() || qz <= 1e-3 {
            return None;
        }
        let qx = r[0] * x + r[1] * y + r[2] * z + self.t[0];
        let qy = r[3] * x + r[4] * y + r[5] * z + self.t[1];
        let iz = self.f / qz;
        Some((self.c + qx * iz, self.c + qy * iz))
    }

    /// The pixel box `(x0, y0, x1, y1)` the frame may see of the box `lo..hi`, and whether the
    /// box's whole image lies inside the frame (then every finite point of it samples the
    /// frame, and the kernel need not test each). `None` only when all eight corners are in
    /// front of the camera and their image lies wholly outside the frame; the whole frame
    /// when a corner is behind it.
    pub(super) fn sees_within(&self, lo: [f32; 3], hi: [f32; 3]) -> Option<([f32; 4], bool)> {
        let (mut x0, mut y0, mut x1, mut y1) = (f32::INFINITY, f32::INFINITY, f32::NEG_INFINITY, f32::NEG_INFINITY);
        // A flat box (a raster run: one y) has four distinct corners, not eight.
        let flat = |e: usize| lo[e] == hi[e];
        for k in (0..8).filter(|k| (0..3).all(|e| k & (1 << e) == 0 || !flat(e))) {
            let p = [
                if k & 1 == 0 { lo[0] } else { hi[0] },
                if k & 2 == 0 { lo[1] } else { hi[1] },
                if k & 4 == 0 { lo[2] } else { hi[2] },
            ];
            let Some((x, y)) = self.project(p[0], p[1], p[2]) else {
                return Some(([0.0, 0.0, self.lim, self.lim], false));
            };
            (x0, y0, x1, y1) = (x0.min(x), y0.min(y), x1.max(x), y1.max(y));
        }
        // The projection of a box is inside the hull of its corners' projections.
        if x1 < 0.0 || y1 < 0.0 || x0 > self.lim || y0 > self.lim {
            return None;
        }
        // A margin for the kernels' rounding, which differs from this scalar path's.
        let m = 1e-2;
        let inside = x0 >= m && y0 >= m && x1 <= self.lim - m && y1 <= self.lim - m;
        Some(([x0.max(0.0), y0.max(0.0), x1.min(self.lim), y1.min(self.lim)], inside))
    }

    /// The lines of the frame's pixels in `bbox` (from [`Self::sees_within`]), to be brought
    /// into the L1 cache a few at a time while another frame is sampled: the gathers then
    /// wait on L1, not on L2 or L3. Issued in one burst, the hundred or so prefetches of a
    /// tile filled the line-fill buffers and stalled the core for a tenth of its time.
    pub(super) fn ahead(&self, bbox: [f32; 4]) -> Ahead<'a> {
        let (x0, x1) = (bbox[0] as usize, (bbox[2] as usize + 1).min(self.n - 1));
        let (y0, y1) = (bbox[1] as usize, (bbox[3] as usize + 1).min(self.n - 1));
        Ahead { data: self.data, steps: self.steps, n: self.n, x0, x1, x: x0, y: y0, y1 }
    }

    /// Adds this frame's samples at the points `(xs[i], ys[i], zs[i])` into `sum[i]` and
    /// `cnt[i]`, prefetching `ahead` as it goes. NaN points and non-finite samples are
    /// skipped. `within`: the points are all finite and [`Self::sees_within`] found their box
    /// inside the frame, so the per-point tests are left out.
    pub(super) fn sample(
        &self,
        (xs, ys, zs): (&[f32], &[f32], &[f32]),
        sum: &mut [f32],
        cnt: &mut [i32],
        within: bool,
        ahead: &mut Ahead,
    ) {
        let len = xs.len().min(ys.len());
        let p = Points { xs: &xs[..len], ys: &ys[..len], grid: [0.0; 4], zs };
        if within {
            self.run::<false, true, false>(simd(), p, sum, cnt, 1, ahead);
        } else {
            self.run::<false, false, false>(simd(), p, sum, cnt, 1, ahead);
        }
    }

    /// As [`Self::sample`], for a block of a regular raster `[x0, dx, y0, dy]`, [`GRID`] nodes
    /// wide, row-major: point i at (`x0 + dx * (i % GRID)`, `y0 + dy * (i / GRID)`, `zs[i]`),
    /// *recording* each node's sample in `rec` (NaN where the frame gives none) instead of
    /// adding it: what a slide keeps to take the frame out again, written once, without sums
    /// and counts to zero, load and read back. The raster stores heights only, so a frame
    /// streams fewer bytes. `within`: every height is finite and [`Self::sees_within`] found
    /// the block inside the frame.
    pub(super) fn record_grid(&self, (grid, zs): ([f32; 4], &[f32]), rec: &mut [f32], within: bool, ahead: &mut Ahead) {
        let p = Points { xs: zs, ys: zs, grid, zs };
        if within {
            self.run::<true, true, true>(simd(), p, rec, &mut [], 1, ahead);
        } else {
            self.run::<true, false, true>(simd(), p, rec, &mut [], 1, ahead);
        }
    }

    /// `level` must be one the CPU runs ([`simd`], or one of [`Simd::available`]). `REC`: `sum`
    /// is a record, set to each point's sample or NaN, and `cnt` is not used.
    #[inline(always)]
    fn run<const ROW: bool, const WITHIN: bool, const REC: bool>(
        &self,
        level: Simd,
        p: Points,
        sum: &mut [f32],
        cnt: &mut [i32],
        sign: i32,
        ahead: &mut Ahead,
    ) {
        let Points { xs, ys, grid, zs } = p;
        let len = xs.len().min(ys.len()).min(zs.len()).min(sum.len());
        let len = if REC { len } else { len.min(cnt.len()) };
        if !self.valid() {
            if REC {
                sum[..len].fill(f32::NAN);
            }
            return;
        }
        #[cfg(not(target_arch = "x86_64"))]
        let done = 0;
        #[cfg(target_arch = "x86_64")]
        let done = {
            let p = Points { xs: &xs[..len], ys: &ys[..len], grid, zs: &zs[..len] };
            let (sum, cnt) = (&mut sum[..len], if REC { &mut cnt[..0] } else { &mut cnt[..len] });
            // SAFETY: the instructions each kernel needs are present (`level` comes from CPU
            // detection); the kernels read only inside the first `len` elements of each slice
            // and inside the pixels (`data`, or `steps` for the 16-bit kernel).
            match level {
                // 16-bit pixels have their own kernel for listed points (what integrals of
                // packed frames run); the rest of them go the scalar way.
                Simd::Avx512 if self.packed() => {
                    if ROW || REC {
                        0
                    } else {
                        unsafe { self.sample_avx512_steps::<WITHIN>(p, sum, cnt, sign, ahead) }
                    }
                }
                Simd::Avx2 | Simd::None if self.packed() => 0,
                Simd::Avx512 => unsafe { self.sample_avx512::<ROW, WITHIN, REC>(p, sum, cnt, sign, ahead) },
                Simd::Avx2 => unsafe { self.sample_avx2::<ROW, WITHIN, REC>(p, sum, cnt, sign, ahead) },
                Simd::None => 0,
            }
        };
        let sf = sign as f32;
        for i in done..len {
            let (x, y) = if ROW { grid_node(grid, i) } else { (xs[i], ys[i]) };
            let v = self.project(x, y, zs[i]).and_then(|(x, y)| self.bilinear(x, y));
            if REC {
                sum[i] = v.unwrap_or(f32::NAN);
            } else if let Some(v) = v {
                sum[i] += sf * v;
                cnt[i] += sign;
            }
        }
    }

    /// [`Self::bilinear`], for tests elsewhere in the module.
    #[cfg(test)]
    pub(super) fn sample_at(&self, x: f32, y: f32) -> Option<f32> {
        self.bilinear(x, y)
    }

    /// The bilinear sample at frame coordinates (x, y) when x0 + 1 and y0 + 1 are inside and
    /// the value is finite.
    #[inline(always)]
    fn bilinear(&self, x: f32, y: f32) -> Option<f32> {
        if !(x >= 0.0 && y >= 0.0 && x <= self.lim && y <= self.lim) {
            return None;
        }
        let (x0, y0) = (x as usize, y as usize);
        let (fx, fy) = (x - x0 as f32, y - y0 as f32);
        let n = self.n;
        let i = y0 * n + x0;
        let lerp = |d: [f32; 4]| {
            let top = d[0] + (d[1] - d[0]) * fx;
            top + (d[2] + (d[3] - d[2]) * fx - top) * fy
        };
        if self.packed() {
            // In steps, then scaled: what the 16-bit kernel does.
            let s = self.steps;
            let v = lerp([s[i], s[i + 1], s[i + n], s[i + n + 1]].map(f32::from));
            return Some(v.mul_add(self.scale, self.offset));
        }
        let d = self.data;
        let v = lerp([d[i], d[i + 1], d[i + n], d[i + n + 1]]);
        v.is_finite().then_some(v)
    }

    /// Eight points at a time; returns how many it did (a multiple of eight). `REC` as in
    /// [`Self::run`].
    ///
    /// # Safety
    /// Needs AVX2 and FMA; with `REC`, `cnt` is never touched (it may be empty). Reads `data`
    /// only at `y0 * n + x0 + {0, 1, n, n + 1}` for lanes whose (x, y) passed the `[0, lim]`
    /// test, so `x0 + 1 < n` and `y0 + 1 < n`; other lanes load index 0.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn sample_avx2<const ROW: bool, const WITHIN: bool, const REC: bool>(
        &self,
        p: Points,
        sum: &mut [f32],
        cnt: &mut [i32],
        sign: i32,
        ahead: &mut Ahead,
    ) -> usize {
        let Points { xs, ys, grid, zs } = p;
        // SAFETY: see the function's doc.
        unsafe {
            use std::arch::x86_64::*;
            let len = zs.len() / 8 * 8;
            let (gx0, gdx) = (_mm256_set1_ps(grid[0]), _mm256_set1_ps(grid[1]));
            let iota = _mm256_setr_ps(0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0);
            let r: [__m256; 9] = std::array::from_fn(|k| _mm256_set1_ps(self.r[k]));
            let (tx, ty, tz) = (_mm256_set1_ps(self.t[0]), _mm256_set1_ps(self.t[1]), _mm256_set1_ps(self.t[2]));
            let (f, c) = (_mm256_set1_ps(self.f), _mm256_set1_ps(self.c));
            let (zero, lim, near) = (_mm256_setzero_ps(), _mm256_set1_ps(self.lim), _mm256_set1_ps(1e-3));
            let nf = _mm256_set1_ps(self.n as f32);
            let inf = _mm256_set1_ps(f32::INFINITY);
            let nan = _mm256_set1_ps(f32::NAN);
            let abs = _mm256_castsi256_ps(_mm256_set1_epi32(0x7fff_ffff));
            let base = self.data.as_ptr();
            let below = base.add(self.n);
            // Two passes over chunks of CHUNK points: first every point's pixel index,
            // weights and mask, then the loads and the sums. In one pass each group of eight
            // is one long dependent chain (projection, divide, index, loads, blend) of about 130
            // instructions, so the core could overlap few groups, and the compiler moved the
            // indices to the loads with lane extracts. Split, each pass is short independent
            // chains and the indices go through L1. On AMD Zen 3 the 30-frame integral took
            // 15-20 % less time (7.0-8.7 against 5.5-6.1 ms, 2 threads, interleaved runs).
            let mut ix = [0u32; CHUNK];
            let mut wx = [0f32; CHUNK];
            let mut wy = [0f32; CHUNK];
            let mut okv = [0f32; CHUNK];
            let mut i = 0;
            while i < len {
                let end = (i + CHUNK).min(len);
                let mut j = i;
                while j < end {
                    let (px, py) = if ROW {
                        // GRID is a multiple of 8: the lanes share a raster row.
                        let col = _mm256_add_ps(_mm256_set1_ps((j % GRID) as f32), iota);
                        (_mm256_fmadd_ps(col, gdx, gx0), _mm256_set1_ps(grid[2] + grid[3] * (j / GRID) as f32))
                    } else {
                        (_mm256_loadu_ps(xs.as_ptr().add(j)), _mm256_loadu_ps(ys.as_ptr().add(j)))
                    };
                    let pz = _mm256_loadu_ps(zs.as_ptr().add(j));
                    let qz = _mm256_fmadd_ps(r[6], px, _mm256_fmadd_ps(r[7], py, _mm256_fmadd_ps(r[8], pz, tz)));
                    let qx = _mm256_fmadd_ps(r[0], px, _mm256_fmadd_ps(r[1], py, _mm256_fmadd_ps(r[2], pz, tx)));
                    let qy = _mm256_fmadd_ps(r[3], px, _mm256_fmadd_ps(r[4], py, _mm256_fmadd_ps(r[5], pz, ty)));
                    let iz = _mm256_div_ps(f, qz);
                    let x = _mm256_fmadd_ps(qx, iz, c);
                    let y = _mm256_fmadd_ps(qy, iz, c);
                    // Ordered comparisons: NaN points fail every one.
                    let ok = if WITHIN {
                        _mm256_castsi256_ps(_mm256_set1_epi32(-1))
                    } else {
                        _mm256_and_ps(
                            _mm256_and_ps(_mm256_cmp_ps::<_CMP_GT_OQ>(qz, near), _mm256_cmp_ps::<_CMP_GE_OQ>(x, zero)),
                            _mm256_and_ps(
                                _mm256_and_ps(
                                    _mm256_cmp_ps::<_CMP_GE_OQ>(y, zero),
                                    _mm256_cmp_ps::<_CMP_LE_OQ>(x, lim),
                                ),
                                _mm256_cmp_ps::<_CMP_LE_OQ>(y, lim),
                            ),
                        )
                    };
                    // Lanes that failed sample index 0, always inside the frame.
                    let x = _mm256_and_ps(x, ok);
                    let y = _mm256_and_ps(y, ok);
                    let x0 = _mm256_floor_ps(x);
                    let y0 = _mm256_floor_ps(y);
                    let o = j - i;
                    _mm256_storeu_ps(wx.as_mut_ptr().add(o), _mm256_sub_ps(x, x0));
                    _mm256_storeu_ps(wy.as_mut_ptr().add(o), _mm256_sub_ps(y, y0));
                    if !WITHIN {
                        _mm256_storeu_ps(okv.as_mut_ptr().add(o), ok);
                    }
                    // y0 * n + x0 < 2^24, exact in f32.
                    let idx = _mm256_cvttps_epi32(_mm256_fmadd_ps(y0, nf, x0));
                    _mm256_storeu_si256(ix.as_mut_ptr().add(o) as *mut __m256i, idx);
                    j += 8;
                }
                let mut j = i;
                while j < end {
                    let _ = ahead.step();
                    let o = j - i;
                    let ok = if WITHIN {
                        _mm256_castsi256_ps(_mm256_set1_epi32(-1))
                    } else {
                        _mm256_loadu_ps(okv.as_ptr().add(o))
                    };
                    if !WITHIN && _mm256_movemask_ps(ok) == 0 {
                        if REC {
                            _mm256_storeu_ps(sum.as_mut_ptr().add(j), nan);
                        }
                    } else {
                        // Each pixel's two horizontal neighbours are adjacent: one 64-bit load
                        // fetches both. Scalar loads, not AVX2 gathers: on AMD Zen 3 the
                        // gathers made the 30-frame integral about a fifth slower (7.9 against
                        // 6.5 ms), and on the Intel cores that need the Gather Data Sampling
                        // fix they are slower still. The pairs are placed as [0 1 4 5] and
                        // [2 3 6 7] so that the shuffles that split them leave the lanes in
                        // order. Two 8-wide loads and a permute per row, for the 82 % of groups
                        // whose pixels lie in one run of eight, gained nothing as a branch: the
                        // groups that cross a frame row mispredict (Zen 3, 5.4-5.8 against
                        // 5.0-5.6 ms; 12 % faster only if every group could take it).
                        // Indices are of passing lanes (inside the frame) or 0.
                        let pairs = |row: *const f32, a: usize, b: usize, c: usize, d: usize| {
                            // o + k < CHUNK: o is a multiple of 8 below it.
                            let at = |k: usize| row.add(*ix.get_unchecked(o + k) as usize) as *const f64;
                            let lo = _mm_loadh_pd(_mm_load_sd(at(a)), at(b));
                            let hi = _mm_loadh_pd(_mm_load_sd(at(c)), at(d));
                            _mm256_castpd_ps(_mm256_set_m128d(hi, lo))
                        };
                        let t0 = pairs(base, 0, 1, 4, 5);
                        let t1 = pairs(base, 2, 3, 6, 7);
                        let b0 = pairs(below, 0, 1, 4, 5);
                        let b1 = pairs(below, 2, 3, 6, 7);
                        let a = _mm256_shuffle_ps::<0x88>(t0, t1);
                        let b = _mm256_shuffle_ps::<0xDD>(t0, t1);
                        let cc = _mm256_shuffle_ps::<0x88>(b0, b1);
                        let d = _mm256_shuffle_ps::<0xDD>(b0, b1);
                        let (fx, fy) = (_mm256_loadu_ps(wx.as_ptr().add(o)), _mm256_loadu_ps(wy.as_ptr().add(o)));
                        let top = _mm256_fmadd_ps(_mm256_sub_ps(b, a), fx, a);
                        let bottom = _mm256_fmadd_ps(_mm256_sub_ps(d, cc), fx, cc);
                        let v = _mm256_fmadd_ps(_mm256_sub_ps(bottom, top), fy, top);
                        let finite = _mm256_cmp_ps::<_CMP_LT_OQ>(_mm256_and_ps(v, abs), inf);
                        let m = _mm256_and_ps(ok, finite);
                        let s = sum.as_mut_ptr().add(j);
                        if REC {
                            _mm256_storeu_ps(s, _mm256_blendv_ps(nan, v, m));
                            j += 8;
                            continue;
                        }
                        let v = _mm256_and_ps(v, m);
                        let k = cnt.as_mut_ptr().add(j) as *mut __m256i;
                        // A passing lane's mask is all ones, -1 as an integer.
                        let mi = _mm256_castps_si256(m);
                        if sign >= 0 {
                            _mm256_storeu_ps(s, _mm256_add_ps(_mm256_loadu_ps(s), v));
                            _mm256_storeu_si256(k, _mm256_sub_epi32(_mm256_loadu_si256(k), mi));
                        } else {
                            _mm256_storeu_ps(s, _mm256_sub_ps(_mm256_loadu_ps(s), v));
                            _mm256_storeu_si256(k, _mm256_add_epi32(_mm256_loadu_si256(k), mi));
                        }
                    }
                    j += 8;
                }
                i = end;
            }
            len
        }
    }
}

impl FrameKernel<'_> {
    /// Sixteen points at a time with AVX-512 masks; returns how many it did (a multiple of 16).
    /// `REC` as in [`Self::run`].
    ///
    /// # Safety
    /// Needs AVX-512F and AVX-512BW; with `REC`, `cnt` is never touched (it may be empty).
    /// Gathers only for lanes whose (x, y) passed the `[0, lim]` test (masked gathers), so
    /// `x0 + 1 < n` and `y0 + 1 < n`; a group read from whole rows reads `data` from its
    /// first pixel to 32 past it on each of its two or three rows, checked to end inside.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f,avx512bw")]
    unsafe fn sample_avx512<const ROW: bool, const WITHIN: bool, const REC: bool>(
        &self,
        p: Points,
        sum: &mut [f32],
        cnt: &mut [i32],
        sign: i32,
        ahead: &mut Ahead,
    ) -> usize {
        let Points { xs, ys, grid, zs } = p;
        // SAFETY: see the function's doc.
        unsafe {
            use std::arch::x86_64::*;
            let len = zs.len() / 16 * 16;
            let (gx0, gdx) = (_mm512_set1_ps(grid[0]), _mm512_set1_ps(grid[1]));
            let iota =
                _mm512_setr_ps(0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0, 10.0, 11.0, 12.0, 13.0, 14.0, 15.0);
            let nf = _mm512_set1_ps(self.n as f32);
            let inf = _mm512_set1_ps(f32::INFINITY);
            let nan = _mm512_set1_ps(f32::NAN);
            let one = _mm512_set1_epi32(1);
            // Pairs (a, b) of 16 lanes from two gathers of eight: evens and odds.
            let evens = _mm512_setr_epi32(0, 2, 4, 6, 8, 10, 12, 14, 16, 18, 20, 22, 24, 26, 28, 30);
            let odds = _mm512_setr_epi32(1, 3, 5, 7, 9, 11, 13, 15, 17, 19, 21, 23, 25, 27, 29, 31);
            let top = self.data.as_ptr() as *const f64;
            let bot = self.data.as_ptr().add(self.n) as *const f64;
            let mut i = 0;
            while i < len {
                let _ = (ahead.step(), ahead.step());
                let (px, py) = if ROW {
                    // GRID is a multiple of 16: the lanes share a raster row.
                    let col = _mm512_add_ps(_mm512_set1_ps((i % GRID) as f32), iota);
                    (_mm512_fmadd_ps(col, gdx, gx0), _mm512_set1_ps(grid[2] + grid[3] * (i / GRID) as f32))
                } else {
                    (_mm512_loadu_ps(xs.as_ptr().add(i)), _mm512_loadu_ps(ys.as_ptr().add(i)))
                };
                let pz = _mm512_loadu_ps(zs.as_ptr().add(i));
                if let Some(Group { ok, x0, y0, fx, fy, rel, low, fits, at, rows }) = self.group::<WITHIN>(px, py, pz) {
                    // The four neighbours of every lane: (a, b) on the pixel's row, (cc, d) on
                    // the next. Where the 16 pixels lie within 31 columns and two rows of
                    // the frame, as they do where the virtual camera is aimed along the
                    // frames' rows (every integral the drone makes), they come from 16-wide
                    // loads of those rows and permutes instead of gathers: the
                    // gathers were half the integral's time (a probe that replaced them by
                    // plain loads ran the 30 frames in 0.55x the time).
                    let (a, b, cc, d) = if fits && at + (rows - 1) * self.n + 32 <= self.data.len() {
                        #[cfg(test)]
                        taken(rows - 1);
                        let p = self.data.as_ptr().add(at);
                        let row =
                            |k: usize| (_mm512_loadu_ps(p.add(k * self.n)), _mm512_loadu_ps(p.add(k * self.n + 16)));
                        // The column offsets: the low half of `rel`, which is all the permutes
                        // read (5 bits).
                        let dx = rel;
                        let dx1 = _mm512_add_epi32(dx, one);
                        let pick = |(l, h): (__m512, __m512)| {
                            (_mm512_permutex2var_ps(l, dx, h), _mm512_permutex2var_ps(l, dx1, h))
                        };
                        from_rows(low, pick(row(0)), pick(row(1)), (low != 0).then(|| pick(row(2))))
                    } else {
                        #[cfg(test)]
                        taken(0);
                        let idx = _mm512_cvttps_epi32(_mm512_fmadd_ps(y0, nf, x0));
                        let (ilo, ihi) = (_mm512_castsi512_si256(idx), _mm512_extracti64x4_epi64::<1>(idx));
                        let (klo, khi) = ((ok & 0xff) as u8, (ok >> 8) as u8);
                        let z = _mm512_setzero_pd();
                        let t0 = _mm512_castpd_ps(_mm512_mask_i32gather_pd::<4>(z, klo, ilo, top));
                        let t1 = _mm512_castpd_ps(_mm512_mask_i32gather_pd::<4>(z, khi, ihi, top));
                        let b0 = _mm512_castpd_ps(_mm512_mask_i32gather_pd::<4>(z, klo, ilo, bot));
                        let b1 = _mm512_castpd_ps(_mm512_mask_i32gather_pd::<4>(z, khi, ihi, bot));
                        (
                            _mm512_permutex2var_ps(t0, evens, t1),
                            _mm512_permutex2var_ps(t0, odds, t1),
                            _mm512_permutex2var_ps(b0, evens, b1),
                            _mm512_permutex2var_ps(b0, odds, b1),
                        )
                    };
                    let v = lerp([a, b, cc, d], fx, fy);
                    let m = ok & _mm512_cmp_ps_mask::<_CMP_LT_OQ>(_mm512_abs_ps(v), inf);
                    let s = sum.as_mut_ptr().add(i);
                    if REC {
                        _mm512_storeu_ps(s, _mm512_mask_blend_ps(m, nan, v));
                        i += 16;
                        continue;
                    }
                    accumulate(s, cnt.as_mut_ptr().add(i), m, v, sign);
                } else if REC {
                    _mm512_storeu_ps(sum.as_mut_ptr().add(i), nan);
                }
                i += 16;
            }
            len
        }
    }
}

/// A group of 16 points projected into a frame, as both AVX-512 kernels read it.
#[cfg(target_arch = "x86_64")]
struct Group {
    /// The lanes inside the frame.
    ok: u16,
    /// The pixel (rounded down) of each lane, and the fractions past it.
    x0: std::arch::x86_64::__m512,
    y0: std::arch::x86_64::__m512,
    fx: std::arch::x86_64::__m512,
    fy: std::arch::x86_64::__m512,
    /// Each lane's offset from the group's anchor: column in the low 16 bits, row in the high.
    rel: std::arch::x86_64::__m512i,
    /// The lanes on the anchor's next row.
    low: u16,
    /// Whether every lane lies within 30 columns right of the anchor, on its row or the next:
    /// then the group can be read from whole rows.
    fits: bool,
    /// The anchor's pixel index, and the rows a whole-row read takes (2, or 3 with `low`).
    at: usize,
    rows: usize,
}

/// The four neighbours (a, b on a lane's row, c, d on the next) of a group read from whole
/// rows: `r0`, `r1` the (left, right) picks of the anchor's row and the next, and for groups
/// with lanes on the anchor's next row (`low`), `r2` of the row after, from which those lanes
/// take their pixels one row further down.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
#[inline]
fn from_rows(
    low: u16,
    r0: (std::arch::x86_64::__m512, std::arch::x86_64::__m512),
    r1: (std::arch::x86_64::__m512, std::arch::x86_64::__m512),
    r2: Option<(std::arch::x86_64::__m512, std::arch::x86_64::__m512)>,
) -> (std::arch::x86_64::__m512, std::arch::x86_64::__m512, std::arch::x86_64::__m512, std::arch::x86_64::__m512) {
    use std::arch::x86_64::_mm512_mask_blend_ps as blend;
    match r2 {
        None => (r0.0, r0.1, r1.0, r1.1),
        Some(r2) => (blend(low, r0.0, r1.0), blend(low, r0.1, r1.1), blend(low, r1.0, r2.0), blend(low, r1.1, r2.1)),
    }
}

/// The bilinear sample of neighbours `[a, b, c, d]` at fractions `fx`, `fy`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
#[inline]
fn lerp(
    [a, b, c, d]: [std::arch::x86_64::__m512; 4],
    fx: std::arch::x86_64::__m512,
    fy: std::arch::x86_64::__m512,
) -> std::arch::x86_64::__m512 {
    use std::arch::x86_64::*;
    let top = _mm512_fmadd_ps(_mm512_sub_ps(b, a), fx, a);
    let bottom = _mm512_fmadd_ps(_mm512_sub_ps(d, c), fx, c);
    _mm512_fmadd_ps(_mm512_sub_ps(bottom, top), fy, top)
}

/// Adds `v` into the 16 sums at `s` and one into the 16 counts at `k` in the lanes `m`
/// (subtracts, for `sign` < 0).
///
/// # Safety
/// Needs AVX-512F; `s` and `k` must each point at 16 values.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
#[inline]
unsafe fn accumulate(s: *mut f32, k: *mut i32, m: u16, v: std::arch::x86_64::__m512, sign: i32) {
    use std::arch::x86_64::*;
    let one = _mm512_set1_epi32(1);
    // SAFETY: see the function's doc.
    unsafe {
        let (sv, kv) = (_mm512_loadu_ps(s), _mm512_loadu_epi32(k));
        if sign >= 0 {
            _mm512_storeu_ps(s, _mm512_mask_add_ps(sv, m, sv, v));
            _mm512_storeu_epi32(k, _mm512_mask_add_epi32(kv, m, kv, one));
        } else {
            _mm512_storeu_ps(s, _mm512_mask_sub_ps(sv, m, sv, v));
            _mm512_storeu_epi32(k, _mm512_mask_sub_epi32(kv, m, kv, one));
        }
    }
}

impl FrameKernel<'_> {
    /// Projects 16 points into the frame and finds their anchor; `None` when no lane lands
    /// inside. `WITHIN` as in [`Self::run`].
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f,avx512bw")]
    #[inline]
    fn group<const WITHIN: bool>(
        &self,
        px: std::arch::x86_64::__m512,
        py: std::arch::x86_64::__m512,
        pz: std::arch::x86_64::__m512,
    ) -> Option<Group> {
        use std::arch::x86_64::*;
        // Loop invariants: hoisted out of the kernels' loops once this is inlined there.
        let r: [__m512; 9] = std::array::from_fn(|k| _mm512_set1_ps(self.r[k]));
        let (tx, ty, tz) = (_mm512_set1_ps(self.t[0]), _mm512_set1_ps(self.t[1]), _mm512_set1_ps(self.t[2]));
        let (f, c) = (_mm512_set1_ps(self.f), _mm512_set1_ps(self.c));
        let (zero, lim, near) = (_mm512_setzero_ps(), _mm512_set1_ps(self.lim), _mm512_set1_ps(1e-3));
        let qz = _mm512_fmadd_ps(r[6], px, _mm512_fmadd_ps(r[7], py, _mm512_fmadd_ps(r[8], pz, tz)));
        let qx = _mm512_fmadd_ps(r[0], px, _mm512_fmadd_ps(r[1], py, _mm512_fmadd_ps(r[2], pz, tx)));
        let qy = _mm512_fmadd_ps(r[3], px, _mm512_fmadd_ps(r[4], py, _mm512_fmadd_ps(r[5], pz, ty)));
        let iz = _mm512_div_ps(f, qz);
        let x = _mm512_fmadd_ps(qx, iz, c);
        let y = _mm512_fmadd_ps(qy, iz, c);
        // Ordered comparisons: NaN points fail every one.
        let ok = if WITHIN {
            0xffff
        } else {
            _mm512_cmp_ps_mask::<_CMP_GT_OQ>(qz, near)
                & _mm512_cmp_ps_mask::<_CMP_GE_OQ>(x, zero)
                & _mm512_cmp_ps_mask::<_CMP_GE_OQ>(y, zero)
                & _mm512_cmp_ps_mask::<_CMP_LE_OQ>(x, lim)
                & _mm512_cmp_ps_mask::<_CMP_LE_OQ>(y, lim)
        };
        if ok == 0 {
            return None;
        }
        let (x, y) = if WITHIN { (x, y) } else { (_mm512_maskz_mov_ps(ok, x), _mm512_maskz_mov_ps(ok, y)) };
        let x0 = _mm512_roundscale_ps::<{ _MM_FROUND_TO_NEG_INF | _MM_FROUND_NO_EXC }>(x);
        let y0 = _mm512_roundscale_ps::<{ _MM_FROUND_TO_NEG_INF | _MM_FROUND_NO_EXC }>(y);
        let (fx, fy) = (_mm512_sub_ps(x, x0), _mm512_sub_ps(y, y0));
        let (xi, yi) = (_mm512_cvttps_epi32(x0), _mm512_cvttps_epi32(y0));
        let key = _mm512_or_si512(_mm512_slli_epi32::<16>(yi), xi);
        // The group's anchor: the smaller column and row of its first and last lanes (a group
        // runs along a line). Every lane then checked to lie within 30 columns right of it and
        // on its row or the next, on the two 16-bit halves of one subtraction (a lane left of
        // or above it wraps to a large value and fails).
        let first = _mm_cvtsi128_si32(_mm512_castsi512_si128(key)) as u32;
        let last = _mm_extract_epi32::<3>(_mm512_extracti32x4_epi32::<3>(key)) as u32;
        let (x_at, y_at) = ((first & 0xffff).min(last & 0xffff), (first >> 16).min(last >> 16));
        let rel = _mm512_sub_epi16(key, _mm512_set1_epi32(((y_at << 16) | x_at) as i32));
        let fits = (WITHIN || ok == 0xffff) && _mm512_cmpgt_epu16_mask(rel, _mm512_set1_epi32((1 << 16) | 30)) == 0;
        let low = _mm512_test_epi32_mask(rel, _mm512_set1_epi32(0xffff_0000_u32 as i32));
        let rows = if low == 0 { 2 } else { 3 };
        Some(Group { ok, x0, y0, fx, fy, rel, low, fits, at: y_at as usize * self.n + x_at as usize, rows })
    }
}

impl FrameKernel<'_> {
    /// [`Self::sample_avx512`] for listed points in a frame of 16-bit steps: the bilinear
    /// sample in steps, then scaled. The pixels stream in half the bytes; a row's 32 pixels
    /// are one load, and a lane's two neighbours on a row come out of one 16-bit permute (or
    /// one 32-bit gather) as the two halves of a 32-bit lane. Steps are never NaN: every lane
    /// inside the frame is a sample.
    ///
    /// # Safety
    /// Needs AVX-512F and AVX-512BW, and `steps` non-empty (the frame's n * n pixels).
    /// Gathers 32 bits at step `y0 * n + x0` (and one row below) only for lanes whose (x, y)
    /// passed the `[0, lim]` test, so `x0 + 1 < n` and `y0 + 1 < n`: both steps are inside. A
    /// group read from whole rows reads 32 steps from its first on each of its two or three
    /// rows, checked to end inside.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f,avx512bw")]
    unsafe fn sample_avx512_steps<const WITHIN: bool>(
        &self,
        p: Points,
        sum: &mut [f32],
        cnt: &mut [i32],
        sign: i32,
        ahead: &mut Ahead,
    ) -> usize {
        let Points { xs, ys, zs, .. } = p;
        // SAFETY: see the function's doc.
        unsafe {
            use std::arch::x86_64::*;
            let len = zs.len() / 16 * 16;
            let nf = _mm512_set1_ps(self.n as f32);
            let (scale, offset) = (_mm512_set1_ps(self.scale), _mm512_set1_ps(self.offset));
            let one = _mm512_set1_epi32(1);
            let low16 = _mm512_set1_epi32(0xffff);
            let top = self.steps.as_ptr() as *const i32;
            let bot = self.steps.as_ptr().add(self.n) as *const i32;
            // A lane's two 16-bit neighbours (left in the low half) as two f32 lanes.
            let halves = |v: __m512i| {
                (_mm512_cvtepi32_ps(_mm512_and_si512(v, low16)), _mm512_cvtepi32_ps(_mm512_srli_epi32::<16>(v)))
            };
            let mut i = 0;
            while i < len {
                let _ = (ahead.step(), ahead.step());
                let (px, py) = (_mm512_loadu_ps(xs.as_ptr().add(i)), _mm512_loadu_ps(ys.as_ptr().add(i)));
                let pz = _mm512_loadu_ps(zs.as_ptr().add(i));
                if let Some(Group { ok, x0, y0, fx, fy, rel, low, fits, at, rows }) = self.group::<WITHIN>(px, py, pz) {
                    let (a, b, cc, d) = if fits && at + (rows - 1) * self.n + 32 <= self.steps.len() {
                        #[cfg(test)]
                        taken(rows - 1);
                        let p = self.steps.as_ptr().add(at);
                        // 16-bit lane 2k picks step dx of lane k, lane 2k + 1 step dx + 1.
                        let dx = _mm512_and_si512(rel, low16);
                        let pair = _mm512_or_si512(_mm512_slli_epi32::<16>(_mm512_add_epi32(dx, one)), dx);
                        let pick = |k: usize| {
                            halves(_mm512_permutexvar_epi16(pair, _mm512_loadu_si512(p.add(k * self.n).cast())))
                        };
                        from_rows(low, pick(0), pick(1), (low != 0).then(|| pick(2)))
                    } else {
                        #[cfg(test)]
                        taken(0);
                        let idx = _mm512_cvttps_epi32(_mm512_fmadd_ps(y0, nf, x0));
                        let z = _mm512_setzero_si512();
                        let t = halves(_mm512_mask_i32gather_epi32::<2>(z, ok, idx, top));
                        let u = halves(_mm512_mask_i32gather_epi32::<2>(z, ok, idx, bot));
                        (t.0, t.1, u.0, u.1)
                    };
                    let v = _mm512_fmadd_ps(lerp([a, b, cc, d], fx, fy), scale, offset);
                    accumulate(sum.as_mut_ptr().add(i), cnt.as_mut_ptr().add(i), ok, v, sign);
                }
                i += 16;
            }
            len
        }
    }
}

#[cfg(test)]
thread_local! {
    /// Groups of 16 the AVX-512 kernel sampled on this thread: by gathers, from one pair of
    /// rows, from three rows.
    static PATHS: std::cell::Cell<[usize; 3]> = const { std::cell::Cell::new([0; 3]) };
}

#[cfg(test)]
fn taken(path: usize) {
    PATHS.with(|p| {
        let mut v = p.get();
        v[path] += 1;
        p.set(v);
    });
}

/// What is left to prefetch of a box of frame pixels ([`FrameKernel::ahead`]), row by row,
/// one 64-byte line (16 pixels, or 32 of 16 bits) per [`Ahead::step`].
pub(super) struct Ahead<'a> {
    /// The frame's pixels: f32 values, or 16-bit steps when this is not empty.
    data: &'a [f32],
    steps: &'a [u16],
    n: usize,
    x0: usize,
    x1: usize,
    x: usize,
    y: usize,
    y1: usize,
}

impl Ahead<'_> {
    /// Nothing to prefetch.
    pub(super) fn none() -> Ahead<'static> {
        Ahead { data: &[], steps: &[], n: 0, x0: 0, x1: 0, x: 0, y: 1, y1: 0 }
    }

    /// Prefetches the next line, if any; returns the pixel offset asked for.
    #[inline(always)]
    pub(super) fn step(&mut self) -> Option<usize> {
        if self.y > self.y1 {
            return None;
        }
        let at = self.y * self.n + self.x;
        #[cfg(target_arch = "x86_64")]
        {
            use std::arch::x86_64::{_MM_HINT_T0, _mm_prefetch};
            let line = if self.steps.is_empty() {
                self.data.as_ptr().wrapping_add(at).cast()
            } else {
                self.steps.as_ptr().wrapping_add(at).cast()
            };
            // SAFETY: a prefetch does not fault and reads nothing into the program; the
            // offset is inside the pixels (x and y are at most n - 1), and wrapping_add makes
            // no claim about it.
            unsafe { _mm_prefetch::<_MM_HINT_T0>(line) };
        }
        // Every 16th pixel of the row (32nd for 16-bit ones: a 64-byte line), and its last.
        let per_line = if self.steps.is_empty() { 16 } else { 32 };
        if self.x == self.x1 {
            (self.x, self.y) = (self.x0, self.y + 1);
        } else {
            self.x = (self.x + per_line).min(self.x1);
        }
        Some(at)
    }

    /// Prefetches every line left.
    pub(super) fn rest(&mut self) {
        while self.step().is_some() {}
    }
}

/// Points per pass of the AVX2 kernel's two passes (a multiple of 8).
const CHUNK: usize = 64;

/// Width of the raster blocks of [`FrameKernel::record_grid`]: a multiple of every kernel's
/// lane count, so that the lanes of one step share a raster row.
pub(super) const GRID: usize = super::TILE;
const _: () = assert!(GRID.is_multiple_of(16));

/// The points of one kernel call: listed (`xs`, `ys`, `zs` of one length) or, for ROW calls, a
/// raster block `[x0, dx, y0, dy]` [`GRID`] nodes wide with heights `zs`.
#[derive(Clone, Copy)]
struct Points<'a> {
    xs: &'a [f32],
    ys: &'a [f32],
    grid: [f32; 4],
    zs: &'a [f32],
}

/// Position of node `i` of a raster block `[x0, dx, y0, dy]`.
#[inline(always)]
fn grid_node(grid: [f32; 4], i: usize) -> (f32, f32) {
    (grid[0] + grid[1] * (i % GRID) as f32, grid[2] + grid[3] * (i / GRID) as f32)
}

/// The kernels, widest first.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) enum Simd {
    #[cfg_attr(not(target_arch = "x86_64"), allow(dead_code))]
    Avx512,
    #[cfg_attr(not(target_arch = "x86_64"), allow(dead_code))]
    Avx2,
    None,
}

impl Simd {
    /// Every kernel this CPU runs, widest first (the scalar one last).
    fn available() -> Vec<Simd> {
        #[cfg(target_arch = "x86_64")]
        {
            use std::arch::is_x86_feature_detected as has;
            let avx2 = has!("avx2") && has!("fma");
            let avx512 = avx2 && has!("avx512f") && has!("avx512bw");
            [(avx512, Simd::Avx512), (avx2, Simd::Avx2), (true, Simd::None)]
                .into_iter()
                .filter_map(|(ok, s)| ok.then_some(s))
                .collect()
        }
        #[cfg(not(target_arch = "x86_64"))]
        vec![Simd::None]
    }
}

/// The widest kernel this CPU runs. `AOS_SIMD=avx2|none` caps it (to compare the paths).
#[inline]
pub(super) fn simd() -> Simd {
    static ON: std::sync::OnceLock<Simd> = std::sync::OnceLock::new();
    *ON.get_or_init(|| {
        let cap = match std::env::var("AOS_SIMD").as_deref() {
            Ok("none") => Simd::None,
            Ok("avx2") => Simd::Avx2,
            _ => Simd::Avx512,
        };
        // `available` is widest first: the first at or below the cap.
        let rank = |s: Simd| s as u8;
        Simd::available().into_iter().find(|s| rank(*s) >= rank(cap)).unwrap_or(Simd::None)
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::pose::{CameraPose, Pinhole};
    use nalgebra::Vector3;

    /// An `n` x `n` frame whose neighbours differ by several units along a row and by one down
    /// a column (a wrong neighbour shows), NaN at every pixel `k` with `k % every == at`.
    fn ridged_frame(n: u32, every: u32, at: u32) -> Frame {
        let data = (0..n * n)
            .map(|k| if k % every == at { f32::NAN } else { ((k % n) as f32 * 0.37).sin() * 10.0 + (k / n) as f32 })
            .collect();
        Frame { size: n, data }
    }

    #[test]
    fn simd_and_scalar_paths_agree() {
        let n = 64u32;
        let frame = ridged_frame(n, 97, 5);
        let pin = Pinhole { size: n, f_factor: 1.0 };
        let pose = CameraPose::nadir(Vector3::new(0.3, -0.2, 20.0), 0.2, 0.02, -0.01);
        let pr = Projector::new(&pose, &pin);
        let k = FrameKernel::new(&pr, &frame);
        // Points on a jittered grid wider than the frame's footprint, some NaN, some above it.
        let m = 67 * 61;
        let xs: Vec<f32> = (0..m).map(|i| ((i % 67) as f32 - 33.0) * 0.4 + (i as f32 * 0.7).sin() * 0.1).collect();
        let ys: Vec<f32> = (0..m).map(|i| ((i / 67) as f32 - 30.0) * 0.4).collect();
        let zs: Vec<f32> = (0..m)
            .map(|i| {
                if i % 211 == 3 {
                    f32::NAN
                } else if i % 401 == 0 {
                    25.0
                } else {
                    0.5
                }
            })
            .collect();
        let (mut s2, mut c2) = (vec![1.0f32; m], vec![2i32; m]);
        for i in 0..m {
            if let Some(v) = k.project(xs[i], ys[i], zs[i]).and_then(|(x, y)| k.bilinear(x, y)) {
                s2[i] += v;
                c2[i] += 1;
            }
        }
        let seen = c2.iter().filter(|c| **c == 3).count();
        assert!(seen > m / 4 && seen < m - 100, "{seen} of {m}: the test must have points inside and outside");
        // Every kernel this CPU runs, not only the one `sample` picks.
        for level in Simd::available() {
            let (mut s1, mut c1) = (vec![1.0f32; m], vec![2i32; m]);
            let pts = Points { xs: &xs, ys: &ys, grid: [0.0; 4], zs: &zs };
            k.run::<false, false, false>(level, pts, &mut s1, &mut c1, 1, &mut Ahead::none());
            assert_eq!(c1, c2, "{level:?}");
            for i in 0..m {
                assert!((s1[i] - s2[i]).abs() <= 1e-4 * s2[i].abs().max(1.0), "{level:?} {i}: {} vs {}", s1[i], s2[i]);
            }
            // Removing restores the start.
            k.run::<false, false, false>(level, pts, &mut s1, &mut c1, -1, &mut Ahead::none());
            assert!(c1.iter().all(|c| *c == 2), "{level:?}");
            assert!(s1.iter().all(|s| (s - 1.0).abs() < 1e-3), "{level:?}");
        }
    }

    /// The AVX-512 kernel reads the rows of a group aimed along the frame's rows whole; its
    /// samples must be the gathers' (the scalar path's), on one row pair and across a row
    /// boundary, and the groups at the frame's last rows (where whole rows would read past
    /// the data) and the slanted ones must still be gathered.
    #[test]
    fn groups_read_from_whole_rows_sample_what_the_gathers_do() {
        if !Simd::available().contains(&Simd::Avx512) {
            eprintln!("SKIPPED groups_read_from_whole_rows_sample_what_the_gathers_do: this CPU has no AVX-512");
            return;
        }
        let n = 128u32;
        let frame = ridged_frame(n, 89, 7);
        let pin = Pinhole { size: n, f_factor: 1.0 };
        // Nearly aligned with the points' rows: a group of 16 drops 0.3 px over its run.
        let pose = CameraPose::nadir(Vector3::new(0.3, -0.2, 20.0), 0.02, 0.0, 0.0);
        let k = FrameKernel::new(&Projector::new(&pose, &pin), &frame);
        let (xs, ys, zs) = along_the_rows();
        let m = xs.len();
        let (mut want, mut wc) = (vec![0f32; m], vec![0i32; m]);
        for i in 0..m {
            if let Some(v) = k.project(xs[i], ys[i], zs[i]).and_then(|(x, y)| k.bilinear(x, y)) {
                (want[i], wc[i]) = (v, 1);
            }
        }
        PATHS.with(|p| p.set([0; 3]));
        let (mut got, mut gc) = (vec![0f32; m], vec![0i32; m]);
        let pts = Points { xs: &xs, ys: &ys, grid: [0.0; 4], zs: &zs };
        k.run::<false, false, false>(Simd::Avx512, pts, &mut got, &mut gc, 1, &mut Ahead::none());
        let [gathered, one, two] = PATHS.with(|p| p.get());
        assert!(
            one > 50 && two > 50 && gathered > 20,
            "paths taken: {gathered} gathered, {one} on two rows, {two} on three"
        );
        assert_eq!(gc, wc);
        for i in 0..m {
            assert!((got[i] - want[i]).abs() <= 1e-4 * want[i].abs().max(1.0), "{i}: {} vs {}", got[i], want[i]);
        }
        // The grid reaches the frame's last rows at its right end, where whole rows would read
        // past the data (those groups are gathered): the checks above covered them.
        let edge = (0..m)
            .filter(|i| {
                k.project(xs[*i], ys[*i], zs[*i]).is_some_and(|(x, y)| y > n as f32 - 3.0 && x > n as f32 - 32.0)
            })
            .count();
        assert!(edge > 16, "{edge} points in the frame's last rows at its right");
    }

    /// Points for a 128 x 128 frame seen from 20 m up nearly along its rows: 0.14 m is
    /// 0.9 px, so 16 points span 14 columns. 160 points a row, 130 rows, past the frame's edges
    /// (9.85 m from its centre); two rows in 7 head off at a slant, and every 5th is stretched
    /// so that a group spans about the 31 columns two loads hold. Some are NaN.
    fn along_the_rows() -> (Vec<f32>, Vec<f32>, Vec<f32>) {
        let (cols, rows) = (160, 130);
        let m = cols * rows;
        let (mut xs, mut ys) = (vec![0f32; m], vec![0f32; m]);
        for i in 0..m {
            let (c, r) = ((i % cols) as f32 - 80.0, (i / cols) as f32 - 65.0);
            // Steep (a group spans 7 rows) and shallow (2 or 3 rows).
            let slant = match (i / cols) % 7 {
                3 => 0.5,
                5 => 0.15,
                _ => 0.0,
            };
            xs[i] = c * if (i / cols) % 5 == 1 { 0.14 * 2.25 } else { 0.14 };
            ys[i] = r * 0.17 + c * 0.14 * slant;
        }
        let zs: Vec<f32> = (0..m).map(|i| if i % 173 == 9 { f32::NAN } else { 0.3 }).collect();
        (xs, ys, zs)
    }

    /// A frame's kernel over 16-bit steps of it (as [`super::super::PackedFrame`] makes them).
    fn packed<'a>(pr: &Projector, frame: &Frame, steps: &'a mut Vec<u16>) -> FrameKernel<'a> {
        let (lo, hi) = frame.data.iter().fold((f32::INFINITY, f32::NEG_INFINITY), |(l, h), v| (l.min(*v), h.max(*v)));
        let (q, scale, offset) = super::super::quantise(&frame.data, lo, hi);
        *steps = q;
        FrameKernel::of(pr, Pixels { size: frame.size, values: &[], steps, scale, offset })
    }

    /// 16-bit pixels: every kernel this CPU runs gives the scalar path's samples of them, and
    /// those are the f32 frame's within half a step; on AVX-512, on whole rows and by gathers.
    #[test]
    fn steps_sample_what_the_values_do_within_half_a_step() {
        let n = 128u32;
        // No NaN: a frame with one is not packed.
        let frame = ridged_frame(n, n * n + 1, n * n);
        let pin = Pinhole { size: n, f_factor: 1.0 };
        let pose = CameraPose::nadir(Vector3::new(0.3, -0.2, 20.0), 0.02, 0.0, 0.0);
        let pr = Projector::new(&pose, &pin);
        let (values, mut steps) = (FrameKernel::new(&pr, &frame), vec![]);
        let k = packed(&pr, &frame, &mut steps);
        assert!(k.packed() && k.valid() && k.scale > 0.0);
        let (xs, ys, zs) = along_the_rows();
        let m = xs.len();
        let (mut want, mut wc) = (vec![0f32; m], vec![0i32; m]);
        for i in 0..m {
            let at = k.project(xs[i], ys[i], zs[i]);
            if let Some(v) = at.and_then(|(x, y)| k.bilinear(x, y)) {
                (want[i], wc[i]) = (v, 1);
                let f = at.and_then(|(x, y)| values.bilinear(x, y)).expect("the same pixel in f32");
                assert!((v - f).abs() <= k.scale * 0.5 + 1e-5 * f.abs(), "{i}: {v} vs {f}, step {}", k.scale);
            }
        }
        assert!(wc.iter().sum::<i32>() > m as i32 / 4);
        for level in Simd::available() {
            PATHS.with(|p| p.set([0; 3]));
            let (mut got, mut gc) = (vec![0f32; m], vec![0i32; m]);
            let pts = Points { xs: &xs, ys: &ys, grid: [0.0; 4], zs: &zs };
            k.run::<false, false, false>(level, pts, &mut got, &mut gc, 1, &mut Ahead::none());
            assert_eq!(gc, wc, "{level:?}");
            for i in 0..m {
                assert!(
                    (got[i] - want[i]).abs() <= 1e-4 * want[i].abs().max(1.0),
                    "{level:?} {i}: {} vs {}",
                    got[i],
                    want[i]
                );
            }
            if level == Simd::Avx512 {
                let [gathered, one, two] = PATHS.with(|p| p.get());
                assert!(
                    one > 50 && two > 50 && gathered > 20,
                    "{gathered} gathered, {one} on two rows, {two} on three"
                );
            }
            // Taking the frame out again restores the start.
            k.run::<false, false, false>(level, pts, &mut got, &mut gc, -1, &mut Ahead::none());
            assert!(gc.iter().all(|c| *c == 0) && got.iter().all(|s| s.abs() < 1e-3), "{level:?}");
        }
        // The prefetches walk the steps a 64-byte line (32 of them) at a time.
        let mut ahead = k.ahead([0.0, 0.0, 126.5, 0.5]);
        let asked: Vec<usize> = std::iter::from_fn(|| ahead.step()).collect();
        assert_eq!(&asked[..5], &[0, 32, 64, 96, 127]);
    }

    #[test]
    fn the_lines_asked_for_cover_the_box_and_stay_in_the_frame() {
        let n = 100u32;
        let frame = Frame { size: n, data: vec![0.0; (n * n) as usize] };
        let pose = CameraPose::nadir(Vector3::new(0.0, 0.0, 20.0), 0.0, 0.0, 0.0);
        let k = FrameKernel::new(&Projector::new(&pose, &Pinhole { size: n, f_factor: 1.0 }), &frame);
        for bbox in [[3.2, 7.9, 61.5, 20.1], [0.0, 0.0, 98.999, 98.999], [50.0, 50.0, 50.5, 50.5]] {
            let mut ahead = k.ahead(bbox);
            let asked: Vec<usize> = std::iter::from_fn(|| ahead.step()).collect();
            assert!(ahead.step().is_none(), "done stays done");
            // Every pixel a bilinear sample of the box reads, within a 64-byte line asked for.
            for y in bbox[1] as usize..=(bbox[3] as usize + 1).min(99) {
                for x in bbox[0] as usize..=(bbox[2] as usize + 1).min(99) {
                    let p = y * 100 + x;
                    assert!(asked.iter().any(|a| *a <= p && p < a + 16), "{bbox:?}: pixel ({x}, {y})");
                }
            }
            assert!(asked.iter().all(|a| *a < 100 * 100), "{bbox:?}");
            let rows = (bbox[3] as usize + 1).min(99) - bbox[1] as usize + 1;
            let per_row = ((bbox[2] as usize + 1).min(99) - bbox[0] as usize) / 16 + 2;
            assert!(asked.len() <= rows * per_row, "{bbox:?}: {} asks", asked.len());
        }
    }

    #[test]
    fn a_box_seen_whole_samples_as_without_the_tests() {
        let n = 64u32;
        let frame = Frame { size: n, data: (0..n * n).map(|k| (k as f32 * 0.029).sin() * 3.0 + 7.0).collect() };
        let pin = Pinhole { size: n, f_factor: 1.0 };
        let pose = CameraPose::nadir(Vector3::new(0.4, 0.1, 20.0), 0.3, 0.01, 0.02);
        let k = FrameKernel::new(&Projector::new(&pose, &pin), &frame);
        let m = 32 * 32;
        let xs: Vec<f32> = (0..m).map(|i| (i % 32) as f32 * 0.3 - 4.0).collect();
        let ys: Vec<f32> = (0..m).map(|i| (i / 32) as f32 * 0.3 - 5.0).collect();
        let zs: Vec<f32> = (0..m).map(|i| (i as f32 * 0.05).cos()).collect();
        let (lo, hi) = super::super::bounding_box((0..m).map(|i| [xs[i], ys[i], zs[i]]));
        let (_, inside) = k.sees_within(lo, hi).expect("in view");
        assert!(inside, "the box lies inside the frame");
        // A box reaching past the frame's edge is not.
        assert!(!k.sees_within([-30.0, -5.0, 0.0], [1.0, 1.0, 1.0]).expect("in view").1);
        for level in Simd::available() {
            let pts = Points { xs: &xs, ys: &ys, grid: [0.0; 4], zs: &zs };
            let (mut s1, mut c1) = (vec![0.0f32; m], vec![0i32; m]);
            let (mut s2, mut c2) = (vec![0.0f32; m], vec![0i32; m]);
            k.run::<false, false, false>(level, pts, &mut s1, &mut c1, 1, &mut Ahead::none());
            k.run::<false, true, false>(level, pts, &mut s2, &mut c2, 1, &mut Ahead::none());
            assert!(c1.iter().all(|c| *c == 1), "{level:?}: every point is seen");
            assert_eq!(c1, c2, "{level:?}");
            assert_eq!(s1, s2, "{level:?}");
        }
    }

    #[test]
    fn a_raster_block_samples_as_its_listed_points() {
        let n = 64u32;
        let frame = Frame { size: n, data: (0..n * n).map(|k| (k as f32 * 0.013).cos() * 5.0).collect() };
        let pin = Pinhole { size: n, f_factor: 1.0 };
        let pose = CameraPose::nadir(Vector3::new(0.0, 0.0, 20.0), 0.4, 0.0, 0.0);
        let k = FrameKernel::new(&Projector::new(&pose, &pin), &frame);
        let m = GRID * 7;
        let check = |grid: [f32; 4], zs: &[f32], within: bool, signs: &[i32]| {
            let (xs, ys): (Vec<f32>, Vec<f32>) = (0..m).map(|i| grid_node(grid, i)).unzip();
            for level in Simd::available() {
                let (mut s1, mut c1) = (vec![0.0f32; m], vec![0i32; m]);
                let (mut s2, mut c2) = (vec![0.0f32; m], vec![0i32; m]);
                for &sign in signs {
                    let listed = Points { xs: &xs, ys: &ys, grid: [0.0; 4], zs };
                    k.run::<false, false, false>(level, listed, &mut s1, &mut c1, sign, &mut Ahead::none());
                    let block = Points { xs: zs, ys: zs, grid, zs };
                    if within {
                        k.run::<true, true, false>(level, block, &mut s2, &mut c2, sign, &mut Ahead::none());
                    } else {
                        k.run::<true, false, false>(level, block, &mut s2, &mut c2, sign, &mut Ahead::none());
                    }
                }
                assert_eq!(c1, c2, "{level:?}");
                assert!(s1.iter().zip(&s2).all(|(a, b)| (a - b).abs() <= 1e-4 * a.abs().max(1.0)), "{level:?}");
                if signs.len() == 1 {
                    let seen = c1.iter().filter(|c| **c == 1).count();
                    let all = zs.iter().filter(|z| z.is_finite()).count();
                    assert!(if within { seen == all } else { seen > 20 && seen < m - 20 }, "{level:?} {seen}");
                }
            }
        };
        // Crossing the frame's edges, with NaN heights: every node tested.
        let zs: Vec<f32> = (0..m).map(|i| if i % 50 == 7 { f32::NAN } else { (i as f32 * 0.1).sin() }).collect();
        check([-15.0, 0.9, 2.5, -0.7], &zs, false, &[1]);
        // Wholly inside (as `sees_within` says): the tests left out give the same sums, and
        // removing restores zero.
        let zs: Vec<f32> = (0..m).map(|i| (i as f32 * 0.1).sin()).collect();
        let (grid, e) = ([-3.0, 0.2, -1.0, 0.3], m / GRID - 1);
        let (lo, hi) =
            ([grid[0], grid[2], -1.0], [grid[0] + grid[1] * (GRID - 1) as f32, grid[2] + grid[3] * e as f32, 1.0]);
        assert!(k.sees_within(lo, hi).expect("in view").1, "the block lies inside the frame");
        check(grid, &zs, true, &[1]);
        check(grid, &zs, true, &[1, -1]);
    }

    #[test]
    fn a_record_holds_each_nodes_sample_or_nan() {
        let n = 64u32;
        let frame = Frame { size: n, data: (0..n * n).map(|k| (k as f32 * 0.017).sin() * 4.0 + 1.0).collect() };
        let pin = Pinhole { size: n, f_factor: 1.0 };
        let pose = CameraPose::nadir(Vector3::new(0.2, -0.1, 20.0), 0.7, 0.01, 0.0);
        let k = FrameKernel::new(&Projector::new(&pose, &pin), &frame);
        let m = GRID * 5;
        let nan_every = |i: usize| if i % 37 == 5 { f32::NAN } else { (i as f32 * 0.07).cos() };
        // Crossing the frame's edges with NaN heights, and wholly inside.
        for (grid, zs, within) in [
            ([-15.0, 0.9, 2.5, -0.7], (0..m).map(nan_every).collect::<Vec<_>>(), false),
            ([-3.0, 0.2, -1.0, 0.3], (0..m).map(|i| (i as f32 * 0.07).cos()).collect(), true),
        ] {
            for level in Simd::available() {
                let (mut s, mut c) = (vec![0.0f32; m], vec![0i32; m]);
                let block = Points { xs: &zs, ys: &zs, grid, zs: &zs };
                k.run::<true, false, false>(level, block, &mut s, &mut c, 1, &mut Ahead::none());
                let mut rec = vec![7.0f32; m];
                if within {
                    k.run::<true, true, true>(level, block, &mut rec, &mut [], 1, &mut Ahead::none());
                } else {
                    k.run::<true, false, true>(level, block, &mut rec, &mut [], 1, &mut Ahead::none());
                }
                let seen = c.iter().filter(|c| **c == 1).count();
                assert!(within == (seen == m) && seen > 20, "{level:?}: {seen} of {m} seen");
                for i in 0..m {
                    let want = if c[i] == 1 { s[i] } else { f32::NAN };
                    assert!(
                        rec[i].to_bits() == want.to_bits() || (rec[i].is_nan() && want.is_nan()),
                        "{level:?} node {i}: {} against {want}",
                        rec[i]
                    );
                }
            }
        }
        // A frame without data records nothing, everywhere.
        let empty = Frame { size: n, data: vec![] };
        let k = FrameKernel::new(&Projector::new(&pose, &pin), &empty);
        let mut rec = vec![7.0f32; GRID];
        let zs = vec![0.0f32; GRID];
        k.record_grid(([0.0, 0.1, 0.0, 0.1], &zs), &mut rec, false, &mut Ahead::none());
        assert!(rec.iter().all(|v| v.is_nan()));
    }
}
