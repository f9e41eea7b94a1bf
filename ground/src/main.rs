//! `aos-ground`: the ground station's command line.

use anyhow::{Context, Result};
use clap::{Parser, Subcommand, ValueEnum};
use proto::Direction;
use proto::wire::MissionKey;
use std::io::{BufRead, Write};

#[derive(Parser)]
#[command(name = "aos-ground", version, about = "aos-sar ground station: receive, store and show what the drone finds")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Clone, Copy, ValueEnum)]
enum Dir {
    /// Drone to ground.
    Downlink,
    /// Ground to drone.
    Uplink,
}

#[derive(Subcommand)]
enum UserCommand {
    /// Add a user; the password is read from stdin (one line).
    Add {
        /// The ground station's SQLite database.
        #[arg(long)]
        db: std::path::PathBuf,
        /// Login name (1 to 64 characters).
        #[arg(long)]
        name: String,
        /// operator: edits priors, sends commands, manages users; team: reads the map.
        #[arg(long, value_enum)]
        role: ground::store::Role,
        /// Read the password from stdin (required: passwords never go on the command line).
        #[arg(long, required = true)]
        password_stdin: bool,
    },
    /// List the users and their roles.
    List {
        /// The ground station's SQLite database.
        #[arg(long)]
        db: std::path::PathBuf,
    },
    /// Remove a user and end their sessions (not the last operator).
    Remove {
        /// The ground station's SQLite database.
        #[arg(long)]
        db: std::path::PathBuf,
        /// The user to remove.
        #[arg(long)]
        name: String,
    },
    /// Set a user's password, read from stdin (one line); their sessions end.
    Passwd {
        /// The ground station's SQLite database.
        #[arg(long)]
        db: std::path::PathBuf,
        /// The user whose password changes.
        #[arg(long)]
        name: String,
        /// Read the new password from stdin (required: passwords never go on the command line).
        #[arg(long, required = true)]
        password_stdin: bool,
    },
}

#[derive(Subcommand)]
enum MissionCommand {
    /// Create a mission: a grid of square cells over the mission frame at --origin.
    Add {
        /// The ground station's SQLite database.
        #[arg(long)]
        db: std::path::PathBuf,
        /// The mission's name, as the map shows it (1 to 200 characters).
        #[arg(long)]
        name: String,
        /// Mission origin: LAT,LON,ALT (degrees, degrees, metres above the ellipsoid).
        #[arg(long, value_parser = parse_origin)]
        origin: proto::Wgs84,
        /// Grid size, ROWSxCOLS.
        #[arg(long, value_parser = parse_grid)]
        grid: (u16, u16),
        /// Cell edge, metres.
        #[arg(long, default_value_t = 30.0)]
        cell_size: f64,
        /// Centre the grid on the origin (otherwise the origin is its south-west corner).
        #[arg(long)]
        centred: bool,
        /// The drone that flies it (its id on the link).
        #[arg(long, default_value_t = 1)]
        drone: u16,
        /// How the drone searches the grid.
        #[arg(long, value_enum, default_value_t = Mode::Adaptive)]
        mode: Mode,
    },
    /// List missions as JSON lines.
    List {
        /// The ground station's SQLite database.
        #[arg(long)]
        db: std::path::PathBuf,
    },
}

#[derive(Clone, Copy, ValueEnum)]
enum Mode {
    /// A lawnmower over the cells, in order.
    Predefined,
    /// The paper's potential field over the priors, re-sampling weak detections.
    Adaptive,
    /// As adaptive, with the cells' probabilities updated by each scan instead of zeroed.
    Bayesian,
}

fn parse_origin(s: &str) -> Result<proto::Wgs84, String> {
    let v: Vec<f64> =
        s.split(',').map(|x| x.trim().parse::<f64>()).collect::<Result<_, _>>().map_err(|e| e.to_string())?;
    let w = match v[..] {
        [lat, lon] => proto::Wgs84::new(lat, lon, 0.0),
        [lat, lon, alt] => proto::Wgs84::new(lat, lon, alt),
        _ => return Err("expected LAT,LON[,ALT]".into()),
    };
    if w.is_valid() { Ok(w) } else { Err("latitude must be -90..90 and longitude -180..180".into()) }
}

fn parse_grid(s: &str) -> Result<(u16, u16), String> {
    let (r, c) = s.split_once(['x', 'X']).ok_or("expected ROWSxCOLS, e.g. 8x8")?;
    Ok((r.trim().parse().map_err(|e| format!("rows: {e}"))?, c.trim().parse().map_err(|e| format!("cols: {e}"))?))
}

#[derive(Subcommand)]
enum Command {
    /// Open hex packets (one per line, from --input or stdin) with the mission key and print one
    /// JSON line each: the decoded message, or why it was rejected; a summary goes to stderr.
    Inspect {
        /// Mission key, 64 hex digits.
        #[arg(long, env = "AOS_MISSION_KEY", hide_env_values = true)]
        key: String,
        /// Which way the packets travelled.
        #[arg(long, value_enum, default_value_t = Dir::Downlink)]
        direction: Dir,
        /// File of hex packets; stdin when absent.
        #[arg(long)]
        input: Option<std::path::PathBuf>,
    },
    /// Run the ground server: the link (UDP, RockBLOCK webhook at /link/rockblock), the store,
    /// the REST API (documented at /api/openapi.json), live events, share links and offline
    /// map tiles. Stops on Ctrl-C.
    Serve {
        /// The ground station's SQLite database (created where missing, migrated).
        #[arg(long)]
        db: std::path::PathBuf,
        /// HTTP address.
        #[arg(long, default_value = "127.0.0.1:8080")]
        listen: std::net::SocketAddr,
        /// UDP address for the link (direct radio or LTE).
        #[arg(long)]
        udp: Option<std::net::SocketAddr>,
        /// Mission key, 64 hex digits.
        #[arg(long, env = "AOS_MISSION_KEY", hide_env_values = true)]
        key: String,
        /// RockBLOCK mobile-terminated API endpoint (acks over Iridium), e.g.
        /// <https://rockblock.rock7.com/rockblock/MT>
        #[arg(long)]
        rockblock_mt: Option<String>,
        /// RockBLOCK account user name for --rockblock-mt.
        #[arg(long, env = "AOS_ROCKBLOCK_USER", default_value = "")]
        rockblock_user: String,
        /// RockBLOCK account password for --rockblock-mt (better from the environment).
        #[arg(long, env = "AOS_ROCKBLOCK_PASSWORD", hide_env_values = true, default_value = "")]
        rockblock_password: String,
        /// Root certificates (PEM) to trust for --rockblock-mt instead of the bundled public
        /// ones (an endpoint behind a private CA).
        #[arg(long, requires = "rockblock_mt")]
        rockblock_ca: Option<std::path::PathBuf>,
        /// Terrain for the map's hillshade tiles: a GeoTIFF in a projected CRS (UTM, a national
        /// grid; named in its GeoKeys or by --dem-crs), or a mission-frame GeoTIFF as `aos-agent`
        /// writes them (placed in the frame of the newest open mission).
        #[arg(long)]
        dem: Option<std::path::PathBuf>,
        /// The CRS of --dem when its GeoKeys name none or the wrong one: `EPSG:CODE` or a PROJ
        /// string such as "+proj=utm +zone=33 +datum=WGS84".
        #[arg(long, requires = "dem")]
        dem_crs: Option<String>,
        /// The web UI's folder (`scripts/build-web.sh` builds it into target/web).
        #[arg(long)]
        web: Option<std::path::PathBuf>,
        /// An online map drawn over the offline hillshade where it loads, as a URL template
        /// (`https://tile.example.org/{z}/{x}/{y}.png`); phones without internet still get the
        /// hillshade. None by default: the station needs no internet.
        #[arg(long)]
        online_tiles: Option<String>,
        /// Attribution of --online-tiles, as its licence asks (e.g. "© OpenStreetMap contributors").
        #[arg(long, requires = "online_tiles", default_value = "online map")]
        online_tiles_attribution: String,
    },
    /// The whole system on this machine: the ground server with a demo mission, a simulated
    /// drone running the real agent over an SBD-like lossy link, and the web UI. Prints the
    /// operator's password and a team link; open the map, paint priors, watch the search.
    Demo {
        /// HTTP address of the server (the map is at http://ADDR/).
        #[arg(long, default_value = "127.0.0.1:8080")]
        listen: std::net::SocketAddr,
        /// The database (default: a fresh one under --out).
        #[arg(long)]
        db: Option<std::path::PathBuf>,
        /// Simulated seconds per wall second.
        #[arg(long, default_value_t = 10.0)]
        speed: f64,
        /// End after this many wall seconds: the search takes at most 60 % of them, the flight
        /// home and the link's delivery of what is left the rest (default: when the flight is
        /// over and Ctrl-C is pressed).
        #[arg(long)]
        duration: Option<f64>,
        /// The web UI's folder (default target/web when built there).
        #[arg(long)]
        web: Option<std::path::PathBuf>,
        /// Seed of the simulated forest, persons and link.
        #[arg(long, default_value_t = 7)]
        seed: u64,
        /// Search grid, ROWSxCOLS cells of 30 m.
        #[arg(long, value_parser = parse_grid, default_value = "3x3")]
        grid: (u16, u16),
        /// Persons hidden in the forest.
        #[arg(long, default_value_t = 2)]
        persons: usize,
        /// Datagram loss each way on the emulated link (0..1); with `--link sbd`, the share of
        /// sessions that find no satellite.
        #[arg(long, default_value_t = 0.1)]
        loss: f64,
        /// The drone's link: `udp`, SBD-sized datagrams over an emulated lossy link; or `sbd`,
        /// the drone's Iridium SBD driver against a simulated 9603 modem and gateway, which
        /// posts to the ground's RockBLOCK webhook and takes its MT API's messages (ring
        /// alerts, sessions of 10 simulated seconds; evidence crops of 32 px).
        #[arg(long, value_enum, default_value_t = ground::demo::DemoLink::Udp)]
        link: ground::demo::DemoLink,
        /// Side of the drone's evidence crops, pixels (16..96): 96 registers best under dense
        /// canopy; 64, under half the bytes, is the least at which the enhancement finds the
        /// canopy's pixels; 32, under a seventh, is what a drone on Iridium SBD sends [default:
        /// 96, with `--link sbd` 32].
        #[arg(long)]
        evidence_px: Option<u8>,
        /// Where the demo writes the database (by default) and the agent's report.
        #[arg(long, default_value = "target/ground-demo")]
        out: std::path::PathBuf,
    },
    /// Manage missions (also possible through the API as an operator).
    Mission {
        #[command(subcommand)]
        command: MissionCommand,
    },
    /// Manage users (`user add` creates the first operator; there is no default password).
    User {
        #[command(subcommand)]
        command: UserCommand,
    },
    /// Make a consistent copy of the database, also while the server runs.
    Backup {
        /// The ground station's SQLite database.
        #[arg(long)]
        db: std::path::PathBuf,
        /// Where the copy goes (a new file, unless --force).
        #[arg(long)]
        to: std::path::PathBuf,
        /// Replace --to if it exists (an older backup).
        #[arg(long)]
        force: bool,
    },
}

/// One line from stdin, without its line end.
fn password_from_stdin() -> Result<String> {
    let mut password = String::new();
    std::io::stdin().read_line(&mut password).context("reading the password from stdin")?;
    Ok(password.trim_end_matches(['\r', '\n']).to_string())
}

fn main() -> std::process::ExitCode {
    tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::from_default_env())
        .with_writer(std::io::stderr)
        .init();
    match run(Cli::parse()) {
        Ok(()) => std::process::ExitCode::SUCCESS,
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
        Command::Mission {
            command: MissionCommand::Add { db, name, origin, grid, cell_size, centred, drone, mode },
        } => {
            let (rows, cols) = grid;
            let (w, h) = (f64::from(cols) * cell_size, f64::from(rows) * cell_size);
            let (e0, n0) = if centred { (-w / 2.0, -h / 2.0) } else { (0.0, 0.0) };
            let spec =
                proto::GridSpec::new(e0, n0, cell_size, rows, cols).map_err(|e| anyhow::anyhow!("--grid: {e}"))?;
            let mode = match mode {
                Mode::Predefined => proto::SearchMode::Predefined,
                Mode::Adaptive => proto::SearchMode::Adaptive,
                Mode::Bayesian => proto::SearchMode::Bayesian,
            };
            let store = ground::store::Store::open(&db)?;
            let m = store.create_mission(&name, drone, origin, spec, mode)?;
            println!("{}", serde_json::to_string(&m)?);
        }
        Command::Demo { listen, db, speed, duration, web, seed, grid, persons, loss, link, evidence_px, out } => {
            anyhow::ensure!(speed > 0.0 && speed.is_finite(), "--speed must be > 0");
            anyhow::ensure!((0.0..1.0).contains(&loss), "--loss must be in 0..1");
            let sbd = link == ground::demo::DemoLink::Sbd;
            let evidence_px = evidence_px.unwrap_or(if sbd { 32 } else { agent::fly::EVIDENCE_PX });
            if let Some(why) = agent::fly::evidence_px_problem(evidence_px) {
                anyhow::bail!("--evidence-px {why}");
            }
            // As `[link] kind = "sbd"` asks of a mission file: larger bundles would hold the
            // link for hours.
            anyhow::ensure!(!sbd || evidence_px == 32, "--link sbd needs --evidence-px 32, not {evidence_px}");
            anyhow::ensure!(duration.is_none_or(|d| d > 0.0), "--duration must be > 0");
            let db = match db {
                Some(d) => d,
                None => {
                    let d = out.join("ground.db");
                    std::fs::create_dir_all(&out)?;
                    for ext in ["", "-wal", "-shm"] {
                        let _ = std::fs::remove_file(format!("{}{ext}", d.display()));
                    }
                    d
                }
            };
            let web = web.or_else(|| {
                let d = std::path::PathBuf::from("target/web");
                d.join("index.html").exists().then_some(d)
            });
            let opts = ground::demo::DemoOptions {
                listen,
                db,
                speed,
                duration,
                web,
                seed,
                rows: grid.0,
                cols: grid.1,
                persons,
                loss,
                link,
                evidence_px,
                out: out.join("agent"),
            };
            let rt = tokio::runtime::Runtime::new()?;
            rt.block_on(ground::demo::run(opts))?;
        }
        Command::Mission { command: MissionCommand::List { db } } => {
            anyhow::ensure!(db.exists(), "no database at {}", db.display());
            let store = ground::store::Store::open(&db)?;
            for m in store.missions()? {
                println!("{}", serde_json::to_string(&m)?);
            }
        }
        Command::Serve {
            db,
            listen,
            udp,
            key,
            rockblock_mt,
            rockblock_user,
            rockblock_password,
            rockblock_ca,
            dem,
            dem_crs,
            web,
            online_tiles,
            online_tiles_attribution,
        } => {
            let key = MissionKey::from_hex(&key).map_err(anyhow::Error::msg).context("--key")?;
            let ca_pem = match &rockblock_ca {
                Some(p) => Some(std::fs::read(p).with_context(|| format!("--rockblock-ca {}", p.display()))?),
                None => None,
            };
            let rockblock_mt = rockblock_mt.map(|endpoint| ground::link::RockBlockMt {
                endpoint,
                username: rockblock_user,
                password: rockblock_password,
                ca_pem,
            });
            let rt = tokio::runtime::Runtime::new()?;
            rt.block_on(async {
                let mut cfg = ground::server::ServerConfig::new(db, listen, key);
                (cfg.udp, cfg.rockblock_mt) = (udp, rockblock_mt);
                if let Some(w) = &web {
                    anyhow::ensure!(
                        w.join("index.html").exists(),
                        "--web {}: no index.html there (build it with scripts/build-web.sh)",
                        w.display()
                    );
                }
                cfg.web = web;
                cfg.online_tiles = online_tiles.map(|u| (u, online_tiles_attribution));
                if let Some(p) = &dem {
                    let t = agent::dem::Dem::from_geotiff(p, (0.0, 0.0))
                        .with_context(|| format!("--dem {}", p.display()))?;
                    let epsg = agent::dem::Dem::geotiff_epsg(p).with_context(|| format!("--dem {}", p.display()))?;
                    cfg.terrain_crs = dem_crs.or(epsg.map(|c| format!("EPSG:{c}")));
                    match &cfg.terrain_crs {
                        Some(crs) => println!("terrain {} in {crs}", p.display()),
                        None => println!("terrain {} in the frame of the newest open mission", p.display()),
                    }
                    cfg.terrain = Some(std::sync::Arc::new(t));
                }
                let server = ground::server::start(cfg).await?;
                println!("aos-ground on http://{}", server.http);
                if let Some(u) = server.udp {
                    println!("link on udp {u}");
                }
                tokio::signal::ctrl_c().await?;
                server.stop().await;
                anyhow::Ok(())
            })?;
        }
        Command::User { command: UserCommand::Add { db, name, role, password_stdin: _ } } => {
            let password = password_from_stdin()?;
            let store = ground::store::Store::open(&db)?;
            store.add_user(&name, role, &password)?;
            println!("user {name} ({role:?}) added to {}", db.display());
        }
        Command::User { command: UserCommand::List { db } } => {
            anyhow::ensure!(db.exists(), "no database at {}", db.display());
            for (name, role, _) in ground::store::Store::open(&db)?.users()? {
                println!("{name}\t{role:?}");
            }
        }
        Command::User { command: UserCommand::Remove { db, name } } => {
            anyhow::ensure!(db.exists(), "no database at {}", db.display());
            anyhow::ensure!(ground::store::Store::open(&db)?.remove_user(&name)?, "no user named {name:?}");
            println!("user {name} removed from {}", db.display());
        }
        Command::User { command: UserCommand::Passwd { db, name, password_stdin: _ } } => {
            anyhow::ensure!(db.exists(), "no database at {}", db.display());
            let password = password_from_stdin()?;
            anyhow::ensure!(ground::store::Store::open(&db)?.set_password(&name, &password)?, "no user named {name:?}");
            println!("password of {name} set; their sessions ended");
        }
        Command::Backup { db, to, force } => {
            anyhow::ensure!(db.exists(), "no database at {}", db.display());
            anyhow::ensure!(force || !to.exists(), "{} exists; add --force to replace it", to.display());
            let store = ground::store::Store::open(&db)?;
            store.backup(&to)?;
            println!("{} -> {}", db.display(), to.display());
        }
        Command::Inspect { key, direction, input } => {
            let key = MissionKey::from_hex(&key).map_err(anyhow::Error::msg).context("--key")?;
            let direction = match direction {
                Dir::Downlink => Direction::Downlink,
                Dir::Uplink => Direction::Uplink,
            };
            let reader: Box<dyn BufRead> = match &input {
                Some(p) => Box::new(std::io::BufReader::new(
                    std::fs::File::open(p).with_context(|| format!("cannot open {}", p.display()))?,
                )),
                None => Box::new(std::io::stdin().lock()),
            };
            let mut inspector = ground::inspect::Inspector::new(&key, direction);
            let mut out = std::io::stdout().lock();
            for line in reader.lines() {
                let line = line.context("reading packets")?;
                if line.trim().is_empty() {
                    continue;
                }
                serde_json::to_writer(&mut out, &inspector.inspect_hex(&line))?;
                writeln!(out)?;
            }
            let r = inspector.rejected();
            eprintln!(
                "accepted {} rejected {} (not hex {}, forged {}, replayed {}, truncated {}, oversize {}, unknown version {}, unknown kind {}, wrong direction {}, malformed {})",
                inspector.accepted(),
                r.total() + inspector.not_hex(),
                inspector.not_hex(),
                r.forged,
                r.replayed,
                r.truncated,
                r.oversize,
                r.unknown_version,
                r.unknown_kind,
                r.wrong_direction,
                r.malformed
            );
        }
    }
    Ok(())
}
