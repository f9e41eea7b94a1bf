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
    /// Output folder for integral-<K>.png and integral-<K>.json.
    #[arg(long)]
    out: std::path::PathBuf,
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
    for end in w..=n {
        let (integral, report) = rec.integrate_with(end - w..end, choice, &surface, &engine)?;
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
    Ok(())
}
