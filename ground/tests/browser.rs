//! The web UI in a real browser (Debian's Chromium, headless at phone size 390 x 844, over
//! WebDriver), against ground servers these tests start on 127.0.0.1 with the built UI
//! (`scripts/build-web.sh`). Screenshots of each step go to `target/browser/`.
//!
//! - `the_map_on_a_phone`: a team member logs in and sees the map; a detection sent over the
//!   link appears within a second; the team member has no brush; an operator paints a cell and
//!   sends it, and the priors reach the API. No request may leave 127.0.0.1. Page weight and
//!   time to the first map tile are printed.
//! - `the_demo_on_a_phone`: `aos-ground demo` as a user starts it; the printed team link opens
//!   the live search, the printed operator account paints priors that the drone acknowledges.
//! - `an_online_map_over_the_offline_one`: an operator-configured online map is drawn over the
//!   hillshade, and without it (no internet) the hillshade alone.
//! - `the_map_after_a_sigkill`: `aos-ground serve` killed with SIGKILL mid-stream and restarted
//!   on its database; the page that stayed open, and a fresh one, show what they showed before.
//!
//! Skip loudly without Chromium, chromedriver or the built UI; fail instead under CI.

mod common;
use common::browser::{Browser, markers, or_skip, prerequisites, wait_until};
use fantoccini::Locator;
use ground::server::{ServerConfig, start};
use proto::link::{LinkConfig, MemoryStore, Sender};
use proto::wire::{MissionKey, Sealer};
use proto::{Direction, DroneId};
use std::path::PathBuf;
use std::time::{Duration, Instant};

/// A database with an operator (`op`), a team member (`team1`) and a mission of 3 x 3 cells.
fn forest(dir: &tempfile::TempDir, name: &str, drone: u16) -> (PathBuf, i64) {
    let db = dir.path().join("g.db");
    let store = ground::store::Store::open(&db).unwrap();
    store.add_user("op", ground::store::Role::Operator, "operator password").unwrap();
    store.add_user("team1", ground::store::Role::Team, "team password 1").unwrap();
    let grid = proto::GridSpec::new(-45.0, -45.0, 30.0, 3, 3).unwrap();
    let origin = proto::Wgs84::new(48.3328, 14.3302, 300.0);
    let id = store.create_mission(name, drone, origin, grid, proto::SearchMode::Adaptive).unwrap().id;
    (db, id)
}

/// Runs a browser test's body, or skips it loudly without a browser.
fn with_browser<F: std::future::Future<Output = ()>>(body: impl FnOnce(PathBuf, PathBuf) -> F) {
    let Some((web, driver)) = or_skip(prerequisites()) else { return };
    tokio::runtime::Runtime::new().unwrap().block_on(body(web, driver));
}

#[test]
fn the_map_on_a_phone() {
    with_browser(run);
}

async fn run(web: PathBuf, driver: PathBuf) {
    let dir = tempfile::tempdir().unwrap();
    let (db, id) = forest(&dir, "Browser forest", 5);
    let key = MissionKey::from_bytes([9; 32]);
    let server = start(ServerConfig {
        udp: Some("127.0.0.1:0".parse().unwrap()),
        web: Some(web),
        ..ServerConfig::new(db, "127.0.0.1:0".parse().unwrap(), key.clone())
    })
    .await
    .unwrap();
    let base = format!("http://{}", server.http);

    let b = Browser::start(&driver).await;
    let c = &b.c;

    // 1. A team member logs in: the map with the grid, the link bar.
    b.login(&base, "team1", "team password 1").await;
    let cells = c.find_all(Locator::Css(".leaflet-overlay-pane path")).await.unwrap();
    assert!(cells.len() >= 9, "the 3 x 3 grid is drawn ({} paths)", cells.len());
    wait_until("a map tile", Duration::from_secs(10), || async {
        b.js("return document.querySelectorAll('.leaflet-tile-loaded').length").await.as_u64().unwrap_or(0) > 0
    })
    .await;
    let bar = c.find(Locator::Id("bar")).await.unwrap().text().await.unwrap();
    assert!(bar.contains("no contact yet") && bar.contains("uplink"), "{bar}");
    let tools = c.find(Locator::Id("tools")).await.unwrap().html(true).await.unwrap();
    assert!(!tools.contains("send-priors") && !tools.contains("cmd:"), "a team member has no brush or commands");
    // The exports for mapping tools are a tap away, and served to a team member's session.
    let exported = b
        .js("return Promise.all([...document.querySelectorAll('#tools a[download]')].map(a =>
               fetch(a.href).then(r => [a.textContent, r.status, r.headers.get('content-type')])))")
        .await;
    assert_eq!(
        exported,
        serde_json::json!([
            ["GeoJSON", 200, "application/geo+json"],
            ["KML", 200, "application/vnd.google-earth.kml+xml"],
            ["GPX", 200, "application/gpx+xml"]
        ])
    );
    let out = b.cells_out_of_view(9).await;
    assert_eq!(out, serde_json::json!([]), "the whole grid is in view of a team member's phone");
    b.shot("1-team-map").await;
    let timing = b
        .js("const n = performance.getEntriesByType('navigation')[0];
         const r = performance.getEntriesByType('resource');
         const tile = r.filter(e => e.name.includes('/tiles/')).map(e => e.responseEnd).sort((a, b) => a - b)[0];
         const fcp = performance.getEntriesByName('first-contentful-paint')[0];
         return { tile, fcp: fcp ? fcp.startTime : null, names: r.map(e => e.name).concat([n.name]),
                  weight: r.filter(e => /app\\.js|app_bg\\.wasm|leaflet\\.(js|css)/.test(e.name))
                           .reduce((s, e) => s + e.encodedBodySize, 0) };")
        .await;
    for n in timing["names"].as_array().unwrap() {
        let n = n.as_str().unwrap();
        assert!(n.starts_with(&base), "a request left the ground server: {n}");
    }
    println!(
        "phone 390x844: first contentful paint {:.0} ms, first map tile {:.0} ms after navigation (team login page); page weight (wasm + JS + CSS, as transferred, gzip) {:.0} KB",
        timing["fcp"].as_f64().unwrap_or(f64::NAN),
        timing["tile"].as_f64().unwrap_or(f64::NAN),
        timing["weight"].as_f64().unwrap_or(0.0) / 1024.0
    );

    // 2. A detection comes over the link and is on the map within a second.
    let mut sender = Sender::new(Sealer::new(&key, DroneId(5), Direction::Downlink, 1), LinkConfig::lte());
    let mut ms = MemoryStore;
    let msgs = agent::report::scripted_detection().unwrap();
    // Move the scripted finding into this mission's grid.
    let alert = match &msgs[0] {
        proto::wire::Message::Alert(a) => {
            let mut i = a.info();
            i.position = proto::Enu::new(10.0, -5.0, 1.0);
            i.cell = None;
            proto::wire::Message::Alert(proto::wire::Alert::new(&i).unwrap())
        }
        _ => unreachable!("the script starts with its alert"),
    };
    sender.push(&alert, &mut ms).unwrap();
    let mut udp = agent::transport::UdpTransport::connect(server.udp.unwrap(), &key).unwrap();
    let sent = Instant::now();
    udp.pump(DroneId(5), &mut sender, &mut ms, 0.0).unwrap();
    let seen = wait_until("the detection marker", Duration::from_secs(3), || async {
        b.js("return document.querySelectorAll('path[fill=\"#ffb000\"]').length").await.as_u64().unwrap_or(0) > 0
    })
    .await;
    let latency = sent.elapsed();
    assert!(latency < Duration::from_secs(1), "detection shown {latency:?} after it was sent");
    println!(
        "detection on the map {:.0} ms after the drone sent it ({:.0} ms polling)",
        latency.as_secs_f64() * 1e3,
        seen.as_secs_f64() * 1e3
    );
    b.shot("2-team-detection").await;
    // Its card: coordinates, navigation link, GPX.
    c.find(Locator::Css("path[fill=\"#ffb000\"]")).await.unwrap().click().await.unwrap();
    let card = c.wait().at_most(Duration::from_secs(5)).for_element(Locator::Css("#panel .coords")).await.unwrap();
    let coords = card.text().await.unwrap();
    assert!(coords.starts_with("48.33"), "{coords}");
    let panel = c.find(Locator::Id("panel")).await.unwrap().html(true).await.unwrap();
    assert!(panel.contains("geo:48.33") && panel.contains("waypoint.gpx"), "{panel}");
    b.shot("3-team-card").await;
    // Tapping a cell as a team member changes nothing.
    c.find(Locator::Css("[data-action=close]")).await.unwrap().click().await.unwrap();
    c.find_all(Locator::Css(".leaflet-overlay-pane path")).await.unwrap()[4].click().await.unwrap();
    let tools = c.find(Locator::Id("tools")).await.unwrap().text().await.unwrap();
    assert!(!tools.contains("painted"), "{tools}");

    // 3. The operator paints the centre cell at 0 % and sends it; the priors reach the API.
    b.login(&base, "op", "operator password").await;
    // With the brush and the commands under the map, all of the grid is still in view.
    let out = b.cells_out_of_view(9).await;
    assert_eq!(out, serde_json::json!([]), "the whole grid is in view of an operator's phone");
    c.find(Locator::Css("[data-action=\"brush:0\"]")).await.unwrap().click().await.unwrap();
    c.find_all(Locator::Css(".leaflet-overlay-pane path")).await.unwrap()[4].click().await.unwrap();
    let tools = c.find(Locator::Id("tools")).await.unwrap().text().await.unwrap();
    assert!(tools.contains("painted, not sent"), "{tools}");
    b.shot("4-operator-painted").await;
    c.find(Locator::Css("[data-action=send-priors]")).await.unwrap().click().await.unwrap();
    let http = server.http.port();
    let cookie = blocking(move || common::login(http, "op", "operator password")).await;
    wait_until("the painted priors in the API", Duration::from_secs(5), || {
        let cookie = cookie.clone();
        async move {
            let p = blocking(move || common::get(http, &cookie, &format!("/api/missions/{id}/priors"))).await;
            p["current"]["revision"] == 2 && p["current"]["values"][4] == 0.0 && p["current"]["values"][0] == 1.0
        }
    })
    .await;
    let tools = c.find(Locator::Id("tools")).await.unwrap().text().await.unwrap();
    assert!(tools.contains("revision 2") && tools.contains("queued"), "the uplink state is shown: {tools}");
    b.shot("5-operator-sent").await;

    // 4. The team radios in what it found: the operator logs it on the detection's card, and
    // its marker gets the found ring. A check another operator logs meanwhile shows on the
    // open card.
    c.find(Locator::Css("path[fill=\"#ffb000\"]")).await.unwrap().click().await.unwrap();
    c.wait().at_most(Duration::from_secs(5)).for_element(Locator::Id("check-note")).await.unwrap();
    let cookie = blocking(move || common::login(http, "op", "operator password")).await;
    let sent = blocking(move || {
        let path = format!("/api/missions/{id}/detections/5/1/checks");
        common::post(http, &cookie, &path, &serde_json::json!({"outcome": "dispatched"}))
    })
    .await;
    assert_eq!(sent.0, 201, "{sent:?}");
    c.wait().at_most(Duration::from_secs(5)).for_element(Locator::Css("#panel .check.dispatched")).await.unwrap();
    let note = c.find(Locator::Id("check-note")).await.unwrap();
    note.send_keys("walking, cold").await.unwrap();
    c.find(Locator::Css("[data-action=\"check:5:1:found\"]")).await.unwrap().click().await.unwrap();
    wait_until("the found ring", Duration::from_secs(5), || async {
        b.js("return document.querySelectorAll('path[stroke=\"#00a000\"]').length").await.as_u64().unwrap_or(0) == 1
    })
    .await;
    let check =
        c.wait().at_most(Duration::from_secs(5)).for_element(Locator::Css("#panel .check.found")).await.unwrap();
    assert!(check.text().await.unwrap().contains("person found"));
    let bar = c.find(Locator::Id("bar")).await.unwrap().text().await.unwrap();
    assert!(bar.contains("1 found"), "the bar counts it: {bar}");
    let cookie = blocking(move || common::login(http, "op", "operator password")).await;
    let d = blocking(move || common::get(http, &cookie, &format!("/api/missions/{id}/detections/5/1"))).await;
    assert_eq!((d["check"].as_str(), d["checks"][1]["note"].as_str()), (Some("found"), Some("walking, cold")), "{d}");
    b.shot("6-operator-found").await;

    // 5. The drone's re-sample confirms the person: the open page says so at once and buzzes
    // (the vibration is recorded: headless Chromium has no motor).
    b.js("window.buzzes = []; navigator.vibrate = p => { window.buzzes.push(p); return true; }; return null").await;
    let resample = msgs
        .iter()
        .find_map(|m| match m {
            proto::wire::Message::Alert(a) if a.info().verdict == proto::wire::Verdict::Confirmed => {
                let mut i = a.info();
                i.position = proto::Enu::new(10.0, -5.0, 1.0);
                i.cell = None;
                Some(proto::wire::Message::Alert(proto::wire::Alert::new(&i).unwrap()))
            }
            _ => None,
        })
        .expect("the script confirms its finding");
    sender.push(&resample, &mut ms).unwrap();
    let t = Instant::now();
    while sender.pending() > 0 {
        assert!(t.elapsed() < Duration::from_secs(10), "the confirmation was never acknowledged");
        udp.pump(DroneId(5), &mut sender, &mut ms, t.elapsed().as_secs_f64() + 1.0).unwrap();
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    wait_until("the confirmation's toast and buzz", Duration::from_secs(5), || async {
        let toast = c.find(Locator::Id("toast")).await.unwrap().text().await.unwrap_or_default();
        toast.contains("person confirmed: detection 5-1") && b.js("return window.buzzes.length").await == 1
    })
    .await;
    assert_eq!(b.js("return window.buzzes[0]").await, serde_json::json!([300, 150, 300]));
    b.shot("7-confirmed-toast").await;
    b.c.clone().close().await.unwrap();
    server.stop().await;
}

/// With an online map configured, the phone draws it over the hillshade; with that map's host
/// unreachable (no internet at the command post) the hillshade still shows.
#[test]
fn an_online_map_over_the_offline_one() {
    with_browser(online);
}

async fn online(web: PathBuf, driver: PathBuf) {
    // The "internet" map: a tile server of its own on 127.0.0.1 with blue tiles.
    let blue = {
        let img = image::RgbaImage::from_pixel(256, 256, image::Rgba([0, 0, 255, 255]));
        let mut png = std::io::Cursor::new(Vec::new());
        img.write_to(&mut png, image::ImageFormat::Png).unwrap();
        png.into_inner()
    };
    // Unreachable once `up` is false (kept-alive connections would outlive a stopped server).
    let up = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(true));
    let up2 = up.clone();
    let app = axum::Router::new().route(
        "/{z}/{x}/{y}",
        axum::routing::get(move || {
            let (blue, up) = (blue.clone(), up2.load(std::sync::atomic::Ordering::Relaxed));
            async move {
                use axum::response::IntoResponse;
                if !up {
                    return axum::http::StatusCode::BAD_GATEWAY.into_response();
                }
                use axum::http::header::{CACHE_CONTROL, CONTENT_TYPE};
                ([(CONTENT_TYPE, "image/png"), (CACHE_CONTROL, "no-store")], blue).into_response()
            }
        }),
    );
    let tiles = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let online = tiles.local_addr().unwrap();
    tokio::spawn(async move { axum::serve(tiles, app).await.unwrap() });
    let dir = tempfile::tempdir().unwrap();
    let (db, _) = forest(&dir, "Online forest", 7);
    let server = start(ServerConfig {
        web: Some(web),
        online_tiles: Some((format!("http://{online}/{{z}}/{{x}}/{{y}}.png"), "test map".into())),
        ..ServerConfig::new(db, "127.0.0.1:0".parse().unwrap(), MissionKey::from_bytes([3; 32]))
    })
    .await
    .unwrap();
    let base = format!("http://{}", server.http);
    let b = Browser::start(&driver).await;
    let loaded = |host: String| {
        format!(
            "return [...document.querySelectorAll('img.leaflet-tile-loaded')].filter(t => t.src.startsWith('{host}')).length"
        )
    };
    b.login(&base, "team1", "team password 1").await;
    let (on, off) = (loaded(format!("http://{online}/")), loaded(format!("{base}/tiles/")));
    wait_until("online and offline tiles", Duration::from_secs(10), || async {
        b.js(&on).await.as_u64() > Some(0) && b.js(&off).await.as_u64() > Some(0)
    })
    .await;
    let attribution = b.c.find(Locator::Css(".leaflet-control-attribution")).await.unwrap().text().await.unwrap();
    assert!(attribution.contains("test map") && attribution.contains("mission DEM"), "{attribution}");
    b.shot("online-1-with-internet").await;
    // The internet goes away: a fresh page still has its map, from the ground alone.
    up.store(false, std::sync::atomic::Ordering::Relaxed);
    b.c.refresh().await.unwrap();
    b.wait_map().await;
    wait_until("offline tiles without the online map", Duration::from_secs(10), || async {
        b.js(&off).await.as_u64() > Some(0)
    })
    .await;
    assert_eq!(b.js(&on).await.as_u64(), Some(0), "no online tile can load");
    b.shot("online-2-without-internet").await;
    b.c.clone().close().await.unwrap();
    server.stop().await;
}

/// A blocking call (the API helpers use `ureq`) off the async runtime.
async fn blocking<T: Send + 'static>(f: impl FnOnce() -> T + Send + 'static) -> T {
    tokio::task::spawn_blocking(f).await.unwrap()
}

/// `aos-ground demo` as the README starts it, watched on a phone through its printed team link;
/// the printed operator paints a cell, sends it, and the drone acknowledges it over the lossy link.
#[test]
fn the_demo_on_a_phone() {
    let ready = prerequisites().and_then(|p| match agent::detect::onnxruntime_path() {
        Ok(_) => Ok(p),
        Err(e) => Err(format!("the demo's detector needs ONNX Runtime: {e:#}")),
    });
    let Some((web, driver)) = or_skip(ready) else { return };
    let rt = tokio::runtime::Runtime::new().unwrap();
    rt.block_on(demo(web, driver));
}

/// Kills the demo when the test ends, passing or not.
struct Demo(std::process::Child);

impl Drop for Demo {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

async fn demo(web: PathBuf, driver: PathBuf) {
    use std::io::BufRead;
    let dir = tempfile::tempdir().unwrap();
    let http = common::free_port();
    let t0 = Instant::now();
    let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_aos-ground"))
        .args(["demo", "--listen", &format!("127.0.0.1:{http}"), "--speed", "20", "--duration", "400"])
        .arg("--out")
        .arg(dir.path())
        .arg("--web")
        .arg(&web)
        .stdin(std::process::Stdio::null())
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::null())
        .spawn()
        .expect("aos-ground demo starts");
    let stdout = child.stdout.take().unwrap();
    let _demo = Demo(child);
    // The demo's lines, read on a thread so that a silent demo cannot hang the test.
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        for line in std::io::BufReader::new(stdout).lines().map_while(Result::ok) {
            if tx.send(line).is_err() {
                break;
            }
        }
    });
    let (mut operator, mut team) = (None, None);
    while team.is_none() || operator.is_none() {
        let left = Duration::from_secs(30).saturating_sub(t0.elapsed());
        let line = rx.recv_timeout(left).expect("the demo prints its operator and team link within 30 s");
        if let Some(rest) = line.strip_prefix("operator: ") {
            let (name, pass) = rest.split_once(" password: ").expect("operator: NAME password: PASS");
            operator = Some((name.to_string(), pass.to_string()));
        } else if let Some(url) = line.strip_prefix("team link: ") {
            team = Some(url.to_string());
        }
    }
    let (team, (name, password)) = (team.unwrap(), operator.unwrap());
    println!("aos-ground demo printed its team link {:.1} s after it was started", t0.elapsed().as_secs_f64());
    let base = format!("http://127.0.0.1:{http}");
    assert!(team.starts_with(&format!("{base}/s/")), "{team}");

    // The team link opens the map without an account; the search goes on live.
    let b = Browser::start(&driver).await;
    b.c.goto(&team).await.unwrap();
    b.wait_map().await;
    let tools = b.c.find(Locator::Id("tools")).await.unwrap().html(true).await.unwrap();
    assert!(!tools.contains("send-priors"), "a team link has no brush");
    let live = wait_until("the drone's path, a scanned cell and a detection", Duration::from_secs(240), || async {
        let s = b.state().await;
        s["path"][0].as_str().is_some_and(|d| d.matches('L').count() >= 2)
            && s["scanned"].as_u64() >= Some(1)
            && markers(&s) >= 1
    })
    .await;
    let s = b.state().await;
    // Home, where the drone took off and lands, at the path's start.
    assert_eq!(s["home_labels"], serde_json::json!(["home"]), "{s}");
    // A tap there goes to the cell under it, not to the marker.
    assert_eq!(s["home_taps"], false, "{s}");
    let home = s["home"][0].as_array().map(|p| p.iter().filter_map(serde_json::Value::as_i64).collect::<Vec<_>>());
    let start = common::browser::path_start(&s).expect("the path's start");
    assert!(
        home.as_ref().is_some_and(|h| h.len() == 2 && (h[0] - start[0]).abs() <= 1 && (h[1] - start[1]).abs() <= 1),
        "the home marker {home:?} at the path's start {start:?}"
    );
    println!(
        "team link: path, {} scanned cells and {} detections on the map {:.0} s after opening ({})",
        s["scanned"],
        markers(&s),
        live.as_secs_f64(),
        s["counts"]
    );
    b.shot("demo-1-team").await;

    // The operator paints the cell of highest index at 0 % and sends it; the drone acknowledges.
    b.login(&base, &name, &password).await;
    b.c.find(Locator::Css("[data-action=\"brush:0\"]")).await.unwrap().click().await.unwrap();
    let cells = b.c.find_all(Locator::Css(".leaflet-overlay-pane path")).await.unwrap();
    cells[8].click().await.unwrap();
    b.c.find(Locator::Css("[data-action=send-priors]")).await.unwrap().click().await.unwrap();
    let acked = wait_until("the drone's acknowledgement of the painted priors", Duration::from_secs(90), || async {
        let tools = b.c.find(Locator::Id("tools")).await.unwrap().text().await.unwrap();
        tools.contains("acknowledged")
    })
    .await;
    println!("painted priors acknowledged by the drone {:.1} s after sending", acked.as_secs_f64());
    b.shot("demo-2-operator-acknowledged").await;
    b.c.clone().close().await.unwrap();
}

/// A candidate at (east, north) metres in the mission frame.
fn alert(detection: u16, east: f64, north: f64) -> proto::wire::Message {
    let info = proto::wire::messages::AlertInfo {
        detection: proto::DetectionId(detection),
        sample: 0,
        verdict: proto::wire::Verdict::Candidate,
        time_s: f64::from(detection),
        position: proto::Enu::new(east, north, 1.0),
        confidence: 0.4,
        box_w: 20.0,
        box_h: 30.0,
        frames: 30,
        cell: None,
    };
    proto::wire::Message::Alert(proto::wire::Alert::new(&info).unwrap())
}

/// The drone's report at step `i` of the stream: over cell 0 towards the north-east.
fn status(i: u16) -> proto::wire::Status {
    proto::wire::Status {
        time_ds: u32::from(i) * 10,
        east_dm: i32::from(i) * 20 - 400,
        north_dm: i32::from(i) * 10 - 300,
        up_dm: 350,
        agl_dm: 350,
        heading: 16_000,
        battery_pct: 90,
        mode: proto::wire::FlightMode::Scanning,
        cell: proto::CellId::NONE,
        distance_dm: u32::from(i) * 100,
        frames: u32::from(i) * 30,
        detections: i,
        confirmed: 0,
        coverage: proto::wire::CoverageChunk { first_cell: 0, total_cells: 0, bits: vec![] },
    }
}

/// `aos-ground serve` killed with SIGKILL while the drone streams detections and its path, then
/// restarted on the same database: the page that stayed open reconnects and shows exactly what
/// it showed before the kill, so does a fresh page, and the rest arrives live.
#[test]
fn the_map_after_a_sigkill() {
    with_browser(sigkill);
}

async fn sigkill(web: PathBuf, driver: PathBuf) {
    let dir = tempfile::tempdir().unwrap();
    let (db, id) = forest(&dir, "Kill forest", 6);
    let key = MissionKey::from_bytes([11; 32]);
    let (http, udp) = (common::free_port(), common::free_udp_port());
    let (db2, key2, web2) = (db.clone(), key.clone(), web.clone());
    let mut ground = blocking(move || common::serve(&db2, http, udp, &key2, Some(&web2))).await;
    let base = format!("http://127.0.0.1:{http}");
    let b = Browser::start(&driver).await;
    b.login(&base, "op", "operator password").await;

    // The drone: 40 candidates over the grid and its path over three cells, with a file outbox.
    let (mut outbox, _, next) = agent::outbox::FileOutbox::open(&dir.path().join("outbox.log")).unwrap();
    let link =
        LinkConfig { rto_s: 0.3, rto_max_s: 1.0, rate_bytes_per_s: 400.0, burst_bytes: 200.0, ..LinkConfig::lte() };
    let mut sender = Sender::new(Sealer::new(&key, DroneId(6), Direction::Downlink, next), link);
    const N: u16 = 40;
    // Phase 1 (half the stream) is delivered whole; phase 2 is cut by the kill.
    let push = |sender: &mut Sender, outbox: &mut agent::outbox::FileOutbox, range: std::ops::Range<u16>| {
        for i in range {
            if i % 10 == 0 {
                let scanned: Vec<bool> = (0..9).map(|c| c < i / 10).collect();
                for s in proto::wire::Status::with_coverage(&status(i), &scanned) {
                    sender.push(&proto::wire::Message::Status(s), outbox).unwrap();
                }
            }
            let (e, n) = (f64::from(i % 9) * 10.0 - 40.0, f64::from(i / 9) * 10.0 - 40.0);
            sender.push(&alert(i + 1, e, n), outbox).unwrap();
        }
    };
    let mut t = agent::transport::UdpTransport::connect(format!("127.0.0.1:{udp}").parse().unwrap(), &key).unwrap();
    let t0 = Instant::now();
    push(&mut sender, &mut outbox, 0..N / 2);
    while sender.pending() > 0 {
        assert!(t0.elapsed() < Duration::from_secs(30), "the first half was not delivered");
        t.pump(DroneId(6), &mut sender, &mut outbox, t0.elapsed().as_secs_f64()).unwrap();
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
    let half = sender.stats.acknowledged;
    push(&mut sender, &mut outbox, N / 2..N);
    while sender.stats.acknowledged < half + 5 {
        assert!(t0.elapsed() < Duration::from_secs(30), "no progress before the kill");
        t.pump(DroneId(6), &mut sender, &mut outbox, t0.elapsed().as_secs_f64()).unwrap();
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
    tokio::time::sleep(Duration::from_millis(500)).await;
    // The drone pauses; the page catches up with what the ground committed, then the kill.
    let cookie = blocking(move || common::login(http, "op", "operator password")).await;
    let committed = {
        let cookie = cookie.clone();
        blocking(move || common::get(http, &cookie, &format!("/api/missions/{id}/detections")))
            .await
            .as_array()
            .unwrap()
            .len()
    };
    wait_until("the page shows what the ground committed", Duration::from_secs(10), || async {
        markers(&b.state().await) == committed
    })
    .await;
    let before = b.state().await;
    assert!(before["live"].as_bool().unwrap() && before["scanned"].as_u64() >= Some(1), "{before}");
    // The home marker, placed by the first live status; the fresh page below reads it from the
    // path (of one point here, which Leaflet draws as "M0 0": its start is not compared).
    assert_eq!(before["home"].as_array().map(Vec::len), Some(1), "{before}");
    assert!(committed < usize::from(N), "the kill comes mid-stream ({committed} of {N} committed)");
    b.shot("kill-1-before").await;
    ground.kill().unwrap();
    ground.wait().unwrap();
    wait_until("the page says it is offline", Duration::from_secs(10), || async { b.state().await["live"] == false })
        .await;
    b.shot("kill-2-offline").await;

    let (db2, key2, web2) = (db.clone(), key.clone(), web.clone());
    ground = blocking(move || common::serve(&db2, http, udp, &key2, Some(&web2))).await;
    let back = wait_until("the open page back live with the same map", Duration::from_secs(30), || async {
        let s = b.state().await;
        s["live"] == true && s == before
    })
    .await;
    println!(
        "after SIGKILL and restart, the open page was live again with the same {committed} detections {:.1} s after the restart",
        back.as_secs_f64()
    );
    b.c.refresh().await.unwrap();
    b.wait_map().await;
    wait_until("a fresh page with the same map", Duration::from_secs(10), || async {
        let s = b.state().await;
        s["live"] == true && s == before
    })
    .await;

    // The drone resends the rest; it arrives live on the page, each once.
    while sender.pending() > 0 {
        assert!(t0.elapsed() < Duration::from_secs(90), "{} never acknowledged after the restart", sender.pending());
        t.pump(DroneId(6), &mut sender, &mut outbox, t0.elapsed().as_secs_f64()).unwrap();
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
    assert!(outbox.is_empty());
    wait_until("every detection on the page once", Duration::from_secs(10), || async {
        let s = b.state().await;
        markers(&s) == usize::from(N) && s["counts"] == format!("{N} detections, 0 confirmed") && s["scanned"] == 3
    })
    .await;
    b.shot("kill-3-after").await;

    // The search ends at the battery's reserve: the bar says why the drone flies home, live and
    // on a fresh page.
    let homeward = proto::wire::Status { mode: proto::wire::FlightMode::ReturnHome, ..status(N) };
    sender.push(&proto::wire::Message::Status(homeward), &mut outbox).unwrap();
    let end = proto::wire::Ended { time_ds: u32::from(N) * 10, reason: proto::StopReason::LowBattery };
    sender.push(&proto::wire::Message::Ended(end), &mut outbox).unwrap();
    while sender.pending() > 0 {
        assert!(t0.elapsed() < Duration::from_secs(120), "the search's end was never acknowledged");
        t.pump(DroneId(6), &mut sender, &mut outbox, t0.elapsed().as_secs_f64()).unwrap();
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
    let why = "flying home: battery at its reserve";
    let bar = || async { b.c.find(Locator::Id("bar")).await.unwrap().text().await.unwrap() };
    wait_until("the bar saying why the drone flies home", Duration::from_secs(10), || async {
        bar().await.contains(why)
    })
    .await;
    // Said once as it happens, too.
    let toast = b.c.find(Locator::Id("toast")).await.unwrap().text().await.unwrap_or_default();
    assert_eq!(toast, "search ended: battery at its reserve");
    b.c.refresh().await.unwrap();
    b.wait_map().await;
    wait_until("a fresh page saying it too", Duration::from_secs(10), || async { bar().await.contains(why) }).await;
    b.shot("kill-4-ended").await;
    b.c.clone().close().await.unwrap();
    let _ = ground.kill();
    let _ = ground.wait();
}
