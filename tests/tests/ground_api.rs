//! The ground's mission API against a drone on 127.0.0.1: who may do what (operators, team
//! members, share links), priors and commands going up to the drone exactly once and in
//! order (also across a ground restart before the drone ever called), live events, the
//! drone's findings read back with images, and exports other SAR tools read.

use agent::transport::UdpTransport;
use agent::uplink::Order;
use ground::server::{ROUTES, ServerConfig, start};
use proto::link::{LinkConfig, MemoryStore, Sender};
use proto::wire::{Message, MissionKey, Sealer};
use proto::{Direction, DroneId, MissionCommand};
use serde_json::{Value, json};
use std::io::BufRead;
use std::time::{Duration, Instant};

type Resp = Result<ureq::http::Response<ureq::Body>, ureq::Error>;

fn agent() -> ureq::Agent {
    ureq::Agent::config_builder().http_status_as_error(false).max_redirects(0).build().new_agent()
}

struct Client {
    base: String,
    cookie: String,
}

impl Client {
    fn login(base: &str, name: &str, password: &str) -> Client {
        let r = agent()
            .post(&format!("{base}/api/login"))
            .header("Content-Type", "application/json")
            .send(&json!({"name": name, "password": password}).to_string())
            .unwrap();
        assert_eq!(r.status(), 200);
        let cookie = r.headers().get("set-cookie").unwrap().to_str().unwrap().split(';').next().unwrap().to_string();
        Client { base: base.to_string(), cookie }
    }

    fn call(&self, method: &str, path: &str, body: Option<Value>) -> (u16, String) {
        let url = format!("{}{path}", self.base);
        let a = agent();
        let r: Resp = match (method, body) {
            ("GET", _) => a.get(&url).header("Cookie", &self.cookie).call(),
            ("DELETE", _) => a.delete(&url).header("Cookie", &self.cookie).call(),
            ("POST", None) => a.post(&url).header("Cookie", &self.cookie).send_empty(),
            ("POST", Some(b)) => a
                .post(&url)
                .header("Cookie", &self.cookie)
                .header("Content-Type", "application/json")
                .send(&b.to_string()),
            ("PUT", Some(b)) => a
                .put(&url)
                .header("Cookie", &self.cookie)
                .header("Content-Type", "application/json")
                .send(&b.to_string()),
            _ => unreachable!(),
        };
        let mut r = r.unwrap_or_else(|e| panic!("{method} {path}: {e}"));
        let status = r.status().as_u16();
        (status, r.body_mut().read_to_string().unwrap_or_default())
    }

    fn json(&self, method: &str, path: &str, body: Option<Value>, expect: u16) -> Value {
        let (s, text) = self.call(method, path, body);
        assert_eq!(s, expect, "{method} {path}: {text}");
        serde_json::from_str(&text).unwrap_or(Value::Null)
    }
}

fn users(db: &std::path::Path) {
    let store = ground::store::Store::open(db).unwrap();
    store.add_user("op", ground::store::Role::Operator, "operator password").unwrap();
    store.add_user("team1", ground::store::Role::Team, "team password 1").unwrap();
}

/// A ground server on 127.0.0.1 (no link ports) over a fresh database with `users`.
fn station() -> (tokio::runtime::Runtime, tempfile::TempDir, ground::server::Server, String) {
    let rt = tokio::runtime::Runtime::new().unwrap();
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("g.db");
    users(&db);
    let server = rt
        .block_on(start(ServerConfig::new(db, "127.0.0.1:0".parse().unwrap(), MissionKey::from_bytes([1; 32]))))
        .unwrap();
    let base = format!("http://{}", server.http);
    (rt, dir, server, base)
}

fn new_mission(op: &Client, name: &str, drone: u16, rows: u16, cols: u16) -> i64 {
    let m = op.json(
        "POST",
        "/api/missions",
        Some(json!({
            "name": name, "drone": drone,
            "origin": {"lat_deg": 48.3, "lon_deg": 14.3, "alt_m": 300.0},
            "grid": {"origin_e": -150.0, "origin_n": -120.0, "cell_size": 30.0, "rows": rows, "cols": cols},
        })),
        201,
    );
    m["id"].as_i64().unwrap()
}

#[test]
fn roles_share_links_and_the_openapi_document() {
    let (rt, _dir, server, base) = station();
    let op = Client::login(&base, "op", "operator password");
    let team = Client::login(&base, "team1", "team password 1");

    // Only operators create missions and change them.
    assert_eq!(team.call("POST", "/api/missions", Some(json!({"name": "x"}))).0, 403);
    let id = new_mission(&op, "Forest north", 1, 8, 10);
    let other = new_mission(&op, "Forest south", 2, 2, 2);
    assert_eq!(op.call("POST", "/api/missions", Some(json!({"name": "no grid"}))).0, 422);
    let bad_grid = json!({"name": "x", "origin": {"lat_deg": 48.3, "lon_deg": 14.3, "alt_m": 300.0},
        "grid": {"origin_e": 0.0, "origin_n": 0.0, "cell_size": -30.0, "rows": 2, "cols": 2}});
    let (s, why) = op.call("POST", "/api/missions", Some(bad_grid));
    assert_eq!(s, 400);
    assert!(why.contains("cell size"), "{why}");
    let m = team.json("GET", &format!("/api/missions/{id}"), None, 200);
    assert_eq!(m["priors"]["revision"], 1);
    assert_eq!(m["priors"]["uplink"], "local", "the default priors never go up");
    assert_eq!(m["scanned"].as_array().unwrap().len(), 80);
    let priors = json!({"values": vec![0.5; 80]});
    assert_eq!(team.call("PUT", &format!("/api/missions/{id}/priors"), Some(priors.clone())).0, 403);
    let (s, why) = op.call("PUT", &format!("/api/missions/{id}/priors"), Some(json!({"values": [1.0, 2.0]})));
    assert_eq!(s, 400, "wrong length");
    assert!(why.contains("80"), "{why}");
    let (s, _) = op.call("PUT", &format!("/api/missions/{id}/priors"), Some(json!({"values": vec![-1.0; 80]})));
    assert_eq!(s, 400, "negative priors");
    let p = op.json("PUT", &format!("/api/missions/{id}/priors"), Some(priors), 202);
    assert_eq!((p["revision"].as_u64(), p["uplink"].as_str()), (Some(2), Some("queued")));
    // A search segment from another SAR tool: the grid's south-west quarter at 0.9.
    let corner = |e: f64, n: f64| {
        let w = proto::MissionFrame::new(proto::Wgs84::new(48.3, 14.3, 300.0)).to_wgs84(&proto::Enu::new(e, n, 0.0));
        json!([w.lon_deg, w.lat_deg])
    };
    let segment = json!({"type": "FeatureCollection", "features": [{"type": "Feature", "properties": {"POA": 0.9},
        "geometry": {"type": "Polygon", "coordinates": [[corner(-150.0, -120.0), corner(-90.0, -120.0), corner(-90.0, -60.0), corner(-150.0, -60.0), corner(-150.0, -120.0)]]}}]});
    let p = op.json(
        "PUT",
        &format!("/api/missions/{id}/priors"),
        Some(json!({"geojson": segment, "property": "POA"})),
        202,
    );
    let v: Vec<f64> = p["values"].as_array().unwrap().iter().map(|x| x.as_f64().unwrap()).collect();
    assert_eq!(v.iter().filter(|x| (**x - 0.9).abs() < 1e-6).count(), 4, "2 x 2 cells of 30 m");
    assert_eq!(v.iter().filter(|x| **x == 0.0).count(), 76);
    let (s, why) = op.call("PUT", &format!("/api/missions/{id}/priors"), Some(json!({"geojson": {"type": "Point"}})));
    assert_eq!(s, 400);
    assert!(why.contains("GeoJSON"), "{why}");
    assert_eq!(op.call("PUT", &format!("/api/missions/{id}/priors"), Some(json!({}))).0, 400);
    let (s, why) = op.call("PUT", &format!("/api/missions/{id}/priors"), Some(json!({"values": vec![0.5; 800_000]})));
    assert_eq!(s, 413, "an oversized body is refused");
    assert!(why.contains("at most 2097152"), "{why}");
    assert_eq!(
        op.json("GET", &format!("/api/missions/{id}/priors"), None, 200)["current"]["revision"],
        3,
        "nothing half-stored"
    );
    assert_eq!(team.call("POST", &format!("/api/missions/{id}/commands"), Some(json!("pause"))).0, 403);
    assert_eq!(op.call("POST", &format!("/api/missions/{id}/commands"), Some(json!("self_destruct"))).0, 422);

    // Share links: operators only; read-only, one mission; revocable.
    assert_eq!(team.call("POST", &format!("/api/missions/{id}/share"), None).0, 403);
    let share = op.json("POST", &format!("/api/missions/{id}/share"), Some(json!({"hours": 2})), 201);
    let url = share["url"].as_str().unwrap();
    assert!(url.starts_with(&format!("{base}/s/")), "{url}");
    assert!(share["qr_svg"].as_str().unwrap().contains("<svg"), "a QR code to show on the operator's screen");
    let r = agent().get(url).call().unwrap();
    assert_eq!(r.status(), 303);
    assert_eq!(r.headers()["location"], format!("/?mission={id}").as_str());
    let cookie = r.headers()["set-cookie"].to_str().unwrap();
    assert!(cookie.contains("HttpOnly") && cookie.contains("SameSite=Strict"), "{cookie}");
    let phone = Client { base: base.clone(), cookie: cookie.split(';').next().unwrap().to_string() };
    assert_eq!(phone.json("GET", &format!("/api/missions/{id}"), None, 200)["access"], "share");
    let listed = phone.json("GET", "/api/missions", None, 200);
    assert_eq!(listed.as_array().unwrap().len(), 1, "a share link sees its mission only");
    assert_eq!(phone.call("GET", &format!("/api/missions/{other}"), None).0, 404);
    assert_eq!(phone.call("GET", &format!("/api/missions/{id}/detections"), None).0, 200);
    assert_eq!(phone.call("PUT", &format!("/api/missions/{id}/priors"), Some(json!({"values": vec![1.0; 80]}))).0, 403);
    let check = Some(json!({"outcome": "found"}));
    assert_eq!(phone.call("POST", &format!("/api/missions/{id}/detections/1/1/checks"), check.clone()).0, 403);
    assert_eq!(team.call("POST", &format!("/api/missions/{id}/detections/1/1/checks"), check).0, 403);
    assert_eq!(phone.call("GET", "/api/link", None).0, 200);
    let bad = Client { base: base.clone(), cookie: "aos_share=00".into() };
    assert_eq!(bad.call("GET", &format!("/api/missions/{id}"), None).0, 401);
    assert_eq!(agent().get(&format!("{base}/s/{}", "ab".repeat(32))).call().unwrap().status(), 404);
    let sid = share["id"].as_i64().unwrap();
    assert_eq!(op.json("GET", &format!("/api/missions/{id}/share"), None, 200).as_array().unwrap().len(), 1);
    assert_eq!(op.call("DELETE", &format!("/api/missions/{id}/share/{sid}"), None).0, 204);
    assert_eq!(phone.call("GET", &format!("/api/missions/{id}"), None).0, 401, "revoked");
    // A closed mission takes no more changes, and its links stop working.
    let share2 = op.json("POST", &format!("/api/missions/{id}/share"), None, 201);
    let r = agent().get(share2["url"].as_str().unwrap()).call().unwrap();
    let phone2 = Client {
        base: base.clone(),
        cookie: r.headers()["set-cookie"].to_str().unwrap().split(';').next().unwrap().into(),
    };
    assert_eq!(phone2.call("GET", &format!("/api/missions/{id}"), None).0, 200);
    assert_eq!(team.call("POST", &format!("/api/missions/{id}/close"), None).0, 403);
    assert_eq!(op.call("POST", &format!("/api/missions/{id}/close"), None).0, 204);
    assert_eq!(phone2.call("GET", &format!("/api/missions/{id}"), None).0, 401);
    assert_eq!(op.call("PUT", &format!("/api/missions/{id}/priors"), Some(json!({"values": vec![1.0; 80]}))).0, 409);
    // Logging out ends the session.
    assert_eq!(team.call("POST", "/api/logout", None).0, 204);
    assert_eq!(team.call("GET", "/api/missions", None).0, 401);

    // Every route is documented.
    let spec: Value = serde_json::from_str(
        &agent().get(&format!("{base}/api/openapi.json")).call().unwrap().body_mut().read_to_string().unwrap(),
    )
    .unwrap();
    for (method, path) in ROUTES {
        assert!(spec["paths"][path][method].is_object(), "{method} {path} is not in openapi.json");
    }
    assert_eq!(
        spec["paths"].as_object().unwrap().len(),
        ROUTES.iter().map(|r| r.1).collect::<std::collections::HashSet<_>>().len()
    );
    rt.block_on(server.stop());
}

/// Reads server-sent events into a channel: (event, data).
fn listen(base: &str, cookie: &str) -> std::sync::mpsc::Receiver<(String, Value)> {
    let (tx, rx) = std::sync::mpsc::channel();
    let r = agent().get(&format!("{base}/api/events")).header("Cookie", cookie).call().unwrap();
    assert_eq!(r.status(), 200);
    std::thread::spawn(move || {
        let mut event = String::new();
        for line in std::io::BufReader::new(r.into_body().into_reader()).lines() {
            let Ok(line) = line else { return };
            if let Some(e) = line.strip_prefix("event: ") {
                event = e.to_string();
            } else if let Some(d) = line.strip_prefix("data: ")
                && tx.send((event.clone(), serde_json::from_str(d).unwrap_or(Value::Null))).is_err()
            {
                return;
            }
        }
    });
    rx
}

#[test]
fn priors_and_commands_reach_the_drone_in_order_and_findings_come_back_live() {
    let rt = tokio::runtime::Runtime::new().unwrap();
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("g.db");
    users(&db);
    let key = MissionKey::from_bytes([8; 32]);
    let cfg = |udp| ServerConfig {
        udp: Some(udp),
        uplink: LinkConfig { rto_s: 0.5, rto_max_s: 1.0, mtu: proto::wire::UPLINK_MAX, ..LinkConfig::lte() },
        ..ServerConfig::new(db.clone(), "127.0.0.1:0".parse().unwrap(), key.clone())
    };
    let server = rt.block_on(start(cfg("127.0.0.1:0".parse().unwrap()))).unwrap();
    let udp = server.udp.unwrap();
    let base = format!("http://{}", server.http);
    let op = Client::login(&base, "op", "operator password");
    let id = new_mission(&op, "Forest", 5, 8, 10);
    // The operator paints and commands before the drone ever called: all of it waits in the
    // database, through a restart of the ground.
    let mut values = vec![0.0f32; 80];
    (values[44], values[45], values[79]) = (1.0, 0.5, 0.25);
    op.json("PUT", &format!("/api/missions/{id}/priors"), Some(json!({"values": vec![1.0; 80]})), 202);
    op.json("PUT", &format!("/api/missions/{id}/priors"), Some(json!({ "values": values })), 202);
    op.json("POST", &format!("/api/missions/{id}/commands"), Some(json!("pause")), 202);
    op.json(
        "POST",
        &format!("/api/missions/{id}/commands"),
        Some(json!({"set_param": {"param": "confirm_threshold", "value": 0.2}})),
        202,
    );
    drop(server);
    std::thread::sleep(Duration::from_millis(200));
    let server = rt.block_on(start(cfg(udp))).unwrap();
    let base = format!("http://{}", server.http);
    let op = Client::login(&base, "op", "operator password");
    let team = Client::login(&base, "team1", "team password 1");
    let events = listen(&base, &team.cookie);
    op.json("POST", &format!("/api/missions/{id}/commands"), Some(json!("resume")), 202);

    // The drone reports a detection (alert, thumbnail, status with coverage, re-sample,
    // evidence) and takes its orders; 20 % loss each way.
    let mut sender = Sender::new(
        Sealer::new(&key, DroneId(5), Direction::Downlink, 1),
        LinkConfig { rto_s: 0.3, rto_max_s: 1.0, ..LinkConfig::lte() },
    );
    let mut store = MemoryStore;
    for m in agent::report::scripted_detection().unwrap() {
        sender.push(&m, &mut store).unwrap();
    }
    // Then its search ends for want of frames (its camera went silent).
    let ended = proto::wire::Ended { time_ds: 7_000, reason: proto::StopReason::NoFrames };
    sender.push(&Message::Ended(ended), &mut store).unwrap();
    let mut t = UdpTransport::connect(udp, &key).unwrap().with_loss(0.2, 0.2, 4);
    let t0 = Instant::now();
    let mut orders = Vec::new();
    let commands_acked = || {
        let cs = op.json("GET", &format!("/api/missions/{id}/commands"), None, 200);
        cs.as_array().unwrap().iter().all(|c| c["uplink"] == "acknowledged")
    };
    while sender.pending() > 0 || orders.len() < 4 || !commands_acked() {
        assert!(t0.elapsed() < Duration::from_secs(30), "orders {orders:?}, {} unacknowledged", sender.pending());
        t.pump(DroneId(5), &mut sender, &mut store, t0.elapsed().as_secs_f64()).unwrap();
        orders.extend(t.take_orders());
        std::thread::sleep(Duration::from_millis(10));
    }
    // Exactly once, commands in order, only the newest priors.
    assert_eq!(orders.len(), 4, "{orders:?}");
    let Order::Priors(p) = &orders.iter().find(|o| matches!(o, Order::Priors(_))).unwrap() else { unreachable!() };
    assert_eq!(p.revision, 3);
    let n = p.normalised();
    let want: Vec<f32> = values.iter().map(|v| v / 1.75).collect();
    for (i, (a, b)) in n.iter().zip(&want).enumerate() {
        assert!((a - b).abs() < 0.02, "cell {i}: {a} vs {b}");
    }
    let commands: Vec<&MissionCommand> =
        orders.iter().filter_map(|o| if let Order::Command(c) = o { Some(c) } else { None }).collect();
    assert_eq!(
        commands,
        [
            &MissionCommand::Pause,
            &MissionCommand::SetParam { param: proto::Param::ConfirmThreshold, value: 0.2 },
            &MissionCommand::Resume
        ]
    );
    let t1 = Instant::now();
    loop {
        let pr = op.json("GET", &format!("/api/missions/{id}/priors"), None, 200);
        if pr["current"]["uplink"] == "acknowledged" {
            assert_eq!(pr["history"][1]["uplink"], "superseded", "{pr}");
            break;
        }
        assert!(t1.elapsed() < Duration::from_secs(10), "{pr}");
        t.pump(DroneId(5), &mut sender, &mut store, t0.elapsed().as_secs_f64()).unwrap();
        std::thread::sleep(Duration::from_millis(20));
    }
    let (accepted, _, rejected) = t.uplink_counts();
    assert!(accepted >= 5 && rejected == 0, "{accepted} {rejected}");

    // What the drone found, as a team member reads it.
    let dets = team.json("GET", &format!("/api/missions/{id}/detections"), None, 200);
    let dets = dets.as_array().unwrap();
    assert_eq!(dets.len(), 1);
    let d = &dets[0];
    assert_eq!(
        (d["state"].as_str(), d["looks"].as_u64(), d["evidence"].as_bool()),
        (Some("confirmed"), Some(2), Some(true))
    );
    assert!(
        (d["lat"].as_f64().unwrap() - 48.3037).abs() < 0.001 && (d["lon"].as_f64().unwrap() - 14.2988).abs() < 0.001,
        "{d}"
    );
    let one = team.json("GET", &format!("/api/missions/{id}/detections/5/1"), None, 200);
    let confidences: Vec<f64> =
        one["samples"].as_array().unwrap().iter().map(|s| s["confidence"].as_f64().unwrap()).collect();
    assert_eq!(confidences.len(), 2);
    assert!(confidences[1] > confidences[0], "the confidence history: {confidences:?}");
    let thumb =
        agent().get(&format!("{base}{}", one["thumbnail_url"].as_str().unwrap())).header("Cookie", &team.cookie).call();
    let png = thumb.unwrap().body_mut().read_to_vec().unwrap();
    let img = image::load_from_memory(&png).unwrap();
    assert_eq!((img.width(), img.height()), (24, 24));
    // The evidence was enhanced in the background: original and enhanced image beside each other.
    let t3 = Instant::now();
    let enhanced = loop {
        let one = team.json("GET", &format!("/api/missions/{id}/detections/5/1"), None, 200);
        if one["enhanced"]["enhanced_url"].is_string() {
            break one["enhanced"].clone();
        }
        assert!(t3.elapsed() < Duration::from_secs(20), "no enhancement: {one}");
        std::thread::sleep(Duration::from_millis(100));
    };
    assert!(
        enhanced["report"]["focus_after"].as_f64().unwrap() >= enhanced["report"]["focus_before"].as_f64().unwrap()
    );
    for key in ["original_url", "enhanced_url"] {
        let mut r = agent()
            .get(&format!("{base}{}", enhanced[key].as_str().unwrap()))
            .header("Cookie", &team.cookie)
            .call()
            .unwrap();
        assert_eq!(r.status(), 200);
        let img = image::load_from_memory(&r.body_mut().read_to_vec().unwrap()).unwrap();
        assert_eq!(img.width(), img.height());
    }
    // Why the drone comes home, for the map: a fault, flagged as one.
    let m = team.json("GET", &format!("/api/missions/{id}"), None, 200);
    assert_eq!(
        m["ended"],
        json!({"time_s": 700.0, "reason": "no_frames", "label": "no usable camera frames", "fault": true}),
        "{m}"
    );
    let track = team.json("GET", &format!("/api/missions/{id}/track"), None, 200);
    assert_eq!(track["path"].as_array().unwrap().len(), 1);
    assert_eq!(track["scanned"].as_array().unwrap().iter().filter(|s| **s == true).count(), 21);
    assert_eq!(team.call("GET", &format!("/api/missions/{id}/detections/5/9"), None).0, 404);
    assert_eq!(team.call("GET", &format!("/api/missions/{id}/detections/4/1"), None).0, 404);

    // What the field team found there, as the operator logs it; every map hears of it.
    let checks = format!("/api/missions/{id}/detections/5/1/checks");
    let (s, why) = op.call("POST", &checks, Some(json!({"outcome": "maybe"})));
    assert_eq!(s, 422, "{why}");
    assert!(why.contains("not_found"), "the reason names the outcomes: {why}");
    assert_eq!(op.call("POST", &checks, Some(json!({"outcome": "found", "by": "x"}))).0, 422);
    let long = "x".repeat(501);
    let (s, why) = op.call("POST", &checks, Some(json!({"outcome": "found", "note": long})));
    assert_eq!(s, 400, "{why}");
    assert_eq!(
        op.call("POST", &format!("/api/missions/{id}/detections/5/9/checks"), Some(json!({"outcome": "found"}))).0,
        404
    );
    let sent = op.json("POST", &checks, Some(json!({"outcome": "dispatched", "note": "  team 2, 10 min "})), 201);
    assert_eq!(
        (sent["outcome"].as_str(), sent["note"].as_str(), sent["author"].as_str()),
        (Some("dispatched"), Some("team 2, 10 min"), Some("op"))
    );
    assert_eq!(team.json("GET", &format!("/api/missions/{id}/detections"), None, 200)[0]["check"], "dispatched");
    op.json("POST", &checks, Some(json!({"outcome": "found", "note": "conscious, walking"})), 201);
    let one = team.json("GET", &format!("/api/missions/{id}/detections/5/1"), None, 200);
    assert_eq!(one["check"], "found", "the newest check: {one}");
    let outcomes: Vec<&str> =
        one["checks"].as_array().unwrap().iter().map(|c| c["outcome"].as_str().unwrap()).collect();
    assert_eq!(outcomes, ["dispatched", "found"], "every check, oldest first");
    assert_eq!(one["state"], "confirmed", "the drone's verdict stays");

    // Exports parse as what they claim to be.
    let (s, gj) = team.call("GET", &format!("/api/missions/{id}/export.geojson"), None);
    assert_eq!(s, 200);
    let gj: Value = serde_json::from_str(&gj).unwrap();
    let kinds: Vec<&str> =
        gj["features"].as_array().unwrap().iter().map(|f| f["geometry"]["type"].as_str().unwrap()).collect();
    assert_eq!(kinds, ["Polygon", "Point"], "area and detection (one status: no path line yet)");
    assert_eq!(gj["features"][1]["properties"]["check"], "found");
    let (s, gpx) = team.call("GET", &format!("/api/missions/{id}/export.gpx"), None);
    assert_eq!(s, 200);
    let doc = roxmltree::Document::parse(&gpx).unwrap();
    assert_eq!(doc.descendants().filter(|n| n.has_tag_name("wpt")).count(), 1);
    let (s, kml) = team.call("GET", &format!("/api/missions/{id}/export.kml"), None);
    assert_eq!(s, 200);
    let doc = roxmltree::Document::parse(&kml).unwrap();
    assert_eq!(doc.descendants().filter(|n| n.has_tag_name("Placemark")).count(), 2);
    assert!(
        doc.descendants().any(|n| n.has_tag_name("name") && n.text() == Some("confirmed 5-1 (51 %), person found")),
        "{kml}"
    );
    let (s, wpt) = team.call("GET", &format!("/api/missions/{id}/detections/5/1/waypoint.gpx"), None);
    assert_eq!(s, 200);
    assert!(roxmltree::Document::parse(&wpt).unwrap().descendants().any(|n| n.has_tag_name("wpt")));
    assert_eq!(team.call("GET", &format!("/api/missions/{id}/export.shp"), None).0, 404);

    // Live: the detection, the status, the search's end and the acknowledged priors came as events.
    let mut seen = std::collections::HashSet::new();
    let t2 = Instant::now();
    while !(seen.contains("checked")
        && seen.contains("status")
        && seen.contains("priors-acknowledged")
        && seen.contains("ended"))
    {
        let left = Duration::from_secs(5).saturating_sub(t2.elapsed());
        let Ok((kind, v)) = events.recv_timeout(left) else { panic!("events seen: {seen:?}") };
        assert!(v["mission"].is_null() || v["mission"] == id, "{v}");
        if kind == "priors" && v["data"]["uplink"] == "acknowledged" {
            seen.insert("priors-acknowledged".to_string());
        }
        if kind == "ended" {
            assert_eq!(v["data"]["reason"], "no_frames", "{v}");
        }
        if kind == "detection" && v["data"]["check"] == "found" {
            seen.insert("checked".to_string());
        }
        seen.insert(kind);
    }
    rt.block_on(server.stop());
}

/// Operators manage users through the API; team members may only change their own password;
/// a removed user's session and an old password stop working at once.
#[test]
fn operators_manage_users() {
    let (rt, _dir, server, base) = station();
    let op = Client::login(&base, "op", "operator password");
    let team = Client::login(&base, "team1", "team password 1");
    let login = |name: &str, password: &str| {
        agent()
            .post(&format!("{base}/api/login"))
            .header("Content-Type", "application/json")
            .send(&json!({"name": name, "password": password}).to_string())
            .unwrap()
            .status()
            .as_u16()
    };

    // Reading and changing the users is for operators.
    assert_eq!(team.call("GET", "/api/users", None).0, 403);
    let new = json!({"name": "medic", "role": "team", "password": "medic password"});
    assert_eq!(team.call("POST", "/api/users", Some(new.clone())).0, 403);
    assert_eq!(op.json("POST", "/api/users", Some(new.clone()), 201)["role"], "team");
    let (s, why) = op.call("POST", "/api/users", Some(new));
    assert_eq!(s, 409, "{why}");
    let (s, why) = op.call("POST", "/api/users", Some(json!({"name": "x", "role": "team", "password": "short"})));
    assert!(s == 400 && why.contains("10 characters"), "{s} {why}");
    let (s, why) =
        op.call("POST", "/api/users", Some(json!({"name": " ", "role": "team", "password": "long enough pw"})));
    assert!(s == 400 && why.contains("1 to 64 characters"), "{s} {why}");
    assert_eq!(
        op.call("POST", "/api/users", Some(json!({"name": "x", "role": "admin", "password": "long enough pw"}))).0,
        422
    );
    let list = op.json("GET", "/api/users", None, 200);
    let names: Vec<&str> = list.as_array().unwrap().iter().map(|u| u["name"].as_str().unwrap()).collect();
    assert_eq!(names, ["medic", "op", "team1"]);
    assert!(!list.to_string().contains("argon2"), "no hash leaves the server");
    assert_eq!(login("medic", "medic password"), 200);

    // Passwords: one's own, or anyone's as an operator; the old one and its sessions end.
    assert_eq!(team.call("PUT", "/api/users/medic/password", Some(json!({"password": "taken over!!"}))).0, 403);
    assert_eq!(team.call("PUT", "/api/users/team1/password", Some(json!({"password": "new team password"}))).0, 204);
    assert_eq!(team.call("GET", "/api/me", None).0, 401, "a password change ends the user's sessions");
    assert_eq!(login("team1", "team password 1"), 401);
    let team = Client::login(&base, "team1", "new team password");
    assert_eq!(op.call("PUT", "/api/users/medic/password", Some(json!({"password": "short"}))).0, 400);
    assert_eq!(op.call("PUT", "/api/users/nobody/password", Some(json!({"password": "long enough pw"}))).0, 404);

    // Removal: not oneself, not the last operator; the removed user's session is dead.
    assert_eq!(team.call("DELETE", "/api/users/op", None).0, 403);
    assert_eq!(op.call("DELETE", "/api/users/op", None).0, 409);
    assert_eq!(op.call("DELETE", "/api/users/team1", None).0, 204);
    assert_eq!(team.call("GET", "/api/me", None).0, 401);
    assert_eq!(op.call("DELETE", "/api/users/team1", None).0, 404);
    assert_eq!(
        op.json(
            "POST",
            "/api/users",
            Some(json!({"name": "op2", "role": "operator", "password": "second operator"})),
            201
        )["name"],
        "op2"
    );
    let op2 = Client::login(&base, "op2", "second operator");
    assert_eq!(op2.call("DELETE", "/api/users/op", None).0, 204);
    assert_eq!(op.call("GET", "/api/users", None).0, 401);
    let (s, why) = op2.call("DELETE", "/api/users/op2", None);
    assert_eq!(s, 409, "{why}");
    rt.block_on(server.stop());
}
