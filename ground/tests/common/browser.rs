//! Debian's Chromium, headless at phone size (390 x 844), driven over WebDriver (chromedriver,
//! through `fantoccini`). Tests skip loudly without Chromium, chromedriver or the built UI
//! (`scripts/build-web.sh`), and fail instead where they must run (CI, `AOS_REQUIRE_BROWSER`).

use fantoccini::{Client, ClientBuilder, Locator};
use serde_json::{Value, json};
use std::path::PathBuf;
use std::time::{Duration, Instant};

pub fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// The built web UI's folder and chromedriver, or why a browser test cannot run.
pub fn prerequisites() -> Result<(PathBuf, PathBuf), String> {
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

/// What `prerequisites` (or another check) found, or `None` after saying loudly why the test
/// is skipped; a panic where the browser tests must run.
pub fn or_skip<T>(r: Result<T, String>) -> Option<T> {
    match r {
        Ok(x) => Some(x),
        Err(e) if std::env::var_os("CI").is_some() || std::env::var_os("AOS_REQUIRE_BROWSER").is_some() => {
            panic!("the browser test must run here: {e}")
        }
        Err(e) => {
            eprintln!("SKIPPED: {e}");
            None
        }
    }
}

/// A chromedriver process and the browser session it drives; both end on drop.
pub struct Browser {
    pub c: Client,
    driver: std::process::Child,
}

impl Drop for Browser {
    fn drop(&mut self) {
        let _ = self.driver.kill();
        let _ = self.driver.wait();
    }
}

impl Browser {
    pub async fn start(driver: &std::path::Path) -> Browser {
        let port = super::free_port();
        let driver = std::process::Command::new(driver)
            .arg(format!("--port={port}"))
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::null())
            .spawn()
            .expect("chromedriver starts");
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
        loop {
            match ClientBuilder::new(connector.clone())
                .capabilities(caps.clone())
                .connect(&format!("http://127.0.0.1:{port}"))
                .await
            {
                Ok(c) => return Browser { c, driver },
                Err(e) => {
                    assert!(t.elapsed() < Duration::from_secs(20), "chromedriver: {e}");
                    tokio::time::sleep(Duration::from_millis(200)).await;
                }
            }
        }
    }

    pub async fn js(&self, script: &str) -> Value {
        self.c.execute(script, vec![]).await.unwrap()
    }

    /// A screenshot into `target/browser/NAME.png`.
    pub async fn shot(&self, name: &str) {
        let dir = root().join("target/browser");
        std::fs::create_dir_all(&dir).unwrap();
        let png = self.c.screenshot().await.unwrap();
        std::fs::write(dir.join(format!("{name}.png")), png).unwrap();
    }

    /// Logs in through the page's form and waits for the map's grid.
    pub async fn login(&self, base: &str, name: &str, password: &str) {
        let c = &self.c;
        c.delete_all_cookies().await.unwrap();
        c.goto(base).await.unwrap();
        let form = c.wait().at_most(Duration::from_secs(10)).for_element(Locator::Id("login-name")).await.unwrap();
        form.send_keys(name).await.unwrap();
        c.find(Locator::Id("login-password")).await.unwrap().send_keys(password).await.unwrap();
        c.find(Locator::Css("#login-form button")).await.unwrap().click().await.unwrap();
        self.wait_map().await;
    }

    pub async fn wait_map(&self) {
        self.c
            .wait()
            .at_most(Duration::from_secs(10))
            .for_element(Locator::Css(".leaflet-overlay-pane path"))
            .await
            .unwrap();
    }

    /// The grid's cells (the map's first `cells` paths, drawn before anything else) that
    /// stick out of the map's element by more than a pixel, with their screen rectangles and
    /// the map's: none when the whole grid is in view.
    pub async fn cells_out_of_view(&self, cells: usize) -> Value {
        self.js(&format!(
            "const m = document.getElementById('map').getBoundingClientRect();
             const ps = [...document.querySelectorAll('.leaflet-overlay-pane path')].slice(0, {cells});
             const r = (b) => [Math.round(b.left), Math.round(b.top), Math.round(b.right), Math.round(b.bottom)];
             const out = ps.map(p => p.getBoundingClientRect())
                 .filter(b => b.left < m.left - 1 || b.top < m.top - 1 || b.right > m.right + 1 || b.bottom > m.bottom + 1)
                 .map(r);
             return out.length ? {{ out, map: r(m) }} : [];"
        ))
        .await
    }

    /// What the map shows, in a form two moments can be compared by: the detection markers by
    /// state with their drawn shapes, the scanned cells, the path's shape, the home marker's
    /// centre and label, and the bar's counts.
    pub async fn state(&self) -> Value {
        self.js("const ps = [...document.querySelectorAll('.leaflet-overlay-pane path')];
             const markers = (f) => ps.filter(p => p.getAttribute('fill') === f).map(p => p.getAttribute('d')).sort();
             const counts = (document.querySelector('#bar') || {}).innerText || '';
             return { candidate: markers('#ffb000'), confirmed: markers('#e00000'), rejected: markers('#909090'),
                      scanned: ps.filter(p => p.getAttribute('stroke') === '#202020').length,
                      path: ps.filter(p => p.getAttribute('stroke') === '#0050d0' && p.getAttribute('fill') === 'none')
                              .map(p => p.getAttribute('d')),
                      home: ps.filter(p => p.getAttribute('stroke') === '#101010').map(p => {
                          const m = p.getAttribute('d').match(/^M([-\\d.]+),([-\\d.]+)a([-\\d.]+)/);
                          return m ? [Math.round(+m[1] + +m[3]), Math.round(+m[2])] : null; }),
                      home_labels: [...document.querySelectorAll('.home-label')].map(e => e.innerText),
                      home_taps: ps.some(p => p.getAttribute('stroke') === '#101010'
                                              && p.classList.contains('leaflet-interactive')),
                      counts: (counts.match(/\\d+ detections, \\d+ confirmed/) || [''])[0],
                      live: counts.includes('live') };")
            .await
    }
}

/// Where the path on the map begins, pixels (rounded), if there is one.
pub fn path_start(state: &Value) -> Option<[i64; 2]> {
    let d = state["path"][0].as_str()?.strip_prefix('M')?;
    let end = d.find('L').unwrap_or(d.len());
    let (x, y) = d[..end].trim().split_once(' ')?;
    Some([x.parse::<f64>().ok()?.round() as i64, y.trim().parse::<f64>().ok()?.round() as i64])
}

/// Polls `f` every 25 ms until it holds, or fails the test after `limit`.
pub async fn wait_until<F, Fut>(what: &str, limit: Duration, mut f: F) -> Duration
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

/// The number of detection markers on the map, any state.
pub fn markers(state: &Value) -> usize {
    ["candidate", "confirmed", "rejected"].iter().map(|k| state[k].as_array().map_or(0, Vec::len)).sum()
}
