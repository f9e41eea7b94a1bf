//! Person detection on integral images through ONNX Runtime, and geolocation of what is found.
//!
//! - [`Detector`]: the trait the mission loop uses; [`OrtDetector`] runs an ONNX model through
//!   `ort` (ONNX Runtime loaded at run time from `ORT_DYLIB_PATH` or the setup script's venv).
//!   The shipped model has the window's peak image as a second input channel
//!   ([`crate::signature::Signature::channel`]), zeros where the camera's scale is unknown.
//! - [`Decoder`]: the model's output layout: the shipped CenterNet-style model, or YOLO-family
//!   exports (YOLOv4-tiny converted from Darknet, YOLOv8), so the paper's own weights converted
//!   to ONNX load too.
//! - [`nms`], [`geolocate`]: greedy non-maximum suppression; box centre back-projected through
//!   the virtual camera onto the focal surface.

use crate::integrate::FocalSurface;
use crate::pose::{CameraPose, Pinhole};
use anyhow::{Context, Result, anyhow, bail};
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

/// One detection in integral-image pixels (COCO box: top-left corner and size).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Detection {
    pub x: f32,
    pub y: f32,
    pub w: f32,
    pub h: f32,
    /// In [0, 1].
    pub confidence: f32,
}

impl Detection {
    pub fn centre(&self) -> (f32, f32) {
        (self.x + self.w / 2.0, self.y + self.h / 2.0)
    }

    /// Area shared with `o`.
    /// Area of the overlap with `o`, square pixels.
    pub fn intersection(&self, o: &Detection) -> f32 {
        let ix = ((self.x + self.w).min(o.x + o.w) - self.x.max(o.x)).max(0.0);
        let iy = ((self.y + self.h).min(o.y + o.h) - self.y.max(o.y)).max(0.0);
        ix * iy
    }

    pub fn iou(&self, o: &Detection) -> f32 {
        let inter = self.intersection(o);
        let union = self.w * self.h + o.w * o.h - inter;
        if union > 0.0 { inter / union } else { 0.0 }
    }
}

/// A geolocated detection of one window, as `replay --detect` writes it to `detections.json`.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct WindowDetection {
    /// The window (1-based index of its last frame, as in `integral-<K>.png`).
    pub window: usize,
    pub x: f32,
    pub y: f32,
    pub w: f32,
    pub h: f32,
    pub confidence: f32,
    /// At or above the alert threshold.
    pub alert: bool,
    /// Box centre on the focal surface, mission ENU metres (x east, y north, z up).
    pub world: Option<[f64; 3]>,
    /// The same as latitude, longitude (degrees), altitude (m), when the origin is known.
    pub wgs84: Option<[f64; 3]>,
}

/// Finds persons in an integral image.
pub trait Detector {
    /// `image`: `size` x `size` values in [0, 1] (the min-max normalised integral, 0 = invalid).
    /// Returns detections with confidence >= `min_confidence`, after NMS, best first.
    fn detect(&mut self, image: &[f32], size: u32, min_confidence: f32) -> Result<Vec<Detection>>;

    /// As [`Detector::detect`], with the window's peak channel
    /// ([`crate::signature::Signature::channel`], `size` x `size`) for a model that takes one
    /// ([`Detector::takes_peak`]); `None` where the camera's scale is unknown. Models that do
    /// not take it ignore it.
    fn detect_with_peak(
        &mut self,
        image: &[f32],
        peak: Option<&[f32]>,
        size: u32,
        min_confidence: f32,
    ) -> Result<Vec<Detection>> {
        let _ = peak;
        self.detect(image, size, min_confidence)
    }

    /// Whether the model has the peak channel as a second input, so that callers compute the
    /// window's peak image before detecting.
    fn takes_peak(&self) -> bool {
        false
    }
}

/// How a model's outputs are laid out.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum Decoder {
    /// The shipped model: one output [1, 5, H/s, W/s] = confidence, width, height (pixels),
    /// centre offset x, y (cells); stride s = input size / output size.
    Centernet,
    /// YOLOv4(-tiny) converted from Darknet (pytorch-YOLOv4 style): `boxes` [1, N, 1, 4] as
    /// x1 y1 x2 y2 normalised to [0, 1], `confs` [1, N, C] per-class confidences.
    Yolov4,
    /// YOLOv8 (Ultralytics export): [1, 4 + C, A] = cx cy w h in input pixels, class scores.
    Yolov8,
}

/// Intersection over the smaller box: near 1 when one box lies inside the other.
fn io_min(a: &Detection, b: &Detection) -> f32 {
    let small = (a.w * a.h).min(b.w * b.h);
    if small > 0.0 { a.intersection(b) / small } else { 0.0 }
}

/// Box mostly inside a better one: a second peak on one elongated person.
const CONTAINED: f32 = 0.7;

/// Greedy NMS: best first, dropping any box overlapping a kept one by more than `iou`, or lying
/// mostly (70 %) inside it.
pub fn nms(mut d: Vec<Detection>, iou: f32) -> Vec<Detection> {
    d.sort_by(|a, b| b.confidence.total_cmp(&a.confidence));
    let mut keep: Vec<Detection> = Vec::with_capacity(d.len());
    for c in d {
        if keep.iter().all(|k| k.iou(&c) <= iou && io_min(k, &c) <= CONTAINED) {
            keep.push(c);
        }
    }
    keep
}

/// Share of a window's frames that must have seen a detection's centre pixel. Where fewer did
/// (the rim of the window's coverage) the integral is an average of a few single frames, with
/// their occluders, not an occlusion-suppressed AOS image, and a box there is not evidence of
/// the same weight.
pub const MIN_SUPPORT: f64 = 0.5;

/// Keeps the detections whose centre pixel at least `MIN_SUPPORT` of the `frames` integrated
/// saw (see [`crate::integrate::Integral::count`]).
pub fn supported(d: Vec<Detection>, integral: &crate::integrate::Integral, frames: usize) -> Vec<Detection> {
    supported_by(d, &integral.count, integral.size, frames)
}

/// [`supported`] on counts of a `size` x `size` image, row by row.
pub fn supported_by(d: Vec<Detection>, count: &[u16], size: u32, frames: usize) -> Vec<Detection> {
    let n = size as usize;
    let need = (frames as f64 * MIN_SUPPORT).ceil().max(1.0) as u16;
    d.into_iter()
        .filter(|b| {
            let (cx, cy) = b.centre();
            let (i, j) =
                (cx.floor().clamp(0.0, (n - 1) as f32) as usize, cy.floor().clamp(0.0, (n - 1) as f32) as usize);
            count.get(j * n + i).is_some_and(|c| *c >= need)
        })
        .collect()
}

/// A raw output tensor: shape and values.
#[derive(Debug)]
pub struct Output<'a> {
    pub shape: Vec<usize>,
    pub data: &'a [f32],
}

/// Decodes model outputs into detections in model-input pixels (before NMS).
pub fn decode(
    decoder: Decoder,
    outputs: &[Output],
    input: (usize, usize),
    class: usize,
    min: f32,
) -> Result<Vec<Detection>> {
    let (in_w, in_h) = input;
    let mut out = Vec::new();
    match decoder {
        Decoder::Centernet => {
            let o = outputs.first().context("the model has no output")?;
            let [1, 5, rows, cols] = o.shape[..] else {
                bail!("centernet decoder: expected an output [1, 5, H, W], got {:?}", o.shape)
            };
            let (sx, sy) = (in_w as f32 / cols as f32, in_h as f32 / rows as f32);
            let plane = rows * cols;
            let at = |c: usize, r: usize, k: usize| o.data[c * plane + r * cols + k];
            for r in 0..rows {
                for k in 0..cols {
                    let p = at(0, r, k);
                    if p < min {
                        continue;
                    }
                    // A peak: no neighbour in the 3x3 window is higher (ties: keep the first).
                    let mut peak = true;
                    'n: for dr in -1i64..=1 {
                        for dk in -1i64..=1 {
                            let (rr, kk) = (r as i64 + dr, k as i64 + dk);
                            if (dr, dk) == (0, 0) || rr < 0 || kk < 0 || rr >= rows as i64 || kk >= cols as i64 {
                                continue;
                            }
                            let q = at(0, rr as usize, kk as usize);
                            if q > p || (q == p && (dr, dk) < (0, 0)) {
                                peak = false;
                                break 'n;
                            }
                        }
                    }
                    if !peak {
                        continue;
                    }
                    let (w, h) = (at(1, r, k), at(2, r, k));
                    let cx = (k as f32 + at(3, r, k)) * sx;
                    let cy = (r as f32 + at(4, r, k)) * sy;
                    out.push(Detection { x: cx - w / 2.0, y: cy - h / 2.0, w, h, confidence: p.clamp(0.0, 1.0) });
                }
            }
        }
        Decoder::Yolov4 => {
            let find = |rank: usize, last: Option<usize>| {
                outputs.iter().find(|o| o.shape.len() == rank && last.is_none_or(|l| o.shape[rank - 1] == l))
            };
            let boxes = find(4, Some(4)).context("yolov4 decoder: no `boxes` output [1, N, 1, 4]")?;
            let confs = find(3, None).context("yolov4 decoder: no `confs` output [1, N, C]")?;
            let n = boxes.shape[1];
            let c = confs.shape[2];
            if confs.shape[1] != n || class >= c {
                bail!("yolov4 decoder: boxes {:?} and confs {:?} do not match class {class}", boxes.shape, confs.shape);
            }
            for i in 0..n {
                let p = confs.data[i * c + class];
                if p < min {
                    continue;
                }
                let b = &boxes.data[i * 4..i * 4 + 4];
                let (x1, y1, x2, y2) = (b[0] * in_w as f32, b[1] * in_h as f32, b[2] * in_w as f32, b[3] * in_h as f32);
                out.push(Detection { x: x1, y: y1, w: x2 - x1, h: y2 - y1, confidence: p.clamp(0.0, 1.0) });
            }
        }
        Decoder::Yolov8 => {
            let o = outputs.first().context("the model has no output")?;
            let [1, f, a] = o.shape[..] else {
                bail!("yolov8 decoder: expected an output [1, 4 + C, A], got {:?}", o.shape)
            };
            if f < 5 || class >= f - 4 {
                bail!("yolov8 decoder: output {:?} has no class {class}", o.shape);
            }
            let at = |row: usize, i: usize| o.data[row * a + i];
            for i in 0..a {
                let p = at(4 + class, i);
                if p < min {
                    continue;
                }
                let (cx, cy, w, h) = (at(0, i), at(1, i), at(2, i), at(3, i));
                out.push(Detection { x: cx - w / 2.0, y: cy - h / 2.0, w, h, confidence: p.clamp(0.0, 1.0) });
            }
        }
    }
    // Keep the best candidates only, so NMS (quadratic) stays cheap on a noisy output.
    if out.len() > MAX_CANDIDATES {
        out.select_nth_unstable_by(MAX_CANDIDATES - 1, |a, b| b.confidence.total_cmp(&a.confidence));
        out.truncate(MAX_CANDIDATES);
    }
    Ok(out)
}

/// Candidates kept for NMS (CenterNet keeps its top 100 peaks; a 512x512 integral holds far
/// fewer persons than this).
pub const MAX_CANDIDATES: usize = 300;

/// The shipped model, committed under `models/`.
pub fn default_model() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../models/person-centernet.onnx")
}

/// Where ONNX Runtime is: `ORT_DYLIB_PATH`, else the setup script's venv.
pub fn onnxruntime_path() -> Result<PathBuf> {
    if let Some(p) = std::env::var_os("ORT_DYLIB_PATH").filter(|p| !p.is_empty()) {
        let p = PathBuf::from(p);
        if p.is_file() {
            return Ok(p);
        }
        bail!(
            "ORT_DYLIB_PATH={} is not a file: it should name libonnxruntime.so from the PyPI `onnxruntime` wheel \
             (or unset it to use the one scripts/setup.sh installs into .venv)",
            p.display()
        );
    }
    let lib = Path::new(env!("CARGO_MANIFEST_DIR")).join("../.venv/lib");
    let mut libs: Vec<PathBuf> = std::fs::read_dir(&lib)
        .into_iter()
        .flatten()
        .filter_map(|e| e.ok().map(|e| e.path().join("site-packages/onnxruntime/capi")))
        .filter_map(|capi| std::fs::read_dir(capi).ok())
        .flatten()
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.file_name().is_some_and(|n| n.to_string_lossy().starts_with("libonnxruntime.so")))
        .collect();
    libs.sort();
    if let Some(p) = libs.pop() {
        return Ok(p);
    }
    bail!(
        "ONNX Runtime not found: set ORT_DYLIB_PATH to libonnxruntime.so from the PyPI `onnxruntime` wheel, or run \
         scripts/setup.sh (it installs onnxruntime==1.31.1 into {})",
        lib.display()
    )
}

static ENV: OnceLock<std::result::Result<ort::environment::Environment, String>> = OnceLock::new();

/// The process-wide ONNX Runtime environment (the library loads once per process).
fn environment() -> Result<&'static ort::environment::Environment> {
    ENV.get_or_init(|| {
        let path = onnxruntime_path().map_err(|e| e.to_string())?;
        let builder =
            ort::init_from(&path).map_err(|e| format!("cannot load ONNX Runtime from {}: {e}", path.display()))?;
        builder.with_name("aos-agent").build().map_err(|e| format!("ONNX Runtime environment: {e}"))
    })
    .as_ref()
    .map_err(|e| anyhow!("{e}"))
}

/// Options for [`OrtDetector::load`].
#[derive(Debug, Clone)]
pub struct DetectorConfig {
    pub model: PathBuf,
    pub decoder: Decoder,
    /// Class index of "person" in the model's outputs.
    pub class: usize,
    pub threads: usize,
    pub nms_iou: f32,
}

impl Default for DetectorConfig {
    fn default() -> Self {
        DetectorConfig { model: default_model(), decoder: Decoder::Centernet, class: 0, threads: 2, nms_iou: 0.3 }
    }
}

/// An ONNX model run through ONNX Runtime. Its input [1, C, H, W] is read from the model: one
/// channel, two (the integral and the window's peak channel, as `models/train.py --peak`
/// trains; zeros where there is none) or three (the image repeated, as grey-scale YOLO models
/// are trained); a fixed size (the integral is resized to it and boxes scaled back) or a
/// dynamic one (used as is).
pub struct OrtDetector {
    session: ort::session::Session,
    cfg: DetectorConfig,
    input_name: String,
    channels: usize,
    fixed: Option<(usize, usize)>,
    buf: Vec<f32>,
}

impl std::fmt::Debug for OrtDetector {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("OrtDetector").field("cfg", &self.cfg).field("channels", &self.channels).finish()
    }
}

impl OrtDetector {
    pub fn load(cfg: DetectorConfig) -> Result<OrtDetector> {
        // Written so that NaN fails: an IoU outside (0, 1] let NMS keep or drop everything.
        if !(cfg.nms_iou > 0.0 && cfg.nms_iou <= 1.0) {
            bail!("NMS IoU {} must be within 0..1 (above 0)", cfg.nms_iou);
        }
        if !cfg.model.is_file() {
            bail!("model {} not found", cfg.model.display());
        }
        let env = environment()?;
        let mut builder = ort::session::Session::builder(env)
            .map_err(|e| anyhow!("{e}"))?
            .with_intra_threads(cfg.threads.max(1))
            .map_err(|e| anyhow!("{e}"))?
            .with_inter_threads(1)
            .map_err(|e| anyhow!("{e}"))?;
        let session = builder
            .commit_from_file(&cfg.model)
            .map_err(|e| anyhow!("cannot load model {}: {e}", cfg.model.display()))?;
        let input = session.inputs().first().context("the model has no input")?;
        let shape = match input.dtype() {
            ort::value::ValueType::Tensor { shape, .. } => shape.iter().copied().collect::<Vec<i64>>(),
            t => bail!("model input {} is {t:?}, not a tensor", input.name()),
        };
        let [_, c, h, w] = shape[..] else {
            bail!("model input {} has shape {shape:?}, expected [1, C, H, W]", input.name())
        };
        if !(1..=3).contains(&c) {
            bail!("model input {} has {c} channels; 1, 2 (integral, peak) or 3 are supported", input.name());
        }
        let fixed = (h > 0 && w > 0).then_some((w as usize, h as usize));
        Ok(OrtDetector {
            input_name: input.name().to_string(),
            channels: c as usize,
            fixed,
            session,
            cfg,
            buf: Vec::new(),
        })
    }
}

/// Bilinear resize of a square grey image (for fixed-size models).
fn resize(image: &[f32], size: u32, w: usize, h: usize) -> Vec<f32> {
    let img = image::ImageBuffer::<image::Luma<f32>, _>::from_raw(size, size, image.to_vec()).expect("size checked");
    image::imageops::resize(&img, w as u32, h as u32, image::imageops::FilterType::Triangle).into_raw()
}

impl Detector for OrtDetector {
    fn detect(&mut self, image: &[f32], size: u32, min_confidence: f32) -> Result<Vec<Detection>> {
        self.detect_with_peak(image, None, size, min_confidence)
    }

    fn detect_with_peak(
        &mut self,
        image: &[f32],
        peak: Option<&[f32]>,
        size: u32,
        min_confidence: f32,
    ) -> Result<Vec<Detection>> {
        let n = size as usize;
        if image.len() != n * n {
            bail!("image has {} values, expected {size}x{size}", image.len());
        }
        if let Some(p) = peak.filter(|p| p.len() != n * n) {
            bail!("peak channel has {} values, expected {size}x{size}", p.len());
        }
        let (w, h) = self.fixed.unwrap_or((n, n));
        let fit = |v: &[f32]| if (w, h) == (n, n) { v.to_vec() } else { resize(v, size, w, h) };
        let plane = fit(image);
        self.buf.clear();
        if self.channels == 2 {
            self.buf.extend_from_slice(&plane);
            match peak {
                Some(p) => self.buf.extend_from_slice(&fit(p)),
                None => self.buf.resize(2 * w * h, 0.0),
            }
        } else {
            for _ in 0..self.channels {
                self.buf.extend_from_slice(&plane);
            }
        }
        let tensor = ort::value::TensorRef::from_array_view(([1usize, self.channels, h, w], &self.buf[..]))
            .map_err(|e| anyhow!("input tensor: {e}"))?;
        let outputs = self
            .session
            .run(ort::inputs![self.input_name.as_str() => tensor])
            .map_err(|e| anyhow!("inference: {e}"))?;
        let mut raw = Vec::new();
        for i in 0..outputs.len() {
            let (shape, data) = outputs[i].try_extract_tensor::<f32>().map_err(|e| anyhow!("model output: {e}"))?;
            raw.push(Output { shape: shape.iter().map(|d| *d as usize).collect(), data });
        }
        let mut d = decode(self.cfg.decoder, &raw, (w, h), self.cfg.class, min_confidence)?;
        let (fx, fy) = (n as f32 / w as f32, n as f32 / h as f32);
        for b in &mut d {
            (b.x, b.y, b.w, b.h) = (b.x * fx, b.y * fy, b.w * fx, b.h * fy);
        }
        Ok(nms(d, self.cfg.nms_iou))
    }

    fn takes_peak(&self) -> bool {
        self.channels == 2
    }
}

/// Where a detection is on the ground: its box centre back-projected through the virtual camera
/// onto the focal surface (mission ENU metres), `None` if the ray misses it.
pub fn geolocate(d: &Detection, view_pose: &CameraPose, pin: &Pinhole, surface: &FocalSurface) -> Option<Vector3<f64>> {
    let (u, v) = d.centre();
    let dir = view_pose.0.rotation * pin.ray(f64::from(u), f64::from(v));
    surface.intersect(&view_pose.position(), &dir)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn detections_few_frames_saw_are_dropped() {
        // 4 x 4 counts of a window of 10 frames: the left half seen by 10, the right by 4.
        let count: Vec<u16> = (0..16).map(|k| if k % 4 < 2 { 10 } else { 4 }).collect();
        let at = |x: f32| Detection { x, y: 1.0, w: 1.0, h: 1.0, confidence: 0.5 };
        let kept = supported_by(vec![at(0.2), at(2.2), at(0.9)], &count, 4, 10);
        assert_eq!(kept.iter().map(|d| d.x).collect::<Vec<_>>(), vec![0.2, 0.9], "the one centred at 2.7 px goes");
        // 5 of 10 frames is enough (half).
        let count5: Vec<u16> = count.iter().map(|c| (*c).min(5)).collect();
        assert_eq!(supported_by(vec![at(0.2)], &count5, 4, 10).len(), 1);
    }

    fn det(x: f32, y: f32, c: f32) -> Detection {
        Detection { x, y, w: 10.0, h: 10.0, confidence: c }
    }

    #[test]
    fn nms_keeps_the_best_of_overlapping_boxes_and_all_separate_ones() {
        let kept = nms(vec![det(0.0, 0.0, 0.5), det(2.0, 1.0, 0.9), det(40.0, 40.0, 0.3)], 0.45);
        assert_eq!(kept.len(), 2);
        assert_eq!(kept[0].confidence, 0.9);
        assert_eq!(kept[1].confidence, 0.3);
    }

    #[test]
    fn centernet_decodes_peaks_with_offset_and_size() {
        // 4x4 cells of stride 4 for a 16x16 input; one peak at cell (row 1, col 2).
        let mut t = vec![0.0f32; 5 * 16];
        let set = |t: &mut Vec<f32>, c: usize, r: usize, k: usize, v: f32| t[c * 16 + r * 4 + k] = v;
        set(&mut t, 0, 1, 2, 0.8);
        set(&mut t, 0, 1, 1, 0.6); // a lower neighbour, not a peak
        set(&mut t, 1, 1, 2, 6.0);
        set(&mut t, 2, 1, 2, 8.0);
        set(&mut t, 3, 1, 2, 0.5);
        set(&mut t, 4, 1, 2, 0.25);
        let d = decode(Decoder::Centernet, &[Output { shape: vec![1, 5, 4, 4], data: &t }], (16, 16), 0, 0.1).unwrap();
        assert_eq!(d.len(), 1);
        let (cx, cy) = d[0].centre();
        assert!((cx - 10.0).abs() < 1e-5 && (cy - 5.0).abs() < 1e-5, "{:?}", d[0]);
        assert_eq!((d[0].w, d[0].h), (6.0, 8.0));
    }

    #[test]
    fn noisy_outputs_keep_only_the_best_candidates() {
        let (rows, cols) = (64, 64);
        let mut t = vec![0.0f32; 5 * rows * cols];
        // A peak in every second cell of every second row: 1024 local maxima.
        let mut peaks = Vec::new();
        for r in 0..rows {
            for k in 0..cols {
                let v = if r % 2 == 0 && k % 2 == 0 { 0.2 + (r * cols + k) as f32 * 1e-5 } else { 0.1 };
                if v > 0.15 {
                    peaks.push(v);
                }
                t[r * cols + k] = v;
            }
        }
        peaks.sort_by(|a, b| b.total_cmp(a));
        let d = decode(Decoder::Centernet, &[Output { shape: vec![1, 5, rows, cols], data: &t }], (256, 256), 0, 0.05)
            .unwrap();
        assert_eq!(d.len(), MAX_CANDIDATES);
        let lowest = d.iter().map(|x| x.confidence).fold(f32::INFINITY, f32::min);
        assert_eq!(lowest, peaks[MAX_CANDIDATES - 1], "kept the best {MAX_CANDIDATES} of {}", peaks.len());
    }

    #[test]
    fn yolo_decoders_read_their_layouts() {
        // YOLOv4: two boxes, two classes; person = class 1.
        let boxes = [0.1f32, 0.2, 0.3, 0.4, 0.5, 0.5, 0.6, 0.7];
        let confs = [0.9f32, 0.05, 0.2, 0.7];
        let outs = [Output { shape: vec![1, 2, 1, 4], data: &boxes }, Output { shape: vec![1, 2, 2], data: &confs }];
        let d = decode(Decoder::Yolov4, &outs, (100, 200), 1, 0.1).unwrap();
        assert_eq!(d.len(), 1);
        assert!((d[0].x - 50.0).abs() < 1e-4 && (d[0].y - 100.0).abs() < 1e-4);
        assert!((d[0].w - 10.0).abs() < 1e-4 && (d[0].h - 40.0).abs() < 1e-4);
        // YOLOv8: [1, 4 + 1, 3 anchors], cx cy w h rows.
        let v8 = [10.0f32, 20.0, 30.0, 5.0, 5.0, 5.0, 4.0, 4.0, 4.0, 6.0, 6.0, 6.0, 0.05, 0.5, 0.95];
        let d = decode(Decoder::Yolov8, &[Output { shape: vec![1, 5, 3], data: &v8 }], (64, 64), 0, 0.1).unwrap();
        assert_eq!(d.len(), 2);
        assert_eq!((d[1].x, d[1].y, d[1].w, d[1].h), (28.0, 2.0, 4.0, 6.0));
        // Wrong layouts are errors, not garbage.
        assert!(decode(Decoder::Yolov8, &[Output { shape: vec![1, 5, 3], data: &v8 }], (64, 64), 3, 0.1).is_err());
        assert!(decode(Decoder::Centernet, &[Output { shape: vec![1, 5, 3], data: &v8 }], (64, 64), 0, 0.1).is_err());
    }

    #[test]
    fn geolocation_lands_under_the_nadir_camera() {
        let pose = CameraPose::nadir(Vector3::new(10.0, 20.0, 35.0), 0.0, 0.0, 0.0);
        let pin = Pinhole::FLIR_VUE_PRO;
        let d = Detection { x: 250.0, y: 250.0, w: 12.0, h: 12.0, confidence: 0.9 };
        let p = geolocate(&d, &pose, &pin, &FocalSurface::Plane(0.0)).unwrap();
        assert!((p - Vector3::new(10.0, 20.0, 0.0)).norm() < 1e-6, "{p}");
        // Right in the image is east at heading 0; down in the image is south.
        let d = Detection { x: 400.0, y: 250.0, ..d };
        let p = geolocate(&d, &pose, &pin, &FocalSurface::Plane(0.0)).unwrap();
        assert!(p.x > 10.0 + 5.0 && (p.y - 20.0).abs() < 1e-6, "{p}");
    }
}
