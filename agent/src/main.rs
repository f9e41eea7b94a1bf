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
    /// Output folder for integral-<K>.png and integral-<K>.json (and detections.json).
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
    /// K in integral-<K> is the 1-based index, in time order, of the window's last frame.
    Replay(ReplayArgs),
    /// The simulator: procedural forest, thermal camera, pose errors.
    Sim {
        #[command(subcommand)]
        command: SimCommand,
    },
    /// Build a labelled detector training or test set from simulated scenes (see
    /// `agent::dataset`): integral images, YOLO label files and a JSON manifest. Deterministic
    /// from --seed; an interrupted run resumes (finished scenes are kept).
    Dataset {
        /// Number of scenes to render.
        #[arg(long)]
        scenes: usize,
        /// Output folder.
        #[arg(long)]
        out: std::path::PathBuf,
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Window sizes, one sample each per scene (e.g. `1,5,10,15,20,25,30` for a test set).
        /// Default: --samples-per-scene sizes drawn from 1..=30.
        #[arg(long, value_delimiter = ',')]
        windows: Vec<usize>,
        #[arg(long, default_value_t = 6)]
        samples_per_scene: usize,
        /// No rotation or DEM-offset augmentation (for test sets).
        #[arg(long)]
        no_augment: bool,
        /// Recompute the labels of an existing set (same options) without writing images.
        #[arg(long)]
        relabel: bool,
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
        #[arg(long, default_value_t = 0.10)]
        threshold: f32,
        /// Write the full report (per N, per scene) as JSON here.
        #[arg(long)]
        out: Option<std::path::PathBuf>,
    },
    /// Print a fresh random 256-bit mission key (64 hex digits) for the agent and the ground.
    Keygen,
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

fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Replay(args) => replay(&args)?,
        Command::Sim { command: SimCommand::ExampleScene } => print!("{}", agent::sim::EXAMPLE_SCENE),
        Command::Sim { command: SimCommand::Render { scene, out } } => sim_render(&scene, &out)?,
        Command::Dataset { scenes, out, seed, windows, samples_per_scene, no_augment, relabel } => {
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
        Command::Eval { dataset, f6, line, windows, det, threshold, out } => {
            let mut detector = det.load()?;
            let images = match (dataset, f6) {
                (Some(d), _) => agent::eval::on_dataset(&d, &mut detector)?,
                (None, Some(f)) => agent::eval::on_f6(&f, line, &windows, &mut detector)?,
                (None, None) => anyhow::bail!("give --dataset or --f6"),
            };
            let report = agent::eval::report(&images, threshold);
            print!("{}", report.table());
            if let Some(out) = out {
                std::fs::write(&out, serde_json::to_string_pretty(&report)?)
                    .with_context(|| format!("cannot write {}", out.display()))?;
                println!("report -> {}", out.display());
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
    for end in w..=n {
        let (integral, report) = rec.integrate_with(end - w..end, choice, &surface, &engine)?;
        if let Some(d) = detector.as_mut() {
            use agent::detect::Detector;
            for det in d.detect(&integral.normalised(), integral.size, 0.05)? {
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
