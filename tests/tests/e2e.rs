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

/// Flies a 3 x 3 search reporting to a fresh ground; with `paint = (k, cell)`, once the ground
/// has seen `k` cells scanned the operator puts all the probability on `cell`. Returns the
/// cells in the order they were scanned.
fn mission(paint: Option<(usize, usize)>) -> Vec<u16> {
    let rt = tokio::runtime::Runtime::new().unwrap();
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("g.db");
    let key = MissionKey::from_bytes(rand::random());
    let cfg = agent::demo::DemoConfig {
        persons: 0,
        distractors: 0.0,
        speed: 40.0,
        out: dir.path().join("agent"),
        ..Default::default()
    };
    let setup = agent::demo::setup(&cfg).unwrap();
    let store = ground::store::Store::open(&db).unwrap();
    store.add_user("op", ground::store::Role::Operator, "operator password").unwrap();
    let id = store.create_mission("e2e", 1, cfg.origin, setup.grid, proto::SearchMode::Adaptive).unwrap().id;
    drop(store);
    let server = rt
        .block_on(start(ServerConfig {
            udp: Some("127.0.0.1:0".parse().unwrap()),
            ..ServerConfig::new(db, "127.0.0.1:0".parse().unwrap(), key.clone())
        }))
        .unwrap();
    let base = format!("http://{}", server.http);
    let cfg = agent::demo::DemoConfig { ground: Some((server.udp.unwrap(), key)), ..cfg };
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
    rt.block_on(server.stop());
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
