//! `aos-agent`: the onboard agent's command line.

use anyhow::{Context, Result};
use clap::{Parser, Subcommand, ValueEnum};
use proto::wire::{MissionKey, Sealer};
use proto::{Direction, DroneId};
use std::io::Write;

#[derive(Parser)]
#[command(name = "aos-agent", version, about = "aos-sar onboard agent: find people under forest canopy")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum SimCommand {
    /// Render one flight of a scene: frames and poses in the AOS folder format, true poses and
    /// ground truth (see `agent::sim::output`).
    Render {
        /// Scene description (TOML); `aos-agent sim example-scene` prints a documented one.
        #[arg(long)]
        scene: std::path::PathBuf,
        /// Output folder (created; existing files are overwritten).
        #[arg(long)]
        out: std::path::PathBuf,
    },
    /// Print a documented example scene to stdout.
    ExampleScene,
    /// Run a simulated multicopter speaking MAVLink 2 over UDP (see `agent::sim::vehicle`) until
    /// interrupted: connect `aos-agent fly` (or any ground station) to it with `udpout:ADDR`.
    Vehicle {
        /// UDP address to listen on.
        #[arg(long, default_value = "127.0.0.1:14551")]
        listen: String,
        /// Mission origin: latitude, longitude, altitude (m AMSL).
        #[arg(long, value_delimiter = ',', allow_hyphen_values = true, default_values_t = [48.3328, 14.3302, 300.0])]
        origin: Vec<f64>,
        /// Start position: east, north, up (m, mission frame).
        #[arg(long, value_delimiter = ',', allow_hyphen_values = true, default_values_t = [-50.0, -50.0, 35.0])]
        start: Vec<f64>,
        /// Which autopilot's conventions (modes, messages) the vehicle speaks.
        #[arg(long, value_enum, default_value_t = agent::autopilot::Flavour::ArduPilot)]
        flavour: agent::autopilot::Flavour,
        /// Simulated seconds per wall second.
        #[arg(long, default_value_t = 1.0)]
        speed: f64,
        /// Seed of the GPS and compass errors and the noise.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Append each capture's true pose here (for `fly` with a simulated camera).
        #[arg(long)]
        truth: Option<std::path::PathBuf>,
        /// Stop after this many wall seconds (default: run until interrupted).
        #[arg(long)]
        duration: Option<f64>,
        /// Start on the ground at --start (its up the ground's), disarmed and in the pilot's
        /// mode, for `fly` with `[flight] take_off = true`; default: hovering there in guided mode.
        #[arg(long)]
        on_ground: bool,
    },
}

#[derive(Clone, Copy, ValueEnum)]
enum Camera {
    /// FLIR Vue Pro 640x512 16-bit TIFF (F0, F6), f_factor 0.95.
    FlirVuePro,
    /// HDMI frame grabber 640x480 RGB (open_field), f_factor 0.79.
    HdmiGrabber,
    /// Already undistorted square frames.
    Undistorted,
}

#[derive(Clone, Copy, ValueEnum)]
enum Norm {
    None,
    Mean,
    Median,
}

#[derive(clap::Args)]
struct ReplayArgs {
    /// Folder of the frames named in the pose file.
    #[arg(long)]
    images: std::path::PathBuf,
    /// AOS pose file ({"images": [{"imagefile", "M3x4"}]}).
    #[arg(long)]
    poses: std::path::PathBuf,
    #[arg(long, value_enum, default_value_t = Camera::FlirVuePro)]
    camera: Camera,
    /// Square pinhole f_factor of the integral (default: the camera's own).
    #[arg(long)]
    f_factor: Option<f64>,
    /// Frames per window; windows slide by one frame. Default: all frames in one window.
    #[arg(long)]
    window: Option<usize>,
    /// Virtual camera: `center` (frame (N-1)/2 in time) or a 0-based index within the window.
    #[arg(long, default_value = "center")]
    r#virtual: String,
    /// Focal plane at this AOS z (z points down: a plane 280 m up is -280).
    #[arg(long, allow_hyphen_values = true, conflicts_with = "dem")]
    plane: Option<f64>,
    /// Focal surface from a DEM (GeoTIFF with dem_info.json beside it, or an AOS .obj mesh).
    #[arg(long)]
    dem: Option<std::path::PathBuf>,
    /// Per-frame normalisation before integrating.
    #[arg(long, value_enum, default_value_t = Norm::None)]
    normalise: Norm,
    /// Integrate on a GPU through wgpu (Vulkan or GL; lavapipe works); falls back to the CPU
    /// path, saying so, when no adapter is found.
    #[arg(long)]
    gpu: bool,
    /// Integrate incrementally: each window adds its newest frame to a raster of the focal
    /// surface and drops its oldest (one frame's work, not N), then renders its virtual view.
    /// Resamples through a raster at the frames' ground sampling distance, so it differs a
    /// little from the direct method (the default, the authors' own).
    #[arg(long, conflicts_with = "gpu")]
    sliding: bool,
    /// Output folder for `integral-<K>.png` and `integral-<K>.json` (and `detections.json`).
    #[arg(long)]
    out: std::path::PathBuf,
    /// Run the person detector on every integral and write OUT/detections.json (every
    /// detection from 5 % confidence, marked `alert` at or above --threshold).
    #[arg(long)]
    detect: bool,
    #[command(flatten)]
    det: DetectArgs,
    /// Confidence at or above which a detection is an alert.
    #[arg(long, default_value_t = 0.10)]
    threshold: f32,
    /// Mission origin `LAT,LON,ALT` (degrees, metres) of the pose frame: adds WGS84 positions.
    #[arg(long, value_delimiter = ',', num_args = 3, allow_hyphen_values = true)]
    origin: Option<Vec<f64>>,
    /// --detect: the camera's counts per kelvin, which turns on the thermal signature check
    /// (each window's peak image; see `agent::signature`). Off without it: raw frames do not
    /// say their scale.
    #[arg(long)]
    counts_per_k: Option<f32>,
    /// --detect with --counts-per-k: the signature model, as `eval --fit-signature` prints it
    /// (default: the one fitted for the shipped detector).
    #[arg(long)]
    signature_model: Option<std::path::PathBuf>,
}

#[derive(clap::Args)]
struct DetectArgs {
    /// ONNX model (default: the shipped models/person-centernet.onnx).
    #[arg(long)]
    model: Option<std::path::PathBuf>,
    /// Output layout of the model: the shipped CenterNet-style model, or YOLO exports.
    #[arg(long, value_enum, default_value_t = agent::detect::Decoder::Centernet)]
    decoder: agent::detect::Decoder,
    /// Index of the person class in the model's outputs.
    #[arg(long, default_value_t = 0)]
    class: usize,
    /// Inference threads.
    #[arg(long, default_value_t = 2)]
    threads: usize,
    /// Non-maximum suppression: boxes overlapping a better one by more than this IoU (or lying
    /// mostly inside it) are dropped.
    #[arg(long, default_value_t = agent::detect::DetectorConfig::default().nms_iou)]
    nms_iou: f32,
}

impl DetectArgs {
    fn load(&self) -> Result<agent::detect::OrtDetector> {
        agent::detect::OrtDetector::load(agent::detect::DetectorConfig {
            model: self.model.clone().unwrap_or_else(agent::detect::default_model),
            decoder: self.decoder,
            class: self.class,
            threads: self.threads,
            nms_iou: self.nms_iou,
        })
    }
}

#[derive(Subcommand)]
enum Command {
    /// Integrate a recorded flight (AOS folder layout) into integral images, window by window.
    /// K in `integral-<K>` is the 1-based index, in time order, of the window's last frame.
    Replay(ReplayArgs),
    /// The simulator: procedural forest, thermal camera, pose errors.
    Sim {
        #[command(subcommand)]
        command: SimCommand,
    },
    /// Build a labelled detector training or test set from simulated scenes (see
    /// `agent::dataset`): integral images, YOLO label files, per-pixel frame counts and a JSON
    /// manifest. Deterministic from --seed; an interrupted run resumes (finished scenes are kept).
    Dataset {
        /// Number of scenes to render.
        #[arg(long)]
        scenes: usize,
        /// Output folder.
        #[arg(long)]
        out: std::path::PathBuf,
        /// Seed of the scenes: scene k draws from (seed, k) alone, so a larger set with the same
        /// seed starts with the smaller one's scenes.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Window sizes, one sample each per scene (e.g. `1,5,10,15,20,25,30` for a test set).
        /// Default: --samples-per-scene sizes drawn from 1..=30.
        #[arg(long, value_delimiter = ',')]
        windows: Vec<usize>,
        /// Integrals per scene when --windows is not given.
        #[arg(long, default_value_t = 6)]
        samples_per_scene: usize,
        /// No rotation or DEM-offset augmentation (for test sets).
        #[arg(long)]
        no_augment: bool,
        /// Recompute the labels of an existing set (same options) without writing images.
        #[arg(long)]
        relabel: bool,
        /// The most warm distractors (rocks, sunlit patches, stumps, animals) a scene may have,
        /// as a multiple of the usual 6 / 8 / 8 / 2, for a training round aimed at them.
        #[arg(long, default_value_t = 1.0)]
        distractors: f64,
        /// Chance (0..1) that a person lies 0.5-1.5 m from the one placed before it, so that
        /// persons overlap in the integral, for a training round aimed at them.
        #[arg(long, default_value_t = 0.0)]
        groups: f64,
    },
    /// Evaluate the detector as the paper does: AP at IoU 0.25 and TP/FP at the threshold, per
    /// window size N, on a simulated test set or a real labelled F6 line.
    Eval {
        /// A test set from `aos-agent dataset` (e.g. `--windows 1,5,10,15,20,25,30 --no-augment`).
        #[arg(long, conflicts_with = "f6", required_unless_present = "f6")]
        dataset: Option<std::path::PathBuf>,
        /// A cvlab F6 folder (Images/L, Poses/L.json, Labels/LabelL.json): windows of each N
        /// centred on the labelled frame, plane z = 0, that frame as virtual camera.
        #[arg(long)]
        f6: Option<std::path::PathBuf>,
        /// Line number L within the F6 folder.
        #[arg(long, default_value_t = 1)]
        line: u32,
        /// Window sizes for --f6.
        #[arg(long, value_delimiter = ',', default_value = "1,5,10,15,20,25,30")]
        windows: Vec<usize>,
        #[command(flatten)]
        det: DetectArgs,
        /// Confidence at which TP and FP are counted (the paper's 10 %); AP uses every detection.
        #[arg(long, default_value_t = 0.10)]
        threshold: f32,
        /// --dataset: persons seen on average by less than this fraction over the window's
        /// frames are hidden: neither to be found nor a false positive when found (PASCAL VOC's
        /// "difficult" objects; the paper labelled persons "if visible"). 0 counts every one.
        #[arg(long, default_value_t = 0.0)]
        min_visibility: f64,
        /// Write the full report (per N, per scene) as JSON here.
        #[arg(long)]
        out: Option<std::path::PathBuf>,
        /// Also AP's 95 % interval per N, from this many resamplings of the scenes with
        /// replacement (a bootstrap; 1000 is usual): how far AP would move on other scenes
        /// like these (--dataset; an F6 line is one scene). 0: none.
        #[arg(long, default_value_t = 0, conflicts_with_all = ["f6", "fit_signature", "dump_detections"])]
        bootstrap: usize,
        /// Leave out the thermal signature check (confidences rescored by how warm each box
        /// showed through the canopy in the window's peak image; see `agent::signature`). On
        /// by default for --dataset, where the set keeps peak images.
        #[arg(long)]
        no_signature: bool,
        /// For a detector with the peak image as second input channel (`models/train.py
        /// --peak`): give it zeros there, as flight does where the camera's scale is unknown.
        #[arg(long)]
        no_peak_channel: bool,
        /// --f6: the camera's counts per kelvin, which turns the thermal signature check (and a
        /// two-channel detector's peak channel) on for the real line (its raw TIFFs do not say
        /// it). Off without it.
        #[arg(long)]
        counts_per_k: Option<f32>,
        /// --dataset: instead of evaluating, fit the thermal signature check to this set (built
        /// from training scenes, not the test set) and print the fitted model as JSON.
        #[arg(long, conflicts_with_all = ["f6", "no_signature", "no_peak_channel", "out", "signature_model"])]
        fit_signature: bool,
        /// --fit-signature: fit the check's absolute term too, on the box's warmest part in °C
        /// (the set's window levels), for a camera radiometric in absolute terms
        /// (`[camera] counts_at_0c`).
        #[arg(long, requires = "fit_signature")]
        absolute: bool,
        /// --dataset: the shipped check without its absolute term, even where the set keeps
        /// the windows' levels (as flight does for a camera that knows its counts per kelvin
        /// but not its count of 0 °C).
        #[arg(long, conflicts_with_all = ["fit_signature", "signature_model", "no_signature"])]
        relative: bool,
        /// The thermal signature model, as --fit-signature prints it (JSON file); the one
        /// fitted for the shipped detector by default.
        #[arg(long)]
        signature_model: Option<std::path::PathBuf>,
        /// --dataset: instead of evaluating, write every detection the support rule keeps,
        /// before the signature check, with what the check measures of it and the logit of the
        /// check's linear part, as JSON lines here (what `models/check.py` trains the check's
        /// shape term on).
        #[arg(long, conflicts_with_all = ["f6", "fit_signature", "out"])]
        dump_detections: Option<std::path::PathBuf>,
    },
    /// Fly a mission from a mission file against a MAVLink autopilot with a camera source: plan,
    /// fly, integrate, detect, re-sample, report (`--example` prints a documented file).
    Fly {
        /// The mission file (TOML; `--example` prints a documented one).
        #[arg(long, required_unless_present = "example")]
        config: Option<std::path::PathBuf>,
        /// Print an example mission file and exit.
        #[arg(long)]
        example: bool,
        /// Record the mission into this `.rrd` file for the rerun viewer (feature `rerun`).
        #[arg(long)]
        record: Option<std::path::PathBuf>,
        /// Check the flight on the ground and exit, moving nothing: the autopilot (heartbeat,
        /// GPS, position, battery, on the ground or in the air), the search area's reach, the
        /// terrain under every cell, the detector (one inference), and the link (the drone's
        /// status as it stands, acknowledged by the ground over UDP). Prints a checklist and
        /// writes it to OUT/preflight.json; exit status 2 if an item fails.
        #[arg(long, conflicts_with = "record")]
        check: bool,
    },
    /// A whole simulated mission: forest with hidden persons, simulated MAVLink vehicle and
    /// thermal camera, the real agent searching; writes a report (map, integrals, packets,
    /// summary) to --out.
    Demo {
        /// Where the report goes (created).
        #[arg(long, default_value = "target/demo")]
        out: std::path::PathBuf,
        /// Seed of the forest, the persons, the priors and the sensor noise.
        #[arg(long, default_value_t = 7)]
        seed: u64,
        /// Search grid rows of 30 m cells.
        #[arg(long, default_value_t = 3)]
        rows: u16,
        /// Search grid columns of 30 m cells.
        #[arg(long, default_value_t = 3)]
        cols: u16,
        /// Persons hidden (drawn from the priors).
        #[arg(long, default_value_t = 2)]
        persons: usize,
        /// The operator's priors over the cells (the persons are drawn from them).
        #[arg(long, value_enum, default_value_t = agent::study::PriorKind::Smooth)]
        priors: agent::study::PriorKind,
        /// How the drone searches the grid.
        #[arg(long, value_enum, default_value_t = agent::plan::Mode::Adaptive)]
        mode: agent::plan::Mode,
        /// When candidates are re-sampled: right after their scan (the paper), or when their
        /// value in the potential field beats every cell's.
        #[arg(long, value_enum, default_value_t = agent::mission::SearchConfig::default().resampling)]
        resampling: agent::mission::Resampling,
        /// Length of a re-sample's aperture, metres.
        #[arg(long, default_value_t = agent::mission::SearchConfig::default().resample_length_m)]
        resample_length: f64,
        /// Stop after this many confirmed persons (0: search every cell).
        #[arg(long, default_value_t = 0)]
        stop_after: usize,
        /// Which autopilot the simulated vehicle imitates (modes, messages).
        #[arg(long, value_enum, default_value_t = agent::autopilot::Flavour::ArduPilot)]
        flavour: agent::autopilot::Flavour,
        /// Simulated seconds per wall second.
        #[arg(long, default_value_t = 20.0)]
        speed: f64,
        /// End the mission after this much simulated time, seconds.
        #[arg(long)]
        time_limit: Option<f64>,
        /// Warm distractors (rocks, stumps, sunlit patches, animals) relative to the example
        /// scene's density.
        #[arg(long, default_value_t = 1.0)]
        distractors: f64,
        /// Side of the evidence crops of a confirmed finding, pixels (16..96): 96 about 330-390
        /// packets, registering best under dense canopy; 64 about 150-180, the least at which the
        /// ground finds the canopy's pixels; 32 about 45-55, for Iridium SBD.
        #[arg(long, default_value_t = agent::fly::EVIDENCE_PX)]
        evidence_px: u8,
        /// Deliver everything to an `aos-ground serve --udp` port over the link (outbox,
        /// retransmission, acks); needs --key.
        #[arg(long, requires = "key")]
        ground_udp: Option<std::net::SocketAddr>,
        /// Mission key (64 hex digits) shared with the ground.
        #[arg(long, env = "AOS_MISSION_KEY", hide_env_values = true)]
        key: Option<String>,
        /// Record the mission (frames, integrals, detections, grid, path) into this `.rrd`
        /// file for the rerun viewer; needs an aos-agent built with `--features rerun`.
        #[arg(long)]
        record: Option<std::path::PathBuf>,
        #[command(flatten)]
        det: DetectArgs,
    },
    /// Deliver what a drone's outbox file holds unacknowledged (after a crash, a reboot, or a
    /// landing out of range) to an `aos-ground serve --udp` port or through the drone's SBD
    /// modem, until the ground has acknowledged all of it; what is left stays in the outbox
    /// for the next try.
    Deliver {
        /// The drone's outbox file (what `fly` or `demo` kept unacknowledged).
        #[arg(long)]
        outbox: std::path::PathBuf,
        /// The ground's link port (`aos-ground serve --udp ADDR`), as IP:PORT.
        #[arg(long, required_unless_present = "sbd_port", conflicts_with = "sbd_port")]
        ground_udp: Option<std::net::SocketAddr>,
        /// Or the drone's Iridium SBD modem on this serial port (one message per session, so
        /// give a --timeout of about a minute per message).
        #[arg(long)]
        sbd_port: Option<String>,
        /// The SBD modem's baud rate.
        #[arg(long, default_value_t = 19_200)]
        baud: u32,
        /// Mission key (64 hex digits) shared with the ground.
        #[arg(long, env = "AOS_MISSION_KEY", hide_env_values = true)]
        key: String,
        /// Give up after this many seconds.
        #[arg(long, default_value_t = 300.0)]
        timeout: f64,
    },
    /// Run the drone-to-ground delivery (persistent outbox, priorities, retransmission, acks,
    /// evidence reassembly) over an emulated lossy link in virtual time and print one summary
    /// line.
    LinkSim {
        /// Probability that a packet is lost, each direction.
        #[arg(long, default_value_t = 0.3)]
        loss: f64,
        /// Probability that a delivered packet arrives twice.
        #[arg(long, default_value_t = 0.1)]
        dup: f64,
        /// Deliver out of order (within the jitter).
        #[arg(long)]
        reorder: bool,
        /// An outage of this many seconds (virtual time) ...
        #[arg(long, default_value_t = 0.0)]
        outage: f64,
        /// ... starting at this time.
        #[arg(long, default_value_t = 100.0)]
        outage_at: f64,
        /// Detection alerts the drone sends, one per second of virtual time.
        #[arg(long, default_value_t = 1000)]
        alerts: usize,
        /// Evidence bundles (per-frame crops of a finding, sent in fragments).
        #[arg(long, default_value_t = 20)]
        bundles: usize,
        /// Seed of the link's losses, duplicates and delays.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Link budget in bytes per second.
        #[arg(long, default_value_t = 4000.0)]
        rate: f64,
        /// Largest packet on the wire, bytes.
        #[arg(long, default_value_t = 1200)]
        mtu: usize,
        /// One-way delay, seconds.
        #[arg(long, default_value_t = 0.5)]
        delay: f64,
        /// Random extra delay on top of --delay, up to this many seconds.
        #[arg(long, default_value_t = 0.5)]
        jitter: f64,
        /// Kill and restart the drone's sender from its outbox file at this time.
        #[arg(long)]
        restart_at: Option<f64>,
        /// The outbox file, which must not exist yet (default: a temporary one).
        #[arg(long)]
        outbox: Option<std::path::PathBuf>,
    },
    /// Compare predefined, adaptive (the paper) and Bayesian search over random scenarios and
    /// priors (uniform, smooth, cluttered): distance and time to find the person, persons found,
    /// false alerts. Flying and detecting are modelled (see `agent::study`); the decisions are
    /// the agent's own.
    Study {
        /// Scenarios per kind of priors.
        #[arg(long, default_value_t = 200)]
        scenarios: usize,
        /// Search grid rows.
        #[arg(long, default_value_t = 8)]
        rows: u16,
        /// Search grid columns.
        #[arg(long, default_value_t = 8)]
        cols: u16,
        /// Cell edge, metres.
        #[arg(long, default_value_t = 30.0)]
        cell_size: f64,
        /// Kinds of priors to study, comma-separated.
        #[arg(long, value_enum, value_delimiter = ',', default_values_t = [agent::study::PriorKind::Uniform, agent::study::PriorKind::Smooth, agent::study::PriorKind::Cluttered])]
        priors: Vec<agent::study::PriorKind>,
        /// Seed of the scenarios (each mode flies the same ones).
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Path budget per mission, metres.
        #[arg(long, default_value_t = 5000.0)]
        budget: f64,
        /// Sensor model: probability that an object in view is detected at all.
        #[arg(long, default_value_t = agent::study::SensorModel::default().recall)]
        recall: f64,
        /// Sensor model: how much a person off the view's centre loses, as a scale of the
        /// model's r^2 terms (1: 0.3 of the probability and 0.7 of the confidence at the rim;
        /// 0: none).
        #[arg(long, default_value_t = agent::study::SensorModel::default().falloff)]
        falloff: f64,
        /// Sensor model: range of a person's visibility (a look's confidence before noise and
        /// falloff), LO,HI within 0..1.
        #[arg(long, value_delimiter = ',', default_values_t = agent::study::SensorModel::default().person_visibility)]
        person_visibility: Vec<f64>,
        /// Sensor model: warm distractors (rocks, animals) per cell.
        #[arg(long, default_value_t = agent::study::SensorModel::default().distractors_per_cell)]
        distractors: f64,
        /// Sensor model: spurious weak detections per integral.
        #[arg(long, default_value_t = agent::study::SensorModel::default().clutter_per_look)]
        clutter: f64,
        /// Re-sampling rule: how far the re-sample may fall below the first look and still
        /// confirm (0 = the paper: any drop rejects).
        #[arg(long, default_value_t = agent::mission::SearchConfig::default().drop_tolerance)]
        drop_tolerance: f32,
        /// When candidates are re-sampled: right after their scan (the paper), or when their
        /// value in the potential field beats every cell's.
        #[arg(long, value_enum, default_value_t = agent::mission::SearchConfig::default().resampling)]
        resampling: agent::mission::Resampling,
        /// Valued re-sampling: the confidence at which a candidate is worth its cell's prior.
        #[arg(long, default_value_t = agent::mission::SearchConfig::default().value_ref)]
        value_ref: f32,
        /// Bayesian mode: the probability that a scan finds a person in its cell, by which the
        /// cell's probability is lowered; also how much a missed re-sample lowers a candidate.
        #[arg(long, default_value_t = agent::mission::SearchConfig::default().pod)]
        pod: f64,
        /// Length of a re-sample's aperture, metres.
        #[arg(long, default_value_t = agent::mission::SearchConfig::default().resample_length_m)]
        resample_length: f64,
        /// Write the rows as JSON here.
        #[arg(long)]
        out: Option<std::path::PathBuf>,
    },
    /// Print a fresh random 256-bit mission key (64 hex digits) for the agent and the ground.
    Keygen,
    /// Check the drone's Iridium SBD modem before a flight: that it answers, its IMEI (what the
    /// RockBLOCK account names it by), its signal (0-5 bars; a session wants 2 or more, with a
    /// clear view of the sky) and its SBD registration (which ring alerts need).
    Modem {
        /// The modem's serial port.
        #[arg(long)]
        port: String,
        #[arg(long, default_value_t = 19_200)]
        baud: u32,
    },
    /// Print the sealed downlink packets of a scripted detection (first sighting, thumbnail,
    /// status, confirming re-sample, evidence), one hex packet per line, e.g. to feed
    /// `aos-ground inspect`.
    Packets {
        /// Mission key, 64 hex digits (see `keygen`).
        #[arg(long, env = "AOS_MISSION_KEY", hide_env_values = true)]
        key: String,
        /// This drone's id within the mission.
        #[arg(long, default_value_t = 1)]
        drone: u16,
        /// First sequence number to use (must exceed every number used before with this key).
        #[arg(long, default_value_t = 1)]
        seq: u32,
    },
}

fn main() -> std::process::ExitCode {
    tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::from_default_env())
        .with_writer(std::io::stderr)
        .init();
    match run(Cli::parse()) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        // A closed pipe (`| head`) is the reader's choice, not an error.
        Err(e) if e.downcast_ref::<std::io::Error>().is_some_and(|e| e.kind() == std::io::ErrorKind::BrokenPipe) => {
            std::process::ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::ExitCode::from(2)
        }
    }
}

fn mission_bar(cells: u64) -> indicatif::ProgressBar {
    let bar = indicatif::ProgressBar::new(cells).with_style(
        indicatif::ProgressStyle::with_template("{msg}\n[{bar:40}] {pos}/{len} cells scanned ({elapsed})")
            .expect("valid template")
            .progress_chars("=> "),
    );
    bar.set_message("taking off");
    bar
}

fn mission_progress(bar: &indicatif::ProgressBar, s: &agent::mission::Search, l: &agent::fly::FlightLog) {
    bar.set_position(s.planner.scanned.iter().filter(|n| **n > 0).count() as u64);
    bar.set_message(format!(
        "aperture {}: {} candidates, {} confirmed; {:.0} m flown, {:.0} s mission time",
        l.windows.len(),
        s.candidates.len(),
        s.confirmed(),
        l.distance_m,
        l.time_s
    ));
}

fn fly(path: &std::path::Path, record: Option<&std::path::Path>, check: bool) -> Result<()> {
    use agent::config::{CameraSection, MissionFile};
    let m = MissionFile::load(path)?;
    let origin = m.origin();
    let surface = match (&m.terrain.dem, m.terrain.plane) {
        (Some(dem), _) => {
            agent::replay::surface_from_args(None, Some(&m.path(dem)), m.terrain.centre.map(|c| (c[0], c[1])))?
        }
        (None, Some(z)) => agent::integrate::FocalSurface::Plane(z),
        (None, None) => unreachable!("validated"),
    };
    let key_hex = match &m.mission.key {
        Some(k) => k.clone(),
        None => {
            std::env::var("AOS_MISSION_KEY").context("no [mission] key and no AOS_MISSION_KEY in the environment")?
        }
    };
    let key = MissionKey::from_hex(&key_hex).map_err(anyhow::Error::msg).context("mission key")?;
    let out = m.path(&m.mission.out);
    std::fs::create_dir_all(&out).with_context(|| format!("cannot create {}", out.display()))?;
    // Before the autopilot: a modem that is not there is an error before take-off.
    let drone = DroneId(m.mission.drone);
    let (link, drain_s) = open_link(&m, &out, &key, drone)?;
    // Pumped from now on: SBD mailbox checks bring the operator's priors before take-off.
    let link = link.map(agent::transport::Pumped::start).transpose()?;
    let mut detector = agent::detect::OrtDetector::load(agent::detect::DetectorConfig {
        model: m.detector.model.as_ref().map_or_else(agent::detect::default_model, |p| m.path(p)),
        threads: m.detector.threads.max(1),
        ..Default::default()
    })?;
    let mut camera: Box<dyn agent::camera::Camera> = match &m.camera {
        CameraSection::Folder { dir, model, normalise, counts_per_k, counts_at_0c } => {
            Box::new(agent::camera::FolderCamera {
                dir: m.path(dir),
                pre: agent::preprocess::Preprocessor::new(
                    *model,
                    agent::pose::Pinhole { size: 512, f_factor: model.default_f_factor() },
                    *normalise,
                ),
                timeout: std::time::Duration::from_secs(10),
                counts_per_k: *counts_per_k,
                counts_at_0c: *counts_at_0c,
                levels: Default::default(),
            })
        }
        CameraSection::Sim { scene, truth } => {
            let text =
                std::fs::read_to_string(m.path(scene)).with_context(|| format!("cannot read {}", scene.display()))?;
            let cfg = agent::sim::SceneConfig::from_toml(&text).map_err(anyhow::Error::msg)?;
            let world = agent::sim::World::generate(&cfg)?;
            Box::new(agent::camera::SimCamera::with_truth_file(
                std::sync::Arc::new(world),
                std::sync::Arc::new(cfg),
                m.path(truth),
            ))
        }
    };
    let mut ap_cfg = agent::autopilot::AutopilotConfig::new(&m.autopilot.address);
    ap_cfg.heartbeat_timeout = std::time::Duration::from_secs_f64(m.autopilot.heartbeat_timeout_s);
    let ap = agent::autopilot::Autopilot::connect(ap_cfg)?;
    let then = if m.flight.take_off {
        "on the ground: arming and taking off; in the air: guided mode"
    } else {
        "then guided mode, in the air"
    };
    if !check {
        println!("waiting for the autopilot on {} (heartbeat, position; {then})", m.autopilot.address);
    }
    let mut setup = agent::fly::FlightSetup::new(proto::geo::MissionFrame::new(origin), surface);
    setup.altitude_agl_m = m.flight.altitude_agl_m;
    setup.frame_spacing_m = m.flight.frame_spacing_m;
    setup.time_limit_s = m.flight.time_limit_s;
    setup.battery_reserve_pct = m.flight.battery_reserve_pct;
    setup.max_range_m = m.flight.max_range_m;
    setup.evidence_px = m.flight.evidence_px;
    setup.status_every_s = m.status_every_s();
    setup.land_at_home = m.flight.land_at_home;
    setup.take_off = m.flight.take_off;
    setup.out = Some(out.join("windows"));
    setup.recorder = record.map(agent::record::Recorder::to_file).transpose()?;
    (setup.signature, setup.signature_absolute) = match (
        &m.detector.signature_model,
        &m.detector.model,
        m.detector.signature,
    ) {
        (_, _, false) => (None, None),
        (Some(p), _, true) => {
            let model = agent::signature::SignatureModel::load(&m.path(p))?;
            if model.needs_level() {
                // Only where the camera gives its level; a window without one keeps the
                // detector's confidences.
                anyhow::ensure!(
                    matches!(m.camera, CameraSection::Sim { .. } | CameraSection::Folder { counts_at_0c: Some(_), .. }),
                    "[detector] signature_model {} has the absolute term, which needs [camera] counts_at_0c",
                    p.display()
                );
                (None, Some(model))
            } else {
                (Some(model), None)
            }
        }
        (None, None, true) => (
            Some(agent::signature::SignatureModel::shipped()),
            Some(agent::signature::SignatureModel::shipped_absolute()),
        ),
        (None, Some(_), true) => {
            println!(
                "[detector] model is not the shipped one and has no signature_model: the thermal signature check is off"
            );
            (None, None)
        }
    };
    // The priors are read before the check too: a bad priors file is no surprise at take-off.
    let mut search = agent::mission::Search::new(&m.priors()?, m.search.clone());
    if check {
        return check_flight(&m, &out, &ap, &setup, &mut detector, link);
    }
    let mut sealer = Sealer::new(&key, drone, Direction::Downlink, 1);
    let mut packets = std::io::BufWriter::new(std::fs::File::create(out.join("packets.hex"))?);
    let mut emit = |msg: proto::wire::Message| -> Result<()> {
        let sealed = match &link {
            Some(p) => p.with(|link| -> Result<Vec<u8>> {
                let seq = link.push(&msg)?;
                Ok(link.sender.stored(seq).map(<[u8]>::to_vec).unwrap_or_default())
            })?,
            None => sealer.seal(&msg)?.bytes,
        };
        writeln!(packets, "{}", hex::encode(&sealed))?;
        Ok(())
    };
    let bar = mission_bar(m.grid()?.cell_count() as u64);
    setup.orders_waiting = link.as_ref().map(agent::transport::Pumped::waiter);
    let every = setup.status_every_s;
    let log = agent::fly::run(&ap, camera.as_mut(), &mut detector, &mut search, &setup, &mut emit, &mut |s, l| {
        if let Some(p) = &link {
            // A pause holds until the battery the way home needs from where it holds.
            p.serve(s, &ap, l.reserve_pct, every);
        }
        mission_progress(&bar, s, l)
    })?;
    packets.flush()?;
    bar.finish_and_clear();
    if let Some(p) = link {
        let mut link = p.stop();
        let held = link.sender.pending();
        println!("link: waiting up to {drain_s:.0} s for the ground to acknowledge {held} messages");
        let left = link.drain(drain_s)?;
        if left > 0 {
            println!(
                "link: {left} messages unacknowledged; they stay in {} (aos-agent deliver sends them)",
                link.outbox.path().display()
            );
        } else {
            println!("link: the ground acknowledged everything");
        }
    }
    std::fs::write(out.join("flight.json"), serde_json::to_string_pretty(&log)?)?;
    std::fs::write(out.join("candidates.json"), serde_json::to_string_pretty(&search.candidates)?)?;
    println!(
        "search ended: {}; {} candidates, {} confirmed; {:.0} m in {:.0} s; {} frames ({} rejected); report -> {}",
        log.stop.map_or("not begun", |r| r.label()),
        search.candidates.len(),
        search.confirmed(),
        log.distance_m,
        log.time_s,
        log.frames,
        log.frames_rejected,
        out.display()
    );
    Ok(())
}

/// `aos-agent fly --check`: the checklist of [`agent::preflight`], plus the detector's and
/// the link's items, printed and written to `out/preflight.json`; an error if an item fails.
fn check_flight(
    m: &agent::config::MissionFile,
    out: &std::path::Path,
    ap: &agent::autopilot::Autopilot,
    setup: &agent::fly::FlightSetup,
    detector: &mut agent::detect::OrtDetector,
    link: Option<agent::transport::Pumped>,
) -> Result<()> {
    use agent::detect::Detector;
    use agent::preflight::{Check, Verdict};
    let grid = m.grid()?;
    println!("pre-flight check of {} (nothing is commanded)", m.autopilot.address);
    let mut checks = agent::preflight::vehicle(ap, setup, &grid, std::time::Duration::from_secs(10));
    checks.push(agent::preflight::terrain(setup, &grid));
    let t = std::time::Instant::now();
    checks.push(match detector.detect(&vec![0.0; 512 * 512], 512, 0.05) {
        Ok(_) => Check::new(
            "detector",
            Verdict::Pass,
            format!(
                "one 512 x 512 inference in {:.0} ms; thermal signature check {}",
                t.elapsed().as_secs_f64() * 1e3,
                if setup.signature.is_some() || setup.signature_absolute.is_some() { "on" } else { "off" }
            ),
        ),
        Err(e) => Check::new("detector", Verdict::Fail, format!("{e:#}")),
    });
    checks.push(match (&m.link, link, agent::preflight::standing(ap, setup, &grid)) {
        (agent::config::LinkSection::None, ..) => {
            Check::new("link", Verdict::Warn, "no [link]: nothing reaches the ground in flight (packets.hex only)")
        }
        (agent::config::LinkSection::Udp { ground, .. }, Some(p), Some(statuses)) => {
            let t = std::time::Instant::now();
            let pushed = p.with(|l| {
                statuses.iter().try_for_each(|s| l.push(&proto::wire::Message::Status(s.clone())).map(|_| ()))
            });
            let wait = std::time::Duration::from_secs(10);
            while pushed.is_ok() && p.with(|l| l.sender.pending()) > 0 && t.elapsed() < wait {
                std::thread::sleep(std::time::Duration::from_millis(20));
            }
            let left = p.with(|l| l.sender.pending());
            let _ = p.stop();
            match pushed {
                Err(e) => Check::new("link", Verdict::Fail, format!("cannot queue the drone's status: {e:#}")),
                Ok(()) if left == 0 => Check::new(
                    "link",
                    Verdict::Pass,
                    format!(
                        "the ground at {ground} acknowledged the drone's status in {:.0} ms (its map shows the drone)",
                        t.elapsed().as_secs_f64() * 1e3
                    ),
                ),
                Ok(()) => Check::new(
                    "link",
                    Verdict::Warn,
                    format!(
                        "no acknowledgement from the ground at {ground} within {wait:?} (key, drone id, mission?): \
                         messages would wait in the outbox"
                    ),
                ),
            }
        }
        (agent::config::LinkSection::Udp { .. }, _, _) => {
            Check::new("link", Verdict::Warn, "no position to report: the link was not tried")
        }
        (agent::config::LinkSection::Sbd { port, .. }, ..) => Check::new(
            "link",
            Verdict::Pass,
            format!("the SBD modem on {port} answered (`aos-agent modem` shows its signal; no credit spent here)"),
        ),
    });
    for c in &checks {
        println!("{}", c.line());
    }
    std::fs::write(out.join("preflight.json"), serde_json::to_string_pretty(&checks)?)?;
    let failed: Vec<&str> = checks.iter().filter(|c| c.verdict == Verdict::Fail).map(|c| c.item).collect();
    let warned = checks.iter().filter(|c| c.verdict == Verdict::Warn).count();
    anyhow::ensure!(failed.is_empty(), "pre-flight check failed: {}", failed.join(", "));
    println!("pre-flight check passed: {} items, {warned} warnings", checks.len());
    Ok(())
}

/// The mission file's `[link]`: the outbox in the flight's folder and what carries it.
fn open_link(
    m: &agent::config::MissionFile,
    out: &std::path::Path,
    key: &MissionKey,
    drone: DroneId,
) -> Result<(Option<agent::transport::Link>, f64)> {
    use agent::config::LinkSection;
    use agent::transport::{Carrier, Link};
    let (carrier, cfg, outbox, drain_s) = match &m.link {
        LinkSection::None => return Ok((None, 0.0)),
        LinkSection::Udp { ground, outbox, drain_s } => {
            let addr = std::net::ToSocketAddrs::to_socket_addrs(ground)
                .with_context(|| format!("[link] ground {ground}"))?
                .next()
                .with_context(|| format!("[link] ground {ground}: no address"))?;
            let udp = agent::transport::UdpTransport::connect(addr, key)?;
            (Carrier::Udp(udp), proto::link::LinkConfig::lte(), outbox, *drain_s)
        }
        LinkSection::Sbd { port, baud, mailbox_check_s, ring_alerts, outbox, drain_s } => {
            let cfg = agent::sbd::SbdConfig {
                mailbox_check_s: *mailbox_check_s,
                ring_alerts: *ring_alerts,
                ..Default::default()
            };
            println!("opening the SBD modem on {port} at {baud} baud");
            let sbd = agent::sbd::SbdTransport::open(port, *baud, key, cfg)?;
            (Carrier::Sbd(sbd), proto::link::LinkConfig::sbd(), outbox, *drain_s)
        }
    };
    let path = out.join(outbox);
    let link =
        Link::open(&path, key, drone, cfg, carrier).with_context(|| format!("[link] outbox {}", path.display()))?;
    if link.sender.pending() > 0 {
        println!("link: {} messages left from before in {}, sent first", link.sender.pending(), path.display());
    }
    Ok((Some(link), drain_s))
}

fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Replay(args) => replay(&args)?,
        Command::Sim { command: SimCommand::ExampleScene } => print!("{}", agent::sim::EXAMPLE_SCENE),
        Command::Sim { command: SimCommand::Render { scene, out } } => sim_render(&scene, &out)?,
        Command::Dataset {
            scenes,
            out,
            seed,
            windows,
            samples_per_scene,
            no_augment,
            relabel,
            distractors,
            groups,
        } => {
            anyhow::ensure!(
                distractors.is_finite() && (0.0..=10.0).contains(&distractors),
                "--distractors {distractors} must be 0..10"
            );
            anyhow::ensure!((0.0..=1.0).contains(&groups), "--groups {groups} must be 0..1");
            if windows.iter().any(|w| !(1..=30).contains(w)) {
                anyhow::bail!("--windows: every size must be 1..=30 (a simulated line has 30 frames)");
            }
            if scenes == 0 || (windows.is_empty() && samples_per_scene == 0) {
                anyhow::bail!("nothing to do: --scenes and --samples-per-scene must be > 0");
            }
            let cfg = agent::dataset::DatasetConfig {
                seed,
                scenes,
                windows,
                samples_per_scene,
                augment: !no_augment,
                relabel,
                distractors,
                groups,
            };
            let bar = indicatif::ProgressBar::new(scenes as u64).with_style(
                indicatif::ProgressStyle::with_template("{msg} [{bar:40}] {pos}/{len} scenes ({per_sec}, eta {eta})")
                    .expect("valid template")
                    .progress_chars("=> "),
            );
            bar.set_message("rendering");
            let resumed = std::sync::atomic::AtomicUsize::new(0);
            let m = agent::dataset::build(&cfg, &out, &|was_done| {
                if was_done {
                    resumed.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                }
                bar.inc(1);
            })?;
            bar.finish_and_clear();
            let persons: usize = m.samples.iter().map(|s| s.persons.len()).sum();
            println!(
                "{} samples ({} labelled persons) from {scenes} scenes ({} already done) -> {}",
                m.samples.len(),
                persons,
                resumed.into_inner(),
                out.display()
            );
        }
        Command::Eval {
            dataset,
            f6,
            line,
            windows,
            det,
            threshold,
            min_visibility,
            out,
            bootstrap,
            no_signature,
            no_peak_channel,
            counts_per_k,
            fit_signature,
            absolute,
            relative,
            signature_model,
            dump_detections,
        } => {
            anyhow::ensure!((0.0..=1.0).contains(&min_visibility), "--min-visibility must be within 0..1");
            anyhow::ensure!((0.0..=1.0).contains(&threshold), "--threshold {threshold} must be within 0..1");
            if let Some(k) = counts_per_k {
                anyhow::ensure!(k.is_finite() && k > 0.0, "--counts-per-k {k} must be a positive number");
                // A set's peak images are in kelvin already: a scale for them would be ignored.
                anyhow::ensure!(f6.is_some(), "--counts-per-k is for --f6 (a data set's peak images are in kelvin)");
            }
            let mut detector = det.load()?;
            if fit_signature {
                let d = dataset.context("--fit-signature needs --dataset")?;
                let (m, n, persons) = agent::eval::fit_signature(&d, &mut detector, min_visibility, absolute)?;
                eprintln!("fitted on {n} detections, {persons} of them persons");
                println!("{}", serde_json::to_string_pretty(&m)?);
                return Ok(());
            }
            // As flight: the absolute term where every window has its level.
            let levelled = match &dataset {
                Some(d) => agent::dataset::read_manifest(d)?.samples.iter().all(|s| s.level_c.is_some()),
                None => false,
            };
            let model = match &signature_model {
                Some(p) => agent::signature::SignatureModel::load(p)?,
                None if levelled && !relative => agent::signature::SignatureModel::shipped_absolute(),
                None => agent::signature::SignatureModel::shipped(),
            };
            if let Some(out) = dump_detections {
                let d = dataset.context("--dump-detections needs --dataset")?;
                let n = agent::eval::dump_detections(&d, &mut detector, min_visibility, &model, &out)?;
                eprintln!("{n} detections -> {}", out.display());
                return Ok(());
            }
            anyhow::ensure!(
                !(f6.is_some() && model.needs_level()),
                "the signature model has the absolute term, which needs each frame's level in °C; F6's raw TIFFs do not give it"
            );
            let images = match (dataset, f6) {
                (Some(d), _) => {
                    let check = (!no_signature).then_some(&model);
                    agent::eval::on_dataset(&d, &mut detector, min_visibility, check, !no_peak_channel)?
                }
                (None, Some(f)) => {
                    let check = (!no_signature && counts_per_k.is_some()).then_some(&model);
                    let counts_per_k = counts_per_k.filter(|_| check.is_some() || !no_peak_channel);
                    agent::eval::on_f6(&f, line, &windows, &mut detector, counts_per_k, check)?
                }
                (None, None) => anyhow::bail!("give --dataset or --f6"),
            };
            let mut report = agent::eval::report(&images, threshold);
            if bootstrap > 0 {
                let scenes = images.iter().map(|i| &i.scene).collect::<std::collections::BTreeSet<_>>().len();
                // One scene resampled is that scene every time: an interval of no width, not
                // a measure of anything.
                anyhow::ensure!(scenes >= 2, "--bootstrap resamples scenes, and this evaluation has {scenes}");
                report.intervals = Some(agent::eval::intervals(&images, bootstrap, agent::eval::BOOTSTRAP_SEED));
            }
            print!("{}", report.table());
            if let Some(out) = out {
                std::fs::write(&out, serde_json::to_string_pretty(&report)?)
                    .with_context(|| format!("cannot write {}", out.display()))?;
                println!("report -> {}", out.display());
            }
        }
        Command::Sim {
            command: SimCommand::Vehicle { listen, origin, start, flavour, speed, seed, truth, duration, on_ground },
        } => {
            anyhow::ensure!(speed > 0.0, "--speed must be > 0");
            anyhow::ensure!(origin.len() == 3, "--origin takes LAT,LON,ALT");
            anyhow::ensure!(start.len() == 3, "--start takes EAST,NORTH,UP");
            anyhow::ensure!(
                origin.iter().chain(&start).all(|v| v.is_finite())
                    && origin[0].abs() <= 90.0
                    && origin[1].abs() <= 180.0,
                "--origin needs latitude -90..90 and longitude -180..180, and --start finite metres"
            );
            let mut cfg = agent::sim::vehicle::VehicleConfig::new(
                proto::geo::Wgs84::new(origin[0], origin[1], origin[2]),
                [start[0], start[1], start[2]],
            );
            (cfg.flavour, cfg.speed, cfg.seed, cfg.truth_file) = (flavour, speed, seed, truth);
            (cfg.on_ground, cfg.start_guided) = (on_ground, !on_ground);
            let v = agent::sim::vehicle::SimVehicle::spawn(cfg, &listen)?;
            println!("simulated {flavour:?} vehicle on udp {} (connect with udpout:{})", v.addr, v.addr);
            let t0 = std::time::Instant::now();
            while duration.is_none_or(|d| t0.elapsed().as_secs_f64() < d) {
                std::thread::sleep(std::time::Duration::from_millis(200));
            }
        }
        Command::Fly { example: true, .. } => print!("{}", agent::config::EXAMPLE),
        Command::Fly { config, record, check, .. } => fly(&config.context("--config")?, record.as_deref(), check)?,
        Command::Deliver { outbox, ground_udp, sbd_port, baud, key, timeout } => {
            let key = MissionKey::from_hex(&key).map_err(anyhow::Error::msg).context("--key")?;
            anyhow::ensure!(outbox.exists(), "no outbox at {}", outbox.display());
            // Nothing held: no need for the ground or the modem to be there.
            if agent::outbox::FileOutbox::read(&outbox)?.0.is_empty() {
                println!("the outbox {} holds nothing unacknowledged", outbox.display());
                return Ok(());
            }
            let carrier = match (ground_udp, sbd_port) {
                (Some(addr), _) => agent::transport::Carrier::Udp(agent::transport::UdpTransport::connect(addr, &key)?),
                (None, Some(port)) => agent::transport::Carrier::Sbd(agent::sbd::SbdTransport::open(
                    &port,
                    baud,
                    &key,
                    agent::sbd::SbdConfig::default(),
                )?),
                (None, None) => unreachable!("clap requires one"),
            };
            let bar = indicatif::ProgressBar::new(0).with_style(
                indicatif::ProgressStyle::with_template("delivering [{bar:40}] {pos}/{len} acknowledged ({elapsed})")
                    .expect("template"),
            );
            let cfg = agent::transport::delivery_config(&carrier);
            let d = agent::transport::deliver_outbox(&outbox, &key, carrier, cfg, timeout, &mut |a, n| {
                bar.set_length(n as u64);
                bar.set_position(a as u64);
            })?;
            bar.finish_and_clear();
            anyhow::ensure!(
                d.acknowledged == d.held,
                "{} of {} messages still unacknowledged after {timeout} s; they stay in {}",
                d.held - d.acknowledged,
                d.held,
                outbox.display()
            );
            println!("delivered {} held messages; the outbox is empty", d.held);
        }
        Command::Demo {
            out,
            seed,
            rows,
            cols,
            persons,
            priors,
            mode,
            resampling,
            resample_length,
            stop_after,
            flavour,
            speed,
            time_limit,
            distractors,
            evidence_px,
            ground_udp,
            key,
            record,
            det,
        } => {
            let ground = match (ground_udp, key) {
                (Some(a), Some(k)) => Some((a, MissionKey::from_hex(&k).map_err(anyhow::Error::msg).context("--key")?)),
                _ => None,
            };
            anyhow::ensure!(speed > 0.0, "--speed must be > 0");
            anyhow::ensure!(rows > 0 && cols > 0, "--rows and --cols must be > 0");
            if let Some(why) = agent::fly::evidence_px_problem(evidence_px) {
                anyhow::bail!("--evidence-px {why}");
            }
            let search = agent::mission::SearchConfig {
                mode,
                resampling,
                resample_length_m: resample_length,
                stop_after_confirmed: stop_after,
                ..agent::mission::SearchConfig::default()
            };
            if let Some(why) = search.resample_length_problem(agent::demo::DemoConfig::default().cell_size) {
                anyhow::bail!("--resample-length: {why}");
            }
            let mut detector = det.load()?;
            let cfg = agent::demo::DemoConfig {
                seed,
                rows,
                cols,
                persons,
                priors,
                search,
                flavour,
                speed,
                time_limit_s: time_limit,
                distractors,
                ground,
                out: out.clone(),
                record: record.clone(),
                evidence_px,
                ..agent::demo::DemoConfig::default()
            };
            let bar = mission_bar(u64::from(rows) * u64::from(cols));
            let summary = agent::demo::run(&cfg, &mut detector, &mut |s, l| mission_progress(&bar, s, l))?;
            bar.finish_and_clear();
            println!(
                "persons: {} hidden, {} found, {} missed; false alerts: {}; candidates: {} ({} rejected)",
                summary.persons.len(),
                summary.found,
                summary.missed,
                summary.false_alerts,
                summary.candidates,
                summary.rejected
            );
            for p in &summary.persons {
                let err = p.error_m.map_or(String::new(), |e| format!(", nearest confirmed alert {e:.1} m away"));
                println!(
                    "  person ({:?}) at east {:.1} m, north {:.1} m: {}{err}",
                    p.pose,
                    p.position[0],
                    p.position[1],
                    if p.found { "found" } else { "missed" }
                );
            }
            println!(
                "flight: {:.0} m in {:.0} s of mission time ({:.0} s wall), {} apertures, {} frames, search ended: {}, battery {}%",
                summary.distance_m,
                summary.time_s,
                summary.wall_s,
                summary.apertures,
                summary.frames,
                summary.stop.map_or("not begun", |r| r.label()),
                summary.battery_pct.map_or("?".into(), |b| b.to_string())
            );
            println!(
                "link: {} messages, {} bytes sealed -> {}",
                summary.messages,
                summary.packet_bytes,
                out.join("packets.hex").display()
            );
            println!(
                "report: {} (map), {} (integrals), {}",
                out.join("map.png").display(),
                out.join("windows").display(),
                out.join("summary.json").display()
            );
            if let Some(r) = &record {
                println!("recording: {} (open it with `rerun {}`)", r.display(), r.display());
            }
        }
        Command::LinkSim {
            loss,
            dup,
            reorder,
            outage,
            outage_at,
            alerts,
            bundles,
            seed,
            rate,
            mtu,
            delay,
            jitter,
            restart_at,
            outbox,
        } => {
            anyhow::ensure!((0.0..1.0).contains(&loss), "--loss must be within 0..1");
            anyhow::ensure!((0.0..=1.0).contains(&dup), "--dup must be within 0..1");
            anyhow::ensure!(rate > 0.0 && mtu >= 64, "--rate must be > 0 and --mtu >= 64");
            for (name, v) in
                [("--delay", delay), ("--jitter", jitter), ("--outage", outage), ("--outage-at", outage_at)]
                    .into_iter()
                    .chain(restart_at.map(|t| ("--restart-at", t)))
            {
                anyhow::ensure!(v.is_finite() && v >= 0.0, "{name} {v}: give a number of seconds >= 0");
            }
            anyhow::ensure!(alerts > 0, "--alerts must be > 0");
            // A named outbox may be a real drone's: the simulation starts from an empty one and
            // must not delete what is there.
            if let Some(p) = &outbox {
                anyhow::ensure!(
                    !p.exists(),
                    "--outbox {}: the file exists; link-sim starts from an empty outbox, so name a new file",
                    p.display()
                );
            }
            let tmp = std::env::temp_dir().join(format!("aos-link-sim-{}.outbox", std::process::id()));
            let outbox_path = outbox.unwrap_or(tmp.clone());
            let _ = std::fs::remove_file(&tmp);
            let cfg = agent::linksim::LinkSimConfig {
                seed,
                alerts,
                bundles,
                model: agent::linksim::LinkModel {
                    loss,
                    dup,
                    reorder,
                    delay_s: delay,
                    jitter_s: jitter,
                    rate_bytes_per_s: rate,
                    mtu,
                    outages: if outage > 0.0 { vec![(outage_at, outage_at + outage)] } else { vec![] },
                },
                link: proto::link::LinkConfig {
                    mtu,
                    rate_bytes_per_s: rate,
                    burst_bytes: rate.max(mtu as f64),
                    ..proto::link::LinkConfig::lte()
                },
                alert_interval_s: 1.0,
                restart_at_s: restart_at,
                outbox: Some(outbox_path.clone()),
                max_time_s: 10.0 * 86400.0,
            };
            let s = agent::linksim::run(&cfg)?;
            if outbox_path == tmp {
                let _ = std::fs::remove_file(&tmp);
            }
            println!("{}", s.line());
            tracing::info!(
                time_s = s.time_s,
                alert_size = s.alert_size,
                duplicates_received = s.duplicates_received,
                "link-sim"
            );
        }
        Command::Study {
            scenarios,
            rows,
            cols,
            cell_size,
            priors,
            seed,
            budget,
            recall,
            falloff,
            person_visibility,
            distractors,
            clutter,
            drop_tolerance,
            resampling,
            value_ref,
            pod,
            resample_length,
            out,
        } => {
            let grid = proto::grid::GridSpec::new(0.0, 0.0, cell_size, rows, cols)
                .map_err(|e| anyhow::anyhow!("grid: {e}"))?;
            anyhow::ensure!(scenarios > 0, "--scenarios must be > 0");
            anyhow::ensure!((0.0..=1.0).contains(&recall), "--recall must be within 0..1");
            anyhow::ensure!(distractors >= 0.0 && clutter >= 0.0, "--distractors and --clutter must be >= 0");
            anyhow::ensure!((0.0..=1.0).contains(&falloff), "--falloff must be within 0..1");
            let &[vis_lo, vis_hi] = person_visibility.as_slice() else {
                anyhow::bail!("--person-visibility takes LO,HI")
            };
            anyhow::ensure!(
                (0.0..=1.0).contains(&vis_lo) && (vis_lo..=1.0).contains(&vis_hi),
                "--person-visibility {vis_lo},{vis_hi}: need 0 <= LO <= HI <= 1"
            );
            let model = agent::study::SensorModel {
                recall,
                falloff,
                person_visibility: [vis_lo, vis_hi],
                distractors_per_cell: distractors,
                clutter_per_look: clutter,
                ..Default::default()
            };
            anyhow::ensure!((0.0..=1.0).contains(&drop_tolerance), "--drop-tolerance must be within 0..1");
            anyhow::ensure!(value_ref > 0.0 && value_ref < 1.0, "--value-ref must be within 0..1 (exclusive)");
            anyhow::ensure!((0.0..=1.0).contains(&pod), "--pod must be within 0..1");
            let cfg = agent::mission::SearchConfig {
                budget_m: budget,
                pod,
                resample_length_m: resample_length,
                drop_tolerance,
                resampling,
                value_ref,
                ..Default::default()
            };
            if let Some(why) = cfg.resample_length_problem(cell_size) {
                anyhow::bail!("--resample-length: {why}");
            }
            let bar = indicatif::ProgressBar::new((scenarios * priors.len()) as u64).with_style(
                indicatif::ProgressStyle::with_template(
                    "{msg} [{bar:40}] {pos}/{len} scenarios ({per_sec}, eta {eta})",
                )
                .expect("valid template")
                .progress_chars("=> "),
            );
            bar.set_message("searching");
            let rows = agent::study::run(scenarios, grid, &priors, &cfg, &model, seed, &|| bar.inc(1));
            bar.finish_and_clear();
            print!("{}", agent::study::table(&rows));
            if let Some(out) = out {
                let doc = serde_json::json!({ "grid": grid, "sensor_model": model, "search": cfg, "rows": rows });
                std::fs::write(&out, serde_json::to_string_pretty(&doc)?)
                    .with_context(|| format!("cannot write {}", out.display()))?;
                println!("rows -> {}", out.display());
            }
        }
        Command::Modem { port, baud } => {
            let serial = agent::sbd::open_port(&port, baud)?;
            let mut modem =
                agent::sbd::Modem::new(serial).with_context(|| format!("the SBD modem on {port} at {baud} baud"))?;
            let imei = modem.imei()?;
            let bars = modem.signal()?;
            let reg = agent::sbd::registration_status(modem.registration()?);
            println!("SBD modem on {port}: IMEI {imei}, signal {bars}/5, SBD registration: {reg}");
            if bars < 2 {
                println!("(a session is unlikely below 2 bars: give the antenna a clear view of the sky)");
            }
        }
        Command::Keygen => {
            let key: [u8; 32] = rand::random();
            println!("{}", MissionKey::from_bytes(key).to_hex());
        }
        Command::Packets { key, drone, seq } => {
            let key = MissionKey::from_hex(&key).map_err(anyhow::Error::msg).context("--key")?;
            let mut sealer = Sealer::new(&key, DroneId(drone), Direction::Downlink, seq);
            let packets = agent::report::seal_all(&mut sealer, &agent::report::scripted_detection()?)?;
            let mut out = std::io::stdout().lock();
            for p in &packets {
                writeln!(out, "{}", hex::encode(&p.bytes))?;
            }
            tracing::info!(packets = packets.len(), next_seq = sealer.next_seq(), "sealed");
        }
    }
    Ok(())
}

fn sim_render(scene: &std::path::Path, out: &std::path::Path) -> Result<()> {
    use agent::sim::{SceneConfig, World, output};
    let text = std::fs::read_to_string(scene).with_context(|| format!("cannot read scene {}", scene.display()))?;
    let cfg = SceneConfig::from_toml(&text)
        .map_err(anyhow::Error::msg)
        .with_context(|| format!("scene {}", scene.display()))?;
    let started = std::time::Instant::now();
    let world = World::generate(&cfg)?;
    let generated = started.elapsed();
    let frames = (cfg.flight.length_m / (cfg.flight.speed_mps * cfg.flight.frame_interval_s) + 1e-9).floor() as u64 + 1;
    let bar = indicatif::ProgressBar::new(frames).with_style(
        indicatif::ProgressStyle::with_template("{msg} [{bar:40}] {pos}/{len} frames ({per_sec}, eta {eta})")
            .expect("valid template")
            .progress_chars("=> "),
    );
    bar.set_message("rendering");
    let mut flight = output::render_flight(&cfg, &world, &|| bar.inc(1));
    bar.finish_and_clear();
    output::write_flight(&cfg, &mut flight, out)?;
    let occl: f64 =
        flight.truth.frames.iter().map(|f| f.occlusion).sum::<f64>() / flight.truth.frames.len().max(1) as f64;
    let persons = world.objects.iter().filter(|o| o.kind == agent::sim::scene::ObjectKind::Person).count();
    println!(
        "{} frames -> {} (world {:.2} s, {} occluders, {} persons; mean single-frame occlusion {:.0} %; total {:.2} s)",
        flight.images.len(),
        out.display(),
        generated.as_secs_f64(),
        world.splats.splats.len(),
        persons,
        occl * 100.0,
        started.elapsed().as_secs_f64()
    );
    Ok(())
}

fn replay(a: &ReplayArgs) -> Result<()> {
    anyhow::ensure!((0.0..=1.0).contains(&a.threshold), "--threshold {} must be within 0..1", a.threshold);
    if let Some(k) = a.counts_per_k {
        anyhow::ensure!(k.is_finite() && k > 0.0, "--counts-per-k {k} must be a positive number");
        anyhow::ensure!(a.detect, "--counts-per-k is for --detect (the thermal signature check of detections)");
    }
    anyhow::ensure!(
        a.signature_model.is_none() || a.counts_per_k.is_some(),
        "--signature-model needs --counts-per-k (the check is off without the camera's scale)"
    );
    let signature = match (&a.signature_model, a.counts_per_k) {
        (Some(p), Some(k)) => Some((agent::signature::SignatureModel::load(p)?, k)),
        (None, Some(k)) => Some((agent::signature::SignatureModel::shipped(), k)),
        _ => None,
    };
    use agent::preprocess::{CameraModel, Normalise, Preprocessor};
    use agent::replay::{Recording, VirtualChoice, surface_from_args};
    let model = match a.camera {
        Camera::FlirVuePro => CameraModel::FlirVuePro,
        Camera::HdmiGrabber => CameraModel::HdmiGrabber,
        Camera::Undistorted => CameraModel::Undistorted,
    };
    let normalise = match a.normalise {
        Norm::None => Normalise::None,
        Norm::Mean => Normalise::Mean,
        Norm::Median => Normalise::Median,
    };
    let f_factor = a.f_factor.unwrap_or(model.default_f_factor());
    if !(0.05..5.0).contains(&f_factor) {
        anyhow::bail!("--f-factor {f_factor} must be between 0.05 and 5");
    }
    let choice = match a.r#virtual.as_str() {
        "center" | "centre" => VirtualChoice::Centre,
        s => VirtualChoice::Index(s.parse().with_context(|| format!("--virtual {s}: expected `center` or an index"))?),
    };
    let surface = surface_from_args(a.plane, a.dem.as_deref(), None)?;
    let pre = Preprocessor::new(model, agent::pose::Pinhole { size: 512, f_factor }, normalise);
    let rec = Recording::load(&a.images, &a.poses, &pre)?;
    let engine = if a.gpu { agent::replay::Engine::gpu_or_cpu() } else { agent::replay::Engine::Cpu };
    let n = rec.frames.len();
    let w = a.window.unwrap_or(n);
    if w == 0 || w > n {
        anyhow::bail!("--window {w}: the pose file has {n} frames");
    }
    std::fs::create_dir_all(&a.out).with_context(|| format!("cannot create {}", a.out.display()))?;
    let bar = indicatif::ProgressBar::new((n - w + 1) as u64).with_style(
        indicatif::ProgressStyle::with_template("integrating [{bar:40}] {pos}/{len} windows").expect("template"),
    );
    let mut detector = if a.detect { Some(a.det.load()?) } else { None };
    let frame = match a.origin.as_deref() {
        Some([lat, lon, alt]) => {
            let o = proto::geo::Wgs84::new(*lat, *lon, *alt);
            if !o.is_valid() {
                anyhow::bail!("--origin {lat},{lon},{alt} is not a valid position");
            }
            Some(proto::geo::MissionFrame::new(o))
        }
        _ => None,
    };
    let mut found = Vec::new();
    let mut emit = |integral: &agent::integrate::Integral, report: agent::replay::WindowReport| -> Result<()> {
        let end = report.window;
        if let Some(d) = detector.as_mut() {
            // The peak image (the check's and a two-channel model's) needs the camera's scale.
            let sig = match &signature {
                Some((_, counts_per_k)) => {
                    agent::signature::Signature::new(&rec.peak(end - w..end, choice, &surface)?, *counts_per_k)
                }
                None => None,
            };
            let check = signature.as_ref().map(|(m, _)| m);
            for det in agent::signature::detect_window(d, integral, w, sig.as_ref(), check, 0.05)? {
                let world = agent::detect::geolocate(&det, &report.virtual_pose, &pre.out, &surface);
                let wgs84 = world.zip(frame.as_ref()).map(|(p, f)| {
                    let g = f.to_wgs84(&proto::geo::Enu::new(p.x, p.y, p.z));
                    [g.lat_deg, g.lon_deg, g.alt_m]
                });
                found.push(agent::detect::WindowDetection {
                    window: end,
                    x: det.x,
                    y: det.y,
                    w: det.w,
                    h: det.h,
                    confidence: det.confidence,
                    alert: det.confidence >= a.threshold,
                    world: world.map(|p| [p.x, p.y, p.z]),
                    wgs84,
                });
            }
        }
        let png = a.out.join(format!("integral-{end}.png"));
        image::GrayImage::from_raw(512, 512, integral.to_u8())
            .context("integral size")?
            .save(&png)
            .with_context(|| format!("cannot write {}", png.display()))?;
        let json = a.out.join(format!("integral-{end}.json"));
        std::fs::write(&json, serde_json::to_string_pretty(&report)?)
            .with_context(|| format!("cannot write {}", json.display()))?;
        bar.inc(1);
        Ok(())
    };
    if a.sliding {
        rec.integrate_sliding(w, choice, &surface, emit)?;
    } else {
        for end in w..=n {
            let (integral, report) = rec.integrate_with(end - w..end, choice, &surface, &engine)?;
            emit(&integral, report)?;
        }
    }
    bar.finish_and_clear();
    println!("{} window(s) of {w} frames -> {} ({})", n - w + 1, a.out.display(), surface.describe());
    if a.detect {
        let path = a.out.join("detections.json");
        std::fs::write(&path, serde_json::to_string_pretty(&found)?)
            .with_context(|| format!("cannot write {}", path.display()))?;
        let alerts = found.iter().filter(|d| d.alert).count();
        println!("{} detections ({alerts} at >= {:.0} %) -> {}", found.len(), a.threshold * 100.0, path.display());
    }
    Ok(())
}
