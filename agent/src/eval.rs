//! Detector evaluation the way the paper reports it: average precision at IoU 0.25
//! (all-point interpolated, as in PASCAL VOC 2010+), and true/false positives at the 10 %
//! confidence threshold, per window size N, per scene and overall.

use crate::detect::{Detection, Detector};
use crate::signature::{Measured, Perceptron, SHAPE_INPUTS, Signature, SignatureModel};
use crate::sim::scene::ObjectKind;
use anyhow::{Context, Result, bail};
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::Path;

/// IoU at which a detection counts as finding a person (the paper's choice).
pub const IOU: f32 = 0.25;

/// One evaluated image: its ground-truth boxes and what the detector said.
#[derive(Debug, Clone)]
pub struct Evaluated {
    pub frames: usize,
    /// Edge of the (square) image, pixels.
    pub size: u32,
    pub scene: String,
    pub truth: Vec<Detection>,
    /// Persons in view but hidden (below `--min-visibility`): as PASCAL VOC's "difficult"
    /// objects, neither a person to find nor a false positive when found.
    pub hidden: Vec<Detection>,
    /// Warm things that are not persons, where the set records them (simulated sets): only to
    /// say what false positives lie on.
    pub distractors: Vec<(ObjectKind, Detection)>,
    pub found: Vec<Detection>,
}

/// What a false positive lies on: a person it did not find (a second box on one, or one placed
/// too far off for IoU 0.25), a distractor of the scene, or nothing known.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LiesOn {
    Person,
    Distractor(ObjectKind),
    Elsewhere,
}

impl LiesOn {
    pub fn name(self) -> &'static str {
        match self {
            LiesOn::Person => "person",
            LiesOn::Distractor(ObjectKind::WarmRock) => "warm_rock",
            LiesOn::Distractor(ObjectKind::Stump) => "stump",
            LiesOn::Distractor(ObjectKind::Animal) => "animal",
            LiesOn::Distractor(ObjectKind::SunlitPatch) => "sunlit_patch",
            LiesOn::Distractor(ObjectKind::Person) => "person",
            LiesOn::Elsewhere => "elsewhere",
        }
    }
}

/// The columns of [`Report::table`]'s account of false positives, in order.
const LIES_ON: [LiesOn; 6] = [
    LiesOn::Person,
    LiesOn::Distractor(ObjectKind::WarmRock),
    LiesOn::Distractor(ObjectKind::Stump),
    LiesOn::Distractor(ObjectKind::Animal),
    LiesOn::Distractor(ObjectKind::SunlitPatch),
    LiesOn::Elsewhere,
];

/// Whether the smaller of two boxes lies at least half inside the other: a detection on a
/// rock smaller than its box, or on part of a sunlit patch larger than it.
fn lies_on(d: &Detection, t: &Detection) -> bool {
    let small = (d.w * d.h).min(t.w * t.h);
    small > 0.0 && d.intersection(t) >= 0.5 * small
}

/// What a false positive `d` of `img` lies on: a person when it overlaps one at all, else the
/// distractor it overlaps most among those it lies on.
fn what_under(img: &Evaluated, d: &Detection) -> LiesOn {
    if img.truth.iter().any(|t| d.intersection(t) > 0.0) {
        return LiesOn::Person;
    }
    img.distractors
        .iter()
        .filter(|(_, t)| lies_on(d, t))
        .max_by(|a, b| d.intersection(&a.1).total_cmp(&d.intersection(&b.1)))
        .map_or(LiesOn::Elsewhere, |(k, _)| LiesOn::Distractor(*k))
}

/// One detection of an image in ranked order: its confidence, and `None` when it found a
/// person, else what the false positive lies on.
type Ranked = (f32, Option<LiesOn>);

#[derive(Debug, Clone, Default, Serialize, PartialEq)]
pub struct Score {
    pub images: usize,
    pub persons: usize,
    /// All-point interpolated average precision at IoU 0.25 (NaN-free: 0 with no persons).
    pub ap: f64,
    /// At the confidence threshold.
    pub tp: usize,
    pub fp: usize,
    /// The false positives at the threshold by what they lie on ([`LiesOn::name`]); kinds
    /// with none left out.
    pub fp_on: BTreeMap<&'static str, usize>,
    /// AP with the detections that lie on distractors left out, as those on hidden persons are:
    /// how the detector ranks persons against the background alone. `ap` when the set records
    /// no distractors.
    pub ap_without_distractors: f64,
}

/// Matches detections to persons greedily, best confidence first, each person at most once;
/// returns every detection (sorted by confidence, descending) as [`Ranked`]. A detection that
/// finds no visible person but a hidden one is left out (VOC's rule for "difficult" objects).
fn matches(img: &Evaluated) -> Vec<Ranked> {
    matched(img).0
}

/// [`matches`], and for each person the confidence of the detection matched to it.
fn matched(img: &Evaluated) -> (Vec<Ranked>, Vec<Option<f32>>) {
    let mut found = img.found.clone();
    found.sort_by(|a, b| b.confidence.total_cmp(&a.confidence));
    let (ranked, used) = outcomes(img, &found);
    (ranked.into_iter().flatten().collect(), used)
}

/// What each of `found` (sorted by confidence, descending) is in `img`, matched greedily in
/// that order: [`Ranked`], or `None` when it found only a hidden person; and for each person
/// the confidence of the detection matched to it.
fn outcomes(img: &Evaluated, found: &[Detection]) -> (Vec<Option<Ranked>>, Vec<Option<f32>>) {
    let mut used = vec![None; img.truth.len()];
    let ranked = found
        .iter()
        .map(|d| {
            let best = img
                .truth
                .iter()
                .enumerate()
                .filter(|(i, _)| used[*i].is_none())
                .map(|(i, t)| (i, d.iou(t)))
                .filter(|(_, iou)| *iou >= IOU)
                .max_by(|a, b| a.1.total_cmp(&b.1));
            match best {
                Some((i, _)) => {
                    used[i] = Some(d.confidence);
                    Some((d.confidence, None))
                }
                None if img.hidden.iter().any(|h| d.iou(h) >= IOU) => None,
                None => Some((d.confidence, Some(what_under(img, d)))),
            }
        })
        .collect();
    (ranked, used)
}

/// Bands of a person's offset from the image centre, as a fraction of the half-width
/// (max(|dx|, |dy|), the study's r: the view spans about 1.1 cells).
pub const OFFSET_BANDS: [f32; 4] = [0.25, 0.5, 0.75, 1.0];

/// What one look (one integral) sees, for the planning study's sensor model
/// (`agent::study::SensorModel`): per offset band, how often a person is detected and how
/// confidently; per image, the false positives.
#[derive(Debug, Clone, Default, Serialize, PartialEq)]
pub struct Looks {
    pub images: usize,
    /// Per band of [`OFFSET_BANDS`] (band k: r in `[OFFSET_BANDS[k-1], OFFSET_BANDS[k])`).
    pub persons: [usize; 4],
    /// Persons matched at IoU 0.25 by a detection of at least `weak` / the threshold.
    pub detected_weak: [usize; 4],
    pub detected: [usize; 4],
    /// Median confidence of the matched detections of at least `weak` (0 without any).
    pub median_confidence: [f32; 4],
    /// Quartiles of those confidences over all bands: the spread the study's person
    /// visibility stands for.
    pub confidence_quartiles: [f32; 3],
    /// False positives per image at least `weak` / the threshold, and their median
    /// confidence at least `weak`.
    pub fp_weak_per_image: f64,
    pub fp_per_image: f64,
    pub fp_median_confidence: f32,
}

fn sorted(mut v: Vec<f32>) -> Vec<f32> {
    v.sort_by(f32::total_cmp);
    v
}

/// The value `q` of the way up `sorted` (0 without any).
fn quantile(sorted: &[f32], q: f64) -> f32 {
    if sorted.is_empty() {
        return 0.0;
    }
    sorted[((sorted.len() as f64 * q) as usize).min(sorted.len() - 1)]
}

/// Measures [`Looks`] over `images` (persons beyond the half-width, in the corners, are left
/// out: the study's view is the square under the aperture).
pub fn looks(images: &[&Evaluated], weak: f32, threshold: f32) -> Looks {
    let mut l = Looks { images: images.len(), ..Looks::default() };
    let mut conf: [Vec<f32>; 4] = Default::default();
    let (mut fp_conf, mut fp) = (Vec::new(), 0usize);
    for img in images {
        let (ranked, per_person) = matched(img);
        let half = img.size as f32 / 2.0;
        for (t, c) in img.truth.iter().zip(per_person) {
            let (cx, cy) = t.centre();
            let r = (cx - half).abs().max((cy - half).abs()) / half;
            let Some(k) = OFFSET_BANDS.iter().position(|b| r < *b) else { continue };
            l.persons[k] += 1;
            if let Some(c) = c.filter(|c| *c >= weak) {
                l.detected_weak[k] += 1;
                l.detected[k] += usize::from(c >= threshold);
                conf[k].push(c);
            }
        }
        for (c, _) in ranked.iter().filter(|(c, on)| on.is_some() && *c >= weak) {
            fp_conf.push(*c);
            fp += usize::from(*c >= threshold);
        }
    }
    let n = images.len().max(1) as f64;
    let all = sorted(conf.iter().flatten().copied().collect());
    l.confidence_quartiles = [0.25, 0.5, 0.75].map(|q| quantile(&all, q));
    l.median_confidence = conf.map(|v| quantile(&sorted(v), 0.5));
    l.fp_weak_per_image = fp_conf.len() as f64 / n;
    l.fp_per_image = fp as f64 / n;
    l.fp_median_confidence = quantile(&sorted(fp_conf), 0.5);
    l
}

/// Scores a set of images together.
pub fn score(images: &[&Evaluated], threshold: f32) -> Score {
    let persons: usize = images.iter().map(|i| i.truth.len()).sum();
    let mut all: Vec<Ranked> = images.iter().flat_map(|i| matches(i)).collect();
    let kept = all.iter().filter(|(c, _)| *c >= threshold);
    let tp = kept.clone().filter(|(_, on)| on.is_none()).count();
    let mut fp_on = BTreeMap::new();
    for on in kept.filter_map(|(_, on)| *on) {
        *fp_on.entry(on.name()).or_insert(0) += 1;
    }
    let fp = fp_on.values().sum();
    all.sort_by(|a, b| b.0.total_cmp(&a.0));
    // No persons: AP 0 (`weighted_ap`).
    let ap = average_precision(&all, persons);
    let background: Vec<Ranked> =
        all.iter().copied().filter(|(_, on)| !matches!(on, Some(LiesOn::Distractor(_)))).collect();
    let ap_without_distractors = average_precision(&background, persons);
    Score { images: images.len(), persons, ap, tp, fp, fp_on, ap_without_distractors }
}

/// All-point interpolation: precision made monotone from the right, summed over recall steps.
fn average_precision(ranked: &[Ranked], persons: usize) -> f64 {
    weighted_ap(ranked.iter().map(|(_, on)| (on.is_none(), 1)), persons)
}

/// The report: overall, per N, per scene, per (scene, N).
#[derive(Debug, Serialize)]
pub struct Report {
    pub threshold: f32,
    pub iou: f32,
    /// Whether the images record distractors, so that `fp_on` can name them.
    pub distractors: bool,
    pub overall: Score,
    pub by_frames: BTreeMap<usize, Score>,
    pub by_scene: BTreeMap<String, Score>,
    pub by_scene_frames: BTreeMap<String, BTreeMap<usize, Score>>,
    /// The search's weak-detection trigger, at which `looks` counts a detection.
    pub weak: f32,
    /// What one look sees per N, at `weak` and the threshold.
    pub looks: BTreeMap<usize, Looks>,
    /// AP's spread over the scenes ([`intervals`]), where asked for.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub intervals: Option<Intervals>,
}

pub fn report(images: &[Evaluated], threshold: f32) -> Report {
    let weak = crate::mission::SearchConfig::default().weak;
    let all: Vec<&Evaluated> = images.iter().collect();
    let group = |key: &dyn Fn(&Evaluated) -> bool| -> Score {
        score(&images.iter().filter(|i| key(i)).collect::<Vec<_>>(), threshold)
    };
    let ns: std::collections::BTreeSet<usize> = images.iter().map(|i| i.frames).collect();
    let scenes: std::collections::BTreeSet<String> = images.iter().map(|i| i.scene.clone()).collect();
    Report {
        threshold,
        iou: IOU,
        weak,
        distractors: images.iter().any(|i| !i.distractors.is_empty()),
        overall: score(&all, threshold),
        by_frames: ns.iter().map(|n| (*n, group(&|i| i.frames == *n))).collect(),
        by_scene: scenes.iter().map(|s| (s.clone(), group(&|i| &i.scene == s))).collect(),
        by_scene_frames: scenes
            .iter()
            .map(|s| (s.clone(), ns.iter().map(|n| (*n, group(&|i| &i.scene == s && i.frames == *n))).collect()))
            .collect(),
        looks: ns
            .iter()
            .map(|n| {
                let of_n: Vec<&Evaluated> = images.iter().filter(|i| i.frames == *n).collect();
                (*n, looks(&of_n, weak, threshold))
            })
            .collect(),
        intervals: None,
    }
}

/// How far AP would move on other scenes like these: the 2.5th and 97.5th percentiles of AP
/// over `draws` resamplings of the scenes with replacement (a bootstrap), per N and overall.
#[derive(Debug, Clone, Serialize)]
pub struct Intervals {
    pub draws: usize,
    pub seed: u64,
    pub by_frames: BTreeMap<usize, [f64; 2]>,
    pub overall: [f64; 2],
}

/// The seed `aos-agent eval --bootstrap` draws with, so that a report can be repeated.
pub const BOOTSTRAP_SEED: u64 = 1;

/// [`Intervals`] of `images`. Scenes, not images, are drawn: a scene's windows share its
/// persons and distractors, so they are not independent samples. Deterministic for a seed.
pub fn intervals(images: &[Evaluated], draws: usize, seed: u64) -> Intervals {
    use rand::{Rng, SeedableRng};
    let scenes: Vec<&str> =
        images.iter().map(|i| i.scene.as_str()).collect::<std::collections::BTreeSet<_>>().into_iter().collect();
    let scene_of = |i: &Evaluated| scenes.binary_search(&i.scene.as_str()).expect("listed");
    // One group per N and one of all: its detections ranked once, each with its scene, and
    // its persons per scene. A draw then only weighs each by how often its scene was drawn.
    struct Group {
        /// Whether each detection, best first, found a person, and its scene.
        ranked: Vec<(bool, usize)>,
        persons: Vec<usize>,
    }
    // Each image matched once, for its N's group and for the whole.
    let matched: Vec<(usize, Vec<Ranked>)> = images.iter().map(|i| (scene_of(i), matches(i))).collect();
    let group = |keep: &dyn Fn(&Evaluated) -> bool| {
        let mut ranked: Vec<(f32, bool, usize)> = Vec::new();
        let mut persons = vec![0; scenes.len()];
        for (img, (s, m)) in images.iter().zip(&matched).filter(|(i, _)| keep(i)) {
            persons[*s] += img.truth.len();
            ranked.extend(m.iter().map(|&(c, on)| (c, on.is_none(), *s)));
        }
        ranked.sort_by(|a, b| b.0.total_cmp(&a.0));
        Group { ranked: ranked.into_iter().map(|(_, hit, s)| (hit, s)).collect(), persons }
    };
    let ns: std::collections::BTreeSet<usize> = images.iter().map(|i| i.frames).collect();
    let groups: Vec<(Option<usize>, Group)> = ns
        .iter()
        .map(|n| (Some(*n), group(&|i| i.frames == *n)))
        .chain(std::iter::once((None, group(&|_| true))))
        .collect();
    let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
    let mut aps: Vec<Vec<f64>> = vec![Vec::with_capacity(draws); groups.len()];
    let mut times = vec![0usize; scenes.len()];
    for _ in 0..draws {
        times.iter_mut().for_each(|t| *t = 0);
        for _ in 0..scenes.len() {
            times[rng.random_range(0..scenes.len())] += 1;
        }
        for ((_, g), out) in groups.iter().zip(&mut aps) {
            let persons = g.persons.iter().zip(&times).map(|(p, t)| p * t).sum();
            out.push(weighted_ap(g.ranked.iter().map(|&(hit, s)| (hit, times[s])), persons));
        }
    }
    let bounds = |mut v: Vec<f64>| {
        v.sort_by(f64::total_cmp);
        let at = |q: f64| v.get(((v.len().max(1) - 1) as f64 * q).round() as usize).copied().unwrap_or(f64::NAN);
        [at(0.025), at(0.975)]
    };
    let mut by_frames = BTreeMap::new();
    let mut overall = [f64::NAN; 2];
    for ((n, _), v) in groups.iter().zip(aps) {
        match n {
            Some(n) => {
                by_frames.insert(*n, bounds(v));
            }
            None => overall = bounds(v),
        }
    }
    Intervals { draws, seed, by_frames, overall }
}

/// [`average_precision`] of detections ranked best first, each a true positive or not and
/// counted `times` over (0: left out), against `persons` (0: AP 0). A run of copies of one
/// true positive is one recall step at the run's end precision, which is what the
/// interpolation makes of them one by one (precision rises along the run).
fn weighted_ap(ranked: impl Iterator<Item = (bool, usize)>, persons: usize) -> f64 {
    if persons == 0 {
        return 0.0;
    }
    let (mut tp, mut fp) = (0usize, 0usize);
    let mut curve: Vec<(f64, f64)> = Vec::new();
    for (hit, times) in ranked.filter(|r| r.1 > 0) {
        if hit {
            tp += times
        } else {
            fp += times
        }
        curve.push((tp as f64 / persons as f64, tp as f64 / (tp + fp) as f64));
    }
    for i in (0..curve.len().saturating_sub(1)).rev() {
        curve[i].1 = curve[i].1.max(curve[i + 1].1);
    }
    let (mut ap, mut prev) = (0.0, 0.0);
    for (r, p) in curve {
        ap += (r - prev) * p;
        prev = r;
    }
    ap
}

/// The paper's fit of AP over N (Fig. 3): AP(N) = 0.943 N / (0.516 + N).
pub fn paper_ap(n: usize) -> f64 {
    0.943 * n as f64 / (0.516 + n as f64)
}

impl Report {
    /// A table like the paper's Table 1: one row per N, then overall.
    pub fn table(&self) -> String {
        let mut s = format!(
            "{:>4} {:>7} {:>8} {:>7} {:>6} {:>6} {:>9}\n",
            "N",
            "images",
            "persons",
            "AP",
            format!("TP@{:.0}%", self.threshold * 100.0),
            "FP",
            "paper fit"
        );
        let row = |n: String, sc: &Score, fit: String| {
            format!(
                "{n:>4} {:>7} {:>8} {:>6.1}% {:>6} {:>6} {fit:>9}\n",
                sc.images,
                sc.persons,
                sc.ap * 100.0,
                sc.tp,
                sc.fp
            )
        };
        for (n, sc) in &self.by_frames {
            s += &row(n.to_string(), sc, format!("{:.1}%", paper_ap(*n) * 100.0));
        }
        s += &row("all".into(), &self.overall, String::new());
        if let Some(iv) = &self.intervals {
            s += &format!(
                "\nAP's 95 % interval over scenes ({} resamplings of the scenes, seed {})\n",
                iv.draws, iv.seed
            );
            let span = |[lo, hi]: [f64; 2]| format!("{:.1}-{:.1}%", lo * 100.0, hi * 100.0);
            for (n, b) in &iv.by_frames {
                s += &format!("{n:>4} {:>14}\n", span(*b));
            }
            s += &format!("{:>4} {:>14}\n", "all", span(iv.overall));
        }
        if self.distractors {
            s += &format!(
                "\nfalse positives at {:.0} % by what they lie on (person: a second or misplaced box on one)\n{:>4}",
                self.threshold * 100.0,
                "N"
            );
            for k in LIES_ON {
                s += &format!(" {:>12}", k.name());
            }
            s += &format!(" {:>22}\n", "AP w/o distractor FPs");
            let row = |n: String, sc: &Score| {
                let cells: String =
                    LIES_ON.iter().map(|k| format!(" {:>12}", sc.fp_on.get(k.name()).unwrap_or(&0))).collect();
                format!("{n:>4}{cells} {:>21.1}%\n", sc.ap_without_distractors * 100.0)
            };
            for (n, sc) in &self.by_frames {
                s += &row(n.to_string(), sc);
            }
            s += &row("all".into(), &self.overall);
        }
        s += &format!(
            "\none look (for the study's sensor model): persons detected at {:.0} % / {:.0} % (median confidence) by offset r from the centre, false positives per image\n{:>4}",
            self.weak * 100.0,
            self.threshold * 100.0,
            "N"
        );
        let mut lo = 0.0;
        for hi in OFFSET_BANDS {
            s += &format!(" {:>22}", format!("r {lo:.2}-{hi:.2}"));
            lo = hi;
        }
        s += &format!(" {:>20} {:>20}\n", "FP/image (median)", "person conf. quart.");
        for (n, l) in &self.looks {
            s += &format!("{n:>4}");
            for k in 0..OFFSET_BANDS.len() {
                let pct = |d: usize| 100.0 * d as f64 / l.persons[k].max(1) as f64;
                let cell = format!(
                    "{:.0}/{:.0}% ({:.2}) of {}",
                    pct(l.detected_weak[k]),
                    pct(l.detected[k]),
                    l.median_confidence[k],
                    l.persons[k]
                );
                s += &format!(" {cell:>22}");
            }
            let [q1, q2, q3] = l.confidence_quartiles;
            s += &format!(
                " {:>20} {:>20}\n",
                format!("{:.2}/{:.2} ({:.2})", l.fp_weak_per_image, l.fp_per_image, l.fp_median_confidence),
                format!("{q1:.2} {q2:.2} {q3:.2}")
            );
        }
        s
    }
}

/// Lowest confidence kept for the precision-recall curve.
const CURVE_MIN: f32 = 0.01;

/// Runs the detector over a test set from `aos-agent dataset`, with the support rule of flight
/// and replay ([`crate::detect::supported`]) where the set kept the counts, and the thermal
/// signature check `signature` ([`crate::signature`]) where it kept the peak images. A
/// detector that takes the peak channel gets it where the set kept them unless `peak_channel`
/// is false (zeros, as in flight with a camera of unknown scale). Persons whose mean visible
/// fraction over the window's frames is below `min_visibility` count as hidden (see
/// [`Evaluated::hidden`]); 0 counts every person in view.
pub fn on_dataset(
    dir: &Path,
    det: &mut dyn Detector,
    min_visibility: f64,
    signature: Option<&SignatureModel>,
    peak_channel: bool,
) -> Result<Vec<Evaluated>> {
    let set = crate::dataset::read_manifest(dir)?;
    let unlevelled = unlevelled(&set);
    if signature.is_some_and(SignatureModel::needs_level) && unlevelled > 0 {
        bail!(
            "{}: the signature model has the absolute term, and {unlevelled} samples have no level (built before it was kept): rebuild the set or use a model without it",
            dir.display()
        );
    }
    let mut out = Vec::new();
    each_sample(dir, &set, det, min_visibility, signature.is_some(), peak_channel, &mut |mut e, sig| {
        if let (Some(m), Some(sig)) = (signature, sig) {
            e.found = m.check(e.found, &sig, CURVE_MIN);
        }
        out.push(e);
    })?;
    Ok(out)
}

/// Fits the thermal signature check ([`crate::signature::fit`]) on a set from `aos-agent
/// dataset` with peak images: every detection the support rule keeps, labelled by whether it
/// finds a person (at IoU 0.25, matched as [`report`] matches). Returns the model and how many
/// detections, of which how many persons, it was fitted on.
pub fn fit_signature(
    dir: &Path,
    det: &mut dyn Detector,
    min_visibility: f64,
    absolute: bool,
) -> Result<(SignatureModel, usize, usize)> {
    let set = crate::dataset::read_manifest(dir)?;
    let unlevelled = unlevelled(&set);
    if absolute && unlevelled > 0 {
        bail!(
            "{}: {unlevelled} samples have no level (built before it was kept); the absolute term needs it: rebuild the set",
            dir.display()
        );
    }
    let mut samples = Vec::new();
    each_sample(dir, &set, det, min_visibility, true, true, &mut |e, sig| {
        for (d, person, m) in judged(e, sig.as_ref()) {
            if let (Some(person), Some(m)) = (person, m) {
                samples.push((d.confidence, m, person));
            }
        }
    })?;
    if samples.is_empty() {
        bail!(
            "{}: no detection lies on a peak image; build the set with this version of `aos-agent dataset`",
            dir.display()
        );
    }
    let persons = samples.iter().filter(|s| s.2).count();
    Ok((crate::signature::fit(&samples, absolute)?, samples.len(), persons))
}

/// Each of an image's detections, best first, with whether it finds a person (matched as
/// [`report`] matches; `None` when it finds only a hidden one) and what the thermal signature
/// check measures of it in `sig` (`None` without a peak image or valid pixel in the box): what
/// the check is fitted and trained on.
fn judged(mut e: Evaluated, sig: Option<&Signature>) -> Vec<(Detection, Option<bool>, Option<Measured>)> {
    e.found.sort_by(|a, b| b.confidence.total_cmp(&a.confidence));
    let (outcome, _) = outcomes(&e, &e.found);
    e.found
        .iter()
        .zip(outcome)
        .map(|(d, o)| (*d, o.map(|(_, on)| on.is_none()), sig.and_then(|s| s.measure(d))))
        .collect()
}

/// Writes every detection the support rule keeps on a set from `aos-agent dataset`, before
/// the thermal signature check, as JSON lines: first `{"columns": [...], "model": model}`,
/// then one line per sample in the manifest's order, `{"sample": i, "frames": N, "dets":
/// [[...], ...]}`, each detection (best first) as x, y, w, h, the detector's confidence,
/// whether it finds a person (matched as [`fit_signature`] matches; null when it finds only a
/// hidden one), the logit of `model`'s linear part, then the inputs a shape term may read
/// ([`SHAPE_INPUTS`]); null where the check cannot measure the box or lacks the level. What
/// `models/check.py` trains the check's shape term on. Returns how many detections.
pub fn dump_detections(
    dir: &Path,
    det: &mut dyn Detector,
    min_visibility: f64,
    model: &SignatureModel,
    out: &Path,
) -> Result<usize> {
    use std::io::Write;
    let set = crate::dataset::read_manifest(dir)?;
    let unlevelled = unlevelled(&set);
    if model.needs_level() && unlevelled > 0 {
        bail!(
            "{}: the signature model needs the windows' levels, and {unlevelled} samples have none: \
             rebuild the set or dump with --relative",
            dir.display()
        );
    }
    let file = std::fs::File::create(out).with_context(|| format!("cannot write {}", out.display()))?;
    let mut w = std::io::BufWriter::new(file);
    let mut columns = vec!["x", "y", "w", "h", "confidence", "person", "z"];
    columns.extend(SHAPE_INPUTS);
    let (mut i, mut n) = (0usize, 0usize);
    let mut result = writeln!(w, "{}", serde_json::json!({ "columns": columns, "model": model }));
    each_sample(dir, &set, det, min_visibility, true, true, &mut |e, sig| {
        let frames = e.frames;
        let dets: Vec<Vec<Option<f64>>> = judged(e, sig.as_ref())
            .into_iter()
            .map(|(d, person, m)| {
                let mut row: Vec<Option<f64>> =
                    [d.x, d.y, d.w, d.h, d.confidence].iter().map(|v| Some(f64::from(*v))).collect();
                row.push(person.map(|p| f64::from(u8::from(p))));
                row.push(m.as_ref().and_then(|m| model.linear_logit(d.confidence, m)));
                row.extend(
                    SHAPE_INPUTS.iter().map(|name| m.as_ref().and_then(|m| Perceptron::input(name, d.confidence, m))),
                );
                row
            })
            .collect();
        n += dets.len();
        if result.is_ok() {
            result = writeln!(w, "{}", serde_json::json!({ "sample": i, "frames": frames, "dets": dets }));
        }
        i += 1;
    })?;
    result.and_then(|_| w.flush()).with_context(|| format!("cannot write {}", out.display()))?;
    Ok(n)
}

/// How many of a set's samples have a peak image but no level (sets built before levels were
/// kept): the check's absolute term cannot score them.
fn unlevelled(m: &crate::dataset::Manifest) -> usize {
    m.samples.iter().filter(|s| s.peaks.is_some() && !s.level_c.is_some_and(f64::is_finite)).count()
}

/// Runs the detector over every sample of a set (support rule applied where the set has
/// counts) and hands `f` each evaluated image with its peak image's [`Signature`] when
/// `peaks` asks for it and the set has one. A detector that takes the peak channel gets it
/// when `peak_channel` asks for it and the set has one, zeros otherwise.
fn each_sample(
    dir: &Path,
    m: &crate::dataset::Manifest,
    det: &mut dyn Detector,
    min_visibility: f64,
    peaks: bool,
    peak_channel: bool,
    f: &mut dyn FnMut(Evaluated, Option<Signature>),
) -> Result<()> {
    let channel = peak_channel && det.takes_peak();
    if m.samples.is_empty() {
        bail!("{}: the manifest lists no images, so there is nothing to evaluate", dir.display());
    }
    let bar = indicatif::ProgressBar::new(m.samples.len() as u64).with_style(
        indicatif::ProgressStyle::with_template("detecting [{bar:40}] {pos}/{len} images").expect("template"),
    );
    let (mut unsupported, mut unpeaked) = (0, 0);
    for s in &m.samples {
        let path = dir.join(&s.image);
        let img = image::open(&path).with_context(|| format!("cannot read {}", path.display()))?.into_luma8();
        if img.width() != img.height() {
            bail!("{} is {}x{}, not square", path.display(), img.width(), img.height());
        }
        let v: Vec<f32> = img.as_raw().iter().map(|p| f32::from(*p) / 255.0).collect();
        let sig = match (&s.peaks, peaks || channel) {
            (Some(p), true) => {
                let (size, kelvin) = crate::dataset::read_peaks(&dir.join(p))?;
                if size != img.width() {
                    bail!("{} is {size} pixels wide, its integral {}", p, img.width());
                }
                Signature::from_kelvin(size, kelvin).map(|g| g.with_level(s.level_c.map(|l| l as f32)))
            }
            (None, true) => {
                unpeaked += 1;
                None
            }
            (_, false) => None,
        };
        let input = sig.as_ref().filter(|_| channel).map(Signature::channel);
        let mut found = det.detect_with_peak(&v, input.as_deref(), img.width(), CURVE_MIN)?;
        // The support rule, as in flight and replay, where the set has the counts.
        match &s.counts {
            Some(c) => {
                let path = dir.join(c);
                let counts =
                    image::open(&path).with_context(|| format!("cannot read {}", path.display()))?.into_luma8();
                if counts.dimensions() != img.dimensions() {
                    bail!("{} is {:?}, its integral {:?}", path.display(), counts.dimensions(), img.dimensions());
                }
                let counts: Vec<u16> = counts.as_raw().iter().map(|c| u16::from(*c)).collect();
                found = crate::detect::supported_by(found, &counts, img.width(), s.frames);
            }
            None => unsupported += 1,
        }
        let sig = sig.filter(|_| peaks);
        let (truth, hidden): (Vec<_>, Vec<_>) = s.persons.iter().partition(|b| b.visibility >= min_visibility);
        // A labelled box as a detection of confidence 1, for the IoU and overlap tests.
        let label = |x: f64, y: f64, w: f64, h: f64| Detection {
            x: x as f32,
            y: y as f32,
            w: w as f32,
            h: h as f32,
            confidence: 1.0,
        };
        let boxes = |v: Vec<&crate::dataset::LabelBox>| -> Vec<Detection> {
            v.iter().map(|b| label(b.x, b.y, b.w, b.h)).collect()
        };
        let distractors = s.distractors.iter().map(|b| (b.kind, label(b.x, b.y, b.w, b.h))).collect();
        let e = Evaluated {
            frames: s.frames,
            size: img.width(),
            scene: format!("s{:05} {}", s.scene, s.forest),
            truth: boxes(truth),
            hidden: boxes(hidden),
            distractors,
            found,
        };
        f(e, sig);
        bar.inc(1);
    }
    bar.finish_and_clear();
    if unsupported > 0 {
        eprintln!(
            "warning: {unsupported} of {} samples have no per-pixel counts (built before they were kept): the support rule is not applied to them",
            m.samples.len()
        );
    }
    if unpeaked > 0 {
        eprintln!(
            "warning: {unpeaked} of {} samples have no peak image (built before it was kept): the thermal signature check and the detector's peak channel are not applied to them",
            m.samples.len()
        );
    }
    Ok(())
}

/// Runs the detector over a real labelled F6 line: for each N a window centred on the
/// labelled frame (the authors' refId = round(N/2) + 1 of the line), integrated on the plane
/// z = 0 with that frame as virtual camera, frames mean-normalised as in training.
///
/// With the camera's `counts_per_k` (which the recording does not say) each window's peak
/// image is the detector's peak channel, if it takes one, and the thermal signature check
/// `signature` runs on it.
pub fn on_f6(
    dir: &Path,
    line: u32,
    windows: &[usize],
    det: &mut dyn Detector,
    counts_per_k: Option<f32>,
    signature: Option<&SignatureModel>,
) -> Result<Vec<Evaluated>> {
    use crate::integrate::FocalSurface;
    use crate::pose::Pinhole;
    use crate::preprocess::{CameraModel, Normalise, Preprocessor};
    use crate::replay::{Recording, VirtualChoice, read_f6_labels};
    let pre = Preprocessor::new(CameraModel::FlirVuePro, Pinhole::FLIR_VUE_PRO, Normalise::Mean);
    let rec = Recording::load(&dir.join(format!("Images/{line}")), &dir.join(format!("Poses/{line}.json")), &pre)?;
    let truth = read_f6_labels(&dir.join(format!("Labels/Label{line}.json")))?;
    let n = rec.frames.len();
    // MATLAB's round(n / 2) + 1, 1-based.
    let labelled = ((n as f64 / 2.0) + 0.5).floor() as usize;
    let mut out = Vec::new();
    for &w in windows {
        if w == 0 || w > n {
            bail!("window {w}: line {line} has {n} frames");
        }
        let start = labelled.saturating_sub(w / 2).min(n - w);
        let (integral, _) =
            rec.integrate(start..start + w, VirtualChoice::Index(labelled - start), &FocalSurface::Plane(0.0))?;
        let sig = match counts_per_k.filter(|_| signature.is_some() || det.takes_peak()) {
            Some(counts_per_k) => {
                let peak =
                    rec.peak(start..start + w, VirtualChoice::Index(labelled - start), &FocalSurface::Plane(0.0))?;
                Some(Signature::new(&peak, counts_per_k).with_context(|| {
                    format!("window {w}: no valid peak pixel, or --counts-per-k {counts_per_k} is not > 0")
                })?)
            }
            None => None,
        };
        let found = crate::signature::detect_window(det, &integral, w, sig.as_ref(), signature, CURVE_MIN)?;
        out.push(Evaluated {
            frames: w,
            size: integral.size,
            scene: format!("F6 line {line}"),
            truth: truth.clone(),
            hidden: vec![],
            distractors: vec![],
            found,
        });
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn b(x: f32, y: f32, c: f32) -> Detection {
        Detection { x, y, w: 20.0, h: 20.0, confidence: c }
    }

    #[test]
    fn a_test_set_without_images_is_an_error_not_an_empty_table() {
        struct Never;
        impl crate::detect::Detector for Never {
            fn detect(&mut self, _: &[f32], _: u32, _: f32) -> Result<Vec<Detection>> {
                unreachable!("no image to detect in")
            }
        }
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(dir.path().join("manifest.json"), r#"{"seed": 1, "scenes": 2, "samples": []}"#).unwrap();
        let e = on_dataset(dir.path(), &mut Never, 0.0, None, true).unwrap_err().to_string();
        assert!(e.contains("no images"), "{e}");
    }

    #[test]
    fn perfect_detections_score_one_and_misses_lower_it() {
        let img = Evaluated {
            frames: 30,
            size: 512,
            scene: "a".into(),
            truth: vec![b(0.0, 0.0, 1.0), b(100.0, 100.0, 1.0)],
            hidden: vec![],
            distractors: vec![],
            found: vec![b(1.0, 1.0, 0.9), b(101.0, 99.0, 0.8)],
        };
        let s = score(&[&img], 0.1);
        assert_eq!((s.ap, s.tp, s.fp), (1.0, 2, 0));
        // A confident false positive ranked first: precision 1/2 at recall 1/2, 2/3 at recall 1,
        // so the interpolated precision is 2/3 over the whole recall range.
        let img2 =
            Evaluated { found: vec![b(300.0, 300.0, 0.95), b(1.0, 1.0, 0.9), b(101.0, 99.0, 0.8)], ..img.clone() };
        let s = score(&[&img2], 0.1);
        assert!((s.ap - 2.0 / 3.0).abs() < 1e-12, "{s:?}");
        assert_eq!((s.tp, s.fp), (2, 1));
        // One person never found: recall stops at 1/2.
        let img3 = Evaluated { found: vec![b(1.0, 1.0, 0.9)], ..img.clone() };
        assert!((score(&[&img3], 0.1).ap - 0.5).abs() < 1e-12);
        // Below the threshold: counts for AP, not for TP/FP.
        let img4 = Evaluated { found: vec![b(1.0, 1.0, 0.05), b(101.0, 99.0, 0.05)], ..img };
        let s = score(&[&img4], 0.1);
        assert_eq!((s.ap, s.tp, s.fp), (1.0, 0, 0));
    }

    #[test]
    fn a_person_is_matched_once_and_iou_below_a_quarter_misses() {
        let img = Evaluated {
            frames: 1,
            size: 512,
            scene: "a".into(),
            truth: vec![b(0.0, 0.0, 1.0)],
            hidden: vec![],
            distractors: vec![],
            // Two on the same person: the second is a false positive. One shifted by 15 px:
            // IoU = 5*20 / (800 - 100) = 0.14 < 0.25.
            found: vec![b(0.0, 0.0, 0.9), b(1.0, 0.0, 0.8), b(15.0, 0.0, 0.7)],
        };
        let s = score(&[&img], 0.1);
        assert_eq!((s.tp, s.fp), (1, 2));
        assert_eq!(s.ap, 1.0);
    }

    #[test]
    fn hidden_persons_are_neither_missed_nor_false_positives() {
        let img = Evaluated {
            frames: 30,
            size: 512,
            scene: "a".into(),
            truth: vec![b(0.0, 0.0, 1.0)],
            hidden: vec![b(200.0, 200.0, 1.0)],
            distractors: vec![],
            // The visible one, the hidden one (ranked first), a false positive.
            found: vec![b(201.0, 200.0, 0.9), b(1.0, 0.0, 0.8), b(400.0, 400.0, 0.7)],
        };
        let s = score(&[&img], 0.1);
        assert_eq!((s.persons, s.tp, s.fp, s.ap), (1, 1, 1, 1.0));
        // Counted as a person instead, it lowers recall when missed.
        let all = Evaluated { truth: vec![b(0.0, 0.0, 1.0), b(200.0, 200.0, 1.0)], hidden: vec![], ..img.clone() };
        let s = score(&[&all], 0.1);
        assert_eq!((s.persons, s.tp, s.fp), (2, 2, 1));
        let missed = Evaluated { found: vec![b(1.0, 0.0, 0.8)], ..all };
        assert_eq!(score(&[&missed], 0.1).ap, 0.5);
    }

    #[test]
    fn false_positives_are_told_apart_by_what_they_lie_on() {
        let rock = Detection { x: 205.0, y: 205.0, w: 8.0, h: 8.0, confidence: 1.0 };
        let patch = Detection { x: 300.0, y: 300.0, w: 80.0, h: 60.0, confidence: 1.0 };
        let img = Evaluated {
            frames: 30,
            size: 512,
            scene: "a".into(),
            truth: vec![b(0.0, 0.0, 1.0)],
            hidden: vec![],
            distractors: vec![(ObjectKind::WarmRock, rock), (ObjectKind::SunlitPatch, patch)],
            found: vec![
                b(200.0, 200.0, 0.95), // around the small rock
                b(320.0, 310.0, 0.9),  // inside the large patch
                b(1.0, 0.0, 0.8),      // the person
                b(12.0, 0.0, 0.7),     // a second box on the person, IoU 0.29 with the first but 0.23 with the truth
                b(290.0, 350.0, 0.6),  // a quarter on the patch: not on it
                b(100.0, 400.0, 0.05), // below the threshold
            ],
        };
        let s = score(&[&img], 0.1);
        assert_eq!((s.tp, s.fp), (1, 4));
        let on: Vec<_> = s.fp_on.iter().map(|(k, v)| (*k, *v)).collect();
        assert_eq!(on, [("elsewhere", 1), ("person", 1), ("sunlit_patch", 1), ("warm_rock", 1)]);
        // Ranked: FP rock, FP patch, TP, FP person, FP elsewhere, FP elsewhere: precision 1/3
        // at full recall. With the two on distractors left out the person ranks first.
        assert!((s.ap - 1.0 / 3.0).abs() < 1e-12, "{s:?}");
        assert_eq!(s.ap_without_distractors, 1.0);
        let r = report(std::slice::from_ref(&img), 0.1);
        assert!(r.table().contains("sunlit_patch"), "{}", r.table());
        // Without distractor records the account is not printed and nothing is left out.
        let plain = Evaluated { distractors: vec![], ..img };
        let s = score(&[&plain], 0.1);
        assert_eq!((s.fp_on.get("elsewhere"), s.ap_without_distractors), (Some(&3), s.ap));
        assert!(!report(&[plain], 0.1).table().contains("sunlit_patch"));
    }

    #[test]
    fn one_look_counts_persons_by_offset_and_false_positives_per_image() {
        // Persons at the centre (r 0), halfway out (r 0.5) and at the rim (r 0.9); the rim one
        // found only weakly, the halfway one not at all; one false positive.
        let img = Evaluated {
            frames: 30,
            size: 512,
            scene: "a".into(),
            truth: vec![b(251.0, 251.0, 1.0), b(379.0, 251.0, 1.0), b(251.0, 22.0, 1.0)],
            hidden: vec![],
            distractors: vec![],
            found: vec![b(251.0, 252.0, 0.6), b(251.0, 23.0, 0.07), b(100.0, 400.0, 0.3)],
        };
        let l = looks(&[&img], 0.05, 0.1);
        assert_eq!(l.persons, [1, 0, 1, 1]);
        assert_eq!(l.detected_weak, [1, 0, 0, 1]);
        assert_eq!(l.detected, [1, 0, 0, 0]);
        assert_eq!(l.median_confidence, [0.6, 0.0, 0.0, 0.07]);
        assert_eq!(l.confidence_quartiles, [0.07, 0.6, 0.6]);
        assert_eq!((l.fp_weak_per_image, l.fp_per_image, l.fp_median_confidence), (1.0, 1.0, 0.3));
        assert!(report(&[img], 0.1).table().contains("one look"));
    }

    /// An image of N `frames` in `scene` with one person at the origin, and `found`.
    fn one_person(frames: usize, scene: &str, found: Vec<Detection>) -> Evaluated {
        Evaluated {
            frames,
            size: 512,
            scene: scene.into(),
            truth: vec![b(0.0, 0.0, 1.0)],
            hidden: vec![],
            distractors: vec![],
            found,
        }
    }

    #[test]
    fn report_groups_by_n_and_scene() {
        let mk = |n, scene: &str, hit: bool| one_person(n, scene, if hit { vec![b(0.0, 0.0, 0.5)] } else { vec![] });
        let r = report(&[mk(1, "a", false), mk(30, "a", true), mk(30, "b", true)], 0.1);
        assert_eq!(r.by_frames[&1].ap, 0.0);
        assert_eq!(r.by_frames[&30].ap, 1.0);
        assert_eq!(r.by_scene["a"].persons, 2);
        assert!((r.overall.ap - 2.0 / 3.0).abs() < 1e-12);
        assert!(r.table().contains("all"));
        assert!((paper_ap(30) - 0.927).abs() < 1e-3);
    }

    #[test]
    fn the_bootstrap_draws_scenes_and_spans_what_they_could_give() {
        let mk = one_person;
        // Scene a finds its person, scene b only a false positive above it: AP 1 for a scene
        // drawn alone, 0 for b alone, 0.5 for one of each (recall 1/2 at precision 1, then
        // the false positive and the miss).
        let images = [mk(30, "a", vec![b(0.0, 0.0, 0.9)]), mk(30, "b", vec![b(200.0, 200.0, 0.95)])];
        let point = score(&images.iter().collect::<Vec<_>>(), 0.1).ap;
        let iv = intervals(&images, 1000, 7);
        // Each draw is both scenes once (half the draws), or one of them twice (a quarter each).
        assert_eq!(iv.overall, [0.0, 1.0]);
        assert_eq!(iv.by_frames[&30], [0.0, 1.0]);
        assert!(iv.overall[0] <= point && point <= iv.overall[1]);
        // Drawn twice, a scene counts twice: the same AP as once (a copy ranks beside its
        // original); the weighting matches the plain computation on the images repeated.
        let twice = [images[0].clone(), images[0].clone(), images[1].clone()];
        let plain = score(&twice.iter().collect::<Vec<_>>(), 0.1).ap;
        assert!((weighted_ap([(false, 1), (true, 2)].into_iter(), 3) - plain).abs() < 1e-12);
        // Deterministic for a seed; one scene alone has no spread.
        assert_eq!(intervals(&images, 1000, 7).overall, iv.overall);
        let one = intervals(&images[..1], 100, 7);
        assert_eq!(one.overall, [1.0, 1.0]);
        // The table says what was drawn.
        let mut r = report(&images, 0.1);
        r.intervals = Some(iv);
        let t = r.table();
        assert!(t.contains("1000 resamplings") && t.contains("0.0-100.0%"), "{t}");
    }
}
