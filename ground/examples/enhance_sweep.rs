//! Registration enhancement over many simulated findings whose true poses are known: the
//! residual registration error after / before per seed, its parts along and across the flight
//! line after, and a summary (how many halved, fallen, risen, kept at the drone's poses; the
//! geometric mean of the ratio, and of each part before and after). The figures in
//! `ground::enhance`'s docs come from it.
//!
//! `cargo run --release -p aos-ground --example enhance_sweep -- --density 600 --foliage 1`
//! (`--imu-noise-deg` and `--gps-walk-m` set each frame's own pose errors, `--canopy-c` the
//! crowns' temperature, `--aperture-m` the aperture's length; `--no-occluders` keeps every
//! pixel in the searches, `--shift-prior 0` leaves the per-frame shifts without their prior).

use agent::sim::finding::Split;
use anyhow::{Result, bail};
use clap::Parser;
use ground::enhance::{Options, Problem, enhance_with};

#[derive(Parser, Debug)]
struct Args {
    /// Trees per hectare over the finding (0: open ground).
    #[arg(long, default_value_t = 0.0)]
    density: f64,
    /// The trees' foliage, 0..1.
    #[arg(long, default_value_t = 0.0)]
    foliage: f64,
    /// Crop edge, pixels.
    #[arg(long, default_value_t = 64)]
    roi: u8,
    /// First and last seed.
    #[arg(long, num_args = 2, default_values_t = [11, 58])]
    seeds: Vec<u64>,
    /// Seeds from this one on are summarised apart as well (held out when the bounds were
    /// chosen).
    #[arg(long, default_value_t = 43)]
    held_out: u64,
    /// Each frame's IMU roll/pitch noise, degrees.
    #[arg(long, default_value_t = agent::sim::finding::FRAME_ERRORS.imu_noise_deg)]
    imu_noise_deg: f64,
    /// The crowns' temperature, °C (default: the simulator's, 4 °C, 2 °C below the ground).
    #[arg(long)]
    canopy_c: Option<f64>,
    /// Keep every pixel in the searches (the baseline of the occluders' step).
    #[arg(long)]
    no_occluders: bool,
    /// The per-frame shifts' prior weight per m² (0: none, the baseline of the prior).
    #[arg(long, default_value_t = ground::enhance::SHIFT_PRIOR_PER_M2)]
    shift_prior: f64,
    /// Each frame's GPS random-walk step, metres.
    #[arg(long, default_value_t = agent::sim::finding::FRAME_ERRORS.gps_walk_m)]
    gps_walk_m: f64,
    /// The aperture, metres at one frame per metre: 29 a scan's 30 frames, 19 a re-sample's 20
    /// (what a confirmed finding's evidence holds).
    #[arg(long, default_value_t = 29.0)]
    aperture_m: f64,
}

struct Row {
    seed: u64,
    kept: bool,
    before: Split,
    after: Split,
}

impl Row {
    /// The residual registration error after / before.
    fn ratio(&self) -> f64 {
        self.after.total() / self.before.total()
    }
}

fn summary(label: &str, rows: &[&Row]) {
    if rows.is_empty() {
        return;
    }
    let count = |f: &dyn Fn(&Row) -> bool| rows.iter().filter(|r| f(r)).count();
    let gmean = |f: &dyn Fn(&Row) -> f64| (rows.iter().map(|r| f(r).ln()).sum::<f64>() / rows.len() as f64).exp();
    let gm = gmean(&|r| r.ratio());
    println!(
        "{label}: {} seeds, halved on {}, falls on {}, rises on {}, drone's poses kept on {}; geometric mean {gm:.3}x",
        rows.len(),
        count(&|r| r.ratio() <= 0.5),
        count(&|r| !r.kept && r.ratio() < 1.0),
        count(&|r| !r.kept && r.ratio() > 1.0),
        count(&|r| r.kept),
    );
    println!(
        "{label}: geometric means along the line {:.3} m before, {:.3} m after; across {:.3} m, {:.3} m",
        gmean(&|r| r.before.along),
        gmean(&|r| r.after.along),
        gmean(&|r| r.before.across),
        gmean(&|r| r.after.across),
    );
}

fn main() -> std::process::ExitCode {
    match run(Args::parse()) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::ExitCode::from(2)
        }
    }
}

fn run(a: Args) -> Result<()> {
    let (first, last) = (a.seeds[0], a.seeds[1]);
    if first > last {
        bail!("--seeds {first} {last}: the first seed must not be after the last");
    }
    if !(a.density >= 0.0 && (0.0..=1.0).contains(&a.foliage)) {
        bail!("--density must be >= 0 and --foliage within 0..1");
    }
    if !(a.imu_noise_deg >= 0.0 && a.gps_walk_m >= 0.0) {
        bail!("--imu-noise-deg and --gps-walk-m must be >= 0");
    }
    if !(a.shift_prior >= 0.0 && a.shift_prior.is_finite()) {
        bail!("--shift-prior must be a finite weight >= 0");
    }
    if a.canopy_c.is_some_and(|c| !(-40.0..=60.0).contains(&c)) {
        bail!("--canopy-c must be within -40..60 °C");
    }
    let errors = agent::sim::finding::FrameErrors { gps_walk_m: a.gps_walk_m, imu_noise_deg: a.imu_noise_deg };
    println!(
        "seed  before m  after m  along  across  ratio  kept  per-frame  agreement  halves' gaps m/s  seconds  occluders"
    );
    let mut rows = Vec::new();
    for seed in first..=last {
        let c = agent::sim::finding::Conditions { errors, canopy_c: a.canopy_c, aperture_m: a.aperture_m };
        let f = agent::sim::finding::finding_in(seed, a.roi, a.density, a.foliage, &c)?;
        let pr = Problem::from_bundle(&f.bundle).map_err(anyhow::Error::msg)?;
        let e = enhance_with(&f.bundle, &Options { occluders: !a.no_occluders, shift_prior_per_m2: a.shift_prior })
            .map_err(anyhow::Error::msg)?;
        let row = Row {
            seed,
            kept: e.kept_drone_poses,
            before: f.registration_split(|i| f.flight[i].known_pose)?,
            after: f.registration_split(|i| pr.pose(i, &e.corrections[i]))?,
        };
        println!(
            "{seed:>4}  {:>8.3}  {:>7.3}  {:>5.3}  {:>6.3}  {:>5.2}  {:>4}  {:>9}  {:>9.2}  {:>7.3} {:>7.3}  {:>7.2}  {}",
            row.before.total(),
            row.after.total(),
            row.after.along,
            row.after.across,
            row.ratio(),
            if row.kept { "yes" } else { "no" },
            if e.per_frame { "yes" } else { "no" },
            e.frame_agreement,
            e.halves_gap_mps,
            e.local_halves_gap_mps,
            e.seconds,
            e.occluders.map_or("none".to_string(), |o| format!(
                "{:?} {:.0} % ({:.2})",
                o.class,
                o.share * 100.0,
                o.score
            ))
        );
        rows.push(row);
    }
    summary("all", &rows.iter().collect::<Vec<_>>());
    summary(&format!("seeds {} on", a.held_out), &rows.iter().filter(|r| r.seed >= a.held_out).collect::<Vec<_>>());
    Ok(())
}
