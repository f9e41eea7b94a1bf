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
            FocalSurface::Plane(z) => format!("plane z = {z} m"),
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
}

impl VirtualView {
    pub fn new(pose: CameraPose, pin: Pinhole, surface: &FocalSurface) -> VirtualView {
        let n = pin.size as usize;
        let c = pose.position();
        let mut points = vec![Vector3::repeat(f32::NAN); n * n];
        points.par_chunks_mut(n).enumerate().for_each(|(j, row)| {
            for (i, p) in row.iter_mut().enumerate() {
                let d = pose.0.rotation * pin.ray(i as f64 + 0.5, j as f64 + 0.5);
                if let Some(w) = surface.intersect(&c, &d) {
                    *p = w.cast();
                }
            }
        });
        VirtualView { pose, pin, points }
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
        let pr = Projector::new(pose, pin);
        let n = view.pin.size as usize;
        self.sum.par_chunks_mut(n).zip(self.count.par_chunks_mut(n)).zip(view.points.par_chunks(n)).for_each(
            |((sum, count), pts)| {
                for ((s, c), p) in sum.iter_mut().zip(count.iter_mut()).zip(pts) {
                    if let Some(v) = pr.project(p).and_then(|(u, v)| frame.sample(u, v)).filter(|v| v.is_finite()) {
                        *s += v;
                        *c += 1;
                    }
                }
            },
        );
    }

    pub fn integral(&self, size: u32) -> Integral {
        let values =
            self.sum.iter().zip(&self.count).map(|(s, c)| if *c > 0 { s / f32::from(*c) } else { f32::NAN }).collect();
        Integral { size, values, count: self.count.clone() }
    }
}

/// The authors' direct method: integrate `frames` through the virtual view.
pub fn integrate(view: &VirtualView, frames: &[(&Frame, &CameraPose)], pin: &Pinhole) -> Integral {
    let mut acc = Accumulator::new(view);
    for (f, p) in frames {
        acc.add(view, f, p, pin);
    }
    acc.integral(view.pin.size)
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
        let c = pose.position();
        let s = f64::from(pin.size);
        let (mut x0, mut y0, mut x1, mut y1) = (f64::INFINITY, f64::INFINITY, f64::NEG_INFINITY, f64::NEG_INFINITY);
        for (u, v) in [(0.0, 0.0), (s, 0.0), (0.0, s), (s, s)] {
            let d = pose.0.rotation * pin.ray(u, v);
            if d.z >= -1e-6 {
                return Some((0, 0, self.cols - 1, self.rows - 1));
            }
            for z in [z_range.0, z_range.1] {
                let p = c + d * ((z - c.z) / d.z);
                x0 = x0.min(p.x);
                y0 = y0.min(p.y);
                x1 = x1.max(p.x);
                y1 = y1.max(p.y);
            }
        }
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

    /// Pose of the frame in the middle of the window in time (the AOS onboard choice:
    /// index (N - 1) / 2 of N).
    pub fn centre_pose(&self) -> Option<CameraPose> {
        self.frames.get((self.frames.len().max(1) - 1) / 2).map(|f| f.1)
    }

    pub fn render(&self, view: &VirtualView) -> Integral {
        self.acc.render(view)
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
        let frames = crate::sim::flight::fly(&cfg.flight, &cfg.pose_errors, &world.dem, &mut rand::rng());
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
    fn pearson_basics() {
        let a = [1.0, 2.0, 3.0, 4.0];
        assert!((pearson(&a, &[2.0, 4.0, 6.0, 8.0], |_| true) - 1.0).abs() < 1e-12);
        assert!((pearson(&a, &[8.0, 6.0, 4.0, 2.0], |_| true) + 1.0).abs() < 1e-12);
        assert_eq!(pearson(&a, &[1.0; 4], |_| true), 0.0);
    }
}
