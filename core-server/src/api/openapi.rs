//! The OpenAPI 3.1 document served at `/openapi.json`.
//!
//! Written as data rather than derived (utoipa): the wire types live in `xface-protocol`,
//! which stays free of HTTP-documentation dependencies. A test checks that the document and
//! the router name the same routes ([`ROUTES`]); the core's integration tests check that live
//! answers carry exactly the documented fields, and `deploy/schemathesis.sh` fuzzes a live core
//! against the document.
//!
//! # Exact for one core
//!
//! The document states every bound the core enforces, so it depends on the core that serves
//! it ([`DocConfig`]): the grid (cells are `[x, y]` with `x < width`, `y < height`), the body
//! limits, and the auth mode. With a token file, writes and `GET /v1/model` need a bearer
//! token and may answer 401, 403 and 429; without one they are open, declare no security and
//! never answer those. `--protect-reads` adds a token to the reads and the live views.
//!
//! Integers in requests are at most 2^53 - 1 ([`MAX_JSON_INT`]) and may carry a zero fraction
//! (`3.0`), as JSON Schema's `integer` allows. Requests may hold fields the core does not know:
//! they are ignored (protocol 1.1), so no request schema closes `additionalProperties`.

use serde_json::{Map, Value, json};
use xface_protocol::picture::belief::{FEATURE_NAMES, FEATURES};
use xface_protocol::picture::grid::Dims;
use xface_protocol::wire::{
    MAX_JSON_INT, MAX_NOTE_CHARS, MODEL_VERSION_HEADER, PROTOCOL_MAJOR, PROTOCOL_MINOR, PositionFix,
};

use crate::api::limits::{MAX_SCANS_PER_REPORT, VIEW_COOKIE};

/// Every route as `(method, path)`, the router's and the document's.
pub const ROUTES: &[(&str, &str)] = &[
    ("get", "/health"),
    ("get", "/status"),
    ("get", "/coverage"),
    ("get", "/metrics"),
    ("get", "/openapi.json"),
    ("post", "/v1/agents/{id}/join"),
    ("post", "/v1/agents/{id}/report"),
    ("post", "/v1/model"),
    ("get", "/v1/model"),
    ("get", "/"),
    ("get", "/v1/events"),
    ("get", "/v1/export/geojson"),
    ("get", "/v1/export/gpx"),
    ("get", "/v1/export/kml"),
    ("get", "/v1/export/ics214"),
    ("get", "/v1/export/ics204"),
    ("post", "/v1/finds/verdict"),
    ("get", "/responder"),
    ("get", "/v1/responder/assignment"),
    ("post", "/v1/responder/press"),
];

/// What the document depends on: the serving core's grid, limits and auth mode.
#[derive(Clone, Copy, Debug)]
pub struct DocConfig {
    pub dims: Dims,
    /// Largest JSON request body (`--max-json-bytes`).
    pub json_bytes: usize,
    /// Largest upload body.
    pub upload_bytes: usize,
    /// A token file is set: writes and `GET /v1/model` need a bearer token.
    pub auth: bool,
    /// `--protect-reads` (only with `auth`): reads and live views need a token too.
    pub protect_reads: bool,
    /// The scenario has `[geo]`: the exports answer.
    pub geo: bool,
}

impl DocConfig {
    fn reads_protected(&self) -> bool {
        self.auth && self.protect_reads
    }
}

/// Every error code the core sends, by status.
const ERROR_CODES: &[&str] = &[
    "unauthorized",
    "forbidden",
    "bad_request",
    "invalid",
    "not_found",
    "conflict",
    "incompatible_protocol",
    "payload_too_large",
    "rate_limited",
    "unavailable",
    "internal",
];

fn uint(max: u64, format: &str) -> Value {
    json!({"type": "integer", "minimum": 0, "maximum": max, "format": format})
}

fn described(mut schema: Value, what: &str) -> Value {
    schema["description"] = json!(what);
    schema
}

/// A request integer: JSON-safe (at most 2^53 - 1).
fn json_int(min: u64, what: &str) -> Value {
    json!({"type": "integer", "minimum": min, "maximum": MAX_JSON_INT, "format": "uint64",
           "description": what})
}

/// A counter in an answer.
fn count(what: &str) -> Value {
    json!({"type": "integer", "minimum": 0, "format": "uint64", "description": what})
}

fn nullable_count(what: &str) -> Value {
    json!({"type": ["integer", "null"], "minimum": 0, "format": "uint64", "description": what})
}

fn prob(what: &str) -> Value {
    json!({"type": "number", "minimum": 0, "maximum": 1, "format": "double", "description": what})
}

fn seconds(what: &str) -> Value {
    json!({"type": "number", "minimum": 0, "format": "double", "description": what})
}

fn schema_ref(name: &str) -> Value {
    json!({"$ref": format!("#/components/schemas/{name}")})
}

/// A cell of this core's grid: `[x, y]`, `0 <= x < width`, `0 <= y < height`.
fn cell(d: Dims) -> Value {
    json!({"type": "array", "minItems": 2, "maxItems": 2,
        "prefixItems": [
            described(uint(u64::from(d.width.saturating_sub(1)), "uint16"), "x, the column"),
            described(uint(u64::from(d.height.saturating_sub(1)), "uint16"), "y, the row")],
        "items": false,
        "description": format!("[x, y] on this core's {}x{} grid: x the column, y the row, \
            [0, 0] the north-west corner", d.width, d.height)})
}

/// An object whose properties are all always present (answers: serde writes every field).
fn answer(what: &str, props: Value) -> Value {
    let required: Vec<String> = props
        .as_object()
        .map(|p| p.keys().cloned().collect())
        .unwrap_or_default();
    json!({"type": "object", "description": what, "required": required, "properties": props})
}

/// A fixed-length row-major array of this grid.
fn per_cell(d: Dims, items: Value, what: &str) -> Value {
    json!({"type": "array", "items": items, "minItems": d.cells(), "maxItems": d.cells(),
           "description": format!("{what}, row-major: index y * width + x")})
}

/// The most scans a report may hold on this core: the core's bound, or fewer when the body
/// limit is reached first (a scan of this grid is at most `{"cell": [X, Y], "detected":
/// false}, ` with the coordinates' digits, and the rest of a report fits in 512 bytes).
fn max_scans(cfg: &DocConfig) -> usize {
    let digits = |v: u16| v.saturating_sub(1).to_string().len();
    let per_scan = 36 + digits(cfg.dims.width) + digits(cfg.dims.height);
    MAX_SCANS_PER_REPORT.min(cfg.json_bytes.saturating_sub(512) / per_scan)
}

fn join_request(cfg: &DocConfig) -> Value {
    json!({"type": "object", "required": ["kind", "position", "battery"],
    "description": "fields the core does not know are ignored (protocol 1.1); a wrong type or an out-of-range value is refused with 422",
    "properties": {
        "kind": {"type": "string", "enum": ["responder", "drone", "robot"]},
        "position": cell(cfg.dims),
        "battery": prob("battery level"),
        "protocol": {"anyOf": [schema_ref("ProtocolVersion"), {"type": "null"}],
            "description": format!("the protocol version the agent speaks; absent or null: 1.0 (an agent from before versions). \
                This core speaks {PROTOCOL_MAJOR}.{PROTOCOL_MINOR} and accepts any {PROTOCOL_MAJOR}.x; another major is refused with 409 incompatible_protocol")}
    }})
}

fn report_request(cfg: &DocConfig) -> Value {
    let scan = json!({"type": "object", "required": ["cell", "detected"],
        "properties": {"cell": cell(cfg.dims), "detected": {"type": "boolean"}}});
    json!({"type": "object", "required": ["seq", "step", "position", "battery"],
    "description": "fields the core does not know are ignored (protocol 1.1); a wrong type or an out-of-range value is refused with 422",
    "properties": {
        "seq": json_int(1, "per-agent report number from 1; at or below the last applied one: a replay, answered but not applied again"),
        "step": json_int(0, "the agent's step counter; times the scenario's tick, mission time"),
        "position": cell(cfg.dims),
        "battery": prob("battery level"),
        "scans": {"type": "array", "items": scan, "maxItems": max_scans(cfg),
            "description": format!("cells scanned since the previous report; at most {MAX_SCANS_PER_REPORT}, and the whole body at most {} bytes (413 beyond)", cfg.json_bytes)},
        "known_version": {"type": ["integer", "null"], "minimum": 0, "maximum": MAX_JSON_INT, "format": "uint64",
            "description": "the map version the agent holds: the answer lists the cells changed after it; absent or null: how far the core's last answer got"},
        "known_sector": {"type": ["integer", "null"], "minimum": 0, "maximum": MAX_JSON_INT, "format": "uint64",
            "description": "sector_fingerprint of the sector the agent holds: while unchanged, answers leave its cells out"},
        "fix": {"anyOf": [schema_ref("PositionFix"), {"type": "null"}],
            "description": "the positioning device's state (GPS, protocol 1.2); absent or null: the position is the agent's own"}
    }})
}

/// The report's `fix` (protocol 1.2): live in `/status`, never journaled.
fn position_fix() -> Value {
    json!({"type": "object", "required": ["valid", "age_s"],
    "description": "the agent's positioning device at this report; valid false: no fix now, position is the last fixed cell (shown stale)",
    "properties": {
        "valid": {"type": "boolean", "description": "the device has a fix now"},
        "accuracy_m": {"type": ["number", "null"], "minimum": 0, "maximum": PositionFix::MAX_ACCURACY_M, "format": "double",
            "description": "estimated horizontal error of the last fix, metres (gpsd eph); null: unknown"},
        "age_s": {"type": "number", "minimum": 0, "maximum": PositionFix::MAX_AGE_S, "format": "double",
            "description": "seconds since the last valid fix when the report was made"}
    }})
}

fn assignment(d: Dims) -> Value {
    answer(
        "the agent's sector and where to go next",
        json!({
            "sector_version": count("increases whenever the sectors are recomputed"),
            "sector": {"type": "array", "items": cell(d), "maxItems": d.cells(), "description": "the sector's cells, row-major; empty when sector_omitted"},
            "sector_fingerprint": {"type": "integer", "minimum": 0, "maximum": MAX_JSON_INT, "format": "uint64", "description": "FNV-1a over the sector's (x, y) as u16 LE, cut to 53 bits"},
            "sector_omitted": {"type": "boolean", "description": "the sector is the report's known_sector: keep it"},
            "next_target": {"oneOf": [cell(d), {"type": "null"}], "description": "the cell to scan next; null when the sector is empty"}
        }),
    )
}

fn join_response() -> Value {
    answer(
        "the core's answer to a join",
        json!({
            "id": described(uint(u64::from(u32::MAX), "uint32"), "the agent's id"),
            "last_seq": {"type": "integer", "minimum": 0, "maximum": MAX_JSON_INT, "format": "uint64", "description": "the highest applied report seq (0 for none): continue numbering after it"},
            "assignment": schema_ref("Assignment"),
            "map_version": count("the shared map's version"),
            "model_version": nullable_count("the newest global model's version; null before the first"),
            "protocol": described(schema_ref("ProtocolVersion"), "the protocol version this core speaks")
        }),
    )
}

fn report_response(d: Dims) -> Value {
    answer(
        "the core's answer to a report",
        json!({
            "seq": {"type": "integer", "minimum": 1, "maximum": MAX_JSON_INT, "format": "uint64"},
            "duplicate": {"type": "boolean", "description": "this (id, seq) had been applied before: nothing was applied now"},
            "assignment": schema_ref("Assignment"),
            "map_version": count("the shared map's version after this report"),
            "changes": {"type": "array", "items": schema_ref("CellChange"), "description": "cells changed after the agent's known version, by any agent"},
            "confirmed": {"type": "array", "items": cell(d), "description": "cells this report confirmed"},
            "model_version": nullable_count("the newest global model's version"),
            "truncated": {"type": "boolean", "description": "changes cut at the core's bound: complete through changes_through only"},
            "changes_through": nullable_count("the map version changes is complete through"),
            "teammates": {"type": "array", "items": cell(d), "description": "where the other active agents last reported standing"},
            "belief": described(schema_ref("BeliefStatus"), "the core's belief after this report")
        }),
    )
}

fn status_schema() -> Value {
    answer(
        "mission status",
        json!({
            "agents": {"type": "array", "items": schema_ref("AgentStatus")},
            "agents_active": count("agents heard from within the timeout"),
            "confirmed_survivors": count("confirmed survivors"),
            "coverage_ratio": prob("share of free cells scanned at least once"),
            "model_version": nullable_count("the newest global model's version"),
            "rounds": count("federation rounds closed"),
            "sim_time_s": seconds("mission time: the largest reported step times the tick"),
            "map_version": count("the shared map's version"),
            "reports": count("reports applied, all agents"),
            "scenario": {"type": "string"},
            "belief": described(schema_ref("BeliefStatus"), "the current belief"),
            "teams": {"type": "array", "items": schema_ref("TeamStatus"),
                      "description": "other teams whose shared maps this core folds in (--team/--nats; empty without)"},
            "region_model": described(schema_ref("RegionModel"), "the hierarchical federation (--team/--nats): the team's own model and the last region merge"),
            "region_prior": described(schema_ref("RegionPrior"), "the same for the survivor prior (--team/--nats): the team's own adapted prior and the last region merge of all teams' priors, the belief's anchor"),
            "finds": {"type": "array", "items": schema_ref("Find"),
                      "description": "cells this team's agents detected that are confirmed, or unconfirmed with a posterior above 0.5 (pending finds), in order of their first positive"}
        }),
    )
}

fn team_status() -> Value {
    answer(
        "another team, as far as this core has heard",
        json!({
            "id": {"type": "string", "pattern": "^[a-z0-9_-]{1,32}$"},
            "last_heard_s": seconds("seconds since anything of the team was received"),
            "cells_scanned": count("cells the team scanned"),
            "confirmed": count("cells the team confirmed"),
            "agents": count("the team's agents this core's sectors make room for (0 once the team has been silent longer than seats are kept)")
        }),
    )
}

/// The teams a region merge left out.
fn skipped_teams() -> Value {
    json!({"type": "array", "items": {"type": "string", "pattern": "^[a-z0-9_-]{1,32}$"},
           "description": "teams it left out (another architecture, bad values)"})
}

fn region_model() -> Value {
    answer(
        "the team's model and the last region merge of all teams' models",
        json!({
            "team_model_version": nullable_count("the global version of the newest model a local round made (what the team shares); null before"),
            "version": nullable_count("the global version the last region merge was installed as; null before the first"),
            "teams": {"type": "array", "items": schema_ref("RegionTeam"), "description": "the teams that merge took in, by id"},
            "skipped": skipped_teams()
        }),
    )
}

fn region_prior() -> Value {
    answer(
        "the team's adapted prior and the last region merge of all teams' priors",
        json!({
            "team_prior_version": nullable_count("the version of the team's own adapted prior (its belief's refit count: what the team shares); null before the first refit"),
            "version": nullable_count("the last region prior's version (installs counted from 1); null before the first"),
            "teams": {"type": "array", "items": schema_ref("RegionTeam"), "description": "the teams it took in, by id (samples: their labelled cells; reliability: 1)"},
            "skipped": skipped_teams(),
            "weights": {"type": "array", "items": {"type": "number", "format": "double"}, "maxItems": FEATURES,
                "description": format!("its weights, the belief's anchor, one per feature ({}); empty before the first", FEATURE_NAMES.join(", "))}
        }),
    )
}

fn region_team() -> Value {
    answer(
        "one team's model (or prior) as the last region merge took it in",
        json!({
            "id": {"type": "string", "pattern": "^[a-z0-9_-]{1,32}$"},
            "version": count("that team's own model (or prior) version"),
            "samples": count("uploads merged into it (a prior: the free cells the team scanned)"),
            "reliability": prob("their mean Eq. 3 weight; the team weighs samples x reliability")
        }),
    )
}

fn agent_status(d: Dims) -> Value {
    answer(
        "one agent as the core sees it",
        json!({
            "id": uint(u64::from(u32::MAX), "uint32"),
            "kind": {"type": "string", "enum": ["responder", "drone", "robot"]},
            "position": cell(d),
            "battery": prob("battery level"),
            "active": {"type": "boolean", "description": "heard from within the timeout"},
            "last_seen_s": seconds("seconds since the core last heard from the agent"),
            "comm_success_rate": prob("applied reports over reports numbered plus replays"),
            "reports": count("reports applied"),
            "scans": count("scans in applied reports"),
            "scans_applied": count("of those, scans that changed the map"),
            "last_seq": {"type": "integer", "minimum": 0, "maximum": MAX_JSON_INT, "format": "uint64"},
            "step": {"type": "integer", "minimum": 0, "maximum": MAX_JSON_INT, "format": "uint64"},
            "sector_size": {"type": "integer", "minimum": 0, "maximum": d.cells(), "format": "uint64"},
            "next_target": {"oneOf": [cell(d), {"type": "null"}]},
            "position_stale": {"type": ["boolean", "null"], "description": "the last report said the positioning device has no fix: position is its last fixed cell; null: no device (simulated position) or unknown since the core started"},
            "position_accuracy_m": {"type": ["number", "null"], "minimum": 0, "format": "double", "description": "estimated horizontal error of the last fix, metres; null: unknown"},
            "position_age_s": {"type": ["number", "null"], "minimum": 0, "format": "double", "description": "seconds since the agent's last valid fix, as of this answer; null: unknown"}
        }),
    )
}

fn coverage(d: Dims) -> Value {
    answer(
        "the shared map",
        json!({
            "width": {"type": "integer", "const": d.width, "format": "uint16"},
            "height": {"type": "integer", "const": d.height, "format": "uint16"},
            "obstacles": per_cell(d, json!({"type": "boolean"}), "obstacle per cell"),
            "scans": per_cell(d, uint(u64::from(u32::MAX), "uint32"), "team scans per cell"),
            "heatmap": per_cell(d, prob("P(survivor)"), "P(survivor) per cell"),
            "sectors": per_cell(d, json!({"type": "integer", "minimum": -1, "maximum": u32::MAX, "format": "int64"}), "owning agent id per cell, -1 for none"),
            "confirmed": per_cell(d, json!({"type": "boolean"}), "confirmed survivor per cell"),
            "confirmations": {"type": "array", "items": schema_ref("Confirmation")},
            "map_version": count("the shared map's version")
        }),
    )
}

fn small_schemas(d: Dims) -> Map<String, Value> {
    let mut s = Map::new();
    s.insert(
        "Error".into(),
        answer(
            "every failed call",
            json!({"error": {"type": "string", "enum": ERROR_CODES, "description": "machine-readable code"},
                   "detail": {"type": "string", "description": "what went wrong, for a person"}}),
        ),
    );
    s.insert(
        "Health".into(),
        answer(
            "liveness",
            json!({"status": {"type": "string", "enum": ["ok", "degraded"], "description": "degraded: the journal cannot make writes durable"}}),
        ),
    );
    s.insert(
        "ProtocolVersion".into(),
        json!({"type": "object", "required": ["major", "minor"],
            "description": "a protocol version; fields the core does not know are ignored",
            "properties": {"major": uint(u64::from(u16::MAX), "uint16"), "minor": uint(u64::from(u16::MAX), "uint16")}}),
    );
    s.insert(
        "CellChange".into(),
        answer(
            "one cell of the shared map as it is now",
            json!({"cell": cell(d), "heat": prob("P(survivor) after the team's scans"),
                   "scans": uint(u64::from(u32::MAX), "uint32"), "positives": uint(u64::from(u32::MAX), "uint32"),
                   "confirmed": {"type": "boolean"}}),
        ),
    );
    s.insert(
        "UploadResponse".into(),
        answer(
            "the core's answer to an upload",
            json!({"duplicate": {"type": "boolean", "description": "this upload had been accepted before (same agent and round)"},
                   "round": count("the round the upload counts in"),
                   "model_version": nullable_count("the global model version after this upload"),
                   "round_closed": {"type": "boolean", "description": "this upload closed the round"}}),
        ),
    );
    s.insert(
        "Confirmation".into(),
        answer(
            "one confirmed survivor",
            json!({"cell": cell(d), "time_s": seconds("mission time of the confirming report"),
                   "agents": {"type": "array", "items": uint(u64::from(u32::MAX), "uint32"), "description": "agents whose positives confirmed it, in order"},
                   "posterior": prob("P(survivor | the cell's scans) when it was confirmed (at least the scenario's confirm_posterior)")}),
        ),
    );
    s.insert(
        "Find".into(),
        answer(
            "a cell that may hold a survivor",
            json!({"cell": cell(d),
                   "state": {"type": "string", "enum": ["pending", "confirmed", "verified", "rejected"], "description": "pending: unconfirmed with a posterior above 0.5, worth a rescan; confirmed: the sensors' rule held (scan_requirement positives and the posterior at confirm_posterior), still unverified; verified: a person confirmed it (the commander's verdict, or a responder who found someone), final; rejected: the commander judged it a false alarm, the belief takes the cell as empty"},
                   "posterior": prob("P(survivor | the cell's scans) under the current sensor model; for a confirmed cell, when it was confirmed"),
                   "positives": uint(u64::from(u32::MAX), "uint32"),
                   "scans": uint(u64::from(u32::MAX), "uint32"),
                   "first_s": seconds("mission time of its first positive (of the verdict, for a cell nobody detected)"),
                   "verdict": {"oneOf": [schema_ref("FindVerdict"), {"type": "null"}], "description": "the person's word, for verified and rejected finds"}}),
        ),
    );
    s.insert(
        "FindVerdict".into(),
        answer(
            "who settled a find, how and when",
            json!({"verdict": {"type": "string", "enum": ["verified", "rejected"]},
                   "by": {"type": "string", "description": "`commander`, or `agent N` for a responder who found someone"},
                   "note": {"type": "string", "maxLength": MAX_NOTE_CHARS, "description": "on what evidence"},
                   "at_ms": count("wall-clock time, ms since the Unix epoch"),
                   "time_s": seconds("mission time")}),
        ),
    );
    s.insert(
        "VerdictRequest".into(),
        json!({"type": "object", "required": ["cell", "verdict"],
               "description": "the commander's verdict on a pending or sensor-confirmed find",
               "properties": {"cell": cell(d),
                   "verdict": {"type": "string", "enum": ["verified", "rejected"], "description": "verified: someone is there (final); rejected: nobody is, a false alarm of the sensors that saw it"},
                   "note": {"type": ["string", "null"], "maxLength": MAX_NOTE_CHARS, "pattern": "^[^\\u0000-\\u0009\\u000b-\\u001f\\u007f-\\u009f]*$",
                            "description": format!("on what evidence; at most {MAX_NOTE_CHARS} characters, no control characters but line breaks")}}}),
    );
    let place = json!({"type": "object", "required": ["cell", "mgrs", "lat", "lon"], "properties": {
        "cell": cell(d), "mgrs": {"type": ["string", "null"], "description": "MGRS of the cell's centre, 1 m"},
        "lat": {"type": "number", "minimum": -90, "maximum": 90, "format": "double"},
        "lon": {"type": "number", "minimum": -180, "maximum": 180, "format": "double"}}});
    s.insert(
        "ResponderAssignment".into(),
        answer(
            "where a responder is sent",
            json!({"id": uint(u64::from(u32::MAX), "uint32"),
                   "last_seq": count("the last press applied (0: none): number on from it"),
                   "cell": {"oneOf": [cell(d), {"type": "null"}], "description": "the cell the core has the responder in"},
                   "target": {"oneOf": [place, {"type": "null"}], "description": "where to search next"},
                   "duplicate": {"type": "boolean", "description": "with a press: it had been applied before"},
                   "map_version": count("the map version")}),
        ),
    );
    s.insert(
        "PressRequest".into(),
        json!({"type": "object", "required": ["seq", "lat", "lon", "action"],
               "description": "one press of the responder's page, at the phone's position",
               "properties": {
                   "seq": json_int(1, "numbered from the assignment's last_seq + 1"),
                   "lat": {"type": "number", "minimum": -90, "maximum": 90, "format": "double"},
                   "lon": {"type": "number", "minimum": -180, "maximum": 180, "format": "double"},
                   "accuracy_m": {"type": ["number", "null"], "minimum": 0, "maximum": PositionFix::MAX_ACCURACY_M, "format": "double"},
                   "action": {"type": "string", "enum": ["position", "nobody", "found", "blocked"]},
                   "found": {"type": ["string", "null"], "enum": ["alive", "deceased", null]},
                   "note": {"type": ["string", "null"], "maxLength": MAX_NOTE_CHARS, "pattern": "^[^\\u0000-\\u0009\\u000b-\\u001f\\u007f-\\u009f]*$"},
                   "id": {"type": ["integer", "null"], "minimum": 0, "maximum": u32::MAX, "format": "uint32", "description": "the responder, on a core without a token file"}}}),
    );
    // On a core without a token file the responder is named in the body.
    let mut open_press = s.get("PressRequest").cloned().unwrap_or_default();
    if let Some(req) = open_press["required"].as_array_mut() {
        req.push(json!("id"));
    }
    open_press["properties"]["id"]["type"] = json!("integer");
    s.insert("PressRequestOpen".into(), open_press);
    s.insert(
        "VerdictResponse".into(),
        answer(
            "the find after the verdict",
            json!({"cell": cell(d),
                   "state": {"type": "string", "enum": ["verified", "rejected"]},
                   "map_version": count("the map version the change was made at"),
                   "unchanged": {"type": "boolean", "description": "the find already stood so (a retried request): nothing changed"}}),
        ),
    );
    let kinds = |what: &str| described(schema_ref("KindValues"), what);
    s.insert("BeliefStatus".into(), answer(
        "the team's belief: sensor estimates (calibrated online by EM over the scans) and the survivor prior model; the heatmap is its posterior",
        json!({
            "false_alarm_prob": prob("estimated false-alarm probability per scanned empty cell"),
            "detection_prob": kinds("estimated detection probability per agent kind"),
            "nominal_false_alarm_prob": prob("the scenario file's value; the estimate started from it, floored at a small positive prior mean"),
            "nominal_detection_prob": kinds("the scenario file's values per agent kind"),
            "prior_version": count("version of the shipped (federated) prior model in use; 0 for the uniform prior (--prior none)"),
            "prior_weights": {"type": "array", "items": {"type": "number", "format": "double"}, "minItems": FEATURES, "maxItems": FEATURES,
                "description": format!("the prior's weights as adapted online, one per feature: {}", FEATURE_NAMES.join(", "))},
            "refits": count("EM refits so far"),
            "learned_prior_share": prob("the learned prior's share of the prior in use, the rest the nominal (uniform) one: the posterior probability, given the team's scans, that the learned prior describes the area")
        }),
    ));
    s.insert(
        "KindValues".into(),
        answer(
            "one probability per agent kind",
            json!({"responder": prob("responder"), "drone": prob("drone"), "robot": prob("robot")}),
        ),
    );
    s
}

fn schemas(cfg: &DocConfig) -> Map<String, Value> {
    let d = cfg.dims;
    let mut s = small_schemas(d);
    s.insert("Cell".into(), cell(d));
    s.insert("JoinRequest".into(), join_request(cfg));
    s.insert("ReportRequest".into(), report_request(cfg));
    s.insert("PositionFix".into(), position_fix());
    s.insert("Assignment".into(), assignment(d));
    s.insert("JoinResponse".into(), join_response());
    s.insert("ReportResponse".into(), report_response(d));
    s.insert("Status".into(), status_schema());
    s.insert("AgentStatus".into(), agent_status(d));
    s.insert("TeamStatus".into(), team_status());
    s.insert("RegionModel".into(), region_model());
    s.insert("RegionPrior".into(), region_prior());
    s.insert("RegionTeam".into(), region_team());
    s.insert("Coverage".into(), coverage(d));
    s
}

/// What a status means on this core; the error body for 4xx and 5xx, none for 408.
fn response(code: u16, cfg: &DocConfig) -> Value {
    let what = match code {
        400 => "malformed: not JSON, not application/json, or a path id that is not a decimal integer in [0, 4294967295] without sign or leading zeros".to_string(),
        401 => "only with --token-file (and, on reads and live views, --protect-reads): no, malformed or unknown bearer token".into(),
        403 => "only with --token-file: the token belongs to another agent".into(),
        404 => "not found".into(),
        408 => "the request took longer than the core's request timeout".into(),
        409 => "conflict".into(),
        413 => format!("the body is over this core's limit ({} bytes for JSON, {} for uploads)", cfg.json_bytes, cfg.upload_bytes),
        422 => "well-formed but invalid: a wrong type, a missing field, an out-of-range value or a cell off the grid".into(),
        429 => "only with --token-file: over the per-agent request rate".into(),
        500 => "internal error".into(),
        503 => "the journal cannot make writes durable (restart the core), or the core is shutting down".into(),
        _ => "error".into(),
    };
    if code == 408 {
        json!({"description": what})
    } else {
        json!({"description": what, "content": {"application/json": {"schema": schema_ref("Error")}}})
    }
}

/// Responses: the given success entries plus the error codes, each with its description.
fn responses(ok: Value, codes: &[u16], cfg: &DocConfig, notes: &[(u16, &str)]) -> Value {
    let mut out = ok.as_object().cloned().unwrap_or_default();
    for &code in codes.iter().chain(&[408]) {
        let mut r = response(code, cfg);
        if let Some((_, note)) = notes.iter().find(|(c, _)| *c == code) {
            r["description"] = json!(note);
        }
        out.insert(code.to_string(), r);
    }
    Value::Object(out)
}

fn json_ok(schema: &str) -> Value {
    json!({"200": {"description": "ok", "content": {"application/json": {"schema": schema_ref(schema)}}}})
}

/// The statuses the write middleware adds with a token file.
fn auth_codes(cfg: &DocConfig) -> &'static [u16] {
    if cfg.auth { &[401, 403, 429] } else { &[] }
}

fn codes(parts: &[&[u16]]) -> Vec<u16> {
    let mut v: Vec<u16> = parts.iter().flat_map(|p| p.iter().copied()).collect();
    v.sort_unstable();
    v.dedup();
    v
}

fn write_security(cfg: &DocConfig) -> Value {
    if cfg.auth {
        json!([{"bearer": []}])
    } else {
        json!([])
    }
}

fn read_security(cfg: &DocConfig) -> Value {
    if cfg.reads_protected() {
        json!([{"bearer": []}])
    } else {
        json!([])
    }
}

fn read_codes(cfg: &DocConfig) -> &'static [u16] {
    if cfg.reads_protected() { &[401] } else { &[] }
}

fn agent_paths(cfg: &DocConfig) -> Map<String, Value> {
    let id_param = json!([{"name": "id", "in": "path", "required": true,
    "schema": uint(u64::from(u32::MAX), "uint32"), "example": 1,
    "description": if cfg.auth {
        "the agent's id: with this core's token file, the id the bearer token names (another id: 403)"
    } else {
        "the agent's id (this core has no token file: any id)"
    }}]);
    let json_body = |s: &str, what: String, example: Value| {
        json!({"required": true, "description": what,
               "content": {"application/json": {"schema": schema_ref(s), "example": example}}})
    };
    let limit = format!("at most {} bytes (413 beyond)", cfg.json_bytes);
    let mut join_ok = json_ok("JoinResponse");
    join_ok["200"]["links"] = json!({"ReportAfterJoin": {"operationId": "report",
        "parameters": {"path.id": "$request.path.id"},
        "description": "the joined agent reports"}});
    let mut paths = Map::new();
    paths.insert("/v1/agents/{id}/join".into(), json!({"post": {
        "operationId": "join", "summary": "An agent joins (or rejoins)", "security": write_security(cfg), "parameters": id_param,
        "requestBody": json_body("JoinRequest", limit.clone(),
            json!({"kind": "responder", "position": [0, 0], "battery": 1.0, "protocol": {"major": PROTOCOL_MAJOR, "minor": PROTOCOL_MINOR}})),
        "responses": responses(join_ok, &codes(&[&[400, 409, 413, 422, 503], auth_codes(cfg)]), cfg,
            &[(409, "incompatible_protocol: the agent speaks another major protocol version than this core; the detail says which side to upgrade. Not retryable")])}}));
    paths.insert("/v1/agents/{id}/report".into(), json!({"post": {
        "operationId": "report", "summary": "Scans and position; idempotent by (id, seq)", "security": write_security(cfg), "parameters": id_param,
        "requestBody": json_body("ReportRequest", limit,
            json!({"seq": 1, "step": 2, "position": [0, 0], "battery": 0.9, "scans": [{"cell": [0, 1], "detected": false}]})),
        "responses": responses(json_ok("ReportResponse"), &codes(&[&[400, 404, 413, 422, 503], auth_codes(cfg)]), cfg,
            &[(404, "the agent has not joined: join first")])}}));
    let version_header = |required: bool| {
        json!({MODEL_VERSION_HEADER: {"required": required, "description": "the global model's version",
            "schema": {"type": "integer", "minimum": 0, "format": "uint64"}}})
    };
    let mut upload_ok = json_ok("UploadResponse");
    upload_ok["200"]["headers"] = version_header(false);
    let get_codes: &[u16] = if cfg.auth { &[401, 404, 429] } else { &[404] };
    paths.insert("/v1/model".into(), json!({
        "post": {"operationId": "uploadModel", "summary": "Upload parameters (the binary upload envelope: magic, version, length, CRC32, postcard body)", "security": write_security(cfg),
            "requestBody": {"required": true, "description": format!("an upload envelope of at most {} bytes (413 beyond); bytes that are no valid envelope for the current round and architecture: 422", cfg.upload_bytes),
                "content": {"application/octet-stream": {"schema": {"type": "string", "format": "binary", "maxLength": cfg.upload_bytes}}}},
            "responses": responses(upload_ok, &codes(&[&[400, 409, 413, 422, 500, 503], auth_codes(cfg)]), cfg,
                &[(409, "the upload is for another round or from too old a base model"),
                  (403, "only with --token-file: the envelope names another agent than the token")])},
        "get": {"operationId": "getModel", "summary": format!("The newest global model (.xfm); its version in {MODEL_VERSION_HEADER}"), "security": write_security(cfg),
            "responses": responses(json!({"200": {"description": "the model file", "headers": version_header(true),
                    "content": {"application/octet-stream": {"schema": {"type": "string", "format": "binary"}}}}}),
                get_codes, cfg, &[(404, "no global model yet")])}
    }));
    paths
}

fn read_paths(cfg: &DocConfig) -> Map<String, Value> {
    let rc = read_codes(cfg);
    let mut paths = Map::new();
    paths.insert("/health".into(), json!({"get": {"operationId": "health", "summary": "Liveness", "security": [],
        "responses": responses(json!({"200": {"description": "ok", "content": {"application/json": {"schema": schema_ref("Health")}}},
            "503": {"description": "degraded: the journal cannot make writes durable", "content": {"application/json": {"schema": schema_ref("Health")}}}}), &[], cfg, &[])}}));
    paths.insert("/status".into(), json!({"get": {"operationId": "status", "summary": "Mission status", "security": read_security(cfg),
        "responses": responses(json_ok("Status"), rc, cfg, &[])}}));
    paths.insert("/coverage".into(), json!({"get": {"operationId": "coverage", "summary": "Shared map (row-major arrays)", "security": read_security(cfg),
        "responses": responses(json_ok("Coverage"), rc, cfg, &[])}}));
    paths.insert("/metrics".into(), json!({"get": {"operationId": "metrics", "summary": "Prometheus metrics (OpenMetrics text)", "security": read_security(cfg),
        "responses": responses(json!({"200": {"description": "text exposition", "content": {"application/openmetrics-text": {"schema": {"type": "string"}}}}}), rc, cfg, &[])}}));
    paths.insert("/openapi.json".into(), json!({"get": {"operationId": "openapi", "summary": "This document (it describes this core: grid, limits, auth mode)", "security": [],
        "responses": responses(json!({"200": {"description": "OpenAPI document", "content": {"application/json": {"schema": {"type": "object"}}}}}), &[], cfg, &[])}}));
    paths
}

/// One event of `/v1/events` (OpenAPI 3.1 has a `text/event-stream` schema describe each
/// event): its name, its increasing id and a JSON `data` line.
fn sse_event() -> Value {
    json!({"type": "object", "required": ["event", "id", "data"],
    "properties": {
        "event": {"type": "string", "enum": ["snapshot", "cells", "agents", "confirmed", "round", "sectors"]},
        "id": {"type": "string", "pattern": "^(0|[1-9][0-9]*)$", "description": "increasing; send it back as Last-Event-ID to resume"},
        "data": {"type": "string", "contentMediaType": "application/json", "description": "the event's JSON body"}
    }})
}

/// The live views and exports: with `--protect-reads` they take a token in the header, the
/// `xface_token` cookie or a `token` query parameter.
fn view_paths(cfg: &DocConfig) -> Map<String, Value> {
    let view_auth = if cfg.reads_protected() {
        json!([{"bearer": []}, {"viewer_cookie": []}, {"viewer_query": []}])
    } else {
        json!([])
    };
    let rc = read_codes(cfg);
    let export = |id: &str, summary: &str, media: &str, can_fail: bool| {
        let (ok, mut own): (Value, Vec<u16>) = if cfg.geo {
            let ok = json!({"200": {"description": "the export", "content": {media: {"schema": {"type": "string"}}}}});
            (ok, if can_fail { vec![500] } else { vec![] })
        } else {
            (json!({}), vec![409])
        };
        own.extend_from_slice(rc);
        json!({"get": {"operationId": id, "summary": summary, "security": view_auth,
            "responses": responses(ok, &codes(&[&own]), cfg,
                &[(409, "this mission has no [geo] table: its grid is not placed on the globe, so there is nothing to export")])}})
    };
    let mut paths = Map::new();
    let mut page_ok = json!({"200": {"description": "the page", "content": {"text/html": {"schema": {"type": "string"}}}}});
    if cfg.reads_protected() {
        page_ok["303"] = json!({"description": "a valid ?token= was stored in the xface_token cookie: go to /",
            "headers": {"location": {"required": true, "schema": {"type": "string", "const": "/"}}}});
    }
    let mut responder_ok = page_ok.clone();
    if cfg.reads_protected() {
        responder_ok["303"] = json!({"description": "a valid ?token= was stored in the xface_token cookie: go to /responder",
            "headers": {"location": {"required": true, "schema": {"type": "string", "const": "/responder"}}}});
    }
    paths.insert("/".into(), json!({"get": {"operationId": "page", "summary": "The live map page (HTML; everything embedded, nothing fetched from other hosts). With --protect-reads, /?token=T stores the token in a cookie and redirects to /", "security": view_auth,
        "responses": responses(page_ok, rc, cfg, &[])}}));
    paths.insert("/responder".into(), json!({"get": {"operationId": "responderPage", "summary": "The responder's phone page (HTML, everything embedded): the assignment's MGRS, bearing and distance from the phone's position, and the buttons searched-nobody, found-someone and can't-reach. Open it as /responder?token=TOKEN with the responder's kit token", "security": view_auth,
        "responses": responses(responder_ok, rc, cfg, &[])}}));
    paths.insert("/v1/events".into(), json!({"get": {"operationId": "events", "summary": "Server-sent events of the live picture: `snapshot` (the fields of /status and /coverage together, plus positives, scan_requirement, tracks, sector_summary, hours, expected_survivors, geo), then deltas `cells` ({map_version, cells: [[index, heat, scans, positives, confirmed 0|1]]}), `agents` ({agents, agents_active, sim_time_s, coverage_ratio, reports}), `confirmed` ({confirmations, confirmed_survivors}), `round` ({rounds, model_version}) and `sectors` ({sectors (only when the owners changed), sector_summary}); each with an increasing id. Send Last-Event-ID to resume. The stream never ends by itself", "security": view_auth,
        "parameters": [{"name": "Last-Event-ID", "in": "header", "required": false, "schema": {"type": "string"}, "description": "the last event id seen: the events since are replayed when still held, else a new snapshot is sent"}],
        "responses": responses(json!({"200": {"description": "an endless event stream", "content": {"text/event-stream": {"schema": sse_event()}}}}), rc, cfg, &[])}}));
    paths.insert("/v1/export/geojson".into(), export("exportGeojson", "The picture as an RFC 7946 FeatureCollection (sectors with POA/POD/POS, survivors, pending finds, tracks, agents, scanned ground); 409 without [geo]", "application/geo+json", false));
    paths.insert(
        "/v1/export/gpx".into(),
        export(
            "exportGpx",
            "Agent tracks and confirmed survivors as GPX 1.1; 409 without [geo]",
            "application/gpx+xml",
            true,
        ),
    );
    let csv_export = |id: &str, summary: &str| {
        json!({"get": {"operationId": id, "summary": summary, "security": view_auth,
            "responses": responses(json!({"200": {"description": "CSV (RFC 4180) with a header row",
                "content": {"text/csv": {"schema": {"type": "string"}}}}}), rc, cfg, &[])}})
    };
    paths.insert("/v1/export/ics214".into(), csv_export("exportIcs214",
        "The ICS 214 activity log as CSV: every detection, sensor confirmation, verdict, assignment and blocked cell with who (name, ICS position) and when (UTC, mission time), and where (cell, MGRS with [geo])"));
    paths.insert("/v1/export/ics204".into(), csv_export("exportIcs204",
        "An ICS 204-style assignment list as CSV: per agent its kind, status, reporting location, sector, target and the cells to keep clear of"));
    paths.insert(
        "/v1/export/kml".into(),
        export(
            "exportKml",
            "The picture as KML 2.2; 409 without [geo]",
            "application/vnd.google-earth.kml+xml",
            true,
        ),
    );
    paths
}

/// The commander's calls: their own token (`DIR/commander/token`).
fn commander_paths(cfg: &DocConfig) -> Map<String, Value> {
    let security = if cfg.auth {
        json!([{"bearer": []}, {"viewer_cookie": []}])
    } else {
        json!([])
    };
    let own: &[u16] = if cfg.auth { &[401, 403] } else { &[] };
    let mut paths = Map::new();
    let responder_security = if cfg.auth {
        json!([{"bearer": []}, {"viewer_cookie": []}])
    } else {
        json!([])
    };
    let id_note = if cfg.auth {
        "the responder is the agent its token names"
    } else {
        "this core has no token file: the responder is named by `id`"
    };
    let (press_codes, get_codes): (Vec<u16>, Vec<u16>) = if cfg.auth {
        (
            codes(&[&[400, 409, 413, 422, 503], &[401, 403, 429]]),
            vec![400, 401, 403, 409, 422, 429],
        )
    } else {
        (vec![400, 409, 413, 422, 503], vec![400, 409, 422])
    };
    paths.insert("/v1/responder/assignment".into(), json!({"get": {
        "operationId": "responderAssignment", "summary": format!("A responder's assignment: target cell, MGRS and centre, the last press applied; {id_note}"), "security": responder_security,
        "parameters": [{"name": "id", "in": "query", "required": !cfg.auth, "schema": uint(u64::from(u32::MAX), "uint32"),
            "description": "the responder's id, on a core without a token file (required there)"}],
        "responses": responses(json_ok("ResponderAssignment"), &get_codes, cfg,
            &[(409, "this mission has no [geo] table: a phone's position cannot be placed on its grid"),
              (403, "only with --token-file: the commander's token names no responder")])}}));
    paths.insert("/v1/responder/press".into(), json!({"post": {
        "operationId": "responderPress", "summary": format!("A responder's press (position, nobody, found, blocked) at the phone's position: that responder's report, numbered by `seq` (a replay is answered, not applied); {id_note}"), "security": responder_security,
        "requestBody": {"required": true, "description": format!("at most {} bytes (413 beyond)", cfg.json_bytes),
            "content": {"application/json": {"schema": if cfg.auth { schema_ref("PressRequest") } else { schema_ref("PressRequestOpen") },
                "example": {"seq": 1, "lat": 0.0, "lon": 0.0, "accuracy_m": 5.0, "action": "position"}}}},
        "responses": responses(json_ok("ResponderAssignment"), &press_codes, cfg,
            &[(409, "no [geo] table, or the agent under this id is not a responder"),
              (422, "well-formed but invalid: seq 0, a position off the grid or not WGS84, a bad note or accuracy")])}}));
    if let Some(op) = paths.get_mut("/v1/responder/press") {
        op["post"]["responses"]["409"]["description"] = json!(
            "no [geo] table, the agent under this id is not a responder, or the cell is not free (an obstacle)"
        );
    }
    paths.insert("/v1/finds/verdict".into(), json!({"post": {
        "operationId": "verdict", "summary": "The commander's verdict on a find: verified (final) or rejected (the belief takes the cell as empty)", "security": security,
        "requestBody": {"required": true, "description": format!("at most {} bytes (413 beyond)", cfg.json_bytes),
            "content": {"application/json": {"schema": schema_ref("VerdictRequest"),
                "example": {"cell": [0, 0], "verdict": "rejected", "note": "searched by the dog team, nobody"}}}},
        "responses": responses(json_ok("VerdictResponse"), &codes(&[&[400, 409, 413, 422, 503], own]), cfg,
            &[(401, "only with --token-file: no, malformed or unknown token"),
              (403, "only with --token-file: an agent's token; only the commander's may judge finds"),
              (409, "the cell is no find (nobody detected anyone there), it was verified (final), or it is not a free cell (an obstacle)")])}}));
    paths
}

/// The document for the core `cfg` describes.
pub fn document(cfg: &DocConfig) -> Value {
    let mut paths = read_paths(cfg);
    paths.extend(agent_paths(cfg));
    paths.extend(view_paths(cfg));
    paths.extend(commander_paths(cfg));
    let auth = if cfg.auth {
        format!(
            "This core has a token file: writes and GET /v1/model need `Authorization: Bearer TOKEN` (401 without, 403 for another agent's id, 429 over the rate){}.",
            if cfg.protect_reads {
                "; with --protect-reads, so do the reads and the live views (those also take the xface_token cookie or ?token=)"
            } else {
                ""
            }
        )
    } else {
        "This core has no token file: nothing is authenticated and no call answers 401, 403 or 429 (with --token-file, writes need a bearer token).".into()
    };
    let mut doc = json!({
        "openapi": "3.1.0",
        "info": {"title": "xface-core", "version": env!("CARGO_PKG_VERSION"),
            "description": format!("X-FACE mission core: shared picture, sectors, federation rounds. Protocol {PROTOCOL_MAJOR}.{PROTOCOL_MINOR}. \
                This document describes the core serving it: a {}x{} grid, JSON bodies of at most {} bytes, uploads of at most {}. {auth} \
                Integers in requests are at most 2^53 - 1 (exact as a double) and may be written with a zero fraction. \
                Request fields the core does not know are ignored. Any call may answer 408 after the request timeout; \
                an unknown route answers 404, a known one with another method 405.",
                cfg.dims.width, cfg.dims.height, cfg.json_bytes, cfg.upload_bytes)},
        "paths": Value::Object(paths),
        "components": {"schemas": Value::Object(schemas(cfg))}
    });
    if cfg.auth {
        doc["components"]["securitySchemes"] = json!({
            "bearer": {"type": "http", "scheme": "bearer", "description": "a token of the core's token file; it names the agent"},
            "viewer_cookie": {"type": "apiKey", "in": "cookie", "name": VIEW_COOKIE},
            "viewer_query": {"type": "apiKey", "in": "query", "name": "token"}});
    }
    doc
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cfg(auth: bool, protect_reads: bool, geo: bool) -> DocConfig {
        DocConfig {
            dims: Dims::new(10, 8),
            json_bytes: 256 << 10,
            upload_bytes: 1 << 20,
            auth,
            protect_reads,
            geo,
        }
    }

    #[test]
    fn document_lists_exactly_the_routes() {
        for c in [cfg(false, false, false), cfg(true, true, true)] {
            let doc = document(&c);
            let paths = doc["paths"].as_object().unwrap();
            let mut listed: Vec<(String, String)> = paths
                .iter()
                .flat_map(|(p, ops)| {
                    ops.as_object()
                        .unwrap()
                        .keys()
                        .map(move |m| (m.clone(), p.clone()))
                })
                .collect();
            listed.sort();
            let mut want: Vec<(String, String)> = ROUTES
                .iter()
                .map(|(m, p)| (m.to_string(), p.to_string()))
                .collect();
            want.sort();
            assert_eq!(listed, want);
        }
    }

    #[test]
    fn bounds_follow_the_core() {
        let doc = document(&cfg(false, false, false));
        let s = &doc["components"]["schemas"];
        let pos = &s["ReportRequest"]["properties"]["position"]["prefixItems"];
        assert_eq!(
            (pos[0]["maximum"].clone(), pos[1]["maximum"].clone()),
            (json!(9), json!(7))
        );
        let seq = &s["ReportRequest"]["properties"]["seq"];
        assert_eq!(
            (seq["minimum"].clone(), seq["maximum"].clone()),
            (json!(1), json!(MAX_JSON_INT))
        );
        assert_eq!(
            s["ReportRequest"]["properties"]["scans"]["maxItems"],
            MAX_SCANS_PER_REPORT
        );
        assert!(s["JoinRequest"].get("additionalProperties").is_none());
        assert!(s["ReportRequest"].get("additionalProperties").is_none());
        let upload = &doc["paths"]["/v1/model"]["post"]["requestBody"]["content"]["application/octet-stream"]
            ["schema"];
        assert_eq!(upload["maxLength"], 1 << 20);
        // A small body limit caps the scans that fit.
        let small = DocConfig {
            json_bytes: 4096,
            ..cfg(false, false, false)
        };
        let doc = document(&small);
        let n = doc["components"]["schemas"]["ReportRequest"]["properties"]["scans"]["maxItems"]
            .as_u64()
            .unwrap();
        assert!(n > 50 && (n as usize) * 38 + 512 <= 4096, "{n}");
    }

    #[test]
    fn every_error_code_the_core_sends_is_documented() {
        use crate::api::error::AppError;
        let all = [
            AppError::Unauthorized(String::new()),
            AppError::Forbidden(String::new()),
            AppError::BadRequest(String::new()),
            AppError::Invalid(String::new()),
            AppError::NotFound(String::new()),
            AppError::Conflict(String::new()),
            AppError::IncompatibleProtocol(String::new()),
            AppError::TooLarge(String::new()),
            AppError::RateLimited(String::new()),
            AppError::Unavailable(String::new()),
            AppError::Internal(String::new()),
        ];
        let codes: Vec<&str> = all.iter().map(|e| e.parts().1).collect();
        assert_eq!(codes, ERROR_CODES);
    }

    #[test]
    fn auth_codes_and_security_appear_only_with_a_token_file() {
        let open = document(&cfg(false, false, false));
        let join = &open["paths"]["/v1/agents/{id}/join"]["post"];
        assert_eq!(join["security"], json!([]));
        for code in ["401", "403", "429"] {
            assert!(join["responses"].get(code).is_none(), "{code}");
        }
        assert!(join["responses"].get("409").is_some());
        assert!(open["components"].get("securitySchemes").is_none());
        let closed = document(&cfg(true, false, false));
        let join = &closed["paths"]["/v1/agents/{id}/join"]["post"];
        assert_eq!(join["security"], json!([{"bearer": []}]));
        for code in ["401", "403", "429"] {
            assert!(join["responses"].get(code).is_some(), "{code}");
        }
        // Reads stay open without --protect-reads.
        assert_eq!(closed["paths"]["/status"]["get"]["security"], json!([]));
        assert!(
            closed["paths"]["/status"]["get"]["responses"]
                .get("401")
                .is_none()
        );
        let protected = document(&cfg(true, true, true));
        assert_eq!(
            protected["paths"]["/status"]["get"]["security"],
            json!([{"bearer": []}])
        );
        assert!(
            protected["paths"]["/"]["get"]["responses"]
                .get("303")
                .is_some()
        );
        let geojson = &protected["paths"]["/v1/export/geojson"]["get"]["responses"];
        assert!(geojson.get("200").is_some() && geojson.get("409").is_none());
        let geojson = &open["paths"]["/v1/export/geojson"]["get"]["responses"];
        assert!(geojson.get("200").is_none() && geojson.get("409").is_some());
    }
}
