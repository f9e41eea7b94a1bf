//! The web UI in a real browser: Debian's Chromium, headless at phone size (390 x 844), driven
//! over WebDriver (chromedriver, through `fantoccini`), against a ground server this test
//! starts on 127.0.0.1 with the built UI (`scripts/build-web.sh`). A team member logs in and
//! sees the map; a detection sent over the link appears within a second; the team member has no
//! brush; an operator paints a cell and sends it, and the priors reach the API. No request may
//! leave 127.0.0.1. Screenshots of each step go to `target/browser/`; page weight and time to
//! the first map tile are printed.
//!
//! Skips loudly without Chromium, chromedriver or the built UI; fails instead under CI.

use fantoccini::{ClientBuilder, Locator};
use ground::server::{ServerConfig, start};
use proto::link::{LinkConfig, MemoryStore, Sender};
use proto::wire::{MissionKey, Sealer};
use proto::{Direction, DroneId};
use serde_json::{Value, json};
use std::path::PathBuf;
use std::time::{Duration, Instant};

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// What the test needs, or why it cannot run.
fn prerequisites() -> Result<(PathBuf, PathBuf), String> {
    let web = root().join("target/web");
    if !web.join("index.html").exists() || !web.join("app_bg.wasm").exists() {
        return Err(format!("no built web UI in {} (run scripts/build-web.sh)", web.display()));
    }
    let driver = std::env::var_os("CHROMEDRIVER").map(PathBuf::from).unwrap_or_else(|| "/usr/bin/chromedriver".into());
    if !driver.exists() || !std::path::Path::new("/usr/bin/chromium").exists() {
        return Err("no /usr/bin/chromium or chromedriver (Debian packages chromium, chromium-driver)".into());
    }
    Ok((web, driver))
}

struct Driver(std::process::Child);

impl Drop for Driver {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

async fn wait_until<F, Fut>(what: &str, limit: Duration, mut f: F) -> Duration
where
    F: FnMut() -> Fut,
    Fut: std::future::Future<Output = bool>,
{
    let t = Instant::now();
    loop {
        if f().await {
            return t.elapsed();
        }
        assert!(t.elapsed() < limit, "{what}: not within {limit:?}");
        tokio::time::sleep(Duration::from_millis(25)).await;
    }
}

async fn shot(c: &fantoccini::Client, name: &str) {
    let dir = root().join("target/browser");
    std::fs::create_dir_all(&dir).unwrap();
    let png = c.screenshot().await.unwrap();
    std::fs::write(dir.join(format!("{name}.png")), png).unwrap();
}

async fn login(c: &fantoccini::Client, base: &str, name: &str, password: &str) {
    c.delete_all_cookies().await.unwrap();
    c.goto(base).await.unwrap();
    let form = c.wait().at_most(Duration::from_secs(10)).for_element(Locator::Id("login-name")).await.unwrap();
    form.send_keys(name).await.unwrap();
    c.find(Locator::Id("login-password")).await.unwrap().send_keys(password).await.unwrap();
    c.find(Locator::Css("#login-form button")).await.unwrap().click().await.unwrap();
    c.wait().at_most(Duration::from_secs(10)).for_element(Locator::Css(".leaflet-overlay-pane path")).await.unwrap();
}

async fn js(c: &fantoccini::Client, script: &str) -> Value {
    c.execute(script, vec![]).await.unwrap()
}

#[test]
fn the_map_on_a_phone() {
    let (web, driver) = match prerequisites() {
        Ok(p) => p,
        Err(e) if std::env::var_os("CI").is_some() || std::env::var_os("AOS_REQUIRE_BROWSER").is_some() => {
            panic!("the browser test must run here: {e}")
        }
        Err(e) => {
            eprintln!("SKIPPED: {e}");
            return;
        }
    };
    let rt = tokio::runtime::Runtime::new().unwrap();
    rt.block_on(run(web, driver));
}

async fn run(web: PathBuf, driver: PathBuf) {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("g.db");
    let store = ground::store::Store::open(&db).unwrap();
    store.add_user("op", ground::store::Role::Operator, "operator password").unwrap();
    store.add_user("team1", ground::store::Role::Team, "team password 1").unwrap();
    let grid = proto::GridSpec::new(-45.0, -45.0, 30.0, 3, 3).unwrap();
    let origin = proto::Wgs84::new(48.3328, 14.3302, 300.0);
    let id = store.create_mission("Browser forest", 5, origin, grid, proto::SearchMode::Adaptive).unwrap().id;
    drop(store);
    let key = MissionKey::from_bytes([9; 32]);
    let server = start(ServerConfig {
        udp: Some("127.0.0.1:0".parse().unwrap()),
        web: Some(web),
        ..ServerConfig::new(db, "127.0.0.1:0".parse().unwrap(), key.clone())
    })
    .await
    .unwrap();
    let base = format!("http://{}", server.http);

    let port = free_port();
    let _driver = Driver(
        std::process::Command::new(driver)
            .arg(format!("--port={port}"))
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::null())
            .spawn()
            .expect("chromedriver starts"),
    );
    let mut caps = serde_json::Map::new();
    caps.insert(
        "goog:chromeOptions".into(),
        json!({
            "binary": "/usr/bin/chromium",
            "args": ["--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage", "--disable-quic",
                     "--no-first-run", "--disable-background-networking", "--disable-component-update", "--disable-sync",
                     "--window-size=390,844"],
            "mobileEmulation": {"deviceMetrics": {"width": 390, "height": 844, "pixelRatio": 2.0, "touch": true}},
        }),
    );
    let connector = hyper_util::client::legacy::connect::HttpConnector::new();
    let t = Instant::now();
    let c = loop {
        match ClientBuilder::new(connector.clone())
            .capabilities(caps.clone())
            .connect(&format!("http://127.0.0.1:{port}"))
            .await
        {
            Ok(c) => break c,
            Err(e) => {
                assert!(t.elapsed() < Duration::from_secs(20), "chromedriver: {e}");
                tokio::time::sleep(Duration::from_millis(200)).await;
            }
        }
    };

    // 1. A team member logs in: the map with the grid, the link bar.
    login(&c, &base, "team1", "team password 1").await;
    let cells = c.find_all(Locator::Css(".leaflet-overlay-pane path")).await.unwrap();
    assert!(cells.len() >= 9, "the 3 x 3 grid is drawn ({} paths)", cells.len());
    wait_until("a map tile", Duration::from_secs(10), || async {
        js(&c, "return document.querySelectorAll('.leaflet-tile-loaded').length").await.as_u64().unwrap_or(0) > 0
    })
    .await;
    let bar = c.find(Locator::Id("bar")).await.unwrap().text().await.unwrap();
    assert!(bar.contains("no contact yet") && bar.contains("uplink"), "{bar}");
    let tools = c.find(Locator::Id("tools")).await.unwrap().html(true).await.unwrap();
    assert!(!tools.contains("send-priors") && !tools.contains("cmd:"), "a team member has no brush or commands");
    shot(&c, "1-team-map").await;
    let timing = js(
        &c,
        "const n = performance.getEntriesByType('navigation')[0];
         const r = performance.getEntriesByType('resource');
         const tile = r.filter(e => e.name.includes('/tiles/')).map(e => e.responseEnd).sort((a, b) => a - b)[0];
         const fcp = performance.getEntriesByName('first-contentful-paint')[0];
         return { tile, fcp: fcp ? fcp.startTime : null, names: r.map(e => e.name).concat([n.name]),
                  weight: r.filter(e => /app\\.js|app_bg\\.wasm|leaflet\\.(js|css)/.test(e.name))
                           .reduce((s, e) => s + e.encodedBodySize, 0) };",
    )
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
        js(&c, "return document.querySelectorAll('path[fill=\"#ffb000\"]').length").await.as_u64().unwrap_or(0) > 0
    })
    .await;
    let latency = sent.elapsed();
    assert!(latency < Duration::from_secs(1), "detection shown {latency:?} after it was sent");
    println!(
        "detection on the map {:.0} ms after the drone sent it ({:.0} ms polling)",
        latency.as_secs_f64() * 1e3,
        seen.as_secs_f64() * 1e3
    );
    shot(&c, "2-team-detection").await;
    // Its card: coordinates, navigation link, GPX.
    c.find(Locator::Css("path[fill=\"#ffb000\"]")).await.unwrap().click().await.unwrap();
    let card = c.wait().at_most(Duration::from_secs(5)).for_element(Locator::Css("#panel .coords")).await.unwrap();
    let coords = card.text().await.unwrap();
    assert!(coords.starts_with("48.33"), "{coords}");
    let panel = c.find(Locator::Id("panel")).await.unwrap().html(true).await.unwrap();
    assert!(panel.contains("geo:48.33") && panel.contains("waypoint.gpx"), "{panel}");
    shot(&c, "3-team-card").await;
    // Tapping a cell as a team member changes nothing.
    c.find(Locator::Css("[data-action=close]")).await.unwrap().click().await.unwrap();
    c.find_all(Locator::Css(".leaflet-overlay-pane path")).await.unwrap()[4].click().await.unwrap();
    let tools = c.find(Locator::Id("tools")).await.unwrap().text().await.unwrap();
    assert!(!tools.contains("painted"), "{tools}");

    // 3. The operator paints the centre cell at 0 % and sends it; the priors reach the API.
    login(&c, &base, "op", "operator password").await;
    c.find(Locator::Css("[data-action=\"brush:0\"]")).await.unwrap().click().await.unwrap();
    c.find_all(Locator::Css(".leaflet-overlay-pane path")).await.unwrap()[4].click().await.unwrap();
    let tools = c.find(Locator::Id("tools")).await.unwrap().text().await.unwrap();
    assert!(tools.contains("painted, not sent"), "{tools}");
    shot(&c, "4-operator-painted").await;
    c.find(Locator::Css("[data-action=send-priors]")).await.unwrap().click().await.unwrap();
    let api = reqwest_priors(&base).await;
    wait_until("the painted priors in the API", Duration::from_secs(5), || {
        let api = api.clone();
        async move {
            let p = get_json(&api.0, &api.1, &format!("/api/missions/{id}/priors")).await;
            p["current"]["revision"] == 2 && p["current"]["values"][4] == 0.0 && p["current"]["values"][0] == 1.0
        }
    })
    .await;
    let tools = c.find(Locator::Id("tools")).await.unwrap().text().await.unwrap();
    assert!(tools.contains("revision 2") && tools.contains("queued"), "the uplink state is shown: {tools}");
    shot(&c, "5-operator-sent").await;
    c.close().await.unwrap();
    server.stop().await;
}

/// An operator session for reading the API beside the browser.
async fn reqwest_priors(base: &str) -> (String, String) {
    let base2 = base.to_string();
    let cookie = tokio::task::spawn_blocking(move || {
        let r = ureq::post(&format!("{base2}/api/login"))
            .header("Content-Type", "application/json")
            .send(&json!({"name": "op", "password": "operator password"}).to_string())
            .unwrap();
        r.headers()["set-cookie"].to_str().unwrap().split(';').next().unwrap().to_string()
    })
    .await
    .unwrap();
    (base.to_string(), cookie)
}

async fn get_json(base: &str, cookie: &str, path: &str) -> Value {
    let (url, cookie) = (format!("{base}{path}"), cookie.to_string());
    tokio::task::spawn_blocking(move || {
        let body = ureq::get(&url).header("Cookie", &cookie).call().unwrap().into_body().read_to_string().unwrap();
        serde_json::from_str(&body).unwrap()
    })
    .await
    .unwrap()
}
