//! What every handler reaches: the application state, the JSON body extractor, the body
//! limits, and the small helpers the handlers of several modules share (`router`, `field`).

use std::sync::Arc;
use std::time::Duration;

use axum::Json;
use axum::extract::{FromRequest, Request};
use axum::http::{HeaderValue, header};
use axum::response::{IntoResponse, Response};
use serde::de::DeserializeOwned;
use tokio::sync::{mpsc, oneshot};
use xface_protocol::picture::grid::{Cell, Dims};

use crate::api::auth::{RateLimiter, TokenStore};
use crate::api::error::AppError;
use crate::api::live::EventHub;
use crate::operation::command::{Command, WriteError};
use crate::operation::state::Shared;
use crate::outputs::geo::GeoFrame;

/// What every handler reaches.
#[derive(Clone)]
pub struct AppState {
    pub shared: Arc<Shared>,
    pub tx: mpsc::Sender<Command>,
    /// Swapped on SIGHUP ([`TokenStore::reload`]).
    pub tokens: Arc<TokenStore>,
    /// No token file: writes are not authenticated. (A token file that lists nobody, say
    /// after every agent was revoked, refuses every write instead.)
    pub open: bool,
    pub protect_reads: bool,
    /// Serving HTTPS: the viewer cookie is `Secure` (never sent over plain HTTP).
    pub tls: bool,
    pub limiter: Arc<RateLimiter>,
    pub dims: Dims,
    pub scenario_name: Arc<str>,
    /// The live views' events.
    pub events: Arc<EventHub>,
    /// Where the grid lies on Earth (`[geo]`), for the exports.
    pub geo: Option<Arc<GeoFrame>>,
}

/// The authenticated agent of a `/v1/` call (`None` when auth is off).
#[derive(Clone, Copy, Debug)]
pub struct Caller(pub Option<u32>);

/// JSON body extractor whose rejections are [`AppError`]s (400 syntax, 422 shape, 413 size).
pub struct AppJson<T>(pub T);

impl<S: Send + Sync, T: DeserializeOwned> FromRequest<S> for AppJson<T> {
    type Rejection = AppError;

    async fn from_request(req: Request, state: &S) -> Result<Self, Self::Rejection> {
        let Json(v) = Json::<T>::from_request(req, state).await?;
        Ok(Self(v))
    }
}

/// Body limits.
#[derive(Clone, Copy, Debug)]
pub struct Limits {
    pub json_bytes: usize,
    pub upload_bytes: usize,
    pub timeout: Duration,
}

/// A cookie's value from the `Cookie` headers.
pub fn cookie<'a>(headers: &'a axum::http::HeaderMap, name: &str) -> Option<&'a str> {
    headers
        .get_all(header::COOKIE)
        .iter()
        .filter_map(|v| v.to_str().ok())
        .flat_map(|v| v.split(';'))
        .find_map(|kv| {
            let (k, v) = kv.trim().split_once('=')?;
            (k == name).then_some(v)
        })
}

pub fn export_response(media: &'static str, name: &str, ext: &str, body: String) -> Response {
    let disposition = format!("inline; filename=\"{name}.{ext}\"");
    let mut resp = ([(header::CONTENT_TYPE, media)], body).into_response();
    if let Ok(v) = HeaderValue::from_str(&disposition) {
        resp.headers_mut().insert(header::CONTENT_DISPOSITION, v);
    }
    resp
}

/// A file name from the scenario name: letters, digits, `-` and `_` only.
pub fn file_stem(name: &str) -> String {
    let s: String = name
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '-' || c == '_' {
                c
            } else {
                '_'
            }
        })
        .collect();
    if s.is_empty() { "xface".into() } else { s }
}

pub fn check_cell(dims: Dims, cell: Cell, what: &str) -> Result<(), AppError> {
    if dims.contains(cell) {
        Ok(())
    } else {
        Err(AppError::Invalid(format!(
            "{what} {cell} is outside the {}x{} grid",
            dims.width, dims.height
        )))
    }
}

pub async fn send<T>(
    st: &AppState,
    make: impl FnOnce(oneshot::Sender<Result<T, WriteError>>) -> Command,
) -> Result<T, AppError> {
    if st.shared.is_poisoned() {
        return Err(AppError::Unavailable(
            "the journal cannot be written; retry later (the core recovers by itself)".into(),
        ));
    }
    let (tx, rx) = oneshot::channel();
    st.tx
        .send(make(tx))
        .await
        .map_err(|_| AppError::Unavailable("the core is shutting down".into()))?;
    rx.await
        .map_err(|_| AppError::Unavailable("the core is shutting down".into()))?
        .map_err(AppError::from)
}

/// An embedded page: HTML, never cached, and allowed to talk to this core only (nothing
/// loads from another host).
pub fn embedded_page(html: &'static str) -> Response {
    (
        [
            (header::CONTENT_TYPE, "text/html; charset=utf-8"),
            (header::CACHE_CONTROL, "no-cache"),
            (
                header::CONTENT_SECURITY_POLICY,
                "default-src 'self'; script-src 'self' 'unsafe-inline'; \
                 style-src 'self' 'unsafe-inline'; img-src 'self' data:; connect-src 'self'",
            ),
        ],
        html,
    )
        .into_response()
}
