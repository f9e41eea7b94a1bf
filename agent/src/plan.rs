//! Where to fly next: the paper's potential-field cell search (Eqs. 1 and 2), its predefined
//! lawnmower baseline, re-sampling of weak detections with an orthogonal aperture, and a
//! Bayesian variant that lowers a searched cell's probability by the probability of detection
//! instead of zeroing it.
//!
//! Distances in Eq. 1 are in **cell units** (metres / cell size). With metres, e^-d would make
//! a cell 30 m further away 10^13 times less attractive, so probabilities would never matter; in
//! cell units a neighbour must be e (2.7) times as likely to beat the cell one step closer, which
//! reproduces the paper's Fig. 5 / Movie S4 behaviour (greedy, but drawn to likely regions).
//!
//! The paper scans a cell "horizontally or vertically" without saying which: here the scan
//! is the one of the four (either axis, from either end) that ends where Eq. 1 is highest for
//! the cell after it, less the transit to its start ([`Planner::scan_ahead`]). On `aos-agent
//! study` (5,000 scenarios per kind, seeds 2-6 and 8-10, smooth and cluttered priors) that made
//! adaptive search 2.6 points shorter on average against the lawnmower than entering at the
//! nearest edge (better in 13 of 16 comparisons), and it found as many persons. Choosing the
//! direction that minimises the transit to the next cell instead made it longer: the exit
//! also decides which cell Eq. 1 picks next.

use proto::grid::{CellPriors, GridSpec};
use proto::ids::CellId;

/// How cells are chosen.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum Mode {
    /// A fixed lawnmower over every cell, row by row (the paper's Tab. 2 flights).
    Predefined,
    /// Eq. 1 with the Eq. 2 tie-break; scanned cells are set to zero (the paper).
    Adaptive,
    /// As adaptive, but a scan multiplies the cell's odds by (1 - POD) and renormalises.
    Bayesian,
}

/// Direction of a 1D synthetic aperture.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Axis {
    EastWest,
    NorthSouth,
}

impl Axis {
    pub fn orthogonal(self) -> Axis {
        match self {
            Axis::EastWest => Axis::NorthSouth,
            Axis::NorthSouth => Axis::EastWest,
        }
    }
}

/// One straight scan at sampling speed, from `start` to `end` (mission east, north metres).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Aperture {
    pub start: [f64; 2],
    pub end: [f64; 2],
    pub axis: Axis,
    /// The cell scanned (for a re-sample: the cell the detection lies in).
    pub cell: Option<CellId>,
    /// A re-sample centred on a detection rather than a cell scan.
    pub resample: bool,
}

impl Aperture {
    pub fn length(&self) -> f64 {
        (self.end[0] - self.start[0]).hypot(self.end[1] - self.start[1])
    }

    pub fn centre(&self) -> [f64; 2] {
        [(self.start[0] + self.end[0]) / 2.0, (self.start[1] + self.end[1]) / 2.0]
    }
}

/// The aperture of `length` through `centre` along `axis`, flown from whichever end is nearer
/// to `from`.
pub fn aperture_through(centre: [f64; 2], axis: Axis, length: f64, from: [f64; 2]) -> ([f64; 2], [f64; 2]) {
    let h = length / 2.0;
    let (a, b) = match axis {
        Axis::EastWest => ([centre[0] - h, centre[1]], [centre[0] + h, centre[1]]),
        Axis::NorthSouth => ([centre[0], centre[1] - h], [centre[0], centre[1] + h]),
    };
    let d = |p: [f64; 2]| (p[0] - from[0]).hypot(p[1] - from[1]);
    if d(a) <= d(b) { (a, b) } else { (b, a) }
}

/// Euclidean distance between two points (in cells or metres). Not `hypot`: its guard against
/// overflow is not needed for grids of at most 65,535 cells a side, and costs several times a
/// square root in the planner's per-cell loops.
#[inline]
fn apart(a: [f64; 2], b: [f64; 2]) -> f64 {
    let (dx, dy) = (a[0] - b[0], a[1] - b[1]);
    (dx * dx + dy * dy).sqrt()
}

/// Eq. 1: the potential of a cell of probability `p` at `c` from `x`, both in cells.
#[inline]
fn eq1(p: f64, c: [f64; 2], x: [f64; 2]) -> f64 {
    p * (-apart(c, x)).exp()
}

/// The planner's state: the grid, each cell's current probability, which cells were scanned.
#[derive(Debug, Clone)]
pub struct Planner {
    pub grid: GridSpec,
    pub mode: Mode,
    /// Probability per cell (sums to 1 until cells are zeroed).
    pub p: Vec<f64>,
    pub scanned: Vec<u32>,
    /// Probability of detecting a person present in a scanned cell (Bayesian mode).
    pub pod: f64,
    /// Cell centres in cell units, precomputed for the potential.
    centres: Vec<[f64; 2]>,
    lawnmower: Vec<CellId>,
    next_lawn: usize,
}

impl Planner {
    pub fn new(priors: &CellPriors, mode: Mode, pod: f64) -> Planner {
        let grid = priors.grid;
        let p: Vec<f64> = priors.normalised().iter().map(|v| f64::from(*v)).collect();
        let centres = grid
            .cells()
            .map(|id| {
                let (r, c) = grid.row_col(id).expect("cell of the grid");
                [f64::from(c) + 0.5, f64::from(r) + 0.5]
            })
            .collect();
        // Boustrophedon rows from the south-west corner.
        let mut lawnmower = Vec::with_capacity(grid.cell_count());
        for r in 0..grid.rows {
            let cols: Vec<u16> = if r % 2 == 0 { (0..grid.cols).collect() } else { (0..grid.cols).rev().collect() };
            lawnmower.extend(cols.into_iter().filter_map(|c| grid.cell(r, c)));
        }
        Planner { grid, mode, scanned: vec![0; p.len()], p, pod: pod.clamp(0.0, 1.0), centres, lawnmower, next_lawn: 0 }
    }

    fn to_cells(&self, at: [f64; 2]) -> [f64; 2] {
        [(at[0] - self.grid.origin_e) / self.grid.cell_size, (at[1] - self.grid.origin_n) / self.grid.cell_size]
    }

    /// Eq. 1 for every cell at the drone's position.
    pub fn potential(&self, at: [f64; 2]) -> Vec<f64> {
        self.potentials(at).collect()
    }

    fn potentials(&self, at: [f64; 2]) -> impl Iterator<Item = f64> + '_ {
        let x = self.to_cells(at);
        self.p.iter().zip(&self.centres).map(move |(p, c)| eq1(*p, *c, x))
    }

    /// The best cell's potential from `at` (0 when every cell is at zero).
    pub fn best_potential(&self, at: [f64; 2]) -> f64 {
        self.potentials(at).fold(0.0, f64::max)
    }

    /// Eq. 1 for a point of probability `p` at `point` (mission metres), e.g. a candidate.
    pub fn potential_of(&self, p: f64, point: [f64; 2], at: [f64; 2]) -> f64 {
        let (a, x) = (self.to_cells(point), self.to_cells(at));
        eq1(p, a, x)
    }

    /// Eq. 2 over the ring of cells at Chebyshev distance exactly `radius` from cell `i`;
    /// summing rings 1..=r gives the density over the (2r+1)^2 neighbourhood.
    fn ring_density(&self, i: usize, radius: u16) -> f64 {
        let (r, c) = self.grid.row_col(CellId(i as u16)).expect("cell of the grid");
        let (r, c, k) = (i32::from(r), i32::from(c), i32::from(radius));
        let (rows, cols) = (i32::from(self.grid.rows), i32::from(self.grid.cols));
        let ci = self.centres[i];
        let mut sum = 0.0;
        let mut add = |rr: i32, cc: i32| {
            if (0..rows).contains(&rr) && (0..cols).contains(&cc) {
                let j = (rr * cols + cc) as usize;
                let cj = self.centres[j];
                sum += self.p[j] / apart(ci, cj);
            }
        };
        for cc in c - k..=c + k {
            add(r - k, cc);
            add(r + k, cc);
        }
        for rr in r - k + 1..=r + k - 1 {
            add(rr, c - k);
            add(rr, c + k);
        }
        sum
    }

    /// The cell to scan next from `at`, or `None` when nothing is left worth scanning.
    pub fn next_cell(&mut self, at: [f64; 2]) -> Option<CellId> {
        if self.mode == Mode::Predefined {
            let id = self.lawnmower.get(self.next_lawn).copied();
            self.next_lawn += 1;
            return id;
        }
        let f = self.potential(at);
        let best = f.iter().copied().fold(0.0f64, f64::max);
        if best <= 0.0 {
            return None;
        }
        // Equal up to rounding: a uniform grid makes exact ties at equal distances.
        let mut tied: Vec<usize> = (0..f.len()).filter(|i| f[*i] >= best * (1.0 - 1e-9)).collect();
        // Eq. 2 over growing neighbourhoods, one ring at a time (running sums, so reaching
        // radius r costs O(r^2) per tied cell, not O(r^3)), until one cell leads or the
        // neighbourhood holds the whole grid.
        let max_radius = self.grid.rows.max(self.grid.cols);
        let mut dens = vec![0.0; tied.len()];
        let mut radius = 1;
        while tied.len() > 1 && radius <= max_radius {
            for (d, i) in dens.iter_mut().zip(&tied) {
                *d += self.ring_density(*i, radius);
            }
            let top = dens.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            let keep: Vec<bool> = dens.iter().map(|v| *v >= top * (1.0 - 1e-9)).collect();
            let mut k = keep.iter();
            tied.retain(|_| *k.next().expect("same length"));
            let mut k = keep.iter();
            dens.retain(|_| *k.next().expect("same length"));
            radius += 1;
        }
        tied.first().map(|i| CellId(*i as u16))
    }

    /// The cell-centred scan of `cell`, edge to edge, along the axis whose entry is nearest.
    pub fn scan_of(&self, cell: CellId, from: [f64; 2]) -> Option<Aperture> {
        let c = self.grid.center(cell)?;
        let len = self.grid.cell_size;
        let options = [Axis::EastWest, Axis::NorthSouth].map(|axis| {
            let (start, end) = aperture_through([c.e, c.n], axis, len, from);
            (start, end, axis)
        });
        let d = |p: [f64; 2]| (p[0] - from[0]).hypot(p[1] - from[1]);
        let (start, end, axis) = if d(options[1].0) < d(options[0].0) - 1e-9 { options[1] } else { options[0] };
        Some(Aperture { start, end, axis, cell: Some(cell), resample: false })
    }

    /// The scan of `cell` from `at` that leaves the drone best placed: of the four (either
    /// axis, from either end), the one whose exit sees the highest potential of Eq. 1 once
    /// this cell is scanned, discounted by the transit to its start as Eq. 1 discounts distance
    /// (e^-d, d in cells). The paper leaves the direction open ("horizontally or vertically").
    pub fn scan_ahead(&self, cell: CellId, at: [f64; 2]) -> Option<Aperture> {
        let c = self.grid.center(cell)?;
        let i = usize::from(cell.0);
        let after = match self.mode {
            Mode::Bayesian => self.p[i] * (1.0 - self.pod),
            _ => 0.0,
        };
        let len = self.grid.cell_size;
        let p = |j: usize| if j == i { after } else { self.p[j] };

        // Every exit lies half a cell from the centre, so a cell's potential from an exit is
        // within e^0.5 of its potential from the centre: only cells within e^1 of the best one
        // from the centre can be best from some exit. Those lie within `reach` cells of the
        // centre, where even the likeliest cell's potential is still e^-1 of the best
        // neighbour's, so only a window of the grid is evaluated (all of it when every
        // neighbour is spent).
        let (r0, c0) = self.grid.row_col(cell)?;
        let (rows, cols) = (i32::from(self.grid.rows), i32::from(self.grid.cols));
        let (r0, c0) = (i32::from(r0), i32::from(c0));
        let x = self.centres[i];
        let from_centre = |rr: i32, cc: i32| {
            let j = (rr * cols + cc) as usize;
            (j, eq1(p(j), self.centres[j], x))
        };
        let window = |k: i32| (r0 - k).max(0)..=(r0 + k).min(rows - 1);
        let columns = |k: i32| (c0 - k).max(0)..=(c0 + k).min(cols - 1);
        let neighbours = window(1).flat_map(|rr| columns(1).map(move |cc| (rr, cc)));
        let lower = neighbours.map(|(rr, cc)| from_centre(rr, cc).1).fold(0.0f64, f64::max);
        let pmax = self.p.iter().copied().fold(after, f64::max);
        let span = rows.max(cols);
        let reach = if lower > 0.0 { ((pmax / lower).ln() + 1.0).ceil().min(f64::from(span)) as i32 + 1 } else { span };
        let candidates: Vec<(usize, f64)> =
            window(reach).flat_map(|rr| columns(reach).map(move |cc| from_centre(rr, cc))).collect();
        let top = candidates.iter().fold(0.0f64, |m, (_, f)| m.max(*f));
        let near: Vec<usize> = candidates
            .iter()
            .filter(|(_, f)| *f > 0.0 && *f >= top * (-1.0f64).exp() * (1.0 - 1e-9))
            .map(|(j, _)| *j)
            .collect();
        let mut best: Option<(f64, Aperture)> = None;
        for axis in [Axis::EastWest, Axis::NorthSouth] {
            let (a, b) = aperture_through([c.e, c.n], axis, len, at);
            for (start, end) in [(a, b), (b, a)] {
                let x = self.to_cells(end);
                let next = near.iter().map(|j| eq1(p(*j), self.centres[*j], x)).fold(0.0, f64::max);
                let transit = apart(start, at) / len;
                let score = next * (-transit).exp();
                if best.as_ref().is_none_or(|(s, _)| score > *s * (1.0 + 1e-9)) {
                    best = Some((score, Aperture { start, end, axis, cell: Some(cell), resample: false }));
                }
            }
        }
        best.map(|(_, a)| a)
    }

    /// The next scan from `at`: the cell of Eq. 1, and for adaptive and Bayesian search the
    /// direction of [`Self::scan_ahead`] (the lawnmower keeps [`Self::scan_of`]'s rows).
    pub fn next_scan(&mut self, at: [f64; 2]) -> Option<Aperture> {
        let cell = self.next_cell(at)?;
        if self.mode == Mode::Predefined {
            return self.scan_of(cell, at);
        }
        self.scan_ahead(cell, at)
    }

    /// Takes back the last [`Planner::next_cell`] of a scan not flown (the predefined
    /// lawnmower's turn; the other modes keep no turn).
    pub fn take_back_cell(&mut self) {
        if self.mode == Mode::Predefined {
            self.next_lawn = self.next_lawn.saturating_sub(1);
        }
    }

    /// Records a finished scan of `cell`. Adaptive: P = 0. Bayesian: P' = P (1 - POD) / (1 - P POD)
    /// and the others divided by (1 - P POD), so they still sum to one.
    pub fn record_scan(&mut self, cell: CellId, pod: Option<f64>) {
        let i = usize::from(cell.0);
        if i >= self.p.len() {
            return;
        }
        self.scanned[i] += 1;
        match self.mode {
            Mode::Predefined | Mode::Adaptive => self.p[i] = 0.0,
            Mode::Bayesian => {
                let pod = pod.unwrap_or(self.pod).clamp(0.0, 1.0);
                let pi = self.p[i];
                let norm = 1.0 - pi * pod;
                if norm <= 1e-12 {
                    self.p[i] = 0.0;
                    return;
                }
                for (j, p) in self.p.iter_mut().enumerate() {
                    *p = if j == i { pi * (1.0 - pod) / norm } else { *p / norm };
                }
            }
        }
    }

    /// Every cell scanned at least once.
    pub fn covered(&self) -> bool {
        self.scanned.iter().all(|s| *s > 0)
    }

    /// The re-sample of a weak detection at `at` (mission metres): an aperture `length` metres
    /// long, orthogonal to the one that saw it, centred on the detection.
    pub fn resample(&self, at: [f64; 2], seen_along: Axis, from: [f64; 2], length: f64) -> Aperture {
        let axis = seen_along.orthogonal();
        let (start, end) = aperture_through(at, axis, length, from);
        Aperture { start, end, axis, cell: self.grid.cell_at(at[0], at[1]), resample: true }
    }
}

/// What the drone decides after a re-sample of a weak detection (the paper's rule).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Verdict {
    /// Confidence rose and reached the confirmation threshold: a person.
    Confirmed,
    /// Confidence dropped (or stayed below the weak threshold): a false alarm.
    Rejected,
    /// Rose but not to the threshold, or held: look again if the budget allows.
    Undecided,
}

/// Thresholds of the re-sampling rule: the paper's 5 % weak detection and 10 % confirmation.
///
/// `drop_tolerance` is the fraction by which a re-sample may fall below the first look and still
/// count as "held" rather than "dropped". The paper uses 0 (any drop rejects); detector
/// confidence is noisy, so a well-centred first look at a person is as likely to be followed by a
/// slightly lower one as by a higher one, and `aos-agent study` shows the paper's rule then
/// rejects persons it saw clearly twice (e.g. 64 % then 49 %).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Thresholds {
    pub weak: f32,
    pub confirm: f32,
    pub drop_tolerance: f32,
}

impl Default for Thresholds {
    fn default() -> Self {
        Thresholds { weak: 0.05, confirm: 0.10, drop_tolerance: 0.0 }
    }
}

impl Thresholds {
    pub fn verdict(&self, first: f32, after: f32) -> Verdict {
        let floor = first * (1.0 - self.drop_tolerance.clamp(0.0, 1.0));
        if after >= self.confirm && after >= floor {
            Verdict::Confirmed
        } else if after < floor || after < self.weak {
            Verdict::Rejected
        } else {
            Verdict::Undecided
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn grid(rows: u16, cols: u16) -> GridSpec {
        GridSpec::new(0.0, 0.0, 30.0, rows, cols).unwrap()
    }

    fn priors(g: GridSpec, v: Vec<f32>) -> CellPriors {
        CellPriors::new(g, 1, v).unwrap()
    }

    #[test]
    fn adaptive_goes_to_the_likely_cell_when_it_is_worth_the_detour() {
        let g = grid(1, 4);
        // From the west end: cell 3 (3 cells away) is 100x as likely as the others.
        let mut pl = Planner::new(&priors(g, vec![1.0, 1.0, 1.0, 100.0]), Mode::Adaptive, 0.8);
        assert_eq!(pl.next_cell([0.0, 15.0]), Some(CellId(3)));
        // Only twice as likely: e^-3.5 * 2 < e^-0.5, the near cell wins.
        let mut pl = Planner::new(&priors(g, vec![1.0, 1.0, 1.0, 2.0]), Mode::Adaptive, 0.8);
        assert_eq!(pl.next_cell([0.0, 15.0]), Some(CellId(0)));
    }

    #[test]
    fn ties_go_to_the_denser_neighbourhood() {
        // 3x3 grid, drone over the (empty) centre cell.
        let g = grid(3, 3);
        let mut v = vec![1.0f32; 9];
        v[4] = 0.0;
        v[8] = 5.0; // north-east corner: makes the east (5) and north (7) neighbours denser
        let mut pl = Planner::new(&priors(g, v), Mode::Adaptive, 0.8);
        // Cells 1, 3, 5, 7 are at distance 1 with P = 1; the corner 8 at sqrt 2 with P = 5 has
        // 5 e^-1.41 = 1.2 > e^-1 = 0.37, so it wins outright.
        assert_eq!(pl.next_cell([45.0, 45.0]), Some(CellId(8)));
        pl.record_scan(CellId(8), None);
        // Now 1, 3, 5, 7 tie on Eq. 1. Eq. 2 at radius 1: cells 1 and 3 have three live
        // neighbours each (3.41 / 12), 5 and 7 only two since the corner 8 is gone (2.41 / 12),
        // so the tie narrows to 1 and 3; they stay equal by symmetry, the lower id is taken.
        assert_eq!(pl.next_cell([45.0, 45.0]), Some(CellId(1)));
    }

    #[test]
    fn a_scan_ends_where_the_next_cell_is_worth_most() {
        // 2 x 3 grid: the south-west cell 0 most likely, then the one north of it (3).
        let g = grid(2, 3);
        let v = vec![10.0, 1.0, 1.0, 5.0, 1.0, 1.0];
        let mut pl = Planner::new(&priors(g, v.clone()), Mode::Adaptive, 0.8);
        // From the south-west corner both entries of cell 0 are 15 m away; the nearest-entry
        // rule takes the east-west scan, which ends at the east edge, away from cell 3.
        let a = pl.next_scan([0.0, 0.0]).unwrap();
        assert_eq!(a.cell, Some(CellId(0)));
        assert_eq!((a.axis, a.start, a.end), (Axis::NorthSouth, [15.0, 0.0], [15.0, 30.0]));
        assert_eq!(pl.scan_of(CellId(0), [0.0, 0.0]).unwrap().end, [30.0, 15.0]);
        pl.record_scan(CellId(0), None);
        // The exit is cell 3's southern entry: no transit.
        let b = pl.next_scan(a.end).unwrap();
        assert_eq!((b.cell, b.start), (Some(CellId(3)), [15.0, 30.0]));
        // Bayesian alike; the lawnmower keeps its rows.
        let mut bay = Planner::new(&priors(g, v.clone()), Mode::Bayesian, 0.8);
        assert_eq!(bay.next_scan([0.0, 0.0]).unwrap().end, [15.0, 30.0]);
        let mut lawn = Planner::new(&priors(g, v), Mode::Predefined, 0.8);
        assert_eq!(lawn.next_scan([0.0, 0.0]).unwrap().end, [30.0, 15.0]);
    }

    #[test]
    fn adaptive_covers_every_cell_once_then_stops() {
        let g = grid(4, 5);
        let mut pl = Planner::new(&CellPriors::uniform(g), Mode::Adaptive, 0.8);
        let mut at = [0.0, 0.0];
        let mut seen = std::collections::HashSet::new();
        for _ in 0..100 {
            let Some(a) = pl.next_scan(at) else { break };
            assert!((a.length() - 30.0).abs() < 1e-9 && !a.resample);
            let cell = a.cell.unwrap();
            assert!(seen.insert(cell), "revisited {cell:?}");
            // The aperture runs through the cell centre, edge to edge.
            let c = g.center(cell).unwrap();
            assert!((a.centre()[0] - c.e).abs() < 1e-9 && (a.centre()[1] - c.n).abs() < 1e-9);
            pl.record_scan(cell, None);
            at = a.end;
        }
        assert_eq!(seen.len(), 20);
        assert!(pl.covered());
        assert_eq!(pl.next_scan(at), None);
    }

    #[test]
    fn bayesian_update_keeps_a_distribution_and_allows_revisits() {
        let g = grid(1, 2);
        let mut pl = Planner::new(&priors(g, vec![3.0, 1.0]), Mode::Bayesian, 0.5);
        pl.record_scan(CellId(0), None);
        // P0 = 0.75 * 0.5 / (1 - 0.375) = 0.6, P1 = 0.25 / 0.625 = 0.4.
        assert!((pl.p[0] - 0.6).abs() < 1e-12 && (pl.p[1] - 0.4).abs() < 1e-12, "{:?}", pl.p);
        assert!((pl.p.iter().sum::<f64>() - 1.0).abs() < 1e-12);
        // Cell 0 is still the better bet from its own centre: scanned again.
        assert_eq!(pl.next_cell([15.0, 15.0]), Some(CellId(0)));
    }

    #[test]
    fn predefined_is_a_boustrophedon_lawnmower() {
        let g = grid(2, 3);
        let mut pl = Planner::new(&CellPriors::uniform(g), Mode::Predefined, 0.8);
        let order: Vec<u16> = std::iter::from_fn(|| pl.next_cell([0.0, 0.0])).map(|c| c.0).collect();
        let rc: Vec<(u16, u16)> = order.iter().map(|i| g.row_col(CellId(*i)).unwrap()).collect();
        assert_eq!(rc, vec![(0, 0), (0, 1), (0, 2), (1, 2), (1, 1), (1, 0)]);
    }

    #[test]
    fn resample_is_orthogonal_and_centred_on_the_detection() {
        let pl = Planner::new(&CellPriors::uniform(grid(2, 2)), Mode::Adaptive, 0.8);
        let a = pl.resample([20.0, 40.0], Axis::EastWest, [0.0, 0.0], 30.0);
        assert_eq!(a.axis, Axis::NorthSouth);
        assert_eq!(a.start, [20.0, 25.0], "entered from the end nearer the drone");
        assert_eq!(a.end, [20.0, 55.0]);
        let short = pl.resample([20.0, 40.0], Axis::NorthSouth, [50.0, 40.0], 20.0);
        assert_eq!((short.axis, short.start, short.end), (Axis::EastWest, [30.0, 40.0], [10.0, 40.0]));
        assert!(a.resample);
        assert_eq!(a.cell, pl.grid.cell_at(20.0, 40.0));
    }

    #[test]
    fn verdicts_follow_the_paper() {
        let t = Thresholds::default();
        assert_eq!(t.verdict(0.27, 0.51), Verdict::Confirmed); // F21, person
        assert_eq!(t.verdict(0.11, 0.0), Verdict::Rejected); // F21, false alarm
        assert_eq!(t.verdict(0.07, 0.0), Verdict::Rejected); // F20
        assert_eq!(t.verdict(0.05, 0.08), Verdict::Undecided);
        assert_eq!(t.verdict(0.64, 0.49), Verdict::Rejected, "the paper's rule: any drop rejects");
        let tolerant = Thresholds { drop_tolerance: 0.5, ..t };
        assert_eq!(tolerant.verdict(0.64, 0.49), Verdict::Confirmed);
        assert_eq!(tolerant.verdict(0.64, 0.20), Verdict::Rejected);
        assert_eq!(tolerant.verdict(0.11, 0.0), Verdict::Rejected);
    }
}
