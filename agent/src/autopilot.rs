//! The autopilot over MAVLink 2 (`mavlink` crate, ardupilotmega dialect): heartbeats both ways,
//! telemetry in, guided position targets, speed changes and camera triggers out, and the
//! failsafes that make the agent stop commanding when it should.
//!
//! What each autopilot needs (the agent detects which from the HEARTBEAT's `autopilot` field):
//!
//! | | ArduPilot (Copter) | PX4 |
//! |---|---|---|
//! | guided mode | `custom_mode` 4 (GUIDED) | main mode 6 (OFFBOARD), or 4/3 (AUTO.LOITER) for repositions |
//! | position target | SET_POSITION_TARGET_GLOBAL_INT (frame GLOBAL_INT, AMSL) | MAV_CMD_DO_REPOSITION (COMMAND_INT, param1 = speed) |
//! | speed | MAV_CMD_DO_CHANGE_SPEED (param1 1 = ground speed) | param1 of DO_REPOSITION |
//! | setpoint stream | resent at 4 Hz (harmless) | resent at 4 Hz (OFFBOARD drops out below 2 Hz) |
//! | camera | MAV_CMD_IMAGE_START_CAPTURE, one image, param4 = sequence; CAMERA_IMAGE_CAPTURED back | same |
//! | take-off | GUIDED, MAV_CMD_COMPONENT_ARM_DISARM, MAV_CMD_NAV_TAKEOFF (param7 above home) | arm, NAV_TAKEOFF (param7 AMSL): AUTO.TAKEOFF, then AUTO.LOITER |
//! | landing at home | MAV_CMD_NAV_LAND (COMMAND_LONG): LAND mode (`custom_mode` 9) | same: AUTO.LAND (main 4, sub 6) |
//! | telemetry used | HEARTBEAT (mode, armed), GLOBAL_POSITION_INT, ATTITUDE, GPS_RAW_INT, SYS_STATUS, EXTENDED_SYS_STATE (landed state) | same |
//!
//! Failsafes: no HEARTBEAT for `heartbeat_timeout` stops the setpoint stream and makes
//! [`Autopilot::health`] report it; a mode other than guided means the pilot took over and the
//! agent yields (sends nothing until guided again); a GPS fix worse than 3D marks captures as
//! unusable.

use anyhow::{Context, Result, bail};
use mavlink::dialects::ardupilotmega::{
    COMMAND_INT_DATA, COMMAND_LONG_DATA, HEARTBEAT_DATA, MavAutopilot, MavCmd, MavComponent, MavFrame, MavLandedState,
    MavMessage, MavModeFlag, MavResult, MavState, MavType, PositionTargetTypemask, SET_POSITION_TARGET_GLOBAL_INT_DATA,
};
use mavlink::{MavConnection, MavHeader, MavlinkVersion};
use proto::geo::Wgs84;
use std::sync::atomic::{AtomicBool, AtomicU32, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// ArduCopter's GUIDED `custom_mode`.
pub const ARDUPILOT_GUIDED: u32 = 4;
/// PX4 main modes live in bits 16..24 of `custom_mode`, sub modes in 24..32.
pub const PX4_MAIN_AUTO: u32 = 4;
pub const PX4_MAIN_OFFBOARD: u32 = 6;
pub const PX4_SUB_AUTO_LOITER: u32 = 3;
/// How long a command that changes the flight (a landing, arming, a take-off) waits for the
/// autopilot's answer, its COMMAND_ACK (wall time).
pub const ACK_WAIT: Duration = Duration::from_secs(3);

/// What the autopilot answered to a command.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Answer {
    /// ACCEPTED or IN_PROGRESS.
    Accepted,
    /// Any other MAV_RESULT.
    Refused(u8),
    /// No COMMAND_ACK within [`ACK_WAIT`].
    Silent,
}

/// ArduCopter's LAND and PX4's AUTO.LAND sub mode: what MAV_CMD_NAV_LAND switches to.
pub const ARDUPILOT_LAND: u32 = 9;
pub const PX4_SUB_AUTO_LAND: u32 = 6;
/// PX4's AUTO.TAKEOFF sub mode: what MAV_CMD_NAV_TAKEOFF switches to (ArduCopter climbs in GUIDED).
pub const PX4_SUB_AUTO_TAKEOFF: u32 = 2;

/// The autopilot firmware family, from its heartbeat.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum Flavour {
    ArduPilot,
    Px4,
}

impl Flavour {
    pub fn autopilot(self) -> MavAutopilot {
        match self {
            Flavour::ArduPilot => MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
            Flavour::Px4 => MavAutopilot::MAV_AUTOPILOT_PX4,
        }
    }

    fn from_autopilot(a: MavAutopilot) -> Option<Flavour> {
        match a {
            MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA => Some(Flavour::ArduPilot),
            MavAutopilot::MAV_AUTOPILOT_PX4 => Some(Flavour::Px4),
            _ => None,
        }
    }

    /// The `custom_mode` the agent commands in.
    pub fn guided_mode(self) -> u32 {
        match self {
            Flavour::ArduPilot => ARDUPILOT_GUIDED,
            Flavour::Px4 => PX4_MAIN_OFFBOARD << 16,
        }
    }

    /// The `custom_mode` of the autopilot's own landing.
    pub fn land_mode(self) -> u32 {
        match self {
            Flavour::ArduPilot => ARDUPILOT_LAND,
            Flavour::Px4 => (PX4_MAIN_AUTO << 16) | (PX4_SUB_AUTO_LAND << 24),
        }
    }

    /// The `custom_mode` the vehicle climbs in after MAV_CMD_NAV_TAKEOFF.
    pub fn take_off_mode(self) -> u32 {
        match self {
            Flavour::ArduPilot => ARDUPILOT_GUIDED,
            Flavour::Px4 => (PX4_MAIN_AUTO << 16) | (PX4_SUB_AUTO_TAKEOFF << 24),
        }
    }

    /// Whether `custom_mode` lets a companion computer command positions.
    pub fn is_guided(self, custom_mode: u32) -> bool {
        match self {
            Flavour::ArduPilot => custom_mode == ARDUPILOT_GUIDED,
            Flavour::Px4 => {
                let (main, sub) = ((custom_mode >> 16) & 0xff, (custom_mode >> 24) & 0xff);
                main == PX4_MAIN_OFFBOARD || (main == PX4_MAIN_AUTO && sub == PX4_SUB_AUTO_LOITER)
            }
        }
    }
}

/// Position and velocity as GLOBAL_POSITION_INT gives them.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Position {
    pub time_boot_ms: u32,
    /// Altitude above mean sea level.
    pub wgs84: Wgs84,
    pub relative_alt_m: f64,
    /// North, east, down, m/s.
    pub velocity_ned: [f64; 3],
}

/// One camera capture the autopilot reported (CAMERA_IMAGE_CAPTURED).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Capture {
    pub image_index: i32,
    pub time_boot_ms: u32,
    pub wgs84: Wgs84,
    /// Camera attitude quaternion (w, x, y, z), NED.
    pub q: [f32; 4],
    /// The GPS fix was 3D or better when it was taken.
    pub fix_ok: bool,
    pub ok: bool,
}

impl Capture {
    /// Roll, pitch, yaw (radians, yaw clockwise from north) of the quaternion.
    pub fn euler(&self) -> (f64, f64, f64) {
        let [w, x, y, z] = self.q.map(f64::from);
        let roll = (2.0 * (w * x + y * z)).atan2(1.0 - 2.0 * (x * x + y * y));
        let pitch = (2.0 * (w * y - z * x)).clamp(-1.0, 1.0).asin();
        let yaw = (2.0 * (w * z + x * y)).atan2(1.0 - 2.0 * (y * y + z * z));
        (roll, pitch, yaw)
    }
}

/// The quaternion (w, x, y, z) of roll, pitch, yaw (ZYX order, NED).
pub fn quaternion(roll: f64, pitch: f64, yaw: f64) -> [f32; 4] {
    let (sr, cr) = (roll / 2.0).sin_cos();
    let (sp, cp) = (pitch / 2.0).sin_cos();
    let (sy, cy) = (yaw / 2.0).sin_cos();
    [
        (cr * cp * cy + sr * sp * sy) as f32,
        (sr * cp * cy - cr * sp * sy) as f32,
        (cr * sp * cy + sr * cp * sy) as f32,
        (cr * cp * sy - sr * sp * cy) as f32,
    ]
}

/// What the agent knows of the vehicle.
#[derive(Debug, Clone, Default)]
pub struct VehicleState {
    pub last_heartbeat: Option<Instant>,
    pub flavour: Option<Flavour>,
    pub system_id: u8,
    pub component_id: u8,
    pub custom_mode: u32,
    pub armed: bool,
    pub position: Option<Position>,
    /// Roll, pitch, yaw in radians.
    pub attitude: Option<[f64; 3]>,
    /// GPS_RAW_INT fix type (3 = 3D).
    pub fix_type: u8,
    pub battery_pct: Option<u8>,
    /// EXTENDED_SYS_STATE's MAV_LANDED_STATE (1 on the ground, 2 in the air, 4 landing).
    pub landed_state: Option<u8>,
    pub captures: Vec<Capture>,
    /// (number, command id, MAV_RESULT) of the last [`ACKS_KEPT`] COMMAND_ACKs, numbered from
    /// 1 in the order they came. Bounded: PX4 answers every DO_REPOSITION of the 4 Hz stream,
    /// and the state is copied at every look.
    pub acks: Vec<(u64, u32, u8)>,
    /// How many COMMAND_ACKs came in all (the last one's number).
    pub acks_total: u64,
    pub messages: u64,
}

/// How many of the last COMMAND_ACKs [`VehicleState::acks`] keeps.
pub const ACKS_KEPT: usize = 32;

/// Whether the agent may command the vehicle now.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Health {
    Ok,
    /// No heartbeat yet.
    Waiting,
    /// The last heartbeat is this old: stop commanding and report.
    HeartbeatLost(Duration),
    /// The pilot (or a failsafe of the autopilot) took the vehicle out of guided mode.
    NotGuided {
        custom_mode: u32,
    },
    /// GPS fix worse than 3D: frames are not used.
    NoFix,
}

/// How to reach the autopilot.
#[derive(Debug, Clone)]
pub struct AutopilotConfig {
    /// A MAVLink address: `udpin:0.0.0.0:14550`, `udpout:127.0.0.1:14551`, `tcpout:127.0.0.1:5760`,
    /// or `serial:/dev/ttyACM0:57600`.
    pub address: String,
    pub heartbeat_timeout: Duration,
    /// Our system and component ids (the autopilot's system, MAV_COMP_ID_ONBOARD_COMPUTER).
    pub system_id: u8,
    pub component_id: u8,
}

impl AutopilotConfig {
    pub fn new(address: &str) -> AutopilotConfig {
        AutopilotConfig {
            address: address.to_string(),
            heartbeat_timeout: Duration::from_secs(3),
            system_id: 1,
            component_id: MavComponent::MAV_COMP_ID_ONBOARD_COMPUTER as u8,
        }
    }
}

type Conn = mavlink::Connection<MavMessage>;

/// A target the agent wants the vehicle at.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Setpoint {
    target: Wgs84,
    speed_mps: f64,
    yaw: f64,
}

/// A live MAVLink session with the autopilot; threads receive telemetry and send heartbeats and
/// the setpoint stream until dropped.
pub struct Autopilot {
    conn: Arc<Conn>,
    state: Arc<Mutex<VehicleState>>,
    setpoint: Arc<Mutex<Option<Setpoint>>>,
    stop: Arc<AtomicBool>,
    capture_seq: AtomicU32,
    cfg: AutopilotConfig,
    threads: Vec<JoinHandle<()>>,
}

impl std::fmt::Debug for Autopilot {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Autopilot").field("address", &self.cfg.address).finish_non_exhaustive()
    }
}

/// Opens a MAVLink 2 connection with a read timeout, so receive threads can stop.
pub fn open(address: &str, read_timeout: Duration) -> Result<Conn> {
    let mut conn: Conn = match address.strip_prefix("udpin:") {
        Some(addr) => {
            let sock = std::net::UdpSocket::bind(addr).with_context(|| format!("cannot bind MAVLink {address}"))?;
            sock.set_read_timeout(Some(read_timeout))?;
            mavlink::Connectable::connect(&mavlink::UdpConfig::from_socket(sock, mavlink::UdpMode::Udpin)?)?
        }
        None => match address.strip_prefix("udpout:") {
            Some(addr) => {
                let sock = std::net::UdpSocket::bind("0.0.0.0:0")?;
                sock.connect(addr).with_context(|| format!("cannot reach MAVLink {address}"))?;
                sock.set_read_timeout(Some(read_timeout))?;
                mavlink::Connectable::connect(&mavlink::UdpConfig::from_socket(sock, mavlink::UdpMode::Udpout)?)?
            }
            None => mavlink::connect::<MavMessage>(address).with_context(|| {
                format!("cannot open MAVLink {address} (expected udpin:, udpout:, tcpout:, tcpin: or serial:)")
            })?,
        },
    };
    conn.set_protocol_version(MavlinkVersion::V2);
    Ok(conn)
}

/// The address a `udpin:` connection bound (port 0 picks one).
pub fn bind_udp(addr: &str, read_timeout: Duration) -> Result<(Conn, std::net::SocketAddr)> {
    let sock = std::net::UdpSocket::bind(addr).with_context(|| format!("cannot bind {addr}"))?;
    sock.set_read_timeout(Some(read_timeout))?;
    let local = sock.local_addr()?;
    let mut conn: Conn =
        mavlink::Connectable::connect(&mavlink::UdpConfig::from_socket(sock, mavlink::UdpMode::Udpin)?)?;
    conn.set_protocol_version(MavlinkVersion::V2);
    Ok((conn, local))
}

fn is_timeout(e: &mavlink::error::MessageReadError) -> bool {
    matches!(e, mavlink::error::MessageReadError::Io(io)
        if matches!(io.kind(), std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut))
}

impl Autopilot {
    pub fn connect(cfg: AutopilotConfig) -> Result<Autopilot> {
        let conn = Arc::new(open(&cfg.address, Duration::from_millis(100))?);
        let state = Arc::new(Mutex::new(VehicleState::default()));
        let setpoint = Arc::new(Mutex::new(None));
        let stop = Arc::new(AtomicBool::new(false));
        let header = MavHeader { system_id: u32::from(cfg.system_id), component_id: cfg.component_id, sequence: 0 };
        let rx = {
            let (conn, state, stop) = (conn.clone(), state.clone(), stop.clone());
            std::thread::Builder::new().name("mavlink-rx".into()).spawn(move || {
                while !stop.load(Ordering::Relaxed) {
                    match conn.recv() {
                        Ok((h, msg)) => absorb(&mut state.lock().expect("state lock"), h, msg),
                        Err(e) if is_timeout(&e) => {}
                        // A malformed datagram or an unknown message: keep listening.
                        Err(e) => tracing::debug!("mavlink receive: {e}"),
                    }
                }
            })?
        };
        let tx = {
            let (conn, state, setpoint, stop) = (conn.clone(), state.clone(), setpoint.clone(), stop.clone());
            let timeout = cfg.heartbeat_timeout;
            std::thread::Builder::new().name("mavlink-tx".into()).spawn(move || {
                let mut tick = 0u64;
                while !stop.load(Ordering::Relaxed) {
                    if tick.is_multiple_of(4) {
                        let _ = conn.send(&header, &MavMessage::HEARTBEAT(companion_heartbeat()));
                    }
                    let st = state.lock().expect("state lock").clone();
                    if matches!(health_of(&st, timeout), Health::Ok | Health::NoFix)
                        && let Some(sp) = *setpoint.lock().expect("setpoint lock")
                    {
                        let _ = send_setpoint(&conn, &header, &st, &sp);
                    }
                    tick += 1;
                    std::thread::sleep(Duration::from_millis(250));
                }
            })?
        };
        Ok(Autopilot { conn, state, setpoint, stop, capture_seq: AtomicU32::new(0), cfg, threads: vec![rx, tx] })
    }

    fn header(&self) -> MavHeader {
        MavHeader { system_id: u32::from(self.cfg.system_id), component_id: self.cfg.component_id, sequence: 0 }
    }

    pub fn state(&self) -> VehicleState {
        self.state.lock().expect("state lock").clone()
    }

    pub fn health(&self) -> Health {
        health_of(&self.state.lock().expect("state lock"), self.cfg.heartbeat_timeout)
    }

    /// Waits (wall time) for a heartbeat, a position, guided mode and a 3D fix.
    pub fn wait_ready(&self, timeout: Duration) -> Result<()> {
        self.wait_health(timeout, |h| h == Health::Ok)
    }

    /// Waits (wall time) for a heartbeat, a position and guided mode; a missing GPS fix does not
    /// hold the mission back (its frames are simply not used).
    pub fn wait_connected(&self, timeout: Duration) -> Result<()> {
        self.wait_health(timeout, |h| matches!(h, Health::Ok | Health::NoFix))
    }

    /// Waits (wall time) for a heartbeat and a position, in any mode: a vehicle on the ground
    /// may be in any mode before [`Autopilot::take_off`].
    pub fn wait_heard(&self, timeout: Duration) -> Result<()> {
        self.wait_health(timeout, |h| !matches!(h, Health::Waiting | Health::HeartbeatLost(_)))
    }

    fn wait_health(&self, timeout: Duration, good: impl Fn(Health) -> bool) -> Result<()> {
        let t0 = Instant::now();
        loop {
            let h = self.health();
            if good(h) && self.state().position.is_some() {
                return Ok(());
            }
            if t0.elapsed() > timeout {
                bail!("autopilot at {} not ready after {:?}: {h:?}", self.cfg.address, timeout);
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// Asks for guided mode (MAV_CMD_DO_SET_MODE: ArduPilot's custom mode in param2; PX4's
    /// main mode in param2 and sub mode in param3).
    pub fn request_guided(&self) -> Result<()> {
        let st = self.state();
        let flavour = st.flavour.context("no autopilot heartbeat yet")?;
        let mode = flavour.guided_mode();
        let (p2, p3) = match flavour {
            Flavour::ArduPilot => (mode as f32, 0.0),
            Flavour::Px4 => (((mode >> 16) & 0xff) as f32, ((mode >> 24) & 0xff) as f32),
        };
        let custom = MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED.bits() as f32;
        self.command_long(&st, MavCmd::MAV_CMD_DO_SET_MODE, [custom, p2, p3, 0.0, 0.0, 0.0, 0.0])
    }

    /// Flies to `target` (AMSL) at `speed_mps`; the setpoint is resent at 4 Hz while healthy.
    /// Refuses (and sends nothing) without a heartbeat or outside guided mode.
    pub fn goto(&self, target: Wgs84, speed_mps: f64) -> Result<()> {
        let st = self.state();
        let h = health_of(&st, self.cfg.heartbeat_timeout);
        // Without a 3D fix the autopilot still navigates on its estimate (and runs its own
        // failsafe); only the frames are unusable.
        if !matches!(h, Health::Ok | Health::NoFix) {
            bail!("not commanding the vehicle: {h:?}");
        }
        let sp = Setpoint { target, speed_mps, yaw: 0.0 };
        if st.flavour == Some(Flavour::ArduPilot) {
            self.command_long(&st, MavCmd::MAV_CMD_DO_CHANGE_SPEED, [1.0, speed_mps as f32, -1.0, 0.0, 0.0, 0.0, 0.0])?;
        }
        send_setpoint(&self.conn, &self.header(), &st, &sp)?;
        *self.setpoint.lock().expect("setpoint lock") = Some(sp);
        Ok(())
    }

    /// Stops the setpoint stream (the autopilot holds where it is).
    pub fn release(&self) {
        *self.setpoint.lock().expect("setpoint lock") = None;
    }

    /// Lands where the vehicle is: the setpoint stream stops and MAV_CMD_NAV_LAND goes out (the
    /// autopilot's own landing: ArduPilot's LAND mode, PX4's AUTO.LAND; NaN for "here" and the
    /// heading held). Refuses without a heartbeat; an error if the autopilot refuses it (its
    /// COMMAND_ACK, waited for up to [`ACK_WAIT`]; without one the landing is watched all
    /// the same, [`Autopilot::landed`]).
    pub fn land(&self) -> Result<()> {
        let st = self.state();
        self.heard(&st)?;
        self.release();
        let here = f32::NAN;
        match self.command_answered(&st, MavCmd::MAV_CMD_NAV_LAND, [0.0, 0.0, 0.0, here, here, here, here])? {
            Answer::Accepted => {}
            Answer::Refused(r) => bail!("the autopilot refused to land (MAV_RESULT {r})"),
            Answer::Silent => {
                tracing::warn!(
                    "no answer to MAV_CMD_NAV_LAND within {ACK_WAIT:?}; watching for the landing all the same"
                )
            }
        }
        Ok(())
    }

    /// Arms the vehicle on the ground and starts its climb to `agl_m` above where it stands:
    /// guided mode (ArduPilot takes off only in GUIDED), MAV_CMD_COMPONENT_ARM_DISARM, then
    /// MAV_CMD_NAV_TAKEOFF, whose altitude ArduPilot reads above home and PX4 above mean sea
    /// level (PX4 climbs in AUTO.TAKEOFF and then holds in AUTO.LOITER, where repositions are
    /// taken). Each step waits for the autopilot's answer ([`ACK_WAIT`]): a refusal is an error
    /// naming the step, as is the missing 3D fix that every autopilot's pre-arm check wants.
    /// Returns once the climb is commanded; the caller watches it
    /// ([`VehicleState::position`]'s `relative_alt_m`).
    pub fn take_off(&self, agl_m: f64) -> Result<()> {
        let st = self.state();
        self.heard(&st)?;
        let flavour = st.flavour.context("no autopilot heartbeat yet")?;
        let p = st.position.context("no position from the autopilot: not taking off")?;
        if st.fix_type < 3 {
            bail!("no 3D GPS fix (fix type {}): not taking off", st.fix_type);
        }
        anyhow::ensure!(agl_m.is_finite() && agl_m > 0.0, "take-off height {agl_m} m must be > 0");
        if flavour == Flavour::ArduPilot && !flavour.is_guided(st.custom_mode) {
            self.request_guided()?;
            let t0 = Instant::now();
            while !flavour.is_guided(self.state().custom_mode) {
                anyhow::ensure!(t0.elapsed() < ACK_WAIT, "the autopilot did not switch to GUIDED for the take-off");
                std::thread::sleep(Duration::from_millis(20));
            }
        }
        if !st.armed {
            match self.command_answered(
                &st,
                MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
                [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
            )? {
                Answer::Accepted => {}
                Answer::Refused(r) => {
                    bail!("the autopilot refused to arm (MAV_RESULT {r}): see its pre-arm checks")
                }
                // Some autopilots do not answer; the heartbeat says whether it armed.
                Answer::Silent if self.state().armed => {}
                Answer::Silent => bail!("no answer to the arming command within {ACK_WAIT:?}, and not armed"),
            }
        }
        let alt = match flavour {
            Flavour::ArduPilot => agl_m,
            // Home's altitude is where it stands: AMSL less the height above home.
            Flavour::Px4 => p.wgs84.alt_m - p.relative_alt_m + agl_m,
        } as f32;
        let nan = f32::NAN;
        match self.command_answered(&st, MavCmd::MAV_CMD_NAV_TAKEOFF, [0.0, 0.0, 0.0, nan, nan, nan, alt])? {
            Answer::Accepted => Ok(()),
            Answer::Refused(r) => bail!("the autopilot refused to take off (MAV_RESULT {r})"),
            Answer::Silent => {
                tracing::warn!("no answer to MAV_CMD_NAV_TAKEOFF within {ACK_WAIT:?}; watching for the climb");
                Ok(())
            }
        }
    }

    /// An error without a live heartbeat: nothing may be commanded then.
    fn heard(&self, st: &VehicleState) -> Result<()> {
        match health_of(st, self.cfg.heartbeat_timeout) {
            h @ (Health::Waiting | Health::HeartbeatLost(_)) => bail!("not commanding the vehicle: {h:?}"),
            _ => Ok(()),
        }
    }

    /// Sends `command` and waits up to [`ACK_WAIT`] for its COMMAND_ACK.
    fn command_answered(&self, st: &VehicleState, command: MavCmd, p: [f32; 7]) -> Result<Answer> {
        let seen = self.state().acks_total;
        self.command_long(st, command, p)?;
        let t0 = Instant::now();
        while t0.elapsed() < ACK_WAIT {
            let st = self.state();
            let answer = st.acks.iter().rev().take_while(|a| a.0 > seen).find(|a| a.1 == command as u32).map(|a| a.2);
            match answer {
                Some(r)
                    if r == MavResult::MAV_RESULT_ACCEPTED as u8 || r == MavResult::MAV_RESULT_IN_PROGRESS as u8 =>
                {
                    return Ok(Answer::Accepted);
                }
                Some(r) => return Ok(Answer::Refused(r)),
                None => std::thread::sleep(Duration::from_millis(20)),
            }
        }
        Ok(Answer::Silent)
    }

    /// Whether the vehicle is on the ground: its landed state says so, or it disarmed (both
    /// autopilots disarm a little after touching down; not every one sends EXTENDED_SYS_STATE).
    pub fn landed(&self) -> bool {
        let st = self.state();
        st.landed_state == Some(MavLandedState::MAV_LANDED_STATE_ON_GROUND as u8)
            || (st.last_heartbeat.is_some() && !st.armed)
    }

    /// How many COMMAND_ACKs came so far: a mark for [`Autopilot::refusals`].
    pub fn acks_seen(&self) -> u64 {
        self.state().acks_total
    }

    /// The autopilot's answers to `command` since the mark `since` ([`Autopilot::acks_seen`]),
    /// if the newest is a refusal: how many refusals in a row end them, and the newest's
    /// MAV_RESULT. `None` without an answer, or when the newest is ACCEPTED or IN_PROGRESS.
    pub fn refusals(&self, since: u64, command: MavCmd) -> Option<(usize, u8)> {
        let st = self.state.lock().expect("state lock");
        let refused = |r: u8| r != MavResult::MAV_RESULT_ACCEPTED as u8 && r != MavResult::MAV_RESULT_IN_PROGRESS as u8;
        let mut answers = st.acks.iter().rev().take_while(|a| a.0 > since).filter(|a| a.1 == command as u32);
        let newest = answers.next()?.2;
        refused(newest).then(|| (1 + answers.take_while(|a| refused(a.2)).count(), newest))
    }

    /// Triggers one image; returns the sequence number CAMERA_IMAGE_CAPTURED will carry.
    pub fn trigger(&self) -> Result<i32> {
        let st = self.state();
        let seq = self.capture_seq.fetch_add(1, Ordering::Relaxed) + 1;
        self.command_long(&st, MavCmd::MAV_CMD_IMAGE_START_CAPTURE, [0.0, 0.0, 1.0, seq as f32, 0.0, 0.0, 0.0])?;
        Ok(seq as i32)
    }

    /// Takes the captures received so far.
    pub fn take_captures(&self) -> Vec<Capture> {
        std::mem::take(&mut self.state.lock().expect("state lock").captures)
    }

    fn command_long(&self, st: &VehicleState, command: MavCmd, p: [f32; 7]) -> Result<()> {
        let msg = MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
            param1: p[0],
            param2: p[1],
            param3: p[2],
            param4: p[3],
            param5: p[4],
            param6: p[5],
            param7: p[6],
            command,
            target_system: st.system_id,
            target_component: st.component_id,
            confirmation: 0,
        });
        self.conn.send(&self.header(), &msg)?;
        Ok(())
    }
}

impl Drop for Autopilot {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
    }
}

fn companion_heartbeat() -> HEARTBEAT_DATA {
    HEARTBEAT_DATA {
        custom_mode: 0,
        mavtype: MavType::MAV_TYPE_ONBOARD_CONTROLLER,
        autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
        base_mode: MavModeFlag::empty(),
        system_status: MavState::MAV_STATE_ACTIVE,
        mavlink_version: 3,
    }
}

fn health_of(st: &VehicleState, timeout: Duration) -> Health {
    let Some(hb) = st.last_heartbeat else { return Health::Waiting };
    let age = hb.elapsed();
    if age > timeout {
        return Health::HeartbeatLost(age);
    }
    match st.flavour {
        Some(f) if f.is_guided(st.custom_mode) => {}
        _ => return Health::NotGuided { custom_mode: st.custom_mode },
    }
    if st.fix_type < 3 {
        return Health::NoFix;
    }
    Health::Ok
}

fn send_setpoint(conn: &Conn, header: &MavHeader, st: &VehicleState, sp: &Setpoint) -> Result<()> {
    let lat = (sp.target.lat_deg * 1e7).round() as i32;
    let lon = (sp.target.lon_deg * 1e7).round() as i32;
    let msg = match st.flavour {
        Some(Flavour::Px4) => MavMessage::COMMAND_INT(COMMAND_INT_DATA {
            param1: sp.speed_mps as f32,
            param2: 0.0,
            param3: 0.0,
            param4: sp.yaw as f32,
            x: lat,
            y: lon,
            z: sp.target.alt_m as f32,
            command: MavCmd::MAV_CMD_DO_REPOSITION,
            target_system: st.system_id,
            target_component: st.component_id,
            frame: MavFrame::MAV_FRAME_GLOBAL,
            current: 0,
            autocontinue: 0,
        }),
        _ => MavMessage::SET_POSITION_TARGET_GLOBAL_INT(SET_POSITION_TARGET_GLOBAL_INT_DATA {
            time_boot_ms: st.position.map_or(0, |p| p.time_boot_ms),
            lat_int: lat,
            lon_int: lon,
            alt: sp.target.alt_m as f32,
            yaw: sp.yaw as f32,
            type_mask: PositionTargetTypemask::POSITION_TARGET_TYPEMASK_VX_IGNORE
                | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_VY_IGNORE
                | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_VZ_IGNORE
                | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_AX_IGNORE
                | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_AY_IGNORE
                | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_AZ_IGNORE
                | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE,
            target_system: st.system_id,
            target_component: st.component_id,
            coordinate_frame: MavFrame::MAV_FRAME_GLOBAL,
            ..Default::default()
        }),
    };
    conn.send(header, &msg)?;
    Ok(())
}

/// Folds one received message into the state.
fn absorb(st: &mut VehicleState, h: MavHeader, msg: MavMessage) {
    st.messages += 1;
    match msg {
        MavMessage::HEARTBEAT(hb) => {
            // Only the autopilot's heartbeat counts (cameras, gimbals and GCSs send theirs too).
            let Some(flavour) = Flavour::from_autopilot(hb.autopilot) else { return };
            st.last_heartbeat = Some(Instant::now());
            st.flavour = Some(flavour);
            st.system_id = h.system_id as u8;
            st.component_id = h.component_id;
            st.custom_mode = hb.custom_mode;
            st.armed = hb.base_mode.contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED);
        }
        MavMessage::GLOBAL_POSITION_INT(p) => {
            st.position = Some(Position {
                time_boot_ms: p.time_boot_ms,
                wgs84: Wgs84::new(f64::from(p.lat) / 1e7, f64::from(p.lon) / 1e7, f64::from(p.alt) / 1e3),
                relative_alt_m: f64::from(p.relative_alt) / 1e3,
                velocity_ned: [f64::from(p.vx) / 100.0, f64::from(p.vy) / 100.0, f64::from(p.vz) / 100.0],
            });
        }
        MavMessage::ATTITUDE(a) => st.attitude = Some([f64::from(a.roll), f64::from(a.pitch), f64::from(a.yaw)]),
        MavMessage::GPS_RAW_INT(g) => st.fix_type = g.fix_type as u8,
        MavMessage::SYS_STATUS(s) => st.battery_pct = u8::try_from(s.battery_remaining).ok(),
        MavMessage::EXTENDED_SYS_STATE(e) => st.landed_state = Some(e.landed_state as u8),
        MavMessage::COMMAND_ACK(a) => {
            st.acks_total += 1;
            st.acks.push((st.acks_total, a.command as u32, a.result as u8));
            if st.acks.len() > ACKS_KEPT {
                st.acks.remove(0);
            }
        }
        MavMessage::CAMERA_IMAGE_CAPTURED(c) => st.captures.push(Capture {
            image_index: c.image_index,
            time_boot_ms: c.time_boot_ms,
            wgs84: Wgs84::new(f64::from(c.lat) / 1e7, f64::from(c.lon) / 1e7, f64::from(c.alt) / 1e3),
            q: c.q,
            fix_ok: st.fix_type >= 3,
            ok: c.capture_result == mavlink::dialects::ardupilotmega::MavBool::MAV_BOOL_TRUE,
        }),
        _ => {}
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn guided_modes_per_flavour() {
        assert!(Flavour::ArduPilot.is_guided(4));
        assert!(!Flavour::ArduPilot.is_guided(5)); // LOITER: the pilot has it
        assert!(Flavour::Px4.is_guided(Flavour::Px4.guided_mode()));
        assert!(Flavour::Px4.is_guided((PX4_MAIN_AUTO << 16) | (PX4_SUB_AUTO_LOITER << 24)));
        assert!(!Flavour::Px4.is_guided(2 << 16)); // ALTCTL
    }

    #[test]
    fn quaternion_round_trips_euler() {
        let q = quaternion(0.01, -0.02, 2.5);
        let c =
            Capture { image_index: 1, time_boot_ms: 0, wgs84: Wgs84::new(0.0, 0.0, 0.0), q, fix_ok: true, ok: true };
        let (r, p, y) = c.euler();
        assert!((r - 0.01).abs() < 1e-5 && (p + 0.02).abs() < 1e-5 && (y - 2.5).abs() < 1e-5, "{r} {p} {y}");
    }

    #[test]
    fn the_acks_kept_are_bounded_and_numbered() {
        use mavlink::dialects::ardupilotmega::COMMAND_ACK_DATA;
        let mut st = VehicleState::default();
        let h = MavHeader { system_id: 1, component_id: 1, sequence: 0 };
        for k in 0..100u32 {
            let command = if k == 99 { MavCmd::MAV_CMD_NAV_LAND } else { MavCmd::MAV_CMD_DO_REPOSITION };
            let result = MavResult::MAV_RESULT_ACCEPTED;
            absorb(&mut st, h, MavMessage::COMMAND_ACK(COMMAND_ACK_DATA { command, result }));
        }
        assert_eq!((st.acks.len(), st.acks_total), (ACKS_KEPT, 100));
        assert_eq!(st.acks.first().unwrap().0, 100 - ACKS_KEPT as u64 + 1);
        assert_eq!(
            *st.acks.last().unwrap(),
            (100, MavCmd::MAV_CMD_NAV_LAND as u32, MavResult::MAV_RESULT_ACCEPTED as u8)
        );
    }

    #[test]
    fn health_follows_heartbeat_mode_and_fix() {
        let mut st = VehicleState::default();
        let t = Duration::from_secs(3);
        assert_eq!(health_of(&st, t), Health::Waiting);
        st.last_heartbeat = Some(Instant::now());
        st.flavour = Some(Flavour::ArduPilot);
        st.custom_mode = 5;
        assert!(matches!(health_of(&st, t), Health::NotGuided { custom_mode: 5 }));
        st.custom_mode = 4;
        assert_eq!(health_of(&st, t), Health::NoFix);
        st.fix_type = 3;
        assert_eq!(health_of(&st, t), Health::Ok);
        st.last_heartbeat = Instant::now().checked_sub(Duration::from_secs(4));
        assert!(matches!(health_of(&st, t), Health::HeartbeatLost(_)));
    }
}
