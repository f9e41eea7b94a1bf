//! Airborne optical sectioning: integral images over a focal surface (DEM or plane).
//!
//! For every pixel of a virtual camera the focal surface is intersected; that point is projected
//! into every frame, sampled bilinearly, and averaged over the frames it lands in (count 0 =
//! invalid). Two CPU paths, both multi-threaded and allocation-free per frame:
//! - [`integrate`]: the authors' direct method for one window (N frames of work), tile by tile
//!   so that a tile's points and sums stay in the L1 cache while all N frames pass over it.
//! - [`SlidingWindow`]: an accumulator on the focal surface itself, so adding a frame costs one
//!   frame's work and dropping the oldest a subtraction of the samples it added; the view
//!   through any virtual camera is a resampling of the surface (the paper's "continuous
//!   integral updating" future work).
//!
//! A pipeline that integrates window after window re-aims one view and integrates through it
//! in one pass over the tiles ([`reaim_and_integrate`]), or in two ([`VirtualView::rebuild`],
//! then [`integrate_into`]), writing over its last integral: no allocation per window.
//!
//! Both run the same inner loop (`kernel`), in AVX-512 or AVX2 where the CPU has them; the
//! view through a sliding window reads the raster in AVX2 too (`raster`). The direct method
//! reads f32 frames or frames packed to 16-bit steps ([`PackedFrame`]), which are half the
//! bytes and read about a fifth faster where a frame takes part in several integrals.

use crate::dem::Dem;
use crate::pose::{CameraPose, Pinhole};
use crate::preprocess::Frame;
use nalgebra::{Matrix3, Vector3};
use rayon::prelude::*;
use std::collections::VecDeque;
use std::sync::Arc;

mod block;
mod kernel;
mod raster;
pub use kernel::Pixels;
use kernel::{Ahead, FrameKernel};

/// The surface the integral is focused on.
#[derive(Debug, Clone)]
pub enum FocalSurface {
    /// A horizontal plane at this height (mission frame, metres up).
    Plane(f64),
    Dem(Arc<Dem>),
}

impl FocalSurface {
    #[inline]
    pub fn intersect(&self, origin: &Vector3<f64>, dir: &Vector3<f64>) -> Option<Vector3<f64>> {
        match self {
            FocalSurface::Plane(z) => {
                if dir.z.abs() < 1e-9 {
                    return None;
                }
                let t = (z - origin.z) / dir.z;
                (t > 0.0).then(|| origin + dir * t)
            }
            FocalSurface::Dem(d) => {
                let guess = d.height(origin.x, origin.y).unwrap_or(origin.z - 35.0);
                d.intersect(origin, dir, guess)
            }
        }
    }

    #[inline]
    pub fn height(&self, x: f64, y: f64) -> Option<f64> {
        match self {
            FocalSurface::Plane(z) => Some(*z),
            FocalSurface::Dem(d) => d.height(x, y),
        }
    }

    /// The lowest and highest height of the surface; `None` for a DEM without any.
    pub fn height_range(&self) -> Option<(f64, f64)> {
        match self {
            FocalSurface::Plane(z) => Some((*z, *z)),
            FocalSurface::Dem(d) => d.height_range(),
        }
    }

    pub fn describe(&self) -> String {
        match self {
            FocalSurface::Plane(z) => format!("plane at height {} m", z + 0.0),
            FocalSurface::Dem(d) => format!("DEM {}x{} at {} m", d.cols, d.rows, d.res),
        }
    }
}

/// World-to-camera transform and intrinsics in f32 for the inner loops.
#[derive(Debug, Clone, Copy)]
struct Projector {
    r: Matrix3<f32>,
    t: Vector3<f32>,
    f: f32,
    c: f32,
}

impl Projector {
    fn new(pose: &CameraPose, pin: &Pinhole) -> Projector {
        let inv = pose.0.inverse();
        Projector {
            r: inv.rotation.to_rotation_matrix().into_inner().cast(),
            t: inv.translation.vector.cast(),
            f: pin.focal() as f32,
            c: pin.size as f32 / 2.0,
        }
    }
}

/// Side of the square tiles a view's points are stored and integrated in: 32 x 32 points with
/// their sums and counts take 20 KB, inside any L1 data cache, while all N frames pass over them.
const TILE: usize = 32;
const TILE_PX: usize = TILE * TILE;

/// A virtual camera and the focal-surface point under each of its pixels (NaN = none).
#[derive(Debug, Clone)]
pub struct VirtualView {
    pub pose: CameraPose,
    pub pin: Pinhole,
    /// Points tile by tile (row-major inside a tile, tiles row-major, the last ones padded with
    /// NaN), as x, y, z slices: what the kernel loads 8 or 16 at a time.
    x: Vec<f32>,
    y: Vec<f32>,
    z: Vec<f32>,
    /// Per tile, the box holding its finite points (`lo > hi` when it has none).
    boxes: Vec<([f32; 3], [f32; 3])>,
    /// Per tile, whether every one of its points is finite.
    finite: Vec<bool>,
    tiles: usize,
    /// Over a DEM, the exact intersections every [`STEP`] pixels that the points are
    /// interpolated from; kept so that re-aiming allocates nothing.
    lattice: Vec<[f32; 3]>,
}

/// Over a DEM: exact ray-DEM intersections every STEP pixels, bilinear in between. The DEM is
/// smooth at that scale (STEP pixels are ~50 cm at 35 m; against every 4th pixel the
/// open-field correlations move by 3e-5), and it saves 63 of every 64 iterative intersections.
const STEP: usize = 8;

/// The rays of a virtual camera: what filling a tile of its view needs beside the surface and
/// the lattice.
#[derive(Debug, Clone, Copy)]
struct Rays {
    /// The camera centre.
    c: Vector3<f64>,
    /// The world ray through pixel coordinates (u, v) is `d0 + du u + dv v`: linear in u and v.
    d0: Vector3<f64>,
    du: Vector3<f64>,
    dv: Vector3<f64>,
    /// Pixels per side, tiles per side, lattice points per side.
    n: usize,
    tiles: usize,
    m: usize,
}

impl Rays {
    fn ray(&self, u: f64, v: f64) -> Vector3<f64> {
        self.d0 + self.du * u + self.dv * v
    }

    /// Writes the points of tile `t` (each [`TILE_PX`] long) and returns their box and
    /// whether all of them are finite.
    fn fill(
        &self,
        surface: &FocalSurface,
        lattice: &[[f32; 3]],
        t: usize,
        (xs, ys, zs): (&mut [f32], &mut [f32], &mut [f32]),
    ) -> (([f32; 3], [f32; 3]), bool) {
        const FRACTIONS: [f32; STEP] = {
            let mut f = [0.0; STEP];
            let mut s = 0;
            while s < STEP {
                f[s] = s as f32 / STEP as f32;
                s += 1;
            }
            f
        };
        let Rays { c, d0, du, dv, n, tiles, m } = *self;
        let exact32 = |i: usize, j: usize| {
            surface.intersect(&c, &self.ray(i as f64 + 0.5, j as f64 + 0.5)).map(|p| p.cast::<f32>())
        };
        let (i0, j0) = ((t % tiles) * TILE, (t / tiles) * TILE);
        let (cols, rows) = (TILE.min(n - i0), TILE.min(n - j0));
        if cols < TILE || rows < TILE {
            for v in [&mut *xs, &mut *ys, &mut *zs] {
                v.fill(f32::NAN);
            }
        }
        // The lattice interpolated to the current row, for the columns of this tile.
        let mut row = [[f32::NAN; 3]; TILE / STEP + 2];
        for r in 0..rows {
            let j = j0 + r;
            let out = (xs[r * TILE..r * TILE + cols].iter_mut())
                .zip(&mut ys[r * TILE..r * TILE + cols])
                .zip(&mut zs[r * TILE..r * TILE + cols]);
            if let FocalSurface::Plane(h) = surface {
                // Closed form in f32, branch-free so that the compiler vectorises it.
                let base = (d0 + dv * (j as f64 + 0.5)).cast::<f32>();
                let (du, dh, cc) = (du.cast::<f32>(), (h - c.z) as f32, c.cast::<f32>());
                for (col, ((px, py), pz)) in out.enumerate() {
                    let d = base + du * ((i0 + col) as f32 + 0.5);
                    let t = dh / d.z;
                    let ok = d.z.abs() >= 1e-9 && t > 0.0;
                    *px = if ok { cc.x + d.x * t } else { f32::NAN };
                    *py = if ok { cc.y + d.y * t } else { f32::NAN };
                    *pz = if ok { cc.z + d.z * t } else { f32::NAN };
                }
                continue;
            }
            let (lj, fy) = (j / STEP, (j % STEP) as f32 / STEP as f32);
            let lj1 = (lj + 1).min(m - 1);
            let l0 = i0 / STEP;
            for (k, q) in row.iter_mut().enumerate().take((cols / STEP + 2).min(m - l0)) {
                let (a, b) = (lattice[lj * m + l0 + k], lattice[lj1 * m + l0 + k]);
                *q = std::array::from_fn(|e| a[e] + (b[e] - a[e]) * fy);
            }
            // STEP pixels between lattice points, linear, a coordinate at a time.
            let last = m - 1 - l0;
            let span = r * TILE..r * TILE + cols;
            for (e, out) in [&mut xs[span.clone()], &mut ys[span.clone()], &mut zs[span]].into_iter().enumerate() {
                // Whole steps as fixed-size arrays (one vector operation each), then the rest.
                let mut segs = out.chunks_exact_mut(STEP);
                for (k, seg) in segs.by_ref().enumerate() {
                    let (a, b) = (row[k][e], row[(k + 1).min(last)][e]);
                    let seg: &mut [f32; STEP] = seg.try_into().expect("a whole step");
                    for (o, t) in seg.iter_mut().zip(&FRACTIONS) {
                        *o = a + (b - a) * t;
                    }
                }
                let k = cols / STEP;
                let rest = segs.into_remainder();
                if !rest.is_empty() {
                    let (a, b) = (row[k][e], row[(k + 1).min(last)][e]);
                    for (o, t) in rest.iter_mut().zip(&FRACTIONS) {
                        *o = a + (b - a) * t;
                    }
                }
            }
            // NaN where a lattice point is missing (the DEM's edge or no-data): the exact ray.
            let used = (cols.div_ceil(STEP) + 1).min(last + 1);
            if row[..used].iter().all(|q| q.iter().all(|v| !v.is_nan())) {
                continue;
            }
            for col in 0..cols {
                let k = r * TILE + col;
                if xs[k].is_nan() || ys[k].is_nan() || zs[k].is_nan() {
                    let p = exact32(i0 + col, j).map_or([f32::NAN; 3], Into::into);
                    (xs[k], ys[k], zs[k]) = (p[0], p[1], p[2]);
                }
            }
        }
        // A point is finite in all three coordinates or in none, so x tells; counted without
        // an early exit so that the compiler vectorises it.
        let full = xs.iter().map(|p| u32::from(p.is_finite())).sum::<u32>() as usize == xs.len();
        (tile_box([xs, ys, zs]), full)
    }
}

impl VirtualView {
    pub fn new(pose: CameraPose, pin: Pinhole, surface: &FocalSurface) -> VirtualView {
        let mut view = VirtualView {
            pose,
            pin,
            x: vec![],
            y: vec![],
            z: vec![],
            boxes: vec![],
            finite: vec![],
            tiles: 0,
            lattice: vec![],
        };
        view.rebuild(pose, pin, surface);
        view
    }

    /// Re-aims the view in place, in the memory it already has: a new virtual camera per
    /// frame costs no allocation (and no page faults: in a fresh 3 MB they took a third of
    /// the build).
    pub fn rebuild(&mut self, pose: CameraPose, pin: Pinhole, surface: &FocalSurface) {
        let rays = self.aim(pose, pin, surface);
        let lattice = &self.lattice;
        (self.x.par_chunks_mut(TILE_PX))
            .zip(self.y.par_chunks_mut(TILE_PX))
            .zip(self.z.par_chunks_mut(TILE_PX))
            .zip(self.boxes.par_iter_mut().zip(self.finite.par_iter_mut()))
            .enumerate()
            .for_each(|(t, (((xs, ys), zs), (bx, full)))| (*bx, *full) = rays.fill(surface, lattice, t, (xs, ys, zs)));
    }

    /// The first part of a re-aim: the new camera, its rays, the lattice over a DEM, and the
    /// points, boxes and flags sized (every one of them is written by [`Rays::fill`]).
    fn aim(&mut self, pose: CameraPose, pin: Pinhole, surface: &FocalSurface) -> Rays {
        let n = pin.size as usize;
        let tiles = n.div_ceil(TILE);
        let r = pose.0.rotation.to_rotation_matrix().into_inner();
        let (f, half) = (pin.focal(), f64::from(pin.size) / 2.0);
        let (du, dv) = (r.column(0) / f, r.column(1) / f);
        let d0 = r.column(2) - (du + dv) * half;
        let rays = Rays { c: pose.position(), d0, du, dv, n, tiles, m: n / STEP + 1 };
        let (c, m) = (rays.c, rays.m);
        self.lattice.clear();
        if let FocalSurface::Dem(dem) = surface {
            self.lattice.resize(m * m, [f32::NAN; 3]);
            self.lattice.par_chunks_mut(m).enumerate().for_each(|(lj, row)| {
                // Each intersection starts from its left neighbour's height: two or three
                // iterations instead of five to eight from the height under the drone.
                let mut guess = dem.height(c.x, c.y).unwrap_or(c.z - 35.0);
                for (li, q) in row.iter_mut().enumerate() {
                    let d = rays.ray((li * STEP) as f64 + 0.5, (lj * STEP) as f64 + 0.5);
                    if let Some(p) = dem.intersect(&c, &d, guess) {
                        guess = p.z;
                        *q = [p.x as f32, p.y as f32, p.z as f32];
                    }
                }
            });
        }
        let len = tiles * tiles * TILE_PX;
        for v in [&mut self.x, &mut self.y, &mut self.z] {
            v.resize(len, f32::NAN);
        }
        self.boxes.resize(tiles * tiles, ([f32::INFINITY; 3], [f32::NEG_INFINITY; 3]));
        self.finite.resize(tiles * tiles, false);
        (self.pose, self.pin, self.tiles) = (pose, pin, tiles);
        rays
    }

    /// The focal-surface point under pixel (col, row); NaN where there is none.
    #[inline]
    pub fn point(&self, col: usize, row: usize) -> Vector3<f32> {
        let k = ((row / TILE) * self.tiles + col / TILE) * TILE_PX + (row % TILE) * TILE + col % TILE;
        Vector3::new(self.x[k], self.y[k], self.z[k])
    }

    /// All points, row by row.
    pub fn points(&self) -> impl Iterator<Item = Vector3<f32>> + '_ {
        let n = self.pin.size as usize;
        (0..n * n).map(move |k| self.point(k % n, k / n))
    }
}

/// [`bounding_box`] of a tile's points, a coordinate at a time: a point is finite in all
/// three coordinates or in none, and `f32::min`/`max` pass over NaN, so this is the same box
/// in a form the compiler vectorises (16 lanes per step).
fn tile_box(v: [&[f32]; 3]) -> ([f32; 3], [f32; 3]) {
    let (mut lo, mut hi) = ([f32::INFINITY; 3], [f32::NEG_INFINITY; 3]);
    for e in 0..3 {
        let (mut l, mut h) = ([f32::INFINITY; 16], [f32::NEG_INFINITY; 16]);
        for c in v[e].chunks_exact(16) {
            for k in 0..16 {
                (l[k], h[k]) = (l[k].min(c[k]), h[k].max(c[k]));
            }
        }
        (lo[e], hi[e]) =
            (l.iter().copied().fold(f32::INFINITY, f32::min), h.iter().copied().fold(f32::NEG_INFINITY, f32::max));
    }
    (lo, hi)
}

/// The box `(lo, hi)` holding the finite points (`lo > hi` when there are none).
fn bounding_box(points: impl Iterator<Item = [f32; 3]>) -> ([f32; 3], [f32; 3]) {
    points
        .filter(|p| p.iter().all(|v| v.is_finite()))
        .fold(([f32::INFINITY; 3], [f32::NEG_INFINITY; 3]), |(lo, hi), p| {
            (std::array::from_fn(|e| lo[e].min(p[e])), std::array::from_fn(|e| hi[e].max(p[e])))
        })
}

/// An integral image: mean per pixel, NaN where no frame saw the point (count 0).
#[derive(Debug, Clone, Default)]
pub struct Integral {
    pub size: u32,
    pub values: Vec<f32>,
    pub count: Vec<u16>,
}

impl Integral {
    /// Empties the image to `size` x `size` invalid pixels in the memory it has (it allocates
    /// only to grow), and hands out its values and counts to be written.
    fn reset(&mut self, size: u32) -> (&mut Vec<f32>, &mut Vec<u16>) {
        self.values.clear();
        self.count.clear();
        self.sized(size)
    }

    /// Sizes the image to `size` x `size` in the memory it has (it allocates only to grow)
    /// without setting the pixels it had, for writers that set every pixel: clearing 1.5 MB
    /// first is a pass over memory on one thread.
    fn sized(&mut self, size: u32) -> (&mut Vec<f32>, &mut Vec<u16>) {
        let n = size as usize * size as usize;
        self.size = size;
        self.values.resize(n, f32::NAN);
        self.count.resize(n, 0);
        (&mut self.values, &mut self.count)
    }

    pub fn valid_fraction(&self) -> f64 {
        self.count.iter().filter(|c| **c > 0).count() as f64 / self.count.len() as f64
    }

    /// Min-max normalised to [0, 1] over valid pixels; invalid pixels get 0 (the minimum), as
    /// the authors' onboard results do.
    pub fn normalised(&self) -> Vec<f32> {
        let valid = || self.values.iter().zip(&self.count).filter(|(_, c)| **c > 0).map(|(v, _)| *v);
        let lo = valid().fold(f32::INFINITY, f32::min);
        let hi = valid().fold(f32::NEG_INFINITY, f32::max);
        let span = if hi > lo { hi - lo } else { 1.0 };
        self.values.iter().zip(&self.count).map(|(v, c)| if *c > 0 { (v - lo) / span } else { 0.0 }).collect()
    }

    pub fn to_u8(&self) -> Vec<u8> {
        self.normalised().into_iter().map(|v| (v * 255.0).round() as u8).collect()
    }
}

/// A frame the integrators read: a [`Frame`] (f32 pixels) or a [`PackedFrame`].
pub trait FramePixels: Sync {
    /// The pixels, as the kernels read them.
    fn pixels(&self) -> Pixels<'_>;
}

impl FramePixels for Frame {
    fn pixels(&self) -> Pixels<'_> {
        Pixels { size: self.size, values: &self.data, steps: &[], scale: 1.0, offset: 0.0 }
    }
}

/// A frame's pixels as 16-bit steps of its own range, `offset + scale * step` (65,535 steps
/// from its lowest to its highest pixel, so the error is at most half a step: 0.8 mK over a
/// 100 K range). The 30 frames of an integral are then 15 MB instead of 30: with the frames
/// the largest thing an integral reads, and coming from the shared L3 cache or memory, the
/// integral takes about a fifth less time. Packed once per frame, as it arrives, for every
/// integral it takes part in.
///
/// [`PackedFrame::new`] packs none of a frame with a non-finite pixel (steps have no NaN to
/// mark it with), and no frame on a CPU without AVX-512, which has no 16-bit kernel (the
/// scalar path would be the slower): those integrate from the [`Frame`] itself.
#[derive(Debug, Clone)]
pub struct PackedFrame {
    size: u32,
    steps: Vec<u16>,
    scale: f32,
    offset: f32,
}

impl PackedFrame {
    /// The frame packed, or `None` where it integrates faster as it is (see the type).
    pub fn new(frame: &Frame) -> Option<PackedFrame> {
        let square = frame.data.len() == frame.size as usize * frame.size as usize;
        let (lo, hi) = finite_range(&frame.data).filter(|_| square && kernel::simd() == kernel::Simd::Avx512)?;
        let (steps, scale, offset) = quantise(&frame.data, lo, hi);
        Some(PackedFrame { size: frame.size, steps, scale, offset })
    }

    /// The size of a step: twice the largest error of a pixel.
    pub fn step(&self) -> f32 {
        self.scale
    }
}

/// The lowest and highest value, `None` when `data` is empty or has a non-finite value; 16
/// lanes at a time, in a form the compiler vectorises (as [`tile_box`]).
fn finite_range(data: &[f32]) -> Option<(f32, f32)> {
    let (mut lo, mut hi, mut bad) = ([f32::INFINITY; 16], [f32::NEG_INFINITY; 16], [0u32; 16]);
    let chunks = data.chunks_exact(16);
    let rest = chunks.remainder();
    for c in chunks {
        for k in 0..16 {
            (lo[k], hi[k]) = (lo[k].min(c[k]), hi[k].max(c[k]));
            bad[k] += u32::from(!c[k].is_finite());
        }
    }
    for (k, v) in rest.iter().enumerate() {
        (lo[k], hi[k]) = (lo[k].min(*v), hi[k].max(*v));
        bad[k] += u32::from(!v.is_finite());
    }
    let lo = lo.iter().copied().fold(f32::INFINITY, f32::min);
    let hi = hi.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    (bad.iter().all(|b| *b == 0) && lo <= hi).then_some((lo, hi))
}

/// Finite `data` in `lo..=hi` as steps of `(hi - lo) / 65535` from `lo`: (steps, scale, offset).
fn quantise(data: &[f32], lo: f32, hi: f32) -> (Vec<u16>, f32, f32) {
    let scale = (hi - lo) / f32::from(u16::MAX);
    let inv = if scale > 0.0 { 1.0 / scale } else { 0.0 };
    // Rounded half up (the values are not negative) by a cast, which also saturates where a
    // float quotient passes 65535 by a hair: vectorised, unlike `round`.
    (data.iter().map(|v| ((v - lo) * inv + 0.5) as u16).collect(), scale, lo)
}

impl FramePixels for PackedFrame {
    fn pixels(&self) -> Pixels<'_> {
        Pixels { size: self.size, values: &[], steps: &self.steps, scale: self.scale, offset: self.offset }
    }
}

/// The authors' direct method: integrate `frames` through the virtual view, a tile at a time.
pub fn integrate<F: FramePixels>(view: &VirtualView, frames: &[(&F, &CameraPose)], pin: &Pinhole) -> Integral {
    let mut out = Integral::default();
    integrate_into(view, frames, pin, &mut out);
    out
}

/// [`integrate`] into the memory of an earlier integral: no allocation once the size is set.
pub fn integrate_into<F: FramePixels>(
    view: &VirtualView,
    frames: &[(&F, &CameraPose)],
    pin: &Pinhole,
    dst: &mut Integral,
) {
    let kernels = frame_kernels(frames, pin);
    let (n, tiles) = (view.pin.size as usize, view.tiles);
    let (values, count) = dst.sized(view.pin.size);
    let band = n * TILE;
    values.par_chunks_mut(band).zip(count.par_chunks_mut(band)).enumerate().for_each(|(tj, (vals, cnts))| {
        let mut acc = TileSums { sum: [0.0; TILE_PX], cnt: [0; TILE_PX] };
        for ti in 0..tiles {
            let t = tj * tiles + ti;
            let span = t * TILE_PX..(t + 1) * TILE_PX;
            let points = (&view.x[span.clone()], &view.y[span.clone()], &view.z[span]);
            acc.integrate(&kernels, points, view.boxes[t], view.finite[t]);
            acc.write(ti, n, (vals, cnts));
        }
    });
}

/// Per pixel the warmest sample that any one of `frames` gave of the focal-surface point (NaN
/// where none saw it), with the integral's counts. Where occluders hide a point in most
/// frames, the integral's mean dilutes the point's temperature by its visible fraction; the
/// warmest sample is what it showed through the gaps, so a warm rock and a person hidden
/// alike stay apart (see [`crate::signature::Signature`]). Each frame is sampled on its own by
/// the integral's kernels, a tile at a time, and merged by maximum.
pub fn peak_into<F: FramePixels>(view: &VirtualView, frames: &[(&F, &CameraPose)], pin: &Pinhole, dst: &mut Integral) {
    let kernels = frame_kernels(frames, pin);
    let (n, tiles) = (view.pin.size as usize, view.tiles);
    let (values, count) = dst.sized(view.pin.size);
    let band = n * TILE;
    values.par_chunks_mut(band).zip(count.par_chunks_mut(band)).enumerate().for_each(|(tj, (vals, cnts))| {
        let mut one = TileSums { sum: [0.0; TILE_PX], cnt: [0; TILE_PX] };
        // The tile's warmest sample so far and how many frames saw each pixel; `write`
        // divides by the count, so the warmest is kept as a sum of one.
        let mut best = TileSums { sum: [0.0; TILE_PX], cnt: [0; TILE_PX] };
        let mut seen = [0i32; TILE_PX];
        for ti in 0..tiles {
            let t = tj * tiles + ti;
            let span = t * TILE_PX..(t + 1) * TILE_PX;
            let points = (&view.x[span.clone()], &view.y[span.clone()], &view.z[span]);
            best.sum.fill(f32::NEG_INFINITY);
            seen.fill(0);
            for k in kernels.chunks(1) {
                one.integrate(k, points, view.boxes[t], view.finite[t]);
                for ((b, c), (s, k)) in best.sum.iter_mut().zip(&mut seen).zip(one.sum.iter().zip(&one.cnt)) {
                    if *k > 0 {
                        *b = b.max(*s);
                        *c += 1;
                    }
                }
            }
            best.cnt.iter_mut().zip(&seen).for_each(|(b, c)| *b = i32::from(*c > 0));
            best.write(ti, n, (vals, cnts));
            for r in 0..vals.len() / n {
                let (i0, w) = (ti * TILE, TILE.min(n - ti * TILE));
                for (c, k) in cnts[r * n + i0..r * n + i0 + w].iter_mut().zip(&seen[r * TILE..]) {
                    *c = (*k).clamp(0, i32::from(u16::MAX)) as u16;
                }
            }
        }
    });
}

/// [`VirtualView::rebuild`] to `pose` (the view keeps its size) and then [`integrate_into`],
/// in one pass over the tiles: each tile's points are integrated while they are in the L1
/// cache, just written, instead of being written for the whole view and read back in a
/// second pass. The same view and the same integral, bit for bit; what a pipeline that
/// re-aims its view for every window runs.
pub fn reaim_and_integrate<F: FramePixels>(
    view: &mut VirtualView,
    pose: CameraPose,
    surface: &FocalSurface,
    frames: &[(&F, &CameraPose)],
    pin: &Pinhole,
    dst: &mut Integral,
) {
    let rays = view.aim(pose, view.pin, surface);
    let kernels = frame_kernels(frames, pin);
    let (n, tiles) = (rays.n, rays.tiles);
    let (values, count) = dst.sized(view.pin.size);
    let (band, points) = (n * TILE, tiles * TILE_PX);
    let VirtualView { x, y, z, boxes, finite, lattice, .. } = view;
    let lattice = &*lattice;
    (values.par_chunks_mut(band).zip(count.par_chunks_mut(band)))
        .zip(x.par_chunks_mut(points).zip(y.par_chunks_mut(points)).zip(z.par_chunks_mut(points)))
        .zip(boxes.par_chunks_mut(tiles).zip(finite.par_chunks_mut(tiles)))
        .enumerate()
        .for_each(|(tj, (((vals, cnts), ((xs, ys), zs)), (bxs, full)))| {
            let mut acc = TileSums { sum: [0.0; TILE_PX], cnt: [0; TILE_PX] };
            for ti in 0..tiles {
                let span = ti * TILE_PX..(ti + 1) * TILE_PX;
                let (xs, ys, zs) = (&mut xs[span.clone()], &mut ys[span.clone()], &mut zs[span]);
                (bxs[ti], full[ti]) = rays.fill(surface, lattice, tj * tiles + ti, (xs, ys, zs));
                acc.integrate(&kernels, (xs, ys, zs), bxs[ti], full[ti]);
                acc.write(ti, n, (vals, cnts));
            }
        });
}

/// The kernels of the frames whose data is whole.
fn frame_kernels<'a, F: FramePixels>(frames: &[(&'a F, &CameraPose)], pin: &Pinhole) -> Vec<FrameKernel<'a>> {
    frames
        .iter()
        .map(|(f, p)| FrameKernel::of(&Projector::new(p, pin), f.pixels()))
        .filter(FrameKernel::valid)
        .collect()
}

/// One tile's sums and counts over the frames, on the stack: in the L1 cache while all the
/// frames pass over the tile.
struct TileSums {
    sum: [f32; TILE_PX],
    cnt: [i32; TILE_PX],
}

impl TileSums {
    /// Zeroes the sums, then adds every frame's samples at the tile's points, whose box is
    /// `lo..hi` (none when it is empty) and which are all finite when `finite`.
    fn integrate(
        &mut self,
        kernels: &[FrameKernel],
        points: (&[f32], &[f32], &[f32]),
        (lo, hi): ([f32; 3], [f32; 3]),
        finite: bool,
    ) {
        self.sum.fill(0.0);
        self.cnt.fill(0);
        if lo[0] > hi[0] {
            return;
        }
        let seen = kernels.iter().filter_map(|k| k.sees_within(lo, hi).map(|(b, within)| ((k, within), k.ahead(b))));
        with_lookahead(seen, |(k, within), ahead| {
            k.sample(points, &mut self.sum, &mut self.cnt, within && finite, ahead);
        });
    }

    /// Writes the means and counts into tile column `ti` of a band of image rows `n` pixels
    /// wide: every pixel of the tile, NaN and 0 where no frame saw it (the image is not
    /// cleared before).
    fn write(&self, ti: usize, n: usize, (vals, cnts): (&mut [f32], &mut [u16])) {
        let (i0, w) = (ti * TILE, TILE.min(n - ti * TILE));
        for r in 0..vals.len() / n {
            let out = (vals[r * n + i0..r * n + i0 + w].iter_mut()).zip(&mut cnts[r * n + i0..r * n + i0 + w]);
            // Branch-free, so that the compiler vectorises it.
            for ((v, c), (s, k)) in out.zip(self.sum[r * TILE..].iter().zip(&self.cnt[r * TILE..])) {
                *v = if *k > 0 { s / *k as f32 } else { f32::NAN };
                *c = (*k).clamp(0, i32::from(u16::MAX)) as u16;
            }
        }
    }
}

/// Runs `f` on each item while the pixels of the next one are fetched (its [`Ahead`], a few
/// lines per step of the kernel); the first item's are fetched at once.
fn with_lookahead<'a, T>(mut items: impl Iterator<Item = (T, Ahead<'a>)>, mut f: impl FnMut(T, &mut Ahead<'a>)) {
    let Some((mut item, mut first)) = items.next() else { return };
    first.rest();
    loop {
        let (next, mut ahead) = match items.next() {
            Some((t, a)) => (Some(t), a),
            None => (None, Ahead::none()),
        };
        f(item, &mut ahead);
        ahead.rest();
        match next {
            Some(t) => item = t,
            None => return,
        }
    }
}

/// Sums and counts on a raster over the focal surface.
///
/// Stored in 32 x 32 blocks (row-major inside a block, blocks row-major), as the
/// virtual view is: a frame then passes over one block at a time with the block's heights,
/// sums and counts in the L1 cache and its pixels of the block fetched ahead, and blocks it
/// sees whole skip the per-node tests. Row by row the same work took twice as long per node,
/// waiting on the frame's pixels.
#[derive(Debug, Clone)]
pub struct SurfaceAccumulator {
    x0: f64,
    y0: f64,
    res: f64,
    cols: usize,
    rows: usize,
    /// Blocks per raster row of blocks.
    bx: usize,
    /// Node heights (NaN where the surface has none, and in the padding of edge blocks);
    /// node (c, r) is at x0 + c res, y0 + r res.
    zs: Vec<f32>,
    /// Per block, the box of its finite nodes (`lo > hi` when it has none).
    boxes: Vec<([f32; 3], [f32; 3])>,
    /// Per block, whether every one of its nodes has a height.
    finite: Vec<bool>,
    sum: Vec<f32>,
    /// Frames per node; 16 bits, as the integral's counts are, so that a slide moves less memory.
    count: Vec<u16>,
}

impl SurfaceAccumulator {
    /// A raster with spacing `res` over `[x0, x1] x [y0, y1]`; row 0 at y0.
    /// A raster of `surface` over `bounds` (x0, y0, x1, y1) at `res` metres; refused beyond
    /// [`crate::dem::MAX_SAMPLES`] nodes, where it is not memory but an abort.
    pub fn new(surface: &FocalSurface, bounds: (f64, f64, f64, f64), res: f64) -> Result<SurfaceAccumulator, String> {
        let nodes = ((bounds.2 - bounds.0) / res + 1.0) * ((bounds.3 - bounds.1) / res + 1.0);
        if !(res > 0.0 && bounds.0 <= bounds.2 && bounds.1 <= bounds.3 && nodes <= crate::dem::MAX_SAMPLES) {
            return Err(format!(
                "a {:.0} x {:.0} m raster at {:.1} cm needs {:.0} million nodes; at most {:.0} million",
                bounds.2 - bounds.0,
                bounds.3 - bounds.1,
                res * 100.0,
                nodes / 1e6,
                crate::dem::MAX_SAMPLES / 1e6
            ));
        }
        let cols = ((bounds.2 - bounds.0) / res).ceil() as usize + 1;
        let rows = ((bounds.3 - bounds.1) / res).ceil() as usize + 1;
        let (bx, by) = (cols.div_ceil(TILE), rows.div_ceil(TILE));
        let mut zs = vec![f32::NAN; bx * by * TILE_PX];
        let mut boxes = vec![([f32::INFINITY; 3], [f32::NEG_INFINITY; 3]); bx * by];
        let mut finite = vec![false; bx * by];
        zs.par_chunks_mut(TILE_PX).zip(boxes.par_iter_mut().zip(finite.par_iter_mut())).enumerate().for_each(
            |(b, (zs, (bbox, full)))| {
                let (c0, r0) = ((b % bx) * TILE, (b / bx) * TILE);
                let node = |k: usize| (c0 + k % TILE, r0 + k / TILE);
                for (k, z) in zs.iter_mut().enumerate() {
                    let (c, r) = node(k);
                    if c < cols && r < rows {
                        let h = surface.height(bounds.0 + c as f64 * res, bounds.1 + r as f64 * res);
                        *z = h.map_or(f32::NAN, |h| h as f32);
                    }
                }
                *bbox = bounding_box(zs.iter().enumerate().map(|(k, z)| {
                    let (c, r) = node(k);
                    [(bounds.0 + c as f64 * res) as f32, (bounds.1 + r as f64 * res) as f32, *z]
                }));
                *full = zs.iter().all(|z| z.is_finite());
            },
        );
        let len = zs.len();
        Ok(SurfaceAccumulator {
            x0: bounds.0,
            y0: bounds.1,
            res,
            cols,
            rows,
            bx,
            zs,
            boxes,
            finite,
            sum: vec![0.0; len],
            count: vec![0; len],
        })
    }

    /// The raster's nodes as a lookup reads them.
    fn raster(&self) -> raster::Raster<'_> {
        raster::Raster {
            x0: self.x0 as f32,
            y0: self.y0 as f32,
            inv_res: (1.0 / self.res) as f32,
            cols: self.cols,
            rows: self.rows,
            bx: self.bx,
            sum: &self.sum,
            count: &self.count,
        }
    }

    /// Raster rows and columns a frame can see (its footprint on the surface's height range).
    fn footprint(&self, pose: &CameraPose, pin: &Pinhole, z_range: (f64, f64)) -> Option<(usize, usize, usize, usize)> {
        let Some((x0, y0, x1, y1)) = pin.footprint(pose, z_range.0, z_range.1) else {
            // Reaches the horizon: every node may be in view.
            return Some((0, 0, self.cols - 1, self.rows - 1));
        };
        let c0 = ((x0 - self.x0) / self.res).floor().max(0.0) as usize;
        let r0 = ((y0 - self.y0) / self.res).floor().max(0.0) as usize;
        let c1 = ((x1 - self.x0) / self.res).ceil();
        let r1 = ((y1 - self.y0) / self.res).ceil();
        if c1 < 0.0 || r1 < 0.0 || c0 >= self.cols || r0 >= self.rows {
            return None;
        }
        Some((c0, r0, (c1 as usize).min(self.cols - 1), (r1 as usize).min(self.rows - 1)))
    }

    /// The integral through a virtual view: bilinear over the raster nodes that have samples.
    pub fn render(&self, view: &VirtualView) -> Integral {
        let mut out = Integral::default();
        self.render_into(view, &mut out);
        out
    }

    /// [`Self::render`] into the memory of an earlier integral: no allocation once the size is set.
    pub fn render_into(&self, view: &VirtualView, dst: &mut Integral) {
        let n = view.pin.size as usize;
        let raster = self.raster();
        let (values, count) = dst.reset(view.pin.size);
        values.par_chunks_mut(n).zip(count.par_chunks_mut(n)).enumerate().for_each(|(j, (vals, cnt))| {
            // The view's points are stored by tiles: a row is TILE points at a time.
            for ti in 0..view.tiles {
                let (i0, w) = (ti * TILE, TILE.min(n - ti * TILE));
                let k = ((j / TILE) * view.tiles + ti) * TILE_PX + (j % TILE) * TILE;
                let (xs, ys) = (&view.x[k..k + w], &view.y[k..k + w]);
                raster.read(xs, ys, &mut vals[i0..i0 + w], &mut cnt[i0..i0 + w]);
            }
        });
    }
}

/// What one frame added to a [`SurfaceAccumulator`] in a [`SurfaceAccumulator::slide`]: its
/// sample at every node of the blocks of its footprint, so that a later slide takes it out
/// again exactly.
#[derive(Debug, Default)]
struct Samples {
    /// The rectangle of blocks recorded: block rows and block columns of the raster.
    rows: std::ops::Range<usize>,
    cols: std::ops::Range<usize>,
    /// Per block of the rectangle (row-major), whether the frame saw any node of it.
    seen: Vec<bool>,
    /// Per block of the rectangle, its [`TILE_PX`] samples in the raster's order, NaN where
    /// the frame gave none; only blocks `seen` are written.
    values: Vec<f32>,
}

impl SurfaceAccumulator {
    /// A slide in one sweep over the rows of blocks: takes out what `old` recorded (a stream
    /// over its blocks, no projection and no frame pixels), then projects and samples `frame`
    /// at every node of its footprint, adds it and records its samples in `rec`, reusing its
    /// memory (it allocates only to grow). Each row of blocks is owned by one thread for both, so its sums and
    /// counts come from memory once.
    fn slide(
        &mut self,
        (frame, pose): (&Frame, &CameraPose),
        rec: &mut Samples,
        old: Option<&Samples>,
        pin: &Pinhole,
        z_range: (f64, f64),
    ) {
        (rec.rows, rec.cols) = (0..0, 0..0);
        let k = FrameKernel::new(&Projector::new(pose, pin), frame);
        if let Some((c0, r0, c1, r1)) = self.footprint(pose, pin, z_range).filter(|_| k.valid()) {
            (rec.rows, rec.cols) = (r0 / TILE..r1 / TILE + 1, c0 / TILE..c1 / TILE + 1);
        }
        let empty = Samples::default();
        let old = old.filter(|o| !o.rows.is_empty() && !o.cols.is_empty()).unwrap_or(&empty);
        let (rows, cols, w, ow) = (rec.rows.clone(), rec.cols.clone(), rec.cols.len(), old.cols.len());
        let span = |r: &std::ops::Range<usize>| (!r.is_empty()).then_some((r.start, r.end));
        let Some((first, end)) =
            [span(&rows), span(&old.rows)].into_iter().flatten().reduce(|a, b| (a.0.min(b.0), a.1.max(b.1)))
        else {
            return;
        };
        rec.seen.clear();
        rec.seen.resize(rows.len() * w, false);
        // Not cleared: every block marked seen is written whole below.
        rec.values.resize(rows.len() * w * TILE_PX, f32::NAN);
        // Per row of blocks from `first`: the new frame's record row and the old one's, if any.
        fn pad<T: Send>(n: usize) -> impl IndexedParallelIterator<Item = Option<T>> {
            (0..n).into_par_iter().map(|_| None)
        }
        let new_rows = pad(rows.start.saturating_sub(first))
            .chain(rec.values.par_chunks_mut(TILE_PX * w.max(1)).zip(rec.seen.par_chunks_mut(w.max(1))).map(Some))
            .chain(pad(end.saturating_sub(rows.end.max(first))));
        let old_rows = pad(old.rows.start.saturating_sub(first))
            .chain(old.values.par_chunks(TILE_PX * ow.max(1)).zip(old.seen.par_chunks(ow.max(1))).map(Some))
            .chain(pad(end.saturating_sub(old.rows.end.max(first))));
        let (bx, res, band) = (self.bx, self.res, self.bx * TILE_PX);
        let (x0, y0) = (self.x0, self.y0);
        let (zs, boxes, finite) = (&self.zs, &self.boxes, &self.finite);
        let bands = first * band..end * band;
        (self.sum[bands.clone()].par_chunks_mut(band))
            .zip(self.count[bands].par_chunks_mut(band))
            .zip(new_rows.zip(old_rows))
            .enumerate()
            .for_each(|(j, ((sum, count), (new, gone)))| {
                let by = first + j;
                if let Some((values, seen)) = gone {
                    for (i, bc) in old.cols.clone().enumerate().filter(|(i, _)| seen[*i]) {
                        let span = bc * TILE_PX..(bc + 1) * TILE_PX;
                        let v = &values[i * TILE_PX..(i + 1) * TILE_PX];
                        block::take_out(&mut sum[span.clone()], &mut count[span], v);
                    }
                }
                let Some((values, seen)) = new else { return };
                let blocks = cols.clone().enumerate().filter_map(|(i, bc)| {
                    let (lo, hi) = boxes[by * bx + bc];
                    (lo[0] <= hi[0]).then(|| k.sees_within(lo, hi).map(|(b, inside)| ((i, bc, inside), k.ahead(b))))?
                });
                with_lookahead(blocks, |(i, bc, inside), ahead| {
                    let b = by * bx + bc;
                    let grid = [
                        (x0 + (bc * TILE) as f64 * res) as f32,
                        res as f32,
                        (y0 + (by * TILE) as f64 * res) as f32,
                        res as f32,
                    ];
                    let z = &zs[b * TILE_PX..(b + 1) * TILE_PX];
                    let rec = &mut values[i * TILE_PX..(i + 1) * TILE_PX];
                    // Recorded first, then added from the record: what is taken out later is
                    // what went in, bit for bit.
                    k.record_grid((grid, z), rec, inside && finite[b], ahead);
                    seen[i] = true;
                    let span = bc * TILE_PX..(bc + 1) * TILE_PX;
                    block::put_in(&mut sum[span.clone()], &mut count[span], rec);
                });
            });
    }
}

/// A sliding window of the last `capacity` frames over a surface raster.
///
/// Each frame in the window keeps the samples it added to the raster (4 bytes a
/// node over its footprint, about 1.2 MB for a 512x512 frame at its ground sampling distance),
/// so that dropping it is a subtraction streamed over that footprint instead of a second
/// projection and sampling, which cost as much as adding it.
#[derive(Debug)]
pub struct SlidingWindow {
    pub capacity: usize,
    pub pin: Pinhole,
    frames: VecDeque<(Frame, CameraPose, Samples)>,
    /// The samples of the frame dropped last: their memory holds the next frame's.
    spare: Samples,
    acc: SurfaceAccumulator,
    z_range: (f64, f64),
}

impl SlidingWindow {
    pub fn new(
        capacity: usize,
        pin: Pinhole,
        surface: &FocalSurface,
        bounds: (f64, f64, f64, f64),
        res: f64,
    ) -> Result<SlidingWindow, String> {
        let acc = SurfaceAccumulator::new(surface, bounds, res)?;
        let zs = acc.zs.iter().filter(|z| z.is_finite()).map(|z| f64::from(*z));
        let z_range = zs.clone().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), z| (a.min(z), b.max(z)));
        let z_range = if z_range.0.is_finite() { z_range } else { (0.0, 0.0) };
        let capacity = capacity.max(1);
        let frames = VecDeque::with_capacity(capacity + 1);
        Ok(SlidingWindow { capacity, pin, frames, spare: Samples::default(), acc, z_range })
    }

    /// Adds a frame; drops (and returns) the oldest when the window is full. Once the window
    /// has been full, no allocation: the dropped frame's samples' memory takes the next one's.
    pub fn push(&mut self, frame: Frame, pose: CameraPose) -> Option<(Frame, CameraPose)> {
        let gone = (self.frames.len() >= self.capacity).then(|| self.frames.pop_front()).flatten();
        let mut samples = std::mem::take(&mut self.spare);
        let old = gone.as_ref().map(|g| &g.2);
        self.acc.slide((&frame, &pose), &mut samples, old, &self.pin, self.z_range);
        self.frames.push_back((frame, pose, samples));
        gone.map(|(f, p, samples)| {
            self.spare = samples;
            (f, p)
        })
    }

    pub fn len(&self) -> usize {
        self.frames.len()
    }

    pub fn is_empty(&self) -> bool {
        self.frames.is_empty()
    }

    pub fn render(&self, view: &VirtualView) -> Integral {
        self.acc.render(view)
    }

    /// [`Self::render`] into the memory of an earlier integral.
    pub fn render_into(&self, view: &VirtualView, dst: &mut Integral) {
        self.acc.render_into(view, dst);
    }
}

/// The homography taking virtual-view pixels to frame pixels for a plane focal surface, in
/// OpenCV's pixel convention (centres at integers), for `cv2.warpPerspective(.., WARP_INVERSE_MAP)`
/// baselines. Solved from four exact correspondences (DLT).
pub fn plane_homography(virt: &CameraPose, frame: &CameraPose, pin: &Pinhole, surface: &FocalSurface) -> [[f64; 3]; 3] {
    let s = f64::from(pin.size);
    let corners = [(0.1 * s, 0.1 * s), (0.9 * s, 0.1 * s), (0.9 * s, 0.9 * s), (0.1 * s, 0.9 * s)];
    let mut a = nalgebra::SMatrix::<f64, 8, 8>::zeros();
    let mut b = nalgebra::SVector::<f64, 8>::zeros();
    for (k, (u, v)) in corners.iter().enumerate() {
        let d = virt.0.rotation * pin.ray(*u, *v);
        let w = surface.intersect(&virt.position(), &d).unwrap_or_else(|| Vector3::repeat(f64::NAN));
        let (x, y) = pin.project(&frame.to_camera(&nalgebra::Point3::from(w))).unwrap_or((f64::NAN, f64::NAN));
        let (u, v, x, y) = (u - 0.5, v - 0.5, x - 0.5, y - 0.5);
        a.set_row(2 * k, &nalgebra::RowSVector::<f64, 8>::from_row_slice(&[u, v, 1.0, 0.0, 0.0, 0.0, -u * x, -v * x]));
        a.set_row(
            2 * k + 1,
            &nalgebra::RowSVector::<f64, 8>::from_row_slice(&[0.0, 0.0, 0.0, u, v, 1.0, -u * y, -v * y]),
        );
        b[2 * k] = x;
        b[2 * k + 1] = y;
    }
    let h = a.lu().solve(&b).unwrap_or_else(nalgebra::SVector::<f64, 8>::zeros);
    [[h[0], h[1], h[2]], [h[3], h[4], h[5]], [h[6], h[7], 1.0]]
}

/// Pearson correlation over the pixels where `mask` holds.
pub fn pearson(a: &[f32], b: &[f32], mask: impl Fn(usize) -> bool) -> f64 {
    let (mut n, mut sa, mut sb, mut saa, mut sbb, mut sab) = (0f64, 0f64, 0f64, 0f64, 0f64, 0f64);
    for i in 0..a.len().min(b.len()) {
        if !mask(i) || !a[i].is_finite() || !b[i].is_finite() {
            continue;
        }
        let (x, y) = (f64::from(a[i]), f64::from(b[i]));
        n += 1.0;
        sa += x;
        sb += y;
        saa += x * x;
        sbb += y * y;
        sab += x * y;
    }
    let cov = sab - sa * sb / n;
    let va = saa - sa * sa / n;
    let vb = sbb - sb * sb / n;
    if n < 2.0 || va <= 0.0 || vb <= 0.0 { 0.0 } else { cov / (va * vb).sqrt() }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::render::render;
    use crate::sim::scene::SceneConfig;

    #[test]
    fn integral_of_rendered_ground_matches_and_sliding_agrees_with_direct() {
        let mut cfg = SceneConfig::from_toml(crate::sim::EXAMPLE_SCENE).unwrap();
        cfg.forest.density_per_ha = 150.0;
        cfg.flight.length_m = 9.0;
        let world = crate::sim::World::generate(&cfg).unwrap();
        let pin = Pinhole { size: 128, f_factor: 0.95 };
        let frames = crate::sim::flight::fly(
            &cfg.flight,
            &cfg.pose_errors,
            &world.dem,
            &mut <rand::rngs::StdRng as rand::SeedableRng>::seed_from_u64(1),
        );
        let imgs: Vec<Frame> =
            frames.iter().map(|f| Frame { size: 128, data: render(&world, &f.true_pose, &pin).temp_k }).collect();
        let surface = FocalSurface::Dem(Arc::new(world.dem.clone()));
        let view = VirtualView::new(frames[4].true_pose, pin, &surface);
        let pairs: Vec<(&Frame, &CameraPose)> = imgs.iter().zip(frames.iter().map(|f| &f.true_pose)).collect();
        let direct = integrate(&view, &pairs, &pin);
        assert!(direct.valid_fraction() > 0.95);
        assert!(direct.count.contains(&10));
        let mut win = SlidingWindow::new(6, pin, &surface, world.dem.bounds(), 0.15).unwrap();
        for (f, p) in imgs.iter().zip(&frames) {
            win.push(f.clone(), p.true_pose);
        }
        assert_eq!(win.len(), 6);
        let last6: Vec<(&Frame, &CameraPose)> = pairs[4..].to_vec();
        let direct6 = integrate(&view, &last6, &pin);
        let slid = win.render(&view);
        // Into the memory of a bigger, older integral, as a pipeline does: the same image.
        let mut reused = Integral { size: 7, values: vec![3.0; 200_000], count: vec![9; 200_000] };
        win.render_into(&view, &mut reused);
        assert_eq!((reused.size, &reused.count), (slid.size, &slid.count));
        assert!(reused.values.iter().zip(&slid.values).all(|(a, b)| a.to_bits() == b.to_bits()));
        let r = pearson(&direct6.values, &slid.values, |i| direct6.count[i] > 0 && slid.count[i] > 0);
        assert!(r > 0.97, "sliding window vs direct: {r}");
    }

    #[test]
    fn the_peak_is_the_warmest_frame_at_each_pixel() {
        let mut cfg = SceneConfig::from_toml(crate::sim::EXAMPLE_SCENE).unwrap();
        cfg.flight.length_m = 6.0;
        let world = crate::sim::World::generate(&cfg).unwrap();
        let pin = Pinhole { size: 70, f_factor: 0.95 };
        let mut rng = <rand::rngs::StdRng as rand::SeedableRng>::seed_from_u64(2);
        let frames = crate::sim::flight::fly(&cfg.flight, &cfg.pose_errors, &world.dem, &mut rng);
        let imgs: Vec<Frame> =
            frames.iter().map(|f| Frame { size: 70, data: render(&world, &f.true_pose, &pin).temp_k }).collect();
        let surface = FocalSurface::Dem(Arc::new(world.dem.clone()));
        let view = VirtualView::new(frames[3].known_pose, pin, &surface);
        let pairs: Vec<(&Frame, &CameraPose)> = imgs.iter().zip(frames.iter().map(|f| &f.known_pose)).collect();
        let mean = integrate(&view, &pairs, &pin);
        // Into an older, bigger image's memory, as the integral is.
        let mut peak = Integral { size: 3, values: vec![1e9; 9_000], count: vec![7; 9_000] };
        peak_into(&view, &pairs, &pin, &mut peak);
        assert_eq!((peak.size, &peak.count), (mean.size, &mean.count));
        let singles: Vec<Integral> = pairs.iter().map(|p| integrate(&view, &[*p], &pin)).collect();
        let mut above = 0;
        for i in 0..mean.values.len() {
            let warmest = singles.iter().filter(|s| s.count[i] > 0).map(|s| s.values[i]).fold(f32::NAN, f32::max);
            if mean.count[i] == 0 {
                assert!(peak.values[i].is_nan() && warmest.is_nan());
                continue;
            }
            assert!((peak.values[i] - warmest).abs() <= 1e-3, "pixel {i}: {} vs {warmest}", peak.values[i]);
            assert!(peak.values[i] >= mean.values[i] - 1e-3);
            above += usize::from(peak.values[i] > mean.values[i] + 0.5);
        }
        // The canopy hides the ground in some frames: there the peak is well above the mean.
        assert!(above > 100, "{above} pixels with the peak 0.5 K above the mean");
    }

    #[test]
    fn a_view_reaimed_in_place_is_the_view_built_afresh() {
        let dem = Dem::fractal(40.0, 0.5, 3.0, 25.0, 6).unwrap();
        let surface = FocalSurface::Dem(Arc::new(dem));
        let pin = Pinhole { size: 70, f_factor: 1.0 };
        let (a, b) = (
            CameraPose::nadir(Vector3::new(0.5, 0.0, 20.0), 0.1, 0.0, 0.0),
            CameraPose::nadir(Vector3::new(-3.0, 2.0, 22.0), 1.1, 0.05, -0.03),
        );
        let mut view = VirtualView::new(a, Pinhole { size: 100, f_factor: 1.2 }, &surface);
        view.rebuild(b, pin, &surface);
        let fresh = VirtualView::new(b, pin, &surface);
        let same = |p: Vector3<f32>, q: Vector3<f32>| p == q || (p.x.is_nan() && q.x.is_nan());
        assert!(view.points().zip(fresh.points()).all(|(p, q)| same(p, q)));
        assert_eq!((view.boxes.len(), view.finite.clone()), (fresh.boxes.len(), fresh.finite.clone()));
        // And an integral written over an earlier one of another size is the one made afresh.
        let frames = [Frame { size: 70, data: (0..70 * 70).map(|i| (i as f32 * 0.01).sin()).collect() }];
        let pairs = [(&frames[0], &b)];
        let mut out = integrate(&VirtualView::new(a, Pinhole { size: 100, f_factor: 1.2 }, &surface), &pairs, &pin);
        integrate_into(&view, &pairs, &pin, &mut out);
        let want = integrate(&fresh, &pairs, &pin);
        assert_eq!((out.size, &out.count), (want.size, &want.count));
        assert!(out.values.iter().zip(&want.values).all(|(p, q)| p == q || (p.is_nan() && q.is_nan())));
    }

    #[test]
    fn reaiming_while_integrating_gives_the_view_and_integral_of_the_two_steps() {
        let dem = Dem::fractal(40.0, 0.5, 3.0, 25.0, 6).unwrap();
        let pin = Pinhole { size: 100, f_factor: 1.0 };
        // Over the DEM's edge: the left tiles see no surface (empty boxes, nothing sampled).
        let (a, b) = (
            CameraPose::nadir(Vector3::new(0.5, 0.0, 20.0), 0.1, 0.0, 0.0),
            CameraPose::nadir(Vector3::new(-17.0, 2.0, 22.0), 0.2, 0.05, -0.03),
        );
        let poses = [b, CameraPose::nadir(Vector3::new(-14.0, 4.0, 21.0), 0.3, 0.0, 0.02)];
        let frames: Vec<Frame> = (0..2)
            .map(|k| Frame { size: 100, data: (0..100 * 100).map(|i| ((i * (k + 2)) as f32 * 0.01).sin()).collect() })
            .collect();
        let pairs: Vec<(&Frame, &CameraPose)> = frames.iter().zip(&poses).collect();
        for surface in [FocalSurface::Dem(Arc::new(dem)), FocalSurface::Plane(0.5)] {
            let fresh = VirtualView::new(b, pin, &surface);
            let want = integrate(&fresh, &pairs, &pin);
            // Re-aimed from elsewhere, into an integral of another size full of other values.
            let mut view = VirtualView::new(a, pin, &surface);
            let mut out = Integral { size: 7, values: vec![3.0; 20_000], count: vec![9; 20_000] };
            reaim_and_integrate(&mut view, b, &surface, &pairs, &pin, &mut out);
            let same = |p: f32, q: f32| p.to_bits() == q.to_bits() || (p.is_nan() && q.is_nan());
            assert!(view.points().zip(fresh.points()).all(|(p, q)| (0..3).all(|e| same(p[e], q[e]))));
            assert_eq!((&view.finite, view.tiles, view.pose.position()), (&fresh.finite, fresh.tiles, b.position()));
            assert!(
                view.boxes
                    .iter()
                    .zip(&fresh.boxes)
                    .all(|(p, q)| (0..3).all(|e| same(p.0[e], q.0[e]) && same(p.1[e], q.1[e])))
            );
            assert_eq!((out.size, &out.count), (want.size, &want.count));
            assert!(out.values.iter().zip(&want.values).all(|(p, q)| same(*p, *q)));
            // What the check covers: pixels seen by both frames, by none, and (over the DEM)
            // whole tiles of the view off the surface.
            assert!(want.count.contains(&2) && want.count.contains(&0), "{}", surface.describe());
            if matches!(surface, FocalSurface::Dem(_)) {
                assert!(fresh.boxes.iter().any(|(lo, hi)| lo[0] > hi[0]));
            }
            // And the two steps into the same reused memory give it too.
            view.rebuild(a, pin, &surface);
            view.rebuild(b, pin, &surface);
            let mut out2 = Integral { size: 300, values: vec![5.0; 90_000], count: vec![1; 90_000] };
            integrate_into(&view, &pairs, &pin, &mut out2);
            assert_eq!(&out2.count, &want.count);
            assert!(out2.values.iter().zip(&want.values).all(|(p, q)| same(*p, *q)));
        }
    }

    #[test]
    fn an_integral_of_packed_frames_is_that_of_the_frames_within_half_a_step() {
        let surface = FocalSurface::Dem(Arc::new(Dem::fractal(40.0, 0.5, 3.0, 25.0, 6).unwrap()));
        let pin = Pinhole { size: 96, f_factor: 1.0 };
        let poses: Vec<CameraPose> = (0..6)
            .map(|k| CameraPose::nadir(Vector3::new(-2.5 + k as f64, 0.3, 21.0), 0.05 * k as f64, 0.01, 0.0))
            .collect();
        // Values of a few units (far below an f32 unit's rounding, which would hide the
        // steps' error in a kelvin-sized sum); frame 4 has a NaN pixel.
        let mut frames: Vec<Frame> = (0..6)
            .map(|k| Frame {
                size: 96,
                data: (0..96 * 96).map(|i| 1.0 + 4.0 * ((i * (k + 2)) as f32 * 0.013).sin()).collect(),
            })
            .collect();
        frames[4].data[96 * 40 + 50] = f32::NAN;
        let avx512 = kernel::simd() == kernel::Simd::Avx512;
        let packed: Vec<Option<PackedFrame>> = frames.iter().map(PackedFrame::new).collect();
        assert!(packed.iter().enumerate().all(|(k, p)| p.is_some() == (avx512 && k != 4)));
        // A frame of one value packs to steps of 0.
        let flat = PackedFrame::new(&Frame { size: 96, data: vec![2.5; 96 * 96] });
        assert_eq!(flat.as_ref().map(PackedFrame::step), avx512.then_some(0.0));
        let (Some(flat), true) = (flat, avx512) else {
            eprintln!("SKIPPED the 16-bit part: this CPU has no AVX-512, so no frame is packed (checked above)");
            return;
        };
        let view = VirtualView::new(poses[2], pin, &surface);
        // The five frames that packed, from their steps and from their f32 values.
        let kept: Vec<usize> = (0..6).filter(|k| *k != 4).collect();
        let f32s: Vec<(&Frame, &CameraPose)> = kept.iter().map(|k| (&frames[*k], &poses[*k])).collect();
        let steps: Vec<(&PackedFrame, &CameraPose)> =
            kept.iter().map(|k| (packed[*k].as_ref().expect("packed"), &poses[*k])).collect();
        let (want, got) = (integrate(&view, &f32s, &pin), integrate(&view, &steps, &pin));
        assert_eq!(got.count, want.count);
        assert!(want.count.contains(&5) && want.count.contains(&1));
        // A mean of samples each within half a step (6e-5 here).
        let half = steps.iter().map(|(p, _)| p.step()).fold(0.0, f32::max) * 0.5;
        assert!(half > 0.0 && half < 1e-4, "{half}");
        for (a, b) in got.values.iter().zip(&want.values) {
            assert!((a - b).abs() <= half + 2e-6 || (a.is_nan() && b.is_nan()), "{a} vs {b}");
        }
        // The flat frame samples as exactly its value; the packed ones through a re-aimed
        // view give the same bits.
        let seen = integrate(&view, &[(&flat, &poses[2])], &pin);
        assert!(seen.count.contains(&1) && seen.values.iter().zip(&seen.count).all(|(v, c)| *c == 0 || *v == 2.5));
        let (mut reaimed, mut out) = (VirtualView::new(poses[0], pin, &surface), Integral::default());
        reaim_and_integrate(&mut reaimed, poses[2], &surface, &steps, &pin, &mut out);
        assert!(out.values.iter().zip(&got.values).all(|(a, b)| a.to_bits() == b.to_bits()));
    }

    #[test]
    fn raster_nodes_hold_exactly_the_frames_samples() {
        // Fractal terrain with a no-data patch; a raster whose sides are not whole blocks.
        let mut dem = Dem::fractal(30.0, 0.5, 2.0, 20.0, 3).unwrap();
        for r in 20..24 {
            for c in 30..37 {
                dem.heights[r * dem.cols + c] = f32::NAN;
            }
        }
        let surface = FocalSurface::Dem(Arc::new(dem));
        let pin = Pinhole { size: 96, f_factor: 1.0 };
        let frame =
            |k: usize| Frame { size: 96, data: (0..96 * 96).map(|i| ((i * (k + 3)) as f32 * 0.01).sin()).collect() };
        let poses: Vec<CameraPose> = (0..3)
            .map(|k| CameraPose::nadir(Vector3::new(-3.0 + 3.0 * k as f64, 1.0, 22.0), 0.3 * k as f64, 0.02, -0.01))
            .collect();
        let frames: Vec<Frame> = (0..3).map(frame).collect();
        let z_range = (-2.5, 2.5);
        // As a sliding window does it: each frame's samples recorded, the oldest subtracted.
        let err = SurfaceAccumulator::new(&surface, (0.0, 0.0, 1000.0, 1000.0), 0.01).unwrap_err();
        assert!(err.contains("10000 million nodes"), "{err}");
        let mut slid = SurfaceAccumulator::new(&surface, (-12.0, -11.0, 13.3, 12.1), 0.13).unwrap();
        assert!(!slid.cols.is_multiple_of(TILE) && !slid.rows.is_multiple_of(TILE));
        let mut recs: Vec<Samples> = (0..2).map(|_| Samples::default()).collect();
        for k in 0..2 {
            slid.slide((&frames[k], &poses[k]), &mut recs[k], None, &pin, z_range);
        }
        // Into memory that held a bigger footprint's samples, as a reused record does.
        let mut reused = Samples { values: vec![7.0; 500 * TILE_PX], seen: vec![true; 500], ..Samples::default() };
        slid.slide((&frames[2], &poses[2]), &mut reused, Some(&recs[0]), &pin, z_range);
        // The scalar projection and sample of every node, frames 1 and 2.
        let kernels: Vec<FrameKernel> =
            frames.iter().zip(&poses).map(|(f, p)| FrameKernel::new(&Projector::new(p, &pin), f)).collect();
        let (mut seen, mut partly) = (0, 0);
        for r in 0..slid.rows {
            for c in 0..slid.cols {
                let i = slid.raster().index(c, r);
                let (x, y, z) =
                    ((slid.x0 + c as f64 * slid.res) as f32, (slid.y0 + r as f64 * slid.res) as f32, slid.zs[i]);
                let samples: Vec<f32> = kernels[1..]
                    .iter()
                    .filter_map(|k| k.project(x, y, z).and_then(|(u, v)| k.sample_at(u, v)))
                    .collect();
                assert_eq!(usize::from(slid.count[i]), samples.len(), "node ({c}, {r})");
                let want: f32 = samples.iter().sum();
                assert!((slid.sum[i] - want).abs() < 1e-4, "node ({c}, {r}): {} vs {want}", slid.sum[i]);
                seen += usize::from(samples.len() == 2);
                partly += usize::from(samples.len() == 1);
            }
        }
        assert!(seen > 10_000 && partly > 1_000, "{seen} nodes in both frames, {partly} in one");
        // Taking out the last two for frames that see none of the raster leaves nothing.
        let away = CameraPose::nadir(Vector3::new(500.0, 0.0, 22.0), 0.0, 0.0, 0.0);
        let mut none = Samples::default();
        for old in [&recs[1], &reused] {
            slid.slide((&frames[0], &away), &mut none, Some(old), &pin, z_range);
            assert!(none.rows.is_empty());
        }
        assert!(slid.count.iter().all(|c| *c == 0));
        assert!(slid.sum.iter().all(|s| s.abs() < 1e-5));
    }

    #[test]
    fn plane_homography_matches_the_projection() {
        let pin = Pinhole::FLIR_VUE_PRO;
        let a = CameraPose::nadir(Vector3::new(0.0, 0.0, 35.0), 0.1, 0.01, 0.0);
        let b = CameraPose::nadir(Vector3::new(3.0, 10.0, 35.5), 0.3, 0.0, -0.02);
        let plane = FocalSurface::Plane(1.0);
        let h = plane_homography(&a, &b, &pin, &plane);
        let (u, v) = (100.5, 300.5);
        let w = plane.intersect(&a.position(), &(a.0.rotation * pin.ray(u, v))).unwrap();
        let (x, y) = pin.project(&b.to_camera(&nalgebra::Point3::from(w))).unwrap();
        let (uc, vc) = (u - 0.5, v - 0.5);
        let z = h[2][0] * uc + h[2][1] * vc + h[2][2];
        let (hx, hy) = ((h[0][0] * uc + h[0][1] * vc + h[0][2]) / z, (h[1][0] * uc + h[1][1] * vc + h[1][2]) / z);
        assert!((hx - (x - 0.5)).abs() < 1e-6 && (hy - (y - 0.5)).abs() < 1e-6, "{hx},{hy} vs {x},{y}");
    }

    #[test]
    fn pearson_basics() {
        let a = [1.0, 2.0, 3.0, 4.0];
        assert!((pearson(&a, &[2.0, 4.0, 6.0, 8.0], |_| true) - 1.0).abs() < 1e-12);
        assert!((pearson(&a, &[8.0, 6.0, 4.0, 2.0], |_| true) + 1.0).abs() < 1e-12);
        assert_eq!(pearson(&a, &[1.0; 4], |_| true), 0.0);
    }
}
