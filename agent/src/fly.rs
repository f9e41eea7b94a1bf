//! The flight loop: the [`Search`] decides, the [`Autopilot`] flies, the [`Camera`] gives frames,
//! the integrator and the [`Detector`] look, and everything the ground should know leaves as
//! `proto` messages. One aperture at a time, as the paper's drone does:
//!
//! 1. transit at 3 m/s to the aperture's start, at the focal surface's height + AGL;
//! 2. scan at 1 m/s to its end, triggering one frame per metre (CAMERA_IMAGE_CAPTURED gives each
//!    frame's pose: the autopilot's GPS/IMU/compass estimate, errors included);
//! 3. integrate the frames over the DEM (virtual camera at the middle frame), detect, geolocate;
//! 4. tell the search, send alerts (with a thumbnail for a new candidate and the evidence bundle
//!    for a confirmed one) and a status.
//!
//! The operator's orders are obeyed in the hook, after every aperture, and with
//! [`FlightSetup::orders_waiting`] at once: in transit any, in a scan a pause or a return home.
//!
//! Failsafes come from [`Autopilot::health`]: a lost heartbeat ends the flight (nothing more is
//! commanded); leaving guided mode makes the agent release its setpoint and wait for guided mode
//! to come back (`yield_timeout`), else it ends; frames taken without a 3D fix are not used.

use crate::autopilot::{Autopilot, Capture, Health};
use crate::camera::Camera;
use crate::detect::{Detection, Detector, geolocate};
use crate::integrate::{FocalSurface, Integral, VirtualView, integrate, reaim_and_integrate};
use crate::mission::{GeoDetection, Search, StopReason};
use crate::plan::Axis;
use crate::pose::{CameraPose, Pinhole};
use crate::preprocess::Frame;
use crate::uplink::Waiting;
use anyhow::{Context, Result};
use mavlink::dialects::ardupilotmega::MavCmd;
use nalgebra::{Point3, Vector3};
use proto::geo::{Enu, MissionFrame};
use proto::wire::{
    Alert, AlertThumb, CoverageChunk, EvidenceBundle, EvidenceFrame, FlightMode, Message, Status, Verdict, quant,
};
use serde::Serialize;
use std::ops::ControlFlow;
use std::path::PathBuf;
use std::time::{Duration, Instant};

/// How the flight is flown.
#[derive(Debug, Clone)]
pub struct FlightSetup {
    pub mission: MissionFrame,
    /// The focal surface (the DEM of the search area).
    pub surface: FocalSurface,
    pub altitude_agl_m: f64,
    /// One frame per this many metres of scan (the paper: 1 m, 30 frames per 30 m cell).
    pub frame_spacing_m: f64,
    /// Fewer usable frames than this and the aperture yields no detections.
    pub min_frames: usize,
    /// Arrival radius at waypoints, metres.
    pub arrive_m: f64,
    /// How long (wall) to wait for guided mode after the pilot took over.
    pub yield_timeout: Duration,
    /// End the search after this much mission time, seconds (then fly home, with
    /// `return_home`).
    pub time_limit_s: Option<f64>,
    /// Where to write each window's integral (PNG with boxes) and `windows.json`.
    pub out: Option<PathBuf>,
    /// Battery percentage kept for after the flight home: the search ends, and the vehicle
    /// flies home, at this much plus what the way home from where it is costs at the drain
    /// measured in flight ([`home_cost_pct`]).
    pub battery_reserve_pct: u8,
    /// The farthest the search area may reach from where the drone starts, metres: a flight
    /// to an area beyond it is refused before it begins (an origin mistyped in the mission
    /// file would send the drone kilometres off).
    pub max_range_m: f64,
    /// Fly back to where the flight started when the search ends (not after a failsafe).
    pub return_home: bool,
    /// And land there (the autopilot's own landing, MAV_CMD_NAV_LAND), as an RTL would; else
    /// the vehicle is handed back hovering over home.
    pub land_at_home: bool,
    /// A vehicle on the ground at the start is armed and climbs to `altitude_agl_m` above
    /// where it stands ([`Autopilot::take_off`]), which is then home. Off, a flight needs the
    /// vehicle in the air and refuses to start on the ground: arming is the pilot's decision
    /// unless the mission file makes it the agent's.
    pub take_off: bool,
    /// Where the mission is recorded for the rerun viewer.
    pub recorder: Option<crate::record::Recorder>,
    /// The thermal signature check ([`crate::signature`]) of each window's detections, where
    /// the camera knows its counts per kelvin; `None` leaves the detector's confidences.
    pub signature: Option<crate::signature::SignatureModel>,
    /// The check with its absolute term, used instead of `signature` in a window where the
    /// camera gave every frame's level ([`Camera::level_c`]); `None` keeps `signature`.
    pub signature_absolute: Option<crate::signature::SignatureModel>,
    /// Side of the evidence crops sent for each confirmed finding, pixels (see
    /// [`EVIDENCE_PX`]).
    pub evidence_px: u8,
    /// In flight between events (a transit, a scan, the flight home), the last status again at
    /// the drone's position once this much mission time has passed since one, seconds; `None`
    /// sends statuses only at events. See [`STATUS_EVERY_S`].
    pub status_every_s: Option<f64>,
    /// What orders of the operator's wait on the link. In transit, any: the drone stops where
    /// it is and obeys them at once (the flight's hook), then plans again from there. In a
    /// scan, a pause or a return home ([`Waiting::Urgent`]): the scan is broken off, its frames
    /// dropped, and flown again whole later (a part of one would count its cell as searched).
    /// Other orders wait for the scan's end. `None`: orders are obeyed between apertures only.
    pub orders_waiting: Option<OrdersWaiting>,
}

/// Asks the link what orders wait (`transport::Pumped::waiter`); called with every fix, so it
/// must not block.
#[derive(Clone)]
pub struct OrdersWaiting(pub std::sync::Arc<dyn Fn() -> Waiting + Send + Sync>);

impl std::fmt::Debug for OrdersWaiting {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("OrdersWaiting")
    }
}

/// How often the drone's status goes out in flight between events by default, seconds of
/// mission time. Without it the map showed the drone where its flight home began, the last
/// contact growing old, for as long as the flight home took (minutes from a search area a
/// kilometre off). The outbox keeps only the newest unsent status, so a slow link sends what
/// it can carry, the newest; over Iridium SBD each is a session's credit, hence the mission
/// file's longer default there (`agent::config`).
pub const STATUS_EVERY_S: f64 = 10.0;

/// The evidence crops' side by default: 96 px. The ground looks for the canopy's pixels only
/// in crops of 64 px or more (`ground::enhance::occluders`), and the larger crop carries more
/// ground around the person to register by: under 600 trees/ha the residual error is halved
/// on 22 of 48 simulated findings at 96 px against 14 at 64 (18 against 12 with a re-sample's
/// 20 frames), the same on open ground (`ground::enhance`'s figures). A bundle of 30 frames is
/// 98-116 kB compressed, 330-393 fragments (64 px: 44-53 kB, 151-179; `scripts/bench.sh
/// link`): half a minute at a 4 kB/s radio link, nothing over LTE. Over Iridium SBD (a
/// 340-byte message per 40 s) even 64 px takes two hours; there 32 px, 43-53 fragments, is the
/// choice (with no occluder step on the ground).
pub const EVIDENCE_PX: u8 = 96;

/// The sides of evidence crops a flight accepts: at 96 px 30 frames take half of a bundle's
/// [`proto::wire::evidence::BUNDLE_MAX_BYTES`] (longer apertures are thinned, see [`evidence`]);
/// below 16 px there is too little around the person to register by.
pub const EVIDENCE_PX_RANGE: std::ops::RangeInclusive<u8> = 16..=96;

/// Why `px` is not a side evidence crops may have ([`EVIDENCE_PX_RANGE`]), if it is not.
pub fn evidence_px_problem(px: u8) -> Option<String> {
    let r = EVIDENCE_PX_RANGE;
    (!r.contains(&px)).then(|| format!("{px} must be {}..{}", r.start(), r.end()))
}

impl FlightSetup {
    pub fn new(mission: MissionFrame, surface: FocalSurface) -> FlightSetup {
        FlightSetup {
            mission,
            surface,
            altitude_agl_m: 35.0,
            frame_spacing_m: 1.0,
            min_frames: 10,
            arrive_m: 1.0,
            yield_timeout: Duration::from_secs(30),
            time_limit_s: None,
            out: None,
            battery_reserve_pct: 20,
            max_range_m: MAX_RANGE_M,
            return_home: true,
            land_at_home: true,
            take_off: false,
            recorder: None,
            signature: Some(crate::signature::SignatureModel::shipped()),
            signature_absolute: Some(crate::signature::SignatureModel::shipped_absolute()),
            evidence_px: EVIDENCE_PX,
            status_every_s: Some(STATUS_EVERY_S),
            orders_waiting: None,
        }
    }
}

/// One detection of a window, as `windows.json` lists it.
#[derive(Debug, Clone, Serialize)]
pub struct WindowDetection {
    #[serde(flatten)]
    pub image_box: Detection,
    pub world: Option<[f64; 3]>,
}

/// One integrated aperture.
#[derive(Debug, Clone, Serialize)]
pub struct WindowLog {
    pub index: usize,
    pub resample: bool,
    pub cell: Option<u16>,
    pub axis: Axis,
    pub start: [f64; 2],
    pub end: [f64; 2],
    pub time_s: f64,
    pub frames: usize,
    pub valid_fraction: f64,
    pub detections: Vec<WindowDetection>,
    pub image: Option<String>,
}

/// [`FlightSetup::max_range_m`] by default: about as far as a multicopter of half an hour's
/// endurance can search and come back from at the transit's 3 m/s.
pub const MAX_RANGE_M: f64 = 3000.0;

/// What a flight did.
#[derive(Debug, Clone, Default, Serialize)]
pub struct FlightLog {
    /// The reported (GPS) path, mission ENU, one point per half metre.
    pub path: Vec<[f64; 3]>,
    pub windows: Vec<WindowLog>,
    pub stop: Option<StopReason>,
    /// Mission time from the autopilot's clock, seconds.
    pub time_s: f64,
    pub distance_m: f64,
    pub frames: usize,
    pub frames_rejected: usize,
    pub messages: usize,
    pub battery_pct: Option<u8>,
    /// The battery at which the search ends as of now: the reserve plus the way home
    /// ([`home_cost_pct`]), never below the reserve; what a pause in the hook holds until
    /// (set before every call of the hook).
    pub reserve_pct: u8,
}

/// The battery the way home costs, percent: the flight home at the transit's speed with a
/// quarter more for wind and braking, and the landing from `height_m` at 1 m/s (ArduCopter
/// comes down at 1.5 m/s to 10 m and 0.5 m/s below, 37 s from 35 m; PX4 faster), at `drain`
/// percent per second of mission time. The reserve is kept on top of it.
pub fn home_cost_pct(distance_m: f64, height_m: f64, transit_mps: f64, drain: f64) -> f64 {
    (distance_m * 1.25 / transit_mps.max(0.1) + height_m.max(0.0) / 1.0) * drain.max(0.0)
}

/// The battery's drain, measured from the flight's first reading: percent per second of
/// mission time, once a minute and two percent have passed (the autopilot reports whole
/// percents).
#[derive(Debug, Clone, Copy, Default)]
struct Drain {
    first: Option<(f64, u8)>,
}

impl Drain {
    fn rate(&mut self, now_s: f64, pct: u8) -> Option<f64> {
        let (t0, p0) = *self.first.get_or_insert((now_s, pct));
        let (dt, used) = (now_s - t0, f64::from(p0) - f64::from(pct));
        (dt >= 60.0 && used >= 2.0).then(|| used / dt)
    }
}

enum Interrupt {
    Lost,
    PilotTookOver,
    TimeLimit,
    /// The battery reached the reserve while flying a task.
    LowBattery,
    /// The operator's orders came ([`FlightSetup::orders_waiting`]).
    Orders,
    Stalled(String),
}

struct Driver<'a> {
    ap: &'a Autopilot,
    setup: &'a FlightSetup,
    t0_ms: u32,
    log: FlightLog,
    last: Option<[f64; 3]>,
    /// Whether `fly_to` ends at the battery reserve and at the time limit (off for the flight
    /// home, which the reserve is for and which the limit must not leave hovering where it
    /// struck).
    searching: bool,
    /// The last status sent: its mission time, mode and the cell it named, if it named one
    /// (what [`beacon`] sends again).
    last_status: Option<(f64, FlightMode, Option<u16>)>,
    transit_mps: f64,
    /// Where the flight home goes (where the search began, after any take-off).
    home: Option<[f64; 3]>,
    drain: Drain,
}

impl Driver<'_> {
    fn position(&self) -> Option<([f64; 3], u32)> {
        let st = self.ap.state();
        let p = st.position?;
        let e = self.setup.mission.to_enu(&p.wgs84);
        Some(([e.e, e.n, e.u], p.time_boot_ms))
    }

    /// Whether the battery is down to the reserve and what the way home from here costs.
    fn at_reserve(&mut self) -> bool {
        let (battery, reserve) = self.battery_and_reserve();
        battery.is_some_and(|b| b <= reserve)
    }

    /// The battery now, and the battery at which the search ends from where the drone is now
    /// (both from one look at the vehicle: this runs with every fix).
    fn battery_and_reserve(&mut self) -> (Option<u8>, u8) {
        let base = self.setup.battery_reserve_pct;
        let st = self.ap.state();
        let (Some(b), Some(home), Some(pos)) = (st.battery_pct, self.home, st.position) else {
            return (st.battery_pct, base);
        };
        let now_s = f64::from(pos.time_boot_ms.saturating_sub(self.t0_ms)) / 1e3;
        let Some(drain) = self.drain.rate(now_s, b) else { return (Some(b), base) };
        let p = self.setup.mission.to_enu(&pos.wgs84);
        let ground = self.setup.surface.height(home[0], home[1]).unwrap_or(0.0);
        let height = if self.setup.land_at_home { home[2] - ground } else { 0.0 };
        let cost = home_cost_pct((p.e - home[0]).hypot(p.n - home[1]), height, self.transit_mps, drain);
        (Some(b), (f64::from(base) + cost.ceil()).min(100.0) as u8)
    }

    /// The flight loop's turn for `hook` (the operator's orders, progress), with `window`
    /// (an aperture flown, at its time) added to the log, the stop so far, and the battery the
    /// search ends at from here, for a pause to hold until.
    fn hand_over(
        &mut self,
        window: Option<(WindowLog, f64)>,
        search: &mut Search,
        hook: &mut dyn FnMut(&mut Search, &FlightLog),
    ) {
        if let Some((w, time_s)) = window {
            self.log.windows.push(w);
            self.log.time_s = time_s;
        }
        self.log.stop = search.stop;
        self.log.reserve_pct = self.battery_and_reserve().1;
        hook(search, &self.log);
    }

    fn now_s(&self) -> f64 {
        self.ap.state().position.map_or(0.0, |p| f64::from(p.time_boot_ms.saturating_sub(self.t0_ms)) / 1e3)
    }

    fn track(&mut self, p: [f64; 3]) {
        match self.last {
            Some(l) if (p[0] - l[0]).hypot(p[1] - l[1]) < 0.5 => {}
            Some(l) => {
                self.log.distance_m += (p[0] - l[0]).hypot(p[1] - l[1]);
                self.log.path.push(p);
                self.last = Some(p);
            }
            None => {
                self.log.path.push(p);
                self.last = Some(p);
            }
        }
    }

    /// Holds where the drone is: its position now as the setpoint.
    fn hold(&mut self) {
        let Some((p, _)) = self.position() else { return };
        let wgs = self.setup.mission.to_wgs84(&Enu::new(p[0], p[1], p[2]));
        if let Err(e) = self.ap.goto(wgs, 1.0) {
            tracing::warn!("could not hold position: {e}");
        }
    }

    /// Flies to `target` (mission ENU) at `speed`, calling `each` with every new position (a
    /// break from it ends the leg, [`Interrupt::Orders`]).
    fn fly_to(
        &mut self,
        target: [f64; 3],
        speed: f64,
        arrive_m: f64,
        each: &mut dyn FnMut(&mut Driver, [f64; 3]) -> ControlFlow<()>,
    ) -> Result<(), Interrupt> {
        let wgs = self.setup.mission.to_wgs84(&Enu::new(target[0], target[1], target[2]));
        // PX4 answers every reposition of the stream; ArduPilot's setpoint has no answer.
        let mut mark = self.ap.acks_seen();
        let mut refused_at: Option<f64> = None;
        self.ap.goto(wgs, speed).map_err(|e| Interrupt::Stalled(e.to_string()))?;
        // How far the leg has left from `p`: across, plus up or down.
        let left_from = |p: [f64; 3]| (p[0] - target[0]).hypot(p[1] - target[1]) + (p[2] - target[2]).abs();
        let dist = left_from(self.position().map_or(target, |p| p.0));
        let budget_s = dist / speed.max(0.1) * 2.0 + 60.0;
        let t_start = self.now_s();
        let wall_start = Instant::now();
        let mut last_ms = 0;
        // The nearest the vehicle came, and when: a vehicle that stops short of the target and
        // stays there (ArduPilot beyond its fence ignores the target, which has no answer) is
        // stalled long before the leg's budget runs out.
        let mut nearest = (dist, t_start);
        loop {
            std::thread::sleep(Duration::from_millis(2));
            match self.ap.health() {
                Health::Ok | Health::NoFix => {}
                Health::HeartbeatLost(_) | Health::Waiting => {
                    self.ap.release();
                    return Err(Interrupt::Lost);
                }
                Health::NotGuided { custom_mode } => {
                    tracing::warn!("vehicle left guided mode (custom_mode {custom_mode}): yielding to the pilot");
                    self.ap.release();
                    let t = Instant::now();
                    loop {
                        std::thread::sleep(Duration::from_millis(20));
                        match self.ap.health() {
                            Health::Ok | Health::NoFix => break,
                            Health::HeartbeatLost(_) => return Err(Interrupt::Lost),
                            _ if t.elapsed() > self.setup.yield_timeout => return Err(Interrupt::PilotTookOver),
                            _ => {}
                        }
                    }
                    tracing::info!("guided mode is back: resuming");
                    // Refusals while the pilot had it were the pilot's mode's, and so was
                    // where it went.
                    (mark, refused_at) = (self.ap.acks_seen(), None);
                    nearest = (f64::INFINITY, self.now_s());
                    self.ap.goto(wgs, speed).map_err(|e| Interrupt::Stalled(e.to_string()))?;
                }
            }
            let Some((p, ms)) = self.position() else { continue };
            if ms == last_ms {
                continue;
            }
            last_ms = ms;
            self.track(p);
            if each(self, p).is_break() {
                return Err(Interrupt::Orders);
            }
            if (p[0] - target[0]).hypot(p[1] - target[1]) <= arrive_m && (p[2] - target[2]).abs() <= 1.5 {
                return Ok(());
            }
            // Checked with every fix, not only between tasks: a 30 s scan started just above
            // the reserve would otherwise spend the flight home.
            if self.searching && self.at_reserve() {
                return Err(Interrupt::LowBattery);
            }
            let now = self.now_s();
            let left = left_from(p);
            if left < nearest.0 - PROGRESS_M {
                nearest = (left, now);
            }
            if left > STUCK_BEYOND_M && now - nearest.1 > NO_PROGRESS_S {
                return Err(Interrupt::Stalled(format!(
                    "no progress toward {target:?} for {NO_PROGRESS_S:.0} s, {left:.0} m short of it (a geofence, \
                     a headwind beyond the vehicle, a target the autopilot ignores?)"
                )));
            }
            // A vehicle that refuses the setpoint holds where it is: better said now than after
            // the leg's time budget of hovering. A refusal or two while a mode changes is not it.
            match self.ap.refusals(mark, MavCmd::MAV_CMD_DO_REPOSITION) {
                Some((n, r)) => {
                    let since = *refused_at.get_or_insert(now);
                    if n >= REFUSALS_IN_A_ROW && now - since >= REFUSED_FOR_S {
                        return Err(Interrupt::Stalled(format!(
                            "the autopilot refuses to fly to {target:?}: MAV_CMD_DO_REPOSITION answered MAV_RESULT {r} \
                             {n} times in a row (a geofence, or a mode that takes no repositions?)"
                        )));
                    }
                }
                None => refused_at = None,
            }
            if self.searching && self.setup.time_limit_s.is_some_and(|l| now >= l) {
                return Err(Interrupt::TimeLimit);
            }
            if now - t_start > budget_s || wall_start.elapsed() > Duration::from_secs(1800) {
                return Err(Interrupt::Stalled(format!("did not reach {target:?} within {budget_s:.0} s")));
            }
        }
    }
}

/// The known pose of a capture in the mission frame.
pub fn capture_pose(mission: &MissionFrame, c: &Capture) -> CameraPose {
    let e = mission.to_enu(&c.wgs84);
    let (roll, pitch, yaw) = c.euler();
    CameraPose::nadir(Vector3::new(e.e, e.n, e.u), yaw, roll, pitch)
}

/// Flies the search until it stops; `emit` receives every message for the ground in order,
/// `hook` runs after every aperture (uplinked priors and commands act there).
pub fn run(
    ap: &Autopilot,
    camera: &mut dyn Camera,
    detector: &mut dyn Detector,
    search: &mut Search,
    setup: &FlightSetup,
    emit: &mut dyn FnMut(Message) -> Result<()>,
    hook: &mut dyn FnMut(&mut Search, &FlightLog),
) -> Result<FlightLog> {
    ap.wait_heard(Duration::from_secs(30))?;
    if let Some(dir) = &setup.out {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    }
    let t0_ms = ap.state().position.map_or(0, |p| p.time_boot_ms);
    let mut d = Driver {
        ap,
        setup,
        t0_ms,
        log: FlightLog::default(),
        last: None,
        searching: true,
        last_status: None,
        home: None,
        drain: Drain::default(),
        transit_mps: search.cfg.transit_speed_mps,
    };
    let Some((start, _)) = d.position() else { anyhow::bail!("no position from the autopilot") };
    let reach = farthest_m(&search.planner.grid, start);
    anyhow::ensure!(
        reach <= setup.max_range_m,
        "the search area reaches {:.1} km from the drone, beyond [flight] max_range_m = {:.0} m: check the \
         mission's and the grid's origins, or raise the limit",
        reach / 1e3,
        setup.max_range_m
    );
    // An armed vehicle may stand on the ground too (the pilot armed it): its landed state says
    // so, in a message of its own that comes a moment after the heartbeat.
    let wall = Instant::now();
    while ap.state().armed && ap.state().landed_state.is_none() && wall.elapsed() < Duration::from_secs(2) {
        std::thread::sleep(Duration::from_millis(20));
    }
    // Before, a vehicle on the ground was sent to its first aperture, which it did not fly,
    // and the flight ended "stalled" minutes later.
    if ap.landed() {
        anyhow::ensure!(setup.take_off, "the vehicle is {ON_THE_GROUND}");
        take_off(&mut d, search, emit)?;
    }
    ap.wait_connected(Duration::from_secs(30))?;
    if ap.health() == Health::NoFix {
        tracing::warn!("no 3D GPS fix: frames are not used until there is one");
    }
    let pin = camera.pinhole();
    d.home = d.position().map(|p| p.0);
    // One view, re-aimed for every window: no allocation per integral.
    let mut view: Option<VirtualView> = None;
    let mut orders = setup.orders_waiting.as_ref();
    // Apertures in a row without enough usable frames.
    let mut unusable = 0;
    loop {
        let Some((here, _)) = d.position() else { anyhow::bail!("no position from the autopilot") };
        if d.at_reserve() {
            tracing::warn!("battery at the reserve: ending the search");
            search.halt(StopReason::LowBattery);
        }
        d.track(here);
        search.distance_m = d.log.distance_m;
        // The operator may have changed it (set_param); the way home is flown at it.
        d.transit_mps = search.cfg.transit_speed_mps;
        let Some(task) = search.next_task([here[0], here[1]]) else { break };
        let ap_ = *task.aperture();
        // The plan, for the map: in transit, a status names the cell flown to.
        let cell = Some(ap_.cell.map_or(proto::CellId::NONE, |c| c.0));
        // What the drone does at the aperture, for its statuses there.
        let looking = if ap_.resample { FlightMode::Resampling } else { FlightMode::Scanning };
        report(&mut d, search, FlightMode::Transit, cell, emit)?;
        let centre = ap_.centre();
        let ground = setup.surface.height(centre[0], centre[1]).unwrap_or(0.0);
        let z = ground + setup.altitude_agl_m;
        let transit = orders.map(|o| (o, Waiting::Orders));
        let there = fly_leg(&mut d, [ap_.start[0], ap_.start[1], z], search, emit, transit)?;
        // At the aperture's start, for the map: the scan (or re-sample) begins. Without it the
        // transit status stood until the scan's report, and the next transit's status
        // supersedes that one in the outbox before it goes out.
        if there.is_ok() {
            report(&mut d, search, looking, cell, emit)?;
        }
        let mut failed = None;
        let outcome = there.and_then(|()| {
            let speed = search.cfg.scan_speed_mps;
            let urgent = orders.map(|o| (o, Waiting::Urgent));
            scan(&mut d, camera, &ap_, z, speed, &mut on_the_way(search, emit, &mut failed, urgent))
        });
        if let Some(e) = failed {
            return Err(e);
        }
        if let Err(Interrupt::Orders) = outcome {
            // Stop here, obey (a pause holds in the hook), and plan again from where the drone
            // is; a scan broken off is flown again whole.
            d.hold();
            // Where it stopped, for the map, and for a pause's status, which says it again.
            if let Some((_, mode, cell)) = d.last_status {
                report(&mut d, search, mode, cell, emit)?;
            }
            search.put_back(task);
            d.hand_over(None, search, hook);
            // A hook that leaves them waiting would break off every leg at its first fix.
            if orders.is_some_and(|o| (o.0)() != Waiting::Nothing) {
                tracing::warn!("the operator's orders still wait after the hook: obeyed between apertures from now on");
                orders = None;
            }
            continue;
        }
        let (captures, asked, cut_short) = match outcome {
            Ok(c) => c,
            Err(i) => {
                search.halt(match i {
                    Interrupt::Lost => StopReason::AutopilotLost,
                    Interrupt::PilotTookOver => StopReason::PilotTookOver,
                    // Handled above.
                    Interrupt::TimeLimit | Interrupt::Orders => StopReason::Operator,
                    Interrupt::LowBattery => {
                        tracing::warn!("battery at the reserve in transit: ending the search");
                        StopReason::LowBattery
                    }
                    Interrupt::Stalled(why) => {
                        tracing::error!("{why}");
                        StopReason::Stalled
                    }
                });
                break;
            }
        };
        // Frames with their known poses; a capture without a 3D fix is not used.
        let mut frames: Vec<(Frame, CameraPose)> = Vec::new();
        let mut levels: Vec<Option<f32>> = Vec::new();
        // Frames the camera failed to give: asked for and not reported, or not read.
        let mut lost = asked.saturating_sub(captures.len());
        let mut no_fix = 0;
        for c in &captures {
            if !(c.ok && c.fix_ok) {
                d.log.frames_rejected += 1;
                no_fix += 1;
                continue;
            }
            match camera.frame(c) {
                Ok(f) => {
                    frames.push((f, capture_pose(&setup.mission, c)));
                    levels.push(camera.level_c(c));
                }
                Err(e) => {
                    tracing::warn!("capture {}: {e:#}", c.image_index);
                    d.log.frames_rejected += 1;
                    lost += 1;
                }
            }
        }
        d.log.frames += frames.len();
        let time_s = d.now_s();
        let index = d.log.windows.len() + 1;
        let mut window = WindowLog {
            index,
            resample: ap_.resample,
            cell: ap_.cell.map(|c| c.0),
            axis: ap_.axis,
            start: ap_.start,
            end: ap_.end,
            time_s,
            frames: frames.len(),
            valid_fraction: 0.0,
            detections: Vec::new(),
            image: None,
        };
        if frames.len() < setup.min_frames {
            // Not a look: its cell is not searched by it, nor its candidate judged (before, a
            // re-sample without frames read as "nothing there" and rejected its candidate, and
            // a scan's cell showed searched on the map). Flown again, unless it keeps failing.
            unusable += 1;
            tracing::warn!(
                "aperture {index}: only {} usable frames ({lost} of {asked} lost by the camera, {no_fix} without a 3D \
                 GPS fix): to be flown again",
                frames.len()
            );
            search.put_back(task);
            if unusable >= UNUSABLE_APERTURES {
                tracing::error!("no usable frames for {unusable} apertures in a row: ending the search");
                search.halt(StopReason::NoFrames);
            }
            if cut_short {
                search.halt(StopReason::LowBattery);
            }
            report(&mut d, search, looking, None, emit)?;
            d.hand_over(Some((window, time_s)), search, hook);
            continue;
        }
        unusable = 0;
        let mut geo = Vec::new();
        // The look: the integral, the peak image where the camera knows its scale, detections.
        let (img, vpose) = {
            let vpose = frames[(frames.len() - 1) / 2].1;
            // From the f32 frames: each is in this one aperture, and packing it to 16 bits
            // (PackedFrame, 0.2-0.3 ms) would cost more than the integral saves (about 0.05 ms
            // a frame).
            let pairs: Vec<(&Frame, &CameraPose)> = frames.iter().map(|(f, p)| (f, p)).collect();
            let img = match &mut view {
                Some(v) => {
                    let mut img = Integral::default();
                    reaim_and_integrate(v, vpose, &setup.surface, &pairs, &pin, &mut img);
                    img
                }
                None => integrate(view.insert(VirtualView::new(vpose, pin, &setup.surface)), &pairs, &pin),
            };
            window.valid_fraction = img.valid_fraction();
            // The check and a two-channel detector need the camera's scale.
            let counts_per_k = camera.counts_per_k();
            // The window's level where the camera gave every frame's.
            let level = levels.iter().copied().sum::<Option<f32>>().map(|l| l / levels.len() as f32);
            let check = match (level, setup.signature_absolute.as_ref()) {
                (Some(_), Some(m)) => Some(m),
                _ => setup.signature.as_ref(),
            }
            .filter(|_| counts_per_k.is_some());
            // The peak image, for the check and for a detector that takes it as a channel.
            let sig = counts_per_k.filter(|_| check.is_some() || detector.takes_peak()).and_then(|counts_per_k| {
                let mut peak = Integral::default();
                crate::integrate::peak_into(view.as_ref()?, &pairs, &pin, &mut peak);
                Some(crate::signature::Signature::new(&peak, counts_per_k)?.with_level(level))
            });
            let dets =
                crate::signature::detect_window(detector, &img, pairs.len(), sig.as_ref(), check, search.cfg.weak)?;
            for det in dets {
                let w = geolocate(&det, &vpose, &pin, &setup.surface).map(|p| [p.x, p.y, p.z]);
                if let Some(p) = w {
                    geo.push((
                        det,
                        GeoDetection { position: p, confidence: det.confidence, box_w: det.w, box_h: det.h },
                    ));
                }
                window.detections.push(WindowDetection { image_box: det, world: w });
            }
            (img, vpose)
        };
        let n_frames = frames.len().min(255) as u8;
        let pod = Some(search.cfg.pod);
        let updates = search.complete(&task, &geo.iter().map(|g| g.1).collect::<Vec<_>>(), time_s, n_frames, pod);
        if let Some(dir) = &setup.out {
            let name = format!("window-{index:03}.png");
            write_window_png(&dir.join(&name), &img, &window.detections)?;
            window.image = Some(name);
        }
        for u in &updates {
            let info = search.alert(u);
            emit(Message::Alert(Alert::new(&info)?))?;
            d.log.messages += 1;
            let cand = &search.candidates[u.candidate];
            if u.sample == 0
                && let Some(t) = thumbnail(&img, &vpose, &pin, &setup.surface, cand.position, cand.id, 0)
            {
                emit(Message::AlertThumb(t))?;
                d.log.messages += 1;
            }
            if cand.state == Verdict::Confirmed {
                let bundle = evidence(&frames, &pin, cand.position, cand.id.0, u.sample, time_s, setup.evidence_px);
                // The alert is out already; a bundle that does not encode costs the ground its
                // enhancement of this finding, not the search.
                match bundle.fragments() {
                    Ok(fs) => {
                        for f in fs {
                            emit(Message::Evidence(f))?;
                            d.log.messages += 1;
                        }
                    }
                    Err(e) => tracing::warn!("evidence of candidate {}: {e}", cand.id.0),
                }
            }
        }
        report(&mut d, search, looking, None, emit)?;
        if let Some(r) = &setup.recorder {
            let boxes: Vec<_> = window.detections.iter().map(|w| w.image_box).collect();
            let a = crate::record::Aperture {
                index,
                time_s,
                centre_frame: frames.get(frames.len().saturating_sub(1) / 2).map(|f| &f.0),
                integral: Some(&img),
                boxes: &boxes,
                path: &d.log.path,
            };
            // The recording is for looking back; the search goes on without it.
            if let Err(e) = r.aperture(&a, search) {
                tracing::warn!("recording aperture {index}: {e:#}");
            }
        }
        if cut_short {
            tracing::warn!(
                "battery at the reserve during aperture {index}: integrated its {} frames, ending the search",
                frames.len()
            );
            search.halt(StopReason::LowBattery);
        }
        d.hand_over(Some((window, time_s)), search, hook);
    }
    let failsafe = matches!(search.stop, Some(StopReason::AutopilotLost | StopReason::PilotTookOver));
    d.searching = false;
    // Why, once, before the flight home: the map says "flying home" either way, and a camera
    // gone silent needs the team's eyes where a covered area does not.
    if let Some(reason) = search.stop {
        tracing::info!("search ended: {}", reason.label());
        emit(Message::Ended(proto::wire::Ended { time_ds: quant::deciseconds(d.now_s()), reason }))?;
        d.log.messages += 1;
    }
    // The team's map follows the drone after the search too: that it flies home, then where
    // it ended. Before, its last status was the last aperture's, far from where it was.
    let homeward = match (setup.return_home, failsafe, d.home) {
        (true, false, Some(h)) => Some(h),
        _ => None,
    };
    let mut landed = false;
    if let Some(h) = homeward {
        report(&mut d, search, FlightMode::ReturnHome, None, emit)?;
        match fly_leg(&mut d, h, search, emit, None)? {
            Ok(()) if setup.land_at_home => landed = land(&mut d, search, emit)?,
            Ok(()) => {}
            Err(_) => tracing::warn!("could not fly home; the autopilot holds position"),
        }
    }
    ap.release();
    let last = match search.stop {
        Some(StopReason::PilotTookOver) => FlightMode::Manual,
        _ if landed => FlightMode::Landed,
        _ => FlightMode::Idle,
    };
    // Without a position a status would put the drone at the mission's origin.
    if d.position().is_some() {
        report(&mut d, search, last, None, emit)?;
    }
    d.log.time_s = d.now_s();
    d.log.stop = search.stop;
    d.log.battery_pct = ap.state().battery_pct;
    if let Some(dir) = &setup.out {
        let text = serde_json::to_string_pretty(&d.log.windows)?;
        std::fs::write(dir.join("windows.json"), text)?;
    }
    if let Some(r) = &setup.recorder {
        r.flush()?;
    }
    Ok(d.log)
}

/// Flies one aperture, triggering a frame every `frame_spacing_m`; returns its captures, how
/// many frames it asked for, and whether the battery reserve cut the aperture short (its frames
/// so far are still returned: they were paid for).
fn scan(
    d: &mut Driver,
    camera: &mut dyn Camera,
    ap_: &crate::plan::Aperture,
    z: f64,
    speed: f64,
    on_fix: &mut dyn FnMut(&mut Driver, [f64; 3]) -> ControlFlow<()>,
) -> Result<(Vec<Capture>, usize, bool), Interrupt> {
    let len = ap_.length();
    let dir = [(ap_.end[0] - ap_.start[0]) / len, (ap_.end[1] - ap_.start[1]) / len];
    let spacing = d.setup.frame_spacing_m;
    let count = (len / spacing + 1e-9).floor() as usize;
    let marks: Vec<f64> = (0..count).map(|k| spacing / 2.0 + k as f64 * spacing).collect();
    let mut next = 0;
    let mut triggered: Vec<i32> = Vec::new();
    let mut captures: Vec<Capture> = Vec::new();
    let mut failed = None;
    let mark = d.ap.acks_seen();
    // Fly the end exactly (the controller settles on it), so the last frame is taken.
    let flown = d.fly_to([ap_.end[0], ap_.end[1], z], speed, 0.25, &mut |drv, p| {
        let s = (p[0] - ap_.start[0]) * dir[0] + (p[1] - ap_.start[1]) * dir[1];
        while next < marks.len() && s >= marks[next] {
            match drv.ap.trigger() {
                Ok(seq) => triggered.push(seq),
                Err(e) => failed = Some(e.to_string()),
            }
            next += 1;
        }
        for c in drv.ap.take_captures() {
            camera.captured(&c);
            captures.push(c);
        }
        on_fix(drv, p)
    });
    let cut_short = match flown {
        Ok(()) => false,
        Err(Interrupt::LowBattery) => true,
        Err(i) => return Err(i),
    };
    if let Some(e) = failed {
        tracing::warn!("camera trigger failed: {e}");
    }
    // A camera that said no sends no image: waiting for one would hover for nothing.
    let refused = d.ap.refusals(mark, MavCmd::MAV_CMD_IMAGE_START_CAPTURE);
    if let Some((n, r)) = refused {
        tracing::warn!(
            "the camera refuses to capture: MAV_CMD_IMAGE_START_CAPTURE answered MAV_RESULT {r}, the last {n} in a row"
        );
    }
    // The last CAMERA_IMAGE_CAPTURED may still be on its way.
    let t = Instant::now();
    while refused.is_none() && captures.len() < triggered.len() && t.elapsed() < Duration::from_secs(3) {
        for c in d.ap.take_captures() {
            camera.captured(&c);
            captures.push(c);
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    captures.retain(|c| triggered.contains(&c.image_index));
    captures.sort_by_key(|c| c.image_index);
    captures.dedup_by_key(|c| c.image_index);
    if captures.len() < triggered.len() {
        tracing::warn!("{} of {} captures were not reported", triggered.len() - captures.len(), triggered.len());
    }
    Ok((captures, next, cut_short))
}

/// Sends the drone's status in `mode`: naming `cell` where given (an aperture's, the cell flown
/// to or scanned; `CellId::NONE` for none), else the cell the drone is over.
fn report(
    d: &mut Driver,
    search: &Search,
    mode: FlightMode,
    cell: Option<u16>,
    emit: &mut dyn FnMut(Message) -> Result<()>,
) -> Result<()> {
    for mut s in status(d, search, mode) {
        if let Some(c) = cell {
            s.cell = c;
        }
        emit(Message::Status(s))?;
        d.log.messages += 1;
    }
    d.last_status = Some((d.now_s(), mode, cell));
    Ok(())
}

/// How far the grid's farthest corner lies from `from` (mission ENU), metres.
pub fn farthest_m(grid: &proto::grid::GridSpec, from: [f64; 3]) -> f64 {
    let (w, h) = (f64::from(grid.cols) * grid.cell_size, f64::from(grid.rows) * grid.cell_size);
    [(0.0, 0.0), (w, 0.0), (0.0, h), (w, h)]
        .iter()
        .map(|(de, dn)| (grid.origin_e + de - from[0]).hypot(grid.origin_n + dn - from[1]))
        .fold(0.0, f64::max)
}

/// What a vehicle on the ground without `[flight] take_off` needs, as the flight and its
/// checklist say it.
pub const ON_THE_GROUND: &str = "on the ground: take off first, or let the agent do it ([flight] take_off = true)";

/// After this many apertures in a row without enough usable frames (a camera gone silent, a
/// GPS without its fix), the search ends ([`StopReason::NoFrames`]) and the drone flies home:
/// one may be a hiccup, each one more costs half a minute of battery for nothing.
pub const UNUSABLE_APERTURES: u32 = 2;

/// A heartbeat read after a command's answer was sent after it over an ordered link (a
/// serial radio); this margin is for a link that reorders (UDP).
const HEARTBEAT_LAG: Duration = Duration::from_millis(100);

/// A leg is stalled when the vehicle, farther than [`STUCK_BEYOND_M`] from its target, came no
/// [`PROGRESS_M`] nearer for [`NO_PROGRESS_S`] of mission time. Nearer than that the leg's
/// budget decides: settling on a scan's end to a quarter metre takes its time in gusts.
const NO_PROGRESS_S: f64 = 20.0;
const PROGRESS_M: f64 = 1.0;
const STUCK_BEYOND_M: f64 = 5.0;

/// Refusals of the setpoint in a row, over at least [`REFUSED_FOR_S`] of mission time, that
/// end a leg: PX4 answers the 4 Hz stream, so three take under a second.
const REFUSALS_IN_A_ROW: usize = 3;
const REFUSED_FOR_S: f64 = 3.0;

/// How long (wall time) a take-off waits for a 3D GPS fix before it gives up.
pub const FIX_WAIT: Duration = Duration::from_secs(60);

/// Arms the vehicle on the ground and climbs to the search height above where it stands,
/// statuses going out from its start on; an error if the autopilot refuses a step, the
/// battery is at the reserve already, or the climb does not come within its time.
fn take_off(d: &mut Driver, search: &Search, emit: &mut dyn FnMut(Message) -> Result<()>) -> Result<()> {
    if let Some(b) = d.ap.state().battery_pct.filter(|b| *b <= d.setup.battery_reserve_pct) {
        anyhow::bail!("battery at {b} %, at or below the reserve of {} %: not taking off", d.setup.battery_reserve_pct);
    }
    // GPS_RAW_INT may come after the first heartbeat and position, and a vehicle just
    // powered up may still be finding its fix.
    let (wall, mut said) = (Instant::now(), false);
    while d.ap.state().fix_type < 3 && wall.elapsed() < FIX_WAIT {
        if !said && wall.elapsed() > Duration::from_secs(2) {
            tracing::info!("waiting up to {FIX_WAIT:?} for a 3D GPS fix before the take-off");
            said = true;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    let agl = d.setup.altitude_agl_m;
    report(d, search, FlightMode::TakingOff, None, emit)?;
    d.ap.take_off(agl).context("take-off")?;
    // The mode is read from heartbeats sent after the command's answer: until one comes, the
    // state holds the mode before it (PX4 is in AUTO.TAKEOFF from the next heartbeat on).
    let commanded = Instant::now();
    tracing::info!("taking off to {agl:.0} m");
    // As the landing's budget: the slower autopilots climb at 0.5 m/s (PX4's default is
    // faster), and a minute more.
    let budget_s = agl / 0.5 + 60.0;
    let (t0, wall) = (d.now_s(), Instant::now());
    // Within a metre of the height, as `fly_to`'s arrival; PX4 holds in AUTO.LOITER then.
    loop {
        // One look at the vehicle per turn.
        let st = d.ap.state();
        let climbed = st.position.map_or(0.0, |p| p.relative_alt_m);
        if climbed >= agl - 1.0 && !d.ap.landed() {
            break;
        }
        match d.ap.health() {
            Health::HeartbeatLost(_) => anyhow::bail!("the autopilot went silent during the take-off"),
            // PX4 climbs in AUTO.TAKEOFF, which takes no repositions; any other mode is the
            // pilot's (or a failsafe's): the agent commands nothing more and says so.
            Health::NotGuided { custom_mode }
                if st.last_heartbeat.is_some_and(|h| h > commanded + HEARTBEAT_LAG)
                    && st.flavour.is_none_or(|f| custom_mode != f.take_off_mode()) =>
            {
                report(d, search, FlightMode::Manual, None, emit)?;
                anyhow::bail!("the pilot took over during the take-off (custom_mode {custom_mode}): the flight ends");
            }
            _ => {}
        }
        if d.now_s() - t0 > budget_s || wall.elapsed() > Duration::from_secs(600) {
            anyhow::bail!("the take-off did not reach {agl:.0} m within {budget_s:.0} s (at {climbed:.1} m)");
        }
        // A disarm after the climb began: a failsafe or the pilot.
        if climbed > 2.0 && !st.armed {
            anyhow::bail!("the vehicle disarmed during the take-off");
        }
        if let Some((p, _)) = d.position() {
            d.track(p);
        }
        beacon(d, search, emit)?;
        std::thread::sleep(Duration::from_millis(20));
    }
    Ok(())
}

/// Lands where the drone is (home) through the autopilot's own landing and waits until it is
/// on the ground, the statuses going on meanwhile; whether it landed. A landing refused or not
/// finished leaves the vehicle to the autopilot and the pilot, and says so.
fn land(d: &mut Driver, search: &Search, emit: &mut dyn FnMut(Message) -> Result<()>) -> Result<bool> {
    let Some((p, _)) = d.position() else { return Ok(false) };
    let agl = p[2] - d.setup.surface.height(p[0], p[1]).unwrap_or(0.0);
    if let Err(e) = d.ap.land() {
        tracing::warn!("could not land: {e}; the autopilot holds position");
        return Ok(false);
    }
    // The slower autopilots come down at 0.5 m/s; a minute more to touch down and disarm.
    let budget_s = agl.max(0.0) / 0.5 + 60.0;
    let (t0, wall) = (d.now_s(), Instant::now());
    while !d.ap.landed() {
        if let Health::HeartbeatLost(_) = d.ap.health() {
            tracing::warn!("the autopilot went silent while landing");
            return Ok(false);
        }
        if d.now_s() - t0 > budget_s || wall.elapsed() > Duration::from_secs(1800) {
            tracing::warn!("not on the ground {budget_s:.0} s after the landing began: left to the autopilot");
            return Ok(false);
        }
        if let Some((p, _)) = d.position() {
            d.track(p);
        }
        beacon(d, search, emit)?;
        std::thread::sleep(Duration::from_millis(20));
    }
    Ok(true)
}

/// In flight between events: the last status again, at the drone's position now, once
/// `status_every_s` of mission time has passed since one was sent ([`STATUS_EVERY_S`]).
fn beacon(d: &mut Driver, search: &Search, emit: &mut dyn FnMut(Message) -> Result<()>) -> Result<()> {
    let (Some(every), Some((at, mode, cell))) = (d.setup.status_every_s, d.last_status) else { return Ok(()) };
    if d.now_s() - at >= every {
        report(d, search, mode, cell, emit)?;
    }
    Ok(())
}

/// Flies a transit to `target` at the search's transit speed with [`on_the_way`]'s beacons
/// and breaks (`orders`); the outer error is a status that could not be sent.
fn fly_leg(
    d: &mut Driver,
    target: [f64; 3],
    search: &Search,
    emit: &mut dyn FnMut(Message) -> Result<()>,
    orders: Option<(&OrdersWaiting, Waiting)>,
) -> Result<Result<(), Interrupt>> {
    let mut failed = None;
    let (speed, arrive) = (search.cfg.transit_speed_mps, d.setup.arrive_m);
    let flown = d.fly_to(target, speed, arrive, &mut on_the_way(search, emit, &mut failed, orders));
    failed.map_or(Ok(flown), Err)
}

/// `fly_to`'s callback with every fix: a [`beacon`], the first error kept in `failed` for the
/// caller to return once the leg is flown (a leg is not broken off mid-air for it); and, given
/// `orders` and the least [`Waiting`] that breaks the leg off, a break when such wait.
fn on_the_way<'a>(
    search: &'a Search,
    emit: &'a mut dyn FnMut(Message) -> Result<()>,
    failed: &'a mut Option<anyhow::Error>,
    orders: Option<(&'a OrdersWaiting, Waiting)>,
) -> impl FnMut(&mut Driver, [f64; 3]) -> ControlFlow<()> + 'a {
    move |d, _| {
        if failed.is_none()
            && let Err(e) = beacon(d, search, emit)
        {
            *failed = Some(e);
        }
        match orders {
            Some((o, least)) if (o.0)() >= least => ControlFlow::Break(()),
            _ => ControlFlow::Continue(()),
        }
    }
}

fn status(d: &Driver, search: &Search, mode: FlightMode) -> Vec<Status> {
    let st = d.ap.state();
    let p = st.position.map_or([0.0; 3], |pos| {
        let e = d.setup.mission.to_enu(&pos.wgs84);
        [e.e, e.n, e.u]
    });
    let s = Status {
        distance_dm: (d.log.distance_m * 10.0).round() as u32,
        frames: d.log.frames as u32,
        detections: search.candidates.len().min(usize::from(u16::MAX)) as u16,
        confirmed: search.confirmed().min(usize::from(u16::MAX)) as u16,
        ..vehicle_status(d.setup, &st, p, &search.planner.grid, d.now_s(), mode)
    };
    let scanned: Vec<bool> = search.planner.scanned.iter().map(|n| *n > 0).collect();
    Status::with_coverage(&s, &scanned)
}

/// What a status says of the vehicle itself, from one look at it (`st`, at `p` in the mission
/// frame): its height above the focal surface, heading, battery, the cell under it, at mission
/// time `time_s`. The search's counters are zero and the coverage empty, for the caller to set.
pub fn vehicle_status(
    setup: &FlightSetup,
    st: &crate::autopilot::VehicleState,
    p: [f64; 3],
    grid: &proto::grid::GridSpec,
    time_s: f64,
    mode: FlightMode,
) -> Status {
    let ground = setup.surface.height(p[0], p[1]).unwrap_or(0.0);
    Status {
        time_ds: quant::deciseconds(time_s),
        east_dm: quant::dm24(p[0]).unwrap_or(0),
        north_dm: quant::dm24(p[1]).unwrap_or(0),
        up_dm: quant::dm16(p[2]).unwrap_or(0),
        agl_dm: quant::udm16(p[2] - ground).unwrap_or(0),
        heading: quant::heading(st.attitude.map_or(0.0, |a| a[2])),
        battery_pct: st.battery_pct.unwrap_or(0),
        mode,
        cell: grid.cell_at(p[0], p[1]).map_or(proto::CellId::NONE, |c| c.0),
        distance_dm: 0,
        frames: 0,
        detections: 0,
        confirmed: 0,
        coverage: CoverageChunk { first_cell: 0, total_cells: 0, bits: vec![] },
    }
}

/// A 24 x 24 thumbnail (48 x 48 pixels of the integral, 2 x 2 averaged) around `at`.
fn thumbnail(
    img: &Integral,
    vpose: &CameraPose,
    pin: &Pinhole,
    _surface: &FocalSurface,
    at: [f64; 3],
    id: proto::DetectionId,
    sample: u8,
) -> Option<AlertThumb> {
    let (u, v) = pin.project(&vpose.to_camera(&Point3::from(at)))?;
    let vals = img.normalised();
    let n = img.size as i64;
    let (x0, y0) = ((u as i64 - 24).clamp(0, n - 48), (v as i64 - 24).clamp(0, n - 48));
    let mut out = Vec::with_capacity(576);
    for ty in 0..24 {
        for tx in 0..24 {
            let mut s = 0.0;
            for (dx, dy) in [(0, 0), (1, 0), (0, 1), (1, 1)] {
                let (x, y) = (x0 + 2 * tx + dx, y0 + 2 * ty + dy);
                s += vals[(y * n + x) as usize];
            }
            out.push(s / 4.0);
        }
    }
    AlertThumb::quantise(id, sample, 24, 24, &out).ok()
}

/// The evidence bundle of a detection: a `roi` x `roi` crop around its projection in every
/// frame (see [`EVIDENCE_PX`] for the sizes flown), with the pose used, for registration
/// enhancement on the ground. Where the frames' crops would not fit one bundle, frames spread
/// evenly over the aperture are taken, so its baseline stays whole.
pub fn evidence(
    frames: &[(Frame, CameraPose)],
    pin: &Pinhole,
    at: [f64; 3],
    id: u16,
    sample: u8,
    time_s: f64,
    roi: u8,
) -> EvidenceBundle {
    let r = i64::from(roi).clamp(4, i64::from(pin.size));
    let n = i64::from(pin.size);
    let target = Point3::from(at);
    // A frame costs its codes and, with postcard's variable-length integers, at most 49 bytes
    // of time, pose, crop origin, range and length; the bundle's own fields fit the 256 left.
    let per_frame = (r * r) as usize + 64;
    let fit =
        ((proto::wire::evidence::BUNDLE_MAX_BYTES - 256) / per_frame).min(proto::wire::evidence::BUNDLE_MAX_FRAMES);
    let take = frames.len().min(fit);
    let list = (0..take)
        .map(|i| i * frames.len() / take)
        .map(|k| (k, &frames[k]))
        .filter_map(|(k, (f, pose))| {
            let (u, v) = pin.project(&pose.to_camera(&target))?;
            let (x0, y0) = ((u as i64 - r / 2).clamp(0, n - r), (v as i64 - r / 2).clamp(0, n - r));
            let crop: Vec<f32> =
                (0..r).flat_map(|y| (0..r).map(move |x| ((y0 + y) * n + x0 + x) as usize)).map(|i| f.data[i]).collect();
            let lo = crop.iter().copied().filter(|v| v.is_finite()).fold(f32::INFINITY, f32::min);
            let hi = crop.iter().copied().filter(|v| v.is_finite()).fold(f32::NEG_INFINITY, f32::max);
            let (lo, hi) = if lo.is_finite() && hi > lo { (lo, hi) } else { (0.0, 1.0) };
            let pixels = crop.iter().map(|v| (((v - lo) / (hi - lo)).clamp(0.0, 1.0) * 255.0).round() as u8).collect();
            let q = pose.0.rotation.into_inner();
            let c = pose.position();
            let cm = |m: f64| (m * 100.0).round() as i32;
            Some(EvidenceFrame {
                time_ds: quant::deciseconds((time_s - (frames.len() - k) as f64).max(0.0)),
                position_cm: [cm(c.x), cm(c.y), cm(c.z)],
                rotation: [q.w, q.i, q.j, q.k].map(|x| (x * 32767.0).round() as i16),
                crop_x: x0 as i16,
                crop_y: y0 as i16,
                lo,
                hi,
                pixels,
            })
        })
        .collect();
    let cm = |m: f64| (m * 100.0).round() as i32;
    EvidenceBundle {
        detection: id,
        sample,
        target_cm: [cm(at[0]), cm(at[1]), cm(at[2])],
        image_size: pin.size as u16,
        f_factor_milli: (pin.f_factor * 1000.0).round() as u16,
        roi_w: r as u8,
        roi_h: r as u8,
        frames: list,
    }
}

/// The integral as an 8-bit PNG with each detection's box drawn (green at >= 10 %, amber below).
/// Drawn by hand: four lines per box do not justify a drawing crate.
pub fn write_window_png(path: &std::path::Path, img: &Integral, dets: &[WindowDetection]) -> Result<()> {
    let n = img.size;
    let gray = img.to_u8();
    let mut rgb = image::RgbImage::from_fn(n, n, |x, y| {
        let g = gray[(y * n + x) as usize];
        image::Rgb([g, g, g])
    });
    for d in dets {
        let b = &d.image_box;
        let colour = if b.confidence >= 0.10 { image::Rgb([40, 220, 60]) } else { image::Rgb([240, 170, 0]) };
        let (x0, y0) = (b.x.max(0.0) as u32, b.y.max(0.0) as u32);
        let (x1, y1) = (((b.x + b.w) as u32).min(n - 1), ((b.y + b.h) as u32).min(n - 1));
        for x in x0..=x1 {
            rgb.put_pixel(x, y0.min(n - 1), colour);
            rgb.put_pixel(x, y1, colour);
        }
        for y in y0..=y1 {
            rgb.put_pixel(x0.min(n - 1), y, colour);
            rgb.put_pixel(x1, y, colour);
        }
    }
    rgb.save(path).with_context(|| format!("cannot write {}", path.display()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;

    #[test]
    fn the_way_home_costs_its_time_at_the_drain() {
        // 300 m at 3 m/s with a quarter more (125 s) and 35 m of landing at 1 m/s, at 0.1 %/s.
        assert!((home_cost_pct(300.0, 35.0, 3.0, 0.1) - 16.0).abs() < 1e-9);
        // Half the transit speed (an operator's set_param) doubles the flight's part.
        assert!((home_cost_pct(300.0, 35.0, 1.5, 0.1) - 28.5).abs() < 1e-9);
        // No drain measured yet, or a battery that reads higher: nothing.
        assert_eq!(home_cost_pct(300.0, 35.0, 3.0, -0.1), 0.0);
        let mut d = Drain::default();
        assert_eq!(d.rate(10.0, 90), None);
        assert_eq!(d.rate(50.0, 85), None, "under a minute");
        assert_eq!(d.rate(100.0, 89), None, "under two percent");
        assert_eq!(d.rate(110.0, 80), Some(0.1));
    }

    /// `n` frames evenly over a 30 m aperture at 35 m, each showing its index as value.
    fn aperture(n: usize) -> (Vec<(Frame, CameraPose)>, Pinhole) {
        let pin = Pinhole { size: 512, f_factor: 0.95 };
        let frames = (0..n)
            .map(|k| {
                let data = vec![k as f32; 512 * 512];
                let x = -15.0 + 30.0 * k as f64 / (n - 1) as f64;
                (Frame { size: 512, data }, CameraPose::nadir(Vector3::new(x, 0.0, 35.0), 90.0, 0.0, 0.0))
            })
            .collect();
        (frames, pin)
    }

    /// A long aperture of large crops is thinned to what one bundle holds, with frames from
    /// its whole length; 30 frames are all kept.
    #[test]
    fn evidence_that_would_not_fit_keeps_the_apertures_length() {
        let (frames, pin) = aperture(121);
        let b = evidence(&frames, &pin, [0.0, 0.0, 0.0], 1, 0, 200.0, 96);
        assert!(b.encode().is_ok(), "the bundle fits");
        assert!((40..121).contains(&b.frames.len()), "{} frames", b.frames.len());
        let first = b.frames.first().unwrap().time_ds;
        let last = b.frames.last().unwrap().time_ds;
        // Frame k was taken 121 - k s before 200 s: the first frame and one near the last.
        assert_eq!(first, quant::deciseconds(79.0));
        assert!(last >= quant::deciseconds(197.0), "{last}");
        assert!(evidence(&[], &pin, [0.0, 0.0, 0.0], 1, 0, 200.0, 64).frames.is_empty());
        let (frames, pin) = aperture(30);
        let b = evidence(&frames, &pin, [0.0, 0.0, 0.0], 1, 0, 200.0, EVIDENCE_PX);
        assert_eq!((b.frames.len(), b.roi_w), (30, 96));
        let fs = b.fragments().unwrap();
        let mut r = proto::wire::evidence::Reassembler::new(&fs[0]).unwrap();
        fs.iter().for_each(|f| _ = r.add(f).unwrap());
        assert_eq!(r.finish().unwrap(), b);
    }
}
