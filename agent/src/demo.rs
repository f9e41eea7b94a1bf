//! `aos-agent demo`: a whole simulated search with the real agent code. A forest over a grid of
//! cells with persons hidden where the operator's priors say they are likely, a simulated
//! multicopter speaking MAVLink over UDP on 127.0.0.1, a simulated thermal camera rendering
//! from the vehicle's true poses; the agent plans, flies, integrates, detects, re-samples and
//! reports. Writes a map of the flight, every integral with its detections, the sealed packets
//! for the ground, and a summary of persons found / missed / false alerts.

use crate::autopilot::{Autopilot, AutopilotConfig, Flavour};
use crate::camera::SimCamera;
use crate::detect::Detector;
use crate::fly::{FlightLog, FlightSetup};
use crate::integrate::FocalSurface;
use crate::mission::{Search, SearchConfig, StopReason};
use crate::plan::Mode;
use crate::sim::scene::{ObjectKind, PersonPose, PlacedPerson, SceneConfig, TerrainConfig, World};
use crate::sim::vehicle::{SimVehicle, VehicleConfig};
use crate::study::{PriorKind, random_priors, sample_from_priors};
use crate::transport::{Carrier, Link};
use anyhow::{Context, Result};
use proto::geo::{MissionFrame, Wgs84};
use proto::grid::{CellPriors, GridSpec};
use proto::link::LinkConfig;
use proto::wire::{Message, MissionKey, Sealer, Verdict};
use proto::{Direction, DroneId};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use serde::Serialize;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// The demo's knobs.
#[derive(Debug, Clone)]
pub struct DemoConfig {
    pub seed: u64,
    pub rows: u16,
    pub cols: u16,
    pub cell_size: f64,
    pub persons: usize,
    pub priors: PriorKind,
    pub search: SearchConfig,
    pub flavour: Flavour,
    /// Simulated seconds per wall second.
    pub speed: f64,
    pub time_limit_s: Option<f64>,
    /// Warm distractors (rocks, stumps, sunlit patches, animals) relative to the example scene's
    /// density (1 = as many per hectare).
    pub distractors: f64,
    pub origin: Wgs84,
    pub out: PathBuf,
    /// Deliver every message to a ground server's UDP port with the link's reliable delivery
    /// (outbox file `out/outbox.log`), under this mission key.
    pub ground: Option<(std::net::SocketAddr, MissionKey)>,
    /// The drone's link budget towards the ground (default: a fast loopback).
    pub link: Option<LinkConfig>,
    /// With `ground`, the link goes through this Iridium modem (its gateway wired to the
    /// ground's RockBLOCK webhook and MT API) instead of UDP; taken when the flight starts.
    /// Its mailbox checks and retries keep the 9603's pace in simulated time.
    pub sbd: Option<Arc<std::sync::Mutex<Option<crate::sbd::SimModem>>>>,
    /// After the flight, how long to wait for the ground to acknowledge the rest, seconds; or,
    /// where `drain_until` is set, until that wall time instead (what is left stays in the
    /// outbox).
    pub drain_s: f64,
    pub drain_until: Option<std::time::Instant>,
    /// Record the mission for the rerun viewer into this `.rrd` file (feature `rerun`).
    pub record: Option<PathBuf>,
    /// Side of the evidence crops, pixels ([`crate::fly::EVIDENCE_PX`]).
    pub evidence_px: u8,
}

impl Default for DemoConfig {
    fn default() -> Self {
        DemoConfig {
            seed: 7,
            rows: 3,
            cols: 3,
            cell_size: 30.0,
            persons: 2,
            priors: PriorKind::Smooth,
            // Search every cell (the demo shows all it finds), adaptive as the paper.
            search: SearchConfig { mode: Mode::Adaptive, stop_after_confirmed: 0, ..SearchConfig::default() },
            flavour: Flavour::ArduPilot,
            speed: 20.0,
            time_limit_s: None,
            distractors: 1.0,
            // A conifer forest near the paper's test sites (Upper Austria).
            origin: Wgs84::new(48.3328, 14.3302, 300.0),
            out: PathBuf::from("target/demo"),
            ground: None,
            link: None,
            sbd: None,
            drain_s: 60.0,
            drain_until: None,
            record: None,
            evidence_px: crate::fly::EVIDENCE_PX,
        }
    }
}

/// A hidden person and whether the search found it.
#[derive(Debug, Clone, Serialize)]
pub struct PersonOutcome {
    pub position: [f64; 2],
    pub pose: PersonPose,
    pub found: bool,
    /// The confirmed candidate's distance from the truth, metres.
    pub error_m: Option<f64>,
}

/// The demo's summary, as `summary.json` holds it.
#[derive(Debug, Clone, Serialize)]
pub struct Summary {
    pub persons: Vec<PersonOutcome>,
    pub found: usize,
    pub missed: usize,
    pub false_alerts: usize,
    pub candidates: usize,
    pub rejected: usize,
    pub stop: Option<StopReason>,
    pub time_s: f64,
    pub distance_m: f64,
    pub apertures: usize,
    pub frames: usize,
    pub messages: usize,
    pub packet_bytes: usize,
    pub battery_pct: Option<u8>,
    pub wall_s: f64,
    /// With a ground server: messages it acknowledged, and what was left unacknowledged.
    pub acknowledged: Option<u64>,
    pub outbox_left: Option<usize>,
    /// With a ground server: each alert's sequence number and when it was queued (Unix s), for
    /// the alert latency to the ground's database.
    pub alert_queued: Vec<(u32, f64)>,
    /// Bytes the drone transmitted over the link (retransmissions included).
    pub link_bytes_sent: Option<u64>,
}

fn unix_now() -> f64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0.0, |d| d.as_secs_f64())
}

/// Everything `run` builds before flying, for callers that fly it themselves (the ground demo).
#[derive(Debug)]
pub struct Setup {
    pub scene: SceneConfig,
    pub world: Arc<World>,
    pub priors: CellPriors,
    pub grid: GridSpec,
    /// Home, where the drone stands on the ground at the start, mission ENU.
    pub start: [f64; 3],
}

/// The scene and priors of a demo: persons drawn from the priors, the terrain covering the grid
/// with a margin for the camera's footprint.
pub fn setup(cfg: &DemoConfig) -> Result<Setup> {
    let (w, h) = (f64::from(cfg.cols) * cfg.cell_size, f64::from(cfg.rows) * cfg.cell_size);
    let grid = GridSpec::new(-w / 2.0, -h / 2.0, cfg.cell_size, cfg.rows, cfg.cols)
        .map_err(|e| anyhow::anyhow!("grid: {e}"))?;
    let mut rng = StdRng::seed_from_u64(cfg.seed);
    let priors = random_priors(cfg.priors, grid, &mut rng);
    let mut scene = SceneConfig::from_toml(&format!("seed = {}", cfg.seed)).map_err(anyhow::Error::msg)?;
    let margin = 25.0;
    let size = w.max(h) + 2.0 * margin;
    scene.terrain = TerrainConfig::Fractal { size_m: size, resolution_m: 0.5, relief_m: 6.0, max_slope_deg: 30.0 };
    scene.persons.random = 0;
    let poses = [PersonPose::Lying, PersonPose::Lying, PersonPose::Sitting, PersonPose::Curled, PersonPose::Standing];
    scene.persons.placed = (0..cfg.persons)
        .map(|_| PlacedPerson {
            at: sample_from_priors(&priors, 2.0, &mut rng),
            pose: poses[rng.random_range(0..poses.len())],
            heading_deg: rng.random_range(0.0..360.0),
        })
        .collect();
    // The example scene's distractor counts are per 90 m x 90 m.
    let k = size * size / (90.0 * 90.0) * cfg.distractors.max(0.0);
    let d = &mut scene.distractors;
    let scale = |n: usize| (n as f64 * k).round() as usize;
    (d.warm_rocks, d.sunlit_patches, d.stumps, d.animals) =
        (scale(d.warm_rocks), scale(d.sunlit_patches), scale(d.stumps), scale(d.animals));
    let world = World::generate(&scene).context("demo scene")?;
    let (e, n) = (grid.origin_e - 5.0, grid.origin_n - 5.0);
    let ground = world.dem.height(e, n).unwrap_or(0.0);
    // On the ground at home: the flight takes off, searches, flies home and lands.
    let start = [e, n, ground];
    Ok(Setup { scene, world: Arc::new(world), priors, grid, start })
}

/// Runs the demo; `emit` sees every message for the ground (after it is logged and sealed).
pub fn run(
    cfg: &DemoConfig,
    detector: &mut dyn Detector,
    progress: &mut dyn FnMut(&Search, &FlightLog),
) -> Result<Summary> {
    let wall = std::time::Instant::now();
    std::fs::create_dir_all(&cfg.out).with_context(|| format!("cannot create {}", cfg.out.display()))?;
    let s = setup(cfg)?;
    let mission = MissionFrame::new(cfg.origin);
    let mut vcfg = VehicleConfig::new(cfg.origin, s.start);
    vcfg.flavour = cfg.flavour;
    vcfg.speed = cfg.speed;
    vcfg.seed = cfg.seed;
    vcfg.errors = s.scene.pose_errors.clone();
    vcfg.on_ground = true;
    // As a pilot leaves it on the ground: not in guided mode, which the take-off asks for.
    vcfg.start_guided = false;
    let vehicle = SimVehicle::spawn(vcfg, "127.0.0.1:0")?;
    let ap = Autopilot::connect(AutopilotConfig::new(&format!("udpout:{}", vehicle.addr)))?;
    let mut camera = SimCamera::new(s.world.clone(), Arc::new(s.scene.clone()), vehicle.captures.clone());
    let mut setup = FlightSetup::new(mission, FocalSurface::Dem(Arc::new(s.world.dem.clone())));
    setup.time_limit_s = cfg.time_limit_s;
    setup.take_off = true;
    setup.evidence_px = cfg.evidence_px;
    if cfg.sbd.is_some() {
        // As `aos-agent fly` over SBD: a credit per status.
        setup.status_every_s = Some(crate::config::SBD_STATUS_EVERY_S);
    }
    setup.out = Some(cfg.out.join("windows"));
    setup.recorder = cfg.record.as_deref().map(crate::record::Recorder::to_file).transpose()?;
    let mut search = Search::new(&s.priors, cfg.search.clone());

    // The ground gets sealed packets: logged as hex lines with the key, and with a ground
    // server delivered over UDP or SBD by the link (outbox, priorities, retransmission, acks).
    let key = cfg.ground.as_ref().map_or_else(|| MissionKey::from_bytes(rand::random()), |g| g.1.clone());
    std::fs::write(cfg.out.join("mission.key"), key.to_hex())?;
    let link = match &cfg.ground {
        Some((addr, _)) => {
            let path = cfg.out.join("outbox.log");
            let _ = std::fs::remove_file(&path);
            // Loopback: a fast link; the delivery logic is the same as over SBD.
            let lc = cfg.link.clone().unwrap_or(LinkConfig {
                rate_bytes_per_s: 200_000.0,
                burst_bytes: 200_000.0,
                rto_s: 3.0,
                ..LinkConfig::lte()
            });
            let modem = cfg.sbd.as_ref().and_then(|m| m.lock().ok()?.take());
            let carrier = match modem {
                Some(modem) => {
                    let d = crate::sbd::SbdConfig::default();
                    let sbd = crate::sbd::SbdConfig {
                        mailbox_check_s: d.mailbox_check_s / cfg.speed,
                        retry_s: d.retry_s / cfg.speed,
                        retry_max_s: d.retry_max_s / cfg.speed,
                        ring_alerts: true,
                    };
                    Carrier::Sbd(crate::sbd::SbdTransport::with_port(modem, &key, sbd)?)
                }
                None => Carrier::Udp(crate::transport::UdpTransport::connect(*addr, &key)?),
            };
            Some(Link::open(&path, &key, DroneId(1), lc, carrier)?)
        }
        None => None,
    };
    // Pumped by a thread of its own, as in `aos-agent fly`: packets move while the flight loop
    // integrates and detects.
    let link = link.map(crate::transport::Pumped::start).transpose()?;
    let mut sealer = Sealer::new(&key, DroneId(1), Direction::Downlink, 1);
    let mut packets = std::io::BufWriter::new(std::fs::File::create(cfg.out.join("packets.hex"))?);
    let mut bytes = 0;
    let mut alert_seqs: Vec<(u32, f64)> = Vec::new();
    let mut emit = |m: Message| -> Result<()> {
        let sealed = match &link {
            Some(p) => p.with(|link| -> Result<Vec<u8>> {
                let seq = link.push(&m)?;
                if matches!(m, Message::Alert(_)) {
                    alert_seqs.push((seq, unix_now()));
                }
                Ok(link.sender.stored(seq).map(<[u8]>::to_vec).unwrap_or_default())
            })?,
            None => sealer.seal(&m)?.bytes,
        };
        bytes += sealed.len();
        writeln!(packets, "{}", hex::encode(&sealed))?;
        Ok(())
    };
    setup.orders_waiting = link.as_ref().map(crate::transport::Pumped::waiter);
    let every = setup.status_every_s;
    let mut hook = |sr: &mut Search, l: &FlightLog| {
        if let Some(p) = &link {
            // A pause holds until the battery the way home needs from where it holds.
            p.serve(sr, &ap, l.reserve_pct, every);
        }
        progress(sr, l);
    };
    let log = crate::fly::run(&ap, &mut camera, detector, &mut search, &setup, &mut emit, &mut hook)?;
    packets.flush()?;
    let mut link = link.map(crate::transport::Pumped::stop);
    // Let the link finish: everything acknowledged, or `drain_s`, or `drain_until`.
    let drain_s =
        cfg.drain_until.map_or(cfg.drain_s, |d| d.saturating_duration_since(std::time::Instant::now()).as_secs_f64());
    let (acknowledged, outbox_left, link_bytes_sent) = match link.as_mut() {
        Some(link) => {
            let left = link.drain(drain_s)?;
            (Some(link.sender.stats.acknowledged), Some(left), Some(link.sender.stats.bytes_sent))
        }
        None => (None, None, None),
    };

    let persons: Vec<(&crate::sim::scene::Object, PersonPose)> = s
        .world
        .objects
        .iter()
        .filter(|o| o.kind == ObjectKind::Person)
        .map(|o| (o, o.pose.unwrap_or(PersonPose::Lying)))
        .collect();
    let confirmed: Vec<&crate::mission::Candidate> =
        search.candidates.iter().filter(|c| c.state == Verdict::Confirmed).collect();
    const FOUND_M: f64 = 5.0;
    let dist = |c: &crate::mission::Candidate, p: &[f64; 3]| (c.position[0] - p[0]).hypot(c.position[1] - p[1]);
    let outcomes: Vec<PersonOutcome> = persons
        .iter()
        .map(|(o, pose)| {
            let best = confirmed.iter().map(|c| dist(c, &o.position)).fold(f64::INFINITY, f64::min);
            PersonOutcome {
                position: [o.position[0], o.position[1]],
                pose: *pose,
                found: best <= FOUND_M,
                error_m: best.is_finite().then_some(best),
            }
        })
        .collect();
    let false_alerts = confirmed.iter().filter(|c| persons.iter().all(|(o, _)| dist(c, &o.position) > FOUND_M)).count();
    let found = outcomes.iter().filter(|p| p.found).count();
    let summary = Summary {
        found,
        missed: outcomes.len() - found,
        persons: outcomes,
        false_alerts,
        candidates: search.candidates.len(),
        rejected: search.candidates.iter().filter(|c| c.state == Verdict::Rejected).count(),
        stop: log.stop,
        time_s: log.time_s,
        distance_m: log.distance_m,
        apertures: log.windows.len(),
        frames: log.frames,
        messages: log.messages,
        packet_bytes: bytes,
        battery_pct: log.battery_pct,
        wall_s: wall.elapsed().as_secs_f64(),
        acknowledged,
        outbox_left,
        alert_queued: alert_seqs,
        link_bytes_sent,
    };
    draw_map(&cfg.out.join("map.png"), &s, &search, &log)?;
    std::fs::write(cfg.out.join("summary.json"), serde_json::to_string_pretty(&summary)?)?;
    std::fs::write(cfg.out.join("flight.json"), serde_json::to_string_pretty(&log)?)?;
    std::fs::write(cfg.out.join("candidates.json"), serde_json::to_string_pretty(&search.candidates)?)?;
    std::fs::write(cfg.out.join("truth.json"), serde_json::to_string_pretty(&s.world.objects)?)?;
    Ok(summary)
}

/// The flight over the grid: cells shaded by prior (white to red), scanned cells with a grey
/// frame, the GPS path in blue, persons as black rings, candidates as squares (green confirmed,
/// red rejected, amber undecided). Drawn by hand on an `image` buffer: a handful of primitives
/// do not justify a plotting dependency.
pub fn draw_map(path: &Path, s: &Setup, search: &Search, log: &FlightLog) -> Result<()> {
    const PX: f64 = 4.0;
    let g = s.grid;
    let (w, h) = g.extent();
    let pad = 12.0;
    let (iw, ih) = (((w + 2.0 * pad) * PX) as u32, ((h + 2.0 * pad) * PX) as u32);
    let mut img = image::RgbImage::from_pixel(iw, ih, image::Rgb([235, 235, 235]));
    let to_px = |e: f64, n: f64| ((e - g.origin_e + pad) * PX, (g.origin_n + h + pad - n) * PX);
    let max_p = s.priors.values.iter().copied().fold(0.0f32, f32::max).max(1e-9);
    for id in g.cells() {
        let (r, c) = g.row_col(id).expect("cell of the grid");
        let p = s.priors.values[usize::from(id.0)] / max_p;
        let colour = image::Rgb([255, (255.0 * (1.0 - 0.8 * p)) as u8, (255.0 * (1.0 - p)) as u8]);
        let (x0, y1) = to_px(g.origin_e + f64::from(c) * g.cell_size, g.origin_n + f64::from(r) * g.cell_size);
        let (x1, y0) = to_px(g.origin_e + f64::from(c + 1) * g.cell_size, g.origin_n + f64::from(r + 1) * g.cell_size);
        for y in y0 as u32..y1 as u32 {
            for x in x0 as u32..x1 as u32 {
                img.put_pixel(x.min(iw - 1), y.min(ih - 1), colour);
            }
        }
        let scanned = search.planner.scanned[usize::from(id.0)] > 0;
        let frame = if scanned { image::Rgb([90, 90, 90]) } else { image::Rgb([200, 200, 200]) };
        let t = if scanned { 3 } else { 1 };
        for k in 0..t {
            let k = f64::from(k);
            line(&mut img, (x0 + k, y0 + k), (x1 - k, y0 + k), frame);
            line(&mut img, (x0 + k, y1 - k), (x1 - k, y1 - k), frame);
            line(&mut img, (x0 + k, y0 + k), (x0 + k, y1 - k), frame);
            line(&mut img, (x1 - k, y0 + k), (x1 - k, y1 - k), frame);
        }
    }
    for pair in log.path.windows(2) {
        line(&mut img, to_px(pair[0][0], pair[0][1]), to_px(pair[1][0], pair[1][1]), image::Rgb([20, 80, 220]));
    }
    for o in s.world.objects.iter().filter(|o| o.kind == ObjectKind::Person) {
        let (x, y) = to_px(o.position[0], o.position[1]);
        for r in [9.0, 10.0, 11.0] {
            ring(&mut img, (x, y), r, image::Rgb([0, 0, 0]));
        }
    }
    for c in &search.candidates {
        let colour = match c.state {
            Verdict::Confirmed => image::Rgb([20, 170, 40]),
            Verdict::Rejected => image::Rgb([210, 30, 30]),
            Verdict::Candidate => image::Rgb([240, 160, 0]),
        };
        let (x, y) = to_px(c.position[0], c.position[1]);
        for dy in -4..=4 {
            for dx in -4..=4 {
                let (px, py) = (x as i64 + dx, y as i64 + dy);
                if (0..i64::from(iw)).contains(&px) && (0..i64::from(ih)).contains(&py) {
                    img.put_pixel(px as u32, py as u32, colour);
                }
            }
        }
    }
    img.save(path).with_context(|| format!("cannot write {}", path.display()))
}

fn plot(img: &mut image::RgbImage, x: f64, y: f64, c: image::Rgb<u8>) {
    if x >= 0.0 && y >= 0.0 && (x as u32) < img.width() && (y as u32) < img.height() {
        img.put_pixel(x as u32, y as u32, c);
    }
}

fn line(img: &mut image::RgbImage, a: (f64, f64), b: (f64, f64), c: image::Rgb<u8>) {
    let n = (b.0 - a.0).abs().max((b.1 - a.1).abs()).ceil().max(1.0) as usize;
    for i in 0..=n {
        let t = i as f64 / n as f64;
        plot(img, a.0 + (b.0 - a.0) * t, a.1 + (b.1 - a.1) * t, c);
    }
}

fn ring(img: &mut image::RgbImage, centre: (f64, f64), r: f64, c: image::Rgb<u8>) {
    let n = (r * 8.0) as usize;
    for i in 0..n {
        let a = i as f64 / n as f64 * std::f64::consts::TAU;
        plot(img, centre.0 + r * a.cos(), centre.1 + r * a.sin(), c);
    }
}
