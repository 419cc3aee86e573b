//! The HTTP layer: router, middleware (auth, rate bound, body limits, timeout, trace, latency
//! metrics) and handlers. Handlers validate input, then either read the state or hand a
//! command to the writer and await its durable answer.

use std::sync::Arc;
use std::time::Instant;

use axum::body::Bytes;
use axum::extract::{DefaultBodyLimit, MatchedPath, Path, Request, State};
use axum::http::{HeaderValue, StatusCode, header};
use axum::middleware::{self, Next};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use axum::{Extension, Json, Router};
use serde::Deserialize;
use tower_http::timeout::TimeoutLayer;
use tower_http::trace::TraceLayer;
use xface_protocol::wire::{
    CoverageResponse, HealthResponse, JoinRequest, JoinResponse, MODEL_VERSION_HEADER,
    PROTOCOL_MAJOR, ProtocolVersion, ReportRequest, ReportResponse, StatusResponse, UploadResponse,
};

use crate::api::auth::bearer_token;
use crate::api::context::{
    AppJson, AppState, Caller, Limits, check_cell, cookie, embedded_page, export_response,
    file_stem, send,
};
use crate::api::error::AppError;
use crate::api::limits::{MAX_SCANS_PER_REPORT, VIEW_COOKIE};
use crate::api::mapping;
use crate::api::{field, responder};
use crate::operation::command::Command;
use crate::operation::federation;
use crate::operation::state::now_ms;
use crate::outputs::geo::GeoFrame;
use crate::outputs::view::MissionView;

/// The whole router.
pub fn app(state: AppState, limits: Limits) -> Router {
    // The document describes this core (its grid, limits and auth mode): built and encoded
    // once, served as the same bytes.
    let doc = crate::api::openapi::document(&crate::api::openapi::DocConfig {
        dims: state.dims,
        json_bytes: limits.json_bytes,
        upload_bytes: limits.upload_bytes,
        auth: !state.open,
        protect_reads: state.protect_reads,
        geo: state.geo.is_some(),
    });
    let doc = Bytes::from(serde_json::to_vec(&doc).unwrap_or_default());
    let upload_bytes = limits.upload_bytes;
    let writes = Router::new()
        .route("/v1/agents/{id}/join", post(join))
        .route("/v1/agents/{id}/report", post(report))
        .layer(DefaultBodyLimit::max(limits.json_bytes))
        .merge(
            Router::new()
                .route("/v1/model", post(upload).get(get_model))
                .layer(DefaultBodyLimit::max(limits.upload_bytes))
                .layer(middleware::from_fn(move |req: Request, next: Next| {
                    refuse_declared_oversize(upload_bytes, req, next)
                })),
        )
        .route_layer(middleware::from_fn_with_state(state.clone(), require_token));
    // The commander's verdicts: their own auth (the commander token only, `api::field`).
    let judge = Router::new()
        .route("/v1/finds/verdict", post(field::verdict))
        .route("/v1/responder/press", post(responder::press))
        .route("/v1/responder/assignment", get(responder::get_assignment))
        .layer(DefaultBodyLimit::max(limits.json_bytes));
    let reads = Router::new()
        .route("/status", get(status))
        .route("/coverage", get(coverage))
        .route("/metrics", get(metrics))
        .route_layer(middleware::from_fn_with_state(state.clone(), guard_reads));
    let views = Router::new()
        .route("/", get(page))
        .route("/responder", get(responder::page))
        .route("/v1/events", get(events))
        .route("/v1/export/geojson", get(export_geojson))
        .route("/v1/export/gpx", get(export_gpx))
        .route("/v1/export/kml", get(export_kml))
        .route("/v1/export/ics214", get(field::export_ics214))
        .route("/v1/export/ics204", get(field::export_ics204))
        .route_layer(middleware::from_fn_with_state(state.clone(), guard_views));
    Router::new()
        .route("/health", get(health))
        .route(
            "/openapi.json",
            get(move || {
                let doc = doc.clone();
                async move { ([(header::CONTENT_TYPE, "application/json")], doc) }
            }),
        )
        .merge(reads)
        .merge(views)
        .merge(writes)
        .merge(judge)
        .fallback(not_found)
        .layer(middleware::from_fn_with_state(
            state.clone(),
            record_latency,
        ))
        .layer(TimeoutLayer::with_status_code(
            StatusCode::REQUEST_TIMEOUT,
            limits.timeout,
        ))
        // Spans name the path only: a viewer's `?token=` must never reach the logs.
        .layer(
            TraceLayer::new_for_http().make_span_with(|req: &Request| {
                tracing::debug_span!("request", method = %req.method(), path = %req.uri().path())
            }),
        )
        .with_state(state)
}

async fn not_found() -> AppError {
    AppError::NotFound("no such route".into())
}

/// Refuses an upload whose `Content-Length` is over the limit before reading it, with the
/// JSON error every other failure has (tower-http's limit layer answers in plain text). A
/// body without a length is cut at the same limit by [`DefaultBodyLimit`] while it is read.
async fn refuse_declared_oversize(limit: usize, req: Request, next: Next) -> Response {
    let declared = req
        .headers()
        .get(header::CONTENT_LENGTH)
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.parse::<u64>().ok());
    match declared {
        Some(n) if n > limit as u64 => AppError::TooLarge(format!(
            "a body of {n} bytes, this core accepts at most {limit}"
        ))
        .into_response(),
        _ => next.run(req).await,
    }
}

/// Authenticates every `/v1/` call and applies the per-agent rate bound.
async fn require_token(State(st): State<AppState>, mut req: Request, next: Next) -> Response {
    let caller = if st.open {
        None
    } else {
        match st.tokens.check(req.headers()) {
            Ok(id) => Some(id),
            Err(e) => return e.into_response(),
        }
    };
    if let Some(Err(e)) = caller.map(|id| st.limiter.take(id)) {
        return e.into_response();
    }
    req.extensions_mut().insert(Caller(caller));
    next.run(req).await
}

/// With `--protect-reads`, the read endpoints need any valid token.
async fn guard_reads(State(st): State<AppState>, req: Request, next: Next) -> Response {
    if st.protect_reads && !st.open {
        let tokens = st.tokens.current();
        match bearer_token(req.headers()) {
            Some(t) if tokens.may_view(t) => {}
            // The agents' check, for its 401 wording.
            _ => {
                if let Err(e) = tokens.check(req.headers()) {
                    return e.into_response();
                }
            }
        }
    }
    next.run(req).await
}

/// With `--protect-reads`, the page, the events and the exports need a token too: in the
/// `Authorization` header, the [`VIEW_COOKIE`] cookie, or a `?token=` query. Opening the page
/// with `?token=` stores it in the cookie and redirects to the bare URL, so the token leaves
/// the address bar and the history.
async fn guard_views(State(st): State<AppState>, req: Request, next: Next) -> Response {
    if !st.protect_reads || st.open {
        return next.run(req).await;
    }
    let tokens = st.tokens.current();
    if bearer_token(req.headers()).is_some_and(|t| tokens.may_view(t)) {
        return next.run(req).await;
    }
    if let Some(token) = cookie(req.headers(), VIEW_COOKIE) {
        if tokens.may_view(token) {
            return next.run(req).await;
        }
    }
    let from_query = req.uri().query().and_then(|q| {
        q.split('&')
            .find_map(|kv| kv.strip_prefix("token="))
            .map(str::to_owned)
    });
    match from_query {
        Some(token) if tokens.may_view(&token) => {
            let page = req.uri().path();
            if page == "/" || page == "/responder" {
                let secure = if st.tls { "; Secure" } else { "" };
                let set =
                    format!("{VIEW_COOKIE}={token}; Path=/; HttpOnly; SameSite=Strict{secure}");
                let location =
                    HeaderValue::from_static(if page == "/" { "/" } else { "/responder" });
                let mut resp =
                    (StatusCode::SEE_OTHER, [(header::LOCATION, location)]).into_response();
                if let Ok(v) = HeaderValue::from_str(&set) {
                    resp.headers_mut().insert(header::SET_COOKIE, v);
                }
                resp
            } else {
                next.run(req).await
            }
        }
        Some(_) => AppError::Unauthorized("unknown token".into()).into_response(),
        None => AppError::Unauthorized(
            "this core protects its reads: open the page as /?token=TOKEN".into(),
        )
        .into_response(),
    }
}

/// The live map page, embedded in the binary.
pub const PAGE: &str = include_str!("../../assets/live.html");

async fn page() -> Response {
    embedded_page(PAGE)
}

/// `GET /v1/events`: the live picture as server-sent events.
async fn events(State(st): State<AppState>, headers: axum::http::HeaderMap) -> Response {
    let after = headers
        .get("last-event-id")
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.trim().parse::<u64>().ok());
    st.events
        .stream(after, Arc::clone(&st.shared), &st.scenario_name)
        .into_response()
}

/// The picture and the frame for an export; 409 without `[geo]`.
fn export_view(st: &AppState) -> Result<(MissionView, Arc<GeoFrame>), AppError> {
    let frame = st.geo.clone().ok_or_else(|| {
        AppError::Conflict(
            "this mission has no [geo] table: its grid is not placed on the globe, so there \
             is nothing to export in WGS84 (add [geo] origin = [lat, lon] to the scenario)"
                .into(),
        )
    })?;
    // Copy under the lock, build outside it: an export never holds up a report.
    let view = MissionView::capture(&st.shared.lock(), &st.scenario_name, now_ms());
    Ok((view, frame))
}

async fn export_geojson(State(st): State<AppState>) -> Result<Response, AppError> {
    let (view, frame) = export_view(&st)?;
    let body = crate::outputs::export::geojson(&view, &frame);
    Ok(export_response(
        "application/geo+json",
        &file_stem(&st.scenario_name),
        "geojson",
        body,
    ))
}

async fn export_gpx(State(st): State<AppState>) -> Result<Response, AppError> {
    let (view, frame) = export_view(&st)?;
    let body = crate::outputs::export::gpx(&view, &frame)
        .map_err(|e| AppError::Internal(e.to_string()))?;
    Ok(export_response(
        "application/gpx+xml",
        &file_stem(&st.scenario_name),
        "gpx",
        body,
    ))
}

async fn export_kml(State(st): State<AppState>) -> Result<Response, AppError> {
    let (view, frame) = export_view(&st)?;
    let body = crate::outputs::export::kml(&view, &frame)
        .map_err(|e| AppError::Internal(e.to_string()))?;
    Ok(export_response(
        "application/vnd.google-earth.kml+xml",
        &file_stem(&st.scenario_name),
        "kml",
        body,
    ))
}

async fn record_latency(State(st): State<AppState>, req: Request, next: Next) -> Response {
    let start = Instant::now();
    let route = req
        .extensions()
        .get::<MatchedPath>()
        .map_or("unmatched", |p| p.as_str())
        .to_owned();
    let method = req.method().to_string();
    let resp = next.run(req).await;
    st.shared
        .metrics
        .requests
        .get_or_create(&crate::metrics::RouteLabel {
            method,
            route,
            status: resp.status().as_u16(),
        })
        .observe(start.elapsed().as_secs_f64());
    resp
}

/// Only agent `id` itself may write as `id`.
fn authorize(caller: Caller, id: u32) -> Result<(), AppError> {
    match caller.0 {
        Some(c) if c != id => Err(AppError::Forbidden(format!(
            "token belongs to agent {c}, not agent {id}"
        ))),
        _ => Ok(()),
    }
}

/// A path id: decimal digits only, no sign and no leading zeros (`+5` and `05` are refused:
/// one id, one spelling), within `u32`.
fn parse_id(raw: &str) -> Result<u32, AppError> {
    let canonical = !raw.is_empty()
        && raw.bytes().all(|b| b.is_ascii_digit())
        && (raw == "0" || !raw.starts_with('0'));
    canonical
        .then(|| raw.parse().ok())
        .flatten()
        .ok_or_else(|| {
            AppError::BadRequest(format!(
                "agent id `{raw}` is not a decimal integer in [0, {}]",
                u32::MAX
            ))
        })
}

fn check_battery(b: f64) -> Result<(), AppError> {
    if b.is_finite() && (0.0..=1.0).contains(&b) {
        Ok(())
    } else {
        Err(AppError::Invalid(format!("battery {b} is not in [0, 1]")))
    }
}

/// Just the version of a join, read before the rest: a join of another major may have
/// another shape, and must still be told that the version is the problem.
#[derive(Deserialize)]
struct JoinVersion {
    #[serde(default)]
    protocol: Option<ProtocolVersion>,
}

/// Refuses a join whose protocol major differs from ours.
fn check_protocol(theirs: ProtocolVersion) -> Result<(), AppError> {
    let ours = ProtocolVersion::CURRENT;
    if theirs.compatible_with(ours) {
        return Ok(());
    }
    let fix = if theirs.major > ours.major {
        format!("upgrade this core to protocol {}.x", theirs.major)
    } else {
        format!("upgrade the agent to protocol {PROTOCOL_MAJOR}.x")
    };
    Err(AppError::IncompatibleProtocol(format!(
        "agent speaks protocol {theirs}, this core {PROTOCOL_MAJOR}.x ({ours}): {fix}"
    )))
}

async fn join(
    State(st): State<AppState>,
    Extension(caller): Extension<Caller>,
    Path(raw): Path<String>,
    AppJson(body): AppJson<serde_json::Value>,
) -> Result<Json<JoinResponse>, AppError> {
    let id = parse_id(&raw)?;
    authorize(caller, id)?;
    if let Ok(JoinVersion {
        protocol: Some(theirs),
    }) = JoinVersion::deserialize(&body)
    {
        check_protocol(theirs)?;
    }
    let req = JoinRequest::deserialize(&body).map_err(|e| {
        AppError::Invalid(format!(
            "Failed to deserialize the JSON body into the target type: {e}"
        ))
    })?;
    check_cell(st.dims, req.position, "position")?;
    check_battery(req.battery)?;
    let joining = mapping::joining(&req);
    let answer = send(&st, |reply| Command::Join { id, joining, reply }).await?;
    Ok(Json(mapping::join_response(answer)))
}

async fn report(
    State(st): State<AppState>,
    Extension(caller): Extension<Caller>,
    Path(raw): Path<String>,
    AppJson(req): AppJson<ReportRequest>,
) -> Result<Json<ReportResponse>, AppError> {
    let id = parse_id(&raw)?;
    authorize(caller, id)?;
    if req.seq == 0 {
        return Err(AppError::Invalid("seq starts at 1".into()));
    }
    check_cell(st.dims, req.position, "position")?;
    check_battery(req.battery)?;
    if req.scans.len() > MAX_SCANS_PER_REPORT {
        return Err(AppError::Invalid(format!(
            "{} scans in one report, at most {MAX_SCANS_PER_REPORT}",
            req.scans.len()
        )));
    }
    for s in &req.scans {
        check_cell(st.dims, s.cell, "scanned cell")?;
    }
    if let Some(why) = req.fix.as_ref().and_then(|f| f.invalid_reason()) {
        return Err(AppError::Invalid(why));
    }
    let (seq, fix) = (req.seq, req.fix);
    let (report, held) = mapping::agent_report(req);
    let answer = send(&st, |reply| Command::Report {
        id,
        report,
        held,
        reply,
    })
    .await?;
    let answer = mapping::report_response(answer);
    if !answer.duplicate {
        st.shared.positions.note(id, seq, fix, now_ms());
    }
    Ok(Json(answer))
}

async fn upload(
    State(st): State<AppState>,
    Extension(caller): Extension<Caller>,
    body: Bytes,
) -> Result<Response, AppError> {
    let arch = st.shared.lock().fed.architecture();
    let body = body.to_vec();
    let decoded = tokio::task::spawn_blocking(move || {
        federation::decode(&body, arch.as_ref()).map(|d| (d, body))
    })
    .await
    .map_err(|e| AppError::Internal(format!("decoder task failed: {e}")))?;
    let (decoded, body) = match decoded {
        Ok(d) => d,
        Err(e) => {
            st.shared.metrics.reject(e.label());
            return Err(AppError::Invalid(e.to_string()));
        }
    };
    let id = decoded.envelope.agent_id;
    if let Err(e) = authorize(caller, id) {
        st.shared.metrics.reject("wrong_agent");
        return Err(e);
    }
    let ans: UploadResponse = send(&st, |reply| Command::Upload {
        id,
        decoded: Box::new(decoded),
        body,
        reply,
    })
    .await?;
    let mut resp = Json(&ans).into_response();
    if let Some(v) = ans
        .model_version
        .and_then(|v| HeaderValue::from_str(&v.to_string()).ok())
    {
        resp.headers_mut().insert(MODEL_VERSION_HEADER, v);
    }
    Ok(resp)
}

async fn get_model(State(st): State<AppState>) -> Result<Response, AppError> {
    let Some((version, bytes)) = st
        .shared
        .lock()
        .fed
        .latest()
        .map(|m| (m.version, Arc::clone(&m.bytes)))
    else {
        return Err(AppError::NotFound("no global model yet".into()));
    };
    let mut resp = (StatusCode::OK, bytes.as_ref().clone()).into_response();
    let h = resp.headers_mut();
    h.insert(
        header::CONTENT_TYPE,
        HeaderValue::from_static("application/octet-stream"),
    );
    if let Ok(v) = HeaderValue::from_str(&version.to_string()) {
        h.insert(MODEL_VERSION_HEADER, v);
    }
    Ok(resp)
}

async fn health(State(st): State<AppState>) -> (StatusCode, Json<HealthResponse>) {
    if st.shared.is_poisoned() {
        (
            StatusCode::SERVICE_UNAVAILABLE,
            Json(HealthResponse {
                status: "degraded".into(),
            }),
        )
    } else {
        (
            StatusCode::OK,
            Json(HealthResponse {
                status: "ok".into(),
            }),
        )
    }
}

async fn status(State(st): State<AppState>) -> Json<StatusResponse> {
    let now = now_ms();
    let mut body = crate::outputs::view::status(&st.shared.lock(), &st.scenario_name, now);
    body.teams = st.shared.teams.statuses(now);
    st.shared.positions.annotate(&mut body.agents, now);
    Json(body)
}

async fn coverage(State(st): State<AppState>) -> Json<CoverageResponse> {
    let body = crate::outputs::view::coverage(&st.shared.lock().mission);
    Json(body)
}

async fn metrics(State(st): State<AppState>) -> Response {
    (
        [(
            header::CONTENT_TYPE,
            "application/openmetrics-text; version=1.0.0; charset=utf-8",
        )],
        st.shared.metrics.encode(),
    )
        .into_response()
}
