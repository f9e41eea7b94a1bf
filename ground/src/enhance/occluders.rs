//! Which crop pixels see the canopy rather than the ground, from the finding's own frames.
//!
//! Under canopy each frame shows mostly occluders, and the registration searches stack their
//! fragments instead of the person's (see [`super`]). What the occluders are is decided per
//! finding, by parallax, not by a fixed temperature rule: the crops' values are split into
//! three classes (the warmest holds the person), and a plane sweep asks of each class whether
//! its pixels agree better with the neighbouring frames at some height in the crowns than on
//! the ground. The coldest or the middle class, whichever agrees best up there, is the
//! canopy, if it does so clearly ([`MIN_CANOPY_SCORE`]); otherwise nothing is masked (open
//! ground). So a canopy warmer than the ground (a sunlit crown) is the middle class (with the
//! simulator's crowns at 9 °C over its 6 °C ground, on 47 of 48 seeds under 600 trees/ha;
//! at their default 4 °C the coldest on 45 of 48), and a scene whose temperatures tell canopy
//! from ground apart in neither way keeps every pixel.

use super::{Crop, Problem};
use nalgebra::Point3;
use rayon::prelude::*;

/// Heights above the finding that the sweep tries for an occluder, metres, 1 m apart: the
/// simulator's crowns begin at 5-14 m and end at 14-24 m. From 35 m with the simulator's
/// camera (539 px focal length) a point h above the ground moves 539 h / (35 (35 - h)) pixels
/// per metre of baseline: 2 at 4 m, 6 at 10 m, 34 at 24 m; lower, a crown would look like the
/// ground. Not tuned.
const CANOPY_M: std::ops::RangeInclusive<u32> = 4..=24;

/// Frames within this distance of a frame (m) are its neighbours in the sweep. By the
/// parallax above, a canopy point stays inside a neighbour's 64-pixel crop only for a few
/// metres of baseline (about 1 m at 24 m, 5 m at 10 m); this takes in all that can see it
/// from about 9 m down. Not tuned.
const NEIGHBOUR_M: f64 = 6.0;

/// Fewest neighbours that must see a point for its agreement to count.
const MIN_VIEWS: usize = 3;

/// The sweep takes every `SWEEP_STEP`-th crop pixel along each axis: the decision is one per
/// class over thousands of pixels. Every pixel swept (4x the time, in the experiment before
/// this module) halved the error on as many seeds of 11-58: 12 under 600 trees/ha, 36 under
/// 300, 48 on open ground.
const SWEEP_STEP: usize = 2;

/// The least mean canopy score (ln of a pixel's disagreement with its neighbours on the
/// ground over its least at a canopy height) at which a class is masked. Set on seeds 11-42,
/// above open ground's: there the larger of the two classes' scores is -0.33..0.42 (seeds
/// 43-58: up to 0.37). Under 600 trees/ha it is 0.54-1.51 on every seed of 11-58 but 23
/// (-0.14), whose person the crowns leave in view (its error is cut to 0.14x without the
/// mask); under 300 trees/ha (foliage 0.5) it is below 0.5 on 6 of 48.
pub const MIN_CANOPY_SCORE: f64 = 0.5;

/// The occluders found: which temperature class, its bounds and score, and how much of the
/// crops it covers.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Occluders {
    pub class: Class,
    /// The class's values, as the crops carry them (`lo..hi`).
    pub lo: f32,
    pub hi: f32,
    pub score: f64,
    /// Share of the crop pixels masked.
    pub share: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Class {
    /// Colder than the ground (a crown cooled by the sky, as at night or at dawn).
    Coldest,
    /// Between the ground and the person (a crown warmer than the ground).
    Middle,
}

impl Occluders {
    pub fn covers(&self, v: f32) -> bool {
        v >= self.lo && v < self.hi
    }
}

/// The smallest crop edge (pixels) on which the sweep decides: with crops of 32 x 32 a canopy
/// point leaves the neighbours' crops within a metre or two, and on open ground (seeds
/// 11-58) a class scored up to 0.98, as high as the canopy's.
pub const MIN_CROP_PX: usize = 64;

/// Whether the problem's crops are large enough to tell occluders by ([`MIN_CROP_PX`]).
pub fn tells(pr: &Problem) -> bool {
    pr.crops.iter().all(|c| c.w.min(c.h) >= MIN_CROP_PX)
}

/// The occluders in the problem's crops, if a class is one (and the crops are large enough to
/// tell, [`tells`]).
pub fn find(pr: &Problem) -> Option<Occluders> {
    if !tells(pr) {
        return None;
    }
    let values: Vec<f32> = pr.crops.iter().flat_map(|c| c.values.iter().copied()).filter(|v| v.is_finite()).collect();
    let (t1, t2) = three_classes(&values)?;
    let scores = class_scores(pr, t1, t2);
    let (class, score, lo, hi) = if scores[0] >= scores[1] {
        (Class::Coldest, scores[0], values.iter().copied().fold(t1, f32::min), t1)
    } else {
        (Class::Middle, scores[1], t1, t2)
    };
    if score.is_nan() || score < MIN_CANOPY_SCORE {
        return None;
    }
    let mut o = Occluders { class, lo, hi, score, share: 0.0 };
    o.share = values.iter().filter(|v| o.covers(**v)).count() as f64 / values.len() as f64;
    Some(o)
}

/// The mean canopy score of the pixels below `t1`, and of those in `t1..t2`.
fn class_scores(pr: &Problem, t1: f32, t2: f32) -> [f64; 2] {
    let parts: Vec<[f64; 4]> = (0..pr.crops.len())
        .into_par_iter()
        .map(|i| {
            let mut acc = [0.0; 4];
            let c = &pr.crops[i];
            let at = c.pose.position();
            let neighbours: Vec<&Crop> = (pr.crops.iter().enumerate())
                .filter(|(j, o)| {
                    let p = o.pose.position();
                    *j != i && (p.x - at.x).hypot(p.y - at.y) <= NEIGHBOUR_M
                })
                .map(|(_, o)| o)
                .collect();
            for y in (0..c.h).step_by(SWEEP_STEP) {
                for x in (0..c.w).step_by(SWEEP_STEP) {
                    let v = c.values[y * c.w + x];
                    let class = if v < t1 {
                        0
                    } else if v < t2 {
                        1
                    } else {
                        continue;
                    };
                    if let Some(s) = canopy_score(pr, c, &neighbours, x, y) {
                        acc[2 * class] += s;
                        acc[2 * class + 1] += 1.0;
                    }
                }
            }
            acc
        })
        .collect();
    let sum = parts.iter().fold([0.0; 4], |a, p| [a[0] + p[0], a[1] + p[1], a[2] + p[2], a[3] + p[3]]);
    [sum[0] / sum[1].max(1.0), sum[2] / sum[3].max(1.0)]
}

/// ln of how much worse crop pixel (x, y) of `crop` agrees with its `neighbours` on the
/// ground than at its best canopy height (mean absolute difference of their values where its
/// ray meets that height); None where too few neighbours see either.
fn canopy_score(pr: &Problem, crop: &Crop, neighbours: &[&Crop], x: usize, y: usize) -> Option<f64> {
    let v = f64::from(crop.values[y * crop.w + x]);
    let c = crop.pose.position();
    let d = crop.pose.0.rotation * pr.pin.ray(crop.x0 + x as f64 + 0.5, crop.y0 + y as f64 + 0.5);
    let at = |h: f64| {
        let t = (pr.target.z + h - c.z) / d.z;
        if t.is_nan() || t <= 0.0 {
            return None;
        }
        let p = Point3::from(c + d * t);
        let (mut sum, mut n) = (0.0, 0usize);
        for other in neighbours {
            let Some((u, w)) = pr.pin.project(&other.pose.0.inverse_transform_point(&p)) else { continue };
            if let Some(w) = other.at(u, w).filter(|w| w.is_finite()) {
                sum += (w - v).abs();
                n += 1;
            }
        }
        (n >= MIN_VIEWS).then(|| sum / n as f64)
    };
    let ground = at(0.0)?;
    let canopy = CANOPY_M.filter_map(|h| at(f64::from(h))).fold(f64::INFINITY, f64::min);
    // The small constant keeps 0 / 0 (values that agree exactly) finite.
    canopy.is_finite().then(|| ((ground + 1e-3) / (canopy + 1e-3)).ln())
}

/// The two thresholds that split `values` into three classes of least within-class variance
/// (Otsu's criterion over a 128-bin histogram). Hand-rolled: imageproc's `otsu_level` splits
/// 8-bit images in two, and the third class here is the person, which a two-way split would
/// set apart from everything else. None for fewer than three distinct levels.
fn three_classes(values: &[f32]) -> Option<(f32, f32)> {
    const BINS: usize = 128;
    let (lo, hi) = values.iter().fold((f32::INFINITY, f32::NEG_INFINITY), |(a, b), &x| (a.min(x), b.max(x)));
    // The values are finite; none at all leaves lo infinite and hi below it.
    if hi <= lo {
        return None;
    }
    let bin = |x: f32| ((((x - lo) / (hi - lo)) * (BINS - 1) as f32) as usize).min(BINS - 1);
    let mut count = [0.0f64; BINS + 1];
    let mut moment = [0.0f64; BINS + 1];
    for &x in values {
        let k = bin(x);
        count[k + 1] += 1.0;
        moment[k + 1] += k as f64;
    }
    for k in 0..BINS {
        count[k + 1] += count[k];
        moment[k + 1] += moment[k];
    }
    // Between-class variance up to constants: the sum over classes of (class moment)^2 / weight.
    let part = |a: usize, b: usize| {
        let w = count[b] - count[a];
        if w > 0.0 { (moment[b] - moment[a]).powi(2) / w } else { 0.0 }
    };
    let mut best: Option<(f64, usize, usize)> = None;
    for k1 in 1..BINS - 1 {
        for k2 in k1 + 1..BINS {
            if count[k1] == 0.0 || count[k2] == count[k1] || count[BINS] == count[k2] {
                continue;
            }
            let s = part(0, k1) + part(k1, k2) + part(k2, BINS);
            if best.is_none_or(|b| s > b.0) {
                best = Some((s, k1, k2));
            }
        }
    }
    let (_, k1, k2) = best?;
    let level = |k: usize| lo + k as f32 / (BINS - 1) as f32 * (hi - lo);
    Some((level(k1), level(k2)))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn three_classes_split_between_the_modes() {
        // Canopy about 2, ground about 5, a few person pixels about 12.
        let mut v: Vec<f32> = (0..700).map(|k| 2.0 + (k % 7) as f32 * 0.1).collect();
        v.extend((0..280).map(|k| 5.0 + (k % 5) as f32 * 0.1));
        v.extend((0..20).map(|k| 12.0 + (k % 3) as f32 * 0.1));
        let (t1, t2) = three_classes(&v).unwrap();
        assert!(t1 > 2.6 && t1 <= 5.0, "{t1}");
        assert!(t2 > 5.4 && t2 <= 12.0, "{t2}");
        assert_eq!(three_classes(&[1.0; 10]), None);
        assert_eq!(three_classes(&[1.0, 2.0]), None);
    }
}
