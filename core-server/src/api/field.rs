//! People in the loop: the commander's verdicts on finds (`POST /v1/finds/verdict`) and the
//! ICS exports of what everyone did (`GET /v1/export/ics214`, `GET /v1/export/ics204`).
//!
//! A verdict takes the commander's token and only it (`DIR/commander/token` from
//! `xface-core init`): an agent's valid token gets 403, no token or an unknown one 401. A core
//! run without a token file (a loopback test mission) takes verdicts from anyone, as it takes
//! reports. The live page sends the token it was given (the viewer cookie, or one typed in).

use axum::Json;
use axum::extract::State;
use axum::http::HeaderMap;
use axum::response::Response;
use xface_protocol::wire::{MAX_NOTE_CHARS, VerdictRequest, VerdictResponse};

use crate::api::auth::bearer_token;
use crate::api::context::{
    AppJson, AppState, check_cell, cookie, export_response, file_stem, send,
};
use crate::api::error::AppError;
use crate::api::limits::VIEW_COOKIE;
use crate::api::mapping;
use crate::operation::command::Command;
use crate::operation::exchange::Actor;
use crate::operation::state::now_ms;
use crate::outputs::export::ics::{AssignedResource, ics204, ics214};

/// 401 or 403 unless the caller holds the commander's token (in the `Authorization` header,
/// or the viewer cookie the live page was opened with).
fn require_commander(st: &AppState, headers: &HeaderMap) -> Result<(), AppError> {
    if st.open {
        return Ok(());
    }
    let token = bearer_token(headers).or_else(|| cookie(headers, VIEW_COOKIE));
    st.tokens.current().check_commander(token)
}

/// A note as stored: at most [`MAX_NOTE_CHARS`], control characters other than line breaks
/// refused (they would garble the CSV readers and terminals the log goes to).
pub fn check_note(note: Option<String>) -> Result<String, AppError> {
    let note = note.unwrap_or_default();
    let chars = note.chars().count();
    if chars > MAX_NOTE_CHARS {
        return Err(AppError::Invalid(format!(
            "note of {chars} characters, at most {MAX_NOTE_CHARS}"
        )));
    }
    if note.chars().any(|c| c.is_control() && c != '\n') {
        return Err(AppError::Invalid(
            "note holds a control character (only line breaks are allowed)".into(),
        ));
    }
    Ok(note.trim().to_owned())
}

/// `POST /v1/finds/verdict`.
pub async fn verdict(
    State(st): State<AppState>,
    headers: HeaderMap,
    AppJson(req): AppJson<VerdictRequest>,
) -> Result<Json<VerdictResponse>, AppError> {
    require_commander(&st, &headers)?;
    check_cell(st.dims, req.cell, "cell")?;
    let note = check_note(req.note.clone())?;
    let order = mapping::verdict_order(&req, Actor::Commander, note);
    let answer = send(&st, |reply| Command::Verdict { order, reply }).await?;
    Ok(Json(mapping::verdict_response(req.cell, answer)))
}

/// `GET /v1/export/ics214`: the activity log as CSV.
pub async fn export_ics214(State(st): State<AppState>) -> Response {
    let (log, thinned) = {
        let core = st.shared.lock();
        let (log, thinned) = core.mission.log();
        (log.to_vec(), thinned)
    };
    let body = ics214(&st.scenario_name, &log, thinned, st.geo.as_deref());
    let name = format!("{}-ics214", file_stem(&st.scenario_name));
    export_response("text/csv; charset=utf-8", &name, "csv", body)
}

/// `GET /v1/export/ics204`: the assignment list as CSV, for the operational period from the
/// mission's first logged activity to now.
pub async fn export_ics204(State(st): State<AppState>) -> Response {
    let now = now_ms();
    let (resources, blocked, from) = {
        let core = st.shared.lock();
        let m = &core.mission;
        let resources: Vec<AssignedResource> = m
            .agents()
            .values()
            .map(|a| AssignedResource {
                id: a.id,
                kind: a.kind,
                active: a.active,
                position: a.position,
                sector_cells: m.sector_size(a.id),
                target: m.target_of(a.id),
            })
            .collect();
        let dims = m.map.dims;
        let blocked: Vec<_> = m.blocked().iter().map(|&i| dims.cell(i as usize)).collect();
        let from = m.log().0.first().map_or(now, |e| e.at_ms);
        (resources, blocked, from)
    };
    let body = ics204(
        &st.scenario_name,
        (from, now),
        &resources,
        &blocked,
        st.geo.as_deref(),
    );
    let name = format!("{}-ics204", file_stem(&st.scenario_name));
    export_response("text/csv; charset=utf-8", &name, "csv", body)
}
