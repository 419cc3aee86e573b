//! The picture as RFC 7946 GeoJSON (CalTopo and SARTopo, QGIS, geojson.io).

use geojson::{Feature, FeatureCollection, GeometryValue, JsonObject, JsonValue, Position};
use serde_json::json;

use super::layers::*;
use crate::outputs::geo::{GeoFrame, LatLonDeg};
use crate::outputs::view::MissionView;

pub(super) fn position(p: LatLonDeg) -> Position {
    Position::from([r7(p.lon), r7(p.lat)])
}

pub(super) fn rings(p: &GeoPolygon) -> Vec<Vec<Position>> {
    std::iter::once(&p.outer)
        .chain(&p.holes)
        .map(|r| r.iter().copied().map(position).collect())
        .collect()
}

/// A Polygon for one piece, a MultiPolygon for several (or, with `multi`, always).
pub(super) fn area_geometry(polys: &[GeoPolygon], multi: bool) -> GeometryValue {
    match polys {
        [one] if !multi => GeometryValue::Polygon {
            coordinates: rings(one),
        },
        many => GeometryValue::MultiPolygon {
            coordinates: many.iter().map(rings).collect(),
        },
    }
}

pub(super) fn object(v: JsonValue) -> JsonObject {
    match v {
        JsonValue::Object(m) => m,
        _ => JsonObject::new(),
    }
}

pub(super) fn feature(
    id: String,
    geometry: Option<GeometryValue>,
    properties: JsonValue,
) -> Feature {
    Feature {
        bbox: None,
        geometry: geometry.map(geojson::Geometry::new),
        id: Some(geojson::feature::Id::String(id)),
        properties: Some(object(properties)),
        foreign_members: None,
    }
}

/// The picture as an RFC 7946 FeatureCollection; every feature has a `layer` property
/// (`mission`, `area`, `sector`, `scanned`, `track`, `pending`, `survivor`, `agent`), drawn in
/// that order so points land on top of areas in readers that paint in file order.
pub fn geojson(view: &MissionView, frame: &GeoFrame) -> String {
    let layers = Layers::of(view, frame);
    let st = &view.status;
    let origin = frame.origin();
    let mut features = vec![
        feature(
            "mission".into(),
            None,
            json!({
                "layer": "mission",
                "scenario": st.scenario,
                "sim_time_s": st.sim_time_s,
                "captured_ms": view.captured_ms,
                "captured_at": rfc3339(view.captured_ms),
                "width": view.coverage.width,
                "height": view.coverage.height,
                "cell_m": frame.cell_m(),
                "origin_lat": origin.lat,
                "origin_lon": origin.lon,
                "rotation_deg": frame.rotation_deg(),
                "scan_requirement": view.scan_requirement,
                "confirmed_survivors": layers.survivors.len(),
                "pending": layers.pending.len(),
                "coverage_ratio": st.coverage_ratio,
                "agents_active": st.agents_active,
                "map_version": st.map_version,
                "reports": st.reports,
                "rounds": st.rounds,
                "model_version": st.model_version,
            }),
        ),
        feature(
            "area".into(),
            Some(area_geometry(std::slice::from_ref(&layers.area), false)),
            json!({
                "layer": "area",
                "name": format!("Search area {}", st.scenario),
                "cells": view.coverage.width as usize * view.coverage.height as usize,
                "stroke": "#000000",
                "fill-opacity": 0.0,
            }),
        ),
    ];
    for s in &layers.sectors {
        let m = &s.summary;
        let c = css(colour(m.agent));
        features.push(feature(
            format!("sector-{}", m.agent),
            Some(area_geometry(&s.polygons, false)),
            json!({
                "layer": "sector",
                "name": s.name,
                "agent": m.agent,
                "kind": kind_str(m.kind),
                "cells": m.cells.len(),
                "poa": m.poa,
                "pod": m.pod,
                "pos": m.pos,
                "description": sector_text(s),
                "stroke": c,
                "fill": c,
                "fill-opacity": 0.25,
            }),
        ));
    }
    if !layers.scanned.is_empty() {
        features.push(feature(
            "scanned".into(),
            Some(area_geometry(&layers.scanned, true)),
            json!({
                "layer": "scanned",
                "name": "Scanned ground",
                "cells": layers.scanned_cells,
                "scan_requirement": view.scan_requirement,
                "stroke": "#2e7d32",
                "fill": "#2e7d32",
                "fill-opacity": 0.2,
            }),
        ));
    }
    for t in &layers.tracks {
        let coords: Vec<Position> = t.points.iter().map(|p| position(p.2)).collect();
        let geometry = match coords.as_slice() {
            [one] => GeometryValue::Point {
                coordinates: one.clone(),
            },
            _ => GeometryValue::LineString {
                coordinates: coords,
            },
        };
        let (start, end) = (t.points.first().map(|p| p.0), t.points.last().map(|p| p.0));
        features.push(feature(
            format!("track-{}", t.agent),
            Some(geometry),
            json!({
                "layer": "track",
                "name": format!("Track of {}", agent_label(t.agent, t.kind)),
                "agent": t.agent,
                "kind": kind_str(t.kind),
                "points": t.points.len(),
                "start_s": start,
                "end_s": end,
                "stroke": css(colour(t.agent)),
            }),
        ));
    }
    for p in &layers.pending {
        features.push(feature(
            format!("pending-{}-{}", p.cell.x, p.cell.y),
            Some(GeometryValue::Point {
                coordinates: position(p.at),
            }),
            json!({
                "layer": "pending",
                "name": format!("Pending {}", p.cell),
                "cell": p.cell,
                "positives": p.positives,
                "needed": view.scan_requirement,
                "posterior": p.posterior,
                "confirm_posterior": view.confirm_posterior,
                "mgrs": p.mgrs,
                "marker-color": "#ffa000",
            }),
        ));
    }
    for s in &layers.survivors {
        features.push(feature(
            format!("survivor-{}", s.number),
            Some(GeometryValue::Point {
                coordinates: position(s.at),
            }),
            json!({
                "layer": "survivor",
                "name": format!("Survivor {}", s.number),
                "cell": s.cell,
                "confirmed_s": s.time_s,
                "confirmed_at": s.time_s.and_then(|t| rfc3339(view.wall_ms(t))),
                "agents": s.agents,
                "mgrs": s.mgrs,
                "description": survivor_text(s),
                "marker-color": "#d50000",
            }),
        ));
    }
    for a in &layers.agents {
        let st = &a.status;
        features.push(feature(
            format!("agent-{}", st.id),
            Some(GeometryValue::Point {
                coordinates: position(a.at),
            }),
            json!({
                "layer": "agent",
                "name": agent_label(st.id, Some(st.kind)),
                "agent": st.id,
                "kind": st.kind.as_str(),
                "battery": st.battery,
                "active": st.active,
                "last_seen_s": st.last_seen_s,
                "cell": st.position,
                "mgrs": a.mgrs,
                "marker-color": css(colour(st.id)),
            }),
        ));
    }
    FeatureCollection {
        bbox: None,
        features,
        foreign_members: None,
    }
    .to_string()
}
