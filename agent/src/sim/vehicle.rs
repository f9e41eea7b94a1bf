//! A simulated multicopter that speaks MAVLink 2 over UDP like an autopilot does: heartbeats,
//! GLOBAL_POSITION_INT, ATTITUDE, GPS_RAW_INT, SYS_STATUS, EXTENDED_SYS_STATE out; SET_MODE,
//! position targets (SET_POSITION_TARGET_GLOBAL_INT or DO_REPOSITION), DO_CHANGE_SPEED,
//! IMAGE_START_CAPTURE, COMPONENT_ARM_DISARM, NAV_TAKEOFF (straight up at the climb limit,
//! each autopilot's altitude convention and modes) and NAV_LAND (straight down at 1 m/s to
//! [`VehicleConfig::ground_m`], then disarmed) in, answered with COMMAND_ACK and
//! CAMERA_IMAGE_CAPTURED. The agent cannot tell it from a real one.
//!
//! Kinematics: a point mass whose position controller flies toward the target at the commanded
//! speed with acceleration and climb limits; wind gusts (an Ornstein-Uhlenbeck process) push it
//! off the line and the controller pulls it back, as a real position loop does. What it reports
//! carries the GPS bias and random walk, barometric height error and a biased, quantised compass
//! of [`PoseErrorConfig`]; the *true* camera pose of each capture is kept for the simulated camera.
//! Time runs `speed` times faster than the wall clock.

use crate::autopilot::{Flavour, PX4_MAIN_AUTO, PX4_SUB_AUTO_LOITER, bind_udp, quaternion};
use crate::pose::CameraPose;
use crate::sim::flight::quantise_heading;
use crate::sim::scene::PoseErrorConfig;
use anyhow::Result;
use mavlink::dialects::ardupilotmega::{
    ATTITUDE_DATA, CAMERA_IMAGE_CAPTURED_DATA, COMMAND_ACK_DATA, EXTENDED_SYS_STATE_DATA, GLOBAL_POSITION_INT_DATA,
    GPS_RAW_INT_DATA, GpsFixType, HEARTBEAT_DATA, MavBool, MavCmd, MavLandedState, MavMessage, MavModeFlag, MavResult,
    MavState, MavType, SYS_STATUS_DATA,
};
use mavlink::{MavConnection, MavHeader};
use nalgebra::Vector3;
use proto::geo::{Enu, MissionFrame, Wgs84};
use rand::SeedableRng;
use rand::rngs::StdRng;
use rand_distr::{Distribution, Normal};
use std::collections::HashMap;
use std::io::Write;
use std::net::SocketAddr;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, mpsc};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// The vehicle's parameters.
#[derive(Debug, Clone)]
pub struct VehicleConfig {
    pub origin: Wgs84,
    /// Start position, mission ENU metres (up relative to the origin's altitude).
    pub start: [f64; 3],
    pub flavour: Flavour,
    pub max_speed_mps: f64,
    pub max_accel_mps2: f64,
    pub max_climb_mps: f64,
    /// Gust standard deviation (m/s) and correlation time (s).
    pub gust_mps: f64,
    pub gust_tau_s: f64,
    pub errors: PoseErrorConfig,
    /// Simulated seconds per wall second.
    pub speed: f64,
    pub seed: u64,
    /// Flight time on a full battery, seconds.
    pub endurance_s: f64,
    /// Start in guided mode (else ArduPilot's STABILIZE or PX4's mode 0: the pilot's).
    pub start_guided: bool,
    /// Start on the ground at `start`, disarmed, home there (its up is the ground, `ground_m`
    /// is not read); else in the air at `start`, armed and hovering (as after a take-off).
    pub on_ground: bool,
    /// Height of the ground under the vehicle (mission ENU up), where a landing ends, and home,
    /// what GLOBAL_POSITION_INT's `relative_alt` is above.
    pub ground_m: f64,
    /// Append each capture's true and known pose here (JSON lines), for a simulated camera in
    /// another process (`aos-agent fly` with `camera.kind = "sim"`).
    pub truth_file: Option<std::path::PathBuf>,
}

/// One line of the truth file.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct TruthLine {
    pub image_index: i32,
    pub time_s: f64,
    #[serde(rename = "true_M3x4")]
    pub true_m3x4: [[f64; 4]; 3],
    #[serde(rename = "known_M3x4")]
    pub known_m3x4: [[f64; 4]; 3],
}

impl TruthLine {
    pub fn capture(&self) -> TrueCapture {
        TrueCapture {
            image_index: self.image_index,
            time_s: self.time_s,
            true_pose: CameraPose::from_aos_m3x4(&self.true_m3x4),
            known_pose: CameraPose::from_aos_m3x4(&self.known_m3x4),
        }
    }
}

impl VehicleConfig {
    pub fn new(origin: Wgs84, start: [f64; 3]) -> VehicleConfig {
        VehicleConfig {
            origin,
            start,
            flavour: Flavour::ArduPilot,
            max_speed_mps: 8.0,
            max_accel_mps2: 1.5,
            max_climb_mps: 2.0,
            gust_mps: 0.3,
            gust_tau_s: 4.0,
            errors: PoseErrorConfig::default(),
            speed: 1.0,
            seed: 1,
            endurance_s: 1800.0,
            start_guided: true,
            on_ground: false,
            ground_m: 0.0,
            truth_file: None,
        }
    }
}

/// The true camera pose at one capture, for the simulated camera.
#[derive(Debug, Clone, Copy)]
pub struct TrueCapture {
    pub image_index: i32,
    pub time_s: f64,
    pub true_pose: CameraPose,
    pub known_pose: CameraPose,
}

/// Levers a test pulls to provoke failsafes.
#[derive(Debug, Clone, Copy, Default)]
pub struct Faults {
    /// Stop sending anything (radio link lost).
    pub silent: bool,
    /// The pilot switched to this mode (the vehicle then ignores position targets).
    pub pilot_mode: Option<u32>,
    /// GPS_RAW_INT fix type override (e.g. 1 = no fix).
    pub fix_type: Option<u8>,
    /// The camera is gone: capture commands get no answer and no CAMERA_IMAGE_CAPTURED.
    pub camera_silent: bool,
    /// The camera says no: capture commands are answered DENIED, and no image is taken.
    pub camera_refuses: bool,
    /// Repositions are refused (PX4: MAV_CMD_DO_REPOSITION answered DENIED; ArduPilot's
    /// position targets, which have no answer, ignored) and the vehicle holds its last target,
    /// as beyond a geofence.
    pub refuse_setpoints: bool,
}

/// What the simulation knows of itself (truth, for tests and the demo report).
#[derive(Debug, Clone, Copy, Default)]
pub struct Truth {
    pub time_s: f64,
    pub position: [f64; 3],
    pub velocity: [f64; 3],
    pub distance_m: f64,
    pub target: Option<[f64; 3]>,
    pub custom_mode: u32,
}

/// A running simulated vehicle; stops when dropped.
pub struct SimVehicle {
    pub addr: SocketAddr,
    pub captures: Arc<Mutex<HashMap<i32, TrueCapture>>>,
    pub faults: Arc<Mutex<Faults>>,
    pub truth: Arc<Mutex<Truth>>,
    stop: Arc<AtomicBool>,
    threads: Vec<JoinHandle<()>>,
}

impl std::fmt::Debug for SimVehicle {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SimVehicle").field("addr", &self.addr).finish_non_exhaustive()
    }
}

impl Drop for SimVehicle {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
    }
}

impl SimVehicle {
    /// Starts the vehicle on `bind` (e.g. `127.0.0.1:0`); the agent connects with `udpout:` to
    /// [`SimVehicle::addr`], and the vehicle answers whoever spoke last, as ArduPilot's SITL does.
    pub fn spawn(cfg: VehicleConfig, bind: &str) -> Result<SimVehicle> {
        anyhow::ensure!(cfg.speed > 0.0 && cfg.speed.is_finite(), "vehicle speed factor must be > 0");
        let (conn, addr) = bind_udp(bind, Duration::from_millis(50))?;
        let conn = Arc::new(conn);
        let stop = Arc::new(AtomicBool::new(false));
        let captures = Arc::new(Mutex::new(HashMap::new()));
        let faults = Arc::new(Mutex::new(Faults::default()));
        let truth = Arc::new(Mutex::new(Truth::default()));
        let (tx, rx) = mpsc::channel();
        let rx_thread = {
            let (conn, stop) = (conn.clone(), stop.clone());
            std::thread::Builder::new().name("vehicle-rx".into()).spawn(move || {
                while !stop.load(Ordering::Relaxed) {
                    if let Ok((h, m)) = conn.recv()
                        && tx.send((h, m)).is_err()
                    {
                        break;
                    }
                }
            })?
        };
        let sim_thread = {
            let mut sim = Physics::new(cfg, conn, captures.clone(), faults.clone(), truth.clone());
            let stop = stop.clone();
            std::thread::Builder::new().name("vehicle-sim".into()).spawn(move || sim.run(&rx, &stop))?
        };
        Ok(SimVehicle { addr, captures, faults, truth, stop, threads: vec![rx_thread, sim_thread] })
    }
}

struct Physics {
    cfg: VehicleConfig,
    frame: MissionFrame,
    conn: Arc<mavlink::Connection<MavMessage>>,
    captures: Arc<Mutex<HashMap<i32, TrueCapture>>>,
    faults: Arc<Mutex<Faults>>,
    truth: Arc<Mutex<Truth>>,
    rng: StdRng,
    t: f64,
    p: Vector3<f64>,
    v: Vector3<f64>,
    gust: Vector3<f64>,
    target: Option<Vector3<f64>>,
    speed_cmd: f64,
    yaw: f64,
    custom_mode: u32,
    gps_bias: Vector3<f64>,
    gps_walk: Vector3<f64>,
    compass_bias_deg: f64,
    next_walk: f64,
    distance: f64,
    capture_count: i32,
    truth_out: Option<std::io::BufWriter<std::fs::File>>,
    phase: Phase,
    armed: bool,
}

/// On the ground (armed or not), climbing to a point (NAV_TAKEOFF), flying, or landing
/// (NAV_LAND) onto a point of the ground.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Phase {
    Landed,
    TakingOff(Vector3<f64>),
    Flying,
    Landing(Vector3<f64>),
}

/// How fast the simulated autopilot lands, m/s (ArduCopter's LAND_SPEED is 0.5, its descent
/// above 10 m faster; PX4's MPC_LAND_SPEED 0.7).
const LAND_DESCENT_MPS: f64 = 1.0;

impl Physics {
    fn new(
        mut cfg: VehicleConfig,
        conn: Arc<mavlink::Connection<MavMessage>>,
        captures: Arc<Mutex<HashMap<i32, TrueCapture>>>,
        faults: Arc<Mutex<Faults>>,
        truth: Arc<Mutex<Truth>>,
    ) -> Physics {
        let mut rng = StdRng::seed_from_u64(cfg.seed ^ 0x7e41_c1e5);
        let e = &cfg.errors;
        let n = |s: f64| Normal::new(0.0, s.max(0.0)).expect("sigma >= 0");
        let gps_bias = Vector3::new(
            n(e.gps_bias_m).sample(&mut rng),
            n(e.gps_bias_m).sample(&mut rng),
            n(e.height_m).sample(&mut rng),
        );
        let compass_bias_deg = n(e.compass_bias_deg).sample(&mut rng);
        let custom_mode = if cfg.start_guided { cfg.flavour.guided_mode() } else { 0 };
        if cfg.on_ground {
            cfg.ground_m = cfg.start[2];
        }
        let truth_out = cfg.truth_file.as_ref().and_then(|p| match std::fs::File::create(p) {
            Ok(f) => Some(std::io::BufWriter::new(f)),
            Err(e) => {
                tracing::error!("cannot write the truth file {}: {e}", p.display());
                None
            }
        });
        Physics {
            truth_out,
            frame: MissionFrame::new(cfg.origin),
            p: Vector3::from(cfg.start),
            speed_cmd: 5.0,
            conn,
            captures,
            faults,
            truth,
            rng,
            t: 0.0,
            v: Vector3::zeros(),
            gust: Vector3::zeros(),
            target: None,
            yaw: 0.0,
            custom_mode,
            gps_bias,
            gps_walk: Vector3::zeros(),
            compass_bias_deg,
            next_walk: 1.0,
            distance: 0.0,
            capture_count: 0,
            phase: if cfg.on_ground { Phase::Landed } else { Phase::Flying },
            armed: !cfg.on_ground,
            cfg,
        }
    }

    fn run(&mut self, rx: &mpsc::Receiver<(MavHeader, MavMessage)>, stop: &AtomicBool) {
        const DT: f64 = 0.02;
        let wall0 = Instant::now();
        let mut step: u64 = 0;
        while !stop.load(Ordering::Relaxed) {
            while let Ok((_, msg)) = rx.try_recv() {
                self.handle(msg);
            }
            self.step(DT);
            step += 1;
            // 10 Hz position and attitude, 2 Hz GPS, 1 Hz heartbeat and battery (simulated time).
            if step.is_multiple_of(5) {
                self.send_position();
            }
            if step.is_multiple_of(25) {
                self.send_gps();
            }
            if step % 50 == 1 {
                self.send_heartbeat();
            }
            // Keep simulated time `speed` times the wall clock.
            let due = wall0 + Duration::from_secs_f64(self.t / self.cfg.speed);
            if let Some(wait) = due.checked_duration_since(Instant::now()) {
                std::thread::sleep(wait);
            }
        }
    }

    fn pilot_has_it(&self) -> bool {
        self.faults.lock().expect("faults").pilot_mode.is_some()
    }

    /// The GPS fix type (3 = 3D), unless a fault overrides it.
    fn fix_type(&self) -> u8 {
        self.faults.lock().expect("faults").fix_type.unwrap_or(3)
    }

    fn mode(&self) -> u32 {
        self.faults.lock().expect("faults").pilot_mode.unwrap_or(self.custom_mode)
    }

    fn step(&mut self, dt: f64) {
        // The pilot's mode ends a take-off where it is (the vehicle holds there).
        if matches!(self.phase, Phase::TakingOff(_)) && self.pilot_has_it() {
            (self.phase, self.target) = (Phase::Flying, None);
        }
        let guided = self.cfg.flavour.is_guided(self.mode());
        // Horizontal velocity toward `t`, braking to stop there.
        let toward = |t: Vector3<f64>| {
            let d = t - self.p;
            let horiz = Vector3::new(d.x, d.y, 0.0);
            let dist = horiz.norm();
            let limit = self.speed_cmd.min(self.cfg.max_speed_mps).min((2.0 * self.cfg.max_accel_mps2 * dist).sqrt());
            if dist > 1e-6 { horiz * (limit / dist) } else { Vector3::zeros() }
        };
        let desired = match (self.phase, guided, self.target) {
            // Straight down, holding the point where the landing began against the gusts.
            (Phase::Landing(at), ..) => toward(at) + Vector3::new(0.0, 0.0, -LAND_DESCENT_MPS),
            (Phase::Landed, ..) => Vector3::zeros(),
            // Straight up at the climb limit, holding the point it left.
            (Phase::TakingOff(to), ..) => {
                let vz = ((to - self.p).z * 1.0).clamp(0.3, self.cfg.max_climb_mps);
                toward(to) + Vector3::new(0.0, 0.0, vz)
            }
            (Phase::Flying, true, Some(t)) => {
                let vz = ((t - self.p).z * 1.0).clamp(-self.cfg.max_climb_mps, self.cfg.max_climb_mps);
                toward(t) + Vector3::new(0.0, 0.0, vz)
            }
            // Not guided or no target: the autopilot holds position.
            _ => Vector3::zeros(),
        };
        let mut dv = desired - self.v;
        let max_dv = self.cfg.max_accel_mps2 * dt;
        if dv.norm() > max_dv {
            dv *= max_dv / dv.norm();
        }
        self.v += dv;
        // Gusts: Ornstein-Uhlenbeck, horizontal.
        let tau = self.cfg.gust_tau_s.max(dt);
        let s = self.cfg.gust_mps * (2.0 * dt / tau).sqrt();
        let n = Normal::new(0.0, s.max(0.0)).expect("sigma >= 0");
        self.gust += -self.gust * (dt / tau) + Vector3::new(n.sample(&mut self.rng), n.sample(&mut self.rng), 0.0);
        // On the ground nothing moves it.
        let step = if self.phase == Phase::Landed { Vector3::zeros() } else { (self.v + self.gust) * dt };
        self.distance += step.xy().norm();
        self.p += step;
        match self.phase {
            Phase::Landing(_) if self.p.z <= self.cfg.ground_m => {
                (self.p.z, self.v, self.phase, self.armed) =
                    (self.cfg.ground_m, Vector3::zeros(), Phase::Landed, false);
            }
            // At the height: it holds there, PX4 in AUTO.LOITER (ArduCopter stays in GUIDED).
            Phase::TakingOff(to) if self.p.z >= to.z - 0.1 => {
                (self.phase, self.target) = (Phase::Flying, Some(to));
                if self.cfg.flavour == Flavour::Px4 && !self.pilot_has_it() {
                    self.custom_mode = (PX4_MAIN_AUTO << 16) | (PX4_SUB_AUTO_LOITER << 24);
                }
            }
            _ => {}
        }
        self.t += dt;
        if self.t >= self.next_walk {
            let w = Normal::new(0.0, self.cfg.errors.gps_walk_m.max(0.0)).expect("sigma >= 0");
            self.gps_walk += Vector3::new(w.sample(&mut self.rng), w.sample(&mut self.rng), 0.0);
            self.next_walk += 1.0;
        }
        *self.truth.lock().expect("truth") = Truth {
            time_s: self.t,
            position: self.p.into(),
            velocity: self.v.into(),
            distance_m: self.distance,
            target: self.target.map(Into::into),
            custom_mode: self.mode(),
        };
    }

    fn reported(&self) -> Vector3<f64> {
        self.p + self.gps_bias + self.gps_walk
    }

    fn known_heading(&self) -> f64 {
        let e = &self.cfg.errors;
        quantise_heading(self.yaw.to_degrees() + self.compass_bias_deg, e.compass_step_deg).to_radians()
    }

    fn wgs(&self, p: &Vector3<f64>) -> Wgs84 {
        self.frame.to_wgs84(&Enu::new(p.x, p.y, p.z))
    }

    /// Home's altitude AMSL (the ground where it started or was told it would land), what
    /// `relative_alt` is measured from, as an autopilot measures it from where it armed.
    fn home_alt_m(&self) -> f64 {
        self.cfg.origin.alt_m + self.cfg.ground_m
    }

    fn send(&self, msg: &MavMessage) {
        if self.faults.lock().expect("faults").silent {
            return;
        }
        let header = MavHeader { system_id: 1, component_id: 1, sequence: 0 };
        let _ = self.conn.send(&header, msg);
    }

    fn time_ms(&self) -> u32 {
        (self.t * 1000.0) as u32
    }

    fn send_heartbeat(&self) {
        let mut base = MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED;
        if self.armed {
            base |= MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED;
        }
        if self.cfg.flavour.is_guided(self.mode()) {
            base |= MavModeFlag::MAV_MODE_FLAG_GUIDED_ENABLED;
        }
        self.send(&MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: self.mode(),
            mavtype: MavType::MAV_TYPE_QUADROTOR,
            autopilot: self.cfg.flavour.autopilot(),
            base_mode: base,
            system_status: if self.phase == Phase::Landed && !self.armed {
                MavState::MAV_STATE_STANDBY
            } else {
                MavState::MAV_STATE_ACTIVE
            },
            mavlink_version: 3,
        }));
        self.send(&MavMessage::EXTENDED_SYS_STATE(EXTENDED_SYS_STATE_DATA {
            landed_state: match self.phase {
                Phase::TakingOff(_) => MavLandedState::MAV_LANDED_STATE_TAKEOFF,
                Phase::Flying => MavLandedState::MAV_LANDED_STATE_IN_AIR,
                Phase::Landing(_) => MavLandedState::MAV_LANDED_STATE_LANDING,
                Phase::Landed => MavLandedState::MAV_LANDED_STATE_ON_GROUND,
            },
            ..Default::default()
        }));
        let remaining = (100.0 * (1.0 - self.t / self.cfg.endurance_s)).clamp(0.0, 100.0);
        self.send(&MavMessage::SYS_STATUS(SYS_STATUS_DATA {
            voltage_battery: (14_000.0 + 2_800.0 * remaining / 100.0) as u16,
            current_battery: 1_800,
            battery_remaining: remaining.round() as i8,
            ..Default::default()
        }));
    }

    fn send_position(&self) {
        let r = self.reported();
        let w = self.wgs(&r);
        self.send(&MavMessage::GLOBAL_POSITION_INT(GLOBAL_POSITION_INT_DATA {
            time_boot_ms: self.time_ms(),
            lat: (w.lat_deg * 1e7).round() as i32,
            lon: (w.lon_deg * 1e7).round() as i32,
            alt: (w.alt_m * 1e3).round() as i32,
            relative_alt: ((w.alt_m - self.home_alt_m()) * 1e3).round() as i32,
            vx: (self.v.y * 100.0) as i16,
            vy: (self.v.x * 100.0) as i16,
            vz: (-self.v.z * 100.0) as i16,
            hdg: ((self.known_heading().to_degrees().rem_euclid(360.0)) * 100.0) as u16,
        }));
        self.send(&MavMessage::ATTITUDE(ATTITUDE_DATA {
            time_boot_ms: self.time_ms(),
            roll: 0.0,
            pitch: 0.0,
            yaw: self.known_heading() as f32,
            ..Default::default()
        }));
    }

    fn send_gps(&self) {
        let w = self.wgs(&self.reported());
        let fix = self.fix_type();
        let fix_type = match fix {
            0 => GpsFixType::GPS_FIX_TYPE_NO_GPS,
            1 => GpsFixType::GPS_FIX_TYPE_NO_FIX,
            2 => GpsFixType::GPS_FIX_TYPE_2D_FIX,
            _ => GpsFixType::GPS_FIX_TYPE_3D_FIX,
        };
        self.send(&MavMessage::GPS_RAW_INT(GPS_RAW_INT_DATA {
            time_usec: (self.t * 1e6) as u64,
            lat: (w.lat_deg * 1e7).round() as i32,
            lon: (w.lon_deg * 1e7).round() as i32,
            alt: (w.alt_m * 1e3).round() as i32,
            eph: 120,
            epv: 180,
            vel: (self.v.xy().norm() * 100.0) as u16,
            cog: 0,
            fix_type,
            satellites_visible: if fix >= 3 { 14 } else { 3 },
        }));
    }

    fn target_from(&self, lat: i32, lon: i32, alt: f32) -> Vector3<f64> {
        let e = self.frame.to_enu(&Wgs84::new(f64::from(lat) / 1e7, f64::from(lon) / 1e7, f64::from(alt)));
        // The controller flies to where its GPS says the target is: true = commanded - GPS error.
        Vector3::new(e.e, e.n, e.u) - (self.gps_bias + self.gps_walk)
    }

    fn ack(&self, command: MavCmd, result: MavResult) {
        self.send(&MavMessage::COMMAND_ACK(COMMAND_ACK_DATA { command, result }));
    }

    fn handle(&mut self, msg: MavMessage) {
        let guided = self.cfg.flavour.is_guided(self.mode());
        match msg {
            // Deprecated but still what many ground stations (and pymavlink's set_mode) send.
            #[allow(deprecated)]
            MavMessage::SET_MODE(m) if !self.pilot_has_it() => self.custom_mode = m.custom_mode,
            MavMessage::SET_POSITION_TARGET_GLOBAL_INT(_) if self.faults.lock().expect("faults").refuse_setpoints => {}
            MavMessage::COMMAND_INT(c)
                if c.command == MavCmd::MAV_CMD_DO_REPOSITION
                    && self.faults.lock().expect("faults").refuse_setpoints =>
            {
                self.ack(c.command, MavResult::MAV_RESULT_DENIED);
            }
            MavMessage::SET_POSITION_TARGET_GLOBAL_INT(sp) if guided => {
                self.target = Some(self.target_from(sp.lat_int, sp.lon_int, sp.alt));
                self.yaw = f64::from(sp.yaw);
            }
            MavMessage::COMMAND_INT(c) if c.command == MavCmd::MAV_CMD_DO_REPOSITION => {
                if guided {
                    self.target = Some(self.target_from(c.x, c.y, c.z));
                    if c.param1 > 0.0 {
                        self.speed_cmd = f64::from(c.param1);
                    }
                    if c.param4.is_finite() {
                        self.yaw = f64::from(c.param4);
                    }
                    self.ack(c.command, MavResult::MAV_RESULT_ACCEPTED);
                } else {
                    self.ack(c.command, MavResult::MAV_RESULT_TEMPORARILY_REJECTED);
                }
            }
            MavMessage::COMMAND_LONG(c) => match c.command {
                MavCmd::MAV_CMD_DO_CHANGE_SPEED => {
                    if c.param2 > 0.0 {
                        self.speed_cmd = f64::from(c.param2);
                    }
                    self.ack(c.command, MavResult::MAV_RESULT_ACCEPTED);
                }
                MavCmd::MAV_CMD_DO_SET_MODE => {
                    if !self.pilot_has_it() {
                        self.custom_mode = match self.cfg.flavour {
                            Flavour::ArduPilot => c.param2 as u32,
                            Flavour::Px4 => ((c.param2 as u32) << 16) | ((c.param3 as u32) << 24),
                        };
                    }
                    self.ack(c.command, MavResult::MAV_RESULT_ACCEPTED);
                }
                MavCmd::MAV_CMD_NAV_LAND => {
                    let result = if self.pilot_has_it() {
                        MavResult::MAV_RESULT_TEMPORARILY_REJECTED
                    } else {
                        if matches!(self.phase, Phase::Flying | Phase::TakingOff(_)) {
                            let here = Vector3::new(self.p.x, self.p.y, self.cfg.ground_m);
                            (self.phase, self.target) = (Phase::Landing(here), None);
                            self.custom_mode = self.cfg.flavour.land_mode();
                        }
                        MavResult::MAV_RESULT_ACCEPTED
                    };
                    self.ack(c.command, result);
                }
                MavCmd::MAV_CMD_COMPONENT_ARM_DISARM => {
                    let fix = self.fix_type();
                    let result = match (c.param1 >= 0.5, self.phase) {
                        // The pre-arm check that fails in the field: no 3D fix.
                        (true, _) if fix < 3 => MavResult::MAV_RESULT_FAILED,
                        (true, _) => {
                            self.armed = true;
                            MavResult::MAV_RESULT_ACCEPTED
                        }
                        (false, Phase::Landed) => {
                            self.armed = false;
                            MavResult::MAV_RESULT_ACCEPTED
                        }
                        // Disarming in the air drops it: refused (without the force code).
                        (false, _) => MavResult::MAV_RESULT_FAILED,
                    };
                    self.ack(c.command, result);
                }
                MavCmd::MAV_CMD_NAV_TAKEOFF => {
                    // ArduCopter takes off only in GUIDED; PX4 from any mode but the pilot's.
                    let may = match self.cfg.flavour {
                        Flavour::ArduPilot => guided,
                        Flavour::Px4 => !self.pilot_has_it(),
                    };
                    let result = if !may {
                        MavResult::MAV_RESULT_TEMPORARILY_REJECTED
                    } else if !(self.armed && self.phase == Phase::Landed && c.param7.is_finite()) {
                        MavResult::MAV_RESULT_FAILED
                    } else {
                        // ArduPilot's param7 is above home, PX4's above mean sea level; each
                        // climbs until its own height estimate (the reported one) says so.
                        let up = match self.cfg.flavour {
                            Flavour::ArduPilot => self.cfg.ground_m + f64::from(c.param7),
                            Flavour::Px4 => f64::from(c.param7) - self.cfg.origin.alt_m,
                        } - self.gps_bias.z;
                        self.phase = Phase::TakingOff(Vector3::new(self.p.x, self.p.y, up));
                        self.target = None;
                        self.custom_mode = self.cfg.flavour.take_off_mode();
                        MavResult::MAV_RESULT_ACCEPTED
                    };
                    self.ack(c.command, result);
                }
                MavCmd::MAV_CMD_IMAGE_START_CAPTURE if self.faults.lock().expect("faults").camera_silent => {}
                MavCmd::MAV_CMD_IMAGE_START_CAPTURE if self.faults.lock().expect("faults").camera_refuses => {
                    self.ack(c.command, MavResult::MAV_RESULT_DENIED);
                }
                MavCmd::MAV_CMD_IMAGE_START_CAPTURE => {
                    self.ack(c.command, MavResult::MAV_RESULT_ACCEPTED);
                    self.capture(if c.param4 >= 1.0 { c.param4 as i32 } else { self.capture_count + 1 });
                }
                _ => self.ack(c.command, MavResult::MAV_RESULT_UNSUPPORTED),
            },
            _ => {}
        }
    }

    fn capture(&mut self, index: i32) {
        self.capture_count = self.capture_count.max(index);
        let e = self.cfg.errors.clone();
        let jitter = Normal::new(0.0, e.gimbal_jitter_deg.to_radians().max(0.0)).expect("sigma >= 0");
        let imu = Normal::new(0.0, e.imu_noise_deg.to_radians().max(0.0)).expect("sigma >= 0");
        let (roll, pitch) = (jitter.sample(&mut self.rng), jitter.sample(&mut self.rng));
        let true_heading = self.yaw + jitter.sample(&mut self.rng);
        let true_pose = CameraPose::nadir(self.p, true_heading, roll, pitch);
        let (kr, kp, kh) = (roll + imu.sample(&mut self.rng), pitch + imu.sample(&mut self.rng), self.known_heading());
        let known = self.reported();
        let known_pose = CameraPose::nadir(known, kh, kr, kp);
        self.captures
            .lock()
            .expect("captures")
            .insert(index, TrueCapture { image_index: index, time_s: self.t, true_pose, known_pose });
        if let Some(out) = self.truth_out.as_mut() {
            let line = TruthLine {
                image_index: index,
                time_s: self.t,
                true_m3x4: true_pose.to_aos_m3x4(),
                known_m3x4: known_pose.to_aos_m3x4(),
            };
            // Written before CAMERA_IMAGE_CAPTURED goes out, so a reader never waits for it.
            let ok = serde_json::to_string(&line).map(|l| writeln!(out, "{l}").and_then(|()| out.flush()));
            if !matches!(ok, Ok(Ok(()))) {
                tracing::error!("cannot append to the truth file");
            }
        }
        let w = self.wgs(&known);
        let fix_ok = self.fix_type() >= 3;
        self.send(&MavMessage::CAMERA_IMAGE_CAPTURED(CAMERA_IMAGE_CAPTURED_DATA {
            time_utc: 0,
            time_boot_ms: self.time_ms(),
            lat: (w.lat_deg * 1e7).round() as i32,
            lon: (w.lon_deg * 1e7).round() as i32,
            alt: (w.alt_m * 1e3).round() as i32,
            relative_alt: ((w.alt_m - self.home_alt_m()) * 1e3).round() as i32,
            q: quaternion(kr, kp, kh),
            image_index: index,
            camera_id: 1,
            capture_result: if fix_ok { MavBool::MAV_BOOL_TRUE } else { MavBool::MAV_BOOL_FALSE },
            ..Default::default()
        }));
    }
}
