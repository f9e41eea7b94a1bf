//! The thermal camera: z-buffered splatting of occluders and warm objects over a ray-cast
//! terrain, then the sensor (offset drift, vignetting, NETD noise, quantisation).

use super::scene::{OWNER_FOLIAGE, World};
use crate::pose::{CameraPose, Pinhole};
use nalgebra::{Point3, Vector3};
use rand::rngs::SmallRng;
use rand_distr::{Distribution, Normal};

/// One rendered frame before the sensor: scene temperature and what each pixel sees.
#[derive(Debug, Clone)]
pub struct Radiance {
    pub size: u32,
    pub temp_k: Vec<f32>,
    /// 0 ground or sky, [`OWNER_FOLIAGE`] foliage/trunk, 2 + i object i.
    pub owner: Vec<u32>,
    pub depth: Vec<f32>,
}

impl Radiance {
    /// Fraction of pixels whose line of sight ends in foliage or trunks.
    pub fn occlusion(&self) -> f64 {
        self.owner.iter().filter(|o| **o == OWNER_FOLIAGE).count() as f64 / self.owner.len() as f64
    }
}

/// Box under the view from the lowest terrain up to the camera, so only splat bins under it
/// are visited; a view reaching the horizon gets a generous square.
fn footprint(world: &World, cam: &CameraPose, pin: &Pinhole) -> (f64, f64, f64, f64) {
    let c = cam.position();
    let m = 1.0; // splat radius margin
    match pin.footprint(cam, world.z_min, c.z) {
        Some((x0, y0, x1, y1)) => (x0 - m, y0 - m, x1 + m, y1 + m),
        None => {
            let r = 4.0 * (c.z - world.z_min).abs();
            (c.x - r, c.y - r, c.x + r, c.y + r)
        }
    }
}

/// Renders the scene temperature seen through `cam`.
pub fn render(world: &World, cam: &CameraPose, pin: &Pinhole) -> Radiance {
    let n = pin.size as usize;
    let mut temp = vec![0f32; n * n];
    let mut owner = vec![0u32; n * n];
    let mut depth = vec![f32::INFINITY; n * n];
    let f = pin.focal() as f32;
    let cxy = pin.size as f32 / 2.0;
    let inv = cam.0.inverse();
    let r = inv.rotation.to_rotation_matrix().into_inner().cast::<f32>();
    let t = inv.translation.vector.cast::<f32>();
    let (x0, y0, x1, y1) = footprint(world, cam, pin);
    world.splats.for_each_in(x0, y0, x1, y1, |splats| {
        for s in splats {
            let p = r * Vector3::new(s.pos[0], s.pos[1], s.pos[2]) + t;
            if p.z < 0.5 {
                continue;
            }
            let iz = 1.0 / p.z;
            let (u, v) = (cxy + f * p.x * iz, cxy + f * p.y * iz);
            let rp = (f * s.radius * iz).max(0.5);
            let (ua, ub) = ((u - rp).floor().max(0.0) as i64, ((u + rp).ceil() as i64).min(n as i64));
            let (va, vb) = ((v - rp).floor().max(0.0) as i64, ((v + rp).ceil() as i64).min(n as i64));
            let r2 = rp * rp;
            for py in va..vb {
                let dy = py as f32 + 0.5 - v;
                let row = py as usize * n;
                for px in ua..ub {
                    let dx = px as f32 + 0.5 - u;
                    if dx * dx + dy * dy <= r2 {
                        let i = row + px as usize;
                        if p.z < depth[i] {
                            depth[i] = p.z;
                            temp[i] = s.temp_k;
                            owner[i] = s.owner;
                        }
                    }
                }
            }
        }
    });
    // Terrain: exact rays on a coarse lattice, world positions interpolated in between
    // (the terrain is smooth at the 8-pixel scale: 0.5 m at 35 m).
    const STEP: usize = 8;
    let m = n / STEP + 1;
    let c = cam.position();
    let mut hits: Vec<Option<Vector3<f64>>> = Vec::with_capacity(m * m);
    let z_guess = world.dem.height(c.x, c.y).unwrap_or(0.0);
    for j in 0..m {
        for i in 0..m {
            let d = cam.0.rotation * pin.ray((i * STEP) as f64, (j * STEP) as f64);
            hits.push(world.dem.intersect(&c, &d, z_guess));
        }
    }
    for py in 0..n {
        let (j, fy) = (py / STEP, (py % STEP) as f64 / STEP as f64 + 0.5 / STEP as f64);
        for px in 0..n {
            let idx = py * n + px;
            if owner[idx] != 0 {
                continue;
            }
            let (i, fx) = (px / STEP, (px % STEP) as f64 / STEP as f64 + 0.5 / STEP as f64);
            let j1 = (j + 1).min(m - 1);
            let i1 = (i + 1).min(m - 1);
            let q = [hits[j * m + i], hits[j * m + i1], hits[j1 * m + i], hits[j1 * m + i1]];
            let value = match q {
                [Some(a), Some(b), Some(cc), Some(d)] => {
                    let p = (a * (1.0 - fx) + b * fx) * (1.0 - fy) + (cc * (1.0 - fx) + d * fx) * fy;
                    depth[idx] = (p - c).norm() as f32;
                    world.ground.sample(p.x, p.y)
                }
                _ => None,
            };
            temp[idx] = value.unwrap_or(world.sky_k);
        }
    }
    Radiance { size: pin.size, temp_k: temp, owner, depth }
}

/// Per-object visibility in one frame: in view if its centre projects inside the image;
/// visibility = fraction of its surface points that the camera sees (not occluded).
pub fn visibility(world: &World, cam: &CameraPose, pin: &Pinhole, rad: &Radiance) -> Vec<(u32, bool, f64)> {
    let n = pin.size as f64;
    world
        .objects
        .iter()
        .zip(&world.object_points)
        .filter(|(_, pts)| !pts.is_empty())
        .map(|(o, pts)| {
            let centre = Point3::new(o.position[0], o.position[1], o.position[2] + o.size[2]);
            let in_view =
                pin.project(&cam.to_camera(&centre)).is_some_and(|(u, v)| u >= 0.0 && v >= 0.0 && u < n && v < n);
            let seen = pts
                .iter()
                .filter(|p| {
                    let q = Point3::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2]));
                    pin.project(&cam.to_camera(&q)).is_some_and(|(u, v)| {
                        u >= 0.0
                            && v >= 0.0
                            && u < n
                            && v < n
                            && rad.owner[v as usize * pin.size as usize + u as usize] == 2 + o.id
                    })
                })
                .count();
            (o.id, in_view, seen as f64 / pts.len() as f64)
        })
        .collect()
}

/// The sensor: what a FLIR-like microbolometer makes of the scene temperature.
#[derive(Debug, Clone)]
pub struct Sensor {
    pub netd_k: f64,
    pub vignetting: f64,
}

impl Sensor {
    /// Measured temperature-equivalent image (kelvin) with a frame offset, vignetting and noise.
    pub fn expose(&self, rad: &Radiance, offset_k: f64, rng: &mut SmallRng) -> Vec<f32> {
        let n = rad.size as usize;
        let c = n as f32 / 2.0;
        let noise = Normal::new(0.0f32, self.netd_k.max(1e-9) as f32).expect("finite sigma");
        let vig = self.vignetting as f32;
        let mut out = Vec::with_capacity(n * n);
        for (i, t) in rad.temp_k.iter().enumerate() {
            let (x, y) = ((i % n) as f32 + 0.5 - c, (i / n) as f32 + 0.5 - c);
            let r2 = (x * x + y * y) / (2.0 * c * c);
            // Shading: up to `10 * vignetting` kelvin darker in the corners (r2 = 1 there).
            let v = *t - vig * r2 * 10.0;
            out.push(v + offset_k as f32 + if self.netd_k > 0.0 { noise.sample(rng) } else { 0.0 });
        }
        out
    }
}
