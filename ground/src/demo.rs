//! `aos-ground demo`: the whole system on one machine. The ground server (store, link, API,
//! web UI, hillshade tiles of the demo terrain) with a demo mission and an operator account; a
//! simulated drone running the real agent (planner, MAVLink autopilot against the simulated
//! vehicle, simulated thermal camera, integration, the shipped detector, re-sampling) reporting
//! over an SBD-like lossy loopback link (340-byte datagrams, seconds of latency, loss,
//! reordering), or with `--link sbd` through its Iridium SBD driver, a simulated 9603 modem and
//! gateway, the ground's RockBLOCK webhook and a stand-in of the RockBLOCK MT API; the
//! operator's priors and commands go up the same link and change the plan.

use crate::server::{ServerConfig, start};
use crate::store::{PriorsRow, Role, Store};
use agent::linksim::{LinkModel, UdpRelay};
use anyhow::{Context, Result};
use proto::link::LinkConfig;
use proto::wire::MissionKey;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::{Duration, Instant};

/// How to run the demo.
#[derive(Debug, Clone)]
pub struct DemoOptions {
    pub listen: SocketAddr,
    pub db: PathBuf,
    /// Simulated seconds per wall second.
    pub speed: f64,
    /// End after this many wall seconds: the search is cut short at 60 % of them if it is
    /// still going (the drone then flies home), and the link drains what is left until the
    /// end.
    pub duration: Option<f64>,
    pub web: Option<PathBuf>,
    pub seed: u64,
    pub rows: u16,
    pub cols: u16,
    pub persons: usize,
    /// Datagram loss each way on the emulated link; over SBD, the share of sessions that find
    /// no satellite.
    pub loss: f64,
    pub link: DemoLink,
    /// Side of the drone's evidence crops, pixels (`agent::fly::EVIDENCE_PX`).
    pub evidence_px: u8,
    /// Where the agent writes its report (map, integrals, summary).
    pub out: PathBuf,
}

/// How the demo's drone reaches the ground.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum DemoLink {
    /// SBD-sized datagrams over an emulated lossy loopback link to the ground's UDP port.
    Udp,
    /// The drone's Iridium SBD driver and a simulated modem and gateway: the gateway posts to
    /// the ground's RockBLOCK webhook, and a stand-in of the RockBLOCK MT API on 127.0.0.1
    /// queues the ground's messages for the modem.
    Sbd,
}

/// A 9603's session, in simulated seconds.
const SBD_SESSION_S: f64 = 10.0;

/// The Iridium side of `--link sbd`: the drone's modem and its gateway, and a stand-in of the
/// RockBLOCK MT API on 127.0.0.1 that queues what the ground sends up for the modem.
struct SimulatedIridium {
    modem: Arc<std::sync::Mutex<Option<agent::sbd::SimModem>>>,
    gateway: Arc<std::sync::Mutex<agent::sbd::Gateway>>,
    mt: crate::link::RockBlockMt,
}

impl SimulatedIridium {
    async fn start(opts: &DemoOptions) -> Result<SimulatedIridium> {
        use rand::SeedableRng;
        let (modem, gateway) = agent::sbd::SimModem::new();
        {
            let mut g = gateway.lock().expect("gateway");
            g.session_time = Duration::from_secs_f64(SBD_SESSION_S / opts.speed);
            g.sky = Some((opts.loss, rand::rngs::StdRng::seed_from_u64(opts.seed)));
        }
        let (user, password) = ("demo".to_string(), hex::encode(rand::random::<[u8; 8]>()));
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await?;
        let addr = listener.local_addr()?;
        let (g, u, p) = (gateway.clone(), user.clone(), password.clone());
        let app = axum::Router::new().route(
            "/rockblock/MT",
            axum::routing::post(move |body: String| async move {
                let form: std::collections::HashMap<String, String> =
                    serde_urlencoded::from_str(&body).unwrap_or_default();
                let field = |k: &str| form.get(k).map(String::as_str).unwrap_or("");
                // The API's own answers: 10 for a bad login, 14 for data that is not hex.
                if field("username") != u || field("password") != p {
                    return "FAILED,10,Invalid login credentials".to_string();
                }
                let Ok(data) = hex::decode(field("data")) else { return "FAILED,14,Could not decode hex data".into() };
                let mut g = g.lock().expect("gateway");
                g.waiting.push_back(data);
                format!("OK,{}", g.waiting.len())
            }),
        );
        tokio::spawn(async move { axum::serve(listener, app).await });
        let mt = crate::link::RockBlockMt {
            endpoint: format!("http://{addr}/rockblock/MT"),
            username: user,
            password,
            ca_pem: None,
        };
        Ok(SimulatedIridium { modem: Arc::new(std::sync::Mutex::new(Some(modem))), gateway, mt })
    }

    /// The gateway posts each message the drone delivers to the ground's webhook `url`.
    fn deliver_to(&self, url: String) {
        let mut g = self.gateway.lock().expect("gateway");
        let imei = g.imei.clone();
        g.on_delivery = Some(Box::new(move |momsn, data| {
            let form = [("imei", imei.as_str()), ("momsn", &momsn.to_string()), ("data", &hex::encode(data))];
            if let Err(e) = ureq::post(&url).send_form(form) {
                tracing::warn!("the simulated gateway's post to the ground's webhook: {e}");
            }
        }));
    }
}

/// What the demo measured.
#[derive(Debug, Clone, serde::Serialize)]
pub struct DemoSummary {
    pub found: usize,
    pub missed: usize,
    pub false_alerts: usize,
    pub distance_m: f64,
    pub link_bytes_sent: u64,
    pub alerts_sent: usize,
    pub alerts_delivered: usize,
    /// From the agent queuing an alert to the ground's database, seconds (wall clock).
    pub alert_latency_median_s: Option<f64>,
    pub wall_s: f64,
}

/// The emulated Iridium-like link, each way.
pub fn sbd_like(loss: f64) -> LinkModel {
    LinkModel {
        loss,
        dup: 0.02,
        reorder: true,
        delay_s: 1.5,
        jitter_s: 1.5,
        rate_bytes_per_s: 20_000.0,
        mtu: proto::wire::DOWNLINK_MAX,
        outages: Vec::new(),
    }
}

/// The share of `--duration` the search may take; the rest is the flight home and the link's
/// drain of the evidence (a 96-pixel bundle is about 390 datagrams over the demo's link).
const SEARCH_SHARE: f64 = 0.6;

/// Runs the demo until the flight is over and `duration` has passed, or Ctrl-C.
pub async fn run(opts: DemoOptions) -> Result<DemoSummary> {
    let wall = Instant::now();
    std::fs::create_dir_all(&opts.out).with_context(|| format!("cannot create {}", opts.out.display()))?;
    let key = MissionKey::from_bytes(rand::random());
    let mut cfg = agent::demo::DemoConfig {
        seed: opts.seed,
        rows: opts.rows,
        cols: opts.cols,
        persons: opts.persons,
        speed: opts.speed,
        out: opts.out.clone(),
        time_limit_s: opts.duration.map(|d| SEARCH_SHARE * d * opts.speed),
        // An SBD-sized budget, paced for a demo instead of one session per 40 s.
        link: Some(LinkConfig {
            mtu: proto::wire::DOWNLINK_MAX,
            rate_bytes_per_s: 6_000.0,
            burst_bytes: 6_000.0,
            min_interval_s: 0.0,
            rto_s: 6.0,
            rto_max_s: 30.0,
        }),
        // With --duration, the drain takes all that is left of it instead.
        drain_s: 120.0,
        drain_until: opts.duration.map(|d| wall + Duration::from_secs_f64(d)),
        evidence_px: opts.evidence_px,
        ..agent::demo::DemoConfig::default()
    };
    let setup = tokio::task::block_in_place(|| agent::demo::setup(&cfg))?;

    let store = Store::open(&opts.db).with_context(|| format!("cannot open {}", opts.db.display()))?;
    let password = hex::encode(rand::random::<[u8; 8]>());
    let name = if store.has_users()? {
        format!("operator-{}", hex::encode(rand::random::<[u8; 2]>()))
    } else {
        "operator".into()
    };
    store.add_user(&name, Role::Operator, &password)?;
    let mission = store.create_mission("Demo forest", 1, cfg.origin, setup.grid, proto::SearchMode::Adaptive)?;
    // The drone starts with the demo's priors: the map shows them as revision 2 (not sent).
    let revision = store.next_priors_revision(mission.id)?;
    store.add_priors(
        mission.id,
        &PriorsRow {
            revision,
            values: setup.priors.values.clone(),
            author: "demo".into(),
            created_at: crate::server::unix_now(),
            uplink_seqs: Vec::new(),
            superseded: false,
        },
    )?;
    let (_, token) = store.create_share(mission.id, &name, 7.0 * 86_400.0)?;
    drop(store);

    let sbd = match opts.link {
        DemoLink::Udp => None,
        DemoLink::Sbd => Some(SimulatedIridium::start(&opts).await?),
    };
    let server = start(ServerConfig {
        udp: Some("127.0.0.1:0".parse()?),
        terrain: Some(Arc::new(setup.world.dem.clone())),
        web: opts.web.clone(),
        rockblock_mt: sbd.as_ref().map(|s| s.mt.clone()),
        ..ServerConfig::new(opts.db.clone(), opts.listen, key.clone())
    })
    .await?;
    let udp = server.udp.context("the ground's UDP port")?;
    let relay = match &sbd {
        None => {
            let relay = UdpRelay::spawn(udp, sbd_like(opts.loss), sbd_like(opts.loss), opts.seed)?;
            cfg.ground = Some((relay.addr, key));
            Some(relay)
        }
        Some(s) => {
            s.deliver_to(format!("http://{}/link/rockblock", server.http));
            cfg.ground = Some((udp, key));
            cfg.sbd = Some(s.modem.clone());
            println!(
                "link: Iridium SBD, the drone's modem driver against a simulated 9603 and gateway (RockBLOCK webhook and MT API); sessions of {SBD_SESSION_S:.0} s, {:.0} % of them without a satellite",
                100.0 * opts.loss
            );
            None
        }
    };
    println!("operator: {name} password: {password}");
    println!("team link: http://{}/s/{token}", server.http);
    println!("map: http://{}/ (log in as the operator to paint priors and send commands)", server.http);
    if opts.web.is_none() {
        println!("(no web UI: build it with scripts/build-web.sh and pass --web target/web)");
    }

    let mut det =
        tokio::task::block_in_place(|| agent::detect::OrtDetector::load(agent::detect::DetectorConfig::default()))?;
    let flight = tokio::task::spawn_blocking(move || {
        agent::demo::run(&cfg, &mut det, &mut |s, l| {
            tracing::info!(
                "aperture {}: {} candidates, {} confirmed, {:.0} m flown",
                l.windows.len(),
                s.candidates.len(),
                s.confirmed(),
                l.distance_m
            );
        })
    });
    let deadline = opts.duration.map(|d| wall + Duration::from_secs_f64(d));
    let sleep_until = async {
        match deadline {
            Some(d) => tokio::time::sleep_until(tokio::time::Instant::from_std(d)).await,
            None => std::future::pending().await,
        }
    };
    tokio::pin!(sleep_until);
    let summary = tokio::select! {
        r = flight => r.context("the simulated flight panicked")??,
        _ = tokio::signal::ctrl_c() => {
            println!("stopped");
            server.stop().await;
            anyhow::bail!("stopped before the flight ended");
        }
    };
    let db = Store::open(&opts.db)?;
    let received = db.received_at(proto::DroneId(1), "Alert")?;
    let mut lat: Vec<f64> = summary
        .alert_queued
        .iter()
        .filter_map(|(seq, at)| received.iter().find(|(s, _)| s == seq).map(|(_, r)| r - at))
        .collect();
    lat.sort_by(f64::total_cmp);
    let s = DemoSummary {
        found: summary.found,
        missed: summary.missed,
        false_alerts: summary.false_alerts,
        distance_m: summary.distance_m,
        link_bytes_sent: summary.link_bytes_sent.unwrap_or(0),
        alerts_sent: summary.alert_queued.len(),
        alerts_delivered: lat.len(),
        alert_latency_median_s: lat.get(lat.len() / 2).copied(),
        wall_s: wall.elapsed().as_secs_f64(),
    };
    println!(
        "search ended: {}; persons found {} missed {}; false alerts {}; distance flown {:.0} m; {} bytes sent over the link; alerts delivered {}/{}; median alert latency {}",
        summary.stop.map_or("not begun", |r| r.label()),
        s.found,
        s.missed,
        s.false_alerts,
        s.distance_m,
        s.link_bytes_sent,
        s.alerts_delivered,
        s.alerts_sent,
        s.alert_latency_median_s.map_or("n/a".into(), |l| format!("{l:.1} s")),
    );
    if let Some(n) = summary.outbox_left.filter(|n| *n > 0) {
        println!(
            "{n} packet{} unacknowledged when the link's time ran out; they stay in {}",
            if n == 1 { "" } else { "s" },
            opts.out.join("outbox.log").display()
        );
    }
    std::fs::write(opts.out.join("demo-summary.json"), serde_json::to_string_pretty(&s)?)?;
    // The map stays up for the rest of the duration (or until Ctrl-C without one).
    if deadline.is_none_or(|d| Instant::now() < d) {
        println!(
            "the ground server stays up{}; Ctrl-C stops it",
            if deadline.is_some() { " until --duration" } else { "" }
        );
        tokio::select! {
            _ = &mut sleep_until => {}
            _ = tokio::signal::ctrl_c() => {}
        }
    }
    drop(relay);
    server.stop().await;
    Ok(s)
}
