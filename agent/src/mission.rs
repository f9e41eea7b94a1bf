//! The search as a state machine, free of I/O: which aperture to fly next (a cell scan from the
//! planner or a re-sample of a weak detection), what each finished aperture's detections mean
//! (new candidates, confirmations, rejections), and when to stop. The flight loop
//! ([`crate::fly`]) drives it with real frames over MAVLink; the study ([`crate::study`]) drives
//! it with a sensor model in virtual time. Both therefore test the same decisions.

use crate::plan::{Aperture, Axis, Mode, Planner, Thresholds, Verdict};
use proto::grid::CellPriors;
use proto::ids::{CellId, DetectionId};
use serde::{Deserialize, Serialize};
use std::collections::VecDeque;

/// The search rules (the paper's values by default).
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SearchConfig {
    pub mode: Mode,
    /// Weak detection: triggers a re-sample (paper: 5 %).
    pub weak: f32,
    /// Confirmation after a re-sample (paper: 10 %).
    pub confirm: f32,
    /// How far a re-sample may fall below the first look and still confirm (paper: 0; default
    /// 0.5, see [`Thresholds`] and the study in the issue note).
    pub drop_tolerance: f32,
    /// Stop after this many confirmed persons (0 = search on until covered or out of path).
    /// Not in predefined mode: a fixed flight plan is flown to its end.
    pub stop_after_confirmed: usize,
    /// Path budget, metres (transit and scans).
    pub budget_m: f64,
    /// Re-samples of one candidate before it is left undecided.
    pub max_resamples: u8,
    /// Re-samples queued from one aperture (the strongest detections first).
    pub max_resamples_per_scan: usize,
    /// Detections closer than this to a known candidate are the same object, metres (two looks
    /// each geolocated within a few metres, through GPS and compass errors).
    pub merge_radius_m: f64,
    /// Probability of detection per scan in Bayesian mode.
    pub pod: f64,
    /// Length of a re-sample's aperture, metres (the paper leaves it open; the cell scans are a
    /// cell long). Centred on the candidate, a re-sample of 20 frames finds about as much as one
    /// of 30: the shipped detector's true positives at N = 20 are 98 % of those at N = 30, and
    /// the paper's fit AP(N) gives 99 % (models/README.md). In `aos-agent study` (5,000
    /// scenarios, seeds 2 and 3) 20 m instead of 30 m took 2-4 points more off adaptive's and
    /// Bayesian's distance than the lawnmower's, finding as many persons.
    pub resample_length_m: f64,
    pub scan_speed_mps: f64,
    pub transit_speed_mps: f64,
    /// When candidates are re-sampled.
    pub resampling: Resampling,
    /// [`Resampling::Valued`]: the confidence at which a candidate is worth as much as its cell
    /// was before the scan. 0.25: the shipped detector gives persons about 0.5 (quartiles
    /// 0.45-0.55, `aos-agent eval`'s one-look table) and most false positives under 0.1; in
    /// `aos-agent study` with that sensor (5,000 scenarios per kind, seeds 6 and 7, where it was
    /// chosen) 0.25 flew 2-4 points less than 0.15 and 10 less than 0.1 (seed 6), with fewer
    /// false alerts; 0.2-0.3 lay within 3 points of each other.
    pub value_ref: f32,
}

/// When a candidate (a detection of at least `weak`) gets its re-sample.
///
/// Why `Valued` is the default: in `aos-agent study` (1,000 scenarios per kind, seed 11, the
/// sensor model with clutter and warm distractors) the paper's immediate re-samples of every
/// weak detection cost about as much path as the potential field saves: adaptive search flew
/// +14 % (smooth priors) and -1 % (cluttered) against the lawnmower and found 80 % and 78 % of
/// the persons; valued re-sampling flew -33 % and -35 % and found 90 % and 88 %.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum Resampling {
    /// The paper: right after the scan that saw it, nearest first.
    Immediate,
    /// Beyond the paper: a candidate is a point of probability in the potential field, and is
    /// re-sampled when its potential beats every cell's (see [`Search::next_task`]).
    Valued,
}

impl SearchConfig {
    /// Why `resample_length_m` does not suit cells of `cell_size` metres, if it does not: at
    /// least 5 m (five frames), at most two cells.
    pub fn resample_length_problem(&self, cell_size: f64) -> Option<String> {
        let l = self.resample_length_m;
        (!(l >= 5.0 && l <= 2.0 * cell_size)).then(|| {
            format!("resample length {l} m must be at least 5 m and at most two cells ({} m)", 2.0 * cell_size)
        })
    }
}

impl Default for SearchConfig {
    fn default() -> Self {
        SearchConfig {
            mode: Mode::Adaptive,
            weak: 0.05,
            confirm: 0.10,
            drop_tolerance: 0.5,
            stop_after_confirmed: 1,
            budget_m: 5000.0,
            max_resamples: 2,
            max_resamples_per_scan: 3,
            merge_radius_m: 6.0,
            pod: 0.7,
            resample_length_m: 20.0,
            scan_speed_mps: 1.0,
            transit_speed_mps: 3.0,
            resampling: Resampling::Valued,
            value_ref: 0.25,
        }
    }
}

/// A detection of one aperture, geolocated.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct GeoDetection {
    /// Mission ENU metres on the focal surface.
    pub position: [f64; 3],
    pub confidence: f32,
    pub box_w: f32,
    pub box_h: f32,
}

/// One look at a candidate.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Look {
    pub time_s: f64,
    pub confidence: f32,
    pub axis: Axis,
    pub frames: u8,
}

/// A detection the search follows up.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Candidate {
    pub id: DetectionId,
    pub position: [f64; 3],
    pub cell: Option<CellId>,
    pub box_w: f32,
    pub box_h: f32,
    pub looks: Vec<Look>,
    pub state: proto::wire::Verdict,
}

impl Candidate {
    pub fn last_confidence(&self) -> f32 {
        self.looks.last().map_or(0.0, |l| l.confidence)
    }
}

/// What the next aperture is for.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub enum Task {
    Scan(Aperture),
    /// A re-sample of candidate `candidate` (index into [`Search::candidates`]).
    Resample {
        candidate: usize,
        aperture: Aperture,
    },
}

impl Task {
    pub fn aperture(&self) -> &Aperture {
        match self {
            Task::Scan(a) | Task::Resample { aperture: a, .. } => a,
        }
    }
}

/// Why a search ended: the wire's, since the ground is told ([`proto::wire::Ended`]).
pub use proto::StopReason;

/// What an operator's command means for the flight loop.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Applied {
    /// Applied to the search (a parameter, the mode).
    Done,
    /// Hold position until resumed.
    Pause,
    Resume,
    /// The search has stopped; the loop flies home.
    ReturnHome,
    Refused(&'static str),
}

/// What changed after an aperture: each entry is a candidate index and the look just added
/// (sample number = looks - 1), ready to become an `Alert`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct Update {
    pub candidate: usize,
    pub sample: u8,
}

/// The search's whole state.
#[derive(Debug, Clone)]
pub struct Search {
    pub cfg: SearchConfig,
    pub planner: Planner,
    pub thresholds: Thresholds,
    pub candidates: Vec<Candidate>,
    queue: VecDeque<Task>,
    /// [`Resampling::Valued`]: candidates waiting for their re-sample.
    pending: Vec<usize>,
    /// Each candidate's value, beside [`Search::candidates`] (read by valued re-sampling).
    values: Vec<f64>,
    pub stop: Option<StopReason>,
    /// Path flown so far, metres (the driver adds to it).
    pub distance_m: f64,
    pub apertures: usize,
}

impl Search {
    pub fn new(priors: &CellPriors, cfg: SearchConfig) -> Search {
        Search {
            planner: Planner::new(priors, cfg.mode, cfg.pod),
            thresholds: Thresholds { weak: cfg.weak, confirm: cfg.confirm, drop_tolerance: cfg.drop_tolerance },
            cfg,
            candidates: Vec::new(),
            queue: VecDeque::new(),
            pending: Vec::new(),
            values: Vec::new(),
            stop: None,
            distance_m: 0.0,
            apertures: 0,
        }
    }

    pub fn confirmed(&self) -> usize {
        self.candidates.iter().filter(|c| c.state == proto::wire::Verdict::Confirmed).count()
    }

    /// New operator priors: the planner restarts from them, keeping which cells were scanned
    /// (their probability is applied again as if scanned, so the plan changes only where the
    /// operator changed it).
    pub fn set_priors(&mut self, priors: &CellPriors) {
        let scanned = self.planner.scanned.clone();
        let mut planner = Planner::new(priors, self.cfg.mode, self.cfg.pod);
        if planner.grid == self.planner.grid {
            for (i, n) in scanned.iter().enumerate() {
                for _ in 0..*n {
                    planner.record_scan(CellId(i as u16), None);
                }
            }
        }
        self.planner = planner;
    }

    /// Priors from the operator (the uplink): accepted if they are for this search's grid
    /// (to the uplink's decimetre), applied as [`Search::set_priors`].
    pub fn accept_priors(&mut self, priors: &CellPriors) -> Result<(), String> {
        let (a, b) = (&self.planner.grid, &priors.grid);
        let close = |x: f64, y: f64| (x - y).abs() < 0.06;
        if !(a.rows == b.rows
            && a.cols == b.cols
            && close(a.origin_e, b.origin_e)
            && close(a.origin_n, b.origin_n)
            && close(a.cell_size, b.cell_size))
        {
            return Err(format!(
                "priors for a {}x{} grid at ({:.1}, {:.1}) m do not fit this search's {}x{} grid at ({:.1}, {:.1}) m",
                b.rows, b.cols, b.origin_e, b.origin_n, a.rows, a.cols, a.origin_e, a.origin_n
            ));
        }
        let own = CellPriors { grid: *a, ..priors.clone() };
        self.set_priors(&own);
        Ok(())
    }

    /// The next aperture from `at` (mission east, north), or `None` with [`Search::stop`] set.
    ///
    /// Queued re-samples (the paper's immediate ones, and a candidate's follow-up when its
    /// re-sample was undecided) come first. With [`Resampling::Valued`], a waiting candidate is
    /// flown when its potential, Eq. 1 with its value for P, is at least the best cell's; once
    /// every cell is scanned, the waiting ones are flown in order of potential before the search
    /// counts as covered.
    pub fn next_task(&mut self, at: [f64; 2]) -> Option<Task> {
        if self.stop.is_some() {
            return None;
        }
        if self.distance_m >= self.cfg.budget_m {
            self.stop = Some(StopReason::Budget);
            return None;
        }
        // Re-samples first, nearest first (the paper flies them right after the scan).
        if !self.queue.is_empty() {
            let d = |t: &Task| {
                let a = t.aperture();
                (a.start[0] - at[0]).hypot(a.start[1] - at[1])
            };
            let best = (0..self.queue.len())
                .min_by(|i, j| d(&self.queue[*i]).total_cmp(&d(&self.queue[*j])))
                .expect("queue is not empty");
            return self.queue.remove(best);
        }
        if let Some(k) = self.best_pending(at) {
            let c = self.pending.swap_remove(k);
            let cand = &self.candidates[c];
            let axis = cand.looks.last().map_or(Axis::EastWest, |l| l.axis);
            let aperture =
                self.planner.resample([cand.position[0], cand.position[1]], axis, at, self.cfg.resample_length_m);
            return Some(Task::Resample { candidate: c, aperture });
        }
        match self.planner.next_scan(at) {
            Some(a) => Some(Task::Scan(a)),
            None => {
                self.stop = Some(StopReason::Covered);
                None
            }
        }
    }

    /// Gives back a task the drone set out on but did not fly, or flew without usable frames
    /// (the operator's orders broke it off; the camera or the GPS failed): a re-sample waits
    /// again in the queue, a scan's cell is planned afresh.
    pub fn put_back(&mut self, task: Task) {
        match task {
            Task::Scan(_) => self.planner.take_back_cell(),
            Task::Resample { .. } => self.queue.push_front(task),
        }
    }

    /// The waiting candidate whose potential (Eq. 1 with its value for P) beats every cell's
    /// from `at`, if any; with no cell left, the best waiting one.
    fn best_pending(&self, at: [f64; 2]) -> Option<usize> {
        let (k, best) = self
            .pending
            .iter()
            .enumerate()
            .map(|(k, c)| {
                let p = self.candidates[*c].position;
                (k, self.planner.potential_of(self.values[*c], [p[0], p[1]], at))
            })
            .max_by(|a, b| a.1.total_cmp(&b.1))?;
        (best >= self.planner.best_potential(at)).then_some(k)
    }

    /// A candidate's value in the potential field: the probability its cell had before the scan,
    /// times how much more likely a person is than a false alarm to give its confidence. The odds
    /// c / (1 - c) stand for that likelihood ratio (up to the constant set by `value_ref`), as a
    /// calibrated confidence is the posterior at the training base rate.
    fn value(&self, cell_p: f64, confidence: f32) -> f64 {
        let odds = |c: f32| f64::from(c.clamp(1e-3, 0.999)) / f64::from(1.0 - c.clamp(1e-3, 0.999));
        cell_p * odds(confidence) / odds(self.cfg.value_ref)
    }

    /// Ends the search early.
    /// Applies an operator's command to the search; what needs the flight loop (pausing,
    /// flying home) is returned for it to act on.
    pub fn apply_command(&mut self, c: &proto::MissionCommand) -> Applied {
        use proto::{MissionCommand as C, Param, SearchMode};
        match *c {
            C::Start | C::Resume => Applied::Resume,
            C::Pause => Applied::Pause,
            C::ReturnHome => {
                self.halt(StopReason::Operator);
                Applied::ReturnHome
            }
            C::SetMode { mode } => {
                let m = match mode {
                    SearchMode::Predefined => Mode::Predefined,
                    SearchMode::Adaptive => Mode::Adaptive,
                    SearchMode::Bayesian => Mode::Bayesian,
                };
                (self.cfg.mode, self.planner.mode) = (m, m);
                Applied::Done
            }
            C::SetParam { param, value } => {
                let v = f64::from(value);
                let unit = (0.0..=1.0).contains(&value);
                match param {
                    Param::ConfirmThreshold if unit => (self.cfg.confirm, self.thresholds.confirm) = (value, value),
                    Param::WeakThreshold if unit => (self.cfg.weak, self.thresholds.weak) = (value, value),
                    Param::PathBudgetM if v > 0.0 => self.cfg.budget_m = v,
                    Param::ScanSpeed if v > 0.0 && v <= 15.0 => self.cfg.scan_speed_mps = v,
                    Param::TransitSpeed if v > 0.0 && v <= 15.0 => self.cfg.transit_speed_mps = v,
                    Param::AltitudeAgl | Param::WindowFrames => {
                        return Applied::Refused("altitude and window size are fixed for a flight");
                    }
                    _ => return Applied::Refused("value out of range"),
                }
                Applied::Done
            }
        }
    }

    pub fn halt(&mut self, why: StopReason) {
        self.queue.clear();
        self.pending.clear();
        self.stop.get_or_insert(why);
    }

    fn near(&self, p: &[f64; 3]) -> Option<usize> {
        self.candidates
            .iter()
            .enumerate()
            .filter(|(_, c)| (c.position[0] - p[0]).hypot(c.position[1] - p[1]) <= self.cfg.merge_radius_m)
            .min_by(|a, b| {
                let d = |c: &Candidate| (c.position[0] - p[0]).hypot(c.position[1] - p[1]);
                d(a.1).total_cmp(&d(b.1))
            })
            .map(|(i, _)| i)
    }

    /// Records a finished aperture and what was detected in it.
    pub fn complete(
        &mut self,
        task: &Task,
        dets: &[GeoDetection],
        time_s: f64,
        frames: u8,
        pod: Option<f64>,
    ) -> Vec<Update> {
        self.apertures += 1;
        let mut updates = Vec::new();
        let mut dets: Vec<GeoDetection> = dets.iter().copied().filter(|d| d.confidence >= self.cfg.weak).collect();
        dets.sort_by(|a, b| b.confidence.total_cmp(&a.confidence));
        let ap = *task.aperture();
        if let Task::Resample { candidate, .. } = task {
            let c = *candidate;
            let p = self.candidates[c].position;
            let r = self.cfg.merge_radius_m;
            // The strongest detection at the candidate: its look; absence is confidence 0.
            let hit = dets.iter().position(|d| (d.position[0] - p[0]).hypot(d.position[1] - p[1]) <= r);
            let conf = hit.map_or(0.0, |i| dets[i].confidence);
            let first = self.candidates[c].last_confidence();
            let verdict = self.thresholds.verdict(first, conf);
            let cand = &mut self.candidates[c];
            cand.looks.push(Look { time_s, confidence: conf, axis: ap.axis, frames });
            if let Some(i) = hit {
                // Average the positions of the looks that saw it (orthogonal apertures: the
                // along-track errors of the two cancel).
                let d = dets.remove(i);
                for k in 0..3 {
                    cand.position[k] = (cand.position[k] + d.position[k]) / 2.0;
                }
                (cand.box_w, cand.box_h) = (d.box_w, d.box_h);
            }
            cand.state = match verdict {
                Verdict::Confirmed => proto::wire::Verdict::Confirmed,
                Verdict::Rejected => proto::wire::Verdict::Rejected,
                Verdict::Undecided => proto::wire::Verdict::Candidate,
            };
            let resamples = cand.looks.len() as u8 - 1;
            updates.push(Update { candidate: c, sample: resamples });
            if self.cfg.resampling == Resampling::Valued
                && verdict == Verdict::Rejected
                && resamples < self.cfg.max_resamples
            {
                // Not seen again is evidence, not proof: the candidate waits with its value
                // times the likelihood ratio of a miss, and is looked at again if it comes to lead.
                self.values[c] *= 1.0 - self.planner.pod;
                self.pending.push(c);
            } else if verdict == Verdict::Undecided && resamples < self.cfg.max_resamples {
                let at = cand.position;
                let a = self.planner.resample([at[0], at[1]], ap.axis, ap.end, self.cfg.resample_length_m);
                self.queue.push_back(Task::Resample { candidate: c, aperture: a });
            }
        }
        let cell_p = ap.cell.and_then(|c| self.planner.p.get(usize::from(c.0))).copied().unwrap_or(0.0);
        if let (Task::Scan(_), Some(cell)) = (task, ap.cell) {
            self.planner.record_scan(cell, pod);
        }
        // New objects: only from a cell scan, and only inside the scanned cell (the view
        // overlaps the neighbours, which get their own scan). A re-sample answers for its
        // candidate alone, or every re-sample would breed more.
        let Task::Scan(_) = task else { return self.finish(updates) };
        let mut queued = 0;
        for d in dets {
            if ap.cell.is_some() && self.planner.grid.cell_at(d.position[0], d.position[1]) != ap.cell {
                continue;
            }
            if self.near(&d.position).is_some() {
                continue;
            }
            let predefined = self.cfg.mode == Mode::Predefined;
            // The lawnmower does not double-check (the paper's Tab. 2 flights): only detections
            // at the confirmation threshold count, and they count at once.
            if predefined && d.confidence < self.cfg.confirm {
                continue;
            }
            let state = if predefined { proto::wire::Verdict::Confirmed } else { proto::wire::Verdict::Candidate };
            let id = DetectionId(self.candidates.len() as u16 + 1);
            self.candidates.push(Candidate {
                id,
                position: d.position,
                cell: self.planner.grid.cell_at(d.position[0], d.position[1]),
                box_w: d.box_w,
                box_h: d.box_h,
                looks: vec![Look { time_s, confidence: d.confidence, axis: ap.axis, frames }],
                state,
            });
            let c = self.candidates.len() - 1;
            updates.push(Update { candidate: c, sample: 0 });
            self.values.push(self.value(cell_p, d.confidence));
            if !predefined && self.cfg.resampling == Resampling::Valued {
                self.pending.push(c);
            } else if !predefined && queued < self.cfg.max_resamples_per_scan {
                let a =
                    self.planner.resample([d.position[0], d.position[1]], ap.axis, ap.end, self.cfg.resample_length_m);
                self.queue.push_back(Task::Resample { candidate: c, aperture: a });
                queued += 1;
            }
        }
        self.finish(updates)
    }

    fn finish(&mut self, updates: Vec<Update>) -> Vec<Update> {
        // A predefined flight plan is flown to its end; its alerts go to the ground as they come.
        if self.cfg.mode != Mode::Predefined
            && self.cfg.stop_after_confirmed > 0
            && self.confirmed() >= self.cfg.stop_after_confirmed
        {
            self.halt(StopReason::Confirmed);
        }
        updates
    }

    /// The `Alert` of an update.
    pub fn alert(&self, u: &Update) -> proto::wire::messages::AlertInfo {
        let c = &self.candidates[u.candidate];
        let look = c.looks[usize::from(u.sample)];
        proto::wire::messages::AlertInfo {
            detection: c.id,
            sample: u.sample,
            verdict: if usize::from(u.sample) + 1 == c.looks.len() { c.state } else { proto::wire::Verdict::Candidate },
            time_s: look.time_s,
            position: proto::Enu::new(c.position[0], c.position[1], c.position[2]),
            confidence: look.confidence,
            box_w: c.box_w,
            box_h: c.box_h,
            frames: look.frames,
            cell: c.cell,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proto::grid::GridSpec;

    /// The paper's rule: every candidate re-sampled right after its scan.
    fn search(mode: Mode) -> Search {
        let g = GridSpec::new(0.0, 0.0, 30.0, 2, 2).unwrap();
        Search::new(
            &CellPriors::uniform(g),
            SearchConfig { mode, resampling: Resampling::Immediate, ..SearchConfig::default() },
        )
    }

    fn valued(priors: Vec<f32>) -> Search {
        let g = GridSpec::new(0.0, 0.0, 30.0, 1, priors.len() as u16).unwrap();
        Search::new(
            &CellPriors::new(g, 1, priors).unwrap(),
            SearchConfig { stop_after_confirmed: 0, ..SearchConfig::default() },
        )
    }

    /// Flies tasks from `at` (no detections) until one is a re-sample, at most `n`; the scans'
    /// cells in order.
    fn scan_until_resample(s: &mut Search, mut at: [f64; 2], n: usize) -> (Vec<u16>, Option<(Task, [f64; 2])>) {
        let mut cells = Vec::new();
        for _ in 0..n {
            let Some(t) = s.next_task(at) else { break };
            if let Task::Resample { .. } = t {
                return (cells, Some((t, at)));
            }
            cells.push(t.aperture().cell.unwrap().0);
            at = t.aperture().end;
            s.complete(&t, &[], 0.0, 30, None);
        }
        (cells, None)
    }

    #[test]
    fn a_weak_detection_in_an_unlikely_cell_waits_for_the_likely_cells() {
        let mut s = valued(vec![1.0, 20.0, 20.0]);
        let scan = Task::Scan(s.planner.scan_of(CellId(0), [0.0, 15.0]).unwrap());
        s.complete(&scan, &[det(15.0, 15.0, 0.08)], 30.0, 30, None);
        assert_eq!(s.candidates[0].state, proto::wire::Verdict::Candidate);
        let (cells, resample) = scan_until_resample(&mut s, scan.aperture().end, 10);
        assert_eq!(cells, vec![1, 2], "the likely cells first");
        let (Task::Resample { candidate: 0, aperture }, _) = resample.expect("then the candidate") else { panic!() };
        assert_eq!(aperture.centre(), [15.0, 15.0]);
        assert_eq!(aperture.axis, scan.aperture().axis.orthogonal());
        s.complete(&resample.unwrap().0, &[], 90.0, 30, None);
        // Missed: with no cell left, it gets its last look, then the search is covered.
        let last = s.next_task(aperture.end).unwrap();
        assert!(matches!(last, Task::Resample { candidate: 0, .. }), "{last:?}");
        s.complete(&last, &[], 120.0, 30, None);
        assert_eq!(s.next_task(last.aperture().end), None);
        assert_eq!(s.stop, Some(StopReason::Covered));
    }

    /// A task whose transit the operator broke off is flown later, not lost: the re-sample
    /// taken from the candidates, the lawnmower's turn.
    #[test]
    fn a_task_put_back_is_flown_later() {
        let mut s = valued(vec![1.0, 20.0, 20.0]);
        let scan = Task::Scan(s.planner.scan_of(CellId(1), [30.0, 15.0]).unwrap());
        s.complete(&scan, &[det(45.0, 15.0, 0.3)], 30.0, 30, None);
        let at = scan.aperture().end;
        let first = s.next_task(at).unwrap();
        assert!(matches!(first, Task::Resample { candidate: 0, .. }), "{first:?}");
        s.put_back(first);
        assert_eq!(s.next_task(at), Some(first), "the same re-sample again");
        let mut lawn = search(Mode::Predefined);
        let cell = |t: Option<Task>| t.and_then(|t| t.aperture().cell).map(|c| c.0);
        let first = lawn.next_task([0.0, 0.0]);
        lawn.put_back(first.unwrap());
        assert_eq!(cell(lawn.next_task([0.0, 0.0])), cell(first), "the lawnmower's turn taken back");
    }

    #[test]
    fn a_clear_detection_in_a_likely_cell_is_resampled_at_once() {
        let mut s = valued(vec![1.0, 20.0, 20.0]);
        let scan = Task::Scan(s.planner.scan_of(CellId(1), [30.0, 15.0]).unwrap());
        s.complete(&scan, &[det(45.0, 15.0, 0.3)], 30.0, 30, None);
        let (cells, resample) = scan_until_resample(&mut s, scan.aperture().end, 10);
        assert!(cells.is_empty(), "{cells:?}");
        assert!(matches!(resample, Some((Task::Resample { candidate: 0, .. }, _))));
    }

    #[test]
    fn a_candidate_a_resample_missed_is_looked_at_again_later() {
        let mut s = valued(vec![10.0, 10.0, 1.0]);
        let scan = Task::Scan(s.planner.scan_of(CellId(0), [0.0, 15.0]).unwrap());
        s.complete(&scan, &[det(15.0, 15.0, 0.3)], 30.0, 30, None);
        let (cells, first) = scan_until_resample(&mut s, scan.aperture().end, 10);
        assert!(cells.is_empty());
        let (t, _) = first.unwrap();
        s.complete(&t, &[], 60.0, 30, None);
        assert_eq!(s.candidates[0].state, proto::wire::Verdict::Rejected);
        // Seen at 30 % once and missed once: worth less now than the likely cell beside it,
        // more than the unlikely one.
        let (cells, again) = scan_until_resample(&mut s, t.aperture().end, 10);
        assert_eq!(cells, vec![1]);
        let (t, at) = again.expect("a second look");
        assert!(matches!(t, Task::Resample { candidate: 0, .. }));
        s.complete(&t, &[det(15.5, 14.0, 0.35)], 120.0, 30, None);
        assert_eq!(s.candidates[0].state, proto::wire::Verdict::Confirmed);
        assert_eq!(s.candidates[0].looks.len(), 3);
        // No third re-sample of anything: the last cell, then covered.
        let (cells, none) = scan_until_resample(&mut s, at, 10);
        assert_eq!((cells, none.is_none()), (vec![2], true));
        assert_eq!(s.stop, Some(StopReason::Covered));
    }

    #[test]
    fn re_samples_of_a_missed_candidate_are_bounded() {
        let mut s = valued(vec![1.0]);
        let scan = Task::Scan(s.planner.scan_of(CellId(0), [0.0, 15.0]).unwrap());
        s.complete(&scan, &[det(15.0, 15.0, 0.3)], 30.0, 30, None);
        let mut looks = 0;
        let mut at = scan.aperture().end;
        while let Some(t) = s.next_task(at) {
            assert!(matches!(t, Task::Resample { candidate: 0, .. }));
            at = t.aperture().end;
            s.complete(&t, &[], 60.0, 30, None);
            looks += 1;
            assert!(looks <= 10, "unbounded");
        }
        assert_eq!(looks, usize::from(s.cfg.max_resamples));
        assert_eq!(s.candidates[0].state, proto::wire::Verdict::Rejected);
        assert_eq!(s.stop, Some(StopReason::Covered));
    }

    fn det(e: f64, n: f64, c: f32) -> GeoDetection {
        GeoDetection { position: [e, n, 0.0], confidence: c, box_w: 20.0, box_h: 30.0 }
    }

    #[test]
    fn weak_detection_is_resampled_orthogonally_then_confirmed() {
        let mut s = search(Mode::Adaptive);
        let t = s.next_task([0.0, 0.0]).unwrap();
        let ap = *t.aperture();
        let u = s.complete(&t, &[det(10.0, 12.0, 0.27), det(20.0, 5.0, 0.02)], 30.0, 30, None);
        assert_eq!(u, vec![Update { candidate: 0, sample: 0 }], "only the >= 5 % detection is a candidate");
        let r = s.next_task(ap.end).unwrap();
        let Task::Resample { candidate: 0, aperture } = r else { panic!("{r:?}") };
        assert_eq!(aperture.axis, ap.axis.orthogonal());
        assert_eq!(aperture.centre(), [10.0, 12.0]);
        // The re-sample sees it stronger: confirmed, and the search stops (one person wanted).
        let u = s.complete(&r, &[det(11.0, 12.5, 0.51)], 70.0, 30, None);
        assert_eq!(u, vec![Update { candidate: 0, sample: 1 }]);
        assert_eq!(s.candidates[0].state, proto::wire::Verdict::Confirmed);
        assert_eq!(s.stop, Some(StopReason::Confirmed));
        assert_eq!(s.alert(&u[0]).verdict, proto::wire::Verdict::Confirmed);
        assert!((s.candidates[0].position[0] - 10.5).abs() < 1e-9);
        assert_eq!(s.next_task([0.0, 0.0]), None);
    }

    #[test]
    fn drop_rejects_and_the_search_goes_on() {
        let mut s = search(Mode::Adaptive);
        let t = s.next_task([0.0, 0.0]).unwrap();
        s.complete(&t, &[det(10.0, 12.0, 0.11)], 30.0, 30, None);
        let r = s.next_task([0.0, 0.0]).unwrap();
        s.complete(&r, &[], 60.0, 30, None);
        assert_eq!(s.candidates[0].state, proto::wire::Verdict::Rejected);
        assert_eq!(s.stop, None);
        assert!(matches!(s.next_task([0.0, 0.0]), Some(Task::Scan(_))));
    }

    #[test]
    fn several_detections_give_several_resamples_and_duplicates_merge() {
        let mut s = search(Mode::Adaptive);
        let t = s.next_task([0.0, 0.0]).unwrap();
        let u = s.complete(&t, &[det(5.0, 5.0, 0.2), det(25.0, 20.0, 0.08), det(6.0, 6.0, 0.07)], 30.0, 30, None);
        assert_eq!(u.len(), 2, "the third is within the merge radius of the first");
        let mut kinds = Vec::new();
        for _ in 0..2 {
            match s.next_task([0.0, 0.0]).unwrap() {
                Task::Resample { candidate, .. } => kinds.push(candidate),
                other => panic!("{other:?}"),
            }
        }
        kinds.sort();
        assert_eq!(kinds, vec![0, 1]);
    }

    #[test]
    fn predefined_confirms_strong_detections_without_resampling() {
        let mut s = search(Mode::Predefined);
        let t = s.next_task([0.0, 0.0]).unwrap();
        s.complete(&t, &[det(10.0, 12.0, 0.07)], 30.0, 30, None);
        assert!(s.candidates.is_empty());
        let t = s.next_task([0.0, 0.0]).unwrap();
        assert!(matches!(t, Task::Scan(_)));
        s.complete(&t, &[det(40.0, 12.0, 0.3)], 60.0, 30, None);
        assert_eq!(s.candidates[0].state, proto::wire::Verdict::Confirmed);
        assert_eq!(s.stop, None, "the lawnmower is flown to its end");
        assert!(matches!(s.next_task([60.0, 15.0]), Some(Task::Scan(_))));
    }

    #[test]
    fn budget_and_coverage_stop_the_search() {
        let mut s = search(Mode::Adaptive);
        s.distance_m = 1e9;
        assert_eq!(s.next_task([0.0, 0.0]), None);
        assert_eq!(s.stop, Some(StopReason::Budget));
        let mut s = search(Mode::Adaptive);
        for _ in 0..4 {
            let t = s.next_task([0.0, 0.0]).unwrap();
            s.complete(&t, &[], 0.0, 30, None);
        }
        assert_eq!(s.next_task([0.0, 0.0]), None);
        assert_eq!(s.stop, Some(StopReason::Covered));
    }

    #[test]
    fn new_priors_redirect_the_next_cell() {
        let g = GridSpec::new(0.0, 0.0, 30.0, 1, 4).unwrap();
        let mut s = Search::new(&CellPriors::uniform(g), SearchConfig::default());
        let t = s.next_task([0.0, 15.0]).unwrap();
        assert_eq!(t.aperture().cell, Some(CellId(0)));
        s.complete(&t, &[], 30.0, 30, None);
        // The operator says: the far cell.
        s.set_priors(&CellPriors::new(g, 2, vec![1.0, 1.0, 1.0, 500.0]).unwrap());
        let t = s.next_task([30.0, 15.0]).unwrap();
        assert_eq!(t.aperture().cell, Some(CellId(3)));
        assert_eq!(s.planner.scanned[0], 1, "scanned cells stay scanned");
    }

    #[test]
    fn operator_commands_change_the_search() {
        use proto::{MissionCommand as C, Param, SearchMode};
        let g = GridSpec::new(0.0, 0.0, 30.0, 2, 2).unwrap();
        let mut s = Search::new(&CellPriors::uniform(g), SearchConfig::default());
        let p = |param, value| C::SetParam { param, value };
        assert_eq!(s.apply_command(&p(Param::ConfirmThreshold, 0.3)), Applied::Done);
        assert_eq!((s.cfg.confirm, s.thresholds.confirm), (0.3, 0.3));
        assert!(matches!(s.apply_command(&p(Param::ConfirmThreshold, 1.5)), Applied::Refused(_)));
        assert_eq!(s.thresholds.confirm, 0.3);
        assert!(matches!(s.apply_command(&p(Param::AltitudeAgl, 40.0)), Applied::Refused(_)));
        assert_eq!(s.apply_command(&C::SetMode { mode: SearchMode::Bayesian }), Applied::Done);
        assert_eq!(s.planner.mode, Mode::Bayesian);
        assert_eq!(s.apply_command(&C::Pause), Applied::Pause);
        assert!(s.next_task([0.0, 0.0]).is_some());
        assert_eq!(s.apply_command(&C::ReturnHome), Applied::ReturnHome);
        assert_eq!(s.next_task([0.0, 0.0]), None);
        assert_eq!(s.stop, Some(StopReason::Operator));
    }
}
