//! The drone's outbox against the real ground server on 127.0.0.1: over UDP with loss both
//! ways and a restart of the ground on the same database; over Iridium SBD the RockBLOCK way
//! (delivery webhook in; acknowledgements out through a local server implementing the
//! RockBLOCK mobile-terminated API), from the drone's modem (`agent::sbd`, a simulated 9603
//! whose gateway posts to the webhook) in flight and in `deliver`; hostile packets counted in
//! the link statistics.

use agent::outbox::FileOutbox;
use agent::transport::UdpTransport;
use ground::server::{ServerConfig, start};
use proto::link::{LinkConfig, Sender};
use proto::wire::{Message, MissionKey, Opener, Sealer};
use proto::{Direction, DroneId};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

fn alert(i: u16) -> Message {
    agent::linksim::alert(usize::from(i))
}

fn post_json(url: &str, v: serde_json::Value) -> Result<ureq::http::Response<ureq::Body>, ureq::Error> {
    ureq::post(url).header("Content-Type", "application/json").send(&v.to_string())
}

/// An operator account in `db` and a session cookie for it.
fn login(http: std::net::SocketAddr, db: &std::path::Path) -> String {
    let store = ground::store::Store::open(db).unwrap();
    if store.check_password("op", "correct horse battery").unwrap().is_none() {
        store.add_user("op", ground::store::Role::Operator, "correct horse battery").unwrap();
    }
    let r = post_json(
        &format!("http://{http}/api/login"),
        serde_json::json!({"name": "op", "password": "correct horse battery"}),
    )
    .unwrap();
    let cookie = r.headers().get("set-cookie").unwrap().to_str().unwrap().to_string();
    assert!(cookie.contains("HttpOnly") && cookie.contains("SameSite=Strict"), "{cookie}");
    cookie.split(';').next().unwrap().to_string()
}

/// A mission flown by `drone`, created in the database before the server starts.
fn mission_for(db: &std::path::Path, drone: u16) -> i64 {
    let store = ground::store::Store::open(db).unwrap();
    let grid = proto::GridSpec::new(-45.0, -45.0, 30.0, 3, 3).unwrap();
    store
        .create_mission("test", drone, proto::Wgs84::new(48.3, 14.3, 300.0), grid, proto::SearchMode::Adaptive)
        .unwrap()
        .id
}

fn get_json(url: &str, cookie: &str) -> serde_json::Value {
    let body = ureq::get(url).header("Cookie", cookie).call().unwrap().into_body().read_to_string().unwrap();
    serde_json::from_str(&body).unwrap()
}

#[test]
fn udp_delivery_survives_loss_and_a_ground_restart() {
    let rt = tokio::runtime::Runtime::new().unwrap();
    let dir = tempfile::tempdir().unwrap();
    let key = MissionKey::from_bytes([4; 32]);
    let mission = mission_for(&dir.path().join("ground.db"), 3);
    let cfg = |udp| ServerConfig {
        udp: Some(udp),
        ..ServerConfig::new(dir.path().join("ground.db"), "127.0.0.1:0".parse().unwrap(), key.clone())
    };
    let server = rt.block_on(start(cfg("127.0.0.1:0".parse().unwrap()))).unwrap();
    let udp = server.udp.unwrap();

    let (mut outbox, held, next) = FileOutbox::open(&dir.path().join("outbox.log")).unwrap();
    assert!(held.is_empty());
    let link = LinkConfig { rto_s: 0.5, rto_max_s: 2.0, ..LinkConfig::lte() };
    let mut sender = Sender::new(Sealer::new(&key, DroneId(3), Direction::Downlink, next), link);
    let mut rng = <rand::rngs::StdRng as rand::SeedableRng>::seed_from_u64(5);
    for i in 1..=150 {
        sender.push(&alert(i), &mut outbox).unwrap();
    }
    for f in agent::linksim::bundle(151, &mut rng).fragments().unwrap() {
        sender.push(&Message::Evidence(f), &mut outbox).unwrap();
    }
    let mut t = UdpTransport::connect(udp, &key).unwrap().with_loss(0.3, 0.3, 9);
    let t0 = Instant::now();
    let mut server = Some(server);
    let mut restarted = false;
    while sender.pending() > 0 {
        assert!(t0.elapsed() < Duration::from_secs(60), "{} messages never acknowledged", sender.pending());
        t.pump(DroneId(3), &mut sender, &mut outbox, t0.elapsed().as_secs_f64()).unwrap();
        if !restarted && sender.pending() < 150 {
            // The ground goes down mid-stream and comes back on the same database and port.
            drop(server.take());
            std::thread::sleep(Duration::from_millis(300));
            server = Some(rt.block_on(start(cfg(udp))).unwrap());
            restarted = true;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    assert!(restarted);
    assert!(outbox.is_empty());
    let http = server.as_ref().unwrap().http;
    let c = login(http, &dir.path().join("ground.db"));
    let dets = get_json(&format!("http://{http}/api/missions/{mission}/detections"), &c);
    let dets = dets.as_array().unwrap();
    assert_eq!(dets.len(), 150, "every alert once");
    let stats = get_json(&format!("http://{http}/api/link"), &c);
    assert_eq!(stats["evidence_bundles"], 1, "{stats}");

    // Hostile packets: a forged one and one sealed under another mission key.
    let sock = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    let mut forged = Sealer::new(&key, DroneId(3), Direction::Downlink, 90_000).seal(&alert(9)).unwrap().bytes;
    let n = forged.len();
    forged[n - 1] ^= 0x55;
    sock.send_to(&forged, udp).unwrap();
    let other = MissionKey::from_bytes([5; 32]);
    sock.send_to(&Sealer::new(&other, DroneId(3), Direction::Downlink, 90_001).seal(&alert(9)).unwrap().bytes, udp)
        .unwrap();
    let t1 = Instant::now();
    loop {
        let s = get_json(&format!("http://{http}/api/link"), &c);
        if s["rejected"]["forged"] == 2 {
            break;
        }
        assert!(t1.elapsed() < Duration::from_secs(5), "{s}");
        std::thread::sleep(Duration::from_millis(20));
    }
    assert_eq!(
        get_json(&format!("http://{http}/api/missions/{mission}/detections"), &c).as_array().unwrap().len(),
        150
    );
    rt.block_on(server.take().unwrap().stop());
}

/// TLS over a TCP listener on 127.0.0.1, for axum: the stand-in of an HTTPS API.
struct TlsListener {
    tcp: tokio::net::TcpListener,
    tls: tokio_rustls::TlsAcceptor,
}

impl TlsListener {
    async fn bind(cert: &rcgen::CertifiedKey) -> TlsListener {
        // The same provider as the ground's MT client (see `ground::link::RockBlockMt`).
        #[allow(deprecated)]
        let provider = Arc::new(rustls::crypto::ring::default_provider());
        let key = rustls::pki_types::PrivatePkcs8KeyDer::from(cert.key_pair.serialize_der());
        let cfg = rustls::ServerConfig::builder_with_provider(provider)
            .with_safe_default_protocol_versions()
            .unwrap()
            .with_no_client_auth()
            .with_single_cert(vec![cert.cert.der().clone()], key.into())
            .unwrap();
        TlsListener {
            tcp: tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap(),
            tls: tokio_rustls::TlsAcceptor::from(Arc::new(cfg)),
        }
    }
}

impl axum::serve::Listener for TlsListener {
    type Io = tokio_rustls::server::TlsStream<tokio::net::TcpStream>;
    type Addr = std::net::SocketAddr;

    async fn accept(&mut self) -> (Self::Io, Self::Addr) {
        loop {
            // A failed handshake (the client refused the certificate) ends that connection only.
            if let Ok((tcp, from)) = self.tcp.accept().await
                && let Ok(tls) = self.tls.accept(tcp).await
            {
                return (tls, from);
            }
        }
    }

    fn local_addr(&self) -> std::io::Result<Self::Addr> {
        self.tcp.local_addr()
    }
}

/// The fields of a form-encoded body (the values the tests use need no unescaping).
fn form(body: &str) -> std::collections::HashMap<String, String> {
    body.split('&').filter_map(|p| p.split_once('=')).map(|(k, v)| (k.to_string(), v.to_string())).collect()
}

/// A local stand-in for the RockBLOCK MT API over HTTPS, as the real one, with a certificate of
/// its own for 127.0.0.1 (`ca`): `answer` gets each post's body and returns the reply.
fn mt_stand_in(
    rt: &tokio::runtime::Runtime,
    ca: &rcgen::CertifiedKey,
    answer: impl Fn(String) -> String + Clone + Send + Sync + 'static,
) -> std::net::SocketAddr {
    rt.block_on(async {
        let app = axum::Router::new().route(
            "/rockblock/MT",
            axum::routing::post(move |body: String| {
                let answer = answer.clone();
                async move { answer(body) }
            }),
        );
        let tls = TlsListener::bind(ca).await;
        let a = axum::serve::Listener::local_addr(&tls).unwrap();
        tokio::spawn(async move { axum::serve(tls, app).await.unwrap() });
        a
    })
}

#[test]
fn rockblock_webhook_in_and_mt_api_out() {
    let rt = tokio::runtime::Runtime::new().unwrap();
    // A local stand-in for the RockBLOCK MT API: records the form fields, answers OK,<id>.
    let posted: Arc<Mutex<Vec<String>>> = Arc::default();
    let p2 = posted.clone();
    let ca = rcgen::generate_simple_self_signed(vec!["127.0.0.1".to_string()]).unwrap();
    let mt = mt_stand_in(&rt, &ca, move |body| {
        let mut v = p2.lock().unwrap();
        v.push(body);
        format!("OK,{}", 1000 + v.len())
    });
    let mt_api = |ca_pem: Option<Vec<u8>>| ground::link::RockBlockMt {
        endpoint: format!("https://{mt}/rockblock/MT"),
        username: "team".into(),
        password: "secret".into(),
        ca_pem,
    };
    // The certificate is checked: against the public roots this one is unknown.
    let refused = mt_api(None).send("300234010753370", b"x").unwrap_err();
    assert!(refused.contains("certificate") || refused.contains("Certificate"), "{refused}");
    assert_eq!(mt_api(Some(ca.cert.pem().into_bytes())).send("300234010753370", b"x").unwrap(), "1001");
    posted.lock().unwrap().clear();
    // The password never goes over plain HTTP to another host.
    let clear =
        ground::link::RockBlockMt { endpoint: "http://rockblock.rock7.com/rockblock/MT".into(), ..mt_api(None) };
    assert!(clear.check().unwrap_err().contains("clear"));
    let dir = tempfile::tempdir().unwrap();
    let key = MissionKey::from_bytes([6; 32]);
    let mission = mission_for(&dir.path().join("g.db"), 2);
    let server = rt
        .block_on(start(ServerConfig {
            rockblock_mt: Some(mt_api(Some(ca.cert.pem().into_bytes()))),
            ..ServerConfig::new(dir.path().join("g.db"), "127.0.0.1:0".parse().unwrap(), key.clone())
        }))
        .unwrap();
    let hook = format!("http://{}/link/rockblock", server.http);
    let mut drone = Sealer::new(&key, DroneId(2), Direction::Downlink, 1);
    // Form-encoded, as RockBLOCK posts it ...
    let p1 = drone.seal(&alert(1)).unwrap().bytes;
    let r = ureq::post(&hook)
        .send_form([
            ("imei", "300234010753370"),
            ("serial", "12345"),
            ("momsn", "7"),
            ("transmit_time", "26-12-14 05:40:00"),
            ("iridium_latitude", "48.3328"),
            ("iridium_longitude", "14.3302"),
            ("iridium_cep", "3"),
            ("data", &hex::encode(&p1)),
        ])
        .unwrap();
    assert_eq!(r.status(), 200);
    // ... or JSON.
    let p2 = drone.seal(&alert(2)).unwrap().bytes;
    let body = serde_json::json!({"imei": "300234010753370", "momsn": "8", "data": hex::encode(&p2)}).to_string();
    let r = ureq::post(&hook).header("Content-Type", "application/json").send(&body).unwrap();
    assert_eq!(r.status(), 200);
    // Not a delivery: refused with 400.
    let bad = ureq::post(&hook)
        .config()
        .http_status_as_error(false)
        .build()
        .send_form([("imei", "1"), ("data", "zz")])
        .unwrap();
    assert_eq!(bad.status(), 400);
    // A drone that is in no mission: a clear 422, no acknowledgement, counted in the link stats.
    let mut stranger = Sealer::new(&key, DroneId(9), Direction::Downlink, 1);
    let p9 = hex::encode(stranger.seal(&alert(3)).unwrap().bytes);
    let deliver9 = || {
        ureq::post(&hook)
            .config()
            .http_status_as_error(false)
            .build()
            .send_form([("imei", "300234010753999"), ("momsn", "1"), ("data", &p9)])
            .unwrap()
    };
    let mut r = deliver9();
    assert_eq!(r.status(), 422);
    let why = r.body_mut().read_to_string().unwrap();
    assert!(why.contains("drone 9") && why.contains("no mission"), "{why}");

    // The acknowledgement goes up as a mobile-terminated message to the drone's IMEI.
    let mut opener = Opener::new(&key, Direction::Uplink);
    let t0 = Instant::now();
    let acked = loop {
        let forms = posted.lock().unwrap().clone();
        let mut acked = std::collections::BTreeSet::new();
        for f in &forms {
            let kv = form(f);
            assert_eq!(kv["imei"], "300234010753370");
            assert_eq!((kv["username"].as_str(), kv["password"].as_str()), ("team", "secret"));
            if let Ok(o) = opener.open(&hex::decode(&kv["data"]).unwrap())
                && let Message::Ack(a) = o.message
            {
                acked.extend([1u32, 2].into_iter().filter(|s| a.acks(*s)));
            }
        }
        if acked.len() == 2 {
            break acked;
        }
        assert!(t0.elapsed() < Duration::from_secs(10), "no MT ack for both packets: {forms:?}");
        std::thread::sleep(Duration::from_millis(50));
    };
    assert_eq!(acked.len(), 2);
    let c = login(server.http, &dir.path().join("g.db"));
    let dets = get_json(&format!("http://{}/api/missions/{mission}/detections", server.http), &c);
    assert_eq!(dets.as_array().unwrap().len(), 2);
    let stats = get_json(&format!("http://{}/api/link", server.http), &c);
    assert_eq!(stats["unknown_drones"]["9"]["packets"], 1, "{stats}");
    assert!(posted.lock().unwrap().iter().all(|f| f.contains("imei=300234010753370")), "nothing went to drone 9");
    // Once a mission names drone 9, its resend of the same packet is taken.
    let r = ureq::post(&format!("http://{}/api/missions", server.http))
        .header("Cookie", &c)
        .header("Content-Type", "application/json")
        .send(
            &serde_json::json!({"name": "late drone", "drone": 9,
                "origin": {"lat_deg": 48.3, "lon_deg": 14.3, "alt_m": 300.0},
                "grid": {"origin_e": -45.0, "origin_n": -45.0, "cell_size": 30.0, "rows": 3, "cols": 3}})
            .to_string(),
        )
        .unwrap();
    let m9: serde_json::Value = serde_json::from_str(&r.into_body().read_to_string().unwrap()).unwrap();
    assert_eq!(deliver9().status(), 200);
    let dets = get_json(&format!("http://{}/api/missions/{}/detections", server.http, m9["id"]), &c);
    assert_eq!(dets.as_array().unwrap().len(), 1, "{dets}");
    rt.block_on(server.stop());
}

/// A ground server with its RockBLOCK side wired to a simulated modem: the gateway posts each
/// delivered message to the ground's webhook, and a local HTTPS stand-in of the RockBLOCK MT
/// API puts what the ground sends up into the modem's mailbox.
struct SbdGround {
    rt: tokio::runtime::Runtime,
    server: ground::server::Server,
    gateway: Arc<Mutex<agent::sbd::Gateway>>,
    modem: Option<agent::sbd::SimModem>,
    mission: i64,
    dir: tempfile::TempDir,
}

fn sbd_ground(key: &MissionKey, drone: u16) -> SbdGround {
    let rt = tokio::runtime::Runtime::new().unwrap();
    const IMEI: &str = "300234010753371";
    let (modem, gateway) = agent::sbd::SimModem::new();
    let ca = rcgen::generate_simple_self_signed(vec!["127.0.0.1".to_string()]).unwrap();
    let gw = gateway.clone();
    let mt = mt_stand_in(&rt, &ca, move |body| {
        let kv = form(&body);
        assert_eq!(kv["imei"], IMEI);
        let mut g = gw.lock().unwrap();
        g.waiting.push_back(hex::decode(&kv["data"]).unwrap());
        format!("OK,{}", g.waiting.len())
    });
    let dir = tempfile::tempdir().unwrap();
    let mission = mission_for(&dir.path().join("g.db"), drone);
    let server = rt
        .block_on(start(ServerConfig {
            rockblock_mt: Some(ground::link::RockBlockMt {
                endpoint: format!("https://{mt}/rockblock/MT"),
                username: "team".into(),
                password: "secret".into(),
                ca_pem: Some(ca.cert.pem().into_bytes()),
            }),
            ..ServerConfig::new(dir.path().join("g.db"), "127.0.0.1:0".parse().unwrap(), key.clone())
        }))
        .unwrap();
    let hook = format!("http://{}/link/rockblock", server.http);
    gateway.lock().unwrap().on_delivery = Some(Box::new(move |momsn, data| {
        let r = ureq::post(&hook)
            .send_form([("imei", IMEI), ("momsn", &momsn.to_string()), ("data", &hex::encode(data))])
            .unwrap();
        assert_eq!(r.status(), 200);
    }));
    SbdGround { rt, server, gateway, modem: Some(modem), mission, dir }
}

/// Sessions and mailbox checks in milliseconds, not minutes.
const QUICK_SBD: agent::sbd::SbdConfig =
    agent::sbd::SbdConfig { mailbox_check_s: 0.05, retry_s: 0.02, retry_max_s: 0.1, ring_alerts: false };

fn quick_sbd_link() -> LinkConfig {
    LinkConfig { min_interval_s: 0.01, rate_bytes_per_s: 1e6, burst_bytes: 1e6, rto_s: 5.0, ..LinkConfig::sbd() }
}

#[test]
fn the_drones_sbd_modem_reaches_the_ground_through_rockblock_and_back() {
    let key = MissionKey::from_bytes([8; 32]);
    let mut g = sbd_ground(&key, 4);
    let (gateway, mission) = (g.gateway.clone(), g.mission);
    // The first sessions find no satellite: the message stays in the modem and goes later.
    gateway.lock().unwrap().outage_sessions = 3;
    let mut sbd = agent::sbd::SbdTransport::with_port(g.modem.take().unwrap(), &key, QUICK_SBD).unwrap();
    let mut sender = Sender::new(Sealer::new(&key, DroneId(4), Direction::Downlink, 1), quick_sbd_link());
    let mut store = proto::link::MemoryStore;
    for i in 0..5 {
        sender.push(&alert(i), &mut store).unwrap();
    }
    let t0 = Instant::now();
    while sender.pending() > 0 {
        sbd.pump(DroneId(4), &mut sender, &mut store, t0.elapsed().as_secs_f64()).unwrap();
        assert!(
            t0.elapsed() < Duration::from_secs(20),
            "{} unacknowledged after 20 s: {:?}",
            sender.pending(),
            sbd.stats
        );
        std::thread::sleep(Duration::from_millis(5));
    }
    assert!(sbd.stats.failed_sessions >= 3 && sbd.stats.sent >= 5 && sbd.stats.received >= 1, "{:?}", sbd.stats);
    let (http, db) = (g.server.http, g.dir.path().join("g.db"));
    let c = login(http, &db);
    let dets = get_json(&format!("http://{}/api/missions/{mission}/detections", http), &c);
    assert_eq!(dets.as_array().unwrap().len(), 5, "{dets}");
    // The operator's priors come up in a mailbox check, and the drone's ack goes back down.
    priors_come_up_and_are_acknowledged(&g, &mut sbd, &mut sender, &mut store, t0);
    g.rt.block_on(g.server.stop());
}

/// The operator puts priors; the drone's SBD link brings them up (through the RockBLOCK MT
/// API and the gateway's mailbox) and its acknowledgement goes back down, each within 20 s.
fn priors_come_up_and_are_acknowledged(
    g: &SbdGround,
    sbd: &mut agent::sbd::SbdTransport,
    sender: &mut Sender,
    store: &mut proto::link::MemoryStore,
    t0: Instant,
) {
    let (http, mission) = (g.server.http, g.mission);
    let c = login(http, &g.dir.path().join("g.db"));
    let mut values = vec![0.1; 9];
    values[4] = 1.0;
    let r = ureq::put(&format!("http://{}/api/missions/{mission}/priors", http))
        .header("Cookie", &c)
        .header("Content-Type", "application/json")
        .send(&serde_json::json!({ "values": values }).to_string())
        .unwrap();
    assert_eq!(r.status(), 202);
    let t1 = Instant::now();
    let priors = loop {
        sbd.pump(DroneId(4), sender, store, t0.elapsed().as_secs_f64()).unwrap();
        if let Some(agent::uplink::Order::Priors(p)) = sbd.take_orders().into_iter().next() {
            break p;
        }
        assert!(t1.elapsed() < Duration::from_secs(20), "no priors over SBD: {:?}", sbd.stats);
        std::thread::sleep(Duration::from_millis(5));
    };
    assert_eq!(priors.values.len(), 9);
    assert!(priors.values[4] > priors.values[0], "{:?}", priors.values);
    let t2 = Instant::now();
    loop {
        sbd.pump(DroneId(4), sender, store, t0.elapsed().as_secs_f64()).unwrap();
        let p = get_json(&format!("http://{}/api/missions/{mission}/priors", http), &c);
        if p["current"]["uplink"] == "acknowledged" {
            break;
        }
        assert!(t2.elapsed() < Duration::from_secs(20), "the ground never saw the priors acknowledged: {p}");
        std::thread::sleep(Duration::from_millis(5));
    }
}

/// With ring alerts the operator's priors do not wait for the drone's mailbox check (an hour
/// here): the modem announces them and the drone fetches them at once.
#[test]
fn the_operators_priors_ring_the_drones_modem() {
    let key = MissionKey::from_bytes([9; 32]);
    let mut g = sbd_ground(&key, 4);
    let cfg = agent::sbd::SbdConfig { mailbox_check_s: 3600.0, ring_alerts: true, ..QUICK_SBD };
    let mut sbd = agent::sbd::SbdTransport::with_port(g.modem.take().unwrap(), &key, cfg).unwrap();
    let mut sender = Sender::new(Sealer::new(&key, DroneId(4), Direction::Downlink, 1), quick_sbd_link());
    let mut store = proto::link::MemoryStore;
    // The drone reports first (the ground answers a modem it has heard from); the ground's
    // ack rings the modem too.
    sender.push(&alert(0), &mut store).unwrap();
    let t0 = Instant::now();
    while sender.pending() > 0 || !sbd.stats.ring_alerts_registered {
        sbd.pump(DroneId(4), &mut sender, &mut store, t0.elapsed().as_secs_f64()).unwrap();
        assert!(t0.elapsed() < Duration::from_secs(20), "the alert never acknowledged: {:?}", sbd.stats);
        std::thread::sleep(Duration::from_millis(5));
    }
    assert!(sbd.stats.rings >= 1, "{:?}", sbd.stats);
    let rings = sbd.stats.rings;
    priors_come_up_and_are_acknowledged(&g, &mut sbd, &mut sender, &mut store, t0);
    // Fetched at a ring of their own: no mailbox check was due.
    assert!(sbd.stats.rings > rings, "{:?}", sbd.stats);
    g.rt.block_on(g.server.stop());
}

/// After a landing out of radio range, `deliver` sends the outbox through the drone's modem.
#[test]
fn an_outbox_is_delivered_through_the_sbd_modem() {
    let key = MissionKey::from_bytes([10; 32]);
    let mut g = sbd_ground(&key, 5);
    let path = g.dir.path().join("drone.outbox");
    {
        let (mut outbox, _, next) = FileOutbox::open(&path).unwrap();
        let mut sender = Sender::new(Sealer::new(&key, DroneId(5), Direction::Downlink, next), LinkConfig::sbd());
        for i in 0..4 {
            sender.push(&alert(i), &mut outbox).unwrap();
        }
    }
    g.gateway.lock().unwrap().outage_sessions = 2;
    let sbd = agent::sbd::SbdTransport::with_port(g.modem.take().unwrap(), &key, QUICK_SBD).unwrap();
    let mut seen = Vec::new();
    let d = agent::transport::deliver_outbox(
        &path,
        &key,
        agent::transport::Carrier::Sbd(sbd),
        quick_sbd_link(),
        20.0,
        &mut |a, n| seen.push((a, n)),
    )
    .unwrap();
    assert_eq!((d.held, d.acknowledged), (4, 4), "{seen:?}");
    assert_eq!(seen.last(), Some(&(4, 4)));
    let (_, held, _) = FileOutbox::open(&path).unwrap();
    assert!(held.is_empty(), "the outbox is empty once the ground acknowledged everything");
    let c = login(g.server.http, &g.dir.path().join("g.db"));
    let dets = get_json(&format!("http://{}/api/missions/{}/detections", g.server.http, g.mission), &c);
    assert_eq!(dets.as_array().unwrap().len(), 4, "{dets}");
    g.rt.block_on(g.server.stop());
}

#[test]
fn the_api_needs_a_session_and_logins_are_rate_limited() {
    let rt = tokio::runtime::Runtime::new().unwrap();
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("g.db");
    let store = ground::store::Store::open(&db).unwrap();
    assert!(store.add_user("op", ground::store::Role::Operator, "short").is_err(), "passwords of 10+ characters");
    store.add_user("team1", ground::store::Role::Team, "team password 1").unwrap();
    assert!(store.add_user("team1", ground::store::Role::Team, "team password 1").is_err(), "names are unique");
    let server = rt
        .block_on(start(ServerConfig::new(db.clone(), "127.0.0.1:0".parse().unwrap(), MissionKey::from_bytes([1; 32]))))
        .unwrap();
    let base = format!("http://{}", server.http);
    let status = |r: Result<ureq::http::Response<ureq::Body>, ureq::Error>| match r {
        Ok(r) => r.status().as_u16(),
        Err(ureq::Error::StatusCode(c)) => c,
        Err(e) => panic!("{e}"),
    };
    assert_eq!(status(ureq::get(&format!("{base}/healthz")).call()), 200);
    assert_eq!(status(ureq::get(&format!("{base}/api/missions")).call()), 401, "nothing without a session");
    assert_eq!(status(ureq::get(&format!("{base}/api/link")).header("Cookie", "aos_session=00").call()), 401);
    // A team member logs in and reads.
    let r =
        post_json(&format!("{base}/api/login"), serde_json::json!({"name": "team1", "password": "team password 1"}))
            .unwrap();
    let cookie = r.headers().get("set-cookie").unwrap().to_str().unwrap().split(';').next().unwrap().to_string();
    assert_eq!(get_json(&format!("{base}/api/me"), &cookie)["role"], "team");
    assert_eq!(status(ureq::get(&format!("{base}/api/missions")).header("Cookie", &cookie).call()), 200);
    // Five wrong passwords, then even the right one waits.
    for _ in 0..5 {
        let r =
            post_json(&format!("{base}/api/login"), serde_json::json!({"name": "team1", "password": "guess guess"}));
        assert_eq!(status(r), 401);
    }
    let r =
        post_json(&format!("{base}/api/login"), serde_json::json!({"name": "team1", "password": "team password 1"}));
    assert_eq!(status(r), 429);
    rt.block_on(server.stop());
}

/// The simulated mission (the real agent with the shipped detector) reports to the real ground
/// server over UDP: every candidate the agent reported is in the ground's database once, each
/// confirmed one with its reassembled evidence, and the drone's outbox ends empty. (Whether the
/// detector finds the hidden person is `agent/tests/mission.rs`'s business.)
#[test]
fn the_simulated_mission_reports_to_the_ground() {
    if !aos_tests::onnxruntime_or_skip() {
        return;
    }
    let rt = tokio::runtime::Runtime::new().unwrap();
    let dir = tempfile::tempdir().unwrap();
    let key = MissionKey::from_bytes(rand::random());
    let db = dir.path().join("ground.db");
    let mission = mission_for(&db, 1);
    let server = rt
        .block_on(start(ServerConfig {
            udp: Some("127.0.0.1:0".parse().unwrap()),
            ..ServerConfig::new(db.clone(), "127.0.0.1:0".parse().unwrap(), key.clone())
        }))
        .unwrap();
    let cfg = agent::demo::DemoConfig {
        rows: 1,
        cols: 2,
        persons: 1,
        seed: 3,
        speed: 30.0,
        search: agent::mission::SearchConfig { stop_after_confirmed: 0, ..Default::default() },
        out: dir.path().join("demo"),
        ground: Some((server.udp.unwrap(), key)),
        ..Default::default()
    };
    let mut det = agent::detect::OrtDetector::load(agent::detect::DetectorConfig::default()).unwrap();
    let s = agent::demo::run(&cfg, &mut det, &mut |_, _| {}).unwrap();
    assert_eq!(s.outbox_left, Some(0), "{s:#?}");
    assert!(s.acknowledged.unwrap() > 0, "{s:#?}");
    assert!(s.candidates > 0, "the scene's distractors give the detector something to report");
    let c = login(server.http, &db);
    let dets = get_json(&format!("http://{}/api/missions/{mission}/detections", server.http), &c);
    let dets = dets.as_array().unwrap();
    assert_eq!(dets.len(), s.candidates, "every candidate once");
    let cands: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("demo/candidates.json")).unwrap()).unwrap();
    for cand in cands.as_array().unwrap() {
        let id = cand["id"].as_u64().unwrap();
        let d = dets.iter().find(|d| d["detection"].as_u64() == Some(id)).unwrap_or_else(|| panic!("{id} missing"));
        assert_eq!(d["state"], cand["state"], "{d} vs {cand}");
        let (e, n) = (cand["position"][0].as_f64().unwrap(), cand["position"][1].as_f64().unwrap());
        assert!((d["east"].as_f64().unwrap() - e).hypot(d["north"].as_f64().unwrap() - n) < 0.2, "{d} vs {cand}");
        if d["state"] == "confirmed" {
            assert_eq!(d["evidence"], true, "the evidence of a confirmed detection is reassembled: {d}");
        }
    }
    rt.block_on(server.stop());
}
