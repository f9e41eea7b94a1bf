//! End to end: the real agent flying the simulated vehicle, reporting to the real ground
//! server on 127.0.0.1, and the operator's priors painted through the API mid-mission reaching
//! the agent and changing the next cell it scans.

use agent::detect::{Detection, Detector};
use ground::server::{ServerConfig, start};
use proto::wire::MissionKey;
use serde_json::{Value, json};
use std::time::{Duration, Instant};

/// Sees nothing: the test is about where the drone flies, not what it finds.
struct Blind;

impl Detector for Blind {
    fn detect(&mut self, _: &[f32], _: u32, _: f32) -> anyhow::Result<Vec<Detection>> {
        Ok(Vec::new())
    }
}

fn login(base: &str) -> String {
    let r = ureq::post(&format!("{base}/api/login"))
        .header("Content-Type", "application/json")
        .send(&json!({"name": "op", "password": "operator password"}).to_string())
        .unwrap();
    r.headers()["set-cookie"].to_str().unwrap().split(';').next().unwrap().to_string()
}

fn get(base: &str, cookie: &str, path: &str) -> Value {
    let body =
        ureq::get(&format!("{base}{path}")).header("Cookie", cookie).call().unwrap().into_body().read_to_string();
    serde_json::from_str(&body.unwrap()).unwrap()
}

/// A ground server on 127.0.0.1 with an operator and a mission over the demo's grid (drone 1).
struct Ground {
    rt: tokio::runtime::Runtime,
    server: ground::server::Server,
    id: i64,
    base: String,
    key: MissionKey,
}

fn ground_for(cfg: &agent::demo::DemoConfig, db: &std::path::Path, name: &str) -> Ground {
    let rt = tokio::runtime::Runtime::new().unwrap();
    let key = MissionKey::from_bytes(rand::random());
    let setup = agent::demo::setup(cfg).unwrap();
    let store = ground::store::Store::open(db).unwrap();
    store.add_user("op", ground::store::Role::Operator, "operator password").unwrap();
    let id = store.create_mission(name, 1, cfg.origin, setup.grid, proto::SearchMode::Adaptive).unwrap().id;
    drop(store);
    let server = rt
        .block_on(start(ServerConfig {
            udp: Some("127.0.0.1:0".parse().unwrap()),
            ..ServerConfig::new(db.to_path_buf(), "127.0.0.1:0".parse().unwrap(), key.clone())
        }))
        .unwrap();
    let base = format!("http://{}", server.http);
    Ground { rt, server, id, base, key }
}

/// Flies a 3 x 3 search reporting to a fresh ground; with `paint = (k, cell)`, once the ground
/// has seen `k` cells scanned the operator puts all the probability on `cell`. Returns the
/// cells in the order they were scanned.
fn mission(paint: Option<(usize, usize)>) -> Vec<u16> {
    let dir = tempfile::tempdir().unwrap();
    let cfg = agent::demo::DemoConfig {
        persons: 0,
        distractors: 0.0,
        speed: 40.0,
        out: dir.path().join("agent"),
        ..Default::default()
    };
    let g = ground_for(&cfg, &dir.path().join("g.db"), "e2e");
    let (id, base) = (g.id, g.base.clone());
    let cfg = agent::demo::DemoConfig { ground: Some((g.server.udp.unwrap(), g.key.clone())), ..cfg };
    let painter = paint.map(|(k, cell)| {
        let base = base.clone();
        std::thread::spawn(move || {
            let cookie = login(&base);
            let t = Instant::now();
            loop {
                let track = get(&base, &cookie, &format!("/api/missions/{id}/track"));
                let scanned = track["scanned"].as_array().map_or(0, |s| s.iter().filter(|x| **x == true).count());
                if scanned >= k {
                    break;
                }
                assert!(t.elapsed() < Duration::from_secs(120), "the ground never saw {k} cells scanned");
                std::thread::sleep(Duration::from_millis(50));
            }
            let mut values = vec![0.0; 9];
            values[cell] = 1.0;
            let r = ureq::put(&format!("{base}/api/missions/{id}/priors"))
                .header("Cookie", &cookie)
                .header("Content-Type", "application/json")
                .send(&json!({ "values": values }).to_string())
                .unwrap();
            assert_eq!(r.status(), 202);
        })
    });
    let summary = agent::demo::run(&cfg, &mut Blind, &mut |_, _| {}).unwrap();
    if let Some(p) = painter {
        p.join().unwrap();
    }
    assert_eq!(summary.outbox_left, Some(0), "everything reached the ground");
    if paint.is_some() {
        let cookie = login(&base);
        let p = get(&base, &cookie, &format!("/api/missions/{id}/priors"));
        assert_eq!(p["current"]["uplink"], "acknowledged", "the drone acknowledged the priors: {p}");
    }
    let log: Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("agent/flight.json")).unwrap()).unwrap();
    // Every cell scanned: the ground heard why the search ended.
    assert_eq!(log["stop"], "covered");
    let m = get(&base, &login(&base), &format!("/api/missions/{id}"));
    assert_eq!((m["ended"]["reason"].as_str(), m["ended"]["fault"].as_bool()), (Some("covered"), Some(false)), "{m}");
    g.rt.block_on(g.server.stop());
    log["windows"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|w| w["resample"] == false)
        .filter_map(|w| w["cell"].as_u64().map(|c| c as u16))
        .collect()
}

#[test]
fn priors_painted_mid_mission_change_the_next_cell() {
    let baseline = mission(None);
    assert_eq!(baseline.len(), 9, "{baseline:?}");
    let target = *baseline.last().unwrap();
    let k = 2;
    let order = mission(Some((k, usize::from(target))));
    let at = order.iter().position(|c| *c == target).unwrap();
    eprintln!(
        "scan order without the operator {baseline:?}; with all priors on cell {target} after {k} scans {order:?}"
    );
    // Seen by the ground after scan k, up with the drone's next report (after scan k + 1),
    // obeyed at the next choice.
    assert!(at <= k + 1, "cell {target}: scanned last without the change, now at {at} of {order:?}");
    assert_eq!(&order[..k], &baseline[..k], "the same search until the operator spoke");
}

/// A whole adaptive mission with the shipped detector over the emulated link at 30 % loss each
/// way, reordering and a 6 s outage: every candidate the agent reported is in the ground's
/// database once, each confirmed one with its evidence (the default 96-pixel crops) reassembled and an
/// enhanced image, and the agent's outbox ends empty.
#[test]
fn a_whole_mission_over_a_lossy_link() {
    if !aos_tests::onnxruntime_or_skip() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let cfg = agent::demo::DemoConfig {
        rows: 1,
        cols: 2,
        persons: 1,
        seed: 3,
        speed: 30.0,
        out: dir.path().join("agent"),
        drain_s: 180.0,
        // Retransmission backoff capped at 4 s: at 30 % loss each way (51 % of round trips
        // fail) a message can need many tries, and the test should not wait minutes for one.
        link: Some(proto::link::LinkConfig {
            mtu: proto::wire::DOWNLINK_MAX,
            rate_bytes_per_s: 200_000.0,
            burst_bytes: 200_000.0,
            min_interval_s: 0.0,
            rto_s: 1.0,
            rto_max_s: 4.0,
        }),
        ..Default::default()
    };
    let g = ground_for(&cfg, &dir.path().join("g.db"), "lossy");
    let (id, server) = (g.id, &g.server);
    let model = |seed_outage: bool| agent::linksim::LinkModel {
        loss: 0.3,
        reorder: true,
        delay_s: 0.2,
        jitter_s: 0.3,
        mtu: proto::wire::DOWNLINK_MAX,
        outages: if seed_outage { vec![(8.0, 14.0)] } else { Vec::new() },
        ..Default::default()
    };
    let relay = agent::linksim::UdpRelay::spawn(server.udp.unwrap(), model(true), model(false), 5).unwrap();
    let cfg = agent::demo::DemoConfig { ground: Some((relay.addr, g.key.clone())), ..cfg };
    let mut det = agent::detect::OrtDetector::load(agent::detect::DetectorConfig::default()).unwrap();
    let s = agent::demo::run(&cfg, &mut det, &mut |_, _| {}).unwrap();
    let lost = relay.stats.lock().unwrap().clone();
    assert!(lost.up_lost > 0 && lost.down_lost > 0, "the link lost datagrams: {lost:?}");
    assert_eq!(s.outbox_left, Some(0), "{s:#?}");
    assert!(s.candidates > 0, "the scene gives the detector something to report");
    let base = g.base.clone();
    let cookie = login(&base);
    let dets = get(&base, &cookie, &format!("/api/missions/{id}/detections"));
    let dets = dets.as_array().unwrap();
    assert_eq!(dets.len(), s.candidates, "every candidate once");
    let m = get(&base, &cookie, &format!("/api/missions/{id}"));
    assert_eq!(m["ended"]["reason"], serde_json::to_value(s.stop).unwrap(), "the search's end came through: {m}");
    let cands: Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("agent/candidates.json")).unwrap()).unwrap();
    let confirmed: Vec<u64> = cands
        .as_array()
        .unwrap()
        .iter()
        .filter(|c| c["state"] == "confirmed")
        .map(|c| c["id"].as_u64().unwrap())
        .collect();
    for c in &confirmed {
        let d = dets.iter().find(|d| d["detection"].as_u64() == Some(*c)).unwrap();
        assert_eq!((d["state"].as_str(), d["evidence"].as_bool()), (Some("confirmed"), Some(true)), "{d}");
        let t = Instant::now();
        loop {
            let one = get(&base, &cookie, &format!("/api/missions/{id}/detections/1/{c}"));
            if one["enhanced"]["enhanced_url"].is_string() {
                // The flight's 96-pixel crops are large enough for the canopy's pixels to be
                // looked for (64 is the least).
                assert_eq!(one["enhanced"]["report"]["occluders_looked_for"], true, "{one}");
                break;
            }
            assert!(t.elapsed() < Duration::from_secs(60), "no enhanced image for {c}: {one}");
            std::thread::sleep(Duration::from_millis(100));
        }
    }
    eprintln!(
        "{} candidates, {} confirmed, all delivered and enhanced through {} lost of {} datagrams up, {} of {} down",
        s.candidates,
        confirmed.len(),
        lost.up_lost,
        lost.up_sent,
        lost.down_lost,
        lost.down_sent
    );
    drop(relay);
    g.rt.block_on(g.server.stop());
}
