//! Browser side: the map and its panels, fed by the ground server's REST API and live events.
//! The page (`web/static/index.html`) loads Leaflet's `leaflet.js` first (the `leaflet` crate
//! binds to the global `L`), then this module, and calls [`start`].
//!
//! Panels are HTML strings with `data-action` attributes, handled by one delegated click
//! listener: a handful of buttons do not justify a UI framework. Every server string that goes
//! into HTML passes through [`crate::view::esc`].

use crate::{layout, style, view};
use leaflet::{Evented, LatLng, Map, MapOptions, Polygon, Polyline, PolylineOptions, TileLayer};
use proto::{CellId, GridSpec, MissionFrame, Wgs84};
use serde_json::{Value, json};
use std::cell::RefCell;
use std::collections::HashMap;
use std::rc::Rc;
use wasm_bindgen::JsCast;
use wasm_bindgen::prelude::*;
use wasm_bindgen_futures::{JsFuture, spawn_local};
use web_sys::{Document, EventSource, HtmlElement, MessageEvent, Request, RequestInit, Response};

/// Where the page stands with the server, shown in the status bar.
#[derive(Default)]
struct LinkView {
    /// Seconds since the drone's last packet when it was read, and when (ms, page clock).
    contact: Option<(f64, f64)>,
    uplink_pending: u64,
    battery: Option<u64>,
    /// The flight mode of the drone's last status (`FlightMode` as the API writes it).
    mode: Option<String>,
    /// How the drone's last search ended, in words, and whether for a fault (`ended` of the
    /// mission snapshot and its live event).
    ended: Option<(String, bool)>,
    online: bool,
    /// Drones the ground hears that are in no mission (their packets are refused).
    unknown: Vec<u16>,
}

struct App {
    map: Map,
    id: i64,
    frame: MissionFrame,
    grid: GridSpec,
    drone: u64,
    role: String,
    /// The priors shown (and painted, for an operator); `dirty` once painted and not sent.
    values: Vec<f32>,
    dirty: bool,
    priors_revision: u64,
    priors_uplink: String,
    scanned: Vec<bool>,
    current_cell: Option<u64>,
    cells: Vec<Polygon>,
    path: Polyline,
    /// Mission time of the path's last point: a live report after it is appended, one before it
    /// (reports arrive out of order over the link) re-reads the path in time order.
    path_end_s: f64,
    drone_marker: leaflet::CircleMarker,
    /// Where the flight began, the path's first point, which the drone flies back to and (with
    /// a take-off) lands at: the team's rendezvous with it. Shown once the path has a point.
    home: leaflet::CircleMarker,
    heading: Polyline,
    detections: HashMap<(u64, u64), (leaflet::CircleMarker, Value)>,
    brush: f32,
    brush_size: u32,
    link: LinkView,
    /// The detection whose card the panel shows, if it shows one: read again when its
    /// detection changes (a look, a field check from another operator).
    card: Option<(u64, u64)>,
}

thread_local! {
    static APP: RefCell<Option<App>> = const { RefCell::new(None) };
}

fn with_app<R>(f: impl FnOnce(&mut App) -> R) -> Option<R> {
    APP.with(|a| a.borrow_mut().as_mut().map(f))
}

fn document() -> Document {
    web_sys::window().expect("a window").document().expect("a document")
}

fn el(id: &str) -> Option<HtmlElement> {
    document().get_element_by_id(id).and_then(|e| e.dyn_into().ok())
}

fn set_html(id: &str, html: &str) {
    if let Some(e) = el(id) {
        e.set_inner_html(html);
    }
}

fn show(id: &str, on: bool) {
    if let Some(e) = el(id) {
        let _ = if on { e.remove_attribute("hidden") } else { e.set_attribute("hidden", "") };
    }
}

fn now_ms() -> f64 {
    js_sys::Date::now()
}

fn js(v: &Value) -> JsValue {
    js_sys::JSON::parse(&v.to_string()).unwrap_or(JsValue::NULL)
}

/// A request to the ground server (same origin, cookies included): (status, JSON or text).
async fn call(method: &str, url: &str, body: Option<Value>) -> Result<(u16, Value), String> {
    let opts = RequestInit::new();
    opts.set_method(method);
    opts.set_credentials(web_sys::RequestCredentials::SameOrigin);
    let headers = web_sys::Headers::new().map_err(|e| format!("{e:?}"))?;
    if let Some(b) = &body {
        headers.set("Content-Type", "application/json").map_err(|e| format!("{e:?}"))?;
        opts.set_body(&JsValue::from_str(&b.to_string()));
    }
    opts.set_headers(&headers);
    let req = Request::new_with_str_and_init(url, &opts).map_err(|e| format!("{e:?}"))?;
    let window = web_sys::window().ok_or("no window")?;
    let resp: Response = JsFuture::from(window.fetch_with_request(&req))
        .await
        .map_err(|_| "the ground server cannot be reached".to_string())?
        .dyn_into()
        .map_err(|_| "not a response")?;
    let text = JsFuture::from(resp.text().map_err(|e| format!("{e:?}"))?)
        .await
        .map_err(|e| format!("{e:?}"))?
        .as_string()
        .unwrap_or_default();
    Ok((resp.status(), serde_json::from_str(&text).unwrap_or(Value::String(text))))
}

fn toast(msg: &str) {
    set_html("toast", &view::esc(msg));
    show("toast", true);
    let cb = Closure::once_into_js(|| show("toast", false));
    if let Some(w) = web_sys::window() {
        let _ = w.set_timeout_with_callback_and_timeout_and_arguments_0(cb.unchecked_ref(), 4000);
    }
}

/// A toast and a buzz: a phone in a pocket in the forest is felt before it is looked at.
fn alert(msg: &str) {
    toast(msg);
    if let Some(w) = web_sys::window() {
        let pattern: js_sys::Array = [300, 150, 300].into_iter().map(JsValue::from).collect();
        // Browsers without vibration (desktop, iOS) say false; the toast is still there.
        let _ = w.navigator().vibrate_with_pattern(&pattern);
    }
}

/// Entry point: log in if needed, then load the mission and listen for changes.
#[wasm_bindgen]
pub fn start() {
    install_click_handler();
    install_forms();
    spawn_local(async {
        if let Err(e) = boot().await {
            toast(&e);
        }
    });
}

async fn boot() -> Result<(), String> {
    let (status, me) = match call("GET", "/api/me", None).await {
        Ok(r) => r,
        Err(e) => return offline_boot(&e),
    };
    if status == 401 {
        show("login", true);
        return Ok(());
    }
    show("login", false);
    let role = me["role"].as_str().unwrap_or("team").to_string();
    let role = if me.get("share").is_some() { "share".to_string() } else { role };
    let (_, missions) = call("GET", "/api/missions", None).await?;
    let list = missions.as_array().cloned().unwrap_or_default();
    let wanted: Option<i64> = web_sys::window()
        .and_then(|w| w.location().search().ok())
        .and_then(|q| q.strip_prefix("?mission=").and_then(|v| v.parse().ok()));
    let chosen = wanted
        .and_then(|w| list.iter().find(|m| m["id"].as_i64() == Some(w)))
        .or_else(|| list.iter().rev().find(|m| m["closed_at"].is_null()))
        .or(list.last());
    let Some(m) = chosen else {
        set_html("panel", "<p>No mission yet. An operator creates one with <code>aos-ground mission add</code>.</p>");
        return Ok(());
    };
    let id = m["id"].as_i64().unwrap_or(1);
    let (_, full) = call("GET", &format!("/api/missions/{id}"), None).await?;
    let (_, dets) = call("GET", &format!("/api/missions/{id}/detections"), None).await?;
    let (_, track) = call("GET", &format!("/api/missions/{id}/track"), None).await?;
    save_offline(&full, &dets, &track, &role);
    mount(&full, &role)?;
    apply_snapshot(&full, &dets, &track);
    listen(id);
    Ok(())
}

/// With no server: the last known state from this phone's storage.
fn offline_boot(why: &str) -> Result<(), String> {
    let storage = web_sys::window().and_then(|w| w.local_storage().ok().flatten()).ok_or(why.to_string())?;
    let get = |k: &str| storage.get_item(k).ok().flatten().and_then(|s| serde_json::from_str::<Value>(&s).ok());
    let (Some(full), Some(dets), Some(track)) = (get("aos.mission"), get("aos.detections"), get("aos.track")) else {
        return Err(format!("{why}; no saved state on this device"));
    };
    let role = get("aos.role").and_then(|r| r.as_str().map(String::from)).unwrap_or_else(|| "team".into());
    mount(&full, &role)?;
    apply_snapshot(&full, &dets, &track);
    with_app(|a| a.link.online = false);
    render_bar();
    toast("offline: showing the last known state");
    // Keep trying: the page reloads itself once the server answers.
    let retry = Closure::<dyn FnMut()>::new(|| {
        spawn_local(async {
            if call("GET", "/healthz", None).await.is_ok()
                && let Some(w) = web_sys::window()
            {
                let _ = w.location().reload();
            }
        })
    });
    if let Some(w) = web_sys::window() {
        let _ = w.set_interval_with_callback_and_timeout_and_arguments_0(retry.as_ref().unchecked_ref(), 5000);
    }
    retry.forget();
    Ok(())
}

fn save_offline(full: &Value, dets: &Value, track: &Value, role: &str) {
    if let Some(s) = web_sys::window().and_then(|w| w.local_storage().ok().flatten()) {
        let _ = s.set_item("aos.mission", &full.to_string());
        let _ = s.set_item("aos.detections", &dets.to_string());
        let _ = s.set_item("aos.track", &track.to_string());
        let _ = s.set_item("aos.role", &Value::String(role.into()).to_string());
    }
}

/// Builds the map: tiles, the grid's cells (tap to paint for an operator), the drone.
fn mount(full: &Value, role: &str) -> Result<(), String> {
    let m = &full["mission"];
    let origin: Wgs84 = serde_json::from_value(m["origin"].clone()).map_err(|e| format!("mission origin: {e}"))?;
    let grid: GridSpec = serde_json::from_value(m["grid"].clone()).map_err(|e| format!("mission grid: {e}"))?;
    let frame = MissionFrame::new(origin);
    let map = Map::new("map", &MapOptions::default()).map_err(|e| format!("{e:?}"))?;
    let opts = leaflet::TileLayerOptions::default();
    opts.set_max_zoom(19.0);
    opts.set_min_zoom(6.0);
    opts.set_attribution("terrain: mission DEM".into());
    TileLayer::new_options("/tiles/{z}/{x}/{y}.png", &opts).add_to(&map);
    // The operator's online map, over the hillshade: tiles that fail to load (no internet)
    // stay hidden, so the hillshade shows through.
    if let Some(url) = full["online_tiles"]["url"].as_str() {
        let online = leaflet::TileLayerOptions::default();
        online.set_max_zoom(19.0);
        online.set_min_zoom(6.0);
        online.set_attribution(full["online_tiles"]["attribution"].as_str().unwrap_or("online map").into());
        TileLayer::new_options(url, &online).add_to(&map);
    }
    let corners: Vec<(f64, f64)> =
        grid.cells().filter_map(|c| layout::cell_corners(&frame, &grid, c)).flatten().collect();
    let (mut s, mut w, mut n, mut e) = (90.0, 180.0, -90.0, -180.0);
    for (la, lo) in &corners {
        (s, w, n, e) = (f64::min(s, *la), f64::min(w, *lo), f64::max(n, *la), f64::max(e, *lo));
    }
    let bounds = leaflet::LatLngBounds::new(&LatLng::new(s, w), &LatLng::new(n, e));
    map.fit_bounds(&bounds);
    let mut cells = Vec::new();
    for id in grid.cells() {
        let Some(c) = layout::cell_corners(&frame, &grid, id) else { continue };
        let pts: js_sys::Array = c.iter().map(|(a, b)| JsValue::from(LatLng::new(*a, *b))).collect();
        let poly = Polygon::new_with_options(&pts, &PolylineOptions::default());
        poly.add_to(&map);
        let cell = id.0;
        let click = Closure::<dyn FnMut(JsValue)>::new(move |_| paint(cell));
        Evented::on(poly.unchecked_ref(), "click", click.as_ref().unchecked_ref());
        click.forget();
        cells.push(poly);
    }
    let path = Polyline::new_with_options(&js_sys::Array::new(), &line_options("#0050d0", 3.0));
    path.add_to(&map);
    let heading = Polyline::new_with_options(&js_sys::Array::new(), &line_options("#002080", 4.0));
    heading.add_to(&map);
    let drone_marker = leaflet::CircleMarker::new_with_options(
        &LatLng::new(origin.lat_deg, origin.lon_deg),
        &js(&json!({"radius": 9, "color": "#ffffff", "weight": 3, "fillColor": "#0050d0", "fillOpacity": 1.0})),
    );
    let home = leaflet::CircleMarker::new_with_options(
        &LatLng::new(origin.lat_deg, origin.lon_deg),
        // Not interactive: a tap there is meant for the cell under it (an operator's brush).
        &js(&json!({"radius": 7, "color": style::HOME, "weight": 3, "fillColor": "#ffffff", "fillOpacity": 1.0,
                    "interactive": false})),
    );
    let label = js(&json!({"permanent": true, "direction": "right", "offset": [8, 0], "className": "home-label"}));
    bind_tooltip(home.unchecked_ref(), "home", &label);
    let n_cells = grid.cell_count();
    // The app keeps the map; the same Leaflet object is fitted once the tools are drawn.
    let shown = map.clone();
    let app = App {
        map,
        id: m["id"].as_i64().unwrap_or(1),
        frame,
        grid,
        drone: m["drone"].as_u64().unwrap_or(1),
        role: role.to_string(),
        values: vec![1.0; n_cells],
        dirty: false,
        priors_revision: 0,
        priors_uplink: String::new(),
        scanned: vec![false; n_cells],
        current_cell: None,
        path_end_s: f64::NEG_INFINITY,
        cells,
        path,
        drone_marker,
        home,
        heading,
        detections: HashMap::new(),
        brush: 1.0,
        brush_size: 1,
        link: LinkView { online: true, ..LinkView::default() },
        card: None,
    };
    APP.with(|a| *a.borrow_mut() = Some(app));
    set_html("mission-name", &view::esc(m["name"].as_str().unwrap_or("mission")));
    render_tools();
    // The tools under the map were filled in after the map was made, and took its lower part
    // (on a phone an operator's brush took the grid's bottom row out of view): fit the grid
    // to the map as it is now, and follow the map's size from here on (tools that grow or
    // shrink, a phone turned), keeping the view's centre.
    shown.invalidate_size(false);
    shown.fit_bounds_with_options(&bounds, &fit_padding());
    follow_size(&shown);
    // Time since last contact keeps counting between events.
    let tick = Closure::<dyn FnMut()>::new(render_bar);
    if let Some(w) = web_sys::window() {
        let _ = w.set_interval_with_callback_and_timeout_and_arguments_0(tick.as_ref().unchecked_ref(), 1000);
    }
    tick.forget();
    Ok(())
}

/// Leaflet's `fitBounds` options: a margin of 12 px around the grid, so that its edge cells
/// are not flush with the map's edge.
fn fit_padding() -> JsValue {
    let o = js_sys::Object::new();
    let pad: js_sys::Array = [12.0, 12.0].iter().map(|v| JsValue::from(*v)).collect();
    let _ = js_sys::Reflect::set(&o, &"padding".into(), &pad);
    o.into()
}

/// Tells Leaflet whenever the map's element changes size: it measures its container only
/// when told (or when the window resizes), and otherwise draws for a size that is gone.
fn follow_size(map: &Map) {
    let Some(el) = el("map") else { return };
    let map = map.clone();
    let resized = Closure::<dyn FnMut()>::new(move || {
        map.invalidate_size(false);
    });
    if let Ok(o) = web_sys::ResizeObserver::new(resized.as_ref().unchecked_ref()) {
        o.observe(&el);
    }
    resized.forget();
}

/// Leaflet's `layer.bindTooltip(content, options)`. Called by name: leaflet-rs 0.5 binds the
/// two-argument form as `bindTooltipWithContent`, which Leaflet does not have (the call threw
/// and the app never started).
fn bind_tooltip(layer: &JsValue, content: &str, options: &JsValue) {
    let f = js_sys::Reflect::get(layer, &"bindTooltip".into()).ok().and_then(|f| f.dyn_into::<js_sys::Function>().ok());
    if let Some(f) = f {
        let _ = f.call2(layer, &content.into(), options);
    }
}

impl App {
    /// The home marker at (lat, lon), on the map from the first point of the path on.
    fn place_home(&mut self, lat: f64, lon: f64) {
        self.home.set_lat_lng(&LatLng::new(lat, lon));
        if !self.map.has_layer(self.home.unchecked_ref()) {
            self.home.add_to(&self.map);
        }
    }
}

fn line_options(colour: &str, weight: f64) -> PolylineOptions {
    let o = PolylineOptions::default();
    o.set_color(colour.to_string());
    o.set_weight(weight);
    o
}

fn apply_snapshot(full: &Value, dets: &Value, track: &Value) {
    if let Some(p) = full.get("priors").filter(|p| !p.is_null()) {
        apply_priors(p, true);
    }
    apply_track(track);
    for d in dets.as_array().into_iter().flatten() {
        upsert_detection(d);
    }
    with_app(|a| {
        let l = &full["link"];
        a.link.contact = l["last_contact_s"].as_f64().map(|s| (s, now_ms()));
        a.link.uplink_pending = l["uplink_pending"].as_u64().unwrap_or(0);
        if let Some(b) = full["status"]["battery_pct"].as_u64() {
            a.link.battery = Some(b);
        }
        a.link.ended = ended(&full["ended"]);
    });
    redraw_cells();
    render_bar();
}

/// A search's end as the API writes it (null: none yet).
fn ended(e: &Value) -> Option<(String, bool)> {
    Some((e["label"].as_str()?.to_string(), e["fault"].as_bool().unwrap_or(false)))
}

fn apply_priors(p: &Value, force: bool) {
    with_app(|a| {
        let rev = p["revision"].as_u64().unwrap_or(0);
        a.priors_uplink = p["uplink"].as_str().unwrap_or("").to_string();
        // Someone else's newer revision replaces the map, unless this operator is mid-paint.
        if (force || rev > a.priors_revision)
            && !a.dirty
            && let Some(v) = p["values"].as_array()
        {
            let v: Vec<f32> = v.iter().map(|x| x.as_f64().unwrap_or(0.0) as f32).collect();
            if v.len() == a.values.len() {
                a.values = v;
            }
        }
        a.priors_revision = a.priors_revision.max(rev);
    });
    redraw_cells();
    render_tools();
}

fn apply_track(track: &Value) {
    if let Some(path) = track["path"].as_array() {
        let pts: Vec<(f64, f64)> = path.iter().filter_map(|s| Some((s["lat"].as_f64()?, s["lon"].as_f64()?))).collect();
        let end = path.last().and_then(|s| s["time_s"].as_f64()).unwrap_or(f64::NEG_INFINITY);
        with_app(|a| {
            let arr: js_sys::Array = pts.iter().map(|(la, lo)| JsValue::from(LatLng::new(*la, *lo))).collect();
            a.path.set_lat_lngs(&arr);
            a.path_end_s = end;
            if let Some((la, lo)) = pts.first() {
                a.place_home(*la, *lo);
            }
        });
        if let Some(last) = path.last() {
            apply_status(last);
        }
    }
    if let Some(s) = track["scanned"].as_array() {
        with_app(|a| {
            if s.len() == a.scanned.len() {
                a.scanned = s.iter().map(|x| x.as_bool().unwrap_or(false)).collect();
            }
        });
    }
}

fn apply_status(s: &Value) {
    let (Some(lat), Some(lon)) = (s["lat"].as_f64(), s["lon"].as_f64()) else { return };
    with_app(|a| {
        let here = LatLng::new(lat, lon);
        a.drone_marker.set_lat_lng(&here);
        if !a.map.has_layer(a.drone_marker.unchecked_ref()) {
            a.drone_marker.add_to(&a.map);
        }
        // A heading tick 12 m long.
        let h = s["heading_deg"].as_f64().unwrap_or(0.0).to_radians();
        let enu = a.frame.to_enu(&Wgs84::new(lat, lon, 0.0));
        let tip = a.frame.to_wgs84(&proto::Enu::new(enu.e + 12.0 * h.sin(), enu.n + 12.0 * h.cos(), 0.0));
        let arr: js_sys::Array =
            [here.clone(), LatLng::new(tip.lat_deg, tip.lon_deg)].into_iter().map(JsValue::from).collect();
        a.heading.set_lat_lngs(&arr);
        a.current_cell = s["cell"].as_u64();
        if let Some(b) = s["battery_pct"].as_u64() {
            a.link.battery = Some(b);
        }
        a.link.mode = s["mode"].as_str().map(String::from);
    });
    render_bar();
}

fn redraw_cells() {
    with_app(|a| {
        let max = a.values.iter().copied().fold(0.0f32, f32::max);
        for (i, poly) in a.cells.iter().enumerate() {
            let rel = if max > 0.0 { a.values[i] / max } else { 0.0 };
            let (fill, opacity) = style::prior_fill(rel);
            let scanned = a.scanned.get(i).copied().unwrap_or(false);
            let current = a.current_cell == Some(i as u64);
            let (colour, weight, dash) = style::cell_outline(scanned, current);
            let o = json!({"color": colour, "weight": weight, "dashArray": dash, "fill": true,
                           "fillColor": fill, "fillOpacity": opacity});
            poly.set_style(&js(&o).unchecked_into());
        }
    });
}

fn upsert_detection(d: &Value) {
    let (Some(lat), Some(lon)) = (d["lat"].as_f64(), d["lon"].as_f64()) else { return };
    let key = (d["drone"].as_u64().unwrap_or(0), d["detection"].as_u64().unwrap_or(0));
    let state = d["state"].as_str().unwrap_or("candidate");
    let conf = d["confidence"].as_f64().unwrap_or(0.0);
    let (colour, radius) = style::detection_marker(state, conf);
    let (ring, weight) = style::detection_outline(d["check"].as_str());
    let o = json!({"radius": radius, "color": ring, "weight": weight, "fillColor": colour, "fillOpacity": 0.95});
    let shown = with_app(|a| {
        if let Some((m, v)) = a.detections.get_mut(&key) {
            m.set_lat_lng(&LatLng::new(lat, lon));
            m.set_style(&js(&o).unchecked_into());
            m.set_radius(radius);
            *v = d.clone();
            return a.card == Some(key);
        }
        let m = leaflet::CircleMarker::new_with_options(&LatLng::new(lat, lon), &js(&o));
        m.add_to(&a.map);
        let click = Closure::<dyn FnMut(JsValue)>::new(move |_| open_card(key));
        Evented::on(m.unchecked_ref(), "click", click.as_ref().unchecked_ref());
        click.forget();
        a.detections.insert(key, (m, d.clone()));
        false
    });
    // Its card, open, shows the change too; not while an operator writes a note on it.
    if shown == Some(true) && !writing_note() {
        open_card(key);
    }
    render_bar();
}

/// Whether the card's note field holds text or the cursor.
fn writing_note() -> bool {
    let Some(note) = document().get_element_by_id("check-note") else { return false };
    let focused = document().active_element().is_some_and(|e| e == note);
    let text = note.dyn_into::<web_sys::HtmlInputElement>().map(|i| i.value()).unwrap_or_default();
    focused || !text.is_empty()
}

/// The card of a detection: confidence history, time, coordinates, images, export.
fn open_card(key: (u64, u64)) {
    let Some((id, operator)) = with_app(|a| (a.id, a.role == "operator")) else { return };
    spawn_local(async move {
        match call("GET", &format!("/api/missions/{id}/detections/{}/{}", key.0, key.1), None).await {
            Ok((200, d)) => {
                // getTimezoneOffset is minutes *behind* UTC.
                let east = -js_sys::Date::new_0().get_timezone_offset() as i32;
                set_html("panel", &view::card(&d, operator, east));
                show("panel", true);
                with_app(|a| a.card = Some(key));
            }
            Ok((s, v)) => toast(&format!("detection: {s} {v}")),
            Err(e) => toast(&e),
        }
    });
}

fn paint(cell: u16) {
    let changed = with_app(|a| {
        if a.role != "operator" {
            return false;
        }
        let Some((r, c)) = a.grid.row_col(CellId(cell)) else { return false };
        let k = i32::try_from(a.brush_size / 2).unwrap_or(0);
        for dr in -k..=k {
            for dc in -k..=k {
                let (rr, cc) = (i32::from(r) + dr, i32::from(c) + dc);
                if let (Ok(rr), Ok(cc)) = (u16::try_from(rr), u16::try_from(cc))
                    && let Some(id) = a.grid.cell(rr, cc)
                {
                    a.values[usize::from(id.0)] = a.brush;
                }
            }
        }
        a.dirty = true;
        true
    });
    if changed == Some(true) {
        redraw_cells();
        render_tools();
    }
}

fn render_tools() {
    let html =
        with_app(|a| view::tools(a.id, &a.role, a.brush, a.brush_size, a.dirty, a.priors_revision, &a.priors_uplink));
    if let Some(h) = html {
        set_html("tools", &h);
    }
}

fn render_bar() {
    let html = with_app(|a| {
        let contact = a.link.contact.map(|(s, at)| s + (now_ms() - at) / 1000.0);
        let count = |key: &str, value: &str| a.detections.values().filter(|(_, v)| v[key] == value).count();
        let tally = view::Tally {
            detections: a.detections.len(),
            confirmed: count("state", "confirmed"),
            found: count("check", "found"),
        };
        view::bar(
            a.link.online,
            contact,
            view::Doing {
                mode: a.link.mode.as_deref(),
                ended: a.link.ended.as_ref().map(|(label, fault)| (label.as_str(), *fault)),
            },
            a.link.battery,
            a.link.uplink_pending,
            tally,
            &a.link.unknown,
        )
    });
    if let Some(h) = html {
        set_html("bar", &h);
    }
}

/// Live events; `EventSource` reconnects by itself, and a reconnect reloads the state.
fn listen(id: i64) {
    let Ok(es) = EventSource::new("/api/events") else {
        toast("this browser has no live events; reload to update");
        return;
    };
    let was_down = Rc::new(RefCell::new(false));
    let handler = |kind: &'static str| {
        Closure::<dyn FnMut(MessageEvent)>::new(move |e: MessageEvent| {
            let Some(text) = e.data().as_string() else { return };
            let Ok(v) = serde_json::from_str::<Value>(&text) else { return };
            if v["mission"].as_i64().is_some_and(|m| m != id) {
                return;
            }
            let data = &v["data"];
            if matches!(kind, "detection" | "status" | "ended") {
                // The drone was just heard from.
                with_app(|a| a.link.contact = Some((0.0, now_ms())));
            }
            match kind {
                "detection" => {
                    let key = (data["drone"].as_u64().unwrap_or(0), data["detection"].as_u64().unwrap_or(0));
                    let before =
                        with_app(|a| a.detections.get(&key).and_then(|(_, v)| v["state"].as_str().map(String::from)));
                    if let Some(news) = view::confirmed_news(before.flatten().as_deref(), data) {
                        alert(&news);
                    }
                    upsert_detection(data)
                }
                "status" => {
                    let st = &data["status"];
                    let in_order =
                        with_app(|a| match (st["time_s"].as_f64(), st["lat"].as_f64(), st["lon"].as_f64()) {
                            (Some(t), Some(la), Some(lo)) if t > a.path_end_s => {
                                if a.path_end_s == f64::NEG_INFINITY {
                                    a.place_home(la, lo);
                                }
                                a.path.add_lat_lng(&LatLng::new(la, lo));
                                a.path_end_s = t;
                                true
                            }
                            // Another chunk of the report at the end of the path.
                            (Some(t), ..) => t == a.path_end_s,
                            _ => false,
                        });
                    // An older report must not move the drone back: the re-read path ends where it is.
                    if in_order == Some(true) {
                        apply_status(st);
                    } else {
                        reload_track(id);
                    }
                    if let Some(s) = data["scanned"].as_array() {
                        with_app(|a| {
                            if s.len() == a.scanned.len() {
                                a.scanned = s.iter().map(|x| x.as_bool().unwrap_or(false)).collect();
                            }
                        });
                    }
                    redraw_cells();
                    render_bar();
                }
                "ended" => {
                    let end = ended(data);
                    // Said once, as it happens; a fault (no frames, no autopilot) buzzes too.
                    match &end {
                        Some((label, true)) => alert(&format!("search ended: {label}")),
                        Some((label, false)) => toast(&format!("search ended: {label}")),
                        None => {}
                    }
                    with_app(|a| a.link.ended = end);
                    render_bar();
                }
                "priors" => apply_priors(data, false),
                "uplink" => {
                    with_app(|a| a.link.uplink_pending = data["pending"].as_u64().unwrap_or(0));
                    render_bar();
                }
                "link" => {
                    let drone = with_app(|a| a.drone).unwrap_or(1).to_string();
                    with_app(|a| {
                        a.link.contact = data["last_contact_s"][&drone].as_f64().map(|s| (s, now_ms()));
                        a.link.uplink_pending = data["uplink_pending"][&drone].as_u64().unwrap_or(0);
                        let mut unknown: Vec<u16> = data["unknown_drones"]
                            .as_object()
                            .map(|u| u.keys().filter_map(|d| d.parse().ok()).collect())
                            .unwrap_or_default();
                        unknown.sort_unstable();
                        a.link.unknown = unknown;
                    });
                    render_bar();
                }
                "lagged" => reload_state(id),
                _ => {}
            }
        })
    };
    for kind in ["detection", "status", "ended", "priors", "uplink", "link", "lagged"] {
        let h = handler(kind);
        let _ = es.add_event_listener_with_callback(kind, h.as_ref().unchecked_ref());
        h.forget();
    }
    let down = was_down.clone();
    let on_error = Closure::<dyn FnMut(JsValue)>::new(move |_| {
        *down.borrow_mut() = true;
        with_app(|a| a.link.online = false);
        render_bar();
    });
    es.set_onerror(Some(on_error.as_ref().unchecked_ref()));
    on_error.forget();
    let on_open = Closure::<dyn FnMut(JsValue)>::new(move |_| {
        with_app(|a| a.link.online = true);
        if std::mem::take(&mut *was_down.borrow_mut()) {
            reload_state(id);
        }
        render_bar();
    });
    es.set_onopen(Some(on_open.as_ref().unchecked_ref()));
    on_open.forget();
    std::mem::forget(es);
}

fn reload_state(id: i64) {
    spawn_local(async move {
        let (Ok((_, full)), Ok((_, dets)), Ok((_, track))) = (
            call("GET", &format!("/api/missions/{id}"), None).await,
            call("GET", &format!("/api/missions/{id}/detections"), None).await,
            call("GET", &format!("/api/missions/{id}/track"), None).await,
        ) else {
            return;
        };
        let role = with_app(|a| a.role.clone()).unwrap_or_default();
        save_offline(&full, &dets, &track, &role);
        apply_snapshot(&full, &dets, &track);
    });
}

fn reload_track(id: i64) {
    spawn_local(async move {
        if let Ok((200, track)) = call("GET", &format!("/api/missions/{id}/track"), None).await {
            apply_track(&track);
            redraw_cells();
        }
    });
}

fn install_click_handler() {
    let click = Closure::<dyn FnMut(web_sys::Event)>::new(|e: web_sys::Event| {
        let Some(t) = e.target().and_then(|t| t.dyn_into::<web_sys::Element>().ok()) else { return };
        let Ok(Some(btn)) = t.closest("[data-action]") else { return };
        let action = btn.get_attribute("data-action").unwrap_or_default();
        act(&action);
    });
    let _ = document().add_event_listener_with_callback("click", click.as_ref().unchecked_ref());
    click.forget();
}

fn confirm(q: &str) -> bool {
    web_sys::window().and_then(|w| w.confirm_with_message(q).ok()).unwrap_or(false)
}

fn act(action: &str) {
    let Some(id) = with_app(|a| a.id) else { return };
    if let Some(v) = action.strip_prefix("brush:") {
        with_app(|a| a.brush = v.parse().unwrap_or(1.0));
        render_tools();
    } else if let Some(v) = action.strip_prefix("size:") {
        with_app(|a| a.brush_size = v.parse().unwrap_or(1));
        render_tools();
    } else if action == "close" {
        show("panel", false);
        with_app(|a| a.card = None);
    } else if action == "send-priors" {
        let values = with_app(|a| a.values.clone()).unwrap_or_default();
        spawn_local(async move {
            match call("PUT", &format!("/api/missions/{id}/priors"), Some(json!({ "values": values }))).await {
                Ok((202, p)) => {
                    with_app(|a| a.dirty = false);
                    apply_priors(&p, true);
                    toast(&format!("priors revision {} queued for the drone", p["revision"]));
                }
                Ok((s, v)) => toast(&format!("priors refused ({s}): {}", v.as_str().unwrap_or(""))),
                Err(e) => toast(&e),
            }
        });
    } else if let Some(c) = action.strip_prefix("cmd:") {
        let (label, body) = match c {
            "pause" => ("Pause the search? The drone holds its position.", json!("pause")),
            "resume" => ("Resume the search?", json!("resume")),
            "return_home" => ("End the search and fly the drone home?", json!("return_home")),
            _ => return,
        };
        if !confirm(label) {
            return;
        }
        spawn_local(async move {
            match call("POST", &format!("/api/missions/{id}/commands"), Some(body)).await {
                Ok((202, v)) => toast(&format!("command {} queued for the drone", v["command"])),
                Ok((s, v)) => toast(&format!("command refused ({s}): {}", v.as_str().unwrap_or(""))),
                Err(e) => toast(&e),
            }
        });
    } else if let Some(c) = action.strip_prefix("check:") {
        let mut parts = c.splitn(3, ':');
        let (Some(Ok(drone)), Some(Ok(det)), Some(outcome)) =
            (parts.next().map(str::parse::<u64>), parts.next().map(str::parse::<u64>), parts.next())
        else {
            return;
        };
        let note = document()
            .get_element_by_id("check-note")
            .and_then(|e| e.dyn_into::<web_sys::HtmlInputElement>().ok())
            .map(|i| i.value())
            .unwrap_or_default();
        let body = json!({"outcome": outcome, "note": note});
        spawn_local(async move {
            match call("POST", &format!("/api/missions/{id}/detections/{drone}/{det}/checks"), Some(body)).await {
                Ok((201, v)) => {
                    toast(view::outcome(v["outcome"].as_str().unwrap_or("")));
                    open_card((drone, det));
                }
                Ok((s, v)) => toast(&format!("check refused ({s}): {}", v.as_str().unwrap_or(""))),
                Err(e) => toast(&e),
            }
        });
    } else if action == "share" {
        spawn_local(async move {
            match call("POST", &format!("/api/missions/{id}/share"), Some(json!({"hours": 24}))).await {
                Ok((201, v)) => {
                    set_html("panel", &view::share(&v));
                    show("panel", true);
                    with_app(|a| a.card = None);
                }
                Ok((s, v)) => toast(&format!("share link refused ({s}): {}", v.as_str().unwrap_or(""))),
                Err(e) => toast(&e),
            }
        });
    } else if let Some(text) = action.strip_prefix("copy:") {
        if let Some(w) = web_sys::window() {
            let _ = w.navigator().clipboard().write_text(text);
            toast("copied");
        }
    } else if action == "logout" {
        spawn_local(async {
            let _ = call("POST", "/api/logout", None).await;
            if let Some(w) = web_sys::window() {
                let _ = w.location().reload();
            }
        });
    }
}

fn install_forms() {
    // Login.
    if let Some(form) = document().get_element_by_id("login-form") {
        let submit = Closure::<dyn FnMut(web_sys::Event)>::new(|e: web_sys::Event| {
            e.prevent_default();
            let value = |id: &str| {
                document()
                    .get_element_by_id(id)
                    .and_then(|e| e.dyn_into::<web_sys::HtmlInputElement>().ok())
                    .map(|i| i.value())
                    .unwrap_or_default()
            };
            let (name, password) = (value("login-name"), value("login-password"));
            spawn_local(async move {
                match call("POST", "/api/login", Some(json!({"name": name, "password": password}))).await {
                    Ok((200, _)) => {
                        if let Some(w) = web_sys::window() {
                            let _ = w.location().reload();
                        }
                    }
                    Ok((429, _)) => toast("too many failed logins: wait a minute"),
                    Ok(_) => toast("wrong name or password"),
                    Err(e) => toast(&e),
                }
            });
        });
        let _ = form.add_event_listener_with_callback("submit", submit.as_ref().unchecked_ref());
        submit.forget();
    }
    // GeoJSON import of search segments.
    let change = Closure::<dyn FnMut(web_sys::Event)>::new(|e: web_sys::Event| {
        let Some(input) = e.target().and_then(|t| t.dyn_into::<web_sys::HtmlInputElement>().ok()) else { return };
        if input.id() != "import-geojson" {
            return;
        }
        let Some(file) = input.files().and_then(|f| f.get(0)) else { return };
        let Some(id) = with_app(|a| a.id) else { return };
        spawn_local(async move {
            let Ok(text) = JsFuture::from(file.text()).await else { return toast("cannot read the file") };
            let Ok(g) = serde_json::from_str::<Value>(&text.as_string().unwrap_or_default()) else {
                return toast("the file is not JSON");
            };
            match call("PUT", &format!("/api/missions/{id}/priors"), Some(json!({ "geojson": g }))).await {
                Ok((202, p)) => {
                    with_app(|a| a.dirty = false);
                    apply_priors(&p, true);
                    toast(&format!("segments imported as priors revision {}", p["revision"]));
                }
                Ok((s, v)) => toast(&format!("import refused ({s}): {}", v.as_str().unwrap_or(""))),
                Err(e) => toast(&e),
            }
        });
    });
    let _ = document().add_event_listener_with_callback("change", change.as_ref().unchecked_ref());
    change.forget();
}
