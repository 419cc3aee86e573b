//! The mission picture in the files incident commanders' tools read: GeoJSON (RFC 7946: CalTopo
//! and SARTopo, QGIS, geojson.io), GPX 1.1 (handhelds, gpsbabel) and KML 2.2 (Google Earth,
//! ATAK's importer).
//!
//! Each export is a pure function of one [`MissionView`] and the mission's [`GeoFrame`], so the
//! HTTP layer captures under the lock and renders outside it. All three draw from one set of
//! layers, computed once per call, so they cannot disagree about where a sector or a find is:
//!
//! - sectors: each agent's cells as polygons ([`outline`]), with POA, POD and POS
//!   ([`MissionView::sectors`]); "Sector A" is agent 1's, "Sector B" agent 2's, and so on, so a
//!   name keeps meaning the same team across exports;
//! - survivors: confirmed finds at their cell centre, with time, confirming agents and MGRS;
//! - pending: cells with unconfirmed positive detections (where to look again);
//! - tracks: where each agent has been (cell centres, timed by [`MissionView::wall_ms`]);
//! - agents: current positions; scanned: the ground with the required scans, as polygons;
//! - area: the grid's boundary; mission: metadata (GeoJSON only, a feature without geometry,
//!   which RFC 7946 allows).
//!
//! Coordinates are rounded to 7 decimals (about 1 cm): ample for metre-sized cells, and about
//! two thirds of the text of full precision. Polygon sides are straight lines between cell corners in
//! longitude/latitude, as RFC 7946 reads them; the grid's own lines curve away from that by
//! less than 0.5 m over a 5 km side (the azimuthal projection), far under a cell, so sides are
//! not densified. A grid across the antimeridian is not cut there: its polygons and tracks
//! would span the globe in naive readers (points stay right); no mission area is there.

use std::collections::BTreeSet;

use geojson::{Feature, FeatureCollection, GeometryValue, JsonObject, JsonValue, Position};
use kml::types::{
    AltitudeMode, Coord, Element, Folder, Geometry as KGeometry, LineString, LineStyle, LinearRing,
    MultiGeometry, Placemark, Point as KPoint, PolyStyle, Polygon, Style,
};
use kml::{Kml, KmlDocument, KmlVersion};
use serde_json::json;
use time::OffsetDateTime;
use time::format_description::well_known::Rfc3339;
use xface_protocol::grid::{Cell, Dims};
use xface_protocol::scenario::AgentKind;
use xface_protocol::wire::{AgentStatus, FindState};

use crate::geo::{GeoFrame, LatLonDeg};
use crate::outline::{GridPolygon, outline};
use crate::view::{MissionView, SectorSummary};

/// Why an export could not be written. Only the XML writers can fail (an I/O error into a
/// `Vec` cannot happen; these are the writers' own checks).
#[derive(Debug, thiserror::Error)]
pub enum ExportError {
    #[error("GPX writer: {0}")]
    Gpx(#[from] gpx::errors::GpxError),
    #[error("KML writer: {0}")]
    Kml(#[from] kml::Error),
    #[error("XML writer: {0}")]
    Xml(#[from] std::io::Error),
    #[error("writer produced invalid UTF-8: {0}")]
    Utf8(#[from] std::string::FromUtf8Error),
}

/// A closed ring on the globe (first point repeated last).
type Ring = Vec<LatLonDeg>;

/// A polygon on the globe: outer ring counter-clockwise on the map, holes clockwise.
#[derive(Clone, Debug)]
struct GeoPolygon {
    outer: Ring,
    holes: Vec<Ring>,
}

#[derive(Clone, Debug)]
struct SectorLayer {
    summary: SectorSummary,
    name: String,
    polygons: Vec<GeoPolygon>,
}

#[derive(Clone, Debug)]
struct Survivor {
    /// 1-based, in order of confirmation.
    number: usize,
    cell: Cell,
    /// `None` for a cell flagged confirmed without a confirmation record.
    time_s: Option<f64>,
    agents: Vec<u32>,
    at: LatLonDeg,
    mgrs: Option<String>,
}

#[derive(Clone, Debug)]
struct Pending {
    cell: Cell,
    positives: u32,
    /// The find's posterior now (above 0.5: below it a cell is no find).
    posterior: f64,
    at: LatLonDeg,
    mgrs: Option<String>,
}

#[derive(Clone, Debug)]
struct TrackLayer {
    agent: u32,
    kind: Option<AgentKind>,
    /// Mission time (s), cell and its centre, oldest first.
    points: Vec<(f64, Cell, LatLonDeg)>,
}

#[derive(Clone, Debug)]
struct AgentPoint {
    status: AgentStatus,
    at: LatLonDeg,
    mgrs: Option<String>,
}

/// Everything the three formats draw, in one place.
#[derive(Clone, Debug)]
struct Layers {
    area: GeoPolygon,
    sectors: Vec<SectorLayer>,
    scanned: Vec<GeoPolygon>,
    scanned_cells: usize,
    tracks: Vec<TrackLayer>,
    pending: Vec<Pending>,
    survivors: Vec<Survivor>,
    agents: Vec<AgentPoint>,
}

impl Layers {
    fn of(view: &MissionView, frame: &GeoFrame) -> Self {
        let cov = &view.coverage;
        let dims = Dims::new(cov.width, cov.height);
        let n = dims.cells();
        let kind_of = |agent: u32| {
            view.status
                .agents
                .iter()
                .find(|a| a.id == agent)
                .map(|a| a.kind)
        };
        let polygons = |cells: &[Cell]| -> Vec<GeoPolygon> {
            outline(cells).iter().map(|p| on_globe(frame, p)).collect()
        };

        let sectors = view
            .sectors()
            .into_iter()
            .map(|s| SectorLayer {
                name: sector_name(s.agent),
                polygons: polygons(&s.cells),
                summary: s,
            })
            .filter(|s| !s.polygons.is_empty())
            .collect();

        // Scans count towards coverage only at the requirement (a cell scanned once is not yet
        // searched to the standard the mission set).
        let scanned: Vec<Cell> = (0..n)
            .filter(|&i| {
                cov.scans
                    .get(i)
                    .is_some_and(|&s| s >= view.scan_requirement)
            })
            .map(|i| dims.cell(i))
            .collect();

        let tracks = view
            .tracks
            .iter()
            .filter(|(_, pts)| !pts.is_empty())
            .map(|(&agent, pts)| TrackLayer {
                agent,
                kind: kind_of(agent),
                points: pts
                    .iter()
                    .map(|p| (p.t_s, p.cell, frame.cell_centre(p.cell)))
                    .collect(),
            })
            .collect();

        let confirmed = |i: usize| cov.confirmed.get(i).copied().unwrap_or(false);
        let pending = view
            .status
            .finds
            .iter()
            .filter(|f| f.state == FindState::Pending && dims.contains(f.cell))
            .map(|f| Pending {
                cell: f.cell,
                positives: f.positives,
                posterior: f.posterior,
                at: frame.cell_centre(f.cell),
                mgrs: frame.mgrs(f.cell),
            })
            .collect();

        let mut survivors: Vec<Survivor> = Vec::new();
        let mut seen = BTreeSet::new();
        let records = cov
            .confirmations
            .iter()
            .map(|c| (c.cell, Some(c.time_s), c.agents.clone()));
        // A confirmed flag without its record (an older snapshot) is still a find to show.
        let flagged = (0..n)
            .filter(|&i| confirmed(i))
            .map(|i| (dims.cell(i), None, Vec::new()));
        for (cell, time_s, agents) in records.chain(flagged) {
            if !seen.insert(cell) {
                continue;
            }
            survivors.push(Survivor {
                number: survivors.len() + 1,
                cell,
                time_s,
                agents,
                at: frame.cell_centre(cell),
                mgrs: frame.mgrs(cell),
            });
        }

        let agents = view
            .status
            .agents
            .iter()
            .map(|a| AgentPoint {
                at: frame.cell_centre(a.position),
                mgrs: frame.mgrs(a.position),
                status: a.clone(),
            })
            .collect();

        let (w, h) = (f64::from(cov.width), f64::from(cov.height));
        let area_ring = [
            (-0.5, -0.5),
            (-0.5, h - 0.5),
            (w - 0.5, h - 0.5),
            (w - 0.5, -0.5),
        ];
        let area = on_globe(
            frame,
            &GridPolygon {
                outer: area_ring.iter().chain(area_ring.first()).copied().collect(),
                holes: Vec::new(),
            },
        );

        Self {
            area,
            sectors,
            scanned_cells: scanned.len(),
            scanned: polygons(&scanned),
            tracks,
            pending,
            survivors,
            agents,
        }
    }
}

fn on_globe(frame: &GeoFrame, p: &GridPolygon) -> GeoPolygon {
    let ring = |r: &[(f64, f64)]| r.iter().map(|&(x, y)| frame.point(x, y)).collect();
    GeoPolygon {
        outer: ring(&p.outer),
        holes: p.holes.iter().map(|h| ring(h)).collect(),
    }
}

/// "Sector A" for agent 1, ..., "Sector Z", "Sector AA" for agent 27 (bijective base 26, as
/// spreadsheet columns); agent 0, if any, is "Sector 0".
fn sector_name(agent: u32) -> String {
    let mut n = agent;
    let mut letters = Vec::new();
    while n > 0 {
        let d = (n - 1) % 26;
        letters.push(char::from(b'A' + d as u8));
        n = (n - 1) / 26;
    }
    if letters.is_empty() {
        return "Sector 0".to_owned();
    }
    letters.reverse();
    format!("Sector {}", letters.into_iter().collect::<String>())
}

/// One colour per agent (a palette chosen to stay distinct on maps), `[r, g, b]`.
fn colour(agent: u32) -> [u8; 3] {
    const PALETTE: [[u8; 3]; 10] = [
        [0xe6, 0x19, 0x4b],
        [0x3c, 0xb4, 0x4b],
        [0x43, 0x63, 0xd8],
        [0xf5, 0x82, 0x31],
        [0x91, 0x1e, 0xb4],
        [0x42, 0xd4, 0xf4],
        [0xf0, 0x32, 0xe6],
        [0xbf, 0xef, 0x45],
        [0x46, 0x99, 0x90],
        [0x9a, 0x63, 0x24],
    ];
    PALETTE[agent as usize % PALETTE.len()]
}

fn css(rgb: [u8; 3]) -> String {
    format!("#{:02x}{:02x}{:02x}", rgb[0], rgb[1], rgb[2])
}

/// KML's `aabbggrr`.
fn kml_colour(rgb: [u8; 3], alpha: u8) -> String {
    format!("{alpha:02x}{:02x}{:02x}{:02x}", rgb[2], rgb[1], rgb[0])
}

/// 7 decimals: about 1 cm on the ground.
fn r7(v: f64) -> f64 {
    (v * 1e7).round() / 1e7
}

fn rfc3339(ms: u64) -> Option<String> {
    date_time(ms).and_then(|t| t.format(&Rfc3339).ok())
}

fn date_time(ms: u64) -> Option<OffsetDateTime> {
    OffsetDateTime::from_unix_timestamp_nanos(i128::from(ms) * 1_000_000).ok()
}

fn kind_str(kind: Option<AgentKind>) -> Option<&'static str> {
    kind.map(AgentKind::as_str)
}

fn agent_label(agent: u32, kind: Option<AgentKind>) -> String {
    match kind {
        Some(k) => format!("agent {agent} ({k})"),
        None => format!("agent {agent}"),
    }
}

fn join_ids(agents: &[u32]) -> String {
    agents
        .iter()
        .map(u32::to_string)
        .collect::<Vec<_>>()
        .join(", ")
}

fn percent(v: f64) -> String {
    format!("{:.1} %", v * 100.0)
}

fn survivor_text(s: &Survivor) -> String {
    let when = s.time_s.map_or_else(
        || "time unknown".to_owned(),
        |t| format!("at {t:.0} s mission time"),
    );
    // The record lists an agent once per positive; a reader wants who, once each.
    let mut who: Vec<u32> = Vec::new();
    for &a in &s.agents {
        if !who.contains(&a) {
            who.push(a);
        }
    }
    let by = match who.as_slice() {
        [] => String::new(),
        [one] => format!(" by agent {one}"),
        many => format!(" by agents {}", join_ids(many)),
    };
    let mgrs = s.mgrs.as_deref().unwrap_or("n/a");
    format!("Confirmed {when}{by}. MGRS {mgrs}. Cell {}.", s.cell)
}

fn sector_text(s: &SectorLayer) -> String {
    let m = &s.summary;
    format!(
        "{}: {} cells. POA {}, POD {}, POS {}.",
        agent_label(m.agent, m.kind),
        m.cells.len(),
        percent(m.poa),
        percent(m.pod),
        percent(m.pos)
    )
}

// ---------------------------------------------------------------------------------------------
// GeoJSON

fn position(p: LatLonDeg) -> Position {
    Position::from([r7(p.lon), r7(p.lat)])
}

fn rings(p: &GeoPolygon) -> Vec<Vec<Position>> {
    std::iter::once(&p.outer)
        .chain(&p.holes)
        .map(|r| r.iter().copied().map(position).collect())
        .collect()
}

/// A Polygon for one piece, a MultiPolygon for several (or, with `multi`, always).
fn area_geometry(polys: &[GeoPolygon], multi: bool) -> GeometryValue {
    match polys {
        [one] if !multi => GeometryValue::Polygon {
            coordinates: rings(one),
        },
        many => GeometryValue::MultiPolygon {
            coordinates: many.iter().map(rings).collect(),
        },
    }
}

fn object(v: JsonValue) -> JsonObject {
    match v {
        JsonValue::Object(m) => m,
        _ => JsonObject::new(),
    }
}

fn feature(id: String, geometry: Option<GeometryValue>, properties: JsonValue) -> Feature {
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

// ---------------------------------------------------------------------------------------------
// GPX

fn gpx_point(p: LatLonDeg) -> gpx::Waypoint {
    gpx::Waypoint::new(geo_types::Point::new(r7(p.lon), r7(p.lat)))
}

fn gpx_time(ms: u64) -> Option<gpx::Time> {
    date_time(ms).map(gpx::Time::from)
}

/// GPX 1.1: one track per agent (`agent N (kind)`, points timed on the capture's clock, see
/// [`MissionView::wall_ms`]) and a waypoint per confirmed survivor.
pub fn gpx(view: &MissionView, frame: &GeoFrame) -> Result<String, ExportError> {
    let layers = Layers::of(view, frame);
    let mut doc = gpx::Gpx {
        version: gpx::GpxVersion::Gpx11,
        creator: Some("xface-core".to_owned()),
        ..Default::default()
    };
    doc.metadata = Some(gpx::Metadata {
        name: Some(format!("X-FACE mission {}", view.status.scenario)),
        description: Some(format!(
            "{} confirmed survivors, {} pending detections, {} agent tracks at {:.0} s mission time",
            layers.survivors.len(),
            layers.pending.len(),
            layers.tracks.len(),
            view.status.sim_time_s
        )),
        time: gpx_time(view.captured_ms),
        ..Default::default()
    });
    for s in &layers.survivors {
        let mut w = gpx_point(s.at);
        w.name = Some(format!("Survivor {}", s.number));
        w.time = s.time_s.and_then(|t| gpx_time(view.wall_ms(t)));
        w.description = Some(survivor_text(s));
        w.symbol = Some("Flag, Red".to_owned());
        w.type_ = Some("survivor".to_owned());
        doc.waypoints.push(w);
    }
    for t in &layers.tracks {
        let mut segment = gpx::TrackSegment::new();
        for &(t_s, _, at) in &t.points {
            let mut w = gpx_point(at);
            w.time = gpx_time(view.wall_ms(t_s));
            segment.points.push(w);
        }
        let mut track = gpx::Track::new();
        track.name = Some(agent_label(t.agent, t.kind));
        track.type_ = kind_str(t.kind).map(str::to_owned);
        track.segments.push(segment);
        doc.tracks.push(track);
    }
    let mut buf = Vec::new();
    gpx::write(&doc, &mut buf)?;
    Ok(String::from_utf8(buf)?)
}

// ---------------------------------------------------------------------------------------------
// KML

fn coord(p: LatLonDeg) -> Coord {
    Coord::new(r7(p.lon), r7(p.lat), None)
}

fn kml_ring(r: &Ring) -> LinearRing {
    LinearRing {
        coords: r.iter().copied().map(coord).collect(),
        tessellate: true,
        altitude_mode: AltitudeMode::ClampToGround,
        ..Default::default()
    }
}

fn kml_polygons(polys: &[GeoPolygon]) -> KGeometry {
    let mut g: Vec<KGeometry> = polys
        .iter()
        .map(|p| {
            KGeometry::Polygon(Polygon {
                outer: kml_ring(&p.outer),
                inner: p.holes.iter().map(kml_ring).collect(),
                tessellate: true,
                altitude_mode: AltitudeMode::ClampToGround,
                ..Default::default()
            })
        })
        .collect();
    match g.len() {
        1 => g.remove(0),
        _ => KGeometry::MultiGeometry(MultiGeometry::new(g)),
    }
}

fn kml_point(p: LatLonDeg) -> KGeometry {
    KGeometry::Point(KPoint::from(coord(p)))
}

fn text_el(name: &str, content: impl Into<String>) -> Element {
    Element {
        name: name.to_owned(),
        content: Some(content.into()),
        ..Default::default()
    }
}

/// `<ExtendedData>` with one `<Data name="..."><value>` per pair: the machine-readable
/// properties, as GeoJSON has them.
fn extended_data(pairs: &[(&str, String)]) -> Element {
    Element {
        name: "ExtendedData".to_owned(),
        children: pairs
            .iter()
            .map(|(k, v)| Element {
                name: "Data".to_owned(),
                attrs: [("name".to_owned(), (*k).to_owned())].into(),
                children: vec![text_el("value", v.clone())],
                ..Default::default()
            })
            .collect(),
        ..Default::default()
    }
}

/// A Placemark. The style URL and timestamp go in as children, which the writer puts before
/// the geometry: KML 2.2's schema wants every Feature element ahead of the Geometry (the
/// writer's own `style_url` comes after it).
fn placemark(
    name: String,
    description: String,
    style: Option<&str>,
    when_ms: Option<u64>,
    data: &[(&str, String)],
    geometry: KGeometry,
) -> Kml {
    let mut children = Vec::new();
    if let Some(when) = when_ms.and_then(rfc3339) {
        children.push(Element {
            name: "TimeStamp".to_owned(),
            children: vec![text_el("when", when)],
            ..Default::default()
        });
    }
    if let Some(s) = style {
        children.push(text_el("styleUrl", format!("#{s}")));
    }
    if !data.is_empty() {
        children.push(extended_data(data));
    }
    Kml::Placemark(Placemark {
        name: Some(name),
        description: Some(description),
        geometry: Some(geometry),
        children,
        ..Default::default()
    })
}

fn folder(name: &str, elements: Vec<Kml>) -> Kml {
    Kml::Folder(Folder {
        name: Some(name.to_owned()),
        elements,
        ..Default::default()
    })
}

fn style(id: String, rgb: [u8; 3], fill_alpha: u8) -> Kml {
    Kml::Style(Style {
        id: Some(id),
        line: Some(LineStyle {
            color: kml_colour(rgb, 0xff),
            width: 2.0,
            ..Default::default()
        }),
        poly: Some(PolyStyle {
            color: kml_colour(rgb, fill_alpha),
            ..Default::default()
        }),
        ..Default::default()
    })
}

/// KML 2.2: a Document with Folders "Sectors" (per-agent colours, POA/POD/POS in the
/// description), "Scanned", "Tracks", "Pending", "Survivors" and "Agents".
pub fn kml(view: &MissionView, frame: &GeoFrame) -> Result<String, ExportError> {
    let layers = Layers::of(view, frame);
    let styled: BTreeSet<u32> = layers
        .sectors
        .iter()
        .map(|s| s.summary.agent)
        .chain(layers.tracks.iter().map(|t| t.agent))
        .collect();
    let mut doc: Vec<Kml> = vec![
        Kml::Element(text_el(
            "name",
            format!("X-FACE mission {}", view.status.scenario),
        )),
        Kml::Element(text_el(
            "description",
            format!(
                "{} confirmed survivors, {} pending detections, coverage {} at {:.0} s mission time.",
                layers.survivors.len(),
                layers.pending.len(),
                percent(view.status.coverage_ratio),
                view.status.sim_time_s
            ),
        )),
    ];
    for &agent in &styled {
        doc.push(style(format!("agent-{agent}"), colour(agent), 0x40));
    }
    doc.push(style("scanned".to_owned(), [0x2e, 0x7d, 0x32], 0x33));
    doc.push(style("area".to_owned(), [0, 0, 0], 0x00));

    let area = placemark(
        format!("Search area {}", view.status.scenario),
        format!(
            "{} x {} cells of {} m",
            view.coverage.width,
            view.coverage.height,
            frame.cell_m()
        ),
        Some("area"),
        None,
        &[],
        kml_polygons(std::slice::from_ref(&layers.area)),
    );
    let sectors = layers
        .sectors
        .iter()
        .map(|s| {
            let m = &s.summary;
            placemark(
                s.name.clone(),
                sector_text(s),
                Some(&format!("agent-{}", m.agent)),
                None,
                &[
                    ("agent", m.agent.to_string()),
                    ("kind", kind_str(m.kind).unwrap_or("").to_owned()),
                    ("cells", m.cells.len().to_string()),
                    ("poa", m.poa.to_string()),
                    ("pod", m.pod.to_string()),
                    ("pos", m.pos.to_string()),
                ],
                kml_polygons(&s.polygons),
            )
        })
        .collect();
    let scanned = if layers.scanned.is_empty() {
        Vec::new()
    } else {
        vec![placemark(
            "Scanned ground".to_owned(),
            format!(
                "{} cells with at least {} scans",
                layers.scanned_cells, view.scan_requirement
            ),
            Some("scanned"),
            None,
            &[("cells", layers.scanned_cells.to_string())],
            kml_polygons(&layers.scanned),
        )]
    };
    let tracks = layers
        .tracks
        .iter()
        .map(|t| {
            let geometry = match t.points.as_slice() {
                [one] => kml_point(one.2),
                pts => KGeometry::LineString(LineString {
                    coords: pts.iter().map(|p| coord(p.2)).collect(),
                    tessellate: true,
                    altitude_mode: AltitudeMode::ClampToGround,
                    ..Default::default()
                }),
            };
            let span = match (t.points.first(), t.points.last()) {
                (Some(a), Some(b)) => format!("from {:.0} s to {:.0} s mission time", a.0, b.0),
                _ => String::new(),
            };
            placemark(
                format!("Track of {}", agent_label(t.agent, t.kind)),
                format!("{} points {span}", t.points.len()),
                Some(&format!("agent-{}", t.agent)),
                None,
                &[
                    ("agent", t.agent.to_string()),
                    ("kind", kind_str(t.kind).unwrap_or("").to_owned()),
                ],
                geometry,
            )
        })
        .collect();
    let pending = layers
        .pending
        .iter()
        .map(|p| {
            placemark(
                format!("Pending {}", p.cell),
                format!(
                    "Pending find: P(survivor) {:.0} %, {} positive detection(s); confirmation \
                     needs {} and {:.1} %. MGRS {}.",
                    100.0 * p.posterior,
                    p.positives,
                    view.scan_requirement,
                    100.0 * view.confirm_posterior,
                    p.mgrs.as_deref().unwrap_or("n/a")
                ),
                None,
                None,
                &[
                    ("positives", p.positives.to_string()),
                    ("posterior", format!("{:.4}", p.posterior)),
                ],
                kml_point(p.at),
            )
        })
        .collect();
    let survivors = layers
        .survivors
        .iter()
        .map(|s| {
            placemark(
                format!("Survivor {}", s.number),
                survivor_text(s),
                None,
                s.time_s.map(|t| view.wall_ms(t)),
                &[
                    ("cell", s.cell.to_string()),
                    ("agents", join_ids(&s.agents)),
                    ("mgrs", s.mgrs.clone().unwrap_or_default()),
                ],
                kml_point(s.at),
            )
        })
        .collect();
    let agents = layers
        .agents
        .iter()
        .map(|a| {
            let st = &a.status;
            placemark(
                agent_label(st.id, Some(st.kind)),
                format!(
                    "Battery {}, {}, last heard {:.0} s ago. MGRS {}.",
                    percent(st.battery),
                    if st.active { "active" } else { "lost" },
                    st.last_seen_s,
                    a.mgrs.as_deref().unwrap_or("n/a")
                ),
                None,
                None,
                &[
                    ("agent", st.id.to_string()),
                    ("battery", st.battery.to_string()),
                ],
                kml_point(a.at),
            )
        })
        .collect();
    doc.push(folder("Search area", vec![area]));
    doc.push(folder("Sectors", sectors));
    doc.push(folder("Scanned", scanned));
    doc.push(folder("Tracks", tracks));
    doc.push(folder("Pending", pending));
    doc.push(folder("Survivors", survivors));
    doc.push(folder("Agents", agents));

    let root = Kml::KmlDocument(KmlDocument {
        version: KmlVersion::V22,
        attrs: [(
            "xmlns".to_owned(),
            "http://www.opengis.net/kml/2.2".to_owned(),
        )]
        .into(),
        elements: vec![Kml::Document {
            attrs: Default::default(),
            elements: doc,
        }],
    });
    let mut buf = Vec::new();
    {
        let mut xml = quick_xml::Writer::new_with_indent(&mut buf, b' ', 1);
        xml.write_event(quick_xml::events::Event::Decl(
            quick_xml::events::BytesDecl::new("1.0", Some("UTF-8"), None),
        ))?;
        kml::KmlWriter::<_, f64>::new(xml).write(&root)?;
    }
    Ok(String::from_utf8(buf)?)
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]

    use std::collections::BTreeMap;

    use crate::outline::{ring_contains, signed_area};
    use geojson::GeoJson;
    use serde_json::Value;
    use xface_protocol::belief::PriorModel;
    use xface_protocol::grid::Footprint;
    use xface_protocol::map::Map;
    use xface_protocol::scenario::{Geo, ScenarioFile};
    use xface_protocol::wire::{
        Confirmation, CoverageResponse, Find, JoinRequest, ReportRequest, ScanReport,
        StatusResponse,
    };

    use super::*;
    use crate::federation::{FedConfig, Federation};
    use crate::mission::{Mission, MissionConfig, TrackPoint};
    use crate::state::Core;

    const SMALL: &str = r#"
name = "export-unit"
width = 12
height = 10
hours = 6.0
survivors = 3
# A prior high enough that one drone positive makes a pending find (P > 0.5) under the
# cautious false-alarm rate confirmation judges by.
expected_survivors = 12
detection_prob = 0.8
scan_requirement = 2
confirm_posterior = 0.9
scan_range = 1
obstacle_ratio = 0.0
base = [0, 0]
[agents]
responder = 1
drone = 1
[geo]
origin = [38.2682, 140.8694]
rotation_deg = 12.5
"#;

    /// 2026-01-01T00:00:00Z.
    const CAPTURED_MS: u64 = 1_767_225_600_000;
    const TOL: f64 = 1e-7;

    struct Built {
        view: MissionView,
        frame: GeoFrame,
    }

    fn build(toml: &str, seed: u64, drive: impl FnOnce(&mut Mission)) -> Built {
        let scenario = ScenarioFile::parse(toml, "export.toml")
            .unwrap()
            .resolve_seeded(seed);
        let map = Map::generate(&scenario, seed).unwrap();
        let frame = GeoFrame::new(&scenario.geo.unwrap(), scenario.cell_m, map.dims);
        let mut mission = Mission::new(
            scenario,
            map,
            &PriorModel::default(),
            MissionConfig::default(),
        );
        drive(&mut mission);
        let core = Core {
            mission,
            fed: Federation::new(FedConfig::default(), None).unwrap(),
        };
        let view = MissionView::capture(&core, &core.mission.scenario.name, CAPTURED_MS);
        Built { view, frame }
    }

    fn join(m: &mut Mission, id: u32, kind: AgentKind) {
        let req = JoinRequest {
            kind,
            position: Cell::new(0, 0),
            battery: 1.0,
            protocol: None,
        };
        m.apply_join(id, &req, CAPTURED_MS - 60_000);
    }

    fn report(m: &mut Mission, id: u32, seq: u64, pos: Cell, scans: &[(Cell, bool)]) {
        let req = ReportRequest {
            seq,
            step: seq * 3,
            position: pos,
            battery: 0.9,
            scans: scans
                .iter()
                .map(|&(cell, detected)| ScanReport { cell, detected })
                .collect(),
            known_version: None,
            known_sector: None,
        };
        m.apply_report(id, &req, CAPTURED_MS - 1000).unwrap();
    }

    fn footprint(m: &Mission, c: Cell) -> Vec<(Cell, bool)> {
        Footprint::new(m.scenario.scan_range)
            .cells(m.map.dims, c)
            .map(|f| (f, false))
            .collect()
    }

    /// Two agents on the small grid: a responder sweeping near the base (scanned ground), a
    /// drone confirming a survivor at (5, 5) and leaving a pending positive at (8, 3).
    fn small() -> Built {
        build(SMALL, 1, |m| {
            join(m, 1, AgentKind::Responder);
            join(m, 2, AgentKind::Drone);
            let path = [(1, 0), (2, 0), (2, 1), (2, 2), (1, 2)];
            for (seq, &(x, y)) in (1..).zip(&path) {
                let c = Cell::new(x, y);
                report(m, 1, seq, c, &footprint(m, c));
            }
            let (s, p) = (Cell::new(5, 5), Cell::new(8, 3));
            report(m, 2, 1, s, &[(s, true)]);
            report(m, 2, 2, Cell::new(6, 5), &[(s, true)]);
            report(m, 2, 3, p, &[(p, true)]);
        })
    }

    /// serde_json's reader may land one ulp off the written shortest form.
    fn near(v: &Value, want: f64) -> bool {
        v.as_f64()
            .is_some_and(|g| (g - want).abs() <= 1e-12 * want.abs().max(1.0))
    }

    /// The survivors every format must show: the records, then flagged cells without one.
    fn expected_survivors(view: &MissionView) -> Vec<Cell> {
        let dims = Dims::new(view.coverage.width, view.coverage.height);
        let mut out: Vec<Cell> = Vec::new();
        let flagged = (0..view.coverage.confirmed.len())
            .filter(|&i| view.coverage.confirmed[i])
            .map(|i| dims.cell(i));
        for c in view
            .coverage
            .confirmations
            .iter()
            .map(|c| c.cell)
            .chain(flagged)
        {
            if !out.contains(&c) {
                out.push(c);
            }
        }
        out
    }

    fn close(a: LatLonDeg, lon: f64, lat: f64) -> bool {
        (a.lon - lon).abs() < TOL && (a.lat - lat).abs() < TOL
    }

    type LonLatPolygon = Vec<Vec<(f64, f64)>>;

    fn in_polygons(polys: &[LonLatPolygon], p: LatLonDeg) -> bool {
        polys.iter().any(|rings| {
            ring_contains(&rings[0], (p.lon, p.lat))
                && !rings[1..].iter().any(|h| ring_contains(h, (p.lon, p.lat)))
        })
    }

    /// Checks closure, orientation (outer CCW, holes CW in lon/lat) and 7-decimal rounding.
    fn check_rings(polys: &[LonLatPolygon]) {
        for rings in polys {
            for (k, ring) in rings.iter().enumerate() {
                assert!(ring.len() >= 4);
                assert_eq!(ring.first(), ring.last(), "ring not closed");
                for &(lon, lat) in ring {
                    assert!((-180.0..=180.0).contains(&lon) && (-90.0..=90.0).contains(&lat));
                    assert!(((lon * 1e7).round() - lon * 1e7).abs() < 1e-3, "{lon}");
                    assert!(((lat * 1e7).round() - lat * 1e7).abs() < 1e-3, "{lat}");
                }
                let a = signed_area(ring);
                if k == 0 {
                    assert!(a > 0.0, "outer ring must be counter-clockwise");
                } else {
                    assert!(a < 0.0, "hole must be clockwise");
                }
            }
        }
    }

    fn lonlat(p: &Position) -> (f64, f64) {
        (p[0], p[1])
    }

    fn polygons_of(g: &GeometryValue) -> Vec<LonLatPolygon> {
        let poly = |rings: &Vec<Vec<Position>>| -> LonLatPolygon {
            rings
                .iter()
                .map(|r| r.iter().map(lonlat).collect())
                .collect()
        };
        match g {
            GeometryValue::Polygon { coordinates } => vec![poly(coordinates)],
            GeometryValue::MultiPolygon { coordinates } => coordinates.iter().map(poly).collect(),
            other => panic!("not an area: {}", other.type_name()),
        }
    }

    fn prop<'a>(f: &'a Feature, key: &str) -> &'a Value {
        f.property(key).unwrap_or(&Value::Null)
    }

    fn by_layer(fc: &FeatureCollection) -> BTreeMap<String, Vec<&Feature>> {
        let mut out: BTreeMap<String, Vec<&Feature>> = BTreeMap::new();
        for f in &fc.features {
            let layer = prop(f, "layer")
                .as_str()
                .expect("every feature has a layer");
            out.entry(layer.to_owned()).or_default().push(f);
        }
        out
    }

    fn point_of(f: &Feature) -> (f64, f64) {
        match &f.geometry.as_ref().unwrap().value {
            GeometryValue::Point { coordinates } => lonlat(coordinates),
            other => panic!("not a point: {}", other.type_name()),
        }
    }

    /// The GeoJSON invariants any view must give.
    fn check_geojson(view: &MissionView, frame: &GeoFrame) -> FeatureCollection {
        let text = geojson(view, frame);
        let raw: Value = serde_json::from_str(&text).unwrap();
        assert_eq!(raw["type"], "FeatureCollection");
        assert!(raw.get("crs").is_none());
        let GeoJson::FeatureCollection(fc) = text.parse::<GeoJson>().unwrap() else {
            panic!("not a FeatureCollection");
        };
        let layers = by_layer(&fc);
        let dims = Dims::new(view.coverage.width, view.coverage.height);
        assert_eq!(layers["mission"].len(), 1);
        assert!(layers["mission"][0].geometry.is_none());
        assert_eq!(
            prop(layers["mission"][0], "scenario"),
            view.status.scenario.as_str()
        );

        let sectors = view.sectors();
        let features = layers.get("sector").cloned().unwrap_or_default();
        assert_eq!(features.len(), sectors.len());
        for (s, f) in sectors.iter().zip(&features) {
            assert_eq!(prop(f, "agent"), s.agent);
            assert_eq!(prop(f, "cells"), s.cells.len());
            assert!(near(prop(f, "poa"), s.poa));
            assert!(near(prop(f, "pod"), s.pod));
            assert!(near(prop(f, "pos"), s.pos));
            assert_eq!(prop(f, "name"), sector_name(s.agent).as_str());
            let polys = polygons_of(&f.geometry.as_ref().unwrap().value);
            check_rings(&polys);
            // The polygons hold exactly the sector's cells, checked on the globe.
            for i in 0..dims.cells() {
                let c = dims.cell(i);
                assert_eq!(
                    in_polygons(&polys, frame.cell_centre(c)),
                    s.cells.contains(&c),
                    "sector {} cell {c}",
                    s.agent
                );
            }
        }

        let scanned: Vec<Cell> = (0..dims.cells())
            .filter(|&i| view.coverage.scans[i] >= view.scan_requirement)
            .map(|i| dims.cell(i))
            .collect();
        match layers.get("scanned") {
            None => assert!(scanned.is_empty()),
            Some(fs) => {
                assert_eq!(fs.len(), 1);
                let g = &fs[0].geometry.as_ref().unwrap().value;
                assert_eq!(g.type_name(), "MultiPolygon");
                let polys = polygons_of(g);
                check_rings(&polys);
                assert_eq!(prop(fs[0], "cells"), scanned.len());
                for i in 0..dims.cells() {
                    let c = dims.cell(i);
                    assert_eq!(
                        in_polygons(&polys, frame.cell_centre(c)),
                        scanned.contains(&c),
                        "scanned cell {c}"
                    );
                }
            }
        }

        let survivors = layers.get("survivor").cloned().unwrap_or_default();
        assert_eq!(survivors.len(), expected_survivors(view).len());
        for (f, c) in survivors.iter().zip(expected_survivors(view)) {
            let (lon, lat) = point_of(f);
            assert!(close(frame.cell_centre(c), lon, lat));
        }
        for (conf, f) in view.coverage.confirmations.iter().zip(&survivors) {
            let (lon, lat) = point_of(f);
            assert!(close(frame.cell_centre(conf.cell), lon, lat));
            assert_eq!(
                prop(f, "cell"),
                &serde_json::json!([conf.cell.x, conf.cell.y])
            );
            assert!(near(prop(f, "confirmed_s"), conf.time_s));
            assert_eq!(prop(f, "agents"), &serde_json::json!(conf.agents));
            assert_eq!(prop(f, "mgrs").as_str(), frame.mgrs(conf.cell).as_deref());
        }

        let pending: Vec<&Find> = view
            .status
            .finds
            .iter()
            .filter(|f| f.state == FindState::Pending)
            .collect();
        let features = layers.get("pending").cloned().unwrap_or_default();
        assert_eq!(features.len(), pending.len());
        for (find, f) in pending.iter().zip(&features) {
            let c = find.cell;
            let (lon, lat) = point_of(f);
            assert!(close(frame.cell_centre(c), lon, lat));
            assert_eq!(prop(f, "positives"), find.positives);
            assert!(near(prop(f, "posterior"), find.posterior));
            assert_eq!(prop(f, "cell"), &serde_json::json!([c.x, c.y]));
        }

        let tracks = layers.get("track").cloned().unwrap_or_default();
        assert_eq!(
            tracks.len(),
            view.tracks.values().filter(|t| !t.is_empty()).count()
        );
        for (f, (agent, pts)) in tracks
            .iter()
            .zip(view.tracks.iter().filter(|t| !t.1.is_empty()))
        {
            assert_eq!(prop(f, "agent"), *agent);
            let coords: Vec<(f64, f64)> = match &f.geometry.as_ref().unwrap().value {
                GeometryValue::LineString { coordinates } => {
                    coordinates.iter().map(lonlat).collect()
                }
                GeometryValue::Point { coordinates } => vec![lonlat(coordinates)],
                other => panic!("track as {}", other.type_name()),
            };
            assert_eq!(coords.len(), pts.len());
            assert_eq!(
                pts.len() == 1,
                f.geometry.as_ref().unwrap().value.type_name() == "Point"
            );
            for (&(lon, lat), p) in coords.iter().zip(pts) {
                assert!(close(frame.cell_centre(p.cell), lon, lat));
            }
        }

        let agents = layers.get("agent").cloned().unwrap_or_default();
        assert_eq!(agents.len(), view.status.agents.len());
        for (a, f) in view.status.agents.iter().zip(&agents) {
            let (lon, lat) = point_of(f);
            assert!(close(frame.cell_centre(a.position), lon, lat));
            assert_eq!(prop(f, "agent"), a.id);
            assert_eq!(prop(f, "kind"), a.kind.as_str());
            assert!(near(prop(f, "battery"), a.battery));
            assert_eq!(prop(f, "active").as_bool(), Some(a.active));
        }
        let area = layers["area"][0];
        check_rings(&polygons_of(&area.geometry.as_ref().unwrap().value));
        fc
    }

    fn unix_ms(t: gpx::Time) -> u64 {
        (OffsetDateTime::from(t).unix_timestamp_nanos() / 1_000_000) as u64
    }

    fn check_gpx(view: &MissionView, frame: &GeoFrame) -> gpx::Gpx {
        let text = gpx(view, frame).unwrap();
        let doc = gpx::read(text.as_bytes()).unwrap();
        assert_eq!(doc.version, gpx::GpxVersion::Gpx11);
        let tracks: Vec<(&u32, &Vec<TrackPoint>)> =
            view.tracks.iter().filter(|t| !t.1.is_empty()).collect();
        assert_eq!(doc.tracks.len(), tracks.len());
        for (trk, (agent, pts)) in doc.tracks.iter().zip(tracks) {
            let kind = view
                .status
                .agents
                .iter()
                .find(|a| a.id == *agent)
                .map(|a| a.kind);
            assert_eq!(
                trk.name.as_deref(),
                Some(agent_label(*agent, kind).as_str())
            );
            let got = &trk.segments[0].points;
            assert_eq!(got.len(), pts.len());
            for (w, p) in got.iter().zip(pts) {
                assert!(close(
                    frame.cell_centre(p.cell),
                    w.point().x(),
                    w.point().y()
                ));
                assert_eq!(unix_ms(w.time.unwrap()), view.wall_ms(p.t_s));
            }
        }
        let confs = &view.coverage.confirmations;
        assert_eq!(doc.waypoints.len(), expected_survivors(view).len());
        for (k, (w, c)) in doc.waypoints.iter().zip(confs).enumerate() {
            assert_eq!(
                w.name.as_deref(),
                Some(format!("Survivor {}", k + 1).as_str())
            );
            assert!(close(
                frame.cell_centre(c.cell),
                w.point().x(),
                w.point().y()
            ));
            assert_eq!(unix_ms(w.time.unwrap()), view.wall_ms(c.time_s));
            let desc = w.description.as_deref().unwrap();
            assert!(desc.contains(&frame.mgrs(c.cell).unwrap()), "{desc}");
            for a in &c.agents {
                assert!(desc.contains(&a.to_string()), "{desc}");
            }
        }
        doc
    }

    /// The folders of the KML document by name.
    fn kml_folders(text: &str) -> BTreeMap<String, Vec<Placemark>> {
        let root = kml::KmlReader::<_, f64>::from_string(text).read().unwrap();
        let Kml::KmlDocument(d) = root else {
            panic!("not a kml document");
        };
        let Some(Kml::Document { elements, .. }) = d.elements.first() else {
            panic!("no Document");
        };
        let mut out = BTreeMap::new();
        for e in elements {
            if let Kml::Folder(f) = e {
                let marks = f
                    .elements
                    .iter()
                    .filter_map(|k| match k {
                        Kml::Placemark(p) => Some(p.clone()),
                        _ => None,
                    })
                    .collect();
                out.insert(f.name.clone().unwrap(), marks);
            }
        }
        out
    }

    fn kml_polys(g: &KGeometry) -> Vec<LonLatPolygon> {
        let ring = |r: &LinearRing| r.coords.iter().map(|c| (c.x, c.y)).collect::<Vec<_>>();
        match g {
            KGeometry::Polygon(p) => {
                vec![
                    std::iter::once(&p.outer)
                        .chain(&p.inner)
                        .map(ring)
                        .collect(),
                ]
            }
            KGeometry::MultiGeometry(m) => m.geometries.iter().flat_map(kml_polys).collect(),
            _ => panic!("not an area"),
        }
    }

    fn check_kml(view: &MissionView, frame: &GeoFrame) -> String {
        let text = kml(view, frame).unwrap();
        assert!(text.starts_with("<?xml version=\"1.0\" encoding=\"UTF-8\"?>"));
        assert!(text.contains("xmlns=\"http://www.opengis.net/kml/2.2\""));
        let folders = kml_folders(&text);
        for name in ["Sectors", "Survivors", "Pending", "Tracks", "Scanned"] {
            assert!(folders.contains_key(name), "{name}");
        }
        let sectors = view.sectors();
        assert_eq!(folders["Sectors"].len(), sectors.len());
        for (s, p) in sectors.iter().zip(&folders["Sectors"]) {
            assert_eq!(p.name.as_deref(), Some(sector_name(s.agent).as_str()));
            let desc = p.description.as_deref().unwrap();
            assert!(desc.contains(&format!("POA {}", percent(s.poa))), "{desc}");
            assert!(desc.contains("POD") && desc.contains("POS"), "{desc}");
            assert_eq!(
                p.style_url.as_deref(),
                Some(format!("#agent-{}", s.agent).as_str())
            );
            let polys = kml_polys(p.geometry.as_ref().unwrap());
            check_rings(&polys);
            for &c in &s.cells {
                assert!(in_polygons(&polys, frame.cell_centre(c)));
            }
        }
        let survivors = expected_survivors(view);
        assert_eq!(folders["Survivors"].len(), survivors.len());
        for (p, &c) in folders["Survivors"].iter().zip(&survivors) {
            let Some(KGeometry::Point(pt)) = &p.geometry else {
                panic!("survivor not a point");
            };
            assert!(close(frame.cell_centre(c), pt.coord.x, pt.coord.y));
        }
        let pending = view
            .status
            .finds
            .iter()
            .filter(|f| f.state == FindState::Pending)
            .count();
        assert_eq!(folders["Pending"].len(), pending);
        let tracks: Vec<&Vec<TrackPoint>> =
            view.tracks.values().filter(|t| !t.is_empty()).collect();
        assert_eq!(folders["Tracks"].len(), tracks.len());
        for (p, pts) in folders["Tracks"].iter().zip(tracks) {
            match p.geometry.as_ref().unwrap() {
                KGeometry::LineString(l) => {
                    assert_eq!(l.coords.len(), pts.len());
                    for (c, tp) in l.coords.iter().zip(pts) {
                        assert!(close(frame.cell_centre(tp.cell), c.x, c.y));
                    }
                }
                KGeometry::Point(_) => assert_eq!(pts.len(), 1),
                _ => panic!("track geometry"),
            }
        }
        let scanned = view
            .coverage
            .scans
            .iter()
            .any(|&s| s >= view.scan_requirement);
        assert_eq!(folders["Scanned"].len(), usize::from(scanned));
        text
    }

    #[test]
    fn a_real_mission_exports_in_all_three_formats() {
        let b = small();
        let v = &b.view;
        // The scripted mission did what the checks below rely on.
        assert_eq!(v.coverage.confirmations.len(), 1);
        assert_eq!(v.coverage.confirmations[0].cell, Cell::new(5, 5));
        assert_eq!(v.coverage.confirmations[0].agents, vec![2, 2]);
        assert!(v.positives[8 + 3 * 12] > 0);
        assert_eq!(v.tracks.len(), 2);
        assert!(!v.sectors().is_empty());
        assert!(v.coverage.scans.iter().any(|&s| s >= v.scan_requirement));

        let fc = check_geojson(v, &b.frame);
        let layers = by_layer(&fc);
        assert_eq!(layers["survivor"].len(), 1);
        assert_eq!(layers["pending"].len(), 1);
        assert_eq!(layers["track"].len(), 2);
        assert_eq!(layers["agent"].len(), 2);
        assert_eq!(layers["scanned"].len(), 1);
        let s = layers["survivor"][0];
        assert_eq!(prop(s, "name"), "Survivor 1");
        assert_eq!(
            prop(s, "confirmed_at").as_str(),
            rfc3339(v.wall_ms(v.coverage.confirmations[0].time_s)).as_deref()
        );
        assert_eq!(prop(layers["track"][1], "kind"), "drone");

        let doc = check_gpx(v, &b.frame);
        assert_eq!(
            doc.tracks
                .iter()
                .map(|t| t.name.clone().unwrap())
                .collect::<Vec<_>>(),
            vec!["agent 1 (responder)", "agent 2 (drone)"]
        );
        let desc = doc.waypoints[0].description.as_deref().unwrap();
        assert!(desc.contains("by agent 2."), "{desc}");
        check_kml(v, &b.frame);
    }

    fn hand_view() -> (MissionView, GeoFrame) {
        // 6 x 5 grid. Agent 3 owns a frame around (1, 1)-(1, 1) hole plus a separate cell at
        // (5, 4) touching nothing; agent 0 owns (4, 0); agent 9 (unknown) owns (5, 0).
        let (w, h) = (6u16, 5u16);
        let dims = Dims::new(w, h);
        let n = dims.cells();
        let mut sectors = vec![-1i64; n];
        for y in 0..3 {
            for x in 0..3 {
                if (x, y) != (1, 1) {
                    sectors[dims.index(Cell::new(x, y))] = 3;
                }
            }
        }
        sectors[dims.index(Cell::new(5, 4))] = 3;
        sectors[dims.index(Cell::new(4, 0))] = 0;
        sectors[dims.index(Cell::new(5, 0))] = 9;
        let mut confirmed = vec![false; n];
        confirmed[dims.index(Cell::new(2, 3))] = true;
        // A flag with no record (older state) and a record for another cell.
        confirmed[dims.index(Cell::new(3, 3))] = true;
        let mut scans = vec![0u32; n];
        scans[..8].fill(3);
        scans[dims.index(Cell::new(4, 4))] = 9;
        let agent = |id, kind, x, y| AgentStatus {
            id,
            kind,
            position: Cell::new(x, y),
            battery: 0.5,
            active: id != 0,
            last_seen_s: 2.0,
            comm_success_rate: 1.0,
            reports: 3,
            scans: 3,
            scans_applied: 3,
            last_seq: 3,
            step: 3,
            sector_size: 1,
            next_target: None,
        };
        let mut tracks = BTreeMap::new();
        tracks.insert(
            3,
            vec![
                TrackPoint {
                    t_s: 10.0,
                    cell: Cell::new(0, 0),
                },
                TrackPoint {
                    t_s: 30.0,
                    cell: Cell::new(1, 0),
                },
                TrackPoint {
                    t_s: 50.0,
                    cell: Cell::new(2, 0),
                },
            ],
        );
        tracks.insert(
            0,
            vec![TrackPoint {
                t_s: 20.0,
                cell: Cell::new(4, 0),
            }],
        );
        tracks.insert(7, Vec::new());
        let view = MissionView {
            status: StatusResponse {
                agents: vec![
                    agent(0, AgentKind::Robot, 4, 0),
                    agent(3, AgentKind::Drone, 2, 0),
                ],
                agents_active: 1,
                confirmed_survivors: 1,
                coverage_ratio: 0.25,
                model_version: None,
                rounds: 0,
                sim_time_s: 60.0,
                map_version: 4,
                reports: 6,
                scenario: "hand <&> \"made\"".to_owned(),
                belief: None,
                teams: Vec::new(),
                region_model: Default::default(),
                region_prior: Default::default(),
                finds: vec![
                    Find {
                        cell: Cell::new(2, 3),
                        state: FindState::Confirmed,
                        posterior: 0.999,
                        positives: 2,
                        scans: 3,
                        first_s: 20.0,
                    },
                    Find {
                        cell: Cell::new(0, 4),
                        state: FindState::Pending,
                        posterior: 0.62,
                        positives: 1,
                        scans: 1,
                        first_s: 30.0,
                    },
                ],
            },
            coverage: CoverageResponse {
                width: w,
                height: h,
                obstacles: vec![false; n],
                scans,
                heatmap: vec![0.01; n],
                sectors,
                confirmed,
                confirmations: vec![Confirmation {
                    cell: Cell::new(2, 3),
                    time_s: 40.0,
                    agents: vec![3, 0],
                    posterior: 0.999,
                }],
                map_version: 4,
            },
            positives: {
                let mut p = vec![0u32; n];
                p[dims.index(Cell::new(0, 4))] = 1;
                p[dims.index(Cell::new(2, 3))] = 2;
                p
            },
            prior: vec![0.02; n],
            scan_requirement: 2,
            confirm_posterior: 0.995,
            tracks,
            cell_m: 50.0,
            tick_s: 10.0,
            captured_ms: CAPTURED_MS,
        };
        let frame = GeoFrame::new(
            &Geo {
                origin: [-43.5321, 172.6362],
                rotation_deg: -135.0,
            },
            50.0,
            dims,
        );
        (view, frame)
    }

    #[test]
    fn holes_pieces_single_point_tracks_and_odd_agents_come_out_right() {
        let (view, frame) = hand_view();
        let fc = check_geojson(&view, &frame);
        let layers = by_layer(&fc);
        let sectors = &layers["sector"];
        assert_eq!(sectors.len(), 3);
        let names: Vec<&str> = sectors
            .iter()
            .map(|f| prop(f, "name").as_str().unwrap())
            .collect();
        assert_eq!(names, vec!["Sector 0", "Sector C", "Sector I"]);
        // Agent 3's sector: a ring with a hole plus a lone cell, so a MultiPolygon of two.
        let g3 = &sectors[1].geometry.as_ref().unwrap().value;
        assert_eq!(g3.type_name(), "MultiPolygon");
        let polys = polygons_of(g3);
        assert_eq!(polys.len(), 2);
        assert_eq!(polys[0].len(), 2, "the ring has its hole");
        assert_eq!(prop(sectors[1], "kind"), "drone");
        assert_eq!(prop(sectors[2], "kind"), &Value::Null, "agent 9 is unknown");
        assert_eq!(
            sectors[0].geometry.as_ref().unwrap().value.type_name(),
            "Polygon"
        );
        // The flagged cell without a record is a survivor too, after the recorded one.
        let survivors = &layers["survivor"];
        assert_eq!(survivors.len(), 2);
        assert_eq!(prop(survivors[1], "cell"), &serde_json::json!([3, 3]));
        assert_eq!(prop(survivors[1], "confirmed_s"), &Value::Null);
        // (2, 3) has positives but is confirmed, so only (0, 4) is pending.
        assert_eq!(layers["pending"].len(), 1);
        let tracks = &layers["track"];
        assert_eq!(tracks.len(), 2, "the empty track is left out");
        assert_eq!(
            tracks[0].geometry.as_ref().unwrap().value.type_name(),
            "Point"
        );
        assert_eq!(
            tracks[1].geometry.as_ref().unwrap().value.type_name(),
            "LineString"
        );
        // Scanned: row 0 and (0, 1), (1, 1), and the lone (4, 4): two pieces.
        let scanned = polygons_of(&layers["scanned"][0].geometry.as_ref().unwrap().value);
        assert_eq!(scanned.len(), 2);

        let doc = gpx(&view, &frame).unwrap();
        let parsed = gpx::read(doc.as_bytes()).unwrap();
        assert_eq!(parsed.tracks.len(), 2);
        assert_eq!(parsed.waypoints.len(), 2);
        assert!(parsed.waypoints[1].time.is_none());
        let desc = parsed.waypoints[0].description.as_deref().unwrap();
        assert!(desc.contains("by agents 3, 0."), "{desc}");
        let text = check_kml(&view, &frame);
        // The scenario name is escaped, not broken XML.
        assert!(text.contains("hand &lt;&amp;&gt;"));
        assert_eq!(kml_folders(&text)["Survivors"].len(), 2);
        assert_eq!(
            parsed.metadata.unwrap().name.as_deref(),
            Some("X-FACE mission hand <&> \"made\"")
        );
        if let Some(dir) = std::env::var_os("XFACE_EXPORT_DUMP") {
            // For deploy/check_geojson.py: the keys it reads, as a scenario file has them.
            let dir = std::path::PathBuf::from(dir);
            std::fs::create_dir_all(&dir).unwrap();
            let toml = "name = \"hand\"\nwidth = 6\nheight = 5\ncell_m = 50.0\n\
                        [geo]\norigin = [-43.5321, 172.6362]\nrotation_deg = -135.0\n";
            std::fs::write(dir.join("hand.toml"), toml).unwrap();
            std::fs::write(dir.join("hand.geojson"), geojson(&view, &frame)).unwrap();
        }
    }

    #[test]
    fn an_empty_or_inconsistent_view_still_exports() {
        let (mut view, frame) = hand_view();
        view.status.agents.clear();
        view.tracks.clear();
        view.coverage.sectors = vec![-1; 3];
        view.coverage.scans.clear();
        view.coverage.confirmed.truncate(2);
        view.coverage.confirmations.clear();
        view.status.finds.clear();
        view.positives.clear();
        view.prior.clear();
        view.captured_ms = u64::MAX;
        let fc: FeatureCollection = geojson(&view, &frame).parse().unwrap();
        let layers = by_layer(&fc);
        assert_eq!(
            layers.keys().map(String::as_str).collect::<Vec<_>>(),
            vec!["area", "mission"]
        );
        let doc = gpx::read(gpx(&view, &frame).unwrap().as_bytes()).unwrap();
        assert!(doc.tracks.is_empty() && doc.waypoints.is_empty());
        let folders = kml_folders(&kml(&view, &frame).unwrap());
        assert!(folders["Sectors"].is_empty() && folders["Survivors"].is_empty());
    }

    #[test]
    fn sector_names_count_like_spreadsheet_columns() {
        let names: Vec<String> = [0, 1, 2, 26, 27, 52, 53, 702, 703, u32::MAX]
            .into_iter()
            .map(sector_name)
            .collect();
        assert_eq!(
            &names[..9],
            [
                "Sector 0",
                "Sector A",
                "Sector B",
                "Sector Z",
                "Sector AA",
                "Sector AZ",
                "Sector BA",
                "Sector ZZ",
                "Sector AAA"
            ]
        );
        assert!(names[9].starts_with("Sector "));
    }

    /// Scenario D (35 x 35, 8 responders) with a `[geo]`, after the agents swept lanes of it:
    /// the size of a real export, and a file for `deploy/check_geojson.py` when
    /// `XFACE_EXPORT_DUMP` names a directory.
    #[test]
    fn a_35x35_mission_exports_at_a_sensible_size() {
        let toml = format!(
            "{}\n[geo]\norigin = [38.2682, 140.8694]\nrotation_deg = 12.5\n",
            include_str!("../../scenarios/eval/D.toml")
        );
        let seed = 7;
        let b = build(&toml, seed, |m| {
            for id in 1..=8 {
                join(m, id, AgentKind::Responder);
            }
            let dims = m.map.dims;
            for id in 1..=8u32 {
                let rows = (id as u16 - 1) * 4..(id as u16 * 4).min(dims.height);
                let mut seq = 0;
                for (k, y) in rows.enumerate() {
                    let xs: Vec<u16> = if k % 2 == 0 {
                        (0..dims.width).collect()
                    } else {
                        (0..dims.width).rev().collect()
                    };
                    for x in xs {
                        let c = Cell::new(x, y);
                        if m.map.obstacles[dims.index(c)] || seq >= 90 {
                            continue;
                        }
                        seq += 1;
                        let mut scans = footprint(m, c);
                        // A few positives along the way: some confirm, some stay pending.
                        if (x + 3 * y) % 17 == 0 {
                            scans.push((c, true));
                            if x % 2 == 0 {
                                scans.push((c, true));
                                scans.push((c, true));
                                scans.push((c, true));
                            }
                        }
                        report(m, id, seq, c, &scans);
                    }
                }
            }
        });
        let v = &b.view;
        assert!(!v.coverage.confirmations.is_empty());
        assert!(
            v.positives
                .iter()
                .zip(&v.coverage.confirmed)
                .any(|(&p, &c)| p > 0 && !c)
        );
        let fc = check_geojson(v, &b.frame);
        check_gpx(v, &b.frame);
        check_kml(v, &b.frame);
        let (gj, gp, km) = (
            geojson(v, &b.frame),
            gpx(v, &b.frame).unwrap(),
            kml(v, &b.frame).unwrap(),
        );
        // A 35 x 35 mission stays small enough to fetch over a field radio link.
        assert!(gj.len() < 300_000, "geojson {} bytes", gj.len());
        assert!(gp.len() < 300_000, "gpx {} bytes", gp.len());
        assert!(km.len() < 400_000, "kml {} bytes", km.len());
        if let Some(dir) = std::env::var_os("XFACE_EXPORT_DUMP") {
            let dir = std::path::PathBuf::from(dir);
            std::fs::create_dir_all(&dir).unwrap();
            std::fs::write(dir.join("scenario.toml"), &toml).unwrap();
            std::fs::write(dir.join("mission.geojson"), &gj).unwrap();
            std::fs::write(dir.join("mission.gpx"), &gp).unwrap();
            std::fs::write(dir.join("mission.kml"), &km).unwrap();
            println!(
                "dumped to {}: seed {seed}, {} features; geojson {} B, gpx {} B, kml {} B",
                dir.display(),
                fc.features.len(),
                gj.len(),
                gp.len(),
                km.len()
            );
        }
    }
}
