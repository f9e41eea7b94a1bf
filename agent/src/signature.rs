//! The thermal signature check: a second look at each detection, at how warm the thing in its
//! box showed itself through the gaps of the canopy.
//!
//! The integral is a mean over the window's frames, so an occluded object's contrast is
//! diluted by the fraction of frames that saw it: a person seen in a tenth of the frames and
//! a warm rock seen in a fifth look alike to the detector. The window's peak image
//! ([`crate::integrate::peak_into`]: per pixel the warmest sample of any frame) undoes that
//! dilution: it holds the object's own surface temperature wherever one frame saw it
//! unoccluded. Persons' surfaces (clothes and skin, 18-37 °C) are warmer above the ground than
//! warm rocks, stumps and sunlit ground, so the peak contrast tells them apart where the
//! integral cannot (on the held-out simulated set at N = 30, the area under the ROC curve of
//! persons against distractors is 0.90 for the peak contrast and 0.61 for the integral's).
//!
//! The shipped detector takes the peak image as its second input channel ([`Signature::channel`]),
//! and the check reads it once more per detection.
//!
//! A detection's confidence is rescored by a logistic model of "a person" on the detector's
//! confidence (as a logit) and the peak contrast in kelvin, fitted on simulated training
//! integrals by `aos-agent eval --fit-signature` ([`fit`]). The check needs the camera's
//! counts per kelvin; for a camera without a known scale it is off and confidences pass
//! through unchanged.
//!
//! Where the camera also knows its count of 0 °C (a camera radiometric in absolute terms, and
//! the simulator's), each frame's level (what per-frame normalisation took out of it) turns
//! the box's warmest part into °C, and the check adds a term in it
//! ([`SignatureModel::shipped_absolute`], `eval --fit-signature --absolute`): a rock warmed
//! 10 K above frozen ground is at 5 °C, a person 10 K above a summer forest floor at 30 °C.
//! On the held-out set it took AP at N = 30 from 91.8 to 92.2 % and overall from 84.9 to
//! 85.6 %, and the false positives at 10 % from 535 to 436 (warm rocks 199 to 154, stumps 169
//! to 132). How much it is worth rests on the simulator's persons, whose warmest surfaces
//! are 20-39 °C. The fitted term rises over 12-24 °C and is about flat below, so it lowers a
//! person in colder clothing but does not drop one: at the detector's 0.6 and a contrast of
//! 15 K, a box at 10 °C scores 0.66 (25 °C: 0.95; without the term: 0.92), far above the 10 %
//! threshold. It is robust to the camera's absolute error: levels off by ±4 K moved AP at N =
//! 30 by at most 0.1 point (a refit of the same model in Python on the detections' figures).
//!
//! Last, the shape term ([`SignatureModel::shape`], a [`Perceptron`]) reads how the warm part
//! lies in the box ([`Shape`]: its spikes, extent and elongation, the box's size): a rock or a
//! stump is one compact, evenly warm blob, a person seen through gaps an elongated or broken
//! one. Its output is added to the linear logit; `models/check.py` trains it, with the linear
//! part fixed, on detections that `aos-agent eval --dump-detections` writes from scenes of
//! their own. On the held-out set it took AP at N = 30 from 92.2 to 93.1 %, overall from 85.6
//! to 87.4 %, and the false positives at 10 % from 436 to 282 (warm rocks 154 to 86, stumps
//! 132 to 46); on the linear part's own training scenes, overall from 85.6 to 86.4 %; on a
//! second held-out set (seed 2000) at N = 30 from 91.2 to 92.0 %, overall from 84.8 to 86.5 %;
//! on a third (seed 3000) at N = 30 90.7 to 90.6 %, overall 83.1 to 84.0 %.
//! The example figures above are the linear part's.

use crate::detect::Detection;
use crate::integrate::Integral;
use anyhow::{Context, Result, anyhow, bail};
use argmin::core::{CostFunction, Executor, Gradient};
use argmin::solver::linesearch::MoreThuenteLineSearch;
use argmin::solver::quasinewton::LBFGS;
use serde::{Deserialize, Serialize};

/// The detector's lowest confidence handed to the check: it can raise a detection the
/// detector gave little, so it should see them all.
pub const DETECTOR_FLOOR: f32 = 0.01;

/// The share of a box's peak pixels below its contrast: the warmest 5 % are what was seen
/// unoccluded, without the single hottest pixel's noise.
const BOX_QUANTILE: f32 = 0.95;

/// A window's peak image in kelvin above the frames' means, and the scene's level in it.
#[derive(Debug, Clone)]
pub struct Signature {
    size: u32,
    kelvin: Vec<f32>,
    /// Median of the valid peak pixels: the scene's own warmest-sample level (canopy, ground).
    scene_k: f32,
    /// The frames' mean in °C, where the camera is radiometric in absolute terms
    /// ([`Signature::with_level`]).
    level_c: Option<f32>,
}

impl Signature {
    /// From a peak image in the frames' units and the camera's `counts_per_k`; `None` when no
    /// pixel is valid or the scale is not a positive number.
    pub fn new(peak: &Integral, counts_per_k: f32) -> Option<Signature> {
        if !(counts_per_k.is_finite() && counts_per_k > 0.0) {
            return None;
        }
        Signature::from_kelvin(
            peak.size,
            peak.values
                .iter()
                .zip(&peak.count)
                .map(|(v, c)| if *c > 0 { *v / counts_per_k } else { f32::NAN })
                .collect(),
        )
    }

    /// From `size` x `size` kelvin values, NaN where invalid (as a data set stores them).
    pub fn from_kelvin(size: u32, kelvin: Vec<f32>) -> Option<Signature> {
        let mut valid: Vec<f32> = kelvin.iter().copied().filter(|v| v.is_finite()).collect();
        if valid.is_empty() || kelvin.len() != size as usize * size as usize {
            return None;
        }
        let mid = valid.len() / 2;
        let scene_k = *valid.select_nth_unstable_by(mid, f32::total_cmp).1;
        Some(Signature { size, kelvin, scene_k, level_c: None })
    }

    /// The same with the window's level, where known: the mean in °C over its frames of what
    /// per-frame normalisation took out of each, so that [`Signature::measure`] gives the
    /// box's absolute peak.
    pub fn with_level(self, level_c: Option<f32>) -> Signature {
        Signature { level_c: level_c.filter(|l| l.is_finite()), ..self }
    }

    /// What the check measures of `d`: its contrast, how its warm part lies in the box and,
    /// where the level is known, the box's warmest part in °C; `None` when no valid pixel lies
    /// in the box.
    pub fn measure(&self, d: &Detection) -> Option<Measured> {
        let n = self.size as usize;
        let span = |a: f32, len: f32| {
            let lo = a.floor().clamp(0.0, n as f32) as usize;
            let hi = (a + len).ceil().clamp(0.0, n as f32) as usize;
            lo..hi.max(lo)
        };
        let (xs, ys) = (span(d.x, d.w), span(d.y, d.h));
        let pixels = xs.len() * ys.len();
        let row = |r: usize| &self.kelvin[r * n + xs.start..r * n + xs.end];
        let mut v: Vec<f32> = Vec::with_capacity(pixels);
        for r in ys.clone() {
            v.extend(row(r).iter().map(|k| k - self.scene_k).filter(|k| k.is_finite()));
        }
        if v.is_empty() {
            return None;
        }
        let max_k = v.iter().copied().fold(f32::MIN, f32::max);
        let mut quantile = |q: f32| {
            let at = ((v.len() - 1) as f32 * q).round() as usize;
            *v.select_nth_unstable_by(at, f32::total_cmp).1
        };
        let (contrast_k, median_k) = (quantile(BOX_QUANTILE), quantile(0.5));
        // The warm part's moments, in a second pass (NaN is never warm).
        let mut warm = Moments::default();
        let (x0, y0) = (xs.start, ys.start);
        for r in ys {
            for (c, k) in xs.clone().zip(row(r)) {
                if k - self.scene_k > 0.5 * contrast_k {
                    warm.add((c - x0) as f64, (r - y0) as f64);
                }
            }
        }
        let shape = Shape {
            spike_k: max_k - contrast_k,
            median_k,
            warm_px: warm.n as f32,
            warm_fraction: warm.n as f32 / pixels as f32,
            elongation: warm.elongation(),
            w_px: d.w,
            h_px: d.h,
        };
        Some(Measured { contrast_k, peak_c: self.level_c.map(|l| contrast_k + self.scene_k + l), shape })
    }

    /// The peak image as a detector's second input channel: kelvin above the scene's level
    /// over [`PEAK_SCALE_K`], clipped to [`PEAK_CLIP`], 0 where invalid. It must match
    /// `peak_channel` in `models/train.py`, which trains on the same from a set's peak PNGs.
    pub fn channel(&self) -> Vec<f32> {
        self.kelvin
            .iter()
            .map(
                |k| {
                    if k.is_finite() {
                        ((k - self.scene_k) / PEAK_SCALE_K).clamp(PEAK_CLIP.0, PEAK_CLIP.1)
                    } else {
                        0.0
                    }
                },
            )
            .collect()
    }
}

/// Detects persons in a window's `integral` of `frames` frames as flight, replay and the F6
/// evaluation do: the peak channel from `sig` where the detector takes one, the support rule,
/// then the check `model` where given (from [`DETECTOR_FLOOR`], since it can raise what the
/// detector gave little); returns detections from `min_confidence`.
pub fn detect_window(
    det: &mut dyn crate::detect::Detector,
    integral: &Integral,
    frames: usize,
    sig: Option<&Signature>,
    model: Option<&SignatureModel>,
    min_confidence: f32,
) -> Result<Vec<Detection>> {
    let floor = if model.is_some() { DETECTOR_FLOOR.min(min_confidence) } else { min_confidence };
    let channel = sig.filter(|_| det.takes_peak()).map(Signature::channel);
    let found = det.detect_with_peak(&integral.normalised(), channel.as_deref(), integral.size, floor)?;
    let found = crate::detect::supported(found, integral, frames);
    Ok(match model {
        Some(m) => m.check_if(found, sig, min_confidence),
        None => found,
    })
}

/// Kelvin per unit of the peak channel ([`Signature::channel`]): persons' peak contrasts
/// (10-40 K) land at 0.5-2.
pub const PEAK_SCALE_K: f32 = 20.0;

/// The peak channel's range: -20..+60 K about the scene, so a fire or an engine does not
/// dominate the network's input.
pub const PEAK_CLIP: (f32, f32) = (-1.0, 3.0);

/// The logistic rescoring: confidence' = sigmoid(`w_conf` logit(confidence) + f(contrast) +
/// `bias`), where f is piecewise linear in the contrast: `w_kelvin[0]` k + sum over i of
/// `w_kelvin[i + 1]` max(k - `knots_k[i]`, 0). The knots let persons' contrasts (mostly
/// above 12 K) rank over those of rocks and stumps (6-14 K) by more than over the background.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SignatureModel {
    pub w_conf: f64,
    pub knots_k: Vec<f64>,
    pub w_kelvin: Vec<f64>,
    /// The absolute term, empty in a model without it: g(t) piecewise linear in the box's
    /// warmest part in °C ([`Measured::peak_c`]), `w_celsius[0]` t + sum over i of
    /// `w_celsius[i + 1]` max(t - `knots_c[i]`, 0), added to the logit.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub knots_c: Vec<f64>,
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub w_celsius: Vec<f64>,
    pub bias: f64,
    /// The shape term, absent in a model without it: a small perceptron over the detection's
    /// confidence, contrast, absolute peak (where it takes one) and [`Shape`], whose output is
    /// added to the logit. Trained on top of the linear part by `models/check.py`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub shape: Option<Perceptron>,
}

/// What a [`Perceptron`] may read of a detection, by name: logit(confidence), the contrast, the
/// absolute peak (°C, which needs the camera's level), then the fields of [`Shape`] (the box's
/// sizes as their logarithms).
pub const SHAPE_INPUTS: [&str; 10] =
    ["logit", "contrast_k", "peak_c", "spike_k", "median_k", "warm_px", "warm_fraction", "elongation", "ln_w", "ln_h"];

/// A small fully connected network with ReLU between its layers, on standardised inputs
/// named from [`SHAPE_INPUTS`]; one output, a logit. Its few hundred weights are evaluated as
/// a dot product per unit: an inference session for them would cost more than the arithmetic.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Perceptron {
    pub inputs: Vec<String>,
    /// Subtracted from each input, then divided by `scale`.
    pub mean: Vec<f64>,
    pub scale: Vec<f64>,
    pub layers: Vec<Dense>,
}

/// One layer: `weights[o][i]` from input i to output o, and each output's bias.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Dense {
    pub weights: Vec<Vec<f64>>,
    pub bias: Vec<f64>,
}

impl Perceptron {
    /// Whether it reads the absolute peak, which needs the camera's level.
    pub fn needs_level(&self) -> bool {
        self.inputs.iter().any(|i| i == "peak_c")
    }

    /// The value of input `name` for a detection of `confidence` measured `m`; `None` for
    /// the absolute peak where `m` has none.
    pub fn input(name: &str, confidence: f32, m: &Measured) -> Option<f64> {
        let s = &m.shape;
        Some(match name {
            "logit" => logit(confidence),
            "contrast_k" => f64::from(m.contrast_k),
            "peak_c" => f64::from(m.peak_c?),
            "spike_k" => f64::from(s.spike_k),
            "median_k" => f64::from(s.median_k),
            "warm_px" => f64::from(s.warm_px),
            "warm_fraction" => f64::from(s.warm_fraction),
            "elongation" => f64::from(s.elongation),
            "ln_w" => f64::from(s.w_px.max(1e-3)).ln(),
            "ln_h" => f64::from(s.h_px.max(1e-3)).ln(),
            _ => return None,
        })
    }

    /// The network's output (a logit) for one detection; `None` where an input is missing.
    pub fn logit(&self, confidence: f32, m: &Measured) -> Option<f64> {
        let mut x = Vec::with_capacity(self.inputs.len());
        for ((name, mean), scale) in self.inputs.iter().zip(&self.mean).zip(&self.scale) {
            x.push((Perceptron::input(name, confidence, m)? - mean) / scale);
        }
        for (i, layer) in self.layers.iter().enumerate() {
            let last = i + 1 == self.layers.len();
            x = layer
                .weights
                .iter()
                .zip(&layer.bias)
                .map(|(row, b)| {
                    let y = row.iter().zip(&x).map(|(w, v)| w * v).sum::<f64>() + b;
                    if last { y } else { y.max(0.0) }
                })
                .collect();
        }
        x.first().copied()
    }

    fn check_shape(&self) -> Result<()> {
        if let Some(bad) = self.inputs.iter().find(|i| !SHAPE_INPUTS.contains(&i.as_str())) {
            bail!("the shape term reads {bad:?}, which is none of {SHAPE_INPUTS:?}");
        }
        let n = self.inputs.len();
        if n == 0 || self.mean.len() != n || self.scale.len() != n {
            bail!("the shape term needs a mean and a scale for each of its {n} inputs");
        }
        if self.scale.iter().any(|s| *s <= 0.0) {
            bail!("the shape term's input scales must be positive");
        }
        let mut width = n;
        for (i, l) in self.layers.iter().enumerate() {
            if l.weights.is_empty() || l.weights.len() != l.bias.len() || l.weights.iter().any(|r| r.len() != width) {
                bail!("the shape term's layer {i} does not take {width} inputs to one output per bias");
            }
            width = l.bias.len();
        }
        if self.layers.is_empty() || width != 1 {
            bail!("the shape term's last layer must give one output");
        }
        let all = self
            .mean
            .iter()
            .chain(&self.scale)
            .chain(self.layers.iter().flat_map(|l| l.weights.iter().flatten().chain(&l.bias)));
        if !all.copied().all(f64::is_finite) {
            bail!("the shape term's weights must be finite numbers");
        }
        Ok(())
    }
}

/// The knots of a fitted model, kelvin.
pub const KNOTS_K: [f64; 3] = [6.0, 12.0, 18.0];

/// The knots of a fitted model's absolute term, °C: about where clothed persons' warmest
/// surfaces begin (the simulator draws them from 18 °C) and where sun-warmed rocks end.
pub const KNOTS_C: [f64; 3] = [12.0, 18.0, 24.0];

/// What the check measures of one detection: its peak contrast in kelvin above the scene,
/// where the camera's level is known the box's warmest part in °C, and the shape of its warm
/// part.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Measured {
    pub contrast_k: f32,
    pub peak_c: Option<f32>,
    pub shape: Shape,
}

/// How the warm part of a box lies in the peak image: what the check's shape term
/// ([`Perceptron`]) reads beside the contrast. A warm rock or a stump is one compact,
/// evenly warm blob; a person seen through gaps is an elongated or broken one with warmer
/// spots (face, hands), and the box the detector drew says how large it thought it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Shape {
    /// The box's warmest pixel above its contrast (its 95th percentile), K.
    pub spike_k: f32,
    /// The box's median above the scene, K.
    pub median_k: f32,
    /// Pixels warmer than half the contrast above the scene: the warm part.
    pub warm_px: f32,
    /// Those as a share of the box's pixels, invalid ones included.
    pub warm_fraction: f32,
    /// The warm part's principal axes' ratio (`elongation`): 1 for a disc.
    pub elongation: f32,
    /// The box's width and height, pixels.
    pub w_px: f32,
    pub h_px: f32,
}

/// Running sums of points (pixel centres, relative to the box's corner), for their
/// [`Moments::elongation`].
#[derive(Debug, Default, Clone, Copy)]
struct Moments {
    n: u32,
    sx: f64,
    sy: f64,
    sxx: f64,
    syy: f64,
    sxy: f64,
}

impl Moments {
    fn add(&mut self, x: f64, y: f64) {
        self.n += 1;
        (self.sx, self.sy) = (self.sx + x, self.sy + y);
        (self.sxx, self.syy, self.sxy) = (self.sxx + x * x, self.syy + y * y, self.sxy + x * y);
    }

    /// The ratio of the points' principal standard deviations, each variance softened by
    /// 0.1 px² so that a line of pixels stays finite: 1 for a disc, about 3.4 for a lying
    /// person seen whole; 1 for fewer than three points. The eigenvalues come from nalgebra's
    /// symmetric eigendecomposition of the sample covariance.
    fn elongation(&self) -> f32 {
        if self.n < 3 {
            return 1.0;
        }
        let n = f64::from(self.n);
        let c = |sab: f64, sa: f64, sb: f64| (sab - sa * sb / n) / (n - 1.0);
        let (cxx, cyy, cxy) =
            (c(self.sxx, self.sx, self.sx), c(self.syy, self.sy, self.sy), c(self.sxy, self.sx, self.sy));
        let ev = nalgebra::Matrix2::new(cxx, cxy, cxy, cyy).symmetric_eigenvalues();
        let (lo, hi) = (ev.min(), ev.max());
        ((hi.max(0.0) + 0.1) / (lo.max(0.0) + 0.1)).sqrt() as f32
    }
}

/// Logit of a confidence, kept finite at 0 and 1.
fn logit(c: f32) -> f64 {
    let c = f64::from(c).clamp(1e-4, 1.0 - 1e-4);
    (c / (1.0 - c)).ln()
}

/// A value and its hinges at `knots`.
fn hinged(v: f32, knots: &[f64]) -> impl Iterator<Item = f64> + '_ {
    let v = f64::from(v);
    std::iter::once(v).chain(knots.iter().map(move |t| (v - t).max(0.0)))
}

/// The model's inputs of one detection: logit(confidence), the contrast and its hinges at
/// `knots_k`, the absolute peak and its hinges at `knots_c` where `peak_c` is given, and 1 for
/// the bias.
fn features(confidence: f32, contrast_k: f32, knots_k: &[f64], peak_c: Option<(f32, &[f64])>) -> Vec<f64> {
    let mut x = vec![logit(confidence)];
    x.extend(hinged(contrast_k, knots_k));
    if let Some((t, knots_c)) = peak_c {
        x.extend(hinged(t, knots_c));
    }
    x.push(1.0);
    x
}

impl SignatureModel {
    /// The check shipped for the shipped detector (`models/person-centernet.onnx`), without
    /// the absolute term (`models/check-relative.json`): the linear part fitted by `aos-agent
    /// eval --dataset FIT --fit-signature` on `aos-agent dataset --scenes 300 --seed
    /// 2` (training scenes, not the held-out set of seed 1000), the shape term trained on top
    /// of it by `models/check.py`; see the model card.
    pub fn shipped() -> SignatureModel {
        SignatureModel::parse_shipped(include_str!("../../models/check-relative.json"), "check-relative.json")
    }

    /// With the absolute term, for a camera that gives each frame's level
    /// ([`Signature::with_level`]; `models/check-absolute.json`): the linear part fitted by
    /// `aos-agent eval --dataset FIT --fit-signature --absolute` on the same set as
    /// [`SignatureModel::shipped`], built with the levels kept, and its own shape term; see
    /// the model card.
    pub fn shipped_absolute() -> SignatureModel {
        SignatureModel::parse_shipped(include_str!("../../models/check-absolute.json"), "check-absolute.json")
    }

    /// A model file built into the binary; the unit tests parse both, so a broken one fails
    /// `cargo test`, not a flight.
    fn parse_shipped(json: &str, name: &str) -> SignatureModel {
        let m: SignatureModel = serde_json::from_str(json).unwrap_or_else(|e| panic!("models/{name}: {e}"));
        m.check_shape().unwrap_or_else(|e| panic!("models/{name}: {e}"));
        m
    }

    /// The model of weights `w` as [`features`] orders them, with an absolute term where
    /// `knots_c` is not empty.
    fn from_weights(w: &[f64], knots_k: &[f64], knots_c: &[f64]) -> SignatureModel {
        let (n, k) = (w.len(), knots_k.len() + 1);
        let w_celsius = if knots_c.is_empty() { Vec::new() } else { w[1 + k..n - 1].to_vec() };
        SignatureModel {
            w_conf: w[0],
            knots_k: knots_k.to_vec(),
            w_kelvin: w[1..1 + k].to_vec(),
            knots_c: knots_c.to_vec(),
            w_celsius,
            bias: w[n - 1],
            shape: None,
        }
    }

    /// Whether the model has the absolute term (or a shape term reading the absolute peak),
    /// which needs the camera's level.
    pub fn needs_level(&self) -> bool {
        !self.w_celsius.is_empty() || self.shape.as_ref().is_some_and(Perceptron::needs_level)
    }

    fn check_shape(&self) -> Result<()> {
        if self.w_kelvin.len() != self.knots_k.len() + 1 {
            bail!(
                "a signature model needs one kelvin weight more than knots ({} and {})",
                self.w_kelvin.len(),
                self.knots_k.len()
            );
        }
        if !(self.w_celsius.is_empty() && self.knots_c.is_empty()) && self.w_celsius.len() != self.knots_c.len() + 1 {
            bail!(
                "a signature model's absolute term needs one weight more than knots ({} and {})",
                self.w_celsius.len(),
                self.knots_c.len()
            );
        }
        let all = [self.w_conf, self.bias]
            .into_iter()
            .chain(self.w_kelvin.iter().copied())
            .chain(self.knots_k.iter().copied())
            .chain(self.w_celsius.iter().copied())
            .chain(self.knots_c.iter().copied());
        if !all.clone().all(f64::is_finite) {
            bail!("the signature model's weights and knots must be finite numbers");
        }
        if let Some(p) = &self.shape {
            p.check_shape()?;
        }
        Ok(())
    }

    /// Reads a model as `aos-agent eval --fit-signature` prints it (JSON).
    pub fn load(path: &std::path::Path) -> Result<SignatureModel> {
        let text = std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
        let m: SignatureModel = serde_json::from_str(&text)
            .with_context(|| format!("{} is not a signature model (as --fit-signature prints)", path.display()))?;
        m.check_shape().with_context(|| path.display().to_string())?;
        Ok(m)
    }

    /// The linear part's logit: confidence, contrast and, in a model with the absolute term,
    /// the absolute peak; `None` where the model has that term and `m` no absolute peak.
    pub fn linear_logit(&self, confidence: f32, m: &Measured) -> Option<f64> {
        let abs = match (self.w_celsius.is_empty(), m.peak_c) {
            (true, _) => None,
            (false, Some(t)) => Some((t, &self.knots_c[..])),
            (false, None) => return None,
        };
        let x = features(confidence, m.contrast_k, &self.knots_k, abs);
        // `w_celsius` is empty in a model without the term, where `abs` is None.
        let w = std::iter::once(self.w_conf)
            .chain(self.w_kelvin.iter().copied())
            .chain(self.w_celsius.iter().copied())
            .chain([self.bias]);
        Some(x.iter().zip(w).map(|(x, w)| x * w).sum())
    }

    /// The rescored confidence: the linear part and the shape term, where the model has one;
    /// `None` where the model needs the absolute peak and `m` has none.
    pub fn rescore(&self, confidence: f32, m: Measured) -> Option<f32> {
        let mut z = self.linear_logit(confidence, &m)?;
        if let Some(p) = &self.shape {
            z += p.logit(confidence, &m)?;
        }
        Some((1.0 / (1.0 + (-z).exp())) as f32)
    }

    /// Rescores `dets` by their contrast in `sig` (and their absolute peak, for a model with
    /// that term), best first; a detection with no valid peak pixel keeps its confidence, as
    /// does every one where the model needs the level and `sig` has none (flight and `eval`
    /// refuse that pairing before they start). Those below `min_confidence` are dropped.
    pub fn check(&self, dets: Vec<Detection>, sig: &Signature, min_confidence: f32) -> Vec<Detection> {
        let mut out: Vec<Detection> = dets
            .into_iter()
            .map(|d| match sig.measure(&d).and_then(|m| self.rescore(d.confidence, m)) {
                Some(c) => Detection { confidence: c, ..d },
                None => d,
            })
            .filter(|d| d.confidence >= min_confidence)
            .collect();
        out.sort_by(|a, b| b.confidence.total_cmp(&a.confidence));
        out
    }

    /// [`SignatureModel::check`] where there is a [`Signature`]; without one the detector's
    /// confidences stand, held to `min_confidence` all the same.
    pub fn check_if(&self, dets: Vec<Detection>, sig: Option<&Signature>, min_confidence: f32) -> Vec<Detection> {
        match sig {
            Some(sig) => self.check(dets, sig, min_confidence),
            None => dets.into_iter().filter(|d| d.confidence >= min_confidence).collect(),
        }
    }
}

/// Mean log-loss of logistic weights over detections' [`features`] and whether each is a
/// person, with its gradient.
struct LogLoss {
    x: Vec<Vec<f64>>,
    y: Vec<bool>,
}

impl LogLoss {
    fn probabilities<'a>(&'a self, w: &'a [f64]) -> impl Iterator<Item = (f64, &'a Vec<f64>, bool)> + 'a {
        self.x.iter().zip(&self.y).map(move |(x, y)| {
            let z: f64 = x.iter().zip(w).map(|(a, b)| a * b).sum();
            (1.0 / (1.0 + (-z).exp()), x, *y)
        })
    }
}

impl CostFunction for LogLoss {
    type Param = Vec<f64>;
    type Output = f64;
    fn cost(&self, w: &Vec<f64>) -> Result<f64, argmin::core::Error> {
        let sum: f64 =
            self.probabilities(w).map(|(p, _, y)| -(if y { p } else { 1.0 - p }).clamp(1e-12, 1.0).ln()).sum();
        Ok(sum / self.y.len() as f64)
    }
}

impl Gradient for LogLoss {
    type Param = Vec<f64>;
    type Gradient = Vec<f64>;
    fn gradient(&self, w: &Vec<f64>) -> Result<Vec<f64>, argmin::core::Error> {
        let mut g = vec![0.0; w.len()];
        for (p, x, y) in self.probabilities(w) {
            let r = p - f64::from(u8::from(y));
            g.iter_mut().zip(x).for_each(|(g, x)| *g += r * x);
        }
        let n = self.y.len() as f64;
        Ok(g.into_iter().map(|g| g / n).collect())
    }
}

/// Fits the rescoring, with its hinges at [`KNOTS_K`] (and, with `absolute`, the absolute
/// term with its hinges at [`KNOTS_C`]), by maximum likelihood (logistic regression by
/// argmin's L-BFGS) on detections (confidence, what the check measured, is a person); starts
/// from the identity (confidence unchanged). Needs both kinds, and with `absolute` every
/// detection's absolute peak.
pub fn fit(samples: &[(f32, Measured, bool)], absolute: bool) -> Result<SignatureModel> {
    if absolute && samples.iter().any(|s| s.1.peak_c.is_none()) {
        bail!("fitting the absolute term needs every detection's peak in °C (the window's level)");
    }
    let knots_c: &[f64] = if absolute { &KNOTS_C } else { &[] };
    let persons = samples.iter().filter(|s| s.2).count();
    if persons == 0 || persons == samples.len() {
        return Err(anyhow!(
            "fitting the signature check needs detections of persons and of other things ({persons} of {} are persons)",
            samples.len()
        ));
    }
    let loss = LogLoss {
        x: samples
            .iter()
            .map(|(c, m, _)| features(*c, m.contrast_k, &KNOTS_K, m.peak_c.filter(|_| absolute).map(|t| (t, knots_c))))
            .collect(),
        y: samples.iter().map(|s| s.2).collect(),
    };
    let mut start = vec![0.0; loss.x[0].len()];
    start[0] = 1.0;
    let solver = LBFGS::new(MoreThuenteLineSearch::new(), 7)
        .with_tolerance_grad(1e-9)
        .map_err(|e| anyhow!("{e}"))?
        .with_tolerance_cost(1e-12)
        .map_err(|e| anyhow!("{e}"))?;
    let r = Executor::new(loss, solver)
        .configure(|s| s.param(start).max_iters(500))
        .run()
        .map_err(|e| anyhow!("fitting the signature check: {e}"))?;
    let w = r.state.best_param.ok_or_else(|| anyhow!("the fit found no parameters"))?;
    let m = SignatureModel::from_weights(&w, &KNOTS_K, knots_c);
    m.check_shape()?;
    Ok(m)
}

#[cfg(test)]
mod tests {
    use super::*;

    impl Shape {
        /// A shape for the tests of the linear part, which does not read it.
        fn unknown() -> Shape {
            Shape {
                spike_k: 0.0,
                median_k: 0.0,
                warm_px: 0.0,
                warm_fraction: 0.0,
                elongation: 1.0,
                w_px: 1.0,
                h_px: 1.0,
            }
        }
    }

    fn at(x: f32, y: f32, c: f32) -> Detection {
        Detection { x, y, w: 4.0, h: 4.0, confidence: c }
    }

    #[test]
    fn contrast_is_the_warm_part_of_the_box_above_the_scene() {
        // The box's 95th percentile above the scene, as `measure` gives it.
        // A 20 x 20 scene at 1 K with a 4 x 4 object at 21 K; a third of the image invalid.
        let mut k = vec![1.0f32; 400];
        for r in 8..12 {
            for c in 8..12 {
                k[r * 20 + c] = 21.0;
            }
        }
        k[300..].fill(f32::NAN);
        let s = Signature::from_kelvin(20, k).unwrap();
        assert_eq!(s.measure(&at(8.0, 8.0, 0.5)).map(|m| m.contrast_k), Some(20.0));
        // Half on the object: its warm part still counts.
        assert_eq!(s.measure(&at(10.0, 6.0, 0.5)).map(|m| m.contrast_k), Some(20.0));
        assert_eq!(s.measure(&at(0.0, 0.0, 0.5)).map(|m| m.contrast_k), Some(0.0));
        // Only invalid pixels, or outside the image.
        assert_eq!(s.measure(&at(5.0, 16.0, 0.5)).map(|m| m.contrast_k), None);
        assert_eq!(s.measure(&at(30.0, 2.0, 0.5)).map(|m| m.contrast_k), None);
        assert!(Signature::from_kelvin(20, vec![f32::NAN; 400]).is_none());
        assert!(Signature::from_kelvin(21, vec![0.0; 400]).is_none());
        let peak = Integral { size: 2, values: vec![8.0, 16.0, 80.0, 0.0], count: vec![1, 1, 1, 0] };
        let s = Signature::new(&peak, 8.0).unwrap();
        assert_eq!(
            s.measure(&Detection { x: 0.0, y: 1.0, w: 1.0, h: 1.0, confidence: 0.5 }).map(|m| m.contrast_k),
            Some(8.0)
        );
        assert!(Signature::new(&peak, 0.0).is_none());
        // As a detector's input: kelvin above the scene's median over 20 K, clipped, 0 where
        // invalid. The median of 1, 2, 10 K is 2 K.
        assert_eq!(s.channel(), vec![-0.05, 0.0, 0.4, 0.0]);
        let hot = Integral { size: 2, values: vec![0.0, 0.0, 8000.0, -8000.0], count: vec![1; 4] };
        assert_eq!(Signature::new(&hot, 8.0).unwrap().channel(), vec![0.0, 0.0, PEAK_CLIP.1, PEAK_CLIP.0]);
    }

    #[test]
    fn the_fit_learns_that_warm_boxes_are_persons() {
        // Persons at 15-30 K, others at 4-12 K, the detector's confidence alike for both.
        let rel = |k: f32| Measured { contrast_k: k, peak_c: None, shape: Shape::unknown() };
        let mut samples = Vec::new();
        for i in 0..200 {
            let c = 0.1 + 0.8 * ((i * 37) % 100) as f32 / 100.0;
            samples.push((c, rel(15.0 + (i % 16) as f32), true));
            samples.push((c, rel(4.0 + (i % 9) as f32), false));
        }
        let m = fit(&samples, false).unwrap();
        assert!(!m.needs_level());
        let r = |c: f32, k: f32| m.rescore(c, rel(k)).unwrap();
        assert!(r(0.5, 20.0) > r(0.5, 8.0) + 0.5, "{m:?}");
        let (person, rock) = (r(0.3, 20.0), r(0.6, 8.0));
        assert!(person > 0.9 && rock < 0.1, "{person} {rock}");
        // Rescoring ranks them so and drops what falls below the floor.
        let mut k = vec![0.0f32; 400];
        k[..2].fill(20.0);
        k[15..17].fill(8.0);
        let s = Signature::from_kelvin(20, k).unwrap();
        let out = m.check(vec![at(14.0, 0.0, 0.6), at(0.0, 0.0, 0.3)], &s, 0.05);
        assert_eq!(out.len(), 1);
        assert_eq!((out[0].x, out[0].y), (0.0, 0.0));
        assert!(fit(&samples.iter().filter(|s| s.2).copied().collect::<Vec<_>>(), false).is_err());
        // The absolute term needs every detection's level.
        assert!(fit(&samples, true).is_err());
        // Without a valid peak pixel the detector's confidences stand, above the floor.
        let none = Integral { size: 20, values: vec![0.0; 400], count: vec![0; 400] };
        let sig = Signature::new(&none, 8.0);
        assert!(sig.is_none());
        let kept = m.check_if(vec![at(14.0, 0.0, 0.6), at(0.0, 0.0, 0.03)], sig.as_ref(), 0.05);
        assert_eq!(kept.len(), 1);
        assert_eq!(kept[0].confidence, 0.6);
    }

    #[test]
    fn the_absolute_term_tells_warm_rocks_from_persons_of_the_same_contrast() {
        // Persons at 18-34 °C, rocks at 2-16 °C, both 8-20 K above their scenes, the
        // detector's confidence alike: the contrast cannot tell them apart, the level can.
        let mut samples = Vec::new();
        for i in 0..300 {
            let c = 0.2 + 0.6 * ((i * 37) % 100) as f32 / 100.0;
            let k = 8.0 + (i % 13) as f32;
            samples.push((
                c,
                Measured { contrast_k: k, peak_c: Some(18.0 + (i % 17) as f32), shape: Shape::unknown() },
                true,
            ));
            samples.push((
                c,
                Measured { contrast_k: k, peak_c: Some(2.0 + (i % 15) as f32), shape: Shape::unknown() },
                false,
            ));
        }
        let m = fit(&samples, true).unwrap();
        assert!(m.needs_level() && m.w_celsius.len() == KNOTS_C.len() + 1, "{m:?}");
        let person =
            m.rescore(0.5, Measured { contrast_k: 12.0, peak_c: Some(26.0), shape: Shape::unknown() }).unwrap();
        let rock = m.rescore(0.5, Measured { contrast_k: 12.0, peak_c: Some(8.0), shape: Shape::unknown() }).unwrap();
        assert!(person > 0.8 && rock < 0.2, "{person} {rock}");
        // Without the level it cannot score, and the check leaves the confidence be.
        assert_eq!(m.rescore(0.5, Measured { contrast_k: 12.0, peak_c: None, shape: Shape::unknown() }), None);
        let mut k = vec![0.0f32; 400];
        k[..2].fill(12.0);
        let s = Signature::from_kelvin(20, k).unwrap();
        assert_eq!(m.check(vec![at(0.0, 0.0, 0.4)], &s, 0.05)[0].confidence, 0.4);
        // With it, the box's warmest part in °C is its contrast over the scene plus the level.
        let s = s.with_level(Some(14.0));
        let got = s.measure(&at(0.0, 0.0, 0.4)).unwrap();
        assert_eq!((got.contrast_k, got.peak_c), (12.0, Some(26.0)));
        assert!(m.check(vec![at(0.0, 0.0, 0.4)], &s, 0.05)[0].confidence > 0.8);
        // A model file's term must be whole.
        let mut bad = m.clone();
        bad.knots_c.pop();
        assert!(bad.check_shape().is_err());
        let json = serde_json::to_string(&SignatureModel::shipped()).unwrap();
        assert!(!json.contains("celsius"), "{json}");
    }
    #[test]
    fn the_shape_tells_a_long_warm_part_from_a_round_one() {
        // A 40 x 40 scene at 0 K: a 16 x 4 bar at 10 K with one 14 K pixel, and a 6 x 6 block at 10 K.
        let mut k = vec![0.0f32; 1600];
        for r in 10..14 {
            k[r * 40 + 2..r * 40 + 18].fill(10.0);
        }
        k[11 * 40 + 9] = 14.0;
        for r in 25..31 {
            k[r * 40 + 25..r * 40 + 31].fill(10.0);
        }
        let s = Signature::from_kelvin(40, k).unwrap();
        let bar = s.measure(&Detection { x: 0.0, y: 8.0, w: 20.0, h: 8.0, confidence: 0.5 }).unwrap();
        let block = s.measure(&Detection { x: 23.0, y: 23.0, w: 10.0, h: 10.0, confidence: 0.5 }).unwrap();
        assert_eq!((bar.contrast_k, bar.shape.spike_k), (10.0, 4.0));
        assert_eq!((bar.shape.warm_px, bar.shape.warm_fraction, bar.shape.median_k), (64.0, 0.4, 0.0));
        // A 16 x 4 grid of pixel centres: sample variances 21.25 and 1.25 px² times 64 / 63.
        let (vx, vy) = (21.25f64 * 64.0 / 63.0, 1.25 * 64.0 / 63.0);
        let want = ((vx + 0.1) / (vy + 0.1)).sqrt() as f32;
        assert!((bar.shape.elongation - want).abs() < 1e-4, "{:?}", bar.shape);
        assert!((block.shape.elongation - 1.0).abs() < 1e-4, "{:?}", block.shape);
        assert_eq!((block.shape.warm_px, block.shape.w_px, block.shape.h_px), (36.0, 10.0, 10.0));
        // Too few warm pixels for a direction.
        let mut two = Moments::default();
        two.add(0.0, 0.0);
        two.add(5.0, 0.0);
        assert_eq!(two.elongation(), 1.0);
    }

    /// A shape term on the elongation alone: 2 relu(e - 1) - 1 (inputs standardised by mean 1,
    /// scale 1).
    fn elongation_term() -> Perceptron {
        Perceptron {
            inputs: vec!["elongation".into()],
            mean: vec![1.0],
            scale: vec![1.0],
            layers: vec![
                Dense { weights: vec![vec![1.0], vec![-1.0]], bias: vec![0.0, 0.0] },
                Dense { weights: vec![vec![2.0, 0.0]], bias: vec![-1.0] },
            ],
        }
    }

    #[test]
    fn the_shape_term_adds_its_output_to_the_linear_logit() {
        let m = Measured { contrast_k: 10.0, peak_c: None, shape: Shape { elongation: 3.0, ..Shape::unknown() } };
        let p = elongation_term();
        assert_eq!(p.logit(0.5, &m), Some(3.0));
        let round = Measured { shape: Shape::unknown(), ..m };
        assert_eq!(p.logit(0.5, &round), Some(-1.0));
        let mut model = SignatureModel::shipped();
        let linear = model.linear_logit(0.5, &m).unwrap();
        model.shape = Some(p.clone());
        assert!(model.check_shape().is_ok() && !model.needs_level());
        let want = 1.0 / (1.0 + (-(linear + 3.0)).exp());
        assert!((f64::from(model.rescore(0.5, m).unwrap()) - want).abs() < 1e-6);
        // A term reading the absolute peak needs the level, and cannot score without it.
        let mut abs = p.clone();
        abs.inputs = vec!["peak_c".into()];
        assert!(abs.needs_level());
        assert_eq!(abs.logit(0.5, &m), None);
        model.shape = Some(abs);
        assert!(model.needs_level());
        assert_eq!(model.rescore(0.5, m), None);
        // A model file round-trips, and a broken term is refused with a reason.
        model.shape = Some(p.clone());
        let back: SignatureModel = serde_json::from_str(&serde_json::to_string(&model).unwrap()).unwrap();
        assert_eq!(back.shape, model.shape);
        assert!((back.rescore(0.5, m).unwrap() - model.rescore(0.5, m).unwrap()).abs() < 1e-6);
        let refused = |f: &dyn Fn(&mut Perceptron)| {
            let mut bad = p.clone();
            f(&mut bad);
            SignatureModel { shape: Some(bad), ..SignatureModel::shipped() }.check_shape().unwrap_err().to_string()
        };
        assert!(refused(&|b| b.inputs[0] = "colour".into()).contains("colour"));
        assert!(refused(&|b| b.scale[0] = 0.0).contains("positive"));
        assert!(refused(&|b| b.layers[1].weights[0].pop().map(drop).unwrap_or(())).contains("layer 1"));
        assert!(refused(&|b| b.layers[1].bias.push(0.0)).contains("layer 1"));
        assert!(refused(&|b| b.layers.truncate(1)).contains("one output"));
        assert!(refused(&|b| b.mean[0] = f64::NAN).contains("finite"));
    }

    #[test]
    fn the_shipped_checks_parse_and_read_what_their_camera_gives() {
        let (rel, abs) = (SignatureModel::shipped(), SignatureModel::shipped_absolute());
        assert!(!rel.needs_level() && abs.needs_level());
        let (rs, abs_s) = (rel.shape.as_ref().unwrap(), abs.shape.as_ref().unwrap());
        assert!(!rs.inputs.iter().any(|i| i == "peak_c") && abs_s.inputs.iter().any(|i| i == "peak_c"));
        // Confidence stays monotone in the detector's: a warm, person-sized, elongated box.
        let m = Measured {
            contrast_k: 18.0,
            peak_c: Some(28.0),
            shape: Shape {
                spike_k: 2.0,
                median_k: 3.0,
                warm_px: 150.0,
                warm_fraction: 0.3,
                elongation: 2.5,
                w_px: 30.0,
                h_px: 14.0,
            },
        };
        for model in [&rel, &abs] {
            let (lo, hi) = (model.rescore(0.2, m).unwrap(), model.rescore(0.8, m).unwrap());
            assert!(hi > lo && hi > 0.5, "{lo} {hi}");
        }
    }
}
