//! Preprocessing of raw thermal frames: one channel, lens undistortion (OpenCV model k1 k2 p1 p2
//! k3) into the square pinhole view of a given f_factor with the remap computed once, and
//! optional per-frame normalisation.

use crate::pose::Pinhole;
use anyhow::{Context, Result, bail};
use std::path::Path;

/// Lens calibration of a raw camera (OpenCV conventions: pixel centres at integer coordinates).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Lens {
    pub width: u32,
    pub height: u32,
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    /// k1, k2, p1, p2, k3.
    pub dist: [f64; 5],
}

/// The cameras of the recordings in `../shared/data`.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum CameraModel {
    /// FLIR Vue Pro 640x512 16-bit TIFF (F0, F6); f_factor 0.95.
    FlirVuePro,
    /// HDMI frame grabber 640x480 RGB (open_field); f_factor 0.79.
    HdmiGrabber,
    /// Already undistorted square frames.
    Undistorted,
}

impl CameraModel {
    // The calibrations' digits as published with the recordings.
    #[allow(clippy::excessive_precision)]
    pub fn lens(&self) -> Option<Lens> {
        match self {
            CameraModel::FlirVuePro => Some(Lens {
                width: 640,
                height: 512,
                fx: 533.63720699684154,
                fy: 534.38292680299116,
                cx: 316.59760411813903,
                cy: 259.63215645943137,
                dist: [
                    -0.28637715386958607,
                    0.20357125936656664,
                    0.0015036407221462624,
                    0.00085758458509730892,
                    -0.29228054407644311,
                ],
            }),
            CameraModel::HdmiGrabber => Some(Lens {
                width: 640,
                height: 480,
                fx: 417.8933,
                fy: 526.2962,
                cx: 344.4168,
                cy: 206.0617,
                dist: [-0.2536, 0.0649, 0.0, 0.0, 0.0],
            }),
            CameraModel::Undistorted => None,
        }
    }

    pub fn default_f_factor(&self) -> f64 {
        match self {
            CameraModel::HdmiGrabber => 0.79,
            _ => 0.95,
        }
    }
}

/// Per-frame normalisation before integration.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Normalise {
    None,
    /// Subtract the frame mean (the authors' "adjusting the mean").
    Mean,
    /// Subtract the frame median (robust to hot spots).
    Median,
}

/// A single-channel frame in the square pinhole view, row-major, in the source's units.
#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    pub size: u32,
    pub data: Vec<f32>,
}

impl Frame {
    /// Bilinear sample at pixel coordinates (pixel i spans [i, i+1)); `None` outside.
    #[inline]
    pub fn sample(&self, u: f32, v: f32) -> Option<f32> {
        let (x, y) = (u - 0.5, v - 0.5);
        let n = self.size as usize;
        if !(x >= 0.0 && y >= 0.0 && x <= (n - 1) as f32 && y <= (n - 1) as f32) {
            return None;
        }
        let (x0, y0) = (x as usize, y as usize);
        let (x1, y1) = ((x0 + 1).min(n - 1), (y0 + 1).min(n - 1));
        let (fx, fy) = (x - x0 as f32, y - y0 as f32);
        let d = &self.data;
        let top = d[y0 * n + x0] * (1.0 - fx) + d[y0 * n + x1] * fx;
        let bottom = d[y1 * n + x0] * (1.0 - fx) + d[y1 * n + x1] * fx;
        Some(top * (1.0 - fy) + bottom * fy)
    }
}

/// Precomputed undistortion remap: for every output pixel, the raw position to sample.
#[derive(Debug, Clone)]
pub struct Undistorter {
    lens: Lens,
    out: Pinhole,
    /// Raw-image (x, y) per output pixel in OpenCV coordinates; NaN where it falls outside.
    map: Vec<(f32, f32)>,
}

impl Undistorter {
    pub fn new(lens: Lens, out: Pinhole) -> Undistorter {
        let n = out.size as usize;
        let mut map = Vec::with_capacity(n * n);
        let [k1, k2, p1, p2, k3] = lens.dist;
        for j in 0..n {
            for i in 0..n {
                // Output pixel centre -> ray of the ideal pinhole -> distorted raw position.
                let r = out.ray(i as f64 + 0.5, j as f64 + 0.5);
                let (x, y) = (r.x, r.y);
                let r2 = x * x + y * y;
                let radial = 1.0 + k1 * r2 + k2 * r2 * r2 + k3 * r2 * r2 * r2;
                let xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x);
                let yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y;
                let (u, v) = (lens.fx * xd + lens.cx, lens.fy * yd + lens.cy);
                let inside = u >= 0.0 && v >= 0.0 && u <= f64::from(lens.width - 1) && v <= f64::from(lens.height - 1);
                map.push(if inside { (u as f32, v as f32) } else { (f32::NAN, f32::NAN) });
            }
        }
        Undistorter { lens, out, map }
    }

    /// Undistorts one channel of a raw frame (`lens.width * lens.height` values).
    pub fn apply(&self, raw: &[f32]) -> Frame {
        let (w, h) = (self.lens.width as usize, self.lens.height as usize);
        debug_assert_eq!(raw.len(), w * h);
        let data = self
            .map
            .iter()
            .map(|&(u, v)| {
                if u.is_nan() {
                    return f32::NAN;
                }
                let (x0, y0) = (u as usize, v as usize);
                let (x1, y1) = ((x0 + 1).min(w - 1), (y0 + 1).min(h - 1));
                let (fx, fy) = (u - x0 as f32, v - y0 as f32);
                let top = raw[y0 * w + x0] * (1.0 - fx) + raw[y0 * w + x1] * fx;
                let bottom = raw[y1 * w + x0] * (1.0 - fx) + raw[y1 * w + x1] * fx;
                top * (1.0 - fy) + bottom * fy
            })
            .collect();
        Frame { size: self.out.size, data }
    }
}

/// Reads an image as one channel of f32: 16-bit TIFF/PNG counts as they are, 8-bit as 0..255,
/// RGB through its luma (the HDMI grabber's frames are grey with a coloured watermark).
pub fn read_channel(path: &Path) -> Result<(u32, u32, Vec<f32>)> {
    let img = image::open(path).with_context(|| format!("cannot read image {}", path.display()))?;
    let (w, h) = (img.width(), img.height());
    let data = match img {
        image::DynamicImage::ImageLuma16(b) => b.into_raw().into_iter().map(f32::from).collect(),
        image::DynamicImage::ImageLuma8(b) => b.into_raw().into_iter().map(f32::from).collect(),
        other => other.to_luma32f().into_raw().into_iter().map(|v| v * 255.0).collect(),
    };
    Ok((w, h, data))
}

/// Loads, undistorts and normalises frames of one camera model.
#[derive(Debug, Clone)]
pub struct Preprocessor {
    pub model: CameraModel,
    pub out: Pinhole,
    pub normalise: Normalise,
    undistort: Option<Undistorter>,
}

impl Preprocessor {
    pub fn new(model: CameraModel, out: Pinhole, normalise: Normalise) -> Preprocessor {
        Preprocessor { model, out, normalise, undistort: model.lens().map(|l| Undistorter::new(l, out)) }
    }

    pub fn load(&self, path: &Path) -> Result<Frame> {
        Ok(self.load_with_level(path)?.0)
    }

    /// The frame and what normalisation took out of it, in the raw frame's units.
    pub fn load_with_level(&self, path: &Path) -> Result<(Frame, f32)> {
        let (w, h, raw) = read_channel(path)?;
        self.process_with_level(w, h, raw).with_context(|| format!("frame {}", path.display()))
    }

    pub fn process(&self, w: u32, h: u32, raw: Vec<f32>) -> Result<Frame> {
        Ok(self.process_with_level(w, h, raw)?.0)
    }

    pub fn process_with_level(&self, w: u32, h: u32, raw: Vec<f32>) -> Result<(Frame, f32)> {
        let mut frame = match &self.undistort {
            Some(u) => {
                if (w, h) != (u.lens.width, u.lens.height) {
                    bail!("frame is {w}x{h}, the {:?} camera gives {}x{}", self.model, u.lens.width, u.lens.height);
                }
                u.apply(&raw)
            }
            None => {
                if w != h || w != self.out.size {
                    bail!("undistorted frames must be {0}x{0}, got {w}x{h}", self.out.size);
                }
                Frame { size: w, data: raw }
            }
        };
        let level = normalise(&mut frame.data, self.normalise);
        Ok((frame, level))
    }
}

/// The temperature in °C of a raw count, for a camera radiometric in absolute terms.
pub fn celsius_of_count(count: f32, counts_at_0c: f64, counts_per_k: f64) -> f32 {
    ((f64::from(count) - counts_at_0c) / counts_per_k) as f32
}

/// Subtracts the mean or median of the finite values; returns what it subtracted (0 for
/// `None` or where no value is finite).
pub fn normalise(data: &mut [f32], how: Normalise) -> f32 {
    let mut finite: Vec<f32> = data.iter().copied().filter(|v| v.is_finite()).collect();
    if finite.is_empty() {
        return 0.0;
    }
    let centre = match how {
        Normalise::None => return 0.0,
        Normalise::Mean => (finite.iter().map(|v| f64::from(*v)).sum::<f64>() / finite.len() as f64) as f32,
        Normalise::Median => {
            let mid = finite.len() / 2;
            *finite.select_nth_unstable_by(mid, f32::total_cmp).1
        }
    };
    data.iter_mut().for_each(|v| *v -= centre);
    centre
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn undistortion_maps_the_principal_point_and_straightens_lines() {
        let lens = CameraModel::FlirVuePro.lens().unwrap();
        let u = Undistorter::new(lens, Pinhole::FLIR_VUE_PRO);
        // A raw frame whose value is its raw x coordinate: the output centre reads about cx.
        let raw: Vec<f32> = (0..640 * 512).map(|i| (i % 640) as f32).collect();
        let f = u.apply(&raw);
        let centre = f.data[256 * 512 + 256];
        assert!((centre - 316.6).abs() < 2.0, "{centre}");
        // Barrel distortion: equal steps in the undistorted view are shorter steps in the raw
        // frame near the edge than in the centre.
        let step_centre = f.data[256 * 512 + 300] - f.data[256 * 512 + 256];
        let step_edge = f.data[256 * 512 + 480] - f.data[256 * 512 + 436];
        assert!(step_edge < step_centre * 0.9, "{step_edge} vs {step_centre}");
        assert!(f.data.iter().all(|v| v.is_finite()), "the 50.8 degree view lies inside the raw frame");
    }

    #[test]
    fn normalisation_and_sampling() {
        let mut d = vec![1.0, 2.0, 3.0, 100.0];
        normalise(&mut d, Normalise::Median);
        assert_eq!(d, vec![-2.0, -1.0, 0.0, 97.0]);
        let f = Frame { size: 2, data: vec![0.0, 1.0, 2.0, 3.0] };
        assert_eq!(f.sample(0.5, 0.5), Some(0.0));
        assert_eq!(f.sample(1.0, 1.0), Some(1.5));
        assert_eq!(f.sample(0.4, 1.0), None);
        let p = Preprocessor::new(CameraModel::Undistorted, Pinhole::FLIR_VUE_PRO, Normalise::None);
        assert!(p.process(640, 512, vec![0.0; 640 * 512]).unwrap_err().to_string().contains("512x512"));
    }
}
