//! Airborne optical sectioning: integral images over a focal surface (DEM or plane).
//!
//! For every pixel of a virtual camera the focal surface is intersected; that point is projected
//! into every frame, sampled bilinearly, and averaged over the frames it lands in (count 0 =
//! invalid). Two CPU paths, both multi-threaded and allocation-free per frame:
//! - [`integrate`]: the authors' direct method for one window (N frames of work).
//! - [`SlidingWindow`]: an accumulator on the focal surface itself, so adding a frame and
//!   dropping the oldest costs one frame's work each; the view through any virtual camera is a
//!   resampling of the surface (the paper's "continuous integral updating" future work).

use crate::dem::Dem;
use crate::pose::{CameraPose, Pinhole};
use crate::preprocess::Frame;
use nalgebra::{Matrix3, Vector3};
use rayon::prelude::*;
use std::collections::VecDeque;
use std::sync::Arc;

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

    #[inline]
    fn project(&self, p: &Vector3<f32>) -> Option<(f32, f32)> {
        let q = self.r * p + self.t;
        if q.z <= 1e-3 {
            return None;
        }
        Some((self.c + self.f * q.x / q.z, self.c + self.f * q.y / q.z))
    }
}

/// A virtual camera and the focal-surface point under each of its pixels (NaN = none).
#[derive(Debug, Clone)]
pub struct VirtualView {
    pub pose: CameraPose,
    pub pin: Pinhole,
    pub points: Vec<Vector3<f32>>,
    /// Height of a plane focal surface: frames then map by a homography, with no per-pixel
    /// point to load.
    pub plane: Option<f64>,
}

impl VirtualView {
    pub fn new(pose: CameraPose, pin: Pinhole, surface: &FocalSurface) -> VirtualView {
        let n = pin.size as usize;
        let c = pose.position();
        let exact = |u: f64, v: f64| surface.intersect(&c, &(pose.0.rotation * pin.ray(u, v)));
        let mut points = vec![Vector3::repeat(f32::NAN); n * n];
        match surface {
            FocalSurface::Plane(_) => points.par_chunks_mut(n).enumerate().for_each(|(j, row)| {
                for (i, p) in row.iter_mut().enumerate() {
                    if let Some(w) = exact(i as f64 + 0.5, j as f64 + 0.5) {
                        *p = w.cast();
                    }
                }
            }),
            FocalSurface::Dem(_) => {
                // Exact ray-DEM intersections every STEP pixels, bilinear in between: the DEM
                // is smooth at that scale (STEP pixels are ~25 cm at 35 m), and it saves 15 of
                // every 16 iterative intersections.
                const STEP: usize = 4;
                let m = n / STEP + 1;
                let lattice: Vec<Option<Vector3<f64>>> = (0..m * m)
                    .into_par_iter()
                    .map(|k| exact(((k % m) * STEP) as f64 + 0.5, ((k / m) * STEP) as f64 + 0.5))
                    .collect();
                points.par_chunks_mut(n).enumerate().for_each(|(j, row)| {
                    let (lj, fy) = (j / STEP, (j % STEP) as f64 / STEP as f64);
                    let lj1 = (lj + 1).min(m - 1);
                    for (i, p) in row.iter_mut().enumerate() {
                        let (li, fx) = (i / STEP, (i % STEP) as f64 / STEP as f64);
                        let li1 = (li + 1).min(m - 1);
                        let q = [
                            lattice[lj * m + li],
                            lattice[lj * m + li1],
                            lattice[lj1 * m + li],
                            lattice[lj1 * m + li1],
                        ];
                        *p = match q {
                            [Some(a), Some(b), Some(cc), Some(d)] => {
                                ((a * (1.0 - fx) + b * fx) * (1.0 - fy) + (cc * (1.0 - fx) + d * fx) * fy).cast()
                            }
                            // Near the DEM's edge or no-data: fall back to the exact ray.
                            _ => exact(i as f64 + 0.5, j as f64 + 0.5).map_or(Vector3::repeat(f32::NAN), |w| w.cast()),
                        };
                    }
                });
            }
        }
        let plane = match surface {
            FocalSurface::Plane(z) => Some(*z),
            FocalSurface::Dem(_) => None,
        };
        VirtualView { pose, pin, points, plane }
    }

    /// For a plane view: the 3x3 matrix taking (u, v, 1) of a virtual pixel to a vector
    /// parallel to the frame-camera coordinates of its plane point (same sign of z in front of
    /// the frame). `None` when the virtual camera sits on the plane.
    fn homography(&self, frame: &CameraPose, z: f64) -> Option<Matrix3<f64>> {
        let c = self.pose.position();
        let dz = c.z - z;
        if dz.abs() < 1e-6 {
            return None;
        }
        let f = self.pin.focal();
        let half = f64::from(self.pin.size) / 2.0;
        // d(u, v) = R_v K^-1 (u, v, 1): world ray of a virtual pixel.
        let k_inv = Matrix3::new(1.0 / f, 0.0, -half / f, 0.0, 1.0 / f, -half / f, 0.0, 0.0, 1.0);
        let d = self.pose.0.rotation.to_rotation_matrix().into_inner() * k_inv;
        let inv = frame.0.inverse();
        let r_f = inv.rotation.to_rotation_matrix().into_inner();
        // Plane point p = c + d t with t = (z - c.z) / d_z, so q = R_f p + t_f = o + R_f d t.
        // Multiplying by -d_z (dz) keeps the sign for rays that go down (up) onto the plane:
        // q * (-d_z) * sign = R_f d (c.z - z) - o d_z.
        let o = r_f * c + inv.translation.vector;
        let dz_row = d.row(2);
        let m = r_f * d * dz - o * dz_row;
        Some(if dz > 0.0 { m } else { -m })
    }
}

/// An integral image: mean per pixel, NaN where no frame saw the point (count 0).
#[derive(Debug, Clone)]
pub struct Integral {
    pub size: u32,
    pub values: Vec<f32>,
    pub count: Vec<u16>,
}

impl Integral {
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

/// Accumulates frames into per-pixel sums of a virtual view.
#[derive(Debug, Clone)]
pub struct Accumulator {
    sum: Vec<f32>,
    count: Vec<u16>,
}

impl Accumulator {
    pub fn new(view: &VirtualView) -> Accumulator {
        Accumulator { sum: vec![0.0; view.points.len()], count: vec![0; view.points.len()] }
    }

    /// Adds one frame (no allocation).
    pub fn add(&mut self, view: &VirtualView, frame: &Frame, pose: &CameraPose, pin: &Pinhole) {
        let same_size = frame.size == view.pin.size && pin.size == view.pin.size;
        if let Some(h) = view.plane.filter(|_| same_size).and_then(|z| view.homography(pose, z)) {
            let h = h.cast::<f32>();
            let n = view.pin.size as usize;
            let (f, c) = (pin.focal() as f32, pin.size as f32 / 2.0);
            self.sum
                .par_chunks_mut(n)
                .zip(self.count.par_chunks_mut(n))
                .enumerate()
                .for_each(|(j, (sum, count))| sample_row_homography(&h, f, c, j, frame, sum, count));
            return;
        }
        let pr = Projector::new(pose, pin);
        let chunk = view.pin.size as usize * BAND;
        self.sum
            .par_chunks_mut(chunk)
            .zip(self.count.par_chunks_mut(chunk))
            .zip(view.points.par_chunks(chunk))
            .for_each(|((sum, count), pts)| sample_into(&pr, frame, pts, sum, count));
    }

    pub fn integral(&self, size: u32) -> Integral {
        let values =
            self.sum.iter().zip(&self.count).map(|(s, c)| if *c > 0 { s / f32::from(*c) } else { f32::NAN }).collect();
        Integral { size, values, count: self.count.clone() }
    }
}

/// Rows per parallel task.
const BAND: usize = 8;

/// The authors' direct method: integrate `frames` through the virtual view.
pub fn integrate(view: &VirtualView, frames: &[(&Frame, &CameraPose)], pin: &Pinhole) -> Integral {
    let mut acc = Accumulator::new(view);
    for (f, p) in frames {
        acc.add(view, f, p, pin);
    }
    acc.integral(view.pin.size)
}

/// The inner loop: project, bilinear-sample, accumulate. Two passes per chunk: the projection
/// (straight-line arithmetic the compiler vectorises) into a small buffer, then the gather.
#[inline]
fn sample_into(pr: &Projector, frame: &Frame, pts: &[Vector3<f32>], sum: &mut [f32], cnt: &mut [u16]) {
    const CHUNK: usize = 256;
    let n = frame.size as usize;
    // Keep x0 + 1 and y0 + 1 inside the frame without clamping in the loop.
    let lim = (n - 1) as f32 - 1e-3;
    let d = &frame.data;
    let (r, t) = (&pr.r, &pr.t);
    let (mut xs, mut ys) = ([0f32; CHUNK], [0f32; CHUNK]);
    for ((pts, sum), cnt) in pts.chunks(CHUNK).zip(sum.chunks_mut(CHUNK)).zip(cnt.chunks_mut(CHUNK)) {
        for ((p, x), y) in pts.iter().zip(xs.iter_mut()).zip(ys.iter_mut()) {
            let qz = r[(2, 0)] * p.x + r[(2, 1)] * p.y + r[(2, 2)] * p.z + t.z;
            let qx = r[(0, 0)] * p.x + r[(0, 1)] * p.y + r[(0, 2)] * p.z + t.x;
            let qy = r[(1, 0)] * p.x + r[(1, 1)] * p.y + r[(1, 2)] * p.z + t.y;
            let iz = pr.f / qz;
            // Pixel i spans [i, i+1): sample centres sit at i + 0.5. Behind the camera -> -1.
            let ok = qz > 1e-3;
            *x = if ok { pr.c + qx * iz - 0.5 } else { -1.0 };
            *y = if ok { pr.c + qy * iz - 0.5 } else { -1.0 };
        }
        for (((x, y), s), c) in xs.iter().zip(&ys).zip(sum.iter_mut()).zip(cnt.iter_mut()) {
            // NaN points fail these comparisons too.
            if *x >= 0.0 && *y >= 0.0 && *x <= lim && *y <= lim {
                accumulate(d, n, *x, *y, s, c);
            }
        }
    }
}

/// One virtual row through a plane homography: the frame-camera vector advances by a constant
/// per pixel, so nothing per pixel is loaded but the frame samples.
#[inline]
fn sample_row_homography(h: &Matrix3<f32>, f: f32, c: f32, j: usize, frame: &Frame, sum: &mut [f32], cnt: &mut [u16]) {
    let n = frame.size as usize;
    let lim = (n - 1) as f32 - 1e-3;
    let d = &frame.data;
    let v = j as f32 + 0.5;
    let step = h.column(0).into_owned();
    let q0 = h * Vector3::new(0.5, v, 1.0);
    for (i, (s, k)) in sum.iter_mut().zip(cnt.iter_mut()).enumerate() {
        // From the row start each time, not accumulated, so f32 error does not build up.
        let q = q0 + step * i as f32;
        if q.z > 1e-6 {
            let iz = f / q.z;
            let x = c + q.x * iz - 0.5;
            let y = c + q.y * iz - 0.5;
            if x >= 0.0 && y >= 0.0 && x <= lim && y <= lim {
                accumulate(d, n, x, y, s, k);
            }
        }
    }
}

/// Sums and counts on a raster over the focal surface.
#[derive(Debug, Clone)]
pub struct SurfaceAccumulator {
    x0: f64,
    y0: f64,
    res: f64,
    cols: usize,
    rows: usize,
    points: Vec<Vector3<f32>>,
    sum: Vec<f32>,
    count: Vec<i32>,
}

impl SurfaceAccumulator {
    /// A raster with spacing `res` over `[x0, x1] x [y0, y1]`; row 0 at y0.
    pub fn new(surface: &FocalSurface, bounds: (f64, f64, f64, f64), res: f64) -> SurfaceAccumulator {
        let cols = ((bounds.2 - bounds.0) / res).ceil() as usize + 1;
        let rows = ((bounds.3 - bounds.1) / res).ceil() as usize + 1;
        let mut points = vec![Vector3::repeat(f32::NAN); cols * rows];
        points.par_chunks_mut(cols).enumerate().for_each(|(r, row)| {
            for (c, p) in row.iter_mut().enumerate() {
                let (x, y) = (bounds.0 + c as f64 * res, bounds.1 + r as f64 * res);
                if let Some(z) = surface.height(x, y) {
                    *p = Vector3::new(x, y, z).cast();
                }
            }
        });
        SurfaceAccumulator {
            x0: bounds.0,
            y0: bounds.1,
            res,
            cols,
            rows,
            points,
            sum: vec![0.0; cols * rows],
            count: vec![0; cols * rows],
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

    /// Adds (`sign` = 1) or removes (`sign` = -1) a frame: one frame's work, no allocation.
    pub fn apply(&mut self, frame: &Frame, pose: &CameraPose, pin: &Pinhole, z_range: (f64, f64), sign: i32) {
        let Some((c0, r0, c1, r1)) = self.footprint(pose, pin, z_range) else { return };
        let pr = Projector::new(pose, pin);
        let cols = self.cols;
        let sf = sign as f32;
        let rows = r0..=r1;
        self.sum
            .par_chunks_mut(cols)
            .zip(self.count.par_chunks_mut(cols))
            .zip(self.points.par_chunks(cols))
            .enumerate()
            .filter(|(r, _)| rows.contains(r))
            .for_each(|(_, ((sum, count), pts))| {
                for c in c0..=c1 {
                    if let Some(v) = pr.project(&pts[c]).and_then(|(u, v)| frame.sample(u, v)).filter(|v| v.is_finite())
                    {
                        sum[c] += sf * v;
                        count[c] += sign;
                    }
                }
            });
    }

    /// The integral through a virtual view: bilinear over the raster nodes that have samples.
    pub fn render(&self, view: &VirtualView) -> Integral {
        let n = view.pin.size as usize;
        let mut values = vec![f32::NAN; n * n];
        let mut count = vec![0u16; n * n];
        values.par_chunks_mut(n).zip(count.par_chunks_mut(n)).zip(view.points.par_chunks(n)).for_each(
            |((vals, cnt), pts)| {
                for ((v, k), p) in vals.iter_mut().zip(cnt.iter_mut()).zip(pts) {
                    let cf = (f64::from(p.x) - self.x0) / self.res;
                    let rf = (f64::from(p.y) - self.y0) / self.res;
                    if !(cf >= 0.0 && rf >= 0.0) || cf as usize + 1 >= self.cols || rf as usize + 1 >= self.rows {
                        continue;
                    }
                    let (c, r) = (cf as usize, rf as usize);
                    let (fx, fy) = ((cf - c as f64) as f32, (rf - r as f64) as f32);
                    let (mut acc, mut wsum, mut best) = (0.0f32, 0.0f32, 0i32);
                    for (dc, dr, w) in [
                        (0, 0, (1.0 - fx) * (1.0 - fy)),
                        (1, 0, fx * (1.0 - fy)),
                        (0, 1, (1.0 - fx) * fy),
                        (1, 1, fx * fy),
                    ] {
                        let i = (r + dr) * self.cols + c + dc;
                        if self.count[i] > 0 {
                            acc += w * self.sum[i] / self.count[i] as f32;
                            wsum += w;
                            best = best.max(self.count[i]);
                        }
                    }
                    if wsum > 1e-6 {
                        *v = acc / wsum;
                        *k = best.min(i32::from(u16::MAX)) as u16;
                    }
                }
            },
        );
        Integral { size: view.pin.size, values, count }
    }
}

/// A sliding window of the last `capacity` frames over a surface raster.
#[derive(Debug)]
pub struct SlidingWindow {
    pub capacity: usize,
    pub pin: Pinhole,
    frames: VecDeque<(Frame, CameraPose)>,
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
    ) -> SlidingWindow {
        let acc = SurfaceAccumulator::new(surface, bounds, res);
        let zs = acc.points.iter().filter(|p| p.z.is_finite()).map(|p| f64::from(p.z));
        let z_range = zs.clone().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), z| (a.min(z), b.max(z)));
        let z_range = if z_range.0.is_finite() { z_range } else { (0.0, 0.0) };
        SlidingWindow { capacity: capacity.max(1), pin, frames: VecDeque::with_capacity(capacity + 1), acc, z_range }
    }

    /// Adds a frame; drops (and returns) the oldest when the window is full.
    pub fn push(&mut self, frame: Frame, pose: CameraPose) -> Option<(Frame, CameraPose)> {
        self.acc.apply(&frame, &pose, &self.pin, self.z_range, 1);
        self.frames.push_back((frame, pose));
        if self.frames.len() > self.capacity {
            let (f, p) = self.frames.pop_front().expect("non-empty");
            self.acc.apply(&f, &p, &self.pin, self.z_range, -1);
            return Some((f, p));
        }
        None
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

/// Bilinear sample of `d` (an `n`-wide frame) at (x, y), already checked to lie in
/// [0, n - 1 - 1e-3], added to the pixel's sum and count when finite.
#[inline(always)]
fn accumulate(d: &[f32], n: usize, x: f32, y: f32, s: &mut f32, c: &mut u16) {
    let (x0, y0) = (x as usize, y as usize);
    let (fx, fy) = (x - x0 as f32, y - y0 as f32);
    let i = y0 * n + x0;
    let top = d[i] + (d[i + 1] - d[i]) * fx;
    let v = top + (d[i + n] + (d[i + n + 1] - d[i + n]) * fx - top) * fy;
    if v.is_finite() {
        *s += v;
        *c += 1;
    }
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
        let mut win = SlidingWindow::new(6, pin, &surface, world.dem.bounds(), 0.15);
        for (f, p) in imgs.iter().zip(&frames) {
            win.push(f.clone(), p.true_pose);
        }
        assert_eq!(win.len(), 6);
        let last6: Vec<(&Frame, &CameraPose)> = pairs[4..].to_vec();
        let direct6 = integrate(&view, &last6, &pin);
        let slid = win.render(&view);
        let r = pearson(&direct6.values, &slid.values, |i| direct6.count[i] > 0 && slid.count[i] > 0);
        assert!(r > 0.97, "sliding window vs direct: {r}");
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
