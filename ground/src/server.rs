//! The ground server (axum + tokio): link transports in (UDP, RockBLOCK webhook), acks out over
//! the route each drone last used (UDP reply, RockBLOCK mobile-terminated API), and the first
//! REST routes: `/healthz`, `/api/login` (argon2 passwords, `HttpOnly; SameSite=Strict` session
//! cookie, 5 failures per name per minute), `/api/me`, `/api/link` (statistics) and
//! `/api/detections`, which need a session. The link routes need none: packets carry their own
//! authentication (the mission key).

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
}

#[derive(Debug, Clone)]
enum Route {
    Udp(SocketAddr),
    RockBlock(String),
}

struct AppState {
    link: Mutex<LinkState>,
    t0: Instant,
    routes: Mutex<HashMap<DroneId, Route>>,
    udp: Option<Arc<tokio::net::UdpSocket>>,
    mt: Option<RockBlockMt>,
    /// Failed logins per name in the last minute (rate limit).
    failures: Mutex<HashMap<String, Vec<Instant>>>,
}

/// Sessions last a day.
const SESSION_TTL_S: f64 = 86_400.0;
const COOKIE: &str = "aos_session";
/// Failed logins per name per minute before the server answers 429.
const MAX_FAILURES: usize = 5;

impl AppState {
    fn now(&self) -> f64 {
        self.t0.elapsed().as_secs_f64()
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

    fn receive(self: &Arc<Self>, bytes: &[u8], transport: &str, route: Route) -> Result<(), String> {
        let now = self.now();
        let acks = {
            let mut link = self.link.lock().expect("link");
            let r = link.receive(bytes, transport, now).map_err(|e| e.to_string())?;
            // The route is learnt from authentic packets only (the header's drone is
            // authenticated): a forger cannot redirect acks.
            if let Ok(h) = proto::wire::Header::parse(bytes)
                && link.is_committed(h.drone, h.seq)
            {
                self.routes.lock().expect("routes").insert(h.drone, route);
            }
            r
        };
        self.dispatch(acks);
        Ok(())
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
    let store = Store::open(&cfg.db).with_context(|| format!("cannot open the database {}", cfg.db.display()))?;
    let link = LinkState::new(cfg.key.clone(), store)?;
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
        t0: Instant::now(),
        routes: Mutex::new(HashMap::new()),
        udp: udp.clone(),
        mt: cfg.rockblock_mt.clone(),
        failures: Mutex::new(HashMap::new()),
    });
    let app = Router::new()
        .route("/healthz", get(|| async { "ok" }))
        .route("/api/login", post(login))
        .route("/api/me", get(me))
        .route("/api/link", get(link_stats))
        .route("/api/detections", get(detections))
        .route("/link/rockblock", post(rockblock))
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
                                if let Err(e) = st.receive(&buf[..n], "udp", Route::Udp(from)) {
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
                loop {
                    tokio::select! {
                        _ = rx.recv() => break,
                        _ = tick.tick() => {
                            let acks = st.link.lock().expect("link").poll(st.now());
                            match acks {
                                Ok(a) => st.dispatch(a),
                                Err(e) => tracing::error!("link: {e}"),
                            }
                        }
                    }
                }
            }));
        }
        let serve = axum::serve(listener, app).with_graceful_shutdown(async move {
            let _ = stop_rx.await;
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

fn internal(e: impl std::fmt::Display) -> Response {
    (StatusCode::INTERNAL_SERVER_ERROR, e.to_string()).into_response()
}

/// The session's user, from the `aos_session` cookie (the only cookie the server sets, so a
/// split on `;` is all the parsing it needs).
fn user(st: &AppState, headers: &HeaderMap) -> Result<(String, Role), Response> {
    let token = headers
        .get_all(header::COOKIE)
        .iter()
        .filter_map(|v| v.to_str().ok())
        .flat_map(|v| v.split(';'))
        .filter_map(|c| c.trim().strip_prefix("aos_session="))
        .next();
    let unauthorised = || (StatusCode::UNAUTHORIZED, "log in first (POST /api/login)").into_response();
    let Some(token) = token else { return Err(unauthorised()) };
    match st.link.lock().expect("link").store.session(token) {
        Ok(Some(u)) => Ok(u),
        Ok(None) => Err(unauthorised()),
        Err(e) => Err(internal(e)),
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
    // argon2 is deliberately slow: off the async threads.
    let st2 = st.clone();
    let name = l.name.clone();
    let checked = tokio::task::spawn_blocking(move || -> Result<Option<(Role, String)>, crate::store::StoreError> {
        let link = st2.link.lock().expect("link");
        match link.store.check_password(&name, &l.password)? {
            Some(role) => Ok(Some((role, link.store.create_session(&name, SESSION_TTL_S)?))),
            None => Ok(None),
        }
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
    match user(&st, &headers) {
        Ok((name, role)) => Json(serde_json::json!({ "name": name, "role": role })).into_response(),
        Err(r) => r,
    }
}

async fn link_stats(State(st): State<Arc<AppState>>, headers: HeaderMap) -> Response {
    if let Err(r) = user(&st, &headers) {
        return r;
    }
    let now = st.now();
    match st.link.lock().expect("link").stats(now) {
        Ok(s) => Json(s).into_response(),
        Err(e) => internal(e),
    }
}

async fn detections(State(st): State<Arc<AppState>>, headers: HeaderMap) -> Response {
    if let Err(r) = user(&st, &headers) {
        return r;
    }
    match st.link.lock().expect("link").store.detections() {
        Ok(d) => Json(d).into_response(),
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
        Ok(()) => (StatusCode::OK, "OK").into_response(),
        Err(e) => internal(e),
    }
}
