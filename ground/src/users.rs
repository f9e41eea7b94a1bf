//! User management for operators: list, add, remove, and set passwords. Team members may change
//! only their own password. Every change ends the sessions it makes stale.

use crate::api::store_error;
use crate::server::{Access, AppState, access, internal, operator};
use crate::store::Role;
use axum::Router;
use axum::extract::{Path, State};
use axum::http::{HeaderMap, StatusCode};
use axum::response::{IntoResponse, Json, Response};
use axum::routing::{delete, get, put};
use serde::Deserialize;
use serde_json::json;
use std::sync::Arc;

pub(crate) fn routes() -> Router<Arc<AppState>> {
    Router::new()
        .route("/api/users", get(list).post(add))
        .route("/api/users/{name}", delete(remove))
        .route("/api/users/{name}/password", put(password))
}

async fn list(State(st): State<Arc<AppState>>, headers: HeaderMap) -> Response {
    if let Err(r) = operator(&st, &headers) {
        return r;
    }
    match st.link.lock().expect("link").store.users() {
        Ok(users) => Json(
            users
                .into_iter()
                .map(|(name, role, at)| json!({"name": name, "role": role, "created_at": at}))
                .collect::<Vec<_>>(),
        )
        .into_response(),
        Err(e) => internal(e),
    }
}

/// Hashes `password` off the async threads and outside the link's lock (argon2 takes tens of
/// ms, and packet ingest needs that lock), then runs `store` with the hash.
async fn hashed<T: Send + 'static>(
    password: String,
    store: impl FnOnce(crate::store::PasswordHash) -> Result<T, crate::store::StoreError> + Send + 'static,
) -> Result<T, crate::store::StoreError> {
    tokio::task::spawn_blocking(move || store(crate::store::password_hash(&password)?))
        .await
        .unwrap_or_else(|e| Err(crate::store::StoreError::Internal(format!("password hashing failed: {e}"))))
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct NewUser {
    name: String,
    role: Role,
    password: String,
}

async fn add(State(st): State<Arc<AppState>>, headers: HeaderMap, Json(u): Json<NewUser>) -> Response {
    let by = match operator(&st, &headers) {
        Ok(n) => n,
        Err(r) => return r,
    };
    if let Err(e) = crate::store::Store::check_user_name(&u.name) {
        return store_error(e);
    }
    let (st2, name, role) = (st.clone(), u.name.clone(), u.role);
    let added =
        hashed(u.password, move |h| st2.link.lock().expect("link").store.add_user_hashed(&name, role, &h)).await;
    match added {
        Ok(()) => {
            tracing::info!("{by} added the user {:?} ({:?})", u.name, u.role);
            (StatusCode::CREATED, Json(json!({"name": u.name, "role": u.role}))).into_response()
        }
        Err(e) => store_error(e),
    }
}

async fn remove(State(st): State<Arc<AppState>>, headers: HeaderMap, Path(name): Path<String>) -> Response {
    let by = match operator(&st, &headers) {
        Ok(n) => n,
        Err(r) => return r,
    };
    if by == name {
        return (StatusCode::CONFLICT, "an operator cannot remove themselves").into_response();
    }
    match st.link.lock().expect("link").store.remove_user(&name) {
        Ok(true) => {
            tracing::info!("{by} removed the user {name:?}");
            StatusCode::NO_CONTENT.into_response()
        }
        Ok(false) => (StatusCode::NOT_FOUND, "no such user").into_response(),
        Err(e) => store_error(e),
    }
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct NewPassword {
    password: String,
}

async fn password(
    State(st): State<Arc<AppState>>,
    headers: HeaderMap,
    Path(name): Path<String>,
    Json(p): Json<NewPassword>,
) -> Response {
    let allowed = match access(&st, &headers) {
        Ok(Access::User { role: Role::Operator, .. }) => true,
        Ok(Access::User { name: me, .. }) => me == name,
        Ok(Access::Share { .. }) => false,
        Err(r) => return r,
    };
    if !allowed {
        return (StatusCode::FORBIDDEN, "only an operator may set another user's password").into_response();
    }
    let st2 = st.clone();
    match hashed(p.password, move |h| st2.link.lock().expect("link").store.set_password_hash(&name, &h)).await {
        Ok(true) => StatusCode::NO_CONTENT.into_response(),
        Ok(false) => (StatusCode::NOT_FOUND, "no such user").into_response(),
        Err(e) => store_error(e),
    }
}
