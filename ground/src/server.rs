//! The ground server (axum + tokio): link transports in (UDP, RockBLOCK webhook), acks and the
//! operator's uplink out over the route each drone last used (UDP reply, RockBLOCK
//! mobile-terminated API), logins, and the REST API of [`crate::api`] (routes listed in
//! [`ROUTES`] and documented in `openapi.json`, served at `/api/openapi.json`).
//!
//! Access: a session (`/api/login`: argon2 passwords, `HttpOnly; SameSite=Strict` cookie, 5
//! failures per name per minute) as an operator (everything) or a team member (read), or a
//! share link (`/s/{token}`: read-only, one mission, until it expires, is revoked, or the
//! mission closes). The link routes need none: packets carry their own authentication (the
//! mission key).

use crate::link::{LinkState, RockBlockDelivery, RockBlockMt};
use crate::store::{Role, Store};
use anyhow::{Context, Result};
use axum::Router;
use axum::body::Bytes;
use axum::extract::State;
use axum::http::{HeaderMap, StatusCode, header};
use axum::response::{IntoResponse, Json, Response};
use axum::routing::{get, post};
use proto::DroneId;
use proto::link::LinkConfig;
use proto::wire::MissionKey;
use std::collections::HashMap;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::Instant;

/// How to run the server.
#[derive(Debug, Clone)]
pub struct ServerConfig {
    pub db: PathBuf,
    pub listen: SocketAddr,
    /// UDP port for the link (direct radio / LTE).
    pub udp: Option<SocketAddr>,
    pub key: MissionKey,
    /// Where mobile-terminated messages go (acks over Iridium).
    pub rockblock_mt: Option<RockBlockMt>,
    /// Pacing of the uplink (priors, commands).
    pub uplink: LinkConfig,
    /// The terrain for `/tiles` hillshading: in the frame of the newest open mission, or in
    /// the projected CRS `terrain_crs` names (`EPSG:CODE` or a PROJ string).
    pub terrain: Option<Arc<agent::dem::Dem>>,
    pub terrain_crs: Option<String>,
    /// An online map the operator configured (`https://.../{z}/{x}/{y}.png`, attribution),
    /// drawn over the offline hillshade where it loads; without internet only the latter shows.
    pub online_tiles: Option<(String, String)>,
    /// The built web UI (`scripts/build-web.sh` writes `target/web`).
    pub web: Option<PathBuf>,
}

impl ServerConfig {
    pub fn new(db: PathBuf, listen: SocketAddr, key: MissionKey) -> ServerConfig {
        ServerConfig {
            db,
            listen,
            udp: None,
            key,
            rockblock_mt: None,
            uplink: LinkConfig { mtu: proto::wire::UPLINK_MAX, ..LinkConfig::lte() },
            terrain: None,
            terrain_crs: None,
            online_tiles: None,
            web: None,
        }
    }
}

/// Every route the server answers (method, path), as documented in `openapi.json`.
pub const ROUTES: &[(&str, &str)] = &[
    ("get", "/"),
    ("get", "/{file}"),
    ("get", "/leaflet/{file}"),
    ("get", "/leaflet/images/{file}"),
    ("get", "/healthz"),
    ("get", "/api/openapi.json"),
    ("post", "/api/login"),
    ("post", "/api/logout"),
    ("get", "/api/me"),
    ("get", "/api/link"),
    ("get", "/api/events"),
    ("get", "/api/users"),
    ("post", "/api/users"),
    ("delete", "/api/users/{name}"),
    ("put", "/api/users/{name}/password"),
    ("get", "/api/missions"),
    ("post", "/api/missions"),
    ("get", "/api/missions/{id}"),
    ("post", "/api/missions/{id}/close"),
    ("get", "/api/missions/{id}/priors"),
    ("put", "/api/missions/{id}/priors"),
    ("get", "/api/missions/{id}/detections"),
    ("get", "/api/missions/{id}/detections/{drone}/{detection}"),
    ("post", "/api/missions/{id}/detections/{drone}/{detection}/checks"),
    ("get", "/api/missions/{id}/detections/{drone}/{detection}/thumbnail.png"),
    ("get", "/api/missions/{id}/detections/{drone}/{detection}/waypoint.gpx"),
    ("get", "/api/missions/{id}/detections/{drone}/{detection}/original.png"),
    ("get", "/api/missions/{id}/detections/{drone}/{detection}/enhanced.png"),
    ("get", "/api/missions/{id}/track"),
    ("get", "/api/missions/{id}/commands"),
    ("post", "/api/missions/{id}/commands"),
    ("get", "/api/missions/{id}/share"),
    ("post", "/api/missions/{id}/share"),
    ("delete", "/api/missions/{id}/share/{share}"),
    ("get", "/api/missions/{id}/export.geojson"),
    ("get", "/api/missions/{id}/export.kml"),
    ("get", "/api/missions/{id}/export.gpx"),
    ("get", "/tiles/{z}/{x}/{y}.png"),
    ("get", "/s/{token}"),
    ("post", "/link/rockblock"),
];

/// Something that changed, pushed to browsers over `/api/events`.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Event {
    /// The mission it belongs to (`None`: the server, e.g. link statistics).
    pub mission: Option<i64>,
    /// `detection`, `status`, `priors`, `command`, `link`, `mission`.
    pub kind: &'static str,
    pub data: serde_json::Value,
}

#[derive(Debug, Clone)]
enum Route {
    Udp(SocketAddr),
    RockBlock(String),
}

pub(crate) struct AppState {
    pub(crate) link: Mutex<LinkState>,
    routes: Mutex<HashMap<DroneId, Route>>,
    udp: Option<Arc<tokio::net::UdpSocket>>,
    mt: Option<RockBlockMt>,
    /// Failed logins per name in the last minute (rate limit).
    failures: Mutex<HashMap<String, Vec<Instant>>>,
    pub(crate) events: tokio::sync::broadcast::Sender<Event>,
    pub(crate) tiles: Option<crate::tiles::Tiles>,
    pub(crate) web: Option<PathBuf>,
    pub(crate) online_tiles: Option<(String, String)>,
    /// Set when the server stops, so endless responses (live events) end and shutdown is quick.
    pub(crate) stopping: tokio::sync::watch::Sender<bool>,
    /// Set while a registration enhancement runs (one at a time: it takes a core for ~2 s).
    enhancing: std::sync::atomic::AtomicBool,
}

/// Sessions last a day.
const SESSION_TTL_S: f64 = 86_400.0;
const COOKIE: &str = "aos_session";
pub(crate) const SHARE_COOKIE: &str = "aos_share";
/// Largest request body, bytes (413 above).
const MAX_BODY: usize = 2 << 20;
/// An oversized upload up to this size is read to its end before the 413 (see `body_limit`).
const DRAIN_MAX: usize = 32 << 20;
/// Datagrams committed in one transaction at most.
const MAX_BURST: usize = 256;
/// Failed logins per name per minute before the server answers 429.
const MAX_FAILURES: usize = 5;

/// Seconds since the Unix epoch: the link's clock and every stored time (restarts keep it).
pub(crate) fn unix_now() -> f64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0.0, |d| d.as_secs_f64())
}

impl AppState {
    pub(crate) fn now(&self) -> f64 {
        unix_now()
    }

    pub(crate) fn publish(&self, mission: Option<i64>, kind: &'static str, data: serde_json::Value) {
        // No subscriber is not an error: nobody is looking.
        let _ = self.events.send(Event { mission, kind, data });
    }

    pub(crate) fn reachable(&self) -> impl Fn(DroneId) -> bool + use<> {
        let known: Vec<DroneId> = self.routes.lock().expect("routes").keys().copied().collect();
        move |d| known.contains(&d)
    }

    /// Sends acknowledgements over each drone's last route.
    fn dispatch(self: &Arc<Self>, acks: Vec<(DroneId, Vec<u8>)>) {
        for (drone, bytes) in acks {
            let route = self.routes.lock().expect("routes").get(&drone).cloned();
            match route {
                Some(Route::Udp(addr)) => {
                    if let Some(sock) = &self.udp {
                        let sock = sock.clone();
                        tokio::spawn(async move {
                            if let Err(e) = sock.send_to(&bytes, addr).await {
                                tracing::warn!("ack to {addr}: {e}");
                            }
                        });
                    }
                }
                Some(Route::RockBlock(imei)) => match self.mt.clone() {
                    Some(mt) => {
                        let state = self.clone();
                        tokio::task::spawn_blocking(move || match mt.send(&imei, &bytes) {
                            Ok(id) => tracing::debug!("MT message {id} to {imei}"),
                            Err(e) => {
                                tracing::warn!("{e}");
                                let _ = state.link.lock().expect("link").store.count("rockblock_mt_failed", 1);
                            }
                        });
                    }
                    None => tracing::warn!("an ack for {drone:?} is due but no RockBLOCK MT endpoint is configured"),
                },
                None => tracing::warn!("no route to {drone:?} for its ack"),
            }
        }
    }

    fn receive(self: &Arc<Self>, bytes: &[u8], transport: &str, route: Route) -> Result<Vec<DroneId>, String> {
        self.receive_batch(&[(bytes, route)], transport)
    }

    /// Takes a burst of datagrams (committed together) with the route each came by; returns
    /// the drones in no mission whose datagrams were refused.
    fn receive_batch(self: &Arc<Self>, packets: &[(&[u8], Route)], transport: &str) -> Result<Vec<DroneId>, String> {
        let now = self.now();
        // Routes are learnt from authentic packets only (the header's drone is authenticated):
        // a forger cannot redirect acks.
        let reach = self.reachable();
        let senders: Vec<DroneId> =
            packets.iter().filter_map(|(b, _)| proto::wire::Header::parse(b).ok().map(|h| h.drone)).collect();
        let reach = move |d: DroneId| reach(d) || senders.contains(&d);
        let datagrams: Vec<&[u8]> = packets.iter().map(|(b, _)| *b).collect();
        let (outcome, events) = {
            let mut link = self.link.lock().expect("link");
            let o = link.receive_batch(&datagrams, transport, now, &reach).map_err(|e| e.to_string())?;
            for (bytes, route) in packets {
                if let Ok(h) = proto::wire::Header::parse(bytes)
                    && link.is_committed(h.drone, h.seq)
                {
                    self.routes.lock().expect("routes").insert(h.drone, route.clone());
                }
            }
            let mut events = Vec::new();
            for (drone, m) in &o.committed {
                match crate::api::events_for(&link, *drone, m, o.settled) {
                    Ok(e) => events.extend(e),
                    Err(e) => tracing::warn!("events: {e}"),
                }
            }
            (o, events)
        };
        for e in events {
            let _ = self.events.send(e);
        }
        if outcome.committed.iter().any(|(_, m)| matches!(m, proto::wire::Message::Evidence(_))) {
            self.enhance_pending();
        }
        self.dispatch(outcome.out);
        Ok(outcome.unknown)
    }

    /// Enhances every reassembled bundle not yet enhanced, in the background, one at a time.
    fn enhance_pending(self: &Arc<Self>) {
        use std::sync::atomic::Ordering;
        if self.enhancing.swap(true, Ordering::AcqRel) {
            return;
        }
        let st = self.clone();
        tokio::task::spawn_blocking(move || {
            loop {
                let next = st.link.lock().expect("link").store.pending_enhancements();
                let next = match next {
                    Ok(n) => n,
                    Err(e) => {
                        tracing::error!("enhancement: {e}");
                        break;
                    }
                };
                let Some((drone, det, sample, bytes)) = next.into_iter().next() else { break };
                let (before, after, report) = crate::enhance::run(&bytes);
                let link = st.link.lock().expect("link");
                if let Err(e) = link.store.put_enhanced(drone, det, sample, &before, &after, &report) {
                    tracing::error!("enhancement of {drone}/{det}: {e}");
                    break;
                }
                let events = crate::api::enhanced_events(&link, DroneId(drone), det);
                drop(link);
                for e in events {
                    let _ = st.events.send(e);
                }
            }
            st.enhancing.store(false, Ordering::Release);
        });
    }
}

/// A running server; stops when dropped or on [`Server::stop`].
#[derive(Debug)]
pub struct Server {
    pub http: SocketAddr,
    pub udp: Option<SocketAddr>,
    stop: Option<tokio::sync::oneshot::Sender<()>>,
    task: Option<tokio::task::JoinHandle<()>>,
}

impl Server {
    pub async fn stop(mut self) {
        if let Some(s) = self.stop.take() {
            let _ = s.send(());
        }
        if let Some(t) = self.task.take() {
            let _ = t.await;
        }
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        if let Some(s) = self.stop.take() {
            let _ = s.send(());
        }
        if let Some(t) = self.task.take() {
            t.abort();
        }
    }
}

/// Starts the server (binding the ports given; port 0 picks one).
pub async fn start(cfg: ServerConfig) -> Result<Server> {
    if let Some(mt) = &cfg.rockblock_mt {
        mt.check().map_err(anyhow::Error::msg)?;
    }
    if let Some((url, _)) = &cfg.online_tiles {
        check_tile_url(url).map_err(anyhow::Error::msg)?;
    }
    let store = Store::open(&cfg.db).with_context(|| format!("cannot open the database {}", cfg.db.display()))?;
    let tiles = match (cfg.terrain.clone(), &cfg.terrain_crs) {
        (Some(dem), Some(crs)) => Some(crate::tiles::Tiles::projected(dem, crs).map_err(anyhow::Error::msg)?),
        (Some(dem), None) => Some(crate::tiles::Tiles::new(dem)),
        (None, _) => None,
    };
    let link = LinkState::new(cfg.key.clone(), store, cfg.uplink.clone())?;
    let udp = match cfg.udp {
        Some(a) => {
            Some(Arc::new(tokio::net::UdpSocket::bind(a).await.with_context(|| format!("cannot bind UDP {a}"))?))
        }
        None => None,
    };
    let udp_addr = match &udp {
        Some(s) => Some(s.local_addr()?),
        None => None,
    };
    let state = Arc::new(AppState {
        link: Mutex::new(link),
        routes: Mutex::new(HashMap::new()),
        udp: udp.clone(),
        mt: cfg.rockblock_mt.clone(),
        failures: Mutex::new(HashMap::new()),
        events: tokio::sync::broadcast::channel(1024).0,
        tiles,
        web: cfg.web.clone(),
        online_tiles: cfg.online_tiles.clone(),
        stopping: tokio::sync::watch::channel(false).0,
        enhancing: std::sync::atomic::AtomicBool::new(false),
    });
    // Evidence that arrived before a restart and was not yet enhanced.
    state.enhance_pending();
    let app = Router::new()
        .route("/healthz", get(|| async { "ok" }))
        .route("/api/login", post(login))
        .route("/api/logout", post(logout))
        .route("/api/me", get(me))
        .route("/api/link", get(link_stats))
        .route("/link/rockblock", post(rockblock))
        .merge(crate::api::routes())
        .merge(crate::users::routes())
        .route("/", get(crate::ui::index))
        .route("/{file}", get(crate::ui::top))
        .route("/leaflet/{file}", get(crate::ui::leaflet))
        .route("/leaflet/images/{file}", get(crate::ui::leaflet_image))
        // Priors of the largest grid as JSON are ~1 MB; nothing legitimate is larger.
        .layer(axum::extract::DefaultBodyLimit::max(MAX_BODY))
        .layer(axum::middleware::from_fn(body_limit))
        .with_state(state.clone());
    let listener =
        tokio::net::TcpListener::bind(cfg.listen).await.with_context(|| format!("cannot listen on {}", cfg.listen))?;
    let http = listener.local_addr()?;
    let (stop_tx, stop_rx) = tokio::sync::oneshot::channel::<()>();
    let task = tokio::spawn(async move {
        let (stop_all, _) = tokio::sync::broadcast::channel::<()>(1);
        let mut stops = Vec::new();
        if let Some(sock) = udp {
            let (st, mut rx) = (state.clone(), stop_all.subscribe());
            stops.push(tokio::spawn(async move {
                let mut buf = vec![0u8; 2048];
                loop {
                    tokio::select! {
                        _ = rx.recv() => break,
                        r = sock.recv_from(&mut buf) => match r {
                            Ok((n, from)) => {
                                // Drain the burst that is waiting, to commit it in one go.
                                let mut burst = vec![(buf[..n].to_vec(), from)];
                                while burst.len() < MAX_BURST {
                                    match sock.try_recv_from(&mut buf) {
                                        Ok((n, from)) => burst.push((buf[..n].to_vec(), from)),
                                        Err(_) => break,
                                    }
                                }
                                let packets: Vec<(&[u8], Route)> =
                                    burst.iter().map(|(b, f)| (b.as_slice(), Route::Udp(*f))).collect();
                                if let Err(e) = st.receive_batch(&packets, "udp") {
                                    tracing::error!("link: {e}");
                                }
                            }
                            Err(e) => tracing::warn!("udp receive: {e}"),
                        },
                    }
                }
            }));
        }
        {
            // Delayed acknowledgements.
            let (st, mut rx) = (state.clone(), stop_all.subscribe());
            stops.push(tokio::spawn(async move {
                let mut tick = tokio::time::interval(std::time::Duration::from_millis(200));
                let mut n = 0u64;
                loop {
                    tokio::select! {
                        _ = rx.recv() => break,
                        _ = tick.tick() => {
                            let reach = st.reachable();
                            let out = st.link.lock().expect("link").poll(st.now(), &reach);
                            match out {
                                Ok(a) => st.dispatch(a),
                                Err(e) => tracing::error!("link: {e}"),
                            }
                            n += 1;
                            // Link state for the browsers every 2 s while anyone listens.
                            if n.is_multiple_of(10) && st.events.receiver_count() > 0 {
                                match st.link.lock().expect("link").stats(st.now()) {
                                    Ok(s) => st.publish(None, "link", serde_json::to_value(s).unwrap_or_default()),
                                    Err(e) => tracing::warn!("link stats: {e}"),
                                }
                            }
                        }
                    }
                }
            }));
        }
        let st = state.clone();
        let serve = axum::serve(listener, app).with_graceful_shutdown(async move {
            let _ = stop_rx.await;
            st.stopping.send_replace(true);
        });
        if let Err(e) = serve.await {
            tracing::error!("http server: {e}");
        }
        let _ = stop_all.send(());
        for s in stops {
            let _ = s.await;
        }
    });
    Ok(Server { http, udp: udp_addr, stop: Some(stop_tx), task: Some(task) })
}

pub(crate) fn internal(e: impl std::fmt::Display) -> Response {
    (StatusCode::INTERNAL_SERVER_ERROR, e.to_string()).into_response()
}

/// An online tile URL template must be http(s) and name {z}, {x} and {y}.
pub fn check_tile_url(url: &str) -> Result<(), String> {
    let web = url.starts_with("https://") || url.starts_with("http://");
    if !web || !["{z}", "{x}", "{y}"].iter().all(|p| url.contains(p)) {
        return Err(format!("online tiles {url:?}: expected a URL template like https://host/{{z}}/{{x}}/{{y}}.png"));
    }
    Ok(())
}

/// A body whose declared length is over the limit gets a 413 with the reason. The upload is
/// read to its end first (up to `DRAIN_MAX`), so that the client sees the answer instead of a
/// connection reset mid-upload; bodies of unknown length meet `DefaultBodyLimit` instead.
async fn body_limit(req: axum::extract::Request, next: axum::middleware::Next) -> Response {
    use futures_util::StreamExt;
    let len = req.headers().get(header::CONTENT_LENGTH).and_then(|v| v.to_str().ok()?.parse::<usize>().ok());
    if let Some(len) = len
        && len > MAX_BODY
    {
        if len <= DRAIN_MAX {
            let mut body = req.into_body().into_data_stream();
            while let Some(Ok(_)) = body.next().await {}
        }
        return (StatusCode::PAYLOAD_TOO_LARGE, format!("the body is {len} bytes; at most {MAX_BODY} are taken"))
            .into_response();
    }
    next.run(req).await
}

/// Who is asking.
#[derive(Debug, Clone, PartialEq)]
pub(crate) enum Access {
    User {
        name: String,
        role: Role,
    },
    /// A share link: read-only, one mission.
    Share {
        mission: i64,
    },
}

impl Access {
    pub(crate) fn can_read(&self, mission: i64) -> bool {
        match self {
            Access::User { .. } => true,
            Access::Share { mission: m } => *m == mission,
        }
    }
}

/// The value of cookie `name` (the server sets only its own two cookies, so a split on `;`
/// is all the parsing it needs).
fn cookie<'a>(headers: &'a HeaderMap, name: &str) -> Option<&'a str> {
    headers
        .get_all(header::COOKIE)
        .iter()
        .filter_map(|v| v.to_str().ok())
        .flat_map(|v| v.split(';'))
        .filter_map(|c| c.trim().strip_prefix(name)?.strip_prefix('='))
        .next()
}

pub(crate) fn unauthorised() -> Response {
    (StatusCode::UNAUTHORIZED, "log in first (POST /api/login) or open a share link").into_response()
}

/// The session's user or the share link, from the cookies.
pub(crate) fn access(st: &AppState, headers: &HeaderMap) -> Result<Access, Response> {
    let link = st.link.lock().expect("link");
    if let Some(token) = cookie(headers, COOKIE) {
        match link.store.session(token) {
            Ok(Some((name, role))) => return Ok(Access::User { name, role }),
            Ok(None) => {}
            Err(e) => return Err(internal(e)),
        }
    }
    if let Some(token) = cookie(headers, SHARE_COOKIE) {
        match link.store.share(token) {
            Ok(Some(mission)) => return Ok(Access::Share { mission }),
            Ok(None) => {}
            Err(e) => return Err(internal(e)),
        }
    }
    Err(unauthorised())
}

/// An operator's name, for state-changing routes: 401 without a session, 403 for the team.
pub(crate) fn operator(st: &AppState, headers: &HeaderMap) -> Result<String, Response> {
    match access(st, headers)? {
        Access::User { name, role: Role::Operator } => Ok(name),
        _ => Err((StatusCode::FORBIDDEN, "only an operator may do this").into_response()),
    }
}

#[derive(serde::Deserialize)]
struct Login {
    name: String,
    password: String,
}

async fn login(State(st): State<Arc<AppState>>, Json(l): Json<Login>) -> Response {
    {
        let mut f = st.failures.lock().expect("failures");
        let list = f.entry(l.name.clone()).or_default();
        list.retain(|t| t.elapsed() < std::time::Duration::from_secs(60));
        if list.len() >= MAX_FAILURES {
            return (StatusCode::TOO_MANY_REQUESTS, "too many failed logins; wait a minute").into_response();
        }
    }
    // argon2 is deliberately slow: off the async threads, and outside the link's lock, which
    // packet ingest needs (a flood of logins must not stall the drone's alerts).
    let st2 = st.clone();
    let name = l.name.clone();
    let checked = tokio::task::spawn_blocking(move || -> Result<Option<(Role, String)>, crate::store::StoreError> {
        let user = st2.link.lock().expect("link").store.credentials(&name)?;
        let Some(role) = crate::store::verify_password(user.as_ref(), &l.password) else { return Ok(None) };
        let link = st2.link.lock().expect("link");
        // The user may have been removed, or the password changed, while it was checked.
        if link.store.credentials(&name)? != user {
            return Ok(None);
        }
        Ok(Some((role, link.store.create_session(&name, SESSION_TTL_S)?)))
    })
    .await;
    match checked {
        Ok(Ok(Some((role, token)))) => {
            let cookie =
                format!("{COOKIE}={token}; HttpOnly; SameSite=Strict; Path=/; Max-Age={}", SESSION_TTL_S as u64);
            ([(header::SET_COOKIE, cookie)], Json(serde_json::json!({ "name": l.name, "role": role }))).into_response()
        }
        Ok(Ok(None)) => {
            st.failures.lock().expect("failures").entry(l.name).or_default().push(Instant::now());
            (StatusCode::UNAUTHORIZED, "wrong name or password").into_response()
        }
        Ok(Err(e)) => internal(e),
        Err(e) => internal(e),
    }
}

async fn me(State(st): State<Arc<AppState>>, headers: HeaderMap) -> Response {
    match access(&st, &headers) {
        Ok(Access::User { name, role }) => Json(serde_json::json!({ "name": name, "role": role })).into_response(),
        Ok(Access::Share { mission }) => Json(serde_json::json!({ "share": mission, "role": "team" })).into_response(),
        Err(r) => r,
    }
}

async fn logout(State(st): State<Arc<AppState>>, headers: HeaderMap) -> Response {
    if let Some(token) = cookie(&headers, COOKIE)
        && let Err(e) = st.link.lock().expect("link").store.end_session(token)
    {
        return internal(e);
    }
    let clear = format!("{COOKIE}=; HttpOnly; SameSite=Strict; Path=/; Max-Age=0");
    ([(header::SET_COOKIE, clear)], StatusCode::NO_CONTENT).into_response()
}

async fn link_stats(State(st): State<Arc<AppState>>, headers: HeaderMap) -> Response {
    if let Err(r) = access(&st, &headers) {
        return r;
    }
    let now = st.now();
    match st.link.lock().expect("link").stats(now) {
        Ok(s) => Json(s).into_response(),
        Err(e) => internal(e),
    }
}

/// The RockBLOCK delivery webhook: form-encoded or JSON; answers 200 at once (RockBLOCK wants
/// an answer within 3 s and retries otherwise), 400 for a delivery it cannot read.
async fn rockblock(State(st): State<Arc<AppState>>, headers: HeaderMap, body: Bytes) -> Response {
    let json = headers
        .get(header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .is_some_and(|v| v.starts_with("application/json"));
    let d: Result<RockBlockDelivery, String> = if json {
        serde_json::from_slice(&body).map_err(|e| e.to_string())
    } else {
        serde_urlencoded::from_bytes(&body).map_err(|e| e.to_string())
    };
    let d = match d {
        Ok(d) => d,
        Err(e) => return (StatusCode::BAD_REQUEST, format!("not a RockBLOCK delivery: {e}")).into_response(),
    };
    let Ok(bytes) = hex::decode(d.data.trim()) else {
        return (StatusCode::BAD_REQUEST, "data is not hex").into_response();
    };
    tracing::debug!(imei = d.imei, momsn = ?d.momsn, "RockBLOCK delivery of {} bytes", bytes.len());
    match st.receive(&bytes, "rockblock", Route::RockBlock(d.imei.clone())) {
        Ok(unknown) if !unknown.is_empty() => (
            StatusCode::UNPROCESSABLE_ENTITY,
            format!(
                "drone {} (IMEI {}) is in no mission of this station; the packet is refused and the drone keeps it until a mission names the drone",
                unknown[0].0, d.imei
            ),
        )
            .into_response(),
        Ok(_) => (StatusCode::OK, "OK").into_response(),
        Err(e) => internal(e),
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn online_tile_templates() {
        assert!(super::check_tile_url("https://tile.openstreetmap.org/{z}/{x}/{y}.png").is_ok());
        assert!(super::check_tile_url("https://tile.openstreetmap.org/{z}/{x}.png").is_err());
        assert!(super::check_tile_url("file:///tiles/{z}/{x}/{y}.png").is_err());
    }
}
