//! The OpenAPI 3.1 document served at `/openapi.json`.
//!
//! Written as data rather than derived (utoipa): the wire types live in `xface-protocol`,
//! which stays free of HTTP-documentation dependencies. A test checks that the document and
//! the router name the same routes ([`ROUTES`]).

use serde_json::{Value, json};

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
];

fn cell() -> Value {
    json!({"type": "array", "items": {"type": "integer", "minimum": 0}, "minItems": 2, "maxItems": 2,
           "description": "[x, y]: x the column, y the row, [0, 0] the north-west corner"})
}

/// The `belief` property of `/status` and report answers (always present from this core;
/// absent from an older one).
fn belief_ref(what: &str) -> Value {
    json!({"$ref": "#/components/schemas/BeliefStatus", "description": what})
}

fn belief_schema() -> Value {
    let kinds =
        |what: &str| json!({"$ref": "#/components/schemas/KindValues", "description": what});
    json!({"type": "object", "required": ["false_alarm_prob", "detection_prob", "nominal_false_alarm_prob", "nominal_detection_prob", "prior_version", "prior_weights", "refits"],
    "description": "the team's belief: sensor estimates (calibrated online by EM over the scans) and the survivor prior model; the heatmap is its posterior",
    "properties": {
        "false_alarm_prob": {"type": "number", "minimum": 0, "maximum": 1, "description": "estimated false-alarm probability per scanned empty cell"},
        "detection_prob": kinds("estimated detection probability per agent kind"),
        "nominal_false_alarm_prob": {"type": "number", "minimum": 0, "maximum": 1, "description": "the scenario file's value; the estimate started from it, floored at a small positive prior mean"},
        "nominal_detection_prob": kinds("the scenario file's values per agent kind"),
        "prior_version": {"type": "integer", "minimum": 0, "description": "version of the shipped (federated) prior model in use; 0 for the uniform prior (--prior none)"},
        "prior_weights": {"type": "array", "items": {"type": "number"}, "minItems": xface_protocol::belief::FEATURES, "maxItems": xface_protocol::belief::FEATURES,
            "description": format!("the prior's weights as adapted online, one per feature: {}", xface_protocol::belief::FEATURE_NAMES.join(", "))},
        "refits": {"type": "integer", "minimum": 0, "description": "EM refits so far"}
    }})
}

fn kind_values_schema() -> Value {
    json!({"type": "object", "required": ["responder", "drone", "robot"], "description": "one number per agent kind", "properties": {
        "responder": {"type": "number"}, "drone": {"type": "number"}, "robot": {"type": "number"}}})
}

fn err_responses() -> Value {
    let e = json!({"description": "error", "content": {"application/json": {"schema": {"$ref": "#/components/schemas/Error"}}}});
    json!({"400": e, "401": e, "403": e, "404": e, "409": e, "413": e, "422": e, "429": e, "503": e})
}

fn with_errors(mut ok: Value) -> Value {
    if let (Some(o), Value::Object(errs)) = (ok.as_object_mut(), err_responses()) {
        o.extend(errs);
    }
    ok
}

fn json_ok(schema: &str) -> Value {
    json!({"200": {"description": "ok", "content": {"application/json": {"schema": {"$ref": format!("#/components/schemas/{schema}")}}}}})
}

/// The document.
pub fn document() -> Value {
    let bearer = json!([{"bearer": []}]);
    let id_param = json!([{"name": "id", "in": "path", "required": true, "schema": {"type": "integer", "minimum": 0}}]);
    let json_body = |s: &str| json!({"required": true, "content": {"application/json": {"schema": {"$ref": format!("#/components/schemas/{s}")}}}});
    let mut doc = json!({
        "openapi": "3.1.0",
        "info": {"title": "xface-core", "version": env!("CARGO_PKG_VERSION"),
                 "description": "X-FACE mission core: shared picture, sectors, federation rounds"},
        "paths": {
            "/health": {"get": {"summary": "Liveness", "responses": json_ok("Health")}},
            "/status": {"get": {"summary": "Mission status", "responses": with_errors(json_ok("Status"))}},
            "/coverage": {"get": {"summary": "Shared map (row-major arrays)", "responses": with_errors(json_ok("Coverage"))}},
            "/metrics": {"get": {"summary": "Prometheus metrics", "responses": {"200": {"description": "text exposition", "content": {"application/openmetrics-text": {}}}}}},
            "/openapi.json": {"get": {"summary": "This document", "responses": {"200": {"description": "OpenAPI document"}}}},
            "/v1/agents/{id}/join": {"post": {"summary": "An agent joins", "security": bearer, "parameters": id_param,
                "requestBody": json_body("JoinRequest"), "responses": with_errors(json_ok("JoinResponse"))}},
            "/v1/agents/{id}/report": {"post": {"summary": "Scans and position; idempotent by (id, seq)", "security": bearer, "parameters": id_param,
                "requestBody": json_body("ReportRequest"), "responses": with_errors(json_ok("ReportResponse"))}},
            "/v1/model": {
                "post": {"summary": "Upload parameters (binary upload envelope)", "security": bearer,
                    "requestBody": {"required": true, "content": {"application/octet-stream": {}}},
                    "responses": with_errors(json_ok("UploadResponse"))},
                "get": {"summary": "The newest global model (.xfm); version in x-xface-model-version", "security": bearer,
                    "responses": with_errors(json!({"200": {"description": "model file", "headers": {"x-xface-model-version": {"schema": {"type": "integer"}}}, "content": {"application/octet-stream": {}}}}))}
            }
        },
        "components": {
            "securitySchemes": {"bearer": {"type": "http", "scheme": "bearer"},
                "viewer_cookie": {"type": "apiKey", "in": "cookie", "name": "xface_token"},
                "viewer_query": {"type": "apiKey", "in": "query", "name": "token"}},
            "schemas": {
                "Cell": cell(),
                "Error": {"type": "object", "required": ["error", "detail"], "properties": {"error": {"type": "string"}, "detail": {"type": "string"}}},
                "Health": {"type": "object", "properties": {"status": {"type": "string"}}},
                "JoinRequest": {"type": "object", "required": ["kind", "position", "battery"], "additionalProperties": false, "properties": {
                    "kind": {"type": "string", "enum": ["responder", "drone", "robot"]}, "position": cell(), "battery": {"type": "number", "minimum": 0, "maximum": 1}}},
                "Assignment": {"type": "object", "properties": {"sector_version": {"type": "integer"}, "sector": {"type": "array", "items": cell(), "description": "empty when sector_omitted"},
                    "sector_fingerprint": {"type": "integer", "description": "FNV-1a over the sector's (x, y) as u16 LE"},
                    "sector_omitted": {"type": "boolean", "description": "the sector is the report's known_sector: keep it"},
                    "next_target": {"oneOf": [cell(), {"type": "null"}]}}},
                "JoinResponse": {"type": "object", "properties": {"id": {"type": "integer"}, "last_seq": {"type": "integer"}, "assignment": {"$ref": "#/components/schemas/Assignment"}, "map_version": {"type": "integer"}, "model_version": {"type": ["integer", "null"]}}},
                "ReportRequest": {"type": "object", "required": ["seq", "step", "position", "battery"], "additionalProperties": false, "properties": {
                    "seq": {"type": "integer", "minimum": 1}, "step": {"type": "integer", "minimum": 0}, "position": cell(), "battery": {"type": "number", "minimum": 0, "maximum": 1},
                    "scans": {"type": "array", "maxItems": crate::http::MAX_SCANS_PER_REPORT, "items": {"type": "object", "required": ["cell", "detected"], "properties": {"cell": cell(), "detected": {"type": "boolean"}}}},
                    "known_version": {"type": ["integer", "null"]},
                    "known_sector": {"type": ["integer", "null"], "description": "sector_fingerprint of the sector the agent holds: while unchanged, answers leave its cells out"}}},
                "CellChange": {"type": "object", "properties": {"cell": cell(), "heat": {"type": "number"}, "scans": {"type": "integer"}, "positives": {"type": "integer"}, "confirmed": {"type": "boolean"}}},
                "ReportResponse": {"type": "object", "properties": {"seq": {"type": "integer"}, "duplicate": {"type": "boolean"}, "assignment": {"$ref": "#/components/schemas/Assignment"},
                    "map_version": {"type": "integer"}, "changes": {"type": "array", "items": {"$ref": "#/components/schemas/CellChange"}}, "confirmed": {"type": "array", "items": cell()}, "model_version": {"type": ["integer", "null"]},
                    "truncated": {"type": "boolean", "description": "changes cut at the core's bound: complete through changes_through only"},
                    "changes_through": {"type": ["integer", "null"], "description": "the map version changes is complete through"},
                    "teammates": {"type": "array", "items": cell(), "description": "where the other active agents last reported standing"},
                    "belief": belief_ref("the core's belief after this report")}},
                "UploadResponse": {"type": "object", "properties": {"duplicate": {"type": "boolean"}, "round": {"type": "integer"}, "model_version": {"type": ["integer", "null"]}, "round_closed": {"type": "boolean"}}},
                "Status": {"type": "object", "required": ["agents", "agents_active", "confirmed_survivors", "coverage_ratio", "model_version", "rounds", "sim_time_s"], "properties": {
                    "agents": {"type": "array", "items": {"$ref": "#/components/schemas/AgentStatus"}},
                    "agents_active": {"type": "integer"}, "confirmed_survivors": {"type": "integer"}, "coverage_ratio": {"type": "number"},
                    "model_version": {"type": ["integer", "null"]}, "rounds": {"type": "integer"}, "sim_time_s": {"type": "number"},
                    "map_version": {"type": "integer"}, "reports": {"type": "integer", "description": "reports applied, all agents"},
                    "scenario": {"type": "string"},
                    "belief": belief_ref("the current belief"),
                    "teams": {"type": "array", "description": "other teams whose shared maps this core folds in (--team/--nats; empty without)", "items": {"$ref": "#/components/schemas/TeamStatus"}}}},
                "TeamStatus": {"type": "object", "required": ["id", "last_heard_s", "cells_scanned", "confirmed"], "properties": {
                    "id": {"type": "string"}, "last_heard_s": {"type": "number", "description": "seconds since anything of the team was received"},
                    "cells_scanned": {"type": "integer"}, "confirmed": {"type": "integer"}}},
                "AgentStatus": {"type": "object", "required": ["id", "kind", "position", "battery", "active", "last_seen_s"], "properties": {
                    "id": {"type": "integer"}, "kind": {"type": "string", "enum": ["responder", "drone", "robot"]}, "position": cell(),
                    "battery": {"type": "number"}, "active": {"type": "boolean", "description": "heard from within the timeout"},
                    "last_seen_s": {"type": "number"},
                    "comm_success_rate": {"type": "number", "description": "applied reports over reports numbered plus replays"},
                    "reports": {"type": "integer"}, "scans": {"type": "integer", "description": "scans in applied reports"},
                    "scans_applied": {"type": "integer", "description": "of those, scans that changed the map"},
                    "last_seq": {"type": "integer"}, "step": {"type": "integer"}, "sector_size": {"type": "integer"},
                    "next_target": {"oneOf": [cell(), {"type": "null"}]}}},
                "Coverage": {"type": "object", "required": ["width", "height", "obstacles", "scans", "heatmap", "sectors", "confirmed"], "properties": {
                    "width": {"type": "integer"}, "height": {"type": "integer"}, "obstacles": {"type": "array", "items": {"type": "boolean"}},
                    "scans": {"type": "array", "items": {"type": "integer"}}, "heatmap": {"type": "array", "items": {"type": "number"}},
                    "sectors": {"type": "array", "items": {"type": "integer"}, "description": "owning agent id, -1 for none"},
                    "confirmed": {"type": "array", "items": {"type": "boolean"}},
                    "confirmations": {"type": "array", "items": {"$ref": "#/components/schemas/Confirmation"}},
                    "map_version": {"type": "integer"}}},
                "Confirmation": {"type": "object", "properties": {"cell": cell(), "time_s": {"type": "number", "description": "mission time of the confirming report"},
                    "agents": {"type": "array", "items": {"type": "integer"}, "description": "agents whose positives confirmed it, in order"}}}
            }
        }
    });
    // Added outside the macro, which is at serde_json's recursion limit.
    if let Some(schemas) = doc["components"]["schemas"].as_object_mut() {
        schemas.insert("BeliefStatus".into(), belief_schema());
        schemas.insert("KindValues".into(), kind_values_schema());
    }
    if let Some(paths) = doc["paths"].as_object_mut() {
        paths.extend(view_paths());
    }
    doc
}

/// The live views and exports: with `--protect-reads` they take a token in the header, the
/// `xface_token` cookie or a `token` query parameter.
fn view_paths() -> serde_json::Map<String, Value> {
    let view_auth = json!([{}, {"bearer": []}, {"viewer_cookie": []}, {"viewer_query": []}]);
    let export = |summary: &str, media: &str| {
        json!({"get": {"summary": summary, "security": view_auth,
            "responses": with_errors(json!({"200": {"description": "the export", "content": {media: {}}}}))}})
    };
    let mut paths = serde_json::Map::new();
    paths.insert("/".into(), json!({"get": {"summary": "The live map page (HTML; everything embedded, nothing fetched from other hosts). With --protect-reads, /?token=T stores the token in a cookie and redirects to /", "security": view_auth,
        "responses": with_errors(json!({"200": {"description": "the page", "content": {"text/html": {}}}, "303": {"description": "token stored in the xface_token cookie; go to /"}}))}}));
    paths.insert("/v1/events".into(), json!({"get": {"summary": "Server-sent events of the live picture: `snapshot` (the fields of /status and /coverage together, plus positives, scan_requirement, tracks, sector_summary, hours, expected_survivors, geo), then deltas `cells` ({map_version, cells: [[index, heat, scans, positives, confirmed 0|1]]}), `agents` ({agents, agents_active, sim_time_s, coverage_ratio, reports}), `confirmed` ({confirmations, confirmed_survivors}), `round` ({rounds, model_version}) and `sectors` ({sectors (only when the owners changed), sector_summary}); each with an increasing id. Send Last-Event-ID to resume", "security": view_auth,
        "parameters": [{"name": "Last-Event-ID", "in": "header", "required": false, "schema": {"type": "string"}, "description": "the last event id seen: the events since are replayed when still held, else a new snapshot is sent"}],
        "responses": with_errors(json!({"200": {"description": "an endless event stream", "content": {"text/event-stream": {}}}}))}}));
    paths.insert("/v1/export/geojson".into(), export("The picture as an RFC 7946 FeatureCollection (sectors with POA/POD/POS, survivors, pending finds, tracks, agents, scanned ground); 409 without [geo]", "application/geo+json"));
    paths.insert(
        "/v1/export/gpx".into(),
        export(
            "Agent tracks and confirmed survivors as GPX 1.1; 409 without [geo]",
            "application/gpx+xml",
        ),
    );
    paths.insert(
        "/v1/export/kml".into(),
        export(
            "The picture as KML 2.2; 409 without [geo]",
            "application/vnd.google-earth.kml+xml",
        ),
    );
    paths
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn document_lists_exactly_the_routes() {
        let doc = document();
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
