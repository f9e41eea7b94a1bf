//! Serves the web UI (`scripts/build-web.sh` builds it into a folder: the page, the wasm module
//! and its JS glue, Leaflet) from the folder given by `serve --web`. Only the UI's own files,
//! by a fixed list, are served; each has a gzipped twin that goes to browsers that accept it.
//! Nothing comes from another host: the map works at a command post with no internet.

use crate::server::AppState;
use axum::extract::{Path, State};
use axum::http::{HeaderMap, StatusCode, header};
use axum::response::{IntoResponse, Response};
use std::sync::Arc;

/// The files of the UI and their media types.
const FILES: &[(&str, &str)] = &[
    ("index.html", "text/html; charset=utf-8"),
    ("app.js", "text/javascript"),
    ("app_bg.wasm", "application/wasm"),
    ("leaflet/leaflet.js", "text/javascript"),
    ("leaflet/leaflet.css", "text/css"),
    ("leaflet/images/layers.png", "image/png"),
    ("leaflet/images/layers-2x.png", "image/png"),
    ("leaflet/images/marker-icon.png", "image/png"),
    ("leaflet/images/marker-icon-2x.png", "image/png"),
    ("leaflet/images/marker-shadow.png", "image/png"),
];

async fn file(st: &AppState, headers: &HeaderMap, name: &str) -> Response {
    let Some((_, mime)) = FILES.iter().find(|(n, _)| *n == name) else {
        return (StatusCode::NOT_FOUND, "no such file").into_response();
    };
    let Some(dir) = &st.web else {
        return (StatusCode::NOT_FOUND, "this server has no web UI (aos-ground serve --web DIR; scripts/build-web.sh)")
            .into_response();
    };
    let gzip = headers
        .get(header::ACCEPT_ENCODING)
        .and_then(|v| v.to_str().ok())
        .is_some_and(|v| v.split(',').any(|e| e.trim().starts_with("gzip")));
    let plain = dir.join(name);
    let zipped = dir.join(format!("{name}.gz"));
    let cache = if name == "index.html" { "no-cache" } else { "max-age=300" };
    if gzip && let Ok(bytes) = tokio::fs::read(&zipped).await {
        return (
            [(header::CONTENT_TYPE, *mime), (header::CONTENT_ENCODING, "gzip"), (header::CACHE_CONTROL, cache)],
            bytes,
        )
            .into_response();
    }
    match tokio::fs::read(&plain).await {
        Ok(bytes) => ([(header::CONTENT_TYPE, *mime), (header::CACHE_CONTROL, cache)], bytes).into_response(),
        Err(e) => (StatusCode::NOT_FOUND, format!("{}: {e}", plain.display())).into_response(),
    }
}

pub(crate) async fn index(State(st): State<Arc<AppState>>, headers: HeaderMap) -> Response {
    file(&st, &headers, "index.html").await
}

pub(crate) async fn top(State(st): State<Arc<AppState>>, headers: HeaderMap, Path(name): Path<String>) -> Response {
    file(&st, &headers, &name).await
}

pub(crate) async fn leaflet(State(st): State<Arc<AppState>>, headers: HeaderMap, Path(name): Path<String>) -> Response {
    file(&st, &headers, &format!("leaflet/{name}")).await
}

pub(crate) async fn leaflet_image(
    State(st): State<Arc<AppState>>,
    headers: HeaderMap,
    Path(name): Path<String>,
) -> Response {
    file(&st, &headers, &format!("leaflet/images/{name}")).await
}
