//! Responders with phones: the page (`GET /responder`), their assignment
//! (`GET /v1/responder/assignment`) and their presses (`POST /v1/responder/press`).
//!
//! A responder is an agent of kind `responder` with its kit's token: the page is opened as
//! `/responder?token=TOKEN` (the token then lives in the viewer cookie, as for `/`), and every
//! call names the responder by that token (or, on a core without a token file, by `id`).
//! A press is placed on the grid through `[geo]` (409 without) and becomes that responder's
//! report, numbered by the page: a replay is answered and not applied again, so a press sent
//! twice over a flaky link counts once. On top of the report:
//!
//! - `nobody`: the report carries a negative scan of the cell (a responder's, weighed with
//!   the responders' detection rate) and the log records the search;
//! - `found`: a verified find by that responder (the belief takes the cell as holding
//!   someone), `alive` or `deceased` in the note;
//! - `blocked`: the cell leaves planning and shows blocked on the map.
//!
//! Mission time for a phone is wall time since the mission's first logged activity, in
//! scenario ticks: a phone has no step counter of its own.

use axum::Json;
use axum::extract::{RawQuery, State};
use axum::http::HeaderMap;
use axum::response::Response;
use xface_protocol::geo::LatLonDeg;
use xface_protocol::picture::grid::Cell;
use xface_protocol::scenario::AgentKind;
use xface_protocol::wire::{
    FoundState, MAX_JSON_INT, PositionFix, PressAction, PressRequest, ResponderAssignment,
    TargetPlace,
};

use crate::api::auth::bearer_token;
use crate::api::context::{AppJson, AppState, cookie, embedded_page, send};
use crate::api::error::AppError;
use crate::api::field::check_note;
use crate::api::limits::VIEW_COOKIE;
use crate::operation::command::Command;
use crate::operation::exchange::{
    Actor, AgentReport, FieldWord, Held, Joining, Scan, Verdict, VerdictOrder,
};
use crate::operation::state::now_ms;
use crate::outputs::geo::{CellMgrs, GeoFrame};

/// The responder's page, embedded in the binary.
pub const PAGE: &str = include_str!("../../assets/responder.html");

/// `GET /responder`.
pub async fn page() -> Response {
    embedded_page(PAGE)
}

/// The responder a call comes from: its token's agent (in the header or the viewer cookie),
/// or on an open core the `id` it names.
fn responder_id(st: &AppState, headers: &HeaderMap, id: Option<u64>) -> Result<u32, AppError> {
    if st.open {
        let id = id.ok_or_else(|| {
            AppError::Invalid("this core has no token file: name the responder with `id`".into())
        })?;
        return u32::try_from(id)
            .map_err(|_| AppError::Invalid(format!("id {id} is not in [0, {}]", u32::MAX)));
    }
    let tokens = st.tokens.current();
    let token = bearer_token(headers)
        .or_else(|| cookie(headers, VIEW_COOKIE))
        .ok_or_else(|| {
            AppError::Unauthorized(
                "no token: open the page as /responder?token=TOKEN (the responder's kit)".into(),
            )
        })?;
    if tokens.is_commander(token) {
        return Err(AppError::Forbidden(
            "the commander's token names no responder: open the page with a responder's kit token"
                .into(),
        ));
    }
    let id = tokens.check_token(token)?;
    st.limiter.take(id)?;
    Ok(id)
}

fn frame_of(st: &AppState) -> Result<&GeoFrame, AppError> {
    st.geo.as_deref().ok_or_else(|| {
        AppError::Conflict(
            "this mission has no [geo] table: a phone's position cannot be placed on its grid"
                .into(),
        )
    })
}

fn place(frame: &GeoFrame, cell: Cell) -> TargetPlace {
    let p = frame.cell_centre(cell);
    TargetPlace {
        cell,
        mgrs: frame.mgrs(cell),
        lat: p.lat,
        lon: p.lon,
    }
}

/// The assignment as it stands now.
fn assignment(st: &AppState, frame: &GeoFrame, id: u32) -> ResponderAssignment {
    let core = st.shared.lock();
    let m = &core.mission;
    let rec = m.agents().get(&id);
    ResponderAssignment {
        id,
        last_seq: rec.map_or(0, |a| a.last_seq),
        cell: rec.map(|a| a.position),
        target: m.target_of(id).map(|c| place(frame, c)),
        duplicate: false,
        map_version: m.version(),
    }
}

/// `GET /v1/responder/assignment`.
pub async fn get_assignment(
    State(st): State<AppState>,
    headers: HeaderMap,
    RawQuery(query): RawQuery,
) -> Result<Json<ResponderAssignment>, AppError> {
    let id = responder_id(&st, &headers, query_id(query.as_deref())?)?;
    let frame = frame_of(&st)?;
    Ok(Json(assignment(&st, frame, id)))
}

/// `?id=N`, for a core without a token file: digits only, once.
fn query_id(query: Option<&str>) -> Result<Option<u64>, AppError> {
    let mut ids = query
        .unwrap_or_default()
        .split('&')
        .filter_map(|kv| kv.strip_prefix("id="));
    let Some(raw) = ids.next() else {
        return Ok(None);
    };
    if ids.next().is_some() {
        return Err(AppError::BadRequest("`id` given more than once".into()));
    }
    let canonical = !raw.is_empty() && raw.bytes().all(|b| b.is_ascii_digit());
    canonical
        .then(|| raw.parse::<u64>().ok())
        .flatten()
        .map(Some)
        .ok_or_else(|| AppError::BadRequest(format!("id `{raw}` is not a decimal integer")))
}

/// `POST /v1/responder/press`.
pub async fn press(
    State(st): State<AppState>,
    headers: HeaderMap,
    AppJson(req): AppJson<PressRequest>,
) -> Result<Json<ResponderAssignment>, AppError> {
    let id = responder_id(&st, &headers, req.id)?;
    let frame = frame_of(&st)?;
    if req.seq == 0 || req.seq > MAX_JSON_INT {
        return Err(AppError::Invalid("seq starts at 1".into()));
    }
    let on_earth = (-90.0..=90.0).contains(&req.lat) && (-180.0..=180.0).contains(&req.lon);
    if !on_earth {
        return Err(AppError::Invalid(format!(
            "position ({}, {}) is not a WGS84 latitude and longitude",
            req.lat, req.lon
        )));
    }
    // The phone's fix, as a GPS agent's: `/status` shows its accuracy.
    let fix = PositionFix {
        valid: true,
        accuracy_m: req.accuracy_m,
        age_s: 0.0,
    };
    if let Some(why) = fix.invalid_reason() {
        return Err(AppError::Invalid(why));
    }
    let note = check_note(req.note.clone())?;
    let cell = frame
        .cell_at(LatLonDeg {
            lat: req.lat,
            lon: req.lon,
        })
        .ok_or_else(|| {
            AppError::Invalid(format!(
                "position ({:.6}, {:.6}) is outside the mission's grid",
                req.lat, req.lon
            ))
        })?;
    // Joined on its first press, as a responder; another kind under this id is refused.
    let (joined, step) = {
        let core = st.shared.lock();
        let m = &core.mission;
        if let Some(a) = m.agents().get(&id)
            && a.kind != AgentKind::Responder
        {
            return Err(AppError::Conflict(format!(
                "agent {id} is a {}, not a responder",
                a.kind.as_str()
            )));
        }
        let start = m.log().0.first().map_or_else(now_ms, |e| e.at_ms);
        let tick_ms = (m.scenario.tick_s() * 1000.0).max(1.0);
        let step = (now_ms().saturating_sub(start) as f64 / tick_ms) as u64;
        let last = m.agents().get(&id).map_or(0, |a| a.step);
        (m.agents().contains_key(&id), step.max(last))
    };
    if !joined {
        let joining = Joining {
            kind: AgentKind::Responder,
            position: cell,
            battery: 1.0,
        };
        send(&st, |reply| Command::Join { id, joining, reply }).await?;
    }
    let scans = match req.action {
        PressAction::Nobody => vec![Scan {
            cell,
            detected: false,
        }],
        _ => Vec::new(),
    };
    let report = AgentReport {
        seq: req.seq,
        step,
        position: cell,
        battery: 1.0,
        scans,
    };
    let answer = send(&st, |reply| Command::Report {
        id,
        report,
        held: Held::default(),
        reply,
    })
    .await?;
    if !answer.duplicate {
        st.shared.positions.note(id, req.seq, Some(fix), now_ms());
        match req.action {
            PressAction::Position => {}
            PressAction::Nobody | PressAction::Blocked => {
                let word = if req.action == PressAction::Nobody {
                    FieldWord::Searched
                } else {
                    FieldWord::Blocked { note }
                };
                send(&st, |reply| Command::Word {
                    agent: id,
                    cell,
                    word,
                    reply,
                })
                .await?;
            }
            PressAction::Found => {
                let state = match req.found.unwrap_or(FoundState::Alive) {
                    FoundState::Alive => "alive",
                    FoundState::Deceased => "deceased",
                };
                let note = if note.is_empty() {
                    format!("found {state}")
                } else {
                    format!("found {state}: {note}")
                };
                let order = VerdictOrder {
                    cell,
                    verdict: Verdict::Verified,
                    by: Actor::Agent(id),
                    note,
                };
                match send(&st, |reply| Command::Verdict { order, reply }).await {
                    // Already verified by someone: the find stands, nothing to refuse.
                    Ok(_) | Err(AppError::Conflict(_)) => {}
                    Err(e) => return Err(e),
                }
            }
        }
    }
    let mut out = assignment(&st, frame, id);
    out.duplicate = answer.duplicate;
    // The answer's target is the one this report was given (the state may have moved on).
    out.target = answer.tasking.next_target.map(|c| place(frame, c));
    Ok(Json(out))
}
