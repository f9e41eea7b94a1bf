//! The mission file of `aos-agent fly` (TOML). Unknown keys are errors, so a typo never falls
//! back to a default silently. `aos-agent fly --example` prints a documented one.

use crate::mission::SearchConfig;
use crate::preprocess::{CameraModel, Normalise};
use anyhow::{Context, Result, bail};
use proto::geo::Wgs84;
use proto::grid::{CellPriors, GridSpec};
use serde::Deserialize;
use std::path::{Path, PathBuf};

pub const EXAMPLE: &str = r#"# aos-agent mission file. Units: metres, degrees, seconds.
# Before a flight: aos-agent fly --check --config THIS_FILE (the checklist; nothing moves).
[mission]
origin = [48.3328, 14.3302, 300.0]   # latitude, longitude, altitude (m AMSL) of the mission frame
drone = 1                            # this drone's id within the mission
out = "flight"                       # integrals, windows.json, flight.json, packets.hex
# key = "..."                        # 64 hex digits, else the AOS_MISSION_KEY environment variable

[grid]
origin = [-45.0, -45.0]              # south-west corner, mission east/north metres
cell_size = 30.0
rows = 3
cols = 3
# priors = [1, 1, 1, 1, 5, 1, 1, 1, 1]  # one weight per cell, row by row from the south-west

[search]                             # the planner (defaults: the paper, but for `resampling`)
mode = "adaptive"                    # predefined | adaptive | bayesian
weak = 0.05
confirm = 0.10
resampling = "valued"                # immediate (the paper: right after the scan) | valued
value_ref = 0.25                     # valued: the confidence at which a candidate is worth its cell
pod = 0.7                            # bayesian: probability that one scan finds a person in its cell
resample_length_m = 20.0             # a re-sample's aperture, centred on the candidate
stop_after_confirmed = 1             # 0 = search on until covered or out of path
budget_m = 5000.0
scan_speed_mps = 1.0
transit_speed_mps = 3.0

[flight]
altitude_agl_m = 35.0
frame_spacing_m = 1.0
battery_reserve_pct = 20               # left after the flight home: the search ends (mid-scan if need be) at
                                     # this plus what the way home costs at the drain measured in flight
max_range_m = 3000.0                 # a search area reaching farther from the drone is refused at the start
# time_limit_s = 1200.0             # mission time at which the search ends and the drone flies home
evidence_px = 96                     # crops per confirmed finding: 96 about 330-390 packets (registers
                                     # best under dense canopy), 64 about 150-180 (the least at which the
                                     # ground finds the canopy's pixels), 32 about 45-55 (Iridium SBD)
take_off = false                     # true: a vehicle on the ground is armed and climbs to altitude_agl_m
                                     # (MAV_CMD_NAV_TAKEOFF); false: the pilot takes off, the agent starts in the air
land_at_home = true                  # after the flight home, land there (MAV_CMD_NAV_LAND); false: hover
# status_every_s = 10.0              # in flight between events, a status this often (0: at events only);
                                     # default 10, over SBD 60 (each SBD session is a credit)

[autopilot]
address = "udpin:0.0.0.0:14550"      # udpin:, udpout:, tcpout:, serial:/dev/ttyACM0:57600
heartbeat_timeout_s = 3.0

[camera]
kind = "folder"                      # folder: <dir>/<index>.tiff per capture; sim: simulated
dir = "captures"
model = "flir-vue-pro"               # flir-vue-pro | hdmi-grabber | undistorted
normalise = "mean"
# counts_per_k = 25.0                # radiometric cameras: counts per kelvin, for the detector's peak channel and the thermal signature check
# counts_at_0c = 6828.75             # and the count of 0 °C where the camera measures absolute temperature: the check's absolute term
# kind = "sim", scene = "scene.toml", truth = "truth.jsonl"   # with `aos-agent sim vehicle --truth`

[terrain]
dem = "dem.tif"                      # GeoTIFF; centre = [x, y] in its CRS is the mission origin
# centre = [73674.8, 355747.6]
# plane = 0.0                        # or a flat focal plane at this height

[link]                               # how the packets reach the ground (default none: packets.hex only)
kind = "udp"                         # udp: direct radio or LTE, to the ground's --udp port
ground = "192.168.10.1:5600"
# kind = "sbd", port = "/dev/ttyUSB0", baud = 19200   # Iridium SBD through a RockBLOCK (needs evidence_px = 32)
# mailbox_check_s = 60.0             # sbd: how often to look for the ground's acks and orders when idle
# ring_alerts = true                 # sbd: register for ring alerts, so the ground's orders come up at once
outbox = "outbox.log"                # in [mission] out; what is unacknowledged at the end: aos-agent deliver
drain_s = 30.0                       # after landing, how long to wait for the ground's last acks

[detector]
# model = "models/person-centernet.onnx"
threads = 2
signature = true                     # the thermal signature check (needs the camera's counts per kelvin)
# signature_model = "signature.json" # from `aos-agent eval --fit-signature`, for a model of your own
"#;

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MissionSection {
    pub origin: [f64; 3],
    #[serde(default = "one")]
    pub drone: u16,
    pub out: PathBuf,
    pub key: Option<String>,
}

fn one() -> u16 {
    1
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GridSection {
    pub origin: [f64; 2],
    pub cell_size: f64,
    pub rows: u16,
    pub cols: u16,
    pub priors: Option<Vec<f32>>,
}

/// Over Iridium SBD a status between events every minute: each goes out in a session of its
/// own when nothing else waits, a credit each (a ten-minute flight home: 10, not 15 at the
/// session pace of about 40 s), and the map flags a contact older than two minutes
/// (`web::view`), which a minute plus a session's wait stays within.
pub const SBD_STATUS_EVERY_S: f64 = 60.0;

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FlightSection {
    pub altitude_agl_m: f64,
    pub frame_spacing_m: f64,
    /// Battery percentage left after the flight home (`fly::FlightSetup::battery_reserve_pct`).
    pub battery_reserve_pct: u8,
    /// The farthest the search area may reach from the drone (`fly::FlightSetup::max_range_m`).
    pub max_range_m: f64,
    pub time_limit_s: Option<f64>,
    /// Side of the evidence crops of a confirmed finding, pixels ([`crate::fly::EVIDENCE_PX`]).
    pub evidence_px: u8,
    /// How often a status goes out in flight between events, seconds; 0 only at events; unset,
    /// the link's default ([`MissionFile::status_every_s`]).
    pub status_every_s: Option<f64>,
    /// Land at home after the flight home (`fly::FlightSetup::land_at_home`).
    pub land_at_home: bool,
    /// Arm and take off a vehicle on the ground (`fly::FlightSetup::take_off`).
    pub take_off: bool,
}

impl Default for FlightSection {
    fn default() -> Self {
        FlightSection {
            altitude_agl_m: 35.0,
            frame_spacing_m: 1.0,
            battery_reserve_pct: 20,
            max_range_m: crate::fly::MAX_RANGE_M,
            time_limit_s: None,
            evidence_px: crate::fly::EVIDENCE_PX,
            status_every_s: None,
            land_at_home: true,
            take_off: false,
        }
    }
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AutopilotSection {
    pub address: String,
    #[serde(default = "three")]
    pub heartbeat_timeout_s: f64,
}

fn three() -> f64 {
    3.0
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, tag = "kind", rename_all = "snake_case")]
pub enum CameraSection {
    Folder {
        dir: PathBuf,
        model: CameraModel,
        #[serde(default = "mean")]
        normalise: Normalise,
        /// The frames' counts per kelvin (radiometric cameras); gives the detector its peak
        /// channel and turns on the thermal signature check of detections.
        counts_per_k: Option<f32>,
        /// The count of 0 °C, where the camera is radiometric in absolute terms (with
        /// `counts_per_k`); turns on the thermal signature check's absolute term.
        counts_at_0c: Option<f32>,
    },
    Sim {
        scene: PathBuf,
        truth: PathBuf,
    },
}

/// How the drone's packets reach the ground.
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields, tag = "kind", rename_all = "snake_case")]
pub enum LinkSection {
    /// No live link: the sealed packets are written to `packets.hex` only.
    #[default]
    None,
    /// UDP datagrams to the ground's link port (`aos-ground serve --udp`), over a direct radio
    /// or LTE.
    Udp {
        /// `host:port`.
        ground: String,
        #[serde(default = "outbox")]
        outbox: PathBuf,
        #[serde(default = "drain")]
        drain_s: f64,
    },
    /// Iridium SBD through the modem on a serial port (a RockBLOCK 9603), to the ground's
    /// RockBLOCK webhook.
    Sbd {
        port: String,
        #[serde(default = "baud")]
        baud: u32,
        #[serde(default = "mailbox")]
        mailbox_check_s: f64,
        #[serde(default = "yes")]
        ring_alerts: bool,
        #[serde(default = "outbox")]
        outbox: PathBuf,
        #[serde(default = "drain")]
        drain_s: f64,
    },
}

fn outbox() -> PathBuf {
    PathBuf::from("outbox.log")
}

fn drain() -> f64 {
    30.0
}

fn baud() -> u32 {
    19_200
}

fn yes() -> bool {
    true
}

fn mailbox() -> f64 {
    crate::sbd::SbdConfig::default().mailbox_check_s
}

fn mean() -> Normalise {
    Normalise::Mean
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TerrainSection {
    pub dem: Option<PathBuf>,
    pub centre: Option<[f64; 2]>,
    pub plane: Option<f64>,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DetectorSection {
    pub model: Option<PathBuf>,
    pub threads: usize,
    /// The thermal signature check ([`crate::signature`]): on by default with the model fitted
    /// for the shipped detector, where the camera's counts per kelvin are known.
    pub signature: bool,
    /// A signature model as `aos-agent eval --fit-signature` prints it (JSON), for a detector
    /// other than the shipped one; without it the check is off for such a detector.
    pub signature_model: Option<PathBuf>,
}

impl Default for DetectorSection {
    fn default() -> Self {
        DetectorSection { model: None, threads: 2, signature: true, signature_model: None }
    }
}

/// A whole mission file.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MissionFile {
    pub mission: MissionSection,
    pub grid: GridSection,
    #[serde(default)]
    pub search: SearchConfig,
    #[serde(default)]
    pub flight: FlightSection,
    pub autopilot: AutopilotSection,
    pub camera: CameraSection,
    pub terrain: TerrainSection,
    #[serde(default)]
    pub detector: DetectorSection,
    #[serde(default)]
    pub link: LinkSection,
    /// The file's folder: relative paths inside are relative to it.
    #[serde(skip)]
    pub base: PathBuf,
}

impl MissionFile {
    pub fn load(path: &Path) -> Result<MissionFile> {
        let text = std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
        let mut m: MissionFile =
            toml::from_str(&text).with_context(|| format!("{} is not a valid mission file", path.display()))?;
        m.base = path.parent().map(Path::to_path_buf).unwrap_or_default();
        m.validate()?;
        Ok(m)
    }

    /// A path from the file, relative to the file's folder.
    pub fn path(&self, p: &Path) -> PathBuf {
        if p.is_absolute() { p.to_path_buf() } else { self.base.join(p) }
    }

    pub fn origin(&self) -> Wgs84 {
        let [lat, lon, alt] = self.mission.origin;
        Wgs84::new(lat, lon, alt)
    }

    pub fn grid(&self) -> Result<GridSpec> {
        let g = &self.grid;
        GridSpec::new(g.origin[0], g.origin[1], g.cell_size, g.rows, g.cols).map_err(|e| anyhow::anyhow!("[grid]: {e}"))
    }

    pub fn priors(&self) -> Result<CellPriors> {
        let grid = self.grid()?;
        match &self.grid.priors {
            None => Ok(CellPriors::uniform(grid)),
            Some(v) => CellPriors::new(grid, 1, v.clone()).map_err(|e| anyhow::anyhow!("[grid] priors: {e}")),
        }
    }

    /// How often a status goes out in flight between events (`fly::FlightSetup::status_every_s`):
    /// `[flight] status_every_s`, else every [`crate::fly::STATUS_EVERY_S`], over Iridium SBD
    /// every [`SBD_STATUS_EVERY_S`].
    pub fn status_every_s(&self) -> Option<f64> {
        match (self.flight.status_every_s, &self.link) {
            (Some(t), _) => (t > 0.0).then_some(t),
            (None, LinkSection::Sbd { .. }) => Some(SBD_STATUS_EVERY_S),
            (None, _) => Some(crate::fly::STATUS_EVERY_S),
        }
    }

    fn validate(&self) -> Result<()> {
        if !self.origin().is_valid() {
            bail!("[mission] origin {:?} is not a valid latitude, longitude, altitude", self.mission.origin);
        }
        self.priors()?;
        let s = &self.search;
        if !(0.0..=1.0).contains(&s.weak) || !(0.0..=1.0).contains(&s.confirm) || s.weak > s.confirm {
            bail!("[search] weak {} and confirm {} must be within 0..1 with weak <= confirm", s.weak, s.confirm);
        }
        if !(s.value_ref > 0.0 && s.value_ref < 1.0) {
            bail!("[search] value_ref {} must be within 0..1 (exclusive)", s.value_ref);
        }
        if !(0.0..=1.0).contains(&s.pod) {
            bail!("[search] pod {} must be within 0..1", s.pod);
        }
        if let Some(why) = s.resample_length_problem(self.grid.cell_size) {
            bail!("[search] resample_length_m: {why}");
        }
        // Written so that NaN (TOML has `nan`) fails too.
        let positive = |v: f64| v.is_finite() && v > 0.0;
        if !(positive(s.scan_speed_mps) && positive(s.transit_speed_mps) && positive(s.budget_m)) {
            bail!("[search] speeds and budget_m must be finite and > 0");
        }
        let f = &self.flight;
        if !(5.0..=120.0).contains(&f.altitude_agl_m) {
            bail!("[flight] altitude_agl_m {} must be 5..120", f.altitude_agl_m);
        }
        if !(positive(f.frame_spacing_m) && f.frame_spacing_m <= self.grid.cell_size / 2.0) {
            bail!("[flight] frame_spacing_m {} must be > 0 and at most half a cell", f.frame_spacing_m);
        }
        // Above 90 % the search would end before it began.
        if f.battery_reserve_pct > 90 {
            bail!("[flight] battery_reserve_pct {} must be 0..90", f.battery_reserve_pct);
        }
        if !positive(f.max_range_m) {
            bail!("[flight] max_range_m {} must be finite and > 0", f.max_range_m);
        }
        if let Some(why) = crate::fly::evidence_px_problem(f.evidence_px) {
            bail!("[flight] evidence_px {why}");
        }
        if let Some(t) = f.status_every_s
            && !(t == 0.0 || (t.is_finite() && t >= 1.0))
        {
            bail!("[flight] status_every_s {t} must be 0 (statuses at events only) or at least 1 s");
        }
        if let CameraSection::Folder { counts_per_k: Some(k), .. } = &self.camera
            && !(k.is_finite() && *k > 0.0)
        {
            bail!("[camera] counts_per_k {k} must be a positive number");
        }
        if let CameraSection::Folder { counts_per_k, counts_at_0c: Some(z), .. } = &self.camera
            && (counts_per_k.is_none() || !z.is_finite())
        {
            bail!("[camera] counts_at_0c {z} must be a finite number, and needs counts_per_k");
        }
        if !positive(self.autopilot.heartbeat_timeout_s) {
            bail!("[autopilot] heartbeat_timeout_s must be finite and > 0");
        }
        match (&self.terrain.dem, self.terrain.plane) {
            (Some(_), Some(_)) => bail!("[terrain]: give dem or plane, not both"),
            (None, None) => bail!("[terrain]: give dem (a GeoTIFF) or plane (a height)"),
            (None, Some(z)) => crate::replay::check_plane(z).context("[terrain] plane")?,
            _ => {}
        }
        match &self.link {
            LinkSection::None => {}
            LinkSection::Udp { ground, drain_s, .. } => {
                if !ground.contains(':') {
                    bail!("[link] ground {ground:?}: give host:port (the ground's UDP link port)");
                }
                if !(drain_s.is_finite() && *drain_s >= 0.0) {
                    bail!("[link] drain_s must be a number of seconds >= 0");
                }
            }
            LinkSection::Sbd { port, baud, mailbox_check_s, drain_s, .. } => {
                if port.is_empty() || *baud == 0 {
                    bail!("[link] sbd needs the modem's serial port and a baud rate > 0");
                }
                if !(mailbox_check_s.is_finite() && *mailbox_check_s >= 1.0) {
                    bail!("[link] mailbox_check_s must be >= 1 s");
                }
                if !(drain_s.is_finite() && *drain_s >= 0.0) {
                    bail!("[link] drain_s must be a number of seconds >= 0");
                }
                // One 340-byte message per session of about 40 s: 96-px evidence is some 350
                // messages, four hours of sessions per finding.
                if self.flight.evidence_px > 32 {
                    bail!(
                        "[link] kind = \"sbd\" with [flight] evidence_px = {}: over SBD that is hours of sessions per finding; set evidence_px = 32",
                        self.flight.evidence_px
                    );
                }
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn m_link(text: &str) -> MissionFile {
        let m: MissionFile = toml::from_str(text).unwrap();
        m.validate().unwrap();
        m
    }

    #[test]
    fn the_example_parses_and_typos_are_errors() {
        let m: MissionFile = toml::from_str(EXAMPLE).unwrap();
        m.validate().unwrap();
        assert_eq!(m.grid().unwrap().cell_count(), 9);
        assert!(matches!(m.camera, CameraSection::Folder { model: CameraModel::FlirVuePro, .. }));
        let typo = EXAMPLE.replace("cell_size", "cellsize");
        assert!(toml::from_str::<MissionFile>(&typo).is_err());
        let bad_ref = EXAMPLE.replace("value_ref = 0.25", "value_ref = 1.0");
        let m: MissionFile = toml::from_str(&bad_ref).unwrap();
        assert!(m.validate().unwrap_err().to_string().contains("value_ref"));
        let bad_pod = EXAMPLE.replace("pod = 0.7", "pod = 1.5");
        let m: MissionFile = toml::from_str(&bad_pod).unwrap();
        assert!(m.validate().unwrap_err().to_string().contains("pod"));
        for bad in ["2.0", "100.0", "nan"] {
            let m: MissionFile =
                toml::from_str(&EXAMPLE.replace("resample_length_m = 20.0", &format!("resample_length_m = {bad}")))
                    .unwrap();
            assert!(m.validate().unwrap_err().to_string().contains("resample_length_m"), "{bad}");
        }
        let bad = EXAMPLE.replace("altitude_agl_m = 35.0", "altitude_agl_m = 500.0");
        let m: MissionFile = toml::from_str(&bad).unwrap();
        assert!(m.validate().unwrap_err().to_string().contains("altitude_agl_m"));
        for bad in ["8", "128"] {
            let m: MissionFile =
                toml::from_str(&EXAMPLE.replace("evidence_px = 96", &format!("evidence_px = {bad}"))).unwrap();
            assert!(m.validate().unwrap_err().to_string().contains("evidence_px"), "{bad}");
        }
        assert!(toml::from_str::<MissionFile>(&EXAMPLE.replace("evidence_px = 96", "evidence_px = 300")).is_err());
        assert!(matches!(m_link(EXAMPLE).link, LinkSection::Udp { drain_s: 30.0, .. }));
        let sbd = EXAMPLE
            .replace("kind = \"udp\"", "kind = \"sbd\"")
            .replace("ground = \"192.168.10.1:5600\"", "port = \"/dev/ttyUSB0\"");
        let m: MissionFile = toml::from_str(&sbd).unwrap();
        assert!(m.validate().unwrap_err().to_string().contains("evidence_px = 32"));
        let m = m_link(&sbd.replace("evidence_px = 96", "evidence_px = 32"));
        assert!(matches!(m.link, LinkSection::Sbd { baud: 19_200, ring_alerts: true, .. }));
        let quiet =
            sbd.replace("evidence_px = 96", "evidence_px = 32").replace("# ring_alerts = true", "ring_alerts = false");
        assert!(matches!(m_link(&quiet).link, LinkSection::Sbd { ring_alerts: false, .. }));
        let m: MissionFile = toml::from_str(&EXAMPLE.replace("192.168.10.1:5600", "groundstation")).unwrap();
        assert!(m.validate().unwrap_err().to_string().contains("host:port"));
        assert!(toml::from_str::<MissionFile>(&EXAMPLE.replace("kind = \"udp\"", "kind = \"lora\"")).is_err());
        let none = EXAMPLE.replace("kind = \"udp\"\n", "").replace("ground = \"192.168.10.1:5600\"\n", "");
        assert!(toml::from_str::<MissionFile>(&none).is_err(), "outbox without a kind");
        let bad = EXAMPLE.replace("battery_reserve_pct = 20", "battery_reserve_pct = 95");
        let m: MissionFile = toml::from_str(&bad).unwrap();
        assert!(m.validate().unwrap_err().to_string().contains("battery_reserve_pct"));
        assert!(
            toml::from_str::<MissionFile>(&EXAMPLE.replace("battery_reserve_pct = 20", "battery_reserve_pct = -1"))
                .is_err()
        );
        for (line, section) in [
            ("budget_m = 5000.0", "[search]"),
            ("scan_speed_mps = 1.0", "[search]"),
            ("frame_spacing_m = 1.0", "[flight]"),
            ("max_range_m = 3000.0", "[flight]"),
            ("heartbeat_timeout_s = 3.0", "[autopilot]"),
        ] {
            let key = line.split(' ').next().unwrap();
            let m: MissionFile = toml::from_str(&EXAMPLE.replace(line, &format!("{key} = nan"))).unwrap();
            assert!(m.validate().unwrap_err().to_string().starts_with(section), "{key} = nan");
        }
        assert_eq!(m_link(EXAMPLE).status_every_s(), Some(crate::fly::STATUS_EVERY_S));
        assert!(m_link(EXAMPLE).flight.land_at_home);
        assert!(!m_link(&EXAMPLE.replace("land_at_home = true", "land_at_home = false")).flight.land_at_home);
        assert!(!m_link(EXAMPLE).flight.take_off);
        assert!(m_link(&EXAMPLE.replace("take_off = false", "take_off = true")).flight.take_off);
        let sbd32 = sbd.replace("evidence_px = 96", "evidence_px = 32");
        assert_eq!(m_link(&sbd32).status_every_s(), Some(SBD_STATUS_EVERY_S));
        for (set, every) in [("30.0", Some(30.0)), ("0", None)] {
            let text = sbd32.replace("# status_every_s = 10.0", &format!("status_every_s = {set}"));
            assert_eq!(m_link(&text).status_every_s(), every, "{set}");
        }
        for bad in ["0.5", "-1.0", "nan", "inf"] {
            let text = EXAMPLE.replace("# status_every_s = 10.0", &format!("status_every_s = {bad}"));
            let m: MissionFile = toml::from_str(&text).unwrap();
            assert!(m.validate().unwrap_err().to_string().contains("status_every_s"), "{bad}");
        }
        let d = toml::from_str::<MissionFile>(EXAMPLE).unwrap().detector;
        assert!(d.signature && d.signature_model.is_none());
        let scaled = EXAMPLE.replace("# counts_per_k = 25.0", "counts_per_k = 25.0");
        let m: MissionFile = toml::from_str(&scaled).unwrap();
        m.validate().unwrap();
        assert!(matches!(m.camera, CameraSection::Folder { counts_per_k: Some(k), .. } if k == 25.0));
        for bad in ["0.0", "-3.0", "nan"] {
            let m: MissionFile = toml::from_str(&scaled.replace("= 25.0", &format!("= {bad}"))).unwrap();
            assert!(m.validate().unwrap_err().to_string().contains("counts_per_k"), "{bad}");
        }
        // The count of 0 °C, for the check's absolute term, needs the scale beside it.
        let absolute = scaled.replace("# counts_at_0c = 6828.75", "counts_at_0c = 6828.75");
        let m: MissionFile = toml::from_str(&absolute).unwrap();
        m.validate().unwrap();
        assert!(matches!(m.camera, CameraSection::Folder { counts_at_0c: Some(z), .. } if z == 6828.75));
        let unscaled = EXAMPLE.replace("# counts_at_0c = 6828.75", "counts_at_0c = 6828.75");
        let m: MissionFile = toml::from_str(&unscaled).unwrap();
        assert!(m.validate().unwrap_err().to_string().contains("counts_at_0c"));
        let flat = EXAMPLE.replace("dem = \"dem.tif\"", "plane = 12.5");
        let m: MissionFile = toml::from_str(&flat).unwrap();
        m.validate().unwrap();
        for far in ["1e30", "nan", "inf"] {
            let m: MissionFile = toml::from_str(&flat.replace("plane = 12.5", &format!("plane = {far}"))).unwrap();
            assert!(m.validate().unwrap_err().to_string().contains("plane"), "{far}");
        }
    }
}
