//! Tests of the exports: each format parsed back and checked against the picture it draws.

#![allow(clippy::unwrap_used)]

use std::collections::BTreeMap;

use geojson::{Feature, FeatureCollection, GeoJson, GeometryValue, Position};
use kml::Kml;
use kml::types::{Geometry as KGeometry, LinearRing, Placemark};
use serde_json::Value;
use time::OffsetDateTime;
use xface_protocol::picture::belief::PriorModel;
use xface_protocol::picture::grid::{Cell, Dims, Footprint};
use xface_protocol::picture::map::Map;
use xface_protocol::scenario::{AgentKind, Geo, ScenarioFile};
use xface_protocol::wire::{
    AgentStatus, Confirmation, CoverageResponse, Find, FindState, StatusResponse,
};

use super::geojson::*;
use super::gpx::*;
use super::kml::*;
use super::layers::*;
use crate::operation::board::{Mission, MissionConfig, TrackPoint};
use crate::operation::exchange::{AgentReport, Joining, Scan};
use crate::operation::federation::{FedConfig, Federation};
use crate::operation::state::Core;
use crate::outputs::geo::{CellMgrs, GeoFrame, LatLonDeg};
use crate::outputs::outline::{ring_contains, signed_area};
use crate::outputs::view::MissionView;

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
    let req = Joining {
        kind,
        position: Cell::new(0, 0),
        battery: 1.0,
    };
    m.apply_join(id, &req, CAPTURED_MS - 60_000);
}

fn report(m: &mut Mission, id: u32, seq: u64, pos: Cell, scans: &[(Cell, bool)]) {
    let req = AgentReport {
        seq,
        step: seq * 3,
        position: pos,
        battery: 0.9,
        scans: scans
            .iter()
            .map(|&(cell, detected)| Scan { cell, detected })
            .collect(),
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

/// The view's rows are the board's state as it stands: sectors, targets, finds.
#[test]
fn the_view_maps_the_boards_own_rows() {
    let mut seen = None;
    let built = build(SMALL, 1, |m| {
        join(m, 1, AgentKind::Responder);
        join(m, 2, AgentKind::Drone);
        let s = Cell::new(5, 5);
        report(m, 2, 1, s, &[(s, true)]);
        report(m, 2, 2, Cell::new(6, 5), &[(s, true)]);
        seen = Some((
            [m.target_of(1), m.target_of(2)],
            [m.sector_size(1), m.sector_size(2)],
            m.sectors().to_vec(),
            m.confirmations().len(),
        ));
    });
    let (targets, sizes, sectors, confirmed) = seen.unwrap();
    let agents = &built.view.status.agents;
    assert_eq!([agents[0].next_target, agents[1].next_target], targets);
    assert_eq!([agents[0].sector_size, agents[1].sector_size], sizes);
    assert!(sizes.iter().all(|&n| n > 0));
    assert_eq!(built.view.coverage.sectors, sectors);
    assert_eq!(built.view.coverage.confirmations.len(), confirmed);
    assert_eq!(confirmed, 1);
    let finds = &built.view.status.finds;
    assert_eq!(finds[0].state, FindState::Confirmed);
    assert_eq!(finds[0].cell, Cell::new(5, 5));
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
            GeometryValue::LineString { coordinates } => coordinates.iter().map(lonlat).collect(),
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
    let tracks: Vec<&Vec<TrackPoint>> = view.tracks.values().filter(|t| !t.is_empty()).collect();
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
        position_stale: None,
        position_accuracy_m: None,
        position_age_s: None,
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
                    verdict: None,
                },
                Find {
                    cell: Cell::new(0, 4),
                    state: FindState::Pending,
                    posterior: 0.62,
                    positives: 1,
                    scans: 1,
                    first_s: 30.0,
                    verdict: None,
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
        blocked: Vec::new(),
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
        include_str!("../../../../scenarios/eval/D.toml")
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
