//! The REST API of missions: grid and priors (operators edit; a new revision goes up to the
//! drone), detections with their looks and images, the drone's path and coverage, commands,
//! share links, exports, and live events. JSON throughout, types from `proto` and
//! [`crate::store`]; documented in `openapi.json`.

use crate::link::{LinkState, UplinkState};
use crate::server::{Access, AppState, Event, SHARE_COOKIE, access, internal, operator, unauthorised};
use crate::store::{DetectionRow, Mission, Outcome, PriorsRow, StoreError};
use axum::Router;
use axum::extract::{Path, State};
use axum::http::{HeaderMap, StatusCode, header};
use axum::response::sse::{KeepAlive, Sse};
use axum::response::{IntoResponse, Json, Redirect, Response};
use axum::routing::{delete, get, post};
use proto::wire::{Kind, Message};
use proto::{CellPriors, DroneId, Enu, MissionCommand, MissionFrame};
use serde::Deserialize;
use serde_json::{Value, json};
use std::sync::Arc;

/// Share links last at most this long (they also end with the mission).
const SHARE_TTL_MAX_S: f64 = 7.0 * 86_400.0;

pub(crate) fn routes() -> Router<Arc<AppState>> {
    Router::new()
        .route("/api/openapi.json", get(openapi))
        .route("/api/events", get(events))
        .route("/api/missions", get(missions).post(create_mission))
        .route("/api/missions/{id}", get(mission))
        .route("/api/missions/{id}/close", post(close_mission))
        .route("/api/missions/{id}/priors", get(priors).put(put_priors))
        .route("/api/missions/{id}/detections", get(detections))
        .route("/api/missions/{id}/detections/{drone}/{detection}", get(detection))
        .route("/api/missions/{id}/detections/{drone}/{detection}/checks", post(add_check))
        .route("/api/missions/{id}/detections/{drone}/{detection}/thumbnail.png", get(thumbnail))
        .route("/api/missions/{id}/detections/{drone}/{detection}/waypoint.gpx", get(waypoint))
        .route("/api/missions/{id}/detections/{drone}/{detection}/original.png", get(original))
        .route("/api/missions/{id}/detections/{drone}/{detection}/enhanced.png", get(enhanced))
        .route("/api/missions/{id}/track", get(track))
        .route("/api/missions/{id}/commands", get(commands).post(send_command))
        .route("/api/missions/{id}/share", get(shares).post(create_share))
        .route("/api/missions/{id}/share/{share}", delete(revoke_share))
        .route("/api/missions/{id}/{file}", get(export))
        .route("/s/{token}", get(open_share))
        .route("/tiles/{z}/{x}/{y}", get(crate::tiles::tile))
}

fn bad_request(msg: impl Into<String>) -> Response {
    (StatusCode::BAD_REQUEST, msg.into()).into_response()
}

fn not_found(what: &str) -> Response {
    (StatusCode::NOT_FOUND, format!("no such {what}")).into_response()
}

pub(crate) fn store_error(e: StoreError) -> Response {
    match e {
        StoreError::User(m) => bad_request(m),
        StoreError::Conflict(m) => (StatusCode::CONFLICT, m).into_response(),
        e => internal(e),
    }
}

/// A JSON body, or the 4xx that says what was expected (`what`) and why this is not it.
fn json_body<T>(body: Result<Json<T>, axum::extract::rejection::JsonRejection>, what: &str) -> Result<T, Response> {
    body.map(|Json(t)| t).map_err(|e| (e.status(), format!("{what}: {e}")).into_response())
}

/// The mission, if the caller may read it (404 either way otherwise: a share link does not
/// reveal which other missions exist).
fn readable(st: &AppState, headers: &HeaderMap, id: i64) -> Result<(Access, Mission), Response> {
    let a = access(st, headers)?;
    if !a.can_read(id) {
        return Err(not_found("mission"));
    }
    match st.link.lock().expect("link").store.mission(id) {
        Ok(Some(m)) => Ok((a, m)),
        Ok(None) => Err(not_found("mission")),
        Err(e) => Err(internal(e)),
    }
}

fn writable(st: &AppState, headers: &HeaderMap, id: i64) -> Result<(String, Mission), Response> {
    let name = operator(st, headers)?;
    let (_, m) = readable(st, headers, id)?;
    if m.closed_at.is_some() {
        return Err((StatusCode::CONFLICT, "the mission is closed").into_response());
    }
    Ok((name, m))
}

/// A detection with its WGS84 position.
pub(crate) fn detection_json(m: &Mission, d: &DetectionRow) -> Value {
    let w = MissionFrame::new(m.origin).to_wgs84(&Enu::new(d.east, d.north, d.up));
    let mut v = serde_json::to_value(d).unwrap_or_default();
    v["lat"] = json!(w.lat_deg);
    v["lon"] = json!(w.lon_deg);
    v["alt"] = json!(w.alt_m);
    v
}

fn priors_json(link: &LinkState, m: &Mission, p: &PriorsRow) -> Value {
    // A superseded revision's unacknowledged chunks were dropped from the uplink.
    let state = if p.superseded && !p.uplink_seqs.is_empty() {
        UplinkState::Superseded
    } else {
        link.uplink_state(DroneId(m.drone), &p.uplink_seqs)
    };
    json!({
        "revision": p.revision,
        "values": p.values,
        "author": p.author,
        "created_at": p.created_at,
        "uplink": state,
    })
}

/// The live events a committed downlink message causes.
pub(crate) fn events_for(
    link: &LinkState,
    drone: DroneId,
    m: &Message,
    settled: usize,
) -> Result<Vec<Event>, StoreError> {
    let Some(id) = link.store.mission_of_drone(drone)? else { return Ok(Vec::new()) };
    let Some(mission) = link.store.mission(id)? else { return Ok(Vec::new()) };
    let mut out = Vec::new();
    match m {
        // Evidence fragments make no event each: the detection is announced again once its
        // bundle is enhanced (`enhanced_events`).
        Message::Alert(_) | Message::AlertThumb(_) => {
            let det = match m {
                Message::Alert(a) => a.info().detection.0,
                Message::AlertThumb(t) => t.detection,
                _ => unreachable!("matched above"),
            };
            if let Some(d) = link.store.detection(drone.0, det)? {
                out.push(Event { mission: Some(id), kind: "detection", data: detection_json(&mission, &d) });
            }
        }
        Message::Status(_) => {
            if let Some((last, scanned)) = link.store.latest_status(drone.0, mission.grid.cell_count())? {
                out.push(Event {
                    mission: Some(id),
                    kind: "status",
                    data: json!({ "status": status_json(&mission, &last), "scanned": scanned }),
                });
            }
        }
        Message::Ended(_) => {
            if let Some(e) = link.store.latest_end(drone.0)? {
                out.push(Event { mission: Some(id), kind: "ended", data: end_json(&e) });
            }
        }
        Message::Ack(_) if settled > 0 => {
            let current = link.store.priors_history(id)?.pop();
            if let Some(p) = current {
                out.push(Event { mission: Some(id), kind: "priors", data: priors_json(link, &mission, &p) });
            }
            out.push(Event {
                mission: Some(id),
                kind: "uplink",
                data: json!({ "pending": link.uplink_pending(drone) }),
            });
        }
        _ => {}
    }
    Ok(out)
}

/// The events of a finished enhancement: the detection, now with its enhanced image.
pub(crate) fn enhanced_events(link: &LinkState, drone: DroneId, det: u16) -> Vec<Event> {
    let build = || -> Result<Option<Event>, StoreError> {
        let Some(id) = link.store.mission_of_drone(drone)? else { return Ok(None) };
        let Some(m) = link.store.mission(id)? else { return Ok(None) };
        let d = link.store.detection(drone.0, det)?;
        Ok(d.map(|d| Event { mission: Some(id), kind: "detection", data: detection_json(&m, &d) }))
    };
    match build() {
        Ok(e) => e.into_iter().collect(),
        Err(e) => {
            tracing::warn!("events: {e}");
            Vec::new()
        }
    }
}

/// A search's end for the map: the reason as the wire names it, in words, and whether it was a
/// fault (the drone comes home for want of frames or of its autopilot, not for its task).
fn end_json(e: &crate::store::EndRow) -> Value {
    json!({ "time_s": e.time_s, "reason": e.reason, "label": e.reason.label(), "fault": e.reason.is_fault() })
}

fn status_json(m: &Mission, s: &crate::store::StatusRow) -> Value {
    let w = MissionFrame::new(m.origin).to_wgs84(&Enu::new(s.east, s.north, s.up));
    let mut v = serde_json::to_value(s).unwrap_or_default();
    v["lat"] = json!(w.lat_deg);
    v["lon"] = json!(w.lon_deg);
    v
}

async fn openapi() -> Response {
    ([(header::CONTENT_TYPE, "application/json")], include_str!("../openapi.json")).into_response()
}

async fn missions(State(st): State<Arc<AppState>>, headers: HeaderMap) -> Response {
    let a = match access(&st, &headers) {
        Ok(a) => a,
        Err(r) => return r,
    };
    match st.link.lock().expect("link").store.missions() {
        Ok(ms) => Json(ms.into_iter().filter(|m| a.can_read(m.id)).collect::<Vec<_>>()).into_response(),
        Err(e) => internal(e),
    }
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct NewMission {
    name: String,
    #[serde(default = "one")]
    drone: u16,
    origin: proto::Wgs84,
    grid: proto::GridSpec,
    #[serde(default = "adaptive")]
    mode: proto::SearchMode,
}

fn one() -> u16 {
    1
}

fn adaptive() -> proto::SearchMode {
    proto::SearchMode::Adaptive
}

async fn create_mission(
    State(st): State<Arc<AppState>>,
    headers: HeaderMap,
    body: Result<Json<NewMission>, axum::extract::rejection::JsonRejection>,
) -> Response {
    if let Err(r) = operator(&st, &headers) {
        return r;
    }
    let n = match json_body(body, "not a mission") {
        Ok(b) => b,
        Err(r) => return r,
    };
    let made = st.link.lock().expect("link").store.create_mission(&n.name, n.drone, n.origin, n.grid, n.mode);
    match made {
        Ok(m) => {
            st.publish(Some(m.id), "mission", serde_json::to_value(&m).unwrap_or_default());
            (StatusCode::CREATED, Json(m)).into_response()
        }
        Err(e) => store_error(e),
    }
}

async fn mission(State(st): State<Arc<AppState>>, headers: HeaderMap, Path(id): Path<i64>) -> Response {
    let (a, m) = match readable(&st, &headers, id) {
        Ok(x) => x,
        Err(r) => return r,
    };
    let link = st.link.lock().expect("link");
    let build = || -> Result<Value, StoreError> {
        let priors = link.store.priors_history(id)?.pop();
        let (path, scanned) = link.store.track(m.drone, m.grid.cell_count())?;
        let detections = link.store.detections(Some(m.drone))?.len();
        let stats = link.stats(st.now())?;
        Ok(json!({
            "mission": m,
            "access": match &a { Access::User { role, .. } => json!(role), Access::Share { .. } => json!("share") },
            "priors": priors.map(|p| priors_json(&link, &m, &p)),
            "scanned": scanned,
            "status": path.last().map(|s| status_json(&m, s)),
            "ended": link.store.latest_end(m.drone)?.map(|e| end_json(&e)),
            "detections": detections,
            "link": {
                "last_contact_s": stats.last_contact_s.get(&m.drone),
                "uplink_pending": link.uplink_pending(DroneId(m.drone)),
            },
            "online_tiles": st.online_tiles.as_ref().map(|(url, attribution)| json!({"url": url, "attribution": attribution})),
        }))
    };
    match build() {
        Ok(v) => Json(v).into_response(),
        Err(e) => internal(e),
    }
}

async fn close_mission(State(st): State<Arc<AppState>>, headers: HeaderMap, Path(id): Path<i64>) -> Response {
    if let Err(r) = writable(&st, &headers, id) {
        return r;
    }
    match st.link.lock().expect("link").store.close_mission(id) {
        Ok(_) => {
            st.publish(Some(id), "mission", json!({ "id": id, "closed": true }));
            StatusCode::NO_CONTENT.into_response()
        }
        Err(e) => internal(e),
    }
}

async fn priors(State(st): State<Arc<AppState>>, headers: HeaderMap, Path(id): Path<i64>) -> Response {
    let (_, m) = match readable(&st, &headers, id) {
        Ok(x) => x,
        Err(r) => return r,
    };
    let link = st.link.lock().expect("link");
    match link.store.priors_history(id) {
        Ok(h) => {
            let history: Vec<Value> = h.iter().map(|p| priors_json(&link, &m, p)).collect();
            Json(json!({ "grid": m.grid, "current": history.last(), "history": history })).into_response()
        }
        Err(e) => internal(e),
    }
}

/// Cell values from the brush, or GeoJSON polygons (search segments) to rasterise.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct PutPriors {
    /// One weight per cell in cell-id order (row 0 is the south edge), 0..1 from the brush.
    #[serde(default)]
    values: Option<Vec<f32>>,
    #[serde(default)]
    geojson: Option<Value>,
    /// The polygons' probability property (default `probability`).
    #[serde(default)]
    property: Option<String>,
}

/// A new priors revision: stored, and queued for the drone (older unacknowledged revisions are
/// dropped from the uplink: the drone keeps only the newest anyway).
async fn put_priors(
    State(st): State<Arc<AppState>>,
    headers: HeaderMap,
    Path(id): Path<i64>,
    body: Result<Json<PutPriors>, axum::extract::rejection::JsonRejection>,
) -> Response {
    let (name, m) = match writable(&st, &headers, id) {
        Ok(x) => x,
        Err(r) => return r,
    };
    let body = match json_body(body, r#"priors must be {"values": [..]} or {"geojson": ..}"#) {
        Ok(b) => b,
        Err(r) => return r,
    };
    let values = match (body.values, body.geojson) {
        (Some(v), None) => v,
        (None, Some(g)) => {
            match crate::priors::rasterise(&g, body.property.as_deref().unwrap_or("probability"), &m.grid, m.origin) {
                Ok(v) => v,
                Err(e) => return bad_request(format!("GeoJSON priors: {e}")),
            }
        }
        _ => return bad_request("priors need exactly one of values and geojson"),
    };
    let mut link = st.link.lock().expect("link");
    let result = (|| -> Result<Value, Response> {
        let revision = link.store.next_priors_revision(id).map_err(internal)?;
        let p = CellPriors::new(m.grid, revision, values.clone()).map_err(|e| bad_request(e.to_string()))?;
        let chunks = proto::wire::priors::split(&p).map_err(|e| bad_request(e.to_string()))?;
        let drone = DroneId(m.drone);
        link.drop_uplink(drone, Kind::Priors).map_err(internal)?;
        let mut seqs = Vec::new();
        for c in chunks {
            seqs.push(link.queue(drone, &Message::Priors(c)).map_err(internal)?);
        }
        let row = PriorsRow {
            revision,
            values,
            author: name,
            created_at: crate::server::unix_now(),
            uplink_seqs: seqs,
            superseded: false,
        };
        link.store.add_priors(id, &row).map_err(internal)?;
        Ok(priors_json(&link, &m, &row))
    })();
    drop(link);
    match result {
        Ok(v) => {
            st.publish(Some(id), "priors", v.clone());
            (StatusCode::ACCEPTED, Json(v)).into_response()
        }
        Err(r) => r,
    }
}

async fn detections(State(st): State<Arc<AppState>>, headers: HeaderMap, Path(id): Path<i64>) -> Response {
    let (_, m) = match readable(&st, &headers, id) {
        Ok(x) => x,
        Err(r) => return r,
    };
    match st.link.lock().expect("link").store.detections(Some(m.drone)) {
        Ok(d) => Json(d.iter().map(|d| detection_json(&m, d)).collect::<Vec<_>>()).into_response(),
        Err(e) => internal(e),
    }
}

fn find_detection(st: &AppState, m: &Mission, drone: u16, det: u16) -> Result<DetectionRow, Response> {
    if drone != m.drone {
        return Err(not_found("detection"));
    }
    match st.link.lock().expect("link").store.detection(drone, det) {
        Ok(d) => d.ok_or_else(|| not_found("detection")),
        Err(e) => Err(internal(e)),
    }
}

async fn detection(
    State(st): State<Arc<AppState>>,
    headers: HeaderMap,
    Path((id, drone, det)): Path<(i64, u16, u16)>,
) -> Response {
    let (_, m) = match readable(&st, &headers, id) {
        Ok(x) => x,
        Err(r) => return r,
    };
    let d = match find_detection(&st, &m, drone, det) {
        Ok(d) => d,
        Err(r) => return r,
    };
    let read = {
        let link = st.link.lock().expect("link");
        link.store.samples(drone, det).and_then(|s| Ok((s, link.store.field_checks(drone, det)?)))
    };
    match read {
        Ok((samples, checks)) => {
            let mut v = detection_json(&m, &d);
            v["samples"] = json!(samples);
            v["checks"] = json!(checks);
            let base = format!("/api/missions/{id}/detections/{drone}/{det}");
            v["thumbnail_url"] = json!(samples.iter().any(|s| s.thumbnail).then(|| format!("{base}/thumbnail.png")));
            v["waypoint_url"] = json!(format!("{base}/waypoint.gpx"));
            let enhanced = st.link.lock().expect("link").store.enhanced(drone, det);
            match enhanced {
                Ok(Some((sample, b, a, report))) if !b.is_empty() && !a.is_empty() => {
                    v["enhanced"] = json!({
                        "sample": sample,
                        "original_url": format!("{base}/original.png"),
                        "enhanced_url": format!("{base}/enhanced.png"),
                        "report": report,
                    });
                }
                Ok(Some((_, _, _, report))) => v["enhanced"] = json!({ "report": report }),
                Ok(None) => v["enhanced"] = Value::Null,
                Err(e) => return internal(e),
            }
            Json(v).into_response()
        }
        Err(e) => internal(e),
    }
}

async fn thumbnail(
    State(st): State<Arc<AppState>>,
    headers: HeaderMap,
    Path((id, drone, det)): Path<(i64, u16, u16)>,
) -> Response {
    let (_, m) = match readable(&st, &headers, id) {
        Ok(x) => x,
        Err(r) => return r,
    };
    if drone != m.drone {
        return not_found("detection");
    }
    let t = st.link.lock().expect("link").store.thumbnail(drone, det);
    let t = match t {
        Ok(Some(t)) => t,
        Ok(None) => return not_found("thumbnail"),
        Err(e) => return internal(e),
    };
    let Some(values) = t.values() else { return internal("a stored thumbnail is short") };
    let span = (t.hi - t.lo).max(1e-9);
    let px: Vec<u8> = values.iter().map(|v| (((v - t.lo) / span).clamp(0.0, 1.0) * 255.0).round() as u8).collect();
    let Some(img) = image::GrayImage::from_raw(u32::from(t.width), u32::from(t.height), px) else {
        return internal("thumbnail size");
    };
    let mut png = std::io::Cursor::new(Vec::new());
    if let Err(e) = img.write_to(&mut png, image::ImageFormat::Png) {
        return internal(e);
    }
    ([(header::CONTENT_TYPE, "image/png")], png.into_inner()).into_response()
}

async fn enhanced_png(st: &AppState, headers: &HeaderMap, id: i64, drone: u16, det: u16, after: bool) -> Response {
    let m = match readable(st, headers, id) {
        Ok((_, m)) => m,
        Err(r) => return r,
    };
    if drone != m.drone {
        return not_found("detection");
    }
    let e = st.link.lock().expect("link").store.enhanced(drone, det);
    match e {
        Ok(Some((_, b, a, _))) => {
            let png = if after { a } else { b };
            if png.is_empty() {
                return not_found("enhanced image (enhancement failed; see the detection's report)");
            }
            ([(header::CONTENT_TYPE, "image/png")], png).into_response()
        }
        Ok(None) => not_found("enhanced image (not yet: it follows the evidence)"),
        Err(e) => internal(e),
    }
}

async fn original(
    State(st): State<Arc<AppState>>,
    headers: HeaderMap,
    Path((id, drone, det)): Path<(i64, u16, u16)>,
) -> Response {
    enhanced_png(&st, &headers, id, drone, det, false).await
}

async fn enhanced(
    State(st): State<Arc<AppState>>,
    headers: HeaderMap,
    Path((id, drone, det)): Path<(i64, u16, u16)>,
) -> Response {
    enhanced_png(&st, &headers, id, drone, det, true).await
}

async fn waypoint(
    State(st): State<Arc<AppState>>,
    headers: HeaderMap,
    Path((id, drone, det)): Path<(i64, u16, u16)>,
) -> Response {
    let (_, m) = match readable(&st, &headers, id) {
        Ok(x) => x,
        Err(r) => return r,
    };
    match find_detection(&st, &m, drone, det) {
        Ok(d) => {
            let body = crate::export::gpx(&m, &[d], &[]);
            let name = format!("attachment; filename=\"finding-{id}-{drone}-{det}.gpx\"");
            ([(header::CONTENT_TYPE, "application/gpx+xml".to_string()), (header::CONTENT_DISPOSITION, name)], body)
                .into_response()
        }
        Err(r) => r,
    }
}

async fn track(State(st): State<Arc<AppState>>, headers: HeaderMap, Path(id): Path<i64>) -> Response {
    let (_, m) = match readable(&st, &headers, id) {
        Ok(x) => x,
        Err(r) => return r,
    };
    match st.link.lock().expect("link").store.track(m.drone, m.grid.cell_count()) {
        Ok((path, scanned)) => {
            let path: Vec<Value> = path.iter().map(|s| status_json(&m, s)).collect();
            Json(json!({ "path": path, "scanned": scanned })).into_response()
        }
        Err(e) => internal(e),
    }
}

async fn commands(State(st): State<Arc<AppState>>, headers: HeaderMap, Path(id): Path<i64>) -> Response {
    let (_, m) = match readable(&st, &headers, id) {
        Ok(x) => x,
        Err(r) => return r,
    };
    let link = st.link.lock().expect("link");
    match link.store.commands(id) {
        Ok(cs) => {
            let v: Vec<Value> = cs
                .iter()
                .map(|c| {
                    let mut v = serde_json::to_value(c).unwrap_or_default();
                    v["uplink"] = json!(link.uplink_state(DroneId(m.drone), &[c.seq]));
                    v
                })
                .collect();
            Json(v).into_response()
        }
        Err(e) => internal(e),
    }
}

async fn send_command(
    State(st): State<Arc<AppState>>,
    headers: HeaderMap,
    Path(id): Path<i64>,
    body: Result<Json<MissionCommand>, axum::extract::rejection::JsonRejection>,
) -> Response {
    let (name, m) = match writable(&st, &headers, id) {
        Ok(x) => x,
        Err(r) => return r,
    };
    let c = match json_body(body, r#"not a command ("pause", "resume", "return_home", ...)"#) {
        Ok(b) => b,
        Err(r) => return r,
    };
    let mut link = st.link.lock().expect("link");
    let r = link.queue(DroneId(m.drone), &Message::Command(c)).and_then(|seq| {
        let cid = link.store.add_command(id, &c, &name, seq)?;
        Ok(json!({ "id": cid, "command": c, "seq": seq, "author": name, "uplink": link.uplink_state(DroneId(m.drone), &[seq]) }))
    });
    drop(link);
    match r {
        Ok(v) => {
            st.publish(Some(id), "command", v.clone());
            (StatusCode::ACCEPTED, Json(v)).into_response()
        }
        Err(e) => store_error(e),
    }
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct NewCheck {
    outcome: Outcome,
    #[serde(default)]
    note: String,
}

/// An operator logs what a field team found at a detection; everyone's map hears of it.
async fn add_check(
    State(st): State<Arc<AppState>>,
    headers: HeaderMap,
    Path((id, drone, det)): Path<(i64, u16, u16)>,
    body: Result<Json<NewCheck>, axum::extract::rejection::JsonRejection>,
) -> Response {
    let (name, m) = match writable(&st, &headers, id) {
        Ok(x) => x,
        Err(r) => return r,
    };
    let c =
        match json_body(body, r#"not a field check ({"outcome": "dispatched" | "found" | "not_found", "note": ..})"#) {
            Ok(b) => b,
            Err(r) => return r,
        };
    if let Err(r) = find_detection(&st, &m, drone, det) {
        return r;
    }
    let link = st.link.lock().expect("link");
    let r = link.store.add_field_check(drone, det, c.outcome, &c.note, &name).and_then(|check| {
        let d = link.store.detection(drone, det)?.ok_or_else(|| StoreError::Internal("the detection went".into()))?;
        Ok((check, detection_json(&m, &d)))
    });
    drop(link);
    match r {
        Ok((check, d)) => {
            st.publish(Some(id), "detection", d);
            (StatusCode::CREATED, Json(check)).into_response()
        }
        Err(e) => store_error(e),
    }
}

async fn shares(State(st): State<Arc<AppState>>, headers: HeaderMap, Path(id): Path<i64>) -> Response {
    if let Err(r) = operator(&st, &headers) {
        return r;
    }
    match st.link.lock().expect("link").store.shares(id) {
        Ok(s) => Json(s).into_response(),
        Err(e) => internal(e),
    }
}

#[derive(Deserialize, Default)]
#[serde(deny_unknown_fields)]
struct NewShare {
    /// Hours the link is valid (default 24, at most a week).
    #[serde(default)]
    hours: Option<f64>,
}

async fn create_share(
    State(st): State<Arc<AppState>>,
    headers: HeaderMap,
    Path(id): Path<i64>,
    body: Option<Json<NewShare>>,
) -> Response {
    let (name, _) = match writable(&st, &headers, id) {
        Ok(x) => x,
        Err(r) => return r,
    };
    let hours = body.and_then(|b| b.0.hours).unwrap_or(24.0);
    if !(hours.is_finite() && hours > 0.0) {
        return bad_request("hours must be > 0");
    }
    let ttl = (hours * 3600.0).min(SHARE_TTL_MAX_S);
    let made = st.link.lock().expect("link").store.create_share(id, &name, ttl);
    let (sid, token) = match made {
        Ok(x) => x,
        Err(e) => return internal(e),
    };
    // The URL the operator's own browser reached us at is the one the team's phones can reach.
    let host = headers.get(header::HOST).and_then(|h| h.to_str().ok()).unwrap_or("localhost");
    let url = format!("http://{host}/s/{token}");
    let qr = match qrcode::QrCode::new(url.as_bytes()) {
        Ok(q) => q.render::<qrcode::render::svg::Color>().min_dimensions(200, 200).build(),
        Err(e) => return internal(e),
    };
    (
        StatusCode::CREATED,
        Json(json!({ "id": sid, "url": url, "expires_at": crate::server::unix_now() + ttl, "qr_svg": qr })),
    )
        .into_response()
}

async fn revoke_share(
    State(st): State<Arc<AppState>>,
    headers: HeaderMap,
    Path((id, share)): Path<(i64, i64)>,
) -> Response {
    if let Err(r) = operator(&st, &headers) {
        return r;
    }
    match st.link.lock().expect("link").store.revoke_share(id, share) {
        Ok(true) => StatusCode::NO_CONTENT.into_response(),
        Ok(false) => not_found("share link"),
        Err(e) => internal(e),
    }
}

/// A share link: sets the read-only cookie and opens the map on its mission.
async fn open_share(State(st): State<Arc<AppState>>, Path(token): Path<String>) -> Response {
    let valid = st.link.lock().expect("link").store.share(&token);
    match valid {
        Ok(Some(mission)) => {
            let cookie = format!(
                "{SHARE_COOKIE}={token}; HttpOnly; SameSite=Strict; Path=/; Max-Age={}",
                SHARE_TTL_MAX_S as u64
            );
            ([(header::SET_COOKIE, cookie)], Redirect::to(&format!("/?mission={mission}"))).into_response()
        }
        Ok(None) => (StatusCode::NOT_FOUND, "this link has expired or was revoked; ask the operator for a new one")
            .into_response(),
        Err(e) => internal(e),
    }
}

async fn export(
    State(st): State<Arc<AppState>>,
    headers: HeaderMap,
    Path((id, file)): Path<(i64, String)>,
) -> Response {
    let (_, m) = match readable(&st, &headers, id) {
        Ok(x) => x,
        Err(r) => return r,
    };
    let data = {
        let link = st.link.lock().expect("link");
        link.store.detections(Some(m.drone)).and_then(|d| Ok((d, link.store.track(m.drone, m.grid.cell_count())?.0)))
    };
    let (dets, path) = match data {
        Ok(x) => x,
        Err(e) => return internal(e),
    };
    let (mime, body) = match file.as_str() {
        "export.geojson" => ("application/geo+json", crate::export::geojson(&m, &dets, &path)),
        "export.kml" => ("application/vnd.google-earth.kml+xml", crate::export::kml(&m, &dets, &path)),
        "export.gpx" => ("application/gpx+xml", crate::export::gpx(&m, &dets, &path)),
        _ => return not_found("route"),
    };
    let name = format!("attachment; filename=\"mission-{id}.{}\"", file.trim_start_matches("export."));
    ([(header::CONTENT_TYPE, mime.to_string()), (header::CONTENT_DISPOSITION, name)], body).into_response()
}

/// Server-sent events: every change the caller may see, as `event: <kind>` with JSON data.
async fn events(State(st): State<Arc<AppState>>, headers: HeaderMap) -> Response {
    let a = match access(&st, &headers) {
        Ok(a) => a,
        Err(_) => return unauthorised(),
    };
    let rx = st.events.subscribe();
    let stopping = st.stopping.subscribe();
    let stream = futures_util::stream::unfold((rx, stopping, a), |(mut rx, mut stopping, a)| async move {
        loop {
            if *stopping.borrow() {
                return None;
            }
            let got = tokio::select! {
                r = rx.recv() => r,
                _ = stopping.changed() => return None,
            };
            match got {
                Ok(e) if e.mission.is_none_or(|m| a.can_read(m)) => {
                    let ev = axum::response::sse::Event::default()
                        .event(e.kind)
                        .json_data(json!({ "mission": e.mission, "data": e.data }));
                    return Some((ev, (rx, stopping, a)));
                }
                Ok(_) => continue,
                // A slow browser missed events: tell it to reload its state.
                Err(tokio::sync::broadcast::error::RecvError::Lagged(n)) => {
                    let ev = axum::response::sse::Event::default().event("lagged").json_data(json!({ "missed": n }));
                    return Some((ev, (rx, stopping, a)));
                }
                Err(tokio::sync::broadcast::error::RecvError::Closed) => return None,
            }
        }
    });
    Sse::new(stream).keep_alive(KeepAlive::default()).into_response()
}
