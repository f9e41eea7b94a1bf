//! Registration enhancement of a finding (after Kurmi, Schedl, Bimber, IEEE GRSL 2021: pose
//! estimation as a focusing problem). The drone's integral around a detection is blurred by
//! pose errors: GPS drift, IMU roll/pitch noise, a biased and quantised compass. From the
//! evidence bundle (each frame's crop around the detection and the pose the drone used) this
//! re-integrates the region on the ground and searches pose corrections that bring it into
//! focus:
//!
//! 0. the occluders: under canopy the crops' pixels of the crowns, found by parallax from the
//!    frames themselves ([`occluders`]), are left out of every search and objective, and the
//!    focus then counts a pixel that any frame sees. On open ground nothing is left out;
//!
//! 1. globally: a GPS drift velocity, along and across the aperture, the one under which the
//!    frames agree best with each other (the mean correlation of each frame's own integral
//!    with the integral of the others, [`MIN_FRAME_AGREEMENT`]); not the sharpest integral,
//!    which a variance rewards for any bright structure stacked, while agreement needs every
//!    frame to match the rest (on open ground seeds 11-58 the focus as this objective left
//!    the error halved on 31 and raised it on one, 1.82x; agreement: halved on 36, none
//!    raised). A fine grid at half
//!    resolution, then Nelder-Mead at full resolution from the three best grid points. Along a
//!    straight 1D aperture a compass bias shifts each frame *across* the line in proportion to
//!    its distance along it, and a focal-plane height error *along* it, exactly as a drift
//!    does, so the drift takes them up too (neither is searched on its own: they would only
//!    make the search degenerate). The along-track drift is searched over a narrower range
//!    with a tighter prior (`MAX_ALONG_MPS`): there, focusing on another layer (the canopy's
//!    gaps) looks the same as a drift;
//! 2. per frame (2 parameters each, two sweeps over the frames): a residual ground shift,
//!    which takes up GPS random walk and roll/pitch noise (a small tilt moves the ground
//!    point). Each frame in turn is registered to the integral of the others (their
//!    correlation, as in the drift's agreement), from the best point of a grid of shifts, then
//!    Nelder-Mead (at most `MAX_SHIFT_M`), under a weak Gaussian prior centred on where the
//!    drift put the frame ([`SHIFT_PRIOR_PER_M2`]: under canopy the correlation is flat).
//!
//! 3. a check: the drift is found again from each half of the frames, two ways: searched
//!    afresh (grid and prior, as for the whole), and refined from the whole's drift without
//!    the prior. Where both ways a half's lies more than [`MAX_HALVES_GAP_MPS`] from the
//!    whole's, the maximum is not one registration but fragments of a person stacked onto
//!    each other, and the drone's poses are kept.
//!
//! 4. the per-frame stage runs only where the frames agree with each other under the drift
//!    found ([`MIN_FRAME_AGREEMENT`]): under dense canopy a frame shows mostly occluders, and
//!    shifting it fits their fragments rather than its pose. Its corrections are taken only
//!    where they make the region sharper than the drift alone (with 32 x 32 crops, seeds
//!    11-30 on open ground: halved on 14 of 20 with this check, 13 without; 7 before).
//!
//! Measured (residual registration error after / before, at the person's ground point; 30
//! frames of 64 x 64; seeds 11-58; seeds 11-26 are the cases of `ground/tests/enhance.rs`; the
//! bounds were chosen on seeds 11-42 with the focus as the drift's objective, so only 43-58
//! are held out; `cargo run --release -p aos-ground --example enhance_sweep -- --density 600
//! --foliage 1` and so on):
//! - open ground: halved on 48 of 48, rises on none; geometric mean 0.15x (0.15x on seeds
//!   43-58). With each frame projected through the camera at every evaluation (not shifted
//!   as a `Field`): halved on 47, the drone's poses kept on seed 38 (its halves' drifts
//!   0.060-0.070 m/s apart, at the limit; now 0.059-0.071). What is
//!   left, about 0.06 m, is a trend along the track (0.007 m per metre of aperture): the
//!   images register the person's top surface, some 0.25 m above the ground point at which
//!   the error is measured, and along a 1D aperture a height is a drift along the track. With
//!   the per-frame stage as it was (Nelder-Mead from zero on the focus of the whole, one sweep):
//!   halved on 36, 0.31x; it left 0.13-0.22 m of the frames' own errors on 11 seeds, with
//!   focus and agreement both below those of the true poses (a search that stopped short, not
//!   a wrong objective);
//! - under 600 trees/ha (50-90 % single-frame occlusion), where the frames' visible fragments
//!   of the person can be stacked into a sharper image than at the true poses: halved on 14
//!   of 48, falls on 33, rises on 9 (at most 1.53x), keeps the drone's poses on 6; geometric
//!   mean 0.66x (0.76x on seeds 43-58; without the per-frame prior, `--shift-prior 0`: 12,
//!   33, 9, 6, 0.70x and 0.81x). The occluders are found on 47 (the coldest class on
//!   45), on 36-78 % of the pixels. The rest of this item was measured without the prior.
//!   With every pixel in the searches, as before: halved on 9,
//!   falls on 26, rises on 11 (up to 2.04x), kept on 11; 0.78x (0.91x); the per-frame
//!   corrections taken on 5 (through the camera: falls on 27, the drone's poses kept on 10,
//!   0.80x and 0.94x). With the crowns warmer than the ground, at 9 °C against 6 °C
//!   (`--canopy-c 9`), the occluders are the middle class on 47 of 48: halved on 23, rises on
//!   5, 0.51x, against 9, 9 and 0.76x with every pixel in (`--no-occluders`); at 11 °C the
//!   middle class on 47, halved on 21, 0.49x; at 18 °C (the middle class on 44) halved on
//!   15, 0.63x, against 5 and 0.94x; crowns as warm as the person, at 30 °C, leave little to
//!   register by either way: halved on 3, 0.99x, against 1 and 1.04x;
//! - under 300 trees/ha (foliage 0.5): halved on 36 of 48, falls on 46, rises on none, keeps
//!   the drone's poses on 2; 0.28x (0.30x on seeds 43-58); occluders found on 42. With every
//!   pixel in: halved on 21, falls on 39, rises on 4, kept on 5; 0.46x (0.49x); the
//!   per-frame corrections taken on 28 (through the camera: halved on 22, rose on 6, 0.46x
//!   and 0.50x);
//! - a re-sample's 20 frames over 19 m (`--aperture-m 19`), what a confirmed finding's
//!   evidence holds in flight: open ground halved on 46 of 48, kept on 2, 0.137x; under 300
//!   trees/ha halved on 34, rises on 6, 0.26x (every pixel in: 20, 8, 0.47x); under 600
//!   trees/ha halved on 12, falls on 32, rises on 12, kept on 4, 0.68x (without the per-frame
//!   prior 8, 30, 14, 4, 0.73x; every pixel in: 7, 24, 11, 13, 0.83x);
//! - crops of 96 x 96 (`--roi 96`), more of the ground around the person to register by:
//!   open ground halved on 48 of 48, 0.148x (a re-sample's 20 frames: 47, 0.127x); under 300
//!   trees/ha on 40, rises on none, 0.21x; under 600 trees/ha on 22, rises on 2 (at most
//!   1.09x), kept on 4, 0.50x (0.60x on seeds 43-58), and with a re-sample's 20 frames on 18,
//!   rises on 6, 0.55x (without the per-frame prior: open ground 48, 0.144x; 300 trees/ha the
//!   same; 600 trees/ha 20, 6, 5, 0.55x and 0.66x, with 20 frames 17, 10, 0.60x). They cost
//!   2.2x the bytes of 64 x 64
//!   (330-393 fragments compressed) and 1.0-1.1 s (median; at most 1.6 s) for 30 frames on
//!   open ground and under 600 trees/ha, 0.8 s (at most 1.2 s) for a flown re-sample's 20
//!   under 600 trees/ha (the sweep's `seconds`, seeds 11-58); so the flight sends them by
//!   default (`agent::fly::EVIDENCE_PX`);
//! - what is left under canopy, split along and across the track (geometric means over seeds
//!   11-58 of the RMS landing error of the person's ground point, from 0.204 m along and 0.359
//!   m across at the drone's poses): open ground leaves 0.063 m along (the person's height,
//!   above) and 0.008 m across; under 600 trees/ha 64 x 64 crops leave 0.171 along and 0.203
//!   across, 96 x 96 ones 0.147 and 0.147 (without the per-frame prior 0.185 and 0.210, 0.163
//!   and 0.155; `enhance_sweep`'s second summary line; its `along` and `across` columns per
//!   seed). So along the track, where a height and a drift look alike and only the per-frame
//!   stage takes each frame's own error, the search gains least. With neither IMU noise nor
//!   GPS walk (`--imu-noise-deg 0 --gps-walk-m 0`, 96 x 96, no prior) the drone's poses are
//!   0.040 m off along the track, and where the per-frame stage was taken it left 0.151: under
//!   canopy it put in errors of its own as large as those it took out, hence its prior;
//! - crops of 32 x 32, open ground: halved on 32 of 48, rises on 3 (up to 1.82x, seed 24),
//!   keeps the drone's poses on 6; 0.31x (through the camera: 30, 1, 8 and 0.31x). The
//!   occluders are not looked for in crops this small ([`occluders::MIN_CROP_PX`]): under 600
//!   trees/ha 32 x 32 crops are halved on 6, rise on 12, 0.90x, and with the occluders
//!   looked for all the same (the size check off) on 7, rise on 18, 0.94x; under 300 trees/ha
//!   halved on 12, 0.69x. So crops of 32 x 32 (43-53 fragments compressed) are for a drone on
//!   Iridium SBD only (`[flight] evidence_px = 32`), and the report says whether the occluders
//!   were looked for;
//! - where the drift leaves most of a large error under 600 trees/ha (96 x 96; seeds 46, 31
//!   and 28: 0.93, 0.42 and 0.74 m left of 1.06, 1.15 and 0.96 m, nearly all across the
//!   track), the drift of least registration error (a grid of 121 x 121 drifts, the true poses
//!   known) would leave 0.22-0.25 m. On 46 and 31 the objective is at fault, not the search:
//!   the frames agree less at that drift than at the one found (0.228 against 0.242; 0.171
//!   against 0.256), and across the track their agreement is a plateau from no drift to the
//!   true one (seed 46: 0.221-0.233). On 28 they agree more there (0.322 against 0.298) and
//!   the drift's prior outweighs it. Two ways to sharpen the objective, measured on seeds
//!   11-58 and not taken:
//!   - band-passing the crops for the drift search (each pixel minus the mean of the valid
//!     pixels within 8 or 16 of it, or a 3 x 3 or 5 x 5 mean minus it) narrows the peak to
//!     the true drift, but leaves it in the sensor's noise: halved on 16-18, 0.53-0.57x,
//!     against 22 and 0.50x;
//!   - crops of 128 x 128: halved on 20, rises on 3, the drone's poses kept on none, 0.46x,
//!     for 1.8x the bytes of 96 x 96;
//!
//! The figures in the rest of this list were measured with every pixel in the searches and
//! without the per-frame prior:
//! - per-frame shifts under canopy for the frames that agree with the others (0.4) where the
//!   whole does not: under 600 trees/ha, seeds 11-42, halved on 9 (8), rises on 6 (7), 0.70x
//!   (0.72x), but on seeds 43-58 rises on 6 (4), one of the drone's poses kept before to
//!   1.88x (seed 49); not taken;
//! - the drift's grid at full resolution (seeds 11-42): 600 trees/ha halved on 8 (8), 0.71x
//!   (0.72x); 300 trees/ha 15 (15), 0.45x (0.45x); open ground 31 (32), 0.15x (0.15x); 2.5x
//!   the time; not taken. Nor does how much the drift raises the frames' agreement over the
//!   drone's poses tell the rises: 0.03 and 0.07 on the worst (2.04x and 1.92x) under 600
//!   trees/ha, among good seeds at 0.01-0.18;
//! - each frame's own error is not what limits it under canopy. The IMU's tilt noise (0.2° is
//!   0.12 m at 35 m, a different one in every frame) leaves 0.15-0.21 m after a fit of degree
//!   5 in time to the true corrections (seeds 11-26), but with neither it nor the GPS walk
//!   (`--imu-noise-deg 0 --gps-walk-m 0`; what is left of a frame's own error is the
//!   heading's 0.3° jitter that the 2° compass misses, or a whole step where the heading lies
//!   near one) 600 trees/ha still halves it on only 16 of 48 and raises it on 14 (0.67x),
//!   where open ground halves it on 8 of seeds 11-22 and raises it on none (0.26x; the other
//!   4 start at 0.07-0.11 m, near the 0.06 m the person's height leaves). With 0.06° for the IMU, the
//!   real F0 poses' frame-to-frame tilt jitter (0.04-0.06° RMS per axis from their first and
//!   second differences, `../shared/data/aos-f0-first30`; a bound on their attitude's white
//!   error): halved on 12 of 48, 0.70x; 0.1°: 10, 0.72x.
//!   Under canopy a frame shows mostly occluders, and the frames agree best under corrections
//!   that stack fragments, not at the poses: run on every seed under 600 trees/ha (no
//!   agreement gate), the per-frame stage halves the error on 4 of 48 and raises it on 27
//!   (1.06x). So under canopy the error is halved where the compass drift dominates it and
//!   the search finds it;
//! - knowing which pixels are occluded would be worth most of the rest: with the renderer's
//!   own occlusion (each frame's foliage pixels left out of every image and objective, and
//!   the focus counting a pixel any frame sees; a temporary edit, reverted) 600 trees/ha
//!   halves it on 25 of 48 and raises it on 5 (0.46x; 16 and 0.62x with the focus' rule of
//!   half the frames kept). A camera has no such mask, and a fixed temperature rule would
//!   learn the simulator: in these findings foliage shows colder than the ground in every
//!   seed (warmer in 0-15 % of pixel pairs, seeds 11-22), where the training scenes draw the
//!   canopy from 5 °C below the ground to 2 °C above it. So the occluders are a temperature
//!   class that parallax picks per finding ([`occluders`]): against the renderer's mask the
//!   coldest class covers 54-100 % of the foliage pixels (seeds 11-22) at a precision of
//!   0.92-1.00 on 11 of those 12 (0.50 on seed 13, where the crowns hide 24 % of the pixels).
//!   A plane sweep alone, pixel by pixel, tells foliage from ground too weakly to mask by
//!   (area under the ROC curve 0.59-0.82, seeds 11-16), and the colder class of a two-way
//!   split holds the ground too (it split the person from the rest).
//!   With 96 x 96 crops and the per-frame prior (seeds 11-42, the choice set; experiments
//!   on a branch, not in this crate) the renderer's mask halves the error on 27 of 32, 0.27x,
//!   against 17 and 0.46x with the class. What the class costs is its recall, not its
//!   precision: the renderer's mask with the class's cold ground added halves it on 26
//!   (0.29x), the class's own foliage pixels alone on 15 (0.44x). The foliage it misses is
//!   as warm as the ground seen through the gaps, in the same connected regions, so neither
//!   temperature nor parallax found it without losing those gaps: the class bound raised a
//!   fifth of the way to the person's class, halved on 16 (rises on 7); added to the class,
//!   pixels whose share of agreeing neighbours (within 2 counts) is larger at a crown height
//!   than on the ground by 0.3, box-smoothed over 5 x 5 (with the class: recall 0.92-1.00,
//!   precision 0.83-0.95 on seeds 11-18 but 13, 0.53 there; the share's area under the ROC
//!   curve 0.76-0.92 within 1.5 or 3 counts, seeds 11-16), halved on 16 (0.45x) and, by 0.1,
//!   masking more, on 6 (0.72x); a pixel's distance from the median of every frame's unmasked
//!   samples where it lands (over 2 counts) caught 36-51 % of the missed foliage (seed 13:
//!   92 %) while masking 10-29 % of the ground, at the true poses. Only 16-78 % of the
//!   missed foliage lies in connected regions of the unmasked pixels that are mostly foliage.
//!
//! The enhanced image is therefore served beside the original, never instead of it.
//!
//! Speed: every correction the searches try is a shift without yaw, so each frame is
//! resampled through the camera once onto the ground at twice the output's resolution (a
//! `Field`), and a shifted frame is read from it with the same four weights at every pixel.
//! 30 frames of 64 x 64 took 0.42-0.49 s against 2.02-2.07 s projecting every pixel through
//! the camera at every evaluation (`scripts/bench.sh ground`, seed 11, both in one run). The
//! images served and their focus are still integrated through the camera. With the occluder
//! sweep: 0.51-0.84 s on open ground and 0.65-0.87 s under 600 trees/ha, of which the sweep
//! 0.07-0.10 s (10-12 %; the same bench, seed 11, medians of 5, two runs on this shared
//! host). The drift search's agreement writes each shifted frame row by row into its slice
//! (`Problem::shifted_into`, which the compiler vectorises) instead of calling back per pixel,
//! with bit-identical results: per seed 1.11x (open ground, 64 x 64) to 1.28x (600 trees/ha,
//! 96 x 96, a re-sample's 20 frames) faster, medians of the per-seed ratios over seeds 11-58,
//! the two builds in turns in blocks of 8 seeds, in one sitting.
//!
//! The images served are integrals of every pixel, what the frames saw, before and after;
//! the focus reported is that of what the searches ran on.
//!
//! A shift common to all frames does not change focus and is not recoverable from the images;
//! corrections are therefore reported relative to their mean. The optimiser is `argmin`'s.

use agent::pose::{CameraPose, Pinhole};
use argmin::core::{CostFunction, Executor};
use argmin::solver::neldermead::NelderMead;
use nalgebra::{Isometry3, Point3, Quaternion, Translation3, UnitQuaternion, Vector3};
use proto::wire::EvidenceBundle;
use rayon::prelude::*;

pub mod occluders;

/// Largest correction searched: per-frame shift in one sweep (m) and drift (m/s; 0.3 m/s is
/// also a 17° compass error at 1 m/s). Beyond these a "sharper" image is more likely noise
/// aligned than a person. What is left per frame once the drift is out is GPS walk and IMU
/// tilt, 0.2-0.3 m RMS at 35 m (seeds 11-58), a frame's up to twice that; the shift's grid
/// ([`SHIFT_GRID_M`]) reaches 0.42 m on its diagonal.
const MAX_SHIFT_M: f64 = 0.45;

/// The per-frame stage's start: a grid of (2 x 3 + 1)^2 shifts over +-0.3 m (0.1 m apart,
/// under a person's half-width), before Nelder-Mead; and how many sweeps over the frames it
/// makes (the second registers each frame to frames the first registered, a sharper
/// reference). On open ground, seeds 11-58, grids 0.05 and 0.075 m apart did no better
/// (halved on 47 of 48 each, geometric mean 0.155x and 0.157x against 0.151x) and took longer.
const SHIFT_GRID_M: f64 = 0.3;
const SHIFT_GRID: i32 = 3;
const PER_FRAME_SWEEPS: usize = 2;

/// The per-frame shifts' Gaussian prior, centred on where the drift put each frame: its weight
/// on the squared distance (per m²) against the correlation of the frame with the others
/// (-1..1). Weak: 0.15 m off, a frame's typical own error, costs 0.007, the most searched
/// (0.45 m) 0.06. On open ground the correlation's peak is sharp and it changes little
/// (seeds 11-58, 96 x 96: 0.148x against 0.144x, halved on 48 of 48 either way); under
/// dense canopy a frame's correlation with the others is flat and many-peaked (its visible
/// fragments), and with no prior the per-frame stage trades the frames' own errors for errors
/// of its own of the same size (with neither IMU noise nor GPS walk, 600 trees/ha, 96 x 96,
/// seeds 11-58: 0.04 m along the track before, 0.15 after where it was taken). Chosen on
/// seeds 11-42 under 600 trees/ha, 96 x 96 (halved on 15, rises on 4, 0.50x with none; 0.1:
/// 17, 3, 0.48x; 0.3: 17, 1, 0.46x; 0.5: 16, 1, 0.47x; 1: 13, 2, 0.49x; 3: 12, 0, 0.55x);
/// seeds 11-58 in `enhance`'s figures.
pub const SHIFT_PRIOR_PER_M2: f64 = 0.3;
const MAX_DRIFT_MPS: f64 = 0.3;

/// Standard deviation of the drift's Gaussian prior (m/s): about a 9° compass error at the
/// 1 m/s scan speed. Under canopy the objective has spurious maxima at large drifts, where the
/// frames' visible fragments of the person stack onto each other; the prior decides between
/// basins (the grid and the choice among the refined three), while the refinement inside a
/// basin maximises the objective alone, so the prior does not pull the answer towards zero.
const DRIFT_PRIOR_MPS: f64 = 0.15;

/// Largest along-track drift searched, and its prior's standard deviation, m/s. Along a
/// straight aperture an along-track shift growing with time is what a focal-height error
/// makes, so the images cannot tell it from focusing on another layer: under canopy its
/// spurious maxima (the occluders' gaps, with the person's fragments seen through them) lie
/// along the track. The pose errors that truly drift along the track are small: GPS walk over
/// the aperture and the height error (0.3 m at 35 m: 0.01 m/s); the compass bias, the large
/// one, drifts across it. On seeds 11-26 the true along-track trend was within 0.03 m/s, the
/// across-track one up to 0.14 m/s.
const MAX_ALONG_MPS: f64 = 0.1;
const ALONG_PRIOR_MPS: f64 = 0.03;

/// The most the drift found from either half of the frames may differ from the whole's, in
/// both ways of finding it, before the corrections are refused and the drone's poses kept,
/// m/s. Set on seeds 11-18 and checked on held-out seeds 19-26 (30 frames of 64 x 64, the
/// cases of `ground/tests/enhance.rs`), with the focus as the drift's objective and the
/// afresh way alone; there, under 600 trees/ha, the afresh way refused right drifts whose
/// halves fell back to their prior (gaps of 0.066-0.105), which the refined way let through.
/// With agreement as the objective it refuses none of seeds 11-58 on open ground (seed 38 is
/// closest: 0.071 and 0.059) and 8 under 600 trees/ha.
pub const MAX_HALVES_GAP_MPS: f64 = 0.06;

/// The least mean correlation between each frame and the integral of the others (under the
/// drift found) at which the per-frame stage runs. Measured with the focus as the drift's
/// objective: on open ground it is 0.48-0.74 (seeds 11-42), and the per-frame stage takes the error to 0.32-0.93x of the drift's alone. Under
/// 600 trees/ha it is 0.02-0.35 on all but 4 of those 32 seeds: a frame shows mostly
/// occluders, and the per-frame stage fits their fragments rather than the poses (from
/// 0.80x to 1.34x of the drift's error; more often worse than better). With each frame
/// registered to the others, as now, the gate off under 600 trees/ha (seeds 11-58) halved the
/// error on 4 and raised it on 27, against 9 and 11 with it.
pub const MIN_FRAME_AGREEMENT: f64 = 0.4;

/// A pose correction of one frame: a ground-plane shift of the camera (m) and a rotation about
/// the vertical through it (rad).
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct Correction {
    pub de: f64,
    pub dn: f64,
    pub dyaw: f64,
}

#[derive(Debug, Clone)]
struct Crop {
    pose: CameraPose,
    time_s: f64,
    x0: f64,
    y0: f64,
    w: usize,
    h: usize,
    values: Vec<f32>,
}

impl Crop {
    /// The crop's value at whole-frame pixel coordinates (u, v), bilinear; None off the crop
    /// (NaN on a pixel left out, see `Problem::without`).
    #[inline]
    fn at(&self, u: f64, v: f64) -> Option<f64> {
        // Crop pixel k covers [x0 + k, x0 + k + 1): its centre is at +0.5.
        let (fx, fy) = (u - self.x0 - 0.5, v - self.y0 - 0.5);
        if !(fx >= 0.0 && fy >= 0.0 && fx <= (self.w - 1) as f64 && fy <= (self.h - 1) as f64) {
            return None;
        }
        let (w, values) = (self.w, self.values.as_slice());
        let (cx, cy) = ((fx as usize).min(w - 2), (fy as usize).min(self.h - 2));
        let (ax, ay) = (fx - cx as f64, fy - cy as f64);
        let (top, bottom) = (&values[cy * w + cx..][..2], &values[(cy + 1) * w + cx..][..2]);
        Some(
            (f64::from(top[0]) * (1.0 - ax) + f64::from(top[1]) * ax) * (1.0 - ay)
                + (f64::from(bottom[0]) * (1.0 - ax) + f64::from(bottom[1]) * ax) * ay,
        )
    }
}

/// The region around a finding and the frames that see it.
#[derive(Debug, Clone)]
pub struct Problem {
    crops: Vec<Crop>,
    pin: Pinhole,
    target: Vector3<f64>,
    /// Output image edge, pixels, and its ground sampling distance, metres per pixel.
    pub size: usize,
    pub gsd: f64,
    t_mid: f64,
    frame_var: f64,
    /// Unit direction of the aperture (east, north), from the first frame to the last; the
    /// drift is searched along and across it (east and north for a hover).
    track: [f64; 2],
    /// The drift's search half-range and its prior's standard deviation, along and across
    /// the track (m/s): narrow along a line, alike for a hover.
    drift_max: [f64; 2],
    drift_sigma: [f64; 2],
    /// Each frame resampled onto the output's ground grid (see [`Field`]).
    fields: Vec<Field>,
    /// Whether the crops' occluder pixels are left out (NaN; see [`occluders`]): the focus
    /// then counts a pixel that any frame sees, since under canopy most frames see no ground
    /// at most pixels.
    masked: bool,
}

/// Samples per output pixel, along each axis, of a frame's [`Field`].
const FIELD_OVERSAMPLE: usize = 2;

/// A frame resampled once onto the ground plane at [`FIELD_OVERSAMPLE`] times the output's
/// resolution, over the frame's whole footprint. The searches only shift frames (the
/// corrections they try have no yaw), and a shifted frame is this field shifted: its value at
/// every output pixel is an interpolation with the same weights, with no projection per
/// pixel (the whole enhancement then takes a quarter of the time; the images served are
/// still integrated through the camera).
#[derive(Debug, Clone)]
struct Field {
    /// Output-pixel coordinates of sample (0, 0) (a pixel's centre is at +0.5).
    x0: f64,
    y0: f64,
    w: usize,
    h: usize,
    /// NaN where the frame does not cover the ground.
    values: Vec<f64>,
}

/// A frame's field under a shift: see [`Problem::field_shift`].
struct FieldShift {
    ia: i64,
    ib: i64,
    weights: [f64; 4],
    cols: std::ops::Range<i64>,
    rows: std::ops::Range<i64>,
}

/// What enhancement found.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Enhanced {
    pub size: usize,
    /// The region integrated with the drone's poses, and with the corrected ones (NaN: no frame
    /// covers the pixel).
    #[serde(skip)]
    pub before: Vec<f32>,
    #[serde(skip)]
    pub after: Vec<f32>,
    pub focus_before: f64,
    pub focus_after: f64,
    /// Per frame, relative to their mean.
    pub corrections: Vec<Correction>,
    pub evaluations: usize,
    /// How far the drift found from either half of the frames lies from the whole's, m/s,
    /// searched afresh.
    pub halves_gap_mps: f64,
    /// The same, each half's drift refined from the whole's.
    pub local_halves_gap_mps: f64,
    /// How well the frames agree with each other under the drift found (see
    /// [`MIN_FRAME_AGREEMENT`]), and whether the per-frame stage's corrections were taken (it
    /// ran, and its region is sharper than the drift's alone).
    pub frame_agreement: f64,
    pub per_frame: bool,
    /// Whether the drone's own poses were kept: the halves disagreed both ways (more than
    /// [`MAX_HALVES_GAP_MPS`]), or no correction raised the focus.
    pub kept_drone_poses: bool,
    /// Whether the occluders were looked for: not in crops under [`occluders::MIN_CROP_PX`]
    /// (the drone sends 96 by default; a drone on Iridium SBD may send 32).
    pub occluders_looked_for: bool,
    /// The crop pixels left out of the searches as occluders, if a class of them was found.
    pub occluders: Option<occluders::Occluders>,
    pub seconds: f64,
}

impl Problem {
    pub fn from_bundle(b: &EvidenceBundle) -> Result<Problem, String> {
        b.check().map_err(|e| e.to_string())?;
        if b.frames.len() < 2 {
            return Err("evidence needs at least two frames".into());
        }
        let pin = Pinhole { size: u32::from(b.image_size), f_factor: f64::from(b.f_factor_milli) / 1000.0 };
        if !(pin.f_factor > 0.0 && pin.size > 0) {
            return Err("evidence has no camera model".into());
        }
        let (w, h) = (usize::from(b.roi_w), usize::from(b.roi_h));
        let target = Vector3::new(b.target_cm[0], b.target_cm[1], b.target_cm[2]).map(|c| f64::from(c) / 100.0);
        let crops: Vec<Crop> = b
            .frames
            .iter()
            .map(|f| {
                let q = f.rotation.map(|x| f64::from(x) / 32767.0);
                let rot = UnitQuaternion::from_quaternion(Quaternion::new(q[0], q[1], q[2], q[3]));
                let c =
                    Vector3::new(f.position_cm[0], f.position_cm[1], f.position_cm[2]).map(|v| f64::from(v) / 100.0);
                let span = f.hi - f.lo;
                Crop {
                    pose: CameraPose(Isometry3::from_parts(Translation3::from(c), rot)),
                    time_s: proto::wire::quant::from_deciseconds(f.time_ds),
                    x0: f64::from(f.crop_x),
                    y0: f64::from(f.crop_y),
                    w,
                    h,
                    values: f.pixels.iter().map(|p| f.lo + f32::from(*p) / 255.0 * span).collect(),
                }
            })
            .collect();
        let height = crops.iter().map(|c| c.pose.position().z - target.z).sum::<f64>() / crops.len() as f64;
        if height <= 1.0 {
            return Err("the cameras are not above the finding".into());
        }
        let times: Vec<f64> = crops.iter().map(|c| c.time_s).collect();
        let t_mid = (times.iter().copied().fold(f64::INFINITY, f64::min)
            + times.iter().copied().fold(f64::NEG_INFINITY, f64::max))
            / 2.0;
        let var = |v: &[f32]| {
            let m = v.iter().map(|x| f64::from(*x)).sum::<f64>() / v.len() as f64;
            v.iter().map(|x| (f64::from(*x) - m).powi(2)).sum::<f64>() / v.len() as f64
        };
        let frame_var = (crops.iter().map(|c| var(&c.values)).sum::<f64>() / crops.len() as f64).max(1e-12);
        let (first, last) = (crops[0].pose.position(), crops[crops.len() - 1].pose.position());
        let (de, dn) = (last.x - first.x, last.y - first.y);
        let len = de.hypot(dn);
        let (track, drift_max, drift_sigma) = if len >= 1.0 {
            ([de / len, dn / len], [MAX_ALONG_MPS, MAX_DRIFT_MPS], [ALONG_PRIOR_MPS, DRIFT_PRIOR_MPS])
        } else {
            ([1.0, 0.0], [MAX_DRIFT_MPS; 2], [DRIFT_PRIOR_MPS; 2])
        };
        Ok(Problem {
            size: w.max(h),
            gsd: height / pin.focal(),
            crops,
            pin,
            target,
            t_mid,
            frame_var,
            track,
            drift_max,
            drift_sigma,
            fields: Vec::new(),
            masked: false,
        }
        .with_fields())
    }

    /// The same region at `1 / factor` of the resolution.
    fn coarser(&self, factor: usize) -> Problem {
        let (size, gsd) = (self.size / factor, self.gsd * factor as f64);
        // The rest is Copy: no clone of the fields about to be rebuilt.
        Problem { size, gsd, crops: self.crops.clone(), fields: Vec::new(), ..*self }.with_fields()
    }

    /// The frames in `range` alone, with the whole's time origin and bounds.
    fn part(&self, range: std::ops::Range<usize>) -> Problem {
        Problem { crops: self.crops[range.clone()].to_vec(), fields: self.fields[range].to_vec(), ..*self }
    }

    fn with_fields(mut self) -> Problem {
        self.fields = (0..self.crops.len()).map(|i| self.field(i)).collect();
        self
    }

    /// Frame `i`'s field: its footprint on the ground (the crop's corner rays met at the
    /// region's height), a pixel's margin around it, sampled through the camera.
    fn field(&self, i: usize) -> Field {
        let crop = &self.crops[i];
        let (c, half) = (crop.pose.position(), self.size as f64 / 2.0);
        let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
        for (u, v) in [(0.0, 0.0), (1.0, 0.0), (0.0, 1.0), (1.0, 1.0)] {
            let (u, v) = (crop.x0 + 0.5 + u * (crop.w - 1) as f64, crop.y0 + 0.5 + v * (crop.h - 1) as f64);
            let d = crop.pose.0.rotation * self.pin.ray(u, v);
            let t = (self.target.z - c.z) / d.z;
            let g = c + d * t;
            let at = [(g.x - self.target.x) / self.gsd + half, half - (g.y - self.target.y) / self.gsd];
            for k in 0..2 {
                // A crop's footprint is about the region's size around it; a corner ray that
                // misses the ground counts as the region's centre, and a degenerate view's box
                // is kept within four regions' width.
                let a = if t > 0.0 && at[k].is_finite() { at[k] } else { half };
                lo[k] = lo[k].min(a).max(-1.5 * self.size as f64);
                hi[k] = hi[k].max(a).min(2.5 * self.size as f64);
            }
        }
        let s = FIELD_OVERSAMPLE as f64;
        let (x0, y0) = ((lo[0] - 1.0).floor(), (lo[1] - 1.0).floor());
        let (w, h) = (((hi[0] + 1.0 - x0) * s).ceil() as usize + 1, ((hi[1] + 1.0 - y0) * s).ceil() as usize + 1);
        let mut values = vec![f64::NAN; w * h];
        self.resample(i, &Correction::default(), (x0, y0), 1.0 / s, (w, h), |k, v| values[k] = v);
        Field { x0, y0, w, h, values }
    }

    /// The same region with the pixels of `occ` left out of every crop.
    fn without(&self, occ: &occluders::Occluders) -> Problem {
        let mut crops = self.crops.clone();
        for c in &mut crops {
            for v in &mut c.values {
                if occ.covers(*v) {
                    *v = f32::NAN;
                }
            }
        }
        Problem { crops, fields: Vec::new(), masked: true, ..*self }.with_fields()
    }

    pub fn frames(&self) -> usize {
        self.crops.len()
    }

    /// Frame `i`'s pose with a correction applied.
    pub fn pose(&self, i: usize, c: &Correction) -> CameraPose {
        let p = &self.crops[i].pose.0;
        let yaw = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), c.dyaw);
        let t = p.translation.vector + Vector3::new(c.de, c.dn, 0.0);
        CameraPose(Isometry3::from_parts(Translation3::from(t), yaw * p.rotation))
    }

    /// The ground point at output-pixel coordinates (x, y), north up (pixel (0, 0)'s centre
    /// is at (0.5, 0.5)).
    fn ground(&self, x: f64, y: f64) -> Point3<f64> {
        let half = self.size as f64 / 2.0;
        Point3::new(self.target.x + (x - half) * self.gsd, self.target.y - (y - half) * self.gsd, self.target.z)
    }

    /// As [`Problem::sample`], for a correction without yaw, from frame `i`'s field: a shift
    /// of the camera by (de, dn) is its field shifted by (-de, dn) / gsd output pixels, so
    /// every pixel interpolates its four samples with the same weights. Pixels whose four
    /// samples are not all on the frame are not covered.
    fn shifted(&self, i: usize, c: &Correction, mut visit: impl FnMut(usize, f64)) {
        if c.dyaw != 0.0 {
            return self.sample(i, c, visit);
        }
        let Some(sh) = self.field_shift(i, c) else { return };
        let (f, o) = (&self.fields[i], FIELD_OVERSAMPLE as i64);
        for y in sh.rows.clone() {
            let top = ((y * o + sh.ib) as usize) * f.w;
            let (row, next) = (&f.values[top..top + f.w], &f.values[top + f.w..top + 2 * f.w]);
            for x in sh.cols.clone() {
                let k = (x * o + sh.ia) as usize;
                // NaN, where a sample is off the frame, propagates.
                let v = row[k] * sh.weights[0]
                    + row[k + 1] * sh.weights[1]
                    + next[k] * sh.weights[2]
                    + next[k + 1] * sh.weights[3];
                if !v.is_nan() {
                    visit(y as usize * self.size + x as usize, v);
                }
            }
        }
    }

    /// As [`Problem::shifted`], written into `out` (one value per output pixel, left as it is
    /// where the frame does not reach; NaN where a sample is off the frame). The same
    /// arithmetic in the same order, without a call per pixel, so that the compiler can
    /// vectorise it: the drift search spends most of its time here.
    fn shifted_into(&self, i: usize, c: &Correction, out: &mut [f64]) {
        if c.dyaw != 0.0 {
            return self.sample(i, c, |k, v| out[k] = v);
        }
        let Some(sh) = self.field_shift(i, c) else { return };
        let (f, o, w) = (&self.fields[i], FIELD_OVERSAMPLE, sh.weights);
        // Nothing to write where the shift puts the field beyond the region's columns (the
        // range is then empty, its end possibly below zero).
        if sh.cols.is_empty() {
            return;
        }
        let (x_lo, x_hi) = (sh.cols.start as usize, sh.cols.end as usize);
        for y in sh.rows.clone() {
            let top = ((y * o as i64 + sh.ib) as usize) * f.w;
            let first = (sh.cols.start * o as i64 + sh.ia) as usize;
            // Output pixel j reads samples j * o and j * o + 1 from `first` on.
            let len = (x_hi - x_lo - 1) * o + 2;
            let (row, next) = (&f.values[top + first..][..len], &f.values[top + f.w + first..][..len]);
            let dst = &mut out[y as usize * self.size + x_lo..y as usize * self.size + x_hi];
            for (j, d) in dst.iter_mut().enumerate() {
                let k = j * o;
                *d = row[k] * w[0] + row[k + 1] * w[1] + next[k] * w[2] + next[k + 1] * w[3];
            }
        }
    }

    /// Where frame `i`'s field sits under a correction without yaw: output pixel (x, y) reads
    /// field sample (x * FIELD_OVERSAMPLE + ia, y * FIELD_OVERSAMPLE + ib) and the next one
    /// along each axis, with the same bilinear weights everywhere; the output columns and rows
    /// whose four samples lie in the field. None for a shift beyond any field.
    fn field_shift(&self, i: usize, c: &Correction) -> Option<FieldShift> {
        let (f, s) = (&self.fields[i], FIELD_OVERSAMPLE as f64);
        let a = (0.5 - c.de / self.gsd - f.x0) * s;
        let b = (0.5 + c.dn / self.gsd - f.y0) * s;
        let (ia, ib) = (a.floor(), b.floor());
        let (fa, fb) = (a - ia, b - ib);
        if !(ia.abs() < 1e9 && ib.abs() < 1e9) {
            return None;
        }
        let (ia, ib, o) = (ia as i64, ib as i64, FIELD_OVERSAMPLE as i64);
        // The pixels whose four samples lie in the field: column c in 0..w - 1, row in 0..h - 1.
        let range = |start: i64, n: usize| {
            let first = (-start).div_euclid(o) + i64::from((-start).rem_euclid(o) != 0);
            let last = (n as i64 - 2 - start).div_euclid(o);
            first.max(0)..(last + 1).min(self.size as i64)
        };
        Some(FieldShift {
            ia,
            ib,
            weights: [(1.0 - fa) * (1.0 - fb), fa * (1.0 - fb), (1.0 - fa) * fb, fa * fb],
            cols: range(ia, f.w),
            rows: range(ib, f.h),
        })
    }

    /// Adds (sign 1) or removes (sign -1) frame `i` under correction `c` into `sum`/`cnt`.
    fn splat(&self, i: usize, c: &Correction, sign: f64, sum: &mut [f64], cnt: &mut [f64]) {
        self.sample(i, c, |k, val| {
            sum[k] += sign * val;
            cnt[k] += sign;
        });
    }

    /// Frame `i`'s value under correction `c` at each output pixel it covers, in pixel order,
    /// through the camera: `visit(k, value)`.
    fn sample(&self, i: usize, c: &Correction, visit: impl FnMut(usize, f64)) {
        self.resample(i, c, (0.5, 0.5), 1.0, (self.size, self.size), visit);
    }

    /// Frame `i` under correction `c` at the `nx` x `ny` ground points `step` output pixels
    /// apart from output-pixel coordinates `start`, through the camera.
    fn resample(
        &self,
        i: usize,
        c: &Correction,
        start: (f64, f64),
        step: f64,
        (nx, ny): (usize, usize),
        mut visit: impl FnMut(usize, f64),
    ) {
        let crop = &self.crops[i];
        let pose = self.pose(i, c);
        let inv = pose.0.inverse();
        // The output pixels' ground points lie on a grid, so their camera coordinates are
        // affine in (x, y): two additions per pixel instead of a quaternion rotation.
        let r = inv.rotation.to_rotation_matrix().into_inner();
        let origin = inv.transform_point(&self.ground(start.0, start.1)).coords;
        let (step_x, step_y) =
            (r * Vector3::new(self.gsd * step, 0.0, 0.0), r * Vector3::new(0.0, -self.gsd * step, 0.0));
        let pin = self.pin;
        for y in 0..ny {
            let row = origin + step_y * y as f64;
            for x in 0..nx {
                let pc = Point3::from(row + step_x * x as f64);
                let Some((u, v)) = pin.project(&pc) else { continue };
                // NaN: a pixel on an occluder (`without`).
                if let Some(val) = crop.at(u, v)
                    && !val.is_nan()
                {
                    visit(y * nx + x, val);
                }
            }
        }
    }

    fn accumulate(&self, cs: &[Correction]) -> (Vec<f64>, Vec<f64>) {
        let n = self.size * self.size;
        let (mut sum, mut cnt) = (vec![0.0; n], vec![0.0; n]);
        for (i, c) in cs.iter().enumerate() {
            self.splat(i, c, 1.0, &mut sum, &mut cnt);
        }
        (sum, cnt)
    }

    /// Focus: the variance of the integral's detail (its local mean over a pixel's neighbours
    /// minus its local mean over an eighth of the region, about a person's width) over the region, normalised by the frames' own mean variance.
    /// The detail, not the raw image: a crop's slow gradients (vignetting, where the crop sits
    /// in each frame; terrain) otherwise reward corrections that stack gradients instead of the
    /// person. The frames are offset-normalised, so the usual division by the mean intensity
    /// would divide by nearly zero. Pixels seen by fewer than half the frames do not count, and
    /// losing them is penalised.
    fn focus(&self, sum: &[f64], cnt: &[f64]) -> f64 {
        let need = if self.masked { 1.0 } else { (self.crops.len() as f64 / 2.0).max(1.0) };
        let s = self.size;
        let img = covered_mean(sum, cnt, need);
        // Summed-area tables of the valid values and their count, for the local means.
        let w = s + 1;
        let (mut sat, mut nat) = (vec![0.0; w * w], vec![0.0; w * w]);
        for y in 0..s {
            for x in 0..s {
                let v = img[y * s + x];
                let (a, b) = if v.is_finite() { (v, 1.0) } else { (0.0, 0.0) };
                let k = (y + 1) * w + x + 1;
                sat[k] = a + sat[k - 1] + sat[k - w] - sat[k - w - 1];
                nat[k] = b + nat[k - 1] + nat[k - w] - nat[k - w - 1];
            }
        }
        let r = (s / 8).max(2);
        let (mut s1, mut s2, mut n) = (0.0, 0.0, 0.0);
        for y in 0..s {
            for x in 0..s {
                let v = img[y * s + x];
                if !v.is_finite() {
                    continue;
                }
                let mean_in = |r: usize| {
                    let (x0, y0, x1, y1) =
                        (x.saturating_sub(r), y.saturating_sub(r), (x + r + 1).min(s), (y + r + 1).min(s));
                    let b = |t: &[f64]| t[y1 * w + x1] - t[y0 * w + x1] - t[y1 * w + x0] + t[y0 * w + x0];
                    b(&sat) / b(&nat).max(1.0)
                };
                let _ = v;
                let d = mean_in((s / 64).max(1)) - mean_in(r);
                s1 += d;
                s2 += d * d;
                n += 1.0;
            }
        }
        if n < 4.0 {
            return 0.0;
        }
        let mean = s1 / n;
        let all = (s * s) as f64;
        ((s2 / n - mean * mean).max(0.0) / self.frame_var) * (n / all).powi(2)
    }

    /// The global model's per-frame corrections: a drift `p` (m/s) along and across the track
    /// (east and north for a hover).
    fn global(&self, p: &[f64]) -> Vec<Correction> {
        let [ue, un] = self.track;
        let (ve, vn) = (p[0] * ue - p[1] * un, p[0] * un + p[1] * ue);
        self.crops
            .iter()
            .map(|c| {
                let dt = c.time_s - self.t_mid;
                Correction { de: ve * dt, dn: vn * dt, dyaw: 0.0 }
            })
            .collect()
    }

    /// How well each frame agrees with the others under corrections `cs`: the mean over the
    /// frames of the correlation between the frame's own integral and that of all the others,
    /// where both cover a pixel. Per-frame registration needs each frame to see the person;
    /// under dense canopy a frame shows mostly occluders and this is low.
    fn agreement(&self, cs: &[Correction]) -> f64 {
        // Each frame's values are kept in its own slice (NaN where it does not cover a pixel),
        // and summed into the whole frame by frame. No threads here: the drift search calls
        // this from its parallel grid.
        let n = self.size * self.size;
        if n == 0 {
            return 0.0;
        }
        let mut own = vec![f64::NAN; n * cs.len()];
        let (mut sum, mut cnt) = (vec![0.0; n], vec![0.0; n]);
        for (i, (c, o)) in cs.iter().zip(own.chunks_mut(n)).enumerate() {
            self.shifted_into(i, c, o);
            // Adding 0 where the frame is NaN leaves the sums as adding nothing would, and
            // without a branch the loop vectorises.
            for ((s, k), v) in sum.iter_mut().zip(cnt.iter_mut()).zip(o.iter()) {
                let seen = !v.is_nan();
                *s += if seen { *v } else { 0.0 };
                *k += if seen { 1.0 } else { 0.0 };
            }
        }
        let total: f64 = own
            .chunks(n)
            .map(|own| {
                (0..n)
                    .filter(|&k| !own[k].is_nan() && cnt[k] > 1.5)
                    .map(|k| (own[k], (sum[k] - own[k]) / (cnt[k] - 1.0)))
                    .collect::<Correlation>()
                    .value()
            })
            .sum();
        total / cs.len().max(1) as f64
    }

    fn image(&self, sum: &[f64], cnt: &[f64]) -> Vec<f32> {
        covered_mean(sum, cnt, 1.0).into_iter().map(|v| v as f32).collect()
    }
}

/// The integral of `sum` over `cnt` frames where at least `need` frames cover a pixel (NaN
/// elsewhere).
fn covered_mean(sum: &[f64], cnt: &[f64], need: f64) -> Vec<f64> {
    sum.iter().zip(cnt).map(|(s, c)| if *c >= need { s / c } else { f64::NAN }).collect()
}

/// The drift search's cost: the frames' agreement, weighted by the drift's prior when `prior`
/// is set, and confined to the box `(centre, half sides)` of `basin` when given.
struct Global<'a> {
    pr: &'a Problem,
    prior: bool,
    basin: Option<([f64; 2], [f64; 2])>,
}

impl CostFunction for Global<'_> {
    type Param = Vec<f64>;
    type Output = f64;
    fn cost(&self, p: &Vec<f64>) -> Result<f64, argmin::core::Error> {
        let (max, s) = (self.pr.drift_max, self.pr.drift_sigma);
        if p[0].abs() > max[0] || p[1].abs() > max[1] {
            return Ok(f64::MAX);
        }
        if let Some((c, r)) = self.basin
            && ((p[0] - c[0]).abs() > r[0] || (p[1] - c[1]).abs() > r[1])
        {
            return Ok(f64::MAX);
        }
        let prior = if self.prior { (-0.5 * ((p[0] / s[0]).powi(2) + (p[1] / s[1]).powi(2))).exp() } else { 1.0 };
        Ok(-self.pr.agreement(&self.pr.global(p)).max(0.0) * prior)
    }
}

/// One frame's residual shift, the other frames fixed (their sum kept without it): the
/// correlation of the frame with the integral of the others, as in the drift's agreement. Not
/// the focus of the whole, which with the others still blurred rewards moving a frame towards
/// their blur (on open ground, seeds 11-58, a sweep of it left 0.13-0.22 m of the frames' own
/// errors on 11 seeds).
struct Local<'a> {
    pr: &'a Problem,
    i: usize,
    base: Correction,
    /// The integral of the others (NaN where none covers a pixel).
    others: &'a [f64],
    /// Where the drift put the frame, and the prior's weight per square metre off it
    /// ([`SHIFT_PRIOR_PER_M2`]).
    drifted: Correction,
    prior: f64,
}

impl CostFunction for Local<'_> {
    type Param = Vec<f64>;
    type Output = f64;
    fn cost(&self, p: &Vec<f64>) -> Result<f64, argmin::core::Error> {
        if p[0].hypot(p[1]) > MAX_SHIFT_M {
            return Ok(f64::MAX);
        }
        let c = Correction { de: self.base.de + p[0], dn: self.base.dn + p[1], ..self.base };
        let mut r = Correlation::default();
        self.pr.shifted(self.i, &c, |k, v| {
            if !self.others[k].is_nan() {
                r.add(v, self.others[k]);
            }
        });
        let off = (c.de - self.drifted.de).powi(2) + (c.dn - self.drifted.dn).powi(2);
        Ok(-r.value() + self.prior * off)
    }
}

fn simplex(start: &[f64], steps: &[f64]) -> Vec<Vec<f64>> {
    let mut s = vec![start.to_vec()];
    for (k, step) in steps.iter().enumerate() {
        let mut p = start.to_vec();
        p[k] += step;
        s.push(p);
    }
    s
}

fn minimise<C: CostFunction<Param = Vec<f64>, Output = f64>>(
    cost: C,
    start: &[f64],
    steps: &[f64],
    iters: u64,
) -> Result<(Vec<f64>, usize), String> {
    let solver = NelderMead::new(simplex(start, steps)).with_sd_tolerance(1e-9).map_err(|e| e.to_string())?;
    let r = Executor::new(cost, solver).configure(|s| s.max_iters(iters)).run().map_err(|e| e.to_string())?;
    // The problem wrapper counts the cost calls (the state's counts are not filled in here).
    let evals = r.problem.counts.get("cost_count").copied().unwrap_or(0) as usize;
    let best = r.state().best_param.clone().unwrap_or_else(|| start.to_vec());
    Ok((best, evals))
}

/// The per-frame stage: each frame's residual shift in turn, the others fixed, `sweeps` times;
/// each from the best point of a grid over +-`SHIFT_GRID_M` (the objective's maximum is
/// about a person's half-width wide, so Nelder-Mead from zero alone stops short of a frame
/// that lies further off), then Nelder-Mead. `prior` weighs each frame's squared distance
/// from where `cs` put it, per square metre, against the correlation ([`SHIFT_PRIOR_PER_M2`]).
pub fn refine(
    pr: &Problem,
    mut cs: Vec<Correction>,
    sweeps: usize,
    prior: f64,
) -> Result<(Vec<Correction>, usize), String> {
    let mut evaluations = 0;
    let drifted = cs.clone();
    let (mut sum, mut cnt) = pr.accumulate(&cs);
    let steps = f64::from(SHIFT_GRID);
    let grid: Vec<Vec<f64>> = (-SHIFT_GRID..=SHIFT_GRID)
        .flat_map(|a| (-SHIFT_GRID..=SHIFT_GRID).map(move |b| (a, b)))
        .map(|(a, b)| vec![SHIFT_GRID_M * f64::from(a) / steps, SHIFT_GRID_M * f64::from(b) / steps])
        .collect();
    for _sweep in 0..sweeps {
        for (i, c) in cs.iter_mut().enumerate() {
            pr.splat(i, c, -1.0, &mut sum, &mut cnt);
            let others = covered_mean(&sum, &cnt, 1.0);
            let local = Local { pr, i, base: *c, others: &others, drifted: drifted[i], prior };
            // Evaluated in parallel, the first of the best in grid order taken: the result is
            // the sequential one.
            let costs = grid
                .par_iter()
                .map(|p| local.cost(p).map_err(|e| e.to_string()))
                .collect::<Result<Vec<f64>, String>>()?;
            evaluations += costs.len();
            let best = (0..costs.len()).fold(0, |b, k| if costs[k] < costs[b] { k } else { b });
            let (d, e) = minimise(local, &grid[best], &[0.05, 0.05], 40)?;
            evaluations += e;
            c.de += d[0];
            c.dn += d[1];
            pr.splat(i, c, 1.0, &mut sum, &mut cnt);
        }
    }
    Ok((cs, evaluations))
}

/// Brings the region of an evidence bundle into focus.
pub fn enhance(b: &EvidenceBundle) -> Result<Enhanced, String> {
    enhance_with(b, &Options::default())
}

/// What [`enhance`] does, for measuring its parts.
#[derive(Debug, Clone, Copy)]
pub struct Options {
    /// Look for occluders and leave them out of the searches.
    pub occluders: bool,
    /// The per-frame shifts' prior weight ([`SHIFT_PRIOR_PER_M2`]; 0: none).
    pub shift_prior_per_m2: f64,
}

impl Default for Options {
    fn default() -> Self {
        Options { occluders: true, shift_prior_per_m2: SHIFT_PRIOR_PER_M2 }
    }
}

/// As [`enhance`], with some of it switched off.
pub fn enhance_with(b: &EvidenceBundle, opt: &Options) -> Result<Enhanced, String> {
    let t0 = std::time::Instant::now();
    let seen = Problem::from_bundle(b)?;
    // The searches run on the ground the frames see; the images served are what they saw.
    let looked_for = opt.occluders && occluders::tells(&seen);
    let occluders = if looked_for { occluders::find(&seen) } else { None };
    let masked = occluders.as_ref().map(|o| seen.without(o));
    let pr = masked.as_ref().unwrap_or(&seen);
    // `sum` and `cnt` are the searches' own integral of `cs`: the image served where nothing
    // was masked, integrated again from every pixel where something was.
    let served = |cs: &[Correction], sum: &[f64], cnt: &[f64]| match masked {
        None => seen.image(sum, cnt),
        Some(_) => {
            let (sum, cnt) = seen.accumulate(cs);
            seen.image(&sum, &cnt)
        }
    };
    let n = pr.frames();
    let zero = vec![Correction::default(); n];
    let (sum0, cnt0) = pr.accumulate(&zero);
    let focus_before = pr.focus(&sum0, &cnt0);
    let before = served(&zero, &sum0, &cnt0);

    let (g, mut evaluations) = drift(pr)?;
    // The drift from each half of the aperture, with the same time origin: a registration
    // signal is found by both halves; stacked fragments of a person under canopy are not.
    // Two ways, as each misjudges some true registrations: searched afresh, a half with a
    // weak signal falls back to its prior and refuses a large true drift; refined from the
    // whole's drift without the prior, a half can wander in a flat basin. Stacked fragments
    // fail both (`MAX_HALVES_GAP_MPS`).
    let halves = |search: &(dyn Fn(&Problem) -> Found + Sync)| {
        let h = n / 2;
        let (first, second) = rayon::join(|| search(&pr.part(0..h)), || search(&pr.part(h..n)));
        let ((a, ea), (b, eb)) = (first?, second?);
        let gap = (g[0] - a[0]).hypot(g[1] - a[1]).max((g[0] - b[0]).hypot(g[1] - b[1]));
        Ok::<_, String>((gap, ea + eb))
    };
    let (halves_gap_mps, e) = halves(&drift)?;
    let (local_halves_gap_mps, el) = halves(&|half: &Problem| local_drift(half, &g))?;
    evaluations += e + el;
    // Refused (the halves disagree), or no better than what the drone sent: its poses.
    let mut corrected = None;
    let drifted = pr.global(&g);
    let frame_agreement = pr.agreement(&drifted);
    let mut per_frame = false;
    if halves_gap_mps.min(local_halves_gap_mps) <= MAX_HALVES_GAP_MPS {
        let focused = |cs: Vec<Correction>| {
            let (sum, cnt) = pr.accumulate(&cs);
            (pr.focus(&sum, &cnt), cs, sum, cnt)
        };
        let mut best = focused(drifted.clone());
        if frame_agreement >= MIN_FRAME_AGREEMENT {
            let (cs, e) = refine(pr, drifted, PER_FRAME_SWEEPS, opt.shift_prior_per_m2)?;
            evaluations += e;
            // The frames registered to each other must also make the region sharper than the
            // drift alone did; where they do not, they fitted something else than the person.
            let refined = focused(cs);
            if refined.0 >= best.0 {
                best = refined;
                per_frame = true;
            }
        }
        let (focus, cs, sum, cnt) = best;
        corrected = (focus >= focus_before).then(|| {
            let after = served(&cs, &sum, &cnt);
            (cs, focus, after)
        });
    }
    let kept_drone_poses = corrected.is_none();
    let (cs, focus_after, after) = corrected.unwrap_or_else(|| (zero, focus_before, before.clone()));
    let (me, mn) = (cs.iter().map(|c| c.de).sum::<f64>() / n as f64, cs.iter().map(|c| c.dn).sum::<f64>() / n as f64);
    let corrections = cs.iter().map(|c| Correction { de: c.de - me, dn: c.dn - mn, dyaw: c.dyaw }).collect();
    Ok(Enhanced {
        size: pr.size,
        before,
        after,
        focus_before,
        focus_after,
        corrections,
        evaluations,
        halves_gap_mps,
        local_halves_gap_mps,
        frame_agreement,
        per_frame: per_frame && !kept_drone_poses,
        kept_drone_poses,
        occluders_looked_for: looked_for,
        occluders,
        seconds: t0.elapsed().as_secs_f64(),
    })
}

/// An image as an 8-bit PNG stretched over `lo..hi` (uncovered pixels black), scaled up
/// `scale` times with nearest neighbours so a phone shows it crisp.
pub fn png(img: &[f32], size: usize, lo: f32, hi: f32, scale: u32) -> Result<Vec<u8>, image::ImageError> {
    let span = (hi - lo).max(1e-9);
    let s = size as u32;
    let out = image::GrayImage::from_fn(s * scale, s * scale, |x, y| {
        let v = img[(y / scale) as usize * size + (x / scale) as usize];
        image::Luma([if v.is_finite() { (((v - lo) / span).clamp(0.0, 1.0) * 255.0).round() as u8 } else { 0 }])
    });
    let mut buf = std::io::Cursor::new(Vec::new());
    out.write_to(&mut buf, image::ImageFormat::Png)?;
    Ok(buf.into_inner())
}

/// The 1st and 99th percentile of the finite values (a shared stretch for before and after).
pub fn stretch(a: &[f32], b: &[f32]) -> (f32, f32) {
    let mut v: Vec<f32> = a.iter().chain(b).copied().filter(|x| x.is_finite()).collect();
    if v.is_empty() {
        return (0.0, 1.0);
    }
    v.sort_by(f32::total_cmp);
    (v[v.len() / 100], v[(v.len() * 99 / 100).min(v.len() - 1)])
}

/// Enhances an encoded bundle for the store: (original PNG, enhanced PNG, report). A bundle
/// that cannot be enhanced gets empty images and the reason, so it is not retried forever.
pub fn run(bundle: &[u8]) -> (Vec<u8>, Vec<u8>, serde_json::Value) {
    let result = EvidenceBundle::decode(bundle).map_err(|e| e.to_string()).and_then(|b| enhance(&b)).and_then(|e| {
        let (lo, hi) = stretch(&e.before, &e.after);
        let scale = (256 / e.size.max(1)).max(1) as u32;
        let before = png(&e.before, e.size, lo, hi, scale).map_err(|x| x.to_string())?;
        let after = png(&e.after, e.size, lo, hi, scale).map_err(|x| x.to_string())?;
        Ok((before, after, serde_json::to_value(&e).unwrap_or_default()))
    });
    match result {
        Ok(r) => {
            tracing::info!("enhanced a finding: focus {} -> {}", r.2["focus_before"], r.2["focus_after"]);
            r
        }
        Err(e) => {
            tracing::warn!("enhancement failed: {e}");
            (Vec::new(), Vec::new(), serde_json::json!({ "error": e }))
        }
    }
}

/// Pearson correlation of pairs, from running sums (no pairs stored: the drift search takes
/// thousands of these); a few lines, where a statistics crate would be a dependency for one
/// formula.
#[derive(Default)]
struct Correlation {
    n: f64,
    a: f64,
    b: f64,
    aa: f64,
    bb: f64,
    ab: f64,
}

impl FromIterator<(f64, f64)> for Correlation {
    fn from_iter<I: IntoIterator<Item = (f64, f64)>>(pairs: I) -> Correlation {
        let mut r = Correlation::default();
        pairs.into_iter().for_each(|(a, b)| r.add(a, b));
        r
    }
}

impl Correlation {
    fn add(&mut self, a: f64, b: f64) {
        self.n += 1.0;
        self.a += a;
        self.b += b;
        self.aa += a * a;
        self.bb += b * b;
        self.ab += a * b;
    }

    /// 0 for fewer than two pairs or a constant side.
    fn value(&self) -> f64 {
        if self.n < 2.0 {
            return 0.0;
        }
        let va = self.aa - self.a * self.a / self.n;
        let vb = self.bb - self.b * self.b / self.n;
        let cov = self.ab - self.a * self.b / self.n;
        if va > 0.0 && vb > 0.0 { cov / (va * vb).sqrt() } else { 0.0 }
    }
}

/// A drift found, and the evaluations it took.
type Found = Result<(Vec<f64>, usize), String>;

/// The drift refined from `g` by Nelder-Mead without the prior, within four grid steps of it.
fn local_drift(pr: &Problem, g: &[f64]) -> Found {
    let max = pr.drift_max;
    let basin = Some(([g[0], g[1]], max.map(|m| 4.0 * m / f64::from(GRID))));
    minimise(Global { pr, prior: false, basin }, g, &[max[0] / 10.0, max[1] / 10.0], DRIFT_ITERS)
}

/// Grid points of the drift search on either side of zero, per axis.
const GRID: i32 = 15;

/// Nelder-Mead iterations of a drift refinement. Beyond 40 the drift found moves by under
/// 1e-5 m/s, 0.15 mm over a 29 m aperture (seed 11, the whole and its halves; 100 before).
const DRIFT_ITERS: u64 = 40;

/// The drift search: a grid at half resolution, then Nelder-Mead in the three best basins.
fn drift(pr: &Problem) -> Found {
    let max = pr.drift_max;
    let (start, steps): (&[f64], &[f64]) = (&[0.0; 2], &[max[0] / 10.0, max[1] / 10.0]);
    // A fine grid over the drift first, at half resolution (the objective has narrow maxima
    // among broad spurious ones), then Nelder-Mead at full resolution from the best three.
    let coarse = pr.coarser(2);
    // The grid points and the basins are independent: evaluated in parallel, collected in
    // order (the result is the sequential one).
    let mut grid = (-GRID..=GRID)
        .flat_map(|i| (-GRID..=GRID).map(move |j| (i, j)))
        .collect::<Vec<_>>()
        .into_par_iter()
        .map(|(i, j)| {
            let mut p = start.to_vec();
            (p[0], p[1]) = (max[0] * f64::from(i) / f64::from(GRID), max[1] * f64::from(j) / f64::from(GRID));
            let c = Global { pr: &coarse, prior: true, basin: None }.cost(&p).map_err(|e| e.to_string())?;
            Ok((c, p))
        })
        .collect::<Result<Vec<(f64, Vec<f64>)>, String>>()?;
    let mut evaluations = grid.len();
    grid.sort_by(|a, b| a.0.total_cmp(&b.0));
    let basins = (grid.iter().take(3).collect::<Vec<_>>().into_par_iter())
        .map(|(_, p)| {
            // Within two grid steps of the grid point: its basin.
            let basin = Some(([p[0], p[1]], max.map(|m| 2.0 * m / f64::from(GRID))));
            let (g, e) = minimise(Global { pr, prior: false, basin }, p, steps, DRIFT_ITERS)?;
            let c = Global { pr, prior: true, basin: None }.cost(&g).map_err(|e| e.to_string())?;
            Ok((c, g, e))
        })
        .collect::<Result<Vec<(f64, Vec<f64>, usize)>, String>>()?;
    let mut best: Option<(f64, Vec<f64>)> = None;
    for (c, g, e) in basins {
        evaluations += e;
        if best.as_ref().is_none_or(|b| c < b.0) {
            best = Some((c, g));
        }
    }
    Ok((best.map(|b| b.1).unwrap_or_else(|| start.to_vec()), evaluations))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A frame shifted through its field is the frame shifted through the camera, on the
    /// pixels both cover, up to the field's interpolation; the field covers no pixel the
    /// camera does not, and loses at most the region's edge. (The interpolation of an
    /// interpolation differs by 1-6 % of the frame's spread here, mostly its sensor noise.)
    #[test]
    fn a_shifted_field_is_the_frame_shifted_through_the_camera() {
        let f = agent::sim::finding::finding(11, 32, 0.0, 0.0).expect("finding");
        let whole = Problem::from_bundle(&f.bundle).expect("problem");
        for pr in [whole.coarser(2), whole] {
            let n = pr.size * pr.size;
            for (i, de, dn) in [(0, 0.0, 0.0), (3, 0.31, -0.17), (29, -0.9, 0.47)] {
                let c = Correction { de, dn, dyaw: 0.0 };
                let (mut exact, mut fast) = (vec![f64::NAN; n], vec![f64::NAN; n]);
                pr.sample(i, &c, |k, v| exact[k] = v);
                pr.shifted(i, &c, |k, v| fast[k] = v);
                let pairs = || exact.iter().zip(&fast);
                assert_eq!(pairs().filter(|(a, b)| a.is_nan() && !b.is_nan()).count(), 0, "frame {i}: {c:?}");
                let lost = pairs().filter(|(a, b)| !a.is_nan() && b.is_nan()).count();
                assert!(lost <= 4 * pr.size, "frame {i}, {c:?}: {lost} pixels lost at {} x {}", pr.size, pr.size);
                let both: Vec<(f64, f64)> =
                    pairs().filter(|(a, b)| !a.is_nan() && !b.is_nan()).map(|(a, b)| (*a, *b)).collect();
                assert!(both.len() >= n / 3, "frame {i}, {c:?}: {} of {n} pixels", both.len());
                let m = both.iter().map(|p| p.0).sum::<f64>() / both.len() as f64;
                let spread = (both.iter().map(|p| (p.0 - m).powi(2)).sum::<f64>() / both.len() as f64).sqrt();
                let rms = (both.iter().map(|p| (p.0 - p.1).powi(2)).sum::<f64>() / both.len() as f64).sqrt();
                assert!(rms < 0.1 * spread, "frame {i}, {c:?}: differs by {rms} against a spread of {spread}");
            }
        }
    }

    /// The drift search's vectorised shift writes, bit for bit, what the per-pixel one
    /// visits, and leaves the rest as it was: with and without occluders left out (NaN in the
    /// fields), for shifts within the region, at its edge and beyond it, at two resolutions.
    #[test]
    fn a_shift_written_row_by_row_is_the_shift_visited_pixel_by_pixel() {
        let f = agent::sim::finding::finding(12, 64, 600.0, 1.0).expect("finding");
        let whole = Problem::from_bundle(&f.bundle).expect("problem");
        let occ = occluders::find(&whole).expect("occluders under 600 trees/ha");
        let masked = whole.without(&occ);
        let mut compared = 0;
        for pr in [whole.coarser(2), whole, masked.coarser(2), masked] {
            let n = pr.size * pr.size;
            let edge = pr.size as f64 * pr.gsd;
            for (i, de, dn) in [
                (0, 0.0, 0.0),
                (3, 0.31, -0.17),
                (29, -0.9, 0.47),
                (7, 0.5 * edge, 0.0),
                (9, 0.1, -3.0 * edge),
                (11, 3.0 * edge, 0.2),
                (13, -3.0 * edge, 0.0),
            ] {
                let c = Correction { de, dn, dyaw: 0.0 };
                let (mut visited, mut written) = (vec![-7.0; n], vec![-7.0; n]);
                pr.shifted(i, &c, |k, v| visited[k] = v);
                pr.shifted_into(i, &c, &mut written);
                for (k, (v, w)) in visited.iter().zip(&written).enumerate() {
                    // A NaN written is a pixel the visit passes over.
                    let same = if w.is_nan() { *v == -7.0 } else { v.to_bits() == w.to_bits() };
                    assert!(same, "frame {i}, {c:?}, {} px, pixel {k}: visited {v}, written {w}", pr.size);
                    compared += usize::from(!w.is_nan() && *w != -7.0);
                }
            }
        }
        assert!(compared > 10_000, "only {compared} pixels compared");
    }
}
