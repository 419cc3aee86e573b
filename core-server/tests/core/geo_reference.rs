//! `GeoFrame` against independent reference values: `tests/fixtures/geo_reference.json`,
//! written by `tests/fixtures/geo_reference.py` with PROJ's geodesic (pyproj) and the
//! GEOTRANS-derived `mgrs` package, from the rule docs/file-formats.md states rather than from geo.rs.
//! Python is needed only to regenerate the file, never to run this test.

use geoconvert::Mgrs;
use serde::Deserialize;
use xface_core::outputs::geo::{CellMgrs, GeoFrame};
use xface_protocol::picture::grid::{Cell, Dims};
use xface_protocol::scenario::Geo;

const REFERENCE: &str = include_str!("../fixtures/geo_reference.json");

#[derive(Deserialize)]
struct Reference {
    frames: Vec<Frame>,
}

#[derive(Deserialize)]
struct Frame {
    name: String,
    origin: [f64; 2],
    rotation_deg: f64,
    cell_m: f64,
    width: u16,
    height: u16,
    cells: Vec<RefCell>,
    points: Vec<RefPoint>,
}

#[derive(Deserialize)]
struct RefCell {
    x: u16,
    y: u16,
    lat: f64,
    lon: f64,
    mgrs: String,
}

#[derive(Deserialize)]
struct RefPoint {
    x: f64,
    y: f64,
    lat: f64,
    lon: f64,
}

/// 1e-9 degrees is about 0.1 mm: both sides run Karney's geodesic, so anything beyond rounding
/// is a real disagreement about the rule.
const TOL_DEG: f64 = 1e-9;

#[test]
fn geo_frame_matches_the_independent_reference() {
    let reference: Reference = serde_json::from_str(REFERENCE).unwrap();
    assert_eq!(reference.frames.len(), 3);
    let mut zones = std::collections::BTreeSet::new();
    for f in &reference.frames {
        let frame = GeoFrame::new(
            &Geo {
                origin: f.origin,
                rotation_deg: f.rotation_deg,
            },
            f.cell_m,
            Dims::new(f.width, f.height),
        );
        let far = Cell::new(f.width - 1, f.height - 1);
        assert!(
            f.cells.iter().any(|c| Cell::new(c.x, c.y) == far),
            "{}: the far corner must be checked",
            f.name
        );
        for c in &f.cells {
            let cell = Cell::new(c.x, c.y);
            let p = frame.cell_centre(cell);
            assert!(
                (p.lat - c.lat).abs() < TOL_DEG && (p.lon - c.lon).abs() < TOL_DEG,
                "{} cell {cell}: ours {p:?}, reference ({}, {})",
                f.name,
                c.lat,
                c.lon
            );
            let ours = frame.mgrs(cell).unwrap();
            zones.insert(ours[..3].to_owned());
            if ours != c.mgrs {
                // MGRS truncates to the metre; a centre within a hair of a metre line may fall
                // either side in two implementations. Then both must name the same metre
                // square's neighbour: parsed back they are at most 1 m apart per axis.
                let (a, b) = (
                    Mgrs::parse_str(&ours).unwrap(),
                    Mgrs::parse_str(&c.mgrs).unwrap(),
                );
                assert_eq!(
                    a.zone(),
                    b.zone(),
                    "{} {cell}: {ours} vs {}",
                    f.name,
                    c.mgrs
                );
                assert!(
                    (a.easting() - b.easting()).abs() <= 1.0
                        && (a.northing() - b.northing()).abs() <= 1.0,
                    "{} {cell}: {ours} vs {}",
                    f.name,
                    c.mgrs
                );
            }
        }
        for r in &f.points {
            let p = frame.point(r.x, r.y);
            assert!(
                (p.lat - r.lat).abs() < TOL_DEG && (p.lon - r.lon).abs() < TOL_DEG,
                "{} point ({}, {}): ours {p:?}, reference ({}, {})",
                f.name,
                r.x,
                r.y,
                r.lat,
                r.lon
            );
        }
    }
    // The Antakya frame straddles 36 E: both UTM zones must have been named.
    assert!(zones.contains("36S") && zones.contains("37S"), "{zones:?}");
}
