//! The planning study (`aos-agent study`): predefined, adaptive (the paper) and Bayesian search
//! over many random scenarios and operator priors, as the paper's Movie S4 compares them.
//!
//! The search decisions are the real ones ([`Search`], [`crate::plan::Planner`]); flying and
//! looking are modelled so that thousands of missions take seconds: straight-line transit at
//! 3 m/s and scans at 1 m/s, and a *sensor model* in place of render + integrate + detect (the
//! full pipeline runs in `aos-agent demo`). The sensor model, with its parameters on the command
//! line:
//! - an integral covers the cell-sized square under the aperture's centre (the virtual view at
//!   35 m AGL spans about 33 m);
//! - an object at normalised offset r = max(|dx|, |dy|) / (cell / 2) from the view centre is
//!   detected with probability `recall * (1 - 0.3 falloff r^2)`, with confidence
//!   `visibility * (1 - 0.7 falloff r^2)` times log-normal noise (sigma 0.2). The falloff is 0
//!   by default: the shipped detector finds persons at the rim of the view as often and as
//!   confidently as at its centre (below). `--falloff 1` is the pessimistic sensor the study
//!   used before it was measured;
//! - persons have a visibility drawn from `person_visibility`; warm distractors (rocks, animals)
//!   are persistent but weak (`distractor_visibility`), and each look adds Poisson clutter of weak
//!   spurious detections;
//! - detections are displaced by Gaussian geolocation error;
//! - an integral of fewer frames finds less: the probability and the confidence are scaled by
//!   [`SensorModel::relative_recall`] of the aperture's length (1 m per frame), the shipped
//!   detector's true positives at N frames against N = 30. Without it a shorter re-sample would
//!   cost nothing in the model.
//!
//! The person's side of the model is measured: `aos-agent eval --dataset TEST` on the held-out
//! simulated scenes prints what one look (one integral) sees. The defaults are the one-channel
//! detector's alone (the shipped one's are below): at N = 30 it detected 93 % of the
//! persons in view at 5 % confidence (151 of 163), 100/89/91/97 % by quarter of the view's
//! half-width from the centre, with confidence quartiles 0.45/0.51/0.55 (on the real F6 line 1,
//! `eval --f6`: 10 of 10 at every offset, quartiles 0.39/0.44/0.47). Its false-positive side
//! is not taken from there: those scenes carry warm rocks, stumps, animals and sunlit patches on
//! purpose, for training, and give 2.45 false positives per integral at 10 % (6.9 at 5 %), where
//! the paper's eight predefined flights made one false alert in all and F6 line 1 one per
//! integral. The defaults (0.15 distractors per cell, 0.3 clutter per look) are of the real
//! flights' order.
//!
//! Every mode flies until the *person* is confirmed (or coverage, or the path budget): a
//! confirmed false alarm is checked by the operator on its thumbnail and the search goes on, so
//! false alerts cost the team's attention (counted) rather than ending the mission.
//!
//! What the study shows (`--scenarios 5000 --priors smooth,cluttered --seed S`, S = 2-5;
//! figures in the issue notes):
//! - with informative priors adaptive search finds the person in 31-34 % less distance than the
//!   lawnmower at the median (smooth -34/-34/-31/-33 %, cluttered -31/-32/-34/-32 %), and finds
//!   as many persons (89.2-89.9 % against 89.2-90.5 %, within -1.0..+0.3 points per seed);
//!   Bayesian search flies 28-34 % less and finds 95.5-96.5 %, as it looks again at cells a
//!   scan missed;
//! - with uniform priors there is nothing to exploit: adaptive flies 1-3 % more (its re-samples);
//! - the table's last column, the median distance until the person's cell was first scanned,
//!   is the planner's own effect: 38-42 % sooner than the lawnmower;
//! - valued re-sampling ([`crate::mission::Resampling::Valued`], the default) is what makes the
//!   re-samples pay: the paper's immediate re-sample of every weak detection flies +14/-1 %
//!   against the lawnmower and finds 80/78 % of the persons (seed 11, 1,000 scenarios,
//!   smooth/cluttered), as it spends about as much path on re-samples of clutter as the
//!   potential field saves; valued re-sampling flies -33/-35 % and finds 90/88 %;
//! - the result rests on the false-positive rate. With about the clutter of the simulated test
//!   scenes (`--distractors 1.5 --clutter 3`; seed 2, 2,000 scenarios, smooth/cluttered)
//!   adaptive flies -23/+3 % against the lawnmower at the default `value_ref` 0.25, +25/+50 % at
//!   0.15 and -27/-8 % at 0.3, and finds 85-86 % of the persons against 91 %, while sparing the
//!   team most of the lawnmower's 53 false alerts per mission (10-11). What a cluttered forest
//!   costs is the detector's false positives (issue 5) more than the planner;
//! - the thermal signature check ([`crate::signature`]) that flight applies takes most of those
//!   away. The defaults above are the detector's alone; on the test scenes with the check, one
//!   look finds 90 % of the persons at 5 % (147 of 163) with confidence quartiles
//!   0.80/0.89/0.94 (`--recall 0.90 --person-visibility 0.85,0.92`), and the false positives at
//!   10 % fall to 0.73x on distractors and 0.06x elsewhere (`--distractors 1.1 --clutter
//!   0.18` for the test scenes' clutter above). Seed 2, 2,000 scenarios, smooth/cluttered:
//!   adaptive flies -28/-17 % against the lawnmower (from -23/+3 %), the lawnmower's false
//!   alerts per mission fall from 53/52 to 22/21, and persons found 86/86 % (adaptive),
//!   93.5/93.5 % (Bayesian). With the default false positives the check's person side alone
//!   changes little: -37/-31 % as before, 1-4 points fewer persons found;
//! - the detector that ships now (the peak image as second input, `models/README.md`) with the
//!   check, measured the same way at N = 30: one look finds 97 % of the persons at 5 % (158 of
//!   163), confidence quartiles 0.86/0.94/0.97 (`--recall 0.97 --person-visibility 0.90,0.97`);
//!   its false positives at 10 % are 0.97x the one-channel detector's alone on rocks, stumps
//!   and animals (65 against 67) and 0.11x elsewhere (7 against 64), so `--distractors 1.46
//!   --clutter 0.33`. Seeds 2/3/4, 2,000 scenarios, smooth/cluttered: adaptive flies
//!   -29/-18, -29/-21 and -29/-23 % against the lawnmower and finds 92.5/90.8, 92.7/93.3 and
//!   92.2/92.7 % of the persons (lawnmower 92.2-94.0 %, Bayesian 95.2-96.7 %); false alerts per
//!   mission 7.7/9.5 adaptive, 29.7/28.6 lawnmower (seed 2). The defaults stay the one-channel
//!   detector's alone, the study's pessimistic side.
//!
//! With the pessimistic sensor of before (`--falloff 1 --recall 0.9 --person-visibility
//! 0.15,0.8 --value-ref 0.15`), one look detected the person about 77 % of the time; neither the
//! lawnmower nor the paper's zeroing looks at a cell twice, so the median over all missions lay
//! late in the search and adaptive gained only 13-19 %.

use crate::mission::{GeoDetection, Search, SearchConfig, StopReason, Task};
use crate::plan::Mode;
use proto::grid::{CellPriors, GridSpec};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use rand_distr::{Distribution, LogNormal, Normal, Poisson};
use rayon::prelude::*;
use serde::Serialize;

/// Kinds of operator priors, as in the paper's Movie S4.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum PriorKind {
    /// No knowledge: every cell alike.
    Uniform,
    /// One to three smooth likely regions (a trail, a last known position, a valley).
    Smooth,
    /// Smooth regions plus cell-to-cell noise and isolated spikes.
    Cluttered,
}

/// Random priors of `kind` over `grid`.
pub fn random_priors(kind: PriorKind, grid: GridSpec, rng: &mut impl Rng) -> CellPriors {
    let (rows, cols) = (f64::from(grid.rows), f64::from(grid.cols));
    let mut v = vec![1.0f32; grid.cell_count()];
    if kind != PriorKind::Uniform {
        let blobs: Vec<(f64, f64, f64, f64)> = (0..rng.random_range(1..=3))
            .map(|_| {
                (
                    rng.random_range(0.0..cols),
                    rng.random_range(0.0..rows),
                    rng.random_range(1.0..(rows.max(cols) / 3.0).max(1.5)),
                    rng.random_range(0.5..1.0),
                )
            })
            .collect();
        let noise = LogNormal::new(0.0, 0.6).expect("sigma > 0");
        for id in grid.cells() {
            let (r, c) = grid.row_col(id).expect("cell of the grid");
            let (x, y) = (f64::from(c) + 0.5, f64::from(r) + 0.5);
            let mut p = 0.02;
            for (bx, by, s, w) in &blobs {
                p += w * (-((x - bx).powi(2) + (y - by).powi(2)) / (2.0 * s * s)).exp();
            }
            if kind == PriorKind::Cluttered {
                p *= noise.sample(rng);
                if rng.random_bool(0.05) {
                    p += rng.random_range(0.3..1.0);
                }
            }
            v[usize::from(id.0)] = p as f32;
        }
    }
    CellPriors::new(grid, 1, v).expect("finite non-negative priors")
}

/// A point drawn from the priors: a cell with probability proportional to its prior, then
/// uniformly inside it (`margin` metres from its edges).
pub fn sample_from_priors(priors: &CellPriors, margin: f64, rng: &mut impl Rng) -> [f64; 2] {
    let p = priors.normalised();
    let mut u: f32 = rng.random();
    let mut cell = p.len() - 1;
    for (i, pi) in p.iter().enumerate() {
        if u < *pi {
            cell = i;
            break;
        }
        u -= pi;
    }
    let g = priors.grid;
    let c = g.center(proto::CellId(cell as u16)).expect("cell of the grid");
    let h = (g.cell_size / 2.0 - margin).max(0.0);
    [c.e + rng.random_range(-h..=h), c.n + rng.random_range(-h..=h)]
}

/// The sensor model's parameters.
#[derive(Debug, Clone, Serialize)]
pub struct SensorModel {
    pub recall: f64,
    /// How much an object off the view's centre loses: the probability is scaled by
    /// `1 - 0.3 falloff r^2` and the confidence by `1 - 0.7 falloff r^2` (1: the terms above; 0:
    /// no loss, as the shipped detector measures on simulated scenes, `aos-agent eval`'s
    /// one-look table).
    pub falloff: f64,
    pub person_visibility: [f64; 2],
    pub distractors_per_cell: f64,
    pub distractor_visibility: [f64; 2],
    pub clutter_per_look: f64,
    pub geolocation_sigma_m: f64,
}

/// The one-channel detector's true positives (alone, as the study's defaults) at the 10 %
/// threshold on the held-out simulated scenes per window size N (models/README.md): N, true
/// positives. The shipped detector's, as in flight (96, 117, 137, 144, 150, 156, 155), give
/// relative recalls within 3 points of these.
const TRUE_POSITIVES_BY_N: [(f64, f64); 7] =
    [(1.0, 98.0), (5.0, 116.0), (10.0, 134.0), (15.0, 142.0), (20.0, 148.0), (25.0, 151.0), (30.0, 151.0)];

impl SensorModel {
    /// How much an integral of `frames` frames finds relative to one of 30 (1 beyond 30),
    /// interpolated in `TRUE_POSITIVES_BY_N`.
    pub fn relative_recall(frames: f64) -> f64 {
        let t = &TRUE_POSITIVES_BY_N;
        let full = t[t.len() - 1].1;
        let n = frames.clamp(t[0].0, t[t.len() - 1].0);
        t.windows(2)
            .find(|w| n <= w[1].0)
            .map_or(1.0, |w| (w[0].1 + (w[1].1 - w[0].1) * (n - w[0].0) / (w[1].0 - w[0].0)) / full)
    }
}

impl Default for SensorModel {
    fn default() -> Self {
        SensorModel {
            // The person's side as the shipped detector measures it (`aos-agent eval`'s
            // one-look table on the held-out simulated scenes, N = 30): 93 % of persons in view
            // detected at 5 % (151 of 163), with no trend from the centre to the rim
            // (100/89/91/97 % by quarter of the half-width), confidence quartiles
            // 0.45/0.51/0.55, which a visibility of 0.45-0.55 times the log-normal noise
            // gives. Until 2026-12 these were guesses: recall 0.9, falloff 1, visibility
            // 0.15-0.8, one look detecting the person about 77 % of the time.
            recall: 0.93,
            falloff: 0.0,
            person_visibility: [0.45, 0.55],
            distractors_per_cell: 0.15,
            distractor_visibility: [0.04, 0.2],
            clutter_per_look: 0.3,
            geolocation_sigma_m: 1.5,
        }
    }
}

/// One scenario: a grid, priors, the person and the distractors.
#[derive(Debug, Clone)]
pub struct Scenario {
    pub priors: CellPriors,
    pub kind: PriorKind,
    pub person: [f64; 2],
    pub person_visibility: f64,
    pub distractors: Vec<([f64; 2], f64)>,
    pub seed: u64,
}

impl Scenario {
    pub fn random(kind: PriorKind, grid: GridSpec, model: &SensorModel, seed: u64) -> Scenario {
        let mut rng = StdRng::seed_from_u64(seed);
        let priors = random_priors(kind, grid, &mut rng);
        let person = sample_from_priors(&priors, 1.0, &mut rng);
        let [lo, hi] = model.person_visibility;
        let person_visibility = rng.random_range(lo..=hi);
        let n = Poisson::new((model.distractors_per_cell * grid.cell_count() as f64).max(1e-9))
            .expect("rate > 0")
            .sample(&mut rng) as usize;
        let (ext_e, ext_n) = grid.extent();
        let [dlo, dhi] = model.distractor_visibility;
        let distractors = (0..n)
            .map(|_| {
                let at = [grid.origin_e + rng.random_range(0.0..ext_e), grid.origin_n + rng.random_range(0.0..ext_n)];
                (at, rng.random_range(dlo..=dhi))
            })
            .collect();
        Scenario { priors, kind, person, person_visibility, distractors, seed }
    }
}

/// What one mission in one mode did.
#[derive(Debug, Clone, Serialize)]
pub struct Outcome {
    pub mode: Mode,
    pub found: bool,
    /// Distance and time until the person was confirmed (or the whole mission if not).
    pub distance_m: f64,
    pub time_s: f64,
    /// Distance flown when the first scan of the person's cell ended (`None`: never scanned).
    /// The planner's own effect: how soon it brings the camera over the person.
    pub reached_m: Option<f64>,
    pub false_alerts: usize,
    pub apertures: usize,
    pub stop: Option<StopReason>,
}

/// Flies one scenario in `mode` with the sensor model.
pub fn run_mission(s: &Scenario, mode: Mode, cfg: &SearchConfig, model: &SensorModel) -> Outcome {
    let mut rng = StdRng::seed_from_u64(s.seed ^ 0x5ca1_ab1e ^ (mode as u64) << 32);
    let mut search = Search::new(&s.priors, SearchConfig { mode, stop_after_confirmed: 0, ..cfg.clone() });
    let g = s.priors.grid;
    let mut at = [g.origin_e, g.origin_n];
    let mut time = 0.0;
    let mut found_at = None;
    let mut reached_m = None;
    let person_cell = g.cell_at(s.person[0], s.person[1]);
    let noise = LogNormal::new(0.0, 0.2).expect("sigma > 0");
    let geo = Normal::new(0.0, model.geolocation_sigma_m.max(1e-9)).expect("sigma > 0");
    let clutter = Poisson::new(model.clutter_per_look.max(1e-9)).expect("rate > 0");
    while let Some(task) = search.next_task(at) {
        let a = *task.aperture();
        let transit = (a.start[0] - at[0]).hypot(a.start[1] - at[1]);
        search.distance_m += transit + a.length();
        time += transit / cfg.transit_speed_mps + a.length() / cfg.scan_speed_mps + 2.0;
        at = a.end;
        let c = a.centre();
        let half = g.cell_size / 2.0;
        let frames = a.length().round().max(1.0);
        let fewer = SensorModel::relative_recall(frames);
        let mut dets = Vec::new();
        let mut look = |p: [f64; 2], vis: f64, rng: &mut StdRng| {
            let r = ((p[0] - c[0]).abs().max((p[1] - c[1]).abs())) / half;
            let r2 = model.falloff * r * r;
            if r > 1.0 || !rng.random_bool((fewer * model.recall * (1.0 - 0.3 * r2)).clamp(0.0, 1.0)) {
                return;
            }
            let conf = (fewer * vis * (1.0 - 0.7 * r2) * noise.sample(rng)).clamp(0.0, 1.0) as f32;
            dets.push(GeoDetection {
                position: [p[0] + geo.sample(rng), p[1] + geo.sample(rng), 0.0],
                confidence: conf,
                box_w: 20.0,
                box_h: 30.0,
            });
        };
        look(s.person, s.person_visibility, &mut rng);
        for (p, v) in &s.distractors {
            look(*p, *v, &mut rng);
        }
        for _ in 0..clutter.sample(&mut rng) as usize {
            let p = [c[0] + rng.random_range(-half..half), c[1] + rng.random_range(-half..half)];
            let conf = rng.random_range(0.05..0.12);
            dets.push(GeoDetection { position: [p[0], p[1], 0.0], confidence: conf, box_w: 20.0, box_h: 30.0 });
        }
        search.complete(&task, &dets, time, frames.min(255.0) as u8, None);
        if reached_m.is_none() && matches!(task, Task::Scan(_)) && person_cell.is_some_and(|c| a.cell == Some(c)) {
            reached_m = Some(search.distance_m);
        }
        if person_confirmed(&search, s.person, 5.0) {
            found_at = Some((search.distance_m, time));
            break;
        }
    }
    let false_alerts = search
        .candidates
        .iter()
        .filter(|c| c.state == proto::wire::Verdict::Confirmed)
        .filter(|c| (c.position[0] - s.person[0]).hypot(c.position[1] - s.person[1]) > 5.0)
        .count();
    let (distance_m, time_s) = found_at.unwrap_or((search.distance_m, time));
    Outcome {
        mode,
        found: found_at.is_some(),
        distance_m,
        time_s,
        reached_m,
        false_alerts,
        apertures: search.apertures,
        stop: search.stop,
    }
}

fn person_confirmed(s: &Search, p: [f64; 2], radius: f64) -> bool {
    s.candidates.iter().any(|c| {
        c.state == proto::wire::Verdict::Confirmed && (c.position[0] - p[0]).hypot(c.position[1] - p[1]) <= radius
    })
}

/// One row of the study's table.
#[derive(Debug, Clone, Serialize)]
pub struct Row {
    pub priors: PriorKind,
    pub mode: Mode,
    pub missions: usize,
    pub found_pct: f64,
    /// Medians over the missions that found the person.
    pub median_distance_m: f64,
    pub median_time_s: f64,
    pub false_alerts_per_mission: f64,
    /// Median distance to find over all missions, a miss counting as never found (infinite):
    /// `None` when half or more missed. Fair across modes that find different numbers.
    pub median_distance_all_m: Option<f64>,
    /// 90 % interval of that median relative to predefined's (ratio), by a paired bootstrap
    /// over the scenarios: how far the table's figure can be trusted at this many scenarios
    /// (`None` for predefined itself).
    pub vs_predefined_90: Option<[f64; 2]>,
    /// Median distance until the person's cell was first scanned, over all missions (never
    /// scanned counting as infinite): the planner alone, whatever the sensor then made of it.
    pub median_reached_m: Option<f64>,
}

/// Median distance to find over `missions` (indices into `all`), misses counting as never.
fn median_all(all: &[&Outcome], missions: impl Iterator<Item = usize>) -> Option<f64> {
    median_or_never(missions.map(|i| all[i].found.then_some(all[i].distance_m)))
}

/// Median of distances where `None` is never (infinite): `None` when half or more are.
fn median_or_never(distances: impl Iterator<Item = Option<f64>>) -> Option<f64> {
    Some(median(distances.map(|d| d.unwrap_or(f64::INFINITY)).collect())).filter(|d| d.is_finite())
}

/// 5th and 95th percentiles of median_all(mode) / median_all(base) over `rounds` resamplings of
/// the scenarios with replacement, the same scenarios for both (they are paired).
fn paired_interval(base: &[&Outcome], mode: &[&Outcome], rounds: usize, seed: u64) -> Option<[f64; 2]> {
    let mut rng = StdRng::seed_from_u64(seed);
    let n = base.len();
    let mut ratios: Vec<f64> = (0..rounds)
        .filter_map(|_| {
            let pick: Vec<usize> = (0..n).map(|_| rng.random_range(0..n)).collect();
            let b = median_all(base, pick.iter().copied())?;
            // A mode that misses half of a resample: as far as never.
            Some(median_all(mode, pick.iter().copied()).map_or(f64::INFINITY, |m| m / b))
        })
        .collect();
    if ratios.len() < rounds / 2 {
        return None;
    }
    ratios.sort_by(f64::total_cmp);
    let at = |q: f64| ratios[((ratios.len() - 1) as f64 * q).round() as usize];
    Some([at(0.05), at(0.95)])
}

fn median(mut v: Vec<f64>) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 { v[n / 2] } else { (v[n / 2 - 1] + v[n / 2]) / 2.0 }
}

/// Runs `scenarios` random scenarios per prior kind in every mode (in parallel).
pub fn run(
    scenarios: usize,
    grid: GridSpec,
    kinds: &[PriorKind],
    cfg: &SearchConfig,
    model: &SensorModel,
    seed: u64,
    tick: &(dyn Fn() + Sync),
) -> Vec<Row> {
    // Predefined first: the others are compared with it.
    let modes = [Mode::Predefined, Mode::Adaptive, Mode::Bayesian];
    let mut rows = Vec::new();
    for (k, kind) in kinds.iter().enumerate() {
        let outcomes: Vec<Vec<Outcome>> = (0..scenarios)
            .into_par_iter()
            .map(|i| {
                let s = Scenario::random(*kind, grid, model, seed ^ ((k as u64) << 40) ^ (i as u64 * 0x9e37_79b9));
                let o = modes.iter().map(|m| run_mission(&s, *m, cfg, model)).collect();
                tick();
                o
            })
            .collect();
        let base: Vec<&Outcome> = outcomes.iter().map(|o| &o[0]).collect();
        for (mi, mode) in modes.iter().enumerate() {
            let os: Vec<&Outcome> = outcomes.iter().map(|o| &o[mi]).collect();
            let found: Vec<&&Outcome> = os.iter().filter(|o| o.found).collect();
            rows.push(Row {
                priors: *kind,
                mode: *mode,
                missions: os.len(),
                found_pct: 100.0 * found.len() as f64 / os.len().max(1) as f64,
                median_distance_m: median(found.iter().map(|o| o.distance_m).collect()),
                median_time_s: median(found.iter().map(|o| o.time_s).collect()),
                false_alerts_per_mission: os.iter().map(|o| o.false_alerts as f64).sum::<f64>()
                    / os.len().max(1) as f64,
                median_distance_all_m: median_all(&os, 0..os.len()),
                vs_predefined_90: (*mode != Mode::Predefined)
                    .then(|| paired_interval(&base, &os, 500, seed ^ k as u64))
                    .flatten(),
                median_reached_m: median_or_never(os.iter().map(|o| o.reached_m)),
            });
        }
    }
    rows
}

/// The table as Markdown, with each mode's median distance relative to predefined and its 90 %
/// bootstrap interval (at 200 scenarios it spans about 40 points; at 1,000, about 20).
pub fn table(rows: &[Row]) -> String {
    let mut s = String::from(
        "| priors | mode | found | median distance to find (all, misses = never) | vs predefined (90 % interval) | median distance (found only) | median time (found only) | false alerts / mission | median distance to the person's cell scan (all) |\n|---|---|---|---|---|---|---|---|---|\n",
    );
    let fmt = |d: Option<f64>| d.map_or("not reached".to_string(), |d| format!("{d:.0} m"));
    for r in rows {
        let base_row = rows.iter().find(|b| b.priors == r.priors && b.mode == Mode::Predefined);
        let base = base_row.and_then(|b| b.median_distance_all_m);
        let pct = |x: f64| if x.is_finite() { format!("{:+.0}", (x - 1.0) * 100.0) } else { "never".into() };
        let rel = match (base, r.median_distance_all_m) {
            (Some(b), Some(d)) => match r.vs_predefined_90 {
                Some([lo, hi]) => format!("{} % ({}..{})", pct(d / b), pct(lo), pct(hi)),
                None => format!("{} %", pct(d / b)),
            },
            _ => "-".into(),
        };
        let reached = match (r.median_reached_m, base_row.and_then(|b| b.median_reached_m)) {
            (Some(d), Some(b)) => format!("{d:.0} m ({} %)", pct(d / b)),
            (d, _) => fmt(d),
        };
        s += &format!(
            "| {:?} | {:?} | {:.1} % of {} | {} | {} | {:.0} m | {:.0} s | {:.2} | {} |\n",
            r.priors,
            r.mode,
            r.found_pct,
            r.missions,
            fmt(r.median_distance_all_m),
            rel,
            r.median_distance_m,
            r.median_time_s,
            r.false_alerts_per_mission,
            reached
        );
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mission::Resampling;

    #[test]
    fn priors_place_persons_where_they_are_likely() {
        let g = GridSpec::new(0.0, 0.0, 30.0, 4, 4).unwrap();
        let mut v = vec![0.0f32; 16];
        v[5] = 1.0;
        let p = CellPriors::new(g, 1, v).unwrap();
        let mut rng = StdRng::seed_from_u64(1);
        for _ in 0..50 {
            let at = sample_from_priors(&p, 1.0, &mut rng);
            assert_eq!(g.cell_at(at[0], at[1]), Some(proto::CellId(5)));
        }
        let smooth = random_priors(PriorKind::Smooth, g, &mut rng);
        assert!(smooth.values.iter().any(|x| (*x - smooth.values[0]).abs() > 1e-3), "smooth priors vary");
    }

    #[test]
    fn fewer_frames_find_less_as_the_shipped_detector_does() {
        assert_eq!(SensorModel::relative_recall(30.0), 1.0);
        assert_eq!(SensorModel::relative_recall(45.0), 1.0);
        assert!((SensorModel::relative_recall(20.0) - 148.0 / 151.0).abs() < 1e-12);
        assert!((SensorModel::relative_recall(12.5) - 138.0 / 151.0).abs() < 1e-12);
        assert!((SensorModel::relative_recall(0.0) - 98.0 / 151.0).abs() < 1e-12);
        let r: Vec<f64> = (1..=30).map(|n| SensorModel::relative_recall(f64::from(n))).collect();
        assert!(r.windows(2).all(|w| w[0] <= w[1]), "{r:?}");
    }

    #[test]
    fn the_interval_brackets_the_ratio_of_paired_medians() {
        let o = |d: f64, found: bool| Outcome {
            mode: Mode::Predefined,
            found,
            distance_m: d,
            time_s: d,
            reached_m: Some(d),
            false_alerts: 0,
            apertures: 1,
            stop: None,
        };
        let base: Vec<Outcome> = (1..=101).map(|i| o(f64::from(i) * 10.0, true)).collect();
        let twice: Vec<Outcome> = base.iter().map(|b| o(b.distance_m * 2.0, true)).collect();
        let (b, t): (Vec<&Outcome>, Vec<&Outcome>) = (base.iter().collect(), twice.iter().collect());
        // Paired: every resample's ratio is exactly 2.
        assert_eq!(paired_interval(&b, &t, 200, 1), Some([2.0, 2.0]));
        // Unpaired noise widens it around the point ratio.
        let shuffled: Vec<Outcome> = (0..101).map(|i| o(twice[(i * 37) % 101].distance_m, true)).collect();
        let [lo, hi] = paired_interval(&b, &shuffled.iter().collect::<Vec<_>>(), 500, 1).unwrap();
        assert!(lo < 2.0 && hi > 2.0 && lo > 1.3 && hi < 3.0, "{lo}..{hi}");
        // A mode that misses most persons is never as short.
        let missing: Vec<Outcome> = base.iter().map(|b| o(b.distance_m, b.distance_m < 300.0)).collect();
        assert_eq!(paired_interval(&b, &missing.iter().collect::<Vec<_>>(), 100, 1), Some([f64::INFINITY; 2]));
    }

    #[test]
    fn without_falloff_persons_off_centre_are_found_as_often() {
        let g = GridSpec::new(0.0, 0.0, 30.0, 8, 8).unwrap();
        let found = |falloff| {
            let model = SensorModel { falloff, ..SensorModel::default() };
            let rows = run(300, g, &[PriorKind::Smooth], &SearchConfig::default(), &model, 5, &|| {});
            rows.into_iter().find(|r| r.mode == Mode::Predefined).unwrap().found_pct
        };
        // The lawnmower looks once, so it finds what one look finds: off-centre persons are
        // missed, or seen below the 10 % confirmation, with the falloff, and
        // not without it (78 % against 90 % found here).
        let (with, without) = (found(1.0), found(0.0));
        assert!(without > with + 3.0, "found {with} % with the falloff, {without} % without");
    }

    #[test]
    fn valued_resampling_flies_less_and_finds_more_than_the_papers_with_clutter() {
        let g = GridSpec::new(0.0, 0.0, 30.0, 8, 8).unwrap();
        let model = SensorModel::default();
        let adaptive = |resampling| {
            let cfg = SearchConfig { resampling, ..SearchConfig::default() };
            let rows = run(300, g, &[PriorKind::Smooth], &cfg, &model, 11, &|| {});
            rows.into_iter().find(|r| r.mode == Mode::Adaptive).unwrap()
        };
        let (paper, valued) = (adaptive(Resampling::Immediate), adaptive(Resampling::Valued));
        let d = |r: &Row| r.median_distance_all_m.unwrap_or(f64::INFINITY);
        assert!(d(&valued) < 0.85 * d(&paper), "valued {valued:?}\npaper {paper:?}");
        assert!(valued.found_pct >= paper.found_pct, "valued {valued:?}\npaper {paper:?}");
        assert!(valued.false_alerts_per_mission <= paper.false_alerts_per_mission, "{valued:?}\n{paper:?}");
    }

    #[test]
    fn with_the_measured_sensor_adaptive_search_is_a_third_shorter() {
        // The default sensor model, clutter and distractors included; seed 8 was used neither
        // to choose value_ref (6, 7) nor for the reported figures (2-5). Measured here: -31 %
        // and -36 % (90 % intervals about -36..-25 and -41..-31), 87.9/88.6 % of the persons
        // found against 90.1/90.0 %.
        let g = GridSpec::new(0.0, 0.0, 30.0, 8, 8).unwrap();
        let rows = run(
            1000,
            g,
            &[PriorKind::Smooth, PriorKind::Cluttered],
            &SearchConfig::default(),
            &SensorModel::default(),
            8,
            &|| {},
        );
        for kind in [PriorKind::Smooth, PriorKind::Cluttered] {
            let get = |m: Mode| rows.iter().find(|r| r.priors == kind && r.mode == m).unwrap();
            let (pre, ada) = (get(Mode::Predefined), get(Mode::Adaptive));
            let (p, a) = (pre.median_distance_all_m.unwrap(), ada.median_distance_all_m.unwrap());
            assert!(a < 0.78 * p, "{}", table(&rows));
            assert!(ada.found_pct >= pre.found_pct - 3.0, "{}", table(&rows));
        }
    }

    #[test]
    fn informative_priors_make_the_adaptive_search_shorter() {
        // A clean sensor (no distractors, no clutter): the planner's own effect.
        let g = GridSpec::new(0.0, 0.0, 30.0, 8, 8).unwrap();
        let model = SensorModel { distractors_per_cell: 0.0, clutter_per_look: 0.0, ..SensorModel::default() };
        // 1,000 scenarios: at 100 the median's 90 % interval spans about 50 points.
        let rows = run(1000, g, &[PriorKind::Cluttered], &SearchConfig::default(), &model, 7, &|| {});
        let get = |m: Mode| rows.iter().find(|r| r.mode == m).unwrap();
        let (pre, ada) = (get(Mode::Predefined), get(Mode::Adaptive));
        let (p, a) = (pre.median_distance_all_m.unwrap(), ada.median_distance_all_m.unwrap());
        assert!(a < 0.85 * p, "{}", table(&rows));
        assert!(ada.found_pct >= pre.found_pct - 10.0, "{}", table(&rows));
        // Bayesian revisits cells: it finds more than the paper's zeroing.
        assert!(get(Mode::Bayesian).found_pct > ada.found_pct, "{}", table(&rows));
        // The planner alone brings the camera over the person much sooner (37-45 % at seeds 3-5
        // and 7); the median to find gains less, as it sits where the planner's lead is smaller.
        let reach = |r: &Row| r.median_reached_m.unwrap();
        assert!(reach(ada) < 0.75 * reach(pre), "{}", table(&rows));
        for r in &rows {
            assert!(reach(r) <= r.median_distance_all_m.unwrap(), "found before reached? {}", table(&rows));
        }
        // The lawnmower confirms on its first look: it finds where it reaches.
        for i in 0..50 {
            let s = Scenario::random(PriorKind::Cluttered, g, &model, 100 + i);
            let o = run_mission(&s, Mode::Predefined, &SearchConfig::default(), &model);
            assert!(o.reached_m.is_some(), "{o:?}");
            if o.found {
                assert_eq!(o.reached_m, Some(o.distance_m), "{o:?}");
            }
        }
    }
}
